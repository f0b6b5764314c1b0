//! The crippled-leg experiment of appendix C: each planner (CEM, MPPI, random shooting)
//! drives the quadruped through the learned dynamics model while an adapter (None, SMCD,
//! GD) updates that model online, on the intact robot and with one leg crippled.
//!
//! At every control step of an episode the planner plans with the adapter's current
//! network ([`Adapter::model_view`]: SMCD's MMSE mask, GD's updated copy, None's eval
//! mode), the first action is applied, and the adapter observes the transition
//! `([obs, action], next_obs − obs)` in raw units (the model standardises it). The action
//! observed is the one commanded: on a crippled leg the robot ignores two of its values,
//! which is what adaptation has to learn.
//!
//! Episode `e` of every cell starts from the same reset (seed `seed + e`), cripples the
//! same leg ([`crippled_leg`]) and draws the planner's random numbers from the same
//! stream, so the cells are compared on common random numbers. The episodes of all cells
//! run in parallel (the `parallel` feature); every number is the same for any thread count.
//!
//! [`tune_on_holdout`] chooses SMCD's observation noise and flip probability and GD's
//! learning rate on held-out intact transitions, before and apart from any crippled
//! episode.

use std::fmt;
use std::str::FromStr;
use std::sync::Arc;
use std::time::Instant;

use serde::{Deserialize, Serialize};
use smcd_core::plan::{
    ActionBounds, ModelRollout, PackedWeights, PlanScratch, Planner, Precision, RolloutScratch,
};
use smcd_core::{Adapter, Error, FilterConfig, GdConfig, MaskedMlp, PredictMode, Result, SigmaObs};

use super::body::{Geom, N_GEOMS};
use super::data::AntDataset;
use super::dynamics::MODEL_IN;
use super::env::{AntConfig, AntEnv};
use super::mpc::{PlannerKind, forward_delta_reward};
use super::observation::{COM_X, OBS_DIM, POSITION};
use super::{ACTION_DIM, CONTROL_DT_S, Leg, tag};
use crate::methods::{Adaptation, AdaptationConfig, LearnedAdapter};
use crate::protocol::{Progress, map_units, mean_std, median};

/// Whether the robot has all its legs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Setting {
    /// Every leg works (the training distribution).
    Intact,
    /// One leg, drawn per episode, has its two commands zeroed.
    Crippled,
}

impl Setting {
    /// Both, intact first.
    pub const ALL: [Setting; 2] = [Setting::Intact, Setting::Crippled];

    /// `intact` or `crippled`.
    pub fn name(self) -> &'static str {
        match self {
            Setting::Intact => "intact",
            Setting::Crippled => "crippled",
        }
    }
}

impl FromStr for Setting {
    type Err = Error;
    /// `intact` or `crippled`.
    fn from_str(s: &str) -> Result<Self> {
        Setting::ALL
            .into_iter()
            .find(|v| v.name() == s)
            .ok_or_else(|| Error::InvalidArgument {
                name: "setting",
                reason: format!("expected \"intact\" or \"crippled\", got {s:?}"),
            })
    }
}

