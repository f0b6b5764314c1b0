//! The 41-value observation and the reward (T-MCL's `_get_obs` and `step`).
//!
//! | indices | what | frame, unit |
//! |---|---|---|
//! | 0–2 [`POSITION`] | torso position `x, y, z` | world, m |
//! | 3–6 [`QUATERNION`] | torso orientation `w, x, y, z` (torso → world) | unit quaternion |
//! | 7–14 [`JOINT_ANGLES`] | hinge angles, per leg 0–3: hip, ankle | rad |
//! | 15–17 [`LINEAR_VELOCITY`] | torso linear velocity | world, m/s |
//! | 18–20 [`ANGULAR_VELOCITY`] | torso angular velocity | torso frame, rad/s |
//! | 21–28 [`JOINT_VELOCITIES`] | hinge velocities, same order as the angles | rad/s |
//! | 29–37 [`ROTATION_MATRIX`] | torso rotation matrix `R` (torso → world), row-major: `R[0][0], R[0][1], …, R[2][2]` | |
//! | 38–40 [`CENTER_OF_MASS`] | torso centre of mass `x, y, z` | world, m |
//!
//! The first 29 values are MuJoCo's `qpos` (15) and `qvel` (14), with MuJoCo's frames (a
//! free joint's linear velocity in the world, its angular velocity in the body); then
//! `xmat` of the torso and `get_body_com("torso")`. The torso is symmetric, so its centre of
//! mass is its frame's origin and values 38–40 repeat 0–2 (as in the gym ant). Leg `k`'s
//! hinges are joint indices `2k` (hip) and `2k + 1` (ankle): observation indices `7 + 2k`,
//! `8 + 2k` for the angles and `21 + 2k`, `22 + 2k` for the velocities.
//!
//! The reward of a control step is `(x_after − x_before) / dt + 0.05` with `x` the centre of
//! mass's world `x` ([`COM_X`]) and `dt` = 0.05 s; T-MCL's planner computes it from predicted
//! observations the same way ([`reward_from_observations`]).

use std::ops::Range;

use rapier3d::math::{Matrix, Rotation};

use serde::{Deserialize, Serialize};
use smcd_core::{Error, Result};

use super::{CONTROL_DT_S, SURVIVE_BONUS};

/// Number of generalised positions: torso position 3, torso quaternion 4, joint angles 8.
pub const NQ: usize = 15;
/// Number of generalised velocities: torso linear 3 and angular 3, joint velocities 8.
pub const NV: usize = 14;

/// The robot's state in generalised coordinates, MuJoCo's `qpos` / `qvel` convention (the
/// first 29 values of the observation).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AntState {
    /// Torso position (world, m) 3, torso orientation as a unit quaternion `[w, x, y, z]`
    /// (torso to world) 4, joint angles (rad) 8 in joint order (per leg in [`Leg::ALL`](crate::ant::Leg::ALL)
    /// order: hip, ankle).
    pub qpos: [f32; NQ],
    /// Torso linear velocity (world frame, m/s) 3, torso angular velocity (torso frame,
    /// rad/s) 3, joint velocities (rad/s) 8 in joint order.
    pub qvel: [f32; NV],
}

impl AntState {
    /// The state the observation `obs` was taken in (its first 29 values).
    pub fn from_observation(obs: &[f32]) -> Result<AntState> {
        if obs.len() != OBS_DIM {
            return Err(Error::ShapeMismatch {
                what: "ant observation".into(),
                expected: OBS_DIM.to_string(),
                got: obs.len().to_string(),
            });
        }
        Ok(AntState {
            qpos: obs[..NQ].try_into().expect("15 values"),
            qvel: obs[NQ..NQ + NV].try_into().expect("14 values"),
        })
    }
}

/// Number of observation values.
pub const OBS_DIM: usize = 41;
/// Torso position.
pub const POSITION: Range<usize> = 0..3;
/// Torso orientation quaternion `[w, x, y, z]`.
pub const QUATERNION: Range<usize> = 3..7;
/// Joint angles.
pub const JOINT_ANGLES: Range<usize> = 7..15;
/// Torso linear velocity (world frame).
pub const LINEAR_VELOCITY: Range<usize> = 15..18;
/// Torso angular velocity (torso frame).
pub const ANGULAR_VELOCITY: Range<usize> = 18..21;
/// Joint velocities.
pub const JOINT_VELOCITIES: Range<usize> = 21..29;
/// Torso rotation matrix, row-major.
pub const ROTATION_MATRIX: Range<usize> = 29..38;
/// Torso centre of mass.
pub const CENTER_OF_MASS: Range<usize> = 38..41;
/// The forward coordinate the reward pays for: the centre of mass's world `x`.
pub const COM_X: usize = 38;

/// A short name for each observation value, in order (for tables, plots and logs).
pub const NAMES: [&str; OBS_DIM] = [
    "x",
    "y",
    "z",
    "qw",
    "qx",
    "qy",
    "qz",
    "hip_0",
    "ankle_0",
    "hip_1",
    "ankle_1",
    "hip_2",
    "ankle_2",
    "hip_3",
    "ankle_3",
    "vx",
    "vy",
    "vz",
    "wx",
    "wy",
    "wz",
    "hip_0_vel",
    "ankle_0_vel",
    "hip_1_vel",
    "ankle_1_vel",
    "hip_2_vel",
    "ankle_2_vel",
    "hip_3_vel",
    "ankle_3_vel",
    "r00",
    "r01",
    "r02",
    "r10",
    "r11",
    "r12",
    "r20",
    "r21",
    "r22",
    "com_x",
    "com_y",
    "com_z",
];

/// The reward for a control step that moved the torso's centre of mass from
/// `com_x_before_m` to `com_x_after_m`: `(after − before) / 0.05 + 0.05`.
pub fn forward_reward(com_x_before_m: f64, com_x_after_m: f64) -> f64 {
    (com_x_after_m - com_x_before_m) / CONTROL_DT_S + SURVIVE_BONUS
}

/// [`forward_reward`] between two observations (or predicted ones).
///
/// # Panics
/// If either slice is shorter than [`OBS_DIM`].
pub fn reward_from_observations(obs: &[f32], next_obs: &[f32]) -> f64 {
    forward_reward(f64::from(obs[COM_X]), f64::from(next_obs[COM_X]))
}

/// The observation of `state`, whose torso rotation is `rotation` (the quaternion of
/// `state.qpos[3..7]`, normalised) and torso centre of mass `com_m`.
pub(crate) fn compose(state: &AntState, rotation: Rotation, com_m: [f32; 3]) -> [f32; OBS_DIM] {
    let mut obs = [0.0f32; OBS_DIM];
    obs[..15].copy_from_slice(&state.qpos);
    obs[15..29].copy_from_slice(&state.qvel);
    // glam matrices are column-major: row i of R is (col0[i], col1[i], col2[i]).
    let m = Matrix::from_quat(rotation);
    for i in 0..3 {
        for j in 0..3 {
            obs[ROTATION_MATRIX.start + 3 * i + j] = m.col(j)[i];
        }
    }
    obs[CENTER_OF_MASS].copy_from_slice(&com_m);
    obs
}
