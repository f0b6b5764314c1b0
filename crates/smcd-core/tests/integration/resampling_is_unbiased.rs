//! Every resampling scheme gives particle i on average N·w_i offspring (tolerance from the
//! multinomial variance, the largest of the four), and systematic and residual offspring
//! counts respect their deterministic bounds.

use smcd_core::resample::{Resampling, resample};
use smcd_core::rng::Rng;

fn weights(n: usize, seed: u64) -> Vec<f64> {
    let mut rng = Rng::from_seed(seed);
    // Uneven weights: some tiny, some large.
    let raw: Vec<f64> = (0..n).map(|_| rng.exponential().powi(3)).collect();
    let s: f64 = raw.iter().sum();
    raw.iter().map(|w| w / s).collect()
}

fn counts(ancestors: &[usize], n: usize) -> Vec<usize> {
    let mut c = vec![0; n];
    for &a in ancestors {
        c[a] += 1;
    }
    c
}

#[test]
fn mean_offspring_is_n_times_weight() {
    let n = 50;
    let runs = 20_000;
    let w = weights(n, 1);
    for scheme in [
        Resampling::Systematic,
        Resampling::Stratified,
        Resampling::Multinomial,
        Resampling::Residual,
    ] {
        let mut total = vec![0.0f64; n];
        let mut anc = vec![0; n];
        for r in 0..runs {
            let mut rng = Rng::from_seed(1000 + r);
            resample(scheme, &w, &mut rng, &mut anc);
            for (t, c) in total.iter_mut().zip(counts(&anc, n)) {
                *t += c as f64;
            }
        }
        for i in 0..n {
            let mean = total[i] / runs as f64;
            let expected = n as f64 * w[i];
            // Multinomial variance N w (1 - w) bounds the others; 5 standard errors, plus
            // a floor for the bounded schemes whose variance can be up to 1/4.
            let var = (n as f64 * w[i] * (1.0 - w[i])).max(0.25);
            let tol = 5.0 * (var / runs as f64).sqrt();
            assert!(
                (mean - expected).abs() <= tol,
                "{scheme:?} particle {i}: mean {mean} vs N·w = {expected} (tol {tol})"
            );
        }
    }
}

#[test]
fn systematic_counts_are_floor_or_ceil() {
    for seed in 0..500 {
        let n = 37;
        let w = weights(n, seed);
        let mut anc = vec![0; n];
        resample(
            Resampling::Systematic,
            &w,
            &mut Rng::from_seed(seed),
            &mut anc,
        );
        for (i, c) in counts(&anc, n).into_iter().enumerate() {
            let nw = n as f64 * w[i];
            // A rounding margin for N·w within 1e-9 of an integer.
            assert!(
                c as f64 >= (nw - 1e-9).floor() && c as f64 <= (nw + 1e-9).ceil(),
                "seed {seed} particle {i}: {c} offspring, N·w = {nw}"
            );
        }
    }
}

#[test]
fn residual_keeps_the_deterministic_part() {
    for seed in 0..500 {
        let n = 41;
        let w = weights(n, seed + 7);
        let mut anc = vec![0; n];
        resample(
            Resampling::Residual,
            &w,
            &mut Rng::from_seed(seed),
            &mut anc,
        );
        let c = counts(&anc, n);
        let floors: Vec<usize> = w
            .iter()
            .map(|wi| (n as f64 * wi).floor() as usize)
            .collect();
        let rest = n - floors.iter().sum::<usize>();
        for i in 0..n {
            assert!(
                c[i] >= floors[i],
                "seed {seed} particle {i}: {} < floor {}",
                c[i],
                floors[i]
            );
            assert!(c[i] <= floors[i] + rest);
        }
    }
}

#[test]
fn multinomial_count_variance_matches_theory() {
    // Var(count_i) = N w_i (1 - w_i) for multinomial; systematic is far below it.
    let n = 20;
    let w = weights(n, 3);
    let runs = 20_000;
    let i = (0..n).max_by(|&a, &b| w[a].total_cmp(&w[b])).unwrap();
    let mut anc = vec![0; n];
    for (scheme, lo, hi) in [
        (Resampling::Multinomial, 0.9, 1.1),
        (Resampling::Systematic, 0.0, 0.3),
    ] {
        let (mut s, mut s2) = (0.0, 0.0);
        for r in 0..runs {
            resample(scheme, &w, &mut Rng::from_seed(r), &mut anc);
            let c = anc.iter().filter(|&&a| a == i).count() as f64;
            s += c;
            s2 += c * c;
        }
        let mean = s / runs as f64;
        let var = s2 / runs as f64 - mean * mean;
        let theory = n as f64 * w[i] * (1.0 - w[i]);
        let ratio = var / theory;
        assert!(
            ratio >= lo && ratio <= hi,
            "{scheme:?}: variance ratio {ratio}"
        );
    }
}
