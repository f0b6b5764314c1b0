//! Drone landing (appendix B): a quadrotor on rapier3d, a population of scripted pilots
//! standing in for the paper's human operators, and their labelled datasets.
//!
//! The paper models how people land a drone, `state → command`, and adapts the model to
//! the operator at hand. We have no human data, so operators are scripted, each with a
//! landing [`Strategy`], a skill and a style ([`operator`]), flying through joystick-like
//! commands. This module builds the simulator, the operators and the data; the learning
//! protocols sit on top of it.
//!
//! ## The simulation
//! - **Drone** ([`airframe`]): one rigid body on rapier3d, four rotor thrusts in an X at
//!   the arm ends plus the rotors' yaw reaction torque, linear drag; a 450 mm-class
//!   airframe (0.468 kg, arm 0.225 m, thrust-to-weight 2). The pilot's sticks go through
//!   an angle-mode flight controller (attitude and rate loops, mixer) at the physics rate.
//! - **World** ([`env`](mod@env)): gravity `-9.81 z`, the ground (top at `z = 0`), an axis-aligned
//!   box platform at a random bearing and distance (4–10 m), size (top face 0.7–1.4 m a
//!   side) and height (0.3–1.2 m); contact with friction 0.9 and no bounce, so the drone
//!   can rest on the platform or the ground.
//! - **Rates**: physics and inner loop at 200 Hz (`physics_dt_s = 0.005`), the pilot at
//!   20 Hz (10 physics steps per control step, `control_dt_s = 0.05`). An episode ends
//!   when the drone has rested in contact for 0.5 s, flips, leaves the arena, or at the
//!   40 s time limit.
//! - **Determinism**: every draw comes from a stream of [`smcd_core::rng`] keyed by the
//!   seed and what it is for; an episode depends only on its scenario and its pilot's
//!   stream. One environment runs single-threaded; datasets fly many in parallel on
//!   rayon, with the same result for any number of threads.
//!
//! ## What the model learns: state → command
//! The state ([`DroneState`], [`STATE_DIM`] = 16, [`STATE_NAMES`]) is relative to the
//! platform: position of the drone's centre minus the centre of the platform's top face
//! (3, m), velocity (3, m/s), roll and pitch (2, rad), sin and cos of yaw (2), body rates
//! (3, rad/s), the platform's half-extents (2, m) and height (1, m). The command
//! ([`Command`], [`COMMAND_DIM`] = 4, [`COMMAND_NAMES`]) is the sticks, each in `[-1, 1]`:
//! throttle (collective thrust, 0 = hover), roll and pitch (bank and pitch angle
//! set-points, ±30°), yaw (yaw-rate set-point, ±90°/s).
//!
//! ## Labels and data
//! Per trajectory: strategy, skill class (novice / intermediate / expert: bottom 10 %,
//! middle, top 10 % of operators by measured landing quality), success (final lowest
//! point at the platform's top, centre over its face), and a phase per step (approach /
//! descent), each by a rule stated in [`labels`]. [`DroneDataset::generate`] flies known
//! operators (training and held-out trajectories) and unknown ones ([`dataset`]) and
//! stores them as safetensors ([`storage`]).
//!
//! ```
//! use smcd_core::rng::Rng;
//! use smcd_sim::drone::{
//!     DatasetConfig, DroneDataset, DroneEnv, EnvConfig, OperatorParams, Pilot,
//!     ScenarioConfig, Split, Strategy, StyleParams,
//! };
//!
//! # fn main() -> smcd_core::Result<()> {
//! // One landing, step by step, as a gymnasium loop.
//! let config = EnvConfig::default();
//! let scenario = ScenarioConfig::default().sample(&mut Rng::from_seed(1));
//! let mut env = DroneEnv::new(config, &scenario)?;
//! let style = StyleParams::sample(&mut Rng::from_seed(2));
//! let mut pilot = Pilot::new(
//!     OperatorParams::at_level(Strategy::VerticalDescent, 1.0, style),
//!     &config,
//!     Rng::from_seed(3),
//! )?;
//! let mut state = env.state();
//! loop {
//!     let step = env.step(&pilot.command(&state))?;
//!     state = step.observation;
//!     if step.terminated || step.truncated {
//!         assert!(step.info.on_platform, "an expert lands: {:?}", step.info);
//!         break;
//!     }
//! }
//!
//! // A small labelled dataset: 4 known operators, 2 unknown.
//! let data = DroneDataset::generate(
//!     &DatasetConfig {
//!         n_known_operators: 4,
//!         n_unknown_operators: 2,
//!         train_per_operator: 2,
//!         heldout_per_operator: 1,
//!         unknown_per_operator: 1,
//!         ..Default::default()
//!     },
//!     &|_, _| {},
//! )?;
//! assert_eq!(data.trajectories().len(), 4 * 3 + 2);
//! let train = data.training_data(Split::Train)?;
//! assert_eq!(train.n_tasks(), 4);
//! # Ok(()) }
//! ```
//!
//! ## Learning protocols
//! On the data sit behaviour-cloning networks and the two protocols of appendix B
//! ([`study`] lists the stages and their settings, `examples/drone_protocols.rs` runs
//! them):
//! - [`behaviour`]: multi-task (M) and Reptile (R) dropout MLPs `state → command` on
//!   standardised states ([`train_models`]);
//! - [`methods`]: the registry's methods ([`crate::methods::LearnedMethod`]; the six of
//!   the look-ahead are `LearnedMethod::lookahead_methods(&Training::ALL)`) built on the
//!   drone's networks behind their state scaling ([`DroneMethodFactory`]);
//! - [`select`]: the filter and GD settings, chosen on the known operators' held-out
//!   trajectories ([`select_adaptation`]);
//! - [`lookahead`]: command RMSE over burn-in × horizon ratios, known and unknown
//!   operators ([`drone_lookahead`]);
//! - [`interpret`]: labels predicted by a vote of the nearest inferred masks, beside
//!   chance and the same vote on the states ([`drone_interpret`]).
//!
//! ## When not to use it
//! The pilots are scripted controllers, not people: their variety (strategy, reaction
//! delay, misjudgement, stick noise, overshoot) is what we put in. The aerodynamics are
//! minimal (instant rotors, linear drag, no ground effect, no wind). For a faithful
//! quadrotor simulator use one built for it (e.g. gym-pybullet-drones).

