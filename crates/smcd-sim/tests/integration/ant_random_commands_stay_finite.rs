//! Uniform random commands for 1000 control steps (50 s) keep the simulation finite and
//! physical: every observation value finite, the quaternion unit and equal to the rotation
//! matrix, the joints within their limits, the torso never through the floor nor flung away.

use smcd_core::rng::Rng;
use smcd_sim::ant::body::HIP_RANGE_RAD;
use smcd_sim::ant::{AntConfig, AntEnv, Leg, observation};

#[test]
fn thousand_random_steps_stay_finite_and_physical() {
    for seed in [3u64, 11] {
        let mut env = AntEnv::new(AntConfig::default(), seed).unwrap();
        let mut rng = Rng::from_seed(seed + 100);
        for t in 0..1000 {
            let a: [f32; 8] = std::array::from_fn(|_| (2.0 * rng.uniform() - 1.0) as f32);
            let step = env.step(&a).unwrap();
            let o = step.observation;
            assert!(
                o.iter().all(|v| v.is_finite()),
                "seed {seed} step {t}: {o:?}"
            );
            assert!(step.reward.is_finite());
            let q = &o[observation::QUATERNION];
            let n2: f32 = q.iter().map(|v| v * v).sum();
            assert!((n2 - 1.0).abs() < 1e-4, "step {t}: |q|² = {n2}");
            // R from the quaternion [w, x, y, z] against the observed matrix.
            let (w, x, y, z) = (q[0], q[1], q[2], q[3]);
            let r = [
                1.0 - 2.0 * (y * y + z * z),
                2.0 * (x * y - w * z),
                2.0 * (x * z + w * y),
                2.0 * (x * y + w * z),
                1.0 - 2.0 * (x * x + z * z),
                2.0 * (y * z - w * x),
                2.0 * (x * z - w * y),
                2.0 * (y * z + w * x),
                1.0 - 2.0 * (x * x + y * y),
            ];
            for (got, want) in o[observation::ROTATION_MATRIX].iter().zip(r) {
                assert!((got - want).abs() < 1e-4, "step {t}: R {got} vs {want}");
            }
            // Joint limits hold (rapier's limits are constraints; allow a little slack).
            for leg in Leg::ALL {
                let [hip, ankle] = leg.joint_indices();
                let (h, k) = (o[7 + hip], o[7 + ankle]);
                assert!(
                    h.abs() < HIP_RANGE_RAD[1] + 0.05,
                    "step {t}: hip {hip} at {h}"
                );
                let [lo, hi] = leg.ankle_range_rad();
                assert!(
                    k > lo - 0.05 && k < hi + 0.05,
                    "step {t}: ankle {ankle} at {k}"
                );
            }
            let z = env.torso_height_m();
            assert!(z > 0.2 && z < 3.0, "seed {seed} step {t}: torso at {z} m");
        }
    }
}
