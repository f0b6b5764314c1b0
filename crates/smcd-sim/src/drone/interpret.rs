//! What the masks know about the pilots (appendix B.3): each test trajectory's inferred
//! mask after a burn-in, and how well a vote of its nearest masks among the *other*
//! trajectories predicts its labels.
//!
//! ## The protocol
//! 1. For every trajectory of the dataset (training, known held-out and unknown), the
//!    SMCD filter on the multi-task network observes the first `b = ⌊r T⌋` steps (at
//!    least 1) of `(state, command)`; its MMSE mask then is the trajectory's mask at
//!    burn-in ratio `r` ([`burn_in_features`]). Beside it we keep two plain summaries of
//!    the same burn-in: the (standardised) state at its last step, and the mean
//!    (standardised) state over it.
//! 2. For each test trajectory (the known operators' held-out ones, and the unknown
//!    operators'), each label is predicted by a vote of the `k` (5) nearest masks in
//!    Euclidean distance among every other trajectory of the dataset, whose labels are
//!    known ([`crate::knn`]: ties to the lower index, vote ties to the nearer class).
//!    The labels: strategy (4 classes), skill class (novice / intermediate / expert),
//!    success, and the phase at the last burn-in step, each candidate trajectory
//!    contributing its own phase at its own burn-in of the same ratio.
//! 3. Beside the mask vote's accuracy: **chance**, the majority class rate among the
//!    group's test trajectories (the accuracy of the best constant guess; `1 / classes`
//!    would flatter every vote on the unbalanced labels), the same vote on the
//!    end-of-burn-in states and on the mean burn-in states (what the mask adds over the
//!    raw data), and the **confidence**, the mean share of the `k` neighbours that carry
//!    the true label (the paper's figure 9), overall and per class.
//!
//! The phase needs late burn-ins to be readable at all: on [`DatasetConfig::default`]'s
//! landings no trajectory has begun its descent at a quarter of its length, 4 % at half
//! and 38 % at three quarters. So the default ratios are 0.25, 0.5, 0.75 and 0.9.
//!
//! [`DatasetConfig::default`]: super::DatasetConfig

use std::sync::Arc;

use serde::{Deserialize, Serialize};
use smcd_core::{Error, FilterConfig, MaskedMlp, Result, SmcdFilter};

use super::behaviour::{DroneModels, InputScaling};
use super::dataset::{DroneDataset, TrajectoryInfo};
use super::labels::{Phase, SkillClass};
use super::lookahead::{OperatorGroup, group_indices, sorted_ratios, unit_seed};
use super::operator::Strategy;
use super::state::STATE_DIM;
use crate::knn::{self, Points};
use crate::methods::mix_seed;
use crate::protocol::{Progress, map_units};

/// A label of a trajectory that the masks may know.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Label {
    /// The operator's landing strategy.
    Strategy,
    /// The operator's skill class.
    Skill,
    /// Whether the landing succeeded.
    Success,
    /// The flight phase at the last burn-in step.
    Phase,
}

impl Label {
    /// Every label, in this order.
    pub const ALL: [Label; 4] = [Label::Strategy, Label::Skill, Label::Success, Label::Phase];

    /// The lowercase name, as serde writes it.
    pub fn name(self) -> &'static str {
        match self {
            Label::Strategy => "strategy",
            Label::Skill => "skill",
            Label::Success => "success",
            Label::Phase => "phase",
        }
    }

    /// Number of classes.
    pub fn n_classes(self) -> usize {
        match self {
            Label::Strategy => Strategy::ALL.len(),
            Label::Skill => SkillClass::ALL.len(),
            Label::Success => 2,
            Label::Phase => Phase::ALL.len(),
        }
    }

    /// The name of class `code`.
    ///
    /// # Panics
    /// If `code >= n_classes()`.
    pub fn class_name(self, code: u32) -> &'static str {
        let c = u8::try_from(code).ok();
        let name = match self {
            Label::Strategy => c.and_then(Strategy::from_code).map(Strategy::name),
            Label::Skill => c.and_then(SkillClass::from_code).map(SkillClass::name),
            Label::Success => match code {
                0 => Some("failure"),
                1 => Some("success"),
                _ => None,
            },
            Label::Phase => c.and_then(Phase::from_code).map(Phase::name),
        };
        name.unwrap_or_else(|| panic!("class {code} out of range for label {}", self.name()))
    }

    /// The class code of a trajectory with phase `phase` at the end of its burn-in.
    pub fn code(self, info: &TrajectoryInfo, phase: Phase) -> u32 {
        u32::from(match self {
            Label::Strategy => info.strategy.code(),
            Label::Skill => info.skill_class.code(),
            Label::Success => u8::from(info.success),
            Label::Phase => phase.code(),
        })
    }
}

