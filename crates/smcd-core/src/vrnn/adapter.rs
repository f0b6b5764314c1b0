//! A trained [`Vrnn`] as an [`Adapter`]: observations update the recurrent state and
//! the posterior over the latent; predictions use a point estimate of the latent.

use std::fmt;
use std::str::FromStr;
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use super::Vrnn;
use super::arch::Arch;
use super::net::{GruTape, Tape};
use super::real::Real;
use crate::adapt::Adapter;
use crate::error::{Error, Result, check_finite_f32, check_len};

/// The latent (and recurrent state) a [`VrnnAdapter`] predicts with after observing
/// `(x_1, y_1), …, (x_t, y_t)`. Before any observation each is the prior's mean at
/// `h_0`. The recurrence itself always takes the posterior mean `μ_q` as `z_t` (no
/// sampling: the adapter is deterministic).
///
/// Written and parsed by name ([`Display`](fmt::Display), [`FromStr`], and serde alike):
/// `posterior`, `prior`, `recent:N`.
///
/// ```
/// use smcd_core::vrnn::LatentEstimate;
/// let recent: LatentEstimate = "recent:1".parse().unwrap();
/// assert_eq!(recent, LatentEstimate::RecentPriorMean { observations: 1 });
/// assert_eq!(recent.to_string(), "recent:1");
/// assert_eq!(LatentEstimate::default().to_string(), "posterior");
/// assert!("recent:0".parse::<LatentEstimate>().is_err());
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum LatentEstimate {
    /// The encoder's mean at the newest observation, in the state it was inferred in:
    /// `ŷ = decoder(x, μ_q(x_t, y_t, h_{t-1}), h_{t-1})`. The latent is read as a
    /// description of the task, held fixed for the look-ahead (`h` frozen).
    #[default]
    PosteriorMean,
    /// The prior's mean for the next step: `ŷ = decoder(x, μ_p(h_t), h_t)`, the model's
    /// own one-step-ahead prediction at the latent's most likely value, with `h_t`
    /// carried through every observation.
    PriorMean,
    /// As [`LatentEstimate::PriorMean`], from a state that has seen only the last
    /// `observations` observations (from `h_0`): the condition a model trained on
    /// windows of `observations + 1` steps was trained in (1 for the paper's length 2).
    RecentPriorMean {
        /// How many of the newest observations the state is built from (at least 1).
        observations: usize,
    },
}

impl fmt::Display for LatentEstimate {
    /// `posterior`, `prior` or `recent:N`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            LatentEstimate::PosteriorMean => f.write_str("posterior"),
            LatentEstimate::PriorMean => f.write_str("prior"),
            LatentEstimate::RecentPriorMean { observations } => write!(f, "recent:{observations}"),
        }
    }
}

impl FromStr for LatentEstimate {
    type Err = Error;
    /// `posterior`, `prior` or `recent:N` with `N >= 1` observations.
    fn from_str(s: &str) -> Result<Self> {
        let observations = |n: &str| n.parse::<usize>().ok().filter(|&n| n >= 1);
        match s {
            "posterior" => Ok(LatentEstimate::PosteriorMean),
            "prior" => Ok(LatentEstimate::PriorMean),
            _ => s
                .strip_prefix("recent:")
                .and_then(observations)
                .map(|observations| LatentEstimate::RecentPriorMean { observations })
                .ok_or_else(|| Error::InvalidArgument {
                    name: "latent_estimate",
                    reason: format!(
                        "expected \"posterior\", \"prior\" or \"recent:N\" (N >= 1 observations), got {s:?}"
                    ),
                }),
        }
    }
}

impl Serialize for LatentEstimate {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

impl<'de> Deserialize<'de> for LatentEstimate {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        let name = String::deserialize(d)?;
        name.parse().map_err(serde::de::Error::custom)
    }
}

/// The VRNN's run-time state for one sequence, in any [`Real`] (`f32` in the adapter,
/// `f64` in the finite-difference tests). Every buffer is allocated by `new`.
#[derive(Debug, Clone)]
pub(crate) struct Inference<T> {
    estimate: LatentEstimate,
    fx: Tape<T>,
    fy: Tape<T>,
    fz: Tape<T>,
    prior: Tape<T>,
    enc: Tape<T>,
    dec: Tape<T>,
    gru: GruTape<T>,
    g_fx: Tape<T>,
    g_dec: Tape<T>,
    /// `h_t` and `h_{t-1}`.
    h: Vec<T>,
    h_prev: Vec<T>,
    /// `μ_q` of the newest observation.
    z_post: Vec<T>,
    seen: usize,
    /// What the decoder is conditioned on: the latent, its features and the state.
    ctx_z: Vec<T>,
    ctx_fz: Vec<T>,
    ctx_h: Vec<T>,
    /// [`LatentEstimate::RecentPriorMean`]'s newest observations, a ring of
    /// `recent_cap` rows of `x` and of `y`.
    recent_x: Vec<T>,
    recent_y: Vec<T>,
    recent_cap: usize,
}

