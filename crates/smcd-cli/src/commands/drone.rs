//! `smcd drone run`: the drone study of appendix B end to end.
//!
//! 1. the operators' landings (`drone-data.safetensors`, cached next to a JSON sidecar
//!    with the dataset configuration);
//! 2. the multi-task (M) and Reptile (R) behaviour-cloning networks
//!    (`drone-model-{multitask,reptile}.safetensors`, cached with `drone-models.json`: the
//!    dataset and training configuration, the state scaling and what training did; any
//!    change retrains, `--retrain` forces);
//! 3. the filter and GD settings, chosen on the known operators' held-out landings;
//! 4. the per-operator fine-tuning diagnostic (how much of the commands is the operator's
//!    own);
//! 5. the look-ahead RMSE grid of `M+S`, `M+N`, `M+G`, `R+S`, `R+N`, `R+G`, and what the
//!    masks know;
//! 6. `drone.json`, the figures (`drone-lookahead`, `drone-interpret`, SVG and PNG),
//!    `drone.mcap` (a landing of each strategy in 3D, [`robot_log`](crate::robot_log)) and a summary on
//!    stdout.
//!
//! `--seed s` adds `s` to every seed of the study (data, initial weights, training,
//! look-ahead, filters, interpretation), so `--seed 0` runs the profile's study as the
//! library defines it ([`DroneStudyConfig::default`], [`DroneStudyConfig::paper`]).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use smcd_core::MaskedMlp;
use smcd_sim::drone::{
    BehaviourConfig, DatasetConfig, DroneDataset, DroneLookaheadConfig, DroneMethodFactory,
    DroneModels, DroneStudyConfig, InputScaling, InterpretConfig, OperatorFitConfig,
    SelectionConfig, Split, TrainingReport, drone_interpret, drone_lookahead, per_operator_fit,
    select_adaptation, train_models,
};
use smcd_sim::methods::{LearnedMethod, Training};

use crate::cli::{DroneArgs, DroneCommand, DroneRunArgs, ImageFormat, Profile};
use crate::figures;
use crate::mcap_log::McapLog;
use crate::progress::{Reporter, with_threads};
use crate::results::{
    DroneDataSummary, DroneOutput, DroneRecord, DroneTimings, ModelRecord, ModelsRecord,
    as_json_value, version, write_json,
};
use crate::robot_log::{DroneLanding, pick_drone_landings, write_drone_landings};
use crate::tables;

/// The cached dataset.
const DATA_FILE: &str = "drone-data.safetensors";
/// The cached networks and their sidecar.
const MODEL_FILES: [(Training, &str); 2] = [
    (Training::Multitask, "drone-model-multitask.safetensors"),
    (Training::Reptile, "drone-model-reptile.safetensors"),
];
const MODELS_SIDECAR: &str = "drone-models.json";
/// The 3D log and how many landings it shows (one per strategy).
const MCAP_FILE: &str = "drone.mcap";
const MCAP_LANDINGS: usize = 4;
/// Format tags of the sidecars.
const DATA_FORMAT: &str = "smcd-drone-data-cache/1";
const MODELS_FORMAT: &str = "smcd-drone-models/1";

/// Run `smcd drone …`.
pub fn run(args: &DroneArgs) -> Result<()> {
    match &args.command {
        DroneCommand::Run(a) => run_study(a),
    }
}

/// A study small enough for tests (seconds): 4 known operators × (2 + 1) landings, 2
/// unknown × 2, 32-wide networks trained 2 epochs, 4 filter candidates of 64 particles.
fn tiny() -> DroneStudyConfig {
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
            ..Default::default()
        },
        models,
        selection,
        lookahead: DroneLookaheadConfig {
            burn_in_ratios: vec![0.1, 0.4],
            horizon_ratios: vec![0.1, 0.3],
            ..Default::default()
        },
        interpret: InterpretConfig {
            burn_in_ratios: vec![0.3, 0.8],
            k: 3,
            ..Default::default()
        },
    }
}

