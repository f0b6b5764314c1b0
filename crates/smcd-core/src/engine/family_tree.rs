//! Which families' bases are evaluated and which are corrected from another's.
//!
//! After a resampling the families are the distinct ancestors, and those are related:
//! two that descend from one particle of a few steps back differ only in the bits their
//! transitions flipped since (about `2 g q w` bits for a common ancestor `g` steps back),
//! while evaluating a base reads every active unit. So the first family of each group
//! with a common ancestor (a *root*, where none is found) is evaluated, and each other
//! family starts from the base of the first family sharing its nearest ancestor and is
//! corrected by `± fold_j W[:, j]` at each active bit where their masks differ. The
//! differences come from the masks themselves, so the lineage only picks which family to
//! start from: a wrong or missing one costs time, never a value.
//!
//! Family `f`'s reference `r` is the first family (lowest index) in its group at the
//! lowest level `l` where `f` is not itself the first; `r` is then the first of its own
//! groups up to level `l`, so its reference is at a higher level, or it is a root. The
//! bases are evaluated in *stages*: the roots, then the families referring at the top
//! level, down to level 1 (siblings), each stage's references already computed. Slots
//! hold the bases in that order, so each stage writes one contiguous range.

use crate::mlp::MaskEntry;
use crate::team::{Threads, chunks_mut, for_each_chunk_mut};

use super::chunk::{ChunkMasks, Families};

/// Levels of common ancestors looked for (the grandparents' generation is level 2).
pub(super) const MAX_LEVELS: usize = 4;

/// The least cost of a correction from a reference, in units evaluated (see
/// [`FamilyTree::build`]): it bounds the differences kept.
pub(super) const MIN_FLIP_COST: usize = 8;

/// Families per parallel item of the differences.
const DIFF_ITEM: usize = 32;

/// No family (an unset group, or a root's reference).
const NONE: u32 = u32::MAX;

/// The families' evaluation order and references at one input.
#[derive(Debug, Default)]
pub(super) struct FamilyTree {
    /// Family `f`'s slot in the bases.
    slot_of: Vec<u32>,
    /// The family in each slot.
    family_at: Vec<u32>,
    /// The slot of each slot's reference ([`NONE`] for a root).
    reference: Vec<u32>,
    /// Where each stage's slots end: the roots, then levels `MAX_LEVELS ..= 1`.
    stage_ends: [usize; MAX_LEVELS + 1],
    /// Scratch: each family's ancestor at each level, and the first family of each
    /// ancestor at each level (all [`NONE`] between builds).
    keys: Vec<u32>,
    first_of: Vec<u32>,
    /// Scratch: each family's stage (0: root, else its level) and reference family.
    stage: Vec<u8>,
    ref_family: Vec<u32>,
    /// The bits where each family's mask differs from its reference's, at active units,
    /// in increasing bit: `bit << 1 | value`, family `f`'s `flip_len[f]` of them from
    /// `f · stride` (none for a root), `stride` the last build's budget.
    flips: Vec<u32>,
    flip_len: Vec<u32>,
    stride: usize,
}

impl FamilyTree {
    /// Room for up to `n` families with ancestor ids below `n`, over a first masked
    /// activation of `width` units.
    pub(super) fn new(n: usize, width: usize) -> Self {
        FamilyTree {
            // A stretch per family of at least any budget (`width / MIN_FLIP_COST`).
            flips: vec![0; n * (width / MIN_FLIP_COST + 1)],
            flip_len: vec![0; n],
            stride: 1,
            slot_of: vec![0; n],
            family_at: vec![0; n],
            reference: vec![NONE; n],
            stage_ends: [0; MAX_LEVELS + 1],
            keys: vec![0; n * MAX_LEVELS],
            first_of: vec![NONE; n * MAX_LEVELS],
            stage: vec![0; n],
            ref_family: vec![NONE; n],
        }
    }

