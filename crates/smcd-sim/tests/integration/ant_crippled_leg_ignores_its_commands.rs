//! A crippled leg's two commands change nothing: a run with arbitrary commands on that leg
//! equals, bit for bit, a run with zeros there — while on the intact robot the same change
//! of commands does change the motion.

use smcd_core::rng::Rng;
use smcd_sim::ant::{AntConfig, AntEnv, Leg};

fn run(cripple: Option<Leg>, zero_leg: Option<Leg>, steps: usize) -> Vec<[f32; 41]> {
    let config = AntConfig {
        cripple,
        ..Default::default()
    };
    let mut env = AntEnv::new(config, 21).unwrap();
    let mut rng = Rng::from_seed(8);
    (0..steps)
        .map(|_| {
            let mut a: [f32; 8] = std::array::from_fn(|_| (2.0 * rng.uniform() - 1.0) as f32);
            if let Some(leg) = zero_leg {
                for i in leg.action_indices() {
                    a[i] = 0.0;
                }
            }
            let obs = env.step(&a).unwrap().observation;
            if let Some(leg) = cripple {
                let applied = env.last_commands();
                assert!(leg.action_indices().iter().all(|&i| applied[i] == 0.0));
            }
            obs
        })
        .collect()
}

#[test]
fn crippled_leg_commands_have_no_effect() {
    let steps = 150;
    for leg in Leg::ALL {
        let arbitrary = run(Some(leg), None, steps);
        let zeroed = run(Some(leg), Some(leg), steps);
        assert_eq!(
            arbitrary, zeroed,
            "leg {leg}: its commands changed the motion"
        );
        // The intact robot does respond to those commands.
        let intact = run(None, None, steps);
        let intact_zeroed = run(None, Some(leg), steps);
        assert_ne!(
            intact, intact_zeroed,
            "leg {leg}: the commands never mattered"
        );
    }
}

#[test]
fn crippling_changes_the_motion_and_can_be_switched() {
    let mut env = AntEnv::new(AntConfig::default(), 4).unwrap();
    assert_eq!(env.cripple(), None);
    env.set_cripple(Some(Leg::BackRight));
    assert_eq!(env.cripple(), Some(Leg::BackRight));
    let u = env
        .effective_commands(&[1.0, -1.0, 0.5, 0.5, 0.5, 0.5, 2.0, -3.0])
        .unwrap();
    // Leg 3 (commands 0, 1) zeroed, the rest clipped to [-1, 1].
    assert_eq!(u, [0.0, 0.0, 0.5, 0.5, 0.5, 0.5, 1.0, -1.0]);
    assert!(env.effective_commands(&[0.0; 7]).is_err());
    assert!(env.effective_commands(&[f32::NAN; 8]).is_err());
}
