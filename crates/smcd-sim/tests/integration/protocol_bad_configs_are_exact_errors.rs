//! Bad settings of the drone protocols and the two-link A.5 study are rejected before any
//! work, each with the exact error naming the setting.

use std::sync::Arc;

use smcd_core::{Error, FilterConfig};
use smcd_sim::drone::{
    BehaviourConfig, DatasetConfig, DroneDataset, DroneLookaheadConfig, DroneMethodFactory,
    DroneModels, DroneStudyConfig, InputScaling, InterpretConfig, SelectionConfig,
    default_adaptation, drone_interpret, drone_lookahead,
};
use smcd_sim::link_masks::{LinkMaskConfig, link_mask_top_k, link_masks};
use smcd_sim::methods::{LearnedMethod, Training};

fn msg<T: std::fmt::Debug>(r: Result<T, Error>) -> String {
    r.unwrap_err().to_string()
}

#[test]
fn lookahead_grid() {
    let bad = |b: Vec<f64>, h: Vec<f64>| {
        msg(DroneLookaheadConfig {
            burn_in_ratios: b,
            horizon_ratios: h,
            seed: 0,
        }
        .validate())
    };
    assert_eq!(
        bad(vec![], vec![0.1]),
        "invalid argument lookahead.burn_in_ratios: needs at least one entry, each in [0, 1), got []"
    );
    assert_eq!(
        bad(vec![0.1, 1.0], vec![0.1]),
        "invalid argument lookahead.burn_in_ratios: needs at least one entry, each in [0, 1), got [0.1, 1.0]"
    );
    assert_eq!(
        bad(vec![f64::NAN], vec![0.1]),
        "invalid argument lookahead.burn_in_ratios: needs at least one entry, each in [0, 1), got [NaN]"
    );
    assert_eq!(
        bad(vec![0.1], vec![0.0]),
        "invalid argument lookahead.horizon_ratios: needs at least one entry, each in (0, 1], got [0.0]"
    );
    assert_eq!(
        bad(vec![0.1], vec![]),
        "invalid argument lookahead.horizon_ratios: needs at least one entry, each in (0, 1], got []"
    );
    assert_eq!(
        bad(vec![0.2, 0.6], vec![0.5, 0.1]),
        "invalid argument lookahead.horizon_ratios: the largest burn-in ratio (0.6) plus the largest horizon ratio (0.5) exceed 1"
    );
    DroneLookaheadConfig {
        burn_in_ratios: vec![0.0, 0.5],
        horizon_ratios: vec![0.5],
        seed: 0,
    }
    .validate()
    .unwrap();
}

#[test]
fn interpret() {
    let bad = |burn_in_ratios: Vec<f64>, k| {
        msg(InterpretConfig {
            burn_in_ratios,
            k,
            ..Default::default()
        }
        .validate())
    };
    assert_eq!(
        bad(vec![0.0, 0.5], 5),
        "invalid argument interpret.burn_in_ratios: needs at least one entry, each in (0, 1], got [0.0, 0.5]"
    );
    assert_eq!(
        bad(vec![1.5], 5),
        "invalid argument interpret.burn_in_ratios: needs at least one entry, each in (0, 1], got [1.5]"
    );
    assert_eq!(
        bad(vec![1.0], 0),
        "invalid argument interpret.k: must be at least 1"
    );
}

