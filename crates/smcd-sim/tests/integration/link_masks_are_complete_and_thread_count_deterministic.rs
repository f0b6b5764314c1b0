//! The two-link A.5 study on tiny networks: one row per (latent width, k) with chance
//! k/(n-1), top-k accuracy non-decreasing in k and 1 at k = n-1, and the result
//! bit-identical on rayon pools of 1, 2 and 8 threads.

use std::sync::Arc;

use smcd_sim::link_masks::{LinkMaskConfig, LinkMaskResult, link_mask_top_k, train_link_model};

fn config() -> LinkMaskConfig {
    let mut c = LinkMaskConfig {
        latent_widths: vec![16, 32],
        n_arms: 30,
        burn_in_steps: 6,
        ks: vec![1, 2, 5, 29],
        ..LinkMaskConfig::default()
    };
    c.data.n_tasks = 6;
    c.data.episodes_per_task = 5;
    c.training.epochs = 2;
    c.filter.n_particles = 150;
    c
}

fn run(threads: usize) -> String {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        let c = config();
        let data = c.training_data().unwrap();
        let models: Vec<_> = c
            .latent_widths
            .iter()
            .map(|&w| Arc::new(train_link_model(&c, &data, w, &mut |_| {}).unwrap().0))
            .collect();
        let result = link_mask_top_k(&models, &c, &|_, _| {}).unwrap();
        serde_json::to_string(&result).unwrap()
    })
}

#[test]
fn every_row_present_and_bit_identical_for_1_2_and_8_threads() {
    let one = run(1);
    let result: LinkMaskResult = serde_json::from_str(&one).unwrap();
    assert_eq!(result.rows.len(), 2 * 4);
    for latent in [16, 32] {
        let mut last = 0.0;
        for k in [1, 2, 5, 29] {
            let r = result.row(latent, k).unwrap();
            assert_eq!(r.chance, k as f64 / 29.0);
            assert!(r.accuracy >= last && r.accuracy <= 1.0, "{r:?}");
            last = r.accuracy;
        }
        assert_eq!(last, 1.0);
    }
    for threads in [2, 8] {
        assert!(
            run(threads) == one,
            "differs between 1 and {threads} threads"
        );
    }
}
