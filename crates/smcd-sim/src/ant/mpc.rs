//! Model-predictive control of the quadruped: at each control step a planner (CEM, MPPI,
//! random shooting) optimises an action sequence through the learned dynamics model for
//! the predicted forward reward, the first action is applied, and the plan shifts to warm
//! start the next step; or uniform random actions, the floor.

use std::str::FromStr;

use serde::{Deserialize, Serialize};
use smcd_core::plan::{
    ActionBounds, LinearDeltaReward, Method, ModelRollout, PlanScratch, Planner, Precision,
};
use smcd_core::{Error, Mask, MaskedMlp, Result};

use super::env::{AntConfig, AntEnv};
use super::observation::{COM_X, OBS_DIM};
use super::{ACTION_DIM, CONTROL_DT_S, Leg, SURVIVE_BONUS, tag};

/// Who chooses the actions.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PlannerKind {
    /// The cross-entropy method through the model.
    Cem,
    /// MPPI through the model.
    Mppi,
    /// Random shooting through the model.
    Rs,
    /// Uniform random actions in `[-1, 1]` (no model).
    Random,
}

impl PlannerKind {
    /// The name `cem`, `mppi`, `rs` or `random`.
    pub fn name(self) -> &'static str {
        match self {
            PlannerKind::Cem => "cem",
            PlannerKind::Mppi => "mppi",
            PlannerKind::Rs => "rs",
            PlannerKind::Random => "random",
        }
    }

    /// The planning method with its default settings (`None` for `random`).
    pub fn method(self) -> Option<Method> {
        match self {
            PlannerKind::Cem => Some(Method::cem()),
            PlannerKind::Mppi => Some(Method::mppi()),
            PlannerKind::Rs => Some(Method::random_shooting()),
            PlannerKind::Random => None,
        }
    }
}

impl std::fmt::Display for PlannerKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for PlannerKind {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "cem" => Ok(PlannerKind::Cem),
            "mppi" => Ok(PlannerKind::Mppi),
            "rs" => Ok(PlannerKind::Rs),
            "random" => Ok(PlannerKind::Random),
            _ => Err(Error::InvalidArgument {
                name: "planner",
                reason: format!("expected cem, mppi, rs or random, got {s:?}"),
            }),
        }
    }
}

/// The reward the planners maximise on the predicted states: the torso's forward
/// velocity `Δcom_x / dt` plus the survive bonus 0.05 (the environment's reward).
pub fn forward_delta_reward() -> LinearDeltaReward {
    LinearDeltaReward::coordinate(
        OBS_DIM,
        COM_X,
        (1.0 / CONTROL_DT_S) as f32,
        SURVIVE_BONUS as f32,
    )
    .expect("COM_X < OBS_DIM")
}

/// Settings of an evaluation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalConfig {
    /// Who chooses the actions.
    pub planner: PlannerKind,
    /// Episodes (each from its own reset, seeded `seed + e`).
    pub episodes: usize,
    /// Control steps per episode.
    pub steps: usize,
    /// Seed of the resets, the planner's streams and the random actions.
    pub seed: u64,
    /// Planning horizon (steps).
    pub horizon: usize,
    /// The crippled leg, or `None`.
    pub cripple: Option<Leg>,
    /// The arithmetic of the planner's model rollouts.
    #[serde(default)]
    pub precision: Precision,
}

impl Default for EvalConfig {
    fn default() -> Self {
        EvalConfig {
            planner: PlannerKind::Cem,
            episodes: 5,
            steps: 100,
            seed: 0,
            horizon: 30,
            cripple: None,
            precision: Precision::F32,
        }
    }
}

/// One episode's outcome.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeResult {
    /// Sum of the rewards.
    pub return_sum: f64,
    /// The torso's forward displacement over the episode divided by its duration (m/s).
    pub forward_speed_m_per_s: f64,
    /// Each step's reward.
    pub rewards: Vec<f64>,
}

/// The outcome of an evaluation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalResult {
    /// The settings.
    pub config: EvalConfig,
    /// Every episode.
    pub episodes: Vec<EpisodeResult>,
    /// Mean return over the episodes.
    pub return_mean: f64,
    /// Population standard deviation of the returns.
    pub return_std: f64,
    /// Mean forward speed (m/s).
    pub speed_mean: f64,
    /// Median wall time of one planning call (ms); 0 for `random`.
    pub plan_ms_median: f64,
}

/// One control step of an evaluation, as [`evaluate_observed`] shows it.
#[derive(Debug, Clone, Copy)]
pub struct EvalStep<'a> {
    /// The episode (0-based).
    pub episode: usize,
    /// The step just taken (0-based).
    pub step: usize,
    /// The environment after the step: its [`AntEnv::geoms`], [`AntEnv::last_commands`]
    /// (the commands applied), its configuration (the crippled leg).
    pub env: &'a AntEnv,
    /// The action the planner (or the random floor) chose, before clipping and crippling.
    pub action: &'a [f32; ACTION_DIM],
    /// The step's reward.
    pub reward: f64,
}