/// Settings of the interpretability protocol.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InterpretConfig {
    /// Burn-in ratios in `(0, 1]` (sorted and deduplicated in the result).
    pub burn_in_ratios: Vec<f64>,
    /// Neighbours in a vote (paper: 5).
    pub k: usize,
    /// Whether every trajectory's filter starts from the same particles and draws the
    /// same random numbers (the filter's own seed), so that masks differ by what the
    /// trajectories show and not by the filters' luck; otherwise each trajectory's seed
    /// is the filter's mixed with one derived from `seed` and its index.
    pub shared_filter_seed: bool,
    /// Seed of the trajectories' filters when they are not shared.
    pub seed: u64,
}

impl Default for InterpretConfig {
    /// Burn-in 0.25, 0.5, 0.75, 0.9 (module docs), 5 neighbours.
    fn default() -> Self {
        InterpretConfig {
            burn_in_ratios: vec![0.25, 0.5, 0.75, 0.9],
            k: 5,
            shared_filter_seed: true,
            seed: 2,
        }
    }
}

impl InterpretConfig {
    /// The same settings for the paper profile.
    pub fn paper() -> Self {
        Self::default()
    }

    /// `Ok` if usable, else an [`Error::InvalidArgument`] naming the setting.
    pub fn validate(&self) -> Result<()> {
        let b = &self.burn_in_ratios;
        if b.is_empty() || !b.iter().all(|r| *r > 0.0 && *r <= 1.0) {
            return Err(Error::InvalidArgument {
                name: "interpret.burn_in_ratios",
                reason: format!("needs at least one entry, each in (0, 1], got {b:?}"),
            });
        }
        if self.k == 0 {
            return Err(Error::InvalidArgument {
                name: "interpret.k",
                reason: "must be at least 1".into(),
            });
        }
        Ok(())
    }
}

/// Burn-in steps for interpretation: `⌊ratio · len⌋`, at least 1 and at most `len`.
pub fn interpret_burn_in_steps(ratio: f64, len: usize) -> usize {
    ((ratio * len as f64).floor() as usize).clamp(1, len)
}

/// One trajectory after one burn-in.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BurnInFeatures {
    /// Steps observed.
    pub burn_in_steps: usize,
    /// The filter's MMSE mask after them.
    pub mask: Vec<f32>,
    /// The standardised state at the last of them.
    pub last_state: Vec<f32>,
    /// The standardised state averaged over them.
    pub mean_state: Vec<f32>,
    /// The phase at the last of them.
    pub phase: Phase,
}

/// Every trajectory's features at every burn-in ratio.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MaskFeatures {
    /// The ratios, sorted.
    pub burn_in_ratios: Vec<f64>,
    /// Mask dimension.
    pub mask_dim: usize,
    /// `features[r][i]`: trajectory `i` (dataset order) at ratio `r`.
    pub features: Vec<Vec<BurnInFeatures>>,
}

