//! The particle-batch forward pass behind [`crate::SmcdFilter`]: from the network's input
//! to every particle's output, a chunk of particles at a time.
//!
//! Notation: the first masked activation is activation `k0` (the output of dense layer
//! `k0`, see [`MaskEntry`]), of width `w`, and `h` its (unmasked) value at the current
//! input, shared by every particle. Particle `n` feeds `h ⊙ m_n / (1 - p)` into layer
//! `k0 + 1`, so that layer's pre-activation is `W · diag(h / (1 - p)) · m_n =
//! Σ_j fold_j W[:, j] m_nj`: the *base*, linear in the bits of activation `k0`.
//!
//! [`Engine::prepare`] does the work shared at one input and decides how the chunks are
//! evaluated; [`Engine::evaluate_chunk`] then evaluates one chunk. Its parts:
//!
//! - [`prefix`]: layers `0 ..= k0`, once per input (with [`block_sums`] for layer 1 of a
//!   two-input ReLU network).
//! - The base, one of four ways. When layer `k0 + 1` is the output layer: for at most
//!   four outputs on AVX-512, `masked_sums` (the folded rows summed under each set's
//!   bits, 16 units per masked add, in either precision); else [`tables`]: one look-up
//!   per 8 (or 4) mask bits in tabulated partial sums, or, for fewer than 32 mask sets,
//!   dot products with the folded weight. Otherwise [`gemm`]: one GEMM per chunk over the
//!   active columns (`h_j ≠ 0`), then the later layers as GEMMs per chunk. Under
//!   [`Precision::Bf16`], the base that is not a masked sum is one bf16 product.
//! - [`corrections`]: when particles share ancestors and few bits flip, the base once per
//!   family and `± fold_j W[:, j]` per flipped bit.

#[cfg(target_arch = "x86_64")]
mod bf16_later;
mod block_sums;
mod chunk;
mod corrections;
mod family_tree;
mod gemm;
#[cfg(target_arch = "x86_64")]
mod masked_sums;
mod prefix;
mod tables;

use std::sync::Mutex;
use std::time::Duration;

pub use chunk::CHUNK;
use chunk::{BaseParts, ROW_BLOCK};
pub(crate) use chunk::{ChunkMasks, Families};

use crate::kernels::grow;
use crate::mlp::{MaskEntry, MaskedMlp, Workspace};
use crate::plan::Precision;
use crate::team::{
    Threads, chunks_mut, column_blocks_mut, for_each_chunk_mut, lock_slot, slot_count,
};
use chunk::ChunkScratch;
use corrections::{Corrections, SCALED_ITEM, Terms, add_pieces};
use family_tree::{Differences, FamilyTree};
use gemm::{ActiveColumns, LaterWeights, later_layers};
use prefix::Prefix;
use tables::Tables;

/// The most outputs whose f32 base (when the first mask feeds the output) is a table
/// look-up or folded dot products; past it, the active-column GEMM. For the quadruped's
/// 41 outputs over 1024 units the 8-bit table is 5.4 MB and the 4-bit one 672 KB (256
/// look-ups of 41 values a set): wide/last in f32 (562 families a step, 2 threads) took
/// 360–390 µs for the families' bases on it, plus 35 µs to build it, against 253 µs as
/// the GEMM.
const TABLE_MAX_OUTPUTS: usize = 16;

/// Families per parallel item of a stage corrected from its references (at most 64
/// outputs).
const STAGE_ITEM: usize = 32;

/// Roots whose bits one parallel item gathers (see
/// [`Engine::evaluate_family_bases_by_block`]).
const GATHER_ITEM: usize = 16;

/// How [`Engine::evaluate_chunk`] evaluates the particles at the current input.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Evaluation {
    /// Every particle from its own mask, after its transition.
    EachParticle,
    /// Every particle from its family's base, corrected at each bit its transition flips.
    FamilyCorrections,
}

/// The particles to evaluate at one input.
#[derive(Clone, Copy)]
pub(crate) struct Population<'a> {
    /// Number of particles.
    pub(crate) particles: usize,
    /// The families when particles share ancestors: how many, and each one's mask (its
    /// representative's, before the transition). `None`: no family worth sharing.
    pub(crate) families: Option<Families<'a>>,
    /// The probability that a bit flips in the transition (0 when there is none).
    pub(crate) flip_prob: f64,
}

