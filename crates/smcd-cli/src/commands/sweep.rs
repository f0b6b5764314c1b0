//! `smcd sweep <protocol>`: a hyper-parameter sweep of one of smcd-sim's protocols (the
//! two-link arm's training, look-ahead filter settings, control task), run by
//! `smcd_sim::sweep::run_sweep` with progress bars; the rows go to `DIR/sweep.jsonl` as
//! cells finish, a table (or JSON) to stdout, heat-maps of the chosen metrics to
//! `DIR/heatmap-<metric>.svg/png`.
//!
//! The specification is checked before any cell runs (unknown parameter, empty list,
//! duplicate or out-of-range value: one line naming the parameter), and so are the metric
//! names to plot.

use std::fmt::Write as _;
use std::path::PathBuf;
use std::sync::Mutex;

use anyhow::{Context, Result, bail};
use serde::Serialize;
use smcd_sim::sweep::{
    Sampling, SweepDir, SweepPlan, SweepProgress, SweepRow, SweepSpec, plan_sweep, run_sweep,
};

use crate::cli::{ImageFormat, SweepArgs, SweepCommand};
use crate::figures;
use crate::progress::{Reporter, Stage, with_threads};

/// `smcd sweep --json`.
#[derive(Debug, Serialize)]
struct SweepOutput<'a> {
    spec: &'a SweepSpec,
    rows: &'a [SweepRow],
    files: &'a [PathBuf],
}

/// The spec of a command line: its parameters, or the protocol's default sweep.
pub fn spec_of(cmd: &SweepCommand) -> Result<SweepSpec> {
    let sampling = match cmd.sample {
        None => Sampling::Grid,
        Some(cells) => Sampling::Random {
            cells,
            seed: cmd.sample_seed,
        },
    };
    let axes = if cmd.axes.is_empty() {
        cmd.protocol
            .default_axes()
            .into_iter()
            .map(|(n, v)| (n.to_string(), v.iter().map(ToString::to_string).collect()))
            .collect()
    } else {
        cmd.axes.clone()
    };
    Ok(SweepSpec::from_strings(
        cmd.protocol,
        axes,
        sampling,
        cmd.common.seed,
    )?)
}

/// The metrics to plot: those asked for (each must be one of the protocol's), or its first.
fn metrics_of(cmd: &SweepCommand) -> Result<Vec<String>> {
    let known: Vec<String> = cmd.protocol.metrics().into_iter().map(|m| m.name).collect();
    if cmd.metrics.is_empty() {
        return Ok(vec![known[0].clone()]);
    }
    for m in &cmd.metrics {
        if !known.contains(m) {
            bail!(
                "--metric {m:?}: the {} protocol has no such metric (it has {})",
                cmd.protocol,
                known.join(", ")
            );
        }
    }
    Ok(cmd.metrics.clone())
}

/// Progress bars: models first (if any must be trained or loaded), then cells.
struct Bars {
    reporter: Reporter,
    models: Mutex<Option<Stage>>,
    cells: Mutex<Option<(Stage, usize)>>,
    n_cells: usize,
    metric: String,
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

impl Bars {
    /// The cells' bar, started when the models are ready (its time is the cells' time).
    fn start_cells(&self) {
        *lock(&self.cells) = Some((self.reporter.bar("cells", self.n_cells as u64), 0));
    }
}

impl SweepProgress for Bars {
    fn planned(&self, plan: &SweepPlan) {
        if plan.models.is_empty() {
            self.start_cells();
        } else {
            let to_train = plan.models.iter().filter(|m| !m.cached).count();
            let label = if to_train == 0 {
                "load models"
            } else {
                "train models"
            };
            *lock(&self.models) = Some(self.reporter.bar(label, plan.models.len() as u64));
        }
    }

    fn model_ready(&self, done: usize, total: usize) {
        let mut models = lock(&self.models);
        if let Some(stage) = models.as_ref() {
            stage.bar().inc(1);
        }
        if done == total {
            if let Some(stage) = models.take() {
                stage.finish(format!("{} ready", counted(total, "model")));
            }
            self.start_cells();
        }
    }

