//! Dataset generation gives the same bytes on rayon pools of 1, 2 and 8 threads, and
//! reports progress once per trajectory, ending at `(total, total)`.

use std::sync::Mutex;

use smcd_sim::drone::{DatasetConfig, DroneDataset};

fn generate(threads: usize) -> (Vec<u8>, Vec<(usize, usize)>) {
    let config = DatasetConfig {
        n_known_operators: 8,
        n_unknown_operators: 4,
        train_per_operator: 2,
        heldout_per_operator: 1,
        unknown_per_operator: 2,
        seed: 3,
        ..Default::default()
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    let calls = Mutex::new(Vec::new());
    let progress = |done: usize, total: usize| calls.lock().unwrap().push((done, total));
    let data = pool
        .install(|| DroneDataset::generate(&config, &progress))
        .unwrap();
    (
        data.to_safetensors_bytes().unwrap(),
        calls.into_inner().unwrap(),
    )
}

#[test]
fn same_bytes_for_1_2_and_8_threads() {
    let (one, calls) = generate(1);
    let total = 8 * 3 + 4 * 2;
    assert_eq!(calls.len(), total);
    let mut done: Vec<usize> = calls.iter().map(|c| c.0).collect();
    done.sort_unstable();
    assert_eq!(done, (1..=total).collect::<Vec<_>>());
    assert!(calls.iter().all(|c| c.1 == total));
    for threads in [2, 8] {
        let (bytes, calls) = generate(threads);
        assert_eq!(calls.len(), total);
        assert!(bytes == one, "{threads} threads gave different data than 1");
    }
    // A different seed gives different data (the comparison is not vacuous).
    let other = DroneDataset::generate(
        &DatasetConfig {
            n_known_operators: 8,
            n_unknown_operators: 4,
            train_per_operator: 2,
            heldout_per_operator: 1,
            unknown_per_operator: 2,
            seed: 4,
            ..Default::default()
        },
        &|_, _| {},
    )
    .unwrap();
    assert!(other.to_safetensors_bytes().unwrap() != one);
}
