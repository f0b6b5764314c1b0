//! The output when the first masked activation feeds the output layer: one table look-up
//! per group of mask bits, or, for a few mask sets, dot products with the folded weight.

use crate::kernels::{dot, grow, unpack_bits};
use crate::mlp::{Layer, MaskEntry};
use crate::team::{Threads, chunks_mut, for_each_chunk_mut};

/// Below this many mask sets to evaluate from scratch, no table is built.
const TABLE_MIN_SETS: usize = 32;

/// From this many mask sets on, the table takes 8 bits per group (else 4).
const TABLE_8_BIT_SETS: usize = 256;

/// The largest table built (bytes): a table that leaves a core's cache is read at memory
/// latency; a layer whose 8-bit table would be larger takes 4-bit groups, or dot products
/// when even those miss. (Outputs past the engine's `TABLE_MAX_OUTPUTS` take a GEMM.)
const TABLE_MAX_BYTES: usize = 1 << 20;

/// Groups of mask bits per parallel item of the table build.
const GROUPS_PER_ITEM: usize = 32;

/// The output layer `W` folded with the shared activation (`fold_j W[:, j]`), as a table
/// of partial sums or row by row.
#[derive(Debug)]
pub(super) struct Tables {
    /// `[group][pattern][output]`: for each group of `bits` mask bits and each pattern of
    /// them, `Σ_{bits j of the pattern} fold_j W[:, j]`. Room for the 8-bit table, so that
    /// switching sizes never allocates.
    sums: Vec<f32>,
    /// Mask bits per group of the table built at the current input.
    bits: usize,
    /// `fold_j W[o, j]`, row-major `outputs × width` (contiguous per output).
    folded_rows: Vec<f32>,
}

impl Tables {
    /// Room for the tables of a first masked activation of `width` units feeding
    /// `outputs` outputs.
    pub(super) fn new(width: usize, outputs: usize) -> Self {
        Tables {
            sums: vec![0.0; width.div_ceil(4) * 256 * outputs],
            bits: 4,
            folded_rows: vec![0.0; outputs * width],
        }
    }

    /// None (no room at all), for a network whose first mask does not feed the output.
    pub(super) fn none() -> Self {
        Tables {
            sums: Vec::new(),
            bits: 4,
            folded_rows: Vec::new(),
        }
    }

    /// Fold the output layer `out` (by columns in `columns`, `outputs` each) with `fold`
    /// for `sets` mask sets: a table when there are enough sets to pay for it (returns
    /// true), else the folded rows (returns false). The table's groups are built in
    /// parallel.
    pub(super) fn prepare(
        &mut self,
        out: &Layer,
        columns: &[f32],
        fold: &[f32],
        sets: usize,
        threads: Threads<'_>,
    ) -> bool {
        let (n, width) = (out.n_out, fold.len());
        let table_bytes = |bits: usize| width.div_ceil(bits) * (1 << bits) * n * 4;
        if sets < TABLE_MIN_SETS || table_bytes(4) > TABLE_MAX_BYTES {
            for o in 0..n {
                let (src, dst) = (
                    &out.weight[o * width..(o + 1) * width],
                    &mut self.folded_rows[o * width..(o + 1) * width],
                );
                for ((d, &w), &f) in dst.iter_mut().zip(src).zip(fold) {
                    *d = w * f;
                }
            }
            return false;
        }
        // Built by doubling: the patterns with bit b set are those without it plus bit
        // b's term.
        self.bits = if sets >= TABLE_8_BIT_SETS && table_bytes(8) <= TABLE_MAX_BYTES {
            8
        } else {
            4
        };
        let bits = self.bits;
        let per = (1usize << bits) * n;
        let groups = width.div_ceil(bits);
        grow(&mut self.sums, groups * per);
        let tables = chunks_mut(&mut self.sums[..groups * per], GROUPS_PER_ITEM * per);
        for_each_chunk_mut(threads, tables, |item, tables| {
            let g0 = item * GROUPS_PER_ITEM;
            for (g, table) in (g0..).zip(tables.chunks_exact_mut(per)) {
                table[..n].fill(0.0);
                for b in 0..bits {
                    let j = g * bits + b;
                    let half = (1usize << b) * n;
                    let (lo, hi) = table[..2 * half].split_at_mut(half);
                    if j >= width {
                        hi.copy_from_slice(lo);
                    } else {
                        let w = &columns[j * n..(j + 1) * n];
                        for (h, l) in hi.chunks_exact_mut(n).zip(lo.chunks_exact(n)) {
                            for ((h, &l), &w) in h.iter_mut().zip(l).zip(w) {
                                *h = l + w * fold[j];
                            }
                        }
                    }
                }
            }
        });
        true
    }

