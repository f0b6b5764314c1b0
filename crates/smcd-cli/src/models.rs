//! The models of the two-link arm: their training configuration ([`TrainSpec`] for the
//! dropout MLPs, [`VrnnSpec`] for the VRNN of LV+N), training with a progress bar, and the
//! files: safetensors weights with a JSON sidecar.
//!
//! The sidecar (`<model>.json`) holds the full training configuration and what training
//! did; `smcd run` compares it with the configuration it wants and reuses the model when
//! they are equal (a model cache keyed by its training configuration). [`ModelSpec`] is
//! what the two kinds share for that.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Deserializer, Serialize, Serializer};
use smcd_core::train::{self, Dataset};
use smcd_core::vrnn::{
    Vrnn, VrnnConfig, VrnnEvaluation, VrnnTrainConfig, evaluate_vrnn, train_vrnn,
};
use smcd_core::{Activation, MaskSpec, MaskedMlp, MultiTaskConfig, ReptileConfig};
use smcd_sim::methods::Training;
use smcd_sim::two_link::{BabblingConfig, babbling_dataset, heldout_babbling};

use crate::cli::{Task, TrainOptions};
use crate::progress::Reporter;
use crate::results::as_json_value;

/// Format tag of a dropout MLP's sidecar.
pub const SIDECAR_FORMAT: &str = "smcd-train/1";
/// Format tag of a VRNN's sidecar.
pub const VRNN_SIDECAR_FORMAT: &str = "smcd-train-vrnn/1";

/// Epochs of the VRNN of `smcd run` (and `smcd train --method vrnn` by default).
pub const VRNN_EPOCHS: usize = 30;

/// Everything that determines a trained model: data, network, optimiser, seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainSpec {
    /// The task.
    pub task: Task,
    /// Multi-task or Reptile.
    pub method: Training,
    /// The motor-babbling training set.
    pub data: BabblingConfig,
    /// Layer widths, input to output.
    pub widths: Vec<usize>,
    /// Hidden activation.
    pub activation: Activation,
    /// Dropout rate p.
    pub dropout: f32,
    /// Which hidden layers carry dropout (written as its name: `"last"`).
    #[serde(serialize_with = "display", deserialize_with = "from_str")]
    pub masked: MaskSpec,
    /// Seed of the initial weights.
    pub init_seed: u64,
    /// Multi-task settings (method = multitask).
    pub multitask: Option<MultiTaskConfig>,
    /// Reptile settings (method = reptile).
    pub reptile: Option<ReptileConfig>,
}

impl TrainSpec {
    /// The specification for `method` from command-line options and a seed. The seed fixes
    /// the data, the initial weights and the training streams; M and R models trained with
    /// the same seed see the same data.
    pub fn new(task: Task, method: Training, opts: &TrainOptions, seed: u64) -> Result<Self> {
        if opts.hidden == 0 || opts.depth == 0 {
            bail!("--hidden and --depth must be at least 1");
        }
        if !(0.0..1.0).contains(&opts.dropout) {
            bail!("--dropout must lie in [0, 1), got {}", opts.dropout);
        }
        let epochs = opts.epochs.unwrap_or(20);
        if epochs == 0 || opts.batch_size == 0 {
            bail!("--epochs and --batch-size must be at least 1");
        }
        let mut widths = vec![2];
        widths.extend(std::iter::repeat_n(opts.hidden, opts.depth));
        widths.push(2);
        let data = babbling_config(opts, seed);
        let (multitask, reptile) = match method {
            Training::Multitask => (
                Some(MultiTaskConfig {
                    epochs,
                    batch_size: opts.batch_size,
                    lr: opts.lr.unwrap_or(1e-3),
                    seed,
                }),
                None,
            ),
            Training::Reptile => (
                None,
                Some(ReptileConfig {
                    epochs,
                    batch_size: opts.batch_size,
                    inner_lr: opts.lr.unwrap_or(0.02),
                    inner_epochs: opts.inner_epochs,
                    outer_lr_start: opts.outer_lr,
                    outer_lr_end: 0.0,
                    seed,
                }),
            ),
        };
        Ok(TrainSpec {
            task,
            method,
            data,
            widths,
            activation: Activation::Relu,
            dropout: opts.dropout,
            masked: opts.masked.clone(),
            init_seed: seed,
            multitask,
            reptile,
        })
    }

    /// The untrained network.
    fn init(&self) -> Result<MaskedMlp> {
        Ok(train::init_mlp(
            &self.widths,
            self.activation,
            self.dropout,
            self.masked.clone(),
            self.init_seed,
        )?)
    }