/// Step 1 of the protocol (module docs): filter every trajectory of `data` with `model`
/// (on states scaled by `scaling`) and keep its features at each burn-in ratio.
/// `progress` counts trajectories.
///
/// # Errors
/// A bad configuration or filter, or a scaling that does not fit the model.
pub fn burn_in_features(
    model: &Arc<MaskedMlp>,
    scaling: &InputScaling,
    filter: &FilterConfig,
    data: &DroneDataset,
    config: &InterpretConfig,
    progress: Progress<'_>,
) -> Result<MaskFeatures> {
    config.validate()?;
    if scaling.dim() != model.n_in() || model.n_in() != STATE_DIM {
        return Err(Error::ShapeMismatch {
            what: "input scaling width (model n_in, the state width)".into(),
            expected: STATE_DIM.to_string(),
            got: format!("scaling {}, model {}", scaling.dim(), model.n_in()),
        });
    }
    // Fails here, before any work, on bad filter settings.
    SmcdFilter::new(Arc::clone(model), filter.clone())?;
    let ratios = sorted_ratios(&config.burn_in_ratios);
    let per_trajectory = map_units(data.trajectories().len(), progress, |i| {
        let t = data.trajectory(i);
        let seed = if config.shared_filter_seed {
            filter.seed
        } else {
            mix_seed(filter.seed, unit_seed(config.seed, i))
        };
        let cfg = FilterConfig {
            seed,
            ..filter.clone()
        };
        let mut f = SmcdFilter::new(Arc::clone(model), cfg)?;
        let mut x = [0.0f32; STATE_DIM];
        let mut sum = [0.0f64; STATE_DIM];
        let mut seen = 0;
        let mut out = Vec::with_capacity(ratios.len());
        for &r in &ratios {
            let b = interpret_burn_in_steps(r, t.len());
            while seen < b {
                scaling.apply_into(t.state(seen), &mut x);
                f.step(&x, t.command(seen))?;
                for (s, &v) in sum.iter_mut().zip(&x) {
                    *s += f64::from(v);
                }
                seen += 1;
            }
            out.push(BurnInFeatures {
                burn_in_steps: b,
                mask: f.mmse_mask().to_vec(),
                last_state: x.to_vec(),
                mean_state: sum.iter().map(|&s| (s / b as f64) as f32).collect(),
                phase: t.phase[b - 1],
            });
        }
        Ok(out)
    })?;
    let mut features = vec![Vec::with_capacity(per_trajectory.len()); ratios.len()];
    for traj in per_trajectory {
        for (r, f) in traj.into_iter().enumerate() {
            features[r].push(f);
        }
    }
    Ok(MaskFeatures {
        burn_in_ratios: ratios,
        mask_dim: model.mask_dim(),
        features,
    })
}

/// One class of a label in one row.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClassAccuracy {
    /// The class's name.
    pub class: String,
    /// Test trajectories of this class.
    pub n_trajectories: usize,
    /// Mask vote's accuracy on them (recall).
    pub accuracy: f64,
    /// Mean share of their `k` nearest masks that carry this class.
    pub confidence: f64,
    /// End-of-burn-in state vote's accuracy on them.
    pub state_baseline: f64,
}

/// One label, operator group and burn-in ratio.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InterpretRow {
    /// The label.
    pub label: Label,
    /// Known (held-out trajectories) or unknown operators.
    pub operators: OperatorGroup,
    /// Burn-in ratio.
    pub burn_in_ratio: f64,
    /// Accuracy of the vote of the `k` nearest masks.
    pub accuracy: f64,
    /// The majority class rate among the group's test trajectories.
    pub chance: f64,
    /// Accuracy of the same vote on the standardised states at the end of burn-in.
    pub state_baseline: f64,
    /// Accuracy of the same vote on the standardised mean burn-in states.
    pub mean_state_baseline: f64,
    /// Mean share of the `k` nearest masks that carry the true label.
    pub confidence: f64,
    /// Test trajectories in the group.
    pub n_trajectories: usize,
    /// Classes of the label (`1 / n_classes` is the uniform guess).
    pub n_classes: usize,
    /// Per class present among the test trajectories, in code order.
    pub per_class: Vec<ClassAccuracy>,
}

/// The interpretability result: rows by burn-in ratio, then group (known first), then
/// label in [`Label::ALL`] order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InterpretResult {
    /// The configuration (ratios sorted and deduplicated).
    pub config: InterpretConfig,
    /// Mask dimension.
    pub mask_dim: usize,
    /// The rows.
    pub rows: Vec<InterpretRow>,
}

impl InterpretResult {
    /// The row of `(label, operators, burn-in ratio)`.
    pub fn row(
        &self,
        label: Label,
        operators: OperatorGroup,
        burn_in_ratio: f64,
    ) -> Option<&InterpretRow> {
        self.rows.iter().find(|r| {
            r.label == label && r.operators == operators && r.burn_in_ratio == burn_in_ratio
        })
    }
}

/// `rows(features)` as an `n × dim` `f64` array.
fn stack(n: usize, dim: usize, row: impl Fn(usize) -> Vec<f32>) -> Vec<f64> {
    let mut v = Vec::with_capacity(n * dim);
    for i in 0..n {
        v.extend(row(i).iter().map(|&x| f64::from(x)));
    }
    v
}

