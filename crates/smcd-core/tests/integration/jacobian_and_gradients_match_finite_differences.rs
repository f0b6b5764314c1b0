//! The input Jacobian and the loss gradients equal central finite differences of a naive
//! f64 forward pass, under eval mode, real-valued and binary masks.

use crate::common;

use common::{naive_forward, normals, random_model};
use smcd_core::rng::Rng;
use smcd_core::{Activation, Gradients, Layer, Mask, MaskSpec, MaskedMlp, Workspace};

fn masks_for(model: &MaskedMlp, seed: u64) -> (Vec<f32>, Vec<f32>) {
    let mut rng = Rng::from_seed(seed);
    let d = model.mask_dim();
    let real = (0..d).map(|_| rng.uniform() as f32).collect();
    let binary = (0..d)
        .map(|_| f32::from(u8::from(rng.uniform() < 0.5)))
        .collect();
    (real, binary)
}

#[test]
fn input_jacobian_matches_central_differences() {
    for (seed, widths, spec, act) in [
        (1, vec![2, 32, 32, 2], MaskSpec::All, Activation::Relu),
        (2, vec![3, 20, 25, 4], MaskSpec::Last, Activation::Tanh),
        (3, vec![5, 16, 2], MaskSpec::Last, Activation::Elu),
        (
            4,
            vec![2, 24, 24, 24, 3],
            MaskSpec::Layers(vec![0, 2]),
            Activation::Relu,
        ),
    ] {
        let model = random_model(seed, &widths, spec, 0.5, act);
        let (real, binary) = masks_for(&model, seed + 100);
        let (n_in, n_out) = (model.n_in(), model.n_out());
        for (mi, mask) in [Mask::Eval, Mask::Shared(&real), Mask::Shared(&binary)]
            .into_iter()
            .enumerate()
        {
            let m64: Option<Vec<f64>> = match mask {
                Mask::Shared(m) => Some(m.iter().map(|&v| f64::from(v)).collect()),
                _ => None,
            };
            let m64 = m64.as_deref();
            for trial in 0..4 {
                let x = normals(seed * 100 + trial, n_in);
                let jac = model.input_jacobian(&x, mask).unwrap();
                let x64: Vec<f64> = x.iter().map(|&v| f64::from(v)).collect();
                let h = 1e-6;
                for i in 0..n_in {
                    let mut xp = x64.clone();
                    let mut xm = x64.clone();
                    xp[i] += h;
                    xm[i] -= h;
                    let fp = naive_forward(&model, &xp, m64);
                    let fm = naive_forward(&model, &xm, m64);
                    for o in 0..n_out {
                        let fd = (fp[o] - fm[o]) / (2.0 * h);
                        let an = f64::from(jac[o * n_in + i]);
                        assert!(
                            (an - fd).abs() <= 1e-4 * (1.0 + fd.abs()),
                            "{widths:?} mask#{mi} d f{o}/d x{i}: analytic {an} vs fd {fd}"
                        );
                    }
                }
            }
        }
    }
}

/// Mean squared error of the naive forward over a batch, per-sample masks optional.
fn naive_loss(
    model: &MaskedMlp,
    x: &[f64],
    y: &[f64],
    batch: usize,
    masks: &[Option<Vec<f64>>],
) -> f64 {
    let (n_in, n_out) = (model.n_in(), model.n_out());
    let mut s = 0.0;
    for b in 0..batch {
        let f = naive_forward(model, &x[b * n_in..(b + 1) * n_in], masks[b].as_deref());
        for o in 0..n_out {
            let e = f[o] - y[b * n_out + o];
            s += e * e;
        }
    }
    s / (batch * n_out) as f64
}

fn with_param(model: &MaskedMlp, l: usize, is_weight: bool, idx: usize, delta: f32) -> MaskedMlp {
    let layers: Vec<Layer> = model
        .layers()
        .iter()
        .enumerate()
        .map(|(i, layer)| {
            let mut w = layer.weight().to_vec();
            let mut b = layer.bias().to_vec();
            if i == l {
                if is_weight {
                    w[idx] += delta;
                } else {
                    b[idx] += delta;
                }
            }
            Layer::new(w, b, layer.n_out(), layer.n_in()).unwrap()
        })
        .collect();
    MaskedMlp::new(
        layers,
        model.activation(),
        model.dropout(),
        MaskSpec::Layers(model.layout().layers()),
    )
    .unwrap()
}

