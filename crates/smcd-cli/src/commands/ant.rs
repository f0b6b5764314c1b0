//! `smcd ant collect|train|eval`: the quadruped of appendix C. `collect` writes
//! random-action transitions, `train` the dynamics model (smcd-mlp/1 safetensors carrying
//! its standardisation), `eval` runs episodes of model-predictive control and prints the
//! mean ± std return and the mean forward speed.

use anyhow::{Context, Result};
use serde_json::json;
use smcd_core::MaskedMlp;
use smcd_sim::ant::{
    AntDataset, CollectConfig, DynamicsConfig, EvalConfig, PlannerKind, evaluate, open_loop_error,
    train_dynamics,
};

use crate::cli::{AntArgs, AntCollectArgs, AntCommand, AntEvalArgs, AntTrainArgs};
use crate::progress::{Reporter, with_threads};

/// Run `smcd ant …`.
pub fn run(args: &AntArgs) -> Result<()> {
    match &args.command {
        AntCommand::Collect(a) => collect(a),
        AntCommand::Train(a) => train(a),
        AntCommand::Eval(a) => eval(a),
    }
}

fn collect(args: &AntCollectArgs) -> Result<()> {
    let reporter = Reporter::new(args.common.quiet);
    let config = CollectConfig {
        episodes: args.episodes,
        steps_per_episode: args.steps,
        seed: args.common.seed,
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
        "smcd ant train  hidden={:?} dropout={} epochs={}",
        config.hidden, config.dropout, config.epochs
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
    let result = with_threads(args.common.threads, || {
        let mut stage: Option<crate::progress::Stage> = None;
        let mut current = usize::MAX;
        let result = evaluate(model.as_ref(), &config, &mut |e, t| {
            if e != current {
                if let Some(s) = stage.take() {
                    s.finish("episode done");
                }
                stage = Some(reporter.bar(&format!("episode {}", e + 1), args.steps as u64));
                current = e;
            }
            if let Some(s) = &stage {
                s.bar().set_position(t as u64);
            }
        })?;
        if let Some(s) = stage.take() {
            s.finish("episode done");
        }
        Ok(result)
    })?;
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
