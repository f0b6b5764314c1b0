//! The learned dynamics model of the quadruped, `[obs, action] → obs delta`: training on
//! collected transitions (inputs and targets standardised, the statistics carried by the
//! model) and its errors against the simulator, one step ahead on held-out episodes and
//! over open-loop rollouts.

use serde::{Deserialize, Serialize};
use smcd_core::train::{MultiTaskConfig, TrainProgress, evaluate_mse, init_mlp, train_multitask};
use smcd_core::{
    Activation, Dataset, Error, Mask, MaskSpec, MaskedMlp, Result, Standardization, Workspace,
};

use super::data::AntDataset;
use super::env::{AntConfig, AntEnv};
use super::observation::OBS_DIM;
use super::{ACTION_DIM, tag};

/// The model's input width, `[obs, action]`.
pub const MODEL_IN: usize = OBS_DIM + ACTION_DIM;

/// [`MaskSpec`] as its text (`last`, `all`, `0,1`) in serialised settings.
mod mask_spec_text {
    use serde::{Deserialize, Deserializer, Serializer};
    use smcd_core::MaskSpec;

    pub fn serialize<S: Serializer>(spec: &MaskSpec, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(spec)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<MaskSpec, D::Error> {
        let text = String::deserialize(d)?;
        text.parse().map_err(serde::de::Error::custom)
    }
}

/// How the dynamics model is built and trained.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DynamicsConfig {
    /// Hidden widths (ReLU).
    pub hidden: Vec<usize>,
    /// Dropout rate of the masked hidden activations (the ones SMCD masks).
    pub dropout: f32,
    /// Which hidden activations carry the dropout masks: the last (default) or all.
    #[serde(default, with = "mask_spec_text")]
    pub masked: MaskSpec,
    /// Training epochs (Adam, the multi-task trainer with one task).
    pub epochs: usize,
    /// Minibatch size.
    pub batch_size: usize,
    /// Adam's learning rate.
    pub lr: f32,
    /// Seed of the initial weights and the minibatches.
    pub seed: u64,
    /// Fraction of the episodes (the last ones) held out of training, in `[0, 1)`.
    pub holdout_fraction: f64,
}

impl Default for DynamicsConfig {
    /// The embedded default: 2 × 256 ReLU, dropout 0.1 on the last hidden layer, 20
    /// epochs of minibatches of 256 at learning rate 1e-3; trains on the default
    /// collection (90,000 transitions after the hold-out) in a few minutes on 2 cores.
    fn default() -> Self {
        DynamicsConfig {
            hidden: vec![256, 256],
            dropout: 0.1,
            masked: MaskSpec::Last,
            epochs: 20,
            batch_size: 256,
            lr: 1e-3,
            seed: 0,
            holdout_fraction: 0.1,
        }
    }
}

impl DynamicsConfig {
    /// The paper's model: 3 × 1024 ReLU, dropout 0.5.
    pub fn paper() -> Self {
        DynamicsConfig {
            hidden: vec![1024, 1024, 1024],
            dropout: 0.5,
            ..Default::default()
        }
    }

    fn validate(&self) -> Result<()> {
        let invalid = |name, reason: String| Err(Error::InvalidArgument { name, reason });
        if self.hidden.is_empty() || self.hidden.contains(&0) {
            return invalid(
                "hidden",
                format!("needs at least one positive width, got {:?}", self.hidden),
            );
        }
        if !(0.0..1.0).contains(&self.holdout_fraction) {
            return invalid(
                "holdout_fraction",
                format!("must lie in [0, 1), got {}", self.holdout_fraction),
            );
        }
        if self.epochs == 0 || self.batch_size == 0 {
            return invalid(
                "epochs",
                format!(
                    "epochs and batch_size must be at least 1, got {} and {}",
                    self.epochs, self.batch_size
                ),
            );
        }
        Ok(())
    }
}

/// What training measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DynamicsReport {
    /// Training transitions.
    pub train_transitions: usize,
    /// Held-out transitions (whole episodes).
    pub holdout_transitions: usize,
    /// Mean training loss of each epoch (with dropout, standardised target units).
    pub epoch_losses: Vec<f32>,
    /// Held-out one-step mean squared error of the eval-mode model, in standardised
    /// target units (1 is the error of always predicting the mean delta).
    pub holdout_mse_standardized: f64,
    /// The same in raw units (mean over the 41 coordinates of the squared delta error).
    pub holdout_mse_raw: f64,
    /// Wall time of training, seconds.
    pub train_seconds: f64,
}

/// Split `data` into training and held-out transitions by episode (the last
/// `holdout_fraction` of the episodes held out), as model inputs and targets.
fn split(data: &AntDataset, holdout_fraction: f64) -> (Dataset, Option<Dataset>) {
    let episodes = data.config().episodes;
    let held = ((episodes as f64) * holdout_fraction).floor() as usize;
    let first_held = (episodes - held) as u32;
    let x = data.model_inputs();
    let (mut tx, mut ty, mut hx, mut hy) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for (i, &e) in data.episodes().iter().enumerate() {
        let (xi, yi) = (
            &x[i * MODEL_IN..(i + 1) * MODEL_IN],
            &data.deltas()[i * OBS_DIM..(i + 1) * OBS_DIM],
        );
        if e < first_held {
            tx.extend_from_slice(xi);
            ty.extend_from_slice(yi);
        } else {
            hx.extend_from_slice(xi);
            hy.extend_from_slice(yi);
        }
    }
    let train = Dataset::single_task(tx, ty, MODEL_IN, OBS_DIM).expect("validated rows");
    let held =
        (!hx.is_empty()).then(|| Dataset::single_task(hx, hy, MODEL_IN, OBS_DIM).expect("rows"));
    (train, held)
}

