//! The layers after the base in bf16 ([`Precision::Bf16`](crate::plan::Precision) in
//! [`FilterConfig::precision`](crate::FilterConfig)): the planner's bf16 products (AMX
//! tiles, or AVX-512 BF16) on a chunk of particles, each particle a row.
//!
//! From the base (layer `from`'s pre-activation without bias, f32, column per particle:
//! so row-major with a particle per row), each particle's activation `relu(z + b) ·
//! m / (1 - p)` is rounded to bf16 once; every later hidden layer is one bf16 product
//! with f32 sums whose epilogue (`relu(z + b) · scale`, rounded to bf16) the hardware
//! store does, after which the units a particle's mask drops are zeroed in its row; the
//! output layer's sums stay f32. A chunk is one product per layer on one thread, so the
//! result does not depend on the number of threads.

use std::arch::x86_64::*;

use crate::kernels::bf16::{self, AMX_ROWS, NR, PackedBf16, panels};
use crate::kernels::{MASK_AHEAD, prefetch_slice};
use crate::mlp::MaskedMlp;

use super::chunk::{BaseScratch, ChunkScratch};

/// The packed weights of the layers after the base layer.
#[derive(Debug)]
pub(super) struct Bf16Later {
    /// The first layer these products compute: layer `from + 1`.
    from: usize,
    /// `packed[i]`: layer `from + 1 + i`.
    packed: Vec<PackedBf16>,
    /// `scales[i]`: the epilogue scale of hidden layer `from + 1 + i`, padded with zeros
    /// to whole panels (the mask scale where it carries a mask, else 1).
    scales: Vec<Vec<f32>>,
}

impl Bf16Later {
    /// The bf16 weights of `model`'s layers after layer `from` (the base layer).
    pub(super) fn new(model: &MaskedMlp, from: usize) -> Self {
        let n_layers = model.layers.len();
        let packed = model.layers[from + 1..]
            .iter()
            .map(|l| PackedBf16::new(&l.weight, &l.bias, l.n_out, l.n_in))
            .collect();
        let scales = (from + 1..n_layers - 1)
            .map(|l| {
                let width = model.layers[l].n_out;
                let s = if model.layout.entry_for(l).is_some() {
                    model.mask_scale()
                } else {
                    1.0
                };
                let mut v = vec![0.0f32; panels(width) * NR];
                v[..width].fill(s);
                v
            })
            .collect();
        Bf16Later {
            from,
            packed,
            scales,
        }
    }

    /// Values (bf16, or f32 for the output rows) one chunk of `count` particles needs per
    /// buffer.
    fn room(&self, count: usize) -> usize {
        let rows = count.div_ceil(AMX_ROWS) * AMX_ROWS;
        let widest = self
            .packed
            .iter()
            .map(|p| p.input_stride().max(panels(p.n_out) * NR))
            .max()
            .unwrap_or(0);
        rows * widest
    }

    /// Grow `s`'s bf16 buffers for `count` particles (a no-op once grown).
    pub(super) fn ensure(&self, s: &mut ChunkScratch, count: usize) {
        let room = self.room(count);
        if s.bf_a.len() < room {
            s.bf_a.resize(room, 0);
            s.bf_b.resize(room, 0);
            s.bf_out.resize(room, 0.0);
        }
    }