/// How the base is computed at the current input.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum BasePath {
    /// The output, by table look-ups ([`Tables::eval_table`]).
    Table,
    /// The output, by dot products with the folded weight ([`Tables::eval_dots`]).
    FoldedDots,
    /// The output of a few outputs, by AVX-512 masked sums of the folded rows.
    MaskedSums,
    /// Layer `k0 + 1`'s pre-activation without bias (with it, for a wide output), by the
    /// active-column GEMM.
    ActiveGemm,
    /// Layer `k0 + 1`'s pre-activation (without bias, or the output with its bias) as one
    /// bf16 product per chunk ([`Precision::Bf16`]).
    Bf16Product,
}

/// The particle forward pass of one network: what it precomputed, what it computed at the
/// current input, and its per-thread scratch.
#[derive(Debug)]
pub(crate) struct Engine {
    /// The first masked activation.
    first: MaskEntry,
    /// Width of layer `k0 + 1`: the rows of a base.
    base_rows: usize,
    /// Whether layer `k0 + 1` is the output layer (then the base is the output, bias
    /// included).
    base_is_output: bool,
    /// `W_{k0+1}` by columns: column `j` contiguous.
    next_columns: Vec<f32>,
    prefix: Prefix,
    /// `fold_j = h_j / (1 - p)` at the current input (zero where `h_j = 0`).
    fold: Vec<f32>,
    /// The units with `fold_j ≠ 0`, increasing.
    active: Vec<u32>,
    tables: Tables,
    active_columns: ActiveColumns,
    corrections: Corrections,
    base_path: BasePath,
    evaluation: Evaluation,
    /// Each family's base (`base_rows` values per family, in the slots of `tree`) under
    /// [`Evaluation::FamilyCorrections`].
    family_bases: Vec<f32>,
    /// Which families' bases are evaluated, and which corrected from another's.
    tree: FamilyTree,
    /// The f32 later layers' weights by blocks of rows (none under bf16).
    later: LaterWeights,
    /// The active units' bits in mask words (see [`family_tree::active_bits`]).
    active_bits: Vec<u64>,
    /// A chunk of roots' bits at the active units, for their product by blocks of rows
    /// (`width × CHUNK`; empty unless the base is the active-column GEMM).
    root_rhs: Vec<f32>,
    /// One scratch per thread of the pool, and one for a caller outside it.
    scratch: Vec<Mutex<ChunkScratch>>,
    /// The layers after the base in bf16, under [`Precision::Bf16`] when the base is not
    /// the output.
    #[cfg(target_arch = "x86_64")]
    bf16: Option<bf16_later::Bf16Later>,
    /// The base in bf16 under [`Precision::Bf16`] (unless it is a masked sum).
    #[cfg(target_arch = "x86_64")]
    bf16_base: Option<bf16_later::Bf16Base>,
    /// The output by masked sums, where it has at most four outputs and the CPU has
    /// AVX-512F (in either precision: exact f32, and cheaper than a bf16 product there).
    #[cfg(target_arch = "x86_64")]
    masked_sums: Option<masked_sums::MaskedSums>,
}

