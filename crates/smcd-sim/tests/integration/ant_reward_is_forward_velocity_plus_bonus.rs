//! The reward of a control step is the forward displacement of the torso's centre of mass
//! over dt = 0.05 s plus 0.05.
//!
//! 1. In free flight (no contact, no command) every body moves with the torso's initial
//!    horizontal velocity, so the reward is exactly `vx + 0.05`: this pins down the time
//!    step and the bonus.
//! 2. On the ground under random commands, the centre of mass is computed here from the
//!    torso's shapes (sphere and the four aux capsules, by their volumes, from `geoms()`),
//!    independently of the environment's own bookkeeping.

use smcd_core::rng::Rng;
use smcd_sim::ant::body::{GeomShape, Link};
use smcd_sim::ant::env::INIT_QPOS;
use smcd_sim::ant::{AntConfig, AntEnv, AntState, observation};

#[test]
fn free_flight_reward_is_horizontal_speed_plus_bonus() {
    let mut env = AntEnv::new(AntConfig::default(), 0).unwrap();
    for vx in [-1.5f32, 0.0, 0.8, 2.0] {
        let mut qpos = INIT_QPOS;
        qpos[2] = 10.0;
        let mut qvel = [0.0f32; 14];
        qvel[0] = vx;
        qvel[1] = 0.3;
        env.set_state(&AntState { qpos, qvel }).unwrap();
        let step = env.step(&[0.0; 8]).unwrap();
        let expected = f64::from(vx) + 0.05;
        assert!(
            (step.reward - expected).abs() < 2e-4,
            "vx {vx}: reward {} expected {expected}",
            step.reward
        );
    }
}

fn volume(shape: GeomShape) -> f64 {
    let pi = std::f64::consts::PI;
    match shape {
        GeomShape::Sphere { radius_m } => 4.0 / 3.0 * pi * f64::from(radius_m).powi(3),
        GeomShape::Capsule {
            radius_m,
            half_length_m,
        } => {
            let (r, l) = (f64::from(radius_m), 2.0 * f64::from(half_length_m));
            pi * r * r * l + 4.0 / 3.0 * pi * r.powi(3)
        }
    }
}

/// The torso's centre of mass from its shapes.
fn torso_com_x(env: &AntEnv) -> f64 {
    let (mut m, mut mx) = (0.0, 0.0);
    for g in env.geoms().iter().filter(|g| g.link == Link::Torso) {
        let v = volume(g.shape);
        m += v;
        mx += v * f64::from(g.position_m[0]);
    }
    mx / m
}

#[test]
fn reward_is_centre_of_mass_displacement_over_dt_plus_bonus() {
    let mut env = AntEnv::new(AntConfig::default(), 6).unwrap();
    assert_eq!(
        env.geoms().iter().filter(|g| g.link == Link::Torso).count(),
        5
    );
    let mut rng = Rng::from_seed(1);
    let mut moved = 0.0;
    for t in 0..300 {
        let x_before = torso_com_x(&env);
        let a: [f32; 8] = std::array::from_fn(|_| (2.0 * rng.uniform() - 1.0) as f32);
        let step = env.step(&a).unwrap();
        let x_after = torso_com_x(&env);
        let expected = (x_after - x_before) / 0.05 + 0.05;
        // 1e-6 m of float error in a centre of mass is 2e-5 in the reward.
        assert!(
            (step.reward - expected).abs() < 1e-4,
            "step {t}: reward {} expected {expected}",
            step.reward
        );
        assert!((f64::from(step.observation[observation::COM_X]) - x_after).abs() < 2e-6);
        let pred =
            observation::reward_from_observations(&[x_before as f32; 41], &[x_after as f32; 41]);
        assert!((pred - expected).abs() < 1e-4);
        moved += (x_after - x_before).abs();
    }
    // The test saw real motion, not a resting robot.
    assert!(moved > 0.5, "the torso moved only {moved} m in all");
}