impl fmt::Display for Setting {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// The adaptations in the order the experiment reports them: None, SMCD, GD.
pub const ADAPTATIONS: [Adaptation; 3] = [Adaptation::None, Adaptation::Smcd, Adaptation::Gd];
/// The planners of the experiment.
pub const PLANNERS: [PlannerKind; 3] = [PlannerKind::Cem, PlannerKind::Mppi, PlannerKind::Rs];

/// The adapters' settings before [`tune_on_holdout`] chooses SMCD's σ and flip probability
/// and GD's learning rate (`smcd ant run` does unless given `--fixed`): 1000 particles
/// (with 100 the posterior sits on a few masks, each worse than eval mode), σ = 2 and flip
/// probability 0.001 (the choice on the embedded default's held-out intact episodes,
/// docs/quadruped.md), the MMSE mask; GD: Adam at 1e-3, one step per observation over the
/// last 16.
pub fn default_adaptation() -> AdaptationConfig {
    AdaptationConfig {
        filter: FilterConfig {
            n_particles: 1000,
            sigma_obs: SigmaObs::Scalar(2.0),
            flip_prob: 0.001,
            ..FilterConfig::default()
        },
        predict_mode: PredictMode::Mmse,
        gd: GdConfig::default(),
        ..AdaptationConfig::default()
    }
}

/// Settings of the experiment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExperimentConfig {
    /// The planners (each of CEM, MPPI, RS at most once; not `random`).
    pub planners: Vec<PlannerKind>,
    /// The adaptations.
    pub adaptations: Vec<Adaptation>,
    /// The settings.
    pub settings: Vec<Setting>,
    /// Episodes per cell (K).
    pub episodes: usize,
    /// Control steps per episode (T).
    pub steps: usize,
    /// Planning horizon (steps).
    pub horizon: usize,
    /// Seed of the resets, the crippled legs, the planners and the filters.
    pub seed: u64,
    /// SMCD's filter and GD's settings (the filter's seed is mixed with each episode's).
    pub adaptation: AdaptationConfig,
    /// Arithmetic of the planner's rollouts (under `bf16`, None's and SMCD's weights are
    /// packed once per episode, GD's updated copy at every control step).
    #[serde(default)]
    pub precision: Precision,
    /// The legs the crippled setting draws from, uniformly per episode (default all four;
    /// `[Leg::BackRight]` tests only the leg a multi-task collection holds out).
    #[serde(default = "all_legs")]
    pub crippled_legs: Vec<Leg>,
}

fn all_legs() -> Vec<Leg> {
    Leg::ALL.to_vec()
}

impl Default for ExperimentConfig {
    /// The embedded default: the 18 cells, 6 episodes of 100 steps each, horizon 10 (at
    /// horizon 30 the default model's compounding error made CEM plan worse than at 10).
    fn default() -> Self {
        ExperimentConfig {
            planners: PLANNERS.to_vec(),
            adaptations: ADAPTATIONS.to_vec(),
            settings: Setting::ALL.to_vec(),
            episodes: 6,
            steps: 100,
            horizon: 10,
            seed: 0,
            adaptation: default_adaptation(),
            precision: Precision::F32,
            crippled_legs: all_legs(),
        }
    }
}

impl ExperimentConfig {
    /// The appendix's scale: 110 episodes of 1000 steps per cell, horizon 30.
    pub fn paper() -> Self {
        ExperimentConfig {
            episodes: 110,
            steps: super::EPISODE_STEPS,
            horizon: 30,
            ..Default::default()
        }
    }

    /// Every cell, planner-major, then adaptation, then setting.
    pub fn cells(&self) -> Vec<Cell> {
        let mut cells = Vec::new();
        for &planner in &self.planners {
            for &adaptation in &self.adaptations {
                for &setting in &self.settings {
                    cells.push(Cell {
                        planner,
                        adaptation,
                        setting,
                    });
                }
            }
        }
        cells
    }

    /// Check the settings (what [`run_experiment`] checks first).
    pub fn validate(&self) -> Result<()> {
        let invalid = |name, reason: String| Err(Error::InvalidArgument { name, reason });
        if self.episodes == 0 || self.steps == 0 || self.horizon == 0 {
            return invalid(
                "episodes",
                format!(
                    "episodes, steps and horizon must be at least 1, got {}, {} and {}",
                    self.episodes, self.steps, self.horizon
                ),
            );
        }
        if self.planners.is_empty() || self.adaptations.is_empty() || self.settings.is_empty() {
            return invalid(
                "cells",
                "needs at least one planner, adaptation and setting".into(),
            );
        }
        if self.crippled_legs.is_empty()
            || (1..self.crippled_legs.len())
                .any(|i| self.crippled_legs[..i].contains(&self.crippled_legs[i]))
        {
            return invalid(
                "crippled_legs",
                format!(
                    "needs one or more distinct legs, got {:?}",
                    self.crippled_legs
                        .iter()
                        .map(|l| l.index())
                        .collect::<Vec<_>>()
                ),
            );
        }
        if self.planners.contains(&PlannerKind::Random) {
            return invalid(
                "planners",
                "the random planner reads no model, so adaptation cannot change it; use cem, mppi or rs".into(),
            );
        }
        Ok(())
    }
}

