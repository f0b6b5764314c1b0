//! Family corrections: after resampling, the copies of one ancestor share its mask until
//! their bits flip, so each particle starts from its family's base and adds
//! `± fold_j W[:, j]` for each flipped bit `j` of the first masked activation (the base is
//! linear in those bits). Exact up to the order of the additions.

use crate::kernels::with_simd;
use crate::mlp::MaskEntry;

use super::chunk::{ChunkMasks, FLIP_BATCH, FlipOrder};

/// The columns of the layer after the first mask, for the corrections.
#[derive(Debug)]
pub(super) struct Corrections {
    /// Column `j` padded with zeros to a register width, so that a flip's correction is a
    /// few whole-vector multiply-adds on register accumulators (4 outputs: one 4-wide
    /// add from a table a quarter of L1, 16 KiB for 1024 units; 41 outputs: three
    /// 16-wide ones, where the unpadded 41 took two and a scalar tail of nine).
    padded: Padded,
}

/// [`Corrections`]' padded columns, by width (`None`: more than 64 outputs, where the
/// columns are used as they are).
#[derive(Debug)]
enum Padded {
    None,
    L4(Vec<[f32; 4]>),
    L8(Vec<[f32; 8]>),
    L16(Vec<[f32; 16]>),
    L32(Vec<[f32; 32]>),
    L48(Vec<[f32; 48]>),
    L64(Vec<[f32; 64]>),
}

/// The terms of one input's corrections: the first masked activation, its folded values
/// (`fold_j = h_j / (1 - p)`) and the next layer's columns (`rows` each).
#[derive(Clone, Copy)]
pub(super) struct Terms<'a> {
    pub(super) first: &'a MaskEntry,
    pub(super) fold: &'a [f32],
    pub(super) columns: &'a [f32],
    pub(super) rows: usize,
}

/// Column `j` of `columns` (`rows` each) padded with zeros to `L`, for every `j < width`.
fn padded<const L: usize>(columns: &[f32], rows: usize, width: usize) -> Vec<[f32; L]> {
    (0..width)
        .map(|j| std::array::from_fn(|o| if o < rows { columns[j * rows + o] } else { 0.0 }))
        .collect()
}

impl Corrections {
    /// For a next layer given by `columns` (`rows` each, `width` columns).
    pub(super) fn new(columns: &[f32], rows: usize, width: usize) -> Self {
        let padded = match rows {
            0..=4 => Padded::L4(padded(columns, rows, width)),
            5..=8 => Padded::L8(padded(columns, rows, width)),
            9..=16 => Padded::L16(padded(columns, rows, width)),
            17..=32 => Padded::L32(padded(columns, rows, width)),
            33..=48 => Padded::L48(padded(columns, rows, width)),
            49..=64 => Padded::L64(padded(columns, rows, width)),
            _ => Padded::None,
        };
        Corrections { padded }
    }

    /// Run `chunk`'s transition, correcting each particle's base (column `k` of `bases`,
    /// `terms.rows` each) at every flip (`order`: scratch for a layer of more than 64
    /// outputs, see [`apply_by_unit`]).
    #[inline(always)]
    pub(super) fn apply(
        &self,
        terms: Terms<'_>,
        chunk: &mut impl ChunkMasks,
        bases: &mut [f32],
        order: &mut FlipOrder,
    ) {
        with_simd(
            #[inline(always)]
            || match &self.padded {
                Padded::L4(c) => apply_in_registers(c, terms, chunk, bases),
                Padded::L8(c) => apply_in_registers(c, terms, chunk, bases),
                Padded::L16(c) => apply_in_registers(c, terms, chunk, bases),
                Padded::L32(c) => apply_in_registers(c, terms, chunk, bases),
                Padded::L48(c) => apply_in_registers(c, terms, chunk, bases),
                Padded::L64(c) => apply_in_registers(c, terms, chunk, bases),
                Padded::None => apply_by_unit(terms, chunk, bases, order),
            },
        );
    }
}

