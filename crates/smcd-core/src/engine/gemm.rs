//! The layer after the first mask as one GEMM per chunk over its active columns, and the
//! layers after it as GEMMs per chunk.

use faer::{Accum, MatMut, MatRef, Par};

use crate::kernels::{bias_relu_mask, dot, gemm, grow, unpack_bits};
use crate::mlp::{Activation, MaskEntry, MaskedMlp};
use crate::team::{Threads, chunks_mut, for_each_chunk_mut};

use super::chunk::ChunkScratch;

/// Active columns scaled per parallel item of [`ActiveColumns::prepare`].
const COLUMNS_PER_ITEM: usize = 64;

/// The columns of the layer after the first mask where the shared activation is not zero,
/// scaled by it.
#[derive(Debug)]
pub(super) struct ActiveColumns {
    /// `fold_j W[:, j]` for the active units `j`, column-major `rows × active`.
    columns: Vec<f32>,
}

impl ActiveColumns {
    /// Room for every column of a layer of `rows` outputs over `width` units.
    pub(super) fn new(rows: usize, width: usize) -> Self {
        ActiveColumns {
            columns: vec![0.0; rows * width],
        }
    }

    /// None (no room at all), for a network whose first mask feeds the output.
    pub(super) fn none() -> Self {
        ActiveColumns {
            columns: Vec::new(),
        }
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
        let n = rows;
        let threads = threads.pool_only_if(active.len() * n >= 1 << 18);
        let dst = chunks_mut(&mut self.columns[..active.len() * n], COLUMNS_PER_ITEM * n);
        for_each_chunk_mut(threads, dst, |item, dst| {
            let first = item * COLUMNS_PER_ITEM;
            for (d, &j) in dst.chunks_exact_mut(n).zip(&active[first..]) {
                let f = fold[j as usize];
                let src = &columns[j as usize * n..(j as usize + 1) * n];
                for (d, &w) in d.iter_mut().zip(src) {
                    *d = w * f;
                }
            }
        });
    }

    /// The pre-activation without bias of the layer after `first` for `count` mask sets
    /// (`masks(k)` gives set `k`'s words), into `dst` (`rows × count`, column per set):
    /// each set's bits at the `active` units, times the active columns.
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
        let (n, na) = (rows, active.len());
        for k in 0..count {
            let m = &mut unpacked[..first.width];
            unpack_bits(masks(k), first.offset, m);
            let col = &mut gathered[k * na..(k + 1) * na];
            for (v, &j) in col.iter_mut().zip(active) {
                *v = m[j as usize];
            }
        }
        gemm(
            MatMut::from_column_major_slice_mut(&mut dst[..n * count], n, count),
            Accum::Replace,
            MatRef::from_column_major_slice(&self.columns[..n * na], n, na),
            MatRef::from_column_major_slice(&gathered[..na * count], na, count),
            Par::Seq,
        );
    }
}

/// From the pre-activations without bias of layer `from` (`s.act`, `width × count`) to the
/// outputs in `preds` (`n_out × count`), each particle's later masks from `masks(k)`.
pub(super) fn later_layers<'m>(
    model: &MaskedMlp,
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
        if l + 1 == n_layers - 1 && nl.n_out <= 8 {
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
        gemm(
            MatMut::from_column_major_slice_mut(
                &mut s.act_next[..nl.n_out * count],
                nl.n_out,
                count,
            ),
            Accum::Replace,
            nl.w(),
            MatRef::from_column_major_slice(&s.act[..width * count], width, count),
            Par::Seq,
        );
        std::mem::swap(&mut s.act, &mut s.act_next);
        l += 1;
    }
}
