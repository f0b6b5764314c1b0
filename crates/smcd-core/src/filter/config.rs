//! The filter's settings and what a step reports.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result, check_len, parse_name};
use crate::plan::Precision;
use crate::resample::Resampling;

/// Observation noise: one standard deviation for every output, or one per output.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum SigmaObs {
    /// The same σ for every output.
    Scalar(f64),
    /// One σ per output.
    PerOutput(Vec<f64>),
}

impl From<f64> for SigmaObs {
    fn from(v: f64) -> Self {
        SigmaObs::Scalar(v)
    }
}

/// How the particles start.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MaskInit {
    /// Every bit i.i.d. Bernoulli(1 - p), the training distribution (the default).
    #[default]
    Prior,
    /// Every bit set.
    AllOnes,
}

/// What the filter's `predict` uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PredictMode {
    /// The network under the MMSE (weighted mean) mask (the default).
    #[default]
    Mmse,
    /// The network under the MMSE mask rounded to {0, 1} (`> 0.5`).
    Binarized,
    /// The weighted mean of every particle's prediction.
    Mixture,
}

impl PredictMode {
    const ALL: [Self; 3] = [Self::Mmse, Self::Binarized, Self::Mixture];

    /// Parse `"mmse" | "binarized" | "mixture"` (the same as [`str::parse`], without the
    /// error).
    pub fn from_name(name: &str) -> Option<Self> {
        name.parse().ok()
    }

    fn as_str(self) -> &'static str {
        match self {
            Self::Mmse => "mmse",
            Self::Binarized => "binarized",
            Self::Mixture => "mixture",
        }
    }
}

impl std::str::FromStr for PredictMode {
    type Err = Error;

    /// `"mmse" | "binarized" | "mixture"` (the names serde uses); anything else is an
    /// [`Error::InvalidArgument`] naming `predict_mode` and listing these.
    fn from_str(s: &str) -> Result<Self> {
        parse_name("predict_mode", s, &Self::ALL, Self::as_str)
    }
}

impl std::fmt::Display for PredictMode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl MaskInit {
    const ALL: [Self; 2] = [Self::Prior, Self::AllOnes];

    fn as_str(self) -> &'static str {
        match self {
            Self::Prior => "prior",
            Self::AllOnes => "all_ones",
        }
    }
}

impl std::str::FromStr for MaskInit {
    type Err = Error;

    /// `"prior" | "all_ones"` (the names serde uses); anything else is an
    /// [`Error::InvalidArgument`] naming `init` and listing these.
    fn from_str(s: &str) -> Result<Self> {
        parse_name("init", s, &Self::ALL, Self::as_str)
    }
}