/// [`Corrections::apply`] with the columns padded to `L`: one particle's corrections build
/// up in an `L`-wide register and are added to its base when the flips move on to the
/// next particle.
#[inline(always)]
fn apply_in_registers<const L: usize>(
    columns: &[[f32; L]],
    terms: Terms<'_>,
    chunk: &mut impl ChunkMasks,
    bases: &mut [f32],
) {
    let rows = terms.rows;
    let mut acc = [0.0f32; L];
    let mut cur = 0usize;
    let add = |bases: &mut [f32], k: usize, acc: &mut [f32; L]| {
        for (c, a) in bases[k * rows..(k + 1) * rows].iter_mut().zip(&*acc) {
            *c += a;
        }
        *acc = [0.0; L];
    };
    chunk.transition(
        #[inline(always)]
        |k, pos, on| {
            if k != cur {
                add(bases, cur, &mut acc);
                cur = k;
            }
            let Some((j, f)) = flip_term(terms, pos, on) else {
                return;
            };
            for (a, &w) in acc.iter_mut().zip(&columns[j]) {
                *a += f * w;
            }
        },
    );
    add(bases, cur, &mut acc);
}

/// [`Corrections::apply`] for a layer of more than 64 outputs (a hidden layer of 1024,
/// say, whose 4 KiB columns do not stay in cache): the chunk's flips are drawn first,
/// those at active units kept (an inactive unit's `fold_j` is zero), and applied in
/// increasing unit (by a counting sort, a batch at a time), so that a column read for one
/// particle serves the chunk's other flips of that unit; each particle's corrections
/// keep their increasing order, so its sums are the same (less the ±0 terms of the
/// inactive units, which could only turn a -0 into +0).
#[inline(always)]
fn apply_by_unit(
    terms: Terms<'_>,
    chunk: &mut impl ChunkMasks,
    bases: &mut [f32],
    order: &mut FlipOrder,
) {
    let FlipOrder {
        drawn,
        sorted,
        counts,
    } = order;
    drawn.clear();
    chunk.transition(
        #[inline(always)]
        |k, pos, on| {
            let Some((j, f)) = flip_term(terms, pos, on) else {
                return;
            };
            if f == 0.0 {
                return;
            }
            if drawn.len() == FLIP_BATCH {
                apply_batch(terms, drawn, sorted, counts, bases);
            }
            drawn.push((j as u64) << 32 | (k as u64) << 1 | u64::from(on));
        },
    );
    apply_batch(terms, drawn, sorted, counts, bases);
}

/// The flips in `drawn` (`unit << 32 | particle << 1 | on`, in drawing order) applied in
/// increasing unit, then `drawn` emptied.
#[inline(always)]
fn apply_batch(
    terms: Terms<'_>,
    drawn: &mut Vec<u64>,
    sorted: &mut [u64],
    counts: &mut [u32],
    bases: &mut [f32],
) {
    let width = terms.first.width;
    let counts = &mut counts[..width + 1];
    counts.fill(0);
    for &e in drawn.iter() {
        counts[(e >> 32) as usize + 1] += 1;
    }
    for j in 0..width {
        counts[j + 1] += counts[j];
    }
    for &e in drawn.iter() {
        let slot = &mut counts[(e >> 32) as usize];
        sorted[*slot as usize] = e;
        *slot += 1;
    }
    let rows = terms.rows;
    for &e in &sorted[..drawn.len()] {
        let (j, k, on) = ((e >> 32) as usize, (e as u32 >> 1) as usize, e & 1 == 1);
        correct(
            terms,
            &mut bases[k * rows..(k + 1) * rows],
            terms.first.offset + j,
            on,
        );
    }
    drawn.clear();
}

/// Add to a base column the effect of mask bit `pos` having just flipped to `on`:
/// `± fold_j W[:, j]` when the bit belongs to the first masked activation (nothing
/// otherwise).
#[inline(always)]
fn correct(terms: Terms<'_>, col: &mut [f32], pos: usize, on: bool) {
    let Some((j, f)) = flip_term(terms, pos, on) else {
        return;
    };
    let n = terms.rows;
    for (c, &w) in col.iter_mut().zip(&terms.columns[j * n..(j + 1) * n]) {
        *c += f * w;
    }
}

/// For mask bit `pos` flipped to `on`: its unit `j` of the first masked activation and
/// the factor `± fold_j` of column `j` in the correction, or `None` for a bit of another
/// layer. Branch-free: `fold_j` is zero for inactive units (adding ±0 changes nothing),
/// and the sign comes from the bit, which is as likely on as off.
#[inline(always)]
fn flip_term(terms: Terms<'_>, pos: usize, on: bool) -> Option<(usize, f32)> {
    let j = pos
        .checked_sub(terms.first.offset)
        .filter(|&j| j < terms.first.width)?;
    Some((
        j,
        f32::from_bits(terms.fold[j].to_bits() ^ (u32::from(!on) << 31)),
    ))
}
