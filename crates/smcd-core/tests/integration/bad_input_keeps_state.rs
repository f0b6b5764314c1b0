//! Every bad input returns its own error variant and leaves the filter exactly as it was.

use crate::common;

use common::random_model;
use smcd_core::{
    Activation, Error, FilterConfig, Layer, MaskSpec, MaskedMlp, SigmaObs, SmcdFilter,
};

#[derive(PartialEq, Debug)]
struct State {
    masks: Vec<u64>,
    log_w: Vec<u64>,
    mmse: Vec<u32>,
    ess: u64,
    evidence: u64,
    steps: u64,
}

fn state(f: &SmcdFilter) -> State {
    State {
        masks: (0..f.n_particles())
            .flat_map(|p| f.mask_words(p).to_vec())
            .collect(),
        log_w: f.log_weights().iter().map(|v| v.to_bits()).collect(),
        mmse: f.mmse_mask().iter().map(|v| v.to_bits()).collect(),
        ess: f.ess().to_bits(),
        evidence: f.log_evidence().to_bits(),
        steps: f.steps(),
    }
}

fn filter() -> SmcdFilter {
    let model = random_model(1, &[2, 16, 16, 2], MaskSpec::All, 0.5, Activation::Relu);
    let mut f = SmcdFilter::new(model, FilterConfig::default()).unwrap();
    for t in 0..5 {
        let x = [t as f32 * 0.1, 0.5];
        f.step(&x, &[0.2, -0.1]).unwrap();
    }
    f
}

#[test]
fn bad_observations_and_inputs() {
    let mut f = filter();
    let before = state(&f);
    let e = f.step(&[0.1, 0.2], &[f32::NAN, 0.0]).unwrap_err();
    assert!(
        matches!(
            e,
            Error::NonFinite {
                what: "observation",
                index: 0,
                ..
            }
        ),
        "{e}"
    );
    let e = f.step(&[0.1, 0.2], &[0.0, f32::INFINITY]).unwrap_err();
    assert!(
        matches!(
            e,
            Error::NonFinite {
                what: "observation",
                index: 1,
                ..
            }
        ),
        "{e}"
    );
    let e = f.step(&[f32::NEG_INFINITY, 0.2], &[0.0, 0.0]).unwrap_err();
    assert!(
        matches!(
            e,
            Error::NonFinite {
                what: "input",
                index: 0,
                ..
            }
        ),
        "{e}"
    );
    let e = f.step(&[0.1, 0.2, 0.3], &[0.0, 0.0]).unwrap_err();
    match &e {
        Error::ShapeMismatch {
            what,
            expected,
            got,
        } => {
            assert_eq!(
                (what.as_str(), expected.as_str(), got.as_str()),
                ("input length (n_in)", "2", "3")
            );
        }
        other => panic!("wrong error {other}"),
    }
    let e = f.step(&[0.1, 0.2], &[0.0]).unwrap_err();
    assert!(
        matches!(e, Error::ShapeMismatch { ref what, .. } if what == "observation length (n_out)"),
        "{e}"
    );
    assert_eq!(
        e.to_string(),
        "shape mismatch for observation length (n_out): expected 2, got 1"
    );
    let e = f.set_masks(&[1u8; 7]).unwrap_err();
    assert!(matches!(e, Error::ShapeMismatch { .. }), "{e}");
    let e = f.set_sigma_obs(SigmaObs::Scalar(0.0)).unwrap_err();
    assert!(
        matches!(e, Error::InvalidSigma { value } if value == 0.0),
        "{e}"
    );
    let e = f.set_sigma_obs(SigmaObs::Scalar(f64::NAN)).unwrap_err();
    assert!(matches!(e, Error::InvalidSigma { .. }), "{e}");
    let e = f.set_sigma_obs(SigmaObs::PerOutput(vec![1.0])).unwrap_err();
    assert!(matches!(e, Error::ShapeMismatch { .. }), "{e}");
    let e = f.set_flip_prob(1.5).unwrap_err();
    assert!(
        matches!(e, Error::InvalidFlipProb { value } if value == 1.5),
        "{e}"
    );
    let e = f.predict(&[0.1], Default::default()).unwrap_err();
    assert!(matches!(e, Error::ShapeMismatch { .. }), "{e}");
    assert_eq!(state(&f), before);
    assert_eq!(f.config().sigma_obs, SigmaObs::Scalar(0.05));
    assert_eq!(f.config().flip_prob, 0.01);
    // And the filter still works afterwards, exactly as an untouched twin.
    let mut twin = filter();
    let a = f.step(&[0.3, 0.1], &[0.0, 0.1]).unwrap();
    let b = twin.step(&[0.3, 0.1], &[0.0, 0.1]).unwrap();
    assert_eq!(a, b);
    assert_eq!(state(&f), state(&twin));
}

