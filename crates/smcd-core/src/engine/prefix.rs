//! The prefix: the layers before the first mask, shared by every particle and computed
//! once per input, with the input tangents when the network has at most three inputs (a
//! Jacobian at the same input then starts from them).

use crate::kernels::{
    PanelScratch, PanelWeight, SHORT_ROWS, columns_dot, pack_panels, panel_dot_par, rows_dot_par,
    short_rows_in_lanes,
};
use crate::mlp::{Activation, MaskEntry, MaskedMlp, Workspace};
use crate::team::Threads;

use super::block_sums::{BlockSums, SUM_BLOCK};

/// Layers `0 ..= end` of a network, their weights repacked, and their last output.
#[derive(Debug)]
pub(super) struct Prefix {
    /// The last layer of the prefix (its output is the first masked activation).
    end: usize,
    /// For each layer `1 ..= end` (whose input is an activation, often half zero after a
    /// ReLU), its weight in panels ([`pack_panels`]), so that the product reads only the
    /// live columns. Empty for layer 0, and for every layer with bf16 panels.
    panels: Vec<Vec<f32>>,
    /// The same in bf16 ([`crate::kernels::bf16::pack_panels`]) for layers `1 ..= end`
    /// when the prefix runs in bf16 (see [`Prefix::new`]); else empty.
    #[cfg(target_arch = "x86_64")]
    bf16_panels: Vec<Vec<u16>>,
    /// Layer 1 from block sums, when the network has two inputs (see [`BlockSums`]); then
    /// `panels[1]` holds layer 1's columns in its sorted order.
    block_sums: Option<BlockSums>,
    /// The runs' share of layer 1 with block sums, `[value | ∂/∂x_0 | ∂/∂x_1]`.
    block_sum_acc: Vec<f64>,
    /// Scratch: the runs of [`BlockSums::take_live_runs`].
    block_runs: Vec<(usize, usize)>,
    panel_scratch: PanelScratch,
    /// Layer 0's weight transposed (`n_in × n_out`, in the block sums' unit order when
    /// there are block sums) when its rows are shorter than [`SHORT_ROWS`] and
    /// [`short_rows_in_lanes`]: its product is then [`columns_dot`]'s, in vector lanes
    /// across units, the same values as one unit at a time in a scalar loop of a few
    /// products (2 inputs: 7 µs of a 150 µs step). Else empty.
    layer0_t: Vec<f32>,
    /// A layer's input and output, `[value | tangents]` column-major (ping-pong); after
    /// [`Prefix::compute`], `input` holds layer `end`'s activation.
    input: Vec<f32>,
    output: Vec<f32>,
    rows_scratch: Vec<f32>,
    /// Columns carried through the prefix: the value, plus the `n_in` tangents when
    /// `n_in ≤ 3`.
    cols: usize,
    /// The network input the prefix was last computed at.
    at: Vec<f32>,
}

impl Prefix {
    /// The prefix of `model` up to layer `end` (the first masked activation's layer). With
    /// `bf16` (asked for only on AVX-512F), layers `1 ..= end` of a network of more than
    /// three inputs (whose prefix carries no tangents) read bf16 weights: half the bytes of
    /// the matrix-vector products that bound a wide prefix, the sums still in f32.
    pub(super) fn new(model: &MaskedMlp, end: usize, bf16: bool) -> Self {
        let block_sums = BlockSums::new(model, end);
        #[cfg(target_arch = "x86_64")]
        let bf16 = bf16 && model.n_in() > 3 && is_x86_feature_detected!("avx512f");
        #[cfg(not(target_arch = "x86_64"))]
        let bf16 = {
            let _ = bf16;
            false
        };
        #[cfg(target_arch = "x86_64")]
        let bf16_panels = (0..=end)
            .map(|l| {
                let layer = &model.layers[l];
                if bf16 && l > 0 {
                    crate::kernels::bf16::pack_panels(&layer.weight, layer.n_out, layer.n_in)
                } else {
                    Vec::new()
                }
            })
            .collect();
        let panels = (0..=end)
            .map(|l| {
                let layer = &model.layers[l];
                match (l, &block_sums) {
                    (0, _) => Vec::new(),
                    _ if bf16 => Vec::new(),
                    (1, Some(bs)) => {
                        let (n_out, n_in) = (layer.n_out, layer.n_in);
                        let mut w = vec![0.0; n_out * n_in];
                        for o in 0..n_out {
                            for (k, &j) in bs.order.iter().enumerate() {
                                w[o * n_in + k] = layer.weight[o * n_in + j as usize];
                            }
                        }
                        pack_panels(&w, n_out, n_in)
                    }
                    _ => pack_panels(&layer.weight, layer.n_out, layer.n_in),
                }
            })
            .collect();
        let mw = model.max_width();
        let layer0 = &model.layers[0];
        let layer0_t = if layer0.n_in < SHORT_ROWS && short_rows_in_lanes() {
            let w = match &block_sums {
                Some(bs) => &bs.layer0_weight[..],
                None => &layer0.weight[..],
            };
            let (rows, cols) = (layer0.n_out, layer0.n_in);
            (0..cols * rows)
                .map(|t| w[(t % rows) * cols + t / rows])
                .collect()
        } else {
            Vec::new()
        };
        Prefix {
            end,
            panels,
            layer0_t,
            #[cfg(target_arch = "x86_64")]
            bf16_panels,
            block_sum_acc: if block_sums.is_some() {
                vec![0.0; 3 * model.layers[1].n_out]
            } else {
                Vec::new()
            },
            block_sums,
            // At most one run per two blocks (runs are apart), so a step allocates nothing.
            block_runs: Vec::with_capacity(model.layers[0].n_out.div_ceil(SUM_BLOCK) / 2 + 1),
            panel_scratch: PanelScratch::with_capacity(mw, mw, 4),
            input: vec![0.0; mw * 4],
            output: vec![0.0; mw * 4],
            rows_scratch: vec![0.0; (mw + 64) * 4],
            cols: if model.n_in() <= 3 {
                model.n_in() + 1
            } else {
                1
            },
            at: Vec::with_capacity(model.n_in()),
        }
    }

