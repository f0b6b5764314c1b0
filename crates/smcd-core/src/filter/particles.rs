//! The particles: bit-packed masks, their weights, and which of them share an ancestor.

use crate::engine::{CHUNK, ChunkMasks};
use crate::rng::{Domain, Rng};

use super::config::MaskInit;

/// Bit-packed particle masks: row `r` is words `r·W .. (r+1)·W`. Particle `n` is row `n`,
/// or row `index[n]` after a resampling, which records the ancestors instead of copying
/// their masks (the next step's transition copies each particle's row anyway).
#[derive(Debug, Clone)]
pub(super) struct MaskSet {
    words: Vec<u64>,
    words_per: usize,
    index: Vec<u32>,
    /// Whether particle `n` is row `n` (no resampling since the rows were written).
    direct: bool,
}

impl MaskSet {
    /// `n` masks of `words_per` words, all zero.
    pub(super) fn new(n: usize, words_per: usize) -> Self {
        MaskSet {
            words: vec![0; n * words_per],
            words_per,
            index: vec![0; n],
            direct: true,
        }
    }

    /// Words per mask.
    pub(super) fn words_per(&self) -> usize {
        self.words_per
    }

    /// Row `r`'s words.
    pub(super) fn row(&self, r: usize) -> &[u64] {
        &self.words[r * self.words_per..(r + 1) * self.words_per]
    }

    /// Particle `n`'s words.
    #[inline]
    pub(super) fn particle(&self, n: usize) -> &[u64] {
        self.row(if self.direct {
            n
        } else {
            self.index[n] as usize
        })
    }

    /// Every row, to be written in place (particle `n` is then row `n`).
    pub(super) fn rows_mut(&mut self) -> &mut [u64] {
        self.direct = true;
        &mut self.words
    }

    /// Set every particle's mask from `bits(particle, words)`, which sets bits of the
    /// zeroed words.
    pub(super) fn set_each(&mut self, mut bits: impl FnMut(usize, &mut [u64])) {
        let wp = self.words_per;
        for (n, words) in self.rows_mut().chunks_exact_mut(wp).enumerate() {
            words.fill(0);
            bits(n, words);
        }
    }

    /// `self = other` without allocating (both hold the same number of masks).
    pub(super) fn copy_from(&mut self, other: &MaskSet) {
        self.words.copy_from_slice(&other.words);
        self.index.copy_from_slice(&other.index);
        self.direct = other.direct;
    }
}

/// Whether bit `i` of a mask is set.
#[inline]
pub(super) fn bit(words: &[u64], i: usize) -> bool {
    (words[i >> 6] >> (i & 63)) & 1 == 1
}

/// Which particles share a mask: after resampling, the copies of one ancestor.
#[derive(Debug)]
pub(super) struct Families {
    /// For particle `n`, its family (an index into `representatives`).
    pub(super) family: Vec<u32>,
    /// The first particle of each family, increasing.
    pub(super) representatives: Vec<u32>,
    /// Scratch: the family of each ancestor, while they are assigned.
    family_of_ancestor: Vec<u32>,
    /// Each family's summed weight (see [`Families::sum_weights`]).
    pub(super) weights: Vec<f64>,
}

impl Families {
    /// `n` particles, each its own family.
    pub(super) fn new(n: usize) -> Self {
        let mut f = Families {
            family: vec![0; n],
            representatives: Vec::with_capacity(n),
            family_of_ancestor: vec![u32::MAX; n],
            weights: vec![0.0; n],
        };
        f.singletons();
        f
    }

    /// Every particle its own family.
    pub(super) fn singletons(&mut self) {
        self.representatives.clear();
        for (n, s) in self.family.iter_mut().enumerate() {
            *s = n as u32;
            self.representatives.push(n as u32);
        }
    }

    /// The families of particles drawn from `ancestors`: one per distinct ancestor, in
    /// the order of their first copy. Without a branch on whether an ancestor is new
    /// (with spread weights that mispredicted about every other particle): each particle
    /// is written as the next representative, which only a new family keeps. Ancestors in
    /// order (systematic and stratified draws) need no look-up: an ancestor is new when
    /// it differs from the last one (the resampling phase 4.9 -> 4.0 µs for 1000).
    pub(super) fn regroup(&mut self, ancestors: &[usize]) {
        let reps = &mut self.representatives;
        // Within the capacity of one family per particle: nothing is allocated.
        reps.clear();
        reps.resize(ancestors.len(), 0);
        let mut count = 0;
        // Every pair compared (no early exit), in vector lanes.
        if ancestors.windows(2).fold(true, |ok, w| ok & (w[0] <= w[1])) {
            let mut last = usize::MAX;
            for (n, &a) in ancestors.iter().enumerate() {
                reps[count] = n as u32;
                count += usize::from(a != last);
                self.family[n] = count as u32 - 1;
                last = a;
            }
            reps.truncate(count);
            return;
        }
        for (n, &a) in ancestors.iter().enumerate() {
            let f = self.family_of_ancestor[a];
            let new = f == u32::MAX;
            let id = if new { count as u32 } else { f };
            self.family_of_ancestor[a] = id;
            reps[count] = n as u32;
            count += usize::from(new);
            self.family[n] = id;
        }
        reps.truncate(count);
        for &a in ancestors {
            self.family_of_ancestor[a] = u32::MAX;
        }
    }

