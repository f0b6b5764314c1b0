//! The methods of the experiments, defined once.
//!
//! A learned method is a model trained one way ([`Training`]: multi-task `M` or Reptile
//! `R`) and adapted online another ([`Adaptation`]: none, gradient descent or SMCD); the
//! paper writes it `M+S`, `M+N`, `M+G` in the look-ahead figures and `M+SMCD`, `M+None`,
//! `M+GD` in the control figure ([`LabelStyle`]). [`LearnedAdapter::new`] is the one place
//! that builds the adapter of an adaptation from a model and the [`AdaptationConfig`]; a
//! task adds its own methods beside the learned ones. The two-link arm's [`ArmMethod`] adds
//! the oracles ([`ArmMethod::Oracle`], [`ArmMethod::OraclePf`]) and the latent-variable
//! baseline ([`ArmMethod::LatentVariable`], `LV+N`: a VRNN whose latent is inferred from the
//! observations, no adaptation of its weights), and [`ArmMethodFactory::build`] builds any
//! of them for one unit of an experiment.
//!
//! Every name parses back from what it displays (`"M+SMCD".parse::<ArmMethod>()`, and the
//! short `"M+S"` too); the enums serialise as their lowercase names (`"multitask"`,
//! `"smcd"`).
//!
//! ## Seeds
//! A protocol gives every unit (one method on one task or repetition) a seed, the same for
//! every method so that they are compared on the same tasks and noise. A filter of the unit
//! (SMCD, Oracle+PF) draws from its configured seed mixed with the unit's seed, so units
//! never share a stream.

use std::fmt;
use std::str::FromStr;
use std::sync::Arc;

use serde::{Deserialize, Serialize};
use smcd_core::rng::splitmix64;
use smcd_core::vrnn::{LatentEstimate, Vrnn, VrnnAdapter};
use smcd_core::{
    Adapter, Error, EvalAdapter, FilterConfig, GdAdapter, GdConfig, MaskedMlp, PredictMode, Result,
    SmcdAdapter, SmcdFilter, StepReport,
};

use crate::oracle::{ArmAdapter, Oracle, OraclePf, OraclePfConfig};
use crate::two_link::LinkLengths;

/// How a model was trained.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Training {
    /// Every task pooled, minibatch Adam (the paper's `M`).
    Multitask,
    /// First-order meta-learning (the paper's `R`).
    Reptile,
}

impl Training {
    /// Both, in the paper's order.
    pub const ALL: [Training; 2] = [Training::Multitask, Training::Reptile];

    /// The lowercase name (`multitask`, `reptile`), as `Display` writes it.
    pub fn name(self) -> &'static str {
        match self {
            Training::Multitask => "multitask",
            Training::Reptile => "reptile",
        }
    }

    /// The paper's prefix: `M` or `R`.
    pub fn prefix(self) -> &'static str {
        match self {
            Training::Multitask => "M",
            Training::Reptile => "R",
        }
    }
}

/// How a model adapts online.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Adaptation {
    /// No adaptation: the eval-mode network.
    None,
    /// Online gradient descent on the weights ([`GdAdapter`]).
    Gd,
    /// Sequential Monte Carlo Dropout ([`SmcdAdapter`]).
    Smcd,
}

impl Adaptation {
    /// All three, in the order of the control figure (none, GD, SMCD).
    pub const ALL: [Adaptation; 3] = [Adaptation::None, Adaptation::Gd, Adaptation::Smcd];

    /// The lowercase name (`none`, `gd`, `smcd`), as `Display` writes it.
    pub fn name(self) -> &'static str {
        match self {
            Adaptation::None => "none",
            Adaptation::Gd => "gd",
            Adaptation::Smcd => "smcd",
        }
    }

    /// The paper's label: `N` / `G` / `S` ([`LabelStyle::Short`]) or `None` / `GD` / `SMCD`
    /// ([`LabelStyle::Long`]).
    pub fn label(self, style: LabelStyle) -> &'static str {
        match (self, style) {
            (Adaptation::None, LabelStyle::Short) => "N",
            (Adaptation::Gd, LabelStyle::Short) => "G",
            (Adaptation::Smcd, LabelStyle::Short) => "S",
            (Adaptation::None, LabelStyle::Long) => "None",
            (Adaptation::Gd, LabelStyle::Long) => "GD",
            (Adaptation::Smcd, LabelStyle::Long) => "SMCD",
        }
    }
}

