//! The two-link arm task of `smcd-sim` (`smcd.two_link` in Python): kinematics, motor
//! babbling data, held-out trajectories and the two experiment protocols.
//!
//! The functions are registered on `smcd._smcd` as `_two_link_*`; `python/smcd/two_link.py`
//! re-exports them under their short names. They convert arguments, call smcd-sim (which
//! checks every setting) and map its errors; the methods and how each is built are
//! smcd-sim's (`ArmMethod`, `ArmMethodFactory`).

use std::sync::Arc;

use numpy::PyArrayDyn;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList, PyTuple};
use smcd_core::{FilterConfig, PredictMode};
use smcd_sim::experiments::{self, ControlExperimentConfig, LookaheadConfig};
use smcd_sim::methods::{
    AdaptationConfig, ArmMethod, ArmMethodFactory, LabelStyle, Models, Training,
};
use smcd_sim::protocol::{NoObserver, no_progress};
use smcd_sim::two_link::{
    BABBLING_STEP_STD_RAD, BabblingConfig, LinkLengths, OBS_NOISE_STD_M, TaskDistribution,
};
use smcd_sim::{ControlConfig, OraclePfConfig};

// The literal defaults of `babbling` and `heldout_trajectory` (literals so that Python sees
// them in the signature) are smcd-sim's constants.
const _: () = assert!(BABBLING_STEP_STD_RAD == 1.0 && OBS_NOISE_STD_M == 0.001);
const _: () =
    assert!(smcd_sim::control::DT_S == 0.05 && smcd_sim::control::TARGET_SPEED_RAD_S == 0.5);

use crate::adapters::gd_config;
use crate::arrays::{self, output, shape_error};
use crate::errors::CoreResultExt;
use crate::filter::SigmaArg;
use crate::model::PyMaskedMlp;
use crate::vrnn::PyVrnn;

fn links(l1: f64, l2: f64) -> PyResult<LinkLengths> {
    let links = LinkLengths::new(l1, l2);
    links.validate().py()?;
    Ok(links)
}

/// Joint angles `(2,)` or `(B, 2)`: the rows and whether it was 2-D.
fn joint_angles(q: &Bound<'_, PyAny>) -> PyResult<(Vec<f64>, usize, bool)> {
    let (data, shape) = arrays::input_f64(q, "q")?;
    match shape[..] {
        [2] => Ok((data, 1, false)),
        [b, 2] => Ok((data, b, true)),
        _ => Err(shape_error("q", "(2,) or (B, 2)", &shape)),
    }
}

/// End-effector position `[x, y]` at joint angles `q` `(2,)` → `(2,)`, `(B, 2)` → `(B, 2)`
/// (float64), for link lengths `l1`, `l2`.
#[pyfunction(name = "_two_link_end_effector")]
#[pyo3(signature = (q, l1 = 1.0, l2 = 1.0))]
fn end_effector<'py>(
    py: Python<'py>,
    q: &Bound<'py, PyAny>,
    l1: f64,
    l2: f64,
) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
    let arm = links(l1, l2)?;
    let (q, b, batched) = joint_angles(q)?;
    let out: Vec<f64> = q
        .chunks_exact(2)
        .flat_map(|q| arm.end_effector([q[0], q[1]]))
        .collect();
    let shape: &[usize] = if batched { &[b, 2] } else { &[2] };
    Ok(output(py, out, shape))
}

/// The Jacobian `d[x, y]/dq` (rows `[dx/dq1, dx/dq2]`, `[dy/dq1, dy/dq2]`): `(2,)` →
/// `(2, 2)`, `(B, 2)` → `(B, 2, 2)` (float64).
#[pyfunction(name = "_two_link_jacobian")]
#[pyo3(signature = (q, l1 = 1.0, l2 = 1.0))]
fn jacobian<'py>(
    py: Python<'py>,
    q: &Bound<'py, PyAny>,
    l1: f64,
    l2: f64,
) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
    let arm = links(l1, l2)?;
    let (q, b, batched) = joint_angles(q)?;
    let out: Vec<f64> = q
        .chunks_exact(2)
        .flat_map(|q| arm.jacobian([q[0], q[1]]).into_iter().flatten())
        .collect();
    let shape: &[usize] = if batched { &[b, 2, 2] } else { &[2, 2] };
    Ok(output(py, out, shape))
}

