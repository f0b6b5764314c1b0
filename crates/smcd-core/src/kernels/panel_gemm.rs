//! The Jacobian's products through a wide model's prefix layers: a weight in panels
//! ([`super::pack_panels`]) times the value and every input tangent at once, reading only
//! the live columns.
//!
//! After a ReLU the value and all its tangents are zero at the same units (the derivative
//! is zero where the value is), about half of them, so the live columns are half the
//! weight; the panels already hold each column's rows contiguously, so no gather is needed.
//! The sums are a register-blocked GEMM: `R` vectors of rows by `T` vectors of the input,
//! each panel's live rows reused from L1 across the groups of `T`.

use super::{PANEL, grow, live_columns};

/// Vectors of the input per register block (zero-padded past the last).
const T: usize = 6;
/// SIMD vectors of rows per register block.
const R: usize = 2;

/// Reused buffers of [`panel_gemm`].
#[derive(Debug, Default, Clone)]
pub(crate) struct PanelGemmScratch {
    live: Vec<u32>,
    /// The live columns' `k` values each, as [`live_columns`] writes them.
    live_x: Vec<f32>,
    /// The live entries of the input by groups of `T` vectors: `[group][live][T]`.
    grouped: Vec<f32>,
    /// One block of `PANEL` rows × the padded vectors per panel.
    blocks: Vec<f32>,
}

/// `out[c][o] = Σ_j w[o][j] · x[c][j]` for a [`pack_panels`] weight of `rows × cols` and
/// `k` vectors `x` (column-major `cols × k`); `out` is column-major `rows × k`. Columns
/// where every vector is zero are skipped (not read); each output sums the others' terms
/// by fused multiply-adds in increasing `j`, the same bits for any thread count. The
/// panels are split over rayon's threads outside a team item when the product is large
/// (as [`super::matmul_rows`]: a small one is done before the threads would wake).
///
/// [`pack_panels`]: super::pack_panels
pub(crate) fn panel_gemm(
    packed: &[f32],
    rows: usize,
    cols: usize,
    x: &[f32],
    k: usize,
    out: &mut [f32],
    scratch: &mut PanelGemmScratch,
) {
    let panels = rows.div_ceil(PANEL);
    assert!(packed.len() >= panels * cols * PANEL && x.len() >= cols * k);
    assert!(out.len() >= rows * k);
    let PanelGemmScratch {
        live,
        live_x,
        grouped,
        blocks,
    } = scratch;
    // Room for every column once, so that a step with more live columns allocates nothing.
    live.clear();
    live.reserve(cols);
    live_x.clear();
    live_x.reserve(cols * k);
    live_columns(x, cols, k, live, live_x);
    let (nl, groups) = (live.len(), k.div_ceil(T));
    grow(grouped, groups * cols * T);
    for g in 0..groups {
        let dst = &mut grouped[g * nl * T..(g + 1) * nl * T];
        for l in 0..nl {
            for t in 0..T {
                let c = g * T + t;
                dst[l * T + t] = if c < k { live_x[l * k + c] } else { 0.0 };
            }
        }
    }
    let stride = groups * T * PANEL;
    grow(blocks, panels * stride);
    let (live, grouped) = (&live[..], &grouped[..groups * nl * T]);
    let one = |p: usize, blk: &mut [f32]| {
        pulp::Arch::new().dispatch(Panel {
            panel: &packed[p * cols * PANEL..(p + 1) * cols * PANEL],
            live,
            grouped,
            groups,
            blk,
        })
    };
    let parallel = rows * nl * k >= 1 << 20;
    run_panels(&mut blocks[..panels * stride], stride, parallel, &one);
    for (p, blk) in blocks[..panels * stride].chunks(stride).enumerate() {
        let (r0, n) = (p * PANEL, (rows - p * PANEL).min(PANEL));
        for c in 0..k {
            out[c * rows + r0..c * rows + r0 + n].copy_from_slice(&blk[c * PANEL..c * PANEL + n]);
        }
    }
}

/// `one(p, block)` for every panel's block; with `parallel`, split in halves over rayon's
/// threads when there are several panels and this is not a team item.
fn run_panels(
    blocks: &mut [f32],
    stride: usize,
    parallel: bool,
    one: &(impl Fn(usize, &mut [f32]) + Sync),
) {
    fn split(
        blocks: &mut [f32],
        p0: usize,
        stride: usize,
        one: &(impl Fn(usize, &mut [f32]) + Sync),
    ) {
        let n = blocks.len() / stride;
        #[cfg(feature = "parallel")]
        if n > 1 && !crate::team::in_team_item() {
            let (a, b) = blocks.split_at_mut(n / 2 * stride);
            rayon::join(
                || split(a, p0, stride, one),
                || split(b, p0 + n / 2, stride, one),
            );
            return;
        }
        for (i, blk) in blocks.chunks_mut(stride).enumerate().take(n) {
            one(p0 + i, blk);
        }
    }
    if parallel {
        split(blocks, 0, stride, one);
    } else {
        for (p, blk) in blocks.chunks_mut(stride).enumerate() {
            one(p, blk);
        }
    }
}

