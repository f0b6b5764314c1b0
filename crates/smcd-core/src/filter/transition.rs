//! The transition: every mask bit flips independently with probability `q`, drawn by
//! geometric gaps along a chunk's bits; and the flip log, which records a step's flips
//! for the MMSE mask of particles that share ancestors.

use crate::engine::{CHUNK, ChunkMasks};
use crate::kernels::{MASK_AHEAD, prefetch_slice};
use crate::rng::{Domain, Rng, ln_unit, splitmix64};

use super::particles::MaskSet;

/// A flip probability `q` with the constant of its geometric gaps, `1 / ln(1 - q)`.
#[derive(Clone, Copy)]
pub(super) struct FlipProb {
    q: f64,
    inv_log: f64,
}

impl FlipProb {
    pub(super) fn new(q: f64) -> Self {
        FlipProb {
            q,
            inv_log: 1.0 / (-q).ln_1p(),
        }
    }
}

/// Flip each of the first `d` bits of each of the `count` particles in `words` (`wp`
/// words per particle) independently with probability `q`, visiting only the flipped
/// positions. The particles' bits are taken as one string of `count · d` bits, and the gap
/// to the next flip along it is geometric, `⌊ln U / ln(1 - q)⌋`, so a chunk of particles
/// costs one draw per flip (plus one at its end) whatever the number of particles.
/// `on_flip(particle, position, new value)` sees every flip, in increasing particle and
/// position. The uniforms come from the SplitMix64 sequence keyed by
/// `(seed, Transition, step, chunk)`, each a function of its index alone, so the gaps
/// are computed in batches (in vector lanes), and the batch size changes no result.
#[inline(always)]
pub(super) fn flip_chunk(
    words: &mut [u64],
    at: ChunkFlips,
    mut on_flip: impl FnMut(usize, usize, bool),
) {
    let ChunkFlips {
        wp,
        count,
        d,
        flip,
        seed,
        step,
        chunk,
    } = at;
    let FlipProb { q, inv_log } = flip;
    if q <= 0.0 || d == 0 {
        return;
    }
    if q >= 1.0 {
        for k in 0..count {
            for pos in 0..d {
                toggle_bit(&mut words[k * wp..(k + 1) * wp], pos, &mut |p, on| {
                    on_flip(k, p, on)
                });
            }
        }
        return;
    }
    let key = Rng::stream_key(seed, Domain::Transition, step, chunk);
    let total = count * d;
    let mut gaps = [0u64; GAP_BATCH];
    // Batches sized to the expected flips (results do not depend on the size: gap `i`
    // is a function of `i`), so a chunk with few flips computes few gaps.
    let expected = total as f64 * q;
    let batch = ((expected * 1.25) as usize + 16)
        .next_multiple_of(16)
        .min(GAP_BATCH);
    let mut drawn = 0u64;
    let mut next = batch;
    // Global bit index `g` = `k · d + pos`; `end` is the end of particle `k`'s bits.
    let (mut g, mut k, mut end) = (0usize, 0usize, d);
    loop {
        if next == batch {
            // A batch of gaps in one pass that vectorises (hashes, logarithms, floors).
            for (i, gap) in gaps[..batch].iter_mut().enumerate() {
                let v = splitmix64(key.wrapping_add((drawn + i as u64).wrapping_mul(GOLDEN)));
                // U = 2 - [1, 2) is uniform on (0, 1] in steps of 2^-52.
                let u = 2.0 - f64::from_bits((v >> 12) | 0x3FF0_0000_0000_0000);
                // ln U / ln(1 - q) ≥ 0 (u ∈ (0, 1], so ln U ≤ 0, and 1 / ln(1 - q) < 0),
                // huge gaps capped at 2^51 (past any chunk's bits).
                *gap = gap_floor((ln_unit(u) * inv_log).min(GAP_CAP));
            }
            drawn += batch as u64;
            next = 0;
        }
        let skip = gaps[next] as usize;
        next += 1;
        if skip >= total - g {
            return;
        }
        g += skip;
        while g >= end {
            k += 1;
            end += d;
        }
        let pos = g + d - end;
        toggle_bit(&mut words[k * wp..(k + 1) * wp], pos, &mut |p, on| {
            on_flip(k, p, on)
        });
        g += 1;
        if g >= total {
            return;
        }
    }
}

/// Where [`flip_chunk`] works: `count` particles of `wp` words with `d` mask bits each,
/// flipped with `flip` from the stream of `(seed, step, chunk)`.
#[derive(Clone, Copy)]
pub(super) struct ChunkFlips {
    pub(super) wp: usize,
    pub(super) count: usize,
    pub(super) d: usize,
    pub(super) flip: FlipProb,
    pub(super) seed: u64,
    pub(super) step: u64,
    pub(super) chunk: u64,
}

