//! Experiment protocols as library code: the look-ahead prediction grid and the adaptive
//! control experiment of appendix A, returning plain [`Serialize`] result structs, so the
//! CLI only parses arguments and writes output, and Python runs the same protocols.
//!
//! Methods are given as a list of [`Method`]s, each a label and a factory of fresh
//! adapters; [`lookahead_methods`] and [`control_methods`] build the paper's standard
//! lists from a multi-task model (M) and a Reptile model (R).
//!
//! ## Determinism
//! Every task / repetition draws from streams keyed by the experiment seed and its index,
//! adapters get seeds derived from the same index (so methods see the same tasks, starts
//! and noise: paired comparisons), and statistics are reduced in index order. Results are
//! bit-identical for any number of threads. With the `parallel` feature the (method,
//! task) units run on the current rayon pool (choose it with `ThreadPool::install`).

use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};

use serde::{Deserialize, Serialize};
use smcd_core::rng::splitmix64;
use smcd_core::{
    Error, EvalAdapter, FilterConfig, GdAdapter, GdConfig, MaskedMlp, PredictMode, Result,
    SmcdAdapter, SmcdFilter,
};

use crate::control::{ControlConfig, ControlStart, ControlTrace, run_control};
use crate::oracle::{ArmAdapter, Oracle, OraclePf, OraclePfConfig};
use crate::two_link::{
    BABBLING_STEP_STD_RAD, OBS_NOISE_STD_M, TaskDistribution, heldout_trajectory, tag,
};

/// A progress callback: `(done, total)` work units, called from worker threads.
pub type Progress<'a> = &'a (dyn Fn(usize, usize) + Sync);

/// A progress callback that does nothing.
pub fn no_progress(_done: usize, _total: usize) {}

type Factory = dyn Fn(u64) -> Result<Box<dyn ArmAdapter>> + Send + Sync;

/// One adaptation method of an experiment: a label and a factory that builds a fresh
/// adapter from a seed (the experiment derives one seed per task or repetition).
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

/// `base` mixed with a per-unit seed.
fn mix(base: u64, seed: u64) -> u64 {
    splitmix64(base ^ splitmix64(seed))
}