    /// From the base in `s.act` (layer `from`'s pre-activation without bias, `width ×
    /// count`) to the outputs in `preds` (`n_out × count`), each particle's masks from
    /// `masks(k)`.
    pub(super) fn run<'m>(
        &self,
        model: &MaskedMlp,
        masks: impl Fn(usize) -> &'m [u64],
        count: usize,
        preds: &mut [f32],
        s: &mut ChunkScratch,
    ) {
        self.ensure(s, count);
        let from = self.from;
        let layer = &model.layers[from];
        let width = layer.n_out;
        let stride = self.packed[0].input_stride();
        let scale = model.mask_scale();
        let entry = model.layout.entry_for(from);
        // The base's activation, rounded once.
        let offset = entry.map(|e| e.offset);
        for (k, z) in s.act[..width * count].chunks_exact(width).enumerate() {
            let row = &mut s.bf_a[k * stride..(k + 1) * stride];
            // SAFETY: as below (AVX-512F, BW and BF16).
            unsafe { round_base_row(z, &layer.bias, masks(k), offset, scale, row) };
        }
        let last = self.packed.len() - 1;
        for (i, w) in self.packed.iter().enumerate() {
            let l = from + 1 + i;
            if i == last {
                let ldo = panels(w.n_out) * NR;
                // SAFETY: `Bf16Later` exists only where `bf16::available()` (checked by
                // the filter's configuration); the buffers hold whole AMX row blocks of
                // the widest layer.
                unsafe { bf16::last_layer(w, &s.bf_a, count, &mut s.bf_out, ldo, 1) };
                let n_out = w.n_out;
                for (k, y) in preds.chunks_exact_mut(n_out).take(count).enumerate() {
                    y.copy_from_slice(&s.bf_out[k * ldo..k * ldo + n_out]);
                }
                return;
            }
            let ldo = self.packed[i + 1].input_stride();
            // SAFETY: as above.
            unsafe { bf16::hidden_layer(w, &s.bf_a, count, &self.scales[i], &mut s.bf_b, ldo, 1) };
            if let Some(e) = model.layout.entry_for(l) {
                for k in 0..count {
                    let row = &mut s.bf_b[k * ldo..k * ldo + panels(w.n_out) * NR];
                    // SAFETY: as above (AVX-512BW).
                    unsafe { drop_units(row, masks(k), e.offset) };
                }
            }
            std::mem::swap(&mut s.bf_a, &mut s.bf_b);
        }
    }
}

/// The base (layer `k0 + 1`'s pre-activation without bias, or, when that layer is the
/// output, the output with its bias) in bf16: each particle's row `bf16(fold_j) · m_j`
/// over all `w` units of the first masked activation (zero where a unit is dropped or
/// inactive, so the active-column gather is not needed), times `W_{k0+1}` packed once,
/// with f32 sums.
#[derive(Debug)]
pub(super) struct Bf16Base {
    /// `W_{k0+1}`, with its bias when it is the output layer, else a zero bias.
    packed: PackedBf16,
    /// `bf16(fold_j)`, padded with zeros to the packed input stride.
    fold: Vec<u16>,
}

impl Bf16Base {
    /// For `model` whose first masked activation follows layer `k0`; the bias is added
    /// when layer `k0 + 1` is the output (`with_bias`).
    pub(super) fn new(model: &MaskedMlp, k0: usize, with_bias: bool) -> Self {
        let next = &model.layers[k0 + 1];
        let bias = if with_bias {
            next.bias.clone()
        } else {
            vec![0.0; next.n_out]
        };
        let packed = PackedBf16::new(&next.weight, &bias, next.n_out, next.n_in);
        let fold = vec![0u16; packed.input_stride()];
        Bf16Base { packed, fold }
    }

    /// The folded activation at the current input, rounded.
    pub(super) fn prepare(&mut self, fold: &[f32]) {
        for (h, &f) in self.fold.iter_mut().zip(fold) {
            *h = bf16::to_bf16(f);
        }
    }

    /// Whether the base's input rows are built in L1 by the AMX kernel
    /// ([`bf16::amx_masked_layer`]: at most two panels of outputs), rather than written
    /// out whole first.
    fn rows_in_l1(&self) -> bool {
        panels(self.packed.n_out) <= 2 && bf16::amx_available()
    }

    /// Input chunks of 32 units (whole panels; the stride's extra cache line is not read).
    fn chunks(&self) -> usize {
        panels(self.packed.n_in) * NR / 32
    }