    /// "M" or "R", the paper's prefix.
    pub fn prefix(&self) -> &'static str {
        self.method.prefix()
    }
}

/// The training set of `opts`: the same for every model trained with the same seed.
fn babbling_config(opts: &TrainOptions, seed: u64) -> BabblingConfig {
    BabblingConfig {
        n_tasks: opts.tasks,
        episodes_per_task: opts.episodes,
        steps_per_episode: opts.episode_steps,
        seed,
        ..Default::default()
    }
}

/// Everything that determines a trained VRNN (LV+N): data, network, training, seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VrnnSpec {
    /// The task.
    pub task: Task,
    /// The motor-babbling training set (the M and R models' with the same seed).
    pub data: BabblingConfig,
    /// The network.
    pub config: VrnnConfig,
    /// Seed of the initial weights.
    pub init_seed: u64,
    /// The ELBO's training.
    pub training: VrnnTrainConfig,
}

impl VrnnSpec {
    /// The specification from command-line options and a seed: the network is
    /// [`VrnnConfig::default`] (about the multi-task model's parameter count) with
    /// `--latent`; data and seeds as [`TrainSpec::new`]'s.
    pub fn new(task: Task, opts: &TrainOptions, seed: u64) -> Result<Self> {
        let epochs = opts.epochs.unwrap_or(VRNN_EPOCHS);
        if epochs == 0 || opts.batch_size == 0 || opts.seq_len == 0 || opts.latent == 0 {
            bail!("--epochs, --batch-size, --seq-len and --latent must be at least 1");
        }
        Ok(VrnnSpec {
            task,
            data: babbling_config(opts, seed),
            config: VrnnConfig {
                latent_dim: opts.latent,
                ..Default::default()
            },
            init_seed: seed,
            training: VrnnTrainConfig {
                epochs,
                batch_size: opts.batch_size,
                lr: opts.lr.unwrap_or(1e-3),
                seq_len: opts.seq_len,
                seed,
            },
        })
    }
}

/// Serialise through `Display` (a name, as the command line writes it).
fn display<T: std::fmt::Display, S: Serializer>(v: &T, s: S) -> Result<S::Ok, S::Error> {
    s.collect_str(v)
}

/// Deserialise through `FromStr`.
fn from_str<'de, T, D>(d: D) -> Result<T, D::Error>
where
    T: std::str::FromStr,
    T::Err: std::fmt::Display,
    D: Deserializer<'de>,
{
    let s = String::deserialize(d)?;
    s.parse().map_err(serde::de::Error::custom)
}

/// What a training run did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainSummary {
    /// Training samples.
    pub samples: usize,
    /// Parameters of the network.
    pub n_params: usize,
    /// Mask dimension D.
    pub mask_dim: usize,
    /// Mean training loss (with dropout) of every epoch.
    pub epoch_losses: Vec<f32>,
    /// Eval-mode MSE on held-out arms (fresh tasks from the same distribution).
    pub heldout_mse: f32,
    /// Samples per second over the whole training run.
    pub samples_per_s: f64,
    /// Samples per second of the median epoch after the first, as `train_peer.py`
    /// times PyTorch (the whole run's rate with a single epoch).
    pub steady_samples_per_s: f64,
    /// Wall time of every epoch, in seconds.
    pub epoch_seconds: Vec<f64>,
    /// Wall time.
    pub seconds: f64,
}

/// What a VRNN's training run did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VrnnSummary {
    /// Training samples.
    pub samples: usize,
    /// Parameters of the network.
    pub n_params: usize,
    /// The negative ELBO per step of every epoch.
    pub epoch_losses: Vec<f32>,
    /// Its KL part per step, every epoch (near 0: the latent is not used).
    pub epoch_kl: Vec<f32>,
    /// The decoder's squared error per output at the sampled latent, every epoch.
    pub epoch_mse: Vec<f32>,
    /// The bound and the reconstruction error on held-out arms (the MLPs' held-out set),
    /// in windows of the training length.
    pub heldout: VrnnEvaluation,
    /// Window steps per second over the whole training run.
    pub samples_per_s: f64,
    /// Wall time of every epoch, in seconds.
    pub epoch_seconds: Vec<f64>,
    /// Wall time.
    pub seconds: f64,
}

