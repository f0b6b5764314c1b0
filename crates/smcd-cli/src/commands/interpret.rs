//! `smcd interpret`: what the two-link arm's masks know about its link lengths (appendix
//! A.5, [`smcd_sim::link_masks`]).
//!
//! 1. one multi-task network per latent width on motor babbling, cached in the output
//!    folder as `interpret-model-<width>.safetensors` next to a JSON sidecar with its
//!    training configuration (a second run with the same configuration reuses it;
//!    `--retrain` forces);
//! 2. each held-out arm's MMSE mask after a burn-in, and the top-k accuracy that its
//!    nearest arm in link-length space is among its `k` nearest in mask space;
//! 3. `interpret.json`, the figure `interpret.svg/png` and a table on stdout.
//!
//! `--seed s` adds `s` to every seed of the study (training data, initial weights,
//! training, held-out arms, filter), so `--seed 0` runs the library's study.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use smcd_core::{MaskedMlp, MultiTaskConfig};
use smcd_sim::link_masks::{LinkMaskConfig, link_mask_top_k, train_link_model};
use smcd_sim::two_link::BabblingConfig;

use crate::cli::{ImageFormat, InterpretArgs, Profile};
use crate::figures;
use crate::progress::{Reporter, with_threads};
use crate::results::{
    InterpretOutput, InterpretRecord, LinkMaskJsonRow, as_json_value, version, write_json,
};
use crate::tables;

/// Format tag of a model's sidecar.
const SIDECAR_FORMAT: &str = "smcd-link-mask-model/1";

/// A study of seconds for tests: widths 8 and 16, 12 training arms, 12 held-out arms.
fn tiny() -> LinkMaskConfig {
    LinkMaskConfig {
        latent_widths: vec![8, 16],
        data: BabblingConfig {
            n_tasks: 12,
            episodes_per_task: 5,
            ..BabblingConfig::default()
        },
        training: MultiTaskConfig {
            epochs: 2,
            ..LinkMaskConfig::default().training
        },
        n_arms: 12,
        burn_in_steps: 10,
        filter: smcd_core::FilterConfig {
            n_particles: 64,
            ..LinkMaskConfig::default().filter
        },
        ks: vec![1, 2, 3, 4],
        ..LinkMaskConfig::default()
    }
}

/// Everything that determines one width's network.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct ModelSpec {
    latent: usize,
    depth: usize,
    dropout: f32,
    data: BabblingConfig,
    training: MultiTaskConfig,
    init_seed: u64,
}

impl ModelSpec {
    fn new(config: &LinkMaskConfig, latent: usize) -> Self {
        ModelSpec {
            latent,
            depth: config.depth,
            dropout: config.dropout,
            data: config.data.clone(),
            training: config.training.clone(),
            init_seed: config.init_seed,
        }
    }
}

/// A model's sidecar.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct Sidecar {
    format: String,
    version: String,
    #[serde(serialize_with = "as_json_value")]
    spec: ModelSpec,
    epoch_losses: Vec<f32>,
    seconds: f64,
}

fn sidecar_path(file: &Path) -> PathBuf {
    let mut s = file.as_os_str().to_owned();
    s.push(".json");
    PathBuf::from(s)
}

/// The cached model of `spec` at `path`, or why there is none.
fn cached(path: &Path, spec: &ModelSpec) -> Result<std::result::Result<MaskedMlp, String>> {
    let side = sidecar_path(path);
    if !path.exists() || !side.exists() {
        return Ok(Err("no cached model".into()));
    }
    let text =
        std::fs::read_to_string(&side).with_context(|| format!("reading {}", side.display()))?;
    let sidecar: Sidecar = match serde_json::from_str(&text) {
        Ok(s) => s,
        Err(e) => return Ok(Err(format!("unreadable sidecar ({e})"))),
    };
    if sidecar.format != SIDECAR_FORMAT {
        return Ok(Err(format!("sidecar format {}", sidecar.format)));
    }
    if sidecar.spec != *spec {
        return Ok(Err("the training configuration changed".into()));
    }
    match MaskedMlp::load(path) {
        Ok(m) => Ok(Ok(m)),
        Err(e) => Ok(Err(format!("unreadable weights ({e})"))),
    }
}

/// The networks, one per latent width, and each one's training time in seconds by width.
type Networks = (Vec<Arc<MaskedMlp>>, BTreeMap<String, f64>);