/// The largest gap drawn (2^51): past any chunk's bits, and below 2^52, where
/// [`gap_floor`] holds.
const GAP_CAP: f64 = 2_251_799_813_685_248.0;

/// `⌊g⌋` for `g` in `[-0, 2^51]`, in operations that vectorise without AVX-512 (which
/// alone converts f64 lanes to integers): `g + 2^52` rounds `g` to the nearest integer
/// `r` in the low bits of its mantissa (spacing 1 there), and the floor is `r`, or
/// `r - 1` where `r > g`. Before, a truncating conversion that AVX2 does one lane at a
/// time (the same values below 2^51).
#[inline(always)]
fn gap_floor(g: f64) -> u64 {
    const TWO_52: f64 = 4_503_599_627_370_496.0;
    let r = g + TWO_52;
    r.to_bits().wrapping_sub(TWO_52.to_bits()) - u64::from(r - TWO_52 > g)
}

/// The SplitMix64 increment (the golden ratio in 64 bits).
const GOLDEN: u64 = 0x9E37_79B9_7F4A_7C15;

#[inline(always)]
fn toggle_bit(words: &mut [u64], pos: usize, on_flip: &mut impl FnMut(usize, bool)) {
    let w = &mut words[pos >> 6];
    *w ^= 1 << (pos & 63);
    on_flip(pos, (*w >> (pos & 63)) & 1 == 1);
}

/// Geometric gaps drawn at once by [`flip_chunk`] (a chunk at q = 0.01 takes about 1300).
const GAP_BATCH: usize = 256;

/// One chunk of a step: its masks (copied from their ancestors' by
/// [`StepChunk::from_ancestors`]), flipped by its transition, with each flip passed to
/// `record`.
pub(super) struct StepChunk<'a, R> {
    masks: &'a mut [u64],
    flips: ChunkFlips,
    record: R,
}

impl<'a> StepChunk<'a, ()> {
    /// Chunk `flips.chunk`'s masks start as its particles' current masks in `ancestors`
    /// (after a resampling, their ancestors'); `masks` holds `flips.count` rows.
    pub(super) fn from_ancestors(
        masks: &'a mut [u64],
        ancestors: &MaskSet,
        flips: ChunkFlips,
    ) -> Self {
        let first = flips.chunk as usize * CHUNK;
        let count = masks.len() / flips.wp;
        for (k, words) in masks.chunks_exact_mut(flips.wp).enumerate() {
            if k + MASK_AHEAD < count {
                prefetch_slice(ancestors.particle(first + k + MASK_AHEAD));
            }
            words.copy_from_slice(ancestors.particle(first + k));
        }
        StepChunk {
            masks,
            flips,
            record: (),
        }
    }

    /// The same chunk with its flips written to `log`.
    pub(super) fn logging_into<'l>(self, log: ChunkLog<'l>) -> StepChunk<'a, ChunkLog<'l>> {
        StepChunk {
            masks: self.masks,
            flips: self.flips,
            record: log,
        }
    }
}

/// What sees a chunk's flips besides the engine.
pub(super) trait RecordFlips {
    /// Flip `pos` of particle `k` (of the chunk) to `on`.
    fn flip(&mut self, k: usize, pos: usize, on: bool);
    /// The chunk's flips are done.
    fn done(&mut self);
}

impl RecordFlips for () {
    #[inline(always)]
    fn flip(&mut self, _: usize, _: usize, _: bool) {}
    #[inline(always)]
    fn done(&mut self) {}
}

impl<R: RecordFlips> ChunkMasks for StepChunk<'_, R> {
    const MOVES: bool = true;

    fn count(&self) -> usize {
        self.flips.count
    }

    #[inline(always)]
    fn transition(&mut self, mut on_flip: impl FnMut(usize, usize, bool)) {
        let record = &mut self.record;
        flip_chunk(
            self.masks,
            self.flips,
            #[inline(always)]
            |k, pos, on| {
                on_flip(k, pos, on);
                record.flip(k, pos, on);
            },
        );
        record.done();
    }

    #[inline(always)]
    fn mask(&self, k: usize) -> &[u64] {
        let wp = self.flips.wp;
        &self.masks[k * wp..(k + 1) * wp]
    }
}

