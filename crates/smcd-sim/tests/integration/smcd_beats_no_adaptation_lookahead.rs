//! On held-out arms, SMCD adaptation of a small multi-task model (M+S) predicts the next
//! steps better than the same model without adaptation (M+N) after a 20-step burn-in, and
//! better than itself before any observation (at test scale).

use crate::common;

use std::sync::Arc;

use smcd_core::FilterConfig;
use smcd_sim::experiments::{LookaheadConfig, lookahead_grid};
use smcd_sim::methods::{
    Adaptation, AdaptationConfig, ArmMethod, ArmMethodFactory, LearnedMethod, Models, Training,
};
use smcd_sim::no_progress;

#[test]
fn smcd_beats_no_adaptation_on_heldout_arms() {
    let m = Arc::new(common::trained_model(
        128,
        100,
        30,
        10,
        Default::default(),
        4,
    ));
    let filter = FilterConfig {
        n_particles: 200,
        flip_prob: 0.01,
        sigma_obs: 0.05.into(),
        ..Default::default()
    };
    let factory = ArmMethodFactory {
        models: Models {
            multitask: Some(m),
            ..Default::default()
        },
        adaptation: AdaptationConfig {
            filter,
            ..Default::default()
        },
        ..Default::default()
    };
    let methods = [Adaptation::Smcd, Adaptation::None]
        .map(|a| ArmMethod::Learned(LearnedMethod::new(Training::Multitask, a)));
    let config = LookaheadConfig {
        n_tasks: 100,
        burn_in_steps: vec![0, 20],
        lookahead_steps: vec![20],
        seed: 9,
        ..Default::default()
    };
    let r = lookahead_grid(&methods, &factory, &config, &no_progress).unwrap();
    let smcd = r.cell("M+S", 20, 20).unwrap().mse;
    let none = r.cell("M+N", 20, 20).unwrap().mse;
    let prior = r.cell("M+S", 0, 20).unwrap().mse;
    eprintln!("MSE (BS 20, LS 20): M+S {smcd:.4}, M+N {none:.4}; M+S before burn-in {prior:.4}");
    assert!(smcd < 0.9 * none, "M+S {smcd} vs M+N {none}");
    assert!(
        smcd < 0.9 * prior,
        "M+S after burn-in {smcd} vs before {prior}"
    );
    // Before any observation SMCD's MMSE mask is close to the eval-mode mask.
    let none0 = r.cell("M+N", 0, 20).unwrap().mse;
    assert!((prior - none0).abs() < 0.1 * none0, "{prior} vs {none0}");
}