impl Engine {
    /// The engine of `model` for up to `n_particles` particles, its later layers'
    /// products in `precision` (checked by the filter's configuration: bf16 only where
    /// the CPU runs it).
    pub(crate) fn new(model: &MaskedMlp, n_particles: usize, precision: Precision) -> Self {
        let first = model.layout.entries()[0];
        let k0 = first.layer;
        let next = &model.layers[k0 + 1];
        let (rows, width) = (next.n_out, first.width);
        let mut next_columns = vec![0.0; rows * width];
        for o in 0..rows {
            for j in 0..width {
                next_columns[j * rows + o] = next.weight[o * width + j];
            }
        }
        let base_is_output = k0 + 1 == model.layers.len() - 1;
        #[cfg(target_arch = "x86_64")]
        let masked_sums = base_is_output
            .then(|| masked_sums::MaskedSums::new(&first, rows))
            .flatten();
        #[cfg(target_arch = "x86_64")]
        let summed = masked_sums.is_some();
        #[cfg(not(target_arch = "x86_64"))]
        let summed = false;
        #[cfg(target_arch = "x86_64")]
        let bf16_base = (precision == Precision::Bf16 && !summed)
            .then(|| bf16_later::Bf16Base::new(model, k0, base_is_output));
        let mut engine = Engine {
            first,
            base_rows: rows,
            base_is_output,
            // Not where the output is a masked sum: that stays exact f32 in either precision.
            prefix: Prefix::new(model, k0, precision == Precision::Bf16 && !summed),
            fold: vec![0.0; width],
            active: Vec::with_capacity(width),
            // A masked sum needs no tables (nor their 4-bit room: 512 KiB for 2 × 1024),
            // nor does a wide output, whose base is a GEMM.
            tables: if base_is_output && !summed && rows <= TABLE_MAX_OUTPUTS {
                Tables::new(width, rows)
            } else {
                Tables::none()
            },
            active_columns: if base_is_output && rows <= TABLE_MAX_OUTPUTS {
                ActiveColumns::none()
            } else {
                ActiveColumns::new(rows, width)
            },
            // The blocked columns only for a bf16 base (see `Engine::flip_cost`).
            corrections: Corrections::new(
                &next_columns,
                rows,
                width,
                precision == Precision::Bf16 && !summed,
            ),
            next_columns,
            base_path: BasePath::FoldedDots,
            evaluation: Evaluation::EachParticle,
            family_bases: vec![0.0; n_particles * rows],
            tree: FamilyTree::new(n_particles, width),
            later: if precision == Precision::Bf16 && !base_is_output {
                LaterWeights::default()
            } else {
                LaterWeights::new(model, k0 + 1)
            },
            active_bits: vec![0; model.mask_dim().div_ceil(64)],
            root_rhs: if base_is_output && rows <= TABLE_MAX_OUTPUTS {
                Vec::new()
            } else {
                vec![0.0; width * CHUNK]
            },
            scratch: Vec::new(),
            #[cfg(target_arch = "x86_64")]
            bf16: (precision == Precision::Bf16 && !base_is_output)
                .then(|| bf16_later::Bf16Later::new(model, k0 + 1)),
            #[cfg(target_arch = "x86_64")]
            bf16_base,
            #[cfg(target_arch = "x86_64")]
            masked_sums,
        };
        #[cfg(not(target_arch = "x86_64"))]
        let _ = precision;
        engine.ensure_scratch(model);
        engine
    }

    /// One scratch per thread of the current pool (a no-op once there are enough).
    fn ensure_scratch(&mut self, model: &MaskedMlp) {
        while self.scratch.len() < slot_count() {
            let mut s = ChunkScratch::default();
            s.ensure(model, CHUNK);
            #[cfg(target_arch = "x86_64")]
            {
                if let Some(b) = &self.bf16 {
                    b.ensure(&mut s, CHUNK);
                }
                if let Some(b) = &self.bf16_base {
                    b.ensure(&mut s.bf_base, CHUNK);
                }
            }
            self.scratch.push(Mutex::new(s));
        }
    }

    /// Everything shared by the particles at input `x`, and how to evaluate them: the
    /// prefix, the base's path (a table only when enough distinct masks will read it), and,
    /// when particles share ancestors and correcting flips pays, each family's base.
    pub(crate) fn prepare(
        &mut self,
        model: &MaskedMlp,
        x: &[f32],
        population: Population<'_>,
        threads: Threads<'_>,
        clock: &mut PhaseClock,
    ) -> (Evaluation, Duration) {
        self.ensure_scratch(model);
        let h = self.prefix.compute(model, x, threads);
        let prefix = clock.lap();
        let scale = model.mask_scale();
        let (fold, active) = (&mut self.fold, &mut self.active);
        crate::kernels::with_simd(
            #[inline(always)]
            || fold_and_active(h, scale, fold, active),
        );
        let sets = population
            .families
            .map_or(population.particles, |f| f.count);
        #[cfg(target_arch = "x86_64")]
        let fixed = if let Some(m) = &mut self.masked_sums {
            let (out, fold) = (&model.layers[self.first.layer + 1], &self.fold);
            crate::kernels::with_simd(
                #[inline(always)]
                || m.prepare(out, fold),
            );
            Some(BasePath::MaskedSums)
        } else if let Some(b) = &mut self.bf16_base {
            b.prepare(&self.fold);
            Some(BasePath::Bf16Product)
        } else {
            None
        };
        #[cfg(not(target_arch = "x86_64"))]
        let fixed = None;
        let correcting =
            population.families.is_some() && self.corrections_pay(population.flip_prob);
        self.base_path = if let Some(path) = fixed {
            path
        } else if !self.base_is_output || self.base_rows > TABLE_MAX_OUTPUTS {
            // Not read when the families' bases come from the scaled columns.
            if !(correcting && self.corrections.evaluates()) {
                self.active_columns.prepare(
                    &self.next_columns,
                    &self.fold,
                    &self.active,
                    self.base_rows,
                    threads,
                );
            }
            BasePath::ActiveGemm
        } else if self.tables.prepare(
            &model.layers[self.first.layer + 1],
            &self.next_columns,
            &self.fold,
            sets,
            threads,
        ) {
            BasePath::Table
        } else {
            BasePath::FoldedDots
        };
        self.evaluation = match population.families {
            Some(families) if correcting => {
                self.corrections.prepare(&self.fold, &self.active);
                family_tree::active_bits(&self.first, &self.active, &mut self.active_bits);
                self.tree.build(
                    &families,
                    self.flip_cost(),
                    &self.active_bits,
                    self.active.len(),
                    threads,
                );
                self.evaluate_family_bases(model, families, threads);
                Evaluation::FamilyCorrections
            }
            _ => Evaluation::EachParticle,
        };
        (self.evaluation, prefix)
    }

