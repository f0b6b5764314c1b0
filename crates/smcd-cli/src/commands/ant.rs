//! `smcd ant collect|train|eval`: the quadruped of appendix C. `collect` writes
//! random-action transitions, `train` the dynamics model (smcd-mlp/1 safetensors carrying
//! its standardisation), `eval` runs episodes of model-predictive control and prints the
//! mean ± std return and the mean forward speed; with `--mcap FILE` (or `--live`) it logs
//! the episodes in 3D ([`robot_log`](crate::robot_log)).

use std::path::Path;

use anyhow::{Context, Result};
use serde::Serialize;
use serde_json::json;
use smcd_core::MaskedMlp;
use smcd_sim::ant::{
    AntDataset, CONTROL_DT_S, CollectConfig, DynamicsConfig, EvalConfig, EvalStep, Leg,
    PlannerKind, evaluate_observed, open_loop_error, train_dynamics,
};

use crate::cli::{AntArgs, AntCollectArgs, AntCommand, AntEvalArgs, AntTrainArgs};
use crate::mcap_log::{LiveServer, McapLog};
use crate::progress::{Reporter, with_threads};
use crate::results::ConfigRecord;
use crate::robot_log::{ant_bodies, ant_command_names, ant_episode, ant_episode_writer, ant_poses};
use crate::scene_log::{EpisodeWriter, StepFrame};

/// Run `smcd ant …`.
pub fn run(args: &AntArgs) -> Result<()> {
    match &args.command {
        AntCommand::Collect(a) => collect(a),
        AntCommand::Train(a) => train(a),
        AntCommand::Eval(a) => eval(a),
        AntCommand::Run(a) => super::ant_run::run(a),
    }
}

fn collect(args: &AntCollectArgs) -> Result<()> {
    let reporter = Reporter::new(args.common.quiet);
    let cripple_cycle = match &args.cripple_cycle {
        Some(s) => smcd_sim::ant::parse_cripple_cycle(s).context("--cripple-cycle")?,
        None => Vec::new(),
    };
    let config = CollectConfig {
        episodes: args.episodes,
        steps_per_episode: args.steps,
        seed: args.common.seed,
        cripple_cycle,
        ..CollectConfig::default()
    };
    let stage = reporter.bar("collect", args.episodes as u64);
    let data = with_threads(args.common.threads, || {
        Ok(smcd_sim::ant::collect(&config, &stage.callback())?)
    })?;
    stage.finish(format!("{} transitions", data.len()));
    data.save(&args.out)
        .with_context(|| format!("writing {}", args.out.display()))?;
    if args.json {
        println!(
            "{}",
            json!({"data": args.out, "transitions": data.len(), "config": config})
        );
    } else {
        println!(
            "smcd ant collect  {} episodes × {} steps = {} transitions  wrote {}",
            config.episodes,
            config.steps_per_episode,
            data.len(),
            args.out.display()
        );
    }
    Ok(())
}

fn train(args: &AntTrainArgs) -> Result<()> {
    let reporter = Reporter::new(args.common.quiet);
    let data =
        AntDataset::load(&args.data).with_context(|| format!("reading {}", args.data.display()))?;
    let config = DynamicsConfig {
        hidden: args.hidden.clone(),
        dropout: args.dropout,
        masked: args.masked.clone(),
        epochs: args.epochs,
        batch_size: args.batch_size,
        lr: args.lr,
        seed: args.common.seed,
        ..DynamicsConfig::default()
    };
    let (model, report, rollout) = with_threads(args.common.threads, || {
        let stage = reporter.bar("train", args.epochs as u64);
        let (model, report) = train_dynamics(&data, &config, &mut |p| {
            if p.done == p.per_epoch {
                stage.bar().set_message(format!("loss {:.4}", p.loss));
                stage.bar().inc(1);
            }
        })?;
        stage.finish(format!("{} epochs", args.epochs));
        let rollout = (args.rollouts > 0)
            .then(|| open_loop_error(&model, args.rollouts, args.rollout_steps, args.common.seed))
            .transpose()?;
        Ok((model, report, rollout))
    })?;
    model
        .save(&args.out)
        .with_context(|| format!("writing {}", args.out.display()))?;
    if args.json {
        println!(
            "{}",
            json!({"model": args.out, "config": config, "report": report, "rollout": rollout})
        );
        return Ok(());
    }
    println!(
        "smcd ant train  hidden={:?} dropout={} masked={} epochs={}",
        config.hidden, config.dropout, config.masked, config.epochs
    );
    println!(
        "  transitions             {:>10} train, {} held out",
        report.train_transitions, report.holdout_transitions
    );
    let last = report.epoch_losses.last().copied().unwrap_or(f32::NAN);
    println!("  final training loss     {last:>10.5}  (standardised, with dropout)");
    println!(
        "  held-out one-step MSE   {:>10.5}  (standardised delta units; raw {:.3e})",
        report.holdout_mse_standardized, report.holdout_mse_raw
    );
    if let Some(r) = &rollout {
        let at = |t: usize| r.rmse_per_step.get(t - 1).copied().unwrap_or(f64::NAN);
        let com = r.com_x_abs_error_m.last().copied().unwrap_or(f64::NAN);
        println!(
            "  open-loop RMSE          {:>10.4}  at step 1, {:.4} at 10, {:.4} at {} (delta-std units, {} rollouts)",
            at(1),
            at(10.min(r.steps)),
            at(r.steps),
            r.steps,
            r.episodes
        );
        println!("  |com_x error| at {:>3}    {com:>10.4} m", r.steps);
    }
    println!("  wall time               {:>10.1} s", report.train_seconds);
    println!("  wrote                   {}", args.out.display());
    Ok(())
}

