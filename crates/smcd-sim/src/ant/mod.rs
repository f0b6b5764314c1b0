//! The quadruped ("ant") of the paper's appendix C on rapier3d, and its random-action data.
//!
//! The robot is the gym ant as T-MCL's `CrippleAntEnv` defines it (docs/quadruped.md): a sphere torso and four legs of two hinges
//! each, eight torque motors of gear 150 driven by commands in `[-1, 1]`, a physics step of
//! 0.01 s and five physics steps per control step (`dt = 0.05 s`), a 41-value observation,
//! the reward "forward velocity of the torso plus 0.05", no termination, and a crippled leg
//! whose two commands are zeroed. It is built on rapier's multibody (reduced-coordinate)
//! joints: the same body on impulse joints was measured to diverge.
//!
//! - [`body`]: the geometry, mass, joints and actuators, built as a rapier multibody;
//! - [`env`](mod@env): [`AntEnv`], the environment (reset, step, state, body poses);
//! - [`observation`]: the layout of the 41 observation values and the reward;
//! - [`data`]: random-action transitions `(obs, action, next_obs − obs)` collected in
//!   parallel, stored as safetensors.
//!
//! ```
//! use smcd_sim::ant::{AntConfig, AntEnv, Leg, ACTION_DIM};
//!
//! # fn main() -> smcd_core::Result<()> {
//! let mut env = AntEnv::new(AntConfig { cripple: Some(Leg::BackRight), ..Default::default() }, 7)?;
//! let obs = env.reset();
//! assert!(obs[2] > 0.3); // the torso starts above the ground
//! let step = env.step(&[0.5; ACTION_DIM])?;
//! assert!(step.reward.is_finite());
//! # Ok(()) }
//! ```
//!
//! ## Fidelity against MuJoCo's gym ant
//! Measured against MuJoCo 4.1 running gymnasium 1.4's `ant.xml` (the same model) with
//! T-MCL's `init_qpos`, reset noise and frame skip of 5:
//!
//! - In the air (no contact), one control step's response of every joint and of the torso
//!   to each actuator agrees with MuJoCo to 0.1 % (`tests/integration/ant_actuators_apply_commanded_joint_torque.rs`):
//!   masses, inertias, axes, signs, gear, armature and damping are MuJoCo's.
//! - Zero commands: the robot stands on its legs, torso at 0.527–0.567 m (5th–95th
//!   percentile, 20 episodes of 200 steps; MuJoCo 0.526–0.629 m), upright throughout.
//! - Uniform random commands in `[-1, 1]⁸` turn the robot over, in MuJoCo as here: over 40
//!   episodes of 1000 steps MuJoCo turned it onto its back in 40 (first after a median of 74
//!   steps; upside down 86 % of the time, mean torso height 0.36 m), rapier in 37 (median
//!   249 steps; 65 % of the time, 0.40 m). This is the model, not a modelling error: 150 N·m
//!   at the ankle of a 0.91 kg robot pushes a foot with ≈ 260 N (over the 0.57 m shin),
//!   thirty times the robot's weight, and the torso's inertia about a horizontal axis is
//!   0.011 kg·m². Rapier's contacts are stiffer than MuJoCo's soft ones; softening them
//!   (30 → 8 Hz) made the robot turn over less, further from MuJoCo, so rapier's defaults
//!   are kept.
//!
//! `examples/ant_random_action_stats.rs` prints these statistics.
//!
//! ## Units and conventions
//! Lengths in metres, angles in radians, time in seconds, torques in N·m; the simulation and
//! the observation are `f32` (rapier's precision), rewards `f64`. Quaternions in the
//! observation and in [`AntState`] are MuJoCo's `[w, x, y, z]`; those for 3D logging
//! ([`body::Geom`], [`body::BodyPose`]) are `[x, y, z, w]` as Foxglove and glam write them.
//! Determinism: a run is a function of its seed on one build and machine (rapier is
//! locally deterministic; nothing here depends on threads or time).

pub mod body;
pub mod data;
pub mod dynamics;
pub mod env;
pub mod experiment;
pub mod mpc;
pub mod observation;

pub use data::{
    AntDataset, CollectConfig, collect, format_cripple_cycle, parse_cripple_cycle,
    parse_leg_or_none,
};
pub use dynamics::{DynamicsConfig, DynamicsReport, RolloutError, open_loop_error, train_dynamics};
pub use env::{AntConfig, AntEnv, AntState, Step};
pub use experiment::{
    Cell, CellResult, ExperimentConfig, ExperimentResult, Setting, run_experiment, tune_on_holdout,
};
pub use mpc::{EvalConfig, EvalResult, EvalStep, PlannerKind, evaluate, evaluate_observed};
pub use observation::{OBS_DIM, forward_reward};

