//! Two environments with one seed give identical trajectories (bit for bit), whatever else
//! ran before in the process or on the environment; different seeds differ. A state read
//! back and set again continues identically.

use smcd_core::rng::Rng;
use smcd_sim::ant::{AntConfig, AntEnv};

fn trajectory(env: &mut AntEnv, action_seed: u64, steps: usize) -> Vec<([f32; 41], f64)> {
    let mut rng = Rng::from_seed(action_seed);
    (0..steps)
        .map(|_| {
            let a: [f32; 8] = std::array::from_fn(|_| (2.0 * rng.uniform() - 1.0) as f32);
            let s = env.step(&a).unwrap();
            (s.observation, s.reward)
        })
        .collect()
}

#[test]
fn one_seed_one_trajectory() {
    let mut a = AntEnv::new(AntConfig::default(), 42).unwrap();
    // Another environment stepping in between must not matter.
    let mut other = AntEnv::new(AntConfig::default(), 7).unwrap();
    let _ = trajectory(&mut other, 3, 50);
    let mut b = AntEnv::new(AntConfig::default(), 42).unwrap();
    assert_eq!(a.observation(), b.observation());
    let ta = trajectory(&mut a, 9, 300);
    let tb = trajectory(&mut b, 9, 300);
    assert_eq!(ta, tb);

    // The second episode of a used environment equals that of a fresh one.
    let second_a = a.reset();
    let mut c = AntEnv::new(AntConfig::default(), 42).unwrap();
    let second_c = c.reset();
    assert_eq!(second_a, second_c);
    assert_eq!(trajectory(&mut a, 5, 100), trajectory(&mut c, 5, 100));

    // Another seed: another initial state.
    let d = AntEnv::new(AntConfig::default(), 43).unwrap();
    assert_ne!(
        d.observation(),
        AntEnv::new(AntConfig::default(), 42).unwrap().observation()
    );
}

#[test]
fn state_round_trips_and_replays() {
    let mut env = AntEnv::new(AntConfig::default(), 5).unwrap();
    let _ = trajectory(&mut env, 1, 40);
    let state = env.state();
    let obs = env.observation();
    env.set_state(&state).unwrap();
    let again = env.state();
    // Positions and joint velocities exactly; the torso's angular velocity (stored in the
    // world frame) to rounding.
    assert_eq!(again.qpos, state.qpos);
    assert_eq!(again.qvel[..3], state.qvel[..3]);
    assert_eq!(again.qvel[6..], state.qvel[6..]);
    for i in 3..6 {
        let tol = 1e-6 * (1.0 + state.qvel[3..6].iter().map(|v| v.abs()).sum::<f32>());
        assert!(
            (again.qvel[i] - state.qvel[i]).abs() <= tol,
            "{again:?} vs {state:?}"
        );
    }
    let from_obs = smcd_sim::ant::AntState::from_observation(&obs).unwrap();
    assert_eq!(from_obs.qpos, state.qpos);

    // Two environments set to one state step identically.
    let mut other = AntEnv::new(AntConfig::default(), 99).unwrap();
    other.set_state(&state).unwrap();
    env.set_state(&state).unwrap();
    assert_eq!(trajectory(&mut env, 2, 60), trajectory(&mut other, 2, 60));

    let mut bad = state;
    bad.qpos[3..7].copy_from_slice(&[0.0; 4]);
    assert!(env.set_state(&bad).is_err());
    bad.qpos[3] = f32::NAN;
    assert!(env.set_state(&bad).is_err());
}
