//! With the true kinematics, the resolved-rate PD law drives the arm onto a static target:
//! from random starts the end-effector error ends below 1e-2.

use smcd_sim::ControlConfig;
use smcd_sim::experiments::{ControlExperimentConfig, Method, control_experiment, no_progress};

#[test]
fn oracle_error_falls_below_1e_2_on_static_targets() {
    let config = ControlExperimentConfig {
        control: ControlConfig {
            n_steps: 150,
            ..ControlConfig::default().static_target()
        },
        repetitions: 100,
        seed: 11,
        record_trace: true,
    };
    let result = control_experiment(&[Method::oracle("Oracle")], &config, &no_progress).unwrap();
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
    let trace = m.trace.as_ref().unwrap();
    assert!(*trace.error_m.last().unwrap() < 1e-2);
    let goal = trace.target_m[0];
    assert!(
        trace.target_m.iter().all(|g| *g == goal),
        "the target does not move"
    );
}
