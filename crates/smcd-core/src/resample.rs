//! Resampling schemes: from normalised weights to ancestor indices, allocation-free.
//!
//! Every scheme is unbiased (particle `i` has `N·w_i` offspring in expectation).
//! Systematic and stratified draw one (resp. `N`) uniforms over `N` strata; multinomial
//! draws `N` independent ancestors (as sorted uniforms from exponential spacings, so no
//! sort and no allocation); residual keeps `⌊N·w_i⌋` copies of each particle and draws
//! the remaining `R` multinomially from the residual weights.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result, parse_name};
use crate::rng::Rng;

/// How to draw the new particle set.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Resampling {
    /// One uniform, `N` evenly spaced pointers (lowest variance in practice; the default).
    #[default]
    Systematic,
    /// One uniform per stratum `[i/N, (i+1)/N)`.
    Stratified,
    /// `N` independent draws from the weights.
    Multinomial,
    /// Deterministic `⌊N·w_i⌋` copies, the rest multinomial on the residual weights.
    Residual,
}

impl Resampling {
    const ALL: [Self; 4] = [
        Self::Systematic,
        Self::Stratified,
        Self::Multinomial,
        Self::Residual,
    ];

    /// Parse `"systematic" | "stratified" | "multinomial" | "residual"` (the same as
    /// [`str::parse`], without the error).
    pub fn from_name(name: &str) -> Option<Self> {
        name.parse().ok()
    }

    /// The scheme's name, as [`Display`](std::fmt::Display) writes it and
    /// [`FromStr`](std::str::FromStr) reads it.
    pub fn name(self) -> &'static str {
        match self {
            Self::Systematic => "systematic",
            Self::Stratified => "stratified",
            Self::Multinomial => "multinomial",
            Self::Residual => "residual",
        }
    }
}

impl std::str::FromStr for Resampling {
    type Err = Error;

    /// `"systematic" | "stratified" | "multinomial" | "residual"`; anything else is an
    /// [`Error::InvalidArgument`] naming `resampling` and listing these.
    fn from_str(s: &str) -> Result<Self> {
        parse_name("resampling", s, &Self::ALL, Self::name)
    }
}