    /// Layers `0 ..= end` at `x` (with tangents when carried); returns layer `end`'s
    /// activation (the value, without tangents). It depends only on `x`.
    pub(super) fn compute(&mut self, model: &MaskedMlp, x: &[f32], threads: Threads<'_>) -> &[f32] {
        // Under the best vector instructions: the loops between the products (the block
        // sums, the activations) are element by element, so they give the same values.
        crate::kernels::with_simd(
            #[inline(always)]
            || self.compute_layers(model, x, threads),
        );
        &self.input[..model.layers[self.end].n_out]
    }

    /// [`Prefix::compute`]'s work.
    #[inline(always)]
    fn compute_layers(&mut self, model: &MaskedMlp, x: &[f32], threads: Threads<'_>) {
        let (n_in, cols) = (model.n_in(), self.cols);
        let a = &mut self.input[..n_in * cols];
        a.fill(0.0);
        a[..n_in].copy_from_slice(x);
        if cols > 1 {
            for i in 0..n_in {
                a[(i + 1) * n_in + i] = 1.0;
            }
        }
        for l in 0..=self.end {
            let layer = &model.layers[l];
            let (src, dst) = (
                &mut self.input[..layer.n_in * cols],
                &mut self.output[..layer.n_out * cols],
            );
            // With block sums, layer 0 runs over its sorted units.
            let (weight, bias) = match (l, &self.block_sums) {
                (0, Some(bs)) => (&bs.layer0_weight[..], &bs.layer0_bias[..]),
                _ => (&layer.weight[..], &layer.bias[..]),
            };
            if l == 0 && !self.layer0_t.is_empty() {
                columns_dot(&self.layer0_t, layer.n_out, layer.n_in, src, cols, dst);
            } else if l == 0 {
                rows_dot_par(
                    weight,
                    layer.n_out,
                    layer.n_in,
                    src,
                    cols,
                    dst,
                    &mut self.rows_scratch,
                );
            } else {
                // Units of whole runs of live blocks come from the block sums: their
                // entries are cleared, so the panel product reads only the others.
                let acc = &mut self.block_sum_acc;
                let runs = match (l, &self.block_sums) {
                    (1, Some(bs)) => {
                        let (n0, n1, runs) = (layer.n_in, layer.n_out, &mut self.block_runs);
                        bs.take_live_runs(x, src, n0, n1, acc, runs, threads)
                    }
                    _ => false,
                };
                #[cfg(target_arch = "x86_64")]
                let weight = match &self.bf16_panels[l] {
                    w if !w.is_empty() => PanelWeight::Bf16(w),
                    _ => PanelWeight::F32(&self.panels[l]),
                };
                #[cfg(not(target_arch = "x86_64"))]
                let weight = PanelWeight::F32(&self.panels[l]);
                panel_dot_par(
                    weight,
                    layer.n_out,
                    layer.n_in,
                    src,
                    cols,
                    dst,
                    &mut self.panel_scratch,
                    threads,
                );
                if runs {
                    for (d, &a) in dst.iter_mut().zip(&*acc) {
                        *d = (f64::from(*d) + a) as f32;
                    }
                }
            }
            let (value, tangents) = dst.split_at_mut(layer.n_out);
            if model.activation == Activation::Relu {
                // The same values, in loops that vectorise: the tangents are kept where
                // the pre-activation is positive (derivative 1), zeroed elsewhere.
                let n = layer.n_out;
                for t in 0..cols - 1 {
                    for ((g, &v), &b) in tangents[t * n..(t + 1) * n]
                        .iter_mut()
                        .zip(&*value)
                        .zip(bias)
                    {
                        *g = if v + b > 0.0 { *g } else { 0.0 };
                    }
                }
                for (v, &b) in value.iter_mut().zip(bias) {
                    *v = (*v + b).max(0.0);
                }
            } else {
                for j in 0..layer.n_out {
                    let z = value[j] + bias[j];
                    value[j] = model.activation.apply(z);
                    if cols > 1 {
                        let d = model.activation.derivative(z);
                        for t in 0..cols - 1 {
                            tangents[t * layer.n_out + j] *= d;
                        }
                    }
                }
            }
            std::mem::swap(&mut self.input, &mut self.output);
        }
        self.at.clear();
        self.at.extend_from_slice(x);
    }

