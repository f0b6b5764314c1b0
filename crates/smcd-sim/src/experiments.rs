//! Experiment protocols as library code: the look-ahead prediction grid and the adaptive
//! control experiment of appendix A, returning plain [`Serialize`] result structs, so the
//! CLI only parses arguments and writes output, and Python runs the same protocols.
//!
//! Methods are given as a list of [`ArmMethod`]s and the [`ArmMethodFactory`] that builds
//! them (the models and the adaptation settings); [`ArmMethod::lookahead_methods`] and
//! [`ArmMethod::control_methods`] are the paper's standard lists. Every method is built
//! once before any unit runs, so a bad setting fails before the work starts.
//!
//! ## Determinism
//! Every task / repetition draws from streams keyed by the experiment seed and its index,
//! adapters get seeds derived from the same index (so methods see the same tasks, starts
//! and noise: paired comparisons), and statistics are reduced in index order. Results are
//! bit-identical for any number of threads. With the `parallel` feature the (method,
//! task) units run on the current rayon pool (choose it with `ThreadPool::install`).

use std::collections::BTreeMap;
use std::sync::Mutex;

use serde::{Deserialize, Serialize};
use smcd_core::{Adapter, Error, Result};

use crate::control::{ControlConfig, ControlStart, ControlStep, ControlTrace, run_control};
use crate::methods::{ArmMethod, ArmMethodAdapter, ArmMethodFactory, LabelStyle};
use crate::oracle::ArmAdapter;
use crate::protocol::{Observer, Progress, Unit, map_units, mean_std};
use crate::two_link::{
    BABBLING_STEP_STD_RAD, OBS_NOISE_STD_M, TaskDistribution, check_nonneg, heldout_trajectory, tag,
};

/// Settings of the look-ahead grid (appendix A).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LookaheadConfig {
    /// Held-out tasks (arms), each with one babbling trajectory.
    pub n_tasks: usize,
    /// Burn-in lengths BS: observations before freezing (sorted and deduplicated in the
    /// result; 0 predicts from the prior).
    pub burn_in_steps: Vec<usize>,
    /// Look-ahead lengths LS (each ≥ 1): the cell's MSE averages the LS steps after the
    /// burn-in.
    pub lookahead_steps: Vec<usize>,
    /// Where the held-out arms come from.
    pub tasks: TaskDistribution,
    /// Babbling increment standard deviation.
    pub step_std_rad: f64,
    /// Observation noise of the trajectory the adapters filter.
    pub obs_noise_std_m: f64,
    /// Seed of tasks, trajectories and adapters (held-out streams never coincide with
    /// training streams, whatever the seeds).
    pub seed: u64,
}

impl Default for LookaheadConfig {
    fn default() -> Self {
        LookaheadConfig {
            n_tasks: 100,
            burn_in_steps: vec![0, 5, 10, 20],
            lookahead_steps: vec![1, 5, 10, 20],
            tasks: TaskDistribution::default(),
            step_std_rad: BABBLING_STEP_STD_RAD,
            obs_noise_std_m: OBS_NOISE_STD_M,
            seed: 1,
        }
    }
}

/// One cell of the look-ahead grid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LookaheadCell {
    /// Method label.
    pub method: String,
    /// Burn-in steps BS.
    pub burn_in_steps: usize,
    /// Look-ahead steps LS.
    pub lookahead_steps: usize,
    /// Mean over tasks of the task's MSE (over the LS predicted steps and both outputs,
    /// against the noise-free end effector).
    pub mse: f64,
    /// Population standard deviation of the per-task MSE over tasks.
    pub mse_std: f64,
}

/// The look-ahead grid: one cell per (method, BS, LS), methods in the given order, then
/// BS ascending, then LS ascending.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LookaheadResult {
    /// The configuration (with BS and LS sorted and deduplicated).
    pub config: LookaheadConfig,
    /// Method labels in order.
    pub methods: Vec<String>,
    /// The cells.
    pub cells: Vec<LookaheadCell>,
}

impl LookaheadResult {
    /// The cell for `(method, BS, LS)`.
    pub fn cell(
        &self,
        method: &str,
        burn_in_steps: usize,
        lookahead_steps: usize,
    ) -> Option<&LookaheadCell> {
        self.cells.iter().find(|c| {
            c.method == method
                && c.burn_in_steps == burn_in_steps
                && c.lookahead_steps == lookahead_steps
        })
    }
}

/// The per-unit seed of task / repetition `i`.
fn unit_seed(seed: u64, i: usize) -> u64 {
    tag::stream(seed, tag::ADAPTER_SEED, i as u64, 1).next_u64()
}