#[test]
fn behaviour_models() {
    let bad = |f: &dyn Fn(&mut BehaviourConfig)| {
        let mut c = BehaviourConfig::default();
        f(&mut c);
        msg(c.validate())
    };
    assert_eq!(
        bad(&|c| c.hidden_widths = vec![]),
        "invalid argument hidden_widths: needs at least one layer, each >= 1, got []"
    );
    assert_eq!(
        bad(&|c| c.hidden_widths = vec![64, 0]),
        "invalid argument hidden_widths: needs at least one layer, each >= 1, got [64, 0]"
    );
    assert_eq!(
        bad(&|c| c.dropout = 1.0),
        "dropout rate must lie in [0, 1), got 1"
    );
    assert_eq!(
        bad(&|c| c.multitask.epochs = 0),
        "invalid argument multitask.epochs: must be at least 1"
    );
    assert_eq!(
        bad(&|c| c.reptile.batch_size = 0),
        "invalid argument reptile.batch_size: must be at least 1"
    );
    assert_eq!(
        bad(&|c| c.reptile.inner_epochs = 0),
        "invalid argument reptile.inner_epochs: must be at least 1"
    );
    assert_eq!(
        bad(&|c| c.multitask.lr = f32::NAN),
        "invalid argument multitask.lr: must be finite and > 0, got NaN"
    );
    assert_eq!(
        bad(&|c| c.reptile.inner_lr = 0.0),
        "invalid argument reptile.inner_lr: must be finite and > 0, got 0"
    );
    assert_eq!(
        bad(&|c| c.reptile.outer_lr_start = 2.0),
        "invalid argument reptile.outer_lr_start: must lie in [0, 1], got 2"
    );
    BehaviourConfig::paper().validate().unwrap();
}

#[test]
fn selection() {
    let bad = |f: &dyn Fn(&mut SelectionConfig)| {
        let mut c = SelectionConfig::default();
        f(&mut c);
        msg(c.validate())
    };
    assert_eq!(
        bad(&|c| c.n_particles = vec![100, 0]),
        "invalid argument selection.n_particles: needs at least one entry, each >= 1, got [100, 0]"
    );
    assert_eq!(
        bad(&|c| c.flip_probs = vec![1.5]),
        "invalid argument selection.flip_probs: needs at least one entry, each in [0, 1], got [1.5]"
    );
    assert_eq!(
        bad(&|c| c.sigma_obs = vec![0.1, -0.1]),
        "invalid argument selection.sigma_obs: needs at least one entry, each finite and > 0, got [0.1, -0.1]"
    );
    assert_eq!(
        bad(&|c| c.gd_lrs = vec![]),
        "invalid argument selection.gd_lrs: needs at least one entry, each finite and > 0, got []"
    );
    assert_eq!(
        bad(&|c| c.base.gd.window = 0),
        "invalid argument selection.base.gd.window: must be at least 1"
    );
    assert_eq!(
        bad(&|c| c.base.filter.ess_threshold = 2.0),
        "ess_threshold must lie in [0, 1], got 2"
    );
    SelectionConfig::paper().validate().unwrap();
}

#[test]
fn the_study_reports_its_first_bad_part() {
    DroneStudyConfig::default().validate().unwrap();
    DroneStudyConfig::paper().validate().unwrap();
    let mut c = DroneStudyConfig::default();
    c.interpret.k = 0;
    assert_eq!(
        msg(c.validate()),
        "invalid argument interpret.k: must be at least 1"
    );
    c.lookahead.horizon_ratios = vec![0.9];
    assert_eq!(
        msg(c.validate()),
        "invalid argument lookahead.horizon_ratios: the largest burn-in ratio (0.5) plus the largest horizon ratio (0.9) exceed 1"
    );
    c.dataset.n_known_operators = 0;
    assert_eq!(
        msg(c.validate()),
        "invalid argument n_known_operators: must be at least 1"
    );
}

/// Untrained networks behind an identity scaling: enough for the protocols' checks.
fn untrained() -> DroneModels {
    let net = Arc::new(BehaviourConfig::default().init().unwrap());
    DroneModels {
        multitask: Arc::clone(&net),
        reptile: net,
        scaling: Arc::new(InputScaling {
            mean: vec![0.0; 16],
            std: vec![1.0; 16],
        }),
    }
}

