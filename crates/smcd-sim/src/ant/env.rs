//! [`AntEnv`]: the quadruped environment (reset, step, state, poses for logging).

use rapier3d::prelude::*;
use serde::{Deserialize, Serialize};
use smcd_core::rng::Rng;
use smcd_core::{Error, Result};

use super::body::{self, BodyPose, GEAR_NM, Geom, GeomShape, Link, N_BODIES, N_GEOMS, Robot};
use super::observation::{self, OBS_DIM};
pub use super::observation::{AntState, NQ, NV};
use super::{ACTION_DIM, Leg, N_JOINTS, PHYSICS_DT_S, SUBSTEPS, tag};

/// The initial generalised positions (T-MCL `ant.xml` `init_qpos`): the torso at height
/// 0.55 m, upright, hips at 0, ankles at `±1` rad (see [`Leg::ankle_init_rad`]).
pub const INIT_QPOS: [f32; NQ] = [
    0.0, 0.0, 0.55, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, -1.0, 0.0, -1.0, 0.0, 1.0,
];

/// Settings of an environment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AntConfig {
    /// The crippled leg, whose two commands are replaced by zero, or `None` for the intact
    /// robot.
    pub cripple: Option<Leg>,
    /// Reset noise on positions: each of the 15 generalised positions gets `U(-a, a)` added
    /// (the quaternion is renormalised afterwards, as MuJoCo does). T-MCL: 0.1.
    pub reset_position_noise: f32,
    /// Reset noise on velocities: each of the 14 generalised velocities is `σ·N(0, 1)`.
    /// T-MCL: 0.1.
    pub reset_velocity_noise_std: f32,
}

impl Default for AntConfig {
    fn default() -> Self {
        AntConfig {
            cripple: None,
            reset_position_noise: 0.1,
            reset_velocity_noise_std: 0.1,
        }
    }
}

impl AntConfig {
    pub(crate) fn validate(&self) -> Result<()> {
        for (name, v) in [
            ("reset_position_noise", self.reset_position_noise),
            ("reset_velocity_noise_std", self.reset_velocity_noise_std),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(Error::InvalidArgument {
                    name,
                    reason: format!("must be finite and >= 0, got {v}"),
                });
            }
        }
        Ok(())
    }
}

/// What a control step returns.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    /// The observation after the step.
    pub observation: [f32; OBS_DIM],
    /// `(x_after − x_before) / dt + 0.05`, `x` the torso centre of mass's forward (world `x`)
    /// coordinate, `dt` = 0.05 s ([`observation::forward_reward`]).
    pub reward: f64,
}

/// The quadruped: a rapier world holding the robot on a ground plane, stepped by commands.
///
/// Each environment owns its world and is stepped on the calling thread, so environments are
/// independent and many run in parallel. [`AntEnv::reset`] and [`AntEnv::set_state`] build a
/// fresh world, so what follows a reset depends on the state it set and nothing before it.
pub struct AntEnv {
    config: AntConfig,
    robot: Robot,
    rng: Rng,
    /// Index of each hinge's coordinate in the multibody's generalised vectors.
    dofs: [usize; N_JOINTS],
    /// Index of each hinge's child link in the multibody.
    links: [usize; N_JOINTS],
    steps: usize,
    last_commands: [f32; ACTION_DIM],
}

impl std::fmt::Debug for AntEnv {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("AntEnv")
            .field("config", &self.config)
            .field("state", &self.state())
            .field("steps", &self.steps)
            .finish_non_exhaustive()
    }
}

/// A unit quaternion `[w, x, y, z]` from a near-unit one. Quaternions unit to within the
/// drift rapier's own integration leaves (`|‖q‖² − 1| ≤ 1e-4`) are kept bit for bit, so
/// that a state read back sets exactly; others are normalised.
fn unit_quaternion(wxyz: [f32; 4]) -> Result<Rotation> {
    let [w, x, y, z] = wxyz;
    let q = Rotation::from_xyzw(x, y, z, w);
    let n2 = q.length_squared();
    if !(n2.is_finite() && n2 > 1e-12) {
        return Err(Error::InvalidArgument {
            name: "qpos",
            reason: format!("the torso quaternion {wxyz:?} has no direction"),
        });
    }
    Ok(if (n2 - 1.0).abs() <= 1e-4 {
        q
    } else {
        q.normalize()
    })
}