use std::fmt;
use std::str::FromStr;

use smcd_core::Error;

/// Number of actuators (and commands per control step).
pub const ACTION_DIM: usize = 8;
/// Number of hinges.
pub const N_JOINTS: usize = 8;
/// Physics step.
pub const PHYSICS_DT_S: f64 = 0.01;
/// Physics steps per control step (MuJoCo `frame_skip`).
pub const SUBSTEPS: usize = 5;
/// Control step: `SUBSTEPS · PHYSICS_DT_S`.
pub const CONTROL_DT_S: f64 = 0.05;
/// The constant added to the forward velocity in the reward (T-MCL's survive bonus).
pub const SURVIVE_BONUS: f64 = 0.05;
/// Episode length of the paper's protocol (T-MCL `max_path_length`).
pub const EPISODE_STEPS: usize = 1000;

/// One of the four legs, numbered as T-MCL's `cripple_dict`.
///
/// | leg | MJCF body | hip at (torso frame) | joints (observation) | commands |
/// |---|---|---|---|---|
/// | 0 [`Leg::FrontLeft`] | `front_left_leg` (`hip_1`, `ankle_1`) | `(+0.2, +0.2)` | 7, 8 | 2, 3 |
/// | 1 [`Leg::FrontRight`] | `front_right_leg` (`hip_2`, `ankle_2`) | `(−0.2, +0.2)` | 9, 10 | 4, 5 |
/// | 2 [`Leg::BackLeft`] | `back_leg` (`hip_3`, `ankle_3`) | `(−0.2, −0.2)` | 11, 12 | 6, 7 |
/// | 3 [`Leg::BackRight`] | `right_back_leg` (`hip_4`, `ankle_4`) | `(+0.2, −0.2)` | 13, 14 | 0, 1 |
///
/// (The names are the MJCF's; the reward's forward direction is `+x`.) T-MCL trains on legs
/// 0–2 and holds out leg 3.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "kebab-case")]
pub enum Leg {
    /// Leg 0, MJCF `front_left_leg`, along `(+1, +1)`.
    FrontLeft,
    /// Leg 1, MJCF `front_right_leg`, along `(−1, +1)`.
    FrontRight,
    /// Leg 2, MJCF `back_leg`, along `(−1, −1)`.
    BackLeft,
    /// Leg 3, MJCF `right_back_leg`, along `(+1, −1)`.
    BackRight,
}

impl Leg {
    /// The four legs in index order.
    pub const ALL: [Leg; 4] = [
        Leg::FrontLeft,
        Leg::FrontRight,
        Leg::BackLeft,
        Leg::BackRight,
    ];

    /// The leg's number (0–3), T-MCL's `cripple_dict` key.
    pub fn index(self) -> usize {
        self as usize
    }

    /// The leg with this number, if it is 0–3.
    pub fn from_index(index: usize) -> Option<Leg> {
        Leg::ALL.get(index).copied()
    }

    /// The indices of the leg's `[hip, ankle]` commands in an action (the MJCF actuator
    /// order is `hip_4, ankle_4, hip_1, ankle_1, hip_2, ankle_2, hip_3, ankle_3`).
    pub fn action_indices(self) -> [usize; 2] {
        let first = (2 * self.index() + 2) % ACTION_DIM;
        [first, first + 1]
    }

    /// The indices of the leg's `[hip, ankle]` hinges in joint order (the order of the
    /// joint angles and velocities in the observation and in [`AntState`]).
    pub fn joint_indices(self) -> [usize; 2] {
        [2 * self.index(), 2 * self.index() + 1]
    }

    /// The signs `[sx, sy]` of the leg's direction in the torso's `xy` plane.
    pub fn direction(self) -> [f32; 2] {
        match self {
            Leg::FrontLeft => [1.0, 1.0],
            Leg::FrontRight => [-1.0, 1.0],
            Leg::BackLeft => [-1.0, -1.0],
            Leg::BackRight => [1.0, -1.0],
        }
    }