    fn cell_done(&self, row: &SweepRow, _done: usize, _total: usize) {
        let mut cells = lock(&self.cells);
        let Some((stage, failed)) = cells.as_mut() else {
            return;
        };
        stage.bar().inc(1);
        match (&row.result.error, row.result.metrics.get(&self.metric)) {
            (Some(_), _) => *failed += 1,
            (None, Some(v)) => stage.bar().set_message(format!("{} {v:.4}", self.metric)),
            (None, None) => {}
        }
    }
}

/// `1 model`, `2 models`.
fn counted(n: usize, what: &str) -> String {
    format!("{n} {what}{}", if n == 1 { "" } else { "s" })
}

/// A number for a table cell: four significant digits.
fn num(v: f64) -> String {
    if v == 0.0 || !v.is_finite() {
        return format!("{v}");
    }
    let digits = (3 - v.abs().log10().floor() as i32).clamp(0, 8) as usize;
    format!("{v:.digits$}")
}

/// The parameters set to one value, as `epochs = 2, tasks = 10` (if any).
fn fixed(spec: &SweepSpec) -> Option<String> {
    let f: Vec<String> = spec
        .axes()
        .iter()
        .filter(|a| a.values.len() == 1)
        .map(|a| format!("{} = {}", a.name, a.values[0]))
        .collect();
    (!f.is_empty()).then(|| f.join(", "))
}

/// The rows as a table: the swept parameters and the protocol's first metrics (up to
/// three), in the spec's order, and the best cell by the first metric.
fn table(spec: &SweepSpec, rows: &[SweepRow]) -> String {
    let protocol = spec.protocol();
    let metrics: Vec<_> = protocol.metrics().into_iter().take(3).collect();
    let params: Vec<&str> = spec
        .axes()
        .iter()
        .filter(|a| a.values.len() > 1)
        .map(|a| a.name)
        .collect();
    let mut s = String::new();
    let _ = writeln!(
        s,
        "sweep {protocol}: {} cells, seed {}{}",
        rows.len(),
        spec.seed(),
        fixed(spec).map(|f| format!("; {f}")).unwrap_or_default()
    );
    let widths: Vec<usize> = params
        .iter()
        .map(|p| p.len().max(8))
        .chain(metrics.iter().map(|m| m.name.len().max(10)))
        .collect();
    let header: Vec<&str> = params
        .iter()
        .copied()
        .chain(metrics.iter().map(|m| m.name.as_str()))
        .collect();
    for (h, w) in header.iter().zip(&widths) {
        let _ = write!(s, "{h:>w$}  ");
    }
    s.push('\n');
    for r in rows {
        for (p, w) in params.iter().zip(&widths) {
            let v = r
                .result
                .params
                .get(*p)
                .map_or("-".into(), ToString::to_string);
            let _ = write!(s, "{v:>w$}  ");
        }
        for (m, w) in metrics.iter().zip(&widths[params.len()..]) {
            let v = match (&r.result.error, r.result.metrics.get(&m.name)) {
                (Some(_), _) => "failed".to_string(),
                (None, Some(&v)) => num(v),
                (None, None) => "-".to_string(),
            };
            let _ = write!(s, "{v:>w$}  ");
        }
        s.push('\n');
    }
    let first = &metrics[0];
    let best = rows
        .iter()
        .filter_map(|r| r.result.metrics.get(&first.name).map(|&v| (v, r)))
        .min_by(|a, b| {
            let (x, y) = if first.lower_is_better {
                (a.0, b.0)
            } else {
                (b.0, a.0)
            };
            x.total_cmp(&y)
        });
    if let Some((v, r)) = best {
        let at: Vec<String> = params
            .iter()
            .map(|p| format!("{p} = {}", r.result.params[*p]))
            .collect();
        let _ = writeln!(
            s,
            "best {} {}: {}",
            first.name,
            num(v),
            if at.is_empty() {
                "(one cell)".into()
            } else {
                at.join(", ")
            }
        );
    }
    s
}

/// Run `smcd sweep`.
pub fn run(args: &SweepArgs) -> Result<()> {
    let cmd = &args.sweep;
    let reporter = Reporter::new(cmd.common.quiet);
    let spec = spec_of(cmd)?;
    let metrics = metrics_of(cmd)?;
    let dir = SweepDir::new(&cmd.out);
    let plan = plan_sweep(&spec, Some(&dir))
        .with_context(|| format!("reading the sweep in {}", cmd.out.display()))?;
    let shape: Vec<String> = spec
        .axes()
        .iter()
        .filter(|a| a.values.len() > 1)
        .map(|a| format!("{} {}", a.values.len(), a.name))
        .collect();
    reporter.note(format!(
        "sweep {}: {} ({}{}{}), {} already in {}; {} needed ({} cached)",
        spec.protocol(),
        counted(plan.cells.len(), "cell"),
        if shape.is_empty() {
            "one cell".into()
        } else {
            shape.join(" × ")
        },
        match spec.sampling() {
            Sampling::Grid => String::new(),
            Sampling::Random { cells, seed } => format!(", {cells} sampled under seed {seed}"),
        },
        fixed(&spec).map(|f| format!("; {f}")).unwrap_or_default(),
        plan.cells.len() - plan.pending.len(),
        dir.rows_path().display(),
        counted(plan.models.len(), "model"),
        plan.models.iter().filter(|m| m.cached).count(),
    ));
    if plan.partial_line {
        reporter.note("a partial last row (a stopped run) was cut off; its cell runs again");
    }
    if plan.other_rows > 0 {
        reporter.note(format!(
            "{} rows in the file belong to other cells (other settings or seeds): kept, not shown",
            plan.other_rows
        ));
    }
    let bars = Bars {
        reporter,
        models: Mutex::new(None),
        cells: Mutex::new(None),
        n_cells: plan.pending.len(),
        metric: metrics[0].clone(),
    };
    let outcome = with_threads(cmd.common.threads, || {
        Ok(run_sweep(&spec, Some(&dir), &bars)?)
    })
    .with_context(|| format!("running the sweep into {}", cmd.out.display()))?;
    if let Some((stage, failed)) = lock(&bars.cells).take() {
        stage.finish(format!(
            "{} cells run, {failed} failed, {} reused",
            outcome.ran, outcome.reused
        ));
    }
    let failed: Vec<&SweepRow> = outcome
        .rows
        .iter()
        .filter(|r| r.result.error.is_some())
        .collect();
    if let Some(first) = failed.first() {
        reporter.note(format!(
            "{} cells failed; the first: {}",
            failed.len(),
            first.result.error.as_deref().unwrap_or_default()
        ));
    }
    let mut files = vec![dir.rows_path(), dir.spec_path()];
    let formats = [ImageFormat::Svg, ImageFormat::Png];
    for metric in &metrics {
        let stem = cmd
            .out
            .join(format!("heatmap-{}", figures::file_safe(metric)));
        match figures::save_sweep_heatmaps(&spec, &outcome.rows, metric, &stem, &formats)? {
            Some(written) => files.extend(written),
            None => reporter.note(format!(
                "no heat-map of {metric}: it needs a swept parameter with two or more values and a cell that has the metric"
            )),
        }
    }
    if cmd.json {
        let out = SweepOutput {
            spec: &spec,
            rows: &outcome.rows,
            files: &files,
        };
        println!("{}", serde_json::to_string(&out)?);
    } else {
        print!("{}", table(&spec, &outcome.rows));
        println!("files:");
        for f in &files {
            println!("  {}", f.display());
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use clap::Parser;
    use smcd_sim::sweep::Protocol;

    use super::*;
    use crate::cli::{Cli, Command};

    fn command(args: &[&str]) -> SweepCommand {
        let mut all = vec!["smcd", "sweep"];
        all.extend_from_slice(args);
        match Cli::try_parse_from(all).unwrap().command {
            Command::Sweep(SweepArgs { sweep }) => sweep,
            _ => panic!("not sweep"),
        }
    }

    #[test]
    fn no_parameter_flag_runs_the_default_sweep() {
        for p in Protocol::ALL {
            let spec = spec_of(&command(&[p.name(), "--out", "d"])).unwrap();
            assert_eq!(spec, SweepSpec::default_for(p, 0), "{p}");
        }
        let spec = spec_of(&command(&["train", "--latent", "8,16", "--out", "d"])).unwrap();
        assert_eq!(spec.axes().len(), 1);
        let e = metrics_of(&command(&["train", "--metric", "loss", "--out", "d"]))
            .unwrap_err()
            .to_string();
        assert_eq!(
            e,
            "--metric \"loss\": the train protocol has no such metric (it has heldout_mse, train_mse)"
        );
    }

    #[test]
    fn numbers_keep_four_significant_digits() {
        assert_eq!(num(0.052_341), "0.05234");
        assert_eq!(num(12.5), "12.50");
        assert_eq!(num(-0.25), "-0.2500");
        assert_eq!(num(0.0), "0");
    }
}
