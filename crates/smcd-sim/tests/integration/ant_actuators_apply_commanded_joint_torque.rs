//! The actuators apply the intended joint torque.
//!
//! 1. Theory: a single hinge (fixed parent, child of known inertia about the axis, armature,
//!    damping) driven by a [`HingeActuator`] follows rapier's semi-implicit update
//!    `ω⁺ = (I ω + h τ) / (I + h d)` on each of its `n` solver substeps `h = dt / n`, with `I`
//!    the link inertia plus the armature — so the torque reaching the joint is exactly `τ`,
//!    and nothing else turns.
//! 2. Reference: the whole ant in free fall (no contact), one control step from rest with a
//!    command of 0.5 on one actuator, against MuJoCo's gym ant (table below): this checks
//!    the gear, the actuator → joint mapping, the signs and axes, masses, inertias, armature
//!    and damping of the whole body at once.

use rapier3d::prelude::*;
use smcd_sim::ant::body::{HingeActuator, apply_hinge_torques};
use smcd_sim::ant::env::INIT_QPOS;
use smcd_sim::ant::{AntConfig, AntEnv, AntState};

#[test]
fn single_hinge_accelerates_as_torque_over_inertia() {
    let dt = 0.01f32;
    let (mass, radius, offset) = (2.0f32, 0.1f32, 0.5f32);
    let (armature, damping) = (0.3f32, 0.7f32);
    // Inertia of a solid ball about an axis at distance `offset` from its centre.
    let link_inertia = 0.4 * mass * radius * radius + mass * offset * offset;
    let inertia = link_inertia + armature;

    let mut world = PhysicsWorld::new();
    world.gravity = Vector::ZERO;
    world.integration_parameters.dt = dt;
    let base = world.insert_body(RigidBodyBuilder::fixed());
    let arm = world.insert_body(
        RigidBodyBuilder::dynamic()
            .translation(Vector::new(offset, 0.0, 0.0))
            .can_sleep(false),
    );
    world.insert_collider(ColliderBuilder::ball(radius).mass(mass), Some(arm));
    // A hinge about z at the base's origin; the ball's centre is `offset` along x.
    let axis = Vector::Z;
    let frame = Rotation::from_rotation_arc(Vector::X, axis);
    let joint = GenericJointBuilder::new(JointAxesMask::LOCKED_REVOLUTE_AXES)
        .local_frame1(Pose::from_parts(Vector::ZERO, frame))
        .local_frame2(Pose::from_parts(Vector::new(-offset, 0.0, 0.0), frame))
        .build();
    let handle = world
        .multibody_joints
        .insert(base, arm, joint, true)
        .expect("a hinge");
    {
        let (mb, _) = world.multibody_joints.get_mut(handle).unwrap();
        // Resolve the root's type (rapier takes every root as free until it looks).
        mb.forward_kinematics(&world.bodies, true);
        assert_eq!(mb.ndofs(), 1, "fixed root, one hinge");
        mb.armature_mut()[0] = armature;
        mb.damping_mut()[0] = damping;
    }
    let actuator = HingeActuator {
        parent: base,
        child: arm,
        axis_in_parent: axis,
    };

    let torque = 3.0f32;
    let mut omega_expected = 0.0f64;
    for step in 0..50 {
        // The applied torque switches sign halfway, as a command would.
        let tau = if step < 25 { torque } else { -torque };
        apply_hinge_torques(&mut world.bodies, &[base, arm], &[actuator], &[tau]);
        world.step();
        let (i, d) = (f64::from(inertia), f64::from(damping));
        let n = world.integration_parameters.num_solver_iterations;
        let h = f64::from(dt) / n as f64;
        for _ in 0..n {
            omega_expected = (i * omega_expected + h * f64::from(tau)) / (i + h * d);
        }
        let (mb, _) = world.multibody_joints.get(handle).unwrap();
        let omega = f64::from(mb.generalized_velocity()[0]);
        assert!(
            (omega - omega_expected).abs() <= 1e-5 * omega_expected.abs().max(0.1),
            "step {step}: ω = {omega}, expected {omega_expected}"
        );
        // The body turns about the hinge axis only, by the joint's angle.
        let angle = mb.link(1).unwrap().joint().coords()[3];
        let r = *world.bodies[arm].rotation();
        assert!(r.x.abs() < 1e-6 && r.y.abs() < 1e-6, "{r:?}");
        assert!(
            (2.0 * r.z.atan2(r.w) - angle).abs() < 1e-5,
            "{r:?} vs {angle}"
        );
    }
    // Without the armature the same torque gives a proportionally faster joint: the armature
    // really enters the inertia (first step from rest: ω = dt τ / (I + dt d)).
    let first = f64::from(dt) * f64::from(torque) / (f64::from(inertia) + f64::from(dt * damping));
    let no_armature =
        f64::from(dt) * f64::from(torque) / (f64::from(link_inertia) + f64::from(dt * damping));
    assert!(no_armature > 1.5 * first);
}

