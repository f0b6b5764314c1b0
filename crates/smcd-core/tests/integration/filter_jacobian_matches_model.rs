//! The filter's Jacobian under the MMSE mask equals the model's input Jacobian under the
//! same mask, both at the last step's input (where the step's prefix tangents are reused)
//! and elsewhere, for both mask layouts; and for a ReLU network of six inputs, whose
//! filter takes the prefix layers' products from its panels over the live units.

use crate::common;

use common::{normals, random_model};
use smcd_core::{Activation, FilterConfig, Mask, MaskSpec, MaskedMlp, SmcdFilter};

/// Over `steps` steps, at each step's input and at another, the filter's Jacobian against
/// the model's under the filter's MMSE mask, within `1e-5` of the largest entry.
fn assert_filter_jacobian_is_the_models(spec: &MaskSpec, model: MaskedMlp, steps: u64) {
    let (n_in, n_out) = (model.n_in(), model.n_out());
    let mut f = SmcdFilter::new(model.clone(), FilterConfig::default()).unwrap();
    for t in 0..steps {
        let x = normals(t, n_in);
        f.step(&x, &normals(100 + t, n_out)).unwrap();
        for probe in [x.clone(), normals(200 + t, n_in)] {
            let mut got = vec![0.0f32; n_out * n_in];
            f.jacobian_into(&probe, &mut got).unwrap();
            let want = model
                .input_jacobian(&probe, Mask::Shared(f.mmse_mask()))
                .unwrap();
            let scale = want.iter().fold(0.0f32, |m, w| m.max(w.abs()));
            assert!(scale > 0.0, "{spec:?}: a zero Jacobian tests nothing");
            for (g, w) in got.iter().zip(&want) {
                assert!(
                    (g - w).abs() <= 1e-5 * (1.0 + scale),
                    "{spec:?}: {got:?} vs {want:?}"
                );
            }
        }
    }
}

#[test]
fn cached_and_direct_jacobians_agree_with_the_model() {
    for spec in [MaskSpec::Last, MaskSpec::All, MaskSpec::Layers(vec![1])] {
        let model = random_model(3, &[2, 48, 40, 36, 2], spec.clone(), 0.5, Activation::Tanh);
        assert_filter_jacobian_is_the_models(&spec, model.clone(), 5);
        let mut f = SmcdFilter::new(model, FilterConfig::default()).unwrap();
        assert!(f.jacobian_into(&[0.0], &mut [0.0; 4]).is_err());
        assert!(f.jacobian_into(&[0.0, 0.0], &mut [0.0; 3]).is_err());
        assert!(f.jacobian_into(&[f32::NAN, 0.0], &mut [0.0; 4]).is_err());
    }
}

#[test]
fn jacobians_through_the_prefix_panels_agree_with_the_model() {
    for spec in [MaskSpec::Last, MaskSpec::Layers(vec![1]), MaskSpec::All] {
        let model = random_model(
            5,
            &[6, 200, 150, 130, 3],
            spec.clone(),
            0.5,
            Activation::Relu,
        );
        assert_filter_jacobian_is_the_models(&spec, model, 4);
    }
}
