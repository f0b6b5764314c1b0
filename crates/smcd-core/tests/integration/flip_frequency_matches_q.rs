//! Geometric-skip bit flips: the empirical flip frequency matches q within binomial
//! tolerance, per-particle flip counts have the binomial variance, flips are spread over
//! all positions, and no bit beyond the mask dimension is ever touched.

use crate::common;

use common::random_model;
use smcd_core::{Activation, FilterConfig, MaskSpec, SmcdFilter};

fn flipped_bits(q: f64, n: usize, seed: u64) -> (Vec<u8>, usize, SmcdFilter) {
    let model = random_model(3, &[2, 101, 2], MaskSpec::Last, 0.5, Activation::Relu);
    let d = model.mask_dim();
    let cfg = FilterConfig {
        n_particles: n,
        flip_prob: q,
        ess_threshold: 0.0,
        seed,
        ..Default::default()
    };
    let mut f = SmcdFilter::new(model, cfg).unwrap();
    f.set_masks(&vec![0u8; n * d]).unwrap();
    f.step(&[0.1, 0.2], &[0.0, 0.0]).unwrap();
    let mut bits = vec![0u8; n * d];
    f.masks_to_bytes(&mut bits).unwrap();
    (bits, d, f)
}

#[test]
fn flip_frequency_within_binomial_tolerance() {
    for (q, seed) in [(0.001, 1), (0.01, 2), (0.5, 3)] {
        let n = 4000;
        let (bits, d, f) = flipped_bits(q, n, seed);
        let total = (n * d) as f64;
        let flips = bits.iter().filter(|&&b| b == 1).count() as f64;
        let sd = (total * q * (1.0 - q)).sqrt();
        assert!(
            (flips - total * q).abs() <= 5.0 * sd,
            "q={q}: {flips} flips of {total} (expected {})",
            total * q
        );
        // First and second half of the positions are flipped equally often.
        let half = d / 2;
        let first: f64 = (0..n)
            .map(|p| {
                bits[p * d..p * d + half]
                    .iter()
                    .map(|&b| f64::from(b))
                    .sum::<f64>()
            })
            .sum();
        let t1 = (n * half) as f64;
        let sd1 = (t1 * q * (1.0 - q)).sqrt();
        assert!(
            (first - t1 * q).abs() <= 5.0 * sd1,
            "q={q}: first half {first}, expected {}",
            t1 * q
        );
        // Per-particle counts: binomial(d, q) variance.
        let counts: Vec<f64> = (0..n)
            .map(|p| bits[p * d..(p + 1) * d].iter().map(|&b| f64::from(b)).sum())
            .collect();
        let mean = counts.iter().sum::<f64>() / n as f64;
        let var = counts.iter().map(|c| (c - mean) * (c - mean)).sum::<f64>() / (n - 1) as f64;
        let theory = d as f64 * q * (1.0 - q);
        assert!(
            (var / theory - 1.0).abs() < 0.15,
            "q={q}: per-particle variance {var} vs {theory}"
        );
        // Bits past d in the last word stay clear.
        for p in 0..n {
            let last = *f.mask_words(p).last().unwrap();
            assert_eq!(last >> (d % 64), 0, "particle {p} has bits beyond d");
        }
    }
}

#[test]
fn extreme_flip_probabilities() {
    let (bits, _, _) = flipped_bits(0.0, 100, 1);
    assert!(bits.iter().all(|&b| b == 0));
    let (bits, _, _) = flipped_bits(1.0, 100, 1);
    assert!(bits.iter().all(|&b| b == 1));
}
