//! Weighting: each particle's Gaussian log-likelihood of the observation, added to its
//! log-weight, and the normalisation of the new weights in log space.

use crate::error::{Error, Result};
use crate::kernels::with_simd;

use super::config::SigmaObs;

/// The constants of the Gaussian observation density `N(z; y, diag(σ²))`.
#[derive(Debug, Clone)]
pub(super) struct ObsNoise {
    /// `1 / σ_o²` per output.
    inv_var: Vec<f64>,
    /// `-(n_out / 2) ln 2π - Σ_o ln σ_o`.
    log_norm: f64,
}

impl ObsNoise {
    /// For `sigma` over `n_out` outputs (already validated).
    pub(super) fn new(sigma: &SigmaObs, n_out: usize) -> Self {
        let mut log_norm = -0.5 * n_out as f64 * (2.0 * std::f64::consts::PI).ln();
        let mut inv_var = vec![0.0; n_out];
        for (o, iv) in inv_var.iter_mut().enumerate() {
            let s = match sigma {
                SigmaObs::Scalar(s) => *s,
                SigmaObs::PerOutput(v) => v[o],
            };
            *iv = 1.0 / (s * s);
            log_norm -= s.ln();
        }
        ObsNoise { inv_var, log_norm }
    }

    /// For each particle of a chunk (its predictions `preds`, `n_out` each): the
    /// log-likelihood of `z` (NaN taken as `-∞`), and its new log-weight
    /// `log_weights[k] + log-likelihood` into `new_log_weights[k]`. Returns the chunk's
    /// largest of each.
    pub(super) fn score_chunk(
        &self,
        z: &[f32],
        preds: &[f32],
        log_weights: &[f64],
        new_log_weights: &mut [f64],
    ) -> Largest {
        #[cfg(target_arch = "x86_64")]
        if is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU has AVX-512F.
            return unsafe { self.score_chunk_avx512(z, preds, log_weights, new_log_weights) };
        }
        self.score_with(z, preds, log_weights, new_log_weights, squares)
    }

    /// [`ObsNoise::score_chunk`] with the squared errors summed by [`squares_avx512`].
    ///
    /// # Safety
    /// The CPU must have AVX-512F.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    unsafe fn score_chunk_avx512(
        &self,
        z: &[f32],
        preds: &[f32],
        log_weights: &[f64],
        new_log_weights: &mut [f64],
    ) -> Largest {
        self.score_with(z, preds, log_weights, new_log_weights, |z, y, iv| {
            // SAFETY: this function runs only on AVX-512F.
            unsafe { squares_avx512(z, y, iv) }
        })
    }

    /// The scores, each particle's eight sums of squared errors (see [`squares`]) from
    /// `eight`.
    #[inline(always)]
    fn score_with(
        &self,
        z: &[f32],
        preds: &[f32],
        log_weights: &[f64],
        new_log_weights: &mut [f64],
        eight: impl Fn(&[f32], &[f32], &[f64]) -> [f64; 8],
    ) -> Largest {
        let mut m = Largest::NONE;
        let n_out = z.len();
        for (k, (y, o)) in preds
            .chunks_exact(n_out)
            .zip(new_log_weights.iter_mut())
            .enumerate()
        {
            let acc = eight(z, y, &self.inv_var);
            let sq = lanes_total(&acc);
            let ll = self.log_norm - 0.5 * sq;
            let ll = if ll.is_nan() { f64::NEG_INFINITY } else { ll };
            *o = log_weights[k] + ll;
            m = Largest {
                log_likelihood: m.log_likelihood.max(ll),
                log_weight: m.log_weight.max(*o),
            };
        }
        m
    }
}

