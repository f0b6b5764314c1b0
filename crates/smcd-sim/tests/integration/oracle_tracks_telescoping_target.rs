//! In the paper's control task (moving target, telescoping second link) the Oracle
//! converges onto the target and then tracks it: the error falls far below its start and
//! stays bounded, and the recorded trace is consistent with the kinematics.

use smcd_sim::experiments::{ControlExperimentConfig, TraceRecorder, control_experiment};
use smcd_sim::{ArmMethod, ArmMethodFactory, LinkLengths, no_progress};

#[test]
fn oracle_tracks_the_moving_target() {
    let config = ControlExperimentConfig {
        repetitions: 100,
        seed: 5,
        ..Default::default()
    };
    let recorder = TraceRecorder::new(0);
    let result = control_experiment(
        &[ArmMethod::Oracle],
        &ArmMethodFactory::default(),
        &config,
        &no_progress,
        &recorder,
    )
    .unwrap();
    let m = result.method("Oracle").unwrap();
    let e = &m.mean_error_m;
    assert_eq!(e.len(), 101);
    let tail = e[50..].iter().sum::<f64>() / e[50..].len() as f64;
    eprintln!("error: start {:.3}, mean over k >= 50 {tail:.3}", e[0]);
    assert!(e[0] > 1.0, "start error {}", e[0]);
    assert!(
        tail < 0.25 * e[0],
        "tracking error {tail} vs start {}",
        e[0]
    );
    assert!(
        e[50..].iter().all(|&v| v < 0.4),
        "tracking stays bounded: {e:?}"
    );

    let traces = recorder.into_traces();
    let trace = &traces[0];
    assert_eq!((traces.len(), trace.method.as_str()), (1, "Oracle"));
    // The second link telescopes as 1 + 0.25 sin(πk/20); the first stays at 1.
    for (k, l) in trace.link_lengths.iter().enumerate() {
        let want = 1.0 + 0.25 * (std::f64::consts::PI * k as f64 / 20.0).sin();
        assert!((l.l1_m - 1.0).abs() < 1e-15 && (l.l2_m - want).abs() < 1e-12);
    }
    // Recorded errors and end effectors agree with the kinematics; the oracle predicts
    // the true end effector.
    for k in 0..trace.error_m.len() {
        let x = LinkLengths::end_effector(&trace.link_lengths[k], trace.joint_angles_rad[k]);
        assert_eq!(x, trace.end_effector_true_m[k]);
        let g = trace.target_m[k];
        assert!(((x[0] - g[0]).hypot(x[1] - g[1]) - trace.error_m[k]).abs() < 1e-12);
        let p = trace.end_effector_pred_m[k];
        assert!((p[0] - x[0]).abs() < 1e-5 && (p[1] - x[1]).abs() < 1e-5);
    }
    // The target moves on its circle at 0.5 rad/s.
    let (g0, g1) = (trace.target_m[0], trace.target_m[1]);
    let step = (g1[1].atan2(g1[0]) - g0[1].atan2(g0[0])).rem_euclid(std::f64::consts::TAU);
    assert!((step - 0.5 * 0.05).abs() < 1e-12);
    assert!((g0[0].hypot(g0[1]) - trace.start.radius_m).abs() < 1e-12);
}