    /// Grow `s` for `count` mask sets (a no-op once grown).
    pub(super) fn ensure(&self, s: &mut BaseScratch, count: usize) {
        let padded = count.div_ceil(AMX_ROWS) * AMX_ROWS;
        let (stride, ldo) = (self.packed.input_stride(), panels(self.packed.n_out) * NR);
        if self.rows_in_l1() {
            let chunks = self.chunks();
            if s.bits.len() < padded * chunks {
                s.bits.resize(padded * chunks, 0);
            }
        } else if s.a.len() < padded * stride {
            s.a.resize(padded * stride, 0);
        }
        if s.out.len() < padded * ldo {
            s.out.resize(padded * ldo, 0.0);
        }
    }

    /// The base of `count` mask sets into `dst` (`rows × count`, column per set).
    pub(super) fn eval<'m>(
        &self,
        offset: usize,
        masks: impl Fn(usize) -> &'m [u64],
        count: usize,
        dst: &mut [f32],
        s: &mut BaseScratch,
    ) {
        self.ensure(s, count);
        let (stride, rows) = (self.packed.input_stride(), self.packed.n_out);
        let ldo = panels(rows) * NR;
        if self.rows_in_l1() {
            let chunks = self.chunks();
            let padded = count.div_ceil(AMX_ROWS) * AMX_ROWS;
            for (k, row) in s.bits[..padded * chunks]
                .chunks_exact_mut(chunks)
                .enumerate()
            {
                if k < count {
                    if k + MASK_AHEAD < count {
                        prefetch_slice(masks(k + MASK_AHEAD));
                    }
                    mask_chunks(masks(k), offset, row);
                } else {
                    row.fill(0);
                }
            }
            // SAFETY: as below; `rows_in_l1` checked AMX and the panel count.
            unsafe {
                bf16::amx_masked_layer(&self.packed, &self.fold, &s.bits, count, &mut s.out, ldo)
            };
            for (k, col) in dst[..rows * count].chunks_exact_mut(rows).enumerate() {
                col.copy_from_slice(&s.out[k * ldo..k * ldo + rows]);
            }
            return;
        }
        for k in 0..count {
            // SAFETY: `Bf16Base` exists only where `bf16::available()`.
            unsafe {
                masked_row(
                    &self.fold,
                    masks(k),
                    offset,
                    &mut s.a[k * stride..(k + 1) * stride],
                )
            };
        }
        // SAFETY: as above; `s.a` holds whole AMX row blocks.
        unsafe { bf16::last_layer(&self.packed, &s.a, count, &mut s.out, ldo, 1) };
        for (k, col) in dst[..rows * count].chunks_exact_mut(rows).enumerate() {
            col.copy_from_slice(&s.out[k * ldo..k * ldo + rows]);
        }
    }
}

/// `row[j] = fold[j]` where bit `offset + j` of `words` is set, else 0 (whole blocks of
/// 32 over `row`; `fold` is zero past the width, so the bits there do not matter).
///
/// # Safety
/// The CPU must have AVX-512F and BW.
#[target_feature(enable = "avx512f,avx512bw")]
unsafe fn masked_row(fold: &[u16], words: &[u64], offset: usize, row: &mut [u16]) {
    assert!(fold.len() >= row.len() && row.len().is_multiple_of(NR));
    for (pi, block) in row.chunks_exact_mut(NR).enumerate() {
        let keep = bits32(words, offset + pi * NR);
        // SAFETY: 32 u16 = 64 bytes within `fold` and `row` (asserted).
        unsafe {
            let v = _mm512_loadu_si512(fold.as_ptr().add(pi * NR).cast());
            _mm512_storeu_si512(block.as_mut_ptr().cast(), _mm512_maskz_mov_epi16(keep, v));
        }
    }
}

/// Bit `i` of packed words.
#[cfg(test)]
fn bit(words: &[u64], i: usize) -> bool {
    (words[i / 64] >> (i % 64)) & 1 == 1
}

