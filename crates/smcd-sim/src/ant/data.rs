//! Random-action data of the quadruped: transitions `(obs, action, next_obs − obs)`,
//! collected in parallel and stored as safetensors.
//!
//! Episode `e` of a collection with seed `s` runs an [`AntEnv`] seeded from `(s, e)` and
//! draws its actions, uniform in `[-1, 1]⁸`, from a stream keyed by `(s, e)`: an episode's
//! transitions depend on nothing but `(s, e)` and the settings, so the dataset is the same
//! for any number of threads and episodes can be collected in any order.
//!
//! ## File format `smcd-ant-data/1`
//! Tensors, `N = episodes · steps_per_episode`, rows in episode-major order (row
//! `e · steps_per_episode + t` is step `t` of episode `e`):
//!
//! | name | dtype | shape | what |
//! |---|---|---|---|
//! | `obs` | F32 | `[N, 41]` | the observation before the step |
//! | `action` | F32 | `[N, 8]` | the command vector, as drawn (before crippling, if any) |
//! | `delta` | F32 | `[N, 41]` | `next_obs − obs` |
//! | `episode` | U32 | `[N]` | the episode index `e` of each row |
//! | `step` | U32 | `[N]` | the step index `t` of each row |
//!
//! The header's `__metadata__` holds `format`, the collection settings (`episodes`,
//! `steps_per_episode`, `seed`, `cripple` (`none` or `0`–`3`), `cripple_cycle` (the
//! multi-task cycle of crippled legs, e.g. `none,0,1,2`, empty if none), `reset_position_noise`,
//! `reset_velocity_noise_std`, `policy` = `uniform[-1,1]`) and the physics it was made with
//! (`physics_dt_s`, `substeps`, `gear_nm`, `obs_dim`, `action_dim`, `simulator`). Loading
//! checks every one of them and names what is wrong.

use std::collections::HashMap;
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};

use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensors};
use serde::{Deserialize, Serialize};
use smcd_core::weights::sorted_header;
use smcd_core::{Error, Result};

use super::body::GEAR_NM;
use super::env::{AntConfig, AntEnv};
use super::observation::OBS_DIM;
use super::{ACTION_DIM, Leg, PHYSICS_DT_S, SUBSTEPS, tag};
use crate::protocol::Progress;

/// The `format` metadata value this version reads and writes.
pub const FORMAT: &str = "smcd-ant-data/1";
/// The `simulator` metadata value.
pub const SIMULATOR: &str = "rapier3d 0.36 multibody";
/// The `policy` metadata value: actions i.i.d. uniform in `[-1, 1]`.
pub const POLICY: &str = "uniform[-1,1]";

/// Settings of a data collection.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CollectConfig {
    /// Number of episodes.
    pub episodes: usize,
    /// Control steps per episode (transitions per episode).
    pub steps_per_episode: usize,
    /// Seed of the collection (each episode's environment and actions derive from it).
    pub seed: u64,
    /// The environment's settings (intact robot and T-MCL's reset noise by default).
    pub env: AntConfig,
    /// Multi-task data: when not empty, episode `e` cripples `cripple_cycle[e % len]`
    /// (`None`: intact) instead of `env.cripple`, which must then be `None`. Empty by
    /// default: every episode is the intact robot. T-MCL trains on legs 0–2 and holds
    /// out leg 3 (`[None, Some(0), Some(1), Some(2)]` is DESIGN §6.1's variety).
    #[serde(default)]
    pub cripple_cycle: Vec<Option<Leg>>,
}

/// Control steps per episode of the default collection.
///
/// Full-scale random commands turn the robot over (in MuJoCo's gym ant too, see the module
/// docs of [`super`]): over episodes of 1000 steps it spends about two thirds of the time on
/// its back, over episodes of 250 steps about a quarter. The planner starts each episode
/// upright, so the default keeps episodes short and most of the data on the robot's feet.
/// (The paper states 1,000,000 random-action transitions, not their episode length.)
pub const DEFAULT_EPISODE_STEPS: usize = 250;

impl Default for CollectConfig {
    /// The embedded default: 400 episodes of [`DEFAULT_EPISODE_STEPS`] = 250 steps, 100,000
    /// transitions (about 25 s on two idle cores at 0.45 ms per step, a minute when the
    /// machine is shared).
    fn default() -> Self {
        CollectConfig {
            episodes: 400,
            steps_per_episode: DEFAULT_EPISODE_STEPS,
            seed: 0,
            env: AntConfig::default(),
            cripple_cycle: Vec::new(),
        }
    }
}

