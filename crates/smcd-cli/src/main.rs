//! The `smcd` command. `main` is the only place that turns errors into exit codes.
//!
//! Layout (no module imports one that imports it back):
//! - `cli`: the clap types of every subcommand;
//! - `commands/`: one module per subcommand (`run`, `train`, `predict`, `control`, `plot`,
//!   `bench`, `sweep`), each with a `run(&Args) -> anyhow::Result<()>`, dispatched by `commands`;
//! - `results`: the JSON outputs with their typed configuration records, read back by
//!   `plot`;
//! - `setup`: from options to smcd-sim settings, and the two experiments with progress bars;
//! - `recording`: the observer that records repetition 0 of the control experiment;
//! - `mcap_log`: an MCAP log through the Foxglove SDK (file and `--live` server), with
//!   `arm_log` (the two-link topics), `scene_log` (3D episodes of rigid bodies) and
//!   `robot_log` (the drone's and the quadruped's logs on it);
//! - `figures`, `tables`: the plots and the text tables, from the results;
//! - `models`: training, the model cache and loading;
//! - `progress`: progress bars and notes on stderr.
#![forbid(unsafe_code)]

mod ant_log;
mod arm_log;
mod cli;
mod commands;
mod figures;
mod mcap_log;
mod models;
mod progress;
mod recording;
mod results;
#[expect(
    dead_code,
    reason = "DroneLanding::from_flight and is_empty: used by the unit tests only"
)]
mod robot_log;
#[expect(
    dead_code,
    reason = "EpisodeWriter::frame_id: used by the unit tests only"
)]
mod scene_log;
mod setup;
mod tables;

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let cli = match cli::Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => return usage_error(e),
    };
    match commands::dispatch(cli.command) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// Help and version go to stdout as usual; a usage error becomes one line on stderr and
/// exit code 2.
fn usage_error(e: clap::Error) -> ExitCode {
    use clap::error::ErrorKind;
    if matches!(
        e.kind(),
        ErrorKind::DisplayHelp
            | ErrorKind::DisplayVersion
            | ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand
    ) {
        let _ = e.print();
        return if e.kind() == ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand {
            ExitCode::from(2)
        } else {
            ExitCode::SUCCESS
        };
    }
    let text = e.render().to_string();
    let line: Vec<&str> = text
        .lines()
        .map(str::trim)
        .filter(|l| {
            !l.is_empty() && !l.starts_with("For more information") && !l.starts_with("Usage:")
        })
        .collect();
    eprintln!("{}", line.join(" "));
    ExitCode::from(2)
}