fn check_finite(what: &'static str, xs: &[f32]) -> Result<()> {
    match xs.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(index) => Err(Error::NonFinite {
            what,
            index,
            value: f64::from(xs[index]),
        }),
    }
}

impl AntEnv {
    /// An environment with these settings, reset once with the noise stream of `seed`.
    pub fn new(config: AntConfig, seed: u64) -> Result<AntEnv> {
        config.validate()?;
        let robot = body::build(Vector::new(0.0, 0.0, INIT_QPOS[2]), PHYSICS_DT_S as f32);
        let mut env = AntEnv {
            config,
            robot,
            rng: tag::stream(seed, tag::RESET, 0, 0),
            dofs: [0; N_JOINTS],
            links: [0; N_JOINTS],
            steps: 0,
            last_commands: [0.0; ACTION_DIM],
        };
        env.index_hinges();
        env.reset();
        Ok(env)
    }

    fn index_hinges(&mut self) {
        let mbs = &self.robot.world.multibody_joints;
        for (j, h) in self.robot.hinges.iter().enumerate() {
            let link_id = mbs
                .rigid_body_link(h.child)
                .expect("a hinge's child is a link");
            let mb = mbs.get_multibody(link_id.multibody).expect("the ant");
            self.links[j] = link_id.id;
            self.dofs[j] = mb.link(link_id.id).expect("link").assembly_id();
        }
        // Everything indexes through `dofs`; rapier lays the DoFs out as [root 6, hinges in
        // insertion order], which is the joint order.
        debug_assert_eq!(self.dofs, std::array::from_fn(|j| 6 + j));
    }

    /// The settings.
    pub fn config(&self) -> &AntConfig {
        &self.config
    }

    /// The crippled leg, if any.
    pub fn cripple(&self) -> Option<Leg> {
        self.config.cripple
    }

    /// Cripple a leg (or none) from the next step on.
    pub fn set_cripple(&mut self, leg: Option<Leg>) {
        self.config.cripple = leg;
    }

    /// Start a new episode: the initial state [`INIT_QPOS`] (at rest) plus the reset noise,
    /// drawn from this environment's stream. Returns the first observation.
    pub fn reset(&mut self) -> [f32; OBS_DIM] {
        let a = self.config.reset_position_noise;
        let s = self.config.reset_velocity_noise_std;
        let mut qpos = INIT_QPOS;
        for q in &mut qpos {
            *q += a * (2.0 * self.rng.uniform() as f32 - 1.0);
        }
        let mut qvel = [0.0f32; NV];
        for v in &mut qvel {
            *v = s * self.rng.normal() as f32;
        }
        let rot = unit_quaternion([qpos[3], qpos[4], qpos[5], qpos[6]])
            .expect("1 ± 0.1 and three ± 0.1 components have a direction");
        qpos[3..7].copy_from_slice(&[rot.w, rot.x, rot.y, rot.z]);
        self.set_state(&AntState { qpos, qvel })
            .expect("a noisy initial state is valid");
        self.observation()
    }

    /// Put the robot into `state` (in a fresh world: nothing of the previous motion, contact
    /// caches included, carries over) and restart the step count.
    ///
    /// Positions and joint velocities are set exactly ([`AntEnv::state`] returns them bit for
    /// bit); the torso's angular velocity is stored in the world frame, so it reads back to
    /// `f32` rounding. The quaternion is renormalised unless it is unit to within 1e-4.
    /// Joint angles outside their limits are accepted and pushed back by the limits.
    pub fn set_state(&mut self, state: &AntState) -> Result<()> {
        check_finite("qpos", &state.qpos)?;
        check_finite("qvel", &state.qvel)?;
        let q = &state.qpos;
        let rot = unit_quaternion([q[3], q[4], q[5], q[6]])?;
        let pos = Vector::new(q[0], q[1], q[2]);

        let mut robot = body::build(pos, PHYSICS_DT_S as f32);
        let torso = robot.bodies[0];
        let world = &mut robot.world;
        world.bodies[torso].set_position(Pose::from_parts(pos, rot), false);
        let (mb, _) = world
            .multibody_joints
            .get_mut(robot.joint)
            .expect("the ant's multibody");
        mb.forward_kinematics(&world.bodies, true);
        let mut disp = [0.0f32; NV];
        for j in 0..N_JOINTS {
            disp[self.dofs[j]] = q[7 + j];
        }
        mb.apply_displacements(&disp);
        mb.forward_kinematics(&world.bodies, false);
        mb.update_rigid_bodies(&mut world.bodies, true);

        let v = &state.qvel;
        // Frame changes use the normalised rotation (rapier's quaternion drifts off unit by
        // up to ~1e-5, which would scale a rotated vector by as much).
        let angvel_world = rot.normalize() * Vector::new(v[3], v[4], v[5]);
        let mut gv = mb.generalized_velocity_mut();
        for i in 0..3 {
            gv[i] = v[i];
        }
        gv[3] = angvel_world.x;
        gv[4] = angvel_world.y;
        gv[5] = angvel_world.z;
        for j in 0..N_JOINTS {
            gv[self.dofs[j]] = v[6 + j];
        }
        self.robot = robot;
        self.steps = 0;
        self.last_commands = [0.0; ACTION_DIM];
        Ok(())
    }

