//! With the true kinematics, the resolved-rate PD law drives the arm onto a static target:
//! from random starts the end-effector error ends below 1e-2.

use smcd_sim::experiments::{ControlExperimentConfig, TraceRecorder, control_experiment};
use smcd_sim::{ArmMethod, ArmMethodFactory, ControlConfig, no_progress};

#[test]
fn oracle_error_falls_below_1e_2_on_static_targets() {
    let config = ControlExperimentConfig {
        control: ControlConfig {
            n_steps: 150,
            ..ControlConfig::default().static_target()
        },
        repetitions: 100,
        seed: 11,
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
    let last = *m.mean_error_m.last().unwrap();
    eprintln!(
        "error: start {:.3}, end mean {last:.2e} std {:.2e}",
        m.mean_error_m[0],
        m.std_error_m.last().unwrap()
    );
    assert!(
        m.mean_error_m[0] > 0.5,
        "targets start far away: {}",
        m.mean_error_m[0]
    );
    assert!(last < 1e-2, "mean final error {last}");
    // Every single run (std bounds the spread; the trace shows one run in full).
    assert!(last + 3.0 * m.std_error_m.last().unwrap() < 1e-2);
    let traces = recorder.into_traces();
    let trace = &traces[0];
    assert_eq!((traces.len(), trace.len()), (1, 150));
    assert!(*trace.error_m.last().unwrap() < 1e-2);
    let goal = trace.target_m[0];
    assert!(
        trace.target_m.iter().all(|g| *g == goal),
        "the target does not move"
    );
}
