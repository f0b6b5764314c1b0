//! The planners' updates recomputed in f64 from the populations they evaluated (recorded
//! by the objective): CEM's mean after every iteration from the elites
//! (`mean ← α mean + (1 - α) mean(elites)`, the unbiased elite variance likewise), its
//! samples within two bound-constrained standard deviations of the mean and spread as a
//! normal truncated to ±2; MPPI's mean as the `exp(γ(R - max R))`-weighted average of its
//! last population; random shooting's solution as its best sequence, bit for bit.

use std::sync::Mutex;

use smcd_core::plan::{
    ActionBounds, CemConfig, FnObjective, Method, MppiConfig, PlanScratch, Planner, ShootingConfig,
};

const H: usize = 10;
const A: usize = 2;
const LEN: usize = H * A;

/// A concave objective with its optimum near the upper bound in dimension 0.
fn value(seq: &[f32]) -> f32 {
    seq.chunks_exact(A)
        .enumerate()
        .map(|(t, a)| {
            let target = [0.9, -0.3 + 0.05 * t as f32];
            -(a[0] - target[0]).powi(2) - 2.0 * (a[1] - target[1]).powi(2)
        })
        .sum()
}

/// Plan once, returning the solution and every evaluated `(sequence, value)` in order of
/// iterations (within an iteration, in any order).
/// The `(sequence, value)` pairs of one iteration.
type Population = Vec<(Vec<f32>, f32)>;

fn record(planner: &mut Planner) -> (Vec<f32>, Vec<Population>) {
    let seen = Mutex::new(Vec::new());
    let objective = FnObjective::new(|actions: &[f32], values: &mut [f32]| {
        let mut seen = seen.lock().unwrap();
        for (v, seq) in values.iter_mut().zip(actions.chunks_exact(LEN)) {
            *v = value(seq);
            seen.push((seq.to_vec(), *v));
        }
    });
    planner
        .plan(&objective, &mut PlanScratch::default())
        .unwrap();
    let b = planner.method().population();
    let seen = seen.into_inner().unwrap();
    assert_eq!(seen.len(), b * planner.method().iterations());
    let by_iteration = seen.chunks(b).map(<[_]>::to_vec).collect();
    (planner.solution().to_vec(), by_iteration)
}

fn constrained_sd(mean: f64, var: f64) -> f64 {
    let (lo, hi) = ((mean + 1.0) / 2.0, (1.0 - mean) / 2.0);
    (lo * lo).min(hi * hi).min(var).sqrt()
}

/// Check one call against the reference; returns how many samples' standard deviations
/// the bounds constrained.
fn check_cem(config: &CemConfig, x0: &[f32], solution: &[f32], iterations: &[Population]) -> usize {
    let mut bound = 0;
    let alpha = f64::from(config.alpha);
    let mut mean: Vec<f64> = x0.iter().map(|&v| f64::from(v)).collect();
    let mut var = [f64::from(config.initial_var); LEN];
    let mut z2 = (0.0, 0usize);
    for (it, pop) in iterations.iter().enumerate() {
        for (seq, _) in pop {
            for e in 0..LEN {
                let sd = constrained_sd(mean[e], var[e]);
                bound += usize::from(sd * sd < var[e]);
                let d = f64::from(seq[e]) - mean[e];
                assert!(
                    d.abs() <= 2.0 * sd + 1e-5 && seq[e].abs() <= 1.0,
                    "iteration {it}: sample {} beyond mean {} ± 2·{sd}",
                    seq[e],
                    mean[e]
                );
                if it == 0 && sd > 1e-3 {
                    z2.0 += (d / sd).powi(2);
                    z2.1 += 1;
                }
            }
        }
        let mut ranked: Vec<_> = pop.iter().collect();
        ranked.sort_by(|a, b| b.1.total_cmp(&a.1));
        let elites = &ranked[..config.elites];
        let k = elites.len() as f64;
        for e in 0..LEN {
            let m = elites.iter().map(|(s, _)| f64::from(s[e])).sum::<f64>() / k;
            let v = elites
                .iter()
                .map(|(s, _)| (f64::from(s[e]) - m).powi(2))
                .sum::<f64>()
                / (k - 1.0);
            mean[e] = alpha * mean[e] + (1.0 - alpha) * m;
            var[e] = alpha * var[e] + (1.0 - alpha) * v;
        }
    }
    for e in 0..LEN {
        assert!(
            (f64::from(solution[e]) - mean[e]).abs() < 1e-5,
            "element {e}: planner {} vs reference {}",
            solution[e],
            mean[e]
        );
    }
    if z2.1 > 1000 {
        // A normal truncated to ±2 has variance 0.7737; over thousands of draws the
        // estimate is within a few hundredths.
        let v = z2.0 / z2.1 as f64;
        assert!(
            (v - 0.7737).abs() < 0.06,
            "variance of standardised samples {v}"
        );
    }
    bound
}