/// MuJoCo 4.1.0 with gymnasium 1.4.0's `ant.xml` (the T-MCL model; RK4, timestep 0.01):
/// torso at z = 5 m with the other `init_qpos` values, at rest, `ctrl[k] = 0.5` for 5 steps.
/// Row k: `qvel` after the step (root linear world 3, root angular torso-frame 3, joints 8).
const MUJOCO_QVEL: [[f32; 14]; 8] = [
    [
        -0.08341, -0.09505, -0.48934, -0.13683, 0.11241, -0.48668, 0.01212, -0.00438, 0.00608,
        0.00041, 0.01127, -0.00429, 3.62200, -0.00125,
    ],
    [
        0.02881, -0.02881, -0.45434, -0.26699, -0.26699, -0.00000, 0.00432, 0.00037, -0.00000,
        0.00538, -0.00432, -0.00037, -0.00000, 3.63514,
    ],
    [
        0.09505, -0.08341, -0.48934, -0.11241, -0.13683, -0.48668, 3.62200, -0.00125, 0.01212,
        0.00438, 0.00608, 0.00041, 0.01127, 0.00429,
    ],
    [
        0.02881, 0.02881, -0.45434, 0.26699, -0.26699, -0.00000, -0.00000, 3.63514, 0.00432,
        -0.00037, 0.00000, 0.00538, -0.00432, 0.00037,
    ],
    [
        0.08341, 0.09505, -0.48934, 0.13683, -0.11241, -0.48668, 0.01127, 0.00429, 3.62200,
        0.00125, 0.01212, 0.00438, 0.00608, -0.00041,
    ],
    [
        0.02247, -0.02247, -0.53639, -0.29811, -0.29811, 0.00000, 0.00436, -0.00045, 0.00000,
        3.63598, -0.00436, 0.00045, -0.00000, 0.00569,
    ],
    [
        -0.09505, 0.08341, -0.48934, 0.11241, 0.13683, -0.48668, 0.00608, -0.00041, 0.01127,
        -0.00429, 3.62200, 0.00125, 0.01212, -0.00438,
    ],
    [
        0.02247, 0.02247, -0.53639, 0.29811, -0.29811, -0.00000, 0.00000, 0.00569, 0.00436,
        0.00045, -0.00000, 3.63598, -0.00436, -0.00045,
    ],
];

#[test]
fn airborne_response_to_each_actuator_matches_mujoco() {
    let mut env = AntEnv::new(AntConfig::default(), 0).unwrap();
    let mut qpos = INIT_QPOS;
    qpos[2] = 5.0;
    for (k, reference) in MUJOCO_QVEL.iter().enumerate() {
        env.set_state(&AntState {
            qpos,
            qvel: [0.0; 14],
        })
        .unwrap();
        let mut action = [0.0f32; 8];
        action[k] = 0.5;
        env.step(&action).unwrap();
        let qvel = env.state().qvel;
        // The driven joint reaches ≈ 3.6 rad/s; semi-implicit Euler against RK4 differs by
        // about 0.1 % of that. A gear of 140, an armature of 0.9 or a swapped actuator would
        // miss by more than 0.2 rad/s.
        for (i, (got, want)) in qvel.iter().zip(reference).enumerate() {
            assert!(
                (got - want).abs() < 0.01,
                "actuator {k}, qvel[{i}]: rapier {got}, MuJoCo {want}\nrapier {qvel:?}\nMuJoCo {reference:?}"
            );
        }
    }
}