impl LookaheadConfig {
    /// `Ok` if the grid is well posed (at least one task, burn-in length and look-ahead
    /// length, every look-ahead length `>= 1`, a valid task distribution and spreads), else
    /// an [`Error::InvalidArgument`] naming the setting.
    pub fn validate(&self) -> Result<()> {
        self.tasks.validate()?;
        check_nonneg("step_std_rad", self.step_std_rad)?;
        check_nonneg("obs_noise_std_m", self.obs_noise_std_m)?;
        let invalid = |name, reason: &str| Error::InvalidArgument {
            name,
            reason: reason.into(),
        };
        if self.n_tasks == 0 {
            return Err(invalid("n_tasks", "must be at least 1"));
        }
        if self.burn_in_steps.is_empty() {
            return Err(invalid("burn_in_steps", "needs at least one entry"));
        }
        if self.lookahead_steps.iter().min().is_none_or(|&ls| ls == 0) {
            return Err(invalid(
                "lookahead_steps",
                "needs at least one entry, each >= 1",
            ));
        }
        Ok(())
    }
}

/// For each held-out task and each method: observe the first BS steps of a babbling
/// trajectory, freeze, predict the next LS steps; report the MSE per (method, BS, LS).
/// Cells are labelled in the look-ahead figures' style ([`LabelStyle::Short`], `M+S`).
///
/// One pass per (method, task) serves every BS (predictions never change an adapter's
/// estimate). `progress` counts (method, task) units.
pub fn lookahead_grid(
    methods: &[ArmMethod],
    factory: &ArmMethodFactory,
    config: &LookaheadConfig,
    progress: Progress<'_>,
) -> Result<LookaheadResult> {
    let mut config = config.clone();
    config.burn_in_steps.sort_unstable();
    config.burn_in_steps.dedup();
    config.lookahead_steps.sort_unstable();
    config.lookahead_steps.dedup();
    config.validate()?;
    factory.check(methods)?;
    let (bss, lss) = (&config.burn_in_steps, &config.lookahead_steps);
    let max_ls = *lss.last().unwrap_or(&1);
    let len = bss.last().copied().unwrap_or(0) + max_ls;
    let n_tasks = config.n_tasks;
    let cfg = &config;
    // Unit u = method * n_tasks + task → per (BS, LS) MSE of this task.
    let per_unit = map_units(methods.len() * n_tasks, progress, |u| {
        let (m, t) = (u / n_tasks, u % n_tasks);
        let traj = heldout_trajectory(
            cfg.seed,
            t,
            &cfg.tasks,
            len,
            cfg.step_std_rad,
            cfg.obs_noise_std_m,
        )?;
        let mut adapter = factory.build(methods[m], unit_seed(cfg.seed, t))?;
        adapter.set_link_lengths(traj.links);
        let mut out = Vec::with_capacity(bss.len() * lss.len());
        let mut pred = [0.0f32; 2];
        let mut sq = vec![0.0f64; max_ls];
        let mut seen = 0;
        for &bs in bss {
            while seen < bs {
                adapter.observe(traj.q(seen), traj.obs(seen))?;
                seen += 1;
            }
            for (s, e) in sq.iter_mut().enumerate() {
                adapter.predict_into(traj.q(bs + s), &mut pred)?;
                let truth = traj.truth(bs + s);
                *e = (0..2)
                    .map(|i| f64::from(pred[i] - truth[i]).powi(2))
                    .sum::<f64>()
                    / 2.0;
            }
            for &ls in lss {
                out.push(sq[..ls].iter().sum::<f64>() / ls as f64);
            }
        }
        Ok(out)
    })?;
    let labels: Vec<String> = methods.iter().map(|m| m.label(LabelStyle::Short)).collect();
    let mut cells = Vec::with_capacity(methods.len() * bss.len() * lss.len());
    for (m, label) in labels.iter().enumerate() {
        let units = &per_unit[m * n_tasks..(m + 1) * n_tasks];
        for (bi, &bs) in bss.iter().enumerate() {
            for (li, &ls) in lss.iter().enumerate() {
                let c = bi * lss.len() + li;
                let (mse, mse_std) = mean_std(units.iter().map(|u| u[c]));
                cells.push(LookaheadCell {
                    method: label.clone(),
                    burn_in_steps: bs,
                    lookahead_steps: ls,
                    mse,
                    mse_std,
                });
            }
        }
    }
    Ok(LookaheadResult {
        methods: labels,
        config,
        cells,
    })
}

/// Settings of the control experiment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ControlExperimentConfig {
    /// The control task.
    pub control: ControlConfig,
    /// Repetitions (paper: 1000), each with its own start, target and noise, shared by
    /// every method.
    pub repetitions: usize,
    /// Seed.
    pub seed: u64,
}

impl Default for ControlExperimentConfig {
    fn default() -> Self {
        ControlExperimentConfig {
            control: ControlConfig::default(),
            repetitions: 1000,
            seed: 2,
        }
    }
}

