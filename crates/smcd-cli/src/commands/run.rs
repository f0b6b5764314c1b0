//! `smcd run`: the whole pipeline on an embedded configuration.
//!
//! 1. motor-babbling data of the two-link arm;
//! 2. a multi-task (M) and a Reptile (R) model and the VRNN of LV+N, cached in the output
//!    folder next to a JSON sidecar holding their training configuration (a second run
//!    with the same configuration reuses them; any change retrains);
//! 3. the look-ahead grid with LV+N (`predict.json`) and the control experiment without it
//!    (`control.json`; the appendix compares LV+N in look-ahead only);
//! 4. `run.mcap` (the grid's cells, repetition 0 of every control method with filter state
//!    and a 3D scene), plots (`lookahead.svg/png`, `control.svg/png`), `run.json`;
//! 5. a summary on stdout.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use smcd_core::vrnn::{LatentEstimate, VrnnConfig};
use smcd_core::{MaskSpec, OptimizerKind, PredictMode, Resampling, TrainableLayers};
use smcd_sim::control::{DT_S, Feedback, N_STEPS, TARGET_SPEED_RAD_S};
use smcd_sim::experiments::{ControlExperimentConfig, LookaheadConfig};
use smcd_sim::methods::{AdaptationConfig, Models, Training};
use smcd_sim::two_link::babbling_dataset;

use crate::arm_log;
use crate::cli::{FilterArgs, GdArgs, ImageFormat, RunArgs, Task, TrainOptions};
use crate::figures;
use crate::mcap_log::{LiveServer, McapLog};
use crate::models::{self, Cached, TrainSpec, TrainSummary, VRNN_EPOCHS, VrnnSpec, VrnnSummary};
use crate::progress::{Reporter, with_threads};
use crate::results::{ConfigRecord, ControlRecord, PredictRecord, version, write_json};
use crate::setup::{ControlSetup, LoadedModels, PredictSetup, adaptation_config, oracle_pf_config};
use crate::tables;

/// The embedded configuration of a run.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RunConfig {
    /// `"default"` or `"tiny"`.
    pub profile: String,
    /// Seed of data and models; look-ahead uses `seed + 1`, control `seed + 2`.
    pub seed: u64,
    /// Hidden width.
    pub hidden: usize,
    /// Hidden layers.
    pub depth: usize,
    /// Training tasks.
    pub train_tasks: usize,
    /// Episodes per training task.
    pub episodes: usize,
    /// Multi-task epochs.
    pub multitask_epochs: usize,
    /// Multi-task Adam learning rate.
    pub multitask_lr: f32,
    /// Reptile epochs.
    pub reptile_epochs: usize,
    /// Held-out look-ahead arms.
    pub lookahead_tasks: usize,
    /// Burn-in steps.
    pub burn_in: Vec<usize>,
    /// Look-ahead steps.
    pub lookahead: Vec<usize>,
    /// Control repetitions.
    pub repetitions: usize,
    /// SMCD particles.
    pub particles: usize,
    /// The VRNN of LV+N (trained on the M and R models' data).
    pub lv_model: VrnnConfig,
    /// Its training epochs.
    pub lv_epochs: usize,
    /// Steps per training window.
    pub lv_seq_len: usize,
    /// What LV+N predicts with.
    pub lv_estimate: LatentEstimate,
}

impl RunConfig {
    /// The default run: small models, the paper's protocols, 1000 control repetitions.
    pub fn default_run(seed: u64) -> Self {
        RunConfig {
            profile: "default".into(),
            seed,
            hidden: 256,
            depth: 2,
            train_tasks: 200,
            episodes: 50,
            multitask_epochs: 20,
            multitask_lr: 1e-3,
            reptile_epochs: 20,
            lookahead_tasks: 100,
            burn_in: vec![0, 5, 10, 20],
            lookahead: vec![1, 5, 10, 20],
            repetitions: 1000,
            particles: 200,
            lv_model: VrnnConfig::default(),
            lv_epochs: VRNN_EPOCHS,
            lv_seq_len: 2,
            lv_estimate: LatentEstimate::PosteriorMean,
        }
    }

