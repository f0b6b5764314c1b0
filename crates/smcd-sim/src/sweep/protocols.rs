//! The protocols a sweep can run, each declaring its parameters (with types and valid
//! ranges) and its metrics, and running one cell.
//!
//! A protocol is a [`SweepProtocol`]; [`Protocol`] names the ones smcd has, the two-link
//! arm's three:
//!
//! - [`Protocol::Train`]: train a model (multi-task or Reptile) with the cell's settings;
//!   metric `heldout_mse`, the eval-mode MSE on fresh arms (appendix A.1, Fig. 1);
//! - [`Protocol::Filter`]: train a model, then run the look-ahead protocol with the cell's
//!   filter settings; metric `mse`, SMCD's look-ahead MSE after `burn_in` steps over the
//!   next `lookahead` (appendix A.2, Fig. 2);
//! - [`Protocol::Control`]: train the M and R models, then run the control experiment of
//!   appendix A.4 for all eight methods under the cell's time step, target speed and
//!   feedback; metrics per method and where Fig. 4's ordering holds.
//!
//! Another task (the drone, the quadruped) adds a variant and a type implementing
//! [`SweepProtocol`]; the sweep machinery, the command line and Python need nothing else.
//!
//! ## Seeds
//! A cell's models are trained under the sweep's seed `s` (data, initial weights,
//! shuffles); the look-ahead protocol runs under `s + 1` and the control experiment under
//! `s + 2`, as `smcd run` does, so a cell with `smcd run`'s settings repeats its numbers.

use std::collections::BTreeMap;
use std::fmt;
use std::str::FromStr;
use std::sync::Arc;

use serde::{Deserialize, Serialize};
use smcd_core::{Error, FilterConfig, GdConfig, MaskedMlp, PredictMode, Result, train};

use super::models::{ModelSpec, TwoLinkTraining};
use super::param::{Cell, ParamKind, ParamSpec, Value};
use crate::control::{ControlConfig, Feedback};
use crate::experiments::{
    ControlExperimentConfig, LookaheadConfig, control_experiment, lookahead_grid,
};
use crate::methods::{
    Adaptation, AdaptationConfig, ArmMethod, ArmMethodFactory, LabelStyle, LearnedMethod, Models,
    Training,
};
use crate::oracle::OraclePfConfig;
use crate::protocol::{NoObserver, no_progress};

/// A cell's metrics, by name.
pub type Metrics = BTreeMap<String, f64>;

/// One metric of a protocol.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MetricSpec {
    /// Its name in a row's `metrics`.
    pub name: String,
    /// What it measures, with its unit.
    pub doc: String,
    /// Whether smaller is better (errors) or larger (margins).
    pub lower_is_better: bool,
}

/// What a protocol provides to be swept.
///
/// A cell is a value for every parameter in [`SweepProtocol::params`]; the sweep checks
/// each value against its declaration, then every cell with
/// [`SweepProtocol::check_cell`], before any cell runs. It trains each distinct model of
/// [`SweepProtocol::models`] once and hands them to [`SweepProtocol::run_cell`] in the
/// same order. A cell must be deterministic given its parameters, its seed and its models,
/// whatever the thread count.
pub trait SweepProtocol: Sync {
    /// The name (`train`), as the command line and rows write it.
    fn name(&self) -> &'static str;
    /// One sentence on what a cell does.
    fn about(&self) -> &'static str;
    /// The parameters, in the order a grid nests them (the first varies slowest).
    fn params(&self) -> &'static [ParamSpec];
    /// The metrics of a cell; the first is the one figures show unless told otherwise.
    fn metrics(&self) -> Vec<MetricSpec>;
    /// Checks across parameters that their declared ranges cannot express.
    fn check_cell(&self, cell: &Cell, seed: u64) -> Result<()>;
    /// The models the cell needs, trained under `seed`.
    fn models(&self, cell: &Cell, seed: u64) -> Vec<ModelSpec>;
    /// Run the cell with its models (in the order of [`SweepProtocol::models`]).
    fn run_cell(&self, cell: &Cell, seed: u64, models: &[Arc<MaskedMlp>]) -> Result<Metrics>;
}

