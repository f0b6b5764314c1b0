//! Hyper-parameter sweeps: a grid (or a seeded sample of one) over named parameters of a
//! protocol, each cell an independent, seeded, deterministic job that returns a plain
//! serialisable row.
//!
//! - [`Protocol`] names what can be swept (the two-link arm's training, look-ahead filter
//!   settings and control task); each declares its parameters with types, ranges and
//!   defaults ([`ParamSpec`]) and its metrics, by implementing [`SweepProtocol`].
//! - [`SweepSpec`] is a sweep, checked when it is made: an unknown parameter, an empty
//!   list, a duplicate or an out-of-range value is a one-line [`smcd_core::Error`] before
//!   anything runs.
//! - [`run_sweep`] runs one on the current rayon pool: each distinct model the cells need
//!   is trained once (deterministically, keyed by its [`ModelSpec`]), then the cells run in
//!   parallel and each [`SweepRow`] is appended to `DIR/sweep.jsonl` as it finishes. A
//!   sweep stopped and started again skips the cells already written.
//! - [`pair_means`] / [`marginal_means`] average a metric over all but one or two swept
//!   parameters, for heat-maps.
//!
//! ```
//! use smcd_sim::sweep::{NoSweepProgress, Protocol, Sampling, SweepSpec, Value, run_sweep};
//!
//! # fn main() -> smcd_core::Result<()> {
//! // Held-out error of two tiny networks: 8 and 16 hidden units.
//! let spec = SweepSpec::new(
//!     Protocol::Train,
//!     vec![
//!         ("latent".into(), vec![Value::Int(8), Value::Int(16)]),
//!         ("tasks".into(), vec![Value::Int(4)]),
//!         ("episodes".into(), vec![Value::Int(4)]),
//!         ("epochs".into(), vec![Value::Int(1)]),
//!     ],
//!     Sampling::Grid,
//!     0,
//! )?;
//! let outcome = run_sweep(&spec, None, &NoSweepProgress)?;
//! assert_eq!(outcome.rows.len(), 2);
//! assert!(outcome.rows[0].result.metrics["heldout_mse"] > 0.0);
//!
//! let e = SweepSpec::from_strings(Protocol::Filter, vec![("flip_prob".into(), vec!["2".into()])], Sampling::Grid, 0);
//! assert_eq!(e.unwrap_err().to_string(), "invalid argument flip_prob: must be a number in [0, 1], got 2.0");
//! # Ok(()) }
//! ```
//!
//! ## Determinism
//! Every cell runs under the sweep's seed (cells are paired: the same data, tasks and
//! noise), its models are trained deterministically, and the protocols it calls are
//! deterministic for any thread count; so a cell's row (less its wall time) is the same
//! on 1 or 8 threads, resumed or not, locally or on a Ray worker.

mod aggregate;
mod models;
mod param;
mod protocols;
mod rows;
mod run;
mod spec;

pub use aggregate::{Marginal, PairMeans, marginal_means, pair_means};
pub use models::{ModelCache, ModelSpec, TwoLinkModelSpec, TwoLinkTraining};
pub use param::{Cell, ParamKind, ParamSpec, Value};
pub use protocols::{
    ControlProtocol, FilterProtocol, MetricSpec, Metrics, Protocol, SweepProtocol, TrainProtocol,
};
pub use rows::{CellResult, RowWriter, RowsFile, SweepRow, read_rows};
pub use run::{
    NoSweepProgress, PlannedModel, SweepDir, SweepOutcome, SweepPlan, SweepProgress, collect_rows,
    plan_sweep, run_cell, run_sweep,
};
pub use spec::{Axis, MAX_CELLS, Sampling, SweepSpec};
