//! Random-action data collection gives the same dataset on rayon pools of 1, 2 and 8
//! threads, reports progress once per episode, and its rows are consistent transitions.

use std::sync::atomic::{AtomicUsize, Ordering};

use smcd_sim::ant::{AntDataset, CollectConfig, collect};

fn run(threads: usize, config: &CollectConfig) -> (AntDataset, usize) {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    let calls = AtomicUsize::new(0);
    let progress = |done: usize, total: usize| {
        assert!(done >= 1 && done <= total && total == config.episodes);
        calls.fetch_add(1, Ordering::Relaxed);
    };
    let data = pool.install(|| collect(config, &progress)).unwrap();
    (data, calls.into_inner())
}

#[test]
fn same_dataset_for_1_2_and_8_threads() {
    let config = CollectConfig {
        episodes: 9,
        steps_per_episode: 25,
        seed: 17,
        ..Default::default()
    };
    let (one, calls) = run(1, &config);
    assert_eq!(calls, 9);
    assert_eq!(one.len(), 9 * 25);
    for threads in [2, 8] {
        let (many, calls) = run(threads, &config);
        assert_eq!(calls, 9);
        assert_eq!(one, many, "{threads} threads");
    }

    // Rows: consecutive steps of an episode chain (obs + delta = next obs, to rounding),
    // actions within [-1, 1] and not all alike, episodes start from distinct states.
    for i in 0..one.len() - 1 {
        let (o, a, d) = one.transition(i);
        assert!(a.iter().all(|v| (-1.0..=1.0).contains(v)));
        if one.episodes()[i] == one.episodes()[i + 1] {
            let next = one.transition(i + 1).0;
            for j in 0..41 {
                let tol = 1e-6 * (1.0 + o[j].abs() + next[j].abs());
                assert!((o[j] + d[j] - next[j]).abs() <= tol, "row {i}, value {j}");
            }
        }
    }
    assert_ne!(one.transition(0).0, one.transition(25).0);
    assert_ne!(one.transition(0).1, one.transition(1).1);

    // Another seed, another dataset.
    let (other, _) = run(2, &CollectConfig { seed: 18, ..config });
    assert_ne!(one.obs(), other.obs());
}