    /// The current state in generalised coordinates.
    pub fn state(&self) -> AntState {
        let world = &self.robot.world;
        let torso = &world.bodies[self.robot.bodies[0]];
        let (mb, _) = world
            .multibody_joints
            .get(self.robot.joint)
            .expect("the ant's multibody");
        let p = torso.translation();
        let r = *torso.rotation();
        let mut qpos = [0.0f32; NQ];
        qpos[..7].copy_from_slice(&[p.x, p.y, p.z, r.w, r.x, r.y, r.z]);
        for j in 0..N_JOINTS {
            let link = mb.link(self.links[j]).expect("link");
            // A hinge's one free coordinate is its angle about the joint frame's x axis.
            qpos[7 + j] = link.joint().coords()[3];
        }
        let gv = mb.generalized_velocity();
        let angvel_torso = r.normalize().inverse() * Vector::new(gv[3], gv[4], gv[5]);
        let mut qvel = [0.0f32; NV];
        qvel[..6].copy_from_slice(&[
            gv[0],
            gv[1],
            gv[2],
            angvel_torso.x,
            angvel_torso.y,
            angvel_torso.z,
        ]);
        for j in 0..N_JOINTS {
            qvel[6 + j] = gv[self.dofs[j]];
        }
        AntState { qpos, qvel }
    }

    /// The 41-value observation of the current state (layout in [`observation`]).
    pub fn observation(&self) -> [f32; OBS_DIM] {
        let torso = &self.robot.world.bodies[self.robot.bodies[0]];
        let r = torso.rotation().normalize();
        let com = torso.center_of_mass();
        observation::compose(&self.state(), r, [com.x, com.y, com.z])
    }

    /// The commands `action` becomes on this robot: each clipped to `[-1, 1]` (MuJoCo's
    /// `ctrllimited`), the crippled leg's two set to zero.
    pub fn effective_commands(&self, action: &[f32]) -> Result<[f32; ACTION_DIM]> {
        if action.len() != ACTION_DIM {
            return Err(Error::ShapeMismatch {
                what: "ant action".into(),
                expected: ACTION_DIM.to_string(),
                got: action.len().to_string(),
            });
        }
        check_finite("ant action", action)?;
        let mut u: [f32; ACTION_DIM] = std::array::from_fn(|i| action[i].clamp(-1.0, 1.0));
        if let Some(leg) = self.config.cripple {
            for i in leg.action_indices() {
                u[i] = 0.0;
            }
        }
        Ok(u)
    }

    /// One control step: hold the commands for [`SUBSTEPS`] physics steps of
    /// [`PHYSICS_DT_S`]. `action` has [`ACTION_DIM`] finite values in the MJCF actuator order
    /// (see [`Leg::action_indices`]); see [`AntEnv::effective_commands`] for what is applied.
    ///
    /// An error (wrong length, a non-finite command) leaves the environment unchanged; a
    /// simulation that produced a non-finite state is an error too
    /// ([`Error::NonFinite`] naming `"ant observation"`).
    pub fn step(&mut self, action: &[f32]) -> Result<Step> {
        let u = self.effective_commands(action)?;
        let torques: [f32; N_JOINTS] = std::array::from_fn(|j| {
            let leg = Leg::ALL[j / 2];
            GEAR_NM * u[leg.action_indices()[j % 2]]
        });
        let x_before = self.torso_com_m()[0];
        let robot = &mut self.robot;
        for _ in 0..SUBSTEPS {
            body::apply_hinge_torques(
                &mut robot.world.bodies,
                &robot.bodies,
                &robot.hinges,
                &torques,
            );
            robot.world.step();
        }
        self.steps += 1;
        self.last_commands = u;
        let obs = self.observation();
        check_finite("ant observation", &obs)?;
        let reward =
            observation::forward_reward(f64::from(x_before), f64::from(obs[observation::COM_X]));
        Ok(Step {
            observation: obs,
            reward,
        })
    }