/// One cell of the experiment.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Cell {
    /// Who plans.
    pub planner: PlannerKind,
    /// How the model adapts.
    pub adaptation: Adaptation,
    /// Intact or crippled.
    pub setting: Setting,
}

/// The leg crippled in episode `episode` of the crippled setting: uniform over `legs`
/// (not empty), from `seed`.
pub fn crippled_leg(seed: u64, episode: usize, legs: &[Leg]) -> Leg {
    let mut rng = tag::stream(seed, tag::CRIPPLE, episode as u64, 0);
    legs[rng.below(legs.len() as u64) as usize]
}

/// What one control step did, handed to an episode's observer.
#[derive(Debug, Clone, PartialEq)]
pub struct StepRecord {
    /// Control step, from 0.
    pub step: usize,
    /// The observation the planner planned from.
    pub observation: [f32; OBS_DIM],
    /// The action commanded (the planner's first action).
    pub action: [f32; ACTION_DIM],
    /// The commands the motors received (the crippled leg's zeroed).
    pub commands: [f32; ACTION_DIM],
    /// The observation after the step.
    pub next_observation: [f32; OBS_DIM],
    /// The step's reward.
    pub reward: f64,
    /// SMCD only: the effective sample size of the filter's step on this transition.
    pub ess: Option<f64>,
    /// SMCD only: the filter's accumulated log evidence after this transition.
    pub log_evidence: Option<f64>,
    /// The torso positions (world, m) the model predicted for the planner's whole
    /// solution, `horizon + 1` of them from the observation's.
    pub predicted_torso_m: Vec<[f32; 3]>,
    /// The robot's collision shapes with their world poses after the step.
    pub geoms: [Geom; N_GEOMS],
    /// Wall time of the planning call (ms).
    pub plan_ms: f64,
    /// Wall time of the adapter's update on this transition (ms).
    pub adapt_ms: f64,
}

/// One episode's outcome.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeOutcome {
    /// The crippled leg, if any.
    pub cripple: Option<Leg>,
    /// Each step's reward.
    pub rewards: Vec<f64>,
    /// Sum of the rewards.
    pub return_sum: f64,
    /// The torso's forward displacement over the episode divided by its duration (m/s).
    pub forward_speed_m_per_s: f64,
    /// Median wall time of a planning call (ms).
    pub plan_ms_median: f64,
    /// Median wall time of an adapter update (ms).
    pub adapt_ms_median: f64,
}

