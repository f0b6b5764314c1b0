//! Small vector kernels for the hot loops that are not general matrix products.
//!
//! Each is written so that the compiler vectorises it and runs under `pulp`'s runtime
//! dispatch, which compiles the body for AVX-512 or AVX2+FMA where the CPU has them and
//! falls back to baseline x86-64 otherwise. Reductions sum lane by lane in a fixed order,
//! so their rounding depends on the machine's vector width, never on the thread count.

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};

use crate::team::{Threads, chunks_mut, for_each_chunk_mut};

#[cfg(target_arch = "x86_64")]
pub(crate) mod bf16;
pub(crate) mod panel_gemm;

/// `0/1` as f32 for every bit of a byte, least significant bit first.
static BYTE_BITS: [[f32; 8]; 256] = {
    let mut t = [[0.0f32; 8]; 256];
    let mut b = 0;
    while b < 256 {
        let mut i = 0;
        while i < 8 {
            t[b][i] = ((b >> i) & 1) as f32;
            i += 1;
        }
        b += 1;
    }
    t
};

#[inline(always)]
fn dispatch<R>(f: impl FnOnce() -> R) -> R {
    pulp::Arch::new().dispatch(f)
}

/// `dst = lhs · rhs` (or `dst += lhs · rhs`) as one faer product, leaving the vector
/// registers' upper halves clean.
///
/// faer's x86 micro-kernels return without `vzeroupper`; with the upper state dirty, every
/// legacy-SSE instruction after them (the crate's baseline x86-64 code outside `pulp`'s
/// dispatch, and libm's `exp`/`ln`) pays a state penalty. Clearing it changes no value.
#[inline]
pub(crate) fn gemm(
    dst: MatMut<'_, f32>,
    accum: Accum,
    lhs: MatRef<'_, f32>,
    rhs: MatRef<'_, f32>,
    par: Par,
) {
    matmul(dst, accum, lhs, rhs, 1.0f32, par);
    clear_upper_vector_state();
}

/// Clear the upper halves of the vector registers (`vzeroupper`) where the CPU has AVX.
#[inline(always)]
pub(crate) fn clear_upper_vector_state() {
    #[cfg(target_arch = "x86_64")]
    if let Some(avx) = pulp::core_arch::x86::Avx::try_new() {
        avx._mm256_zeroupper();
    }
}

/// Write bits `offset .. offset + out.len()` of `words` as 0.0/1.0 into `out`.
#[inline]
pub(crate) fn unpack_bits(words: &[u64], offset: usize, out: &mut [f32]) {
    let width = out.len();
    if offset.is_multiple_of(8) {
        let bytes_start = offset / 8;
        let full = width / 8;
        for (i, o) in out[..full * 8].chunks_exact_mut(8).enumerate() {
            let byte_idx = bytes_start + i;
            let byte = (words[byte_idx / 8] >> ((byte_idx % 8) * 8)) as u8;
            o.copy_from_slice(&BYTE_BITS[byte as usize]);
        }
        for j in full * 8..width {
            let i = offset + j;
            out[j] = ((words[i >> 6] >> (i & 63)) & 1) as f32;
        }
    } else {
        for (j, o) in out.iter_mut().enumerate() {
            let i = offset + j;
            *o = ((words[i >> 6] >> (i & 63)) & 1) as f32;
        }
    }
}

/// `Σ a_i b_i`, vectorised with two independent accumulators.
#[inline]
pub(crate) fn dot(a: &[f32], b: &[f32]) -> f32 {
    let n = a.len().min(b.len());
    let mut out = [0.0f32];
    pulp::Arch::new().dispatch(RowsDot::<1> {
        w: &a[..n],
        rows: 1,
        cols: n,
        x: &b[..n],
        out: &mut out,
    });
    out[0]
}

/// `out[c][o] = Σ_j w[o][j] · x[c][j]` for a row-major `rows × cols` matrix `w` and
/// `k ≤ 4` vectors stored one after another in `x` (`k × cols`); `out` is `k × rows`.
/// Reads each row of `w` once for all `k` vectors.
pub(crate) fn rows_dot(w: &[f32], rows: usize, cols: usize, x: &[f32], k: usize, out: &mut [f32]) {
    debug_assert!(k <= 4 && w.len() >= rows * cols && x.len() >= k * cols && out.len() >= k * rows);
    let arch = pulp::Arch::new();
    match k {
        1 => arch.dispatch(RowsDot::<1> {
            w,
            rows,
            cols,
            x,
            out,
        }),
        2 => arch.dispatch(RowsDot::<2> {
            w,
            rows,
            cols,
            x,
            out,
        }),
        3 => arch.dispatch(RowsDot::<3> {
            w,
            rows,
            cols,
            x,
            out,
        }),
        4 => arch.dispatch(RowsDot::<4> {
            w,
            rows,
            cols,
            x,
            out,
        }),
        _ => unreachable!("rows_dot takes at most 4 vectors"),
    }
}

struct RowsDot<'a, const K: usize> {
    w: &'a [f32],
    rows: usize,
    cols: usize,
    x: &'a [f32],
    out: &'a mut [f32],
}

impl<const K: usize> pulp::WithSimd for RowsDot<'_, K> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, simd: S) -> Self::Output {
        let RowsDot {
            w,
            rows,
            cols,
            x,
            out,
        } = self;
        if rows > 0 && S::as_simd_f32s(&w[..cols]).0.is_empty() {
            // Rows shorter than a vector (a two-input network's first layer): the scalar
            // tail below, without a vector reduction of zeros per row and vector (the
            // same values: that reduction adds +0.0).
            for o in 0..rows {
                let wr = &w[o * cols..(o + 1) * cols];
                for c in 0..K {
                    let mut tail = 0.0f32;
                    for (a, b) in wr.iter().zip(&x[c * cols..(c + 1) * cols]) {
                        tail = a.mul_add(*b, tail);
                    }
                    out[c * rows + o] = 0.0 + tail;
                }
            }
            return;
        }
        let xs: [(&[S::f32s], &[f32]); K] =
            std::array::from_fn(|c| S::as_simd_f32s(&x[c * cols..(c + 1) * cols]));
        let zero = simd.splat_f32s(0.0);
        for o in 0..rows {
            let (wh, wt) = S::as_simd_f32s(&w[o * cols..(o + 1) * cols]);
            let mut acc0 = [zero; K];
            let mut acc1 = [zero; K];
            let pairs = wh.len() / 2;
            for i in 0..pairs {
                let (w0, w1) = (wh[2 * i], wh[2 * i + 1]);
                for c in 0..K {
                    acc0[c] = simd.mul_add_f32s(w0, xs[c].0[2 * i], acc0[c]);
                    acc1[c] = simd.mul_add_f32s(w1, xs[c].0[2 * i + 1], acc1[c]);
                }
            }
            if wh.len() % 2 == 1 {
                let i = wh.len() - 1;
                for c in 0..K {
                    acc0[c] = simd.mul_add_f32s(wh[i], xs[c].0[i], acc0[c]);
                }
            }
            for c in 0..K {
                let mut tail = 0.0f32;
                for (a, b) in wt.iter().zip(xs[c].1) {
                    tail = a.mul_add(*b, tail);
                }
                out[c * rows + o] = simd.reduce_sum_f32s(simd.add_f32s(acc0[c], acc1[c])) + tail;
            }
        }
    }
}