    /// Control steps since the last reset (or [`AntEnv::set_state`]).
    pub fn steps_since_reset(&self) -> usize {
        self.steps
    }

    /// The commands the last step applied (after clipping and crippling); zeros after a
    /// reset.
    pub fn last_commands(&self) -> [f32; ACTION_DIM] {
        self.last_commands
    }

    /// World position of the torso's centre of mass (the point whose forward motion the
    /// reward pays for). The torso is symmetric, so this is also the torso frame's origin,
    /// MuJoCo's `get_body_com("torso")`.
    pub fn torso_com_m(&self) -> [f32; 3] {
        let c = self.robot.world.bodies[self.robot.bodies[0]].center_of_mass();
        [c.x, c.y, c.z]
    }

    /// Height of the torso's centre above the ground.
    pub fn torso_height_m(&self) -> f32 {
        self.torso_com_m()[2]
    }

    /// The torso's `z` axis in the world (`[0, 0, 1]` upright, `z < 0` upside down).
    pub fn torso_up(&self) -> [f32; 3] {
        let up = *self.robot.world.bodies[self.robot.bodies[0]].rotation() * Vector::Z;
        [up.x, up.y, up.z]
    }

    /// Total mass of the robot.
    pub fn total_mass_kg(&self) -> f32 {
        self.robot
            .bodies
            .iter()
            .map(|&h| self.robot.world.bodies[h].mass())
            .sum()
    }

    /// World poses of the nine rigid bodies in [`Link::ALL`] order.
    pub fn body_poses(&self) -> [BodyPose; N_BODIES] {
        std::array::from_fn(|i| {
            let rb = &self.robot.world.bodies[self.robot.bodies[i]];
            let p = rb.translation();
            let r = *rb.rotation();
            let c = rb.center_of_mass();
            BodyPose {
                link: Link::ALL[i],
                position_m: [p.x, p.y, p.z],
                rotation_xyzw: [r.x, r.y, r.z, r.w],
                center_of_mass_m: [c.x, c.y, c.z],
            }
        })
    }

    /// The thirteen collision shapes with their world poses: the torso sphere, then per leg
    /// (in [`Leg::ALL`](crate::ant::Leg::ALL) order) the aux capsule fixed to the torso, the thigh and the shin.
    pub fn geoms(&self) -> [Geom; N_GEOMS] {
        std::array::from_fn(|i| {
            let link = body::geom_link(i);
            let rb = &self.robot.world.bodies[self.robot.bodies[link.index()]];
            let pose = *rb.position();
            let collider = &self.robot.world.colliders[self.robot.colliders[i]];
            // Every collider sits at its body's frame (no offset), so its shape's local
            // coordinates are body coordinates.
            let (shape, centre, rot) = if let Some(ball) = collider.shape().as_ball() {
                (
                    GeomShape::Sphere {
                        radius_m: ball.radius,
                    },
                    pose.translation,
                    pose.rotation,
                )
            } else {
                let cap = collider
                    .shape()
                    .as_capsule()
                    .expect("the ant is spheres and capsules");
                let (a, b) = (cap.segment.a, cap.segment.b);
                let axis = (b - a).normalize();
                (
                    GeomShape::Capsule {
                        radius_m: cap.radius,
                        half_length_m: 0.5 * (b - a).length(),
                    },
                    pose.transform_point(0.5 * (a + b)),
                    pose.rotation * Rotation::from_rotation_arc(Vector::Z, axis),
                )
            };
            Geom {
                link,
                name: body::GEOM_NAMES[i],
                shape,
                position_m: [centre.x, centre.y, centre.z],
                rotation_xyzw: [rot.x, rot.y, rot.z, rot.w],
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn environments_move_between_threads() {
        fn send_sync<T: Send + Sync>() {}
        send_sync::<AntEnv>();
        send_sync::<crate::ant::AntDataset>();
    }

    #[test]
    fn config_errors_name_the_setting() {
        let bad = AntConfig {
            reset_velocity_noise_std: -1.0,
            ..Default::default()
        };
        match AntEnv::new(bad, 0) {
            Err(Error::InvalidArgument { name, .. }) => {
                assert_eq!(name, "reset_velocity_noise_std")
            }
            other => panic!("{other:?}"),
        }
    }
}