/// Run `config.episodes` episodes of `config.steps` steps with `model` (eval mode; the
/// planners need one, `random` reads none), calling `progress(episode, step)` after each
/// step.
pub fn evaluate(
    model: Option<&MaskedMlp>,
    config: &EvalConfig,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<EvalResult> {
    evaluate_observed(model, config, &mut |s| progress(s.episode, s.step + 1))
}

/// [`evaluate`], calling `observe` after each step with the environment as it is then
/// (to log the episodes); the result is the same.
pub fn evaluate_observed(
    model: Option<&MaskedMlp>,
    config: &EvalConfig,
    observe: &mut dyn FnMut(&EvalStep<'_>),
) -> Result<EvalResult> {
    if config.episodes == 0 || config.steps == 0 {
        return Err(Error::InvalidArgument {
            name: "episodes",
            reason: format!(
                "episodes and steps must be at least 1, got {} and {}",
                config.episodes, config.steps
            ),
        });
    }
    let method = config.planner.method();
    let planned = match (&method, model) {
        (None, _) => None,
        (Some(_), None) => {
            return Err(Error::InvalidArgument {
                name: "model",
                reason: format!("planner {} needs a dynamics model", config.planner.name()),
            });
        }
        (Some(_), Some(m)) => {
            if m.n_in() != OBS_DIM + ACTION_DIM || m.n_out() != OBS_DIM {
                return Err(Error::ShapeMismatch {
                    what: "dynamics model widths [in, out]".into(),
                    expected: format!("[{}, {OBS_DIM}]", OBS_DIM + ACTION_DIM),
                    got: format!("[{}, {}]", m.n_in(), m.n_out()),
                });
            }
            Some(m)
        }
    };
    let reward = forward_delta_reward();
    let bounds = ActionBounds::symmetric(ACTION_DIM, 1.0)?;
    let mut planner = match &method {
        Some(m) => Some(Planner::new(
            m.clone(),
            config.horizon,
            bounds,
            config.seed,
        )?),
        None => None,
    };
    let mut scratch = PlanScratch::default();
    let mut plan_ms = Vec::new();
    let mut episodes = Vec::with_capacity(config.episodes);
    let env_config = AntConfig {
        cripple: config.cripple,
        ..AntConfig::default()
    };
    for e in 0..config.episodes {
        let mut env = AntEnv::new(env_config.clone(), config.seed.wrapping_add(e as u64))?;
        let mut obs = env.reset();
        let x0 = f64::from(obs[COM_X]);
        if let Some(p) = &mut planner {
            p.reset();
        }
        let mut rng = tag::stream(config.seed, tag::ACTIONS, e as u64, 0xe7a1);
        let mut rewards = Vec::with_capacity(config.steps);
        for t in 0..config.steps {
            let action: [f32; ACTION_DIM] = match (&mut planner, planned) {
                (Some(p), Some(model)) => {
                    let start = std::time::Instant::now();
                    let objective = ModelRollout::new(model, Mask::Eval, &obs, &reward)?
                        .with_precision(config.precision)?;
                    let a = p.plan(&objective, &mut scratch)?;
                    plan_ms.push(start.elapsed().as_secs_f64() * 1e3);
                    std::array::from_fn(|d| a[d])
                }
                _ => std::array::from_fn(|_| (2.0 * rng.uniform() - 1.0) as f32),
            };
            let step = env.step(&action)?;
            rewards.push(step.reward);
            obs = step.observation;
            observe(&EvalStep {
                episode: e,
                step: t,
                env: &env,
                action: &action,
                reward: step.reward,
            });
        }
        let speed = (f64::from(obs[COM_X]) - x0) / (config.steps as f64 * CONTROL_DT_S);
        episodes.push(EpisodeResult {
            return_sum: rewards.iter().sum(),
            forward_speed_m_per_s: speed,
            rewards,
        });
    }
    let returns: Vec<f64> = episodes.iter().map(|e| e.return_sum).collect();
    let (return_mean, return_std) = crate::protocol::mean_std(returns.iter().copied());
    let speed_mean = episodes
        .iter()
        .map(|e| e.forward_speed_m_per_s)
        .sum::<f64>()
        / episodes.len() as f64;
    let plan_ms_median = crate::protocol::median(&mut plan_ms);
    Ok(EvalResult {
        config: config.clone(),
        episodes,
        return_mean,
        return_std,
        speed_mean,
        plan_ms_median,
    })
}
