//! Adapters that know the arm's model structure: the [`Oracle`] (true kinematics, true
//! current link lengths) and [`OraclePf`] (a particle filter over the link lengths), plus
//! the [`ArmAdapter`] hook through which the simulator tells an oracle the truth.

use serde::{Deserialize, Serialize};
use smcd_core::resample::{Resampling, resample};
use smcd_core::rng::Rng;
use smcd_core::{Adapter, Error, EvalAdapter, GdAdapter, Result, SmcdAdapter};

use crate::two_link::{LinkLengths, TaskDistribution, tag};

/// An [`Adapter`] for the two-link arm. The simulator calls
/// [`ArmAdapter::set_link_lengths`] with the arm's true current link lengths before every
/// observation; only an oracle uses it, every learning adapter ignores it (the default).
pub trait ArmAdapter: Adapter {
    /// The arm's true link lengths from now on. Ignored unless the adapter is an oracle.
    fn set_link_lengths(&mut self, truth: LinkLengths) {
        let _ = truth;
    }
}

impl ArmAdapter for EvalAdapter {}
impl ArmAdapter for GdAdapter {}
impl ArmAdapter for SmcdAdapter {}
impl ArmAdapter for smcd_core::vrnn::VrnnAdapter {}

fn check_io(x: &[f32], out_len: usize, what: &'static str, expected_out: usize) -> Result<()> {
    if x.len() != 2 {
        return Err(Error::ShapeMismatch {
            what: "input length (n_in)".into(),
            expected: "2".into(),
            got: x.len().to_string(),
        });
    }
    if out_len != expected_out {
        return Err(Error::ShapeMismatch {
            what: what.into(),
            expected: expected_out.to_string(),
            got: out_len.to_string(),
        });
    }
    check_finite("input", x)
}

fn check_finite(what: &'static str, v: &[f32]) -> Result<()> {
    match v.iter().position(|a| !a.is_finite()) {
        None => Ok(()),
        Some(index) => Err(Error::NonFinite {
            what,
            index,
            value: f64::from(v[index]),
        }),
    }
}

/// The true model: analytic kinematics with the true current link lengths (as last given
/// by [`ArmAdapter::set_link_lengths`]; [`LinkLengths::NOMINAL`] until then).
#[derive(Debug, Clone)]
pub struct Oracle {
    links: LinkLengths,
    label: String,
}

impl Default for Oracle {
    fn default() -> Self {
        Self::new(LinkLengths::NOMINAL)
    }
}

impl Oracle {
    /// An oracle that starts with `links`.
    pub fn new(links: LinkLengths) -> Self {
        Oracle {
            links,
            label: "Oracle".into(),
        }
    }
    /// Use another label.
    pub fn with_label(mut self, label: impl Into<String>) -> Self {
        self.label = label.into();
        self
    }
    /// The link lengths it uses.
    pub fn links(&self) -> LinkLengths {
        self.links
    }
}

impl Adapter for Oracle {
    fn name(&self) -> &str {
        &self.label
    }
    fn n_in(&self) -> usize {
        2
    }
    fn n_out(&self) -> usize {
        2
    }
    fn observe(&mut self, x: &[f32], z: &[f32]) -> Result<()> {
        check_io(x, z.len(), "observation length (n_out)", 2)?;
        check_finite("observation", z)
    }
    fn predict_into(&mut self, x: &[f32], out: &mut [f32]) -> Result<()> {
        check_io(x, out.len(), "output length (n_out)", 2)?;
        out.copy_from_slice(&self.links.end_effector_f32(x));
        Ok(())
    }
    fn jacobian_into(&mut self, x: &[f32], out: &mut [f32]) -> Result<()> {
        check_io(x, out.len(), "jacobian length (n_out * n_in)", 4)?;
        out.copy_from_slice(&self.links.jacobian_f32(x));
        Ok(())
    }
    fn reset(&mut self) -> Result<()> {
        Ok(())
    }
}

