//! VRNN training is a function of its seed: the same seed gives the same weights and the
//! same report losses bit for bit, on rayon pools of 1 and 2 threads; another seed gives
//! other weights.

use smcd_core::Dataset;
use smcd_core::vrnn::{Vrnn, VrnnConfig, VrnnTrainConfig, train_vrnn};

fn data() -> Dataset {
    // Three tasks of unequal length (one shorter than a window's offset can reach).
    let len = 47 + 30 + 3;
    let x: Vec<f32> = (0..2 * len)
        .map(|i| (i as f32 * 0.61).sin() * 2.5)
        .collect();
    let y: Vec<f32> = (0..2 * len)
        .map(|i| (i as f32 * 0.23).cos() + 0.1 * (i / 60) as f32)
        .collect();
    Dataset::new(x, y, 2, 2, vec![0, 47, 77, len]).unwrap()
}

fn train(threads: usize, seed: u64, seq_len: usize) -> (Vec<u32>, Vec<u32>) {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        let config = VrnnConfig {
            state_dim: 12,
            feature_dim: 8,
            hidden_width: 16,
            ..Default::default()
        };
        let mut model = Vrnn::init(config, 5).unwrap();
        let tc = VrnnTrainConfig {
            epochs: 3,
            batch_size: 7,
            seq_len,
            seed,
            ..Default::default()
        };
        let report = train_vrnn(&mut model, &data(), &tc, &mut |_| {}).unwrap();
        (
            model.params().iter().map(|v| v.to_bits()).collect(),
            report
                .epoch_losses
                .iter()
                .chain(&report.epoch_kl)
                .chain(&report.epoch_mse)
                .map(|v| v.to_bits())
                .collect(),
        )
    })
}

#[test]
fn same_seed_same_weights_for_any_thread_count() {
    for seq_len in [2, 3] {
        let one = train(1, 11, seq_len);
        let again = train(1, 11, seq_len);
        let two = train(2, 11, seq_len);
        assert_eq!(one, again, "seq_len {seq_len}: a second run differs");
        assert_eq!(one, two, "seq_len {seq_len}: 1 and 2 threads differ");
        let other = train(2, 12, seq_len);
        assert_ne!(one.0, other.0, "seq_len {seq_len}: the seed is not used");
        let init = Vrnn::init(
            VrnnConfig {
                state_dim: 12,
                feature_dim: 8,
                hidden_width: 16,
                ..Default::default()
            },
            5,
        )
        .unwrap();
        let init: Vec<u32> = init.params().iter().map(|v| v.to_bits()).collect();
        assert_ne!(one.0, init, "training moved no weight");
    }
}