/// Rows shorter than this take [`rows_dot`]'s scalar loop, one row at a time, wherever
/// it runs in vector registers of at least 8 f32 lanes ([`short_rows_in_lanes`]);
/// [`columns_dot`] computes the same values across rows.
pub(crate) const SHORT_ROWS: usize = 8;

/// Whether [`rows_dot`] dispatches to registers of at least [`SHORT_ROWS`] f32 lanes here
/// (AVX2 or AVX-512), so that its rows shorter than that take the scalar loop whose values
/// [`columns_dot`] reproduces.
pub(crate) fn short_rows_in_lanes() -> bool {
    #[cfg(target_arch = "x86_64")]
    return pulp::x86::V3::try_new().is_some();
    #[cfg(not(target_arch = "x86_64"))]
    false
}

/// [`rows_dot`] for rows shorter than [`SHORT_ROWS`], from the weight transposed (`wt`:
/// `cols × rows`, column `i` of the weight at `i · rows`), the rows side by side in vector
/// lanes: each output is `0 + fma(w_{c-1}, x_{c-1}, … fma(w_0, x_0, 0))`, the products in
/// `rows_dot`'s order, so the values are its own bit for bit. Inlined, so that it runs
/// under the caller's vector instructions (the loops over rows vectorise).
#[inline(always)]
pub(crate) fn columns_dot(
    wt: &[f32],
    rows: usize,
    cols: usize,
    x: &[f32],
    k: usize,
    out: &mut [f32],
) {
    assert!(wt.len() >= rows * cols && x.len() >= k * cols && out.len() >= k * rows);
    for c in 0..k {
        let out = &mut out[c * rows..(c + 1) * rows];
        out.fill(0.0);
        for (i, &xi) in x[c * cols..(c + 1) * cols].iter().enumerate() {
            for (o, &w) in out.iter_mut().zip(&wt[i * rows..(i + 1) * rows]) {
                *o = w.mul_add(xi, *o);
            }
        }
        for o in out.iter_mut() {
            *o += 0.0;
        }
    }
}

/// [`rows_dot`] split over rayon's threads by blocks of rows when the matrix is large
/// (each row's sums are the same whatever the split). `scratch` is reused.
pub(crate) fn rows_dot_par(
    w: &[f32],
    rows: usize,
    cols: usize,
    x: &[f32],
    k: usize,
    out: &mut [f32],
    scratch: &mut Vec<f32>,
) {
    // Only from inside a pool: from outside, rayon would hand the work to a pool worker
    // (a wake-up each way), one of which may be busy serving filter steps
    // (`team::with_external_team`); this thread does it instead.
    #[cfg(feature = "parallel")]
    if rows * cols >= 1 << 18
        && rows >= 128
        && rayon::current_num_threads() > 1
        && rayon::current_thread_index().is_some()
        && !crate::team::in_team_item()
    {
        use rayon::prelude::*;
        const BLOCK: usize = 64;
        grow(scratch, rows.div_ceil(BLOCK) * BLOCK * k);
        scratch[..rows.div_ceil(BLOCK) * BLOCK * k]
            .par_chunks_mut(BLOCK * k)
            .enumerate()
            .for_each(|(b, blk)| {
                let r0 = b * BLOCK;
                let n = (rows - r0).min(BLOCK);
                rows_dot(
                    &w[r0 * cols..(r0 + n) * cols],
                    n,
                    cols,
                    x,
                    k,
                    &mut blk[..n * k],
                );
            });
        for (b, blk) in scratch[..rows.div_ceil(BLOCK) * BLOCK * k]
            .chunks(BLOCK * k)
            .enumerate()
        {
            let r0 = b * BLOCK;
            let n = (rows - r0).min(BLOCK);
            for c in 0..k {
                out[c * rows + r0..c * rows + r0 + n].copy_from_slice(&blk[c * n..(c + 1) * n]);
            }
        }
        return;
    }
    let _ = scratch;
    rows_dot(w, rows, cols, x, k, out);
}

/// Rows per panel of a [`pack_panels`] weight: a column's piece of a panel is 512 bytes,
/// so skipping a dead column skips 8 cache lines (with 32 rows it would skip 2, which the
/// prefetchers fetch anyway).
pub(crate) const PANEL: usize = 128;

/// A row-major `rows × cols` weight repacked into panels of `PANEL` rows: panel `b` holds,
/// for each column `j`, rows `b·PANEL ..` of that column contiguously (`PANEL` floats,
/// zero-padded past the last row). [`panel_dot_par`] then streams each panel in order.
pub(crate) fn pack_panels(w: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    let panels = rows.div_ceil(PANEL);
    let mut out = vec![0.0; panels * cols * PANEL];
    for o in 0..rows {
        let (b, r) = (o / PANEL, o % PANEL);
        for j in 0..cols {
            out[(b * cols + j) * PANEL + r] = w[o * cols + j];
        }
    }
    out
}

