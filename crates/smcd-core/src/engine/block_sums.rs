//! Layer 1 of the prefix from prefix sums over blocks of layer-0 units (two inputs, ReLU).

use crate::mlp::{Activation, MaskedMlp};
use crate::team::{Threads, chunks_mut, for_each_chunk_mut};

/// Units of layer 0 per block of [`BlockSums`].
pub(super) const SUM_BLOCK: usize = 16;

/// Layer 1 of the prefix by prefix sums over blocks of layer-0 units, for a network with
/// two inputs and ReLU.
///
/// A live unit `j` of layer 0 (`w_j · x + b_j > 0`) feeds `W1[:, j] (w_j · x + b_j)` into
/// layer 1, which is linear in `x`: over any set `S` of live units layer 1 receives
/// `Σ_i x_i Σ_{j∈S} W1[:, j] w_ji + Σ_{j∈S} W1[:, j] b_j`, and its tangents
/// `Σ_{j∈S} W1[:, j] w_ji`. With the units sorted by the angle of `w_j`, the live ones at
/// any `x` form about one arc of the circle (exactly so without biases), so most blocks
/// of `SUM_BLOCK` sorted units are wholly live. Each maximal run of mostly live blocks
/// costs two reads of the prefix sums (kept in f64, so their differences lose nothing
/// that matters in f32), minus the columns of its few dead units; only the live units of
/// the other blocks read their columns of `W1`. On the peers' workload (d = 1024, inputs
/// N(0, 1)) the product then reads a median of 40 of the 1024 columns, against about 512.
/// The result depends only on `x`, never on earlier inputs or on the threads.
#[derive(Debug)]
pub(super) struct BlockSums {
    /// Sorted unit `k` is unit `order[k]` of layer 0.
    pub(super) order: Vec<u32>,
    /// Layer 0's weight (row-major) and bias, rows in sorted order.
    pub(super) layer0_weight: Vec<f32>,
    pub(super) layer0_bias: Vec<f32>,
    /// `sums[(t · 3 + c) · n1 + r] = Σ_{k < t·SUM_BLOCK} W1[r, order[k]] · v_kc` with
    /// `v_k = (w_k0, w_k1, b_k)`, for `t = 0 ..= blocks`.
    sums: Vec<f64>,
}

impl BlockSums {
    /// Block sums for `model` when its prefix (layers `0 ..= prefix_end`) holds layer 1, it
    /// has two inputs
    /// (so the prefix carries the tangents) and ReLU.
    pub(super) fn new(model: &MaskedMlp, prefix_end: usize) -> Option<Self> {
        if prefix_end < 1 || model.n_in() != 2 || model.activation != Activation::Relu {
            return None;
        }
        let (l0, l1) = (&model.layers[0], &model.layers[1]);
        let (n0, n1) = (l0.n_out, l1.n_out);
        let angle = |j: usize| f64::from(l0.weight[2 * j + 1]).atan2(f64::from(l0.weight[2 * j]));
        let mut order: Vec<u32> = (0..n0 as u32).collect();
        order.sort_by(|&a, &b| {
            angle(a as usize)
                .total_cmp(&angle(b as usize))
                .then(a.cmp(&b))
        });
        let mut layer0_weight = Vec::with_capacity(2 * n0);
        let mut layer0_bias = Vec::with_capacity(n0);
        for &j in &order {
            let j = j as usize;
            layer0_weight.extend_from_slice(&l0.weight[2 * j..2 * j + 2]);
            layer0_bias.push(l0.bias[j]);
        }
        let blocks = n0.div_ceil(SUM_BLOCK);
        let mut sums = vec![0.0f64; (blocks + 1) * 3 * n1];
        for r in 0..n1 {
            let row = &l1.weight[r * n0..(r + 1) * n0];
            let mut run = [0.0f64; 3];
            for t in 0..blocks {
                for k in t * SUM_BLOCK..((t + 1) * SUM_BLOCK).min(n0) {
                    let w = f64::from(row[order[k] as usize]);
                    run[0] += w * f64::from(layer0_weight[2 * k]);
                    run[1] += w * f64::from(layer0_weight[2 * k + 1]);
                    run[2] += w * f64::from(layer0_bias[k]);
                }
                for (c, &v) in run.iter().enumerate() {
                    sums[((t + 1) * 3 + c) * n1 + r] = v;
                }
            }
        }
        Some(BlockSums {
            order,
            layer0_weight,
            layer0_bias,
            sums,
        })
    }