/// The study's configuration and its profile name, with every seed set from `seed`.
fn study_config(args: &DroneRunArgs) -> Result<(DroneStudyConfig, String)> {
    let (mut study, profile) = if let Some(path) = &args.config {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading --config {}", path.display()))?;
        let study: DroneStudyConfig = serde_json::from_str(&text).with_context(|| {
            format!(
                "--config {}: not a drone study configuration",
                path.display()
            )
        })?;
        (study, path.display().to_string())
    } else if args.tiny {
        (tiny(), "tiny".to_string())
    } else {
        match args.profile {
            Profile::Default => (DroneStudyConfig::default(), "default".to_string()),
            Profile::Paper => (DroneStudyConfig::paper(), "paper".to_string()),
        }
    };
    let s = args.common.seed;
    for seed in [
        &mut study.dataset.seed,
        &mut study.models.init_seed,
        &mut study.models.multitask.seed,
        &mut study.models.reptile.seed,
        &mut study.lookahead.seed,
        &mut study.selection.base.filter.seed,
        &mut study.interpret.seed,
    ] {
        *seed = seed.wrapping_add(s);
    }
    study.validate()?;
    Ok((study, profile))
}

/// The data cache's sidecar.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct DataSidecar {
    format: String,
    version: String,
    #[serde(serialize_with = "as_json_value")]
    config: DatasetConfig,
    summary: DroneDataSummary,
}

/// The models cache's sidecar.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct ModelsSidecar {
    format: String,
    version: String,
    #[serde(serialize_with = "as_json_value")]
    dataset: DatasetConfig,
    #[serde(serialize_with = "as_json_value")]
    models: BehaviourConfig,
    scaling: InputScaling,
    report: TrainingReport,
}

fn sidecar_path(file: &Path) -> PathBuf {
    let mut s = file.as_os_str().to_owned();
    s.push(".json");
    PathBuf::from(s)
}

fn summarise(data: &DroneDataset) -> DroneDataSummary {
    let splits = Split::ALL
        .iter()
        .map(|&s| {
            let idx = data.indices(s);
            let ok = idx
                .iter()
                .filter(|&&i| data.trajectories()[i].success)
                .count();
            (s.name().to_string(), [idx.len(), ok])
        })
        .collect();
    DroneDataSummary {
        n_trajectories: data.trajectories().len(),
        n_steps: data.n_steps(),
        splits,
    }
}

/// Why the cached dataset cannot be used, or the dataset.
fn cached_data(
    path: &Path,
    config: &DatasetConfig,
) -> Result<std::result::Result<DroneDataset, String>> {
    let side = sidecar_path(path);
    if !path.exists() || !side.exists() {
        return Ok(Err("no cached data".into()));
    }
    let text =
        std::fs::read_to_string(&side).with_context(|| format!("reading {}", side.display()))?;
    let sidecar: DataSidecar = match serde_json::from_str(&text) {
        Ok(s) => s,
        Err(e) => return Ok(Err(format!("unreadable sidecar ({e})"))),
    };
    if sidecar.format != DATA_FORMAT {
        return Ok(Err(format!("sidecar format {}", sidecar.format)));
    }
    if sidecar.config != *config {
        return Ok(Err("the dataset configuration changed".into()));
    }
    match DroneDataset::load(path) {
        Ok(d) if d.config() == config => Ok(Ok(d)),
        Ok(_) => Ok(Err(
            "the data file's configuration differs from its sidecar".into(),
        )),
        Err(e) => Ok(Err(format!("unreadable data ({e})"))),
    }
}