    /// Relate `families`: each one's reference, if it has one whose mask differs from
    /// its own in few enough of the `active_bits` (the active units' bits of the first
    /// masked activation, in mask words): at most `active / flip_cost` of them, a
    /// correction costing about `flip_cost` units of an evaluation (at least
    /// [`MIN_FLIP_COST`]; `None`: every family a root). Then the slots in stage order.
    /// The differences are found as `threads` says (the same, whatever they are).
    pub(super) fn build(
        &mut self,
        families: &Families<'_>,
        flip_cost: Option<usize>,
        active_bits: &[u64],
        active: usize,
        threads: Threads<'_>,
    ) {
        let count = families.count;
        // Only the words that hold active bits (those of the first masked activation).
        let w0 = active_bits.iter().position(|&w| w != 0).unwrap_or(0);
        let w1 = active_bits
            .iter()
            .rposition(|&w| w != 0)
            .map_or(w0, |w| w + 1);
        let (active_bits, words) = (&active_bits[w0..w1], w0..w1);
        let levels = if flip_cost.is_some() {
            families.generations.saturating_sub(1).min(MAX_LEVELS)
        } else {
            0
        };
        let n = self.slot_of.len();
        debug_assert!(count <= n);
        self.flip_len[..count].fill(0);
        if levels == 0 {
            for f in 0..count {
                (self.slot_of[f], self.family_at[f]) = (f as u32, f as u32);
                self.reference[f] = NONE;
            }
            self.stage_ends = [count; MAX_LEVELS + 1];
            return;
        }
        // Level by level (`keys[l · n + f]`), each from the level below.
        let keys = &mut self.keys[..levels * n];
        for l in 0..levels {
            let parents = (families.parents)(l + 1);
            let (below, level) = keys.split_at_mut(l * n);
            let level = &mut level[..count];
            if l == 0 {
                for (f, k) in level.iter_mut().enumerate() {
                    *k = parents[(families.origin)(f) as usize];
                }
            } else {
                for (k, &a) in level.iter_mut().zip(&below[(l - 1) * n..]) {
                    *k = parents[a as usize];
                }
            }
            // The first family of each group (`NONE` above every family), without a
            // branch: whether a family comes first is a coin toss where groups are small.
            let first = &mut self.first_of[l * n..(l + 1) * n];
            for (f, &k) in level.iter().enumerate() {
                let k = k as usize;
                first[k] = first[k].min(f as u32);
            }
        }
        for f in 0..count {
            // The lowest level where `f` is not the first (selects, not branches).
            let (mut stage, mut r) = (0u8, NONE);
            for l in 0..levels {
                let g = self.first_of[l * n + keys[l * n + f] as usize];
                let found = stage == 0 && g != f as u32;
                stage = if found { l as u8 + 1 } else { stage };
                r = if found { g } else { r };
            }
            self.stage[f] = stage;
            self.ref_family[f] = r;
        }
        for l in 0..levels {
            let first = &mut self.first_of[l * n..(l + 1) * n];
            for &k in &keys[l * n..l * n + count] {
                first[k as usize] = NONE;
            }
        }
        // The differences, counted first (word by word, without a branch) and listed only
        // for a family within the budget (a root after all past it), each family's in its
        // own stretch of `flips`: items of families, independent of one another.
        let budget = active / flip_cost.unwrap_or(usize::MAX).max(MIN_FLIP_COST);
        self.stride = budget.max(1);
        let stride = self.stride;
        let vbmi2 = has_vbmi2();
        for_each_chunk_mut(
            threads.pool_only_if(count >= 4 * DIFF_ITEM),
            (
                chunks_mut(&mut self.flips[..count * stride], DIFF_ITEM * stride),
                chunks_mut(&mut self.flip_len[..count], DIFF_ITEM),
                chunks_mut(&mut self.stage[..count], DIFF_ITEM),
                chunks_mut(&mut self.ref_family[..count], DIFF_ITEM),
            ),
            |i, (flips, lens, stages, refs)| {
                for (k, (len, (stage, r))) in
                    lens.iter_mut().zip(stages.iter_mut().zip(refs)).enumerate()
                {
                    if *r == NONE {
                        continue;
                    }
                    let f = i * DIFF_ITEM + k;
                    let (own, other) = ((families.mask)(f), (families.mask)(*r as usize));
                    let (own, other) = (&own[words.clone()], &other[words.clone()]);
                    let d: usize = own
                        .iter()
                        .zip(other)
                        .zip(active_bits)
                        .map(|((&x, &y), &m)| ((x ^ y) & m).count_ones() as usize)
                        .sum();
                    if d > budget {
                        (*stage, *r) = (0, NONE);
                    } else {
                        let out = &mut flips[k * stride..k * stride + d];
                        differing_bits(own, other, active_bits, w0, out, vbmi2);
                        *len = d as u32;
                    }
                }
            },
        );
        // Slots: the roots, then the stages from the top level down, each in family order.
        let mut ends = [0usize; MAX_LEVELS + 1];
        for &stage in &self.stage[..count] {
            ends[stage_index(stage)] += 1;
        }
        let mut next = 0;
        for e in &mut ends {
            next += *e;
            *e = next;
        }
        self.stage_ends = ends;
        let mut start: [usize; MAX_LEVELS + 1] =
            std::array::from_fn(|i| if i == 0 { 0 } else { ends[i - 1] });
        for f in 0..count {
            let i = stage_index(self.stage[f]);
            self.slot_of[f] = start[i] as u32;
            self.family_at[start[i]] = f as u32;
            start[i] += 1;
        }
        for s in 0..count {
            let r = self.ref_family[self.family_at[s] as usize];
            self.reference[s] = if r == NONE {
                NONE
            } else {
                self.slot_of[r as usize]
            };
        }
    }