#[test]
fn loss_gradients_match_central_differences() {
    for (seed, widths, spec, act) in [
        (11, vec![3, 8, 6, 2], MaskSpec::All, Activation::Relu),
        (12, vec![2, 7, 5, 3], MaskSpec::Last, Activation::Tanh),
        (13, vec![4, 9, 2], MaskSpec::Last, Activation::Elu),
    ] {
        let model = random_model(seed, &widths, spec, 0.3, act);
        let batch = 5;
        let (n_in, n_out, d) = (model.n_in(), model.n_out(), model.mask_dim());
        let x = normals(seed + 1, batch * n_in);
        let y = normals(seed + 2, batch * n_out);
        let mut rng = Rng::from_seed(seed + 3);
        let per_sample: Vec<f32> = (0..batch * d)
            .map(|_| f32::from(u8::from(rng.uniform() < 0.7)))
            .collect();
        let shared: Vec<f32> = (0..d).map(|_| rng.uniform() as f32).collect();
        let x64: Vec<f64> = x.iter().map(|&v| f64::from(v)).collect();
        let y64: Vec<f64> = y.iter().map(|&v| f64::from(v)).collect();
        for (mi, mask) in [
            Mask::Eval,
            Mask::Shared(&shared),
            Mask::PerSample(&per_sample),
        ]
        .into_iter()
        .enumerate()
        {
            let masks64: Vec<Option<Vec<f64>>> = (0..batch)
                .map(|b| match mask {
                    Mask::Eval => None,
                    Mask::Shared(m) => Some(m.iter().map(|&v| f64::from(v)).collect()),
                    Mask::PerSample(m) => Some(
                        m[b * d..(b + 1) * d]
                            .iter()
                            .map(|&v| f64::from(v))
                            .collect(),
                    ),
                })
                .collect();
            let mut grads = Gradients::zeros_like(&model);
            let mut ws = Workspace::default();
            let loss = model
                .loss_and_grad(&x, &y, batch, mask, &mut grads, &mut ws)
                .unwrap();
            let base = naive_loss(&model, &x64, &y64, batch, &masks64);
            assert!(
                (f64::from(loss) - base).abs() <= 1e-5 * (1.0 + base),
                "loss {loss} vs {base}"
            );
            // Central differences in f32 parameters, f64 loss; the step actually taken is used.
            let h = 1e-5f32;
            for l in 0..model.layers().len() {
                let layer = &model.layers()[l];
                for (is_weight, count) in
                    [(true, layer.weight().len()), (false, layer.bias().len())]
                {
                    for idx in 0..count {
                        let mp = with_param(&model, l, is_weight, idx, h);
                        let mm = with_param(&model, l, is_weight, idx, -h);
                        // The actual perturbation after f32 rounding.
                        let (vp, vm) = if is_weight {
                            (mp.layers()[l].weight()[idx], mm.layers()[l].weight()[idx])
                        } else {
                            (mp.layers()[l].bias()[idx], mm.layers()[l].bias()[idx])
                        };
                        let fd = (naive_loss(&mp, &x64, &y64, batch, &masks64)
                            - naive_loss(&mm, &x64, &y64, batch, &masks64))
                            / f64::from(vp - vm);
                        let an = f64::from(if is_weight {
                            grads.weights[l][idx]
                        } else {
                            grads.biases[l][idx]
                        });
                        assert!(
                            (an - fd).abs() <= 2e-3 * (1.0 + fd.abs()),
                            "{widths:?} mask#{mi} layer {l} {} {idx}: analytic {an} vs fd {fd}",
                            if is_weight { "weight" } else { "bias" }
                        );
                    }
                }
            }
        }
    }
}

#[test]
fn batch_forward_matches_naive_for_every_mask_kind() {
    let model = random_model(21, &[3, 17, 19, 4], MaskSpec::All, 0.5, Activation::Relu);
    let (n_in, n_out, d) = (model.n_in(), model.n_out(), model.mask_dim());
    let batch = 9;
    let x = normals(22, batch * n_in);
    let mut rng = Rng::from_seed(23);
    let per: Vec<f32> = (0..batch * d).map(|_| rng.uniform() as f32).collect();
    for b in 0..batch {
        let xb: Vec<f64> = x[b * n_in..(b + 1) * n_in]
            .iter()
            .map(|&v| f64::from(v))
            .collect();
        let m: Vec<f64> = per[b * d..(b + 1) * d]
            .iter()
            .map(|&v| f64::from(v))
            .collect();
        let want_eval = naive_forward(&model, &xb, None);
        let want_mask = naive_forward(&model, &xb, Some(&m));
        let got_eval = model
            .forward(&x[b * n_in..(b + 1) * n_in], 1, Mask::Eval)
            .unwrap();
        let got_per = model.forward(&x, batch, Mask::PerSample(&per)).unwrap();
        for o in 0..n_out {
            assert!(
                (f64::from(got_eval[o]) - want_eval[o]).abs() < 1e-5 * (1.0 + want_eval[o].abs())
            );
            let g = f64::from(got_per[b * n_out + o]);
            assert!((g - want_mask[o]).abs() < 1e-5 * (1.0 + want_mask[o].abs()));
        }
    }
    // Eval mode equals the mask 1 - p everywhere.
    let half = vec![0.5f32; d];
    assert_eq!(
        model.forward(&x, batch, Mask::Eval).unwrap(),
        model.forward(&x, batch, Mask::Shared(&half)).unwrap()
    );
}
