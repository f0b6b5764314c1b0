//! Out-of-range planner settings, bad bounds and mismatched objectives are the exact
//! errors naming the quantity; a failed call leaves the planner as it was.

use crate::common;

use common::random_model;
use smcd_core::plan::{
    ActionBounds, CemConfig, FnObjective, LinearDeltaReward, Method, ModelRollout, MppiConfig,
    PlanScratch, Planner, ShootingConfig,
};
use smcd_core::{Activation, Error, Mask, MaskSpec};

fn bounds() -> ActionBounds {
    ActionBounds::symmetric(2, 1.0).unwrap()
}

fn error_of(method: Method) -> String {
    Planner::new(method, 5, bounds(), 0)
        .unwrap_err()
        .to_string()
}

fn setting(name: &str, value: &str, expected: &str) -> String {
    format!("planner setting {name} = {value} is out of range: expected {expected}")
}

#[test]
fn cem_settings_out_of_range() {
    let cem = |f: fn(&mut CemConfig)| {
        let mut c = CemConfig::default();
        f(&mut c);
        error_of(Method::Cem(c))
    };
    assert_eq!(
        cem(|c| c.population = 1),
        setting("cem.population", "1", "≥ 2")
    );
    assert_eq!(
        cem(|c| c.elites = 1),
        setting("cem.elites", "1", "2 ..= population (200)")
    );
    assert_eq!(
        cem(|c| c.elites = 201),
        setting("cem.elites", "201", "2 ..= population (200)")
    );
    assert_eq!(
        cem(|c| c.iterations = 0),
        setting("cem.iterations", "0", "≥ 1")
    );
    assert_eq!(cem(|c| c.alpha = 1.0), setting("cem.alpha", "1", "[0, 1)"));
    assert_eq!(
        cem(|c| c.alpha = -0.5),
        setting("cem.alpha", "-0.5", "[0, 1)")
    );
    assert_eq!(
        cem(|c| c.alpha = f32::NAN),
        setting("cem.alpha", "NaN", "[0, 1)")
    );
    assert_eq!(
        cem(|c| c.initial_var = 0.0),
        setting("cem.initial_var", "0", "finite and > 0")
    );
    assert_eq!(
        cem(|c| c.initial_var = f32::INFINITY),
        setting("cem.initial_var", "inf", "finite and > 0")
    );
    let err = Planner::new(
        Method::Cem(CemConfig {
            elites: 0,
            ..Default::default()
        }),
        5,
        bounds(),
        0,
    )
    .unwrap_err();
    assert!(matches!(
        err,
        Error::InvalidPlannerSetting { name: "cem.elites", value, .. } if value == 0.0
    ));
}

#[test]
fn mppi_settings_out_of_range() {
    let mppi = |f: fn(&mut MppiConfig)| {
        let mut c = MppiConfig::default();
        f(&mut c);
        error_of(Method::Mppi(c))
    };
    assert_eq!(
        mppi(|c| c.population = 0),
        setting("mppi.population", "0", "≥ 1")
    );
    assert_eq!(
        mppi(|c| c.iterations = 0),
        setting("mppi.iterations", "0", "≥ 1")
    );
    assert_eq!(
        mppi(|c| c.gamma = -1.0),
        setting("mppi.gamma", "-1", "finite and ≥ 0")
    );
    assert_eq!(
        mppi(|c| c.sigma = 0.0),
        setting("mppi.sigma", "0", "finite and > 0")
    );
    assert_eq!(mppi(|c| c.beta = 0.0), setting("mppi.beta", "0", "(0, 1]"));
    assert_eq!(
        mppi(|c| c.beta = 1.5),
        setting("mppi.beta", "1.5", "(0, 1]")
    );
}

#[test]
fn shooting_horizon_and_chunk_out_of_range() {
    assert_eq!(
        error_of(Method::RandomShooting(ShootingConfig { population: 0 })),
        setting("rs.population", "0", "≥ 1")
    );
    assert_eq!(
        Planner::new(Method::cem(), 0, bounds(), 0)
            .unwrap_err()
            .to_string(),
        setting("horizon", "0", "≥ 1")
    );
    assert_eq!(
        Planner::new(Method::cem(), 3, bounds(), 0)
            .unwrap()
            .with_chunk_size(0)
            .unwrap_err()
            .to_string(),
        setting("chunk_size", "0", "≥ 1")
    );
}

#[test]
fn bad_bounds_and_names() {
    let e = ActionBounds::new(vec![-1.0, 1.0], vec![1.0, 1.0]).unwrap_err();
    assert_eq!(
        e.to_string(),
        "invalid argument bounds: lower[1] = 1 must be below upper[1] = 1"
    );
    let e = ActionBounds::new(vec![-1.0, 0.0], vec![1.0]).unwrap_err();
    assert_eq!(
        e.to_string(),
        "shape mismatch for upper bound length (action dimension): expected 2, got 1"
    );
    let e = ActionBounds::new(vec![], vec![]).unwrap_err();
    assert_eq!(
        e.to_string(),
        "shape mismatch for action dimension: expected > 0, got 0"
    );
    let e = ActionBounds::new(vec![f32::NAN], vec![1.0]).unwrap_err();
    assert!(matches!(
        e,
        Error::NonFinite {
            what: "lower action bound",
            index: 0,
            ..
        }
    ));
    let e = "ilqr".parse::<Method>().unwrap_err();
    assert_eq!(
        e.to_string(),
        "invalid argument planner: unknown planner \"ilqr\" (expected cem, mppi or rs)"
    );
    for name in ["cem", "mppi", "rs"] {
        assert_eq!(name.parse::<Method>().unwrap().to_string(), name);
    }
}

