//! Estimates at a step's weighting: the MMSE mask `Σ_n w_n m_n`, the mixture prediction
//! `Σ_n w_n ŷ_n`, the ESS and the log evidence.

use crate::engine::CHUNK;
use crate::kernels::accumulate_masks;
use crate::team::{Threads, chunks_mut, for_each_chunk_mut, for_each_chunk_mut_also};

use super::particles::{Families, MaskSet};
use super::transition::{FlipLog, entry_parts};

/// What the filter reports about its particles at the last step's weighting.
#[derive(Debug, Clone)]
pub(super) struct Estimates {
    /// The MMSE mask (the particles' mean before the first step).
    pub(super) mmse: Vec<f32>,
    /// The mixture prediction at the last step's input.
    pub(super) mixture: Vec<f32>,
    /// Effective sample size (`N` before the first step).
    pub(super) ess: f64,
    /// `log p(z_{1:t})`.
    pub(super) log_evidence: f64,
    /// The last step's normalised weights (before resampling).
    pub(super) step_weights: Vec<f64>,
    /// The last step's predictions, `N × n_out`.
    pub(super) step_predictions: Vec<f32>,
}

impl Estimates {
    /// For `n` particles of `d` mask bits and `n_out` outputs, before any step.
    pub(super) fn new(n: usize, d: usize, n_out: usize) -> Self {
        Estimates {
            mmse: vec![0.0; d],
            mixture: vec![0.0; n_out],
            ess: n as f64,
            log_evidence: 0.0,
            step_weights: vec![1.0 / n as f64; n],
            step_predictions: vec![0.0; n * n_out],
        }
    }

    /// `self = other` without allocating.
    pub(super) fn copy_from(&mut self, other: &Estimates) {
        self.mmse.copy_from_slice(&other.mmse);
        self.mixture.copy_from_slice(&other.mixture);
        self.ess = other.ess;
        self.log_evidence = other.log_evidence;
        self.step_weights.copy_from_slice(&other.step_weights);
        self.step_predictions
            .copy_from_slice(&other.step_predictions);
    }
}

/// Outputs per item of [`weighted_prediction`] on AVX-512: three registers of f64 sums,
/// so that the quadruped's 41 outputs are two items (one of 41 took 5.6 µs of a 280 µs
/// step with the other thread idle).
#[cfg(target_arch = "x86_64")]
const MIXTURE_ITEM: usize = 24;

/// `out[o] = Σ_n w_n preds[n][o]`, summed over particles in order. On AVX-512 (for eight
/// outputs or more), up to [`MIXTURE_ITEM`] outputs' sums run side by side, particle by
/// particle, eight f64 lanes a register: one output's sum after the other is one chain of
/// dependent additions (for 1000 particles of 41 outputs, 41 000 of them: 23 µs on the
/// project's machine, against 5 µs side by side). Items of more outputs run in parallel when
/// there are many products. Each output's additions (a product rounded to f64, then the
/// sum), and so its value, are the same on every path, item and thread.
pub(super) fn weighted_prediction(
    threads: Threads<'_>,
    preds: &[f32],
    weights: &[f64],
    n_out: usize,
    out: &mut [f32],
) {
    #[cfg(target_arch = "x86_64")]
    if mixture_in_items(n_out) {
        let threads = threads.pool_only_if(weights.len() * n_out >= 1 << 17);
        for_each_chunk_mut(
            threads,
            chunks_mut(&mut out[..n_out], MIXTURE_ITEM),
            |i, out| {
                let at = (preds, weights, n_out, i * MIXTURE_ITEM);
                // SAFETY: the CPU has AVX-512F.
                unsafe {
                    // An item holds at most MIXTURE_ITEM = 24 outputs: three registers.
                    match out.len().div_ceil(8) {
                        1 => mixture_sums_avx512::<1>(at, out),
                        2 => mixture_sums_avx512::<2>(at, out),
                        _ => mixture_sums_avx512::<3>(at, out),
                    }
                }
            },
        );
        return;
    }
    let _ = threads;
    // Each output's sum in particle order, up to eight outputs side by side (one pass,
    // and their adds do not wait on each other).
    for (group, out) in out[..n_out].chunks_mut(8).enumerate() {
        let first = 8 * group;
        let mut sums = [0.0f64; 8];
        for (row, &w) in preds.chunks_exact(n_out).zip(weights) {
            for (s, &y) in sums.iter_mut().zip(&row[first..first + out.len()]) {
                *s += w * f64::from(y);
            }
        }
        for (o, &s) in out.iter_mut().zip(&sums) {
            *o = s as f32;
        }
    }
}

/// Whether [`weighted_prediction`] of `n_out` outputs runs in items of outputs that can
/// run in parallel (else it is one sequential loop, cheap enough to be another part's
/// extra item).
pub(super) fn mixture_in_items(n_out: usize) -> bool {
    #[cfg(target_arch = "x86_64")]
    return n_out >= 8 && is_x86_feature_detected!("avx512f");
    #[cfg(not(target_arch = "x86_64"))]
    false
}