/// How the paper writes a learned method.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum LabelStyle {
    /// `M+S`, `M+N`, `M+G` (the look-ahead figures).
    Short,
    /// `M+SMCD`, `M+None`, `M+GD` (the control figure; what `Display` writes).
    #[default]
    Long,
}

/// `text` as one of `all` by `name`, or an `InvalidArgument` for `what` listing the names.
fn parse_named<T: Copy>(
    what: &'static str,
    text: &str,
    all: &[T],
    name: impl Fn(T) -> &'static str,
) -> Result<T> {
    all.iter()
        .copied()
        .find(|&v| name(v) == text)
        .ok_or_else(|| Error::InvalidArgument {
            name: what,
            reason: format!(
                "expected one of {}, got {text:?}",
                all.iter()
                    .map(|&v| format!("{:?}", name(v)))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        })
}

impl FromStr for Training {
    type Err = Error;
    /// `multitask` or `reptile`.
    fn from_str(s: &str) -> Result<Self> {
        parse_named("training", s, &Self::ALL, Self::name)
    }
}

impl fmt::Display for Training {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Adaptation {
    type Err = Error;
    /// `none`, `gd` or `smcd`.
    fn from_str(s: &str) -> Result<Self> {
        parse_named("adaptation", s, &Self::ALL, Self::name)
    }
}

impl fmt::Display for Adaptation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A learned method: a model trained one way and adapted another.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct LearnedMethod {
    /// How its model was trained.
    pub training: Training,
    /// How the model adapts.
    pub adaptation: Adaptation,
}

impl LearnedMethod {
    /// The method `training` + `adaptation`.
    pub const fn new(training: Training, adaptation: Adaptation) -> Self {
        LearnedMethod {
            training,
            adaptation,
        }
    }

    /// The paper's label, `M+S` or `M+SMCD`.
    pub fn label(self, style: LabelStyle) -> String {
        format!(
            "{}+{}",
            self.training.prefix(),
            self.adaptation.label(style)
        )
    }

    /// A fresh adapter of this method for the unit with seed `unit_seed`: `models`' model
    /// of its training under its adaptation, named by its label ([`LabelStyle::Long`]).
    pub fn build(
        self,
        models: &Models,
        config: &AdaptationConfig,
        unit_seed: u64,
    ) -> Result<LearnedAdapter> {
        let model = models
            .get(self.training)
            .ok_or_else(|| Error::InvalidArgument {
                name: "models",
                reason: format!("no {} model for {self}", self.training),
            })?;
        Ok(LearnedAdapter::new(self.adaptation, model, config, unit_seed)?.with_label(self))
    }
}

impl LearnedMethod {
    /// The look-ahead methods of the paper for these trainings, in the figures' order:
    /// `P+S`, `P+N`, `P+G` for each `P` (the two-link arm's and the drone's alike).
    pub fn lookahead_methods(trainings: &[Training]) -> Vec<LearnedMethod> {
        let order = [Adaptation::Smcd, Adaptation::None, Adaptation::Gd];
        trainings
            .iter()
            .flat_map(|&t| order.map(|a| LearnedMethod::new(t, a)))
            .collect()
    }
}

impl FromStr for LearnedMethod {
    type Err = Error;
    /// `<M|R>+<S|N|G>` or `<M|R>+<SMCD|None|GD>`.
    fn from_str(s: &str) -> Result<Self> {
        let parsed = s.split_once('+').and_then(|(prefix, adapt)| {
            let training = Training::ALL.into_iter().find(|t| t.prefix() == prefix)?;
            let adaptation = Adaptation::ALL.into_iter().find(|a| {
                a.label(LabelStyle::Short) == adapt || a.label(LabelStyle::Long) == adapt
            })?;
            Some(LearnedMethod::new(training, adaptation))
        });
        parsed.ok_or_else(|| Error::InvalidArgument {
            name: "method",
            reason: format!(
                "expected <M|R>+<S|N|G> or <M|R>+<SMCD|None|GD> (e.g. \"M+S\", \"R+GD\"), got {s:?}"
            ),
        })
    }
}

impl fmt::Display for LearnedMethod {
    /// The long label (`M+SMCD`).
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.label(LabelStyle::Long))
    }
}