/// Train the dynamics model on `data`: standardisation fitted on the training episodes,
/// weights from `config.seed`, the multi-task trainer over one task. `progress` sees
/// every minibatch.
pub fn train_dynamics(
    data: &AntDataset,
    config: &DynamicsConfig,
    progress: &mut dyn FnMut(&TrainProgress),
) -> Result<(MaskedMlp, DynamicsReport)> {
    config.validate()?;
    let (train, held) = split(data, config.holdout_fraction);
    if train.len() < config.batch_size {
        return Err(Error::InvalidArgument {
            name: "batch_size",
            reason: format!(
                "{} exceeds the {} training transitions",
                config.batch_size,
                train.len()
            ),
        });
    }
    let st = Standardization::fit(train.x(), train.y(), MODEL_IN, OBS_DIM)?;
    let mut widths = vec![MODEL_IN];
    widths.extend(&config.hidden);
    widths.push(OBS_DIM);
    let mut model = init_mlp(
        &widths,
        Activation::Relu,
        config.dropout,
        config.masked.clone(),
        config.seed,
    )?
    .with_standardization(Some(st.clone()))?;
    let start = std::time::Instant::now();
    let report = train_multitask(
        &mut model,
        &train,
        &MultiTaskConfig {
            epochs: config.epochs,
            batch_size: config.batch_size,
            lr: config.lr,
            seed: config.seed,
        },
        progress,
    )?;
    let train_seconds = start.elapsed().as_secs_f64();
    let (mse_std, mse_raw, n_held) = match &held {
        None => (f64::NAN, f64::NAN, 0),
        Some(h) => {
            let raw = f64::from(evaluate_mse(&model, h, 0..h.len())?);
            // In the network's units: the bare network on the standardised hold-out.
            let net = model.clone().with_standardization(None)?;
            let hs = h.standardized(&st)?;
            let std = f64::from(evaluate_mse(&net, &hs, 0..hs.len())?);
            (std, raw, h.len())
        }
    };
    Ok((
        model,
        DynamicsReport {
            train_transitions: train.len(),
            holdout_transitions: n_held,
            epoch_losses: report.epoch_losses,
            holdout_mse_standardized: mse_std,
            holdout_mse_raw: mse_raw,
            train_seconds,
        },
    ))
}

/// The open-loop error of a model against the simulator: from `episodes` reset states
/// (intact robot), the same uniform random actions drive the simulator and the model
/// (`s ← s + f([s, a])`, eval mode) for `steps` steps.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RolloutError {
    /// Rollouts averaged.
    pub episodes: usize,
    /// Steps per rollout.
    pub steps: usize,
    /// Per step `t = 1 ..= steps`, the root mean square over rollouts and the 41
    /// coordinates of the predicted minus the simulated observation, each coordinate
    /// divided by the standard deviation of its one-step delta (the model's target
    /// scale), so that coordinates of every scale count alike.
    pub rmse_per_step: Vec<f64>,
    /// Per step, the mean absolute error of the torso's forward position (m), the
    /// coordinate the reward reads.
    pub com_x_abs_error_m: Vec<f64>,
}

/// [`RolloutError`] of `model` over `episodes` rollouts of `steps` steps from `seed`.
pub fn open_loop_error(
    model: &MaskedMlp,
    episodes: usize,
    steps: usize,
    seed: u64,
) -> Result<RolloutError> {
    let scale: Vec<f32> = match model.standardization() {
        Some(st) => st.out_std().to_vec(),
        None => vec![1.0; OBS_DIM],
    };
    let mut sq = vec![0.0f64; steps];
    let mut com = vec![0.0f64; steps];
    let mut ws = Workspace::default();
    let mut delta = [0.0f32; OBS_DIM];
    for e in 0..episodes {
        let mut env = AntEnv::new(AntConfig::default(), seed.wrapping_add(e as u64))?;
        let mut sim = env.reset();
        let mut pred = sim;
        let mut rng = tag::stream(seed, tag::ACTIONS, e as u64, 0x0e1);
        for t in 0..steps {
            let action: [f32; ACTION_DIM] =
                std::array::from_fn(|_| (2.0 * rng.uniform() - 1.0) as f32);
            sim = env.step(&action)?.observation;
            let mut x = [0.0f32; MODEL_IN];
            x[..OBS_DIM].copy_from_slice(&pred);
            x[OBS_DIM..].copy_from_slice(&action);
            model.forward_into(&x, 1, Mask::Eval, &mut delta, &mut ws)?;
            for (p, d) in pred.iter_mut().zip(&delta) {
                *p += d;
            }
            for j in 0..OBS_DIM {
                let err = f64::from((pred[j] - sim[j]) / scale[j]);
                sq[t] += err * err;
            }
            com[t] +=
                f64::from((pred[super::observation::COM_X] - sim[super::observation::COM_X]).abs());
        }
    }
    let n = episodes.max(1) as f64;
    Ok(RolloutError {
        episodes,
        steps,
        rmse_per_step: sq
            .iter()
            .map(|s| (s / (n * OBS_DIM as f64)).sqrt())
            .collect(),
        com_x_abs_error_m: com.iter().map(|c| c / n).collect(),
    })
}