pub mod airframe;
pub mod behaviour;
pub mod dataset;
pub mod env;
pub mod episode;
pub mod interpret;
pub mod labels;
pub mod lookahead;
pub mod methods;
pub mod operator;
pub mod select;
pub mod state;
pub mod storage;
pub mod study;

pub use airframe::{Airframe, AngleMode, GRAVITY_M_S2};
pub use behaviour::{
    BehaviourConfig, DroneModels, InputScaling, ModelReport, OperatorFit, OperatorFitConfig,
    OperatorFitReport, ScaledAdapter, TrainingReport, per_operator_fit, train_models,
};
pub use dataset::{
    DatasetConfig, DroneDataset, OperatorInfo, Split, TrajectoryInfo, TrajectoryView,
};
pub use env::{Contact, DroneEnv, EndReason, EnvConfig, Scenario, ScenarioConfig, Step, StepInfo};
pub use episode::{Flight, fly};
pub use interpret::{
    BurnInFeatures, ClassAccuracy, InterpretConfig, InterpretResult, InterpretRow, Label,
    MaskFeatures, burn_in_features, drone_interpret, interpret_features,
};
pub use labels::{LabelConfig, Phase, SkillClass};
pub use lookahead::{
    DroneLookaheadCell, DroneLookaheadConfig, DroneLookaheadResult, OperatorGroup, drone_lookahead,
};
pub use methods::{DroneAdapter, DroneMethodFactory, default_adaptation};
pub use operator::{
    OperatorParams, Pilot, PilotMode, PopulationConfig, SkillParams, Strategy, StyleParams,
};
pub use select::{FilterScore, GdScore, Selection, SelectionConfig, select_adaptation};
pub use state::{
    COMMAND_DIM, COMMAND_NAMES, Command, DroneState, Platform, Pose, STATE_DIM, STATE_NAMES,
};
pub use study::DroneStudyConfig;

/// Random streams of the drone task, keyed by the seed, a purpose tag and two indices
/// (tags distinct from the two-link arm's).
pub(crate) mod streams {
    use smcd_core::rng::{Domain, Rng};

    /// [`DroneEnv::reset_seeded`](super::DroneEnv::reset_seeded).
    pub const ENV_RESET: u64 = 0x21;
    /// An operator's parameters.
    pub const OPERATOR: u64 = 0x22;
    /// A trajectory's scenario.
    pub const SCENARIO: u64 = 0x23;
    /// A trajectory's pilot (misjudgements, stick noise).
    pub const PILOT: u64 = 0x24;
    /// The adapters of a protocol's units (one per trajectory).
    pub const ADAPTER: u64 = 0x25;

    /// The stream for `(seed, tag, a, b)`.
    pub fn stream(seed: u64, tag: u64, a: u64, b: u64) -> Rng {
        Rng::stream(seed, Domain::User, (tag << 56) ^ a, b)
    }
}