/// Steps 2 and 3 of the protocol (module docs) on features from [`burn_in_features`] of
/// the same `data`, with votes of `config.k` neighbours (the result reports the
/// features' burn-in ratios).
///
/// # Errors
/// Features of another dataset, `k == 0`, or a dataset without known held-out or unknown
/// trajectories.
pub fn interpret_features(
    features: &MaskFeatures,
    data: &DroneDataset,
    config: &InterpretConfig,
) -> Result<InterpretResult> {
    let n = data.trajectories().len();
    if features.features.iter().any(|f| f.len() != n) {
        return Err(Error::ShapeMismatch {
            what: "trajectories in the features (dataset trajectories)".into(),
            expected: n.to_string(),
            got: format!(
                "{:?}",
                features.features.iter().map(Vec::len).collect::<Vec<_>>()
            ),
        });
    }
    config.validate()?;
    let k = config.k;
    let config = InterpretConfig {
        burn_in_ratios: features.burn_in_ratios.clone(),
        ..config.clone()
    };
    let groups = group_indices(data)?;
    let everyone: Vec<usize> = (0..n).collect();
    let infos = data.trajectories();
    let mut rows = Vec::new();
    for (r, &ratio) in features.burn_in_ratios.iter().enumerate() {
        let f = &features.features[r];
        let masks = stack(n, features.mask_dim, |i| f[i].mask.clone());
        let last = stack(n, STATE_DIM, |i| f[i].last_state.clone());
        let mean = stack(n, STATE_DIM, |i| f[i].mean_state.clone());
        let spaces = [
            Points::new(&masks, features.mask_dim)?,
            Points::new(&last, STATE_DIM)?,
            Points::new(&mean, STATE_DIM)?,
        ];
        for (group, queries) in &groups {
            let near: Vec<Vec<Vec<usize>>> = spaces
                .iter()
                .map(|p| knn::nearest_all(p, queries, &everyone, k))
                .collect::<Result<_>>()?;
            for label in Label::ALL {
                let labels: Vec<u32> = (0..n).map(|i| label.code(&infos[i], f[i].phase)).collect();
                rows.push(label_row(label, *group, ratio, queries, &labels, &near)?);
            }
        }
    }
    Ok(InterpretResult {
        config,
        mask_dim: features.mask_dim,
        rows,
    })
}

/// One row from the neighbour lists of the three spaces (mask, last state, mean state).
fn label_row(
    label: Label,
    operators: OperatorGroup,
    burn_in_ratio: f64,
    queries: &[usize],
    labels: &[u32],
    near: &[Vec<Vec<usize>>],
) -> Result<InterpretRow> {
    let n_classes = label.n_classes();
    // Per class: [count, mask hits, state hits, mean-state hits], confidence sum.
    let mut hits = vec![[0usize; 4]; n_classes];
    let mut conf = vec![0.0f64; n_classes];
    for (q, &i) in queries.iter().enumerate() {
        let truth = labels[i] as usize;
        hits[truth][0] += 1;
        for s in 0..3 {
            if knn::vote(labels, &near[s][q])? as usize == truth {
                hits[truth][s + 1] += 1;
            }
        }
        let nb = &near[0][q];
        conf[truth] +=
            nb.iter().filter(|&&j| labels[j] as usize == truth).count() as f64 / nb.len() as f64;
    }
    let n = queries.len() as f64;
    let total = |s: usize| hits.iter().map(|h| h[s]).sum::<usize>() as f64 / n;
    let per_class = (0..n_classes)
        .filter(|&c| hits[c][0] > 0)
        .map(|c| {
            let m = hits[c][0] as f64;
            ClassAccuracy {
                class: label.class_name(c as u32).to_string(),
                n_trajectories: hits[c][0],
                accuracy: hits[c][1] as f64 / m,
                confidence: conf[c] / m,
                state_baseline: hits[c][2] as f64 / m,
            }
        })
        .collect();
    Ok(InterpretRow {
        label,
        operators,
        burn_in_ratio,
        accuracy: total(1),
        chance: hits.iter().map(|h| h[0]).max().unwrap_or(0) as f64 / n,
        state_baseline: total(2),
        mean_state_baseline: total(3),
        confidence: conf.iter().sum::<f64>() / n,
        n_trajectories: queries.len(),
        n_classes,
        per_class,
    })
}

/// The whole protocol (module docs) with the multi-task network of `models` and SMCD
/// settings `filter`. `progress` counts trajectories filtered.
///
/// # Errors
/// As [`burn_in_features`] and [`interpret_features`].
pub fn drone_interpret(
    models: &DroneModels,
    filter: &FilterConfig,
    data: &DroneDataset,
    config: &InterpretConfig,
    progress: Progress<'_>,
) -> Result<InterpretResult> {
    // Fails before any filtering on a dataset without test trajectories.
    group_indices(data)?;
    let features = burn_in_features(
        &models.multitask,
        &models.scaling,
        filter,
        data,
        config,
        progress,
    )?;
    interpret_features(&features, data, config)
}