/// One panel: `blk[c][r]` (column `c` at `c · PANEL`) for the padded vectors `c`.
struct Panel<'a> {
    panel: &'a [f32],
    live: &'a [u32],
    grouped: &'a [f32],
    groups: usize,
    blk: &'a mut [f32],
}

impl pulp::WithSimd for Panel<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, simd: S) -> Self::Output {
        let Panel {
            panel,
            live,
            grouped,
            groups,
            blk,
        } = self;
        let nl = live.len();
        let (head, tail) = S::as_simd_f32s(&panel[..PANEL]);
        let vectors = head.len();
        if vectors == 0 || vectors % R != 0 || !tail.is_empty() {
            // No SIMD of a width dividing the panel: the same fused sums, one row at a time.
            for g in 0..groups {
                let xs = &grouped[g * nl * T..(g + 1) * nl * T];
                for r in 0..PANEL {
                    let mut acc = [0.0f32; T];
                    for (l, &j) in live.iter().enumerate() {
                        let w = panel[j as usize * PANEL + r];
                        for t in 0..T {
                            acc[t] = xs[l * T + t].mul_add(w, acc[t]);
                        }
                    }
                    for t in 0..T {
                        blk[(g * T + t) * PANEL + r] = acc[t];
                    }
                }
            }
            return;
        }
        let zero = simd.splat_f32s(0.0);
        for v0 in (0..vectors).step_by(R) {
            for g in 0..groups {
                let xs = &grouped[g * nl * T..(g + 1) * nl * T];
                let mut acc = [[zero; R]; T];
                for (l, &j) in live.iter().enumerate() {
                    let (w, _) =
                        S::as_simd_f32s(&panel[j as usize * PANEL..(j as usize + 1) * PANEL]);
                    let w = &w[v0..v0 + R];
                    let x = &xs[l * T..(l + 1) * T];
                    for t in 0..T {
                        let xv = simd.splat_f32s(x[t]);
                        for r in 0..R {
                            acc[t][r] = simd.mul_add_f32s(xv, w[r], acc[t][r]);
                        }
                    }
                }
                for (t, a) in acc.iter().enumerate() {
                    let at = (g * T + t) * PANEL;
                    let (o, _) = S::as_mut_simd_f32s(&mut blk[at..at + PANEL]);
                    o[v0..v0 + R].copy_from_slice(a);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::pack_panels;
    use super::*;
    use crate::rng::Rng;

    /// Against the fused multiply-adds over the live columns in increasing `j`, bit for
    /// bit, and against the f64 product within rounding: shapes that leave a partial
    /// panel and a partial group of vectors, half the columns dead, a NaN column kept.
    #[test]
    fn panel_gemm_is_the_fused_sums_over_live_columns() {
        let mut rng = Rng::from_seed(11);
        let mut scratch = PanelGemmScratch::default();
        // The last shape is large enough to split the panels over the threads.
        for (rows, cols, k) in [
            (1, 1, 1),
            (128, 64, 6),
            (300, 97, 50),
            (41, 130, 7),
            (256, 5, 13),
            (700, 400, 10),
        ] {
            let w: Vec<f32> = (0..rows * cols).map(|_| rng.normal() as f32).collect();
            let packed = pack_panels(&w, rows, cols);
            for nan in [false, true] {
                // Columns dead in every vector (j % 3 == 1) or live in some of them.
                let mut x: Vec<f32> = (0..cols * k)
                    .map(|i| {
                        let (c, j) = (i / cols, i % cols);
                        match j % 3 {
                            1 => 0.0,
                            2 if c % 2 == 0 => 0.0,
                            _ => rng.normal() as f32,
                        }
                    })
                    .collect();
                if nan {
                    x[(k - 1) * cols + cols / 2] = f32::NAN;
                }
                let mut out = vec![f32::INFINITY; rows * k];
                panel_gemm(&packed, rows, cols, &x, k, &mut out, &mut scratch);
                let live: Vec<usize> = (0..cols)
                    .filter(|&j| (0..k).any(|c| x[c * cols + j] != 0.0))
                    .collect();
                for c in 0..k {
                    for o in 0..rows {
                        let mut fused = 0.0f32;
                        let mut exact = 0.0f64;
                        for &j in &live {
                            let (xv, wv) = (x[c * cols + j], w[o * cols + j]);
                            fused = xv.mul_add(wv, fused);
                            exact += f64::from(xv) * f64::from(wv);
                        }
                        let got = out[c * rows + o];
                        assert!(
                            got.to_bits() == fused.to_bits() || got.is_nan() && fused.is_nan(),
                            "{rows}×{cols}, {k} vectors: out[{c}][{o}] = {got}, want {fused}"
                        );
                        if !nan {
                            let scale: f64 = (0..cols)
                                .map(|j| f64::from((x[c * cols + j] * w[o * cols + j]).abs()))
                                .sum();
                            assert!((f64::from(got) - exact).abs() <= 1e-5 * (1.0 + scale));
                        }
                    }
                }
            }
        }
    }
}