/// One particle's squared errors `(z_o - y_o)² / σ_o²` in eight running sums, output `o`
/// into sum `o % 8` in increasing `o` (one sum was a chain of dependent additions, 41 of
/// them for the wide model's outputs); the caller adds them in a fixed tree. Up to two
/// outputs the result is the single sum's.
#[inline(always)]
fn squares(z: &[f32], y: &[f32], inv_var: &[f64]) -> [f64; 8] {
    let mut acc = [0.0f64; 8];
    let (zs, ys, ivs) = (
        z.chunks_exact(8),
        y.chunks_exact(8),
        inv_var.chunks_exact(8),
    );
    let tail = (zs.remainder(), ys.remainder(), ivs.remainder());
    for ((zc, yc), ic) in zs.zip(ys).zip(ivs) {
        for l in 0..8 {
            let e = f64::from(zc[l]) - f64::from(yc[l]);
            acc[l] += e * e * ic[l];
        }
    }
    for (l, ((&zo, &yo), &iv)) in tail.0.iter().zip(tail.1).zip(tail.2).enumerate() {
        let e = f64::from(zo) - f64::from(yo);
        acc[l] += e * e * iv;
    }
    acc
}

/// [`squares`] in one AVX-512 register of eight f64 sums, the same operations lane by lane
/// (so the same bits): the last block's missing lanes load zeros, and adding `+0` to a
/// sum of squares (never `-0`) leaves it as it is. The portable loop, compiled for the
/// baseline CPU, took 44 µs of a 1000-particle step of 41 outputs.
///
/// # Safety
/// The CPU must have AVX-512F.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
unsafe fn squares_avx512(z: &[f32], y: &[f32], inv_var: &[f64]) -> [f64; 8] {
    use std::arch::x86_64::*;
    let n = z.len();
    assert!(y.len() == n && inv_var.len() == n);
    let mut acc = _mm512_setzero_pd();
    let mut o = 0;
    while o < n {
        let lanes = (n - o).min(8);
        let mask = ((1u16 << lanes) - 1) as u8;
        // SAFETY: `lanes` values from `o`, within the three slices (asserted).
        let (zv, yv, iv) = unsafe {
            (
                _mm512_cvtps_pd(masked_f32x8(mask, z.as_ptr().add(o))),
                _mm512_cvtps_pd(masked_f32x8(mask, y.as_ptr().add(o))),
                _mm512_maskz_loadu_pd(mask, inv_var.as_ptr().add(o)),
            )
        };
        let e = _mm512_sub_pd(zv, yv);
        acc = _mm512_add_pd(acc, _mm512_mul_pd(_mm512_mul_pd(e, e), iv));
        o += 8;
    }
    let mut out = [0.0f64; 8];
    // SAFETY: eight lanes into `out`.
    unsafe { _mm512_storeu_pd(out.as_mut_ptr(), acc) };
    out
}

/// Up to eight f32 from `p` under `mask` (zeros elsewhere), in a 256-bit register.
///
/// # Safety
/// The CPU must have AVX-512F; the masked lanes must be readable.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
unsafe fn masked_f32x8(mask: u8, p: *const f32) -> std::arch::x86_64::__m256 {
    use std::arch::x86_64::*;
    // SAFETY: forwarded from the caller; masked-off lanes are not read.
    unsafe { _mm512_castps512_ps256(_mm512_maskz_loadu_ps(u16::from(mask), p)) }
}

/// The largest log-likelihood and new log-weight of some particles.
#[derive(Debug, Clone, Copy)]
pub(super) struct Largest {
    pub(super) log_likelihood: f64,
    pub(super) log_weight: f64,
}

impl Largest {
    /// Of no particle.
    pub(super) const NONE: Largest = Largest {
        log_likelihood: f64::NEG_INFINITY,
        log_weight: f64::NEG_INFINITY,
    };

    /// Of both sets of particles.
    fn max(self, other: Largest) -> Largest {
        Largest {
            log_likelihood: self.log_likelihood.max(other.log_likelihood),
            log_weight: self.log_weight.max(other.log_weight),
        }
    }
}

/// What one weighting found.
#[derive(Debug, Clone, Copy)]
pub(super) struct Weighting {
    /// `log Σ_n exp(new log-weight_n)`: the step's log-evidence increment.
    pub(super) log_sum: f64,
    /// The largest log-likelihood.
    pub(super) max_log_likelihood: f64,
    /// `1 / Σ w²` of the normalised weights.
    pub(super) ess: f64,
}

