//! `smcd ant run --out DIR`: the crippled-leg experiment of appendix C end to end. Collect
//! random-action data, train the dynamics model (both cached in DIR and reused when their
//! settings match), choose SMCD's and GD's settings on the held-out intact episodes, run
//! every planner × adaptation × setting cell, and write `ant.json`, the figure
//! (`ant.svg` / `ant.png`), `ant.mcap` (one crippled CEM episode per adaptation) and a
//! table on stdout.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use serde_json::json;
use smcd_core::{MaskedMlp, SigmaObs};
use smcd_sim::ant::experiment::{
    self, Cell, ExperimentConfig, ExperimentResult, Setting, TuneReport,
};
use smcd_sim::ant::{
    AntDataset, CollectConfig, DynamicsConfig, DynamicsReport, PlannerKind, RolloutError,
    open_loop_error, parse_cripple_cycle, train_dynamics,
};
use smcd_sim::methods::{Adaptation, AdaptationConfig};

use crate::ant_log::RecordedEpisode;
use crate::cli::{AntProfile, AntRunArgs};
use crate::progress::{Reporter, with_threads};
use crate::results::write_json;

/// What the cached model was made from: it is reused only when this matches.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct ModelKey {
    collect: CollectConfig,
    dynamics: DynamicsConfig,
}

/// `DIR/model.json`: the model's key and what training measured.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct ModelInfo {
    key: ModelKey,
    report: DynamicsReport,
    rollout: RolloutError,
}

/// `DIR/tune.json`: the choice of the adapters' settings for one model.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct TuneInfo {
    key: ModelKey,
    base: AdaptationConfig,
    report: TuneReport,
}

/// Run `smcd ant run`.
pub fn run(args: &AntRunArgs) -> Result<()> {
    let reporter = Reporter::new(args.common.quiet);
    let seed = args.common.seed;
    let (mut collect, mut dynamics, mut config) = match args.profile {
        AntProfile::Default => (
            CollectConfig::default(),
            DynamicsConfig::default(),
            ExperimentConfig::default(),
        ),
        AntProfile::Paper => (
            CollectConfig::paper(),
            DynamicsConfig::paper(),
            ExperimentConfig::paper(),
        ),
    };
    collect.seed = seed;
    if let Some(legs) = &args.cripple_cycle {
        collect.cripple_cycle = parse_cripple_cycle(legs).context("--cripple-cycle")?;
    }
    if let Some(n) = args.transitions {
        let steps = collect.steps_per_episode;
        if n < steps {
            bail!("--transitions {n} is fewer than one episode of {steps} steps");
        }
        collect.episodes = n / steps;
    }
    dynamics.seed = seed;
    if let Some(h) = &args.hidden {
        dynamics.hidden = h.clone();
    }
    if let Some(p) = args.dropout {
        dynamics.dropout = p;
    }
    if let Some(m) = &args.masked {
        dynamics.masked = m.clone();
    }
    if let Some(e) = args.epochs {
        dynamics.epochs = e;
    }
    config.seed = seed;
    config.planners = args.planners.clone();
    config.adaptations = args.adapt.clone();
    if let Some(k) = args.episodes {
        config.episodes = k;
    }
    if let Some(t) = args.steps {
        config.steps = t;
    }
    if let Some(h) = args.horizon {
        config.horizon = h;
    }
    config.adaptation.filter.n_particles = args.particles;
    config.precision = args.precision.parse()?;
    if let Some(legs) = &args.test_legs {
        config.crippled_legs = legs
            .split(',')
            .map(str::parse)
            .collect::<smcd_core::Result<_>>()
            .context("--test-legs")?;
    }
    if let Some(v) = &args.fixed {
        let &[sigma, q, lr] = v.as_slice() else {
            bail!(
                "--fixed takes three values, SIGMA,FLIP_PROB,LR; got {}",
                v.len()
            );
        };
        let ok = sigma.is_finite()
            && sigma > 0.0
            && (0.0..=1.0).contains(&q)
            && lr.is_finite()
            && lr > 0.0;
        if !ok {
            bail!(
                "--fixed {sigma},{q},{lr}: needs σ > 0, a flip probability in [0, 1] and a learning rate > 0"
            );
        }
        config.adaptation.filter.sigma_obs = SigmaObs::Scalar(sigma);
        config.adaptation.filter.flip_prob = q;
        config.adaptation.gd.lr = lr as f32;
    }
    config.validate()?;
    let key = ModelKey {
        collect: collect.clone(),
        dynamics: dynamics.clone(),
    };
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;

    with_threads(args.common.threads, || {
        let data = data(&args.out, &collect, &reporter)?;
        let (model, info) = model(&args.out, &key, &data, &reporter)?;
        let model = Arc::new(model);
        let tune = match &args.fixed {
            Some(_) => None,
            None => {
                let tune = tune(
                    &args.out,
                    &key,
                    &model,
                    &data,
                    &config.adaptation,
                    &reporter,
                )?;
                config.adaptation = tune.report.chosen.clone();
                Some(tune.report)
            }
        };
        let n_units = config.cells().len() * config.episodes;
        let stage = reporter.bar("cells", n_units as u64);
        let result = experiment::run_experiment(&model, &config, &stage.callback())?;
        stage.finish(format!(
            "{} cells × {} episodes × {} steps",
            result.results.len(),
            config.episodes,
            config.steps
        ));
        write_outputs(args, &model, &result, &info, tune.as_ref(), &reporter)
    })
}