    /// The ankle hinge's axis (unit) in the thigh frame: MJCF `(−1, 1, 0)` for legs 0 and 2,
    /// `(1, 1, 0)` for legs 1 and 3, normalised. With the ankle ranges this makes a positive
    /// angle lower the foot for legs 0 and 3 and raise it for legs 1 and 2.
    pub fn ankle_axis(self) -> rapier3d::math::Vector {
        let h = std::f32::consts::FRAC_1_SQRT_2;
        match self {
            Leg::FrontLeft | Leg::BackLeft => rapier3d::math::Vector::new(-h, h, 0.0),
            Leg::FrontRight | Leg::BackRight => rapier3d::math::Vector::new(h, h, 0.0),
        }
    }

    /// The ankle's range: `[30°, 70°]` for legs 0 and 3, `[−70°, −30°]` for legs 1 and 2.
    pub fn ankle_range_rad(self) -> [f32; 2] {
        let (lo, hi) = (30f32.to_radians(), 70f32.to_radians());
        match self {
            Leg::FrontLeft | Leg::BackRight => [lo, hi],
            Leg::FrontRight | Leg::BackLeft => [-hi, -lo],
        }
    }

    /// The ankle's initial angle (the `init_qpos` of T-MCL's `ant.xml`): `+1` rad for legs 0
    /// and 3, `−1` rad for legs 1 and 2, the foot lowered by 57° in each case.
    pub fn ankle_init_rad(self) -> f32 {
        match self {
            Leg::FrontLeft | Leg::BackRight => 1.0,
            Leg::FrontRight | Leg::BackLeft => -1.0,
        }
    }
}

impl fmt::Display for Leg {
    /// The leg's number, `0`–`3`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.index())
    }
}

impl FromStr for Leg {
    type Err = Error;

    /// `0`–`3`, or a name: `front-left`, `front-right`, `back-left`, `back-right` (case and
    /// `-`/`_` insensitive).
    fn from_str(s: &str) -> Result<Leg, Error> {
        let norm = s.trim().to_ascii_lowercase().replace('_', "-");
        let leg = match norm.as_str() {
            "0" | "front-left" => Leg::FrontLeft,
            "1" | "front-right" => Leg::FrontRight,
            "2" | "back-left" => Leg::BackLeft,
            "3" | "back-right" => Leg::BackRight,
            _ => {
                return Err(Error::InvalidArgument {
                    name: "leg",
                    reason: format!(
                        "expected 0-3 or front-left, front-right, back-left, back-right; got {s:?}"
                    ),
                });
            }
        };
        Ok(leg)
    }
}

/// Purpose tags of the random streams of this module (disjoint from the two-link arm's).
pub(crate) mod tag {
    /// Reset noise of an environment.
    pub const RESET: u64 = 32;
    /// Random actions of a data-collection episode.
    pub const ACTIONS: u64 = 33;
    /// The environment seed of a data-collection episode.
    pub const EPISODE_SEED: u64 = 34;
    /// The crippled leg of an experiment episode.
    pub const CRIPPLE: u64 = 35;
    /// The planner's seed of an experiment episode.
    pub const PLANNER: u64 = 36;

    /// The stream for `(seed, tag, a, b)`.
    pub fn stream(seed: u64, tag: u64, a: u64, b: u64) -> smcd_core::rng::Rng {
        smcd_core::rng::Rng::stream(seed, smcd_core::rng::Domain::User, (tag << 56) ^ a, b)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn leg_indices_follow_cripple_dict() {
        // T-MCL: {0: [2, 3], 1: [4, 5], 2: [6, 7], 3: [0, 1]}.
        let expected = [[2, 3], [4, 5], [6, 7], [0, 1]];
        for (leg, e) in Leg::ALL.iter().zip(expected) {
            assert_eq!(leg.action_indices(), e);
        }
        for s in ["0", "1", "2", "3"] {
            let leg: Leg = s.parse().unwrap();
            assert_eq!(leg.to_string(), s);
        }
        assert_eq!("Back_Right".parse::<Leg>().unwrap(), Leg::BackRight);
        assert!("4".parse::<Leg>().is_err());
    }

    #[test]
    fn positive_ankle_angle_lowers_the_foot_where_the_range_is_positive() {
        use rapier3d::math::{Rotation, Vector};
        for leg in Leg::ALL {
            let [sx, sy] = leg.direction();
            let dir = Vector::new(sx, sy, 0.0).normalize();
            let turned = Rotation::from_axis_angle(leg.ankle_axis(), leg.ankle_init_rad()) * dir;
            assert!(turned.z < -0.8, "{leg:?}: {turned:?}");
            let [lo, hi] = leg.ankle_range_rad();
            assert!(lo < leg.ankle_init_rad() && leg.ankle_init_rad() < hi);
        }
    }
}