    /// Given layer 0's output at `x` in sorted order (`src`, `[value | tangents]` of `n0`
    /// each), sum the runs of mostly live blocks into `acc` and leave in `src` what the
    /// plain product must still add: nothing for their live units, and minus the would-be
    /// value and tangents `-(w_k · x + b_k, w_k)` for their dead ones (a block sum counts
    /// every unit), so a block costs at most half its columns. Returns whether there was
    /// any run (`acc` is untouched otherwise). The runs are found first (`runs`: scratch),
    /// then summed in items of [`RUN_ROWS`] rows of layer 1 as `threads` says, each row's
    /// sums over the runs in order (the same values on any split). Inlined, so that the
    /// search runs under the caller's vector instructions.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    pub(super) fn take_live_runs(
        &self,
        x: &[f32],
        src: &mut [f32],
        n0: usize,
        n1: usize,
        acc: &mut [f64],
        runs: &mut Vec<(usize, usize)>,
        threads: Threads<'_>,
    ) -> bool {
        let blocks = n0.div_ceil(SUM_BLOCK);
        let range = |t: usize| t * SUM_BLOCK..((t + 1) * SUM_BLOCK).min(n0);
        let covered = |t: usize, src: &[f32]| {
            let r = range(t);
            let len = r.len();
            2 * src[r].iter().filter(|&&h| h > 0.0).count() > len
        };
        runs.clear();
        let mut t = 0;
        while t < blocks {
            let t0 = t;
            while t < blocks && covered(t, src) {
                for k in range(t) {
                    let (v, g0, g1) = if src[k] > 0.0 {
                        (0.0, 0.0, 0.0)
                    } else {
                        let (a, b) = (self.layer0_weight[2 * k], self.layer0_weight[2 * k + 1]);
                        (-(a * x[0] + b * x[1] + self.layer0_bias[k]), -a, -b)
                    };
                    src[k] = v;
                    src[n0 + k] = g0;
                    src[2 * n0 + k] = g1;
                }
                t += 1;
            }
            if t == t0 {
                t += 1;
                continue;
            }
            runs.push((t0, t));
        }
        if runs.is_empty() {
            return false;
        }
        let (x0, x1) = (f64::from(x[0]), f64::from(x[1]));
        let runs = &runs[..];
        let (value, tangents) = acc[..3 * n1].split_at_mut(n1);
        let (g0, g1) = tangents.split_at_mut(n1);
        let parts = (
            chunks_mut(value, RUN_ROWS),
            chunks_mut(g0, RUN_ROWS),
            chunks_mut(g1, RUN_ROWS),
        );
        for_each_chunk_mut(threads, parts, |i, (value, g0, g1)| {
            let (r0, len) = (i * RUN_ROWS, value.len());
            crate::kernels::with_simd(
                #[inline(always)]
                || {
                    value.fill(0.0);
                    g0.fill(0.0);
                    g1.fill(0.0);
                    for &(t0, t) in runs {
                        let at = |t: usize, c: usize| &self.sums[(t * 3 + c) * n1 + r0..][..len];
                        let (hi0, hi1, hib) = (at(t, 0), at(t, 1), at(t, 2));
                        let (lo0, lo1, lob) = (at(t0, 0), at(t0, 1), at(t0, 2));
                        for r in 0..len {
                            let (d0, d1) = (hi0[r] - lo0[r], hi1[r] - lo1[r]);
                            value[r] += x0 * d0 + x1 * d1 + (hib[r] - lob[r]);
                            g0[r] += d0;
                            g1[r] += d1;
                        }
                    }
                },
            );
        });
        true
    }
}

/// Rows of layer 1 per parallel item of [`BlockSums::take_live_runs`]'s sums (d = 1024:
/// four items, where one pass over the rows alone took about 6 µs of a 150 µs step).
const RUN_ROWS: usize = 256;