/// A weight packed in panels: f32 ([`pack_panels`]), or bf16 ([`bf16::pack_panels`], one
/// vector only, on AVX-512F).
#[derive(Clone, Copy)]
pub(crate) enum PanelWeight<'a> {
    F32(&'a [f32]),
    #[cfg(target_arch = "x86_64")]
    Bf16(&'a [u16]),
}

/// `out[c][o] = Σ_j w[o][j] · x[c][j]` for a [`pack_panels`] weight and `K ≤ 4` vectors in
/// `x` (`K × cols`, gathered into `live`: the columns where some vector is non-zero, and
/// their values); `out` is `K × rows`. Only live columns of the weight are read, so after
/// a ReLU (about half the inputs exactly zero) half the weight stays untouched. Each
/// output sums its terms in increasing `j`, whatever the split of the panels over threads
/// (fixed groups of `PANEL_GROUP` panels, in parallel when the matrix is large). A bf16
/// weight takes one vector (`k = 1`) and sums its f32 values in the same order.
#[allow(clippy::too_many_arguments)]
pub(crate) fn panel_dot_par(
    weight: PanelWeight<'_>,
    rows: usize,
    cols: usize,
    x: &[f32],
    k: usize,
    out: &mut [f32],
    scratch: &mut PanelScratch,
    threads: Threads<'_>,
) {
    debug_assert!(k <= 4 && x.len() >= k * cols && out.len() >= k * rows);
    let PanelScratch {
        live,
        live_x,
        blocks: scratch,
    } = scratch;
    live_columns(x, cols, k, live, live_x);
    let panels = rows.div_ceil(PANEL);
    let (live, live_x) = (&live[..], &live_x[..]);
    // Panels `p0 .. p0 + n` into `dst` (`K × n·PANEL`, column `c` at `c·n·PANEL`).
    #[cfg(target_arch = "x86_64")]
    if let PanelWeight::Bf16(_) = weight {
        assert!(k == 1, "a bf16 panel product takes one vector");
        assert!(
            is_x86_feature_detected!("avx512f"),
            "bf16 panels need AVX-512F"
        );
    }
    let group = |p0: usize, n: usize, dst: &mut [f32]| match (weight, k) {
        (PanelWeight::F32(packed), 1) => panels_k::<1>(packed, cols, live, live_x, p0, n, dst),
        (PanelWeight::F32(packed), 2) => panels_k::<2>(packed, cols, live, live_x, p0, n, dst),
        (PanelWeight::F32(packed), 3) => panels_k::<3>(packed, cols, live, live_x, p0, n, dst),
        (PanelWeight::F32(packed), 4) => panels_k::<4>(packed, cols, live, live_x, p0, n, dst),
        // SAFETY: AVX-512F was asserted above.
        #[cfg(target_arch = "x86_64")]
        (PanelWeight::Bf16(packed), _) => unsafe {
            bf16::panel_pieces(packed, cols, live, live_x, p0, n, dst)
        },
        _ => unreachable!("panel_dot_par takes at most 4 vectors"),
    };
    let stride = PANEL_GROUP * PANEL * k;
    let groups = panels.div_ceil(PANEL_GROUP);
    grow(scratch, groups * stride);
    for_each_chunk_mut(
        threads.pool_only_if(groups > 1 && rows * cols >= 1 << 18),
        chunks_mut(&mut scratch[..groups * stride], stride),
        |g, blk| {
            let p0 = g * PANEL_GROUP;
            group(p0, (panels - p0).min(PANEL_GROUP), blk);
        },
    );
    for (g, blk) in scratch[..groups * stride].chunks(stride).enumerate() {
        let r0 = g * PANEL_GROUP * PANEL;
        let n = (rows - r0).min(PANEL_GROUP * PANEL);
        let len = (panels - g * PANEL_GROUP).min(PANEL_GROUP) * PANEL;
        for c in 0..k {
            out[c * rows + r0..c * rows + r0 + n].copy_from_slice(&blk[c * len..c * len + n]);
        }
    }
}

/// The columns `j` where any of the `k` vectors of `x` (`k × cols`) is nonzero, in
/// increasing order, into `live`, and their `k` values each into `live_x`. On AVX-512, 16
/// columns per compare (a ReLU input is about half zeros, and with block sums nearly all).
fn live_columns(x: &[f32], cols: usize, k: usize, live: &mut Vec<u32>, live_x: &mut Vec<f32>) {
    live.clear();
    live_x.clear();
    let mut push = |j: usize| {
        live.push(j as u32);
        live_x.extend((0..k).map(|c| x[c * cols + j]));
    };
    #[cfg(target_arch = "x86_64")]
    if is_x86_feature_detected!("avx512f") {
        let mut j0 = 0;
        while j0 < cols {
            let n = (cols - j0).min(16);
            // SAFETY: the CPU has AVX-512F; each vector reads `n` values within `x`.
            let mut bits = unsafe { nonzero_lanes(x, cols, k, j0, n) };
            while bits != 0 {
                push(j0 + bits.trailing_zeros() as usize);
                bits &= bits - 1;
            }
            j0 += 16;
        }
        return;
    }
    for j in 0..cols {
        if (0..k).any(|c| x[c * cols + j] != 0.0) {
            push(j);
        }
    }
}

/// Bit `t` set when any of the `k` vectors of `x` is nonzero (or NaN, as `!= 0.0` says) at
/// column `j0 + t`, `t < n ≤ 16`.
///
/// # Safety
/// The CPU must have AVX-512F.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn nonzero_lanes(x: &[f32], cols: usize, k: usize, j0: usize, n: usize) -> u32 {
    use std::arch::x86_64::*;
    assert!(n <= 16 && j0 + n <= cols && x.len() >= k * cols);
    let lanes: __mmask16 = if n == 16 { 0xFFFF } else { (1u16 << n) - 1 };
    let mut bits: __mmask16 = 0;
    for c in 0..k {
        // SAFETY: `n` values from `c · cols + j0`, within `x` (asserted).
        let v = unsafe { _mm512_maskz_loadu_ps(lanes, x.as_ptr().add(c * cols + j0)) };
        bits |= _mm512_mask_cmp_ps_mask::<_CMP_NEQ_UQ>(lanes, v, _mm512_setzero_ps());
    }
    u32::from(bits)
}

/// Reused buffers of [`panel_dot_par`]: the live columns, their values, and the outputs of
/// the parallel blocks.
#[derive(Debug, Default)]
pub(crate) struct PanelScratch {
    live: Vec<u32>,
    live_x: Vec<f32>,
    blocks: Vec<f32>,
}

impl PanelScratch {
    /// Room for `cols` live columns of `k` values and `rows` outputs of `k` values.
    pub(crate) fn with_capacity(rows: usize, cols: usize, k: usize) -> Self {
        PanelScratch {
            live: Vec::with_capacity(cols),
            live_x: Vec::with_capacity(cols * k),
            blocks: vec![0.0; rows.div_ceil(PANEL_GROUP * PANEL) * PANEL_GROUP * PANEL * k],
        }
    }
}

/// Panels per parallel task of [`panel_dot_par`] (256 rows).
const PANEL_GROUP: usize = 2;

#[inline(always)]
fn panels_k<const K: usize>(
    packed: &[f32],
    cols: usize,
    live: &[u32],
    live_x: &[f32],
    p0: usize,
    n: usize,
    dst: &mut [f32],
) {
    pulp::Arch::new().dispatch(Panels::<K> {
        packed,
        cols,
        live,
        live_x,
        p0,
        n,
        dst,
    });
}