/// Run episode `episode` of `cell` with `model`, handing every step to `observer` when one
/// is given (recording costs one extra single-sequence rollout per step for the predicted
/// torso path).
pub fn run_episode(
    model: &Arc<MaskedMlp>,
    config: &ExperimentConfig,
    cell: Cell,
    episode: usize,
    mut observer: Option<&mut dyn FnMut(&StepRecord)>,
) -> Result<EpisodeOutcome> {
    config.validate()?;
    check_model(model)?;
    let method = cell
        .planner
        .method()
        .ok_or_else(|| Error::InvalidArgument {
            name: "planner",
            reason: "the random planner reads no model".into(),
        })?;
    let unit_seed = config.seed.wrapping_add(episode as u64);
    let cripple = match cell.setting {
        Setting::Intact => None,
        Setting::Crippled => Some(crippled_leg(config.seed, episode, &config.crippled_legs)),
    };
    let mut env = AntEnv::new(
        AntConfig {
            cripple,
            ..AntConfig::default()
        },
        unit_seed,
    )?;
    let mut adapter = LearnedAdapter::new(cell.adaptation, model, &config.adaptation, unit_seed)?;
    let fixed_weights = match (config.precision, cell.adaptation) {
        (Precision::Bf16, Adaptation::None | Adaptation::Smcd) => Some(PackedWeights::new(model)?),
        _ => None,
    };
    let bounds = ActionBounds::symmetric(ACTION_DIM, 1.0)?;
    let planner_seed = tag::stream(config.seed, tag::PLANNER, episode as u64, 0).next_u64();
    let mut planner = Planner::new(method, config.horizon, bounds, planner_seed)?;
    let mut scratch = PlanScratch::default();
    let mut rollout_scratch = RolloutScratch::default();
    let reward = forward_delta_reward();

    let mut obs = env.reset();
    let x0 = f64::from(obs[COM_X]);
    let mut rewards = Vec::with_capacity(config.steps);
    let (mut plan_ms, mut adapt_ms) = (
        Vec::with_capacity(config.steps),
        Vec::with_capacity(config.steps),
    );
    let mut states = vec![0.0f32; (config.horizon + 1) * OBS_DIM];
    let mut x = [0.0f32; MODEL_IN];
    let mut z = [0.0f32; OBS_DIM];
    for t in 0..config.steps {
        let start = Instant::now();
        let view = adapter
            .model_view()
            .expect("None, GD and SMCD (MMSE) adapters have a model view");
        let objective = ModelRollout::new(view.model, view.mask, &obs, &reward)?;
        let objective = match &fixed_weights {
            // None's and SMCD's weights are the trained model's at every step (SMCD
            // changes only the mask): packed once per episode.
            Some(packed) => objective.with_packed(packed)?,
            None => objective.with_precision(config.precision)?,
        };
        let action: [f32; ACTION_DIM] = {
            let a = planner.plan(&objective, &mut scratch)?;
            std::array::from_fn(|d| a[d])
        };
        let planned_ms = start.elapsed().as_secs_f64() * 1e3;
        let predicted_torso_m = if observer.is_some() {
            objective.predict_states_into(planner.solution(), &mut states, &mut rollout_scratch)?;
            states
                .chunks_exact(OBS_DIM)
                .map(|s| std::array::from_fn(|k| s[POSITION.start + k]))
                .collect()
        } else {
            Vec::new()
        };
        let commands = env.effective_commands(&action)?;
        let step = env.step(&action)?;
        x[..OBS_DIM].copy_from_slice(&obs);
        x[OBS_DIM..].copy_from_slice(&action);
        for ((zi, n), o) in z.iter_mut().zip(&step.observation).zip(&obs) {
            *zi = n - o;
        }
        let start = Instant::now();
        adapter.observe(&x, &z)?;
        let adapted_ms = start.elapsed().as_secs_f64() * 1e3;
        plan_ms.push(planned_ms);
        adapt_ms.push(adapted_ms);
        rewards.push(step.reward);
        if let Some(observer) = observer.as_deref_mut() {
            let (ess, log_evidence) = match adapter.smcd() {
                Some((filter, report)) => (report.map(|r| r.ess), Some(filter.log_evidence())),
                None => (None, None),
            };
            observer(&StepRecord {
                step: t,
                observation: obs,
                action,
                commands,
                next_observation: step.observation,
                reward: step.reward,
                ess,
                log_evidence,
                predicted_torso_m,
                geoms: env.geoms(),
                plan_ms: planned_ms,
                adapt_ms: adapted_ms,
            });
        }
        obs = step.observation;
    }
    let speed = (f64::from(obs[COM_X]) - x0) / (config.steps as f64 * CONTROL_DT_S);
    Ok(EpisodeOutcome {
        cripple,
        return_sum: rewards.iter().sum(),
        forward_speed_m_per_s: speed,
        rewards,
        plan_ms_median: median(&mut plan_ms),
        adapt_ms_median: median(&mut adapt_ms),
    })
}