/// What a kind of model brings to the cache: its weights file, its training
/// configuration and summary, and its sidecar's format tag.
pub trait ModelSpec: Serialize + DeserializeOwned + PartialEq + Clone {
    /// The trained model.
    type Model;
    /// What training did.
    type Summary: Serialize + DeserializeOwned + Clone;
    /// The sidecar's `format`.
    const FORMAT: &'static str;
    /// Read the weights.
    fn load(path: &Path) -> smcd_core::Result<Self::Model>;
    /// Write the weights.
    fn save(model: &Self::Model, path: &Path) -> smcd_core::Result<()>;
}

impl ModelSpec for TrainSpec {
    type Model = MaskedMlp;
    type Summary = TrainSummary;
    const FORMAT: &'static str = SIDECAR_FORMAT;
    fn load(path: &Path) -> smcd_core::Result<MaskedMlp> {
        MaskedMlp::load(path)
    }
    fn save(model: &MaskedMlp, path: &Path) -> smcd_core::Result<()> {
        model.save(path)
    }
}

impl ModelSpec for VrnnSpec {
    type Model = Vrnn;
    type Summary = VrnnSummary;
    const FORMAT: &'static str = VRNN_SIDECAR_FORMAT;
    fn load(path: &Path) -> smcd_core::Result<Vrnn> {
        Vrnn::load(path)
    }
    fn save(model: &Vrnn, path: &Path) -> smcd_core::Result<()> {
        model.save(path)
    }
}

/// The sidecar file next to a model.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(bound(deserialize = "S: ModelSpec"))]
pub struct Sidecar<S: ModelSpec> {
    /// [`ModelSpec::FORMAT`].
    pub format: String,
    /// smcd version that wrote it.
    pub version: String,
    /// The training configuration (written as the results' records are: sorted keys,
    /// widened `f32`s).
    #[serde(serialize_with = "as_json_value")]
    pub spec: S,
    /// What training did.
    pub summary: S::Summary,
}

/// `model.safetensors` → `model.safetensors.json`.
pub fn sidecar_path(model: &Path) -> PathBuf {
    let mut s = model.as_os_str().to_owned();
    s.push(".json");
    PathBuf::from(s)
}

/// A held-out set for reporting: arms the training of `data` never saw.
fn heldout_dataset(data: &BabblingConfig) -> Result<Dataset> {
    Ok(babbling_dataset(&heldout_babbling(data))?)
}

/// Train the model `spec` describes on `data` (which must be `spec.data`'s dataset).
pub fn train_model(
    spec: &TrainSpec,
    data: &Dataset,
    reporter: &Reporter,
) -> Result<(MaskedMlp, TrainSummary)> {
    let mut model = spec.init()?;
    let label = format!("train {}", spec.prefix());
    let epochs = spec
        .multitask
        .as_ref()
        .map(|c| c.epochs)
        .or(spec.reptile.as_ref().map(|c| c.epochs))
        .unwrap_or(0);
    let stage = reporter.bar(&label, epochs as u64);
    let bar = stage.bar().clone();
    let mut progress = |p: &train::TrainProgress| {
        if p.done == p.per_epoch {
            bar.set_position(p.epoch as u64 + 1);
        }
        if p.done.is_multiple_of(16) || p.done == p.per_epoch {
            bar.set_message(format!("loss {:.4}", p.loss));
        }
    };
    let report = match (spec.method, &spec.multitask, &spec.reptile) {
        (Training::Multitask, Some(c), _) => {
            train::train_multitask(&mut model, data, c, &mut progress)?
        }
        (Training::Reptile, _, Some(c)) => {
            train::train_reptile(&mut model, data, c, &mut progress)?
        }
        _ => bail!("the training configuration lacks the settings of its method"),
    };
    let heldout = heldout_dataset(&spec.data)?;
    let heldout_mse = train::evaluate_mse(&model, &heldout, 0..heldout.len())?;
    let last = report.epoch_losses.last().copied().unwrap_or(f32::NAN);
    let seconds = stage
        .finish(format!(
            "{} epochs, loss {last:.4}, held-out MSE {heldout_mse:.4}",
            report.epoch_losses.len()
        ))
        .as_secs_f64();
    let summary = TrainSummary {
        samples: data.len(),
        n_params: model.n_params(),
        mask_dim: model.mask_dim(),
        epoch_losses: report.epoch_losses,
        heldout_mse,
        samples_per_s: report.samples_per_s,
        steady_samples_per_s: report.steady_samples_per_s,
        epoch_seconds: report.epoch_seconds,
        seconds,
    };
    Ok((model, summary))
}

