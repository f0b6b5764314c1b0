//! Command-line types (clap). Every subcommand's options live here; the modules under
//! `commands/` named after the subcommands run them.
//!
//! Settings that are smcd's own enums (resampling scheme, prediction mode, optimiser, mask
//! layout, feedback, training method) are parsed by their `FromStr` in `smcd-core` /
//! `smcd-sim`, so a name means the same on the command line, in Python and in the JSON
//! outputs, and an unknown one is rejected with the accepted names listed.

use std::fmt;
use std::path::PathBuf;
use std::str::FromStr;

use clap::{ArgAction, ArgMatches, Args, FromArgMatches, Parser, Subcommand, ValueEnum};
use serde::{Deserialize, Serialize};
use smcd_core::vrnn::LatentEstimate;
use smcd_core::{MaskSpec, OptimizerKind, PredictMode, Resampling, TrainableLayers};
use smcd_sim::control::{DT_S, Feedback, TARGET_SPEED_RAD_S};
use smcd_sim::methods::Training;
use smcd_sim::sweep::{ParamSpec, Protocol};

/// smcd: adapt dropout networks online with Sequential Monte Carlo Dropout.
///
/// Start with `smcd run`: it generates data, trains small multi-task (M) and Reptile (R)
/// models and a latent-variable model (LV, a VRNN) of the two-link arm, runs the look-ahead
/// and control experiments of the paper's appendix A, and writes JSON results, an MCAP log
/// and plots into `smcd-run/`.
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
    /// The whole pipeline on embedded defaults: data, M, R and LV models (cached),
    /// look-ahead grid, control experiment, MCAP log, plots and a summary table.
    Run(RunArgs),
    /// Train a dropout MLP (or the VRNN of LV+N) on motor-babbling data of the two-link arm.
    Train(TrainArgs),
    /// The look-ahead grid (burn-in × look-ahead steps) on held-out arms for M+S, M+N, M+G,
    /// R+S, R+N, R+G and LV+N.
    Predict(PredictArgs),
    /// Adaptive control of the two-link arm with a telescoping link (appendix A.4).
    Control(ControlArgs),
    /// Figures (SVG and PNG) from the JSON results of `predict`, `control` or `run`.
    Plot(PlotArgs),
    /// Hyper-parameter sweeps: a grid (or a sample) over training, filter or control-task
    /// settings; rows appended to DIR/sweep.jsonl as cells finish (a restarted sweep skips
    /// them), heat-maps of a metric over each pair of swept parameters.
    Sweep(SweepArgs),
    /// Time a filter step on a peer workload (the random in=2, d, d, out=2 one, or one
    /// exported by smcd_peers.py: `--workload DIR`), or one planning call (`--plan`).
    Bench(BenchArgs),
    /// The quadruped (appendix C): collect random-action data, train the dynamics model,
    /// evaluate a planner on the robot.
    Ant(AntArgs),
    /// Drone landing with many scripted operators (appendix B): behaviour cloning, the
    /// look-ahead RMSE grid and what the masks know.
    Drone(DroneArgs),
    /// What the two-link arm's masks know about its link lengths (appendix A.5): top-k
    /// accuracy of the nearest arm in mask space, per latent width.
    Interpret(InterpretArgs),
}

/// `smcd ant` subcommands.
#[derive(Debug, Args)]
pub struct AntArgs {
    /// What to do.
    #[command(subcommand)]
    pub command: AntCommand,
}

/// `smcd ant collect|train|eval`.
#[derive(Debug, Subcommand)]
pub enum AntCommand {
    /// Random-action transitions of the intact robot, written as safetensors.
    Collect(AntCollectArgs),
    /// Train the dynamics model `[obs, action] → obs delta` on collected transitions.
    Train(AntTrainArgs),
    /// Episodes of model-predictive control with a planner (or random actions).
    Eval(AntEvalArgs),
    /// The crippled-leg experiment end to end: collect, train, choose the adapters'
    /// settings on held-out intact data, then every planner × adaptation × setting cell;
    /// writes DIR/ant.json, ant.svg, ant.png, ant.mcap and prints a table. The data and
    /// the model are reused from DIR when their settings match.
    Run(AntRunArgs),
}