    /// What correcting a family's base at one bit costs, in units of its evaluation (see
    /// [`FamilyTree::build`]), or `None` when relating the families does not pay: a
    /// masked sum's or a table's base costs about what relating them does, and on AMX a
    /// bf16 base of at most 64 rows is cheaper than its corrections in registers (wide
    /// last, 2 threads: 0.31 ms a step with every family evaluated, 0.38 related). An
    /// f32 product reads each unit's column for about 8 corrections' time (tracking
    /// both, 2 threads: 1.98–2.12 ms a step at 8, 2.12–2.14 at 16, 3.31–3.44 unrelated);
    /// a wider bf16 product, 32 (1.73–1.88 at 32, 1.88–2.00 at 8, 1.85–2.23 unrelated).
    fn flip_cost(&self) -> Option<usize> {
        match self.base_path {
            BasePath::ActiveGemm => Some(8),
            BasePath::Bf16Product if !self.corrections.padded() => Some(32),
            _ => None,
        }
    }

    /// Whether correcting flips beats evaluating from scratch at flip probability `q`: the
    /// expected flips of a particle's `w` bits, eight operations each, against one
    /// operation per active unit.
    fn corrections_pay(&self, q: f64) -> bool {
        q * self.first.width as f64 * 8.0 <= self.active.len().max(1) as f64
    }

    /// Evaluate one chunk of particles as [`Engine::prepare`] decided, writing their
    /// outputs into `preds` (`n_out` per particle); `family[k]` is particle `k`'s family
    /// (read under [`Evaluation::FamilyCorrections`]). The chunk's transition runs here,
    /// inside the evaluation, so that each flip corrects its particle as it is drawn.
    pub(crate) fn evaluate_chunk<C: ChunkMasks>(
        &self,
        model: &MaskedMlp,
        mut chunk: C,
        family: &[u32],
        preds: &mut [f32],
    ) {
        let count = chunk.count();
        let mut s = lock_slot(&self.scratch);
        s.ensure(model, count);
        let s = &mut *s;
        match self.evaluation {
            Evaluation::FamilyCorrections => {
                // Each particle starts from its family's base (its ancestor's mask, which
                // it shares before the flips) and is corrected at every flip.
                let rows = self.base_rows;
                let order = &mut s.flip_order;
                let bases: &mut [f32] = if self.base_is_output {
                    preds
                } else {
                    &mut s.act
                };
                debug_assert!(family.len() >= count);
                for (col, &f) in bases[..count * rows].chunks_exact_mut(rows).zip(family) {
                    let s = self.tree.slot_of(f as usize);
                    col.copy_from_slice(&self.family_bases[s * rows..(s + 1) * rows]);
                }
                let terms = Terms {
                    first: &self.first,
                    fold: &self.fold,
                    columns: &self.next_columns,
                    rows,
                };
                if C::MOVES {
                    self.corrections.apply(terms, &mut chunk, bases, order);
                }
                if !self.base_is_output {
                    self.later_layers(model, |k| chunk.mask(k), count, preds, s);
                }
            }
            Evaluation::EachParticle => {
                crate::kernels::with_simd(
                    #[inline(always)]
                    || chunk.transition(|_, _, _| {}),
                );
                let masks = |k: usize| chunk.mask(k);
                if self.base_is_output {
                    self.evaluate_base(model, masks, count, preds, s.base_parts());
                } else {
                    let (act, parts) = s.act_and_base_parts();
                    self.evaluate_base(model, masks, count, act, parts);
                    self.later_layers(model, masks, count, preds, s);
                }
            }
        }
    }

