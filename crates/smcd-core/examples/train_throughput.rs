//! Training throughput on the configuration of `../shared/bench/train_peer.py`:
//! 2 → d → d → 2 ReLU, dropout 0.5 on the last hidden layer, Adam 1e-4, batch 64,
//! two-link-arm babbling data (100 tasks × 20 episodes × 10 steps), 1 warm-up epoch and
//! `--epochs` timed ones; prints samples per second like the peer.
//!
//! `cargo run --release -p smcd-core --example train_throughput -- --hidden 512 --batch 64`

use std::f64::consts::{PI, TAU};

use smcd_core::rng::Rng;
use smcd_core::train::{Dataset, MultiTaskConfig, init_mlp, train_multitask};
use smcd_core::{Activation, MaskSpec};

fn arg(name: &str, default: usize) -> usize {
    let args: Vec<String> = std::env::args().collect();
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .map_or(default, |v| v.parse().expect("a whole number"))
}

fn main() {
    let (d, batch, epochs) = (arg("--hidden", 512), arg("--batch", 64), arg("--epochs", 2));
    let (tasks, episodes, steps) = (
        arg("--tasks", 100),
        arg("--episodes", 20),
        arg("--steps", 10),
    );
    let mut rng = Rng::from_seed(0);
    let (mut x, mut y) = (Vec::new(), Vec::new());
    for _ in 0..tasks {
        let l1 = (1.0 + 0.3 * rng.normal()).clamp(0.3, 1.7);
        let l2 = (1.0 + 0.3 * rng.normal()).clamp(0.3, 1.7);
        for _ in 0..episodes {
            let mut q = [rng.uniform() * TAU - PI, rng.uniform() * TAU - PI];
            for _ in 0..steps {
                let wrap = |a: f64| {
                    (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
                        - std::f64::consts::PI
                };
                q = [wrap(q[0]), wrap(q[1])];
                x.extend([q[0] as f32, q[1] as f32]);
                let e = [
                    l1 * q[0].cos() + l2 * (q[0] + q[1]).cos(),
                    l1 * q[0].sin() + l2 * (q[0] + q[1]).sin(),
                ];
                y.extend([
                    (e[0] + 0.001 * rng.normal()) as f32,
                    (e[1] + 0.001 * rng.normal()) as f32,
                ]);
                q = [q[0] + rng.normal(), q[1] + rng.normal()];
            }
        }
    }
    let data = Dataset::single_task(x, y, 2, 2).unwrap();
    let mut model = init_mlp(&[2, d, d, 2], Activation::Relu, 0.5, MaskSpec::Last, 0).unwrap();
    let warm = MultiTaskConfig {
        epochs: 1,
        batch_size: batch,
        lr: 1e-4,
        seed: 0,
    };
    train_multitask(&mut model, &data, &warm, &mut |_| {}).unwrap();
    let timed = MultiTaskConfig { epochs, ..warm };
    let report = train_multitask(&mut model, &data, &timed, &mut |_| {}).unwrap();
    println!(
        "smcd d={d} batch={batch} samples={} threads={} samples_per_s={:.0} final_loss={:.5}",
        data.len(),
        rayon::current_num_threads(),
        report.samples_per_s,
        report.epoch_losses.last().unwrap()
    );
}
