//! The VRNN's building blocks over a flat parameter vector: dense stacks ([`Mlp`]) and a
//! GRU cell ([`Gru`]), batched forward passes that keep what backpropagation needs on a
//! tape, and hand-written backward passes.
//!
//! Activations are column-major `width × batch` (one column per sample: a row-major
//! `batch × width` array), weights row-major `n_out × n_in` as in [`crate::Layer`]. The
//! products are faer GEMMs; every buffer is allocated once, for a largest batch.

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};

use super::real::{Real, activate, activation_slope, sigmoid};
use crate::mlp::Activation;

/// A dense layer `y = W x + b` at offsets of the parameter vector.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Dense {
    /// Offset of `W` (row-major `n_out × n_in`).
    pub(crate) w: usize,
    /// Offset of `b` (`n_out`).
    pub(crate) b: usize,
    pub(crate) n_out: usize,
    pub(crate) n_in: usize,
}

/// Dense layers with an activation after each hidden layer, and after the last one too
/// when `act_out` (the feature extractors); otherwise the last layer is linear (the heads).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Mlp {
    pub(crate) layers: Vec<Dense>,
    pub(crate) act: Activation,
    pub(crate) act_out: bool,
}

/// Clear the upper halves of the vector registers after a faer product.
///
/// faer's x86 micro-kernels (AVX2 / AVX-512 assembly) return without `vzeroupper`. With
/// the upper state left dirty, every legacy-SSE instruction that follows (the whole
/// element-wise code of this module, which is compiled for baseline x86-64, and libm's
/// `expf` / `tanhf` behind the gates and the softplus) pays a state penalty: on the
/// development machine a sigmoid through `expf` took 250 ns instead of 6 ns, and an
/// epoch of `smcd run`'s VRNN training 4.6 s instead of 1.0 s. Clearing the state
/// changes no value.
#[inline(always)]
fn clear_upper_vector_state() {
    #[cfg(target_arch = "x86_64")]
    if let Some(avx) = pulp::core_arch::x86::Avx::try_new() {
        avx._mm256_zeroupper();
    }
}

/// `dst (n_out × batch) = W · src (n_in × batch)`.
fn gemm_forward<T: Real>(p: &[T], d: &Dense, src: &[T], dst: &mut [T], batch: usize) {
    let w = MatRef::from_row_major_slice(&p[d.w..d.w + d.n_out * d.n_in], d.n_out, d.n_in);
    let x = MatRef::from_column_major_slice(&src[..d.n_in * batch], d.n_in, batch);
    let y = MatMut::from_column_major_slice_mut(&mut dst[..d.n_out * batch], d.n_out, batch);
    matmul(y, Accum::Replace, w, x, T::one(), Par::Seq);
    clear_upper_vector_state();
}

/// `dW += delta · srcᵀ`, `db += Σ_columns delta`.
fn gemm_param_grads<T: Real>(g: &mut [T], d: &Dense, src: &[T], delta: &[T], batch: usize) {
    let dw = MatMut::from_row_major_slice_mut(&mut g[d.w..d.w + d.n_out * d.n_in], d.n_out, d.n_in);
    let dz = MatRef::from_column_major_slice(&delta[..d.n_out * batch], d.n_out, batch);
    let x = MatRef::from_column_major_slice(&src[..d.n_in * batch], d.n_in, batch);
    matmul(dw, Accum::Add, dz, x.transpose(), T::one(), Par::Seq);
    clear_upper_vector_state();
    bias_grad(g, d, delta, batch);
}

/// `db += Σ_columns delta` (all of the layer's gradient when its input is zero).
fn bias_grad<T: Real>(g: &mut [T], d: &Dense, delta: &[T], batch: usize) {
    let db = &mut g[d.b..d.b + d.n_out];
    for col in delta[..d.n_out * batch].chunks_exact(d.n_out) {
        for (a, &v) in db.iter_mut().zip(col) {
            *a += v;
        }
    }
}

