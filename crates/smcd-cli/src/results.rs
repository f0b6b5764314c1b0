//! The results the commands write (`predict.json`, `control.json`, the `--json` of
//! `predict` and `control`) and `smcd plot` reads back, each with the typed record of the
//! configuration that produced it. The MCAP log, the figures and the tables read these
//! types; reading is strict: a missing or mistyped field is an error that names it, never
//! a silent default (fields a newer or older smcd adds are ignored).
//!
//! A configuration record is written with its keys sorted and its `f32` settings widened
//! to `f64` (`serde_json::Value`'s forms), as smcd has always written them, so that
//! outputs of different versions diff cleanly.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize, Serializer};
use smcd_core::vrnn::{LatentEstimate, Vrnn, VrnnConfig};
use smcd_core::{FilterConfig, GdConfig, MaskedMlp, PredictMode};
use smcd_sim::drone::{
    DroneLookaheadResult, DroneStudyConfig, InterpretResult, Label, OperatorFitReport,
    OperatorGroup, Selection, TrainingReport,
};
use smcd_sim::experiments::{
    ControlExperimentConfig, ControlResult, LookaheadConfig, LookaheadResult,
};
use smcd_sim::link_masks::LinkMaskConfig;
use smcd_sim::methods::AdaptationConfig;
use smcd_sim::oracle::OraclePfConfig;

/// smcd's version string.
pub fn version() -> &'static str {
    env!("CARGO_PKG_VERSION")
}

/// The command line that produced a result.
pub fn command_line() -> String {
    std::env::args().collect::<Vec<_>>().join(" ")
}

/// Serialise `record` as a `serde_json::Value`: sorted keys, `f32` widened to `f64`.
pub fn as_json_value<T: Serialize, S: Serializer>(record: &T, s: S) -> Result<S::Ok, S::Error> {
    serde_json::to_value(record)
        .map_err(serde::ser::Error::custom)?
        .serialize(s)
}

/// What the MCAP metadata record takes from a configuration record.
pub trait ConfigRecord: Serialize {
    /// The seed of the command.
    fn seed(&self) -> u64;
    /// `(dt_s, target_speed_rad_s)` if the command ran the control task.
    fn control_task(&self) -> Option<(f64, f64)>;
}

/// One model, as a configuration record describes it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelRecord {
    /// The weights file it was loaded from.
    pub path: Option<PathBuf>,
    /// Layer widths, input to output.
    pub widths: Vec<usize>,
    /// Its training dropout rate.
    pub dropout: f32,
    /// Mask dimension D.
    pub mask_dim: usize,
    /// Parameters.
    pub n_params: usize,
}

impl ModelRecord {
    /// The record of `model`, loaded from `path`.
    pub fn new(model: &MaskedMlp, path: Option<&Path>) -> Self {
        ModelRecord {
            path: path.map(Path::to_path_buf),
            widths: std::iter::once(model.n_in())
                .chain(model.layers().iter().map(|l| l.n_out()))
                .collect(),
            dropout: model.dropout(),
            mask_dim: model.mask_dim(),
            n_params: model.n_params(),
        }
    }
}

/// The latent-variable model, as a configuration record describes it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VrnnRecord {
    /// The weights file it was loaded from.
    pub path: Option<PathBuf>,
    /// Its network.
    pub config: VrnnConfig,
    /// Parameters.
    pub n_params: usize,
}

impl VrnnRecord {
    /// The record of `model`, loaded from `path`.
    pub fn new(model: &Vrnn, path: Option<&Path>) -> Self {
        VrnnRecord {
            path: path.map(Path::to_path_buf),
            config: model.config().clone(),
            n_params: model.n_params(),
        }
    }
}

/// The models of an experiment (`null` where absent; `vrnn` may be missing in results
/// written before LV+N).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelsRecord {
    /// The multi-task model (M).
    pub multitask: Option<ModelRecord>,
    /// The Reptile model (R).
    pub reptile: Option<ModelRecord>,
    /// The latent-variable model (LV, method LV+N; look-ahead only).
    #[serde(default)]
    pub vrnn: Option<VrnnRecord>,
}

