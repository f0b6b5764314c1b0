//! Labelled datasets of scripted landings: known operators (training trajectories and
//! held-out trajectories of the same operators) and unknown operators (held out whole).
//!
//! ## Sizes
//! [`DatasetConfig::default`] is small (24 known operators × (6 training + 2 held-out)
//! trajectories and 8 unknown operators × 4: 224 landings, a few seconds on 2 cores).
//! [`DatasetConfig::paper`] is our choice of a paper-scale set, since appendix B gives
//! no operator counts (only that its hyper-parameter search used a 192-trajectory subset
//! of the training data): 48 known operators × (16 training + 4 held-out) and 16 unknown
//! operators × 12, i.e. 768 training, 192 known held-out and 192 unknown trajectories.
//!
//! ## Operators and determinism
//! Known operators have ids `0..n_known`, unknown ones `n_known..n_known + n_unknown`;
//! strategies go round-robin within each group (so each group is balanced), and every
//! other draw comes from a stream keyed by the seed, the operator id, the split and the
//! trajectory's index: an operator's parameters and a trajectory's scenario and pilot do
//! not depend on how many others are generated, nor on the thread that flies them.
//! Trajectories are stored in split order (training, known held-out, unknown), each
//! split by operator, then by index.

use std::ops::Range;

use serde::{Deserialize, Serialize};
use smcd_core::train::Dataset;
use smcd_core::{Error, Result};

use super::env::{EndReason, EnvConfig, Scenario, ScenarioConfig};
use super::episode::{Flight, fly};
use super::labels::{LabelConfig, Phase, SkillClass, skill_classes};
use super::operator::{OperatorParams, Pilot, PopulationConfig, Strategy};
use super::state::{COMMAND_DIM, Pose, STATE_DIM};
use super::streams;
use crate::protocol::{Progress, map_units};

/// Which part of the data a trajectory belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Split {
    /// Training trajectories of known operators.
    Train,
    /// Held-out trajectories of known operators.
    KnownHeldout,
    /// Trajectories of operators never seen in training.
    Unknown,
}

impl Split {
    /// Every split, in code (and storage) order.
    pub const ALL: [Split; 3] = [Split::Train, Split::KnownHeldout, Split::Unknown];

    /// The split's name.
    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::KnownHeldout => "known_heldout",
            Split::Unknown => "unknown",
        }
    }

    /// Its code (index in [`Split::ALL`]).
    pub fn code(self) -> u8 {
        self as u8
    }

    /// The split of a code.
    pub fn from_code(code: u8) -> Option<Self> {
        Self::ALL.get(usize::from(code)).copied()
    }

    /// Whether the split's operators are known (seen in training).
    pub fn is_known(self) -> bool {
        self != Split::Unknown
    }
}

/// Settings of a dataset (module docs for the sizes).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DatasetConfig {
    /// Operators whose training trajectories the model sees.
    pub n_known_operators: usize,
    /// Operators held out entirely.
    pub n_unknown_operators: usize,
    /// Training trajectories of each known operator.
    pub train_per_operator: usize,
    /// Held-out trajectories of each known operator.
    pub heldout_per_operator: usize,
    /// Trajectories of each unknown operator.
    pub unknown_per_operator: usize,
    /// The environment.
    pub env: EnvConfig,
    /// Where landings start.
    pub scenarios: ScenarioConfig,
    /// How skill spreads over operators.
    pub population: PopulationConfig,
    /// Labelling rules.
    pub labels: LabelConfig,
    /// Seed of every draw.
    pub seed: u64,
}

impl Default for DatasetConfig {
    fn default() -> Self {
        DatasetConfig {
            n_known_operators: 24,
            n_unknown_operators: 8,
            train_per_operator: 6,
            heldout_per_operator: 2,
            unknown_per_operator: 4,
            env: EnvConfig::default(),
            scenarios: ScenarioConfig::default(),
            population: PopulationConfig::default(),
            labels: LabelConfig::default(),
            seed: 0,
        }
    }
}

impl DatasetConfig {
    /// Our paper-scale sizes (module docs), other settings as the default.
    pub fn paper() -> Self {
        DatasetConfig {
            n_known_operators: 48,
            n_unknown_operators: 16,
            train_per_operator: 16,
            heldout_per_operator: 4,
            unknown_per_operator: 12,
            ..Default::default()
        }
    }

    /// Number of operators.
    pub fn n_operators(&self) -> usize {
        self.n_known_operators + self.n_unknown_operators
    }

    /// Trajectories of `split`.
    pub fn n_trajectories_in(&self, split: Split) -> usize {
        match split {
            Split::Train => self.n_known_operators * self.train_per_operator,
            Split::KnownHeldout => self.n_known_operators * self.heldout_per_operator,
            Split::Unknown => self.n_unknown_operators * self.unknown_per_operator,
        }
    }