/// One item of [`weighted_prediction`]: outputs `o0 .. o0 + out.len()` (at most `8 V`, more
/// than `8 (V - 1)`) of `(preds, weights, n_out, o0)`, in `V` registers of sums, the last
/// one's lanes past the item loaded as zeros.
///
/// # Safety
/// The CPU must have AVX-512F.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn mixture_sums_avx512<const V: usize>(
    (preds, weights, n_out, o0): (&[f32], &[f64], usize, usize),
    out: &mut [f32],
) {
    use std::arch::x86_64::*;
    let len = out.len();
    assert!(len <= 8 * V && len > 8 * (V - 1) && o0 + len <= n_out);
    assert!(8 * V <= MIXTURE_ITEM);
    assert!(preds.len() >= weights.len() * n_out);
    let last = (1u16 << (len - 8 * (V - 1))) - 1;
    let mut acc = [_mm512_setzero_pd(); V];
    for (n, &w) in weights.iter().enumerate() {
        let wv = _mm512_set1_pd(w);
        // SAFETY: the row's outputs `o0 .. o0 + len` are within `preds` (asserted); the
        // last register reads only its `len - 8 (V - 1)` lanes.
        let row = unsafe { preds.as_ptr().add(n * n_out + o0) };
        for (v, a) in acc.iter_mut().enumerate() {
            let mask = if v + 1 == V { last } else { 0xFF };
            let p = unsafe { _mm512_maskz_loadu_ps(mask, row.add(8 * v)) };
            let p = _mm512_cvtps_pd(_mm512_castps512_ps256(p));
            *a = _mm512_add_pd(*a, _mm512_mul_pd(wv, p));
        }
    }
    let mut sums = [0.0f64; MIXTURE_ITEM];
    for (v, a) in acc.iter().enumerate() {
        // SAFETY: 8 lanes at `8 v`, `8 (v + 1) <= MIXTURE_ITEM` (asserted).
        unsafe { _mm512_storeu_pd(sums.as_mut_ptr().add(8 * v), *a) };
    }
    for (o, &s) in out.iter_mut().zip(&sums) {
        *o = s as f32;
    }
}

/// Words of a mask per block of the MMSE accumulation: 512 bits, one cache line of each
/// particle's mask and a 4 KiB accumulator.
const MEAN_BLOCK_WORDS: usize = 8;

/// Run `block(first word, accumulator, outputs)` over blocks of `MEAN_BLOCK_WORDS` mask
/// words, in parallel when the work is large enough. `block` adds into the zeroed
/// accumulator (64 per word) in a fixed order, independent of the split; the accumulator
/// is then written out as f32, within [0, 1].
fn for_each_mean_block(
    threads: Threads<'_>,
    out: &mut [f32],
    d: usize,
    work_words: usize,
    block: impl Fn(usize, &mut [f64]) + Sync,
    also: impl FnOnce() + Send,
) {
    let bits = 64 * MEAN_BLOCK_WORDS;
    let threads = threads.pool_only_if(work_words >= 8192);
    for_each_chunk_mut_also(
        threads,
        chunks_mut(&mut out[..d], bits),
        |b, out| {
            let mut acc = [0.0f64; 64 * MEAN_BLOCK_WORDS];
            let acc = &mut acc[..out.len().div_ceil(64) * 64];
            block(b * MEAN_BLOCK_WORDS, acc);
            // A mean of bits under weights that sum to 1, kept in [0, 1] against the sums'
            // rounding (on AVX-512 the weights are summed in f32 blocks).
            for (o, &a) in out.iter_mut().zip(acc.iter()) {
                *o = (a as f32).clamp(0.0, 1.0);
            }
        },
        also,
    );
}

/// `out[j] = Σ_n w_n m_n[j]`, summed over particles in order for every `j`; `also` runs as
/// one more item of the same parallel part.
pub(super) fn weighted_mask_mean(
    threads: Threads<'_>,
    masks: &MaskSet,
    weights: &[f64],
    d: usize,
    out: &mut [f32],
    also: impl FnOnce() + Send,
) {
    let wp = masks.words_per();
    let block = |first: usize, acc: &mut [f64]| {
        accumulate_masks(acc, first, weights.len(), |n| {
            (masks.particle(n), weights[n])
        });
    };
    for_each_mean_block(threads, out, d, weights.len() * wp, block, also);
}

