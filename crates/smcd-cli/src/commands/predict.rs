//! `smcd predict`: the look-ahead grid of appendix A (burn-in steps × look-ahead steps) on
//! held-out arms, for M+S, M+N, M+G, R+S, R+N, R+G and LV+N (those of the models given).

use anyhow::Result;
use smcd_sim::experiments::LookaheadConfig;
use smcd_sim::methods::AdaptationConfig;

use crate::arm_log;
use crate::cli::PredictArgs;
use crate::mcap_log::{LiveServer, McapLog};
use crate::progress::{Reporter, with_threads};
use crate::setup::{LoadedModels, PredictSetup, adaptation_config};
use crate::tables;

/// Run `smcd predict`.
pub fn run(args: &PredictArgs) -> Result<()> {
    let reporter = Reporter::new(args.common.quiet);
    let models = LoadedModels::load(&args.models, args.lv.lv.as_deref())?;
    let seed = args.common.seed;
    let setup = PredictSetup {
        grid: LookaheadConfig {
            n_tasks: args.tasks,
            burn_in_steps: args.burn_in.clone(),
            lookahead_steps: args.lookahead.clone(),
            seed,
            ..Default::default()
        },
        adaptation: AdaptationConfig {
            latent_estimate: args.lv.lv_estimate,
            ..adaptation_config(&args.filter, &args.gd, seed)
        },
    };
    let live = LiveServer::start(&args.live)?;
    let out = with_threads(args.common.threads, || setup.run(&models, &reporter))?;
    if args.log.is_some() || live.is_some() {
        let log = McapLog::create(args.log.as_deref(), &out.config, live.as_ref())?;
        arm_log::lookahead(&log, &out);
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
        print!("{}", tables::lookahead(&out));
    }
    Ok(())
}
