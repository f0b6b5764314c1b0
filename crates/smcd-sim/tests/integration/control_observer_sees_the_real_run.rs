//! An observer of the control experiment sees the very runs the statistics come from
//! (the watched repetitions' errors average to the reported means bit for bit), every step
//! of them in order, and the adapters' state after each step (SMCD's step report and
//! MMSE mask, Oracle+PF's estimate).

use std::sync::{Arc, Mutex};

use smcd_core::{Activation, FilterConfig, MaskSpec, train};
use smcd_sim::experiments::{ControlExperimentConfig, TraceRecorder, control_experiment};
use smcd_sim::{
    AdaptationConfig, ArmMethod, ArmMethodAdapter, ArmMethodFactory, ControlConfig, ControlStep,
    LearnedAdapter, Models, Observer, OraclePfConfig, Training, Unit, no_progress,
};

const STEPS: usize = 20;
const PARTICLES: usize = 40;

fn factory() -> ArmMethodFactory {
    let m = train::init_mlp(&[2, 24, 24, 2], Activation::Relu, 0.5, MaskSpec::Last, 1).unwrap();
    ArmMethodFactory {
        models: Models {
            multitask: Some(Arc::new(m)),
            ..Default::default()
        },
        adaptation: AdaptationConfig {
            filter: FilterConfig {
                n_particles: PARTICLES,
                seed: 7,
                ..Default::default()
            },
            ..Default::default()
        },
        oracle_pf: OraclePfConfig {
            n_particles: 30,
            seed: 8,
            ..Default::default()
        },
    }
}

fn config(repetitions: usize) -> ControlExperimentConfig {
    ControlExperimentConfig {
        control: ControlConfig {
            n_steps: STEPS,
            ..Default::default()
        },
        repetitions,
        seed: 3,
    }
}

/// Watches every repetition; keeps, per unit, the steps seen and what the adapters showed.
#[derive(Default)]
struct Everything {
    steps: Mutex<Vec<(Unit, usize, f64)>>,
    smcd: Mutex<Vec<(f64, bool, usize)>>,
    pf: Mutex<Vec<(f64, f64)>>,
}

impl Observer<ControlStep, ArmMethodAdapter> for Everything {
    fn watches(&self, _unit: Unit) -> bool {
        true
    }
    fn step(&self, unit: Unit, step: &ControlStep, adapter: &ArmMethodAdapter) {
        self.steps
            .lock()
            .unwrap()
            .push((unit, step.k, step.error_m));
        match adapter {
            ArmMethodAdapter::Learned(a @ LearnedAdapter::Smcd { .. }) => {
                let (filter, last) = a.smcd().unwrap();
                let last = last.expect("a report after every observation");
                self.smcd.lock().unwrap().push((
                    last.ess,
                    filter.steps() == step.k as u64 + 1,
                    filter.mmse_mask().len(),
                ));
            }
            ArmMethodAdapter::OraclePf(pf) => {
                let e = pf.estimate();
                self.pf
                    .lock()
                    .unwrap()
                    .push((e.l2_m - step.link_lengths.l2_m, e.l1_m));
            }
            _ => {}
        }
    }
}

#[test]
fn watched_runs_are_the_runs_of_the_statistics() {
    let factory = factory();
    let methods = ArmMethod::control_methods(&[Training::Multitask]);
    let reps = 3;
    let everything = Everything::default();
    let result =
        control_experiment(&methods, &factory, &config(reps), &no_progress, &everything).unwrap();
    let mut steps = everything.steps.into_inner().unwrap();
    assert_eq!(steps.len(), methods.len() * reps * STEPS);
    // Each unit's steps arrive in order (units may interleave across threads).
    steps.sort_by_key(|(unit, _, _)| *unit);
    for chunk in steps.chunks(STEPS) {
        assert!(
            chunk
                .iter()
                .enumerate()
                .all(|(k, s)| s.1 == k && s.0 == chunk[0].0)
        );
    }
    // The mean over the watched repetitions, summed in repetition order, is the reported
    // mean exactly: the observer saw the runs that made the statistics.
    for (m, stats) in result.methods.iter().enumerate() {
        for k in 0..STEPS {
            let sum: f64 = (0..reps).map(|r| steps[(m * reps + r) * STEPS + k].2).sum();
            assert_eq!(
                sum / reps as f64,
                stats.mean_error_m[k],
                "{} k={k}",
                stats.method
            );
        }
    }
    let smcd = everything.smcd.into_inner().unwrap();
    assert_eq!(smcd.len(), reps * STEPS);
    for (ess, steps_match, mask_len) in smcd {
        assert!((1.0..=PARTICLES as f64 + 1e-9).contains(&ess), "ess {ess}");
        assert!(
            steps_match,
            "the filter took exactly one step per control step"
        );
        assert_eq!(mask_len, 24);
    }
    let pf = everything.pf.into_inner().unwrap();
    assert_eq!(pf.len(), reps * STEPS);
    assert!(pf.iter().all(|(d, l1)| d.is_finite() && *l1 > 0.0));
}

#[test]
fn a_recorded_repetition_matches_a_one_repetition_experiment() {
    let factory = factory();
    let methods = ArmMethod::control_methods(&[Training::Multitask]);
    let recorder = TraceRecorder::new(0);
    let result =
        control_experiment(&methods, &factory, &config(1), &no_progress, &recorder).unwrap();
    let traces = recorder.into_traces();
    assert_eq!(traces.len(), methods.len());
    for (trace, stats) in traces.iter().zip(&result.methods) {
        assert_eq!(trace.method, stats.method);
        assert_eq!(trace.error_m, stats.mean_error_m);
        assert!(stats.std_error_m.iter().all(|&s| s == 0.0));
        assert_eq!(trace.len(), STEPS);
    }
}