/// `row[j] = bf16(relu(z[j] + bias[j]) · m_j · scale)` for the `z.len()` units, `m_j` bit
/// `offset + j` of `words` (every unit kept, unscaled, without a mask), and zeros after
/// them to the end of `row`.
///
/// # Safety
/// The CPU must have AVX-512F, BW and BF16.
#[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
unsafe fn round_base_row(
    z: &[f32],
    bias: &[f32],
    words: &[u64],
    offset: Option<usize>,
    scale: f32,
    row: &mut [u16],
) {
    let width = z.len();
    assert!(bias.len() >= width && row.len() >= width.next_multiple_of(16));
    let (scale, zero) = (_mm512_set1_ps(scale), _mm512_setzero_ps());
    let mut j = 0;
    while j < width {
        let n = (width - j).min(16);
        let lanes: __mmask16 = if n == 16 { 0xFFFF } else { (1u16 << n) - 1 };
        // SAFETY: the masked loads read `n` values within `z` and `bias`; the store writes
        // 16 values within `row` (asserted).
        unsafe {
            let zv = _mm512_maskz_loadu_ps(lanes, z.as_ptr().add(j));
            let bv = _mm512_maskz_loadu_ps(lanes, bias.as_ptr().add(j));
            let a = _mm512_max_ps(_mm512_add_ps(zv, bv), zero);
            let a = match offset {
                Some(o) => {
                    let keep = (bits32(words, o + j) as u16) & lanes;
                    _mm512_maskz_mul_ps(keep, a, scale)
                }
                None => _mm512_maskz_mov_ps(lanes, a),
            };
            let h = _mm512_cvtneps_pbh(a);
            _mm256_storeu_si256(
                row.as_mut_ptr().add(j).cast(),
                std::mem::transmute::<__m256bh, __m256i>(h),
            );
        }
        j += 16;
    }
    row[j..].fill(0);
}

/// `row[c]` = the 32 mask bits from bit `offset + 32 c` of `words` (zero past them), as
/// [`bits32`] gives them; from a word boundary, each word's two halves in turn.
fn mask_chunks(words: &[u64], offset: usize, row: &mut [u32]) {
    if !offset.is_multiple_of(64) {
        for (c, b) in row.iter_mut().enumerate() {
            *b = bits32(words, offset + c * 32);
        }
        return;
    }
    let words = words.get(offset / 64..).unwrap_or(&[]);
    let whole = (row.len() / 2).min(words.len());
    for (pair, &w) in row.chunks_exact_mut(2).zip(&words[..whole]) {
        pair[0] = w as u32;
        pair[1] = (w >> 32) as u32;
    }
    for (c, b) in row.iter_mut().enumerate().skip(2 * whole) {
        *b = bits32(words, c * 32);
    }
}

/// The 32 mask bits from bit `start` on (zeros past the words' end).
fn bits32(words: &[u64], start: usize) -> u32 {
    let (w, b) = (start / 64, start % 64);
    let lo = words.get(w).copied().unwrap_or(0) >> b;
    let hi = if b == 0 {
        0
    } else {
        words.get(w + 1).copied().unwrap_or(0) << (64 - b)
    };
    (lo | hi) as u32
}