/// The trained models the learned methods use (any may be absent).
#[derive(Debug, Clone, Default)]
pub struct Models {
    /// The multi-task model (methods `M+…`).
    pub multitask: Option<Arc<MaskedMlp>>,
    /// The Reptile model (methods `R+…`).
    pub reptile: Option<Arc<MaskedMlp>>,
    /// The latent-variable model (method `LV+N`).
    pub vrnn: Option<Arc<Vrnn>>,
}

impl Models {
    /// The multi-task and Reptile models (no latent-variable model).
    pub fn new(multitask: Arc<MaskedMlp>, reptile: Arc<MaskedMlp>) -> Self {
        Models {
            multitask: Some(multitask),
            reptile: Some(reptile),
            vrnn: None,
        }
    }

    /// With the latent-variable model `vrnn` (method `LV+N`).
    pub fn with_vrnn(mut self, vrnn: Arc<Vrnn>) -> Self {
        self.vrnn = Some(vrnn);
        self
    }

    /// The model trained by `training`, if present.
    pub fn get(&self, training: Training) -> Option<&Arc<MaskedMlp>> {
        match training {
            Training::Multitask => self.multitask.as_ref(),
            Training::Reptile => self.reptile.as_ref(),
        }
    }

    /// The trainings whose model is present, `M` first.
    pub fn trainings(&self) -> Vec<Training> {
        Training::ALL
            .into_iter()
            .filter(|&t| self.get(t).is_some())
            .collect()
    }

    /// The look-ahead methods of the models present: [`ArmMethod::lookahead_methods`] of
    /// their trainings, then `LV+N` if the latent-variable model is present.
    pub fn lookahead_methods(&self) -> Vec<ArmMethod> {
        let mut methods = ArmMethod::lookahead_methods(&self.trainings());
        if self.vrnn.is_some() {
            methods.push(ArmMethod::LatentVariable);
        }
        methods
    }
}

/// Settings of the learned adaptations.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct AdaptationConfig {
    /// SMCD's filter. Each unit's filter seed is `filter.seed` mixed with the unit's seed.
    pub filter: FilterConfig,
    /// What SMCD predicts with.
    pub predict_mode: PredictMode,
    /// Online gradient descent.
    pub gd: GdConfig,
    /// What `LV+N` predicts with (the appendix's reading, the posterior mean, by default).
    #[serde(default)]
    pub latent_estimate: LatentEstimate,
}

/// `base` mixed with a unit's seed: the seed of that unit's filter.
pub(crate) fn mix_seed(base: u64, unit_seed: u64) -> u64 {
    splitmix64(base ^ splitmix64(unit_seed))
}

/// The adapter of one [`Adaptation`], with what a log wants to see of it.
// One is built per unit and moved into place once; boxing the large variants would only
// add an indirection to every call.
#[allow(clippy::large_enum_variant)]
#[derive(Debug)]
pub enum LearnedAdapter {
    /// No adaptation.
    None(EvalAdapter),
    /// Online gradient descent.
    Gd(GdAdapter),
    /// SMCD.
    Smcd {
        /// The filter as an adapter.
        adapter: SmcdAdapter,
        /// What the latest observation's filter step did (`None` before the first and
        /// after a reset).
        last_step: Option<StepReport>,
    },
}

