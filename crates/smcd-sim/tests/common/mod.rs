//! Helpers shared by the integration tests: small trained models of the two-link arm.
#![allow(dead_code)]

use smcd_core::{Activation, MaskSpec, MaskedMlp, MultiTaskConfig, train};
use smcd_sim::{BabblingConfig, TaskDistribution, babbling_dataset};

/// A `2 → width → width → 2` ReLU network (dropout 0.5 on the last hidden layer) trained
/// by multi-task Adam (lr 1e-3, batch 64) on `n_tasks × episodes × 10` babbling samples.
pub fn trained_model(
    width: usize,
    n_tasks: usize,
    episodes: usize,
    epochs: usize,
    tasks: TaskDistribution,
    seed: u64,
) -> MaskedMlp {
    let data = babbling_dataset(&BabblingConfig {
        n_tasks,
        episodes_per_task: episodes,
        steps_per_episode: 10,
        tasks,
        seed,
        ..Default::default()
    })
    .unwrap();
    let mut model = train::init_mlp(
        &[2, width, width, 2],
        Activation::Relu,
        0.5,
        MaskSpec::Last,
        seed,
    )
    .unwrap();
    let config = MultiTaskConfig {
        epochs,
        batch_size: 64,
        lr: 1e-3,
        seed,
    };
    train::train_multitask(&mut model, &data, &config, &mut |_| {}).unwrap();
    model
}