type Babbling<'py> = (
    Bound<'py, PyArrayDyn<f32>>,
    Bound<'py, PyArrayDyn<f32>>,
    Bound<'py, PyArrayDyn<i64>>,
);

/// A motor-babbling training set of `n_tasks` arms × `episodes` episodes × `steps` steps:
/// `(x, y, task_offsets)` with `x` the joint angles `(n, 2)`, `y` the observed end effector
/// `(n, 2)` (float32) and `task_offsets` `(n_tasks + 1,)` int64 (task `t` is rows
/// `task_offsets[t]:task_offsets[t + 1]`).
#[pyfunction(name = "_two_link_babbling")]
#[pyo3(signature = (n_tasks, episodes, steps, *, seed = 0, step_std = 1.0, obs_noise_std = 0.001))]
fn babbling(
    py: Python<'_>,
    n_tasks: usize,
    episodes: usize,
    steps: usize,
    seed: u64,
    step_std: f64,
    obs_noise_std: f64,
) -> PyResult<Babbling<'_>> {
    let config = BabblingConfig {
        n_tasks,
        episodes_per_task: episodes,
        steps_per_episode: steps,
        step_std_rad: step_std,
        obs_noise_std_m: obs_noise_std,
        tasks: TaskDistribution::default(),
        seed,
    };
    let data = py.detach(|| smcd_sim::babbling_dataset(&config)).py()?;
    let n = data.len();
    let offsets: Vec<i64> = (0..data.n_tasks())
        .map(|t| data.task_range(t).start as i64)
        .chain(std::iter::once(n as i64))
        .collect();
    Ok((
        output(py, data.x().to_vec(), &[n, 2]),
        output(py, data.y().to_vec(), &[n, 2]),
        output(py, offsets, &[data.n_tasks() + 1]),
    ))
}

/// Held-out task `index` under `seed`: a dict with its link lengths `l1`, `l2` and one
/// babbling trajectory of `steps` steps: `q` (joint angles), `obs` (noisy end effector)
/// and `truth` (noise-free end effector), each `(steps, 2)` float32.
#[pyfunction(name = "_two_link_heldout_trajectory")]
#[pyo3(signature = (seed, index, steps, *, step_std = 1.0, obs_noise_std = 0.001))]
fn heldout_trajectory<'py>(
    py: Python<'py>,
    seed: u64,
    index: usize,
    steps: usize,
    step_std: f64,
    obs_noise_std: f64,
) -> PyResult<Bound<'py, PyDict>> {
    let traj = smcd_sim::two_link::heldout_trajectory(
        seed,
        index,
        &TaskDistribution::default(),
        steps,
        step_std,
        obs_noise_std,
    )
    .py()?;
    let t = traj.len();
    let d = PyDict::new(py);
    d.set_item("l1", traj.links.l1_m)?;
    d.set_item("l2", traj.links.l2_m)?;
    d.set_item("q", output(py, traj.joint_angles_rad, &[t, 2]))?;
    d.set_item("obs", output(py, traj.end_effector_obs_m, &[t, 2]))?;
    d.set_item("truth", output(py, traj.end_effector_true_m, &[t, 2]))?;
    Ok(d)
}

/// The SMCD (MMSE prediction) and GD settings shared by both experiments (LV+N's estimate
/// is the default; the look-ahead grid sets its own).
#[allow(clippy::too_many_arguments)]
fn adaptation_config(
    n_particles: usize,
    flip_prob: f64,
    sigma_obs: SigmaArg,
    resampling: &str,
    ess_threshold: f64,
    filter_seed: u64,
    gd_lr: f64,
    gd_steps: usize,
    gd_window: usize,
    gd_optimizer: &str,
    gd_layers: &str,
) -> PyResult<AdaptationConfig> {
    Ok(AdaptationConfig {
        filter: FilterConfig {
            n_particles,
            flip_prob,
            sigma_obs: sigma_obs.into(),
            resampling: resampling.parse().py()?,
            ess_threshold,
            seed: filter_seed,
            ..Default::default()
        },
        predict_mode: PredictMode::Mmse,
        gd: gd_config(gd_lr, gd_steps, gd_window, gd_optimizer, gd_layers)?,
        latent_estimate: Default::default(),
    })
}

