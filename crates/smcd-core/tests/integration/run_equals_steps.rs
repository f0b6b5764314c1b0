//! `SmcdFilter::run` over T rows is the same as T calls of `step`, bit for bit, from inside
//! and from outside a rayon pool; a run is atomic: a ragged or non-finite sequence is
//! rejected before any step, and a run whose step fails is undone.

use crate::common;

use common::{filter_on, filter_state as state, normals, random_model};
use smcd_core::{
    Activation, Error, FilterConfig, Layer, MaskInit, MaskSpec, MaskedMlp, SmcdFilter,
};

fn filter() -> SmcdFilter {
    let model = random_model(3, &[2, 48, 48, 2], MaskSpec::Last, 0.5, Activation::Relu);
    filter_on(model, 300, 0.02, 0.3, 7)
}

#[test]
fn run_is_repeated_step() {
    let (xs, zs) = (normals(1, 40), normals(2, 40));
    let mut stepped = filter();
    let mut ess = Vec::new();
    for t in 0..20 {
        ess.push(
            stepped
                .step(&xs[2 * t..2 * t + 2], &zs[2 * t..2 * t + 2])
                .unwrap()
                .ess,
        );
    }
    let mut ran = filter();
    let mut seen = Vec::new();
    ran.run(&xs, &zs, |t, r| seen.push((t, r.ess))).unwrap();
    assert_eq!(seen, ess.iter().copied().enumerate().collect::<Vec<_>>());
    assert_eq!(state(&ran), state(&stepped));

    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    let mut in_pool = filter();
    pool.install(|| in_pool.run(&xs, &zs, |_, _| {})).unwrap();
    assert_eq!(state(&in_pool), state(&stepped));
}

#[test]
fn ragged_input_is_a_shape_error() {
    let mut f = filter();
    let before = state(&f);
    let err = f.run(&[0.0; 5], &[0.0; 4], |_, _| {}).unwrap_err();
    assert!(matches!(err, Error::ShapeMismatch { .. }), "{err}");
    let err = f.run(&[0.0; 4], &[0.0; 6], |_, _| {}).unwrap_err();
    assert!(matches!(err, Error::ShapeMismatch { .. }), "{err}");
    assert_eq!(state(&f), before);
}

/// Steps called from plain threads (outside any pool: the caller drives, a pool worker
/// helps) equal steps inside a pool, bit for bit, also with two such callers at once and
/// with pauses long enough for the helping worker to retire between steps.
#[test]
fn steps_from_outside_a_pool_equal_steps_inside() {
    let (xs, zs) = (normals(5, 60), normals(6, 60));
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    let mut inside = filter();
    pool.install(|| {
        for t in 0..30 {
            inside
                .step(&xs[2 * t..2 * t + 2], &zs[2 * t..2 * t + 2])
                .unwrap();
        }
    });
    let want = state(&inside);
    let outside = |pause: bool| {
        let (xs, zs) = (xs.clone(), zs.clone());
        std::thread::spawn(move || {
            let mut f = filter();
            for t in 0..30 {
                if pause && t % 10 == 0 {
                    std::thread::sleep(std::time::Duration::from_millis(5));
                }
                f.step(&xs[2 * t..2 * t + 2], &zs[2 * t..2 * t + 2])
                    .unwrap();
            }
            state(&f)
        })
    };
    let (a, b) = (outside(false), outside(true));
    assert_eq!(a.join().unwrap(), want);
    assert_eq!(b.join().unwrap(), want);
}

/// Everything the filter shows of its state, bit for bit.
#[derive(Debug, PartialEq)]
struct FullState {
    masks: Vec<u64>,
    step_masks: Vec<u64>,
    log_w: Vec<u64>,
    w: Vec<u64>,
    step_w: Vec<u64>,
    step_preds: Vec<u32>,
    mmse: Vec<u32>,
    mixture: Vec<u32>,
    scalars: (u64, u64, u64, usize),
}