    /// A seconds-long run for tests.
    pub fn tiny(seed: u64) -> Self {
        RunConfig {
            profile: "tiny".into(),
            seed,
            hidden: 32,
            depth: 2,
            train_tasks: 16,
            episodes: 8,
            multitask_epochs: 2,
            multitask_lr: 1e-3,
            reptile_epochs: 2,
            lookahead_tasks: 6,
            burn_in: vec![0, 5],
            lookahead: vec![1, 5],
            repetitions: 6,
            particles: 32,
            lv_model: VrnnConfig {
                state_dim: 16,
                feature_dim: 8,
                hidden_width: 16,
                ..Default::default()
            },
            lv_epochs: 2,
            lv_seq_len: 2,
            lv_estimate: LatentEstimate::PosteriorMean,
        }
    }

    fn train_options(&self, method: Training) -> TrainOptions {
        TrainOptions {
            hidden: self.hidden,
            depth: self.depth,
            dropout: 0.5,
            masked: MaskSpec::Last,
            epochs: Some(match method {
                Training::Multitask => self.multitask_epochs,
                Training::Reptile => self.reptile_epochs,
            }),
            batch_size: 64,
            lr: match method {
                Training::Multitask => Some(self.multitask_lr),
                Training::Reptile => None,
            },
            outer_lr: 0.1,
            inner_epochs: 1,
            tasks: self.train_tasks,
            episodes: self.episodes,
            episode_steps: 10,
            latent: self.lv_model.latent_dim,
            seq_len: self.lv_seq_len,
        }
    }

    /// The VRNN of LV+N: on the M and R models' data, with [`RunConfig::lv_model`].
    fn vrnn_spec(&self) -> Result<VrnnSpec> {
        let opts = TrainOptions {
            epochs: Some(self.lv_epochs),
            lr: None,
            ..self.train_options(Training::Multitask)
        };
        let mut spec = VrnnSpec::new(Task::TwoLink, &opts, self.seed)?;
        spec.config = self.lv_model.clone();
        Ok(spec)
    }

    fn filter_args(&self) -> FilterArgs {
        FilterArgs {
            particles: self.particles,
            flip_prob: 0.01,
            sigma_obs: 0.05,
            resampling: Resampling::Systematic,
            ess_threshold: 1.0,
            predict_mode: PredictMode::Mmse,
        }
    }

    fn gd_args(&self) -> GdArgs {
        GdArgs {
            gd_lr: 1e-3,
            gd_steps: 1,
            gd_window: 16,
            gd_optimizer: OptimizerKind::Adam,
            gd_layers: TrainableLayers::All,
        }
    }
}

/// A model of the run and where it came from.
#[derive(Debug, Clone, Serialize)]
struct ModelInfo<S> {
    path: PathBuf,
    cached: bool,
    summary: S,
}

/// The configuration record of a run: the run's profile and both experiments' records.
#[derive(Debug, Clone, Serialize)]
struct RunRecord {
    command: &'static str,
    version: &'static str,
    seed: u64,
    dt_s: f64,
    target_speed_rad_s: f64,
    run: RunConfig,
    predict: PredictRecord,
    control: ControlRecord,
}

impl ConfigRecord for RunRecord {
    fn seed(&self) -> u64 {
        self.seed
    }
    fn control_task(&self) -> Option<(f64, f64)> {
        Some((self.dt_s, self.target_speed_rad_s))
    }
}

/// Wall times of the stages, in seconds.
#[derive(Debug, Clone, Default, Serialize)]
struct Timings {
    models_s: f64,
    predict_s: f64,
    control_s: f64,
    outputs_s: f64,
    total_s: f64,
}

/// `run.json`: what the run did.
#[derive(Debug, Clone, Serialize)]
struct RunSummary<'a> {
    version: &'static str,
    config: &'a RunRecord,
    models: &'a [ModelInfo<TrainSummary>],
    lv_model: &'a ModelInfo<VrnnSummary>,
    threads: usize,
    timings: &'a Timings,
    files: &'a [PathBuf],
}

