//! The crippled-leg experiment on a tiny configuration: all 18 planner × adaptation ×
//! setting cells present once, in order, with finite numbers; the crippled leg drawn per
//! episode and shared by every cell; progress counts every episode; the results (all but
//! the wall times) bit-identical on rayon pools of 1, 2 and 8 threads.

use crate::common;

use std::sync::atomic::{AtomicUsize, Ordering};

use smcd_sim::ant::experiment::{ADAPTATIONS, PLANNERS, crippled_leg};
use smcd_sim::ant::{CellResult, Setting, run_experiment};

/// The cells without their wall times, as JSON (f64 written round-trip exact), and the
/// progress calls.
fn run(threads: usize) -> (Vec<CellResult>, String, usize) {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        let (model, _) = common::tiny_ant_model();
        let config = common::tiny_ant_experiment();
        let calls = AtomicUsize::new(0);
        let result = run_experiment(&model, &config, &|_, _| {
            calls.fetch_add(1, Ordering::Relaxed);
        })
        .unwrap();
        let mut cells = result.results.clone();
        for c in &mut cells {
            c.plan_ms_median = 0.0;
            c.adapt_ms_median = 0.0;
        }
        let json = serde_json::to_string(&cells).unwrap();
        (result.results, json, calls.into_inner())
    })
}

#[test]
fn all_cells_finite_and_bit_identical_for_1_2_and_8_threads() {
    let (cells, one, calls) = run(1);
    let config = common::tiny_ant_experiment();
    assert_eq!(calls, 18 * config.episodes);
    assert_eq!(cells.len(), 18);
    let mut i = 0;
    for planner in PLANNERS {
        for adaptation in ADAPTATIONS {
            for setting in Setting::ALL {
                let c = &cells[i];
                i += 1;
                assert_eq!(
                    (c.planner, c.adaptation, c.setting),
                    (planner, adaptation, setting)
                );
                assert_eq!((c.episodes, c.steps), (config.episodes, config.steps));
                assert_eq!(c.returns.len(), config.episodes);
                assert_eq!(c.reward_per_step.len(), config.steps);
                for v in [c.return_mean, c.return_std, c.speed_mean, c.plan_ms_median] {
                    assert!(v.is_finite(), "{c:?}");
                }
                assert!(c.reward_per_step.iter().all(|r| r.is_finite()));
                // The mean return is the mean of the episode returns, and the sum of the
                // per-step mean rewards.
                let mean = c.returns.iter().sum::<f64>() / c.returns.len() as f64;
                assert!((c.return_mean - mean).abs() < 1e-9);
                let per_step: f64 = c.reward_per_step.iter().sum();
                assert!((c.return_mean - per_step).abs() < 1e-9);
                let legs: Vec<_> = (0..config.episodes)
                    .map(|e| {
                        (setting == Setting::Crippled)
                            .then(|| crippled_leg(config.seed, e, &config.crippled_legs))
                    })
                    .collect();
                assert_eq!(c.legs, legs);
            }
        }
    }
    // The same resets and legs: the intact cells of one planner differ only through
    // adaptation, so None and GD (which starts from None's model) agree on step 0's reward.
    for planner in PLANNERS {
        let none = cells
            .iter()
            .find(|c| {
                c.planner == planner
                    && c.adaptation.name() == "none"
                    && c.setting == Setting::Intact
            })
            .unwrap();
        let gd = cells
            .iter()
            .find(|c| {
                c.planner == planner && c.adaptation.name() == "gd" && c.setting == Setting::Intact
            })
            .unwrap();
        assert_eq!(
            none.reward_per_step[0], gd.reward_per_step[0],
            "{planner:?}"
        );
    }
    for threads in [2, 8] {
        let (_, other, calls) = run(threads);
        assert_eq!(calls, 18 * config.episodes);
        assert_eq!(one, other, "{threads} threads");
    }
}

/// The crippled setting draws its legs from `crippled_legs` only: with `[3]` every
/// crippled episode cripples leg 3, and the intact cells are those of the full draw.
#[test]
fn crippled_legs_restrict_the_draw() {
    use smcd_sim::ant::Leg;
    let (model, _) = common::tiny_ant_model();
    let mut config = common::tiny_ant_experiment();
    config.planners = vec![smcd_sim::ant::PlannerKind::Rs];
    config.adaptations = vec![smcd_sim::methods::Adaptation::None];
    config.crippled_legs = vec![Leg::BackRight];
    let held_out = run_experiment(&model, &config, &|_, _| {}).unwrap();
    config.crippled_legs = Leg::ALL.to_vec();
    let all = run_experiment(&model, &config, &|_, _| {}).unwrap();
    for (h, a) in held_out.results.iter().zip(&all.results) {
        match h.setting {
            Setting::Crippled => {
                assert!(
                    h.legs.iter().all(|l| *l == Some(Leg::BackRight)),
                    "{:?}",
                    h.legs
                )
            }
            Setting::Intact => assert_eq!(h.returns, a.returns),
        }
    }
}

/// Under bf16 rollouts (None's and SMCD's weights packed once per episode, GD's at every
/// step) every cell is finite and the same on 1 and 2 threads.
#[test]
fn bf16_rollouts_run_every_adaptation() {
    if !smcd_core::plan::Precision::bf16_available() {
        eprintln!("skipped: this CPU has no AVX-512 BF16");
        return;
    }
    let (model, _) = common::tiny_ant_model();
    let mut config = common::tiny_ant_experiment();
    config.planners = vec![smcd_sim::ant::PlannerKind::Rs];
    config.precision = smcd_core::plan::Precision::Bf16;
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| run_experiment(&model, &config, &|_, _| {}).unwrap())
    };
    let one = run(1);
    assert_eq!(one.results.len(), 6);
    for c in &one.results {
        assert!(c.returns.iter().all(|r| r.is_finite()), "{c:?}");
    }
    let two = run(2);
    for (a, b) in one.results.iter().zip(&two.results) {
        assert_eq!(a.returns, b.returns);
        assert_eq!(a.reward_per_step, b.reward_per_step);
    }
}
