//! Top-k retrieval equals a brute-force reference: for each query, the nearest other
//! candidate in the reference space (all distances, sorted by (distance, index)), and
//! whether it lies among the first k of the search space's fully sorted list. On random
//! points with ties, and on the two-link arm's inferred masks and link lengths.

use crate::common;

use std::sync::Arc;

use smcd_core::rng::Rng;
use smcd_sim::knn::{Points, top_k_accuracy};
use smcd_sim::link_masks::{LinkMaskConfig, link_mask_top_k, link_masks};

fn sorted_others(data: &[f64], dim: usize, q: usize, candidates: &[usize]) -> Vec<usize> {
    let mut all: Vec<(f64, usize)> = candidates
        .iter()
        .filter(|&&c| c != q)
        .map(|&c| {
            let d: f64 = (0..dim)
                .map(|j| (data[q * dim + j] - data[c * dim + j]).powi(2))
                .sum();
            (d, c)
        })
        .collect();
    all.sort_by(|a, b| a.0.partial_cmp(&b.0).unwrap().then(a.1.cmp(&b.1)));
    all.into_iter().map(|(_, c)| c).collect()
}

fn brute_top_k(
    search: (&[f64], usize),
    reference: (&[f64], usize),
    queries: &[usize],
    candidates: &[usize],
    ks: &[usize],
) -> Vec<f64> {
    ks.iter()
        .map(|&k| {
            let hits = queries
                .iter()
                .filter(|&&q| {
                    let target = sorted_others(reference.0, reference.1, q, candidates)[0];
                    sorted_others(search.0, search.1, q, candidates)
                        .iter()
                        .take(k)
                        .any(|&c| c == target)
                })
                .count();
            hits as f64 / queries.len() as f64
        })
        .collect()
}

#[test]
fn top_k_matches_reference_on_points_with_ties() {
    let mut rng = Rng::from_seed(7);
    for trial in 0..30 {
        let n = 4 + rng.below(30) as usize;
        let (ds, dr) = (1 + rng.below(5) as usize, 1 + rng.below(3) as usize);
        let search: Vec<f64> = (0..n * ds).map(|_| rng.below(3) as f64).collect();
        let reference: Vec<f64> = (0..n * dr).map(|_| rng.below(4) as f64).collect();
        let candidates: Vec<usize> = (0..n).collect();
        let queries: Vec<usize> = (0..n).filter(|_| rng.uniform() < 0.7).collect();
        if queries.is_empty() {
            continue;
        }
        let ks = [1, 2, 3, 5, n];
        let got = top_k_accuracy(
            &Points::new(&search, ds).unwrap(),
            &Points::new(&reference, dr).unwrap(),
            &queries,
            &candidates,
            &ks,
        )
        .unwrap();
        let want = brute_top_k((&search, ds), (&reference, dr), &queries, &candidates, &ks);
        assert_eq!(got, want, "trial {trial}");
        assert_eq!(*got.last().unwrap(), 1.0, "k = n finds every neighbour");
    }
}

#[test]
fn link_mask_top_k_matches_reference_on_inferred_masks() {
    let config = LinkMaskConfig {
        n_arms: 24,
        burn_in_steps: 8,
        ks: vec![1, 2, 4, 7],
        filter: smcd_core::FilterConfig {
            n_particles: 64,
            ..LinkMaskConfig::default().filter
        },
        ..LinkMaskConfig::default()
    };
    let model = Arc::new(common::trained_model(32, 8, 10, 2, Default::default(), 3));
    let (masks, links) = link_masks(&model, &config, &|_, _| {}).unwrap();
    let masks: Vec<f64> = masks.iter().map(|&m| f64::from(m)).collect();
    assert_ne!(masks[..32], masks[32..64], "masks differ between arms");
    let arms: Vec<usize> = (0..24).collect();
    let want = brute_top_k((&masks, 32), (&links, 2), &arms, &arms, &config.ks);
    let result = link_mask_top_k(&[model], &config, &|_, _| {}).unwrap();
    assert_eq!(
        result.rows.iter().map(|r| r.accuracy).collect::<Vec<_>>(),
        want
    );
    for r in &result.rows {
        assert_eq!(r.latent, 32);
        assert_eq!(r.chance, r.k as f64 / 23.0);
    }
}
