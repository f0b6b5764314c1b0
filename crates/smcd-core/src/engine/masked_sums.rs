//! The output of a network with a few outputs (at most [`MAX_OUTPUTS`]) whose first
//! masked activation feeds the output layer, by masked sums: output `o` of a mask set is
//! `b_o + Σ_j m_j fold_j W[o, j]`, 16 units per AVX-512 masked add of the folded row, the
//! mask's 16 bits the add's lane mask. A set costs `outputs × w / 16` adds from rows that
//! sit in L1 (8 KiB for the tracking workload's 2 × 1024), where the tables of
//! [`super::tables`] cost a look-up per 8 bits into 256 KiB and a build at every input.
//! Exact f32 sums, in a fixed order (four partial sums per output, then their reduction).

use std::arch::x86_64::*;

use crate::mlp::{Layer, MaskEntry};

/// The most outputs summed this way; wider outputs take the tables (a look-up then
/// serves 8 or 16 outputs at once).
pub(super) const MAX_OUTPUTS: usize = 4;

/// The output layer folded with the shared activation, row by row, padded to whole words.
#[derive(Debug)]
pub(super) struct MaskedSums {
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
    /// this CPU has AVX-512F, the outputs are at most [`MAX_OUTPUTS`] and the activation
    /// starts a mask word; otherwise `None`.
    pub(super) fn new(first: &MaskEntry, outputs: usize) -> Option<Self> {
        if !is_x86_feature_detected!("avx512f")
            || outputs == 0
            || outputs > MAX_OUTPUTS
            || !first.offset.is_multiple_of(64)
        {
            return None;
        }
        let padded = first.width.next_multiple_of(64);
        Some(MaskedSums {
            rows: vec![0.0; outputs * padded],
            padded,
            outputs,
            first_word: first.offset / 64,
        })
    }

    /// Fold the output layer `out` with `fold` (`fold_j = h_j / (1 - p)`).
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
        for (k, y) in dst[..n * count].chunks_exact_mut(n).enumerate() {
            let m = &masks(k)[self.first_word..self.first_word + words];
            // SAFETY: `MaskedSums` exists only where the CPU has AVX-512F (checked in
            // `new`); every row holds `64 · m.len()` values.
            let mut sums = [0.0f32; MAX_OUTPUTS];
            unsafe {
                match n {
                    1 => sums_of::<1>(&self.rows, self.padded, m, &mut sums),
                    2 => sums_of::<2>(&self.rows, self.padded, m, &mut sums),
                    3 => sums_of::<3>(&self.rows, self.padded, m, &mut sums),
                    _ => sums_of::<4>(&self.rows, self.padded, m, &mut sums),
                }
            }
            for ((v, &s), &b) in y.iter_mut().zip(&sums).zip(&out.bias) {
                *v = b + s;
            }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    /// Masked sums against the naive f64 sum of the kept units, for widths that do and
    /// do not fill their last word, with the bits past the width (a later layer's) set.
    #[test]
    fn masked_sums_match_naive_sums() {
        if !is_x86_feature_detected!("avx512f") {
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
            let mut s = MaskedSums::new(&first, outputs).expect("AVX-512F");
            s.prepare(&out, &fold);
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
                        "width {width} output {o} set {k}: {got} vs {naive}"
                    );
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