/// What [`train_models`] gives: the models, and where each came from (M and R, LV).
type TrainedModels = (
    LoadedModels,
    Vec<ModelInfo<TrainSummary>>,
    ModelInfo<VrnnSummary>,
);

/// Train or reuse the M and R models and the VRNN of LV+N, on one dataset.
fn train_models(
    out: &Path,
    cfg: &RunConfig,
    retrain: bool,
    reporter: &Reporter,
) -> Result<TrainedModels> {
    let mut data = None;
    let mut infos = Vec::new();
    let mut loaded = Vec::new();
    for method in Training::ALL {
        let spec = TrainSpec::new(Task::TwoLink, method, &cfg.train_options(method), cfg.seed)?;
        let path = out.join(format!("model-{method}.safetensors"));
        let (model, summary, was_cached) =
            train_or_reuse(&path, &spec, spec.prefix(), retrain, reporter, |spec| {
                let d = match &data {
                    Some(d) => d,
                    None => data.insert(babbling_dataset(&spec.data)?),
                };
                models::train_model(spec, d, reporter)
            })?;
        loaded.push(Arc::new(model));
        infos.push(ModelInfo {
            path,
            cached: was_cached,
            summary,
        });
    }
    let reptile = loaded.pop();
    let multitask = loaded.pop();
    let spec = cfg.vrnn_spec()?;
    let path = out.join("model-vrnn.safetensors");
    let (vrnn, summary, was_cached) =
        train_or_reuse(&path, &spec, "LV", retrain, reporter, |spec| {
            // The same data as the M and R models (a test holds the configurations equal).
            let d = match &data {
                Some(d) => d,
                None => data.insert(babbling_dataset(&spec.data)?),
            };
            models::train_vrnn_model(spec, d, reporter)
        })?;
    let lv = ModelInfo {
        path,
        cached: was_cached,
        summary,
    };
    Ok((
        LoadedModels {
            models: Models {
                multitask,
                reptile,
                vrnn: Some(Arc::new(vrnn)),
            },
            paths: (Some(infos[0].path.clone()), Some(infos[1].path.clone())),
            vrnn_path: Some(lv.path.clone()),
        },
        infos,
        lv,
    ))
}

/// The training set of the M and R models.
#[cfg(test)]
fn models_data(cfg: &RunConfig) -> Result<smcd_sim::two_link::BabblingConfig> {
    Ok(TrainSpec::new(
        Task::TwoLink,
        Training::Multitask,
        &cfg.train_options(Training::Multitask),
        cfg.seed,
    )?
    .data)
}

/// The model `spec` describes at `path`: reused from the cache when its sidecar holds the
/// same configuration (and `retrain` is false), else trained by `train` and saved.
fn train_or_reuse<S: models::ModelSpec>(
    path: &Path,
    spec: &S,
    prefix: &str,
    retrain: bool,
    reporter: &Reporter,
    train: impl FnOnce(&S) -> Result<(S::Model, S::Summary)>,
) -> Result<(S::Model, S::Summary, bool)> {
    let cached = if retrain {
        Cached::Miss("--retrain".into())
    } else {
        models::load_cached(path, spec)?
    };
    match cached {
        Cached::Hit(model, summary) => {
            reporter.note(format!(
                "train {prefix}: reusing cached model {} (same training configuration)",
                path.display()
            ));
            Ok((model, summary, true))
        }
        Cached::Miss(why) => {
            reporter.note(format!("train {prefix}: training ({why})"));
            let (model, summary) = train(spec)?;
            models::save_model(path, &model, spec, &summary)?;
            Ok((model, summary, false))
        }
    }
}