/// The protocols smcd can sweep.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Protocol {
    /// Training of the two-link arm's models (metric: held-out MSE).
    Train,
    /// Look-ahead prediction with SMCD's filter settings (metric: look-ahead MSE).
    Filter,
    /// The control task's free choices (time step, target speed, feedback).
    Control,
}

impl Protocol {
    /// Every protocol.
    pub const ALL: [Protocol; 3] = [Protocol::Train, Protocol::Filter, Protocol::Control];

    /// Its implementation.
    pub fn implementation(self) -> &'static dyn SweepProtocol {
        match self {
            Protocol::Train => &TrainProtocol,
            Protocol::Filter => &FilterProtocol,
            Protocol::Control => &ControlProtocol,
        }
    }

    /// The name (`train`, `filter`, `control`).
    pub fn name(self) -> &'static str {
        self.implementation().name()
    }

    /// The parameters.
    pub fn params(self) -> &'static [ParamSpec] {
        self.implementation().params()
    }

    /// The parameter called `name` (or with that alias).
    pub fn param(self, name: &str) -> Option<&'static ParamSpec> {
        self.params().iter().find(|p| p.answers_to(name))
    }

    /// The metrics, the figures' default first.
    pub fn metrics(self) -> Vec<MetricSpec> {
        self.implementation().metrics()
    }

    /// The axes of the embedded default sweep: a few values of a few parameters, small
    /// enough to finish in minutes on two cores.
    pub fn default_axes(self) -> Vec<(&'static str, Vec<Value>)> {
        self.params()
            .iter()
            .filter_map(|p| p.sweep_default_values().map(|v| (p.name, v)))
            .collect()
    }
}

impl FromStr for Protocol {
    type Err = Error;
    /// `train`, `filter` or `control`.
    fn from_str(s: &str) -> Result<Self> {
        Protocol::ALL
            .into_iter()
            .find(|p| p.name() == s)
            .ok_or_else(|| Error::InvalidArgument {
                name: "protocol",
                reason: format!("expected one of \"train\", \"filter\", \"control\", got {s:?}"),
            })
    }
}