impl std::fmt::Display for Resampling {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Fill `ancestors` (length `M`) with indices into `weights` (normalised, summing to 1).
/// `ancestors.len()` may differ from `weights.len()`.
pub fn resample(scheme: Resampling, weights: &[f64], rng: &mut Rng, ancestors: &mut [usize]) {
    match scheme {
        Resampling::Systematic => systematic(weights, rng.uniform(), ancestors),
        Resampling::Stratified => walk(weights, ancestors, |i| i as f64 + rng.uniform()),
        Resampling::Multinomial => multinomial(weights.iter().copied(), 1.0, rng, ancestors),
        Resampling::Residual => residual(weights, rng, ancestors),
    }
}

/// Invert the CDF at the increasing points `point(i) / M`, `i = 0..M`.
fn walk(weights: &[f64], ancestors: &mut [usize], mut point: impl FnMut(usize) -> f64) {
    let m = ancestors.len();
    let n = weights.len();
    let scale = m as f64;
    let mut cum = weights[0] * scale;
    let mut j = 0;
    for (i, a) in ancestors.iter_mut().enumerate() {
        let p = point(i);
        while p >= cum && j + 1 < n {
            j += 1;
            cum += weights[j] * scale;
        }
        *a = j;
    }
}

/// [`walk`] at the points `i + u`, without the walk's branch per point: its inner loop
/// runs zero, one or more times as the weights decide, so when they are spread it
/// mispredicts about once a point. Here each particle `j` counts the points below the
/// running sum `cum_j` (the walk's sums, in its order): points `c_{j-1} .. c_j` are its
/// offspring. It writes `j` into the [`RUN`] slots from `c_{j-1}` whatever its count;
/// the slots past `c_j` are written again by the later particles, whose slots start
/// there, and the rare longer run is filled in a loop. The same ancestors as the walk
/// (tested); for 1000 particles on the Zen 5 machine 2.3 µs against the walk's 7.7 µs
/// at ESS 770, 2.8 against 9.7 µs at ESS 23, and 2.2 against 1.5 µs at ESS 1.
fn systematic(weights: &[f64], u: f64, ancestors: &mut [usize]) {
    crate::kernels::with_simd(
        #[inline(always)]
        || count_offspring(weights, u, ancestors),
    );
}

/// [`systematic`]'s work, a block of particles at a time: their running sums (in the
/// walk's order), their counts (in vector lanes), then their slots.
#[inline(always)]
fn count_offspring(weights: &[f64], u: f64, ancestors: &mut [usize]) {
    let m = ancestors.len();
    let scale = m as f64;
    let last = weights.len() - 1;
    let (mut cum, mut start) = (0.0, 0);
    let (mut sums, mut ends) = ([0.0f64; BLOCK], [0usize; BLOCK]);
    for (b, block) in weights[..last].chunks(BLOCK).enumerate() {
        for (s, &w) in sums.iter_mut().zip(block) {
            cum += w * scale;
            *s = cum;
        }
        for (e, &c) in ends.iter_mut().zip(&sums[..block.len()]) {
            *e = points_below(c, u, m);
        }
        for (j, &end) in (b * BLOCK..).zip(&ends[..block.len()]) {
            // The counts never decrease, but for weights that are not numbers.
            let end = end.max(start);
            if end - start <= RUN && start + RUN <= m {
                ancestors[start..start + RUN].fill(j);
            } else {
                ancestors[start..end].fill(j);
            }
            start = end;
        }
    }
    ancestors[start..].fill(last);
}

/// The particles [`count_offspring`] takes at a time.
const BLOCK: usize = 64;

/// The slots [`systematic`] writes per particle.
const RUN: usize = 8;

/// How many of the points `i as f64 + u`, `i < m`, are below `c` (they increase with
/// `i`). The floor `k` of `c - u` is that count, or one or two less (the points and
/// `c - u` are each off by a rounding), so the points `k` and `k + 1` decide. In `i64`,
/// whose conversions the crate's baseline has (the unsigned ones take a branch), and
/// with no branch.
#[inline(always)]
fn points_below(c: f64, u: f64, m: usize) -> usize {
    let m = m as i64;
    // Saturating, and truncating towards zero: below zero it is 0, at most the count.
    let k = ((c - u) as i64).clamp(0, m);
    let below = |i: i64| i64::from(i < m && (i as f64 + u) < c);
    (k + below(k) + below(k + 1)) as usize
}

/// `M` independent draws from unnormalised weights with total `total`: sorted uniforms
/// are partial sums of `M + 1` exponentials over their total, computed in two passes
/// over a cloned generator so that nothing is stored.
fn multinomial(
    weights: impl Iterator<Item = f64> + Clone,
    total: f64,
    rng: &mut Rng,
    ancestors: &mut [usize],
) {
    let m = ancestors.len();
    if m == 0 {
        return;
    }
    let mut probe = rng.clone();
    let mut sum_e = 0.0;
    for _ in 0..=m {
        sum_e += probe.exponential();
    }
    let mut it = weights.enumerate();
    let (mut j, w0) = it.next().expect("non-empty weights");
    let mut cum = w0 / total;
    let mut s = 0.0;
    for a in ancestors.iter_mut() {
        s += rng.exponential();
        let u = s / sum_e;
        while u >= cum {
            match it.next() {
                Some((k, w)) => {
                    j = k;
                    cum += w / total;
                }
                None => break,
            }
        }
        *a = j;
    }
    rng.exponential(); // keep the generator where the probe left it
}

fn residual(weights: &[f64], rng: &mut Rng, ancestors: &mut [usize]) {
    let m = ancestors.len();
    let scale = m as f64;
    let mut k = 0;
    for (i, &w) in weights.iter().enumerate() {
        let copies = (w * scale).floor() as usize;
        let copies = copies.min(m - k);
        ancestors[k..k + copies].fill(i);
        k += copies;
    }
    let rest = m - k;
    if rest == 0 {
        return;
    }
    let res = weights.iter().map(move |&w| {
        let x = w * scale;
        x - x.floor()
    });
    let total: f64 = res.clone().sum();
    if total > 0.0 {
        multinomial(res, total, rng, &mut ancestors[k..]);
    } else {
        // Rounding left R > 0 with no residual mass: fall back to the weights.
        multinomial(weights.iter().copied(), 1.0, rng, &mut ancestors[k..]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_unknown_names_list_the_accepted_ones() {
        for (scheme, name) in [
            (Resampling::Systematic, "systematic"),
            (Resampling::Stratified, "stratified"),
            (Resampling::Multinomial, "multinomial"),
            (Resampling::Residual, "residual"),
        ] {
            assert_eq!(scheme.to_string(), name);
            assert_eq!(name.parse::<Resampling>().unwrap(), scheme);
            assert_eq!(Resampling::from_name(name), Some(scheme));
        }
        let e = "greedy".parse::<Resampling>().unwrap_err();
        assert_eq!(
            e.to_string(),
            "invalid argument resampling: expected one of \"systematic\", \"stratified\", \"multinomial\", \"residual\", got \"greedy\""
        );
        assert_eq!(Resampling::from_name("Systematic"), None);
    }

    /// The counted systematic resampling against the walk it replaces, ancestor for
    /// ancestor: spread, peaked and one-hot weights, zeros at the ends and in runs,
    /// fewer and more draws than particles, `u` at 0 and just below 1.
    #[test]
    fn systematic_counts_what_the_walk_finds() {
        let mut rng = Rng::from_seed(41);
        for case in 0..600 {
            let n = [1, 2, 5, 64, 1000, 1001][case % 6];
            let m = [n, n, n / 2 + 1, 3 * n][case % 4];
            let mut w: Vec<f64> = match case % 5 {
                0 => (0..n).map(|_| rng.uniform()).collect(),
                1 => (0..n).map(|_| (rng.normal() * 6.0).exp()).collect(),
                2 => (0..n).map(|i| f64::from(u8::from(i == n / 3))).collect(),
                3 => (0..n)
                    .map(|i| if i % 7 < 3 { 0.0 } else { rng.uniform() })
                    .collect(),
                _ => vec![1.0; n],
            };
            if case % 3 == 0 && n > 2 {
                w[0] = 0.0;
                w[n - 1] = 0.0;
            }
            if w.iter().all(|&v| v == 0.0) {
                w[n / 2] = 1.0;
            }
            let total: f64 = w.iter().sum();
            w.iter_mut().for_each(|v| *v /= total);
            let u = match case % 7 {
                0 => 0.0,
                1 => 1.0 - f64::EPSILON,
                _ => rng.uniform(),
            };
            let (mut walked, mut counted) = (vec![0; m], vec![usize::MAX; m]);
            walk(&w, &mut walked, |i| i as f64 + u);
            systematic(&w, u, &mut counted);
            assert_eq!(counted, walked, "case {case}: n {n}, m {m}, u {u}");
        }
    }

    /// Where the running sums fall within a rounding of a point, the counts are checked
    /// against the points themselves: sums at, just below and just above each point.
    #[test]
    fn points_below_counts_exactly_at_the_edges() {
        let mut rng = Rng::from_seed(43);
        for (m, draws) in [(1usize, 200), (7, 200), (1000, 4)] {
            for _ in 0..draws {
                let u = rng.uniform();
                for i in 0..m {
                    let p = i as f64 + u;
                    for c in [p, p.next_down(), p.next_up(), p - 1.0, p + 0.5] {
                        let want = (0..m).filter(|&k| (k as f64 + u) < c).count();
                        assert_eq!(points_below(c, u, m), want, "m {m}, u {u}, c {c}");
                    }
                }
            }
        }
    }

    /// Weights that are not numbers (outside the contract) give ancestors in range, not a
    /// panic.
    #[test]
    fn systematic_stays_in_range_for_weights_that_are_not_numbers() {
        let mut w = vec![0.001; 1000];
        w[500] = f64::NAN;
        let mut a = vec![usize::MAX; 1000];
        resample(Resampling::Systematic, &w, &mut Rng::from_seed(2), &mut a);
        assert!(a.iter().all(|&i| i < 1000));
        assert!(a.windows(2).all(|p| p[0] <= p[1]));
    }

    #[test]
    fn degenerate_weight_takes_everything() {
        for scheme in [
            Resampling::Systematic,
            Resampling::Stratified,
            Resampling::Multinomial,
            Resampling::Residual,
        ] {
            let w = [0.0, 0.0, 1.0, 0.0];
            let mut a = [9; 4];
            resample(scheme, &w, &mut Rng::from_seed(1), &mut a);
            assert_eq!(a, [2, 2, 2, 2], "{scheme:?}");
        }
    }

    #[test]
    fn ancestors_are_sorted_and_in_range() {
        let w = [0.1, 0.2, 0.3, 0.15, 0.25];
        for scheme in [
            Resampling::Systematic,
            Resampling::Stratified,
            Resampling::Multinomial,
        ] {
            let mut a = [0; 50];
            resample(scheme, &w, &mut Rng::from_seed(7), &mut a);
            assert!(a.windows(2).all(|p| p[0] <= p[1]), "{scheme:?} {a:?}");
            assert!(a.iter().all(|&i| i < 5));
        }
    }
}
