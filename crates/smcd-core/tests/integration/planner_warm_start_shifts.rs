//! After a call the warm start is the solution shifted one step earlier with the middle
//! of the bounds as its last step, and the last action is the solution's first step;
//! `reset` returns to the middle of the bounds. A call starts from the warm start: CEM's
//! first samples lie around it within two bound-constrained standard deviations, and
//! MPPI's smoothing starts from the last action (`a_0 = β mean_0 + (1 - β) a_prev`, `a_t
//! = β mean_t + (1 - β) a_{t-1}`, checked with vanishing noise).

use std::sync::Mutex;

use smcd_core::plan::{
    ActionBounds, CemConfig, FnObjective, Method, MppiConfig, PlanScratch, Planner,
};

const H: usize = 6;
const A: usize = 2;

fn bounds() -> ActionBounds {
    // Middle (1, 1), so that padding is visible.
    ActionBounds::new(vec![0.0, -1.0], vec![2.0, 3.0]).unwrap()
}

fn value(seq: &[f32]) -> f32 {
    seq.chunks_exact(A)
        .enumerate()
        .map(|(t, a)| -(a[0] - 0.2 * t as f32).powi(2) - (a[1] - 2.5).powi(2))
        .sum()
}

/// Plan once and return every sequence the objective saw.
fn plan_recording(planner: &mut Planner) -> Vec<Vec<f32>> {
    let seen = Mutex::new(Vec::new());
    let objective = FnObjective::new(|actions: &[f32], values: &mut [f32]| {
        let mut seen = seen.lock().unwrap();
        for (v, seq) in values.iter_mut().zip(actions.chunks_exact(H * A)) {
            *v = value(seq);
            seen.push(seq.to_vec());
        }
    });
    planner
        .plan(&objective, &mut PlanScratch::default())
        .unwrap();
    seen.into_inner().unwrap()
}

fn assert_shifted(planner: &Planner) {
    let sol = planner.solution();
    let warm = planner.warm_start();
    assert_eq!(&warm[..(H - 1) * A], &sol[A..], "shifted one step earlier");
    assert_eq!(
        &warm[(H - 1) * A..],
        &[1.0, 1.0],
        "padded with the middle of the bounds"
    );
    assert_eq!(planner.last_action(), &sol[..A]);
}

#[test]
fn warm_start_shifts_the_solution_and_pads_with_the_middle() {
    for method in [Method::cem(), Method::mppi(), Method::random_shooting()] {
        let mut planner = Planner::new(method.clone(), H, bounds(), 3).unwrap();
        assert_eq!(
            planner.warm_start(),
            [1.0; H * A],
            "{method}: initial solution"
        );
        assert_eq!(planner.last_action(), [1.0; A]);
        for _ in 0..3 {
            plan_recording(&mut planner);
            assert_shifted(&planner);
        }
        assert_eq!(planner.calls(), 3);
        planner.reset();
        assert_eq!(planner.warm_start(), [1.0; H * A], "{method}: after reset");
        assert_eq!(planner.last_action(), [1.0; A]);
        assert_eq!(planner.calls(), 3, "reset keeps the call count");
    }
}

/// A warm start that is not constant and sits near the bounds in places.
fn chosen_warm_start() -> (Vec<f32>, Vec<f32>) {
    let x0 = (0..H * A)
        .map(|e| {
            if e % A == 0 {
                0.05 + 0.35 * (e / A) as f32
            } else {
                2.9 - 0.5 * (e / A) as f32
            }
        })
        .collect();
    (x0, vec![1.7, -0.6])
}

#[test]
fn cem_samples_around_the_warm_start() {
    let config = CemConfig::default();
    let mut planner = Planner::new(Method::Cem(config.clone()), H, bounds(), 3).unwrap();
    plan_recording(&mut planner);
    let (warm, last) = chosen_warm_start();
    planner.set_warm_start(&warm, &last).unwrap();
    assert_eq!(planner.warm_start(), warm);
    // The first iteration's samples lie within two bound-constrained standard deviations
    // of the warm start (narrow near the bounds) and centre on it.
    let b = bounds();
    let first = &plan_recording(&mut planner)[..config.population];
    for (e, &m) in warm.iter().enumerate() {
        let d = e % A;
        let (lo, hi) = ((m - b.lower()[d]) / 2.0, (b.upper()[d] - m) / 2.0);
        let sd = (lo * lo).min(hi * hi).min(config.initial_var).sqrt();
        let mut sum = 0.0f64;
        for seq in first {
            assert!(
                (seq[e] - m).abs() <= 2.0 * sd + 1e-5,
                "element {e}: sample {} vs warm start {m} ± 2·{sd}",
                seq[e]
            );
            sum += f64::from(seq[e] - m);
        }
        // The mean of 200 draws of sd·z (sd(z) = 0.88) within 4 standard errors.
        let bias = sum / first.len() as f64;
        assert!(
            bias.abs() < 4.0 * 0.88 * f64::from(sd) / 200f64.sqrt() + 1e-6,
            "element {e}: {bias}"
        );
    }
}

#[test]
fn mppi_smoothing_starts_from_the_last_action() {
    let beta = 0.6f32;
    let quiet = MppiConfig {
        iterations: 1,
        sigma: 1e-7,
        beta,
        ..MppiConfig::default()
    };
    let mut planner = Planner::new(Method::Mppi(quiet), H, bounds(), 8).unwrap();
    let (mean, last) = chosen_warm_start();
    planner.set_warm_start(&mean, &last).unwrap();
    for seq in plan_recording(&mut planner) {
        let mut prev = last.clone();
        for t in 0..H {
            for d in 0..A {
                let want = beta * mean[t * A + d] + (1.0 - beta) * prev[d];
                let got = seq[t * A + d];
                assert!(
                    (got - want).abs() < 1e-4,
                    "step {t}, dim {d}: {got} vs {want}"
                );
                prev[d] = want;
            }
        }
    }
}
