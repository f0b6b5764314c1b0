//! The adaptation methods of the drone protocols, in the shape of the two-link arm's
//! method registry ([`crate::methods`]): a label and a factory that builds
//! a fresh adapter from a unit's seed. Here the adapter is any [`Adapter`] on *raw*
//! states (the model's [`InputScaling`] goes in front, [`ScaledAdapter`]).
//!
//! [`drone_methods`] is the one list of the paper's six (M|R × SMCD / none / GD, labelled
//! `M+S`, `M+N`, `M+G`, `R+S`, `R+N`, `R+G` as in the look-ahead figures); the protocols
//! take any list of [`Method`]s, so another registry of methods can hand them its own.
//!
//! ## Seeds
//! A protocol gives each unit (one method on one trajectory) a seed, the same for every
//! method, so methods are compared on the same trajectories. An SMCD unit's filter draws
//! from `filter.seed` mixed with the unit's seed, so units never share a stream.

use std::sync::Arc;

use serde::{Deserialize, Serialize};
use smcd_core::rng::splitmix64;
use smcd_core::{
    Adapter, EvalAdapter, FilterConfig, GdAdapter, GdConfig, MaskedMlp, PredictMode, Result,
    SmcdAdapter, SmcdFilter,
};

use super::behaviour::{DroneModels, InputScaling, ScaledAdapter};

type Factory = dyn Fn(u64) -> Result<Box<dyn Adapter>> + Send + Sync;

/// One adaptation method: a label and a factory of fresh adapters (on raw states) from a
/// unit's seed.
pub struct Method {
    label: String,
    make: Box<Factory>,
}

impl std::fmt::Debug for Method {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Method")
            .field("label", &self.label)
            .finish_non_exhaustive()
    }
}

/// The seed of a unit's filter: `base` mixed with the unit's seed.
pub(crate) fn mix_seed(base: u64, unit_seed: u64) -> u64 {
    splitmix64(base ^ splitmix64(unit_seed))
}

impl Method {
    /// A method from a label and an adapter factory.
    pub fn new(
        label: impl Into<String>,
        make: impl Fn(u64) -> Result<Box<dyn Adapter>> + Send + Sync + 'static,
    ) -> Self {
        Method {
            label: label.into(),
            make: Box::new(make),
        }
    }

    /// The label.
    pub fn label(&self) -> &str {
        &self.label
    }

    /// A fresh adapter for the unit with this seed.
    pub fn make(&self, unit_seed: u64) -> Result<Box<dyn Adapter>> {
        (self.make)(unit_seed)
    }

    /// No adaptation: the eval-mode network behind `scaling`.
    pub fn none(
        label: impl Into<String>,
        model: Arc<MaskedMlp>,
        scaling: Arc<InputScaling>,
    ) -> Self {
        let label = label.into();
        let name = label.clone();
        Method::new(label, move |_| {
            let inner = EvalAdapter::new(Arc::clone(&model)).with_label(name.clone());
            Ok(Box::new(ScaledAdapter::new(inner, Arc::clone(&scaling))?))
        })
    }

    /// Online gradient descent behind `scaling`.
    pub fn gd(
        label: impl Into<String>,
        model: Arc<MaskedMlp>,
        scaling: Arc<InputScaling>,
        config: GdConfig,
    ) -> Self {
        let label = label.into();
        let name = label.clone();
        Method::new(label, move |_| {
            let inner =
                GdAdapter::new(Arc::clone(&model), config.clone())?.with_label(name.clone());
            Ok(Box::new(ScaledAdapter::new(inner, Arc::clone(&scaling))?))
        })
    }

    /// SMCD behind `scaling`; each unit's filter seed is `config.seed` mixed with the
    /// unit's seed.
    pub fn smcd(
        label: impl Into<String>,
        model: Arc<MaskedMlp>,
        scaling: Arc<InputScaling>,
        config: FilterConfig,
        mode: PredictMode,
    ) -> Self {
        let label = label.into();
        let name = label.clone();
        Method::new(label, move |seed| {
            let cfg = FilterConfig {
                seed: mix_seed(config.seed, seed),
                ..config.clone()
            };
            let filter = SmcdFilter::new(Arc::clone(&model), cfg)?;
            let inner = SmcdAdapter::new(filter, mode).with_label(name.clone());
            Ok(Box::new(ScaledAdapter::new(inner, Arc::clone(&scaling))?))
        })
    }
}

/// Settings of the learned adaptations: SMCD's filter and what it predicts with, and
/// online gradient descent.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AdaptationSettings {
    /// SMCD's filter (σ in stick units).
    pub filter: FilterConfig,
    /// What SMCD predicts with.
    pub predict_mode: PredictMode,
    /// Online gradient descent.
    pub gd: GdConfig,
}

impl Default for AdaptationSettings {
    /// 200 particles, flip probability 0.01, σ = 0.1 sticks, MMSE prediction; GD with
    /// Adam at lr 1e-3 on a window of 16. The protocols' filter and GD settings come from
    /// [`select_adaptation`](super::select::select_adaptation); these are its base.
    fn default() -> Self {
        AdaptationSettings {
            filter: FilterConfig {
                n_particles: 200,
                flip_prob: 0.01,
                sigma_obs: 0.1.into(),
                ..FilterConfig::default()
            },
            predict_mode: PredictMode::Mmse,
            gd: GdConfig::default(),
        }
    }
}

/// The paper's six drone methods, in the look-ahead figure's order: `M+S`, `M+N`, `M+G`,
/// `R+S`, `R+N`, `R+G` (multi-task / Reptile network × SMCD / no adaptation / gradient
/// descent), every one behind the models' state scaling.
pub fn drone_methods(models: &DroneModels, adaptation: &AdaptationSettings) -> Vec<Method> {
    let mut v = Vec::with_capacity(6);
    for (prefix, model) in [("M", &models.multitask), ("R", &models.reptile)] {
        let scaling = &models.scaling;
        v.push(Method::smcd(
            format!("{prefix}+S"),
            Arc::clone(model),
            Arc::clone(scaling),
            adaptation.filter.clone(),
            adaptation.predict_mode,
        ));
        v.push(Method::none(
            format!("{prefix}+N"),
            Arc::clone(model),
            Arc::clone(scaling),
        ));
        v.push(Method::gd(
            format!("{prefix}+G"),
            Arc::clone(model),
            Arc::clone(scaling),
            adaptation.gd.clone(),
        ));
    }
    v
}