/// The metadata record of `smcd ant eval`'s log.
#[derive(Debug, Serialize)]
struct EvalLogRecord<'a> {
    /// `"ant eval"`.
    command: &'static str,
    /// The dynamics model (none for `--planner random`).
    model: Option<&'a Path>,
    /// The evaluation's settings.
    eval: &'a EvalConfig,
}

impl ConfigRecord for EvalLogRecord<'_> {
    fn seed(&self) -> u64 {
        self.eval.seed
    }
    fn control_task(&self) -> Option<(f64, f64)> {
        None
    }
}

/// Writes an evaluation's episodes to a log as they run: episode e under
/// `/ant/episode_<e>`, placed e ground widths along `-y`, its steps logged from
/// `e · steps · dt` on (so the episodes play one after another), each step the robot after
/// it with the commands it applied and its reward.
struct EvalLog<'a> {
    log: &'a McapLog,
    cripple: Option<Leg>,
    steps_per_episode: usize,
    writer: Option<(usize, EpisodeWriter<'a>)>,
    /// The first error: later steps are not logged, and [`EvalLog::finish`] returns it.
    error: Option<anyhow::Error>,
}

impl<'a> EvalLog<'a> {
    fn new(log: &'a McapLog, config: &EvalConfig) -> Self {
        EvalLog {
            log,
            cripple: config.cripple,
            steps_per_episode: config.steps,
            writer: None,
            error: None,
        }
    }

    fn step(&mut self, s: &EvalStep<'_>) {
        if self.error.is_none()
            && let Err(e) = self.try_step(s)
        {
            self.error = Some(e);
        }
    }

    fn try_step(&mut self, s: &EvalStep<'_>) -> Result<()> {
        let geoms = s.env.geoms();
        let writer = match &mut self.writer {
            Some((e, w)) if *e == s.episode => w,
            slot => {
                let episode = ant_episode(
                    &format!("episode {}", s.episode),
                    CONTROL_DT_S,
                    ant_bodies(&geoms, self.cripple),
                    ant_command_names(),
                );
                let start_s = (s.episode * self.steps_per_episode) as f64 * CONTROL_DT_S;
                let w = ant_episode_writer(self.log, episode, s.episode)?.starting_at(start_s);
                &mut slot.insert((s.episode, w)).1
            }
        };
        writer.step(&StepFrame {
            poses: ant_poses(&geoms),
            command: s.env.last_commands().map(f64::from).to_vec(),
            reward: Some(s.reward),
            ..Default::default()
        })
    }

    fn finish(self) -> Result<()> {
        self.error.map_or(Ok(()), Err)
    }
}

fn eval(args: &AntEvalArgs) -> Result<()> {
    let reporter = Reporter::new(args.common.quiet);
    let model = if args.planner == PlannerKind::Random {
        None
    } else {
        Some(
            MaskedMlp::load(&args.model)
                .with_context(|| format!("reading {}", args.model.display()))?,
        )
    };
    let config = EvalConfig {
        planner: args.planner,
        episodes: args.episodes,
        steps: args.steps,
        seed: args.common.seed,
        horizon: args.horizon,
        cripple: args.cripple,
        precision: args.precision.parse()?,
    };
    // Started before the work, so a viewer can connect before the first step.
    let live = LiveServer::start(&args.live)?;
    let log = if args.mcap.is_some() || live.is_some() {
        let record = EvalLogRecord {
            command: "ant eval",
            model: model.is_some().then_some(args.model.as_path()),
            eval: &config,
        };
        Some(McapLog::create(
            args.mcap.as_deref(),
            &record,
            live.as_ref(),
        )?)
    } else {
        None
    };
    let result = with_threads(args.common.threads, || {
        let mut stage: Option<crate::progress::Stage> = None;
        let mut current = usize::MAX;
        let mut eval_log = log.as_ref().map(|l| EvalLog::new(l, &config));
        let result = evaluate_observed(model.as_ref(), &config, &mut |s| {
            if s.episode != current {
                if let Some(st) = stage.take() {
                    st.finish("episode done");
                }
                stage =
                    Some(reporter.bar(&format!("episode {}", s.episode + 1), args.steps as u64));
                current = s.episode;
            }
            if let Some(st) = &stage {
                st.bar().set_position(s.step as u64 + 1);
            }
            if let Some(l) = &mut eval_log {
                l.step(s);
            }
        })?;
        if let Some(st) = stage.take() {
            st.finish("episode done");
        }
        if let Some(l) = eval_log {
            l.finish()?;
        }
        Ok(result)
    })?;
    if let Some(log) = log {
        log.finish()?;
    }
    if let Some(live) = live {
        live.stop();
    }
    if args.json {
        println!("{}", serde_json::to_string(&result)?);
        return Ok(());
    }
    let cripple = args.cripple.map_or("none".to_string(), |l| l.to_string());
    println!(
        "smcd ant eval  planner={} episodes={} steps={} horizon={} cripple={} seed={}",
        args.planner.name(),
        args.episodes,
        args.steps,
        args.horizon,
        cripple,
        args.common.seed
    );
    println!(
        "  return                  {:>10.2} ± {:.2}",
        result.return_mean, result.return_std
    );
    println!("  forward speed           {:>10.3} m/s", result.speed_mean);
    if args.planner != PlannerKind::Random {
        println!(
            "  planning call           {:>10.1} ms (median)",
            result.plan_ms_median
        );
    }
    Ok(())
}
