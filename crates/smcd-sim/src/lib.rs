//! # smcd-sim
//!
//! Tasks and experiment protocols for Sequential Monte Carlo Dropout (`smcd-core`):
//!
//! - [`two_link`]: the planar two-link arm (forward kinematics, Jacobian, the task
//!   distribution over link lengths, motor-babbling datasets and held-out trajectories);
//! - [`control`]: the adaptive control task of appendix A.4 (a target moving on a circle,
//!   a telescoping second link, resolved-rate PD control through the adapter's Jacobian);
//! - [`drone`]: drone landing (appendix B), a quadrotor on rapier3d with scripted
//!   operators of different strategies and skill, their labelled datasets, and the
//!   behaviour-cloning protocols on them (look-ahead of the commands, what the masks know);
//! - [`oracle`]: the [`Oracle`] (true kinematics) and [`OraclePf`] (a particle filter over
//!   link lengths) adapters, and the [`ArmAdapter`] hook that tells an oracle the truth;
//! - [`methods`]: the methods of the experiments, defined once: training (M, R) ×
//!   adaptation (none, GD, SMCD) and the arm's oracles, their paper labels, and the
//!   factory that builds a fresh adapter of each for one unit of an experiment;
//! - [`protocol`]: what every protocol shares: progress callbacks, the [`Observer`] that
//!   logs chosen units while they run;
//! - [`experiments`]: the look-ahead grid and the control experiment, as functions that
//!   return plain serialisable results, deterministic for any number of threads;
//! - [`link_masks`]: what the two-link arm's masks know about its link lengths (A.5);
//! - [`knn`]: k nearest neighbours (leave-one-out votes, top-k retrieval) for both;
//! - [`ant`]: the quadruped of appendix C on rapier3d (multibody joints, the 41-value
//!   observation, a crippled leg) and its random-action data, stored as safetensors;
//! - [`sweep`]: hyper-parameter sweeps over those protocols (and training), each cell a
//!   seeded job whose row is appended to a JSON-lines file as it finishes.
//!
//! ```
//! use std::sync::Arc;
//! use smcd_core::{Activation, FilterConfig, MaskSpec, MultiTaskConfig, train};
//! use smcd_sim::experiments::{self, LookaheadConfig};
//! use smcd_sim::methods::{AdaptationConfig, ArmMethod, ArmMethodFactory, Models, Training};
//! use smcd_sim::protocol::no_progress;
//! use smcd_sim::two_link::{BabblingConfig, babbling_dataset};
//!
//! # fn main() -> smcd_core::Result<()> {
//! // A (tiny) multi-task model of the two-link arm.
//! let data = babbling_dataset(&BabblingConfig { n_tasks: 8, episodes_per_task: 10, ..Default::default() })?;
//! let mut model = train::init_mlp(&[2, 32, 32, 2], Activation::Relu, 0.5, MaskSpec::Last, 0)?;
//! let fit = MultiTaskConfig { epochs: 2, lr: 1e-3, ..Default::default() };
//! train::train_multitask(&mut model, &data, &fit, &mut |_| {})?;
//!
//! // Look-ahead prediction on held-out arms: M+S, M+N and M+G.
//! let factory = ArmMethodFactory {
//!     models: Models { multitask: Some(Arc::new(model)), ..Default::default() },
//!     adaptation: AdaptationConfig {
//!         filter: FilterConfig { n_particles: 50, ..Default::default() },
//!         ..Default::default()
//!     },
//!     ..Default::default()
//! };
//! let methods = ArmMethod::lookahead_methods(&[Training::Multitask]);
//! let grid = LookaheadConfig { n_tasks: 4, burn_in_steps: vec![10], lookahead_steps: vec![5], ..Default::default() };
//! let result = experiments::lookahead_grid(&methods, &factory, &grid, &no_progress)?;
//! assert_eq!(result.methods, ["M+S", "M+N", "M+G"]);
//! assert!(result.cell("M+S", 10, 5).unwrap().mse.is_finite());
//! # Ok(()) }
//! ```
//!
//! ## When not to use it
//! This crate is the paper's two-link arm benchmark and nothing more: a kinematic
//! (massless, joint-space double integrator) arm, no contacts, no joint limits, no
//! dynamics. For rigid-body tasks use a physics engine; to adapt a model on your own
//! robot, embed `smcd-core` in your control loop directly (the protocols here show how).
//!
//! ## Units and conventions
//! Angles in radians, lengths in metres, time in seconds; network inputs and outputs are
//! `f32` (the model's precision), kinematics and control run in `f64`. Errors are
//! [`smcd_core::Error`]: this crate adds no error type of its own.
#![warn(missing_docs)]
#![forbid(unsafe_code)]

pub mod ant;
pub mod control;
pub mod drone;
pub mod experiments;
pub mod knn;
pub mod link_masks;
pub mod methods;
pub mod oracle;
pub mod protocol;
pub mod sweep;
pub mod two_link;

pub use control::{
    ControlConfig, ControlStart, ControlStep, ControlTrace, Feedback, run_control, trace_control,
};
pub use experiments::{
    ControlExperimentConfig, ControlMethodResult, ControlResult, LookaheadCell, LookaheadConfig,
    LookaheadResult, TraceRecorder, control_experiment, lookahead_grid,
};
pub use methods::{
    Adaptation, AdaptationConfig, ArmMethod, ArmMethodAdapter, ArmMethodFactory, LabelStyle,
    LearnedAdapter, LearnedMethod, Models, Training,
};
pub use oracle::{ArmAdapter, Oracle, OraclePf, OraclePfConfig};
pub use protocol::{NoObserver, Observer, Progress, Unit, no_progress};
pub use two_link::{BabblingConfig, LinkLengths, TaskDistribution, Trajectory, babbling_dataset};