/// Everything that produced a look-ahead grid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PredictRecord {
    /// `"predict"`.
    pub command: String,
    /// smcd's version.
    pub version: String,
    /// The seed of tasks, trajectories and adapters.
    pub seed: u64,
    /// The grid (burn-in and look-ahead lengths sorted and deduplicated).
    pub lookahead: LookaheadConfig,
    /// SMCD's filter.
    pub filter: FilterConfig,
    /// What SMCD predicts with.
    pub predict_mode: PredictMode,
    /// Online gradient descent.
    pub gd: GdConfig,
    /// What LV+N predicts with (missing in results written before LV+N: the default).
    #[serde(default)]
    pub lv_estimate: LatentEstimate,
    /// The models.
    pub models: ModelsRecord,
}

impl ConfigRecord for PredictRecord {
    fn seed(&self) -> u64 {
        self.seed
    }
    fn control_task(&self) -> Option<(f64, f64)> {
        None
    }
}

/// Everything that produced a control experiment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ControlRecord {
    /// `"control"`.
    pub command: String,
    /// smcd's version.
    pub version: String,
    /// The seed of starts, targets, noise and adapters.
    pub seed: u64,
    /// The control time step (also in `experiment.control`).
    pub dt_s: f64,
    /// The target's angular speed (also in `experiment.control`).
    pub target_speed_rad_s: f64,
    /// Task, repetitions, seed.
    pub experiment: ControlExperimentConfig,
    /// SMCD's filter.
    pub filter: FilterConfig,
    /// What SMCD predicts with.
    pub predict_mode: PredictMode,
    /// Online gradient descent.
    pub gd: GdConfig,
    /// Oracle+PF.
    pub oracle_pf: OraclePfConfig,
    /// The models.
    pub models: ModelsRecord,
}

impl ConfigRecord for ControlRecord {
    fn seed(&self) -> u64 {
        self.seed
    }
    fn control_task(&self) -> Option<(f64, f64)> {
        Some((self.dt_s, self.target_speed_rad_s))
    }
}

/// One cell of the look-ahead grid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LookaheadRow {
    /// Method label (`M+S`, …).
    pub method: String,
    /// Burn-in steps BS.
    pub burn_in: usize,
    /// Look-ahead steps LS.
    pub lookahead: usize,
    /// Mean over held-out arms of the arm's MSE over the LS predicted steps.
    pub mse: f64,
    /// Standard deviation of the per-arm MSE over arms.
    pub mse_std: f64,
}

/// `smcd predict --json` and `predict.json`: `{"results": [...], "config": {...}}`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PredictOutput {
    /// The cells, methods in order, then BS, then LS.
    pub results: Vec<LookaheadRow>,
    /// Everything that produced them.
    #[serde(serialize_with = "as_json_value")]
    pub config: PredictRecord,
}

impl PredictOutput {
    /// The output of a grid.
    pub fn new(result: &LookaheadResult, config: PredictRecord) -> Self {
        PredictOutput {
            results: result
                .cells
                .iter()
                .map(|c| LookaheadRow {
                    method: c.method.clone(),
                    burn_in: c.burn_in_steps,
                    lookahead: c.lookahead_steps,
                    mse: c.mse,
                    mse_std: c.mse_std,
                })
                .collect(),
            config,
        }
    }

    /// Method labels in their order.
    pub fn methods(&self) -> Vec<String> {
        labels_in_order(self.results.iter().map(|r| r.method.as_str()))
    }

    /// The cell for `(method, BS, LS)`.
    pub fn cell(&self, method: &str, burn_in: usize, lookahead: usize) -> Option<&LookaheadRow> {
        self.results
            .iter()
            .find(|r| r.method == method && r.burn_in == burn_in && r.lookahead == lookahead)
    }

    /// Sorted distinct burn-in and look-ahead lengths.
    pub fn axes(&self) -> (Vec<usize>, Vec<usize>) {
        let mut bs: Vec<usize> = self.results.iter().map(|r| r.burn_in).collect();
        let mut ls: Vec<usize> = self.results.iter().map(|r| r.lookahead).collect();
        bs.sort_unstable();
        bs.dedup();
        ls.sort_unstable();
        ls.dedup();
        (bs, ls)
    }
}