impl std::fmt::Display for MaskInit {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Filter settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FilterConfig {
    /// Number of particles `N`.
    pub n_particles: usize,
    /// Probability `q` that a bit flips in one transition.
    pub flip_prob: f64,
    /// Observation noise σ (in standardised target units for a model with a
    /// standardisation).
    pub sigma_obs: SigmaObs,
    /// Resampling scheme.
    pub resampling: Resampling,
    /// Resample when ESS < `ess_threshold · N` (1: every step, 0: never).
    pub ess_threshold: f64,
    /// Seed of every random stream.
    pub seed: u64,
    /// Initial masks.
    pub init: MaskInit,
    /// Arithmetic of the particles' products (the layer after the first mask, and every
    /// later layer): `f32` (default), or `bf16`, the planner's bf16 products with f32
    /// sums (AMX, or AVX-512 BF16; a CPU without AVX-512 BF16, or a network that is not
    /// ReLU, is an error). For a network of more than three inputs, the prefix before the
    /// first mask reads bf16 weights too (its matrix-vector products, f32 sums: half the
    /// bytes that bound a wide prefix); its first layer, the flip corrections, the
    /// likelihoods and the estimates stay f32, as do MMSE-mask predictions and Jacobians.
    /// The filter's numbers change with the arithmetic (predictions within about 1 % of
    /// f32's), so a bf16 filter follows a different path than an f32 one. Where the first
    /// mask's layer feeds an output of at most four values (on AVX-512), the output is an
    /// f32 masked sum in either precision: cheaper there than any product, and exact.
    #[serde(default)]
    pub precision: Precision,
}

impl Default for FilterConfig {
    fn default() -> Self {
        FilterConfig {
            n_particles: 100,
            flip_prob: 0.01,
            sigma_obs: SigmaObs::Scalar(0.05),
            resampling: Resampling::Systematic,
            ess_threshold: 1.0,
            seed: 0,
            init: MaskInit::Prior,
            precision: Precision::F32,
        }
    }
}

impl FilterConfig {
    /// Check every setting for a model with `n_out` outputs.
    pub(crate) fn validate(&self, n_out: usize) -> Result<()> {
        if self.n_particles == 0 {
            return Err(Error::ZeroParticles);
        }
        check_flip_prob(self.flip_prob)?;
        if !(0.0..=1.0).contains(&self.ess_threshold) {
            return Err(Error::InvalidEssThreshold {
                value: self.ess_threshold,
            });
        }
        match &self.sigma_obs {
            SigmaObs::Scalar(s) => check_sigma(*s)?,
            SigmaObs::PerOutput(v) => {
                check_len("sigma_obs length (n_out)", n_out, v.len())?;
                for &s in v {
                    check_sigma(s)?;
                }
            }
        }
        Ok(())
    }
}

/// A flip probability must lie in [0, 1].
pub(crate) fn check_flip_prob(q: f64) -> Result<()> {
    if (0.0..=1.0).contains(&q) {
        Ok(())
    } else {
        Err(Error::InvalidFlipProb { value: q })
    }
}

fn check_sigma(s: f64) -> Result<()> {
    if s.is_finite() && s > 0.0 {
        Ok(())
    } else {
        Err(Error::InvalidSigma { value: s })
    }
}

/// What one [`SmcdFilter::step`](crate::SmcdFilter::step) did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepReport {
    /// Effective sample size `1 / Σ w²` after weighting, before resampling.
    pub ess: f64,
    /// `log p(z_t | z_{1:t-1})` estimated by this step.
    pub log_evidence_increment: f64,
    /// The largest particle log-likelihood (very negative: every particle fits badly).
    pub max_log_likelihood: f64,
    /// Whether the particles were resampled.
    pub resampled: bool,
}

/// Where one [`SmcdFilter::step`](crate::SmcdFilter::step)'s time went, phase by phase
/// (recorded only after
/// [`SmcdFilter::set_phase_timing`](crate::SmcdFilter::set_phase_timing)`(true)`; see
/// [`SmcdFilter::last_step_phases`](crate::SmcdFilter::last_step_phases)). The phases
/// follow one another on the calling thread, the parallel ones with every thread of the
/// step's team, so their sum is the step's time less its checks of the input and the
/// team's start and end. A step that fails leaves the last phases as they were. On a
/// shared machine whose speed drifts between runs, the phases of the
/// same steps are what compares parts of a step.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StepPhases {
    /// The layers before the first masked activation, at the step's one input.
    pub prefix: std::time::Duration,
    /// The rest of the shared work: the scaled activations, the tables or columns of the
    /// first masked layer's product, relating the families and their bases.
    pub bases: std::time::Duration,
    /// Copying the masks from their ancestors, the flips and their corrections, the
    /// layers after the first masked one, and the new log-weights.
    pub transition: std::time::Duration,
    /// Normalising the weights (ESS, evidence).
    pub weighting: std::time::Duration,
    /// The MMSE mask and the mixture prediction, and the draw of the ancestors when the
    /// step resamples (one more item of the MMSE mask's parallel part).
    pub estimates: std::time::Duration,
    /// Moving to the resampled particles: keeping the step's weights and predictions,
    /// regrouping the families.
    pub resampling: std::time::Duration,
}

impl StepPhases {
    /// The phases' names, in the order of [`StepPhases::durations`].
    pub const NAMES: [&'static str; 6] = [
        "prefix",
        "bases",
        "transition",
        "weighting",
        "estimates",
        "resampling",
    ];

    /// The phases in the order of the fields (and of [`StepPhases::NAMES`]).
    pub fn durations(&self) -> [std::time::Duration; 6] {
        [
            self.prefix,
            self.bases,
            self.transition,
            self.weighting,
            self.estimates,
            self.resampling,
        ]
    }
}