/// The flips of a step that shares work between families, chunk by chunk: up to `cap`
/// entries per chunk ([`flip_entry`]); `counts[c]` is `u32::MAX` when chunk `c` overflowed
/// (then the MMSE mask compares its masks instead).
#[derive(Debug, Clone)]
pub(super) struct FlipLog {
    pub(super) entries: Vec<u64>,
    pub(super) counts: Vec<u32>,
    /// Entries per chunk (at least 1).
    pub(super) cap: usize,
}

impl FlipLog {
    /// A log for `chunks` chunks of particles with `d` mask bits flipped with
    /// probability `q`.
    pub(super) fn new(chunks: usize, d: usize, q: f64) -> Self {
        let mut log = FlipLog {
            entries: Vec::new(),
            counts: vec![0; chunks],
            cap: 0,
        };
        log.ensure(d, q);
        log
    }

    /// Room for the mean number of flips per chunk at flip probability `q` plus eight
    /// standard deviations (an overflow falls back to comparing masks), and none when
    /// `q > 1/8`, where correcting flips never pays. Never shrinks.
    pub(super) fn ensure(&mut self, d: usize, q: f64) {
        let cap = if q > 0.125 {
            0
        } else {
            let mean = (CHUNK * d) as f64 * q;
            ((mean + 8.0 * mean.sqrt()).ceil() as usize + 64).min(CHUNK * d)
        };
        if cap > self.cap || self.entries.is_empty() {
            self.cap = self.cap.max(cap).max(1);
            self.entries = vec![0; self.counts.len() * self.cap];
        }
    }

    /// Chunk `c`'s logged flips, or `None` when its log overflowed.
    pub(super) fn chunk(&self, c: usize) -> Option<&[u64]> {
        let count = self.counts[c];
        (count != u32::MAX).then(|| &self.entries[c * self.cap..c * self.cap + count as usize])
    }
}

/// One chunk's part of a [`FlipLog`], as it is written.
pub(super) struct ChunkLog<'a> {
    entries: &'a mut [u64],
    count: &'a mut u32,
    logged: usize,
}

impl<'a> ChunkLog<'a> {
    /// Write into `entries`, and the number written into `count` when done.
    pub(super) fn new(entries: &'a mut [u64], count: &'a mut u32) -> Self {
        ChunkLog {
            entries,
            count,
            logged: 0,
        }
    }
}

impl RecordFlips for ChunkLog<'_> {
    #[inline(always)]
    fn flip(&mut self, k: usize, pos: usize, on: bool) {
        if let Some(e) = self.entries.get_mut(self.logged) {
            *e = flip_entry(k, pos, on);
        }
        self.logged += 1;
    }

    fn done(&mut self) {
        *self.count = if self.logged <= self.entries.len() {
            self.logged as u32
        } else {
            u32::MAX
        };
    }
}

/// A flip-log entry: particle `k` of its chunk, bit position, new value.
#[inline(always)]
fn flip_entry(k: usize, pos: usize, on: bool) -> u64 {
    pos as u64 | ((k as u64) << 32) | (u64::from(on) << 63)
}

/// The particle (of its chunk), bit position and new value of a flip-log entry.
#[inline(always)]
pub(super) fn entry_parts(e: u64) -> (usize, usize, bool) {
    (
        ((e >> 32) as u32 & 0x7fff_ffff) as usize,
        e as u32 as usize,
        e >> 63 == 1,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The magic-number floor against the truncating conversion (the floor for `g ≥ 0`),
    /// at ties, on both sides of integers, across the exponents up to the cap.
    #[test]
    fn gap_floor_is_the_truncation_up_to_the_cap() {
        let mut cases = vec![-0.0, 0.0, f64::MIN_POSITIVE, 0.25, 0.5, 1.0, GAP_CAP];
        for e in 0..=51 {
            let k = (1u64 << e) as f64;
            for base in [k, k + 1.0, k * 1.5, k - 1.0] {
                if (0.0..=GAP_CAP).contains(&base) {
                    cases.extend([
                        base,
                        base + 0.5,
                        base - 0.5,
                        base.next_up(),
                        base.next_down(),
                    ]);
                }
            }
        }
        let mut s = 0x1234_5678_9abc_def0u64;
        for _ in 0..100_000 {
            s = splitmix64(s);
            // Uniform exponents: 2^[0, 51) times a mantissa in [1, 2).
            let m = f64::from_bits((s >> 12) | 0x3FF0_0000_0000_0000);
            cases.push((m * ((1u64 << (s % 51)) as f64)).min(GAP_CAP));
            cases.push(m - 1.0);
        }
        for g in cases.into_iter().filter(|g| (0.0..=GAP_CAP).contains(g)) {
            assert_eq!(gap_floor(g), g as u64, "g = {g:?}");
        }
    }
}