    /// Trajectories in total.
    pub fn n_trajectories(&self) -> usize {
        Split::ALL.iter().map(|&s| self.n_trajectories_in(s)).sum()
    }

    /// Whether operator `id` is known.
    pub fn is_known(&self, id: usize) -> bool {
        id < self.n_known_operators
    }

    /// The parameters of operator `id` (strategies round-robin within known and within
    /// unknown operators).
    pub fn operator(&self, id: usize) -> OperatorParams {
        let within = if self.is_known(id) {
            id
        } else {
            id - self.n_known_operators
        };
        let strategy = Strategy::ALL[within % Strategy::ALL.len()];
        OperatorParams::sample(
            strategy,
            &self.population,
            &mut streams::stream(self.seed, streams::OPERATOR, id as u64, 0),
        )
    }

    /// `(operator id, split, index)` of the `i`-th trajectory in storage order.
    ///
    /// # Panics
    /// If `i >= n_trajectories()`.
    pub fn trajectory_key(&self, i: usize) -> (usize, Split, usize) {
        let mut i = i;
        for split in Split::ALL {
            let n = self.n_trajectories_in(split);
            if i < n {
                let per = match split {
                    Split::Train => self.train_per_operator,
                    Split::KnownHeldout => self.heldout_per_operator,
                    Split::Unknown => self.unknown_per_operator,
                };
                let first = if split.is_known() {
                    0
                } else {
                    self.n_known_operators
                };
                return (first + i / per, split, i % per);
            }
            i -= n;
        }
        panic!("trajectory index out of range");
    }

    /// The scenario of trajectory `index` of operator `id` in `split`.
    pub fn scenario(&self, id: usize, split: Split, index: usize) -> Scenario {
        self.scenarios.sample(&mut streams::stream(
            self.seed,
            streams::SCENARIO,
            id as u64,
            trajectory_key(split, index),
        ))
    }

    /// The pilot of trajectory `index` of operator `id` in `split`, before its first
    /// step: flying it on [`DatasetConfig::scenario`] replays that trajectory.
    pub fn pilot(&self, id: usize, split: Split, index: usize) -> Result<Pilot> {
        let rng = streams::stream(
            self.seed,
            streams::PILOT,
            id as u64,
            trajectory_key(split, index),
        );
        Pilot::new(self.operator(id), &self.env, rng)
    }

    /// Fly trajectory `index` of operator `id` in `split`.
    pub fn flight(&self, id: usize, split: Split, index: usize) -> Result<Flight> {
        fly(
            &self.env,
            &self.scenario(id, split, index),
            self.pilot(id, split, index)?,
            &self.labels,
        )
    }

    /// Check every setting.
    pub fn validate(&self) -> Result<()> {
        self.env.validate()?;
        self.scenarios.validate()?;
        self.population.validate()?;
        self.labels.validate()?;
        let need = |name, v: usize| {
            if v == 0 {
                Err(Error::InvalidArgument {
                    name,
                    reason: "must be at least 1".into(),
                })
            } else {
                Ok(())
            }
        };
        need("n_known_operators", self.n_known_operators)?;
        need("train_per_operator", self.train_per_operator)?;
        if self.n_unknown_operators > 0 {
            need("unknown_per_operator", self.unknown_per_operator)?;
        }
        Ok(())
    }
}

fn trajectory_key(split: Split, index: usize) -> u64 {
    (u64::from(split.code()) << 32) | index as u64
}

/// One operator of a dataset, with its measured skill.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct OperatorInfo {
    /// Operator id (index into the dataset's operators).
    pub id: usize,
    /// Whether the operator's training trajectories are in the training split.
    pub known: bool,
    /// Strategy, latent skill level, skill and style parameters.
    pub params: OperatorParams,
    /// Mean landing quality over all the operator's trajectories.
    pub skill_score: f32,
    /// Class from the skill score over the whole population.
    pub skill_class: SkillClass,
}

/// One trajectory's labels and outcome; its steps are `steps` in the dataset's arrays.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryInfo {
    /// The operator who flew it.
    pub operator_id: usize,
    /// Its split.
    pub split: Split,
    /// Its index among the operator's trajectories of that split.
    pub index: usize,
    /// The operator's strategy.
    pub strategy: Strategy,
    /// The operator's skill class.
    pub skill_class: SkillClass,
    /// Whether the landing succeeded.
    pub success: bool,
    /// Why the episode ended.
    pub end: EndReason,
    /// Platform and start.
    pub scenario: Scenario,
    /// Pose after the last step.
    pub final_pose: Pose,
    /// Final height of the drone's lowest point above the ground.
    pub final_lowest_point_z_m: f32,
    /// Final horizontal distance from the platform's centre.
    pub landing_error_m: f32,
    /// Landing quality (0 on failure).
    pub landing_quality: f32,
    /// The first step at which the pilot meant to descend (not a label).
    pub pilot_descent_step: Option<usize>,
    /// Its steps in the dataset's step arrays.
    pub steps: Range<usize>,
}

