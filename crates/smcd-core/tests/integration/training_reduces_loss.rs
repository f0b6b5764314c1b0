//! Multi-task training lowers held-out loss far below the untrained model's; Reptile moves
//! the weights toward the task-adapted ones by exactly ε; training is deterministic for any
//! thread count; a trained model round-trips through safetensors bit for bit.

use smcd_core::rng::Rng;
use smcd_core::train::{
    Dataset, MultiTaskConfig, ReptileConfig, evaluate_mse, init_mlp, train_multitask, train_reptile,
};
use smcd_core::{Activation, MaskSpec, MaskedMlp};

/// Tasks y = [a sin(2 x0) + x1, cos(a x1) - 0.5 x0] with a per-task constant a.
fn tasks(n_tasks: usize, per_task: usize, seed: u64) -> Dataset {
    let mut rng = Rng::from_seed(seed);
    let (mut x, mut y, mut offsets) = (Vec::new(), Vec::new(), vec![0]);
    for _ in 0..n_tasks {
        let a = 0.5 + rng.uniform();
        for _ in 0..per_task {
            let x0 = rng.uniform() * 4.0 - 2.0;
            let x1 = rng.uniform() * 4.0 - 2.0;
            x.extend([x0 as f32, x1 as f32]);
            y.extend([
                (a * (2.0 * x0).sin() + x1) as f32,
                ((a * x1).cos() - 0.5 * x0) as f32,
            ]);
        }
        offsets.push(x.len() / 2);
    }
    Dataset::new(x, y, 2, 2, offsets).unwrap()
}

fn model(seed: u64) -> MaskedMlp {
    init_mlp(&[2, 64, 64, 2], Activation::Relu, 0.5, MaskSpec::Last, seed).unwrap()
}

#[test]
fn multitask_training_lowers_held_out_loss() {
    let train = tasks(20, 200, 1);
    let held_out = tasks(5, 200, 2);
    let mut m = model(3);
    let before = evaluate_mse(&m, &held_out, 0..held_out.len()).unwrap();
    let cfg = MultiTaskConfig {
        epochs: 30,
        batch_size: 64,
        lr: 3e-3,
        seed: 4,
    };
    let mut calls = 0;
    let report = train_multitask(&mut m, &train, &cfg, &mut |p| {
        calls += 1;
        assert!(p.loss.is_finite() && p.done <= p.per_epoch && p.epoch < p.epochs);
    })
    .unwrap();
    assert_eq!(calls, 30 * train.len().div_ceil(64));
    let after = evaluate_mse(&m, &held_out, 0..held_out.len()).unwrap();
    assert!(after < 0.2 * before, "held-out MSE {before} -> {after}");
    let first = report.epoch_losses[0];
    let last = *report.epoch_losses.last().unwrap();
    assert!(last < 0.5 * first, "training loss {first} -> {last}");
    // Bit-exact safetensors round trip of the trained model.
    let back = MaskedMlp::from_safetensors_bytes(&m.to_safetensors_bytes().unwrap()).unwrap();
    assert_eq!(back, m);
}

fn flat(m: &MaskedMlp) -> Vec<f32> {
    m.layers()
        .iter()
        .flat_map(|l| l.weight().iter().chain(l.bias()).copied())
        .collect()
}

#[test]
fn reptile_moves_weights_toward_adapted_weights_by_epsilon() {
    let data = tasks(1, 256, 5);
    let theta = model(6);
    let run = |eps: f32| {
        let mut m = theta.clone();
        let cfg = ReptileConfig {
            epochs: 1,
            batch_size: 32,
            inner_lr: 0.02,
            inner_epochs: 2,
            outer_lr_start: eps,
            outer_lr_end: eps,
            seed: 7,
        };
        train_reptile(&mut m, &data, &cfg, &mut |_| {}).unwrap();
        flat(&m)
    };
    // ε = 1 lands on the task-adapted weights φ; ε = 0.3 must land 30% of the way there.
    let phi = run(1.0);
    let part = run(0.3);
    let t0 = flat(&theta);
    let mut moved = 0.0f64;
    for i in 0..t0.len() {
        let want = t0[i] + 0.3 * (phi[i] - t0[i]);
        assert!(
            (part[i] - want).abs() <= 1e-6 * (1.0 + want.abs()),
            "param {i}: {} vs {want}",
            part[i]
        );
        moved += f64::from(phi[i] - t0[i]).abs();
    }
    assert!(moved > 1e-2, "inner SGD did not move the weights");
    assert_eq!(run(0.0), t0);
}

#[test]
fn reptile_training_lowers_loss_over_epochs() {
    let data = tasks(10, 128, 8);
    let mut m = model(9);
    let before = evaluate_mse(&m, &data, 0..data.len()).unwrap();
    let cfg = ReptileConfig {
        epochs: 20,
        batch_size: 32,
        ..Default::default()
    };
    train_reptile(&mut m, &data, &cfg, &mut |_| {}).unwrap();
    let after = evaluate_mse(&m, &data, 0..data.len()).unwrap();
    assert!(after < 0.5 * before, "Reptile MSE {before} -> {after}");
}

#[test]
fn training_is_identical_on_1_and_2_threads() {
    let data = tasks(4, 150, 10);
    let go = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let mut m = model(11);
            let cfg = MultiTaskConfig {
                epochs: 3,
                batch_size: 100,
                lr: 1e-3,
                seed: 12,
            };
            train_multitask(&mut m, &data, &cfg, &mut |_| {}).unwrap();
            let mut r = model(13);
            train_reptile(
                &mut r,
                &data,
                &ReptileConfig {
                    epochs: 2,
                    ..Default::default()
                },
                &mut |_| {},
            )
            .unwrap();
            (flat(&m), flat(&r))
        })
    };
    let (a, b) = (go(1), go(2));
    assert!(
        a.0.iter()
            .zip(&b.0)
            .all(|(x, y)| x.to_bits() == y.to_bits())
    );
    assert!(
        a.1.iter()
            .zip(&b.1)
            .all(|(x, y)| x.to_bits() == y.to_bits())
    );
}

#[test]
fn bad_training_input_is_rejected() {
    let data = tasks(2, 10, 1);
    let mut m = init_mlp(&[3, 8, 2], Activation::Relu, 0.5, MaskSpec::Last, 0).unwrap();
    let e = train_multitask(&mut m, &data, &MultiTaskConfig::default(), &mut |_| {}).unwrap_err();
    assert!(matches!(e, smcd_core::Error::ShapeMismatch { .. }), "{e}");
    let e = Dataset::new(vec![0.0; 6], vec![0.0; 4], 2, 2, vec![0, 3]).unwrap_err();
    assert!(matches!(e, smcd_core::Error::ShapeMismatch { .. }), "{e}");
    let e = Dataset::new(vec![0.0; 6], vec![0.0; 6], 2, 2, vec![0, 2]).unwrap_err();
    assert!(
        matches!(
            e,
            smcd_core::Error::InvalidArgument {
                name: "task_offsets",
                ..
            }
        ),
        "{e}"
    );
}
