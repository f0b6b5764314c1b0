//! Over many steps with resampling (so particles share ancestors and the filter evaluates
//! each family once and corrects for flipped bits), every particle's prediction at the
//! step input equals the naive forward of its mask, and the MMSE mask equals the weighted
//! mean of the step's masks. Covers the shared-ancestor path, the direct path (high flip
//! probability) and both mask layouts.

use crate::common;

use common::{filter_on, naive_forward, normals, random_model, rel_err};
use smcd_core::{Activation, MaskSpec};

/// What a run met: the fewest families at a step, and whether some step evaluated fewer
/// families' bases than there were families (the others corrected from a relative's).
struct Met {
    min_families: usize,
    related: bool,
}

fn check(widths: &[usize], spec: MaskSpec, q: f64, n: usize, seed: u64) -> Met {
    check_at(widths, spec, q, n, seed, 0.2)
}

fn check_at(widths: &[usize], spec: MaskSpec, q: f64, n: usize, seed: u64, sigma: f64) -> Met {
    let model = random_model(seed, widths, spec.clone(), 0.5, Activation::Relu);
    let d = model.mask_dim();
    let n_out = model.n_out();
    let mut f = filter_on(model.clone(), n, q, sigma, seed);
    let mut min_families = n;
    let mut related = false;
    for t in 0..12 {
        let families = f.n_families();
        min_families = min_families.min(families);
        let x = normals(seed * 100 + t, model.n_in());
        let z = normals(seed * 200 + t, n_out);
        f.step(&x, &z).unwrap();
        related |= f.evaluated_family_bases().is_some_and(|b| b < families);
        let x64: Vec<f64> = x.iter().map(|&v| f64::from(v)).collect();
        let mut want = Vec::with_capacity(n * n_out);
        let mut mmse = vec![0.0f64; d];
        for p in 0..n {
            let words = f.step_mask_words(p);
            let m: Vec<f64> = (0..d)
                .map(|i| ((words[i / 64] >> (i % 64)) & 1) as f64)
                .collect();
            for (a, &b) in mmse.iter_mut().zip(&m) {
                *a += f.step_weights()[p] * b;
            }
            want.extend(naive_forward(&model, &x64, Some(&m)));
        }
        let e = rel_err(f.step_predictions(), &want);
        assert!(
            e <= 1e-5,
            "{widths:?} {spec:?} q={q} step {t}: relative error {e:e}"
        );
        for j in 0..d {
            let got = f64::from(f.mmse_mask()[j]);
            assert!(
                (got - mmse[j]).abs() <= 1e-5,
                "step {t} mmse[{j}] {got} vs {}",
                mmse[j]
            );
        }
    }
    Met {
        min_families,
        related,
    }
}

#[test]
fn last_layout_with_shared_ancestors() {
    let met = check(&[2, 200, 200, 2], MaskSpec::Last, 0.01, 600, 1);
    assert!(
        met.min_families < 600,
        "resampling never produced shared ancestors"
    );
}

#[test]
fn all_layout_with_shared_ancestors() {
    // The base is a hidden layer's product: related families are corrected from one
    // another's bases (150 rows: blocks of 128 and 22; 300: 128, 128 and 44).
    let met = check(&[2, 150, 150, 3], MaskSpec::All, 0.01, 500, 2);
    assert!(met.min_families < 500 && met.related);
    let met = check_at(&[3, 120, 300, 4], MaskSpec::All, 0.01, 400, 22, 1.0);
    assert!(met.min_families < 400 && met.related);
    let met = check_at(&[3, 64, 64, 200, 9], MaskSpec::All, 0.01, 400, 24, 1.0);
    assert!(met.min_families < 400 && met.related);
}

#[test]
fn deep_network_first_layer_masked_with_shared_ancestors() {
    check(
        &[3, 70, 60, 50, 12],
        MaskSpec::Layers(vec![0, 2]),
        0.02,
        300,
        3,
    );
}

#[test]
fn high_flip_probability_takes_the_direct_path() {
    check(&[2, 64, 64, 2], MaskSpec::All, 0.3, 300, 4);
    // A hidden base of 200 rows: its product in two blocks (128 and 72); a later hidden
    // layer of 200 and an output of 9, each a product by blocks of rows.
    check(&[2, 64, 200, 2], MaskSpec::All, 0.3, 300, 21);
    check(&[3, 64, 64, 200, 9], MaskSpec::All, 0.3, 300, 23);
    check(&[2, 64, 64, 2], MaskSpec::Last, 0.3, 300, 5);
}

#[test]
fn wide_output_layers_take_the_active_gemm() {
    // 300 distinct masks each step (q = 0.3 takes the direct path): 41 and 80 outputs
    // over 1024 units (whose tables would be 5.4 MB in 8 bits, 672 KB and 1.3 MB in 4)
    // take the active-column GEMM, bias added; 16 over 1024 the 4-bit table (256 KB;
    // the 8-bit one would be 2 MB).
    check(&[49, 1024, 41], MaskSpec::Last, 0.3, 300, 6);
    check(&[8, 1024, 16], MaskSpec::Last, 0.3, 300, 19);
    check(&[8, 1024, 80], MaskSpec::Last, 0.3, 300, 7);
    // Shared ancestors with wide inputs and outputs, and weights spread enough (σ = 3)
    // that many families survive, related ones among them.
    let met = check_at(&[49, 256, 256, 41], MaskSpec::Last, 0.01, 400, 8, 3.0);
    assert!(
        met.min_families < 400,
        "resampling never produced shared ancestors"
    );
    assert!(met.related, "no family corrected from a relative's base");
}

/// Output widths on each side of the engine's thresholds, with shared ancestors: up to
/// four outputs take the masked sums (here over 100 units, not a whole number of mask
/// words, and over one word) and the 4-wide corrections; six take the tables (summed in
/// one AVX-512 register, as 9 and 16 do) and the 8-wide corrections; 9, 17, 33 and 49
/// outputs are the fewest of the 16-, 32-, 48- and 64-wide corrections, 64 the most, and
/// 65 takes the unpadded columns; from 17 on, the base is the active-column GEMM.
#[test]
fn small_output_widths_with_shared_ancestors() {
    for (widths, seed) in [
        (&[2, 100, 100, 4][..], 9),
        (&[2, 64, 1][..], 10),
        (&[3, 130, 130, 6][..], 11),
        (&[5, 96, 9][..], 12),
        (&[5, 96, 16][..], 18),
        (&[5, 96, 17][..], 13),
        (&[5, 96, 33][..], 14),
        (&[5, 96, 49][..], 15),
        (&[5, 96, 64][..], 16),
        (&[5, 96, 65][..], 17),
    ] {
        let fams = check(widths, MaskSpec::Last, 0.01, 400, seed).min_families;
        assert!(
            fams < 400,
            "{widths:?}: resampling never produced shared ancestors"
        );
    }
}

/// The quadruped model's shape (49 inputs, three hidden layers, 41 outputs) with spread
/// weights (a large σ keeps many ancestors alive, so families are many and small), both
/// layouts: the wide-input prefix, the 41-output tables and the later-layer GEMMs.
#[test]
fn wide_network_with_spread_weights() {
    for (spec, seed) in [(MaskSpec::Last, 4), (MaskSpec::All, 5)] {
        let fams = check_at(&[49, 64, 64, 64, 41], spec.clone(), 0.01, 400, seed, 8.0).min_families;
        assert!(
            fams < 400 && fams > 40,
            "{spec:?}: {fams} families at the fewest"
        );
    }
}
