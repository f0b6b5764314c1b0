//! The filter adapts: observations come from the network under a hidden "true" mask; after
//! some steps the MMSE-mask prediction error on new inputs is far below the eval-mode error
//! (a median over 15 seeds below 0.3 of it with the mask on the last hidden layer, below
//! 0.5 with masks on both). Over 99 seeds the medians are about 0.09 and 0.3, with
//! quartiles 0.03–0.18 and 0.18–0.5: single seeds vary widely, so the claim is about the
//! median, with a margin of a few standard errors of a 15-seed median.

use crate::common;

use common::{naive_forward, normals, random_model};
use smcd_core::rng::Rng;
use smcd_core::{Activation, FilterConfig, Mask, MaskSpec, PredictMode, SmcdFilter};

const STEPS: u64 = 150;

fn adapt(spec: MaskSpec, seed: u64) -> (f64, f64) {
    let model = random_model(seed, &[2, 64, 64, 2], spec, 0.5, Activation::Relu);
    let d = model.mask_dim();
    let mut rng = Rng::from_seed(seed + 1);
    let truth: Vec<f64> = (0..d)
        .map(|_| f64::from(u8::from(rng.uniform() < 0.5)))
        .collect();
    let cfg = FilterConfig {
        n_particles: 1000,
        flip_prob: 0.005,
        sigma_obs: 0.1.into(),
        seed,
        ..Default::default()
    };
    let mut f = SmcdFilter::new(model.clone(), cfg).unwrap();
    for t in 0..STEPS {
        let x = normals(seed * 1000 + t, 2);
        let x64: Vec<f64> = x.iter().map(|&v| f64::from(v)).collect();
        let y = naive_forward(&model, &x64, Some(&truth));
        let noise = normals(seed * 2000 + t, 2);
        let z: Vec<f32> = y
            .iter()
            .zip(&noise)
            .map(|(v, e)| (*v + 0.05 * f64::from(*e)) as f32)
            .collect();
        f.step(&x, &z).unwrap();
    }
    let (mut err_smcd, mut err_eval) = (0.0, 0.0);
    for t in 0..200 {
        let x = normals(seed * 3000 + t, 2);
        let x64: Vec<f64> = x.iter().map(|&v| f64::from(v)).collect();
        let y = naive_forward(&model, &x64, Some(&truth));
        let p = f.predict(&x, PredictMode::Mmse).unwrap();
        let e = model.forward(&x, 1, Mask::Eval).unwrap();
        for o in 0..2 {
            err_smcd += (f64::from(p[o]) - y[o]).powi(2);
            err_eval += (f64::from(e[o]) - y[o]).powi(2);
        }
    }
    (err_smcd / 400.0, err_eval / 400.0)
}

/// Median over 15 seeds of (SMCD error / eval-mode error): one seed's hidden mask can be
/// hard to find in 150 steps, so the claim is about the typical case.
fn median_ratio(spec: MaskSpec) -> f64 {
    let mut r: Vec<f64> = (1..=15)
        .map(|seed| {
            let (smcd, eval) = adapt(spec.clone(), seed);
            smcd / eval
        })
        .collect();
    r.sort_by(f64::total_cmp);
    eprintln!("{spec:?}: ratios {r:.3?}");
    r[7]
}

#[test]
fn mmse_prediction_beats_eval_mode_last_layout() {
    let r = median_ratio(MaskSpec::Last);
    assert!(r < 0.3, "median SMCD / eval-mode MSE {r}");
}

#[test]
fn mmse_prediction_beats_eval_mode_all_layout() {
    let r = median_ratio(MaskSpec::All);
    assert!(r < 0.5, "median SMCD / eval-mode MSE {r}");
}
