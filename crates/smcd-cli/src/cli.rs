//! Command-line types (clap). Every subcommand's options live here; the modules under
//! `commands/` named after the subcommands run them.
//!
//! Settings that are smcd's own enums (resampling scheme, prediction mode, optimiser, mask
//! layout, feedback, training method) are parsed by their `FromStr` in `smcd-core` /
//! `smcd-sim`, so a name means the same on the command line, in Python and in the JSON
//! outputs, and an unknown one is rejected with the accepted names listed.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand, ValueEnum};
use serde::{Deserialize, Serialize};
use smcd_core::{MaskSpec, OptimizerKind, PredictMode, Resampling, TrainableLayers};
use smcd_sim::control::Feedback;
use smcd_sim::methods::Training;

/// smcd: adapt dropout networks online with Sequential Monte Carlo Dropout.
///
/// Start with `smcd run`: it generates data, trains small multi-task (M) and Reptile (R)
/// models of the two-link arm, runs the look-ahead and control experiments of the paper's
/// appendix A, and writes JSON results, an MCAP log and plots into `smcd-run/`.
#[derive(Debug, Parser)]
#[command(
    name = "smcd",
    version,
    propagate_version = true,
    arg_required_else_help = true
)]
pub struct Cli {
    /// What to run.
    #[command(subcommand)]
    pub command: Command,
}

/// Subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// The whole pipeline on embedded defaults: data, M and R models (cached), look-ahead
    /// grid, control experiment, MCAP log, plots and a summary table.
    Run(RunArgs),
    /// Train a dropout MLP on motor-babbling data of the two-link arm.
    Train(TrainArgs),
    /// The look-ahead grid (burn-in × look-ahead steps) on held-out arms for M+S, M+N, M+G,
    /// R+S, R+N, R+G.
    Predict(PredictArgs),
    /// Adaptive control of the two-link arm with a telescoping link (appendix A.4).
    Control(ControlArgs),
    /// Figures (SVG and PNG) from the JSON results of `predict`, `control` or `run`.
    Plot(PlotArgs),
    /// Time one filter step on the peer workload (in=2, d, d, out=2; ReLU; dropout 0.5).
    Bench(BenchArgs),
}

/// `smcd bench` options.
#[derive(Debug, Args)]
pub struct BenchArgs {
    /// Number of particles N.
    #[arg(long, default_value_t = 1000)]
    pub particles: usize,
    /// Hidden width d.
    #[arg(long, default_value_t = 1024)]
    pub hidden: usize,
    /// Which hidden layers carry masks: `all` (mask dimension 2d), `last` (d), or hidden
    /// activation indices (`0`); the peers know `all` and `last`.
    #[arg(long, default_value_t = MaskSpec::All)]
    pub masked: MaskSpec,
    /// Timed steps (after 3 warm-up steps); the median is reported.
    #[arg(long, default_value_t = 30)]
    pub steps: usize,
    /// Worker threads (default: every core).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Seed for weights, data and the filter.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Also run these peers of ../shared/bench/smcd_peers.py in the same run and report ratios
    /// (comma-separated: numpy, torch, jax).
    #[arg(long, value_delimiter = ',')]
    pub peers: Vec<String>,
    /// The peer script.
    #[arg(long, default_value = "../shared/bench/smcd_peers.py")]
    pub peer_script: String,
    /// The Python interpreter for the peers.
    #[arg(long, default_value = "python3")]
    pub python: String,
    /// Use this model (safetensors) instead of drawing the peers' network; its widths
    /// and mask layout replace `--hidden` and `--masked` (so Python and Rust can be timed
    /// on the same weights).
    #[arg(long)]
    pub weights: Option<std::path::PathBuf>,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// The task a model is trained for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Task {
    /// The planar two-link arm (forward kinematics q → end effector).
    TwoLink,
}

/// Options shared by every command that does real work.
#[derive(Debug, Clone, Args)]
pub struct CommonArgs {
    /// Seed of every random draw (data, initial weights, tasks, filters).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Worker threads (default: every core). Results do not depend on it.
    #[arg(long)]
    pub threads: Option<usize>,
    /// No progress bars or notes on stderr (errors are still printed).
    #[arg(long, short)]
    pub quiet: bool,
}

