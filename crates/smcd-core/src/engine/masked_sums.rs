//! The output of a network with a few outputs (at most [`MAX_OUTPUTS`]) whose first
//! masked activation feeds the output layer, by masked sums: output `o` of a mask set is
//! `b_o + Σ_j m_j fold_j W[o, j]`, 16 units per AVX-512 masked add of the folded row, the
//! mask's 16 bits the add's lane mask (on AVX2, 8 units per add of the row and-ed with
//! the lanes of 8 bits). A set costs `outputs × w / 16` adds (`/ 8` on AVX2) from rows
//! that sit in L1 (8 KiB for the tracking workload's 2 × 1024), where the tables of
//! [`super::tables`] cost a look-up per 8 bits into 256 KiB and a build at every input.
//! Exact f32 sums, in a fixed order for the CPU's kernel (a few partial sums per output,
//! then their reduction): the same on every thread count, not across the two kernels.

use std::arch::x86_64::*;

use crate::kernels::{byte_lane_bits, byte_lanes};
use crate::mlp::{Layer, MaskEntry};

/// The most outputs summed this way; wider outputs take the tables (a look-up then
/// serves 8 or 16 outputs at once).
pub(super) const MAX_OUTPUTS: usize = 4;

/// The vector instructions that sum.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kernel {
    Avx512,
    Avx2,
}

/// The output layer folded with the shared activation, row by row, padded to whole words.
#[derive(Debug)]
pub(super) struct MaskedSums {
    kernel: Kernel,
    /// `fold_j W[o, j]`, `outputs` rows of `padded` (zero past the width, where the bits
    /// belong to later masked layers).
    rows: Vec<f32>,
    /// The row length: the width rounded up to 64.
    padded: usize,
    outputs: usize,
    /// The first word of the activation's bits in a mask.
    first_word: usize,
}

impl MaskedSums {
    /// For a first masked activation `first` feeding an output layer of `outputs`, where
    /// this CPU has AVX-512F or AVX2, the outputs are at most [`MAX_OUTPUTS`] and the
    /// activation starts a mask word; otherwise `None`.
    pub(super) fn new(first: &MaskEntry, outputs: usize) -> Option<Self> {
        let kernel = if is_x86_feature_detected!("avx512f") {
            Kernel::Avx512
        } else if is_x86_feature_detected!("avx2") {
            Kernel::Avx2
        } else {
            return None;
        };
        if outputs == 0 || outputs > MAX_OUTPUTS || !first.offset.is_multiple_of(64) {
            return None;
        }
        let padded = first.width.next_multiple_of(64);
        Some(MaskedSums {
            kernel,
            rows: vec![0.0; outputs * padded],
            padded,
            outputs,
            first_word: first.offset / 64,
        })
    }

    /// Fold the output layer `out` with `fold` (`fold_j = h_j / (1 - p)`). Inlined, so
    /// that it runs under the caller's vector instructions.
    #[inline(always)]
    pub(super) fn prepare(&mut self, out: &Layer, fold: &[f32]) {
        let width = fold.len();
        for (o, row) in self.rows.chunks_exact_mut(self.padded).enumerate() {
            let w = &out.weight[o * width..(o + 1) * width];
            for ((r, &w), &f) in row.iter_mut().zip(w).zip(fold) {
                *r = w * f;
            }
        }
    }