/// `dsrc (n_in × batch) = Wᵀ · delta`, replacing or adding to `dsrc`.
fn gemm_input_grad<T: Real>(
    p: &[T],
    d: &Dense,
    delta: &[T],
    dsrc: &mut [T],
    batch: usize,
    accum: Accum,
) {
    let w = MatRef::from_row_major_slice(&p[d.w..d.w + d.n_out * d.n_in], d.n_out, d.n_in);
    let dz = MatRef::from_column_major_slice(&delta[..d.n_out * batch], d.n_out, batch);
    let dx = MatMut::from_column_major_slice_mut(&mut dsrc[..d.n_in * batch], d.n_in, batch);
    matmul(dx, accum, w.transpose(), dz, T::one(), Par::Seq);
    clear_upper_vector_state();
}

/// What an [`Mlp`]'s forward pass keeps: `acts[0]` the input, `acts[l + 1]` layer `l`'s
/// output (after its activation), each `width × batch` for up to `capacity` columns. The
/// same shape serves as the backward pass's buffer of gradients.
#[derive(Debug, Clone)]
pub(crate) struct Tape<T> {
    pub(crate) acts: Vec<Vec<T>>,
}

impl<T: Real> Tape<T> {
    pub(crate) fn new(mlp: &Mlp, capacity: usize) -> Self {
        let mut acts = vec![vec![T::zero(); mlp.n_in() * capacity]];
        acts.extend(
            mlp.layers
                .iter()
                .map(|l| vec![T::zero(); l.n_out * capacity]),
        );
        Tape { acts }
    }
    /// The input buffer (fill it before [`Mlp::forward`]).
    pub(crate) fn input_mut(&mut self) -> &mut [T] {
        &mut self.acts[0]
    }
    pub(crate) fn input(&self) -> &[T] {
        &self.acts[0]
    }
    pub(crate) fn output(&self) -> &[T] {
        self.acts.last().expect("at least the input")
    }
    pub(crate) fn output_mut(&mut self) -> &mut [T] {
        self.acts.last_mut().expect("at least the input")
    }
}

impl Mlp {
    pub(crate) fn n_in(&self) -> usize {
        self.layers[0].n_in
    }

    fn activates(&self, l: usize) -> bool {
        self.act_out || l + 1 < self.layers.len()
    }

    /// Forward over the first `batch` columns of `tape`'s input.
    pub(crate) fn forward<T: Real>(&self, p: &[T], tape: &mut Tape<T>, batch: usize) {
        for (l, d) in self.layers.iter().enumerate() {
            let (done, rest) = tape.acts.split_at_mut(l + 1);
            let (src, dst) = (&done[l], &mut rest[0]);
            gemm_forward(p, d, src, dst, batch);
            let bias = &p[d.b..d.b + d.n_out];
            let activates = self.activates(l);
            for col in dst[..d.n_out * batch].chunks_exact_mut(d.n_out) {
                for (v, &b) in col.iter_mut().zip(bias) {
                    *v += b;
                    if activates {
                        *v = activate(self.act, *v);
                    }
                }
            }
        }
    }

    /// Backward through the pass recorded on `tape`: `grad.output_mut()` holds
    /// `∂L/∂output` on entry (and is overwritten). Adds the parameter gradients to `g`
    /// when given; leaves `∂L/∂input` in `grad.input()` when `input_grad`.
    pub(crate) fn backward<T: Real>(
        &self,
        p: &[T],
        mut g: Option<&mut [T]>,
        tape: &Tape<T>,
        grad: &mut Tape<T>,
        batch: usize,
        input_grad: bool,
    ) {
        for (l, d) in self.layers.iter().enumerate().rev() {
            let (below, above) = grad.acts.split_at_mut(l + 1);
            let delta = &mut above[0][..d.n_out * batch];
            if self.activates(l) {
                for (dv, &y) in delta.iter_mut().zip(&tape.acts[l + 1][..d.n_out * batch]) {
                    *dv *= activation_slope(self.act, y);
                }
            }
            if let Some(g) = g.as_deref_mut() {
                gemm_param_grads(g, d, &tape.acts[l], delta, batch);
            }
            if l > 0 || input_grad {
                gemm_input_grad(p, d, delta, &mut below[l], batch, Accum::Replace);
            }
        }
    }
}