/// Scale of `smcd ant run`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum AntProfile {
    /// The embedded default: 100,000 transitions, 2 × 256 at dropout 0.1, 6 episodes × 100
    /// steps per cell, horizon 10 (5–12 minutes on 2 cores, by their load).
    Default,
    /// The appendix's scale: 1,000,000 transitions, 3 × 1024 at dropout 0.5, 110 episodes
    /// × 1000 steps per cell, horizon 30 (for a bigger machine: days on 2 cores).
    Paper,
}

/// `smcd ant run` options.
#[derive(Debug, Args)]
pub struct AntRunArgs {
    /// Output folder (created; data and model cached in it).
    #[arg(long, default_value = "ant-run")]
    pub out: PathBuf,
    /// The scale: `default` or `paper`.
    #[arg(long, value_enum, default_value_t = AntProfile::Default)]
    pub profile: AntProfile,
    /// Episodes per cell (default: the profile's).
    #[arg(long)]
    pub episodes: Option<usize>,
    /// Control steps per episode (default: the profile's).
    #[arg(long)]
    pub steps: Option<usize>,
    /// Planning horizon (default: the profile's).
    #[arg(long)]
    pub horizon: Option<usize>,
    /// Planners, comma-separated (cem, mppi, rs).
    #[arg(long, value_delimiter = ',', default_values_t = smcd_sim::ant::experiment::PLANNERS)]
    pub planners: Vec<smcd_sim::ant::PlannerKind>,
    /// Adaptations, comma-separated (none, smcd, gd).
    #[arg(long, value_delimiter = ',', default_values_t = smcd_sim::ant::experiment::ADAPTATIONS)]
    pub adapt: Vec<smcd_sim::methods::Adaptation>,
    /// Transitions to collect (default: the profile's), as episodes of 250 steps.
    #[arg(long)]
    pub transitions: Option<usize>,
    /// Hidden widths of the model, comma-separated (default: the profile's).
    #[arg(long, value_delimiter = ',')]
    pub hidden: Option<Vec<usize>>,
    /// Dropout rate of the model's masked hidden layers (default: the profile's).
    #[arg(long)]
    pub dropout: Option<f32>,
    /// Which hidden layers carry dropout (and SMCD's masks): `last` (default), `all`, or
    /// hidden activation indices separated by commas.
    #[arg(long)]
    pub masked: Option<MaskSpec>,
    /// Training epochs (default: the profile's).
    #[arg(long)]
    pub epochs: Option<usize>,
    /// SMCD's particles (1000: with 100 its posterior sits on a few masks).
    #[arg(long, default_value_t = 1000)]
    pub particles: usize,
    /// Multi-task training data: the collection's episode e cripples the e-th leg of
    /// this comma list, cyclically (`none` intact, `0`-`3` a leg; `none,0,1,2` holds leg 3
    /// out). Default: the intact robot throughout, as the appendix states.
    #[arg(long, value_name = "LEGS")]
    pub cripple_cycle: Option<String>,
    /// The legs the crippled setting draws from, uniformly per episode, comma-separated
    /// (default all four; `3` tests the leg `--cripple-cycle none,0,1,2` holds out).
    #[arg(long, value_name = "LEGS")]
    pub test_legs: Option<String>,
    /// Arithmetic of the planners' rollouts: `f32`, or `bf16` (AVX-512 BF16 / AMX with f32
    /// sums; an error on a CPU without it).
    #[arg(long, default_value = "f32", value_name = "f32|bf16")]
    pub precision: String,
    /// Use these SMCD / GD settings instead of choosing them on held-out data:
    /// `sigma,flip_prob,lr`.
    #[arg(long, value_delimiter = ',', value_name = "SIGMA,FLIP_PROB,LR")]
    pub fixed: Option<Vec<f64>>,
    /// Image formats (comma-separated).
    #[arg(long, value_enum, value_delimiter = ',', default_value = "svg,png")]
    pub format: Vec<ImageFormat>,
    /// Print the results as JSON (ant.json's content) instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Seed, threads, quiet.
    #[command(flatten)]
    pub common: CommonArgs,
}

