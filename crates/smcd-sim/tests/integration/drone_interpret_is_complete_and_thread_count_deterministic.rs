//! The drone interpretability protocol on a tiny study: one row per (burn-in, group,
//! label), accuracies and chance in [0, 1] and consistent with the per-class counts, and
//! the result bit-identical on rayon pools of 1, 2 and 8 threads (with shared and with
//! per-trajectory filter seeds).

use crate::common;

use smcd_sim::drone::{
    DroneDataset, InterpretConfig, InterpretResult, Label, OperatorGroup, drone_interpret,
    train_models,
};

fn run(threads: usize, shared_filter_seed: bool) -> String {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        let study = common::tiny_drone_study();
        let data = DroneDataset::generate(&study.dataset, &|_, _| {}).unwrap();
        let (models, _) = train_models(&data, &study.models, &mut |_, _| {}).unwrap();
        let config = InterpretConfig {
            shared_filter_seed,
            ..study.interpret.clone()
        };
        let filter = study.selection.base.filter.clone();
        let result = drone_interpret(&models, &filter, &data, &config, &|_, _| {}).unwrap();
        serde_json::to_string(&result).unwrap()
    })
}

#[test]
fn every_row_present_and_bit_identical_for_1_2_and_8_threads() {
    for shared in [true, false] {
        let one = run(1, shared);
        let result: InterpretResult = serde_json::from_str(&one).unwrap();
        assert_eq!(result.rows.len(), 2 * 2 * Label::ALL.len());
        for b in [0.3, 0.8] {
            for g in OperatorGroup::ALL {
                for label in Label::ALL {
                    let r = result.row(label, g, b).unwrap();
                    assert_eq!(r.n_trajectories, 4);
                    assert_eq!(r.n_classes, label.n_classes());
                    for v in [
                        r.accuracy,
                        r.chance,
                        r.state_baseline,
                        r.mean_state_baseline,
                        r.confidence,
                    ] {
                        assert!((0.0..=1.0).contains(&v), "{r:?}");
                    }
                    assert!(r.chance >= 1.0 / label.n_classes() as f64);
                    let n: usize = r.per_class.iter().map(|c| c.n_trajectories).sum();
                    assert_eq!(n, 4);
                    let hits: f64 = r
                        .per_class
                        .iter()
                        .map(|c| c.accuracy * c.n_trajectories as f64)
                        .sum();
                    assert!((hits / 4.0 - r.accuracy).abs() < 1e-12, "{r:?}");
                }
            }
        }
        for threads in [2, 8] {
            assert!(
                run(threads, shared) == one,
                "interpret differs between 1 and {threads} threads (shared seed {shared})"
            );
        }
    }
    // The seed choice changes the masks (the option is not vacuous).
    assert_ne!(run(1, true), run(1, false));
}