/// Both models of the experiments.
fn models(multitask: &PyMaskedMlp, reptile: &PyMaskedMlp) -> Models {
    Models::new(Arc::clone(&multitask.inner), Arc::clone(&reptile.inner))
}

/// The look-ahead grid on held-out arms for the six methods `M+S`, `M+N`, `M+G`, `R+S`,
/// `R+N`, `R+G` (multitask / Reptile model × SMCD / none / GD), and `LV+N` after them when
/// the latent-variable model `lv` is given (predicting with `lv_estimate`): one dict per
/// (method, burn-in, look-ahead) cell with keys `method`, `burn_in`, `lookahead`, `mse`,
/// `mse_std`.
#[pyfunction(name = "_two_link_lookahead_grid")]
#[pyo3(signature = (
    multitask, reptile, *, lv = None, lv_estimate = "posterior", n_tasks = 100,
    burn_in = vec![0, 5, 10, 20],
    lookahead = vec![1, 5, 10, 20], seed = 1, n_particles = 100, flip_prob = 0.01,
    sigma_obs = SigmaArg::Scalar(0.05), resampling = "systematic", ess_threshold = 1.0,
    filter_seed = 0, gd_lr = 1e-3, gd_steps = 1, gd_window = 16, gd_optimizer = "adam",
    gd_layers = "all"
))]
#[allow(clippy::too_many_arguments)]
fn lookahead_grid<'py>(
    py: Python<'py>,
    multitask: &PyMaskedMlp,
    reptile: &PyMaskedMlp,
    lv: Option<&PyVrnn>,
    lv_estimate: &str,
    n_tasks: usize,
    burn_in: Vec<usize>,
    lookahead: Vec<usize>,
    seed: u64,
    n_particles: usize,
    flip_prob: f64,
    sigma_obs: SigmaArg,
    resampling: &str,
    ess_threshold: f64,
    filter_seed: u64,
    gd_lr: f64,
    gd_steps: usize,
    gd_window: usize,
    gd_optimizer: &str,
    gd_layers: &str,
) -> PyResult<Bound<'py, PyList>> {
    let mut models = models(multitask, reptile);
    models.vrnn = lv.map(|v| Arc::clone(&v.inner));
    let factory = ArmMethodFactory {
        models,
        adaptation: AdaptationConfig {
            latent_estimate: lv_estimate.parse().py()?,
            ..adaptation_config(
                n_particles,
                flip_prob,
                sigma_obs,
                resampling,
                ess_threshold,
                filter_seed,
                gd_lr,
                gd_steps,
                gd_window,
                gd_optimizer,
                gd_layers,
            )?
        },
        oracle_pf: OraclePfConfig::default(),
    };
    let methods = factory.models.lookahead_methods();
    let config = LookaheadConfig {
        n_tasks,
        burn_in_steps: burn_in,
        lookahead_steps: lookahead,
        seed,
        ..Default::default()
    };
    let result = py
        .detach(|| experiments::lookahead_grid(&methods, &factory, &config, &no_progress))
        .py()?;
    let cells = PyList::empty(py);
    for c in result.cells {
        let d = PyDict::new(py);
        d.set_item("method", c.method)?;
        d.set_item("burn_in", c.burn_in_steps)?;
        d.set_item("lookahead", c.lookahead_steps)?;
        d.set_item("mse", c.mse)?;
        d.set_item("mse_std", c.mse_std)?;
        cells.append(d)?;
    }
    Ok(cells)
}