/// `smcd ant collect` options.
#[derive(Debug, Args)]
pub struct AntCollectArgs {
    /// Episodes (default 400: 100,000 transitions with the default steps).
    #[arg(long, default_value_t = 400)]
    pub episodes: usize,
    /// Control steps per episode.
    #[arg(long, default_value_t = smcd_sim::ant::data::DEFAULT_EPISODE_STEPS)]
    pub steps: usize,
    /// Multi-task data: episode e cripples the e-th leg of this comma list, cyclically
    /// (`none` intact, `0`-`3` a leg; e.g. `none,0,1,2`, which holds leg 3 out). Default:
    /// the intact robot throughout.
    #[arg(long, value_name = "LEGS")]
    pub cripple_cycle: Option<String>,
    /// Output file.
    #[arg(long, default_value = "ant-data.safetensors")]
    pub out: PathBuf,
    /// Print the result as JSON.
    #[arg(long)]
    pub json: bool,
    /// Seed, threads, quiet.
    #[command(flatten)]
    pub common: CommonArgs,
}

/// `smcd ant train` options.
#[derive(Debug, Args)]
pub struct AntTrainArgs {
    /// Transitions written by `smcd ant collect`.
    #[arg(long, default_value = "ant-data.safetensors")]
    pub data: PathBuf,
    /// Hidden widths, comma-separated (default 256,256; the paper's 1024,1024,1024).
    #[arg(long, value_delimiter = ',', default_values_t = [256usize, 256])]
    pub hidden: Vec<usize>,
    /// Dropout rate of the masked hidden layers.
    #[arg(long, default_value_t = 0.1)]
    pub dropout: f32,
    /// Which hidden layers carry dropout (and SMCD's masks): `last`, `all`, or hidden
    /// activation indices separated by commas.
    #[arg(long, default_value_t = MaskSpec::Last)]
    pub masked: MaskSpec,
    /// Training epochs.
    #[arg(long, default_value_t = 20)]
    pub epochs: usize,
    /// Minibatch size.
    #[arg(long, default_value_t = 256)]
    pub batch_size: usize,
    /// Adam's learning rate.
    #[arg(long, default_value_t = 1e-3)]
    pub lr: f32,
    /// Open-loop rollouts against the simulator after training (0: none).
    #[arg(long, default_value_t = 20)]
    pub rollouts: usize,
    /// Steps of each open-loop rollout.
    #[arg(long, default_value_t = 30)]
    pub rollout_steps: usize,
    /// Output model (smcd-mlp/1 safetensors with its standardisation).
    #[arg(long, default_value = "ant-model.safetensors")]
    pub out: PathBuf,
    /// Print the result as JSON.
    #[arg(long)]
    pub json: bool,
    /// Seed, threads, quiet.
    #[command(flatten)]
    pub common: CommonArgs,
}