impl TrajectoryInfo {
    /// Number of steps.
    pub fn len(&self) -> usize {
        self.steps.len()
    }

    /// Whether it has no steps (never, in a valid dataset).
    pub fn is_empty(&self) -> bool {
        self.steps.is_empty()
    }
}

/// A trajectory's labels and its step data.
#[derive(Debug, Clone, Copy)]
pub struct TrajectoryView<'a> {
    /// Labels and outcome.
    pub info: &'a TrajectoryInfo,
    /// States, `len × STATE_DIM`.
    pub states: &'a [f32],
    /// Commands, `len × COMMAND_DIM`.
    pub commands: &'a [f32],
    /// Drone poses, `len × 7`.
    pub poses: &'a [f32],
    /// Phase per step.
    pub phase: &'a [Phase],
}

impl TrajectoryView<'_> {
    /// Number of steps.
    pub fn len(&self) -> usize {
        self.phase.len()
    }

    /// Whether it has no steps.
    pub fn is_empty(&self) -> bool {
        self.phase.is_empty()
    }

    /// State at step `t`.
    pub fn state(&self, t: usize) -> &[f32] {
        &self.states[t * STATE_DIM..(t + 1) * STATE_DIM]
    }

    /// Command at step `t`.
    pub fn command(&self, t: usize) -> &[f32] {
        &self.commands[t * COMMAND_DIM..(t + 1) * COMMAND_DIM]
    }

    /// Pose at step `t`.
    pub fn pose(&self, t: usize) -> Pose {
        Pose::from_array(std::array::from_fn(|i| self.poses[7 * t + i]))
    }
}

/// A labelled dataset of landings (module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct DroneDataset {
    pub(super) config: DatasetConfig,
    pub(super) operators: Vec<OperatorInfo>,
    pub(super) trajectories: Vec<TrajectoryInfo>,
    pub(super) states: Vec<f32>,
    pub(super) commands: Vec<f32>,
    pub(super) poses: Vec<f32>,
    pub(super) phase: Vec<Phase>,
}

impl DroneDataset {
    /// Fly every trajectory of `config` (in parallel with the `parallel` feature, on the
    /// current rayon pool; the result is the same for any number of threads) and label
    /// them. `progress` is called after each trajectory.
    pub fn generate(config: &DatasetConfig, progress: Progress<'_>) -> Result<Self> {
        config.validate()?;
        let n = config.n_trajectories();
        let flights = map_units(n, progress, |i| {
            let (id, split, index) = config.trajectory_key(i);
            config.flight(id, split, index)
        })?;
        Ok(Self::assemble(*config, flights))
    }

    fn assemble(config: DatasetConfig, flights: Vec<Flight>) -> Self {
        let n_ops = config.n_operators();
        let mut quality_sum = vec![0.0f64; n_ops];
        let mut count = vec![0usize; n_ops];
        for (i, f) in flights.iter().enumerate() {
            let (id, _, _) = config.trajectory_key(i);
            quality_sum[id] += f64::from(f.landing_quality);
            count[id] += 1;
        }
        let scores: Vec<f32> = (0..n_ops)
            .map(|id| (quality_sum[id] / count[id].max(1) as f64) as f32)
            .collect();
        let classes = skill_classes(&scores, &config.labels);
        let operators: Vec<OperatorInfo> = (0..n_ops)
            .map(|id| OperatorInfo {
                id,
                known: config.is_known(id),
                params: config.operator(id),
                skill_score: scores[id],
                skill_class: classes[id],
            })
            .collect();
        let total: usize = flights.iter().map(Flight::len).sum();
        let mut ds = DroneDataset {
            config,
            operators,
            trajectories: Vec::with_capacity(flights.len()),
            states: Vec::with_capacity(total * STATE_DIM),
            commands: Vec::with_capacity(total * COMMAND_DIM),
            poses: Vec::with_capacity(total * 7),
            phase: Vec::with_capacity(total),
        };
        for (i, f) in flights.into_iter().enumerate() {
            let (id, split, index) = config.trajectory_key(i);
            let start = ds.phase.len();
            ds.states.extend_from_slice(&f.states);
            ds.commands.extend_from_slice(&f.commands);
            ds.poses.extend_from_slice(&f.poses);
            ds.phase.extend_from_slice(&f.phase);
            ds.trajectories.push(TrajectoryInfo {
                operator_id: id,
                split,
                index,
                strategy: ds.operators[id].params.strategy,
                skill_class: ds.operators[id].skill_class,
                success: f.success,
                end: f.end,
                scenario: f.scenario,
                final_pose: f.final_pose,
                final_lowest_point_z_m: f.final_lowest_point_z_m,
                landing_error_m: f.landing_error_m,
                landing_quality: f.landing_quality,
                pilot_descent_step: f.pilot_descent_step,
                steps: start..ds.phase.len(),
            });
        }
        ds
    }

