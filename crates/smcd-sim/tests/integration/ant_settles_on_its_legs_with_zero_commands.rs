//! With zero commands the quadruped stands on its legs: from T-MCL's noisy initial state it
//! settles within a second and then stands with the torso upright at the height of a body
//! carried by its four legs (≈ 0.53–0.57 m; the torso sphere lying on the ground would be at
//! 0.25 m, the legs folded to their ankle limit at ≈ 0.36 m), creeping at most slowly (a few
//! centimetres in 5 s, joint speeds below 0.15 rad/s where a random command gives several
//! rad/s). MuJoCo's gym ant, from the same initial states, stands at 0.53–0.63 m (5th–95th
//! percentile over 20 episodes of 200 steps).

use smcd_sim::ant::{AntConfig, AntEnv};

#[test]
fn zero_commands_leave_the_robot_standing() {
    for seed in 0..4 {
        let mut env = AntEnv::new(AntConfig::default(), seed).unwrap();
        let (mut heights, mut speeds) = (Vec::new(), Vec::new());
        for t in 0..200 {
            let obs = env.step(&[0.0; 8]).unwrap().observation;
            let h = env.torso_height_m();
            heights.push(h);
            let qvel = env.state().qvel;
            speeds.push(qvel.iter().fold(0.0f32, |m, v| m.max(v.abs())));
            assert!(
                (0.40..0.75).contains(&h),
                "seed {seed} step {t}: torso at {h} m"
            );
            let up = env.torso_up()[2];
            assert!(up > 0.95, "seed {seed} step {t}: torso tilted, up.z = {up}");
            // The feet carry it: the ankles stay away from their folded limit (30°).
            for k in 0..4 {
                let ankle = obs[8 + 2 * k].abs();
                assert!(
                    ankle > 0.6,
                    "seed {seed} step {t}: ankle {k} at {ankle} rad"
                );
            }
        }
        // Settled: over the last 100 steps (5 s) the height is in the standing band and
        // nearly constant, and nothing moves fast.
        let last = &heights[100..];
        let (lo, hi) = last
            .iter()
            .fold((f32::MAX, f32::MIN), |(l, h), &x| (l.min(x), h.max(x)));
        assert!(lo > 0.48 && hi < 0.62, "seed {seed}: band [{lo}, {hi}]");
        assert!(hi - lo < 0.02, "seed {seed}: still moving, [{lo}, {hi}]");
        let fastest = speeds[100..].iter().copied().fold(0.0f32, f32::max);
        assert!(
            fastest < 0.3,
            "seed {seed}: a generalised velocity of {fastest} at rest"
        );
    }
}
