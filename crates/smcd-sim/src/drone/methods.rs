//! The drone's methods are the registry's ([`crate::methods`]): a [`LearnedMethod`]
//! (`M` | `R` × none / GD / SMCD) on the drone's [`DroneModels`] with an
//! [`AdaptationConfig`], built by [`LearnedMethod::build`] into a [`LearnedAdapter`] and
//! put behind the models' input scaling ([`ScaledAdapter`]), so that protocols hand it raw
//! states. The drone has no oracles.
//!
//! The look-ahead methods are [`LearnedMethod::lookahead_methods`] (`M+S`, `M+N`, `M+G`,
//! `R+S`, `R+N`, `R+G`, labelled in [`LabelStyle::Short`] as in the look-ahead figures).
//!
//! ## Seeds
//! A protocol gives each unit (one method on one trajectory) a seed, the same for every
//! method, so methods are compared on the same trajectories; an SMCD unit's filter draws
//! from `filter.seed` mixed with the unit's seed (the registry's rule).

use smcd_core::{FilterConfig, Result};

use super::behaviour::{DroneModels, ScaledAdapter};
use crate::methods::{AdaptationConfig, LabelStyle, LearnedAdapter, LearnedMethod};

/// An adapter of a drone method: a [`LearnedAdapter`] on raw states.
pub type DroneAdapter = ScaledAdapter<LearnedAdapter>;

/// Everything the drone's methods are built from: the models (with their scaling) and the
/// adaptation settings. [`DroneMethodFactory::build`] is the one factory of a drone
/// method's adapter.
#[derive(Debug, Clone)]
pub struct DroneMethodFactory {
    /// The trained networks and the state scaling in front of them.
    pub models: DroneModels,
    /// SMCD and gradient-descent settings.
    pub adaptation: AdaptationConfig,
}

impl DroneMethodFactory {
    /// The factory of `models` with `adaptation`.
    pub fn new(models: &DroneModels, adaptation: AdaptationConfig) -> Self {
        DroneMethodFactory {
            models: models.clone(),
            adaptation,
        }
    }

    /// A fresh adapter of `method` for the unit with seed `unit_seed`, on raw states,
    /// named by the method's short label (`M+S`).
    ///
    /// # Errors
    /// Bad adaptation settings.
    pub fn build(&self, method: LearnedMethod, unit_seed: u64) -> Result<DroneAdapter> {
        let inner = method
            .build(&self.models.registry_models(), &self.adaptation, unit_seed)?
            .with_label(method.label(LabelStyle::Short));
        ScaledAdapter::new(inner, std::sync::Arc::clone(&self.models.scaling))
    }

    /// Build each of `methods` once: bad settings fail here, before a protocol starts any
    /// work.
    pub fn check(&self, methods: &[LearnedMethod]) -> Result<()> {
        methods.iter().try_for_each(|&m| self.build(m, 0).map(drop))
    }
}

/// The base adaptation settings of the drone: 200 particles, flip probability 0.01,
/// σ = 0.1 sticks, MMSE prediction; GD with Adam at lr 1e-3 on a window of 16. The
/// protocols' filter and GD settings come from
/// [`select_adaptation`](super::select::select_adaptation); these are its base.
pub fn default_adaptation() -> AdaptationConfig {
    AdaptationConfig {
        filter: FilterConfig {
            n_particles: 200,
            flip_prob: 0.01,
            sigma_obs: 0.1.into(),
            ..FilterConfig::default()
        },
        ..AdaptationConfig::default()
    }
}