/// Zero the bf16 units of `row` (whole panels of [`NR`]) whose mask bit (from bit
/// `offset` of `words`) is clear. Units past the layer's width are zero already (their
/// scale is), so whatever bits cover them leave them zero.
///
/// # Safety
/// The CPU must have AVX-512F and BW.
#[target_feature(enable = "avx512f,avx512bw")]
unsafe fn drop_units(row: &mut [u16], words: &[u64], offset: usize) {
    debug_assert!(row.len().is_multiple_of(NR));
    for (pi, block) in row.chunks_exact_mut(NR).enumerate() {
        let keep = bits32(words, offset + pi * NR);
        // SAFETY: `block` is 32 u16 = 64 bytes, read and written unaligned.
        unsafe {
            let p = block.as_mut_ptr().cast::<__m512i>();
            let v = _mm512_loadu_si512(p);
            _mm512_storeu_si512(p, _mm512_maskz_mov_epi16(keep, v));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    /// The AMX kernel that builds each set's input rows in L1 gives bit for bit the sums
    /// of the rows written out whole (`masked_row`, then `last_layer`): one panel, two,
    /// a half-padding second panel, a set count that is not whole row blocks, inputs not
    /// a whole panel, and a mask offset within a word.
    #[test]
    fn rows_built_in_l1_match_rows_written_out() {
        if !bf16::amx_available() {
            eprintln!("skipped: AMX is not available");
            return;
        }
        let mut rng = Rng::from_seed(3);
        for (n_out, n_in, count, offset) in [
            (9, 100, 37usize, 7usize),
            (41, 1024, 128, 0),
            (64, 70, 5, 40),
        ] {
            let w: Vec<f32> = (0..n_out * n_in).map(|_| rng.normal() as f32).collect();
            let bias: Vec<f32> = (0..n_out).map(|_| rng.normal() as f32).collect();
            let packed = PackedBf16::new(&w, &bias, n_out, n_in);
            let stride = packed.input_stride();
            let mut fold = vec![0u16; stride];
            for f in &mut fold[..n_in] {
                *f = bf16::to_bf16(rng.normal() as f32);
            }
            let words: Vec<Vec<u64>> = (0..count)
                .map(|_| {
                    (0..(offset + n_in).div_ceil(64))
                        .map(|_| rng.next_u64())
                        .collect()
                })
                .collect();
            let ldo = panels(n_out) * NR;
            let padded = count.div_ceil(AMX_ROWS) * AMX_ROWS;
            let mut rows = vec![0u16; padded * stride];
            for (k, m) in words.iter().enumerate() {
                // SAFETY: AMX implies AVX-512F and BW.
                unsafe { masked_row(&fold, m, offset, &mut rows[k * stride..(k + 1) * stride]) };
            }
            let mut want = vec![0.0f32; count * ldo];
            // SAFETY: AMX implies AVX-512 BF16; `rows` holds whole row blocks.
            unsafe { bf16::last_layer(&packed, &rows, count, &mut want, ldo, 1) };
            let chunks = panels(n_in) * NR / 32;
            let mut bits = vec![0u32; padded * chunks];
            for (k, m) in words.iter().enumerate() {
                for c in 0..chunks {
                    bits[k * chunks + c] = bits32(m, offset + c * 32);
                }
            }
            let mut got = vec![0.0f32; count * ldo];
            // SAFETY: AMX is available; `bits` covers whole row blocks.
            unsafe { bf16::amx_masked_layer(&packed, &fold, &bits, count, &mut got, ldo) };
            for k in 0..count {
                for o in 0..n_out {
                    let (a, b) = (want[k * ldo + o], got[k * ldo + o]);
                    assert_eq!(
                        a.to_bits(),
                        b.to_bits(),
                        "{n_out} outputs, set {k}, output {o}"
                    );
                }
            }
        }
    }

    #[test]
    fn mask_chunks_are_bits32_at_each_chunk() {
        let words = [
            0x0123_4567_89AB_CDEFu64,
            0xFEDC_BA98_7654_3210,
            0xA5A5_0000_FFFF_5A5A,
        ];
        for offset in [0, 5, 32, 63, 64, 100, 128, 192, 256] {
            for len in [0, 1, 2, 3, 6, 9] {
                let mut row = vec![0xDEAD_BEEFu32; len];
                mask_chunks(&words, offset, &mut row);
                let want: Vec<u32> = (0..len).map(|c| bits32(&words, offset + 32 * c)).collect();
                assert_eq!(row, want, "offset {offset}, {len} chunks");
            }
        }
    }

    #[test]
    fn bits32_reads_across_words() {
        let words = [0xF000_0000_0000_000Fu64, 0x0000_0000_0000_00A5];
        assert_eq!(bits32(&words, 0), 0x0000_000F);
        assert_eq!(bits32(&words, 60), 0x0000_0A5F);
        assert_eq!(bits32(&words, 64), 0xA5);
        assert_eq!(bits32(&words, 120), 0);
        for start in 0..100 {
            let v = bits32(&words, start);
            for b in 0..32 {
                let i = start + b;
                let expect = i < 128 && bit(&words, i);
                assert_eq!((v >> b) & 1 == 1, expect, "start {start} bit {b}");
            }
        }
    }
}
