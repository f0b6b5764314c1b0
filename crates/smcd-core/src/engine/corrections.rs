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
    /// On AVX-512, for 9 to 64 outputs: the columns scaled at the current input.
    scaled: Scaled,
}

/// The active units' columns scaled by their `fold_j` and padded to `lanes` (`16 V` for
/// `V` AVX-512 registers), one after another, then one zero column; `slot[j]`: unit `j`'s
/// column (the zero one at an inactive unit). A correction adds its column, negated for a
/// bit turned off, where the unscaled one is multiplied by `± fold_j` (the same value:
/// `fl(-a b) = -fl(a b)`, though a flip at an inactive unit now adds `±0` by its sign
/// alone), and every flip at an inactive unit reads the one zero column, which stays in
/// L1: 41 outputs padded to 48 are 196 KB for 1024 units, 98 KB for the 512 active ones.
#[derive(Debug, Default)]
struct Scaled {
    /// Padded width (0: none kept, the portable path).
    lanes: usize,
    columns: Vec<f32>,
    slot: Vec<u32>,
    /// Active units at the last [`Corrections::prepare`].
    active: usize,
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
        #[cfg(target_arch = "x86_64")]
        let simd = is_x86_feature_detected!("avx512f") && is_x86_feature_detected!("bmi2");
        #[cfg(target_arch = "x86_64")]
        let lanes = match (&padded, simd) {
            (Padded::L16(_), true) => 16,
            (Padded::L32(_), true) => 32,
            (Padded::L48(_), true) => 48,
            (Padded::L64(_), true) => 64,
            _ => 0,
        };
        #[cfg(not(target_arch = "x86_64"))]
        let lanes = 0;
        let scaled = Scaled {
            lanes,
            columns: vec![0.0; (width + 1) * lanes],
            slot: vec![0; if lanes > 0 { width } else { 0 }],
            active: 0,
        };
        Corrections {
            padded,
            blocks,
            width,
            scaled,
        }
    }

    /// Scale the columns at the current input (`fold`, and its `active` units), before
    /// [`Corrections::apply`] runs at it (a no-op where the columns are not kept scaled).
    pub(super) fn prepare(&mut self, fold: &[f32], active: &[u32]) {
        let Scaled {
            lanes,
            columns,
            slot,
            active: count,
        } = &mut self.scaled;
        let l = *lanes;
        if l == 0 {
            return;
        }
        let na = active.len();
        *count = na;
        slot.fill(na as u32);
        columns[na * l..(na + 1) * l].fill(0.0);
        let unscaled: &[f32] = match &self.padded {
            Padded::L16(c) => c.as_flattened(),
            Padded::L32(c) => c.as_flattened(),
            Padded::L48(c) => c.as_flattened(),
            Padded::L64(c) => c.as_flattened(),
            _ => unreachable!("scaled columns are kept for 16 to 64 lanes"),
        };
        with_simd(
            #[inline(always)]
            || {
                for (a, (d, &j)) in columns.chunks_exact_mut(l).zip(active).enumerate() {
                    let f = fold[j as usize];
                    for (d, &w) in d.iter_mut().zip(&unscaled[j as usize * l..]) {
                        *d = f * w;
                    }
                    slot[j as usize] = a as u32;
                }
            },
        );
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

    /// Whether [`Corrections::eval_scaled`] can evaluate bases (the scaled columns are
    /// kept: 9 to 64 outputs, AVX-512F and BMI2).
    pub(super) fn evaluates(&self) -> bool {
        self.scaled.lanes > 0
    }

    /// The scratch [`Corrections::eval_scaled`] needs.
    pub(super) fn scaled_scratch(&self) -> usize {
        SCALED_ROWS * self.width.next_multiple_of(16)
    }

    /// The bases of `count` mask sets (`masks(k)` gives set `k`'s words; at most
    /// [`SCALED_ITEM`]) at the current input, plus `bias` when given, into `dst` (`rows`
    /// per set): `Σ_a m_a · fold_a W[:, a]` over the active units in increasing order,
    /// each term a multiply-add, sets in registers several at a time (a faer product of
    /// this shape, 41 rows over 512 active units, packed its left side at every call
    /// and ran at a third of the rate). `active_bits`: the active units' bits in mask
    /// words; `scratch`: room for the sets' bits as `0.0 / 1.0`.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn eval_scaled<'m>(
        &self,
        active_bits: &[u64],
        masks: impl Fn(usize) -> &'m [u64],
        count: usize,
        bias: Option<&[f32]>,
        rows: usize,
        dst: &mut [f32],
        scratch: &mut [f32],
    ) {
        assert!(self.evaluates() && count <= SCALED_ITEM && dst.len() >= count * rows);
        #[cfg(target_arch = "x86_64")]
        {
            let sc = &self.scaled;
            let na = sc.active;
            let stride = na.next_multiple_of(16);
            let bits = &mut scratch[..SCALED_ROWS * stride];
            // SAFETY: the columns are kept scaled only where the CPU has AVX-512F and BMI2.
            unsafe {
                for k in 0..count {
                    unpack_active(
                        masks(k),
                        active_bits,
                        &mut bits[k * stride..(k + 1) * stride],
                    );
                }
                bits[count * stride..].fill(0.0);
                let c = &sc.columns[..];
                match sc.lanes {
                    16 => scaled_product::<1, 8>(c, na, bits, stride, count, bias, rows, dst),
                    32 => scaled_product::<2, 8>(c, na, bits, stride, count, bias, rows, dst),
                    48 => scaled_product::<3, 8>(c, na, bits, stride, count, bias, rows, dst),
                    _ => scaled_product::<4, 6>(c, na, bits, stride, count, bias, rows, dst),
                }
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        let _ = (active_bits, masks, bias, scratch);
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
        #[cfg(target_arch = "x86_64")]
        {
            let (sc, first) = (&self.scaled, terms.first);
            let (c, slot, rows) = (&sc.columns[..], &sc.slot[..], terms.rows);
            // SAFETY: the columns are kept scaled only where the CPU has AVX-512F.
            unsafe {
                match sc.lanes {
                    16 => return apply_scaled::<1>(c, slot, first, rows, chunk, bases),
                    32 => return apply_scaled::<2>(c, slot, first, rows, chunk, bases),
                    48 => return apply_scaled::<3>(c, slot, first, rows, chunk, bases),
                    64 => return apply_scaled::<4>(c, slot, first, rows, chunk, bases),
                    _ => {}
                }
            }
        }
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

/// [`apply_in_registers`] from the scaled columns (see [`Scaled`]; `columns`, `slot`),
/// `16 V` padded outputs in `V` AVX-512 registers: a flip's term is its column, its sign
/// flipped for a bit turned off, added to the accumulators (the array of the portable
/// version stays on the stack there, a load and a store per flip and register).
///
/// # Safety
/// The CPU must have AVX-512F.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn apply_scaled<const V: usize>(
    columns: &[f32],
    slot: &[u32],
    first: &MaskEntry,
    rows: usize,
    chunk: &mut impl ChunkMasks,
    bases: &mut [f32],
) {
    use std::arch::x86_64::*;
    let l = 16 * V;
    assert!(rows <= l && slot.len() == first.width);
    let lanes: [__mmask16; V] = std::array::from_fn(|v| {
        let k = rows.saturating_sub(v * 16).min(16);
        if k == 16 { 0xFFFF } else { (1u16 << k) - 1 }
    });
    let zero = _mm512_setzero_ps();
    let mut acc = [zero; V];
    let mut cur = 0usize;
    let add = |bases: &mut [f32], k: usize, acc: &mut [__m512; V]| {
        let base = &mut bases[k * rows..(k + 1) * rows];
        for v in 0..V {
            // SAFETY: the lanes below `rows - 16 v` only, inside `base`.
            unsafe {
                let p = base.as_mut_ptr().wrapping_add(v * 16);
                let x = _mm512_maskz_loadu_ps(lanes[v], p);
                _mm512_mask_storeu_ps(p, lanes[v], _mm512_add_ps(x, acc[v]));
            }
            acc[v] = zero;
        }
    };
    chunk.transition(
        #[inline(always)]
        |k, pos, on| {
            if k != cur {
                add(bases, cur, &mut acc);
                cur = k;
            }
            let Some(j) = pos.checked_sub(first.offset).filter(|&j| j < first.width) else {
                return;
            };
            let c = slot[j] as usize;
            let column = &columns[c * l..(c + 1) * l];
            let sign = _mm512_set1_epi32(i32::from(!on) << 31);
            for (v, a) in acc.iter_mut().enumerate() {
                // SAFETY: 16 values of the column's `16 V`.
                let w = unsafe { _mm512_loadu_si512(column.as_ptr().add(v * 16).cast()) };
                *a = _mm512_add_ps(*a, _mm512_castsi512_ps(_mm512_xor_si512(w, sign)));
            }
        },
    );
    add(bases, cur, &mut acc);
}

/// Mask sets per call of [`Corrections::eval_scaled`].
pub(super) const SCALED_ITEM: usize = 16;

/// Sets' rows of bits [`Corrections::eval_scaled`] fills (its calls' sets rounded up to the
/// kernels' groups of 6 and 8).
const SCALED_ROWS: usize = 24;

/// A mask's bits at the active units (`active_bits`, in mask words), in unit order, as
/// `0.0 / 1.0` into `out` (at least the active units' count rounded up to 16; zeros past
/// it).
///
/// # Safety
/// The CPU must have AVX-512F and BMI2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,bmi2")]
unsafe fn unpack_active(mask: &[u64], active_bits: &[u64], out: &mut [f32]) {
    use std::arch::x86_64::*;
    let one = _mm512_set1_ps(1.0);
    let (mut pending, mut held, mut o) = (0u128, 0u32, 0usize);
    let mut emit = |bits: u16, o: &mut usize| {
        assert!(*o + 16 <= out.len(), "room for the active units' bits");
        // SAFETY: 16 values inside `out` (just asserted).
        unsafe { _mm512_storeu_ps(out.as_mut_ptr().add(*o), _mm512_maskz_mov_ps(bits, one)) };
        *o += 16;
    };
    for (&w, &m) in mask.iter().zip(active_bits) {
        if m == 0 {
            continue;
        }
        pending |= u128::from(_pext_u64(w, m)) << held;
        held += m.count_ones();
        while held >= 16 {
            emit(pending as u16, &mut o);
            pending >>= 16;
            held -= 16;
        }
    }
    if held > 0 {
        emit(pending as u16, &mut o);
    }
    out[o..].fill(0.0);
}

/// `dst[k] = Σ_a bits[k][a] · columns[a] (+ bias)` for `count` sets (`bits`: set `k`'s
/// from `k · stride`, `na` active units; `columns`: `16 V` each), `S` sets at a time in
/// `S · V` accumulators, each term one multiply-add in increasing `a` (exact for a bit of
/// 0 or 1), the bias added last; `rows` of each set written.
///
/// # Safety
/// The CPU must have AVX-512F.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[allow(clippy::too_many_arguments)]
unsafe fn scaled_product<const V: usize, const S: usize>(
    columns: &[f32],
    na: usize,
    bits: &[f32],
    stride: usize,
    count: usize,
    bias: Option<&[f32]>,
    rows: usize,
    dst: &mut [f32],
) {
    use std::arch::x86_64::*;
    let l = 16 * V;
    assert!(rows <= l && columns.len() >= na * l && stride >= na);
    assert!(bits.len() >= count.next_multiple_of(S) * stride && dst.len() >= count * rows);
    assert!(bias.is_none_or(|b| b.len() >= rows));
    let lanes: [__mmask16; V] = std::array::from_fn(|v| {
        let k = rows.saturating_sub(v * 16).min(16);
        if k == 16 { 0xFFFF } else { (1u16 << k) - 1 }
    });
    for g in (0..count).step_by(S) {
        let mut acc = [[_mm512_setzero_ps(); V]; S];
        let sets: [&[f32]; S] = std::array::from_fn(|s| &bits[(g + s) * stride..][..na]);
        for a in 0..na {
            // SAFETY: column `a`'s `16 V` values, inside `columns` (asserted above).
            let c: [__m512; V] = std::array::from_fn(|v| unsafe {
                _mm512_loadu_ps(columns.as_ptr().add(a * l + v * 16))
            });
            for (acc, set) in acc.iter_mut().zip(&sets) {
                let m = _mm512_set1_ps(set[a]);
                for (x, &c) in acc.iter_mut().zip(&c) {
                    *x = _mm512_fmadd_ps(c, m, *x);
                }
            }
        }
        for (s, acc) in acc.iter().enumerate().take(count - g) {
            let out = &mut dst[(g + s) * rows..(g + s + 1) * rows];
            for (v, &x) in acc.iter().enumerate() {
                // SAFETY: the lanes below `rows - 16 v` only, inside `out` and `bias`.
                unsafe {
                    let x = match bias {
                        Some(b) => _mm512_add_ps(
                            x,
                            _mm512_maskz_loadu_ps(lanes[v], b.as_ptr().wrapping_add(v * 16)),
                        ),
                        None => x,
                    };
                    _mm512_mask_storeu_ps(out.as_mut_ptr().wrapping_add(v * 16), lanes[v], x);
                }
            }
        }
    }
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
/// In eight AVX-512 registers where the CPU has them, or in eight AVX2 registers for
/// each 64 rows (the same values).
pub(super) fn add_pieces<'a>(
    src: &[f32],
    dst: &mut [f32],
    pieces: impl Iterator<Item = (&'a [f32], f32)> + Clone,
) {
    assert!(src.len() == dst.len() && dst.len() <= ROW_BLOCK);
    #[cfg(target_arch = "x86_64")]
    if is_x86_feature_detected!("avx512f") {
        // SAFETY: the CPU has AVX-512F.
        unsafe { add_pieces_avx512(src, dst, pieces) };
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2.
        unsafe { add_pieces_avx2(src, dst, pieces) };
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

/// [`add_pieces`] on AVX2: each 64 rows in eight registers from `src` to `dst`, a pass
/// over the pieces per 64 rows.
///
/// # Safety
/// The CPU must have AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn add_pieces_avx2<'a>(
    src: &[f32],
    dst: &mut [f32],
    pieces: impl Iterator<Item = (&'a [f32], f32)> + Clone,
) {
    use std::arch::x86_64::*;
    const H: usize = 64;
    let n = dst.len();
    assert!(src.len() == n && n <= ROW_BLOCK);
    let mut r0 = 0;
    while r0 < n {
        let m = (n - r0).min(H);
        if m == H {
            // SAFETY: rows `r0 .. r0 + 64` are within `src`, `dst` and every piece
            // (asserted at least `n` long).
            unsafe {
                let mut acc: [__m256; 8] =
                    std::array::from_fn(|v| _mm256_loadu_ps(src.as_ptr().add(r0 + 8 * v)));
                for (piece, f) in pieces.clone() {
                    assert!(piece.len() >= n);
                    let f = _mm256_set1_ps(f);
                    for (v, a) in acc.iter_mut().enumerate() {
                        let w = _mm256_loadu_ps(piece.as_ptr().add(r0 + 8 * v));
                        *a = _mm256_add_ps(*a, _mm256_mul_ps(f, w));
                    }
                }
                for (v, a) in acc.iter().enumerate() {
                    _mm256_storeu_ps(dst.as_mut_ptr().add(r0 + 8 * v), *a);
                }
            }
        } else {
            // Lane `t` of register `v` is row `r0 + 8 v + t`: on below `n`.
            let lanes: [__m256i; 8] = std::array::from_fn(|v| {
                let k = m.saturating_sub(8 * v).min(8) as i32;
                _mm256_cmpgt_epi32(
                    _mm256_set1_epi32(k),
                    _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7),
                )
            });
            // SAFETY: each masked load and store touches rows below `n` only (a register
            // with no lane on touches no memory; its address is only computed).
            unsafe {
                let at = |p: *const f32, v: usize| p.wrapping_add(r0 + 8 * v);
                let mut acc: [__m256; 8] =
                    std::array::from_fn(|v| _mm256_maskload_ps(at(src.as_ptr(), v), lanes[v]));
                for (piece, f) in pieces.clone() {
                    assert!(piece.len() >= n);
                    let f = _mm256_set1_ps(f);
                    for (v, a) in acc.iter_mut().enumerate() {
                        let w = _mm256_maskload_ps(at(piece.as_ptr(), v), lanes[v]);
                        *a = _mm256_add_ps(*a, _mm256_mul_ps(f, w));
                    }
                }
                for (v, a) in acc.iter().enumerate() {
                    let p = dst.as_mut_ptr().wrapping_add(r0 + 8 * v);
                    _mm256_maskstore_ps(p, lanes[v], *a);
                }
            }
        }
        r0 += m;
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

    /// [`add_pieces`] (in AVX-512 or AVX2 registers where the CPU has them) against the
    /// portable loop bit for bit: 1 to [`ROW_BLOCK`] rows, no piece to forty, pieces longer than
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
                #[cfg(target_arch = "x86_64")]
                if is_x86_feature_detected!("avx2") {
                    let mut avx2 = vec![f32::NAN; n];
                    let pieces = pieces.iter().map(|(p, f)| (&p[..], *f));
                    // SAFETY: the CPU has AVX2.
                    unsafe { add_pieces_avx2(&src, &mut avx2, pieces) };
                    assert_eq!(bits(&avx2), bits(&want), "AVX2, {n} rows, {flips} pieces");
                }
            }
        }
    }

    /// A chunk whose transition is a given list of flips (`(particle, bit, value)`, in
    /// increasing particle and bit).
    struct Listed {
        count: usize,
        flips: Vec<(usize, usize, bool)>,
    }

    impl ChunkMasks for Listed {
        const MOVES: bool = true;

        fn count(&self) -> usize {
            self.count
        }

        fn transition(&mut self, mut on_flip: impl FnMut(usize, usize, bool)) {
            for &(k, pos, on) in &self.flips {
                on_flip(k, pos, on);
            }
        }

        fn mask(&self, _: usize) -> &[u64] {
            &[]
        }
    }

    /// A layer of `rows` outputs over a first masked activation of 150 units at bit 64
    /// (a third inactive), its fold, and its active units.
    fn layer(rng: &mut Rng, rows: usize) -> (MaskEntry, Vec<f32>, Vec<f32>, Vec<u32>) {
        let first = MaskEntry {
            layer: 1,
            width: 150,
            offset: 64,
        };
        let columns: Vec<f32> = (0..rows * 150)
            .map(|_| (rng.uniform() - 0.5) as f32)
            .collect();
        let fold: Vec<f32> = (0..150)
            .map(|j| {
                if j % 3 == 1 {
                    0.0
                } else {
                    rng.uniform() as f32 * 2.0
                }
            })
            .collect();
        let active = (0..150).filter(|&j| fold[j as usize] != 0.0).collect();
        (first, columns, fold, active)
    }

    /// The corrections from the scaled columns (where the CPU keeps them) against the
    /// portable ones from the unscaled columns: equal values (a flip at an inactive unit
    /// may differ in a zero's sign only, which `==` ignores), for 9 to 64 outputs, flips
    /// at active and inactive units, outside the first masked activation (ignored), and
    /// particles without any.
    #[test]
    fn scaled_corrections_match_the_portable_ones() {
        let mut rng = Rng::from_seed(21);
        for rows in [9, 16, 17, 41, 48, 64] {
            let (first, columns, fold, active) = layer(&mut rng, rows);
            let mut c = Corrections::new(&columns, rows, 150, false);
            // Two inputs in turn: the columns rescaled at the second.
            for input in [1, 2] {
                let fold: Vec<f32> = fold.iter().map(|&f| f * input as f32 * 0.75).collect();
                c.prepare(&fold, &active);
                let count = 7;
                let mut flips = Vec::new();
                for k in [0, 1, 3, 4, 6] {
                    let mut pos: Vec<usize> =
                        (0..12).map(|_| rng.below(64 + 150 + 30) as usize).collect();
                    pos.sort_unstable();
                    pos.dedup();
                    flips.extend(pos.into_iter().map(|p| (k, p, rng.below(2) == 1)));
                }
                let bases: Vec<f32> = (0..count * rows).map(|_| rng.uniform() as f32).collect();
                let terms = Terms {
                    first: &first,
                    fold: &fold,
                    columns: &columns,
                    rows,
                };
                let mut got = bases.clone();
                let mut order = FlipOrder::default();
                order.ensure(150);
                let mut chunk = Listed {
                    count,
                    flips: flips.clone(),
                };
                c.apply(terms, &mut chunk, &mut got, &mut order);
                let mut want = bases.clone();
                let mut chunk = Listed { count, flips };
                with_simd(|| match &c.padded {
                    Padded::L16(p) => apply_in_registers(p, terms, &mut chunk, &mut want),
                    Padded::L32(p) => apply_in_registers(p, terms, &mut chunk, &mut want),
                    Padded::L48(p) => apply_in_registers(p, terms, &mut chunk, &mut want),
                    Padded::L64(p) => apply_in_registers(p, terms, &mut chunk, &mut want),
                    _ => unreachable!(),
                });
                assert_eq!(got, want, "{rows} rows, input {input}");
                assert!(got != bases, "{rows} rows: nothing corrected");
            }
        }
    }

    /// The bases from the scaled columns against their definition, multiply-adds over
    /// the active units in increasing order (then the bias): bit for bit, for 9 to 64
    /// outputs, 1 to 16 sets, with and without a bias.
    #[test]
    fn scaled_bases_are_the_active_columns_summed() {
        let mut rng = Rng::from_seed(22);
        for rows in [9, 16, 17, 41, 48, 64] {
            let (first, columns, fold, active) = layer(&mut rng, rows);
            let mut c = Corrections::new(&columns, rows, 150, false);
            if !c.evaluates() {
                return;
            }
            c.prepare(&fold, &active);
            let words = 5;
            let mut bits = vec![0u64; words];
            crate::engine::family_tree::active_bits(&first, &active, &mut bits);
            for (count, bias) in [(1, false), (5, true), (8, false), (16, true), (13, true)] {
                let masks: Vec<Vec<u64>> = (0..count)
                    .map(|_| (0..words).map(|_| rng.next_u64()).collect())
                    .collect();
                let bias: Option<Vec<f32>> =
                    bias.then(|| (0..rows).map(|_| rng.uniform() as f32).collect());
                let mut got = vec![f32::NAN; count * rows];
                let mut scratch = vec![0.0; c.scaled_scratch()];
                c.eval_scaled(
                    &bits,
                    |k| &masks[k][..],
                    count,
                    bias.as_deref(),
                    rows,
                    &mut got,
                    &mut scratch,
                );
                for k in 0..count {
                    for o in 0..rows {
                        let mut want = 0.0f32;
                        for &j in &active {
                            let i = first.offset + j as usize;
                            let m = (masks[k][i / 64] >> (i % 64) & 1) as f32;
                            let w = fold[j as usize] * columns[j as usize * rows + o];
                            want = w.mul_add(m, want);
                        }
                        if let Some(b) = &bias {
                            want += b[o];
                        }
                        assert_eq!(
                            got[k * rows + o].to_bits(),
                            want.to_bits(),
                            "{rows} rows, set {k}, row {o}"
                        );
                    }
                }
            }
        }
    }
}