/// Normalise the new log-weights (chunk maxima in `largest`) into `log_weights` and
/// `weights`, with one exponential per particle: `w_n = e^{l_n - max} / Σ e^{l_m - max}`.
/// Fails, writing nothing, when every log-likelihood is `-∞` or NaN.
pub(super) fn normalise(
    new_log_weights: &[f64],
    largest: &[Largest],
    log_weights: &mut [f64],
    weights: &mut [f64],
) -> Result<Weighting> {
    let all = largest.iter().fold(Largest::NONE, |a, &m| a.max(m));
    if all.log_likelihood == f64::NEG_INFINITY {
        return Err(Error::AllLikelihoodsNonFinite);
    }
    let lmax = all.log_weight;
    // Under the best vector instructions (the crate's baseline is SSE2), in eight partial
    // sums then their fixed-order total: a single running sum would chain a thousand
    // dependent adds. No fused multiply-adds, so every machine gives the same bits.
    let sum = with_simd(
        #[inline(always)]
        || exps_and_total(new_log_weights, lmax, weights),
    );
    let lse = lmax + sum.ln();
    let sum_sq = with_simd(
        #[inline(always)]
        || scale_and_squares(new_log_weights, lse, 1.0 / sum, log_weights, weights),
    );
    Ok(Weighting {
        log_sum: lse,
        max_log_likelihood: all.log_likelihood,
        ess: 1.0 / sum_sq,
    })
}

/// `w = e^{l - lmax}`, returning `Σ w` (by [`LANES`] partial sums).
#[inline(always)]
fn exps_and_total(l: &[f64], lmax: f64, w: &mut [f64]) -> f64 {
    for (w, &l) in w.iter_mut().zip(l) {
        *w = exp_nonpositive(l - lmax);
    }
    lanes_sum(w, |w| w)
}

/// `lw = l - lse` and `w *= inv`, returning `Σ w²` (by [`LANES`] partial sums).
#[inline(always)]
fn scale_and_squares(l: &[f64], lse: f64, inv: f64, lw: &mut [f64], w: &mut [f64]) -> f64 {
    for ((lw, w), &l) in lw.iter_mut().zip(w.iter_mut()).zip(l) {
        *lw = l - lse;
        *w *= inv;
    }
    lanes_sum(w, |w| w * w)
}

/// `Σ f(v)` as [`LANES`] partial sums (value `i` into sum `i mod LANES`) and
/// [`lanes_total`].
#[inline(always)]
fn lanes_sum(v: &[f64], f: impl Fn(f64) -> f64) -> f64 {
    let mut sums = [0.0f64; LANES];
    let rows = v.chunks_exact(LANES);
    let rest = rows.remainder();
    for row in rows {
        for i in 0..LANES {
            sums[i] += f(row[i]);
        }
    }
    for (s, &v) in sums.iter_mut().zip(rest) {
        *s += f(v);
    }
    lanes_total(&sums)
}

/// The partial sums of [`normalise`] and of each particle's squared errors ([`squares`]).
const LANES: usize = 8;

/// `((s0 + s1) + (s2 + s3)) + ((s4 + s5) + (s6 + s7))`.
#[inline(always)]
fn lanes_total(s: &[f64; LANES]) -> f64 {
    ((s[0] + s[1]) + (s[2] + s[3])) + ((s[4] + s[5]) + (s[6] + s[7]))
}