fn data(dir: &Path, collect: &CollectConfig, reporter: &Reporter) -> Result<AntDataset> {
    let path = dir.join("data.safetensors");
    if path.exists() {
        match AntDataset::load(&path) {
            Ok(d) if d.config() == collect => {
                reporter.note(format!(
                    "reusing {} ({} transitions)",
                    path.display(),
                    d.len()
                ));
                return Ok(d);
            }
            Ok(_) => reporter.note(format!(
                "{} was collected with other settings; collecting again",
                path.display()
            )),
            Err(e) => reporter.note(format!(
                "{} unreadable ({e}); collecting again",
                path.display()
            )),
        }
    }
    let stage = reporter.bar("collect", collect.episodes as u64);
    let data = smcd_sim::ant::collect(collect, &stage.callback())?;
    stage.finish(format!("{} transitions", data.len()));
    data.save(&path)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(data)
}

fn model(
    dir: &Path,
    key: &ModelKey,
    data: &AntDataset,
    reporter: &Reporter,
) -> Result<(MaskedMlp, ModelInfo)> {
    let path = dir.join("model.safetensors");
    let info_path = dir.join("model.json");
    if path.exists() && info_path.exists() {
        let info: Option<ModelInfo> = std::fs::read_to_string(&info_path)
            .ok()
            .and_then(|s| serde_json::from_str(&s).ok());
        match (info, MaskedMlp::load(&path)) {
            (Some(info), Ok(m)) if info.key == *key => {
                reporter.note(format!("reusing {}", path.display()));
                return Ok((m, info));
            }
            _ => reporter.note(format!(
                "{} was trained with other settings; training again",
                path.display()
            )),
        }
    }
    let epochs = key.dynamics.epochs;
    let stage = reporter.bar("train", epochs as u64);
    let (model, report) = train_dynamics(data, &key.dynamics, &mut |p| {
        if p.done == p.per_epoch {
            stage.bar().set_message(format!("loss {:.4}", p.loss));
            stage.bar().inc(1);
        }
    })?;
    stage.finish(format!(
        "{epochs} epochs, held-out one-step MSE {:.3} (standardised)",
        report.holdout_mse_standardized
    ));
    let rollout = open_loop_error(&model, 20, 30, key.collect.seed)?;
    model
        .save(&path)
        .with_context(|| format!("writing {}", path.display()))?;
    let info = ModelInfo {
        key: key.clone(),
        report,
        rollout,
    };
    write_json(&info_path, &info)?;
    Ok((model, info))
}

fn tune(
    dir: &Path,
    key: &ModelKey,
    model: &Arc<MaskedMlp>,
    data: &AntDataset,
    base: &AdaptationConfig,
    reporter: &Reporter,
) -> Result<TuneInfo> {
    let path = dir.join("tune.json");
    if let Some(info) = std::fs::read_to_string(&path)
        .ok()
        .and_then(|s| serde_json::from_str::<TuneInfo>(&s).ok())
        .filter(|i| i.key == *key && i.base == *base)
    {
        reporter.note(format!(
            "reusing the adapters' settings in {}",
            path.display()
        ));
        return Ok(info);
    }
    // The trainer's hold-out is the last tenth of the episodes; of those, the intact
    // robot's (all of them unless the data are multi-task).
    let n_ep = key.collect.episodes;
    let held = ((n_ep as f64) * key.dynamics.holdout_fraction).floor() as usize;
    let intact_held = (n_ep - held..n_ep)
        .filter(|&e| key.collect.in_base_setting(e))
        .count();
    let episodes = intact_held.clamp(1, TUNE_EPISODES);
    let stage = reporter.bar("tune", experiment::TUNE_CANDIDATES as u64);
    let report = experiment::tune_on_holdout(model, data, episodes, base, &stage.callback())?;
    stage.finish(format!(
        "SMCD σ {} q {}, GD lr {} ({} held-out transitions)",
        sigma_text(&report.chosen.filter.sigma_obs),
        report.chosen.filter.flip_prob,
        report.chosen.gd.lr,
        report.transitions
    ));
    let info = TuneInfo {
        key: key.clone(),
        base: base.clone(),
        report,
    };
    write_json(&path, &info)?;
    Ok(info)
}

