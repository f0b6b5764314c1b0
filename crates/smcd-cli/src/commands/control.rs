//! `smcd control`: online adaptation during control (appendix A.4) for Oracle, Oracle+PF and
//! M/R × None/GD/SMCD; mean ± 1σ end-effector error per time step over the repetitions.
//!
//! With `--log`, repetition 0 of every method is recorded as the experiment runs it (arm,
//! target, end effector; SMCD: ESS, log evidence, MMSE mask; Oracle+PF: the link-length
//! estimate) and written to MCAP with a 3D scene; with `--live` the same channels go to a
//! Foxglove WebSocket server.

use anyhow::Result;
use smcd_sim::experiments::ControlExperimentConfig;

use crate::arm_log;
use crate::cli::ControlArgs;
use crate::mcap_log::{LiveServer, McapLog};
use crate::progress::{Reporter, with_threads};
use crate::setup::{ControlSetup, LoadedModels, adaptation_config, oracle_pf_config};
use crate::tables;

/// Run `smcd control`.
pub fn run(args: &ControlArgs) -> Result<()> {
    let reporter = Reporter::new(args.common.quiet);
    let models = LoadedModels::load(&args.models, None)?;
    let seed = args.common.seed;
    let setup = ControlSetup {
        experiment: ControlExperimentConfig {
            control: ControlSetup::task(
                args.steps,
                args.dt_s,
                args.target_speed_rad_s,
                args.feedback,
            ),
            repetitions: args.repetitions,
            seed,
        },
        adaptation: adaptation_config(&args.filter, &args.gd, seed),
        oracle_pf: oracle_pf_config(args.pf_particles, args.pf_walk_std, seed),
    };
    let live = LiveServer::start(&args.live)?;
    let record = args.log.is_some() || live.is_some();
    let (out, rec) = with_threads(args.common.threads, || {
        setup.run(&models, record, &reporter)
    })?;
    if let Some(rec) = &rec {
        let log = McapLog::create(args.log.as_deref(), &out.config, live.as_ref())?;
        arm_log::control(&log, &out, rec);
        log.finish()?;
        if let Some(path) = &args.log {
            reporter.note(format!("wrote {}", path.display()));
        }
    }
    if let Some(live) = live {
        live.stop();
    }
    if args.json {
        println!("{}", serde_json::to_string(&out)?);
    } else {
        print!("{}", tables::control(&out));
    }
    Ok(())
}