/// `e^x` for `x ≤ 0`, within 2.5e-16 relative error, in operations that vectorise
/// (libm's `exp` is a call per particle: with it the weighting took 9 µs of a 0.18 ms
/// tracking step on the Zen 5 machine, 2 µs this way):
/// `x = n ln 2 + r` with `|r| ≤ ln 2 / 2` (`ln 2` in two parts, so `n ln 2` is exact),
/// `e^r` by its Taylor series to `r^13` (the first omitted term is below 1e-17), times
/// `2^n` built from its bits. Below -708, near where `e^x` leaves the normal numbers (and at
/// `-∞`), it is 0: weights under `e^-708` of the largest, which is 1. NaN stays NaN.
#[inline(always)]
pub(super) fn exp_nonpositive(x: f64) -> f64 {
    // fdlibm's split of ln 2: the high part has 32 trailing zero bits.
    const LN2_HI: f64 = f64::from_bits(0x3FE6_2E42_FEE0_0000);
    const LN2_LO: f64 = f64::from_bits(0x3DEA_39EF_3579_3C76);
    // 1.5 · 2^52: adding it rounds to an integer, kept in the low mantissa bits.
    const ROUND: f64 = 6_755_399_441_055_744.0;
    const FLOOR: f64 = -708.0;
    let xc = if x >= FLOOR { x } else { FLOOR };
    let shifted = xc * std::f64::consts::LOG2_E + ROUND;
    let n = shifted - ROUND;
    let r = (xc - n * LN2_HI) - n * LN2_LO;
    let mut p = INV_FACTORIALS[13];
    for &c in INV_FACTORIALS[1..13].iter().rev() {
        p = p * r + c;
    }
    let e_r = p * r + 1.0;
    // `n` in [-1021, 0]: the low bits of `shifted` hold `n + 2^51` (two's complement
    // below 2^51), and `(n + 1023) << 52` is `2^n`.
    let n_bits = shifted.to_bits().wrapping_sub(ROUND.to_bits());
    let two_n = f64::from_bits(n_bits.wrapping_add(1023) << 52);
    let v = e_r * two_n;
    if x >= FLOOR {
        v
    } else if x < FLOOR {
        0.0
    } else {
        x
    }
}