/// `smcd ant eval` options.
#[derive(Debug, Args)]
pub struct AntEvalArgs {
    /// Who chooses the actions: cem, mppi, rs (through the model) or random.
    #[arg(long, default_value = "cem")]
    pub planner: smcd_sim::ant::PlannerKind,
    /// The dynamics model written by `smcd ant train` (not read by `--planner random`).
    #[arg(long, default_value = "ant-model.safetensors")]
    pub model: PathBuf,
    /// Episodes.
    #[arg(long, default_value_t = 5)]
    pub episodes: usize,
    /// Control steps per episode.
    #[arg(long, default_value_t = 100)]
    pub steps: usize,
    /// Planning horizon.
    #[arg(long, default_value_t = 30)]
    pub horizon: usize,
    /// Cripple this leg (0-3 or front-left, front-right, back-left, back-right).
    #[arg(long)]
    pub cripple: Option<smcd_sim::ant::Leg>,
    /// Write the episodes in 3D to this MCAP file (one after another, side by side; the
    /// crippled leg in red), with their commands and rewards.
    #[arg(long, value_name = "FILE")]
    pub mcap: Option<PathBuf>,
    /// Live view of the episodes' channels.
    #[command(flatten)]
    pub live: LiveArgs,
    /// Arithmetic of the planner's model rollouts: `f32`, or `bf16` (AVX-512 BF16 / AMX
    /// with f32 accumulation; an error on a CPU without it).
    #[arg(long, default_value = "f32", value_name = "f32|bf16")]
    pub precision: String,
    /// Print the result as JSON.
    #[arg(long)]
    pub json: bool,
    /// Seed, threads, quiet.
    #[command(flatten)]
    pub common: CommonArgs,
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
    /// Timed steps (after 3 warm-up steps), back to back as the peers time theirs; then the
    /// same steps again, each followed by the Jacobian under the MMSE mask (the Jacobian
    /// and the step after one are timed there). Medians are reported.
    #[arg(long, default_value_t = 30)]
    pub steps: usize,
    /// Worker threads (default: every core). With one or two, the steps are driven from
    /// the calling thread, one pool worker helping, as a Python caller or a control loop
    /// is served; with more, from inside a pool of that many.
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
    /// Run the workload that `../shared/bench/smcd_peers.py --export DIR` wrote instead of
    /// the random one: `DIR/model.safetensors` on `DIR/observations.safetensors`, in order,
    /// with its σ and flip probability (replaces `--hidden`, `--masked` and `--weights`).
    #[arg(long, value_name = "DIR", conflicts_with = "weights")]
    pub workload: Option<std::path::PathBuf>,
    /// Time one planning call of this planner (`cem`, `mppi` or `rs`) on the workload of
    /// `../shared/bench/plan_peer.py` instead of filter steps.
    #[arg(long, value_name = "PLANNER", conflicts_with_all = ["workload", "weights"])]
    pub plan: Option<String>,
    /// Arithmetic of the matrix products: `f32`, or `bf16` (AVX-512 BF16 with f32
    /// accumulation; an error on a CPU without it). For filter steps, the products from
    /// the first masked layer's on, and a wide network's prefix (`FilterConfig::precision`);
    /// for `--plan`, the rollout's.
    #[arg(
        long,
        default_value = "f32",
        value_name = "f32|bf16",
        requires = "plan"
    )]
    pub precision: String,
    /// Timed planning calls of `--plan` (after one warm-up call); the median is reported.
    #[arg(long, default_value_t = 5)]
    pub calls: usize,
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
/// from the paper-scale 1000 tasks × 150 episodes and the paper's 100 epochs at lr 1e-4, so that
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
    /// Training epochs (passes over the data; Reptile: visits of every task). Default 20;
    /// for the VRNN, `smcd run`'s LV epochs.
    #[arg(long)]
    pub epochs: Option<usize>,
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
    /// VRNN: latent width (the paper's 8).
    #[arg(long, default_value_t = 8, help_heading = "VRNN (--method vrnn)")]
    pub latent: usize,
    /// VRNN: steps per training window (the paper's 2, to match the memoryless multi-task
    /// model).
    #[arg(long, default_value_t = 2, help_heading = "VRNN (--method vrnn)")]
    pub seq_len: usize,
}

/// What `smcd train` trains: a dropout MLP by one of the paper's trainings, or the VRNN of
/// the latent-variable baseline LV+N.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrainMethod {
    /// `multitask` or `reptile`.
    Mlp(Training),
    /// `vrnn` (also `lv`): the ELBO of a VRNN.
    Vrnn,
}

impl FromStr for TrainMethod {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "vrnn" | "lv" => Ok(TrainMethod::Vrnn),
            _ => s.parse().map(TrainMethod::Mlp).map_err(|_| {
                format!(
                    "expected one of \"multitask\", \"reptile\", \"vrnn\" (or \"lv\"), got {s:?}"
                )
            }),
        }
    }
}

impl fmt::Display for TrainMethod {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            TrainMethod::Mlp(t) => t.fmt(f),
            TrainMethod::Vrnn => f.write_str("vrnn"),
        }
    }
}

