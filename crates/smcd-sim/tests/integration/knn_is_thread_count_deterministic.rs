//! The neighbour lists and top-k accuracies are the same on rayon pools of 1, 2 and 8
//! threads (many queries, so the pool really splits them).

use smcd_core::rng::Rng;
use smcd_sim::knn::{Points, nearest_all, top_k_accuracy};

fn run(threads: usize, data: &[f64], reference: &[f64]) -> (Vec<Vec<usize>>, Vec<f64>) {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        let p = Points::new(data, 8).unwrap();
        let r = Points::new(reference, 2).unwrap();
        let all: Vec<usize> = (0..p.len()).collect();
        let near = nearest_all(&p, &all, &all, 5).unwrap();
        let top = top_k_accuracy(&p, &r, &all, &all, &[1, 3, 10]).unwrap();
        (near, top)
    })
}

#[test]
fn same_neighbours_for_1_2_and_8_threads() {
    let mut rng = Rng::from_seed(3);
    let data: Vec<f64> = (0..500 * 8).map(|_| rng.normal()).collect();
    let reference: Vec<f64> = data
        .chunks(8)
        .flat_map(|r| [r[0] + 0.1 * rng.normal(), r[1]])
        .collect();
    let one = run(1, &data, &reference);
    assert!(
        one.1[0] > 0.0 && one.1[0] < 1.0,
        "a non-trivial accuracy: {:?}",
        one.1
    );
    for threads in [2, 8] {
        assert_eq!(run(threads, &data, &reference), one, "{threads} threads");
    }
}