/// Column 0 of `dst = [a; b; c]`.
fn concat<T: Real>(dst: &mut [T], parts: [&[T]; 3]) {
    let mut at = 0;
    for p in parts {
        dst[at..at + p.len()].copy_from_slice(p);
        at += p.len();
    }
}

impl<T: Real> Inference<T> {
    /// The state of `estimate` (with `RecentPriorMean`'s `observations` at least 1).
    pub(crate) fn new(arch: &Arch, p: &[T], estimate: LatentEstimate) -> Self {
        let (s, z, f) = (arch.state, arch.latent, arch.feature);
        let recent_cap = match estimate {
            LatentEstimate::RecentPriorMean { observations } => observations,
            _ => 0,
        };
        let mut me = Inference {
            estimate,
            fx: Tape::new(&arch.fx, 1),
            fy: Tape::new(&arch.fy, 1),
            fz: Tape::new(&arch.fz, 1),
            prior: Tape::new(&arch.prior, 1),
            enc: Tape::new(&arch.enc, 1),
            dec: Tape::new(&arch.dec, 1),
            gru: GruTape::new(&arch.gru, 1),
            g_fx: Tape::new(&arch.fx, 1),
            g_dec: Tape::new(&arch.dec, 1),
            h: vec![T::zero(); s],
            h_prev: vec![T::zero(); s],
            z_post: vec![T::zero(); z],
            seen: 0,
            ctx_z: vec![T::zero(); z],
            ctx_fz: vec![T::zero(); f],
            ctx_h: vec![T::zero(); s],
            recent_x: vec![T::zero(); recent_cap * arch.n_in],
            recent_y: vec![T::zero(); recent_cap * arch.n_out],
            recent_cap,
        };
        me.reset(arch, p);
        me
    }

    /// Back to `h_0 = 0` and no observation.
    pub(crate) fn reset(&mut self, arch: &Arch, p: &[T]) {
        self.h.fill(T::zero());
        self.h_prev.fill(T::zero());
        self.z_post.fill(T::zero());
        self.seen = 0;
        self.update_context(arch, p);
    }

    /// One step of inference from the state in `self.gru.h_prev`: `z_post = μ_q(x, y, h)`
    /// and `self.gru.h = GRU([φ_x, φ_y, φ_z(z_post)], h)`.
    fn infer(&mut self, arch: &Arch, p: &[T], x: &[T], y: &[T]) {
        let z = arch.latent;
        self.fx.input_mut().copy_from_slice(x);
        arch.fx.forward(p, &mut self.fx, 1);
        self.fy.input_mut().copy_from_slice(y);
        arch.fy.forward(p, &mut self.fy, 1);
        concat(
            self.enc.input_mut(),
            [self.fx.output(), self.fy.output(), &self.gru.h_prev],
        );
        arch.enc.forward(p, &mut self.enc, 1);
        self.z_post.copy_from_slice(&self.enc.output()[..z]);
        self.fz.input_mut().copy_from_slice(&self.z_post);
        arch.fz.forward(p, &mut self.fz, 1);
        concat(
            &mut self.gru.u,
            [self.fx.output(), self.fy.output(), self.fz.output()],
        );
        arch.gru.forward(p, &mut self.gru, 1);
    }

    /// Take `(x_t, y_t)`: `z_t = μ_q(x_t, y_t, h_{t-1})`, `h_t = GRU(…, h_{t-1})`.
    pub(crate) fn observe(&mut self, arch: &Arch, p: &[T], x: &[T], y: &[T]) {
        self.gru.h_prev.copy_from_slice(&self.h);
        self.infer(arch, p, x, y);
        self.h_prev.copy_from_slice(&self.h);
        self.h.copy_from_slice(&self.gru.h);
        if self.recent_cap > 0 {
            let (slot, n_in, n_out) = (self.seen % self.recent_cap, arch.n_in, arch.n_out);
            self.recent_x[slot * n_in..(slot + 1) * n_in].copy_from_slice(x);
            self.recent_y[slot * n_out..(slot + 1) * n_out].copy_from_slice(y);
        }
        self.seen += 1;
        self.update_context(arch, p);
    }