impl ArmAdapter for Oracle {
    fn set_link_lengths(&mut self, truth: LinkLengths) {
        self.links = truth;
    }
}

/// Settings of [`OraclePf`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OraclePfConfig {
    /// Number of particles.
    pub n_particles: usize,
    /// Standard deviation of the random-walk transition of each link length per step.
    /// The default 0.02 m is about half the fastest change of the telescoping link in the
    /// control task (`0.25 · π/20 ≈ 0.039` m per step), a compromise between tracking and
    /// noise; the paper does not give its value.
    pub walk_std_m: f64,
    /// Observation noise standard deviation of the Gaussian likelihood (default 0.05, the
    /// σ of the SMCD filter, so the two filters trust an observation equally).
    pub sigma_obs_m: f64,
    /// Prior over link lengths (the task distribution).
    pub prior: TaskDistribution,
    /// Link lengths are kept at or above this after every transition (reflected).
    pub min_link_m: f64,
    /// Resampling scheme (every step: the bootstrap filter).
    pub resampling: Resampling,
    /// Seed.
    pub seed: u64,
}

impl Default for OraclePfConfig {
    fn default() -> Self {
        OraclePfConfig {
            n_particles: 200,
            walk_std_m: 0.02,
            sigma_obs_m: 0.05,
            prior: TaskDistribution::default(),
            min_link_m: 0.05,
            resampling: Resampling::Systematic,
            seed: 0,
        }
    }
}

/// A bootstrap particle filter over the link lengths `(l1, l2)` with the true model
/// structure: particles drift by a Gaussian random walk, are weighted by the Gaussian
/// likelihood of the observed end effector under the analytic kinematics, and are
/// resampled every step. Predictions and Jacobians use the weighted mean link lengths.
///
/// Deterministic under its seed (one sequential stream).
#[derive(Debug, Clone)]
pub struct OraclePf {
    config: OraclePfConfig,
    rng: Rng,
    particles: Vec<LinkLengths>,
    scratch: Vec<LinkLengths>,
    log_w: Vec<f64>,
    weights: Vec<f64>,
    ancestors: Vec<usize>,
    estimate: LinkLengths,
    steps: u64,
    label: String,
}

impl OraclePf {
    /// A filter whose particles are drawn from `config.prior`.
    pub fn new(config: OraclePfConfig) -> Result<Self> {
        if config.n_particles == 0 {
            return Err(Error::ZeroParticles);
        }
        if !(config.walk_std_m.is_finite() && config.walk_std_m >= 0.0) {
            return Err(Error::InvalidArgument {
                name: "walk_std_m",
                reason: format!("must be finite and >= 0, got {}", config.walk_std_m),
            });
        }
        if !(config.sigma_obs_m.is_finite() && config.sigma_obs_m > 0.0) {
            return Err(Error::InvalidSigma {
                value: config.sigma_obs_m,
            });
        }
        if !(config.min_link_m.is_finite() && config.min_link_m > 0.0) {
            return Err(Error::InvalidArgument {
                name: "min_link_m",
                reason: format!("must be finite and > 0, got {}", config.min_link_m),
            });
        }
        config.prior.validate()?;
        let n = config.n_particles;
        let mut pf = OraclePf {
            rng: Rng::from_seed(0),
            particles: vec![LinkLengths::NOMINAL; n],
            scratch: vec![LinkLengths::NOMINAL; n],
            log_w: vec![0.0; n],
            weights: vec![0.0; n],
            ancestors: vec![0; n],
            estimate: LinkLengths::NOMINAL,
            steps: 0,
            label: "Oracle+PF".into(),
            config,
        };
        pf.init();
        Ok(pf)
    }

    fn init(&mut self) {
        let n = self.config.n_particles;
        self.rng = tag::stream(self.config.seed, tag::ADAPTER_SEED, 0x0_7ac1e, 0);
        for p in &mut self.particles {
            *p = self.config.prior.sample(&mut self.rng);
        }
        self.log_w.fill(-(n as f64).ln());
        self.weights.fill(1.0 / n as f64);
        self.steps = 0;
        self.update_estimate();
    }

