//! One module per subcommand; [`dispatch`] runs the one the command line names.

mod ant;
mod bench;
mod control;
mod drone;
mod interpret;
mod plot;
mod predict;
mod run;
mod sweep;
mod train;

use anyhow::Result;

use crate::cli::Command;

/// Run `command`. Errors go back to `main`, the only place that turns them into exit codes.
pub fn dispatch(command: Command) -> Result<()> {
    match command {
        Command::Run(args) => run::run(&args),
        Command::Train(args) => train::run(&args),
        Command::Predict(args) => predict::run(&args),
        Command::Control(args) => control::run(&args),
        Command::Plot(args) => plot::run(&args),
        Command::Bench(args) => bench::run(&args),
        Command::Ant(args) => ant::run(&args),
        Command::Drone(args) => drone::run(&args),
        Command::Interpret(args) => interpret::run(&args),
        Command::Sweep(args) => sweep::run(&args),
    }
}
