//! VRNN (LV+N) training throughput on `smcd run`'s babbling data (200 tasks × 50 episodes
//! × 10 steps) with the default [`VrnnConfig`]: `--epochs` epochs, then the rate and the
//! per-epoch wall times, and a checksum of the trained parameters (to see that a change of
//! kernels kept the results).
//!
//! `cargo run --release -p smcd-sim --example vrnn_train_throughput -- --epochs 2 --threads 2`

use smcd_core::vrnn::{Vrnn, VrnnConfig, VrnnTrainConfig, train_vrnn};
use smcd_sim::two_link::{BabblingConfig, babbling_dataset};

fn arg(name: &str, default: usize) -> usize {
    let args: Vec<String> = std::env::args().collect();
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .map_or(default, |v| v.parse().expect("a whole number"))
}

fn main() -> smcd_core::Result<()> {
    let threads = arg("--threads", 0);
    let data = babbling_dataset(&BabblingConfig {
        n_tasks: arg("--tasks", 200),
        episodes_per_task: arg("--episodes", 50),
        steps_per_episode: 10,
        seed: 0,
        ..Default::default()
    })?;
    let train = VrnnTrainConfig {
        epochs: arg("--epochs", 2),
        seq_len: arg("--seq-len", 2),
        batch_size: arg("--batch", 64),
        ..Default::default()
    };
    let mut model = Vrnn::init(VrnnConfig::default(), 0)?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("a thread pool");
    let report = pool.install(|| train_vrnn(&mut model, &data, &train, &mut |_| {}))?;
    let checksum = model
        .params()
        .iter()
        .fold(0u64, |h, v| h.rotate_left(5) ^ u64::from(v.to_bits()));
    println!(
        "{} samples, {} threads: {:.0} steps/s; epochs {:?} s; losses {:?}; checksum {checksum:016x}",
        data.len(),
        pool.current_num_threads(),
        report.samples_per_s,
        report
            .epoch_seconds
            .iter()
            .map(|s| (s * 100.0).round() / 100.0)
            .collect::<Vec<_>>(),
        report.epoch_losses,
    );
    Ok(())
}