/// A GRU cell (PyTorch's equations and gate order: reset, update, new):
///
/// ```text
/// r  = σ(W_ir u + b_ir + W_hr h + b_hr)
/// g  = σ(W_iz u + b_iz + W_hz h + b_hz)
/// n  = tanh(W_in u + b_in + r ⊙ (W_hn h + b_hn))
/// h' = (1 - g) ⊙ n + g ⊙ h
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Gru {
    /// `W_i·` stacked (`3S × n_in`) and `b_i·` (`3S`).
    pub(crate) input: Dense,
    /// `W_h·` stacked (`3S × S`) and `b_h·` (`3S`).
    pub(crate) hidden: Dense,
    pub(crate) n_in: usize,
    pub(crate) n_state: usize,
}

/// What a [`Gru`] step keeps, for up to `capacity` columns.
#[derive(Debug, Clone)]
pub(crate) struct GruTape<T> {
    /// The input `u` (`n_in × batch`).
    pub(crate) u: Vec<T>,
    /// The previous state `h` (`S × batch`).
    pub(crate) h_prev: Vec<T>,
    /// Whether the step started from `h = 0` ([`Gru::forward_from_zero`]).
    from_zero: bool,
    /// `W_h h + b_h` (`3S × batch`).
    hh: Vec<T>,
    /// `r`, `g`, `n` stacked (`3S × batch`).
    gates: Vec<T>,
    /// The new state `h'` (`S × batch`).
    pub(crate) h: Vec<T>,
    /// Backward scratch: `∂L/∂(W_i u + b_i)` and `∂L/∂(W_h h + b_h)` (`3S × batch`).
    da: Vec<T>,
    dhh: Vec<T>,
    /// Backward results: `∂L/∂u` and `∂L/∂h`.
    pub(crate) du: Vec<T>,
    pub(crate) dh_prev: Vec<T>,
}

impl<T: Real> GruTape<T> {
    pub(crate) fn new(gru: &Gru, capacity: usize) -> Self {
        let s3 = 3 * gru.n_state * capacity;
        GruTape {
            u: vec![T::zero(); gru.n_in * capacity],
            h_prev: vec![T::zero(); gru.n_state * capacity],
            from_zero: false,
            hh: vec![T::zero(); s3],
            gates: vec![T::zero(); s3],
            h: vec![T::zero(); gru.n_state * capacity],
            da: vec![T::zero(); s3],
            dhh: vec![T::zero(); s3],
            du: vec![T::zero(); gru.n_in * capacity],
            dh_prev: vec![T::zero(); gru.n_state * capacity],
        }
    }
}

impl Gru {
    /// `tape.h = GRU(tape.u, tape.h_prev)` over `batch` columns.
    pub(crate) fn forward<T: Real>(&self, p: &[T], tape: &mut GruTape<T>, batch: usize) {
        tape.from_zero = false;
        self.step(p, tape, batch);
    }

    /// [`Gru::forward`] when `tape.h_prev` is zero (the first step of a sequence from
    /// `h_0 = 0`): `W_h h` is not computed, and [`Gru::backward`] adds no gradient to
    /// `W_h` (it is zero) and does not compute `∂L/∂h` (`h_0` is no parameter; what
    /// `tape.dh_prev` holds then is meaningless).
    pub(crate) fn forward_from_zero<T: Real>(&self, p: &[T], tape: &mut GruTape<T>, batch: usize) {
        debug_assert!(
            tape.h_prev[..self.n_state * batch]
                .iter()
                .all(|&v| v == T::zero())
        );
        tape.from_zero = true;
        self.step(p, tape, batch);
    }

