//! Family corrections: after resampling, the copies of one ancestor share its mask until
//! their bits flip, so each particle starts from its family's base and adds
//! `± fold_j W[:, j]` for each flipped bit `j` of the first masked activation (the base is
//! linear in those bits). Exact up to the order of the additions.

use crate::kernels::with_simd;
use crate::mlp::MaskEntry;

use super::chunk::{ChunkMasks, FLIP_BATCH, FlipOrder, ROW_BLOCK};

/// The columns of the layer after the first mask, for the corrections.
#[derive(Debug)]
pub(super) struct Corrections {
    /// Column `j` padded with zeros to a register width, so that a flip's correction is a
    /// few whole-vector multiply-adds on register accumulators (4 outputs: one 4-wide
    /// add from a table a quarter of L1, 16 KiB for 1024 units; 41 outputs: three
    /// 16-wide ones, where the unpadded 41 took two and a scalar tail of nine).
    padded: Padded,
    /// For more than 64 outputs and a bf16 base (whose families are corrected by
    /// [`Corrections::correct_block`]; the f32 base corrects them from its scaled active
    /// columns), the columns by blocks of [`ROW_BLOCK`] rows: block `b`'s piece of column
    /// `j` at `(b · width + j) · ROW_BLOCK` (the last block padded with zeros), so that
    /// one block's pieces of every column are contiguous (as pieces of the columns
    /// themselves, 4 KiB apart, they fell into the same few cache sets). Empty otherwise.
    blocks: Vec<f32>,
    width: usize,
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
    /// For a next layer given by `columns` (`rows` each, `width` columns), with the
    /// blocked columns of [`Corrections::correct_block`] when `blocked` (a bf16 base).
    pub(super) fn new(columns: &[f32], rows: usize, width: usize, blocked: bool) -> Self {
        let padded = match rows {
            0..=4 => Padded::L4(padded(columns, rows, width)),
            5..=8 => Padded::L8(padded(columns, rows, width)),
            9..=16 => Padded::L16(padded(columns, rows, width)),
            17..=32 => Padded::L32(padded(columns, rows, width)),
            33..=48 => Padded::L48(padded(columns, rows, width)),
            49..=64 => Padded::L64(padded(columns, rows, width)),
            _ => Padded::None,
        };
        let mut blocks = Vec::new();
        if blocked && matches!(padded, Padded::None) {
            let nb = rows.div_ceil(ROW_BLOCK);
            blocks = vec![0.0; nb * width * ROW_BLOCK];
            for b in 0..nb {
                for j in 0..width {
                    let r = b * ROW_BLOCK..rows.min((b + 1) * ROW_BLOCK);
                    let dst = &mut blocks[(b * width + j) * ROW_BLOCK..][..r.len()];
                    dst.copy_from_slice(&columns[j * rows..][r]);
                }
            }
        }
        Corrections {
            padded,
            blocks,
            width,
        }
    }

    /// Block `b` of rows (`ROW_BLOCK` rows from `b · ROW_BLOCK`, fewer in the last) of a
    /// base: `dst = src` corrected at each of `flips` (`bit << 1 | value`, see
    /// `FamilyTree::flips`), in their order, by `± fold_j W[rows, j]` each (a product,
    /// then a sum). For more than 64 outputs.
    pub(super) fn correct_block(
        &self,
        terms: Terms<'_>,
        flips: &[u32],
        b: usize,
        src: &[f32],
        dst: &mut [f32],
    ) {
        debug_assert!(!self.padded() && !self.blocks.is_empty());
        let block = &self.blocks[b * self.width * ROW_BLOCK..(b + 1) * self.width * ROW_BLOCK];
        let pieces = flips.iter().filter_map(|&e| {
            let (j, f) = flip_term(terms, (e >> 1) as usize, e & 1 == 1)?;
            Some((&block[j * ROW_BLOCK..(j + 1) * ROW_BLOCK], f))
        });
        add_pieces(src, dst, pieces);
    }

