//! The filter's bf16 precision (`FilterConfig::precision = Bf16`): over steps with
//! resampling (shared ancestors, flip corrections) every particle's prediction at the step
//! input is the naive f64 forward of its mask within bf16's rounding (the layers after
//! the first masked layer's product take bf16 inputs and weights, f32 sums); the results
//! are bit-identical on pools of 1, 2 and 8 threads; a network bf16 does not run is an
//! exact error. Skipped (with a note) on a CPU without AVX-512 BF16.

use crate::common;

use common::{naive_forward, normals, random_model, rel_err};
use smcd_core::plan::Precision;
use smcd_core::{Activation, FilterConfig, MaskSpec, SmcdFilter};

fn config(n: usize, q: f64, seed: u64) -> FilterConfig {
    FilterConfig {
        n_particles: n,
        flip_prob: q,
        sigma_obs: 0.5.into(),
        seed,
        precision: Precision::Bf16,
        ..Default::default()
    }
}

/// Largest relative error (max |error| / max |prediction|) over 10 steps, and whether
/// some step corrected families' bases from their relatives' (evaluating fewer than
/// there were families).
fn check(widths: &[usize], spec: MaskSpec, q: f64, n: usize, seed: u64) -> (f64, bool) {
    let model = random_model(seed, widths, spec.clone(), 0.5, Activation::Relu);
    let d = model.mask_dim();
    let n_out = model.n_out();
    let mut f = SmcdFilter::new(model.clone(), config(n, q, seed)).unwrap();
    let (mut worst, mut related) = (0.0f64, false);
    for t in 0..10 {
        let x = normals(seed * 100 + t, model.n_in());
        let z = normals(seed * 200 + t, n_out);
        let families = f.n_families();
        f.step(&x, &z).unwrap();
        related |= f.evaluated_family_bases().is_some_and(|b| b < families);
        let x64: Vec<f64> = x.iter().map(|&v| f64::from(v)).collect();
        let mut want = Vec::with_capacity(n * n_out);
        for p in 0..n {
            let words = f.step_mask_words(p);
            let m: Vec<f64> = (0..d)
                .map(|i| ((words[i / 64] >> (i % 64)) & 1) as f64)
                .collect();
            want.extend(naive_forward(&model, &x64, Some(&m)));
        }
        worst = worst.max(rel_err(f.step_predictions(), &want));
    }
    (worst, related)
}

#[test]
fn bf16_particles_match_naive_within_rounding() {
    if !Precision::bf16_available() {
        eprintln!("skipped: this CPU has no AVX-512 BF16");
        return;
    }
    // Every hidden layer masked (the wide workload's layout), the last only, a mask in the
    // middle only, and the first only (the later layers unmasked); shared ancestors and
    // fresh masks. The last column: whether related families' bases are corrected from
    // one another's (where the base is a product of more than 64 rows and ancestors are
    // shared).
    let cases: [(&[usize], MaskSpec, f64, usize, bool); 6] = [
        (&[49, 96, 96, 96, 41], MaskSpec::All, 0.01, 300, true),
        // The first mask feeding the output: the output itself is the bf16 product (of
        // 41 rows, cheaper than correcting the families from one another).
        (&[49, 96, 96, 96, 41], MaskSpec::Last, 0.01, 300, false),
        // Two outputs: masked sums, not a product.
        (&[2, 200, 200, 2], MaskSpec::Last, 0.01, 600, false),
        (&[49, 96, 96, 96, 41], MaskSpec::All, 0.3, 200, false),
        (
            &[5, 64, 80, 70, 7],
            MaskSpec::Layers(vec![1]),
            0.02,
            257,
            true,
        ),
        (&[5, 64, 80, 3], MaskSpec::Layers(vec![0]), 0.02, 130, true),
    ];
    for (i, (widths, spec, q, n, relates)) in cases.into_iter().enumerate() {
        let (e, related) = check(widths, spec.clone(), q, n, 10 + i as u64);
        assert_eq!(related, relates, "{widths:?} {spec:?} q={q}");
        eprintln!("{widths:?} {spec:?} q={q}: relative error {e:.2e}");
        // bf16 keeps 8 significant bits: each layer's inputs and weights are rounded by
        // at most 2^-9 relative, so a few layers' errors stay well under 1.5 % (0.4–0.6 % measured), and an
        // error in the masks or the layout would be of the predictions' own size.
        assert!(
            e <= 0.015,
            "{widths:?} {spec:?} q={q}: relative error {e:e}"
        );
        assert!(e > 0.0, "{widths:?}: bf16 left no trace of rounding");
    }
}

#[test]
fn bf16_steps_bit_identical_for_1_2_and_8_threads() {
    if !Precision::bf16_available() {
        eprintln!("skipped: this CPU has no AVX-512 BF16");
        return;
    }
    let model = random_model(
        7,
        &[49, 128, 128, 128, 41],
        MaskSpec::All,
        0.5,
        Activation::Relu,
    );
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let mut f = SmcdFilter::new(model.clone(), config(700, 0.01, 3)).unwrap();
            let mut trace = Vec::new();
            for t in 0..8 {
                let x = normals(500 + t, 49);
                let z = normals(600 + t, 41);
                f.step(&x, &z).unwrap();
                trace.extend(f.step_predictions().iter().map(|v| v.to_bits()));
                trace.extend(f.log_weights().iter().map(|v| v.to_bits() as u32));
            }
            trace
        })
    };
    let one = run(1);
    assert_eq!(one, run(2));
    assert_eq!(one, run(8));
}

#[test]
fn bf16_needs_a_relu_network() {
    if !Precision::bf16_available() {
        eprintln!("skipped: this CPU has no AVX-512 BF16");
        return;
    }
    let model = random_model(1, &[3, 16, 16, 2], MaskSpec::All, 0.5, Activation::Tanh);
    let err = SmcdFilter::new(model, config(10, 0.01, 0)).unwrap_err();
    assert_eq!(
        err.to_string(),
        "invalid argument precision: bf16 runs ReLU networks, not Tanh"
    );
}
