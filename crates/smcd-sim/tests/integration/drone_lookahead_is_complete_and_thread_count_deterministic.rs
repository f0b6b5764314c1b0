//! The drone look-ahead grid (and the selection that feeds it) on a tiny study: every
//! (method, group, burn-in, horizon) cell is present once and finite, progress counts
//! every unit, and the results are bit-identical on rayon pools of 1, 2 and 8 threads.

use crate::common;

use std::sync::atomic::{AtomicUsize, Ordering};

use smcd_sim::drone::{
    DroneDataset, DroneMethodFactory, OperatorGroup, drone_lookahead, select_adaptation,
    train_models,
};
use smcd_sim::methods::{LearnedMethod, Training};

/// Selection and grid as JSON (f64 written round-trip exact), and the grid's progress
/// calls.
fn run(threads: usize) -> (String, String, usize) {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        let study = common::tiny_drone_study();
        let data = DroneDataset::generate(&study.dataset, &|_, _| {}).unwrap();
        let (models, _) = train_models(&data, &study.models, &mut |_, _| {}).unwrap();
        let selection = select_adaptation(
            &models,
            &data,
            &study.selection,
            &study.lookahead,
            &|_, _| {},
        )
        .unwrap();
        let methods = LearnedMethod::lookahead_methods(&Training::ALL);
        let factory = DroneMethodFactory::new(&models, selection.chosen.clone());
        let calls = AtomicUsize::new(0);
        let look = drone_lookahead(&methods, &factory, &data, &study.lookahead, &|_, _| {
            calls.fetch_add(1, Ordering::Relaxed);
        })
        .unwrap();
        (
            serde_json::to_string(&selection).unwrap(),
            serde_json::to_string(&look).unwrap(),
            calls.into_inner(),
        )
    })
}

#[test]
fn every_cell_finite_and_bit_identical_for_1_2_and_8_threads() {
    let (sel, look, calls) = run(1);
    // 4 known operators × 1 held-out + 2 unknown × 2 trajectories, 6 methods.
    assert_eq!(calls, 6 * (4 + 4));
    let grid: smcd_sim::drone::DroneLookaheadResult = serde_json::from_str(&look).unwrap();
    assert_eq!(grid.methods, ["M+S", "M+N", "M+G", "R+S", "R+N", "R+G"]);
    assert_eq!(grid.cells.len(), 6 * 2 * 2 * 2);
    for m in &grid.methods {
        for g in OperatorGroup::ALL {
            for b in [0.1, 0.4] {
                for h in [0.1, 0.3] {
                    let n = grid
                        .cells
                        .iter()
                        .filter(|c| {
                            &c.method == m
                                && c.operators == g
                                && c.burn_in_ratio == b
                                && c.horizon_ratio == h
                        })
                        .count();
                    assert_eq!(n, 1, "{m} {} {b} {h}", g.name());
                    let c = grid.cell(m, g, b, h).unwrap();
                    assert!(c.rmse.is_finite() && c.rmse > 0.0, "{c:?}");
                    assert!(c.rmse_std.is_finite() && c.rmse_std >= 0.0, "{c:?}");
                    assert_eq!(c.n_trajectories, 4);
                }
            }
        }
    }
    // The methods really differ (the comparison below is not vacuous).
    let c = |m: &str| grid.cell(m, OperatorGroup::Unknown, 0.4, 0.3).unwrap().rmse;
    assert_ne!(c("M+S"), c("M+N"));
    assert_ne!(c("M+N"), c("R+N"));
    for threads in [2, 8] {
        let (s, l, n) = run(threads);
        assert_eq!(n, calls);
        assert!(
            s == sel,
            "selection differs between 1 and {threads} threads"
        );
        assert!(
            l == look,
            "look-ahead differs between 1 and {threads} threads"
        );
    }
}
