//! The layer after the first mask as one GEMM per chunk over its active columns, and the
//! layers after it as GEMMs per chunk.

use faer::{Accum, MatMut, MatRef, Par};

use crate::kernels::{bias_relu_mask, dot, gemm, grow, unpack_bits};
use crate::mlp::{Activation, MaskEntry, MaskedMlp};
use crate::team::{Threads, column_blocks_mut, for_each_chunk_mut};

use super::chunk::ChunkScratch;
use super::chunk::ROW_BLOCK;

/// Active columns scaled per parallel item of [`ActiveColumns::prepare`].
const COLUMNS_PER_ITEM: usize = 64;

/// The columns of the layer after the first mask where the shared activation is not zero,
/// scaled by it, in blocks of rows.
#[derive(Debug)]
pub(super) struct ActiveColumns {
    /// `fold_j W[:, j]` for the active units `j`, by blocks of `height` rows: block `b`
    /// (rows `b · height ..`, fewer in the last, padded with zeros) holds active column
    /// `a`'s piece at `(b · active + a) · height`. One block's pieces are contiguous, so
    /// that a block's product and corrections read a few hundred KB that stay in cache.
    columns: Vec<f32>,
    rows: usize,
    /// Rows per block: [`ROW_BLOCK`], or all of them when there are fewer.
    height: usize,
    /// The active units' count (at the last [`ActiveColumns::prepare`]).
    active: usize,
    /// Each unit's index among the active ones (at the active units).
    index: Vec<u32>,
}

impl ActiveColumns {
    /// Room for every column of a layer of `rows` outputs over `width` units.
    pub(super) fn new(rows: usize, width: usize) -> Self {
        let height = rows.min(ROW_BLOCK);
        ActiveColumns {
            columns: vec![0.0; rows.div_ceil(height) * height * width],
            rows,
            height,
            active: 0,
            index: vec![0; width],
        }
    }

    /// None (no room at all), for a network whose first mask feeds the output.
    pub(super) fn none() -> Self {
        ActiveColumns {
            columns: Vec::new(),
            rows: 0,
            height: 1,
            active: 0,
            index: Vec::new(),
        }
    }

    /// Number of blocks of rows.
    pub(super) fn blocks(&self) -> usize {
        self.rows.div_ceil(self.height)
    }

    /// Rows per block (the last may have fewer).
    pub(super) fn height(&self) -> usize {
        self.height
    }

    /// Block `b`'s rows.
    pub(super) fn block_rows(&self, b: usize) -> std::ops::Range<usize> {
        b * self.height..self.rows.min((b + 1) * self.height)
    }

    /// Unit `j`'s piece of block `b` (`height` values, the rows past the layer's zero),
    /// for an active unit `j`.
    #[inline]
    pub(super) fn piece(&self, b: usize, j: usize) -> &[f32] {
        let a = self.index[j] as usize;
        let h = self.height;
        &self.columns[(b * self.active + a) * h..(b * self.active + a + 1) * h]
    }

    /// Scale the active columns (`columns`, column `j` contiguous, `rows` each) by `fold`,
    /// [`COLUMNS_PER_ITEM`] a parallel item when there are many (1024 × 512 of them, 2 MB
    /// written, took 190 µs on one thread).
    pub(super) fn prepare(
        &mut self,
        columns: &[f32],
        fold: &[f32],
        active: &[u32],
        rows: usize,
        threads: Threads<'_>,
    ) {
        debug_assert_eq!(rows, self.rows);
        let (n, h, na) = (rows, self.height, active.len());
        self.active = na;
        for (a, &j) in active.iter().enumerate() {
            self.index[j as usize] = a as u32;
        }
        let threads = threads.pool_only_if(na * n >= 1 << 18);
        let nb = self.blocks();
        let dst = column_blocks_mut(
            &mut self.columns[..nb * na * h],
            na * h,
            COLUMNS_PER_ITEM * h,
        );
        for_each_chunk_mut(threads, dst, |item, mut blocks| {
            let first = item * COLUMNS_PER_ITEM;
            for b in 0..blocks.rows() {
                let r = b * h..n.min((b + 1) * h);
                for (d, &j) in blocks.row(b).chunks_exact_mut(h).zip(&active[first..]) {
                    let f = fold[j as usize];
                    let src = &columns[j as usize * n..][r.clone()];
                    for (d, &w) in d.iter_mut().zip(src) {
                        *d = w * f;
                    }
                    d[r.len()..].fill(0.0);
                }
            }
        });
    }