    /// The outputs of `count` mask sets (`masks(k)` gives set `k`'s words) into `dst`
    /// (`outputs × count`, column per set), biases from `out`.
    pub(super) fn eval<'m>(
        &self,
        out: &Layer,
        masks: impl Fn(usize) -> &'m [u64],
        count: usize,
        dst: &mut [f32],
    ) {
        let (n, words) = (self.outputs, self.padded / 64);
        let (r, p) = (&self.rows, self.padded);
        let set = |k: usize| &masks(k)[self.first_word..self.first_word + words];
        let finish = |y: &mut [f32], sums: &[f32; MAX_OUTPUTS]| {
            for ((v, &s), &b) in y.iter_mut().zip(sums).zip(&out.bias) {
                *v = b + s;
            }
        };
        // Two sets at a time where their accumulators fit the registers: each row load
        // then serves both (the loads bound one set at a time), the same sums.
        let paired = if self.kernel == Kernel::Avx512 && n <= 2 {
            count / 2 * 2
        } else {
            0
        };
        for (i, y) in dst[..n * paired].chunks_exact_mut(2 * n).enumerate() {
            let (a, b) = (set(2 * i), set(2 * i + 1));
            let (mut sa, mut sb) = ([0.0f32; MAX_OUTPUTS], [0.0f32; MAX_OUTPUTS]);
            // SAFETY: AVX-512F was found on this CPU in `new`; every row holds
            // `64 · a.len()` values, and both sets have as many words.
            unsafe {
                match n {
                    1 => sums_of_pair::<1>(r, p, a, b, &mut sa, &mut sb),
                    _ => sums_of_pair::<2>(r, p, a, b, &mut sa, &mut sb),
                }
            }
            let (ya, yb) = y.split_at_mut(n);
            finish(ya, &sa);
            finish(yb, &sb);
        }
        for (k, y) in (paired..).zip(dst[n * paired..n * count].chunks_exact_mut(n)) {
            let m = set(k);
            // SAFETY: the kernel's instructions were found on this CPU in `new`; every
            // row holds `64 · m.len()` values.
            let mut sums = [0.0f32; MAX_OUTPUTS];
            unsafe {
                match (self.kernel, n) {
                    (Kernel::Avx512, 1) => sums_of::<1>(r, p, m, &mut sums),
                    (Kernel::Avx512, 2) => sums_of::<2>(r, p, m, &mut sums),
                    (Kernel::Avx512, 3) => sums_of::<3>(r, p, m, &mut sums),
                    (Kernel::Avx512, _) => sums_of::<4>(r, p, m, &mut sums),
                    (Kernel::Avx2, 1) => sums_of_avx2::<1, 4>(r, p, m, &mut sums),
                    (Kernel::Avx2, 2) => sums_of_avx2::<2, 4>(r, p, m, &mut sums),
                    (Kernel::Avx2, 3) => sums_of_avx2::<3, 2>(r, p, m, &mut sums),
                    (Kernel::Avx2, _) => sums_of_avx2::<4, 2>(r, p, m, &mut sums),
                }
            }
            finish(y, &sums);
        }
    }
}

/// `sums[o] = Σ_j bit_j(words) rows[o · stride + j]` for the `N` rows, over the
/// `64 · words.len()` units.
///
/// # Safety
/// The CPU must have AVX-512F.
#[target_feature(enable = "avx512f")]
unsafe fn sums_of<const N: usize>(
    rows: &[f32],
    stride: usize,
    words: &[u64],
    sums: &mut [f32; MAX_OUTPUTS],
) {
    assert!(rows.len() >= N * stride && stride >= 64 * words.len());
    let mut acc = [[_mm512_setzero_ps(); 4]; N];
    for (wi, &word) in words.iter().enumerate() {
        for (o, acc) in acc.iter_mut().enumerate() {
            // SAFETY: 64 values from `o · stride + 64 wi`, within the row (asserted).
            unsafe {
                let p = rows.as_ptr().add(o * stride + wi * 64);
                for (q, a) in acc.iter_mut().enumerate() {
                    let lanes = (word >> (16 * q)) as u16;
                    *a = _mm512_mask_add_ps(*a, lanes, *a, _mm512_loadu_ps(p.add(16 * q)));
                }
            }
        }
    }
    for (s, a) in sums.iter_mut().zip(&acc) {
        let v = _mm512_add_ps(_mm512_add_ps(a[0], a[1]), _mm512_add_ps(a[2], a[3]));
        *s = _mm512_reduce_add_ps(v);
    }
}