impl CollectConfig {
    /// The paper's scale: 1,000,000 transitions, as 4000 episodes of 250 steps.
    pub fn paper() -> Self {
        CollectConfig {
            episodes: 4000,
            ..Default::default()
        }
    }

    /// Number of transitions, `episodes · steps_per_episode`.
    pub fn transitions(&self) -> usize {
        self.episodes * self.steps_per_episode
    }

    fn validate(&self) -> Result<()> {
        self.env.validate()?;
        let invalid = |name, reason: String| Err(Error::InvalidArgument { name, reason });
        if self.episodes == 0 {
            return invalid("episodes", "must be at least 1".into());
        }
        if self.steps_per_episode == 0 {
            return invalid("steps_per_episode", "must be at least 1".into());
        }
        if u32::try_from(self.episodes).is_err() || u32::try_from(self.steps_per_episode).is_err() {
            return invalid(
                "episodes",
                format!(
                    "episodes and steps_per_episode must fit in u32, got {} and {}",
                    self.episodes, self.steps_per_episode
                ),
            );
        }
        if self.episodes.checked_mul(self.steps_per_episode).is_none() {
            return invalid("episodes", "episodes · steps_per_episode overflows".into());
        }
        if !self.cripple_cycle.is_empty() && self.env.cripple.is_some() {
            return invalid(
                "cripple_cycle",
                format!(
                    "give either a crippled leg for every episode ({}) or a cycle of legs, not both",
                    self.env.cripple.map_or(String::new(), |l| l.to_string())
                ),
            );
        }
        Ok(())
    }

    /// Whether episode `e` is in the collection's base setting, `env.cripple`: every
    /// episode without a cycle, a multi-task collection's intact ones with one.
    pub fn in_base_setting(&self, e: usize) -> bool {
        self.cripple_of_episode(e) == self.env.cripple
    }

    /// The crippled leg of episode `e`: `cripple_cycle[e % len]`, or `env.cripple` when
    /// the cycle is empty.
    pub fn cripple_of_episode(&self, e: usize) -> Option<Leg> {
        if self.cripple_cycle.is_empty() {
            self.env.cripple
        } else {
            self.cripple_cycle[e % self.cripple_cycle.len()]
        }
    }
}

/// `none` or `0`–`3`.
fn leg_name(leg: Option<Leg>) -> String {
    leg.map_or("none".to_string(), |l| l.to_string())
}

/// Parse `none` or a leg (`0`–`3` or its name).
pub fn parse_leg_or_none(s: &str) -> Result<Option<Leg>> {
    match s.trim() {
        "none" | "intact" => Ok(None),
        t => t.parse::<Leg>().map(Some).map_err(|_| Error::InvalidArgument {
            name: "leg",
            reason: format!(
                "expected none, 0-3 or front-left, front-right, back-left, back-right; got {s:?}"
            ),
        }),
    }
}

/// Format a cycle of legs as its comma list (`none,0,1,2`), empty for an empty cycle.
pub fn format_cripple_cycle(cycle: &[Option<Leg>]) -> String {
    cycle
        .iter()
        .map(|&l| leg_name(l))
        .collect::<Vec<_>>()
        .join(",")
}

/// Parse a comma list of `none` / `0`–`3` (an empty string is the empty cycle).
pub fn parse_cripple_cycle(s: &str) -> Result<Vec<Option<Leg>>> {
    if s.trim().is_empty() {
        return Ok(Vec::new());
    }
    s.split(',').map(parse_leg_or_none).collect()
}

/// Transitions of the quadruped (see the module docs for the layout).
#[derive(Debug, Clone, PartialEq)]
pub struct AntDataset {
    config: CollectConfig,
    obs: Vec<f32>,
    action: Vec<f32>,
    delta: Vec<f32>,
    episode: Vec<u32>,
    step: Vec<u32>,
}

/// One episode's rows.
struct EpisodeRows {
    obs: Vec<f32>,
    action: Vec<f32>,
    delta: Vec<f32>,
}