impl Method {
    /// A method from a label and an adapter factory.
    pub fn new(
        label: impl Into<String>,
        make: impl Fn(u64) -> Result<Box<dyn ArmAdapter>> + Send + Sync + 'static,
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
    pub fn make(&self, seed: u64) -> Result<Box<dyn ArmAdapter>> {
        (self.make)(seed)
    }

    /// No adaptation: the eval-mode network.
    pub fn none(label: impl Into<String>, model: Arc<MaskedMlp>) -> Self {
        let label = label.into();
        let name = label.clone();
        Method::new(label, move |_| {
            Ok(Box::new(
                EvalAdapter::new(Arc::clone(&model)).with_label(name.clone()),
            ))
        })
    }

    /// Online gradient descent.
    pub fn gd(label: impl Into<String>, model: Arc<MaskedMlp>, config: GdConfig) -> Self {
        let label = label.into();
        let name = label.clone();
        Method::new(label, move |_| {
            Ok(Box::new(
                GdAdapter::new(Arc::clone(&model), config.clone())?.with_label(name.clone()),
            ))
        })
    }

    /// SMCD. Each unit's filter seed is `config.seed` mixed with the unit's seed.
    pub fn smcd(
        label: impl Into<String>,
        model: Arc<MaskedMlp>,
        config: FilterConfig,
        mode: PredictMode,
    ) -> Self {
        let label = label.into();
        let name = label.clone();
        Method::new(label, move |seed| {
            let cfg = FilterConfig {
                seed: mix(config.seed, seed),
                ..config.clone()
            };
            let filter = SmcdFilter::new(Arc::clone(&model), cfg)?;
            Ok(Box::new(
                SmcdAdapter::new(filter, mode).with_label(name.clone()),
            ))
        })
    }

    /// The true kinematics with the true current link lengths.
    pub fn oracle(label: impl Into<String>) -> Self {
        let label = label.into();
        let name = label.clone();
        Method::new(label, move |_| {
            Ok(Box::new(Oracle::default().with_label(name.clone())))
        })
    }

    /// A particle filter over the link lengths. Each unit's seed is `config.seed` mixed
    /// with the unit's seed.
    pub fn oracle_pf(label: impl Into<String>, config: OraclePfConfig) -> Self {
        let label = label.into();
        let name = label.clone();
        Method::new(label, move |seed| {
            let cfg = OraclePfConfig {
                seed: mix(config.seed, seed),
                ..config.clone()
            };
            Ok(Box::new(OraclePf::new(cfg)?.with_label(name.clone())))
        })
    }
}

/// The paper's look-ahead methods: `M+S`, `M+N`, `M+G`, `R+S`, `R+N`, `R+G` (multi-task /
/// Reptile model × SMCD (MMSE prediction) / no adaptation / gradient descent).
pub fn lookahead_methods(
    multitask: &Arc<MaskedMlp>,
    reptile: &Arc<MaskedMlp>,
    filter: &FilterConfig,
    gd: &GdConfig,
) -> Vec<Method> {
    let mut v = Vec::with_capacity(6);
    for (p, model) in [("M", multitask), ("R", reptile)] {
        v.push(Method::smcd(
            format!("{p}+S"),
            Arc::clone(model),
            filter.clone(),
            PredictMode::Mmse,
        ));
        v.push(Method::none(format!("{p}+N"), Arc::clone(model)));
        v.push(Method::gd(format!("{p}+G"), Arc::clone(model), gd.clone()));
    }
    v
}

/// The paper's control methods: `Oracle`, `Oracle+PF`, `M+None`, `M+GD`, `M+SMCD`,
/// `R+None`, `R+GD`, `R+SMCD`.
pub fn control_methods(
    multitask: &Arc<MaskedMlp>,
    reptile: &Arc<MaskedMlp>,
    filter: &FilterConfig,
    gd: &GdConfig,
    oracle_pf: &OraclePfConfig,
) -> Vec<Method> {
    let mut v = vec![
        Method::oracle("Oracle"),
        Method::oracle_pf("Oracle+PF", oracle_pf.clone()),
    ];
    for (p, model) in [("M", multitask), ("R", reptile)] {
        v.push(Method::none(format!("{p}+None"), Arc::clone(model)));
        v.push(Method::gd(format!("{p}+GD"), Arc::clone(model), gd.clone()));
        v.push(Method::smcd(
            format!("{p}+SMCD"),
            Arc::clone(model),
            filter.clone(),
            PredictMode::Mmse,
        ));
    }
    v
}

/// Run `f(0..n)` (in parallel with the `parallel` feature), keeping index order, calling
/// `progress` after each unit.
fn map_units<T: Send>(
    n: usize,
    progress: Progress<'_>,
    f: impl Fn(usize) -> Result<T> + Sync,
) -> Result<Vec<T>> {
    let done = AtomicUsize::new(0);
    let unit = |i: usize| {
        let r = f(i);
        progress(done.fetch_add(1, Ordering::Relaxed) + 1, n);
        r
    };
    #[cfg(feature = "parallel")]
    {
        use rayon::prelude::*;
        (0..n).into_par_iter().map(unit).collect()
    }
    #[cfg(not(feature = "parallel"))]
    {
        (0..n).map(unit).collect()
    }
}

/// Mean and population standard deviation, summed in order.
fn mean_std(xs: impl Iterator<Item = f64> + Clone) -> (f64, f64) {
    let n = xs.clone().count().max(1) as f64;
    let mean = xs.clone().sum::<f64>() / n;
    let var = xs.map(|x| (x - mean) * (x - mean)).sum::<f64>() / n;
    (mean, var.sqrt())
}

/// Settings of the look-ahead grid (DESIGN §6).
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

/// For each held-out task and each method: observe the first BS steps of a babbling
/// trajectory, freeze, predict the next LS steps; report the MSE per (method, BS, LS).
///
/// One pass per (method, task) serves every BS (predictions never change an adapter's
/// estimate). `progress` counts (method, task) units.
pub fn lookahead_grid(
    methods: &[Method],
    config: &LookaheadConfig,
    progress: Progress<'_>,
) -> Result<LookaheadResult> {
    let mut config = config.clone();
    config.burn_in_steps.sort_unstable();
    config.burn_in_steps.dedup();
    config.lookahead_steps.sort_unstable();
    config.lookahead_steps.dedup();
    config.tasks.validate()?;
    crate::two_link::check_nonneg("step_std_rad", config.step_std_rad)?;
    crate::two_link::check_nonneg("obs_noise_std_m", config.obs_noise_std_m)?;
    let invalid = |name, reason: &str| Error::InvalidArgument {
        name,
        reason: reason.into(),
    };
    if config.n_tasks == 0 {
        return Err(invalid("n_tasks", "must be at least 1"));
    }
    if config.burn_in_steps.is_empty() {
        return Err(invalid("burn_in_steps", "needs at least one entry"));
    }
    if config.lookahead_steps.is_empty() || config.lookahead_steps[0] == 0 {
        return Err(invalid(
            "lookahead_steps",
            "needs at least one entry, each >= 1",
        ));
    }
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
        );
        let mut adapter = methods[m].make(unit_seed(cfg.seed, t))?;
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
    let mut cells = Vec::with_capacity(methods.len() * bss.len() * lss.len());
    for (m, method) in methods.iter().enumerate() {
        let units = &per_unit[m * n_tasks..(m + 1) * n_tasks];
        for (bi, &bs) in bss.iter().enumerate() {
            for (li, &ls) in lss.iter().enumerate() {
                let c = bi * lss.len() + li;
                let (mse, mse_std) = mean_std(units.iter().map(|u| u[c]));
                cells.push(LookaheadCell {
                    method: method.label().to_string(),
                    burn_in_steps: bs,
                    lookahead_steps: ls,
                    mse,
                    mse_std,
                });
            }
        }
    }
    Ok(LookaheadResult {
        methods: methods.iter().map(|m| m.label().to_string()).collect(),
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
    /// Keep the full trace of repetition 0 of every method (for logs and plots).
    pub record_trace: bool,
}

impl Default for ControlExperimentConfig {
    fn default() -> Self {
        ControlExperimentConfig {
            control: ControlConfig::default(),
            repetitions: 1000,
            seed: 2,
            record_trace: false,
        }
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
    /// The full trace of repetition 0, if asked for.
    pub trace: Option<ControlTrace>,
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

/// The adaptive control experiment (appendix A.4): `repetitions` runs of
/// [`run_control`] for every method, mean ± std of the error per step. `progress`
/// counts (method, repetition) runs.
pub fn control_experiment(
    methods: &[Method],
    config: &ControlExperimentConfig,
    progress: Progress<'_>,
) -> Result<ControlResult> {
    config.control.validate()?;
    let reps = config.repetitions;
    if reps == 0 {
        return Err(Error::InvalidArgument {
            name: "repetitions",
            reason: "must be at least 1".into(),
        });
    }
    let runs = map_units(methods.len() * reps, progress, |u| {
        let (m, r) = (u / reps, u % reps);
        let start = control_start(config, r);
        let mut noise = tag::stream(config.seed, tag::CONTROL_START, r as u64, 1);
        let mut adapter = methods[m].make(unit_seed(config.seed, r))?;
        let trace = run_control(adapter.as_mut(), &config.control, &start, &mut noise)?;
        Ok(if r == 0 && config.record_trace {
            (trace.error_m.clone(), Some(trace))
        } else {
            (trace.error_m, None)
        })
    })?;
    let n = config.control.n_steps;
    let mut out = Vec::with_capacity(methods.len());
    let mut runs = runs.into_iter();
    for method in methods {
        let mine: Vec<_> = runs.by_ref().take(reps).collect();
        let (mut mean_error_m, mut std_error_m) = (Vec::with_capacity(n), Vec::with_capacity(n));
        for k in 0..n {
            let (m, s) = mean_std(mine.iter().map(|(e, _)| e[k]));
            mean_error_m.push(m);
            std_error_m.push(s);
        }
        let trace = mine.into_iter().find_map(|(_, t)| t);
        out.push(ControlMethodResult {
            method: method.label().to_string(),
            mean_error_m,
            std_error_m,
            trace,
        });
    }
    Ok(ControlResult {
        config: config.clone(),
        methods: out,
    })
}