/// One (method, step) row of a control experiment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ControlRow {
    /// Method label (`Oracle`, `Oracle+PF`, `M+None`, …).
    pub method: String,
    /// Control step k.
    pub step: usize,
    /// Time k · dt.
    pub time_s: f64,
    /// Mean end-effector error over repetitions.
    pub mean_error_m: f64,
    /// Its standard deviation over repetitions.
    pub std_error_m: f64,
}

/// `smcd control --json` and `control.json`: `{"results": [...], "config": {...}}`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ControlOutput {
    /// Rows, methods in order, then steps.
    pub results: Vec<ControlRow>,
    /// Everything that produced them.
    #[serde(serialize_with = "as_json_value")]
    pub config: ControlRecord,
}

impl ControlOutput {
    /// The output of an experiment.
    pub fn new(result: &ControlResult, config: ControlRecord) -> Self {
        let dt = result.config.control.dt_s;
        let mut results = Vec::new();
        for m in &result.methods {
            for (k, (&mean, &std)) in m.mean_error_m.iter().zip(&m.std_error_m).enumerate() {
                results.push(ControlRow {
                    method: m.method.clone(),
                    step: k,
                    time_s: k as f64 * dt,
                    mean_error_m: mean,
                    std_error_m: std,
                });
            }
        }
        ControlOutput { results, config }
    }

    /// Method labels in their order.
    pub fn methods(&self) -> Vec<String> {
        labels_in_order(self.results.iter().map(|r| r.method.as_str()))
    }

    /// The rows of one method, in step order.
    pub fn series(&self, method: &str) -> Vec<&ControlRow> {
        self.results.iter().filter(|r| r.method == method).collect()
    }

    /// The row of `(method, step)`.
    pub fn at(&self, method: &str, step: usize) -> Option<&ControlRow> {
        self.results
            .iter()
            .find(|r| r.method == method && r.step == step)
    }
}

/// The distinct labels of `labels`, in order of first appearance.
fn labels_in_order<'a>(labels: impl Iterator<Item = &'a str>) -> Vec<String> {
    let mut v: Vec<String> = Vec::new();
    for label in labels {
        if !v.iter().any(|m| m == label) {
            v.push(label.to_string());
        }
    }
    v
}

/// A results file, parsed.
#[derive(Debug)]
pub enum Results {
    /// `smcd predict --json`, `predict.json`.
    Predict(PredictOutput),
    /// `smcd control --json`, `control.json`.
    Control(ControlOutput),
}

/// Read a results file; its `config.command` says which kind it is.
pub fn read_results(path: &Path) -> Result<Results> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let v: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("{} is not JSON", path.display()))?;
    if v["results"].as_array().is_none_or(|r| r.is_empty()) {
        bail!(
            "{}: no results (expected the JSON of smcd predict --json or smcd control --json)",
            path.display()
        );
    }
    match v["config"]["command"].as_str() {
        Some("predict") => Ok(Results::Predict(
            serde_json::from_value(v)
                .with_context(|| format!("{}: not a look-ahead result", path.display()))?,
        )),
        Some("control") => Ok(Results::Control(
            serde_json::from_value(v)
                .with_context(|| format!("{}: not a control result", path.display()))?,
        )),
        other => bail!(
            "{}: unknown results (config.command is {}, expected \"predict\" or \"control\")",
            path.display(),
            other.map_or("missing".to_string(), |c| format!("{c:?}"))
        ),
    }
}

/// Write `v` as pretty JSON to `path`.
pub fn write_json(path: &Path, v: &impl Serialize) -> Result<()> {
    std::fs::write(path, serde_json::to_string_pretty(v)? + "\n")
        .with_context(|| format!("writing {}", path.display()))
}

// ---- `smcd drone run` (appendix B) and `smcd interpret` (appendix A.5) ----

/// One cell of the drone look-ahead grid in `drone.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DroneLookaheadRow {
    /// Method label (`M+S`, …).
    pub method: String,
    /// `"known"` (held-out trajectories of training operators) or `"unknown"`.
    pub operators: OperatorGroup,
    /// Burn-in ratio of each trajectory's length.
    pub burn_in_ratio: f64,
    /// Prediction-horizon ratio.
    pub horizon_ratio: f64,
    /// Mean over trajectories of the command RMSE (stick units).
    pub rmse: f64,
    /// Its population standard deviation over trajectories.
    pub rmse_std: f64,
    /// Trajectories in the group.
    pub n_trajectories: usize,
}

