//! The evidence lower bound of a minibatch of sequences and its gradient by
//! backpropagation through time.
//!
//! For each sequence `(x_1, y_1), …, (x_T, y_T)` from `h_0 = 0`:
//!
//! ```text
//! ELBO = Σ_t  E_q[ln p(y_t | x_t, z_t, h_{t-1})] − KL(q(z_t | x_t, y_t, h_{t-1}) ‖ p(z_t | h_{t-1}))
//! ```
//!
//! with one reparameterised draw `z_t = μ_q + σ_q ⊙ ε_t`, `ε_t ~ N(0, I)` per step (the
//! caller supplies `ε`, so a fixed draw makes the bound a deterministic function of the
//! parameters) and the KL between the diagonal Gaussians in closed form. The loss is
//! `−scale · Σ ELBO` over the batch.

use super::arch::Arch;
use super::net::{GruTape, Tape};
use super::real::{Real, sigmoid, softplus};

/// Every standard deviation of the prior and the encoder is `softplus(ρ) + SIGMA_MIN`.
pub(crate) const SIGMA_MIN: f64 = 1e-3;

/// `½ ln 2π`.
const HALF_LN_TAU: f64 = 0.918_938_533_204_672_7;

/// One step's forward record.
#[derive(Debug, Clone)]
struct StepTape<T> {
    /// Input: `x_t` (`n_in × batch`), then `φ_x`.
    fx: Tape<T>,
    /// Input: `y_t`, then `φ_y`.
    fy: Tape<T>,
    /// Input: `z_t`, then `φ_z`.
    fz: Tape<T>,
    prior: Tape<T>,
    enc: Tape<T>,
    dec: Tape<T>,
    gru: GruTape<T>,
    /// `ε_t` (`latent × batch`).
    eps: Vec<T>,
    sigma_q: Vec<T>,
    sigma_p: Vec<T>,
}

/// Sums over the batch's columns and steps of one forward pass.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(crate) struct ElboSums {
    /// `−ln p(y_t | …)` at the drawn `z_t`.
    pub(crate) nll: f64,
    /// `KL(q ‖ p)`.
    pub(crate) kl: f64,
    /// `‖y_t − μ_y‖²` (summed over outputs).
    pub(crate) sq_err: f64,
}

/// Buffers of the forward and backward passes for up to `capacity` sequences of
/// `seq_len` steps; allocated once, reused for every minibatch.
#[derive(Debug, Clone)]
pub(crate) struct ElboTape<T> {
    steps: Vec<StepTape<T>>,
    capacity: usize,
    /// `h_0 = 0` (`state × capacity`).
    h0: Vec<T>,
    g_fx: Tape<T>,
    g_fy: Tape<T>,
    g_fz: Tape<T>,
    g_prior: Tape<T>,
    g_enc: Tape<T>,
    g_dec: Tape<T>,
    dh: Vec<T>,
    dh_prev: Vec<T>,
}

/// Column by column, `dst = [a; b; c]` (each part `width × batch`).
fn concat3<T: Real>(dst: &mut [T], parts: [(&[T], usize); 3], batch: usize) {
    let width: usize = parts.iter().map(|p| p.1).sum();
    for c in 0..batch {
        let mut at = c * width;
        for (src, w) in parts {
            dst[at..at + w].copy_from_slice(&src[c * w..(c + 1) * w]);
            at += w;
        }
    }
}

/// Column by column, add the row blocks of `src` (`Σ widths × batch`) to the parts.
fn split_add3<T: Real>(src: &[T], parts: [(&mut [T], usize); 3], batch: usize) {
    let width: usize = parts.iter().map(|p| p.1).sum();
    let mut parts = parts;
    for c in 0..batch {
        let mut at = c * width;
        for (dst, w) in parts.iter_mut() {
            for (d, &s) in dst[c * *w..(c + 1) * *w].iter_mut().zip(&src[at..at + *w]) {
                *d += s;
            }
            at += *w;
        }
    }
}

impl<T: Real> ElboTape<T> {
    pub(crate) fn new(arch: &Arch, capacity: usize, seq_len: usize) -> Self {
        let z = arch.latent;
        let step = || StepTape {
            fx: Tape::new(&arch.fx, capacity),
            fy: Tape::new(&arch.fy, capacity),
            fz: Tape::new(&arch.fz, capacity),
            prior: Tape::new(&arch.prior, capacity),
            enc: Tape::new(&arch.enc, capacity),
            dec: Tape::new(&arch.dec, capacity),
            gru: GruTape::new(&arch.gru, capacity),
            eps: vec![T::zero(); z * capacity],
            sigma_q: vec![T::zero(); z * capacity],
            sigma_p: vec![T::zero(); z * capacity],
        };
        ElboTape {
            steps: (0..seq_len).map(|_| step()).collect(),
            capacity,
            h0: vec![T::zero(); arch.state * capacity],
            g_fx: Tape::new(&arch.fx, capacity),
            g_fy: Tape::new(&arch.fy, capacity),
            g_fz: Tape::new(&arch.fz, capacity),
            g_prior: Tape::new(&arch.prior, capacity),
            g_enc: Tape::new(&arch.enc, capacity),
            g_dec: Tape::new(&arch.dec, capacity),
            dh: vec![T::zero(); arch.state * capacity],
            dh_prev: vec![T::zero(); arch.state * capacity],
        }
    }

