//! `SmcdFilter::run` over T rows is the same as T calls of `step`, bit for bit, from inside
//! and from outside a rayon pool; a ragged input is a shape error and changes nothing.

mod common;

use common::{normals, random_model};
use smcd_core::{Activation, Error, FilterConfig, MaskSpec, SmcdFilter};

fn filter() -> SmcdFilter {
    let model = random_model(3, &[2, 48, 48, 2], MaskSpec::Last, 0.5, Activation::Relu);
    let cfg = FilterConfig {
        n_particles: 300,
        flip_prob: 0.02,
        sigma_obs: 0.3.into(),
        seed: 7,
        ..Default::default()
    };
    SmcdFilter::new(model, cfg).unwrap()
}

fn state(f: &SmcdFilter) -> (Vec<u64>, Vec<u64>, Vec<u32>) {
    (
        (0..f.n_particles())
            .flat_map(|p| f.mask_words(p).to_vec())
            .collect(),
        f.log_weights().iter().map(|v| v.to_bits()).collect(),
        f.mmse_mask().iter().map(|v| v.to_bits()).collect(),
    )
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