fn full_state(f: &SmcdFilter) -> FullState {
    let n = f.n_particles();
    FullState {
        masks: (0..n).flat_map(|p| f.mask_words(p).to_vec()).collect(),
        step_masks: (0..n).flat_map(|p| f.step_mask_words(p).to_vec()).collect(),
        log_w: f.log_weights().iter().map(|v| v.to_bits()).collect(),
        w: f.weights().iter().map(|v| v.to_bits()).collect(),
        step_w: f.step_weights().iter().map(|v| v.to_bits()).collect(),
        step_preds: f.step_predictions().iter().map(|v| v.to_bits()).collect(),
        mmse: f.mmse_mask().iter().map(|v| v.to_bits()).collect(),
        mixture: f.mixture_prediction().iter().map(|v| v.to_bits()).collect(),
        scalars: (
            f.ess().to_bits(),
            f.log_evidence().to_bits(),
            f.steps(),
            f.n_families(),
        ),
    }
}

/// A network whose second layer (before the mask) overflows to infinity at large inputs
/// and stays finite at small ones. At a large input every particle's output is then
/// non-finite, except for a mask with every bit off (which the table path evaluates as
/// zero); with 32 masked units no particle here has one.
fn overflowing_filter() -> SmcdFilter {
    let layers = vec![
        Layer::new(vec![1.0; 64], vec![0.0; 32], 32, 2).unwrap(),
        Layer::new(vec![3.0e38; 1024], vec![0.0; 32], 32, 32).unwrap(),
        Layer::new(vec![1.0e-30; 64], vec![0.0; 2], 2, 32).unwrap(),
    ];
    let model = MaskedMlp::new(layers, Activation::Relu, 0.5, MaskSpec::Last).unwrap();
    let cfg = FilterConfig {
        n_particles: 300,
        flip_prob: 0.05,
        init: MaskInit::AllOnes,
        seed: 3,
        ..Default::default()
    };
    let mut f = SmcdFilter::new(model, cfg).unwrap();
    for t in 0..3 {
        f.step(&[1e-3 * t as f32, 2e-3], &[1.0e6, 0.0]).unwrap();
    }
    f
}

/// A run whose third step fails (every likelihood non-finite) leaves the filter exactly
/// as it was before the run, on every view of its state, and it then steps exactly as a
/// twin that never ran it; on_step saw the two steps that were undone.
#[test]
fn a_run_that_fails_midway_is_undone() {
    let mut f = overflowing_filter();
    let before = full_state(&f);
    let small = [1e-3, 0.0];
    let xs = [small, small, [10.0, 10.0], small].concat();
    let zs = [0.0f32; 8];
    let mut seen = Vec::new();
    let err = f.run(&xs, &zs, |t, _| seen.push(t)).unwrap_err();
    assert!(matches!(err, Error::AllLikelihoodsNonFinite), "{err}");
    assert_eq!(seen, [0, 1]);
    assert_eq!(full_state(&f), before);
    // Twice, so that the second run reuses the first one's saved state.
    assert!(f.run(&xs, &zs, |_, _| {}).is_err());
    assert_eq!(full_state(&f), before);
    let mut twin = overflowing_filter();
    let (a, b) = (
        f.step(&small, &[0.0; 2]).unwrap(),
        twin.step(&small, &[0.0; 2]).unwrap(),
    );
    assert_eq!(a, b);
    assert_eq!(full_state(&f), full_state(&twin));
    // A run that succeeds is kept.
    f.run(&xs[..4], &zs[..4], |_, _| {}).unwrap();
    assert_eq!(f.steps(), twin.steps() + 2);
}

/// A non-finite value anywhere in the sequence is found before the first step.
#[test]
fn a_non_finite_value_is_found_before_the_first_step() {
    let mut f = filter();
    let before = full_state(&f);
    let (mut xs, mut zs) = (normals(1, 40), normals(2, 40));
    zs[37] = f32::NAN;
    let mut calls = 0;
    let err = f.run(&xs, &zs, |_, _| calls += 1).unwrap_err();
    assert!(matches!(err, Error::NonFinite { index: 37, .. }), "{err}");
    zs[37] = 0.0;
    xs[5] = f32::INFINITY;
    let err = f.run(&xs, &zs, |_, _| calls += 1).unwrap_err();
    assert!(matches!(err, Error::NonFinite { index: 5, .. }), "{err}");
    assert_eq!(calls, 0);
    assert_eq!(full_state(&f), before);
}
