//! From command-line options to smcd-core / smcd-sim configurations and method lists.

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::{Result, bail};
use serde_json::{Value, json};
use smcd_core::{
    FilterConfig, GdConfig, MaskedMlp, OptimizerKind, PredictMode, Resampling, TrainableLayers,
};
use smcd_sim::experiments::Method;
use smcd_sim::oracle::OraclePfConfig;

use crate::cli::{
    FilterArgs, GdArgs, GdLayersArg, ModelArgs, OptimizerArg, PredictModeArg, ResamplingArg,
};
use crate::train::load_model;

/// The loaded models of an experiment (either may be absent).
#[derive(Debug, Clone, Default)]
pub struct Models {
    /// The multi-task model (M).
    pub multitask: Option<Arc<MaskedMlp>>,
    /// The Reptile model (R).
    pub reptile: Option<Arc<MaskedMlp>>,
    /// Where they came from, for the configuration record.
    pub paths: (Option<PathBuf>, Option<PathBuf>),
}

impl Models {
    /// Load the models named on the command line; at least one is required.
    pub fn load(args: &ModelArgs) -> Result<Self> {
        if args.multitask.is_none() && args.reptile.is_none() {
            bail!(
                "give at least one model: --multitask M.safetensors and/or --reptile R.safetensors"
            );
        }
        let load = |p: &Option<PathBuf>| -> Result<Option<Arc<MaskedMlp>>> {
            p.as_deref()
                .map(|p| load_model(p).map(Arc::new))
                .transpose()
        };
        let models = Models {
            multitask: load(&args.multitask)?,
            reptile: load(&args.reptile)?,
            paths: (args.multitask.clone(), args.reptile.clone()),
        };
        for (name, m) in [
            ("multitask", &models.multitask),
            ("reptile", &models.reptile),
        ] {
            if let Some(m) = m.as_ref().filter(|m| m.n_in() != 2 || m.n_out() != 2) {
                bail!(
                    "the {name} model maps {} inputs to {} outputs; the two-link arm needs 2 → 2",
                    m.n_in(),
                    m.n_out()
                );
            }
        }
        Ok(models)
    }

    /// `(prefix, model)` for every present model, M first.
    pub fn each(&self) -> Vec<(&'static str, &Arc<MaskedMlp>)> {
        let mut v = Vec::new();
        if let Some(m) = &self.multitask {
            v.push(("M", m));
        }
        if let Some(r) = &self.reptile {
            v.push(("R", r));
        }
        v
    }

    /// A description for the configuration record.
    pub fn describe(&self) -> Value {
        let one = |m: &Option<Arc<MaskedMlp>>, p: &Option<PathBuf>| match (m, p) {
            (Some(m), p) => json!({
                "path": p,
                "widths": std::iter::once(m.n_in()).chain(m.layers().iter().map(|l| l.n_out())).collect::<Vec<_>>(),
                "dropout": m.dropout(),
                "mask_dim": m.mask_dim(),
                "n_params": m.n_params(),
            }),
            (None, _) => Value::Null,
        };
        json!({
            "multitask": one(&self.multitask, &self.paths.0),
            "reptile": one(&self.reptile, &self.paths.1),
        })
    }
}

/// The SMCD filter configuration (its seed is mixed with each task's / repetition's seed by
/// smcd-sim).
pub fn filter_config(args: &FilterArgs, seed: u64) -> Result<FilterConfig> {
    if args.particles == 0 {
        bail!("--particles must be at least 1");
    }
    Ok(FilterConfig {
        n_particles: args.particles,
        flip_prob: args.flip_prob,
        sigma_obs: args.sigma_obs.into(),
        resampling: match args.resampling {
            ResamplingArg::Systematic => Resampling::Systematic,
            ResamplingArg::Stratified => Resampling::Stratified,
            ResamplingArg::Multinomial => Resampling::Multinomial,
            ResamplingArg::Residual => Resampling::Residual,
        },
        ess_threshold: args.ess_threshold,
        seed,
        ..Default::default()
    })
}

/// The SMCD prediction mode.
pub fn predict_mode(args: &FilterArgs) -> PredictMode {
    match args.predict_mode {
        PredictModeArg::Mmse => PredictMode::Mmse,
        PredictModeArg::Binarized => PredictMode::Binarized,
        PredictModeArg::Mixture => PredictMode::Mixture,
    }
}

/// The online gradient-descent configuration.
pub fn gd_config(args: &GdArgs) -> GdConfig {
    GdConfig {
        lr: args.gd_lr,
        steps: args.gd_steps,
        window: args.gd_window,
        optimizer: match args.gd_optimizer {
            OptimizerArg::Sgd => OptimizerKind::Sgd,
            OptimizerArg::Adam => OptimizerKind::Adam,
        },
        layers: match args.gd_layers {
            GdLayersArg::All => TrainableLayers::All,
            GdLayersArg::Last => TrainableLayers::Last,
        },
    }
}

/// The look-ahead methods of the paper: `P+S`, `P+N`, `P+G` for P = M, R (those present).
pub fn lookahead_methods(
    models: &Models,
    filter: &FilterConfig,
    mode: PredictMode,
    gd: &GdConfig,
) -> Vec<Method> {
    let mut v = Vec::new();
    for (p, model) in models.each() {
        v.push(Method::smcd(
            format!("{p}+S"),
            Arc::clone(model),
            filter.clone(),
            mode,
        ));
        v.push(Method::none(format!("{p}+N"), Arc::clone(model)));
        v.push(Method::gd(format!("{p}+G"), Arc::clone(model), gd.clone()));
    }
    v
}

/// The control methods of the paper: `Oracle`, `Oracle+PF`, then `P+None`, `P+GD`,
/// `P+SMCD` for P = M, R (those present).
pub fn control_methods(
    models: &Models,
    filter: &FilterConfig,
    mode: PredictMode,
    gd: &GdConfig,
    pf: &OraclePfConfig,
) -> Vec<Method> {
    let mut v = vec![
        Method::oracle("Oracle"),
        Method::oracle_pf("Oracle+PF", pf.clone()),
    ];
    for (p, model) in models.each() {
        v.push(Method::none(format!("{p}+None"), Arc::clone(model)));
        v.push(Method::gd(format!("{p}+GD"), Arc::clone(model), gd.clone()));
        v.push(Method::smcd(
            format!("{p}+SMCD"),
            Arc::clone(model),
            filter.clone(),
            mode,
        ));
    }
    v
}

/// A topic-safe slug of a method label: `M+SMCD` → `m_smcd`, `Oracle+PF` → `oracle_pf`.
pub fn slug(label: &str) -> String {
    label
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() {
                c.to_ascii_lowercase()
            } else {
                '_'
            }
        })
        .collect()
}

/// smcd's version string.
pub fn version() -> &'static str {
    env!("CARGO_PKG_VERSION")
}

/// The command line that produced a result.
pub fn command_line() -> String {
    std::env::args().collect::<Vec<_>>().join(" ")
}

/// The distinct labels of `labels`, in order of first appearance.
pub fn labels_in_order<'a>(labels: impl Iterator<Item = &'a str>) -> Vec<String> {
    let mut v: Vec<String> = Vec::new();
    for label in labels {
        if !v.iter().any(|m| m == label) {
            v.push(label.to_string());
        }
    }
    v
}

#[cfg(test)]
mod tests {
    use super::slug;

    #[test]
    fn slugs_are_topic_safe() {
        assert_eq!(slug("M+SMCD"), "m_smcd");
        assert_eq!(slug("Oracle+PF"), "oracle_pf");
        assert_eq!(slug("Oracle"), "oracle");
    }
}
