//! A chunk of particles as the engine sees it: its masks, and its per-thread scratch.

use crate::kernels::grow;
use crate::mlp::MaskedMlp;

/// Particles per work unit. Fixed, so that the particle batches handed to the matrix
/// products (and hence every rounding) are the same whatever the number of threads.
pub const CHUNK: usize = 128;

/// The masks of one chunk of at most [`CHUNK`] particles: first moved by their
/// transition (in place), then read.
pub(crate) trait ChunkMasks {
    /// Whether the chunk has a transition (false: [`ChunkMasks::transition`] does nothing,
    /// and a particle's base is its family's as it is).
    const MOVES: bool;
    /// Number of particles in the chunk.
    fn count(&self) -> usize;
    /// Apply the chunk's transition, calling `on_flip(particle, bit, new value)` for every
    /// bit it flips, in increasing particle and bit order (each bit at most once).
    fn transition(&mut self, on_flip: impl FnMut(usize, usize, bool));
    /// Particle `k`'s packed mask words (after the transition).
    fn mask(&self, k: usize) -> &[u64];
}

/// The distinct masks of particles that share ancestors.
#[derive(Clone, Copy)]
pub(crate) struct Families<'a> {
    /// Number of families.
    pub(crate) count: usize,
    /// Family `s`'s mask words.
    pub(crate) mask: &'a (dyn Fn(usize) -> &'a [u64] + Sync),
    /// Generations of lineage known: `origin` is generation 0, `parent(g, a)` for
    /// `1 <= g < generations`.
    pub(crate) generations: usize,
    /// Family `s`'s ancestor (an id below the number of particles).
    pub(crate) origin: &'a (dyn Fn(usize) -> u32 + Sync),
    /// Generation `g`'s ancestors: entry `a` is the ancestor, one generation further
    /// back, of ancestor `a` of generation `g - 1`.
    pub(crate) parents: &'a (dyn Fn(usize) -> &'a [u32] + Sync),
}

/// Rows per block of a base too wide for registers (512 B of each column): the families'
/// bases are evaluated and corrected a block at a time (see `Engine::evaluate_family_bases`).
pub(crate) const ROW_BLOCK: usize = 128;

/// Per-thread scratch for one chunk of particles.
#[derive(Debug, Default)]
pub(crate) struct ChunkScratch {
    /// The active-column GEMM's right-hand side: each particle's mask at the active units.
    pub(crate) gathered: Vec<f32>,
    /// Activations of the chunk (`width × count`, column per particle), ping-pong.
    pub(crate) act: Vec<f32>,
    pub(crate) act_next: Vec<f32>,
    /// One particle's mask of one layer as 0.0/1.0.
    pub(crate) unpacked: Vec<f32>,
    /// bf16 activations of the chunk, a particle per row, ping-pong, and the bf16
    /// output layer's f32 rows (empty in f32; grown with the scratch under bf16).
    pub(crate) bf_a: Vec<u16>,
    pub(crate) bf_b: Vec<u16>,
    pub(crate) bf_out: Vec<f32>,
    /// The bf16 base's rows.
    pub(crate) bf_base: BaseScratch,
    /// The flips of a chunk whose corrections go in unit order.
    pub(crate) flip_order: FlipOrder,
}

/// Scratch of the bf16 base (`Bf16Base::eval`): the chunk's input rows and output sums.
#[derive(Debug, Default)]
pub(crate) struct BaseScratch {
    pub(crate) a: Vec<u16>,
    pub(crate) out: Vec<f32>,
    /// Each set's mask bits, 32 per input chunk, for the AMX kernel that builds its
    /// input rows in L1 (`bf16::amx_masked_layer`).
    pub(crate) bits: Vec<u32>,
}

/// The scratch a base evaluation writes besides its output.
pub(crate) struct BaseParts<'a> {
    pub(crate) gathered: &'a mut [f32],
    pub(crate) unpacked: &'a mut [f32],
    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
    pub(crate) bf16: &'a mut BaseScratch,
}

impl ChunkScratch {
    /// The base's scratch.
    pub(crate) fn base_parts(&mut self) -> BaseParts<'_> {
        BaseParts {
            gathered: &mut self.gathered,
            unpacked: &mut self.unpacked,
            bf16: &mut self.bf_base,
        }
    }

    /// The chunk's activations (the base's output) and the base's scratch.
    pub(crate) fn act_and_base_parts(&mut self) -> (&mut [f32], BaseParts<'_>) {
        (
            &mut self.act,
            BaseParts {
                gathered: &mut self.gathered,
                unpacked: &mut self.unpacked,
                bf16: &mut self.bf_base,
            },
        )
    }

    /// Grow every buffer for `count` particles (a no-op once grown).
    pub(crate) fn ensure(&mut self, model: &MaskedMlp, count: usize) {
        let mw = model.max_width();
        grow(&mut self.gathered, mw * count);
        grow(&mut self.act, mw * count);
        grow(&mut self.act_next, mw * count);
        grow(&mut self.unpacked, mw);
        self.flip_order.ensure(mw);
    }
}

/// Flips collected by the unit-order corrections (`corrections::apply_by_unit`) before
/// they are applied.
pub(crate) const FLIP_BATCH: usize = 4096;

/// Scratch of the unit-order corrections: a batch of flips as drawn and in unit order,
/// and the units' counts.
#[derive(Debug, Default)]
pub(crate) struct FlipOrder {
    pub(crate) drawn: Vec<u64>,
    pub(crate) sorted: Vec<u64>,
    pub(crate) counts: Vec<u32>,
}

impl FlipOrder {
    /// Room for a batch over a layer of up to `width` units (a no-op once there is).
    pub(crate) fn ensure(&mut self, width: usize) {
        if self.drawn.capacity() < FLIP_BATCH {
            self.drawn.reserve_exact(FLIP_BATCH);
        }
        if self.sorted.len() < FLIP_BATCH {
            self.sorted.resize(FLIP_BATCH, 0);
        }
        if self.counts.len() < width + 1 {
            self.counts.resize(width + 1, 0);
        }
    }
}
