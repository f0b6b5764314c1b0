//! `smcd predict`: the look-ahead grid of appendix A (burn-in steps × look-ahead steps) on
//! held-out arms, for M+S, M+N, M+G, R+S, R+N, R+G.

use anyhow::Result;
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};
use smcd_core::{FilterConfig, GdConfig, PredictMode};
use smcd_sim::experiments::{self, LookaheadConfig, LookaheadResult};

use crate::cli::PredictArgs;
use crate::mcap_log::McapLog;
use crate::methods::{self, Models};
use crate::progress::{Reporter, with_threads};

/// One cell of the grid, as printed with `--json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LookaheadRow {
    /// Method label (`M+S`, …).
    pub method: String,
    /// Burn-in steps BS.
    pub burn_in: usize,
    /// Look-ahead steps LS.
    pub lookahead: usize,
    /// Mean over held-out arms of the arm's MSE over the LS predicted steps.
    pub mse: f64,
    /// Standard deviation of the per-arm MSE over arms.
    pub mse_std: f64,
}

/// The JSON output: `{"results": [...], "config": {...}}`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PredictOutput {
    /// The cells, methods in order, then BS, then LS.
    pub results: Vec<LookaheadRow>,
    /// Everything that produced them.
    pub config: Value,
}

impl PredictOutput {
    /// Method labels in their order.
    pub fn methods(&self) -> Vec<String> {
        crate::methods::labels_in_order(self.results.iter().map(|r| r.method.as_str()))
    }

    /// The cell for `(method, BS, LS)`.
    pub fn cell(&self, method: &str, burn_in: usize, lookahead: usize) -> Option<&LookaheadRow> {
        self.results
            .iter()
            .find(|r| r.method == method && r.burn_in == burn_in && r.lookahead == lookahead)
    }

    /// Sorted distinct burn-in and look-ahead lengths.
    pub fn axes(&self) -> (Vec<usize>, Vec<usize>) {
        let mut bs: Vec<usize> = self.results.iter().map(|r| r.burn_in).collect();
        let mut ls: Vec<usize> = self.results.iter().map(|r| r.lookahead).collect();
        bs.sort_unstable();
        bs.dedup();
        ls.sort_unstable();
        ls.dedup();
        (bs, ls)
    }
}

/// Everything one look-ahead experiment needs.
#[derive(Debug, Clone)]
pub struct PredictSetup {
    /// The grid.
    pub grid: LookaheadConfig,
    /// SMCD filter settings.
    pub filter: FilterConfig,
    /// SMCD prediction mode.
    pub mode: PredictMode,
    /// Online gradient descent settings.
    pub gd: GdConfig,
}

impl PredictSetup {
    /// The configuration record.
    pub fn describe(&self, models: &Models, seed: u64) -> Value {
        json!({
            "command": "predict",
            "version": methods::version(),
            "seed": seed,
            "lookahead": self.grid,
            "filter": self.filter,
            "predict_mode": self.mode,
            "gd": self.gd,
            "models": models.describe(),
        })
    }
}

/// Run the grid with a progress bar.
pub fn run_grid(
    models: &Models,
    setup: &PredictSetup,
    reporter: &Reporter,
) -> Result<LookaheadResult> {
    let methods = methods::lookahead_methods(models, &setup.filter, setup.mode, &setup.gd);
    // Bad settings fail here, before any output.
    for m in &methods {
        m.make(0)?;
    }
    let stage = reporter.bar("look-ahead", (methods.len() * setup.grid.n_tasks) as u64);
    let result = experiments::lookahead_grid(&methods, &setup.grid, &stage.callback())?;
    stage.finish(format!(
        "{} methods × {} held-out arms",
        methods.len(),
        setup.grid.n_tasks
    ));
    Ok(result)
}

/// The JSON output of a grid.
pub fn output(result: &LookaheadResult, config: Value) -> PredictOutput {
    PredictOutput {
        results: result
            .cells
            .iter()
            .map(|c| LookaheadRow {
                method: c.method.clone(),
                burn_in: c.burn_in_steps,
                lookahead: c.lookahead_steps,
                mse: c.mse,
                mse_std: c.mse_std,
            })
            .collect(),
        config,
    }
}

/// The grid as a table: one row per (method, BS), one column per LS.
pub fn table(out: &PredictOutput) -> String {
    use std::fmt::Write;
    let (bss, lss) = out.axes();
    let tasks = out.config["lookahead"]["n_tasks"].as_u64().unwrap_or(0);
    let mut s = String::new();
    let _ = writeln!(
        s,
        "look-ahead MSE (m²), mean ± std over {tasks} held-out arms; BS = burn-in steps, LS = look-ahead steps"
    );
    let _ = write!(s, "{:<8} {:>4}", "method", "BS");
    for ls in &lss {
        let _ = write!(s, " {:>17}", format!("LS={ls}"));
    }
    s.push('\n');
    for m in out.methods() {
        for &bs in &bss {
            let _ = write!(s, "{m:<8} {bs:>4}");
            for &ls in &lss {
                match out.cell(&m, bs, ls) {
                    Some(c) => {
                        let _ = write!(s, " {:>17}", format!("{:.4} ± {:.4}", c.mse, c.mse_std));
                    }
                    None => {
                        let _ = write!(s, " {:>17}", "-");
                    }
                }
            }
            s.push('\n');
        }
    }
    s
}

/// Run `smcd predict`.
pub fn run(args: &PredictArgs) -> Result<()> {
    let reporter = Reporter::new(args.common.quiet);
    let models = Models::load(&args.models)?;
    let seed = args.common.seed;
    let setup = PredictSetup {
        grid: LookaheadConfig {
            n_tasks: args.tasks,
            burn_in_steps: args.burn_in.clone(),
            lookahead_steps: args.lookahead.clone(),
            seed,
            ..Default::default()
        },
        filter: methods::filter_config(&args.filter, seed)?,
        mode: methods::predict_mode(&args.filter),
        gd: methods::gd_config(&args.gd),
    };
    let result = with_threads(args.common.threads, || run_grid(&models, &setup, &reporter))?;
    let mut config = setup.describe(&models, seed);
    config["lookahead"] = serde_json::to_value(&result.config)?;
    let out = output(&result, config);
    if let Some(path) = &args.log {
        let mut log = McapLog::create(path, &out.config)?;
        log.lookahead(&out)?;
        log.finish()?;
        reporter.note(format!("wrote {}", path.display()));
    }
    if args.json {
        println!("{}", serde_json::to_string(&out)?);
    } else {
        print!("{}", table(&out));
    }
    Ok(())
}
