//! Bad settings of the crippled-leg experiment and of the tuning are exact errors, and the
//! tuning chooses the candidates its criteria name.

use crate::common;

use smcd_core::{Error, SigmaObs};
use smcd_sim::ant::experiment::{TUNE_FLIPS, TUNE_LRS, TUNE_SIGMAS};
use smcd_sim::ant::{Leg, PlannerKind, run_experiment, tune_on_holdout};
use smcd_sim::methods::Adaptation;

#[test]
fn bad_configs_name_the_setting() {
    let (model, data) = common::tiny_ant_model();
    let mut config = common::tiny_ant_experiment();
    config.planners.push(PlannerKind::Random);
    match run_experiment(&model, &config, &|_, _| {}) {
        Err(Error::InvalidArgument {
            name: "planners",
            reason,
        }) => {
            assert!(reason.contains("random planner reads no model"), "{reason}")
        }
        other => panic!("{other:?}"),
    }
    let mut config = common::tiny_ant_experiment();
    config.steps = 0;
    let err = run_experiment(&model, &config, &|_, _| {}).unwrap_err();
    assert_eq!(
        err.to_string(),
        "invalid argument episodes: episodes, steps and horizon must be at least 1, got 2, 0 and 3"
    );
    let wrong = std::sync::Arc::new(
        smcd_core::train::init_mlp(
            &[49, 8, 40],
            smcd_core::Activation::Relu,
            0.5,
            smcd_core::MaskSpec::Last,
            0,
        )
        .unwrap(),
    );
    match run_experiment(&wrong, &common::tiny_ant_experiment(), &|_, _| {}) {
        Err(Error::ShapeMismatch { expected, got, .. }) => {
            assert_eq!((expected.as_str(), got.as_str()), ("[49, 41]", "[49, 40]"))
        }
        other => panic!("{other:?}"),
    }
    for (legs, got) in [
        (vec![], "[]"),
        (vec![Leg::BackLeft, Leg::BackLeft], "[2, 2]"),
    ] {
        let mut config = common::tiny_ant_experiment();
        config.crippled_legs = legs;
        let err = run_experiment(&model, &config, &|_, _| {}).unwrap_err();
        assert_eq!(
            err.to_string(),
            format!("invalid argument crippled_legs: needs one or more distinct legs, got {got}")
        );
    }
    let base = common::tiny_ant_experiment().adaptation;
    let err = tune_on_holdout(&model, &data, 9, &base, &|_, _| {}).unwrap_err();
    assert_eq!(
        err.to_string(),
        "invalid argument episodes: must lie in 1..=8 (the data's episodes in its base setting), got 9"
    );
}

#[test]
fn tuning_picks_least_error_filter_and_gd() {
    let (model, data) = common::tiny_ant_model();
    let base = common::tiny_ant_experiment().adaptation;
    let report = tune_on_holdout(&model, &data, 1, &base, &|_, _| {}).unwrap();
    assert_eq!(report.transitions, 50);
    assert_eq!(
        report.rows.len(),
        1 + TUNE_SIGMAS.len() * TUNE_FLIPS.len() + TUNE_LRS.len()
    );
    assert_eq!(report.rows[0].adaptation, Adaptation::None);
    let smcd: Vec<_> = report
        .rows
        .iter()
        .filter(|r| r.adaptation == Adaptation::Smcd)
        .collect();
    let gd: Vec<_> = report
        .rows
        .iter()
        .filter(|r| r.adaptation == Adaptation::Gd)
        .collect();
    assert!(report.rows.iter().all(|r| r.mse_standardized.is_finite()));
    assert!(
        smcd.iter()
            .all(|r| r.log_evidence_per_step.unwrap().is_finite())
    );
    let best = smcd
        .iter()
        .min_by(|a, b| a.mse_standardized.total_cmp(&b.mse_standardized))
        .unwrap();
    assert_eq!(
        report.chosen.filter.sigma_obs,
        SigmaObs::Scalar(best.sigma_obs.unwrap())
    );
    assert_eq!(report.chosen.filter.flip_prob, best.flip_prob.unwrap());
    let best = gd
        .iter()
        .min_by(|a, b| a.mse_standardized.total_cmp(&b.mse_standardized))
        .unwrap();
    assert_eq!(report.chosen.gd.lr, best.lr.unwrap());
    // Everything else is the base's.
    assert_eq!(report.chosen.filter.n_particles, base.filter.n_particles);
    assert_eq!(report.chosen.gd.steps, base.gd.steps);
    // The reference: the eval-mode model's own one-step error on the held-out episode.
    let mut sq = 0.0f64;
    let out_std = model.standardization().unwrap().out_std().to_vec();
    for i in (0..data.len()).filter(|&i| data.episodes()[i] == 7) {
        let (obs, action, z) = data.transition(i);
        let x: Vec<f32> = obs.iter().chain(action).copied().collect();
        let y = model.forward(&x, 1, smcd_core::Mask::Eval).unwrap();
        for j in 0..z.len() {
            let d = f64::from(y[j] - z[j]) / f64::from(out_std[j]);
            sq += d * d;
        }
    }
    let mse = sq / (50.0 * 41.0);
    assert!(
        (report.rows[0].mse_standardized - mse).abs() < 1e-9 * mse.max(1.0),
        "{} vs {mse}",
        report.rows[0].mse_standardized
    );
}

/// On a multi-task collection the tuning reads only the intact robot's episodes: with the
/// cycle `none, 0` over 8 episodes, the last intact episode is episode 6 (50 rows), and
/// asking for more intact episodes than the 4 there are names that count.
#[test]
fn tuning_on_multitask_data_reads_the_intact_episodes() {
    use smcd_sim::ant::{CollectConfig, collect};
    let (model, _) = common::tiny_ant_model();
    let data = collect(
        &CollectConfig {
            episodes: 8,
            steps_per_episode: 50,
            cripple_cycle: vec![None, Some(Leg::FrontLeft)],
            ..Default::default()
        },
        &|_, _| {},
    )
    .unwrap();
    let base = common::tiny_ant_experiment().adaptation;
    let one = tune_on_holdout(&model, &data, 1, &base, &|_, _| {}).unwrap();
    assert_eq!(one.transitions, 50);
    // The same scores as the intact episode 6 alone would give: a collection of the
    // first 7 episodes with the same cycle, whose last intact episode is also 6.
    let seven = collect(
        &CollectConfig {
            episodes: 7,
            ..data.config().clone()
        },
        &|_, _| {},
    )
    .unwrap();
    let same = tune_on_holdout(&model, &seven, 1, &base, &|_, _| {}).unwrap();
    assert_eq!(one.rows, same.rows);
    let err = tune_on_holdout(&model, &data, 5, &base, &|_, _| {}).unwrap_err();
    assert_eq!(
        err.to_string(),
        "invalid argument episodes: must lie in 1..=4 (the data's episodes in its base setting), got 5"
    );
}