impl fmt::Display for Protocol {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

// ---------------------------------------------------------------------------------------
// Parameters shared by the protocols (each protocol may change a default or the doc).

const TRAINING: ParamSpec = ParamSpec {
    name: "training",
    aliases: &["method"],
    kind: ParamKind::Choice {
        options: &["multitask", "reptile"],
    },
    unit: "",
    doc: "how the model is trained: multi-task Adam (M) or Reptile (R)",
    default: "multitask",
    sweep_default: None,
};
const LATENT: ParamSpec = ParamSpec {
    name: "latent",
    aliases: &["hidden"],
    kind: ParamKind::Int { min: 1, max: 4096 },
    unit: "units",
    doc: "hidden width d of every hidden layer (the paper's latent dimension; `smcd train --hidden`)",
    default: "128",
    sweep_default: None,
};
const DEPTH: ParamSpec = ParamSpec {
    name: "depth",
    aliases: &[],
    kind: ParamKind::Int { min: 1, max: 8 },
    unit: "layers",
    doc: "hidden layers (the paper's 3-layer network has 2)",
    default: "2",
    sweep_default: None,
};
const DROPOUT: ParamSpec = ParamSpec {
    name: "dropout",
    aliases: &[],
    kind: ParamKind::closed_open(0.0, 1.0),
    unit: "",
    doc: "training dropout rate p (and SMCD's mask prior)",
    default: "0.5",
    sweep_default: None,
};
const LR: ParamSpec = ParamSpec {
    name: "lr",
    aliases: &[],
    kind: ParamKind::open_closed(0.0, 1.0),
    unit: "",
    doc: "learning rate: multi-task Adam's, or Reptile's inner SGD rate (as `smcd train --lr`; Reptile's paper value is 0.02)",
    default: "0.001",
    sweep_default: None,
};
const BATCH_SIZE: ParamSpec = ParamSpec {
    name: "batch_size",
    aliases: &[],
    kind: ParamKind::Int { min: 1, max: 65536 },
    unit: "samples",
    doc: "minibatch size",
    default: "64",
    sweep_default: None,
};
const EPOCHS: ParamSpec = ParamSpec {
    name: "epochs",
    aliases: &[],
    kind: ParamKind::Int { min: 1, max: 10000 },
    unit: "",
    doc: "training epochs (Reptile: outer epochs, each visiting every task)",
    default: "10",
    sweep_default: None,
};
const TASKS: ParamSpec = ParamSpec {
    name: "tasks",
    aliases: &[],
    kind: ParamKind::Int {
        min: 1,
        max: 100_000,
    },
    unit: "arms",
    doc: "training arms (link lengths ~ N(1, 0.3²) clipped to [0.3, 1.7])",
    default: "50",
    sweep_default: None,
};
const EPISODES: ParamSpec = ParamSpec {
    name: "episodes",
    aliases: &[],
    kind: ParamKind::Int {
        min: 1,
        max: 100_000,
    },
    unit: "",
    doc: "motor-babbling episodes per training arm",
    default: "20",
    sweep_default: None,
};
const EPISODE_STEPS: ParamSpec = ParamSpec {
    name: "episode_steps",
    aliases: &[],
    kind: ParamKind::Int { min: 1, max: 1000 },
    unit: "steps",
    doc: "steps per babbling episode",
    default: "10",
    sweep_default: None,
};
const OUTER_LR: ParamSpec = ParamSpec {
    name: "outer_lr",
    aliases: &[],
    kind: ParamKind::closed(0.0, 1.0),
    unit: "",
    doc: "Reptile: outer step size at the start, annealed linearly to 0",
    default: "0.1",
    sweep_default: None,
};
const INNER_EPOCHS: ParamSpec = ParamSpec {
    name: "inner_epochs",
    aliases: &[],
    kind: ParamKind::Int { min: 1, max: 100 },
    unit: "",
    doc: "Reptile: inner epochs over a task's data",
    default: "1",
    sweep_default: None,
};
const PARTICLES: ParamSpec = ParamSpec {
    name: "particles",
    aliases: &[],
    kind: ParamKind::Int {
        min: 1,
        max: 1_000_000,
    },
    unit: "",
    doc: "SMCD's particles N",
    default: "200",
    sweep_default: None,
};
const FLIP_PROB: ParamSpec = ParamSpec {
    name: "flip_prob",
    aliases: &[],
    kind: ParamKind::closed(0.0, 1.0),
    unit: "",
    doc: "SMCD's bit-flip probability q per transition",
    default: "0.01",
    sweep_default: None,
};
const SIGMA_OBS: ParamSpec = ParamSpec {
    name: "sigma_obs",
    aliases: &[],
    kind: ParamKind::open_closed(0.0, 100.0),
    unit: "m",
    doc: "observation noise σ of SMCD's likelihood",
    default: "0.05",
    sweep_default: None,
};

/// Largest training set a cell may ask for (samples), so that a typo fails before any
/// work rather than exhausting memory.
const MAX_TRAINING_SAMPLES: usize = 50_000_000;

/// The training settings of a cell, for `training`.
fn training_of(cell: &Cell, training: Training, seed: u64) -> TwoLinkTraining {
    TwoLinkTraining {
        training,
        hidden: cell.count("latent"),
        depth: cell.count("depth"),
        dropout: cell.float("dropout") as f32,
        lr: cell.float("lr") as f32,
        batch_size: cell.count("batch_size"),
        epochs: cell.count("epochs"),
        tasks: cell.count("tasks"),
        episodes: cell.count("episodes"),
        episode_steps: cell.count("episode_steps"),
        outer_lr: cell.float("outer_lr") as f32,
        inner_epochs: cell.count("inner_epochs"),
        seed,
    }
}

/// The cell's `training` choice.
fn training_choice(cell: &Cell) -> Training {
    cell.text("training")
        .parse()
        .expect("the choice's options are Training's names")
}

fn check_training_size(cell: &Cell) -> Result<()> {
    let samples = cell
        .count("tasks")
        .saturating_mul(cell.count("episodes"))
        .saturating_mul(cell.count("episode_steps"));
    if samples > MAX_TRAINING_SAMPLES {
        return Err(Error::InvalidArgument {
            name: "tasks",
            reason: format!(
                "tasks × episodes × episode_steps = {samples} training samples, more than {MAX_TRAINING_SAMPLES}"
            ),
        });
    }
    Ok(())
}

fn metric(name: &str, doc: &str, lower_is_better: bool) -> MetricSpec {
    MetricSpec {
        name: name.into(),
        doc: doc.into(),
        lower_is_better,
    }
}

// ---------------------------------------------------------------------------------------

/// Training of the two-link models (appendix A.1).
#[derive(Debug, Clone, Copy)]
pub struct TrainProtocol;

const TRAIN_PARAMS: &[ParamSpec] = &[
    TRAINING,
    ParamSpec {
        sweep_default: Some("32,128,512"),
        ..LATENT
    },
    DEPTH,
    ParamSpec {
        sweep_default: Some("0.1,0.3,0.5"),
        ..DROPOUT
    },
    ParamSpec {
        sweep_default: Some("0.0001,0.001"),
        ..LR
    },
    BATCH_SIZE,
    EPOCHS,
    TASKS,
    EPISODES,
    EPISODE_STEPS,
    OUTER_LR,
    INNER_EPOCHS,
];

impl SweepProtocol for TrainProtocol {
    fn name(&self) -> &'static str {
        "train"
    }
    fn about(&self) -> &'static str {
        "train a two-link model on motor-babbling data and measure its eval-mode error on fresh arms"
    }
    fn params(&self) -> &'static [ParamSpec] {
        TRAIN_PARAMS
    }
    fn metrics(&self) -> Vec<MetricSpec> {
        vec![
            metric(
                "heldout_mse",
                "eval-mode MSE (m²) on 50 fresh arms × 10 babbling episodes, as `smcd train` reports it",
                true,
            ),
            metric("train_mse", "eval-mode MSE (m²) on the training set", true),
        ]
    }
    fn check_cell(&self, cell: &Cell, _seed: u64) -> Result<()> {
        check_training_size(cell)
    }
    fn models(&self, cell: &Cell, seed: u64) -> Vec<ModelSpec> {
        vec![ModelSpec::TwoLink(
            training_of(cell, training_choice(cell), seed).spec(),
        )]
    }
    fn run_cell(&self, cell: &Cell, seed: u64, models: &[Arc<MaskedMlp>]) -> Result<Metrics> {
        let spec = training_of(cell, training_choice(cell), seed).spec();
        let model = &models[0];
        let heldout = spec.heldout_data()?;
        let data = spec.training_data()?;
        Ok(Metrics::from([
            (
                "heldout_mse".into(),
                f64::from(train::evaluate_mse(model, &heldout, 0..heldout.len())?),
            ),
            (
                "train_mse".into(),
                f64::from(train::evaluate_mse(model, &data, 0..data.len())?),
            ),
        ]))
    }
}