    /// Number of families.
    pub(super) fn count(&self) -> usize {
        self.representatives.len()
    }

    /// Whether evaluating once per family pays: clearly fewer families than particles.
    pub(super) fn worth_sharing(&self) -> bool {
        self.representatives.len() * 10 < self.family.len() * 9
    }

    /// Each family's summed weight, summed in particle order.
    pub(super) fn sum_weights(&mut self, weights: &[f64]) {
        let fw = &mut self.weights[..self.representatives.len()];
        fw.fill(0.0);
        for (p, &w) in weights.iter().enumerate() {
            fw[self.family[p] as usize] += w;
        }
    }

    /// `self = other` without allocating.
    pub(super) fn copy_from(&mut self, other: &Families) {
        self.family.copy_from_slice(&other.family);
        self.representatives.clear();
        self.representatives
            .extend_from_slice(&other.representatives);
        self.weights.copy_from_slice(&other.weights);
    }
}

impl Clone for Families {
    /// A copy with room for every particle's family, so that copying into it later never
    /// allocates.
    fn clone(&self) -> Self {
        let mut f = Families::new(self.family.len());
        f.copy_from(self);
        f
    }
}

/// Generations of ancestry the engine may use to relate the families (see
/// [`Lineage`]): one more than the deepest common ancestor it looks for.
pub(super) const LINEAGE_GENERATIONS: usize = 5;

/// The recent resamplings' ancestor indices, newest first: generation 0 maps each current
/// particle to the row of its ancestor (the masks' index), generation `g` maps a row of
/// generation `g - 1`'s masks to its own ancestor's row one step earlier. Only a guide:
/// the engine relates families that share an ancestor here and corrects the bits where
/// their masks differ, which it computes from the masks themselves, so a lineage that
/// is short (after a reset) or stale costs time, never a wrong value.
#[derive(Debug, Clone)]
pub(super) struct Lineage {
    /// `LINEAGE_GENERATIONS` arrays of one entry per particle, a ring.
    generations: Vec<Vec<u32>>,
    /// The ring's slot of generation 0.
    newest: usize,
    /// How many generations are known (at most `LINEAGE_GENERATIONS`).
    known: usize,
}

impl Lineage {
    /// Room for `n` particles, nothing known.
    fn new(n: usize) -> Self {
        Lineage {
            generations: vec![vec![0; n]; LINEAGE_GENERATIONS],
            newest: 0,
            known: 0,
        }
    }

    /// Forget every generation (the masks were replaced).
    fn clear(&mut self) {
        self.known = 0;
    }

    /// A new generation 0: each particle's ancestor row, or each particle its own row
    /// when there was no resampling.
    fn push(&mut self, ancestors: Option<&[usize]>) {
        self.newest = (self.newest + LINEAGE_GENERATIONS - 1) % LINEAGE_GENERATIONS;
        let g = &mut self.generations[self.newest];
        match ancestors {
            Some(a) => {
                for (d, &a) in g.iter_mut().zip(a) {
                    *d = a as u32;
                }
            }
            None => {
                for (n, d) in g.iter_mut().enumerate() {
                    *d = n as u32;
                }
            }
        }
        self.known = (self.known + 1).min(LINEAGE_GENERATIONS);
    }

    /// Generations known.
    pub(super) fn known(&self) -> usize {
        self.known
    }

    /// Generation `g`'s entry `i` (`g < known`).
    #[inline]
    pub(super) fn get(&self, g: usize, i: u32) -> u32 {
        self.generation(g)[i as usize]
    }

    /// Generation `g`'s entries (`g < known`).
    #[inline]
    pub(super) fn generation(&self, g: usize) -> &[u32] {
        debug_assert!(g < self.known);
        &self.generations[(self.newest + g) % LINEAGE_GENERATIONS]
    }

    /// `self = other` without allocating.
    fn copy_from(&mut self, other: &Lineage) {
        for (d, s) in self.generations.iter_mut().zip(&other.generations) {
            d.copy_from_slice(s);
        }
        self.newest = other.newest;
        self.known = other.known;
    }
}

/// The current particles: their masks, families and weights, after `steps` steps.
#[derive(Debug, Clone)]
pub(super) struct Particles {
    pub(super) masks: MaskSet,
    pub(super) families: Families,
    /// The recent resamplings, to relate the families' masks.
    pub(super) lineage: Lineage,
    /// Normalised log-weights (`log Σ exp = 0`).
    pub(super) log_weights: Vec<f64>,
    /// Normalised weights.
    pub(super) weights: Vec<f64>,
    /// Steps taken: the next step's random streams are keyed by it.
    pub(super) steps: u64,
}

