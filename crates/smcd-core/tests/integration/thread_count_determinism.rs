//! 50 steps give bit-identical particles, weights and estimates on rayon pools of 1, 2
//! and 8 threads, for both mask layouts and every resampling scheme, and on a wide network
//! (49 → 3 hidden → 41, the quadruped model's shape) whose weights stay spread.

use crate::common;

use common::{normals, random_model};
use smcd_core::{Activation, FilterConfig, MaskSpec, PredictMode, Resampling, SmcdFilter};

#[derive(PartialEq, Debug)]
struct Snapshot {
    masks: Vec<u64>,
    log_w: Vec<u64>,
    mmse: Vec<u32>,
    mixture: Vec<u32>,
    evidence: u64,
    ess: u64,
    predict: Vec<u32>,
}

fn run(threads: usize, spec: MaskSpec, resampling: Resampling, ess_threshold: f64) -> Snapshot {
    run_on(
        threads,
        &[2, 96, 96, 2],
        0.3,
        spec,
        resampling,
        ess_threshold,
    )
}

fn run_on(
    threads: usize,
    widths: &[usize],
    sigma: f64,
    spec: MaskSpec,
    resampling: Resampling,
    ess_threshold: f64,
) -> Snapshot {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        let model = random_model(5, widths, spec, 0.5, Activation::Relu);
        let (n_in, n_out) = (model.n_in(), model.n_out());
        let cfg = FilterConfig {
            n_particles: 700,
            flip_prob: 0.02,
            sigma_obs: sigma.into(),
            resampling,
            ess_threshold,
            seed: 42,
            ..Default::default()
        };
        let mut f = SmcdFilter::new(model, cfg).unwrap();
        let xs = normals(1, 50 * n_in);
        let zs = normals(2, 50 * n_out);
        for t in 0..50 {
            f.step(
                &xs[n_in * t..n_in * (t + 1)],
                &zs[n_out * t..n_out * (t + 1)],
            )
            .unwrap();
        }
        let masks = (0..f.n_particles())
            .flat_map(|p| f.mask_words(p).to_vec())
            .collect();
        let predict = f.predict(&xs[..n_in], PredictMode::Mixture).unwrap();
        Snapshot {
            masks,
            log_w: f.log_weights().iter().map(|v| v.to_bits()).collect(),
            mmse: f.mmse_mask().iter().map(|v| v.to_bits()).collect(),
            mixture: f.mixture_prediction().iter().map(|v| v.to_bits()).collect(),
            evidence: f.log_evidence().to_bits(),
            ess: f.ess().to_bits(),
            predict: predict.iter().map(|v| v.to_bits()).collect(),
        }
    })
}

#[test]
fn bit_identical_on_1_2_and_8_threads() {
    for (spec, resampling, tau) in [
        (MaskSpec::Last, Resampling::Systematic, 1.0),
        (MaskSpec::All, Resampling::Systematic, 1.0),
        (MaskSpec::All, Resampling::Residual, 0.5),
        (MaskSpec::Last, Resampling::Multinomial, 0.5),
        (MaskSpec::All, Resampling::Stratified, 1.0),
    ] {
        let one = run(1, spec.clone(), resampling, tau);
        for threads in [2, 8] {
            let other = run(threads, spec.clone(), resampling, tau);
            assert!(
                one == other,
                "{spec:?} {resampling:?}: 1 thread and {threads} threads differ"
            );
        }
    }
}

/// The wide shape with spread weights (σ large beside the predictions' spread, so many
/// ancestors survive each resampling): both layouts, 1, 2 and 8 threads.
#[test]
fn wide_network_with_spread_weights_bit_identical() {
    for spec in [MaskSpec::Last, MaskSpec::All] {
        let one = run_on(
            1,
            &[49, 64, 64, 64, 41],
            4.0,
            spec.clone(),
            Resampling::Systematic,
            0.5,
        );
        let ess = f64::from_bits(one.ess);
        assert!(
            ess > 70.0,
            "wide {spec:?}: the weights did not stay spread (ESS {ess})"
        );
        for threads in [2, 8] {
            let other = run_on(
                threads,
                &[49, 64, 64, 64, 41],
                4.0,
                spec.clone(),
                Resampling::Systematic,
                0.5,
            );
            assert!(
                one == other,
                "wide {spec:?}: 1 thread and {threads} threads differ"
            );
        }
    }
}

/// Hidden layers wider than a block of rows (300 = 128 + 128 + 44), so that the families'
/// bases are evaluated and corrected block by block, with spread weights (families many
/// and related): 1, 2 and 8 threads.
#[test]
fn blocks_of_rows_bit_identical() {
    let one = run_on(
        1,
        &[2, 160, 300, 3],
        1.0,
        MaskSpec::All,
        Resampling::Systematic,
        1.0,
    );
    let ess = f64::from_bits(one.ess);
    assert!(ess > 20.0, "the weights did not stay spread (ESS {ess})");
    for threads in [2, 8] {
        let other = run_on(
            threads,
            &[2, 160, 300, 3],
            1.0,
            MaskSpec::All,
            Resampling::Systematic,
            1.0,
        );
        assert!(one == other, "1 thread and {threads} threads differ");
    }
}