// ---------------------------------------------------------------------------------------

/// Look-ahead prediction under SMCD's filter settings (appendix A.2).
#[derive(Debug, Clone, Copy)]
pub struct FilterProtocol;

const FILTER_PARAMS: &[ParamSpec] = &[
    ParamSpec {
        sweep_default: Some("50,200,1000"),
        ..PARTICLES
    },
    ParamSpec {
        sweep_default: Some("0.001,0.01,0.05"),
        ..FLIP_PROB
    },
    ParamSpec {
        sweep_default: Some("0.01,0.05,0.1"),
        ..SIGMA_OBS
    },
    ParamSpec {
        name: "heldout_tasks",
        aliases: &[],
        kind: ParamKind::Int {
            min: 1,
            max: 100_000,
        },
        unit: "arms",
        doc: "held-out arms of the look-ahead protocol, one babbling trajectory each",
        default: "50",
        sweep_default: None,
    },
    ParamSpec {
        name: "burn_in",
        aliases: &[],
        kind: ParamKind::Int {
            min: 0,
            max: 10_000,
        },
        unit: "steps",
        doc: "burn-in steps BS the filter observes before its estimate is frozen",
        default: "20",
        sweep_default: None,
    },
    ParamSpec {
        name: "lookahead",
        aliases: &[],
        kind: ParamKind::Int {
            min: 1,
            max: 10_000,
        },
        unit: "steps",
        doc: "look-ahead steps LS predicted after the burn-in (the MSE averages them)",
        default: "20",
        sweep_default: None,
    },
    TRAINING,
    LATENT,
    DEPTH,
    DROPOUT,
    LR,
    BATCH_SIZE,
    EPOCHS,
    ParamSpec {
        default: "100",
        ..TASKS
    },
    EPISODES,
    EPISODE_STEPS,
    OUTER_LR,
    INNER_EPOCHS,
];