    pub(crate) fn seq_len(&self) -> usize {
        self.steps.len()
    }

    /// Column `col` of step `t`: input `x`, target `y` and noise `eps`.
    pub(crate) fn set_column(&mut self, t: usize, col: usize, x: &[f32], y: &[f32], eps: &[T]) {
        let s = &mut self.steps[t];
        let put = |dst: &mut [T], src: &[f32]| {
            let w = src.len();
            for (d, &v) in dst[col * w..(col + 1) * w].iter_mut().zip(src) {
                *d = T::of_f32(v);
            }
        };
        put(s.fx.input_mut(), x);
        put(s.fy.input_mut(), y);
        let w = eps.len();
        s.eps[col * w..(col + 1) * w].copy_from_slice(eps);
    }

    /// The forward pass over the first `batch` columns.
    pub(crate) fn forward(&mut self, arch: &Arch, p: &[T], batch: usize) -> ElboSums {
        debug_assert!(batch <= self.capacity);
        let (f, s, z, n_out) = (arch.feature, arch.state, arch.latent, arch.n_out);
        let n_steps = self.steps.len();
        let sigma_min = T::of(SIGMA_MIN);
        let log_sigma = &p[arch.log_sigma..arch.log_sigma + n_out];
        let mut sums = ElboSums::default();
        for t in 0..n_steps {
            let (done, rest) = self.steps.split_at_mut(t);
            let st = &mut rest[0];
            let h_prev: &[T] = if t == 0 { &self.h0 } else { &done[t - 1].gru.h };
            arch.fx.forward(p, &mut st.fx, batch);
            arch.fy.forward(p, &mut st.fy, batch);
            st.prior.input_mut()[..s * batch].copy_from_slice(&h_prev[..s * batch]);
            arch.prior.forward(p, &mut st.prior, batch);
            concat3(
                st.enc.input_mut(),
                [(st.fx.output(), f), (st.fy.output(), f), (h_prev, s)],
                batch,
            );
            arch.enc.forward(p, &mut st.enc, batch);
            for c in 0..batch {
                let q = &st.enc.output()[c * 2 * z..(c + 1) * 2 * z];
                let pr = &st.prior.output()[c * 2 * z..(c + 1) * 2 * z];
                for k in 0..z {
                    let (mq, sq) = (q[k], softplus(q[z + k]) + sigma_min);
                    let (mp, sp) = (pr[k], softplus(pr[z + k]) + sigma_min);
                    let i = c * z + k;
                    st.sigma_q[i] = sq;
                    st.sigma_p[i] = sp;
                    st.fz.input_mut()[i] = mq + sq * st.eps[i];
                    let d = mq - mp;
                    let kl =
                        sp.ln() - sq.ln() + (sq * sq + d * d) / (T::of(2.0) * sp * sp) - T::of(0.5);
                    sums.kl += kl.to_f64();
                }
            }
            arch.fz.forward(p, &mut st.fz, batch);
            concat3(
                st.dec.input_mut(),
                [(st.fx.output(), f), (st.fz.output(), f), (h_prev, s)],
                batch,
            );
            arch.dec.forward(p, &mut st.dec, batch);
            for c in 0..batch {
                let mu = &st.dec.output()[c * n_out..(c + 1) * n_out];
                let y = &st.fy.input()[c * n_out..(c + 1) * n_out];
                for j in 0..n_out {
                    let r = (y[j] - mu[j]).to_f64();
                    let ls = log_sigma[j].to_f64();
                    sums.sq_err += r * r;
                    sums.nll += 0.5 * r * r * (-2.0 * ls).exp() + ls + HALF_LN_TAU;
                }
            }
            if t + 1 < n_steps {
                concat3(
                    &mut st.gru.u,
                    [
                        (st.fx.output(), f),
                        (st.fy.output(), f),
                        (st.fz.output(), f),
                    ],
                    batch,
                );
                st.gru.h_prev[..s * batch].copy_from_slice(&h_prev[..s * batch]);
                if t == 0 {
                    arch.gru.forward_from_zero(p, &mut st.gru, batch);
                } else {
                    arch.gru.forward(p, &mut st.gru, batch);
                }
            }
        }
        sums
    }