    /// Under [`Evaluation::FamilyCorrections`], how many families' bases the last
    /// [`Engine::prepare`] evaluated in full (the others corrected from a relative's).
    pub(crate) fn evaluated_bases(&self) -> Option<usize> {
        (self.evaluation == Evaluation::FamilyCorrections)
            .then(|| self.tree.stages().next().map_or(0, |r| r.len()))
    }

    /// From the base in `s.act` to the outputs in `preds`, in the engine's precision.
    fn later_layers<'m>(
        &self,
        model: &MaskedMlp,
        masks: impl Fn(usize) -> &'m [u64],
        count: usize,
        preds: &mut [f32],
        s: &mut ChunkScratch,
    ) {
        #[cfg(target_arch = "x86_64")]
        if let Some(b) = &self.bf16 {
            return b.run(model, masks, count, preds, s);
        }
        later_layers(
            model,
            &self.later,
            self.first.layer + 1,
            masks,
            count,
            preds,
            s,
        );
    }

    /// Each family's base into its slot of `family_bases`: the roots' evaluated, chunk by
    /// chunk, then each later stage's copied from their references and corrected at the
    /// bits where the masks differ (see [`family_tree`]).
    fn evaluate_family_bases(
        &mut self,
        model: &MaskedMlp,
        families: Families<'_>,
        threads: Threads<'_>,
    ) {
        if self.base_path == BasePath::ActiveGemm && !self.corrections.padded() {
            return self.evaluate_family_bases_by_block(model, families, threads);
        }
        let rows = self.base_rows;
        let mut bases = std::mem::take(&mut self.family_bases);
        let engine = &*self;
        let tree = &engine.tree;
        let mut stages = tree.stages();
        let roots = stages.next().unwrap_or(0..0);
        // A masked sum is one set at a time, so its items can be smaller than a chunk
        // (and balance better over the threads) without changing a value. A product's
        // batch is a chunk but for few roots, which would leave a thread idle: then
        // about a quarter of them (by the roots' count alone, never the threads').
        let scaled = self.base_path == BasePath::ActiveGemm && self.corrections.evaluates();
        let per = if self.base_path == BasePath::MaskedSums {
            CHUNK / 4
        } else if scaled {
            SCALED_ITEM
        } else {
            roots
                .len()
                .div_ceil(4)
                .next_multiple_of(16)
                .clamp(16, CHUNK)
        };
        for_each_chunk_mut(
            threads,
            chunks_mut(&mut bases[..roots.len() * rows], per * rows),
            |c, dst| {
                let first = c * per;
                let count = dst.len() / rows;
                let mut s = lock_slot(&engine.scratch);
                s.ensure(model, count);
                let s = &mut *s;
                let masks = |i: usize| (families.mask)(tree.family_at(first + i));
                if scaled {
                    let next = &model.layers[engine.first.layer + 1];
                    let bias = engine.base_is_output.then_some(&next.bias[..]);
                    grow(&mut s.gathered, engine.corrections.scaled_scratch());
                    engine.corrections.eval_scaled(
                        &engine.active_bits,
                        masks,
                        count,
                        bias,
                        rows,
                        dst,
                        &mut s.gathered,
                    );
                    return;
                }
                engine.evaluate_base(model, masks, count, dst, s.base_parts());
            },
        );
        let terms = Terms {
            first: &self.first,
            fold: &self.fold,
            columns: &self.next_columns,
            rows,
        };
        for stage in stages {
            if stage.is_empty() {
                continue;
            }
            let (done, rest) = bases.split_at_mut(stage.start * rows);
            let (done, rest) = (&*done, &mut rest[..stage.len() * rows]);
            if self.corrections.padded() {
                // A few outputs: each family's corrections in registers, as a particle's.
                for_each_chunk_mut(threads, chunks_mut(rest, STAGE_ITEM * rows), |c, dst| {
                    let first = stage.start + c * STAGE_ITEM;
                    let count = dst.len() / rows;
                    for (k, col) in dst.chunks_exact_mut(rows).enumerate() {
                        let r = tree.reference(first + k);
                        col.copy_from_slice(&done[r * rows..(r + 1) * rows]);
                    }
                    let mut diffs = Differences {
                        first,
                        count,
                        tree,
                        families: &families,
                    };
                    let mut s = lock_slot(&engine.scratch);
                    engine
                        .corrections
                        .apply(terms, &mut diffs, dst, &mut s.flip_order);
                });
            } else {
                // A hidden layer's bases: an item per block of rows across the stage's
                // families, so that the block of every column it reads (and of the
                // bases it writes) stays in its core's cache.
                for_each_chunk_mut(
                    threads,
                    column_blocks_mut(rest, rows, ROW_BLOCK),
                    |b, mut block| {
                        let rows_in = block.columns();
                        for k in 0..block.rows() {
                            let s = stage.start + k;
                            let r = tree.reference(s);
                            let src = &done[r * rows..][rows_in.clone()];
                            let flips = tree.flips(s);
                            engine
                                .corrections
                                .correct_block(terms, flips, b, src, block.row(k));
                        }
                    },
                );
            }
        }
        self.family_bases = bases;
    }

    /// [`Engine::evaluate_family_bases`] for an f32 base of more than 64 rows (a hidden
    /// layer's): an item per block of rows of every family, so that the block's active
    /// columns (a few hundred KB) stay in its core's cache from the roots' product to the
    /// corrections of the families after them. The roots' bits are gathered first, a
    /// chunk of them at a time.
    fn evaluate_family_bases_by_block(
        &mut self,
        model: &MaskedMlp,
        families: Families<'_>,
        threads: Threads<'_>,
    ) {
        let (rows, count) = (self.base_rows, families.count);
        let mut bases = std::mem::take(&mut self.family_bases);
        let mut rhs = std::mem::take(&mut self.root_rhs);
        let engine = &*self;
        let (tree, columns) = (&engine.tree, &engine.active_columns);
        let roots = tree.stages().next().map_or(0, |r| r.len());
        let (na, offset) = (engine.active.len(), engine.first.offset);
        let next = &model.layers[engine.first.layer + 1];
        let bias = engine.base_is_output.then_some(&next.bias[..]);
        let mut c0 = 0;
        while c0 < roots {
            let n = (roots - c0).min(CHUNK);
            let last = c0 + n == roots;
            for_each_chunk_mut(
                threads,
                chunks_mut(&mut rhs[..na * n], GATHER_ITEM * na.max(1)),
                |i, g| {
                    let first = c0 + i * GATHER_ITEM;
                    let mut s = lock_slot(&engine.scratch);
                    let masks = |k: usize| (families.mask)(tree.family_at(first + k));
                    let k = g.len() / na.max(1);
                    ActiveColumns::gather(
                        &engine.first,
                        &engine.active,
                        masks,
                        k,
                        g,
                        &mut s.unpacked,
                    );
                },
            );
            let rhs = &rhs[..na * n];
            for_each_chunk_mut(
                threads,
                column_blocks_mut(&mut bases[..count * rows], rows, columns.height()),
                |b, mut block| {
                    let r = columns.block_rows(b);
                    let mut s = lock_slot(&engine.scratch);
                    s.ensure(model, n);
                    let out = &mut s.act[..r.len() * n];
                    columns.eval_block(b, rhs, n, out, r.len());
                    for (k, v) in out.chunks_exact(r.len()).enumerate() {
                        let dst = block.row(c0 + k);
                        dst.copy_from_slice(v);
                        if let Some(bias) = bias {
                            for (d, &c) in dst.iter_mut().zip(&bias[r.clone()]) {
                                *d += c;
                            }
                        }
                    }
                    if !last {
                        return;
                    }
                    for slot in roots..count {
                        let (src, dst) = block.rows_pair(tree.reference(slot), slot);
                        let pieces = tree.flips(slot).iter().map(|&e| {
                            let j = (e >> 1) as usize - offset;
                            (columns.piece(b, j), if e & 1 == 1 { 1.0 } else { -1.0 })
                        });
                        add_pieces(src, dst, pieces);
                    }
                },
            );
            c0 += n;
        }
        self.family_bases = bases;
        self.root_rhs = rhs;
    }

    /// The base of `count` mask sets (`masks(k)` gives set `k`'s words) into `dst`
    /// (`base_rows × count`, column per set), along the current path.
    fn evaluate_base<'m>(
        &self,
        model: &MaskedMlp,
        masks: impl Fn(usize) -> &'m [u64],
        count: usize,
        dst: &mut [f32],
        parts: BaseParts<'_>,
    ) {
        let next = &model.layers[self.first.layer + 1];
        match self.base_path {
            BasePath::FoldedDots => {
                self.tables
                    .eval_dots(next, &self.first, masks, count, dst, parts.unpacked)
            }
            BasePath::Table => self.tables.eval_table(next, &self.first, masks, count, dst),
            BasePath::MaskedSums =>
            {
                #[cfg(target_arch = "x86_64")]
                if let Some(m) = &self.masked_sums {
                    m.eval(next, masks, count, dst);
                }
            }
            BasePath::ActiveGemm => {
                self.active_columns.eval(
                    &self.first,
                    &self.active,
                    self.base_rows,
                    masks,
                    count,
                    dst,
                    parts.gathered,
                    parts.unpacked,
                );
                if self.base_is_output {
                    for y in dst[..self.base_rows * count].chunks_exact_mut(self.base_rows) {
                        for (v, &b) in y.iter_mut().zip(&next.bias) {
                            *v += b;
                        }
                    }
                }
            }
            BasePath::Bf16Product =>
            {
                #[cfg(target_arch = "x86_64")]
                if let Some(b) = &self.bf16_base {
                    b.eval(self.first.offset, masks, count, dst, parts.bf16);
                }
            }
        }
    }

    /// The prefix layers' weights in f32 panels, for the Jacobian's products (see
    /// [`MaskedMlp::jacobian_from`]); empty where there are none.
    pub(crate) fn jacobian_panels(&self) -> &[Vec<f32>] {
        self.prefix.jacobian_panels()
    }

    /// The start of the input Jacobian at `x` under `mask` from the prefix, when the
    /// prefix was last computed at exactly `x` (see [`Prefix::jacobian_start`]).
    pub(crate) fn cached_jacobian_start(
        &self,
        model: &MaskedMlp,
        x: &[f32],
        mask: &[f32],
        ws: &mut Workspace,
    ) -> Option<usize> {
        self.prefix.jacobian_start(model, x, &self.first, mask, ws)
    }
}

