//! Progress bars and notes on stderr (results go to stdout).
//!
//! Bars are indicatif's, drawn on stderr and hidden when stderr is not a terminal; notes are
//! one line each and are printed either way (unless `--quiet`), so that a log of a
//! non-interactive run still says what happened and how long it took.

use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

/// Where diagnostics go.
#[derive(Debug, Clone, Copy)]
pub struct Reporter {
    quiet: bool,
}

impl Reporter {
    /// A reporter; `quiet` silences bars and notes.
    pub fn new(quiet: bool) -> Self {
        Reporter { quiet }
    }

    /// Print one line on stderr.
    pub fn note(&self, msg: impl AsRef<str>) {
        if !self.quiet {
            eprintln!("{}", msg.as_ref());
        }
    }

    /// A bar counting `total` units, labelled `label`.
    pub fn bar(&self, label: &str, total: u64) -> Stage {
        let bar = if self.quiet {
            ProgressBar::hidden()
        } else {
            ProgressBar::with_draw_target(Some(total), ProgressDrawTarget::stderr())
        };
        let style = ProgressStyle::with_template(
            "{prefix:>12.bold} [{bar:32}] {pos}/{len} {msg} ({elapsed}, eta {eta})",
        )
        .expect("a valid template")
        .progress_chars("=> ");
        bar.set_style(style);
        bar.set_prefix(label.to_string());
        Stage {
            bar,
            start: Instant::now(),
            reporter: *self,
            label: label.to_string(),
        }
    }
}

/// A running stage: a progress bar and its start time.
#[derive(Debug)]
pub struct Stage {
    bar: ProgressBar,
    start: Instant,
    reporter: Reporter,
    label: String,
}

impl Stage {
    /// The bar (Sync: can be advanced from worker threads).
    pub fn bar(&self) -> &ProgressBar {
        &self.bar
    }

    /// A `(done, total)` callback for the smcd-sim experiments (called from worker threads,
    /// possibly out of order).
    pub fn callback(&self) -> impl Fn(usize, usize) + Sync + '_ {
        move |_done, _total| self.bar.inc(1)
    }

    /// Clear the bar and print `"{label}: {summary} in {time}"`.
    pub fn finish(self, summary: impl AsRef<str>) -> Duration {
        let elapsed = self.start.elapsed();
        self.bar.finish_and_clear();
        self.reporter.note(format!(
            "{}: {} in {:.1} s",
            self.label,
            summary.as_ref(),
            elapsed.as_secs_f64()
        ));
        elapsed
    }
}

/// Run `f` on a rayon pool with `threads` workers (default: every core).
pub fn with_threads<T: Send>(
    threads: Option<usize>,
    f: impl FnOnce() -> Result<T> + Send,
) -> Result<T> {
    match threads {
        None => f(),
        Some(0) => anyhow::bail!("--threads must be at least 1"),
        Some(n) => rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()
            .context("starting the worker threads")?
            .install(f),
    }
}