    fn step<T: Real>(&self, p: &[T], tape: &mut GruTape<T>, batch: usize) {
        let s = self.n_state;
        // gates ← W_i u, hh ← W_h h (biases below).
        gemm_forward(p, &self.input, &tape.u, &mut tape.gates, batch);
        if tape.from_zero {
            tape.hh[..3 * s * batch].fill(T::zero());
        } else {
            gemm_forward(p, &self.hidden, &tape.h_prev, &mut tape.hh, batch);
        }
        let (bi, bh) = (
            &p[self.input.b..self.input.b + 3 * s],
            &p[self.hidden.b..self.hidden.b + 3 * s],
        );
        for c in 0..batch {
            let gates = &mut tape.gates[c * 3 * s..(c + 1) * 3 * s];
            let hh = &mut tape.hh[c * 3 * s..(c + 1) * 3 * s];
            let h_prev = &tape.h_prev[c * s..(c + 1) * s];
            let h = &mut tape.h[c * s..(c + 1) * s];
            for (v, &b) in hh.iter_mut().zip(bh) {
                *v += b;
            }
            let (gr, rest) = gates.split_at_mut(s);
            let (gz, gn) = rest.split_at_mut(s);
            let (hr, rest) = hh.split_at(s);
            let (hz, hn) = rest.split_at(s);
            let (br, rest) = bi.split_at(s);
            let (bz, bn) = rest.split_at(s);
            // One loop per gate, few streams each: with the inline f32 sigmoid and tanh
            // the compiler vectorises them.
            for ((a, &b), &w) in gr.iter_mut().zip(br).zip(hr) {
                *a = sigmoid(*a + b + w);
            }
            for ((a, &b), &w) in gz.iter_mut().zip(bz).zip(hz) {
                *a = sigmoid(*a + b + w);
            }
            for (((a, &b), &r), &w) in gn.iter_mut().zip(bn).zip(&*gr).zip(hn) {
                *a = (*a + b + r * w).tanh();
            }
            for (((h, &g), &n), &hp) in h.iter_mut().zip(&*gz).zip(&*gn).zip(h_prev) {
                *h = (T::one() - g) * n + g * hp;
            }
        }
    }

    /// Backward through the step on `tape` from `dh = ∂L/∂h'`: adds the parameter
    /// gradients to `g`, writes `∂L/∂u` to `tape.du` and `∂L/∂h` to `tape.dh_prev`
    /// (unless the step started from zero).
    pub(crate) fn backward<T: Real>(
        &self,
        p: &[T],
        g: &mut [T],
        tape: &mut GruTape<T>,
        dh: &[T],
        batch: usize,
    ) {
        let s = self.n_state;
        for c in 0..batch {
            let gates = &tape.gates[c * 3 * s..(c + 1) * 3 * s];
            let hh = &tape.hh[c * 3 * s..(c + 1) * 3 * s];
            let h_prev = &tape.h_prev[c * s..(c + 1) * s];
            let da = &mut tape.da[c * 3 * s..(c + 1) * 3 * s];
            let dhh = &mut tape.dhh[c * 3 * s..(c + 1) * 3 * s];
            let dh = &dh[c * s..(c + 1) * s];
            let dhp = &mut tape.dh_prev[c * s..(c + 1) * s];
            for i in 0..s {
                let (r, gt, n) = (gates[i], gates[s + i], gates[2 * s + i]);
                let d = dh[i];
                let dn_pre = d * (T::one() - gt) * (T::one() - n * n);
                let dr_pre = dn_pre * hh[2 * s + i] * r * (T::one() - r);
                let dg_pre = d * (h_prev[i] - n) * gt * (T::one() - gt);
                da[i] = dr_pre;
                da[s + i] = dg_pre;
                da[2 * s + i] = dn_pre;
                dhh[i] = dr_pre;
                dhh[s + i] = dg_pre;
                dhh[2 * s + i] = dn_pre * r;
                dhp[i] = d * gt;
            }
        }
        gemm_param_grads(g, &self.input, &tape.u, &tape.da, batch);
        gemm_input_grad(
            p,
            &self.input,
            &tape.da,
            &mut tape.du,
            batch,
            Accum::Replace,
        );
        if tape.from_zero {
            bias_grad(g, &self.hidden, &tape.dhh, batch);
        } else {
            gemm_param_grads(g, &self.hidden, &tape.h_prev, &tape.dhh, batch);
            gemm_input_grad(
                p,
                &self.hidden,
                &tape.dhh,
                &mut tape.dh_prev,
                batch,
                Accum::Add,
            );
        }
    }
}