#[test]
fn cem_mean_and_samples_follow_the_update_rule() {
    let config = CemConfig::default();
    let mut planner = Planner::new(
        Method::Cem(config.clone()),
        H,
        ActionBounds::symmetric(A, 1.0).unwrap(),
        4,
    )
    .unwrap();
    // The first call starts from the middle of the bounds, the later ones from the
    // shifted solution, whose dimension 0 approaches the upper bound, where the bound
    // constraint binds.
    let mut bound = 0;
    for _ in 0..4 {
        let x0 = planner.warm_start().to_vec();
        let (solution, iterations) = record(&mut planner);
        bound += check_cem(&config, &x0, &solution, &iterations);
    }
    assert!(bound > 1000, "the bounds constrained only {bound} samples");
}

#[test]
fn mppi_mean_is_the_weighted_average_of_its_last_population() {
    let config = MppiConfig::default();
    let mut planner = Planner::new(
        Method::Mppi(config.clone()),
        H,
        ActionBounds::symmetric(A, 1.0).unwrap(),
        5,
    )
    .unwrap();
    for _ in 0..2 {
        let (solution, iterations) = record(&mut planner);
        let last = iterations.last().unwrap();
        let max = last.iter().map(|p| p.1).fold(f32::NEG_INFINITY, f32::max);
        let gamma = f64::from(config.gamma);
        let w: Vec<f64> = last
            .iter()
            .map(|p| (gamma * (f64::from(p.1) - f64::from(max))).exp())
            .collect();
        let norm: f64 = w.iter().sum::<f64>() + 1e-10;
        for e in 0..LEN {
            let m = last
                .iter()
                .zip(&w)
                .map(|(p, w)| w * f64::from(p.0[e]))
                .sum::<f64>()
                / norm;
            assert!(
                (f64::from(solution[e]) - m).abs() < 1e-5,
                "element {e}: planner {} vs reference {m}",
                solution[e]
            );
        }
        for (seq, _) in last {
            assert!(seq.iter().all(|a| a.abs() <= 1.0));
        }
    }
}

#[test]
fn random_shooting_returns_its_best_sequence() {
    let mut planner = Planner::new(
        Method::RandomShooting(ShootingConfig { population: 300 }),
        H,
        ActionBounds::new(vec![-1.0, 0.0], vec![1.0, 0.5]).unwrap(),
        6,
    )
    .unwrap();
    let (solution, iterations) = record(&mut planner);
    let pop = &iterations[0];
    let best = pop.iter().max_by(|a, b| a.1.total_cmp(&b.1)).unwrap();
    assert_eq!(solution, best.0);
    for (seq, _) in pop {
        for a in seq.chunks_exact(A) {
            assert!(
                (-1.0..=1.0).contains(&a[0]) && (0.0..=0.5).contains(&a[1]),
                "{a:?}"
            );
        }
    }
}