/// `1 / k!` for `k ≤ 13`.
const INV_FACTORIALS: [f64; 14] = {
    let (mut a, mut f, mut k) = ([1.0; 14], 1.0, 1);
    while k < 14 {
        f *= k as f64;
        a[k] = 1.0 / f;
        k += 1;
    }
    a
};

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    /// The eight-sum log-likelihood against the Gaussian's log density summed naively, for
    /// output counts on each side of eight; a NaN prediction scores `-∞`.
    #[test]
    fn avx512_squares_are_the_portable_ones_bit_for_bit() {
        #[cfg(target_arch = "x86_64")]
        if is_x86_feature_detected!("avx512f") {
            let mut rng = Rng::from_seed(6);
            for n_out in [1, 2, 3, 7, 8, 9, 15, 16, 17, 41, 64, 100] {
                let iv: Vec<f64> = (0..n_out).map(|_| 1.0 / (0.01 + rng.uniform())).collect();
                for case in 0..20 {
                    let z: Vec<f32> = (0..n_out).map(|_| rng.normal() as f32).collect();
                    let mut y: Vec<f32> = (0..n_out).map(|_| (rng.normal() * 3.0) as f32).collect();
                    if case == 1 {
                        y[n_out - 1] = f32::NAN;
                    }
                    if case == 2 {
                        y[0] = f32::INFINITY;
                    }
                    let want = squares(&z, &y, &iv).map(f64::to_bits);
                    // SAFETY: checked above.
                    let got = unsafe { squares_avx512(&z, &y, &iv) }.map(f64::to_bits);
                    assert_eq!(got, want, "{n_out} outputs, case {case}");
                }
            }
        }
    }

    /// The vectorised exponential against libm's over the whole range it serves, at its
    /// edges, and past them (0 below -708 and at -∞, NaN kept).
    #[test]
    fn exp_nonpositive_matches_std_exp() {
        let mut rng = Rng::from_seed(12);
        let check = |x: f64| {
            let (fast, exact) = (exp_nonpositive(x), x.exp());
            assert!(
                (fast - exact).abs() <= 2.5e-16 * exact,
                "exp({x:e}): {fast:e} vs {exact:e}"
            );
        };
        for i in 0..200_000 {
            let scale = [1.0, 10.0, 700.0][i % 3];
            check(-rng.uniform() * scale);
        }
        let half_ln2 = std::f64::consts::LN_2 / 2.0;
        for x in [
            0.0,
            -0.0,
            -1e-300,
            -half_ln2,
            -half_ln2 * (1.0 + 1e-15),
            -1.0,
            -707.9,
            -708.0,
        ] {
            check(x);
        }
        assert_eq!(exp_nonpositive(0.0), 1.0);
        assert_eq!(exp_nonpositive(-708.0 - 1e-9), 0.0);
        assert_eq!(exp_nonpositive(-745.0), 0.0);
        assert_eq!(exp_nonpositive(f64::NEG_INFINITY), 0.0);
        assert!(exp_nonpositive(f64::NAN).is_nan());
    }

    /// Normalising against the naive f64 formulas, for counts on each side of the eight
    /// partial sums, spreads from nearly flat to one dominant weight, with `-∞` entries.
    #[test]
    fn normalise_matches_the_naive_formulas() {
        let mut rng = Rng::from_seed(13);
        for n in [1, 7, 8, 9, 63, 1000, 1001] {
            for spread in [0.01, 5.0, 800.0] {
                let mut l: Vec<f64> = (0..n).map(|_| rng.normal() * spread - 3.0).collect();
                if n > 2 {
                    l[n / 2] = f64::NEG_INFINITY;
                }
                let largest = [Largest {
                    log_likelihood: 0.5,
                    log_weight: l.iter().copied().fold(f64::NEG_INFINITY, f64::max),
                }];
                let (mut lw, mut w) = (vec![0.0; n], vec![0.0; n]);
                let got = normalise(&l, &largest, &mut lw, &mut w).unwrap();
                let lmax = largest[0].log_weight;
                let sum: f64 = l.iter().map(|&x| (x - lmax).exp()).sum();
                let lse = lmax + sum.ln();
                let mut sum_sq = 0.0;
                for k in 0..n {
                    let want = (l[k] - lmax).exp() / sum;
                    sum_sq += want * want;
                    if l[k] - lmax < -708.0 {
                        // Below e^-708 of the largest: zero (see `exp_nonpositive`).
                        assert_eq!(w[k], 0.0);
                    } else {
                        assert!((w[k] - want).abs() <= 1e-14 * want, "{n} {spread} w[{k}]");
                    }
                    if l[k].is_finite() {
                        assert!((lw[k] - (l[k] - lse)).abs() <= 1e-12 * (1.0 + lw[k].abs()));
                    }
                }
                assert!((got.log_sum - lse).abs() <= 1e-13 * (1.0 + lse.abs()));
                assert!((got.ess - 1.0 / sum_sq).abs() <= 1e-12 * got.ess);
                assert_eq!(got.max_log_likelihood, 0.5);
            }
        }
    }

    #[test]
    fn scores_match_the_naive_log_density() {
        let mut rng = Rng::from_seed(5);
        for n_out in [1, 2, 7, 8, 9, 16, 41] {
            let sigma: Vec<f64> = (0..n_out).map(|_| 0.1 + rng.uniform()).collect();
            let noise = ObsNoise::new(&SigmaObs::PerOutput(sigma.clone()), n_out);
            let z: Vec<f32> = (0..n_out).map(|_| rng.normal() as f32).collect();
            let n = 5;
            let mut preds: Vec<f32> = (0..n * n_out).map(|_| rng.normal() as f32).collect();
            preds[4 * n_out + n_out / 2] = f32::NAN;
            let old: Vec<f64> = (0..n).map(|_| rng.normal()).collect();
            let mut new = vec![0.0; n];
            let m = noise.score_chunk(&z, &preds, &old, &mut new);
            let mut best = f64::NEG_INFINITY;
            for k in 0..n {
                let ll: f64 = (0..n_out)
                    .map(|o| {
                        let e = f64::from(z[o]) - f64::from(preds[k * n_out + o]);
                        let s = sigma[o];
                        -0.5 * (2.0 * std::f64::consts::PI).ln() - s.ln() - 0.5 * e * e / (s * s)
                    })
                    .sum();
                if k == 4 {
                    assert_eq!(new[k], f64::NEG_INFINITY, "{n_out} outputs: NaN prediction");
                    continue;
                }
                best = best.max(ll);
                let want = old[k] + ll;
                assert!(
                    (new[k] - want).abs() <= 1e-12 * (1.0 + want.abs()),
                    "{n_out} outputs, particle {k}: {} vs {want}",
                    new[k]
                );
            }
            assert!((m.log_likelihood - best).abs() <= 1e-12 * (1.0 + best.abs()));
        }
    }
}