/// The same mean when particles share ancestors: each family's summed weight times the
/// family's mask, then each particle's flipped bits corrected by ± its weight, from the
/// flip log (or, for a chunk whose log overflowed, by comparing its masks). Four items,
/// each into its own accumulator of `acc` (`4 × 64 · words`): the families over the first
/// and over the second half of the mask words, and the flips of the first and second half
/// of the chunks; per unit, its families' sum and the two flip sums are then added in that
/// order (so the split changes no result). `also` runs as a fifth item.
#[allow(clippy::too_many_arguments)]
pub(super) fn family_mask_mean(
    threads: Threads<'_>,
    before: &MaskSet,
    after: &MaskSet,
    families: &Families,
    flips: &FlipLog,
    weights: &[f64],
    d: usize,
    acc: &mut [f64],
    out: &mut [f32],
    also: impl FnOnce() + Send,
) {
    let wp = before.words_per();
    let bits = wp * 64;
    let chunks = flips.counts.len();
    let half = chunks.div_ceil(2);
    // The families' words split at `split`: items 0 and 1.
    let split = wp.div_ceil(2);
    let parts = chunks_mut(&mut acc[..4 * bits], bits);
    let items = |item: usize, acc: &mut [f64]| {
        acc.fill(0.0);
        if item < 2 {
            let words = if item == 0 { 0..split } else { split..wp };
            let reps = &families.representatives;
            accumulate_masks(
                &mut acc[64 * words.start..64 * words.end],
                words.start,
                reps.len(),
                |s| (before.particle(reps[s] as usize), families.weights[s]),
            );
            return;
        }
        let range = if item == 2 { 0..half } else { half..chunks };
        for c in range {
            let first = c * CHUNK;
            if let Some(entries) = flips.chunk(c) {
                for &e in entries {
                    // Branch-free: the bit's new value gives the sign of the weight.
                    let (k, pos, on) = entry_parts(e);
                    let wn = weights[first + k];
                    let signed = f64::from_bits(wn.to_bits() ^ (u64::from(!on) << 63));
                    acc[pos] += signed;
                }
                continue;
            }
            for n in first..(first + CHUNK).min(weights.len()) {
                let wn = weights[n];
                for (i, (&nw, &ow)) in after.particle(n).iter().zip(before.particle(n)).enumerate()
                {
                    let mut diff = nw ^ ow;
                    while diff != 0 {
                        let b = diff.trailing_zeros() as usize;
                        diff &= diff - 1;
                        acc[i * 64 + b] += if (nw >> b) & 1 == 1 { wn } else { -wn };
                    }
                }
            }
        }
    };
    for_each_chunk_mut_also(threads, parts, items, also);
    let (family_lo, rest) = acc.split_at(bits);
    let (family_hi, rest) = rest.split_at(bits);
    let (first_half, second_half) = rest.split_at(bits);
    // The families' sums are in their item's words: below `64 · split` from item 0.
    let cut = (64 * split).min(d);
    let total = |family: &[f64], range: std::ops::Range<usize>, out: &mut [f32]| {
        for (((o, &f), &a), &b) in out
            .iter_mut()
            .zip(&family[range.clone()])
            .zip(&first_half[range.clone()])
            .zip(&second_half[range])
        {
            *o = ((f + a + b) as f32).clamp(0.0, 1.0);
        }
    };
    let (lo, hi) = out[..d].split_at_mut(cut);
    // Element by element, under the best vector instructions: the same values.
    crate::kernels::with_simd(
        #[inline(always)]
        || {
            total(family_lo, 0..cut, lo);
            total(family_hi, cut..d, hi);
        },
    );
}
#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::{Domain, Rng};

    /// The mixture prediction against one output's sum after the other, in particle
    /// order: the same bits for widths below, at and around the register and item widths
    /// (and beyond one item, where items may run in parallel), and weights spanning many
    /// magnitudes.
    #[test]
    fn mixture_prediction_matches_the_sums_in_particle_order() {
        let mut rng = Rng::stream(4, Domain::User, 0, 0);
        for n_out in [1, 2, 7, 8, 9, 16, 41, 63, 64, 65, 130] {
            for n in [1, 37, 1000] {
                let preds: Vec<f32> = (0..n * n_out).map(|_| rng.normal() as f32).collect();
                let raw: Vec<f64> = (0..n).map(|_| (rng.normal() * 20.0).exp()).collect();
                let total: f64 = raw.iter().sum();
                let weights: Vec<f64> = raw.iter().map(|w| w / total).collect();
                let want: Vec<f32> = (0..n_out)
                    .map(|o| {
                        let mut s = 0.0f64;
                        for (i, &w) in weights.iter().enumerate() {
                            s += w * f64::from(preds[i * n_out + o]);
                        }
                        s as f32
                    })
                    .collect();
                for threads in [Threads::Seq, Threads::Pool] {
                    let mut out = vec![f32::NAN; n_out];
                    weighted_prediction(threads, &preds, &weights, n_out, &mut out);
                    let (got, want): (Vec<u32>, Vec<u32>) = out
                        .iter()
                        .zip(&want)
                        .map(|(a, b)| (a.to_bits(), b.to_bits()))
                        .unzip();
                    assert_eq!(got, want, "{n} particles, {n_out} outputs");
                }
            }
        }
    }
}