#[test]
fn protocols_check_methods_data_and_filters() {
    let data = DroneDataset::generate(
        &DatasetConfig {
            n_known_operators: 2,
            n_unknown_operators: 0,
            train_per_operator: 1,
            heldout_per_operator: 1,
            ..Default::default()
        },
        &|_, _| {},
    )
    .unwrap();
    let models = untrained();
    let grid = DroneLookaheadConfig::default();
    let factory = DroneMethodFactory::new(&models, default_adaptation());
    assert_eq!(
        msg(drone_lookahead(&[], &factory, &data, &grid, &|_, _| {})),
        "invalid argument methods: needs at least one method"
    );
    let methods = LearnedMethod::lookahead_methods(&Training::ALL);
    assert_eq!(
        msg(drone_lookahead(
            &methods,
            &factory,
            &data,
            &grid,
            &|_, _| {}
        )),
        "invalid argument data: the dataset has no unknown trajectories"
    );
    assert_eq!(
        msg(drone_interpret(
            &models,
            &FilterConfig::default(),
            &data,
            &InterpretConfig::default(),
            &|_, _| {}
        )),
        "invalid argument data: the dataset has no unknown trajectories"
    );
    // Settings an adapter cannot be built with fail the protocol with its error (the
    // drone's methods are the registry's: the broken part is the settings).
    let mut bad_gd = default_adaptation();
    bad_gd.gd.window = 0;
    let broken = DroneMethodFactory::new(&models, bad_gd);
    let full = DroneDataset::generate(
        &DatasetConfig {
            n_known_operators: 2,
            n_unknown_operators: 1,
            train_per_operator: 1,
            heldout_per_operator: 1,
            unknown_per_operator: 1,
            ..Default::default()
        },
        &|_, _| {},
    )
    .unwrap();
    assert_eq!(
        msg(drone_lookahead(&methods, &broken, &full, &grid, &|_, _| {})),
        "invalid argument window: must be at least 1"
    );
    let zero_sigma = FilterConfig {
        sigma_obs: 0.0.into(),
        ..FilterConfig::default()
    };
    assert_eq!(
        msg(drone_interpret(
            &models,
            &zero_sigma,
            &full,
            &InterpretConfig::default(),
            &|_, _| {}
        )),
        "sigma_obs must be finite and > 0, got 0"
    );
}

#[test]
fn link_masks_config_and_models() {
    let bad = |f: &dyn Fn(&mut LinkMaskConfig)| {
        let mut c = LinkMaskConfig::default();
        f(&mut c);
        msg(c.validate())
    };
    assert_eq!(
        bad(&|c| c.latent_widths = vec![]),
        "invalid argument latent_widths: needs at least one entry, each >= 1, got []"
    );
    assert_eq!(
        bad(&|c| c.depth = 0),
        "invalid argument depth: must be at least 1"
    );
    assert_eq!(
        bad(&|c| c.n_arms = 1),
        "invalid argument n_arms: needs at least 2 arms (each needs a neighbour), got 1"
    );
    assert_eq!(
        bad(&|c| c.burn_in_steps = 0),
        "invalid argument burn_in_steps: must be at least 1"
    );
    assert_eq!(
        bad(&|c| c.ks = vec![1, 0]),
        "invalid argument ks: needs at least one entry, each >= 1, got [1, 0]"
    );
    assert_eq!(
        bad(&|c| c.training.epochs = 0),
        "invalid argument training: epochs and batch_size must be at least 1, got 0 and 64"
    );
    assert_eq!(
        bad(&|c| c.obs_noise_std_m = -1.0),
        "invalid argument obs_noise_std_m: must be finite and >= 0, got -1"
    );
    LinkMaskConfig::paper().validate().unwrap();
    let c = LinkMaskConfig::default();
    assert_eq!(
        msg(link_mask_top_k(&[], &c, &|_, _| {})),
        "invalid argument models: needs at least one network"
    );
    let drone_net = Arc::new(BehaviourConfig::default().init().unwrap());
    assert_eq!(
        msg(link_masks(&drone_net, &c, &|_, _| {})),
        "shape mismatch for network widths (two-link arm: 2 in, 2 out): expected [2, 2], got [16, 4]"
    );
}