impl LearnedAdapter {
    /// A fresh adapter of `adaptation` on `model` for the unit with seed `unit_seed`,
    /// named by the adaptation's long label (`SMCD`).
    ///
    /// # Errors
    /// Bad settings in `config` ([`GdAdapter::new`], [`SmcdFilter::new`]).
    pub fn new(
        adaptation: Adaptation,
        model: &Arc<MaskedMlp>,
        config: &AdaptationConfig,
        unit_seed: u64,
    ) -> Result<Self> {
        let label = adaptation.label(LabelStyle::Long);
        Ok(match adaptation {
            Adaptation::None => {
                LearnedAdapter::None(EvalAdapter::new(Arc::clone(model)).with_label(label))
            }
            Adaptation::Gd => LearnedAdapter::Gd(
                GdAdapter::new(Arc::clone(model), config.gd.clone())?.with_label(label),
            ),
            Adaptation::Smcd => {
                let filter = FilterConfig {
                    seed: mix_seed(config.filter.seed, unit_seed),
                    ..config.filter.clone()
                };
                let filter = SmcdFilter::new(Arc::clone(model), filter)?;
                LearnedAdapter::Smcd {
                    adapter: SmcdAdapter::new(filter, config.predict_mode).with_label(label),
                    last_step: None,
                }
            }
        })
    }

    /// Use another name.
    pub fn with_label(self, label: impl fmt::Display) -> Self {
        let label = label.to_string();
        match self {
            LearnedAdapter::None(a) => LearnedAdapter::None(a.with_label(label)),
            LearnedAdapter::Gd(a) => LearnedAdapter::Gd(a.with_label(label)),
            LearnedAdapter::Smcd { adapter, last_step } => LearnedAdapter::Smcd {
                adapter: adapter.with_label(label),
                last_step,
            },
        }
    }

    /// SMCD's filter and its latest step, if this is SMCD.
    pub fn smcd(&self) -> Option<(&SmcdFilter, Option<&StepReport>)> {
        match self {
            LearnedAdapter::Smcd { adapter, last_step } => {
                Some((adapter.filter(), last_step.as_ref()))
            }
            _ => None,
        }
    }

    fn inner(&self) -> &dyn Adapter {
        match self {
            LearnedAdapter::None(a) => a,
            LearnedAdapter::Gd(a) => a,
            LearnedAdapter::Smcd { adapter, .. } => adapter,
        }
    }

    fn inner_mut(&mut self) -> &mut dyn Adapter {
        match self {
            LearnedAdapter::None(a) => a,
            LearnedAdapter::Gd(a) => a,
            LearnedAdapter::Smcd { adapter, .. } => adapter,
        }
    }
}

impl Adapter for LearnedAdapter {
    fn name(&self) -> &str {
        self.inner().name()
    }
    fn n_in(&self) -> usize {
        self.inner().n_in()
    }
    fn n_out(&self) -> usize {
        self.inner().n_out()
    }
    fn observe(&mut self, x: &[f32], z: &[f32]) -> Result<()> {
        match self {
            // What SmcdAdapter::observe does, keeping the step's report.
            LearnedAdapter::Smcd { adapter, last_step } => {
                *last_step = Some(adapter.filter_mut().step(x, z)?);
                Ok(())
            }
            other => other.inner_mut().observe(x, z),
        }
    }
    fn predict_into(&mut self, x: &[f32], out: &mut [f32]) -> Result<()> {
        self.inner_mut().predict_into(x, out)
    }
    fn jacobian_into(&mut self, x: &[f32], out: &mut [f32]) -> Result<()> {
        self.inner_mut().jacobian_into(x, out)
    }
    fn reset(&mut self) -> Result<()> {
        self.inner_mut().reset()?;
        if let LearnedAdapter::Smcd { last_step, .. } = self {
            *last_step = None;
        }
        Ok(())
    }
}

impl ArmAdapter for LearnedAdapter {}

/// A method of the two-link arm experiments: a learned method or one of the oracles.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ArmMethod {
    /// A learned model and its adaptation.
    Learned(LearnedMethod),
    /// The true kinematics with the true current link lengths ([`Oracle`]).
    Oracle,
    /// A particle filter over the link lengths with the true model structure ([`OraclePf`]).
    OraclePf,
    /// `LV+N`: the latent-variable model (a VRNN, appendix A.3) with its latent and
    /// recurrent state inferred from the observations and no adaptation of its weights
    /// ([`VrnnAdapter`] with [`AdaptationConfig::latent_estimate`]). A look-ahead method
    /// only: the appendix compares it in look-ahead prediction, not in control.
    LatentVariable,
}