fn check_model(model: &MaskedMlp) -> Result<()> {
    if model.n_in() != MODEL_IN || model.n_out() != OBS_DIM {
        return Err(Error::ShapeMismatch {
            what: "dynamics model widths [in, out]".into(),
            expected: format!("[{MODEL_IN}, {OBS_DIM}]"),
            got: format!("[{}, {}]", model.n_in(), model.n_out()),
        });
    }
    Ok(())
}

/// One cell's result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CellResult {
    /// `cem`, `mppi` or `rs`.
    pub planner: PlannerKind,
    /// `none`, `smcd` or `gd`.
    #[serde(rename = "adapt")]
    pub adaptation: Adaptation,
    /// `intact` or `crippled`.
    pub setting: Setting,
    /// Mean return over the episodes.
    pub return_mean: f64,
    /// Population standard deviation of the returns.
    pub return_std: f64,
    /// Mean forward speed over the episodes (m/s).
    pub speed_mean: f64,
    /// Episodes (K).
    pub episodes: usize,
    /// Steps per episode (T).
    pub steps: usize,
    /// Per step, the reward averaged over the episodes.
    pub reward_per_step: Vec<f64>,
    /// Each episode's return.
    pub returns: Vec<f64>,
    /// Each episode's crippled leg (`null` when intact).
    pub legs: Vec<Option<Leg>>,
    /// Median over the episodes of their median planning call (ms).
    pub plan_ms_median: f64,
    /// Median over the episodes of their median adapter update (ms).
    pub adapt_ms_median: f64,
}

/// The experiment's results, one per cell in [`ExperimentConfig::cells`] order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExperimentResult {
    /// Every cell.
    pub results: Vec<CellResult>,
    /// The settings.
    pub config: ExperimentConfig,
}

impl ExperimentResult {
    /// The result of one cell, if it ran.
    pub fn cell(
        &self,
        planner: PlannerKind,
        adaptation: Adaptation,
        setting: Setting,
    ) -> Option<&CellResult> {
        self.results
            .iter()
            .find(|r| r.planner == planner && r.adaptation == adaptation && r.setting == setting)
    }
}

/// Run every cell's episodes (in parallel with the `parallel` feature), calling
/// `progress(done, total)` after each episode.
pub fn run_experiment(
    model: &Arc<MaskedMlp>,
    config: &ExperimentConfig,
    progress: Progress<'_>,
) -> Result<ExperimentResult> {
    config.validate()?;
    check_model(model)?;
    let cells = config.cells();
    let k = config.episodes;
    let outcomes = map_units(cells.len() * k, progress, |u| {
        run_episode(model, config, cells[u / k], u % k, None)
    })?;
    let results = cells
        .iter()
        .zip(outcomes.chunks_exact(k))
        .map(|(cell, eps)| {
            let returns: Vec<f64> = eps.iter().map(|e| e.return_sum).collect();
            let (return_mean, return_std) = mean_std(returns.iter().copied());
            let speed_mean = eps.iter().map(|e| e.forward_speed_m_per_s).sum::<f64>() / k as f64;
            let reward_per_step = (0..config.steps)
                .map(|t| eps.iter().map(|e| e.rewards[t]).sum::<f64>() / k as f64)
                .collect();
            let mut plan: Vec<f64> = eps.iter().map(|e| e.plan_ms_median).collect();
            let mut adapt: Vec<f64> = eps.iter().map(|e| e.adapt_ms_median).collect();
            CellResult {
                planner: cell.planner,
                adaptation: cell.adaptation,
                setting: cell.setting,
                return_mean,
                return_std,
                speed_mean,
                episodes: k,
                steps: config.steps,
                reward_per_step,
                returns,
                legs: eps.iter().map(|e| e.cripple).collect(),
                plan_ms_median: median(&mut plan),
                adapt_ms_median: median(&mut adapt),
            }
        })
        .collect();
    Ok(ExperimentResult {
        results,
        config: config.clone(),
    })
}