/// Held-out episodes the adapters' settings are chosen on (at most).
const TUNE_EPISODES: usize = 8;

fn sigma_text(s: &SigmaObs) -> String {
    match s {
        SigmaObs::Scalar(v) => v.to_string(),
        SigmaObs::PerOutput(v) => format!("{v:?}"),
    }
}

fn write_outputs(
    args: &AntRunArgs,
    model: &Arc<MaskedMlp>,
    result: &ExperimentResult,
    info: &ModelInfo,
    tune: Option<&TuneReport>,
    reporter: &Reporter,
) -> Result<()> {
    let doc = json!({
        "results": result.results,
        "config": {
            "profile": format!("{:?}", args.profile).to_lowercase(),
            "experiment": result.config,
            "collect": info.key.collect,
            "dynamics": info.key.dynamics,
            "model": {"report": info.report, "rollout": info.rollout},
            "tune": tune,
        }
    });
    let json_path = args.out.join("ant.json");
    write_json(&json_path, &doc)?;
    let mut written: Vec<PathBuf> = vec![json_path];
    written.extend(crate::figures::save_ant(
        result,
        &args.out.join("ant"),
        &args.format,
    )?);
    let mcap = args.out.join("ant.mcap");
    write_mcap(&mcap, model, &result.config, reporter)?;
    written.push(mcap);
    if args.json {
        println!("{}", serde_json::to_string(&doc)?);
    } else {
        print_table(result);
        for p in &written {
            println!("  wrote {}", p.display());
        }
    }
    Ok(())
}

/// One crippled episode (the first) of CEM (or the first planner) per adaptation,
/// recorded step by step: the same episode the experiment ran.
fn recorded_episodes(
    model: &Arc<MaskedMlp>,
    config: &ExperimentConfig,
) -> Result<Vec<RecordedEpisode>> {
    let planner = if config.planners.contains(&PlannerKind::Cem) {
        PlannerKind::Cem
    } else {
        config.planners[0]
    };
    config
        .adaptations
        .iter()
        .map(|&adaptation| {
            let cell = Cell {
                planner,
                adaptation,
                setting: Setting::Crippled,
            };
            let mut steps = Vec::with_capacity(config.steps);
            let outcome = experiment::run_episode(
                model,
                config,
                cell,
                0,
                Some(&mut |r| steps.push(r.clone())),
            )?;
            Ok(RecordedEpisode {
                cell,
                cripple: outcome.cripple,
                steps,
            })
        })
        .collect()
}

fn write_mcap(
    path: &Path,
    model: &Arc<MaskedMlp>,
    config: &ExperimentConfig,
    reporter: &Reporter,
) -> Result<()> {
    let stage = reporter.bar("record", config.adaptations.len() as u64);
    let episodes = recorded_episodes(model, config)?;
    stage.finish("one crippled episode per adaptation");
    crate::ant_log::write_experiment(path, config, &episodes)
}

fn print_table(result: &ExperimentResult) {
    let c = &result.config;
    println!(
        "smcd ant run  {} episodes × {} steps per cell, horizon {}, seed {}",
        c.episodes, c.steps, c.horizon, c.seed
    );
    println!(
        "  {:<5} {:<5} {:>22} {:>22} {:>9} {:>9}",
        "plan", "adapt", "intact return", "crippled return", "plan ms", "adapt ms"
    );
    for &planner in &c.planners {
        for &adaptation in &c.adaptations {
            let cell = |s| result.cell(planner, adaptation, s);
            let text = |s| {
                cell(s).map_or("—".to_string(), |r| {
                    format!(
                        "{:.1} ± {:.1} ({:.2} m/s)",
                        r.return_mean, r.return_std, r.speed_mean
                    )
                })
            };
            let ms = |f: fn(&experiment::CellResult) -> f64| {
                cell(Setting::Crippled)
                    .or_else(|| cell(Setting::Intact))
                    .map_or(f64::NAN, f)
            };
            println!(
                "  {:<5} {:<5} {:>22} {:>22} {:>9.1} {:>9.2}",
                planner.name(),
                adaptation.name(),
                text(Setting::Intact),
                text(Setting::Crippled),
                ms(|r| r.plan_ms_median),
                ms(|r| r.adapt_ms_median)
            );
        }
    }
    if let Some(smcd) = result.cell(PlannerKind::Cem, Adaptation::Smcd, Setting::Crippled) {
        println!(
            "  CEM with SMCD, per control step: planning {:.1} ms, filter update {:.2} ms: {:.3}× the planning alone (medians; cells run side by side)",
            smcd.plan_ms_median,
            smcd.adapt_ms_median,
            (smcd.plan_ms_median + smcd.adapt_ms_median) / smcd.plan_ms_median,
        );
    }
}