/// `smcd train` options.
#[derive(Debug, Args)]
pub struct TrainArgs {
    /// The task.
    #[arg(long, value_enum, default_value_t = Task::TwoLink)]
    pub task: Task,
    /// `multitask` (pool every task, minibatch Adam: the paper's M models), `reptile`
    /// (first-order meta-learning: the paper's R baseline) or `vrnn` / `lv` (the ELBO of a
    /// VRNN: the latent-variable baseline LV+N).
    #[arg(long)]
    pub method: TrainMethod,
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

/// The help of `--lv-estimate` (in `predict` and `run`).
const LV_ESTIMATE_HELP: &str = "LV+N's latent: `posterior` (the encoder's mean at the newest observation, held for the look-ahead: the appendix's reading), `prior` (the prior's mean for the next step) or `recent:N` (the prior's mean from a state that has seen only the last N observations: the condition a model trained on windows of N + 1 steps was trained in)";

/// The latent-variable baseline of `smcd predict`.
#[derive(Debug, Clone, Args)]
pub struct LvArgs {
    /// Weights of the latent-variable model (a VRNN, `smcd train --method vrnn`; method
    /// LV+N).
    #[arg(long, value_name = "SAFETENSORS")]
    pub lv: Option<PathBuf>,
    /// What LV+N predicts with.
    #[arg(long, default_value_t = LatentEstimate::PosteriorMean, help = LV_ESTIMATE_HELP)]
    pub lv_estimate: LatentEstimate,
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
    /// The latent-variable model.
    #[command(flatten)]
    pub lv: LvArgs,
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
    /// Control time step in seconds (the paper gives none; `smcd sweep control` varies it).
    #[arg(long, default_value_t = DT_S)]
    pub dt_s: f64,
    /// Angular speed of the target on its circle, rad/s (the paper gives none).
    #[arg(long, default_value_t = TARGET_SPEED_RAD_S)]
    pub target_speed_rad_s: f64,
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
    /// What LV+N predicts with.
    #[arg(long, default_value_t = LatentEstimate::PosteriorMean, help = LV_ESTIMATE_HELP)]
    pub lv_estimate: LatentEstimate,
    /// Seed, threads, quiet.
    #[command(flatten)]
    pub common: CommonArgs,
}

/// `smcd drone` subcommands.
#[derive(Debug, Args)]
pub struct DroneArgs {
    /// What to run.
    #[command(subcommand)]
    pub command: DroneCommand,
}

/// What `smcd drone` runs.
#[derive(Debug, Subcommand)]
pub enum DroneCommand {
    /// The whole drone study: operators' landings, M and R behaviour-cloning models
    /// (cached), adaptation settings chosen on known operators, the look-ahead RMSE grid,
    /// what the masks know, plots and a summary table.
    Run(DroneRunArgs),
}

/// Sizes of a study.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Profile {
    /// The embedded default (minutes on 2 cores).
    Default,
    /// The appendix's sizes (hours).
    Paper,
}

/// `smcd drone run` options.
#[derive(Debug, Args)]
pub struct DroneRunArgs {
    /// Output folder (created if needed; the data and models are cached here).
    #[arg(long, default_value = "smcd-drone")]
    pub out: PathBuf,
    /// `default` (minutes) or `paper` (the appendix's network and training sizes; hours).
    #[arg(long, value_enum, default_value_t = Profile::Default)]
    pub profile: Profile,
    /// A study configuration (JSON, the `config.study` of a drone.json) instead of a
    /// profile; `--seed` is added to its seeds.
    #[arg(long, value_name = "JSON", conflicts_with = "profile")]
    pub config: Option<PathBuf>,
    /// A seconds-long study for tests and smoke checks.
    #[arg(long, hide = true)]
    pub tiny: bool,
    /// Regenerate the data and retrain the models even if the cached ones match.
    #[arg(long)]
    pub retrain: bool,
    /// Seed, threads, quiet.
    #[command(flatten)]
    pub common: CommonArgs,
    /// Print drone.json on stdout instead of the summary table.
    #[arg(long)]
    pub json: bool,
}

