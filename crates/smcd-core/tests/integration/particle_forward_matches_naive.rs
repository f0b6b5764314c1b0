//! The particle-batch forward (shared prefix, folded weights, GEMMs, lookup tables) equals a
//! naive per-particle loop in f64, for several networks and mask layouts.

use crate::common;

use common::{naive_forward, normals, random_masks, random_model, rel_err};
use smcd_core::{Activation, FilterConfig, MaskSpec, PredictMode, SmcdFilter};

fn check(widths: &[usize], spec: MaskSpec, act: Activation, n: usize, seed: u64) {
    let model = random_model(seed, widths, spec.clone(), 0.5, act);
    let d = model.mask_dim();
    let cfg = FilterConfig {
        n_particles: n,
        ..Default::default()
    };
    let mut f = SmcdFilter::new(model.clone(), cfg).unwrap();
    let masks = random_masks(seed + 1, n, d, 0.5);
    f.set_masks(&masks).unwrap();
    let n_out = model.n_out();
    for trial in 0..3 {
        let x = normals(seed * 10 + trial, model.n_in());
        let mut got = vec![0.0f32; n * n_out];
        f.predict_particles_into(&x, &mut got).unwrap();
        let x64: Vec<f64> = x.iter().map(|&v| f64::from(v)).collect();
        let mut want = Vec::with_capacity(n * n_out);
        for p in 0..n {
            let m: Vec<f64> = masks[p * d..(p + 1) * d]
                .iter()
                .map(|&b| f64::from(b))
                .collect();
            want.extend(naive_forward(&model, &x64, Some(&m)));
        }
        let e = rel_err(&got, &want);
        assert!(
            e <= 1e-5,
            "{widths:?} {spec:?} {act:?} N={n}: relative error {e:e}"
        );
        // The mixture prediction is the weighted (here uniform) mean of the same values.
        let mix = f.predict(&x, PredictMode::Mixture).unwrap();
        for o in 0..n_out {
            let mean: f64 = (0..n).map(|p| want[p * n_out + o]).sum::<f64>() / n as f64;
            assert!((f64::from(mix[o]) - mean).abs() <= 1e-5 * (1.0 + mean.abs()));
        }
    }
}

#[test]
fn last_hidden_layer_mask_two_hidden_layers() {
    check(&[2, 64, 64, 2], MaskSpec::Last, Activation::Relu, 300, 1);
}

#[test]
fn every_hidden_layer_masked() {
    check(&[2, 64, 64, 2], MaskSpec::All, Activation::Relu, 300, 2);
}

#[test]
fn every_hidden_layer_masked_deeper_and_wide_output() {
    check(
        &[3, 40, 50, 30, 12],
        MaskSpec::All,
        Activation::Relu,
        200,
        3,
    );
}

#[test]
fn first_layer_only_masked_in_deep_network() {
    check(
        &[4, 33, 47, 29, 3],
        MaskSpec::Layers(vec![0]),
        Activation::Relu,
        150,
        4,
    );
}

#[test]
fn middle_layers_masked_with_tanh() {
    check(
        &[4, 33, 47, 29, 3],
        MaskSpec::Layers(vec![1, 2]),
        Activation::Tanh,
        150,
        5,
    );
}

#[test]
fn single_hidden_layer_with_elu_and_odd_width() {
    check(&[5, 77, 2], MaskSpec::Last, Activation::Elu, 257, 6);
}

#[test]
fn wide_mask_many_outputs() {
    check(&[2, 130, 20], MaskSpec::Last, Activation::Relu, 129, 7);
}