/// The clock of a step's phases (`StepPhases`): the time since its last lap, or nothing
/// when off.
#[derive(Debug, Clone, Copy)]
pub(crate) struct PhaseClock(Option<std::time::Instant>);

impl PhaseClock {
    /// A clock that runs when `on`.
    pub(crate) fn new(on: bool) -> Self {
        PhaseClock(on.then(std::time::Instant::now))
    }

    /// The time since the last lap (zero when off).
    #[inline]
    pub(crate) fn lap(&mut self) -> Duration {
        match &mut self.0 {
            Some(last) => {
                let now = std::time::Instant::now();
                let d = now - *last;
                *last = now;
                d
            }
            None => Duration::ZERO,
        }
    }

    /// Whether the clock runs.
    pub(crate) fn on(&self) -> bool {
        self.0.is_some()
    }
}

/// `fold = h · scale`, and the units where it is nonzero into `active`, in increasing
/// order. Without a branch per unit (a ReLU's zeros fall as a coin does, and the branch
/// mispredicted about every other unit): each unit is written at the end of `active`,
/// which grows past it only when it is nonzero. `active`'s capacity holds every unit, so
/// nothing is allocated after the first call.
#[inline(always)]
fn fold_and_active(h: &[f32], scale: f32, fold: &mut [f32], active: &mut Vec<u32>) {
    active.clear();
    active.resize(h.len(), 0);
    let mut n = 0;
    for (j, (f, &hj)) in fold.iter_mut().zip(h).enumerate() {
        *f = hj * scale;
        active[n] = j as u32;
        n += usize::from(*f != 0.0);
    }
    active.truncate(n);
}
