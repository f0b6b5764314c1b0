//! The filter's Jacobian under the MMSE mask equals the model's input Jacobian under the
//! same mask, both at the last step's input (where the step's prefix tangents are reused)
//! and elsewhere, for both mask layouts; and for a ReLU network of six inputs, whose
//! filter takes the prefix layers' products from its panels over the live units.

use crate::common;

use common::{normals, random_model};
use smcd_core::{Activation, FilterConfig, Mask, MaskSpec, SmcdFilter};

#[test]
fn cached_and_direct_jacobians_agree_with_the_model() {
    for spec in [MaskSpec::Last, MaskSpec::All, MaskSpec::Layers(vec![1])] {
        let model = random_model(3, &[2, 48, 40, 36, 2], spec.clone(), 0.5, Activation::Tanh);
        let mut f = SmcdFilter::new(model.clone(), FilterConfig::default()).unwrap();
        for t in 0..5 {
            let x = normals(t, 2);
            f.step(&x, &normals(100 + t, 2)).unwrap();
            for probe in [x.clone(), normals(200 + t, 2)] {
                let mut got = [0.0f32; 4];
                f.jacobian_into(&probe, &mut got).unwrap();
                let want = model
                    .input_jacobian(&probe, Mask::Shared(f.mmse_mask()))
                    .unwrap();
                for (g, w) in got.iter().zip(&want) {
                    assert!(
                        (g - w).abs() <= 1e-5 * (1.0 + w.abs()),
                        "{spec:?}: {got:?} vs {want:?}"
                    );
                }
            }
        }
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
        let mut f = SmcdFilter::new(model.clone(), FilterConfig::default()).unwrap();
        for t in 0..4 {
            let x = normals(t, 6);
            f.step(&x, &normals(100 + t, 3)).unwrap();
            for probe in [x.clone(), normals(200 + t, 6)] {
                let mut got = [0.0f32; 18];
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
}