    /// Slot `s`'s differences from its reference (`bit << 1 | value`, increasing bit).
    #[inline]
    pub(super) fn flips(&self, s: usize) -> &[u32] {
        let f = self.family_at[s] as usize;
        let start = f * self.stride;
        &self.flips[start..start + self.flip_len[f] as usize]
    }

    /// Family `f`'s slot.
    #[inline]
    pub(super) fn slot_of(&self, f: usize) -> usize {
        self.slot_of[f] as usize
    }

    /// The family in slot `s`.
    #[inline]
    pub(super) fn family_at(&self, s: usize) -> usize {
        self.family_at[s] as usize
    }

    /// Slot `s`'s reference slot (not for a root).
    #[inline]
    pub(super) fn reference(&self, s: usize) -> usize {
        debug_assert!(self.reference[s] != NONE);
        self.reference[s] as usize
    }

    /// The stages' slot ranges: the roots first, then the stages whose references lie in
    /// the ranges before them (empty ones included).
    pub(super) fn stages(&self) -> impl Iterator<Item = std::ops::Range<usize>> + '_ {
        (0..=MAX_LEVELS).map(|i| {
            let start = if i == 0 { 0 } else { self.stage_ends[i - 1] };
            start..self.stage_ends[i]
        })
    }
}

/// The active units' bits of the first masked activation `first` (`fold_j ≠ 0` for the
/// listed `active` units) in mask words, into `bits` (cleared first).
pub(super) fn active_bits(first: &MaskEntry, active: &[u32], bits: &mut [u64]) {
    bits.fill(0);
    for &j in active {
        let i = first.offset + j as usize;
        bits[i >> 6] |= 1 << (i & 63);
    }
}

/// The bits set in `(own ^ other) & active`, word `i` of the slices being mask word
/// `w0 + i`, as `bit << 1 | own's value` in increasing bit, into `out`, which holds exactly
/// as many (a panic otherwise). On AVX-512 VBMI2 a word's bits are compressed in one
/// instruction, where a scan takes a mispredicted branch at most words.
/// `vbmi2`: [`has_vbmi2`]'s answer.
fn differing_bits(
    own: &[u64],
    other: &[u64],
    active: &[u64],
    w0: usize,
    out: &mut [u32],
    vbmi2: bool,
) {
    assert!(own.len() == other.len() && own.len() == active.len());
    #[cfg(target_arch = "x86_64")]
    if vbmi2 {
        assert!(has_vbmi2());
        // SAFETY: the CPU has AVX-512F, BW and VBMI2 (just asserted).
        return unsafe { differing_bits_avx512(own, other, active, w0, out) };
    }
    let _ = vbmi2;
    let mut n = 0;
    for (i, ((&x, &y), &m)) in own.iter().zip(other).zip(active).enumerate() {
        let mut d = (x ^ y) & m;
        assert!(
            n + d.count_ones() as usize <= out.len(),
            "differing bits counted wrong"
        );
        let w = (w0 + i) as u32;
        while d != 0 {
            let b = d.trailing_zeros();
            out[n] = ((w * 64 + b) << 1) | ((x >> b) & 1) as u32;
            n += 1;
            d &= d - 1;
        }
    }
    assert_eq!(n, out.len(), "differing bits counted wrong");
}

/// Whether the CPU has AVX-512F, BW and VBMI2 (for [`differing_bits`]).
fn has_vbmi2() -> bool {
    #[cfg(target_arch = "x86_64")]
    return is_x86_feature_detected!("avx512vbmi2") && is_x86_feature_detected!("avx512bw");
    #[cfg(not(target_arch = "x86_64"))]
    false
}

/// Stage `stage`'s index among the stages: the roots (stage 0) first, then levels
/// `MAX_LEVELS ..= 1`.
fn stage_index(stage: u8) -> usize {
    if stage == 0 {
        0
    } else {
        MAX_LEVELS + 1 - stage as usize
    }
}