/// Run `smcd run`.
pub fn run(args: &RunArgs) -> Result<()> {
    let start = Instant::now();
    let reporter = Reporter::new(args.common.quiet);
    let seed = args.common.seed;
    let mut cfg = if args.tiny {
        RunConfig::tiny(seed)
    } else {
        RunConfig::default_run(seed)
    };
    if let Some(r) = args.repetitions {
        cfg.repetitions = r;
    }
    if let Some(t) = args.tasks {
        cfg.lookahead_tasks = t;
    }
    cfg.lv_estimate = args.lv_estimate;
    // Look-ahead uses seed + 1, control seed + 2 (for tasks, starts and filters alike).
    let (fa, ga) = (cfg.filter_args(), cfg.gd_args());
    let predict = PredictSetup {
        grid: LookaheadConfig {
            n_tasks: cfg.lookahead_tasks,
            burn_in_steps: cfg.burn_in.clone(),
            lookahead_steps: cfg.lookahead.clone(),
            seed: seed.wrapping_add(1),
            ..Default::default()
        },
        adaptation: AdaptationConfig {
            latent_estimate: cfg.lv_estimate,
            ..adaptation_config(&fa, &ga, seed.wrapping_add(1))
        },
    };
    let control = ControlSetup {
        experiment: ControlExperimentConfig {
            control: ControlSetup::task(N_STEPS, DT_S, TARGET_SPEED_RAD_S, Feedback::Measured),
            repetitions: cfg.repetitions,
            seed: seed.wrapping_add(2),
        },
        adaptation: adaptation_config(&fa, &ga, seed.wrapping_add(2)),
        oracle_pf: oracle_pf_config(200, 0.02, seed.wrapping_add(2)),
    };
    // Bad settings (--repetitions 0, --tasks 0) fail before any training.
    predict.grid.validate()?;
    control.experiment.validate()?;
    let out = &args.out;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let threads = args
        .common
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    reporter.note(format!(
        "smcd run ({} profile) into {}: seed {seed}, {threads} threads; control task dt = {DT_S} s, target speed {TARGET_SPEED_RAD_S} rad/s",
        cfg.profile,
        out.display()
    ));

    // Started before the work, so a viewer can connect while the models train.
    let live = LiveServer::start(&args.live)?;

    let mut timings = Timings::default();
    let t = Instant::now();
    let (models, infos, lv) = with_threads(args.common.threads, || {
        train_models(out, &cfg, args.retrain, &reporter)
    })?;
    timings.models_s = t.elapsed().as_secs_f64();

    let t = Instant::now();
    let pout = with_threads(args.common.threads, || predict.run(&models, &reporter))?;
    timings.predict_s = t.elapsed().as_secs_f64();

    let t = Instant::now();
    let (cout, rec) = with_threads(args.common.threads, || {
        control.run(&models, true, &reporter)
    })?;
    let rec = rec.expect("recorded");
    timings.control_s = t.elapsed().as_secs_f64();

    // Files.
    let t = Instant::now();
    let predict_json = out.join("predict.json");
    let control_json = out.join("control.json");
    write_json(&predict_json, &pout)?;
    write_json(&control_json, &cout)?;
    let record = RunRecord {
        command: "run",
        version: version(),
        seed,
        dt_s: DT_S,
        target_speed_rad_s: TARGET_SPEED_RAD_S,
        run: cfg.clone(),
        predict: pout.config.clone(),
        control: cout.config.clone(),
    };
    let mcap_path = out.join("run.mcap");
    let log = McapLog::create(Some(&mcap_path), &record, live.as_ref())?;
    arm_log::lookahead(&log, &pout);
    arm_log::control(&log, &cout, &rec);
    log.finish()?;
    if let Some(live) = live {
        live.stop();
    }
    let formats = [ImageFormat::Svg, ImageFormat::Png];
    let mut files = vec![predict_json, control_json, mcap_path];
    files.extend(figures::save_lookahead(
        &pout,
        &out.join("lookahead"),
        &formats,
    )?);
    files.extend(figures::save_control(
        &cout,
        &out.join("control"),
        &formats,
    )?);
    timings.outputs_s = t.elapsed().as_secs_f64();
    let total = start.elapsed().as_secs_f64();
    timings.total_s = total;
    let run_json = out.join("run.json");
    files.push(run_json.clone());
    write_json(
        &run_json,
        &serde_json::to_value(RunSummary {
            version: version(),
            config: &record,
            models: &infos,
            lv_model: &lv,
            threads,
            timings: &timings,
            files: &files,
        })?,
    )?;

    // Summary.
    println!(
        "smcd run ({} profile): {} in {total:.1} s (seed {seed}, {threads} threads)",
        cfg.profile,
        out.display()
    );
    for (prefix, info) in ["M (multi-task)", "R (Reptile)"].iter().zip(&infos) {
        println!(
            "model {prefix:<15} {} hidden {}×{}, dropout 0.5, {} samples, held-out MSE {:.4} ({})",
            info.path.display(),
            cfg.depth,
            cfg.hidden,
            info.summary.samples,
            info.summary.heldout_mse,
            if info.cached { "cached" } else { "trained" }
        );
    }
    let c = &cfg.lv_model;
    println!(
        "model {:<15} {} VRNN latent {}, state {}, heads {}×{}, {} epochs of {}-step windows, held-out -ELBO/step {:.4} ({}); LV+N predicts with the {} estimate",
        "LV (latent var.)",
        lv.path.display(),
        c.latent_dim,
        c.state_dim,
        c.hidden_layers,
        c.hidden_width,
        cfg.lv_epochs,
        cfg.lv_seq_len,
        lv.summary.heldout.neg_elbo,
        if lv.cached { "cached" } else { "trained" },
        cfg.lv_estimate
    );
    println!();
    print!("{}", tables::lookahead(&pout));
    println!();
    print!("{}", tables::control(&cout));
    println!();
    println!("files:");
    for f in &files {
        println!("  {}", f.display());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::*;
    use crate::cli::{Cli, Command};

    /// `smcd train` with its defaults trains exactly `smcd run`'s models (same cache key).
    #[test]
    fn train_defaults_are_the_run_models() {
        for method in Training::ALL {
            let name = method.to_string();
            let cli =
                Cli::try_parse_from(["smcd", "train", "--method", &name, "--out", "x.safetensors"])
                    .unwrap();
            let Command::Train(args) = cli.command else {
                panic!("not train")
            };
            let from_train = TrainSpec::new(Task::TwoLink, method, &args.train, 0).unwrap();
            let cfg = RunConfig::default_run(0);
            let from_run =
                TrainSpec::new(Task::TwoLink, method, &cfg.train_options(method), 0).unwrap();
            assert_eq!(from_train, from_run, "{name}");
        }
        for name in ["vrnn", "lv"] {
            let cli =
                Cli::try_parse_from(["smcd", "train", "--method", name, "--out", "x.safetensors"])
                    .unwrap();
            let Command::Train(args) = cli.command else {
                panic!("not train")
            };
            let from_train = VrnnSpec::new(Task::TwoLink, &args.train, 0).unwrap();
            assert_eq!(from_train, RunConfig::default_run(0).vrnn_spec().unwrap());
            // The same data as the M and R models.
            assert_eq!(
                from_train.data,
                models_data(&RunConfig::default_run(0)).unwrap()
            );
        }
    }

    /// `smcd sweep control` at its defaults trains exactly `smcd run`'s models, so its
    /// default cell is `smcd run`'s control experiment.
    #[test]
    fn sweep_control_defaults_are_the_run_models() {
        use smcd_sim::sweep::{ModelSpec, Protocol, Sampling, SweepSpec};
        let seed = 4;
        let spec = SweepSpec::new(Protocol::Control, vec![], Sampling::Grid, seed).unwrap();
        let cells = spec.cells();
        let models = Protocol::Control.implementation().models(&cells[0], seed);
        let cfg = RunConfig::default_run(seed);
        assert_eq!(models.len(), 2);
        for (model, method) in models.iter().zip(Training::ALL) {
            let ModelSpec::TwoLink(sim) = model;
            let cli =
                TrainSpec::new(Task::TwoLink, method, &cfg.train_options(method), seed).unwrap();
            assert_eq!(sim.training, cli.method);
            assert_eq!(sim.widths, cli.widths);
            assert_eq!(sim.dropout, cli.dropout);
            assert_eq!(sim.data, cli.data);
            assert_eq!(sim.init_seed, cli.init_seed);
            assert_eq!(sim.multitask, cli.multitask);
            assert_eq!(sim.reptile, cli.reptile);
            assert_eq!(cli.masked, MaskSpec::Last);
        }
    }
}