/// Train or reuse every width's network: the networks and each one's training time (0
/// when cached).
fn models(
    out: &Path,
    config: &LinkMaskConfig,
    retrain: bool,
    reporter: &Reporter,
) -> Result<Networks> {
    let mut data = None;
    let mut models = Vec::new();
    let mut times = BTreeMap::new();
    for &latent in &config.latent_widths {
        let spec = ModelSpec::new(config, latent);
        let path = out.join(format!("interpret-model-{latent}.safetensors"));
        let why = if retrain {
            "--retrain".to_string()
        } else {
            match cached(&path, &spec)? {
                Ok(m) => {
                    reporter.note(format!(
                        "train latent {latent}: reusing cached model {} (same training configuration)",
                        path.display()
                    ));
                    models.push(Arc::new(m));
                    times.insert(latent.to_string(), 0.0);
                    continue;
                }
                Err(why) => why,
            }
        };
        reporter.note(format!("train latent {latent}: training ({why})"));
        if data.is_none() {
            data = Some(config.training_data()?);
        }
        let d = data.as_ref().expect("just generated");
        let stage = reporter.bar(&format!("latent {latent}"), config.training.epochs as u64);
        let bar = stage.bar().clone();
        let (model, report) = train_link_model(config, d, latent, &mut |p| {
            if p.done == p.per_epoch {
                bar.inc(1);
            }
            if p.done % 16 == 0 || p.done == p.per_epoch {
                bar.set_message(format!("loss {:.5}", p.loss));
            }
        })?;
        let last = report.epoch_losses.last().copied().unwrap_or(f32::NAN);
        let seconds = stage
            .finish(format!(
                "{} epochs on {} samples, loss {last:.5}",
                report.epoch_losses.len(),
                d.len()
            ))
            .as_secs_f64();
        model
            .save(&path)
            .with_context(|| format!("writing {}", path.display()))?;
        write_json(
            &sidecar_path(&path),
            &Sidecar {
                format: SIDECAR_FORMAT.into(),
                version: version().into(),
                spec,
                epoch_losses: report.epoch_losses,
                seconds,
            },
        )?;
        models.push(Arc::new(model));
        times.insert(latent.to_string(), seconds);
    }
    Ok((models, times))
}

/// Run `smcd interpret`.
pub fn run(args: &InterpretArgs) -> Result<()> {
    let start = Instant::now();
    let reporter = Reporter::new(args.common.quiet);
    let (mut config, profile) = if args.tiny {
        (tiny(), "tiny")
    } else {
        match args.profile {
            Profile::Default => (LinkMaskConfig::default(), "default"),
            Profile::Paper => (LinkMaskConfig::paper(), "paper"),
        }
    };
    let s = args.common.seed;
    for seed in [
        &mut config.data.seed,
        &mut config.training.seed,
        &mut config.init_seed,
        &mut config.seed,
        &mut config.filter.seed,
    ] {
        *seed = seed.wrapping_add(s);
    }
    config.validate()?;
    if args.common.threads == Some(0) {
        bail!("--threads must be at least 1");
    }
    let out = &args.out;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    reporter.note(format!(
        "smcd interpret ({profile} profile) into {}: seed {s}; widths {:?}, {} training arms × {} episodes, {} held-out arms, {} burn-in steps, {} particles",
        out.display(),
        config.latent_widths,
        config.data.n_tasks,
        config.data.episodes_per_task,
        config.n_arms,
        config.burn_in_steps,
        config.filter.n_particles
    ));
    let (result, training_s) = with_threads(args.common.threads, || {
        let (nets, times) = models(out, &config, args.retrain, &reporter)?;
        let stage = reporter.bar("masks", (nets.len() * config.n_arms) as u64);
        let result = link_mask_top_k(&nets, &config, &stage.callback())?;
        stage.finish(format!(
            "{} widths × {} held-out arms",
            nets.len(),
            config.n_arms
        ));
        Ok((result, times))
    })?;
    let mut output = InterpretOutput {
        results: result
            .rows
            .iter()
            .map(|r| LinkMaskJsonRow {
                latent: r.latent,
                k: r.k,
                accuracy: r.accuracy,
                chance: r.chance,
            })
            .collect(),
        config: InterpretRecord {
            command: "interpret".into(),
            version: version().into(),
            seed: s,
            profile: profile.into(),
            study: config,
        },
        training_s,
        total_s: 0.0,
    };
    let json = out.join("interpret.json");
    let mut files = vec![json.clone()];
    files.extend(figures::save_link_masks(
        &output,
        &out.join("interpret"),
        &[ImageFormat::Svg, ImageFormat::Png],
    )?);
    output.total_s = start.elapsed().as_secs_f64();
    write_json(&json, &output)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&output)?);
        return Ok(());
    }
    println!(
        "smcd interpret ({profile} profile): {} in {:.1} s (seed {s})",
        out.display(),
        output.total_s
    );
    print!("{}", tables::link_masks(&output));
    println!();
    println!("files:");
    for f in &files {
        println!("  {}", f.display());
    }
    Ok(())
}