    fn update_context(&mut self, arch: &Arch, p: &[T]) {
        let z = arch.latent;
        match self.estimate {
            LatentEstimate::PosteriorMean if self.seen > 0 => {
                self.ctx_z.copy_from_slice(&self.z_post);
                self.ctx_h.copy_from_slice(&self.h_prev);
            }
            LatentEstimate::RecentPriorMean { .. } => {
                // Rerun the newest observations, oldest first, from h_0.
                let (n_in, n_out) = (arch.n_in, arch.n_out);
                let n = self.seen.min(self.recent_cap);
                let first = self.seen - n;
                let (rx, ry) = (
                    std::mem::take(&mut self.recent_x),
                    std::mem::take(&mut self.recent_y),
                );
                self.gru.h.fill(T::zero());
                for k in first..self.seen {
                    let slot = k % self.recent_cap;
                    let GruTape { h, h_prev, .. } = &mut self.gru;
                    h_prev.copy_from_slice(h);
                    self.infer(
                        arch,
                        p,
                        &rx[slot * n_in..(slot + 1) * n_in],
                        &ry[slot * n_out..(slot + 1) * n_out],
                    );
                }
                (self.recent_x, self.recent_y) = (rx, ry);
                self.ctx_h.copy_from_slice(&self.gru.h);
                self.prior.input_mut().copy_from_slice(&self.ctx_h);
                arch.prior.forward(p, &mut self.prior, 1);
                self.ctx_z.copy_from_slice(&self.prior.output()[..z]);
            }
            _ => {
                self.prior.input_mut().copy_from_slice(&self.h);
                arch.prior.forward(p, &mut self.prior, 1);
                self.ctx_z.copy_from_slice(&self.prior.output()[..z]);
                self.ctx_h.copy_from_slice(&self.h);
            }
        }
        self.fz.input_mut().copy_from_slice(&self.ctx_z);
        arch.fz.forward(p, &mut self.fz, 1);
        self.ctx_fz.copy_from_slice(self.fz.output());
    }

    /// `ŷ = μ_y(x)` under the current context.
    pub(crate) fn predict(&mut self, arch: &Arch, p: &[T], x: &[T], out: &mut [T]) {
        self.fx.input_mut().copy_from_slice(x);
        arch.fx.forward(p, &mut self.fx, 1);
        concat(
            self.dec.input_mut(),
            [self.fx.output(), &self.ctx_fz, &self.ctx_h],
        );
        arch.dec.forward(p, &mut self.dec, 1);
        out.copy_from_slice(self.dec.output());
    }

    /// `∂ŷ/∂x` (row-major `n_out × n_in`) under the current context, by backpropagating
    /// each output through the decoder and `φ_x`.
    pub(crate) fn jacobian(&mut self, arch: &Arch, p: &[T], x: &[T], out: &mut [T]) {
        let (n_in, n_out, f) = (arch.n_in, arch.n_out, arch.feature);
        self.fx.input_mut().copy_from_slice(x);
        arch.fx.forward(p, &mut self.fx, 1);
        concat(
            self.dec.input_mut(),
            [self.fx.output(), &self.ctx_fz, &self.ctx_h],
        );
        arch.dec.forward(p, &mut self.dec, 1);
        for j in 0..n_out {
            let seed = self.g_dec.output_mut();
            seed.fill(T::zero());
            seed[j] = T::one();
            arch.dec
                .backward(p, None, &self.dec, &mut self.g_dec, 1, true);
            self.g_fx
                .output_mut()
                .copy_from_slice(&self.g_dec.input()[..f]);
            arch.fx.backward(p, None, &self.fx, &mut self.g_fx, 1, true);
            out[j * n_in..(j + 1) * n_in].copy_from_slice(&self.g_fx.input()[..n_in]);
        }
    }

    pub(crate) fn state(&self) -> &[T] {
        &self.h
    }
    pub(crate) fn latent(&self) -> &[T] {
        &self.ctx_z
    }
    pub(crate) fn observations(&self) -> usize {
        self.seen
    }
}