    fn update_estimate(&mut self) {
        let (mut l1, mut l2) = (0.0, 0.0);
        for (p, &w) in self.particles.iter().zip(&self.weights) {
            l1 += w * p.l1_m;
            l2 += w * p.l2_m;
        }
        self.estimate = LinkLengths::new(l1, l2);
    }

    /// Use another label.
    pub fn with_label(mut self, label: impl Into<String>) -> Self {
        self.label = label.into();
        self
    }
    /// The weighted mean link lengths (the current estimate).
    pub fn estimate(&self) -> LinkLengths {
        self.estimate
    }
    /// The particles.
    pub fn particles(&self) -> &[LinkLengths] {
        &self.particles
    }
    /// Normalised particle weights.
    pub fn weights(&self) -> &[f64] {
        &self.weights
    }
    /// Observations taken since the last reset.
    pub fn steps(&self) -> u64 {
        self.steps
    }
    /// The configuration.
    pub fn config(&self) -> &OraclePfConfig {
        &self.config
    }
}

impl Adapter for OraclePf {
    fn name(&self) -> &str {
        &self.label
    }
    fn n_in(&self) -> usize {
        2
    }
    fn n_out(&self) -> usize {
        2
    }
    fn observe(&mut self, x: &[f32], z: &[f32]) -> Result<()> {
        check_io(x, z.len(), "observation length (n_out)", 2)?;
        check_finite("observation", z)?;
        let q = [f64::from(x[0]), f64::from(x[1])];
        let zz = [f64::from(z[0]), f64::from(z[1])];
        let (walk, lo) = (self.config.walk_std_m, self.config.min_link_m);
        let inv_var = 1.0 / (self.config.sigma_obs_m * self.config.sigma_obs_m);
        let mut max = f64::NEG_INFINITY;
        for (p, lw) in self.particles.iter_mut().zip(&mut self.log_w) {
            let reflect = |v: f64| (if v < lo { 2.0 * lo - v } else { v }).max(lo);
            p.l1_m = reflect(p.l1_m + walk * self.rng.normal());
            p.l2_m = reflect(p.l2_m + walk * self.rng.normal());
            let y = p.end_effector(q);
            let d2 = (y[0] - zz[0]).powi(2) + (y[1] - zz[1]).powi(2);
            // Constant terms of log N cancel in the normalisation.
            *lw += -0.5 * d2 * inv_var;
            max = max.max(*lw);
        }
        // log-sum-exp normalisation; max is finite since every term is.
        let sum: f64 = self.log_w.iter().map(|&l| (l - max).exp()).sum();
        let lse = max + sum.ln();
        for (w, lw) in self.weights.iter_mut().zip(&mut self.log_w) {
            *lw -= lse;
            *w = lw.exp();
        }
        self.update_estimate();
        resample(
            self.config.resampling,
            &self.weights,
            &mut self.rng,
            &mut self.ancestors,
        );
        for (dst, &a) in self.scratch.iter_mut().zip(&self.ancestors) {
            *dst = self.particles[a];
        }
        std::mem::swap(&mut self.particles, &mut self.scratch);
        let n = self.config.n_particles as f64;
        self.log_w.fill(-n.ln());
        self.weights.fill(1.0 / n);
        self.steps += 1;
        Ok(())
    }
    fn predict_into(&mut self, x: &[f32], out: &mut [f32]) -> Result<()> {
        check_io(x, out.len(), "output length (n_out)", 2)?;
        out.copy_from_slice(&self.estimate.end_effector_f32(x));
        Ok(())
    }
    fn jacobian_into(&mut self, x: &[f32], out: &mut [f32]) -> Result<()> {
        check_io(x, out.len(), "jacobian length (n_out * n_in)", 4)?;
        out.copy_from_slice(&self.estimate.jacobian_f32(x));
        Ok(())
    }
    fn reset(&mut self) -> Result<()> {
        self.init();
        Ok(())
    }
}

impl ArmAdapter for OraclePf {}