    /// Each of `count` mask sets' bits at the `active` units as 0.0 / 1.0 (`masks(k)`
    /// gives set `k`'s words), into `gathered` (`active × count`, column per set).
    pub(super) fn gather<'m>(
        first: &MaskEntry,
        active: &[u32],
        masks: impl Fn(usize) -> &'m [u64],
        count: usize,
        gathered: &mut [f32],
        unpacked: &mut [f32],
    ) {
        let na = active.len();
        for k in 0..count {
            let m = &mut unpacked[..first.width];
            unpack_bits(masks(k), first.offset, m);
            let col = &mut gathered[k * na..(k + 1) * na];
            for (v, &j) in col.iter_mut().zip(active) {
                *v = m[j as usize];
            }
        }
    }

    /// Block `b` of the pre-activation without bias for `count` sets gathered in
    /// `gathered` (see [`ActiveColumns::gather`]), into `dst` (rows of block `b` × count,
    /// column per set, column stride `ld`).
    pub(super) fn eval_block(
        &self,
        b: usize,
        gathered: &[f32],
        count: usize,
        dst: &mut [f32],
        ld: usize,
    ) {
        let (h, na) = (self.height, self.active);
        let r = self.block_rows(b);
        gemm(
            MatMut::from_column_major_slice_with_stride_mut(
                &mut dst[..ld * (count - 1) + r.len()],
                r.len(),
                count,
                ld,
            ),
            Accum::Replace,
            MatRef::from_column_major_slice_with_stride(
                &self.columns[b * na * h..(b + 1) * na * h],
                r.len(),
                na,
                h,
            ),
            MatRef::from_column_major_slice(&gathered[..na * count], na, count),
            Par::Seq,
        );
    }

    /// The pre-activation without bias of the layer after `first` for `count` mask sets
    /// (`masks(k)` gives set `k`'s words), into `dst` (`rows × count`, column per set):
    /// each set's bits at the `active` units, times the active columns, block by block.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn eval<'m>(
        &self,
        first: &MaskEntry,
        active: &[u32],
        rows: usize,
        masks: impl Fn(usize) -> &'m [u64],
        count: usize,
        dst: &mut [f32],
        gathered: &mut [f32],
        unpacked: &mut [f32],
    ) {
        debug_assert_eq!((rows, active.len()), (self.rows, self.active));
        Self::gather(first, active, masks, count, gathered, unpacked);
        for b in 0..self.blocks() {
            let r = self.block_rows(b);
            self.eval_block(b, gathered, count, &mut dst[r.start..rows * count], rows);
        }
    }
}

/// The weights of the layers after the base that are matrix products, by blocks of
/// [`ROW_BLOCK`] rows: block `b` of layer `l` (rows `b · ROW_BLOCK ..`, fewer in the last)
/// column-major and contiguous, so that each of its products packs a few hundred KB from
/// cache (1024 × 1024 × 128 on one thread: 50 G multiply-adds/s from the row-major
/// weights as one product, 63 by blocks).
#[derive(Debug, Default)]
pub(super) struct LaterWeights {
    /// Per layer (empty where the layer is not such a product).
    layers: Vec<Vec<f32>>,
}

impl LaterWeights {
    /// For the layers after `from` of `model` (the base's layer).
    pub(super) fn new(model: &MaskedMlp, from: usize) -> Self {
        let n_layers = model.layers.len();
        let layers = (0..n_layers)
            .map(|l| {
                let layer = &model.layers[l];
                if l <= from || (l == n_layers - 1 && layer.n_out <= NARROW_OUTPUT) {
                    return Vec::new();
                }
                let (rows, cols) = (layer.n_out, layer.n_in);
                let mut w = vec![0.0; rows * cols];
                for b in 0..rows.div_ceil(ROW_BLOCK) {
                    let r = b * ROW_BLOCK..rows.min((b + 1) * ROW_BLOCK);
                    let block = &mut w[r.start * cols..r.end * cols];
                    for (i, o) in r.clone().enumerate() {
                        for j in 0..cols {
                            block[j * r.len() + i] = layer.weight[o * cols + j];
                        }
                    }
                }
                w
            })
            .collect();
        LaterWeights { layers }
    }