impl ControlExperimentConfig {
    /// `Ok` if the task is well posed ([`ControlConfig::validate`]) and there is at least
    /// one repetition, else an [`Error::InvalidArgument`] naming the setting.
    pub fn validate(&self) -> Result<()> {
        self.control.validate()?;
        if self.repetitions == 0 {
            return Err(Error::InvalidArgument {
                name: "repetitions",
                reason: "must be at least 1".into(),
            });
        }
        Ok(())
    }
}

/// One method's control result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ControlMethodResult {
    /// Method label.
    pub method: String,
    /// Mean end-effector error `|x_k - x_g(k)|` over repetitions, per step.
    pub mean_error_m: Vec<f64>,
    /// Its population standard deviation over repetitions, per step.
    pub std_error_m: Vec<f64>,
}

/// The control experiment's result, methods in the given order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ControlResult {
    /// The configuration.
    pub config: ControlExperimentConfig,
    /// Per-method statistics.
    pub methods: Vec<ControlMethodResult>,
}

impl ControlResult {
    /// The result of `method`.
    pub fn method(&self, method: &str) -> Option<&ControlMethodResult> {
        self.methods.iter().find(|m| m.method == method)
    }
}

/// The start of repetition `r` (shared by every method).
pub fn control_start(config: &ControlExperimentConfig, r: usize) -> ControlStart {
    ControlStart::sample(
        &config.control,
        &mut tag::stream(config.seed, tag::CONTROL_START, r as u64, 0),
    )
}

/// What watches a control experiment: one [`ControlStep`] after another, with the adapter
/// of the method that took it. A [`Unit`]'s `index` is the repetition.
pub type ControlObserver<'a> = &'a dyn Observer<ControlStep, ArmMethodAdapter>;

/// The adaptive control experiment (appendix A.4): `repetitions` runs of
/// [`run_control`] for every method, mean ± std of the error per step. Methods are
/// labelled in the control figure's style ([`LabelStyle::Long`], `M+SMCD`).
///
/// `progress` counts (method, repetition) runs; `observer` sees every step of the units
/// it watches, during the run that produces the statistics.
pub fn control_experiment(
    methods: &[ArmMethod],
    factory: &ArmMethodFactory,
    config: &ControlExperimentConfig,
    progress: Progress<'_>,
    observer: ControlObserver<'_>,
) -> Result<ControlResult> {
    config.validate()?;
    factory.check(methods)?;
    let reps = config.repetitions;
    let runs = map_units(methods.len() * reps, progress, |u| {
        let unit = Unit {
            method: u / reps,
            index: u % reps,
        };
        let r = unit.index;
        let start = control_start(config, r);
        let mut noise = tag::stream(config.seed, tag::CONTROL_START, r as u64, 1);
        let mut adapter = factory.build(methods[unit.method], unit_seed(config.seed, r))?;
        if observer.watches(unit) {
            run_control(
                &mut adapter,
                &config.control,
                &start,
                &mut noise,
                |step, a| observer.step(unit, step, a),
            )
        } else {
            run_control(&mut adapter, &config.control, &start, &mut noise, |_, _| {})
        }
    })?;
    let n = config.control.n_steps;
    let mut out = Vec::with_capacity(methods.len());
    for (method, mine) in methods.iter().zip(runs.chunks(reps)) {
        let (mut mean_error_m, mut std_error_m) = (Vec::with_capacity(n), Vec::with_capacity(n));
        for k in 0..n {
            let (m, s) = mean_std(mine.iter().map(|e| e[k]));
            mean_error_m.push(m);
            std_error_m.push(s);
        }
        out.push(ControlMethodResult {
            method: method.label(LabelStyle::Long),
            mean_error_m,
            std_error_m,
        });
    }
    Ok(ControlResult {
        config: config.clone(),
        methods: out,
    })
}

/// An observer that keeps the full [`ControlTrace`] of one repetition of every method.
#[derive(Debug)]
pub struct TraceRecorder {
    repetition: usize,
    traces: Mutex<BTreeMap<usize, ControlTrace>>,
}

impl TraceRecorder {
    /// Record repetition `repetition`.
    pub fn new(repetition: usize) -> Self {
        TraceRecorder {
            repetition,
            traces: Mutex::default(),
        }
    }

    /// The traces, in the order of the experiment's methods.
    pub fn into_traces(self) -> Vec<ControlTrace> {
        self.traces
            .into_inner()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .into_values()
            .collect()
    }
}

impl<A: ArmAdapter + ?Sized> Observer<ControlStep, A> for TraceRecorder {
    fn watches(&self, unit: Unit) -> bool {
        unit.index == self.repetition
    }
    fn step(&self, unit: Unit, step: &ControlStep, adapter: &A) {
        let mut traces = self
            .traces
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        traces
            .entry(unit.method)
            .or_insert_with(|| ControlTrace::new(adapter.name(), step.start))
            .push(step);
    }
}