/// One candidate setting scored by [`tune_on_holdout`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TuneRow {
    /// `smcd` or `gd` (or `none`, the reference).
    pub adaptation: Adaptation,
    /// SMCD: observation noise σ (standardised target units).
    pub sigma_obs: Option<f64>,
    /// SMCD: flip probability.
    pub flip_prob: Option<f64>,
    /// GD: learning rate.
    pub lr: Option<f32>,
    /// Mean squared one-step prediction error, predicted before the transition is
    /// observed, in standardised target units.
    pub mse_standardized: f64,
    /// SMCD: the filter's log evidence divided by the transitions.
    pub log_evidence_per_step: Option<f64>,
}

/// What [`tune_on_holdout`] tried and chose.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TuneReport {
    /// Held-out episodes used.
    pub episodes: usize,
    /// Transitions used (per candidate).
    pub transitions: usize,
    /// Every candidate, the reference (None) first.
    pub rows: Vec<TuneRow>,
    /// `base` with SMCD's σ and flip probability and GD's learning rate set to the
    /// candidates of least error.
    pub chosen: AdaptationConfig,
}

/// SMCD's observation noise σ and flip probability, and GD's learning rate, chosen on
/// held-out intact data: on the last `episodes` episodes of `data` in its base setting
/// (`env.cripple`, so a multi-task collection's intact episodes; the hold-out of
/// [`train_dynamics`](super::train_dynamics) when `data` is the training collection and
/// they lie in its last tenth),
/// each candidate adapter is run along each episode in order, predicting every transition's
/// delta before observing it. Both adapters' settings are those of least one-step mean
/// squared error (standardised target units) of the prediction the planner uses (SMCD's
/// MMSE mask, GD's updated copy). SMCD's log evidence per transition is reported too but
/// not used: it picks a σ near the model's residual (0.5 on the default model), whose
/// posterior follows single masks that explained the last transitions and plans worse
/// than no adaptation (docs/quadruped.md); the error criterion picks the flattest
/// posterior of the grid (σ 2), which costs nothing on the intact robot. The particles,
/// GD's steps and window are `base`'s. `progress(done, total)` follows the candidates.
pub fn tune_on_holdout(
    model: &Arc<MaskedMlp>,
    data: &AntDataset,
    episodes: usize,
    base: &AdaptationConfig,
    progress: Progress<'_>,
) -> Result<TuneReport> {
    check_model(model)?;
    // The base setting's episodes: all of them, or a multi-task collection's intact ones.
    let base_setting: Vec<u32> = (0..data.config().episodes)
        .filter(|&e| data.config().in_base_setting(e))
        .map(|e| e as u32)
        .collect();
    let n_ep = base_setting.len();
    if episodes == 0 || episodes > n_ep {
        return Err(Error::InvalidArgument {
            name: "episodes",
            reason: format!(
                "must lie in 1..={n_ep} (the data's episodes in its base setting), got {episodes}"
            ),
        });
    }
    let held = &base_setting[n_ep - episodes..];
    let rows: Vec<usize> = (0..data.len())
        .filter(|&i| held.binary_search(&data.episodes()[i]).is_ok())
        .collect();
    let out_std: Vec<f64> = match model.standardization() {
        Some(st) => st.out_std().iter().map(|&s| f64::from(s)).collect(),
        None => vec![1.0; OBS_DIM],
    };
    let mut candidates: Vec<(Adaptation, AdaptationConfig, TuneRow)> = Vec::new();
    let row = |adaptation, sigma_obs, flip_prob, lr| TuneRow {
        adaptation,
        sigma_obs,
        flip_prob,
        lr,
        mse_standardized: f64::NAN,
        log_evidence_per_step: None,
    };
    candidates.push((
        Adaptation::None,
        base.clone(),
        row(Adaptation::None, None, None, None),
    ));
    for sigma in TUNE_SIGMAS {
        for q in TUNE_FLIPS {
            let mut c = base.clone();
            c.filter.sigma_obs = SigmaObs::Scalar(sigma);
            c.filter.flip_prob = q;
            candidates.push((
                Adaptation::Smcd,
                c,
                row(Adaptation::Smcd, Some(sigma), Some(q), None),
            ));
        }
    }
    for lr in TUNE_LRS {
        let mut c = base.clone();
        c.gd.lr = lr;
        candidates.push((Adaptation::Gd, c, row(Adaptation::Gd, None, None, Some(lr))));
    }
    let scored = map_units(candidates.len(), progress, |i| {
        let (adaptation, config, _) = &candidates[i];
        let mut sq = 0.0f64;
        let mut pred = [0.0f32; OBS_DIM];
        let mut x = [0.0f32; MODEL_IN];
        let mut current = u32::MAX;
        let mut adapter = LearnedAdapter::new(*adaptation, model, config, 0)?;
        let mut evidence = 0.0f64;
        let evidence_of = |a: &LearnedAdapter| a.smcd().map_or(0.0, |(f, _)| f.log_evidence());
        for &i in &rows {
            let e = data.episodes()[i];
            if e != current {
                evidence += evidence_of(&adapter);
                current = e;
                adapter = LearnedAdapter::new(*adaptation, model, config, u64::from(e))?;
            }
            let (obs, action, z) = data.transition(i);
            x[..OBS_DIM].copy_from_slice(obs);
            x[OBS_DIM..].copy_from_slice(action);
            adapter.predict_into(&x, &mut pred)?;
            for j in 0..OBS_DIM {
                let d = f64::from(pred[j] - z[j]) / out_std[j];
                sq += d * d;
            }
            adapter.observe(&x, z)?;
        }
        evidence += evidence_of(&adapter);
        Ok((
            sq / (rows.len() * OBS_DIM) as f64,
            evidence / rows.len() as f64,
        ))
    })?;
    let mut chosen = base.clone();
    let kinds: Vec<Adaptation> = candidates.iter().map(|c| c.0).collect();
    let kinds = &kinds;
    let of = |a: Adaptation| (0..kinds.len()).filter(move |&i| kinds[i] == a);
    let least = |a| of(a).min_by(|&i: &usize, &j: &usize| scored[i].0.total_cmp(&scored[j].0));
    if let Some(i) = least(Adaptation::Smcd) {
        chosen.filter.sigma_obs = candidates[i].1.filter.sigma_obs.clone();
        chosen.filter.flip_prob = candidates[i].1.filter.flip_prob;
    }
    if let Some(i) = least(Adaptation::Gd) {
        chosen.gd.lr = candidates[i].1.gd.lr;
    }
    Ok(TuneReport {
        episodes,
        transitions: rows.len(),
        rows: candidates
            .into_iter()
            .zip(scored)
            .map(|((a, _, mut r), (mse, evidence))| {
                r.mse_standardized = mse;
                r.log_evidence_per_step = (a == Adaptation::Smcd).then_some(evidence);
                r
            })
            .collect(),
        chosen,
    })
}

/// SMCD's observation noise candidates (standardised target units).
pub const TUNE_SIGMAS: [f64; 4] = [0.25, 0.5, 1.0, 2.0];
/// SMCD's flip probability candidates.
pub const TUNE_FLIPS: [f64; 3] = [0.001, 0.005, 0.02];
/// GD's learning rate candidates (Adam).
pub const TUNE_LRS: [f32; 3] = [1e-4, 1e-3, 1e-2];
/// Candidates [`tune_on_holdout`] scores: the reference (None), SMCD's σ × flip
/// probability grid and GD's learning rates.
pub const TUNE_CANDIDATES: usize = 1 + TUNE_SIGMAS.len() * TUNE_FLIPS.len() + TUNE_LRS.len();