/// [`sums_of`] of two sets `a` and `b` (as many words) at once, each row's values loaded
/// once for both; each set's sums are [`sums_of`]'s, bit for bit.
///
/// # Safety
/// The CPU must have AVX-512F.
#[target_feature(enable = "avx512f")]
unsafe fn sums_of_pair<const N: usize>(
    rows: &[f32],
    stride: usize,
    a: &[u64],
    b: &[u64],
    sa: &mut [f32; MAX_OUTPUTS],
    sb: &mut [f32; MAX_OUTPUTS],
) {
    assert!(rows.len() >= N * stride && stride >= 64 * a.len() && a.len() == b.len());
    let mut acc_a = [[_mm512_setzero_ps(); 4]; N];
    let mut acc_b = [[_mm512_setzero_ps(); 4]; N];
    for (wi, (&wa, &wb)) in a.iter().zip(b).enumerate() {
        for o in 0..N {
            // SAFETY: 64 values from `o · stride + 64 wi`, within the row (asserted).
            unsafe {
                let p = rows.as_ptr().add(o * stride + wi * 64);
                for q in 0..4 {
                    let x = _mm512_loadu_ps(p.add(16 * q));
                    let (la, lb) = ((wa >> (16 * q)) as u16, (wb >> (16 * q)) as u16);
                    acc_a[o][q] = _mm512_mask_add_ps(acc_a[o][q], la, acc_a[o][q], x);
                    acc_b[o][q] = _mm512_mask_add_ps(acc_b[o][q], lb, acc_b[o][q], x);
                }
            }
        }
    }
    for (sums, acc) in [(sa, &acc_a), (sb, &acc_b)] {
        for (s, a) in sums.iter_mut().zip(acc) {
            let v = _mm512_add_ps(_mm512_add_ps(a[0], a[1]), _mm512_add_ps(a[2], a[3]));
            *s = _mm512_reduce_add_ps(v);
        }
    }
}