/// The network and its training. The defaults are those of `smcd run`'s models (scaled down
/// from DESIGN §6's 1000 tasks × 150 episodes and the paper's 100 epochs at lr 1e-4, so that
/// training takes seconds), and `smcd train` with the same seed gives the same model.
#[derive(Debug, Clone, Args)]
pub struct TrainOptions {
    /// Hidden width of every hidden layer.
    #[arg(long, default_value_t = 256)]
    pub hidden: usize,
    /// Number of hidden layers (the paper's 3-layer network has 2).
    #[arg(long, default_value_t = 2)]
    pub depth: usize,
    /// Dropout rate p during training (and the mask prior of SMCD).
    #[arg(long, default_value_t = 0.5)]
    pub dropout: f32,
    /// Which hidden layers carry dropout (and SMCD masks): `last`, `all`, or hidden
    /// activation indices separated by commas (`0,1`).
    #[arg(long, default_value_t = MaskSpec::Last)]
    pub masked: MaskSpec,
    /// Training epochs (passes over the data; Reptile: visits of every task).
    #[arg(long, default_value_t = 20)]
    pub epochs: usize,
    /// Minibatch size.
    #[arg(long, default_value_t = 64)]
    pub batch_size: usize,
    /// Learning rate: Adam for multitask, the inner SGD rate for Reptile (its paper value is
    /// 0.02; default here 1e-3 for multitask, 0.02 for Reptile).
    #[arg(long)]
    pub lr: Option<f32>,
    /// Reptile: outer step size at the start (annealed linearly to 0).
    #[arg(long, default_value_t = 0.1)]
    pub outer_lr: f32,
    /// Reptile: inner epochs over a task's data.
    #[arg(long, default_value_t = 1)]
    pub inner_epochs: usize,
    /// Training tasks (arms with link lengths ~ N(1, 0.3²) clipped to [0.3, 1.7]).
    #[arg(long, default_value_t = 200)]
    pub tasks: usize,
    /// Motor-babbling episodes per task.
    #[arg(long, default_value_t = 50)]
    pub episodes: usize,
    /// Steps per episode.
    #[arg(long, default_value_t = 10)]
    pub episode_steps: usize,
}