    /// Whether the columns are padded to a register width (at most 64 outputs).
    pub(super) fn padded(&self) -> bool {
        !matches!(self.padded, Padded::None)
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

/// `dst = src + Σ f · piece` over `pieces` (each at least as long as `dst`, at most
/// [`ROW_BLOCK`] values), in their order, lane by lane: each term a product, then a sum.
/// In eight AVX-512 registers where the CPU has them (the same values).
pub(super) fn add_pieces<'a>(
    src: &[f32],
    dst: &mut [f32],
    pieces: impl Iterator<Item = (&'a [f32], f32)>,
) {
    assert!(src.len() == dst.len() && dst.len() <= ROW_BLOCK);
    #[cfg(target_arch = "x86_64")]
    if is_x86_feature_detected!("avx512f") {
        // SAFETY: the CPU has AVX-512F.
        unsafe { add_pieces_avx512(src, dst, pieces) };
        return;
    }
    dst.copy_from_slice(src);
    with_simd(
        #[inline(always)]
        || {
            for (piece, f) in pieces {
                for (c, &w) in dst.iter_mut().zip(&piece[..src.len()]) {
                    *c += f * w;
                }
            }
        },
    );
}

/// [`add_pieces`] with the rows in eight AVX-512 registers from `src` to `dst`.
///
/// # Safety
/// The CPU must have AVX-512F.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn add_pieces_avx512<'a>(
    src: &[f32],
    dst: &mut [f32],
    pieces: impl Iterator<Item = (&'a [f32], f32)>,
) {
    use std::arch::x86_64::*;
    const V: usize = ROW_BLOCK / 16;
    let n = dst.len();
    assert!(src.len() == n && n <= ROW_BLOCK);
    let lanes: [__mmask16; V] = std::array::from_fn(|v| {
        let k = n.saturating_sub(v * 16).min(16);
        if k == 16 { 0xFFFF } else { (1u16 << k) - 1 }
    });
    // SAFETY: each masked load reads lanes below `n` of `src` only.
    let mut acc: [__m512; V] = std::array::from_fn(|v| unsafe {
        _mm512_maskz_loadu_ps(lanes[v], src.as_ptr().add(v * 16))
    });
    for (piece, f) in pieces {
        assert!(piece.len() >= n);
        let f = _mm512_set1_ps(f);
        for (v, a) in acc.iter_mut().enumerate() {
            // SAFETY: lanes below `n` of the piece only (asserted long enough).
            let w = unsafe { _mm512_maskz_loadu_ps(lanes[v], piece.as_ptr().add(v * 16)) };
            *a = _mm512_add_ps(*a, _mm512_mul_ps(f, w));
        }
    }
    for (v, a) in acc.iter().enumerate() {
        // SAFETY: lanes below `n` of `dst` only.
        unsafe { _mm512_mask_storeu_ps(dst.as_mut_ptr().add(v * 16), lanes[v], *a) };
    }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    /// [`add_pieces`] (in AVX-512 registers where the CPU has them) against the portable
    /// loop bit for bit: 1 to [`ROW_BLOCK`] rows, no piece to forty, pieces longer than
    /// the rows, factors of both signs, values of mixed magnitude.
    #[test]
    fn pieces_add_as_the_portable_loop() {
        let mut rng = Rng::from_seed(3);
        let value = |rng: &mut Rng| {
            let e = (rng.uniform() * 20.0 - 10.0) as i32;
            ((rng.uniform() - 0.5) * 2f64.powi(e)) as f32
        };
        for n in (1..=ROW_BLOCK).step_by(7).chain([16, 64, ROW_BLOCK]) {
            for flips in [0, 1, 5, 40] {
                let src: Vec<f32> = (0..n).map(|_| value(&mut rng)).collect();
                let pieces: Vec<(Vec<f32>, f32)> = (0..flips)
                    .map(|_| {
                        let len = n + (rng.uniform() * 9.0) as usize;
                        ((0..len).map(|_| value(&mut rng)).collect(), value(&mut rng))
                    })
                    .collect();
                let mut got = vec![f32::NAN; n];
                add_pieces(&src, &mut got, pieces.iter().map(|(p, f)| (&p[..], *f)));
                let mut want = src.clone();
                for (p, f) in &pieces {
                    for (w, &v) in want.iter_mut().zip(p) {
                        *w += f * v;
                    }
                }
                let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&got), bits(&want), "{n} rows, {flips} pieces");
            }
        }
    }
}
