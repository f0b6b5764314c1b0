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

/// A drone study small enough for a debug-build test: 4 known operators × (2 training +
/// 1 held-out) landings, 2 unknown operators × 2, `16 → 32 → 32 → 4` networks trained for
/// 2 epochs, 2 × 2 filter candidates of 64 particles, two burn-in ratios each.
pub fn tiny_drone_study() -> smcd_sim::drone::DroneStudyConfig {
    use smcd_sim::drone::{
        BehaviourConfig, DatasetConfig, DroneLookaheadConfig, DroneStudyConfig, InterpretConfig,
        SelectionConfig,
    };
    let mut models = BehaviourConfig {
        hidden_widths: vec![32, 32],
        ..Default::default()
    };
    models.multitask.epochs = 2;
    models.reptile.epochs = 2;
    let mut selection = SelectionConfig {
        n_particles: vec![64],
        flip_probs: vec![0.01, 0.03],
        sigma_obs: vec![0.1, 0.2],
        gd_lrs: vec![1e-4, 1e-3],
        ..Default::default()
    };
    selection.base.filter.n_particles = 64;
    DroneStudyConfig {
        dataset: DatasetConfig {
            n_known_operators: 4,
            n_unknown_operators: 2,
            train_per_operator: 2,
            heldout_per_operator: 1,
            unknown_per_operator: 2,
            seed: 5,
            ..Default::default()
        },
        models,
        selection,
        lookahead: DroneLookaheadConfig {
            burn_in_ratios: vec![0.1, 0.4],
            horizon_ratios: vec![0.1, 0.3],
            seed: 6,
        },
        interpret: InterpretConfig {
            burn_in_ratios: vec![0.3, 0.8],
            k: 3,
            ..Default::default()
        },
    }
}

/// A quadruped dynamics model small enough for a debug-build test: 8 random-action
/// episodes of 50 steps (the last one held out), `49 → 32 → 41` ReLU with dropout 0.5 on
/// the hidden layer, 2 epochs. Returns the data too.
pub fn tiny_ant_model() -> (std::sync::Arc<MaskedMlp>, smcd_sim::ant::AntDataset) {
    use smcd_sim::ant::{CollectConfig, DynamicsConfig, collect, train_dynamics};
    let data = collect(
        &CollectConfig {
            episodes: 8,
            steps_per_episode: 50,
            ..Default::default()
        },
        &|_, _| {},
    )
    .unwrap();
    let (model, _) = train_dynamics(
        &data,
        &DynamicsConfig {
            hidden: vec![32],
            dropout: 0.5,
            epochs: 2,
            batch_size: 64,
            holdout_fraction: 0.125,
            ..Default::default()
        },
        &mut |_| {},
    )
    .unwrap();
    (std::sync::Arc::new(model), data)
}

/// The crippled-leg experiment at its smallest: all 18 cells, 2 episodes of 4 steps,
/// horizon 3, 16 particles.
pub fn tiny_ant_experiment() -> smcd_sim::ant::ExperimentConfig {
    let mut config = smcd_sim::ant::ExperimentConfig {
        episodes: 2,
        steps: 4,
        horizon: 3,
        seed: 5,
        ..Default::default()
    };
    config.adaptation.filter.n_particles = 16;
    config
}