/// [`differing_bits`] by byte compression: a word's 64 candidate entries `2 b + x_b` (at
/// most 127, one byte each) compressed under its differing bits, widened to `u32` 16 at a
/// time and offset by the word's `128 w`.
///
/// # Safety
/// The CPU must have AVX-512F, BW and VBMI2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512vbmi2")]
unsafe fn differing_bits_avx512(
    own: &[u64],
    other: &[u64],
    active: &[u64],
    w0: usize,
    out: &mut [u32],
) {
    use std::arch::x86_64::*;
    let twice: [u8; 64] = std::array::from_fn(|b| 2 * b as u8);
    // SAFETY: 64 bytes read from a 64-byte array.
    let twice = unsafe { _mm512_loadu_si512(twice.as_ptr().cast()) };
    let one = _mm512_set1_epi8(1);
    let mut n = 0;
    for (i, ((&x, &y), &m)) in own.iter().zip(other).zip(active).enumerate() {
        let d = (x ^ y) & m;
        let k = d.count_ones() as usize;
        assert!(n + k <= out.len(), "differing bits counted wrong");
        let entries = _mm512_maskz_compress_epi8(d, _mm512_mask_add_epi8(twice, x, twice, one));
        let word = _mm512_set1_epi32(((w0 + i) * 128) as i32);
        let widen = |e: __m128i| _mm512_add_epi32(_mm512_cvtepu8_epi32(e), word);
        let lanes = |g: usize| ((1u32 << (k - g).min(16)) - 1) as __mmask16;
        // SAFETY: `min(k, 16)` entries written from `out[n]`, below `out.len()` by the
        // assertion above.
        unsafe {
            let v = widen(_mm512_castsi512_si128(entries));
            _mm512_mask_storeu_epi32(out.as_mut_ptr().add(n).cast(), lanes(0), v);
        }
        if k > 16 {
            let mut bytes = [0u8; 64];
            // SAFETY: 64 bytes written into a 64-byte array.
            unsafe { _mm512_storeu_si512(bytes.as_mut_ptr().cast(), entries) };
            for g in (16..k).step_by(16) {
                // SAFETY: 16 bytes read at `g < 64`; `min(k - g, 16)` entries written from
                // `out[n + g]`, below `out.len()` as above.
                unsafe {
                    let v = widen(_mm_loadu_si128(bytes.as_ptr().add(g).cast()));
                    _mm512_mask_storeu_epi32(out.as_mut_ptr().add(n + g).cast(), lanes(g), v);
                }
            }
        }
        n += k;
    }
    assert_eq!(n, out.len(), "differing bits counted wrong");
}

/// A stage's families as a chunk whose "transition" flips each family's mask from its
/// reference's to its own, at the active bits where they differ, so that the particles'
/// corrections ([`super::corrections::Corrections::apply`]) correct a copy of the
/// reference's base into the family's.
pub(super) struct Differences<'a, 'm> {
    /// The stage's first slot in this chunk, and how many.
    pub(super) first: usize,
    pub(super) count: usize,
    pub(super) tree: &'a FamilyTree,
    pub(super) families: &'a Families<'m>,
}

impl ChunkMasks for Differences<'_, '_> {
    const MOVES: bool = true;

    fn count(&self) -> usize {
        self.count
    }

    #[inline(always)]
    fn transition(&mut self, mut on_flip: impl FnMut(usize, usize, bool)) {
        for k in 0..self.count {
            for &e in self.tree.flips(self.first + k) {
                on_flip(k, (e >> 1) as usize, e & 1 == 1);
            }
        }
    }