#[test]
fn bad_rollouts() {
    let model = random_model(1, &[6, 16, 4], MaskSpec::Last, 0.5, Activation::Relu);
    let reward = LinearDeltaReward::coordinate(4, 0, 1.0, 0.0).unwrap();
    let s = [0.0f32; 4];
    let per = vec![1.0f32; 16 * 3];
    let e = ModelRollout::new(&model, Mask::PerSample(&per), &s, &reward).unwrap_err();
    assert_eq!(
        e.to_string(),
        "invalid argument mask: a rollout takes one mask for every candidate (Shared) or eval mode"
    );
    let e = ModelRollout::new(&model, Mask::Eval, &s[..3], &reward).unwrap_err();
    assert_eq!(
        e.to_string(),
        "shape mismatch for state length (model output width): expected 4, got 3"
    );
    let mut mask = vec![0.5f32; 16];
    mask[3] = 1.5;
    let e = ModelRollout::new(&model, Mask::Shared(&mask), &s, &reward).unwrap_err();
    assert!(matches!(e, Error::MaskOutOfRange { index: 3, value } if value == 1.5));
    let e = ModelRollout::new(&model, Mask::Shared(&mask[..15]), &s, &reward).unwrap_err();
    assert_eq!(
        e.to_string(),
        "shape mismatch for mask length (mask_dim): expected 16, got 15"
    );
    let square = random_model(2, &[4, 8, 4], MaskSpec::Last, 0.5, Activation::Relu);
    let e = ModelRollout::new(&square, Mask::Eval, &s, &reward).unwrap_err();
    assert_eq!(
        e.to_string(),
        "shape mismatch for model input width (state width + action width): expected > output width (4), got 4"
    );
    let e = LinearDeltaReward::coordinate(4, 4, 1.0, 0.0).unwrap_err();
    assert_eq!(
        e.to_string(),
        "shape mismatch for reward coordinate index: expected < 4, got 4"
    );

    // The model's action width is 2; a planner over 3 rejects it before doing anything.
    let objective = ModelRollout::new(&model, Mask::Eval, &s, &reward).unwrap();
    let mut planner = Planner::new(
        Method::cem(),
        4,
        ActionBounds::symmetric(3, 1.0).unwrap(),
        0,
    )
    .unwrap();
    let e = planner
        .plan(&objective, &mut PlanScratch::default())
        .unwrap_err();
    assert_eq!(
        e.to_string(),
        "shape mismatch for objective action dimension (bounds dimension): expected 3, got 2"
    );
    assert_eq!(planner.calls(), 0);
}

#[test]
fn bad_warm_starts() {
    let mut planner = Planner::new(Method::cem(), 3, bounds(), 0).unwrap();
    let e = planner.set_warm_start(&[0.0; 5], &[0.0; 2]).unwrap_err();
    assert_eq!(
        e.to_string(),
        "shape mismatch for warm start length (horizon * action width): expected 6, got 5"
    );
    let e = planner.set_warm_start(&[0.0; 6], &[0.0; 3]).unwrap_err();
    assert_eq!(
        e.to_string(),
        "shape mismatch for last action length (action width): expected 2, got 3"
    );
    let e = planner
        .set_warm_start(&[0.0, 0.0, 0.0, 1.5, 0.0, 0.0], &[0.0; 2])
        .unwrap_err();
    assert_eq!(
        e.to_string(),
        "invalid argument warm_start: warm start[3] = 1.5 lies outside the bounds [-1, 1]"
    );
    let e = planner.set_warm_start(&[0.0; 6], &[0.0, -2.0]).unwrap_err();
    assert_eq!(
        e.to_string(),
        "invalid argument warm_start: last action[1] = -2 lies outside the bounds [-1, 1]"
    );
    let e = planner
        .set_warm_start(&[f32::NAN; 6], &[0.0; 2])
        .unwrap_err();
    assert!(matches!(
        e,
        Error::NonFinite {
            what: "warm start",
            index: 0,
            ..
        }
    ));
    assert_eq!(planner.warm_start(), [0.0; 6], "unchanged");
}

#[test]
fn all_nan_values_fail_and_leave_the_planner_unchanged() {
    let fine = FnObjective::new(|actions: &[f32], values: &mut [f32]| {
        for (v, seq) in values.iter_mut().zip(actions.chunks_exact(8)) {
            *v = -seq.iter().map(|a| (a - 0.5).powi(2)).sum::<f32>();
        }
    });
    let nan = FnObjective::new(|_: &[f32], values: &mut [f32]| values.fill(f32::NAN));
    for method in [Method::cem(), Method::mppi(), Method::random_shooting()] {
        let mut planner = Planner::new(method.clone(), 4, bounds(), 0).unwrap();
        planner.plan(&fine, &mut PlanScratch::default()).unwrap();
        let before = (
            planner.solution().to_vec(),
            planner.warm_start().to_vec(),
            planner.last_action().to_vec(),
            planner.calls(),
        );
        let e = planner.plan(&nan, &mut PlanScratch::default()).unwrap_err();
        assert_eq!(
            e.to_string(),
            "invalid argument objective: every candidate's value is NaN (iteration 0)",
            "{method}"
        );
        let after = (
            planner.solution().to_vec(),
            planner.warm_start().to_vec(),
            planner.last_action().to_vec(),
            planner.calls(),
        );
        assert_eq!(before, after, "{method}");
        // And the next call goes on as if the failed one had not happened.
        let mut twin = Planner::new(method.clone(), 4, bounds(), 0).unwrap();
        twin.plan(&fine, &mut PlanScratch::default()).unwrap();
        twin.plan(&fine, &mut PlanScratch::default()).unwrap();
        planner.plan(&fine, &mut PlanScratch::default()).unwrap();
        assert_eq!(planner.solution(), twin.solution(), "{method}");
    }
}