/// One label of the masks' interpretation in `drone.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DroneInterpretRow {
    /// `strategy`, `skill`, `success` or `phase`.
    pub label: Label,
    /// Accuracy of the vote of the nearest masks.
    pub accuracy: f64,
    /// The majority class rate among the group's test trajectories.
    pub chance: f64,
    /// The same vote on the standardised states at the end of burn-in.
    pub state_baseline: f64,
    /// `"known"` or `"unknown"` operators.
    pub operators: OperatorGroup,
    /// Burn-in ratio.
    pub burn_in_ratio: f64,
    /// The same vote on the mean standardised burn-in state.
    pub mean_state_baseline: f64,
    /// Mean share of the nearest masks that carry the true label.
    pub confidence: f64,
    /// Test trajectories.
    pub n_trajectories: usize,
    /// Classes of the label.
    pub n_classes: usize,
}

/// Everything that produced a drone study.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DroneRecord {
    /// `"drone run"`.
    pub command: String,
    /// smcd's version.
    pub version: String,
    /// `--seed`, added to every seed of the study (those in `study` include it).
    pub seed: u64,
    /// `"default"`, `"paper"`, `"tiny"` or the `--config` file.
    pub profile: String,
    /// The study's settings (data, networks, candidates, grid, interpretation).
    pub study: DroneStudyConfig,
    /// The adaptation settings chosen on the known operators' held-out landings.
    pub adaptation: AdaptationConfig,
    /// The two networks.
    pub models: ModelsRecord,
}

impl ConfigRecord for DroneRecord {
    fn seed(&self) -> u64 {
        self.seed
    }
    fn control_task(&self) -> Option<(f64, f64)> {
        None
    }
}

/// Wall times of the drone study's stages, in seconds (0 for a cached stage's loading).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct DroneTimings {
    /// Data (generation or loading).
    pub data_s: f64,
    /// M and R training (or loading).
    pub models_s: f64,
    /// Choosing the adaptation settings.
    pub selection_s: f64,
    /// The per-operator fine-tuning diagnostic.
    pub operator_fit_s: f64,
    /// The look-ahead grid.
    pub lookahead_s: f64,
    /// What the masks know.
    pub interpret_s: f64,
    /// Files and figures.
    pub outputs_s: f64,
    /// Everything.
    pub total_s: f64,
}

/// `drone.json`: `{"lookahead": [...], "interpret": [...], "config": {...}}` and what
/// else the study measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DroneOutput {
    /// The look-ahead cells: methods in order, known before unknown, burn-in, horizon.
    pub lookahead: Vec<DroneLookaheadRow>,
    /// The interpretation rows: burn-in, group (known first), label.
    pub interpret: Vec<DroneInterpretRow>,
    /// Everything that produced them.
    #[serde(serialize_with = "as_json_value")]
    pub config: DroneRecord,
    /// Every candidate's score in the selection.
    pub selection: Selection,
    /// What training M and R did.
    pub training: TrainingReport,
    /// The per-operator fine-tuning diagnostic (how much there is to adapt to).
    pub operator_fit: OperatorFitReport,
    /// Landings and their outcomes per split.
    pub data: DroneDataSummary,
    /// Worker threads.
    pub threads: usize,
    /// Stage times.
    pub timings: DroneTimings,
}

/// Sizes and success rates of a drone dataset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DroneDataSummary {
    /// Landings.
    pub n_trajectories: usize,
    /// Control steps over all landings.
    pub n_steps: usize,
    /// Per split (`train`, `known_heldout`, `unknown`): `[landings, successes]`.
    pub splits: std::collections::BTreeMap<String, [usize; 2]>,
}

impl DroneOutput {
    /// Method labels in their order.
    pub fn methods(&self) -> Vec<String> {
        labels_in_order(self.lookahead.iter().map(|r| r.method.as_str()))
    }