impl Particles {
    /// `n` particles of `d` mask bits, started as `init` says from the streams of `seed`
    /// (bits kept with probability `keep`), weighted uniformly.
    pub(super) fn new(n: usize, d: usize, init: MaskInit, keep: f64, seed: u64) -> Self {
        let mut p = Particles {
            masks: MaskSet::new(n, d.div_ceil(64)),
            families: Families::new(n),
            lineage: Lineage::new(n),
            log_weights: vec![0.0; n],
            weights: vec![0.0; n],
            steps: 0,
        };
        p.masks.set_each(|n, words| {
            let mut rng = Rng::stream(seed, Domain::Init, 0, n as u64);
            for i in 0..d {
                let on = match init {
                    MaskInit::AllOnes => true,
                    MaskInit::Prior => rng.uniform() < keep,
                };
                if on {
                    words[i >> 6] |= 1 << (i & 63);
                }
            }
        });
        p.reset_weights();
        p
    }

    /// Number of particles.
    pub(super) fn len(&self) -> usize {
        self.weights.len()
    }

    /// Uniform weights, every particle its own family, no lineage (the masks may have
    /// been replaced).
    pub(super) fn reset_weights(&mut self) {
        let n = self.len();
        self.lineage.clear();
        self.log_weights.fill(-(n as f64).ln());
        self.weights.fill(1.0 / n as f64);
        self.families.singletons();
    }

    /// The step's weighted particles (`weighted`) become the current ones: through
    /// `ancestors` after a resampling (weights uniform again), as they are otherwise;
    /// `weighted` gets the old masks, for the next step to write.
    pub(super) fn advance(&mut self, weighted: &mut MaskSet, ancestors: Option<&[usize]>) {
        weighted.direct = ancestors.is_none();
        if let Some(ancestors) = ancestors {
            for (i, &a) in weighted.index.iter_mut().zip(ancestors) {
                *i = a as u32;
            }
        }
        std::mem::swap(&mut self.masks, weighted);
        weighted.direct = true;
        self.lineage.push(ancestors);
        match ancestors {
            Some(ancestors) => {
                let n = self.len();
                self.families.regroup(ancestors);
                self.log_weights.fill(-(n as f64).ln());
                self.weights.fill(1.0 / n as f64);
            }
            None => self.families.singletons(),
        }
        self.steps += 1;
    }

    /// `self = other` without allocating.
    pub(super) fn copy_from(&mut self, other: &Particles) {
        self.masks.copy_from(&other.masks);
        self.families.copy_from(&other.families);
        self.lineage.copy_from(&other.lineage);
        self.log_weights.copy_from_slice(&other.log_weights);
        self.weights.copy_from_slice(&other.weights);
        self.steps = other.steps;
    }
}

/// A chunk of the current particles for an evaluation without transition (predictions).
pub(super) struct CurrentChunk<'a> {
    pub(super) masks: &'a MaskSet,
    pub(super) chunk: usize,
    pub(super) count: usize,
}

impl ChunkMasks for CurrentChunk<'_> {
    const MOVES: bool = false;

    fn count(&self) -> usize {
        self.count
    }

    #[inline(always)]
    fn transition(&mut self, _: impl FnMut(usize, usize, bool)) {}

    #[inline(always)]
    fn mask(&self, k: usize) -> &[u64] {
        self.masks.particle(self.chunk * CHUNK + k)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    /// The families of drawn ancestors against a grouping by hand: one per distinct
    /// ancestor in the order of first copy, its representative that first copy; sorted
    /// draws (as systematic resampling gives, the path without look-ups) and unsorted
    /// ones, a single ancestor, all distinct; and regrouping twice leaves no state behind.
    #[test]
    fn regroup_makes_one_family_per_distinct_ancestor() {
        let mut rng = Rng::from_seed(31);
        let n = 200;
        let mut f = Families::new(n);
        for case in 0..60 {
            let mut ancestors: Vec<usize> = match case % 4 {
                0 => vec![17; n],
                1 => (0..n).rev().collect(),
                _ => (0..n)
                    .map(|_| (rng.uniform() * (n / 3) as f64) as usize)
                    .collect(),
            };
            if case % 4 == 2 {
                ancestors.sort_unstable();
            }
            f.regroup(&ancestors);
            let (mut reps, mut family) = (Vec::new(), vec![0u32; n]);
            let mut seen = std::collections::HashMap::new();
            for (p, &a) in ancestors.iter().enumerate() {
                let id = *seen.entry(a).or_insert_with(|| {
                    reps.push(p as u32);
                    reps.len() as u32 - 1
                });
                family[p] = id;
            }
            assert_eq!(f.representatives, reps, "case {case}");
            assert_eq!(f.family, family, "case {case}");
            assert!(f.family_of_ancestor.iter().all(|&x| x == u32::MAX));
        }
    }
}
