//! lookahead_grid and control_experiment give bit-identical results on rayon pools of 1
//! and 2 threads, for every standard method (SMCD, GD, None, Oracle, Oracle+PF), with and
//! without an observer watching.

use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};

use smcd_core::{Activation, FilterConfig, MaskSpec, MultiTaskConfig, train};
use smcd_sim::experiments::{
    ControlExperimentConfig, LookaheadConfig, TraceRecorder, control_experiment, lookahead_grid,
};
use smcd_sim::{
    AdaptationConfig, ArmMethod, ArmMethodFactory, BabblingConfig, ControlConfig, Models,
    NoObserver, Training, babbling_dataset,
};

fn factory() -> ArmMethodFactory {
    let data = babbling_dataset(&BabblingConfig {
        n_tasks: 6,
        episodes_per_task: 5,
        ..Default::default()
    })
    .unwrap();
    let mut m = train::init_mlp(&[2, 48, 48, 2], Activation::Relu, 0.5, MaskSpec::Last, 1).unwrap();
    let cfg = MultiTaskConfig {
        epochs: 2,
        lr: 1e-3,
        ..Default::default()
    };
    train::train_multitask(&mut m, &data, &cfg, &mut |_| {}).unwrap();
    let r = train::init_mlp(&[2, 48, 48, 2], Activation::Relu, 0.5, MaskSpec::Last, 2).unwrap();
    ArmMethodFactory {
        models: Models::new(Arc::new(m), Arc::new(r)),
        adaptation: AdaptationConfig {
            // More particles than the filter's chunk, so the filter itself splits work too.
            filter: FilterConfig {
                n_particles: 300,
                seed: 3,
                ..Default::default()
            },
            ..Default::default()
        },
        ..Default::default()
    }
}

/// Both results as JSON (serde_json writes f64 round-trip exactly), the progress count and
/// (when `watch`) the traces of repetition 1.
fn run(threads: usize, watch: bool) -> (String, String, usize, String) {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        let factory = factory();
        let calls = AtomicUsize::new(0);
        let progress = |_: usize, _: usize| {
            calls.fetch_add(1, Ordering::Relaxed);
        };
        let look = lookahead_grid(
            &ArmMethod::lookahead_methods(&Training::ALL),
            &factory,
            &LookaheadConfig {
                n_tasks: 5,
                burn_in_steps: vec![0, 3, 8],
                lookahead_steps: vec![1, 4],
                seed: 4,
                ..Default::default()
            },
            &progress,
        )
        .unwrap();
        let recorder = TraceRecorder::new(1);
        let control = control_experiment(
            &ArmMethod::control_methods(&Training::ALL),
            &factory,
            &ControlExperimentConfig {
                control: ControlConfig {
                    n_steps: 25,
                    ..Default::default()
                },
                repetitions: 4,
                seed: 5,
            },
            &progress,
            if watch { &recorder } else { &NoObserver },
        )
        .unwrap();
        assert!(
            look.cells
                .iter()
                .all(|c| c.mse.is_finite() && c.mse_std.is_finite())
        );
        assert!(
            control
                .methods
                .iter()
                .all(|m| m.mean_error_m.iter().all(|v| v.is_finite()))
        );
        (
            serde_json::to_string(&look).unwrap(),
            serde_json::to_string(&control).unwrap(),
            calls.load(Ordering::Relaxed),
            serde_json::to_string(&recorder.into_traces()).unwrap(),
        )
    })
}

#[test]
fn bit_identical_on_1_and_2_threads() {
    let (look1, ctl1, calls1, traces1) = run(1, true);
    let (look2, ctl2, calls2, traces2) = run(2, true);
    assert_eq!(calls1, 6 * 5 + 8 * 4, "one progress call per unit");
    assert_eq!(calls1, calls2);
    assert_eq!(
        look1, look2,
        "lookahead_grid differs between 1 and 2 threads"
    );
    assert_eq!(
        ctl1, ctl2,
        "control_experiment differs between 1 and 2 threads"
    );
    assert_eq!(traces1, traces2, "the observed runs differ");
    // Watching changes nothing.
    let (_, ctl_unwatched, _, none) = run(2, false);
    assert_eq!(ctl1, ctl_unwatched);
    assert_eq!(none, "[]");
    // And the methods really differ from one another (the comparison is not vacuous).
    let v: serde_json::Value = serde_json::from_str(&ctl1).unwrap();
    let means: Vec<&serde_json::Value> = v["methods"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| &m["mean_error_m"])
        .collect();
    assert_ne!(means[0], means[4], "Oracle vs M+SMCD");
    assert_ne!(means[2], means[4], "M+None vs M+SMCD");
}