    /// The cell of `(method, operators, burn-in ratio, horizon ratio)`.
    pub fn cell(
        &self,
        method: &str,
        operators: OperatorGroup,
        burn_in_ratio: f64,
        horizon_ratio: f64,
    ) -> Option<&DroneLookaheadRow> {
        self.lookahead.iter().find(|r| {
            r.method == method
                && r.operators == operators
                && r.burn_in_ratio == burn_in_ratio
                && r.horizon_ratio == horizon_ratio
        })
    }

    /// Sorted distinct burn-in and horizon ratios of the grid.
    pub fn axes(&self) -> (Vec<f64>, Vec<f64>) {
        let sorted = |mut v: Vec<f64>| {
            v.sort_by(f64::total_cmp);
            v.dedup();
            v
        };
        (
            sorted(self.lookahead.iter().map(|r| r.burn_in_ratio).collect()),
            sorted(self.lookahead.iter().map(|r| r.horizon_ratio).collect()),
        )
    }

    /// Mean RMSE of a method over a group's cells.
    pub fn mean_rmse(&self, method: &str, operators: OperatorGroup) -> Option<f64> {
        let v: Vec<f64> = self
            .lookahead
            .iter()
            .filter(|r| r.method == method && r.operators == operators)
            .map(|r| r.rmse)
            .collect();
        (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
    }

    /// The group's methods ordered by mean RMSE, best first.
    pub fn ranking(&self, operators: OperatorGroup) -> Vec<(String, f64)> {
        let mut v: Vec<(String, f64)> = self
            .methods()
            .into_iter()
            .filter_map(|m| self.mean_rmse(&m, operators).map(|r| (m, r)))
            .collect();
        v.sort_by(|a, b| a.1.total_cmp(&b.1));
        v
    }

    /// Sorted distinct burn-in ratios of the interpretation.
    pub fn interpret_ratios(&self) -> Vec<f64> {
        let mut v: Vec<f64> = self.interpret.iter().map(|r| r.burn_in_ratio).collect();
        v.sort_by(f64::total_cmp);
        v.dedup();
        v
    }

    /// The interpretation row of `(label, operators, burn-in ratio)`.
    pub fn interpret_row(
        &self,
        label: Label,
        operators: OperatorGroup,
        burn_in_ratio: f64,
    ) -> Option<&DroneInterpretRow> {
        self.interpret.iter().find(|r| {
            r.label == label && r.operators == operators && r.burn_in_ratio == burn_in_ratio
        })
    }
}

impl DroneOutput {
    /// The rows of a look-ahead grid and an interpretation.
    pub fn rows(
        look: &DroneLookaheadResult,
        interp: &InterpretResult,
    ) -> (Vec<DroneLookaheadRow>, Vec<DroneInterpretRow>) {
        (
            look.cells
                .iter()
                .map(|c| DroneLookaheadRow {
                    method: c.method.clone(),
                    operators: c.operators,
                    burn_in_ratio: c.burn_in_ratio,
                    horizon_ratio: c.horizon_ratio,
                    rmse: c.rmse,
                    rmse_std: c.rmse_std,
                    n_trajectories: c.n_trajectories,
                })
                .collect(),
            interp
                .rows
                .iter()
                .map(|r| DroneInterpretRow {
                    label: r.label,
                    accuracy: r.accuracy,
                    chance: r.chance,
                    state_baseline: r.state_baseline,
                    operators: r.operators,
                    burn_in_ratio: r.burn_in_ratio,
                    mean_state_baseline: r.mean_state_baseline,
                    confidence: r.confidence,
                    n_trajectories: r.n_trajectories,
                    n_classes: r.n_classes,
                })
                .collect(),
        )
    }
}

/// One (latent width, k) cell in `interpret.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LinkMaskJsonRow {
    /// Latent width (mask dimension).
    pub latent: usize,
    /// `k`.
    pub k: usize,
    /// Fraction of held-out arms whose nearest arm in link-length space is among their
    /// `k` nearest in mask space.
    pub accuracy: f64,
    /// A random ranking's accuracy, `k / (n_arms - 1)`.
    pub chance: f64,
}

/// Everything that produced `interpret.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InterpretRecord {
    /// `"interpret"`.
    pub command: String,
    /// smcd's version.
    pub version: String,
    /// `--seed`, added to every seed of the study (those in `study` include it).
    pub seed: u64,
    /// `"default"`, `"paper"` or `"tiny"`.
    pub profile: String,
    /// The study's settings.
    pub study: LinkMaskConfig,
}

