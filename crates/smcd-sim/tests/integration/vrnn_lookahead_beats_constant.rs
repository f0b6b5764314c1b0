//! LV+N (a VRNN trained on length-2 windows of two-link babbling) predicts the next steps
//! of its training arms, after a burn-in on a fresh trajectory of each, far better than
//! a constant prediction (the training data's mean end effector), for every latent
//! estimate and burn-in; and one observation tells the model something about the arm.

use smcd_core::vrnn::{LatentEstimate, Vrnn, VrnnAdapter, VrnnConfig, VrnnTrainConfig, train_vrnn};
use smcd_core::{Adapter, Dataset};
use smcd_sim::{BabblingConfig, babbling_dataset};

/// Mean over `n_tasks` training arms of the MSE of the `lookahead` steps after
/// `burn_in` observations of a trajectory the model was not trained on.
fn lookahead_mse(
    adapter: &mut dyn Adapter,
    babbling: &BabblingConfig,
    burn_in: usize,
    lookahead: usize,
) -> f64 {
    let mut total = 0.0;
    for t in 0..babbling.n_tasks {
        // Episode index past the training episodes: the same arm, a new trajectory.
        let traj = babbling.episode(t, babbling.episodes_per_task);
        adapter.reset().unwrap();
        for s in 0..burn_in {
            adapter.observe(traj.q(s), traj.obs(s)).unwrap();
        }
        let mut y = [0.0f32; 2];
        for s in burn_in..burn_in + lookahead {
            adapter.predict_into(traj.q(s), &mut y).unwrap();
            let truth = traj.truth(s);
            total += (0..2)
                .map(|j| f64::from(y[j] - truth[j]).powi(2))
                .sum::<f64>()
                / (2 * lookahead) as f64;
        }
    }
    total / babbling.n_tasks as f64
}

fn mean_end_effector(data: &Dataset) -> [f32; 2] {
    [0, 1].map(|j| {
        let s: f64 = data
            .y()
            .iter()
            .skip(j)
            .step_by(2)
            .map(|&v| f64::from(v))
            .sum();
        (s / data.len() as f64) as f32
    })
}

#[test]
fn vrnn_lookahead_beats_a_constant_on_training_arms() {
    let babbling = BabblingConfig {
        n_tasks: 40,
        episodes_per_task: 20,
        steps_per_episode: 12,
        seed: 3,
        ..Default::default()
    };
    let data = babbling_dataset(&babbling).unwrap();
    let config = VrnnConfig {
        state_dim: 32,
        feature_dim: 32,
        hidden_width: 64,
        ..Default::default()
    };
    let mut model = Vrnn::init(config, 1).unwrap();
    let train = VrnnTrainConfig {
        epochs: 24,
        lr: 3e-3,
        seed: 2,
        ..Default::default()
    };
    let report = train_vrnn(&mut model, &data, &train, &mut |_| {}).unwrap();
    let model = std::sync::Arc::new(model);

    let mean = mean_end_effector(&data);
    let mut constant_mse = 0.0;
    for t in 0..babbling.n_tasks {
        let traj = babbling.episode(t, babbling.episodes_per_task);
        for s in 4..12 {
            constant_mse += (0..2)
                .map(|j| f64::from(mean[j] - traj.truth(s)[j]).powi(2))
                .sum::<f64>()
                / 16.0;
        }
    }
    constant_mse /= babbling.n_tasks as f64;
    eprintln!(
        "-ELBO/step {:?}, recon MSE {:?}; constant prediction MSE {constant_mse:.4}",
        report.epoch_losses.last(),
        report.epoch_mse.last()
    );
    let mut prior = f64::NAN;
    for estimate in [
        LatentEstimate::PosteriorMean,
        LatentEstimate::PriorMean,
        LatentEstimate::RecentPriorMean { observations: 1 },
    ] {
        let mut lvn = VrnnAdapter::new(std::sync::Arc::clone(&model), estimate).unwrap();
        for burn_in in [0, 1, 4] {
            let mse = lookahead_mse(&mut lvn, &babbling, burn_in, 12 - burn_in);
            eprintln!("{estimate:?}, burn-in {burn_in}: look-ahead MSE {mse:.4}");
            assert!(
                mse < 0.25 * constant_mse,
                "{estimate:?}, burn-in {burn_in}: {mse} vs constant {constant_mse}"
            );
            if burn_in == 0 {
                prior = mse;
            }
            if burn_in == 1 && estimate != LatentEstimate::PosteriorMean {
                assert!(
                    mse < prior,
                    "{estimate:?}: one observation {mse} vs none {prior}"
                );
            }
        }
    }
}