    /// Layer `l`'s weight in f32 panels for `l` in `1 ..= end`, in the model's column
    /// order (none when layer 1's columns are in the block sums' order).
    pub(super) fn jacobian_panels(&self) -> &[Vec<f32>] {
        match self.block_sums {
            None => &self.panels,
            Some(_) => &[],
        }
    }

    /// If the prefix was last computed at exactly `x` with tangents, write the first
    /// masked activation (`first`) under `mask`, value and tangents (`[value | ∂/∂x_i]`),
    /// into `ws.jac_a`, so that the Jacobian can continue from the layer after it; returns
    /// that layer, or `None`.
    pub(super) fn jacobian_start(
        &self,
        model: &MaskedMlp,
        x: &[f32],
        first: &MaskEntry,
        mask: &[f32],
        ws: &mut Workspace,
    ) -> Option<usize> {
        let same = self.cols > 1
            && self.at.len() == x.len()
            && self
                .at
                .iter()
                .zip(x)
                .all(|(a, b)| a.to_bits() == b.to_bits());
        if !same {
            return None;
        }
        ws.ensure_jacobian(model);
        let (width, cols, scale) = (first.width, self.cols, model.mask_scale());
        let m = &mask[first.offset..first.offset + width];
        for c in 0..cols {
            let src = &self.input[c * width..(c + 1) * width];
            let dst = &mut ws.jac_a[c * width..(c + 1) * width];
            for ((d, &v), &mj) in dst.iter_mut().zip(src).zip(m) {
                *d = v * (mj * scale);
            }
        }
        Some(self.end + 1)
    }
}

#[cfg(test)]
mod tests {
    use super::super::block_sums::SUM_BLOCK;
    use super::*;
    use crate::mlp::{Layer, MaskSpec};
    use crate::rng::Rng;

    /// A 2 → n0 → n1 → 2 ReLU network (mask on the last hidden layer, so layer 1 is in
    /// the prefix), biases of standard deviation `bias`.
    fn model(n0: usize, n1: usize, bias: f64, seed: u64) -> MaskedMlp {
        let mut rng = Rng::from_seed(seed);
        let mut layers = Vec::new();
        for (o, i) in [(n0, 2), (n1, n0), (2, n1)] {
            let s = 1.0 / (i as f64).sqrt();
            let w = (0..o * i).map(|_| (rng.normal() * s) as f32).collect();
            let b = (0..o).map(|_| (rng.normal() * bias) as f32).collect();
            layers.push(Layer::new(w, b, o, i).unwrap());
        }
        MaskedMlp::new(layers, Activation::Relu, 0.5, MaskSpec::Last).unwrap()
    }

    /// Layer 1's activation and its tangents at `x`, in f64 from the model's own weights,
    /// or `None` when a pre-activation of either layer is within 1e-4 of zero (there f32
    /// rounding may decide the ReLU differently, and a tangent jumps).
    fn naive(model: &MaskedMlp, x: &[f32]) -> Option<Vec<f64>> {
        let (l0, l1) = (&model.layers[0], &model.layers[1]);
        let (n0, n1) = (l0.n_out, l1.n_out);
        let mut h = vec![0.0f64; n0];
        let mut g = vec![[0.0f64; 2]; n0];
        for j in 0..n0 {
            let w = &l0.weight[2 * j..2 * j + 2];
            let z = f64::from(w[0]) * f64::from(x[0])
                + f64::from(w[1]) * f64::from(x[1])
                + f64::from(l0.bias[j]);
            if z.abs() < 1e-4 {
                return None;
            }
            if z > 0.0 {
                h[j] = z;
                g[j] = [f64::from(w[0]), f64::from(w[1])];
            }
        }
        let mut out = vec![0.0f64; 3 * n1];
        for r in 0..n1 {
            let row = &l1.weight[r * n0..(r + 1) * n0];
            let (mut v, mut t0, mut t1) = (f64::from(l1.bias[r]), 0.0, 0.0);
            for j in 0..n0 {
                let w = f64::from(row[j]);
                v += w * h[j];
                t0 += w * g[j][0];
                t1 += w * g[j][1];
            }
            if v.abs() < 1e-4 {
                return None;
            }
            if v > 0.0 {
                out[r] = v;
                out[n1 + r] = t0;
                out[2 * n1 + r] = t1;
            }
        }
        Some(out)
    }