    /// Add `∂(scale · Σ (nll + kl))/∂θ` to `g`, after [`ElboTape::forward`] on the same
    /// columns.
    pub(crate) fn backward(&mut self, arch: &Arch, p: &[T], g: &mut [T], batch: usize, scale: T) {
        let (f, s, z, n_out) = (arch.feature, arch.state, arch.latent, arch.n_out);
        let n_steps = self.steps.len();
        let ElboTape {
            steps,
            g_fx,
            g_fy,
            g_fz,
            g_prior,
            g_enc,
            g_dec,
            dh,
            dh_prev,
            ..
        } = self;
        let (fs, ss) = (f * batch, s * batch);
        for t in (0..n_steps).rev() {
            let st = &mut steps[t];
            // ∂L/∂φ_x, ∂L/∂φ_y, ∂L/∂φ_z and ∂L/∂h_{t-1} start with the recurrence's share
            // (∂L/∂h_0 is not needed: h_0 = 0 is no parameter).
            if t + 1 < n_steps {
                arch.gru.backward(p, g, &mut st.gru, dh, batch);
                if t > 0 {
                    dh_prev[..ss].copy_from_slice(&st.gru.dh_prev[..ss]);
                }
                for c in 0..batch {
                    let col = &st.gru.du[c * 3 * f..(c + 1) * 3 * f];
                    g_fx.output_mut()[c * f..(c + 1) * f].copy_from_slice(&col[..f]);
                    g_fy.output_mut()[c * f..(c + 1) * f].copy_from_slice(&col[f..2 * f]);
                    g_fz.output_mut()[c * f..(c + 1) * f].copy_from_slice(&col[2 * f..]);
                }
            } else {
                g_fx.output_mut()[..fs].fill(T::zero());
                g_fy.output_mut()[..fs].fill(T::zero());
                g_fz.output_mut()[..fs].fill(T::zero());
                dh_prev[..ss].fill(T::zero());
            }
            // Decoder: ∂/∂μ_y and ∂/∂ln σ_y of the Gaussian negative log-likelihood.
            {
                let ls = &p[arch.log_sigma..arch.log_sigma + n_out];
                let mu = st.dec.output();
                let y = st.fy.input();
                let dmu = g_dec.output_mut();
                for c in 0..batch {
                    for j in 0..n_out {
                        let i = c * n_out + j;
                        let inv_var = (-(T::of(2.0)) * ls[j]).exp();
                        let r = y[i] - mu[i];
                        dmu[i] = -scale * r * inv_var;
                        g[arch.log_sigma + j] += scale * (T::one() - r * r * inv_var);
                    }
                }
            }
            arch.dec.backward(p, Some(g), &st.dec, g_dec, batch, true);
            split_add3(
                g_dec.input(),
                [
                    (g_fx.output_mut(), f),
                    (g_fz.output_mut(), f),
                    (&mut dh_prev[..], s),
                ],
                batch,
            );
            // φ_z, then the reparameterisation and the KL into both heads' outputs.
            arch.fz.backward(p, Some(g), &st.fz, g_fz, batch, true);
            {
                let dz = g_fz.input();
                let q = st.enc.output();
                let pr = st.prior.output();
                let (dq, dp) = (g_enc.output_mut(), g_prior.output_mut());
                for c in 0..batch {
                    for k in 0..z {
                        let i = c * z + k;
                        let (qi, pi) = (c * 2 * z + k, c * 2 * z + z + k);
                        let (sq, sp) = (st.sigma_q[i], st.sigma_p[i]);
                        let d = q[qi] - pr[qi];
                        let inv_vp = T::one() / (sp * sp);
                        let dmq = dz[i] + scale * d * inv_vp;
                        let dsq = dz[i] * st.eps[i] + scale * (sq * inv_vp - T::one() / sq);
                        let dmp = -scale * d * inv_vp;
                        let dsp = scale * (T::one() / sp - (sq * sq + d * d) * inv_vp / sp);
                        dq[qi] = dmq;
                        dq[pi] = dsq * sigmoid(q[pi]);
                        dp[qi] = dmp;
                        dp[pi] = dsp * sigmoid(pr[pi]);
                    }
                }
            }
            arch.enc.backward(p, Some(g), &st.enc, g_enc, batch, true);
            split_add3(
                g_enc.input(),
                [
                    (g_fx.output_mut(), f),
                    (g_fy.output_mut(), f),
                    (&mut dh_prev[..], s),
                ],
                batch,
            );
            arch.prior
                .backward(p, Some(g), &st.prior, g_prior, batch, t > 0);
            if t > 0 {
                for (d, &v) in dh_prev[..ss].iter_mut().zip(&g_prior.input()[..ss]) {
                    *d += v;
                }
            }
            arch.fx.backward(p, Some(g), &st.fx, g_fx, batch, false);
            arch.fy.backward(p, Some(g), &st.fy, g_fy, batch, false);
            std::mem::swap(dh, dh_prev);
        }
    }
}