/// `smcd train` options.
#[derive(Debug, Args)]
pub struct TrainArgs {
    /// The task.
    #[arg(long, value_enum, default_value_t = Task::TwoLink)]
    pub task: Task,
    /// `multitask` (pool every task, minibatch Adam: the paper's M models) or `reptile`
    /// (first-order meta-learning: the paper's R baseline).
    #[arg(long)]
    pub method: Training,
    /// Where to write the weights (safetensors); a `.json` sidecar with the training
    /// configuration and losses is written next to it.
    #[arg(long)]
    pub out: PathBuf,
    /// Network and training settings.
    #[command(flatten)]
    pub train: TrainOptions,
    /// Seed, threads, quiet.
    #[command(flatten)]
    pub common: CommonArgs,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// The two models the experiments compare (either may be left out).
#[derive(Debug, Clone, Args)]
pub struct ModelArgs {
    /// Weights of the multi-task model (methods M+…).
    #[arg(long, short = 'm', value_name = "SAFETENSORS")]
    pub multitask: Option<PathBuf>,
    /// Weights of the Reptile model (methods R+…).
    #[arg(long, short = 'r', value_name = "SAFETENSORS")]
    pub reptile: Option<PathBuf>,
}

/// SMCD filter settings.
#[derive(Debug, Clone, Args)]
pub struct FilterArgs {
    /// Particles N.
    #[arg(long, default_value_t = 200)]
    pub particles: usize,
    /// Bit-flip probability q per transition.
    #[arg(long, default_value_t = 0.01)]
    pub flip_prob: f64,
    /// Observation noise σ of the likelihood.
    #[arg(long, default_value_t = 0.05)]
    pub sigma_obs: f64,
    /// Resampling scheme: systematic, stratified, multinomial or residual.
    #[arg(long, default_value_t = Resampling::Systematic)]
    pub resampling: Resampling,
    /// Resample when ESS < threshold · N (1: every step).
    #[arg(long, default_value_t = 1.0)]
    pub ess_threshold: f64,
    /// Which prediction SMCD uses: `mmse` (the network under the MMSE mask), `binarized`
    /// (under the MMSE mask rounded to {0, 1}) or `mixture` (the weighted mean of every
    /// particle's prediction).
    #[arg(long, default_value_t = PredictMode::Mmse)]
    pub predict_mode: PredictMode,
}

/// Online gradient descent settings (methods …+G / …+GD).
#[derive(Debug, Clone, Args)]
pub struct GdArgs {
    /// Learning rate η.
    #[arg(long, default_value_t = 1e-3)]
    pub gd_lr: f32,
    /// Gradient steps after each observation (K).
    #[arg(long, default_value_t = 1)]
    pub gd_steps: usize,
    /// Sliding window of the last W observations.
    #[arg(long, default_value_t = 16)]
    pub gd_window: usize,
    /// Optimiser: sgd or adam.
    #[arg(long, default_value_t = OptimizerKind::Adam)]
    pub gd_optimizer: OptimizerKind,
    /// Layers it updates: `all`, or `last` (the output layer only).
    #[arg(long, default_value_t = TrainableLayers::All)]
    pub gd_layers: TrainableLayers,
}

/// `smcd predict` options.
#[derive(Debug, Args)]
pub struct PredictArgs {
    /// The models.
    #[command(flatten)]
    pub models: ModelArgs,
    /// Held-out arms (tasks).
    #[arg(long, default_value_t = 100)]
    pub tasks: usize,
    /// Burn-in steps BS (comma-separated).
    #[arg(long, value_delimiter = ',', default_value = "0,5,10,20")]
    pub burn_in: Vec<usize>,
    /// Look-ahead steps LS (comma-separated, each >= 1).
    #[arg(long, value_delimiter = ',', default_value = "1,5,10,20")]
    pub lookahead: Vec<usize>,
    /// SMCD settings.
    #[command(flatten)]
    pub filter: FilterArgs,
    /// Gradient-descent settings.
    #[command(flatten)]
    pub gd: GdArgs,
    /// Seed, threads, quiet.
    #[command(flatten)]
    pub common: CommonArgs,
    /// Also write an MCAP log (the grid's cells and the configuration).
    #[arg(long, value_name = "MCAP")]
    pub log: Option<PathBuf>,
    /// Live view.
    #[command(flatten)]
    pub live: LiveArgs,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// `smcd control` options.
#[derive(Debug, Args)]
pub struct ControlArgs {
    /// The models.
    #[command(flatten)]
    pub models: ModelArgs,
    /// Repetitions (random starts and targets, shared by every method).
    #[arg(long, default_value_t = 1000)]
    pub repetitions: usize,
    /// Control steps k = 0 .. steps (paper: 0..100).
    #[arg(long, default_value_t = smcd_sim::control::N_STEPS)]
    pub steps: usize,
    /// Which position the control law compares with the target: `measured` (the measured
    /// end effector; the model only supplies the Jacobian) or `predicted` (the model's
    /// prediction: a purely model-based loop).
    #[arg(long, default_value_t = Feedback::Measured)]
    pub feedback: Feedback,
    /// Particles of the Oracle+PF filter over link lengths.
    #[arg(long, default_value_t = 200)]
    pub pf_particles: usize,
    /// Random-walk standard deviation of Oracle+PF's link lengths per step (m).
    #[arg(long, default_value_t = 0.02)]
    pub pf_walk_std: f64,
    /// SMCD settings.
    #[command(flatten)]
    pub filter: FilterArgs,
    /// Gradient-descent settings.
    #[command(flatten)]
    pub gd: GdArgs,
    /// Seed, threads, quiet.
    #[command(flatten)]
    pub common: CommonArgs,
    /// Also write an MCAP log of repetition 0 of every method (arm, target, end effector,
    /// filter state, a 3D scene).
    #[arg(long, value_name = "MCAP")]
    pub log: Option<PathBuf>,
    /// Live view (the same channels as `--log`).
    #[command(flatten)]
    pub live: LiveArgs,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// The Foxglove SDK's default port of its WebSocket server.
pub const LIVE_PORT_DEFAULT: u16 = 8765;

/// Watching a command's log live in Foxglove.
#[derive(Debug, Clone, Args)]
pub struct LiveArgs {
    /// Also send the log's channels to a Foxglove WebSocket server on 127.0.0.1 (its URL is
    /// printed on stderr) while the command runs; steps go out no faster than simulated time.
    /// Needs smcd built with the `live` feature.
    #[arg(long)]
    pub live: bool,
    /// Port of the live server (0: any free port).
    #[arg(long, default_value_t = LIVE_PORT_DEFAULT, requires = "live", value_name = "PORT")]
    pub live_port: u16,
}

/// Image formats of `smcd plot`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ImageFormat {
    /// Scalable vector graphics.
    Svg,
    /// A 1600×1000 (or so) bitmap.
    Png,
}

/// `smcd plot` options.
#[derive(Debug, Args)]
pub struct PlotArgs {
    /// JSON results of `smcd predict --json` / `smcd control --json`, or a folder written by
    /// `smcd run` (its predict.json and control.json are used).
    #[arg(required = true)]
    pub inputs: Vec<PathBuf>,
    /// Output folder (default: the folder of each input).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Image formats (comma-separated).
    #[arg(long, value_enum, value_delimiter = ',', default_value = "svg,png")]
    pub format: Vec<ImageFormat>,
    /// No notes on stderr.
    #[arg(long, short)]
    pub quiet: bool,
}

/// `smcd run` options.
#[derive(Debug, Args)]
pub struct RunArgs {
    /// Output folder (created if needed; trained models are cached here).
    #[arg(long, default_value = "smcd-run")]
    pub out: PathBuf,
    /// A seconds-long configuration (small models, few tasks and repetitions) for tests and
    /// smoke checks.
    #[arg(long)]
    pub tiny: bool,
    /// Override the number of control repetitions.
    #[arg(long)]
    pub repetitions: Option<usize>,
    /// Override the number of held-out look-ahead tasks.
    #[arg(long)]
    pub tasks: Option<usize>,
    /// Retrain the models even if the cached ones match the configuration.
    #[arg(long)]
    pub retrain: bool,
    /// Live view of `run.mcap`'s channels.
    #[command(flatten)]
    pub live: LiveArgs,
    /// Seed, threads, quiet.
    #[command(flatten)]
    pub common: CommonArgs,
}