struct Panels<'a, const K: usize> {
    packed: &'a [f32],
    cols: usize,
    live: &'a [u32],
    live_x: &'a [f32],
    p0: usize,
    n: usize,
    dst: &'a mut [f32],
}

impl<const K: usize> pulp::WithSimd for Panels<'_, K> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, simd: S) -> Self::Output {
        let Panels {
            packed,
            cols,
            live,
            live_x,
            p0,
            n,
            dst,
        } = self;
        // Vectors per panel column: 8 under AVX-512, 16 under AVX2, 32 with 128-bit SIMD,
        // taken `SUB` at a time (each sub-block a pass over the live columns, its
        // accumulators in registers); no SIMD takes the scalar loop.
        const SUB: usize = 8;
        let lanes = S::as_simd_f32s(&[0.0f32; PANEL]).0.len();
        if lanes == 0 || lanes % SUB != 0 {
            for p in 0..n {
                let panel = &packed[(p0 + p) * cols * PANEL..(p0 + p + 1) * cols * PANEL];
                let mut acc = [[0.0f32; PANEL]; K];
                for (l, &j) in live.iter().enumerate() {
                    let w = &panel[j as usize * PANEL..(j as usize + 1) * PANEL];
                    for c in 0..K {
                        let xj = live_x[l * K + c];
                        for (a, &wv) in acc[c].iter_mut().zip(w) {
                            *a = xj.mul_add(wv, *a);
                        }
                    }
                }
                for c in 0..K {
                    let at = c * n * PANEL + p * PANEL;
                    dst[at..at + PANEL].copy_from_slice(&acc[c]);
                }
            }
            return;
        }
        let zero = simd.splat_f32s(0.0);
        for p in 0..n {
            let panel = &packed[(p0 + p) * cols * PANEL..(p0 + p + 1) * cols * PANEL];
            for v0 in (0..lanes).step_by(SUB) {
                let mut acc = [[zero; SUB]; K];
                for (l, &j) in live.iter().enumerate() {
                    if v0 == 0 {
                        prefetch_column(panel, live, l + PREFETCH_AHEAD);
                    }
                    let (w, _) =
                        S::as_simd_f32s(&panel[j as usize * PANEL..(j as usize + 1) * PANEL]);
                    let w = &w[v0..v0 + SUB];
                    let xs = &live_x[l * K..(l + 1) * K];
                    for c in 0..K {
                        let xj = simd.splat_f32s(xs[c]);
                        for v in 0..SUB {
                            acc[c][v] = simd.mul_add_f32s(xj, w[v], acc[c][v]);
                        }
                    }
                }
                for c in 0..K {
                    let at = c * n * PANEL + p * PANEL;
                    let (out, _) = S::as_mut_simd_f32s(&mut dst[at..at + PANEL]);
                    for (o, a) in out[v0..v0 + SUB].iter_mut().zip(acc[c]) {
                        *o = a;
                    }
                }
            }
        }
    }
}

/// Live columns ahead of the one being read whose panel piece [`panel_dot_par`] asks the
/// cache for: the live columns are scattered pieces (512 bytes in f32, 256 in bf16),
/// which the hardware prefetchers do not see coming.
pub(crate) const PREFETCH_AHEAD: usize = 8;

/// Prefetch into L1 the panel piece (`PANEL` values, f32 or bf16) of live column
/// `live[l]`, if there is one.
#[inline(always)]
pub(crate) fn prefetch_column<T>(panel: &[T], live: &[u32], l: usize) {
    if let Some(&j) = live.get(l) {
        prefetch_slice(&panel[j as usize * PANEL..(j as usize + 1) * PANEL]);
    }
}

/// Mask rows ahead that [`prefetch_slice`] is asked for where rows are read in an order
/// of their own (as many as the panel products' columns, [`PREFETCH_AHEAD`]).
pub(crate) const MASK_AHEAD: usize = PREFETCH_AHEAD;