    fn mask(&self, k: usize) -> &[u64] {
        (self.families.mask)(self.tree.family_at(self.first + k))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    /// The bits set in `a ^ b` and in `active_bits`.
    fn differing(a: &[u64], b: &[u64], active_bits: &[u64]) -> usize {
        a.iter()
            .zip(b)
            .zip(active_bits)
            .map(|((&x, &y), &m)| ((x ^ y) & m).count_ones() as usize)
            .sum()
    }

    /// A random lineage of `n` particles over `gens` generations (few ancestors each, so
    /// that families share them), `count` families with distinct origins, and masks of
    /// `words` words descending along it: each generation flips a few bits of its
    /// ancestor's (so related families differ in few bits), one family in five given a
    /// mask of its own.
    struct Case {
        origins: Vec<u32>,
        parents: Vec<Vec<u32>>,
        masks: Vec<Vec<u64>>,
    }

    fn case(rng: &mut Rng, n: usize, count: usize, gens: usize, words: usize) -> Case {
        let parents: Vec<Vec<u32>> = (0..gens)
            .map(|_| (0..n).map(|_| rng.below(n as u64 / 6 + 1) as u32).collect())
            .collect();
        let mut origins: Vec<u32> = (0..n as u32).collect();
        for i in 0..n {
            origins.swap(i, i + rng.below((n - i) as u64) as usize);
        }
        origins.truncate(count);
        // The masks of the oldest generation's ids, then each generation's from its
        // parent's with two flipped bits.
        let random_mask = |rng: &mut Rng| (0..words).map(|_| rng.next_u64()).collect::<Vec<_>>();
        let mut masks: Vec<Vec<u64>> = (0..n).map(|_| random_mask(rng)).collect();
        for g in (1..gens).rev() {
            masks = (0..n)
                .map(|a| {
                    let mut m = masks[parents[g][a] as usize].clone();
                    for _ in 0..2 {
                        let b = rng.below(words as u64 * 64) as usize;
                        m[b / 64] ^= 1 << (b % 64);
                    }
                    m
                })
                .collect();
        }
        let masks = origins
            .iter()
            .enumerate()
            .map(|(f, &a)| {
                if f % 5 == 4 {
                    random_mask(rng)
                } else {
                    masks[a as usize].clone()
                }
            })
            .collect();
        Case {
            origins,
            parents,
            masks,
        }
    }

    /// The tree against its definition computed by hand: each family's reference is the
    /// lowest-indexed family sharing its ancestor at the lowest level where it is not the
    /// lowest itself, unless their masks differ in more active bits than the budget (then,
    /// as without a relative, a root); slots are the roots, then the stages from the top
    /// level down, each in family order; every reference sits in an earlier stage; and
    /// the differences it corrects are exactly the active bits where the masks differ,
    /// each with its family's value, in increasing family and bit order.
    #[test]
    fn families_refer_to_the_first_relative_at_the_nearest_level() {
        let mut rng = Rng::from_seed(5);
        let (n, words) = (300, 3);
        let first = MaskEntry {
            layer: 0,
            width: 150,
            offset: 0,
        };
        let active: Vec<u32> = (0..150).filter(|j| j % 3 != 1).collect();
        let mut bits = vec![0u64; words];
        active_bits(&first, &active, &mut bits);
        assert_eq!(
            (0..words * 64)
                .filter(|&i| bits[i / 64] >> (i % 64) & 1 == 1)
                .count(),
            active.len()
        );
        let mut tree = FamilyTree::new(n, 150);
        for (round, (count, gens, cost)) in [
            (120, 5, Some(8)),
            (300, 5, Some(8)),
            (120, 3, Some(8)),
            (120, 1, Some(8)),
            (40, 5, None),
            (200, 9, Some(8)),
            (200, 5, Some(40)),
        ]
        .into_iter()
        .enumerate()
        {
            let c = case(&mut rng, n, count, gens.min(MAX_LEVELS + 1), words);
            let mask = |s: usize| &c.masks[s][..];
            let origin = |s: usize| c.origins[s];
            let parents = |g: usize| &c.parents[g][..];
            let families = Families {
                count,
                mask: &mask,
                generations: gens,
                origin: &origin,
                parents: &parents,
            };
            tree.build(&families, cost, &bits, active.len(), Threads::Seq);
            // The same tree with the differences found over a pool's threads.
            let mut pooled = FamilyTree::new(n, 150);
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(3)
                .build()
                .unwrap();
            pool.install(|| pooled.build(&families, cost, &bits, active.len(), Threads::Pool));
            for s in 0..count {
                assert_eq!(pooled.family_at(s), tree.family_at(s), "round {round}");
                assert_eq!(pooled.flips(s), tree.flips(s), "round {round} slot {s}");
            }

            let levels = if cost.is_some() {
                (gens - 1).min(MAX_LEVELS)
            } else {
                0
            };
            let key =
                |f: usize, l: usize| (1..=l).fold(c.origins[f], |a, g| c.parents[g][a as usize]);
            let budget = active.len() / cost.unwrap_or(1);
            let want: Vec<(usize, Option<usize>)> = (0..count)
                .map(|f| {
                    for l in 1..=levels {
                        let g = (0..count).find(|&g| key(g, l) == key(f, l)).unwrap();
                        if g != f {
                            let d = differing(&c.masks[f], &c.masks[g], &bits);
                            return if d > budget { (0, None) } else { (l, Some(g)) };
                        }
                    }
                    (0, None)
                })
                .collect();
            let mut order = Vec::new();
            for stage in std::iter::once(0).chain((1..=MAX_LEVELS).rev()) {
                order.extend((0..count).filter(|&f| want[f].0 == stage));
            }
            let stages: Vec<_> = tree.stages().collect();
            assert_eq!(stages.len(), MAX_LEVELS + 1);
            assert_eq!(stages.last().unwrap().end, count, "round {round}");
            let roots = stages[0].len();
            assert_eq!(roots, want.iter().filter(|w| w.1.is_none()).count());
            if cost.is_some() && gens > 1 {
                assert!(roots < count, "round {round}: nothing related");
            }
            for (s, &f) in order.iter().enumerate() {
                assert_eq!(tree.family_at(s), f, "round {round} slot {s}");
                assert_eq!(tree.slot_of(f), s);
                if let Some(g) = want[f].1 {
                    let r = tree.reference(s);
                    assert_eq!(tree.family_at(r), g, "round {round} family {f}");
                    let own = stages.iter().position(|st| st.contains(&s)).unwrap();
                    assert!(stages[..own].iter().any(|st| st.contains(&r)));
                }
            }
            // The differences of the last stage with any slots.
            let Some(stage) = stages[1..].iter().rev().find(|s| !s.is_empty()) else {
                continue;
            };
            let mut diffs = Differences {
                first: stage.start,
                count: stage.len(),
                tree: &tree,
                families: &families,
            };
            let mut got = Vec::new();
            diffs.transition(|k, pos, on| got.push((k, pos, on)));
            let mut want_flips = Vec::new();
            for k in 0..stage.len() {
                let f = tree.family_at(stage.start + k);
                let g = tree.family_at(tree.reference(stage.start + k));
                for &j in &active {
                    let (a, b) = (c.masks[f][j as usize / 64], c.masks[g][j as usize / 64]);
                    if (a ^ b) >> (j % 64) & 1 == 1 {
                        want_flips.push((k, j as usize, a >> (j % 64) & 1 == 1));
                    }
                }
            }
            assert_eq!(got, want_flips, "round {round}");
        }
    }

    /// The differing bits as listed by the word compression and by the bit scan, against
    /// their definition: words with none, one, more than 16, 32 and 48, and all 64 bits
    /// differing, at mask word offsets 0 and 3; a count that does not match is refused.
    #[test]
    fn differing_bits_are_listed_as_defined() {
        let mut rng = Rng::from_seed(11);
        let words = 7;
        let mut own: Vec<u64> = (0..words).map(|_| rng.next_u64()).collect();
        let mut other = own.clone();
        // Differences in word i: none, one bit, 20, 40, 50, all 64, then random ones.
        other[1] ^= 1 << 37;
        for (w, k) in [(2, 20), (3, 40), (4, 50)] {
            let mut d = 0u64;
            while d.count_ones() < k {
                d |= 1 << rng.below(64);
            }
            other[w] ^= d;
        }
        other[5] = !own[5];
        other[6] ^= rng.next_u64();
        own[6] |= 1;
        let active: Vec<u64> = (0..words)
            .map(|w| if w == 6 { rng.next_u64() } else { u64::MAX })
            .collect();
        for w0 in [0, 3] {
            let mut want = Vec::new();
            for w in 0..words {
                for b in 0..64 {
                    let (x, y) = (own[w] >> b & 1, other[w] >> b & 1);
                    if x != y && active[w] >> b & 1 == 1 {
                        want.push((((w0 + w) * 64 + b) << 1) as u32 | x as u32);
                    }
                }
            }
            for vbmi2 in [false, has_vbmi2()] {
                let mut got = vec![0; want.len()];
                differing_bits(&own, &other, &active, w0, &mut got, vbmi2);
                assert_eq!(got, want, "w0 {w0}, vbmi2 {vbmi2}");
                let refused = std::panic::catch_unwind(|| {
                    let mut short = vec![0; want.len() - 1];
                    differing_bits(&own, &other, &active, w0, &mut short, vbmi2);
                })
                .unwrap_err();
                let msg = refused
                    .downcast_ref::<String>()
                    .map(String::as_str)
                    .or_else(|| refused.downcast_ref::<&str>().copied())
                    .unwrap();
                assert!(msg.contains("differing bits counted wrong"), "{msg}");
            }
        }
    }
}