impl SweepProtocol for FilterProtocol {
    fn name(&self) -> &'static str {
        "filter"
    }
    fn about(&self) -> &'static str {
        "train a two-link model, then predict held-out arms after a burn-in with SMCD and without adaptation"
    }
    fn params(&self) -> &'static [ParamSpec] {
        FILTER_PARAMS
    }
    fn metrics(&self) -> Vec<MetricSpec> {
        vec![
            metric(
                "mse",
                "SMCD's look-ahead MSE (m²): mean over held-out arms of the MSE over the LS steps after BS burn-in steps",
                true,
            ),
            metric(
                "mse_std",
                "standard deviation over held-out arms of SMCD's per-arm MSE (m²)",
                true,
            ),
            metric(
                "mse_no_adaptation",
                "the same model's look-ahead MSE without adaptation (eval mode; m²)",
                true,
            ),
        ]
    }
    fn check_cell(&self, cell: &Cell, _seed: u64) -> Result<()> {
        check_training_size(cell)
    }
    fn models(&self, cell: &Cell, seed: u64) -> Vec<ModelSpec> {
        vec![ModelSpec::TwoLink(
            training_of(cell, training_choice(cell), seed).spec(),
        )]
    }
    fn run_cell(&self, cell: &Cell, seed: u64, models: &[Arc<MaskedMlp>]) -> Result<Metrics> {
        let training = training_choice(cell);
        let model = Some(Arc::clone(&models[0]));
        let models = match training {
            Training::Multitask => Models {
                multitask: model,
                ..Default::default()
            },
            Training::Reptile => Models {
                reptile: model,
                ..Default::default()
            },
        };
        let run_seed = seed.wrapping_add(1);
        let factory = ArmMethodFactory {
            models,
            adaptation: adaptation(cell, run_seed),
            oracle_pf: OraclePfConfig::default(),
        };
        let methods = [Adaptation::Smcd, Adaptation::None]
            .map(|a| ArmMethod::Learned(LearnedMethod::new(training, a)));
        let (bs, ls) = (cell.count("burn_in"), cell.count("lookahead"));
        let grid = LookaheadConfig {
            n_tasks: cell.count("heldout_tasks"),
            burn_in_steps: vec![bs],
            lookahead_steps: vec![ls],
            seed: run_seed,
            ..Default::default()
        };
        let result = lookahead_grid(&methods, &factory, &grid, &no_progress)?;
        let [smcd, none] = methods.map(|m| {
            result
                .cell(&m.label(LabelStyle::Short), bs, ls)
                .expect("the grid has every method's cell")
                .clone()
        });
        Ok(Metrics::from([
            ("mse".into(), smcd.mse),
            ("mse_std".into(), smcd.mse_std),
            ("mse_no_adaptation".into(), none.mse),
        ]))
    }
}