    #[test]
    fn block_sum_prefix_equals_the_direct_product() {
        // 200 units: 12 whole blocks and a partial one; small and large biases (large
        // ones blur the arc of live units, so more blocks are partly live).
        for (seed, bias) in [(1u64, 0.1), (2, 1.0)] {
            let m = model(200, 64, bias, seed);
            let mut prefix = Prefix::new(&m, 1, false);
            let bs = prefix
                .block_sums
                .as_ref()
                .expect("a 2-input ReLU prefix takes block sums");
            let order = bs.order.clone();
            let mut sorted = order.clone();
            sorted.sort_unstable();
            assert_eq!(
                sorted,
                (0..200).collect::<Vec<u32>>(),
                "order is a permutation"
            );
            let mut rng = Rng::from_seed(seed + 10);
            let (mut whole, mut partial, mut checked, mut with_runs) = (0, 0, 0, 0);
            for t in 0..300 {
                let scale = [0.05, 1.0, 20.0][t % 3];
                let x: Vec<f32> = (0..2).map(|_| (rng.normal() * scale) as f32).collect();
                prefix.compute(&m, &x, Threads::Seq);
                let Some(want) = naive(&m, &x) else {
                    continue;
                };
                checked += 1;
                // Whether this input took any run from the sums.
                let bs = prefix.block_sums.as_ref().unwrap();
                let mut src = vec![0.0f32; 3 * 200];
                for k in 0..200 {
                    let (a, b) = (bs.layer0_weight[2 * k], bs.layer0_weight[2 * k + 1]);
                    let z = a * x[0] + b * x[1] + bs.layer0_bias[k];
                    if z > 0.0 {
                        src[k] = z;
                        src[200 + k] = a;
                        src[400 + k] = b;
                    }
                }
                let mut acc = vec![0.0f64; 3 * 64];
                let mut runs = Vec::new();
                if bs.take_live_runs(&x, &mut src, 200, 64, &mut acc, &mut runs, Threads::Seq) {
                    with_runs += 1;
                }
                let n1 = 64;
                let norm = want.iter().map(|v| v * v).sum::<f64>().sqrt().max(1e-30);
                let err = (0..3 * n1)
                    .map(|i| (f64::from(prefix.input[i]) - want[i]).powi(2))
                    .sum::<f64>()
                    .sqrt();
                assert!(err <= 1e-6 * norm, "x = {x:?}: error {err:e} of {norm:e}");
                // How the blocks were taken at this x.
                let l0 = &m.layers[0];
                for blk in order.chunks(SUM_BLOCK) {
                    let live = blk
                        .iter()
                        .filter(|&&j| {
                            let j = j as usize;
                            l0.weight[2 * j] * x[0] + l0.weight[2 * j + 1] * x[1] + l0.bias[j] > 0.0
                        })
                        .count();
                    if live == blk.len() {
                        whole += 1;
                    } else if 2 * live > blk.len() {
                        partial += 1;
                    }
                }
            }
            assert!(
                checked > 200 && with_runs > 150 && whole > 300 && partial > 30,
                "{checked} inputs checked, {with_runs} with runs, {whole} whole blocks, \
                 {partial} partial"
            );
        }
    }

    #[test]
    fn block_sums_only_for_two_input_relu_prefixes() {
        let m = model(40, 30, 0.1, 3);
        let end = |m: &MaskedMlp| m.layout().entries()[0].layer;
        assert!(Prefix::new(&m, end(&m), false).block_sums.is_some());
        let all = MaskedMlp::new(m.layers.clone(), Activation::Relu, 0.5, MaskSpec::All).unwrap();
        assert!(
            Prefix::new(&all, end(&all), false).block_sums.is_none(),
            "layer 0 masked: no prefix past it"
        );
        let tanh = MaskedMlp::new(m.layers.clone(), Activation::Tanh, 0.5, MaskSpec::Last).unwrap();
        assert!(Prefix::new(&tanh, end(&tanh), false).block_sums.is_none());
    }
}