impl ArmMethod {
    /// The label of [`ArmMethod::LatentVariable`], in either style.
    pub const LATENT_VARIABLE_LABEL: &'static str = "LV+N";

    /// The paper's label (the oracles' are `Oracle` and `Oracle+PF`, the latent-variable
    /// model's `LV+N`, in either style).
    pub fn label(self, style: LabelStyle) -> String {
        match self {
            ArmMethod::Learned(m) => m.label(style),
            ArmMethod::Oracle => "Oracle".into(),
            ArmMethod::OraclePf => "Oracle+PF".into(),
            ArmMethod::LatentVariable => Self::LATENT_VARIABLE_LABEL.into(),
        }
    }

    /// The look-ahead methods of the paper for these trainings: `P+S`, `P+N`, `P+G` for
    /// each `P` in order (the oracles know the arm and are not part of it).
    pub fn lookahead_methods(trainings: &[Training]) -> Vec<ArmMethod> {
        LearnedMethod::lookahead_methods(trainings)
            .into_iter()
            .map(ArmMethod::Learned)
            .collect()
    }

    /// The control methods of the paper for these trainings: `Oracle`, `Oracle+PF`, then
    /// `P+None`, `P+GD`, `P+SMCD` for each `P` in order.
    pub fn control_methods(trainings: &[Training]) -> Vec<ArmMethod> {
        let mut v = vec![ArmMethod::Oracle, ArmMethod::OraclePf];
        v.extend(
            trainings.iter().flat_map(|&t| {
                Adaptation::ALL.map(|a| ArmMethod::Learned(LearnedMethod::new(t, a)))
            }),
        );
        v
    }
}

impl FromStr for ArmMethod {
    type Err = Error;
    /// `Oracle`, `Oracle+PF`, `LV+N` or a learned method in either style (`M+S`,
    /// `M+SMCD`).
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "Oracle" => Ok(ArmMethod::Oracle),
            "Oracle+PF" => Ok(ArmMethod::OraclePf),
            Self::LATENT_VARIABLE_LABEL => Ok(ArmMethod::LatentVariable),
            _ => s
                .parse()
                .map(ArmMethod::Learned)
                .map_err(|_| Error::InvalidArgument {
                    name: "method",
                    reason: format!(
                        "expected \"Oracle\", \"Oracle+PF\", \"LV+N\", <M|R>+<S|N|G> or <M|R>+<SMCD|None|GD>, got {s:?}"
                    ),
                }),
        }
    }
}

impl fmt::Display for ArmMethod {
    /// The long label (`M+SMCD`, `Oracle+PF`).
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.label(LabelStyle::Long))
    }
}

/// The adapter of one [`ArmMethod`], with what a log wants to see of it.
// As LearnedAdapter: built once per unit.
#[allow(clippy::large_enum_variant)]
#[derive(Debug)]
pub enum ArmMethodAdapter {
    /// A learned method.
    Learned(LearnedAdapter),
    /// The true kinematics.
    Oracle(Oracle),
    /// The particle filter over link lengths.
    OraclePf(OraclePf),
    /// The latent-variable model.
    LatentVariable(VrnnAdapter),
}

impl ArmMethodAdapter {
    fn inner(&self) -> &dyn ArmAdapter {
        match self {
            ArmMethodAdapter::Learned(a) => a,
            ArmMethodAdapter::Oracle(a) => a,
            ArmMethodAdapter::OraclePf(a) => a,
            ArmMethodAdapter::LatentVariable(a) => a,
        }
    }

    fn inner_mut(&mut self) -> &mut dyn ArmAdapter {
        match self {
            ArmMethodAdapter::Learned(a) => a,
            ArmMethodAdapter::Oracle(a) => a,
            ArmMethodAdapter::OraclePf(a) => a,
            ArmMethodAdapter::LatentVariable(a) => a,
        }
    }
}

