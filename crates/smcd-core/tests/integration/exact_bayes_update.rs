//! With no transitions (flip probability 0) and no resampling (τ = 0), the filter is exact
//! Bayesian inference over its fixed set of masks: weights equal the normalised product of
//! Gaussian likelihoods, the MMSE mask equals the weighted mean, and the log evidence
//! equals log Σ_i (1/N) Π_t p(z_t | m_i).

use crate::common;

use common::{naive_forward, normals, random_masks, random_model};
use smcd_core::{Activation, FilterConfig, MaskSpec, PredictMode, SigmaObs, SmcdFilter};

fn run(spec: MaskSpec, sigma: SigmaObs, seed: u64) {
    run_on(&[2, 24, 24, 3], spec, sigma, seed);
}

fn run_on(widths: &[usize], spec: MaskSpec, sigma: SigmaObs, seed: u64) {
    let model = random_model(seed, widths, spec, 0.5, Activation::Relu);
    let n_in = model.n_in();
    let (n, d, n_out) = (300, model.mask_dim(), model.n_out());
    let cfg = FilterConfig {
        n_particles: n,
        flip_prob: 0.0,
        ess_threshold: 0.0,
        sigma_obs: sigma.clone(),
        seed,
        ..Default::default()
    };
    let mut f = SmcdFilter::new(model.clone(), cfg).unwrap();
    let masks = random_masks(seed + 7, n, d, 0.5);
    f.set_masks(&masks).unwrap();
    let sig: Vec<f64> = match &sigma {
        SigmaObs::Scalar(s) => vec![*s; n_out],
        SigmaObs::PerOutput(v) => v.clone(),
    };
    let masks64: Vec<Vec<f64>> = (0..n)
        .map(|p| {
            masks[p * d..(p + 1) * d]
                .iter()
                .map(|&b| f64::from(b))
                .collect()
        })
        .collect();
    // Observations from one "true" particle plus noise.
    let mut log_lik = vec![0.0f64; n];
    for t in 0..8 {
        let x = normals(seed * 31 + t, n_in);
        let x64: Vec<f64> = x.iter().map(|&v| f64::from(v)).collect();
        let truth = naive_forward(&model, &x64, Some(&masks64[17]));
        let noise = normals(seed * 37 + t, n_out);
        let z: Vec<f32> = (0..n_out)
            .map(|o| (truth[o] + sig[o] * f64::from(noise[o])) as f32)
            .collect();
        let report = f.step(&x, &z).unwrap();
        assert!(!report.resampled);
        for p in 0..n {
            let y = naive_forward(&model, &x64, Some(&masks64[p]));
            for o in 0..n_out {
                let e = (f64::from(z[o]) - y[o]) / sig[o];
                log_lik[p] += -0.5 * e * e - sig[o].ln() - 0.5 * (2.0 * std::f64::consts::PI).ln();
            }
        }
        let max = log_lik.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let sum: f64 = log_lik.iter().map(|l| (l - max).exp()).sum();
        let want_w: Vec<f64> = log_lik.iter().map(|l| (l - max).exp() / sum).collect();
        for p in 0..n {
            let got = f.weights()[p];
            assert!(
                (got - want_w[p]).abs() <= 1e-4 * want_w[p] + 1e-12,
                "step {t} particle {p}: weight {got} vs exact {}",
                want_w[p]
            );
        }
        let want_ess = 1.0 / want_w.iter().map(|w| w * w).sum::<f64>();
        assert!((f.ess() - want_ess).abs() <= 1e-6 * want_ess);
        let want_evidence = max + sum.ln() - (n as f64).ln();
        assert!(
            (f.log_evidence() - want_evidence).abs() <= 1e-4 * (1.0 + want_evidence.abs()),
            "log evidence {} vs {want_evidence}",
            f.log_evidence()
        );
        for j in 0..d {
            let want: f64 = (0..n).map(|p| want_w[p] * masks64[p][j]).sum();
            let got = f64::from(f.mmse_mask()[j]);
            assert!((got - want).abs() <= 1e-5, "mmse[{j}] {got} vs {want}");
        }
        // The mixture prediction at this step's input is Σ w_i ŷ_i.
        let mix = f.mixture_prediction();
        for o in 0..n_out {
            let want: f64 = (0..n)
                .map(|p| want_w[p] * naive_forward(&model, &x64, Some(&masks64[p]))[o])
                .sum();
            assert!((f64::from(mix[o]) - want).abs() <= 1e-4 * (1.0 + want.abs()));
        }
        // Predicting with the MMSE mask is the network under that mask.
        let mm: Vec<f64> = f.mmse_mask().iter().map(|&v| f64::from(v)).collect();
        let y = f.predict(&x, PredictMode::Mmse).unwrap();
        let want = naive_forward(&model, &x64, Some(&mm));
        for o in 0..n_out {
            assert!((f64::from(y[o]) - want[o]).abs() <= 1e-4 * (1.0 + want[o].abs()));
        }
        let yb = f.predict(&x, PredictMode::Binarized).unwrap();
        let mb: Vec<f64> = mm.iter().map(|&v| f64::from(u8::from(v > 0.5))).collect();
        let want = naive_forward(&model, &x64, Some(&mb));
        for o in 0..n_out {
            assert!((f64::from(yb[o]) - want[o]).abs() <= 1e-4 * (1.0 + want[o].abs()));
        }
    }
    // The masks never changed.
    let mut now = vec![0u8; n * d];
    f.masks_to_bytes(&mut now).unwrap();
    assert_eq!(now, masks);
}

#[test]
fn last_layout_scalar_sigma() {
    run(MaskSpec::Last, SigmaObs::Scalar(0.5), 1);
}

#[test]
fn all_layout_per_output_sigma() {
    run(MaskSpec::All, SigmaObs::PerOutput(vec![0.3, 0.8, 1.5]), 2);
}

/// The quadruped model's shape: 49 inputs, three hidden layers, 41 outputs, masks on every
/// layer, a σ large enough that the weights stay spread over many of the fixed masks.
#[test]
fn wide_network_all_layout() {
    run_on(
        &[49, 32, 32, 32, 41],
        MaskSpec::All,
        SigmaObs::Scalar(3.0),
        3,
    );
}