#[test]
fn bad_configurations() {
    let model = random_model(1, &[2, 8, 2], MaskSpec::Last, 0.5, Activation::Relu);
    let mk = |c: FilterConfig| SmcdFilter::new(model.clone(), c).unwrap_err();
    let base = FilterConfig::default();
    assert!(matches!(
        mk(FilterConfig {
            n_particles: 0,
            ..base.clone()
        }),
        Error::ZeroParticles
    ));
    assert!(matches!(
        mk(FilterConfig { sigma_obs: SigmaObs::Scalar(-1.0), ..base.clone() }),
        Error::InvalidSigma { value } if value == -1.0
    ));
    assert!(matches!(
        mk(FilterConfig {
            flip_prob: -0.1,
            ..base.clone()
        }),
        Error::InvalidFlipProb { .. }
    ));
    assert!(matches!(
        mk(FilterConfig {
            flip_prob: f64::NAN,
            ..base.clone()
        }),
        Error::InvalidFlipProb { .. }
    ));
    assert!(matches!(
        mk(FilterConfig {
            ess_threshold: 1.5,
            ..base.clone()
        }),
        Error::InvalidEssThreshold { .. }
    ));
    let no_mask = random_model(
        1,
        &[2, 8, 2],
        MaskSpec::Layers(vec![]),
        0.5,
        Activation::Relu,
    );
    assert!(matches!(
        SmcdFilter::new(no_mask, base).unwrap_err(),
        Error::EmptyMaskLayout
    ));
}

#[test]
fn every_likelihood_non_finite_is_rejected() {
    // A network whose output overflows to infinity: every particle's likelihood is NaN.
    let big = vec![3.0e38f32; 8];
    let layers = vec![
        Layer::new(vec![1.0; 8], vec![0.0; 4], 4, 2).unwrap(),
        Layer::new(big, vec![0.0; 2], 2, 4).unwrap(),
    ];
    let model = MaskedMlp::new(layers, Activation::Relu, 0.5, MaskSpec::Last).unwrap();
    let cfg = FilterConfig {
        init: smcd_core::MaskInit::AllOnes,
        ..Default::default()
    };
    let mut f = SmcdFilter::new(model, cfg).unwrap();
    let before = state(&f);
    let e = f.step(&[10.0, 10.0], &[0.0, 0.0]).unwrap_err();
    assert!(matches!(e, Error::AllLikelihoodsNonFinite), "{e}");
    assert_eq!(state(&f), before);
}

#[test]
fn far_off_observation_still_gives_valid_weights() {
    // Every likelihood underflows in linear space (log-lik ~ -1e12); log-space
    // normalisation still gives weights that sum to one.
    let mut f = filter();
    let r = f.step(&[0.1, 0.2], &[1.0e5, -1.0e5]).unwrap();
    assert!(r.max_log_likelihood < -1e9);
    let s: f64 = f.weights().iter().sum();
    assert!((s - 1.0).abs() < 1e-9);
    assert!(f.weights().iter().all(|w| w.is_finite() && *w >= 0.0));
    assert!(r.ess >= 1.0 && r.ess.is_finite());
    assert!(f.log_evidence().is_finite());
}