impl Adapter for ArmMethodAdapter {
    fn name(&self) -> &str {
        self.inner().name()
    }
    fn n_in(&self) -> usize {
        self.inner().n_in()
    }
    fn n_out(&self) -> usize {
        self.inner().n_out()
    }
    fn observe(&mut self, x: &[f32], z: &[f32]) -> Result<()> {
        self.inner_mut().observe(x, z)
    }
    fn predict_into(&mut self, x: &[f32], out: &mut [f32]) -> Result<()> {
        self.inner_mut().predict_into(x, out)
    }
    fn jacobian_into(&mut self, x: &[f32], out: &mut [f32]) -> Result<()> {
        self.inner_mut().jacobian_into(x, out)
    }
    fn reset(&mut self) -> Result<()> {
        self.inner_mut().reset()
    }
}

impl ArmAdapter for ArmMethodAdapter {
    fn set_link_lengths(&mut self, truth: LinkLengths) {
        self.inner_mut().set_link_lengths(truth);
    }
}

/// Everything the two-link arm's methods are built from: the models, the adaptation
/// settings and Oracle+PF's settings. [`ArmMethodFactory::build`] is the one factory of
/// every [`ArmMethod`].
#[derive(Debug, Clone, Default)]
pub struct ArmMethodFactory {
    /// The trained models.
    pub models: Models,
    /// SMCD and gradient-descent settings.
    pub adaptation: AdaptationConfig,
    /// Oracle+PF settings. Each unit's seed is `oracle_pf.seed` mixed with the unit's seed.
    pub oracle_pf: OraclePfConfig,
}

impl ArmMethodFactory {
    /// A fresh adapter of `method` for the unit with seed `unit_seed`, named by the
    /// method's long label.
    ///
    /// # Errors
    /// A learned method or `LV+N` without its model, or bad settings.
    pub fn build(&self, method: ArmMethod, unit_seed: u64) -> Result<ArmMethodAdapter> {
        let label = method.to_string();
        Ok(match method {
            ArmMethod::Learned(m) => {
                ArmMethodAdapter::Learned(m.build(&self.models, &self.adaptation, unit_seed)?)
            }
            ArmMethod::Oracle => ArmMethodAdapter::Oracle(Oracle::default().with_label(label)),
            ArmMethod::OraclePf => {
                let config = OraclePfConfig {
                    seed: mix_seed(self.oracle_pf.seed, unit_seed),
                    ..self.oracle_pf.clone()
                };
                ArmMethodAdapter::OraclePf(OraclePf::new(config)?.with_label(label))
            }
            ArmMethod::LatentVariable => {
                let model = self
                    .models
                    .vrnn
                    .as_ref()
                    .ok_or_else(|| Error::InvalidArgument {
                        name: "models",
                        reason: format!("no latent-variable (VRNN) model for {method}"),
                    })?;
                ArmMethodAdapter::LatentVariable(
                    VrnnAdapter::new(Arc::clone(model), self.adaptation.latent_estimate)?
                        .with_label(label),
                )
            }
        })
    }