/// SMCD's and gradient descent's settings of a cell, as `smcd predict` / `smcd control`
/// build them from their defaults.
fn adaptation(cell: &Cell, seed: u64) -> AdaptationConfig {
    AdaptationConfig {
        filter: FilterConfig {
            n_particles: cell.count("particles"),
            flip_prob: cell.float("flip_prob"),
            sigma_obs: cell.float("sigma_obs").into(),
            seed,
            ..Default::default()
        },
        predict_mode: PredictMode::Mmse,
        gd: GdConfig::default(),
        ..Default::default()
    }
}

// ---------------------------------------------------------------------------------------

/// The control task's free choices (appendix A.4): time step, target speed, feedback.
#[derive(Debug, Clone, Copy)]
pub struct ControlProtocol;

const CONTROL_PARAMS: &[ParamSpec] = &[
    ParamSpec {
        name: "dt_s",
        aliases: &[],
        kind: ParamKind::open_closed(0.0, 1.0),
        unit: "s",
        doc: "control time step (the paper gives none; `smcd run` uses 0.05 s)",
        default: "0.05",
        sweep_default: Some("0.02,0.05,0.1"),
    },
    ParamSpec {
        name: "target_speed_rad_s",
        aliases: &[],
        kind: ParamKind::closed(0.0, 20.0),
        unit: "rad/s",
        doc: "angular speed of the target on its circle (the paper gives none; `smcd run` uses 0.5 rad/s)",
        default: "0.5",
        sweep_default: Some("0,0.5,1"),
    },
    ParamSpec {
        name: "feedback",
        aliases: &[],
        kind: ParamKind::Choice {
            options: &["measured", "predicted"],
        },
        unit: "",
        doc: "the position the PD law compares with the target: the measured end effector, or the model's estimate of it",
        default: "measured",
        sweep_default: Some("measured,predicted"),
    },
    ParamSpec {
        name: "repetitions",
        aliases: &[],
        kind: ParamKind::Int {
            min: 1,
            max: 1_000_000,
        },
        unit: "",
        doc: "random starts and targets per cell, shared by every method (paper: 1000)",
        default: "100",
        sweep_default: None,
    },
    ParamSpec {
        name: "steps",
        aliases: &[],
        kind: ParamKind::Int {
            min: 1,
            max: 100_000,
        },
        unit: "steps",
        doc: "control steps k = 0 .. steps (the telescoping link l2 = 1 + 0.25 sin(πk/20) is in steps)",
        default: "101",
        sweep_default: None,
    },
    PARTICLES,
    FLIP_PROB,
    SIGMA_OBS,
    ParamSpec {
        name: "pf_particles",
        aliases: &[],
        kind: ParamKind::Int {
            min: 1,
            max: 1_000_000,
        },
        unit: "",
        doc: "particles of Oracle+PF's filter over link lengths",
        default: "200",
        sweep_default: None,
    },
    ParamSpec {
        name: "pf_walk_std",
        aliases: &[],
        kind: ParamKind::closed(0.0, 10.0),
        unit: "m",
        doc: "random-walk standard deviation of Oracle+PF's link lengths per step",
        default: "0.02",
        sweep_default: None,
    },
    ParamSpec {
        default: "256",
        ..LATENT
    },
    DEPTH,
    DROPOUT,
    ParamSpec {
        doc: "multi-task Adam's learning rate (the Reptile model keeps its inner rate 0.02, outer step 0.1 and 1 inner epoch, as `smcd run`'s)",
        ..LR
    },
    BATCH_SIZE,
    ParamSpec {
        doc: "training epochs of both models",
        default: "20",
        ..EPOCHS
    },
    ParamSpec {
        default: "200",
        ..TASKS
    },
    ParamSpec {
        default: "50",
        ..EPISODES
    },
    EPISODE_STEPS,
];

/// The control methods, in their order.
fn control_methods() -> Vec<ArmMethod> {
    ArmMethod::control_methods(&Training::ALL)
}