/// `smcd interpret` options.
#[derive(Debug, Args)]
pub struct InterpretArgs {
    /// Output folder (created if needed; the models are cached here).
    #[arg(long, default_value = "smcd-interpret")]
    pub out: PathBuf,
    /// `default` (minutes) or `paper` (the appendix's sizes).
    #[arg(long, value_enum, default_value_t = Profile::Default)]
    pub profile: Profile,
    /// A seconds-long study for tests and smoke checks.
    #[arg(long, hide = true)]
    pub tiny: bool,
    /// Retrain the models even if the cached ones match.
    #[arg(long)]
    pub retrain: bool,
    /// Seed, threads, quiet.
    #[command(flatten)]
    pub common: CommonArgs,
    /// Print interpret.json on stdout instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// `smcd sweep` options: a protocol and its options.
#[derive(Debug, Args)]
pub struct SweepArgs {
    /// The protocol to sweep.
    #[command(subcommand)]
    pub sweep: SweepCommand,
}

/// One `smcd sweep <protocol>` command line. Its parameter flags are made from smcd-sim's
/// declaration of the protocol's parameters (`flip_prob` → `--flip-prob`), so every
/// parameter a protocol has can be swept and a new protocol needs no code here.
#[derive(Debug, Clone)]
pub struct SweepCommand {
    /// The protocol.
    pub protocol: Protocol,
    /// The parameters given, each with its comma-separated values, in command-line order
    /// (none: the protocol's embedded default sweep).
    pub axes: Vec<(String, Vec<String>)>,
    /// Output folder: sweep.jsonl, spec.json, models/, heat-maps.
    pub out: PathBuf,
    /// Run this many cells of the grid, drawn at random (seeded by `sample_seed`).
    pub sample: Option<usize>,
    /// Seed of the sample.
    pub sample_seed: u64,
    /// Metrics to plot (default: the protocol's first).
    pub metrics: Vec<String>,
    /// Seed, threads, quiet.
    pub common: CommonArgs,
    /// Print one JSON object instead of a table.
    pub json: bool,
}

/// Options of every `smcd sweep` protocol (besides the parameters).
#[derive(Debug, Clone, Args)]
struct SweepOptions {
    /// Output folder (created if needed): sweep.jsonl (one row a cell, appended as cells
    /// finish; a restarted sweep skips the cells already there), spec.json, models/ (the
    /// trained models, reused), `heatmap-<metric>.svg/png`.
    #[arg(long)]
    out: PathBuf,
    /// Run this many cells of the grid, drawn at random under --sample-seed, instead of
    /// all of it.
    #[arg(long, value_name = "CELLS")]
    sample: Option<usize>,
    /// Seed of --sample's draw.
    #[arg(long, default_value_t = 0)]
    sample_seed: u64,
    /// Metrics to plot (comma-separated; default: the protocol's first).
    #[arg(long, value_delimiter = ',')]
    metric: Vec<String>,
    /// Seed, threads, quiet.
    #[command(flatten)]
    common: CommonArgs,
    /// Print one JSON object (the spec and the rows) instead of a table.
    #[arg(long)]
    json: bool,
}

/// The `--flag` of parameter `name`: `flip_prob` → `flip-prob`.
pub fn flag_of(name: &str) -> String {
    name.replace('_', "-")
}

/// The help text of a parameter: its doc, its range, default and default sweep.
fn param_help(p: &ParamSpec) -> String {
    let unit = if p.unit.is_empty() {
        String::new()
    } else {
        format!(", {}", p.unit)
    };
    let sweep = p
        .sweep_default
        .map(|v| format!("; default sweep: {v}"))
        .unwrap_or_default();
    format!(
        "{} [{}{unit}; default {}{sweep}]",
        capitalised(p.doc),
        p.kind.describe(),
        p.default
    )
}

fn capitalised(s: &str) -> String {
    let mut c = s.chars();
    c.next()
        .map(|f| f.to_uppercase().chain(c).collect())
        .unwrap_or_default()
}

fn protocol_command(protocol: Protocol) -> clap::Command {
    let imp = protocol.implementation();
    let mut cmd = clap::Command::new(protocol.name())
        .about(capitalised(imp.about()))
        .long_about(format!(
            "{}.\n\nEach parameter flag takes comma-separated values and sweeps them; the \
             parameters not given keep their defaults. With no parameter flag, the \
             protocol's embedded default sweep runs. Metrics: {}.",
            capitalised(imp.about()),
            protocol
                .metrics()
                .iter()
                .take(3)
                .map(|m| m.name.clone())
                .collect::<Vec<_>>()
                .join(", ")
        ));
    for p in protocol.params() {
        let mut arg = clap::Arg::new(p.name)
            .long(flag_of(p.name))
            .value_name("V,..")
            .value_delimiter(',')
            .action(ArgAction::Append)
            .help(param_help(p))
            .help_heading("Parameters");
        for alias in p.aliases {
            arg = arg.visible_alias(flag_of(alias));
        }
        cmd = cmd.arg(arg);
    }
    SweepOptions::augment_args(cmd)
}

impl FromArgMatches for SweepCommand {
    fn from_arg_matches(matches: &ArgMatches) -> Result<Self, clap::Error> {
        let (name, sub) = matches.subcommand().ok_or_else(|| {
            clap::Error::raw(
                clap::error::ErrorKind::MissingSubcommand,
                "a protocol is required: train, filter or control",
            )
        })?;
        let protocol: Protocol = name.parse().map_err(|e: smcd_core::Error| {
            clap::Error::raw(clap::error::ErrorKind::InvalidSubcommand, e.to_string())
        })?;
        let mut axes: Vec<(usize, String, Vec<String>)> = Vec::new();
        for p in protocol.params() {
            if let Some(values) = sub.get_many::<String>(p.name) {
                let index = sub.index_of(p.name).unwrap_or(usize::MAX);
                let mut values: Vec<String> = values.cloned().collect();
                // `--latent ""`: an empty list (rejected by the spec with its own message).
                if values.iter().all(String::is_empty) {
                    values.clear();
                }
                axes.push((index, p.name.to_string(), values));
            }
        }
        axes.sort_by_key(|a| a.0);
        let options = SweepOptions::from_arg_matches(sub)?;
        Ok(SweepCommand {
            protocol,
            axes: axes.into_iter().map(|(_, n, v)| (n, v)).collect(),
            out: options.out,
            sample: options.sample,
            sample_seed: options.sample_seed,
            metrics: options.metric,
            common: options.common,
            json: options.json,
        })
    }