/// [`sums_of`] on AVX2: each 8 units' bits spread to 8 lanes (the word's 32-bit half
/// broadcast, and-ed with one bit per lane, compared equal), the row's 8 values and-ed
/// with them and added into one of `A` partial sums per output (the word's `v`-th 8
/// units into sum `v % A`), then `((s0 + s1) + (s2 + s3))` and the lanes in pairs.
///
/// # Safety
/// The CPU must have AVX2.
#[target_feature(enable = "avx2")]
unsafe fn sums_of_avx2<const N: usize, const A: usize>(
    rows: &[f32],
    stride: usize,
    words: &[u64],
    sums: &mut [f32; MAX_OUTPUTS],
) {
    assert!(rows.len() >= N * stride && stride >= 64 * words.len());
    assert!(A == 2 || A == 4);
    let bits = byte_lane_bits();
    let mut acc = [[_mm256_setzero_ps(); A]; N];
    for (wi, &word) in words.iter().enumerate() {
        for half in 0..2 {
            let h = _mm256_set1_epi32((word >> (32 * half)) as u32 as i32);
            for (q, &b) in bits.iter().enumerate() {
                let v = 4 * half + q;
                let lanes = byte_lanes(h, b);
                for (o, acc) in acc.iter_mut().enumerate() {
                    // SAFETY: 8 values from `o · stride + 64 wi + 8 v`, within the row
                    // (asserted).
                    let x =
                        unsafe { _mm256_loadu_ps(rows.as_ptr().add(o * stride + wi * 64 + 8 * v)) };
                    acc[v % A] = _mm256_add_ps(acc[v % A], _mm256_and_ps(x, lanes));
                }
            }
        }
    }
    for (s, a) in sums.iter_mut().zip(&acc) {
        let v = if A == 4 {
            _mm256_add_ps(_mm256_add_ps(a[0], a[1]), _mm256_add_ps(a[2], a[3]))
        } else {
            _mm256_add_ps(a[0], a[1])
        };
        let q = _mm_add_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps(v, 1));
        let d = _mm_add_ps(q, _mm_movehl_ps(q, q));
        *s = _mm_cvtss_f32(_mm_add_ss(d, _mm_movehdup_ps(d)));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    /// Masked sums against the naive f64 sum of the kept units, for widths that do and
    /// do not fill their last word, with the bits past the width (a later layer's) set.
    #[test]
    fn masked_sums_match_naive_sums() {
        if !is_x86_feature_detected!("avx512f") && !is_x86_feature_detected!("avx2") {
            return;
        }
        let mut rng = Rng::stream(3, crate::rng::Domain::Init, 0, 0);
        for (width, outputs) in [(64, 1), (100, 2), (1024, 2), (130, 3), (257, 4)] {
            let first = MaskEntry {
                layer: 0,
                width,
                offset: 0,
            };
            let weight: Vec<f32> = (0..outputs * width).map(|_| rng.normal() as f32).collect();
            let bias: Vec<f32> = (0..outputs).map(|_| rng.normal() as f32).collect();
            let out = Layer::new(weight.clone(), bias.clone(), outputs, width).unwrap();
            let fold: Vec<f32> = (0..width)
                .map(|j| {
                    if j % 5 == 0 {
                        0.0
                    } else {
                        rng.uniform() as f32 * 2.0
                    }
                })
                .collect();
            let mut s = MaskedSums::new(&first, outputs).expect("AVX-512F or AVX2");
            s.prepare(&out, &fold);
            // Each kernel this CPU has.
            let mut kernels = vec![s.kernel];
            if s.kernel == Kernel::Avx512 && is_x86_feature_detected!("avx2") {
                kernels.push(Kernel::Avx2);
            }
            for kernel in kernels {
                s.kernel = kernel;
                // Three sets: random bits, every bit, none; the words run past the width.
                let words = width.div_ceil(64) + 1;
                let sets: Vec<Vec<u64>> = vec![
                    (0..words).map(|_| rng.next_u64()).collect(),
                    vec![u64::MAX; words],
                    vec![0; words],
                ];
                let mut dst = vec![0.0f32; outputs * sets.len()];
                s.eval(&out, |k| &sets[k], sets.len(), &mut dst);
                for (k, set) in sets.iter().enumerate() {
                    for o in 0..outputs {
                        let mut naive = f64::from(bias[o]);
                        for j in 0..width {
                            if (set[j / 64] >> (j % 64)) & 1 == 1 {
                                naive += f64::from(weight[o * width + j]) * f64::from(fold[j]);
                            }
                        }
                        let got = f64::from(dst[k * outputs + o]);
                        assert!(
                            (got - naive).abs() <= 1e-5 * (1.0 + naive.abs()),
                            "{kernel:?}: width {width} output {o} set {k}: {got} vs {naive}"
                        );
                    }
                }
            }
        }
    }

    /// Sets summed in pairs (one or two outputs on AVX-512) give each set's sums of one
    /// set at a time, bit for bit, for even and odd counts.
    #[test]
    fn pairs_sum_as_single_sets() {
        if !is_x86_feature_detected!("avx512f") {
            return;
        }
        let mut rng = Rng::stream(4, crate::rng::Domain::Init, 0, 0);
        for outputs in [1, 2] {
            let first = MaskEntry {
                layer: 0,
                width: 300,
                offset: 0,
            };
            let weight: Vec<f32> = (0..outputs * 300).map(|_| rng.normal() as f32).collect();
            let out = Layer::new(weight, vec![0.5; outputs], outputs, 300).unwrap();
            let fold: Vec<f32> = (0..300).map(|_| rng.uniform() as f32).collect();
            let mut s = MaskedSums::new(&first, outputs).unwrap();
            s.prepare(&out, &fold);
            for count in [1, 2, 7, 8] {
                let sets: Vec<Vec<u64>> = (0..count)
                    .map(|_| (0..5).map(|_| rng.next_u64()).collect())
                    .collect();
                let mut dst = vec![0.0f32; outputs * count];
                s.eval(&out, |k| &sets[k], count, &mut dst);
                for (k, set) in sets.iter().enumerate() {
                    let mut sums = [0.0f32; MAX_OUTPUTS];
                    // SAFETY: checked above; the rows hold 320 values per output.
                    unsafe {
                        match outputs {
                            1 => sums_of::<1>(&s.rows, s.padded, set, &mut sums),
                            _ => sums_of::<2>(&s.rows, s.padded, set, &mut sums),
                        }
                    }
                    for o in 0..outputs {
                        assert_eq!(
                            dst[k * outputs + o].to_bits(),
                            (0.5 + sums[o]).to_bits(),
                            "{outputs} outputs, {count} sets, set {k}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn refuses_what_it_cannot_sum() {
        let first = MaskEntry {
            layer: 0,
            width: 64,
            offset: 0,
        };
        assert!(MaskedSums::new(&first, MAX_OUTPUTS + 1).is_none());
        assert!(MaskedSums::new(&first, 0).is_none());
        let unaligned = MaskEntry {
            offset: 32,
            ..first
        };
        assert!(MaskedSums::new(&unaligned, 2).is_none());
    }
}