/// Generate or reuse the dataset; whether it was cached.
fn data_stage(
    out: &Path,
    config: &DatasetConfig,
    retrain: bool,
    reporter: &Reporter,
) -> Result<(DroneDataset, bool)> {
    let path = out.join(DATA_FILE);
    let why = if retrain {
        "--retrain".to_string()
    } else {
        match cached_data(&path, config)? {
            Ok(d) => {
                reporter.note(format!(
                    "data: reusing cached {} (same configuration): {} landings",
                    path.display(),
                    d.trajectories().len()
                ));
                return Ok((d, true));
            }
            Err(why) => why,
        }
    };
    reporter.note(format!("data: generating ({why})"));
    let stage = reporter.bar("data", config.n_trajectories() as u64);
    let data = DroneDataset::generate(config, &stage.callback())?;
    let summary = summarise(&data);
    let train = summary.splits["train"];
    stage.finish(format!(
        "{} landings, {} steps, {}/{} training landings succeeded",
        summary.n_trajectories, summary.n_steps, train[1], train[0]
    ));
    data.save(&path)
        .with_context(|| format!("writing {}", path.display()))?;
    let sidecar = DataSidecar {
        format: DATA_FORMAT.into(),
        version: version().into(),
        config: *config,
        summary,
    };
    write_json(&sidecar_path(&path), &sidecar)?;
    Ok((data, false))
}

/// Why the cached networks cannot be used, or them and their report.
fn cached_models(
    out: &Path,
    dataset: &DatasetConfig,
    config: &BehaviourConfig,
) -> Result<std::result::Result<(DroneModels, TrainingReport), String>> {
    let side = out.join(MODELS_SIDECAR);
    let files: Vec<PathBuf> = MODEL_FILES.iter().map(|(_, f)| out.join(f)).collect();
    if !side.exists() || files.iter().any(|f| !f.exists()) {
        return Ok(Err("no cached models".into()));
    }
    let text =
        std::fs::read_to_string(&side).with_context(|| format!("reading {}", side.display()))?;
    let sidecar: ModelsSidecar = match serde_json::from_str(&text) {
        Ok(s) => s,
        Err(e) => return Ok(Err(format!("unreadable sidecar ({e})"))),
    };
    if sidecar.format != MODELS_FORMAT {
        return Ok(Err(format!("sidecar format {}", sidecar.format)));
    }
    if sidecar.dataset != *dataset {
        return Ok(Err("the dataset configuration changed".into()));
    }
    if sidecar.models != *config {
        return Ok(Err("the training configuration changed".into()));
    }
    let load = |p: &Path| MaskedMlp::load(p).map(Arc::new);
    match (load(&files[0]), load(&files[1])) {
        (Ok(multitask), Ok(reptile)) => Ok(Ok((
            DroneModels {
                multitask,
                reptile,
                scaling: Arc::new(sidecar.scaling),
            },
            sidecar.report,
        ))),
        (Err(e), _) | (_, Err(e)) => Ok(Err(format!("unreadable weights ({e})"))),
    }
}

