//! OraclePf, a particle filter over link lengths, converges on a fixed arm's true link
//! lengths from motor-babbling observations, and its predictions follow.

use smcd_core::Adapter;
use smcd_core::rng::Rng;
use smcd_sim::two_link::babbling_trajectory;
use smcd_sim::{LinkLengths, OraclePf, OraclePfConfig};

#[test]
fn estimate_converges_to_the_true_link_lengths() {
    for (seed, truth) in [
        (1, LinkLengths::new(0.6, 1.4)),
        (2, LinkLengths::new(1.5, 0.5)),
        (3, LinkLengths::new(1.1, 0.9)),
    ] {
        let mut pf = OraclePf::new(OraclePfConfig {
            seed,
            ..Default::default()
        })
        .unwrap();
        let prior = pf.estimate();
        let traj = babbling_trajectory(truth, 100, 1.0, 0.001, &mut Rng::from_seed(seed));
        let mut errs = Vec::new();
        for t in 0..traj.len() {
            pf.observe(traj.q(t), traj.obs(t)).unwrap();
            let e = pf.estimate();
            errs.push((e.l1_m - truth.l1_m).abs().max((e.l2_m - truth.l2_m).abs()));
        }
        let prior_err = (prior.l1_m - truth.l1_m)
            .abs()
            .max((prior.l2_m - truth.l2_m).abs());
        let late = errs[50..].iter().sum::<f64>() / 50.0;
        eprintln!(
            "seed {seed}: prior error {prior_err:.3}, mean error over steps 50..100 {late:.4}"
        );
        assert!(
            late < 0.05,
            "seed {seed}: late link error {late} (prior {prior_err}), {:?}",
            pf.estimate()
        );
        assert!(late < prior_err, "seed {seed}");
        // Predictions use the estimate.
        let mut y = [0.0f32; 2];
        pf.predict_into(&[0.4, -1.0], &mut y).unwrap();
        let x = truth.end_effector([0.4f32 as f64, -1.0]);
        assert!((f64::from(y[0]) - x[0]).hypot(f64::from(y[1]) - x[1]) < 0.1);
        // reset returns to the prior.
        pf.reset().unwrap();
        assert_eq!(pf.estimate(), prior);
    }
}
