//! The nearest-neighbour vote equals a brute-force reference: every distance computed,
//! all candidates sorted by (squared distance, index), the first k kept, votes counted,
//! a tie going to the class met first. On random points with many exact ties (small
//! integer coordinates, duplicates), and on the drone protocol's own masks, where the
//! reported accuracies are recomputed from the inferred masks by the reference.

use crate::common;

use smcd_core::rng::Rng;
use smcd_sim::drone::{
    DroneDataset, InterpretConfig, Label, MaskFeatures, OperatorGroup, burn_in_features,
    interpret_features, train_models,
};
use smcd_sim::knn::{Points, nearest, nearest_all, vote};

/// The reference: O(n²) with a full sort.
fn brute_neighbours(
    data: &[f64],
    dim: usize,
    query: usize,
    candidates: &[usize],
    k: usize,
) -> Vec<usize> {
    let mut all: Vec<(f64, usize)> = Vec::new();
    for &c in candidates {
        if c == query {
            continue;
        }
        let mut d = 0.0;
        for j in 0..dim {
            let e = data[query * dim + j] - data[c * dim + j];
            d += e * e;
        }
        all.push((d, c));
    }
    all.sort_by(|a, b| a.0.partial_cmp(&b.0).unwrap().then(a.1.cmp(&b.1)));
    all.into_iter().take(k).map(|(_, c)| c).collect()
}

fn brute_vote(labels: &[u32], neighbours: &[usize]) -> u32 {
    let mut best_label = labels[neighbours[0]];
    let mut best_count = 0;
    for (pos, &n) in neighbours.iter().enumerate() {
        let l = labels[n];
        // Only the first appearance of a class is a contender (ties go to it).
        if neighbours[..pos].iter().any(|&m| labels[m] == l) {
            continue;
        }
        let count = neighbours.iter().filter(|&&m| labels[m] == l).count();
        if count > best_count {
            best_label = l;
            best_count = count;
        }
    }
    best_label
}

#[test]
fn vote_matches_reference_on_points_with_ties() {
    let mut rng = Rng::from_seed(11);
    for trial in 0..40 {
        let n = 5 + rng.below(40) as usize;
        let dim = 1 + rng.below(4) as usize;
        let mut data: Vec<f64> = (0..n * dim).map(|_| rng.below(3) as f64).collect();
        // A few exact duplicates.
        for _ in 0..3 {
            let (a, b) = (rng.below(n as u64) as usize, rng.below(n as u64) as usize);
            for j in 0..dim {
                data[b * dim + j] = data[a * dim + j];
            }
        }
        let labels: Vec<u32> = (0..n).map(|_| rng.below(3) as u32).collect();
        let candidates: Vec<usize> = (0..n).filter(|_| rng.uniform() < 0.8).collect();
        let points = Points::new(&data, dim).unwrap();
        let queries: Vec<usize> = (0..n).collect();
        for k in [1, 2, 3, 5, 8] {
            let all = nearest_all(&points, &queries, &candidates, k).unwrap();
            for &q in &queries {
                let want = brute_neighbours(&data, dim, q, &candidates, k);
                assert_eq!(all[q], want, "trial {trial}, k {k}, query {q}");
                assert_eq!(nearest(&points, q, &candidates, k).unwrap(), want);
                if !want.is_empty() {
                    assert_eq!(vote(&labels, &all[q]).unwrap(), brute_vote(&labels, &want));
                }
            }
        }
    }
}

/// Per (ratio, group, label): accuracy of the reference vote on masks, last states and
/// mean states, over the group's test trajectories with every other trajectory a
/// candidate.
fn brute_accuracies(
    features: &MaskFeatures,
    data: &DroneDataset,
    k: usize,
) -> Vec<(f64, OperatorGroup, Label, [f64; 3])> {
    let n = data.trajectories().len();
    let everyone: Vec<usize> = (0..n).collect();
    let mut out = Vec::new();
    for (r, &ratio) in features.burn_in_ratios.iter().enumerate() {
        let f = &features.features[r];
        let flat = |get: &dyn Fn(usize) -> Vec<f32>| -> Vec<f64> {
            (0..n)
                .flat_map(|i| get(i).into_iter().map(f64::from))
                .collect()
        };
        let spaces = [
            (flat(&|i| f[i].mask.clone()), features.mask_dim),
            (flat(&|i| f[i].last_state.clone()), 16),
            (flat(&|i| f[i].mean_state.clone()), 16),
        ];
        for group in OperatorGroup::ALL {
            let queries = data.indices(group.split());
            for label in Label::ALL {
                let labels: Vec<u32> = (0..n)
                    .map(|i| label.code(&data.trajectories()[i], f[i].phase))
                    .collect();
                let mut acc = [0.0; 3];
                for (s, (space, dim)) in spaces.iter().enumerate() {
                    let hits = queries
                        .iter()
                        .filter(|&&q| {
                            let nb = brute_neighbours(space, *dim, q, &everyone, k);
                            brute_vote(&labels, &nb) == labels[q]
                        })
                        .count();
                    acc[s] = hits as f64 / queries.len() as f64;
                }
                out.push((ratio, group, label, acc));
            }
        }
    }
    out
}

#[test]
fn nearest_mask_vote_matches_reference_on_inferred_masks() {
    let study = common::tiny_drone_study();
    let data = DroneDataset::generate(&study.dataset, &|_, _| {}).unwrap();
    let (models, _) = train_models(&data, &study.models, &mut |_, _| {}).unwrap();
    let filter = study.selection.base.filter.clone();
    for k in [1, 3, 4] {
        let config = InterpretConfig {
            k,
            ..study.interpret.clone()
        };
        let features = burn_in_features(
            &models.multitask,
            &models.scaling,
            &filter,
            &data,
            &config,
            &|_, _| {},
        )
        .unwrap();
        // The masks are real filter output, not the prior: they differ between trajectories.
        assert_ne!(features.features[0][0].mask, features.features[0][1].mask);
        let result = interpret_features(&features, &data, &config).unwrap();
        let want = brute_accuracies(&features, &data, k);
        assert_eq!(result.rows.len(), want.len());
        for (ratio, group, label, acc) in want {
            let row = result.row(label, group, ratio).unwrap();
            assert_eq!(
                [row.accuracy, row.state_baseline, row.mean_state_baseline],
                acc,
                "k {k}, {} {} at {ratio}",
                label.name(),
                group.name()
            );
        }
    }
}