/// Train or reuse M and R; whether they were cached.
fn models_stage(
    out: &Path,
    data: &DroneDataset,
    config: &BehaviourConfig,
    retrain: bool,
    reporter: &Reporter,
) -> Result<(DroneModels, TrainingReport, bool)> {
    let why = if retrain {
        "--retrain".to_string()
    } else {
        match cached_models(out, data.config(), config)? {
            Ok((models, report)) => {
                reporter.note(format!(
                    "train M and R: reusing cached models in {} (same data and training configuration)",
                    out.display()
                ));
                return Ok((models, report, true));
            }
            Err(why) => why,
        }
    };
    reporter.note(format!("train M and R: training ({why})"));
    let epochs = config.multitask.epochs + config.reptile.epochs;
    let stage = reporter.bar("train M, R", epochs as u64);
    let bar = stage.bar().clone();
    let (models, report) = train_models(data, config, &mut |name, p| {
        if p.done == p.per_epoch {
            bar.inc(1);
        }
        if p.done % 16 == 0 || p.done == p.per_epoch {
            bar.set_message(format!("{name} epoch {} loss {:.4}", p.epoch + 1, p.loss));
        }
    })?;
    stage.finish(format!(
        "M held-out MSE {:.5} ({:.0} s), R {:.5} ({:.0} s)",
        report.multitask.heldout_mse,
        report.multitask.seconds,
        report.reptile.heldout_mse,
        report.reptile.seconds
    ));
    for ((_, file), model) in MODEL_FILES.iter().zip([&models.multitask, &models.reptile]) {
        let path = out.join(file);
        model
            .save(&path)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    let sidecar = ModelsSidecar {
        format: MODELS_FORMAT.into(),
        version: version().into(),
        dataset: *data.config(),
        models: config.clone(),
        scaling: (*models.scaling).clone(),
        report: report.clone(),
    };
    write_json(&out.join(MODELS_SIDECAR), &sidecar)?;
    Ok((models, report, false))
}

/// What the pipeline produced (before files).
struct Study {
    output: DroneOutput,
    cached: (bool, bool),
    data: DroneDataset,
}

fn pipeline(
    out: &Path,
    study: &DroneStudyConfig,
    profile: &str,
    args: &DroneRunArgs,
    reporter: &Reporter,
    threads: usize,
) -> Result<Study> {
    let start = Instant::now();
    let mut timings = DroneTimings::default();

    let t = Instant::now();
    let (data, data_cached) = data_stage(out, &study.dataset, args.retrain, reporter)?;
    timings.data_s = t.elapsed().as_secs_f64();

    let t = Instant::now();
    let (models, training, models_cached) =
        models_stage(out, &data, &study.models, args.retrain, reporter)?;
    timings.models_s = t.elapsed().as_secs_f64();

    let t = Instant::now();
    let n_known = data.indices(Split::KnownHeldout).len();
    let candidates = study.selection.filters().len() + study.selection.gds().len();
    let stage = reporter.bar("selection", (candidates * n_known) as u64);
    let selection = select_adaptation(
        &models,
        &data,
        &study.selection,
        &study.lookahead,
        &stage.callback(),
    )?;
    let chosen = selection.chosen.clone();
    stage.finish(format!(
        "{} filters and {} GD rates on {n_known} known held-out landings: N {}, flip {}, sigma {:?}; GD lr {}",
        study.selection.filters().len(),
        study.selection.gds().len(),
        chosen.filter.n_particles,
        chosen.filter.flip_prob,
        chosen.filter.sigma_obs,
        chosen.gd.lr
    ));
    timings.selection_s = t.elapsed().as_secs_f64();

    let t = Instant::now();
    let n_ops = data.operators().iter().filter(|o| o.known).count();
    let stage = reporter.bar("operator fit", n_ops as u64);
    let fit_config = OperatorFitConfig {
        training: smcd_core::MultiTaskConfig {
            seed: study.models.multitask.seed,
            ..OperatorFitConfig::default().training
        },
    };
    let operator_fit = per_operator_fit(&models, &data, &fit_config, &stage.callback())?;
    stage.finish(format!(
        "fine-tuned on each operator: held-out MSE {:.5} → {:.5} ({:+.1} %)",
        operator_fit.pooled_mse,
        operator_fit.own_mse,
        -100.0 * operator_fit.reduction
    ));
    timings.operator_fit_s = t.elapsed().as_secs_f64();

    let t = Instant::now();
    let methods = LearnedMethod::lookahead_methods(&Training::ALL);
    let factory = DroneMethodFactory::new(&models, chosen.clone());
    let n_test = n_known + data.indices(Split::Unknown).len();
    let stage = reporter.bar("look-ahead", (methods.len() * n_test) as u64);
    let look = drone_lookahead(
        &methods,
        &factory,
        &data,
        &study.lookahead,
        &stage.callback(),
    )?;
    stage.finish(format!(
        "{} methods × {n_test} test landings × {} cells",
        methods.len(),
        look.config.burn_in_ratios.len() * look.config.horizon_ratios.len()
    ));
    timings.lookahead_s = t.elapsed().as_secs_f64();

    let t = Instant::now();
    let stage = reporter.bar("interpret", data.trajectories().len() as u64);
    let interp = drone_interpret(
        &models,
        &chosen.filter,
        &data,
        &study.interpret,
        &stage.callback(),
    )?;
    stage.finish(format!(
        "masks of {} landings at {} burn-in ratios",
        data.trajectories().len(),
        interp.config.burn_in_ratios.len()
    ));
    timings.interpret_s = t.elapsed().as_secs_f64();

    let (lookahead, interpret) = DroneOutput::rows(&look, &interp);
    let model_record = |m: &MaskedMlp, t: Training| {
        let file = MODEL_FILES
            .iter()
            .find(|(tt, _)| *tt == t)
            .map(|(_, f)| out.join(f));
        ModelRecord::new(m, file.as_deref())
    };
    timings.total_s = start.elapsed().as_secs_f64();
    Ok(Study {
        output: DroneOutput {
            lookahead,
            interpret,
            config: DroneRecord {
                command: "drone run".into(),
                version: version().into(),
                seed: args.common.seed,
                profile: profile.to_string(),
                study: study.clone(),
                adaptation: chosen,
                models: ModelsRecord {
                    multitask: Some(model_record(&models.multitask, Training::Multitask)),
                    reptile: Some(model_record(&models.reptile, Training::Reptile)),
                    vrnn: None,
                },
            },
            selection,
            training,
            operator_fit,
            data: summarise(&data),
            threads,
            timings,
        },
        cached: (data_cached, models_cached),
        data,
    })
}

/// Run `smcd drone run`.
fn run_study(args: &DroneRunArgs) -> Result<()> {
    let start = Instant::now();
    let reporter = Reporter::new(args.common.quiet);
    let (study, profile) = study_config(args)?;
    if args.common.threads == Some(0) {
        bail!("--threads must be at least 1");
    }
    let out = &args.out;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let threads = args
        .common
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    reporter.note(format!(
        "smcd drone run ({profile} profile) into {}: seed {}, {threads} threads; {} known operators × ({} + {}) landings, {} unknown × {}",
        out.display(),
        args.common.seed,
        study.dataset.n_known_operators,
        study.dataset.train_per_operator,
        study.dataset.heldout_per_operator,
        study.dataset.n_unknown_operators,
        study.dataset.unknown_per_operator
    ));
    let Study {
        mut output,
        cached,
        data,
    } = with_threads(args.common.threads, || {
        pipeline(out, &study, &profile, args, &reporter, threads)
    })?;

    let t = Instant::now();
    let json = out.join("drone.json");
    let formats = [ImageFormat::Svg, ImageFormat::Png];
    let mut files = vec![json.clone()];
    files.extend(figures::save_drone_lookahead(
        &output,
        &out.join("drone-lookahead"),
        &formats,
    )?);
    files.extend(figures::save_drone_interpret(
        &output,
        &out.join("drone-interpret"),
        &formats,
    )?);
    let mcap = out.join(MCAP_FILE);
    let env = &data.config().env;
    let landings: Vec<DroneLanding> = pick_drone_landings(&data, MCAP_LANDINGS)
        .into_iter()
        .map(|i| DroneLanding::from_view(env, i, &data.trajectory(i)))
        .collect();
    let log = McapLog::create(Some(&mcap), &output.config, None)?;
    write_drone_landings(&log, &landings)?;
    log.finish()?;
    files.push(mcap);
    output.timings.outputs_s = t.elapsed().as_secs_f64();
    output.timings.total_s = start.elapsed().as_secs_f64();
    write_json(&json, &output)?;

    if args.json {
        println!("{}", serde_json::to_string_pretty(&output)?);
        return Ok(());
    }
    println!(
        "smcd drone run ({profile} profile): {} in {:.1} s (seed {}, {threads} threads; data {}, models {})",
        out.display(),
        output.timings.total_s,
        args.common.seed,
        if cached.0 { "cached" } else { "generated" },
        if cached.1 { "cached" } else { "trained" }
    );
    print!("{}", tables::drone_summary(&output));
    println!();
    print!("{}", tables::drone_lookahead(&output));
    println!();
    print!("{}", tables::drone_interpret(&output));
    println!();
    println!("files:");
    let mut all: BTreeMap<String, ()> = BTreeMap::new();
    for f in files
        .iter()
        .cloned()
        .chain([out.join(DATA_FILE), out.join(MODELS_SIDECAR)])
        .chain(MODEL_FILES.iter().map(|(_, f)| out.join(f)))
    {
        all.insert(f.display().to_string(), ());
    }
    for f in all.keys() {
        println!("  {f}");
    }
    Ok(())
}