/// The M and R model settings of a control cell: `smcd run`'s (Reptile at its paper
/// values: inner rate 0.02, outer step 0.1, one inner epoch).
fn control_training(cell: &Cell, seed: u64) -> [TwoLinkTraining; 2] {
    let m = training_of_control(cell, Training::Multitask, seed);
    let r = TwoLinkTraining {
        training: Training::Reptile,
        lr: 0.02,
        ..m.clone()
    };
    [m, r]
}

fn training_of_control(cell: &Cell, training: Training, seed: u64) -> TwoLinkTraining {
    TwoLinkTraining {
        training,
        hidden: cell.count("latent"),
        depth: cell.count("depth"),
        dropout: cell.float("dropout") as f32,
        lr: cell.float("lr") as f32,
        batch_size: cell.count("batch_size"),
        epochs: cell.count("epochs"),
        tasks: cell.count("tasks"),
        episodes: cell.count("episodes"),
        episode_steps: cell.count("episode_steps"),
        outer_lr: 0.1,
        inner_epochs: 1,
        seed,
    }
}

/// The control experiment of a cell.
fn control_config(cell: &Cell, seed: u64) -> ControlExperimentConfig {
    ControlExperimentConfig {
        control: ControlConfig {
            n_steps: cell.count("steps"),
            dt_s: cell.float("dt_s"),
            target_speed_rad_s: cell.float("target_speed_rad_s"),
            feedback: cell
                .text("feedback")
                .parse::<Feedback>()
                .expect("the choice's options are Feedback's names"),
            ..Default::default()
        },
        repetitions: cell.count("repetitions"),
        seed: seed.wrapping_add(2),
    }
}

/// Steps of the "early" window: `k = 0 ..= 20` (1 s at `smcd run`'s time step).
const EARLY_STEPS: usize = 21;