fn run_episode(config: &CollectConfig, e: usize) -> Result<EpisodeRows> {
    let e64 = e as u64;
    let env_seed = tag::stream(config.seed, tag::EPISODE_SEED, e64, 0).next_u64();
    let env_config = AntConfig {
        cripple: config.cripple_of_episode(e),
        ..config.env.clone()
    };
    let mut env = AntEnv::new(env_config, env_seed)?;
    let mut actions = tag::stream(config.seed, tag::ACTIONS, e64, 0);
    let t_max = config.steps_per_episode;
    let mut rows = EpisodeRows {
        obs: Vec::with_capacity(t_max * OBS_DIM),
        action: Vec::with_capacity(t_max * ACTION_DIM),
        delta: Vec::with_capacity(t_max * OBS_DIM),
    };
    let mut obs = env.observation();
    for _ in 0..t_max {
        let a: [f32; ACTION_DIM] = std::array::from_fn(|_| (2.0 * actions.uniform() - 1.0) as f32);
        let next = env.step(&a)?.observation;
        rows.obs.extend_from_slice(&obs);
        rows.action.extend_from_slice(&a);
        rows.delta.extend(next.iter().zip(&obs).map(|(n, o)| n - o));
        obs = next;
    }
    Ok(rows)
}

/// Collect `config.episodes` random-action episodes, in parallel on rayon's pool with the
/// `parallel` feature (the result is the same for any number of threads), calling
/// `progress(done, total)` after each episode.
pub fn collect(config: &CollectConfig, progress: Progress<'_>) -> Result<AntDataset> {
    config.validate()?;
    let n_ep = config.episodes;
    let done = AtomicUsize::new(0);
    let unit = |e: usize| {
        let r = run_episode(config, e);
        progress(done.fetch_add(1, Ordering::Relaxed) + 1, n_ep);
        r
    };
    #[cfg(feature = "parallel")]
    let episodes: Vec<EpisodeRows> = {
        use rayon::prelude::*;
        (0..n_ep).into_par_iter().map(unit).collect::<Result<_>>()?
    };
    #[cfg(not(feature = "parallel"))]
    let episodes: Vec<EpisodeRows> = (0..n_ep).map(unit).collect::<Result<_>>()?;

    let n = config.transitions();
    let t_max = config.steps_per_episode;
    let mut data = AntDataset {
        config: config.clone(),
        obs: Vec::with_capacity(n * OBS_DIM),
        action: Vec::with_capacity(n * ACTION_DIM),
        delta: Vec::with_capacity(n * OBS_DIM),
        episode: Vec::with_capacity(n),
        step: Vec::with_capacity(n),
    };
    for (e, rows) in episodes.into_iter().enumerate() {
        data.obs.extend(rows.obs);
        data.action.extend(rows.action);
        data.delta.extend(rows.delta);
        data.episode.extend(std::iter::repeat_n(e as u32, t_max));
        data.step.extend(0..t_max as u32);
    }
    Ok(data)
}

fn meta_err(key: &str, reason: impl Into<String>) -> Error {
    Error::BadMetadata {
        key: key.into(),
        reason: reason.into(),
    }
}

fn le_bytes_f32(xs: &[f32]) -> Vec<u8> {
    xs.iter().flat_map(|v| v.to_le_bytes()).collect()
}

fn le_bytes_u32(xs: &[u32]) -> Vec<u8> {
    xs.iter().flat_map(|v| v.to_le_bytes()).collect()
}

impl AntDataset {
    /// The settings the data were collected with.
    pub fn config(&self) -> &CollectConfig {
        &self.config
    }

    /// Number of transitions `N`.
    pub fn len(&self) -> usize {
        self.episode.len()
    }

    /// Whether there are no transitions (never true for a collected or loaded dataset).
    pub fn is_empty(&self) -> bool {
        self.episode.is_empty()
    }

    /// Observations before each step, `[N, 41]` row-major.
    pub fn obs(&self) -> &[f32] {
        &self.obs
    }

    /// Actions, `[N, 8]` row-major.
    pub fn actions(&self) -> &[f32] {
        &self.action
    }

    /// Observation changes `next_obs − obs`, `[N, 41]` row-major.
    pub fn deltas(&self) -> &[f32] {
        &self.delta
    }

    /// Episode index of each row.
    pub fn episodes(&self) -> &[u32] {
        &self.episode
    }

    /// Step index (within its episode) of each row.
    pub fn steps(&self) -> &[u32] {
        &self.step
    }

    /// Transition `i` as `(obs, action, delta)`.
    ///
    /// # Panics
    /// If `i >= self.len()`.
    pub fn transition(&self, i: usize) -> (&[f32], &[f32], &[f32]) {
        (
            &self.obs[i * OBS_DIM..(i + 1) * OBS_DIM],
            &self.action[i * ACTION_DIM..(i + 1) * ACTION_DIM],
            &self.delta[i * OBS_DIM..(i + 1) * OBS_DIM],
        )
    }

