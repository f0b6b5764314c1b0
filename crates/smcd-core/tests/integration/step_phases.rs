//! A step's phases (`SmcdFilter::set_phase_timing`): recorded only while asked for, their
//! sum within the step's time, and recording them changes no result.

use std::time::{Duration, Instant};

use crate::common;

use common::{filter_on, filter_state as state, normals, random_model};
use smcd_core::{Activation, MaskSpec, SmcdFilter, StepPhases};

fn filter(spec: MaskSpec) -> SmcdFilter {
    let model = random_model(4, &[2, 64, 64, 3], spec, 0.5, Activation::Relu);
    filter_on(model, 400, 0.02, 0.3, 9)
}

fn total(p: &StepPhases) -> Duration {
    p.durations().iter().sum()
}

#[test]
fn phases_are_recorded_when_asked_and_change_nothing() {
    // Masks on the last layer (a prefix of two layers, families corrected by their
    // flips) and on both (each particle's own first masked layer).
    for spec in [MaskSpec::Last, MaskSpec::All] {
        let (xs, zs) = (normals(1, 60), normals(2, 90));
        let (mut plain, mut timed) = (filter(spec.clone()), filter(spec.clone()));
        assert_eq!(timed.last_step_phases(), None);
        timed.set_phase_timing(true);
        assert_eq!(timed.last_step_phases(), None, "no step yet");
        for t in 0..30 {
            let (x, z) = (&xs[2 * t..2 * t + 2], &zs[3 * t..3 * t + 3]);
            let a = plain.step(x, z).unwrap();
            let t0 = Instant::now();
            let b = timed.step(x, z).unwrap();
            let wall = t0.elapsed();
            assert_eq!(a, b, "{spec:?} step {t}");
            assert_eq!(state(&plain), state(&timed), "{spec:?} step {t}");
            assert_eq!(plain.last_step_phases(), None);
            let p = timed.last_step_phases().expect("recorded");
            assert!(total(&p) <= wall, "{spec:?} step {t}: {p:?} > {wall:?}");
            assert!(p.transition > Duration::ZERO, "{spec:?} step {t}: {p:?}");
            if spec == MaskSpec::Last {
                assert!(p.prefix > Duration::ZERO, "{spec:?} step {t}: {p:?}");
            }
        }
        timed.set_phase_timing(false);
        assert_eq!(timed.last_step_phases(), None);
        timed.step(&xs[..2], &zs[..3]).unwrap();
        assert_eq!(timed.last_step_phases(), None);
    }
}