    /// The settings it was generated with.
    pub fn config(&self) -> &DatasetConfig {
        &self.config
    }

    /// Every operator, by id.
    pub fn operators(&self) -> &[OperatorInfo] {
        &self.operators
    }

    /// Every trajectory, in storage order.
    pub fn trajectories(&self) -> &[TrajectoryInfo] {
        &self.trajectories
    }

    /// Trajectory `i` with its step data.
    ///
    /// # Panics
    /// If `i` is out of range.
    pub fn trajectory(&self, i: usize) -> TrajectoryView<'_> {
        let info = &self.trajectories[i];
        let r = info.steps.clone();
        TrajectoryView {
            info,
            states: &self.states[r.start * STATE_DIM..r.end * STATE_DIM],
            commands: &self.commands[r.start * COMMAND_DIM..r.end * COMMAND_DIM],
            poses: &self.poses[r.start * 7..r.end * 7],
            phase: &self.phase[r],
        }
    }

    /// Indices of the trajectories of `split`, in order.
    pub fn indices(&self, split: Split) -> Vec<usize> {
        (0..self.trajectories.len())
            .filter(|&i| self.trajectories[i].split == split)
            .collect()
    }

    /// Total steps over all trajectories.
    pub fn n_steps(&self) -> usize {
        self.phase.len()
    }

    /// All states, `n_steps × STATE_DIM`.
    pub fn states(&self) -> &[f32] {
        &self.states
    }

    /// All commands, `n_steps × COMMAND_DIM`.
    pub fn commands(&self) -> &[f32] {
        &self.commands
    }

    /// All drone poses, `n_steps × 7`.
    pub fn poses(&self) -> &[f32] {
        &self.poses
    }

    /// Phase of every step.
    pub fn phase(&self) -> &[Phase] {
        &self.phase
    }

    /// Behaviour-cloning data of `split`: inputs the states, targets the commands, one
    /// task per operator (its trajectories of the split, in order), for multi-task or
    /// Reptile training.
    pub fn training_data(&self, split: Split) -> Result<Dataset> {
        let mut x = Vec::new();
        let mut y = Vec::new();
        let mut offsets = vec![0];
        let mut current = None;
        for i in self.indices(split) {
            let t = self.trajectory(i);
            if current.is_some() && current != Some(t.info.operator_id) {
                offsets.push(x.len() / STATE_DIM);
            }
            current = Some(t.info.operator_id);
            x.extend_from_slice(t.states);
            y.extend_from_slice(t.commands);
        }
        if current.is_none() {
            return Err(Error::InvalidArgument {
                name: "split",
                reason: format!("the dataset has no {} trajectories", split.name()),
            });
        }
        offsets.push(x.len() / STATE_DIM);
        Dataset::new(x, y, STATE_DIM, COMMAND_DIM, offsets)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::drone::DroneEnv;

    #[test]
    fn pilot_replays_a_stored_trajectory_step_by_step() {
        let config = DatasetConfig {
            n_known_operators: 2,
            n_unknown_operators: 1,
            train_per_operator: 1,
            heldout_per_operator: 1,
            unknown_per_operator: 1,
            seed: 4,
            ..Default::default()
        };
        let data = DroneDataset::generate(&config, &|_, _| {}).unwrap();
        for i in 0..data.trajectories().len() {
            let t = data.trajectory(i);
            let (id, split, index) = (t.info.operator_id, t.info.split, t.info.index);
            assert_eq!(config.trajectory_key(i), (id, split, index));
            let mut env = DroneEnv::new(config.env, &t.info.scenario).unwrap();
            let mut pilot = config.pilot(id, split, index).unwrap();
            let mut state = env.state();
            for k in 0..t.len() {
                assert_eq!(
                    &state.to_array()[..],
                    t.state(k),
                    "trajectory {i}, step {k}"
                );
                let command = pilot.command(&state);
                assert_eq!(&command.to_array()[..], t.command(k));
                let step = env.step(&command).unwrap();
                assert_eq!(step.info.end.is_some(), k + 1 == t.len());
                state = step.observation;
            }
            assert_eq!(env.drone_pose(), t.info.final_pose);
        }
    }
}