    /// The dynamics model's inputs `[obs, action]`, `[N, 49]` row-major (its targets are
    /// [`AntDataset::deltas`]).
    pub fn model_inputs(&self) -> Vec<f32> {
        let mut x = Vec::with_capacity(self.len() * (OBS_DIM + ACTION_DIM));
        for i in 0..self.len() {
            let (o, a, _) = self.transition(i);
            x.extend_from_slice(o);
            x.extend_from_slice(a);
        }
        x
    }

    fn metadata(&self) -> HashMap<String, String> {
        let c = &self.config;
        let cripple = leg_name(c.env.cripple);
        [
            ("cripple_cycle", format_cripple_cycle(&c.cripple_cycle)),
            ("format", FORMAT.to_string()),
            ("episodes", c.episodes.to_string()),
            ("steps_per_episode", c.steps_per_episode.to_string()),
            ("seed", c.seed.to_string()),
            ("cripple", cripple),
            (
                "reset_position_noise",
                c.env.reset_position_noise.to_string(),
            ),
            (
                "reset_velocity_noise_std",
                c.env.reset_velocity_noise_std.to_string(),
            ),
            ("policy", POLICY.to_string()),
            ("physics_dt_s", PHYSICS_DT_S.to_string()),
            ("substeps", SUBSTEPS.to_string()),
            ("gear_nm", GEAR_NM.to_string()),
            ("obs_dim", OBS_DIM.to_string()),
            ("action_dim", ACTION_DIM.to_string()),
            ("simulator", SIMULATOR.to_string()),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect()
    }

    /// Serialise to safetensors bytes (format `smcd-ant-data/1`). The same dataset always
    /// gives the same bytes.
    pub fn to_safetensors_bytes(&self) -> Result<Vec<u8>> {
        let n = self.len();
        let tensors = [
            ("obs", Dtype::F32, vec![n, OBS_DIM], le_bytes_f32(&self.obs)),
            (
                "action",
                Dtype::F32,
                vec![n, ACTION_DIM],
                le_bytes_f32(&self.action),
            ),
            (
                "delta",
                Dtype::F32,
                vec![n, OBS_DIM],
                le_bytes_f32(&self.delta),
            ),
            ("episode", Dtype::U32, vec![n], le_bytes_u32(&self.episode)),
            ("step", Dtype::U32, vec![n], le_bytes_u32(&self.step)),
        ];
        let mut views = Vec::with_capacity(tensors.len());
        for (name, dtype, shape, data) in &tensors {
            views.push((*name, TensorView::new(*dtype, shape.clone(), data)?));
        }
        Ok(sorted_header(safetensors::serialize(
            views,
            Some(self.metadata()),
        )?))
    }

    /// Parse safetensors bytes in format `smcd-ant-data/1`, checking every tensor's name,
    /// dtype and shape, the metadata, and that the physics matches this build's.
    pub fn from_safetensors_bytes(bytes: &[u8]) -> Result<AntDataset> {
        let (_, header) = SafeTensors::read_metadata(bytes)?;
        let st = SafeTensors::deserialize(bytes)?;
        let meta = header.metadata().as_ref().ok_or_else(|| {
            meta_err(
                "__metadata__",
                format!("missing (expected format {FORMAT:?} and the collection settings)"),
            )
        })?;
        let get = |key: &str| {
            meta.get(key)
                .map(String::as_str)
                .ok_or_else(|| meta_err(key, "missing"))
        };
        let format = get("format")?;
        if format != FORMAT {
            return Err(meta_err(
                "format",
                format!("expected {FORMAT:?}, got {format:?}"),
            ));
        }
        fn parse<T: std::str::FromStr>(key: &str, s: &str) -> Result<T> {
            s.trim().parse().map_err(|_| {
                meta_err(
                    key,
                    format!("not a valid {}: {s:?}", std::any::type_name::<T>()),
                )
            })
        }
        let expect_same = |key: &str, ours: String| -> Result<()> {
            let theirs = get(key)?;
            if theirs == ours {
                Ok(())
            } else {
                Err(meta_err(
                    key,
                    format!("the data were made with {theirs}, this build simulates {ours}"),
                ))
            }
        };
        expect_same("physics_dt_s", PHYSICS_DT_S.to_string())?;
        expect_same("substeps", SUBSTEPS.to_string())?;
        expect_same("gear_nm", GEAR_NM.to_string())?;
        expect_same("obs_dim", OBS_DIM.to_string())?;
        expect_same("action_dim", ACTION_DIM.to_string())?;
        expect_same("policy", POLICY.to_string())?;
        let cripple = match get("cripple")? {
            "none" => None,
            s => Some(
                s.parse::<Leg>()
                    .map_err(|_| meta_err("cripple", format!("expected none or 0-3, got {s:?}")))?,
            ),
        };
        // Absent in files written before multi-task collection: the empty cycle.
        let cripple_cycle = match meta.get("cripple_cycle") {
            None => Vec::new(),
            Some(s) => parse_cripple_cycle(s).map_err(|_| {
                meta_err(
                    "cripple_cycle",
                    format!("expected a comma list of none or 0-3, got {s:?}"),
                )
            })?,
        };
        let config = CollectConfig {
            cripple_cycle,
            episodes: parse("episodes", get("episodes")?)?,
            steps_per_episode: parse("steps_per_episode", get("steps_per_episode")?)?,
            seed: parse("seed", get("seed")?)?,
            env: AntConfig {
                cripple,
                reset_position_noise: parse("reset_position_noise", get("reset_position_noise")?)?,
                reset_velocity_noise_std: parse(
                    "reset_velocity_noise_std",
                    get("reset_velocity_noise_std")?,
                )?,
            },
        };
        config
            .validate()
            .map_err(|e| meta_err("episodes", format!("invalid collection settings: {e}")))?;
        let n = config.transitions();

        let names: Vec<String> = st.names().into_iter().map(String::from).collect();
        for name in &names {
            if !["obs", "action", "delta", "episode", "step"].contains(&name.as_str()) {
                return Err(Error::UnexpectedTensor { name: name.clone() });
            }
        }
        let tensor = |name: &str, dtype: Dtype, shape: &[usize]| -> Result<Vec<u8>> {
            let view = st.tensor(name).map_err(|_| Error::MissingTensor {
                name: name.to_string(),
            })?;
            if view.dtype() != dtype {
                return Err(Error::WrongDtype {
                    name: name.to_string(),
                    dtype: format!("{:?} (expected {dtype:?})", view.dtype()),
                });
            }
            if view.shape() != shape {
                return Err(Error::ShapeMismatch {
                    what: format!("tensor {name:?} (N = episodes · steps_per_episode = {n})"),
                    expected: format!("{shape:?}"),
                    got: format!("{:?}", view.shape()),
                });
            }
            Ok(view.data().to_vec())
        };
        let f32s = |b: Vec<u8>| -> Vec<f32> {
            b.chunks_exact(4)
                .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
                .collect()
        };
        let u32s = |b: Vec<u8>| -> Vec<u32> {
            b.chunks_exact(4)
                .map(|c| u32::from_le_bytes(c.try_into().expect("4 bytes")))
                .collect()
        };
        let obs = f32s(tensor("obs", Dtype::F32, &[n, OBS_DIM])?);
        let action = f32s(tensor("action", Dtype::F32, &[n, ACTION_DIM])?);
        let delta = f32s(tensor("delta", Dtype::F32, &[n, OBS_DIM])?);
        let episode = u32s(tensor("episode", Dtype::U32, &[n])?);
        let step = u32s(tensor("step", Dtype::U32, &[n])?);
        let t_max = config.steps_per_episode;
        for i in 0..n {
            let (e, t) = ((i / t_max) as u32, (i % t_max) as u32);
            if episode[i] != e || step[i] != t {
                return Err(Error::ShapeMismatch {
                    what: format!("episode/step of row {i} (rows are episode-major)"),
                    expected: format!("({e}, {t})"),
                    got: format!("({}, {})", episode[i], step[i]),
                });
            }
        }
        Ok(AntDataset {
            config,
            obs,
            action,
            delta,
            episode,
            step,
        })
    }

    /// Write a safetensors file (to a temporary file first, then renamed into place, so an
    /// interrupted save never leaves a truncated dataset).
    pub fn save(&self, path: impl AsRef<Path>) -> Result<()> {
        let path = path.as_ref();
        let bytes = self.to_safetensors_bytes()?;
        let io = |source| Error::Io {
            path: path.to_path_buf(),
            source,
        };
        let mut tmp = path.as_os_str().to_owned();
        tmp.push(".tmp");
        std::fs::write(&tmp, &bytes).map_err(io)?;
        std::fs::rename(&tmp, path).map_err(io)
    }

    /// Read a safetensors file written by [`AntDataset::save`].
    pub fn load(path: impl AsRef<Path>) -> Result<AntDataset> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|source| Error::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_safetensors_bytes(&bytes)
    }
}