    /// Build each of `methods` once: bad settings or a missing model fail here, before a
    /// protocol starts any work.
    pub fn check(&self, methods: &[ArmMethod]) -> Result<()> {
        methods.iter().try_for_each(|&m| self.build(m, 0).map(drop))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn labels_parse_back_in_both_styles() {
        let all = ArmMethod::control_methods(&Training::ALL);
        assert_eq!(
            all.iter().map(ToString::to_string).collect::<Vec<_>>(),
            [
                "Oracle",
                "Oracle+PF",
                "M+None",
                "M+GD",
                "M+SMCD",
                "R+None",
                "R+GD",
                "R+SMCD"
            ]
        );
        let look = ArmMethod::lookahead_methods(&Training::ALL);
        assert_eq!(
            look.iter()
                .map(|m| m.label(LabelStyle::Short))
                .collect::<Vec<_>>(),
            ["M+S", "M+N", "M+G", "R+S", "R+N", "R+G"]
        );
        for m in all.iter().chain(&look) {
            for style in [LabelStyle::Short, LabelStyle::Long] {
                assert_eq!(m.label(style).parse::<ArmMethod>().unwrap(), *m);
            }
        }
        for bad in ["M+X", "Q+S", "M", "oracle", "M+s", ""] {
            match bad.parse::<ArmMethod>().unwrap_err() {
                Error::InvalidArgument { name, reason } => {
                    assert_eq!(name, "method");
                    assert!(reason.ends_with(&format!("got {bad:?}")), "{reason}");
                }
                e => panic!("{e:?}"),
            }
        }
        assert_eq!(
            ArmMethod::control_methods(&[Training::Reptile])[2].to_string(),
            "R+None"
        );
    }

    #[test]
    fn names_match_serde() {
        for t in Training::ALL {
            assert_eq!(serde_json_name(&t), t.to_string());
            assert_eq!(t.to_string().parse::<Training>().unwrap(), t);
        }
        for a in Adaptation::ALL {
            assert_eq!(serde_json_name(&a), a.to_string());
            assert_eq!(a.to_string().parse::<Adaptation>().unwrap(), a);
        }
        let e = "meta".parse::<Training>().unwrap_err().to_string();
        assert!(
            e.contains("\"multitask\", \"reptile\", got \"meta\""),
            "{e}"
        );
    }

    fn serde_json_name<T: Serialize>(v: &T) -> String {
        serde_json::to_value(v)
            .unwrap()
            .as_str()
            .unwrap()
            .to_string()
    }

    #[test]
    fn the_latent_variable_method_parses_displays_and_is_built_from_its_model() {
        let lv: ArmMethod = "LV+N".parse().unwrap();
        assert_eq!(lv, ArmMethod::LatentVariable);
        assert_eq!(lv.to_string(), "LV+N");
        assert_eq!(lv.label(LabelStyle::Short), "LV+N");
        for bad in ["LV+S", "LV", "lv+n", "LV+None"] {
            let e = bad.parse::<ArmMethod>().unwrap_err().to_string();
            assert!(
                e.contains("\"LV+N\"") && e.ends_with(&format!("got {bad:?}")),
                "{e}"
            );
        }
        // Without its model it fails as a learned method does.
        let factory = ArmMethodFactory::default();
        let e = factory.check(&[lv]).unwrap_err().to_string();
        assert_eq!(
            e,
            "invalid argument models: no latent-variable (VRNN) model for LV+N"
        );
        assert_eq!(Models::default().lookahead_methods(), []);
        // With it: the adapter predicts with the configured estimate.
        let vrnn = Arc::new(Vrnn::init(Default::default(), 0).unwrap());
        let models = Models::default().with_vrnn(Arc::clone(&vrnn));
        assert_eq!(models.lookahead_methods(), [lv]);
        let mut factory = ArmMethodFactory {
            models,
            ..Default::default()
        };
        factory.adaptation.latent_estimate = LatentEstimate::RecentPriorMean { observations: 2 };
        let ArmMethodAdapter::LatentVariable(a) = factory.build(lv, 3).unwrap() else {
            panic!("not the VRNN's adapter")
        };
        assert_eq!(a.name(), "LV+N");
        assert_eq!(a.estimate(), factory.adaptation.latent_estimate);
        assert!(Arc::ptr_eq(a.model(), &vrnn));
        // After the six learned methods.
        let m = init_mlp();
        let all = Models::new(Arc::clone(&m), m)
            .with_vrnn(vrnn)
            .lookahead_methods();
        assert_eq!(
            all.iter()
                .map(|m| m.label(LabelStyle::Short))
                .collect::<Vec<_>>(),
            ["M+S", "M+N", "M+G", "R+S", "R+N", "R+G", "LV+N"]
        );
    }

    fn init_mlp() -> Arc<MaskedMlp> {
        Arc::new(
            smcd_core::train::init_mlp(
                &[2, 8, 2],
                smcd_core::Activation::Relu,
                0.5,
                smcd_core::MaskSpec::Last,
                0,
            )
            .unwrap(),
        )
    }

    #[test]
    fn a_learned_method_needs_its_model() {
        let factory = ArmMethodFactory::default();
        factory
            .check(&[ArmMethod::Oracle, ArmMethod::OraclePf])
            .unwrap();
        let e = factory
            .check(&ArmMethod::lookahead_methods(&[Training::Reptile]))
            .unwrap_err()
            .to_string();
        assert_eq!(e, "invalid argument models: no reptile model for R+SMCD");
    }
}