impl SweepProtocol for ControlProtocol {
    fn name(&self) -> &'static str {
        "control"
    }
    fn about(&self) -> &'static str {
        "train the M and R models, then run the control experiment (Oracle, Oracle+PF, M/R × None/GD/SMCD)"
    }
    fn params(&self) -> &'static [ParamSpec] {
        CONTROL_PARAMS
    }
    fn metrics(&self) -> Vec<MetricSpec> {
        let mut v = vec![
            metric(
                "smcd_margin_m",
                "the lowest mean error of the other five learned methods less M+SMCD's (m); > 0: M+SMCD converges fastest of the learned methods",
                false,
            ),
            metric(
                "pf_gap_m",
                "Oracle+PF's mean error less M+SMCD's (m); > 0: Oracle+PF struggles more than M+SMCD",
                false,
            ),
            metric(
                "fig4_ordering",
                "1 where Fig. 4's ordering holds (smcd_margin_m > 0 and pf_gap_m > 0), else 0",
                false,
            ),
        ];
        for m in control_methods() {
            v.push(metric(
                &format!("mean_error_m/{m}"),
                &format!("{m}: end-effector error (m), mean over repetitions and every step"),
                true,
            ));
            v.push(metric(
                &format!("early_error_m/{m}"),
                &format!("{m}: mean error (m) over steps k = 0 ..= 20"),
                true,
            ));
            v.push(metric(
                &format!("final_error_m/{m}"),
                &format!("{m}: mean error (m) over the last quarter of the steps"),
                true,
            ));
        }
        v
    }
    fn check_cell(&self, cell: &Cell, seed: u64) -> Result<()> {
        check_training_size(cell)?;
        control_config(cell, seed).validate()
    }
    fn models(&self, cell: &Cell, seed: u64) -> Vec<ModelSpec> {
        control_training(cell, seed)
            .map(|t| ModelSpec::TwoLink(t.spec()))
            .into()
    }
    fn run_cell(&self, cell: &Cell, seed: u64, models: &[Arc<MaskedMlp>]) -> Result<Metrics> {
        let run_seed = seed.wrapping_add(2);
        let factory = ArmMethodFactory {
            models: Models::new(Arc::clone(&models[0]), Arc::clone(&models[1])),
            adaptation: adaptation(cell, run_seed),
            oracle_pf: OraclePfConfig {
                n_particles: cell.count("pf_particles"),
                walk_std_m: cell.float("pf_walk_std"),
                seed: run_seed,
                ..Default::default()
            },
        };
        let methods = control_methods();
        let result = control_experiment(
            &methods,
            &factory,
            &control_config(cell, seed),
            &no_progress,
            &NoObserver,
        )?;
        let mean = |xs: &[f64]| xs.iter().sum::<f64>() / xs.len().max(1) as f64;
        let mut metrics = Metrics::new();
        let mut overall = BTreeMap::new();
        for m in &result.methods {
            let e = &m.mean_error_m;
            let n = e.len();
            let all = mean(e);
            overall.insert(m.method.clone(), all);
            metrics.insert(format!("mean_error_m/{}", m.method), all);
            metrics.insert(
                format!("early_error_m/{}", m.method),
                mean(&e[..EARLY_STEPS.min(n)]),
            );
            metrics.insert(
                format!("final_error_m/{}", m.method),
                mean(&e[n - (n / 4).max(1)..]),
            );
        }
        let smcd = overall["M+SMCD"];
        let best_other = methods
            .iter()
            .filter(|m| matches!(m, ArmMethod::Learned(_)))
            .map(ToString::to_string)
            .filter(|label| label != "M+SMCD")
            .map(|label| overall[&label])
            .fold(f64::INFINITY, f64::min);
        let margin = best_other - smcd;
        let gap = overall["Oracle+PF"] - smcd;
        metrics.insert("smcd_margin_m".into(), margin);
        metrics.insert("pf_gap_m".into(), gap);
        metrics.insert(
            "fig4_ordering".into(),
            f64::from(u8::from(margin > 0.0 && gap > 0.0)),
        );
        Ok(metrics)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every declared default and default sweep is a valid value, names are unique (with
    /// aliases), and every name a protocol reads is declared.
    #[test]
    fn parameter_tables_are_consistent() {
        for p in Protocol::ALL {
            let params = p.params();
            let mut names: Vec<&str> = params
                .iter()
                .flat_map(|s| std::iter::once(s.name).chain(s.aliases.iter().copied()))
                .collect();
            let n = names.len();
            names.sort_unstable();
            names.dedup();
            assert_eq!(names.len(), n, "{p}: a name or alias is declared twice");
            let cell = Cell {
                params: params
                    .iter()
                    .map(|s| (s.name.to_string(), s.default_value()))
                    .collect(),
            };
            for s in params {
                if let Some(values) = s.sweep_default_values() {
                    assert!(values.len() >= 2, "{p}: {}", s.name);
                }
            }
            p.implementation().check_cell(&cell, 0).unwrap();
            assert!(!p.implementation().models(&cell, 0).is_empty());
            assert!(!p.metrics().is_empty());
            assert_eq!(p.to_string().parse::<Protocol>().unwrap(), p);
        }
        let e = "sweep".parse::<Protocol>().unwrap_err().to_string();
        assert_eq!(
            e,
            "invalid argument protocol: expected one of \"train\", \"filter\", \"control\", got \"sweep\""
        );
    }

    /// The control protocol's default models are `smcd run`'s: widths, data and settings.
    #[test]
    fn control_models_are_the_run_models() {
        let p = Protocol::Control;
        let cell = Cell {
            params: p
                .params()
                .iter()
                .map(|s| (s.name.to_string(), s.default_value()))
                .collect(),
        };
        let [m, r] = control_training(&cell, 7).map(|t| t.spec());
        assert_eq!(m.widths, [2, 256, 256, 2]);
        assert_eq!(m.data.n_tasks * m.data.episodes_per_task, 200 * 50);
        assert_eq!(m.multitask.as_ref().unwrap().lr, 1e-3);
        assert_eq!(m.multitask.as_ref().unwrap().epochs, 20);
        let rc = r.reptile.as_ref().unwrap();
        assert_eq!(
            (rc.inner_lr, rc.outer_lr_start, rc.inner_epochs, rc.epochs),
            (0.02, 0.1, 1, 20)
        );
        assert_eq!((m.init_seed, r.data.seed), (7, 7));
    }
}
