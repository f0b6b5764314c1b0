//! Each planner finds the optimum of a linear-quadratic problem (2 states, 1 action,
//! horizon 5, `s' = A s + B a`, cost `Σ |s_{t+1}|² + 0.5 a_t²`) whose best action
//! sequence is known in closed form and lies inside the bounds `[-1, 1]`: CEM and MPPI
//! with their default settings from one call, random shooting (which only samples) on a
//! horizon of 2. CEM also reaches it through a `ModelRollout` of the same system written
//! as a ReLU network.
//!
//! Tolerances are on the largest error of any action of the sequence over the seeds
//! 0..20 (the optimum's largest action is 0.37). Measured: CEM ≤ 0.06, random shooting
//! ≤ 0.05 (2000 samples, horizon 2), MPPI ≤ 0.14 with its default smoothing β = 0.9,
//! which pulls each sample toward the previous action, and ≤ 0.09 without (β = 1).

use crate::plan_common;

use plan_common::{Lq, lq_model};
use smcd_core::Mask;
use smcd_core::plan::{
    ActionBounds, Candidate, FnObjective, FnReward, Method, ModelRollout, MppiConfig, PlanScratch,
    Planner, ShootingConfig,
};

const SEEDS: std::ops::Range<u64> = 0..20;

/// Largest error of `solution` against the closed-form optimum, over the first call.
fn error_of(method: Method, horizon: usize, seed: u64) -> f64 {
    let lq = Lq::standard(horizon);
    let best = lq.optimum();
    assert!(
        best.iter().all(|u| u.abs() < 0.8),
        "optimum {best:?} not inside the bounds"
    );
    // The closed form is the minimum: every coordinate step away costs more.
    for i in 0..horizon {
        for step in [-1e-3, 1e-3] {
            let mut u = best.clone();
            u[i] += step;
            assert!(lq.cost(&u) > lq.cost(&best));
        }
    }
    let objective = FnObjective::new(|actions: &[f32], values: &mut [f32]| {
        for (v, seq) in values.iter_mut().zip(actions.chunks_exact(horizon)) {
            let u: Vec<f64> = seq.iter().map(|&a| f64::from(a)).collect();
            *v = -lq.cost(&u) as f32;
        }
    });
    let mut planner = Planner::new(
        method,
        horizon,
        ActionBounds::symmetric(1, 1.0).unwrap(),
        seed,
    )
    .unwrap();
    let first = planner
        .plan(&objective, &mut PlanScratch::default())
        .unwrap()[0];
    let solution = planner.solution();
    assert_eq!(first, solution[0]);
    solution
        .iter()
        .zip(&best)
        .map(|(&u, b)| (f64::from(u) - b).abs())
        .fold(0.0, f64::max)
}

fn worst(method: Method, horizon: usize) -> f64 {
    SEEDS
        .map(|seed| error_of(method.clone(), horizon, seed))
        .fold(0.0, f64::max)
}

#[test]
fn cem_finds_the_lq_optimum() {
    let e = worst(Method::cem(), 5);
    assert!(e < 0.08, "CEM: largest action error {e}");
}

#[test]
fn mppi_finds_the_lq_optimum() {
    // γ(R - max R) must spread over a few units for the weights to select: the cost
    // differences of these samples are of order 1 to 10, so γ = 0.9 (the default) does.
    let e = worst(Method::Mppi(MppiConfig::default()), 5);
    assert!(e < 0.2, "MPPI: largest action error {e}");
    // Without the temporal smoothing, which pulls every sample toward the previous
    // action (here the middle of the bounds), it comes closer.
    let unsmoothed = MppiConfig {
        beta: 1.0,
        ..MppiConfig::default()
    };
    let e = worst(Method::Mppi(unsmoothed), 5);
    assert!(e < 0.12, "MPPI with β = 1: largest action error {e}");
}

#[test]
fn random_shooting_finds_the_lq_optimum() {
    let e = worst(
        Method::RandomShooting(ShootingConfig { population: 2000 }),
        2,
    );
    assert!(e < 0.08, "RS: largest action error {e}");
}

#[test]
fn cem_finds_the_lq_optimum_through_a_model_rollout() {
    let horizon = 5;
    let lq = Lq::standard(horizon);
    let best = lq.optimum();
    let model = lq_model(&lq);
    let r = lq.r as f32;
    let reward = FnReward::new(|c: Candidate<'_>| {
        let (x, v, u) = (c.next_state(0), c.next_state(1), c.action(0));
        -(x * x + v * v + r * u * u)
    });
    let s0 = [lq.s0[0] as f32, lq.s0[1] as f32];
    let objective = ModelRollout::new(&model, Mask::Eval, &s0, &reward).unwrap();
    for seed in SEEDS {
        let mut planner = Planner::new(
            Method::cem(),
            horizon,
            ActionBounds::symmetric(1, 1.0).unwrap(),
            seed,
        )
        .unwrap();
        planner
            .plan(&objective, &mut PlanScratch::default())
            .unwrap();
        let e = planner
            .solution()
            .iter()
            .zip(&best)
            .map(|(&u, b)| (f64::from(u) - b).abs())
            .fold(0.0, f64::max);
        assert!(e < 0.08, "seed {seed}: largest action error {e}");
    }
}
