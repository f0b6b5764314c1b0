//! Command-line types (clap).

use clap::{Args, Parser, Subcommand, ValueEnum};

/// smcd: adapt dropout networks online with Sequential Monte Carlo Dropout.
#[derive(Debug, Parser)]
#[command(name = "smcd", version, about, propagate_version = true)]
pub struct Cli {
    /// What to run.
    #[command(subcommand)]
    pub command: Command,
}

/// Subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Time one filter step on the peer workload (in=2, d, d, out=2; ReLU; dropout 0.5).
    Bench(BenchArgs),
}

/// Which hidden layers carry masks in the benchmark network.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Masked {
    /// Both hidden layers (mask dimension 2d).
    All,
    /// The last hidden layer only (mask dimension d).
    Last,
}

/// `smcd bench` options.
#[derive(Debug, Args)]
pub struct BenchArgs {
    /// Number of particles N.
    #[arg(long, default_value_t = 1000)]
    pub particles: usize,
    /// Hidden width d.
    #[arg(long, default_value_t = 1024)]
    pub hidden: usize,
    /// Which hidden layers carry masks.
    #[arg(long, value_enum, default_value_t = Masked::All)]
    pub masked: Masked,
    /// Timed steps (after 3 warm-up steps); the median is reported.
    #[arg(long, default_value_t = 30)]
    pub steps: usize,
    /// Worker threads (default: every core).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Seed for weights, data and the filter.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Also run these peers of ../shared/bench/smcd_peers.py in the same run and report ratios
    /// (comma-separated: numpy, torch, jax).
    #[arg(long, value_delimiter = ',')]
    pub peers: Vec<String>,
    /// The peer script.
    #[arg(long, default_value = "../shared/bench/smcd_peers.py")]
    pub peer_script: String,
    /// The Python interpreter for the peers.
    #[arg(long, default_value = "python3")]
    pub python: String,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
}