/// Prefetch into L1 every cache line of `s` (a no-op off x86-64). For rows read in an
/// order the hardware prefetchers cannot follow, such as the masks of a step's families
/// or ancestors, after the prefix has streamed its weights through L2.
#[inline(always)]
pub(crate) fn prefetch_slice<T>(s: &[T]) {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
        // From the line of the first byte to the line of the last.
        let lead = s.as_ptr() as usize & 63;
        let first = s.as_ptr().cast::<i8>().wrapping_sub(lead);
        for offset in (0..lead + std::mem::size_of_val(s)).step_by(64) {
            // SAFETY: a prefetch reads nothing architecturally.
            unsafe { _mm_prefetch::<_MM_HINT_T0>(first.wrapping_add(offset)) };
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = s;
}

/// `dst = lhs · rhs` as faer GEMMs over fixed blocks of `MATMUL_BLOCK` rows of `dst`,
/// run in parallel with rayon when the product is large (and this is not an item of a
/// team, see [`crate::team::in_team_item`]). The blocks depend only on the shapes, never
/// on the number of threads, so the result is bit-identical for any pool.
pub(crate) fn matmul_rows(dst: MatMut<'_, f32>, lhs: MatRef<'_, f32>, rhs: MatRef<'_, f32>) {
    let (m, n) = (dst.nrows(), dst.ncols());
    let k = lhs.ncols();
    if m >= 2 * MATMUL_BLOCK && m * n * k >= 1 << 20 {
        split_rows(dst, lhs, rhs);
    } else {
        gemm(dst, Accum::Replace, lhs, rhs, Par::Seq);
    }
}

/// Rows per block of [`matmul_rows`].
const MATMUL_BLOCK: usize = 128;

fn split_rows(dst: MatMut<'_, f32>, lhs: MatRef<'_, f32>, rhs: MatRef<'_, f32>) {
    let m = dst.nrows();
    if m <= MATMUL_BLOCK {
        gemm(dst, Accum::Replace, lhs, rhs, Par::Seq);
        return;
    }
    let mid = m.div_ceil(MATMUL_BLOCK) / 2 * MATMUL_BLOCK;
    let (d0, d1) = dst.split_at_row_mut(mid);
    let (l0, l1) = lhs.split_at_row(mid);
    // In a team's item the same blocks run in order on this thread.
    #[cfg(feature = "parallel")]
    if !crate::team::in_team_item() {
        rayon::join(|| split_rows(d0, l0, rhs), || split_rows(d1, l1, rhs));
        return;
    }
    split_rows(d0, l0, rhs);
    split_rows(d1, l1, rhs);
}

/// `col[j] = act(col[j] + bias[j]) · m[j] · scale` for ReLU, vectorised.
#[inline]
pub(crate) fn bias_relu_mask(col: &mut [f32], bias: &[f32], m: &[f32], scale: f32) {
    dispatch(
        #[inline(always)]
        || {
            for ((v, &b), &mj) in col.iter_mut().zip(bias).zip(m) {
                *v = (*v + b).max(0.0) * (mj * scale);
            }
        },
    )
}

/// `acc[j] += w · m[j]` over one 64-bit word's bits, for the MMSE accumulation. The bit
/// selects `w` or `+0.0` through an integer mask (no int-to-float conversion), which
/// vectorises; adding `+0.0` leaves every accumulator bit-identical to skipping it.
#[inline(always)]
pub(crate) fn accumulate_word(acc: &mut [f64; 64], word: u64, w: f64) {
    let wb = w.to_bits();
    for (b, a) in acc.iter_mut().enumerate() {
        let sel = 0u64.wrapping_sub((word >> b) & 1);
        *a += f64::from_bits(wb & sel);
    }
}

/// `acc[64 i + b] += w_s` for every set `s < count` (`(words_s, w_s) = set(s)`) of nonzero
/// weight and every set bit `b` of `words_s[first + i]`, `i < acc.len() / 64`: the MMSE
/// accumulation over many masks, in a fixed order whatever the threads. On AVX-512, two
/// words' 128 lanes stay in registers across all sets: blocks of [`F32_BLOCK`] sets are
/// summed in f32 (one masked add per 16 bits), each block's sums then added to f64 lanes
/// (within about 1e-7 of the f64 sum: the weights rounded to f32, 16 terms per partial
/// sum); on AVX2 the same sums in the same order (so the same values), a word at a time
/// with its f64 sums in `acc`; elsewhere every weight is added in f64, word by word,
/// through [`accumulate_word`].
#[inline]
pub(crate) fn accumulate_masks<'a>(
    acc: &mut [f64],
    first: usize,
    count: usize,
    set: impl Fn(usize) -> (&'a [u64], f64),
) {
    #[cfg(target_arch = "x86_64")]
    if is_x86_feature_detected!("avx512f") {
        // SAFETY: the CPU has AVX-512F.
        unsafe { accumulate_masks_avx512(acc, first, count, set) };
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2.
        unsafe { accumulate_masks_avx2(acc, first, count, set) };
        return;
    }
    accumulate_masks_f64(acc, first, count, set);
}

/// [`accumulate_masks`] with every weight added in f64.
#[inline]
fn accumulate_masks_f64<'a>(
    acc: &mut [f64],
    first: usize,
    count: usize,
    set: impl Fn(usize) -> (&'a [u64], f64),
) {
    with_simd(
        #[inline(always)]
        || {
            for s in 0..count {
                let (words, w) = set(s);
                if w == 0.0 {
                    continue;
                }
                for (a, &word) in acc.chunks_exact_mut(64).zip(&words[first..]) {
                    if word != 0 {
                        let a: &mut [f64; 64] = a.try_into().expect("64 accumulators per word");
                        accumulate_word(a, word, w);
                    }
                }
            }
        },
    );
}

/// Sets per f32 partial sum of [`accumulate_masks`] on AVX-512.
#[cfg(target_arch = "x86_64")]
const F32_BLOCK: usize = 16;

/// [`accumulate_masks`] on AVX-512F, two words at a time.
///
/// # Safety
/// The CPU must have AVX-512F.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn accumulate_masks_avx512<'a>(
    acc: &mut [f64],
    first: usize,
    count: usize,
    set: impl Fn(usize) -> (&'a [u64], f64),
) {
    let words = acc.len() / 64;
    let mut i = 0;
    while i + 2 <= words {
        // SAFETY: the CPU has AVX-512F.
        unsafe {
            accumulate_words_avx512::<2>(&mut acc[64 * i..64 * (i + 2)], first + i, count, &set)
        };
        i += 2;
    }
    if i < words {
        // SAFETY: as above, one word.
        unsafe {
            accumulate_words_avx512::<1>(&mut acc[64 * i..64 * (i + 1)], first + i, count, &set)
        };
    }
}

/// `W` words of [`accumulate_masks`] from mask word `word0` on: their `64 W` lanes in f64
/// registers over every set, and in f32 registers over each block of sets.
///
/// # Safety
/// The CPU must have AVX-512F.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
unsafe fn accumulate_words_avx512<'a, const W: usize>(
    acc: &mut [f64],
    word0: usize,
    count: usize,
    set: &impl Fn(usize) -> (&'a [u64], f64),
) {
    use std::arch::x86_64::*;
    assert_eq!(acc.len(), 64 * W);
    let mut r = [[_mm512_setzero_pd(); 8]; W];
    for (w, regs) in r.iter_mut().enumerate() {
        for (q, v) in regs.iter_mut().enumerate() {
            // SAFETY: 8 lanes from `64 w + 8 q`, within `acc` (asserted).
            *v = unsafe { _mm512_loadu_pd(acc.as_ptr().add(64 * w + 8 * q)) };
        }
    }
    let mut start = 0;
    while start < count {
        let end = (start + F32_BLOCK).min(count);
        let mut part = [[_mm512_setzero_ps(); 4]; W];
        for s in start..end {
            let (words, weight) = set(s);
            if weight == 0.0 {
                continue;
            }
            let wv = _mm512_set1_ps(weight as f32);
            for (w, regs) in part.iter_mut().enumerate() {
                let word = words[word0 + w];
                for (p, v) in regs.iter_mut().enumerate() {
                    *v = _mm512_mask_add_ps(*v, (word >> (16 * p)) as u16, *v, wv);
                }
            }
        }
        // Lanes `16 p .. 16 p + 16` of a word: f64 registers `2 p` and `2 p + 1`.
        for (regs, parts) in r.iter_mut().zip(&part) {
            for (p, &v) in parts.iter().enumerate() {
                let lo = _mm512_cvtps_pd(_mm512_castps512_ps256(v));
                let hi = _mm512_cvtps_pd(_mm256_castpd_ps(_mm512_extractf64x4_pd(
                    _mm512_castps_pd(v),
                    1,
                )));
                regs[2 * p] = _mm512_add_pd(regs[2 * p], lo);
                regs[2 * p + 1] = _mm512_add_pd(regs[2 * p + 1], hi);
            }
        }
        start = end;
    }
    for (w, regs) in r.iter().enumerate() {
        for (q, v) in regs.iter().enumerate() {
            // SAFETY: as the loads.
            unsafe { _mm512_storeu_pd(acc.as_mut_ptr().add(64 * w + 8 * q), *v) };
        }
    }
}

/// [`accumulate_masks`] on AVX2: for each word, its 64 lanes in eight f32 registers over
/// each block of [`F32_BLOCK`] sets (the weight and-ed with the lanes of the set's bits:
/// adding `+0.0` where a bit is clear leaves a sum of nonnegative weights as skipping it
/// does, so AVX-512's masked adds' values), each block's sums then added to the f64 sums
/// in `acc`.
///
/// # Safety
/// The CPU must have AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn accumulate_masks_avx2<'a>(
    acc: &mut [f64],
    first: usize,
    count: usize,
    set: impl Fn(usize) -> (&'a [u64], f64),
) {
    use std::arch::x86_64::*;
    let bits = byte_lane_bits();
    for (i, a) in acc.chunks_exact_mut(64).enumerate() {
        let mut start = 0;
        while start < count {
            let end = (start + F32_BLOCK).min(count);
            let mut part = [_mm256_setzero_ps(); 8];
            for s in start..end {
                let (words, weight) = set(s);
                if weight == 0.0 {
                    continue;
                }
                let wv = _mm256_set1_ps(weight as f32);
                let word = words[first + i];
                for half in 0..2 {
                    let h = _mm256_set1_epi32((word >> (32 * half)) as u32 as i32);
                    for (q, &b) in bits.iter().enumerate() {
                        let v = &mut part[4 * half + q];
                        *v = _mm256_add_ps(*v, _mm256_and_ps(wv, byte_lanes(h, b)));
                    }
                }
            }
            // Lanes `8 v .. 8 v + 8` of the word: f64 sums `8 v ..`, two vectors.
            for (v, &p) in part.iter().enumerate() {
                let lo = _mm256_cvtps_pd(_mm256_castps256_ps128(p));
                let hi = _mm256_cvtps_pd(_mm256_extractf128_ps(p, 1));
                // SAFETY: 8 lanes from `8 v`, within the word's 64.
                unsafe {
                    let at = a.as_mut_ptr().add(8 * v);
                    _mm256_storeu_pd(at, _mm256_add_pd(_mm256_loadu_pd(at), lo));
                    _mm256_storeu_pd(at.add(4), _mm256_add_pd(_mm256_loadu_pd(at.add(4)), hi));
                }
            }
            start = end;
        }
    }
}

/// For spreading mask bits to AVX2 lanes: `bits[q]` holds bit `8 q + t` in lane `t`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
pub(crate) fn byte_lane_bits() -> [std::arch::x86_64::__m256i; 4] {
    use std::arch::x86_64::*;
    std::array::from_fn(|q| {
        let b = 8 * q as i32;
        _mm256_setr_epi32(
            1 << b,
            1 << (b + 1),
            1 << (b + 2),
            1 << (b + 3),
            1 << (b + 4),
            1 << (b + 5),
            1 << (b + 6),
            1 << (b + 7),
        )
    })
}

/// All ones in lane `t` where bit `8 q + t` of `h` (a 32-bit word in every lane) is set,
/// zero elsewhere; `bits` is [`byte_lane_bits`]`()[q]`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
pub(crate) fn byte_lanes(
    h: std::arch::x86_64::__m256i,
    bits: std::arch::x86_64::__m256i,
) -> std::arch::x86_64::__m256 {
    use std::arch::x86_64::*;
    _mm256_castsi256_ps(_mm256_cmpeq_epi32(_mm256_and_si256(h, bits), bits))
}

/// Grow `v` to at least `n` elements (a no-op once it has them).
pub(crate) fn grow<T: Default + Clone>(v: &mut Vec<T>, n: usize) {
    if v.len() < n {
        v.resize(n, T::default());
    }
}

/// Run `f` under the best available instruction set.
#[inline(always)]
pub(crate) fn with_simd<R>(f: impl FnOnce() -> R) -> R {
    dispatch(f)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The MMSE accumulation (AVX-512 registers where the CPU has them) against adding
    /// each set's weight bit by bit in set order, for odd and even word counts, from the
    /// first word and from the second, with sets of weight zero and more sets than one
    /// f32 block: the f64 path gives the same bits, the AVX-512 one agrees within 1e-7,
    /// and the AVX-512 and AVX2 ones give the bits of their definition (each block of
    /// [`F32_BLOCK`] sets summed in f32 in set order, then added in f64).
    #[test]
    fn accumulate_masks_matches_bit_by_bit_sums() {
        let mut rng = crate::rng::Rng::stream(9, crate::rng::Domain::User, 0, 0);
        for words in [1, 2, 3, 16, 17] {
            for first in [0, 1] {
                let n = 53;
                let sets: Vec<Vec<u64>> = (0..n)
                    .map(|_| (0..words + first).map(|_| rng.next_u64()).collect())
                    .collect();
                let weights: Vec<f64> = (0..n)
                    .map(|s| {
                        if s % 5 == 0 {
                            0.0
                        } else {
                            rng.uniform() / n as f64
                        }
                    })
                    .collect();
                let mut got = vec![0.25f64; 64 * words];
                let mut exact = got.clone();
                let mut want = got.clone();
                accumulate_masks(&mut got, first, n, |s| (&sets[s][..], weights[s]));
                accumulate_masks_f64(&mut exact, first, n, |s| (&sets[s][..], weights[s]));
                for (set, &w) in sets.iter().zip(&weights) {
                    if w == 0.0 {
                        continue;
                    }
                    for (j, a) in want.iter_mut().enumerate() {
                        if (set[first + j / 64] >> (j % 64)) & 1 == 1 {
                            *a += w;
                        }
                    }
                }
                let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&exact), bits(&want), "{words} words from word {first}");
                #[cfg(target_arch = "x86_64")]
                {
                    let mut blocked = vec![0.25f64; 64 * words];
                    for (j, a) in blocked.iter_mut().enumerate() {
                        for block in (0..n).collect::<Vec<_>>().chunks(F32_BLOCK) {
                            let mut part = 0.0f32;
                            for &s in block {
                                if weights[s] != 0.0
                                    && (sets[s][first + j / 64] >> (j % 64)) & 1 == 1
                                {
                                    part += weights[s] as f32;
                                }
                            }
                            *a += f64::from(part);
                        }
                    }
                    if is_x86_feature_detected!("avx512f") {
                        assert_eq!(
                            bits(&got),
                            bits(&blocked),
                            "AVX-512, {words} words from {first}"
                        );
                    }
                    if is_x86_feature_detected!("avx2") {
                        let mut avx2 = vec![0.25f64; 64 * words];
                        // SAFETY: the CPU has AVX2.
                        unsafe {
                            accumulate_masks_avx2(&mut avx2, first, n, |s| {
                                (&sets[s][..], weights[s])
                            })
                        };
                        assert_eq!(
                            bits(&avx2),
                            bits(&blocked),
                            "AVX2, {words} words from {first}"
                        );
                    }
                }
                for (j, (g, w)) in got.iter().zip(&want).enumerate() {
                    assert!(
                        (g - w).abs() <= 1e-7,
                        "{words} words from {first}, lane {j}: {g} vs {w}"
                    );
                }
            }
        }
    }

    #[test]
    fn unpack_matches_bit_tests() {
        let words = [0xDEAD_BEEF_0123_4567u64, 0x0F0F_F0F0_AAAA_5555];
        for offset in [0, 3, 8, 61, 64] {
            for width in [1, 7, 8, 9, 40, 64] {
                if offset + width > 128 {
                    continue;
                }
                let mut out = vec![9.0; width];
                unpack_bits(&words, offset, &mut out);
                for (j, &v) in out.iter().enumerate() {
                    let i = offset + j;
                    assert_eq!(
                        v,
                        ((words[i / 64] >> (i % 64)) & 1) as f32,
                        "offset {offset} width {width} j {j}"
                    );
                }
            }
        }
    }

    /// [`columns_dot`] from the transposed weight against [`rows_dot`]'s scalar loop: the
    /// same bits for every short row length, 1 to 4 vectors, unit counts around the
    /// register widths, weights and inputs over many magnitudes and of both signs (and
    /// products that cancel to zero).
    #[test]
    fn columns_dot_is_rows_dot_bit_for_bit() {
        if !short_rows_in_lanes() {
            return;
        }
        let mut rng = crate::rng::Rng::from_seed(21);
        let value = |rng: &mut crate::rng::Rng| {
            let v =
                (rng.normal() * 4.0).exp2() as f32 * if rng.uniform() < 0.5 { -1.0 } else { 1.0 };
            if rng.uniform() < 0.05 { 0.0 } else { v }
        };
        for cols in 1..SHORT_ROWS {
            for rows in [1, 7, 15, 16, 17, 33, 1000] {
                let w: Vec<f32> = (0..rows * cols).map(|_| value(&mut rng)).collect();
                let wt: Vec<f32> = (0..cols * rows)
                    .map(|t| w[(t % rows) * cols + t / rows])
                    .collect();
                for k in 1..=4 {
                    let mut x: Vec<f32> = (0..k * cols).map(|_| value(&mut rng)).collect();
                    if cols >= 2 && w[1] != 0.0 {
                        // Row 0's two products cancel for vector 0.
                        x[1] = -x[0] * w[0] / w[1];
                    }
                    let (mut want, mut got) = (vec![f32::NAN; k * rows], vec![f32::NAN; k * rows]);
                    rows_dot(&w, rows, cols, &x, k, &mut want);
                    with_simd(
                        #[inline(always)]
                        || columns_dot(&wt, rows, cols, &x, k, &mut got),
                    );
                    let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
                    assert_eq!(bits(&got), bits(&want), "{rows} x {cols}, {k} vectors");
                }
            }
        }
    }

    #[test]
    fn rows_dot_matches_naive() {
        for (rows, cols) in [(3, 5), (40, 2), (17, 33), (8, 64), (2, 100)] {
            let w: Vec<f32> = (0..rows * cols)
                .map(|i| ((i * 37 % 19) as f32 - 9.0) / 7.0)
                .collect();
            for k in 1..=4 {
                let x: Vec<f32> = (0..k * cols)
                    .map(|i| ((i * 11 % 23) as f32 - 11.0) / 5.0)
                    .collect();
                let mut out = vec![0.0; k * rows];
                rows_dot(&w, rows, cols, &x, k, &mut out);
                for c in 0..k {
                    for o in 0..rows {
                        let e: f64 = (0..cols)
                            .map(|j| f64::from(w[o * cols + j]) * f64::from(x[c * cols + j]))
                            .sum();
                        let g = f64::from(out[c * rows + o]);
                        assert!(
                            (g - e).abs() <= 1e-4 * (1.0 + e.abs()),
                            "{rows}x{cols} k{k}: {g} vs {e}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn parallel_rows_dot_is_bit_identical() {
        let (rows, cols) = (300, 1000);
        let w: Vec<f32> = (0..rows * cols)
            .map(|i| ((i * 37 % 101) as f32 - 50.0) / 70.0)
            .collect();
        let x: Vec<f32> = (0..3 * cols)
            .map(|i| ((i * 13 % 29) as f32 - 14.0) / 9.0)
            .collect();
        let mut a = vec![0.0; 3 * rows];
        let mut b = vec![0.0; 3 * rows];
        rows_dot(&w, rows, cols, &x, 3, &mut a);
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        pool.install(|| rows_dot_par(&w, rows, cols, &x, 3, &mut b, &mut Vec::new()));
        assert_eq!(a, b);
    }

    /// The live columns against their definition: a column is live when any vector is
    /// nonzero there (NaN included, -0.0 not), whichever vector that is, over widths with
    /// and without a partial last block of 16.
    #[test]
    fn live_columns_match_their_definition() {
        for cols in [1, 15, 16, 17, 100] {
            for k in 1..=4 {
                let x: Vec<f32> = (0..k * cols)
                    .map(|i| {
                        let (c, j) = (i / cols, i % cols);
                        match (j * 7 + c * 3) % 11 {
                            0 => 1.5,
                            1 => f32::NAN,
                            2 => -0.0,
                            3 if c == k - 1 => -2.0,
                            _ => 0.0,
                        }
                    })
                    .collect();
                let (mut live, mut live_x) = (Vec::new(), Vec::new());
                live_columns(&x, cols, k, &mut live, &mut live_x);
                let want: Vec<u32> = (0..cols)
                    .filter(|&j| (0..k).any(|c| x[c * cols + j] != 0.0))
                    .map(|j| j as u32)
                    .collect();
                assert_eq!(live, want, "{cols} columns, {k} vectors");
                let x = &x;
                let want_x: Vec<u32> = want
                    .iter()
                    .flat_map(|&j| (0..k).map(move |c| x[c * cols + j as usize].to_bits()))
                    .collect();
                let got_x: Vec<u32> = live_x.iter().map(|v| v.to_bits()).collect();
                assert_eq!(got_x, want_x);
            }
        }
    }

    /// The panel kernel against a naive f64 matrix-vector product, for every vector count,
    /// a row count that is not a multiple of the panel, inputs a third zero (skipped
    /// columns) or all zero, and bit for bit against each output's fused multiply-adds
    /// over the live columns in order, and on a team of 2 threads bit-identical to no
    /// team.
    #[test]
    fn panel_dot_matches_naive_and_any_team() {
        let (rows, cols) = (300, 1000);
        {
            let packed = pack_panels(&vec![1.0; rows * cols], rows, cols);
            let mut a = vec![f32::NAN; rows];
            let mut scratch = PanelScratch::with_capacity(rows, cols, 1);
            let x = vec![0.0; cols];
            let weight = PanelWeight::F32(&packed);
            panel_dot_par(
                weight,
                rows,
                cols,
                &x,
                1,
                &mut a,
                &mut scratch,
                Threads::Seq,
            );
            assert!(a.iter().all(|&v| v == 0.0), "no live column");
        }
        let w: Vec<f32> = (0..rows * cols)
            .map(|i| ((i * 37 % 101) as f32 - 50.0) / 70.0)
            .collect();
        let packed = pack_panels(&w, rows, cols);
        for k in 1..=4 {
            let x: Vec<f32> = (0..k * cols)
                .map(|i| {
                    // Column j is zero in every vector when j % 3 == 0.
                    if (i % cols) % 3 == 0 {
                        0.0
                    } else {
                        ((i * 13 % 29) as f32 - 14.0) / 9.0
                    }
                })
                .collect();
            let mut a = vec![0.0; k * rows];
            let mut scratch = PanelScratch::with_capacity(rows, cols, k);
            panel_dot_par(
                PanelWeight::F32(&packed),
                rows,
                cols,
                &x,
                k,
                &mut a,
                &mut scratch,
                Threads::Seq,
            );
            for c in 0..k {
                for o in 0..rows {
                    let want: f64 = (0..cols)
                        .map(|j| f64::from(w[o * cols + j]) * f64::from(x[c * cols + j]))
                        .sum();
                    let got = f64::from(a[c * rows + o]);
                    assert!(
                        (got - want).abs() <= 1e-4 * (1.0 + want.abs()),
                        "k {k} c {c} o {o}"
                    );
                    let live = (0..cols).filter(|j| (0..k).any(|c| x[c * cols + j] != 0.0));
                    let fused = live.fold(0.0f32, |acc, j| {
                        x[c * cols + j].mul_add(w[o * cols + j], acc)
                    });
                    assert_eq!(
                        a[c * rows + o].to_bits(),
                        fused.to_bits(),
                        "k {k} c {c} o {o}"
                    );
                }
            }
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(2)
                .build()
                .unwrap();
            let mut b = vec![0.0; k * rows];
            pool.install(|| {
                crate::team::with_team(|team| {
                    panel_dot_par(
                        PanelWeight::F32(&packed),
                        rows,
                        cols,
                        &x,
                        k,
                        &mut b,
                        &mut scratch,
                        Threads::Team(team),
                    )
                })
            });
            assert_eq!(a, b, "k {k}");
        }
    }

    /// The bf16 panel kernel against a naive f64 product of the rounded weights, with
    /// rows that are not a multiple of the panel, skipped columns, every column live, none
    /// live, and on a team of 2 threads bit-identical to no team.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn bf16_panel_dot_matches_naive_rounded_weights_and_any_team() {
        if !is_x86_feature_detected!("avx512f") {
            eprintln!("skipped: this CPU has no AVX-512F");
            return;
        }
        let round = |v: f32| bf16::from_bf16(bf16::to_bf16(v));
        for (rows, cols) in [(300, 1000), (128, 64), (41, 7)] {
            let w: Vec<f32> = (0..rows * cols)
                .map(|i| ((i * 37 % 101) as f32 - 50.0) / 70.0 + (i % 7) as f32 * 1e-3)
                .collect();
            let packed = bf16::pack_panels(&w, rows, cols);
            for dead in [3, 1, 0] {
                // `dead` 3: column j zero when j % 3 == 0; 1: every column zero; 0: none.
                let x: Vec<f32> = (0..cols)
                    .map(|j| match dead {
                        1 => 0.0,
                        3 if j % 3 == 0 => 0.0,
                        _ => ((j * 13 % 29) as f32 - 14.0) / 9.0,
                    })
                    .collect();
                let mut a = vec![f32::NAN; rows];
                let mut scratch = PanelScratch::with_capacity(rows, cols, 1);
                let weight = PanelWeight::Bf16(&packed);
                let mut run = |out: &mut [f32], threads: Threads<'_>| {
                    panel_dot_par(weight, rows, cols, &x, 1, out, &mut scratch, threads)
                };
                run(&mut a, Threads::Seq);
                for o in 0..rows {
                    let (want, size): (f64, f64) = (0..cols)
                        .map(|j| f64::from(round(w[o * cols + j])) * f64::from(x[j]))
                        .fold((0.0, 0.0), |(s, a), t| (s + t, a + t.abs()));
                    let got = f64::from(a[o]);
                    assert!(
                        (got - want).abs() <= 1e-5 * (1.0 + size),
                        "{rows}x{cols} dead {dead} o {o}: {got} vs {want}"
                    );
                    // And the rounding is there: not the f32 weights' product.
                    if dead == 0 && o == 0 && rows == 300 {
                        let f32_sum: f64 =
                            (0..cols).map(|j| f64::from(w[j]) * f64::from(x[j])).sum();
                        assert!((got - f32_sum).abs() > 1e-6, "no trace of bf16 rounding");
                    }
                }
                let pool = rayon::ThreadPoolBuilder::new()
                    .num_threads(2)
                    .build()
                    .unwrap();
                let mut b = vec![0.0; rows];
                pool.install(|| crate::team::with_team(|team| run(&mut b, Threads::Team(team))));
                let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&a), bits(&b), "{rows}x{cols} dead {dead}");
            }
        }
    }

    #[test]
    fn dot_matches_naive() {
        for n in [0, 1, 15, 16, 17, 100] {
            let a: Vec<f32> = (0..n).map(|i| (i as f32 * 0.37).sin()).collect();
            let b: Vec<f32> = (0..n).map(|i| (i as f32 * 0.11).cos()).collect();
            let e: f64 = a
                .iter()
                .zip(&b)
                .map(|(x, y)| f64::from(*x) * f64::from(*y))
                .sum();
            assert!((f64::from(dot(&a, &b)) - e).abs() < 1e-5 * (1.0 + e.abs()));
        }
    }
}