impl ConfigRecord for InterpretRecord {
    fn seed(&self) -> u64 {
        self.seed
    }
    fn control_task(&self) -> Option<(f64, f64)> {
        None
    }
}

/// `interpret.json`: `{"results": [...], "config": {...}}`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InterpretOutput {
    /// Rows by latent width (in the configured order), then `k`.
    pub results: Vec<LinkMaskJsonRow>,
    /// Everything that produced them.
    #[serde(serialize_with = "as_json_value")]
    pub config: InterpretRecord,
    /// Wall time of training each width's network (0 if cached), in seconds, by width.
    pub training_s: std::collections::BTreeMap<String, f64>,
    /// Wall time of the whole command, in seconds.
    pub total_s: f64,
}

impl InterpretOutput {
    /// The latent widths in their order.
    pub fn latents(&self) -> Vec<usize> {
        let mut v: Vec<usize> = Vec::new();
        for r in &self.results {
            if !v.contains(&r.latent) {
                v.push(r.latent);
            }
        }
        v
    }

    /// The rows of one width, in `k` order.
    pub fn series(&self, latent: usize) -> Vec<&LinkMaskJsonRow> {
        self.results.iter().filter(|r| r.latent == latent).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn control_output() -> ControlOutput {
        let experiment = ControlExperimentConfig::default();
        ControlOutput {
            results: vec![ControlRow {
                method: "M+SMCD".into(),
                step: 0,
                time_s: 0.0,
                mean_error_m: 1.5,
                std_error_m: 0.25,
            }],
            config: ControlRecord {
                command: "control".into(),
                version: version().into(),
                seed: 2,
                dt_s: experiment.control.dt_s,
                target_speed_rad_s: experiment.control.target_speed_rad_s,
                experiment,
                filter: FilterConfig::default(),
                predict_mode: PredictMode::Mmse,
                gd: GdConfig::default(),
                oracle_pf: OraclePfConfig::default(),
                models: ModelsRecord {
                    multitask: None,
                    reptile: None,
                    vrnn: None,
                },
            },
        }
    }

    #[test]
    fn outputs_read_back_and_a_missing_or_wrong_field_is_an_error() {
        let out = control_output();
        let text = serde_json::to_string_pretty(&out).unwrap();
        let back: ControlOutput = serde_json::from_str(&text).unwrap();
        assert_eq!(back, out);
        // The record is written with sorted keys and widened f32s, as before.
        let v: serde_json::Value = serde_json::from_str(&text).unwrap();
        let keys: Vec<&String> = v["config"].as_object().unwrap().keys().collect();
        let mut sorted = keys.clone();
        sorted.sort();
        assert_eq!(keys, sorted);
        assert!(text.contains("\"lr\": 0.0010000000474974513"), "{text}");

        let mut missing = v.clone();
        missing["config"]["experiment"]
            .as_object_mut()
            .unwrap()
            .remove("repetitions");
        let e = serde_json::from_value::<ControlOutput>(missing).unwrap_err();
        assert!(e.to_string().contains("missing field `repetitions`"), "{e}");
        let mut wrong = v;
        wrong["config"]["dt_s"] = serde_json::json!("fast");
        let e = serde_json::from_value::<ControlOutput>(wrong).unwrap_err();
        assert!(
            e.to_string().contains("invalid type: string \"fast\""),
            "{e}"
        );
    }

    #[test]
    fn results_files_are_told_apart_by_their_command() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.json");
        let mut v = serde_json::to_value(control_output()).unwrap();
        write_json(&path, &v).unwrap();
        assert!(matches!(read_results(&path).unwrap(), Results::Control(_)));
        v["config"]["command"] = serde_json::json!("predict");
        write_json(&path, &v).unwrap();
        let e = format!("{:#}", read_results(&path).unwrap_err());
        assert!(e.contains("not a look-ahead result"), "{e}");
        v["config"]["command"] = serde_json::json!("sweep");
        write_json(&path, &v).unwrap();
        let e = format!("{:#}", read_results(&path).unwrap_err());
        assert!(e.contains("config.command is \"sweep\""), "{e}");
    }
}