/// Write the model and its sidecar.
pub fn save_model<S: ModelSpec>(
    path: &Path,
    model: &S::Model,
    spec: &S,
    summary: &S::Summary,
) -> Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    S::save(model, path).with_context(|| format!("writing {}", path.display()))?;
    let sidecar = Sidecar {
        format: S::FORMAT.into(),
        version: env!("CARGO_PKG_VERSION").into(),
        spec: spec.clone(),
        summary: summary.clone(),
    };
    let side = sidecar_path(path);
    std::fs::write(&side, serde_json::to_string_pretty(&sidecar)? + "\n")
        .with_context(|| format!("writing {}", side.display()))?;
    Ok(())
}

/// Why a cached model cannot be used, or the model and its summary.
pub enum Cached<S: ModelSpec> {
    /// The model on disk was trained with exactly this configuration.
    Hit(S::Model, S::Summary),
    /// It must be (re)trained, for this reason.
    Miss(String),
}

/// Look for a model at `path` trained with `spec`.
pub fn load_cached<S: ModelSpec>(path: &Path, spec: &S) -> Result<Cached<S>> {
    let side = sidecar_path(path);
    if !path.exists() || !side.exists() {
        return Ok(Cached::Miss("no cached model".into()));
    }
    let text =
        std::fs::read_to_string(&side).with_context(|| format!("reading {}", side.display()))?;
    let value: serde_json::Value = match serde_json::from_str(&text) {
        Ok(v) => v,
        Err(e) => return Ok(Cached::Miss(format!("unreadable sidecar ({e})"))),
    };
    match value["format"].as_str() {
        Some(f) if f == S::FORMAT => {}
        other => {
            return Ok(Cached::Miss(format!(
                "sidecar format {}",
                other.unwrap_or("missing")
            )));
        }
    }
    let sidecar: Sidecar<S> = match serde_json::from_value(value) {
        Ok(s) => s,
        Err(e) => return Ok(Cached::Miss(format!("unreadable sidecar ({e})"))),
    };
    if sidecar.spec != *spec {
        return Ok(Cached::Miss("the training configuration changed".into()));
    }
    match S::load(path) {
        Ok(model) => Ok(Cached::Hit(model, sidecar.summary)),
        Err(e) => Ok(Cached::Miss(format!("unreadable weights ({e})"))),
    }
}

/// Train the VRNN `spec` describes on `data` (which must be `spec.data`'s dataset).
pub fn train_vrnn_model(
    spec: &VrnnSpec,
    data: &Dataset,
    reporter: &Reporter,
) -> Result<(Vrnn, VrnnSummary)> {
    let mut model = Vrnn::init(spec.config.clone(), spec.init_seed)?;
    let stage = reporter.bar("train LV", spec.training.epochs as u64);
    let bar = stage.bar().clone();
    let mut progress = |p: &train::TrainProgress| {
        if p.done == p.per_epoch {
            bar.set_position(p.epoch as u64 + 1);
        }
        if p.done.is_multiple_of(16) || p.done == p.per_epoch {
            bar.set_message(format!("-ELBO/step {:.4}", p.loss));
        }
    };
    let report = train_vrnn(&mut model, data, &spec.training, &mut progress)?;
    let heldout = evaluate_vrnn(&model, &heldout_dataset(&spec.data)?, spec.training.seq_len)?;
    let last = |v: &[f32]| v.last().copied().unwrap_or(f32::NAN);
    let seconds = stage
        .finish(format!(
            "{} epochs, -ELBO/step {:.4} (KL {:.4}), held-out reconstruction MSE {:.4}",
            report.epoch_losses.len(),
            last(&report.epoch_losses),
            last(&report.epoch_kl),
            heldout.recon_mse
        ))
        .as_secs_f64();
    let summary = VrnnSummary {
        samples: data.len(),
        n_params: model.n_params(),
        epoch_losses: report.epoch_losses,
        epoch_kl: report.epoch_kl,
        epoch_mse: report.epoch_mse,
        heldout,
        samples_per_s: report.samples_per_s,
        epoch_seconds: report.epoch_seconds,
        seconds,
    };
    Ok((model, summary))
}

/// Load a VRNN given on the command line (`--lv`), with a clear error.
pub fn load_vrnn(path: &Path) -> Result<Vrnn> {
    if !path.exists() {
        bail!("model file {} does not exist", path.display());
    }
    Vrnn::load(path).with_context(|| format!("loading VRNN {}", path.display()))
}

/// Load a model given on the command line, with a clear error.
pub fn load_model(path: &Path) -> Result<MaskedMlp> {
    if !path.exists() {
        bail!("model file {} does not exist", path.display());
    }
    MaskedMlp::load(path).with_context(|| format!("loading model {}", path.display()))
}