/// LV+N: a trained [`Vrnn`] whose latent and recurrent state are inferred from the
/// observations, with no further training ("latent variable, no adaptation" of the
/// weights). `observe` runs the encoder and the recurrence on the newest observation;
/// `predict_into` and `jacobian_into` use the [`LatentEstimate`] and leave the state
/// alone, so a look-ahead after a burn-in predicts under a frozen estimate as the other
/// adapters do. Every call allocates nothing.
///
/// ```
/// use smcd_core::Adapter;
/// use smcd_core::vrnn::{LatentEstimate, Vrnn, VrnnAdapter, VrnnConfig};
///
/// # fn main() -> smcd_core::Result<()> {
/// let model = Vrnn::init(VrnnConfig::default(), 0)?;
/// let mut lvn = VrnnAdapter::new(model, LatentEstimate::PosteriorMean)?;
/// let (mut prior, mut after) = ([0.0f32; 2], [0.0f32; 2]);
/// lvn.predict_into(&[0.3, 0.2], &mut prior)?;
/// lvn.observe(&[0.1, -0.4], &[1.2, 0.5])?;
/// lvn.predict_into(&[0.3, 0.2], &mut after)?;
/// assert_ne!(prior, after);
/// lvn.reset()?;
/// lvn.predict_into(&[0.3, 0.2], &mut after)?;
/// assert_eq!(prior, after);
/// # Ok(()) }
/// ```
#[derive(Debug, Clone)]
pub struct VrnnAdapter {
    model: Arc<Vrnn>,
    state: Inference<f32>,
    label: String,
}

impl VrnnAdapter {
    /// An adapter at the initial state of `model`, labelled `"LV+N"`. A
    /// [`LatentEstimate::RecentPriorMean`] needs at least one observation.
    pub fn new(model: impl Into<Arc<Vrnn>>, estimate: LatentEstimate) -> Result<Self> {
        if estimate == (LatentEstimate::RecentPriorMean { observations: 0 }) {
            return Err(Error::InvalidArgument {
                name: "observations",
                reason: "a recent-prior estimate needs at least 1 observation".into(),
            });
        }
        let model = model.into();
        let state = Inference::new(model.arch(), model.params(), estimate);
        Ok(VrnnAdapter {
            model,
            state,
            label: "LV+N".into(),
        })
    }
    /// Use another label.
    pub fn with_label(mut self, label: impl Into<String>) -> Self {
        self.label = label.into();
        self
    }
    /// The model.
    pub fn model(&self) -> &Arc<Vrnn> {
        &self.model
    }
    /// What predictions use.
    pub fn estimate(&self) -> LatentEstimate {
        self.state.estimate
    }
    /// The recurrent state `h_t` after the observations so far.
    pub fn state(&self) -> &[f32] {
        self.state.state()
    }
    /// The latent the predictions use now (see [`LatentEstimate`]).
    pub fn latent(&self) -> &[f32] {
        self.state.latent()
    }
    /// Observations since the last reset.
    pub fn observations(&self) -> usize {
        self.state.observations()
    }

    fn check_input(&self, x: &[f32]) -> Result<()> {
        check_len("input length (n_in)", self.model.n_in(), x.len())?;
        check_finite_f32("input", x)
    }
}

impl Adapter for VrnnAdapter {
    fn name(&self) -> &str {
        &self.label
    }
    fn n_in(&self) -> usize {
        self.model.n_in()
    }
    fn n_out(&self) -> usize {
        self.model.n_out()
    }
    fn observe(&mut self, x: &[f32], z: &[f32]) -> Result<()> {
        self.check_input(x)?;
        check_len("observation length (n_out)", self.model.n_out(), z.len())?;
        check_finite_f32("observation", z)?;
        self.state
            .observe(self.model.arch(), self.model.params(), x, z);
        Ok(())
    }
    fn predict_into(&mut self, x: &[f32], out: &mut [f32]) -> Result<()> {
        self.check_input(x)?;
        check_len("output length (n_out)", self.model.n_out(), out.len())?;
        self.state
            .predict(self.model.arch(), self.model.params(), x, out);
        Ok(())
    }
    fn jacobian_into(&mut self, x: &[f32], out: &mut [f32]) -> Result<()> {
        self.check_input(x)?;
        check_len(
            "jacobian length (n_out * n_in)",
            self.model.n_out() * self.model.n_in(),
            out.len(),
        )?;
        self.state
            .jacobian(self.model.arch(), self.model.params(), x, out);
        Ok(())
    }
    fn reset(&mut self) -> Result<()> {
        self.state.reset(self.model.arch(), self.model.params());
        Ok(())
    }
}