/// The adaptive control experiment (a target on a circle, a telescoping second link) for
/// the eight methods `Oracle`, `Oracle+PF`, `M+None`, `M+GD`, `M+SMCD`, `R+None`, `R+GD`,
/// `R+SMCD`: a dict method → `{"mean": (n_steps,), "std": (n_steps,)}` of the
/// end-effector error over `repetitions` runs (float64, metres). `dt_s` (s) and
/// `target_speed_rad_s` are the task's free choices; `feedback` is `"measured"` (the
/// measured end effector) or `"predicted"` (the model's estimate of it).
#[pyfunction(name = "_two_link_control_experiment")]
#[pyo3(signature = (
    multitask, reptile, *, repetitions = 1000, seed = 2, n_steps = 101, dt_s = 0.05,
    target_speed_rad_s = 0.5, feedback = "measured", n_particles = 100, flip_prob = 0.01, sigma_obs = SigmaArg::Scalar(0.05), resampling = "systematic",
    ess_threshold = 1.0, filter_seed = 0, gd_lr = 1e-3, gd_steps = 1, gd_window = 16,
    gd_optimizer = "adam", gd_layers = "all", pf_particles = 200, pf_walk_std = 0.02
))]
#[allow(clippy::too_many_arguments)]
fn control_experiment<'py>(
    py: Python<'py>,
    multitask: &PyMaskedMlp,
    reptile: &PyMaskedMlp,
    repetitions: usize,
    seed: u64,
    n_steps: usize,
    dt_s: f64,
    target_speed_rad_s: f64,
    feedback: &str,
    n_particles: usize,
    flip_prob: f64,
    sigma_obs: SigmaArg,
    resampling: &str,
    ess_threshold: f64,
    filter_seed: u64,
    gd_lr: f64,
    gd_steps: usize,
    gd_window: usize,
    gd_optimizer: &str,
    gd_layers: &str,
    pf_particles: usize,
    pf_walk_std: f64,
) -> PyResult<Bound<'py, PyDict>> {
    let factory = ArmMethodFactory {
        models: models(multitask, reptile),
        adaptation: adaptation_config(
            n_particles,
            flip_prob,
            sigma_obs,
            resampling,
            ess_threshold,
            filter_seed,
            gd_lr,
            gd_steps,
            gd_window,
            gd_optimizer,
            gd_layers,
        )?,
        oracle_pf: OraclePfConfig {
            n_particles: pf_particles,
            walk_std_m: pf_walk_std,
            ..Default::default()
        },
    };
    let methods = ArmMethod::control_methods(&Training::ALL);
    let config = ControlExperimentConfig {
        control: ControlConfig {
            n_steps,
            dt_s,
            target_speed_rad_s,
            feedback: feedback.parse().py()?,
            ..Default::default()
        },
        repetitions,
        seed,
    };
    let result = py
        .detach(|| {
            experiments::control_experiment(&methods, &factory, &config, &no_progress, &NoObserver)
        })
        .py()?;
    let out = PyDict::new(py);
    for m in result.methods {
        let n = m.mean_error_m.len();
        let d = PyDict::new(py);
        d.set_item("mean", output(py, m.mean_error_m, &[n]))?;
        d.set_item("std", output(py, m.std_error_m, &[n]))?;
        out.set_item(m.method, d)?;
    }
    Ok(out)
}

/// Register the `_two_link_*` functions and the method labels of both experiments, in
/// order (as attributes only: they stay out of `__all__`).
pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    for (name, methods, style) in [
        (
            "_two_link_lookahead_methods",
            ArmMethod::lookahead_methods(&Training::ALL),
            LabelStyle::Short,
        ),
        (
            "_two_link_control_methods",
            ArmMethod::control_methods(&Training::ALL),
            LabelStyle::Long,
        ),
    ] {
        let labels = PyTuple::new(py, methods.iter().map(|m| m.label(style)))?;
        m.setattr(name, labels)?;
    }
    m.setattr(
        "_two_link_latent_variable_method",
        ArmMethod::LatentVariable.label(LabelStyle::Short),
    )?;
    for f in [
        wrap_pyfunction!(end_effector, m)?,
        wrap_pyfunction!(jacobian, m)?,
        wrap_pyfunction!(babbling, m)?,
        wrap_pyfunction!(heldout_trajectory, m)?,
        wrap_pyfunction!(lookahead_grid, m)?,
        wrap_pyfunction!(control_experiment, m)?,
    ] {
        let name = f.getattr("__name__")?;
        m.setattr(name.cast::<pyo3::types::PyString>()?, &f)?;
    }
    Ok(())
}