    /// The outputs of `count` mask sets (`masks(k)` gives set `k`'s words) by dot
    /// products with the folded rows, into `dst` (`outputs × count`); `unpacked` holds one
    /// set's bits of activation `first`.
    pub(super) fn eval_dots<'m>(
        &self,
        out: &Layer,
        first: &MaskEntry,
        masks: impl Fn(usize) -> &'m [u64],
        count: usize,
        dst: &mut [f32],
        unpacked: &mut [f32],
    ) {
        let width = first.width;
        let m = &mut unpacked[..width];
        for (k, y) in dst.chunks_exact_mut(out.n_out).enumerate().take(count) {
            unpack_bits(masks(k), first.offset, m);
            for (o, v) in y.iter_mut().enumerate() {
                *v = out.bias[o] + dot(&self.folded_rows[o * width..(o + 1) * width], m);
            }
        }
    }

    /// The outputs of `count` mask sets by table look-ups, into `dst` (`outputs × count`).
    pub(super) fn eval_table<'m>(
        &self,
        out: &Layer,
        first: &MaskEntry,
        masks: impl Fn(usize) -> &'m [u64],
        count: usize,
        dst: &mut [f32],
    ) {
        let n = out.n_out;
        let bits = self.bits;
        let patterns = 1usize << bits;
        let groups = first.width.div_ceil(bits);
        let per_word = 64 / bits;
        let low = (1u64 << bits) - 1;
        let sums = &self.sums;
        for (k, y) in dst.chunks_exact_mut(n).enumerate().take(count) {
            let words = masks(k);
            let base_word = first.offset / 64;
            let entry = |g: usize| {
                let word = words[base_word + g / per_word];
                let p = ((word >> ((g % per_word) * bits)) & low) as usize;
                &sums[(g * patterns + p) * n..(g * patterns + p + 1) * n]
            };
            #[cfg(target_arch = "x86_64")]
            if n <= 16 && is_x86_feature_detected!("avx512f") {
                // SAFETY: the CPU has AVX-512F; `entry` gives `n` values per group.
                unsafe { wide_sums_avx512(&entry, groups, &out.bias, y) };
                continue;
            }
            if n <= 8 {
                // Four independent partial sums hide the latency of the additions.
                let mut acc = [[0.0f32; 8]; 4];
                let full = groups / 4 * 4;
                for g in (0..full).step_by(4) {
                    for (u, a) in acc.iter_mut().enumerate() {
                        for (x, &v) in a.iter_mut().zip(entry(g + u)) {
                            *x += v;
                        }
                    }
                }
                for g in full..groups {
                    for (x, &v) in acc[0].iter_mut().zip(entry(g)) {
                        *x += v;
                    }
                }
                for (o, v) in y.iter_mut().enumerate() {
                    *v = out.bias[o] + ((acc[0][o] + acc[1][o]) + (acc[2][o] + acc[3][o]));
                }
            } else {
                y.copy_from_slice(&out.bias);
                for g in 0..groups {
                    for (a, &v) in y.iter_mut().zip(entry(g)) {
                        *a += v;
                    }
                }
            }
        }
    }
}

/// One set's output from the table's entries (`entry(g)`: group `g`'s `n` sums) for up
/// to 16 outputs, in one AVX-512 register (lanes past `n` loaded as zeros and never
/// stored): the portable narrow path's four partial sums over the groups in turn (group
/// `g` into sum `g % 4`, the last `groups % 4` into the first) and its
/// `bias + ((s0 + s1) + (s2 + s3))`, so the same values. For 9 to 16 outputs the portable
/// loop keeps one running sum in memory.
///
/// # Safety
/// The CPU must have AVX-512F; `y.len() ≤ 16`, and every `entry(g)` and `bias` hold at
/// least `y.len()` values.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn wide_sums_avx512<'e>(
    entry: &impl Fn(usize) -> &'e [f32],
    groups: usize,
    bias: &[f32],
    y: &mut [f32],
) {
    use std::arch::x86_64::*;
    let n = y.len();
    assert!(n <= 16 && bias.len() >= n);
    let mask = ((1u32 << n) - 1) as u16;
    // SAFETY (each load): `n` values from the slice's start; masked-off lanes are not read.
    let load = |e: &[f32]| {
        debug_assert!(e.len() >= n);
        unsafe { _mm512_maskz_loadu_ps(mask, e.as_ptr()) }
    };
    let mut acc = [_mm512_setzero_ps(); 4];
    let full = groups / 4 * 4;
    for g in (0..full).step_by(4) {
        for (u, a) in acc.iter_mut().enumerate() {
            *a = _mm512_add_ps(*a, load(entry(g + u)));
        }
    }
    for g in full..groups {
        acc[0] = _mm512_add_ps(acc[0], load(entry(g)));
    }
    let sum = _mm512_add_ps(_mm512_add_ps(acc[0], acc[1]), _mm512_add_ps(acc[2], acc[3]));
    // SAFETY: the lanes below `n` are within `y`.
    unsafe { _mm512_mask_storeu_ps(y.as_mut_ptr(), mask, _mm512_add_ps(load(bias), sum)) };
}