    /// `dst = W_l · act` for `count` columns (`dst`: `n_out × count`, `act`: `n_in ×
    /// count`, column per particle), block by block.
    fn product(&self, model: &MaskedMlp, l: usize, act: &[f32], count: usize, dst: &mut [f32]) {
        let (rows, cols) = (model.layers[l].n_out, model.layers[l].n_in);
        let w = &self.layers[l];
        for b in 0..rows.div_ceil(ROW_BLOCK) {
            let r = b * ROW_BLOCK..rows.min((b + 1) * ROW_BLOCK);
            gemm(
                MatMut::from_column_major_slice_mut(&mut dst[..rows * count], rows, count)
                    .submatrix_mut(r.start, 0, r.len(), count),
                Accum::Replace,
                MatRef::from_column_major_slice(&w[r.start * cols..r.end * cols], r.len(), cols),
                MatRef::from_column_major_slice(&act[..cols * count], cols, count),
                Par::Seq,
            );
        }
    }
}

/// The most outputs of an output layer computed as dot products (fewer rows than a
/// matrix product pays for).
const NARROW_OUTPUT: usize = 8;

/// From the pre-activations without bias of layer `from` (`s.act`, `width × count`) to the
/// outputs in `preds` (`n_out × count`), each particle's later masks from `masks(k)`.
pub(super) fn later_layers<'m>(
    model: &MaskedMlp,
    weights: &LaterWeights,
    from: usize,
    masks: impl Fn(usize) -> &'m [u64],
    count: usize,
    preds: &mut [f32],
    s: &mut ChunkScratch,
) {
    let n_layers = model.layers.len();
    let mw = model.max_width();
    grow(&mut s.act_next, mw * count);
    grow(&mut s.unpacked, mw);
    let scale = model.mask_scale();
    let act = model.activation;
    let mut l = from;
    loop {
        let layer = &model.layers[l];
        let width = layer.n_out;
        let z = &mut s.act[..width * count];
        if l == n_layers - 1 {
            for (y, col) in preds
                .chunks_exact_mut(width)
                .zip(z.chunks_exact(width))
                .take(count)
            {
                for ((v, &zv), &b) in y.iter_mut().zip(col).zip(&layer.bias) {
                    *v = zv + b;
                }
            }
            return;
        }
        let entry = model.layout.entry_for(l);
        for (k, col) in z.chunks_exact_mut(width).enumerate().take(count) {
            match (entry, act) {
                (Some(e), Activation::Relu) => {
                    let m = &mut s.unpacked[..width];
                    unpack_bits(masks(k), e.offset, m);
                    bias_relu_mask(col, &layer.bias, m, scale);
                }
                (Some(e), _) => {
                    let m = &mut s.unpacked[..width];
                    unpack_bits(masks(k), e.offset, m);
                    for ((v, &b), &mj) in col.iter_mut().zip(&layer.bias).zip(m.iter()) {
                        *v = act.apply(*v + b) * (mj * scale);
                    }
                }
                (None, _) => {
                    for (v, &b) in col.iter_mut().zip(&layer.bias) {
                        *v = act.apply(*v + b);
                    }
                }
            }
        }
        let nl = &model.layers[l + 1];
        if l + 1 == n_layers - 1 && nl.n_out <= NARROW_OUTPUT {
            // A narrow output layer: dot products beat a matrix product with few rows.
            for (y, col) in preds
                .chunks_exact_mut(nl.n_out)
                .zip(z.chunks_exact(width))
                .take(count)
            {
                for (o, v) in y.iter_mut().enumerate() {
                    *v = dot(&nl.weight[o * width..(o + 1) * width], col) + nl.bias[o];
                }
            }
            return;
        }
        weights.product(
            model,
            l + 1,
            &s.act[..width * count],
            count,
            &mut s.act_next,
        );
        std::mem::swap(&mut s.act, &mut s.act_next);
        l += 1;
    }
}