    fn update_from_arg_matches(&mut self, matches: &ArgMatches) -> Result<(), clap::Error> {
        *self = Self::from_arg_matches(matches)?;
        Ok(())
    }
}

impl Subcommand for SweepCommand {
    fn augment_subcommands(mut cmd: clap::Command) -> clap::Command {
        for p in Protocol::ALL {
            cmd = cmd.subcommand(protocol_command(p));
        }
        cmd.subcommand_required(true)
    }

    fn augment_subcommands_for_update(cmd: clap::Command) -> clap::Command {
        Self::augment_subcommands(cmd)
    }

    fn has_subcommand(name: &str) -> bool {
        Protocol::ALL.iter().any(|p| p.name() == name)
    }
}

#[cfg(test)]
mod tests {
    use clap::CommandFactory;

    use super::*;

    #[test]
    fn the_command_line_is_well_formed() {
        Cli::command().debug_assert();
    }

    #[test]
    fn sweep_flags_come_from_the_protocol_parameters() {
        let cli = Cli::try_parse_from([
            "smcd",
            "sweep",
            "filter",
            "--sigma-obs",
            "0.1,0.01",
            "--particles",
            "50",
            "--particles",
            "200",
            "--hidden",
            "32",
            "--out",
            "d",
            "--seed",
            "3",
        ])
        .unwrap();
        let Command::Sweep(SweepArgs { sweep }) = cli.command else {
            panic!("not sweep")
        };
        assert_eq!(sweep.protocol, Protocol::Filter);
        assert_eq!(
            sweep.axes,
            [
                (
                    "sigma_obs".to_string(),
                    vec!["0.1".to_string(), "0.01".to_string()]
                ),
                (
                    "particles".to_string(),
                    vec!["50".to_string(), "200".to_string()]
                ),
                ("latent".to_string(), vec!["32".to_string()]),
            ]
        );
        assert_eq!((sweep.common.seed, sweep.out), (3, PathBuf::from("d")));
        for p in Protocol::ALL {
            for param in p.params() {
                let flag = format!("--{}", flag_of(param.name));
                let cli = Cli::try_parse_from([
                    "smcd",
                    "sweep",
                    p.name(),
                    &flag,
                    param.default,
                    "--out",
                    "d",
                ]);
                assert!(cli.is_ok(), "{p} {flag}");
            }
        }
    }
}
