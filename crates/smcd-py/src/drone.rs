//! The drone landing task of `smcd-sim` (`smcd.drone` in Python): the environment, the
//! scripted pilots, the operator population and its labelled dataset, and the study's two
//! protocols (look-ahead command RMSE and what the masks know).
//!
//! Settings cross the boundary as JSON text of smcd-sim's serde types (`EnvConfig`,
//! `ScenarioConfig`, `OperatorParams`, `DatasetConfig`, `DroneStudyConfig`), so their one
//! definition stays in smcd-sim; `python/smcd/drone.py` turns dicts into that text and back
//! and wraps the environment in gymnasium's API. Every computation releases the GIL.

use numpy::PyArrayDyn;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};
use serde::Serialize;
use serde::de::DeserializeOwned;
use smcd_core::rng::Rng;
use smcd_sim::drone::{
    COMMAND_DIM, COMMAND_NAMES, Command, DatasetConfig, DroneDataset, DroneEnv, DroneMethodFactory,
    DroneState, DroneStudyConfig, EnvConfig, OperatorParams, Pilot, STATE_DIM, STATE_NAMES,
    Scenario, ScenarioConfig, Split, drone_interpret, drone_lookahead, select_adaptation,
    train_models,
};
use smcd_sim::methods::{LearnedMethod, Training};

use crate::arrays::{self, Accept, output};
use crate::errors::{CoreResultExt, Kind, err};

/// `text` parsed as `what` (an `InvalidParameterError` naming it otherwise).
fn parse<T: DeserializeOwned>(text: &str, what: &str) -> PyResult<T> {
    serde_json::from_str(text).map_err(|e| err(Kind::InvalidParameter, format!("{what}: {e}")))
}

/// `value` as JSON text.
fn json<T: Serialize>(value: &T) -> String {
    serde_json::to_string(value).expect("smcd-sim's settings and results serialize")
}

fn split_of(name: &str) -> PyResult<Split> {
    Split::ALL
        .iter()
        .copied()
        // Its name (`known_heldout`) or its serde form (`KnownHeldout`, as the dataset's
        // trajectories carry it).
        .find(|s| s.name() == name || json(s).trim_matches('"') == name)
        .ok_or_else(|| {
            err(
                Kind::InvalidParameter,
                format!("split must be train, known_heldout or unknown (or Train, KnownHeldout, Unknown), got {name:?}"),
            )
        })
}

/// A `(4,)` command in `[-1, 1]` (clipped by the environment) from a numpy-like array.
fn command(action: &Bound<'_, PyAny>) -> PyResult<Command> {
    let a = arrays::input(action, "action", Accept::Numbers)?;
    arrays::exact(&a, "action", &[COMMAND_DIM])?;
    Ok(Command::from_array(std::array::from_fn(|i| a.data[i])))
}

/// A `(16,)` state from a numpy-like array, as the pilot reads it.
fn state(obs: &Bound<'_, PyAny>) -> PyResult<DroneState> {
    let s = arrays::input(obs, "observation", Accept::Numbers)?;
    arrays::exact(&s, "observation", &[STATE_DIM])?;
    if let Some(index) = s.data.iter().position(|v| !v.is_finite()) {
        return Err(smcd_core::Error::NonFinite {
            what: "observation",
            index,
            value: f64::from(s.data[index]),
        })
        .py();
    }
    DroneState::from_slice(&s.data).py()
}

/// The landing environment: one episode at a time, reset to a scenario (drawn from a
/// seed or given), stepped with the sticks. Wrapped by `smcd.drone.DroneLandingEnv`.
#[pyclass(name = "_DroneEnv", module = "smcd._smcd")]
#[derive(Debug)]
pub struct PyDroneEnv {
    inner: DroneEnv,
    scenarios: ScenarioConfig,
}

#[pymethods]
impl PyDroneEnv {
    /// An environment with `env_config` and `scenario_config` (JSON of smcd-sim's
    /// `EnvConfig` and `ScenarioConfig`), at the scenario of seed 0.
    #[new]
    fn new(py: Python<'_>, env_config: &str, scenario_config: &str) -> PyResult<Self> {
        let config: EnvConfig = parse(env_config, "env_config")?;
        let scenarios: ScenarioConfig = parse(scenario_config, "scenario_config")?;
        config.validate().py()?;
        scenarios.validate().py()?;
        let scenario = scenarios.sample(&mut Rng::from_seed(0));
        let inner = py.detach(|| DroneEnv::new(config, &scenario)).py()?;
        Ok(PyDroneEnv { inner, scenarios })
    }

    /// Reset to the scenario that `seed` draws; `(observation (16,), info JSON)`.
    fn reset_seeded<'py>(
        &mut self,
        py: Python<'py>,
        seed: u64,
    ) -> PyResult<(Bound<'py, PyArrayDyn<f32>>, String)> {
        let scenarios = self.scenarios;
        let inner = &mut self.inner;
        let (s, info) = py.detach(|| inner.reset_seeded(&scenarios, seed)).py()?;
        Ok((output(py, s.to_array().to_vec(), &[STATE_DIM]), json(&info)))
    }

    /// Reset to `scenario` (JSON of a `Scenario`); `(observation, info JSON)`.
    fn reset_to<'py>(
        &mut self,
        py: Python<'py>,
        scenario: &str,
    ) -> PyResult<(Bound<'py, PyArrayDyn<f32>>, String)> {
        let scenario: Scenario = parse(scenario, "scenario")?;
        let inner = &mut self.inner;
        let (s, info) = py.detach(|| inner.reset(&scenario)).py()?;
        Ok((output(py, s.to_array().to_vec(), &[STATE_DIM]), json(&info)))
    }

    /// Hold `action` `(4,)` for one control step: `(observation, reward, terminated,
    /// truncated, info JSON)`. A non-finite action, or a step after the end, raises and
    /// leaves the environment unchanged.
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        action: &Bound<'py, PyAny>,
    ) -> PyResult<(Bound<'py, PyArrayDyn<f32>>, f64, bool, bool, String)> {
        let c = command(action)?;
        let inner = &mut self.inner;
        let step = py.detach(|| inner.step(&c)).py()?;
        Ok((
            output(py, step.observation.to_array().to_vec(), &[STATE_DIM]),
            f64::from(step.reward),
            step.terminated,
            step.truncated,
            json(&step.info),
        ))
    }

    /// The drone's pose `[x, y, z, qx, qy, qz, qw]` (world frame, m).
    fn pose<'py>(&self, py: Python<'py>) -> Bound<'py, PyArrayDyn<f32>> {
        output(py, self.inner.drone_pose().to_array().to_vec(), &[7])
    }

    /// The current platform (JSON of a `Platform`).
    fn platform(&self) -> String {
        json(self.inner.platform())
    }

    /// The settings (JSON of the `EnvConfig`).
    fn config(&self) -> String {
        json(self.inner.config())
    }
}

/// A scripted pilot: `command(observation)` gives its sticks for the next step.
#[pyclass(name = "_DronePilot", module = "smcd._smcd")]
#[derive(Debug)]
pub struct PyDronePilot {
    inner: Pilot,
}

#[pymethods]
impl PyDronePilot {
    /// A pilot with `params` (JSON of `OperatorParams`) for `env_config`, its noise and
    /// delays drawn from the stream of `seed`.
    #[new]
    fn new(params: &str, env_config: &str, seed: u64) -> PyResult<Self> {
        let params: OperatorParams = parse(params, "params")?;
        let env: EnvConfig = parse(env_config, "env_config")?;
        Ok(PyDronePilot {
            inner: Pilot::new(params, &env, Rng::from_seed(seed)).py()?,
        })
    }

    /// The pilot of trajectory `index` of operator `operator_id` in `split` of the
    /// dataset with `config`: flown on that trajectory's scenario it replays it.
    #[staticmethod]
    fn of_trajectory(
        config: &str,
        operator_id: usize,
        split: &str,
        index: usize,
    ) -> PyResult<Self> {
        let config: DatasetConfig = parse(config, "config")?;
        config.validate().py()?;
        check_trajectory(&config, operator_id, split_of(split)?, index)?;
        Ok(PyDronePilot {
            inner: config.pilot(operator_id, split_of(split)?, index).py()?,
        })
    }

    /// The sticks `(4,)` for `observation` `(16,)`.
    fn command<'py>(
        &mut self,
        py: Python<'py>,
        observation: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        let s = state(observation)?;
        Ok(output(
            py,
            self.inner.command(&s).to_array().to_vec(),
            &[COMMAND_DIM],
        ))
    }

    /// The sticks `(4,)` for the state `env` is in, exactly as the dataset's pilots read
    /// it (`command` rebuilds the yaw from its sine and cosine, which can differ in the
    /// last bits).
    fn command_for<'py>(
        &mut self,
        py: Python<'py>,
        env: PyRef<'py, PyDroneEnv>,
    ) -> Bound<'py, PyArrayDyn<f32>> {
        let s = env.inner.state();
        output(
            py,
            self.inner.command(&s).to_array().to_vec(),
            &[COMMAND_DIM],
        )
    }

    /// The pilot's parameters (JSON of `OperatorParams`).
    fn params(&self) -> String {
        json(self.inner.params())
    }
}

fn check_trajectory(config: &DatasetConfig, id: usize, split: Split, index: usize) -> PyResult<()> {
    let per = match split {
        Split::Train => config.train_per_operator,
        Split::KnownHeldout => config.heldout_per_operator,
        Split::Unknown => config.unknown_per_operator,
    };
    let ok = id < config.n_operators() && config.is_known(id) == split.is_known() && index < per;
    if ok {
        Ok(())
    } else {
        Err(err(
            Kind::InvalidParameter,
            format!(
                "no trajectory {index} of operator {id} in split {} ({} known and {} unknown operators, {per} landings each)",
                split.name(),
                config.n_known_operators,
                config.n_unknown_operators
            ),
        ))
    }
}

/// The scenario of trajectory `index` of operator `operator_id` in `split` (JSON).
#[pyfunction(name = "_drone_scenario")]
fn scenario(config: &str, operator_id: usize, split: &str, index: usize) -> PyResult<String> {
    let config: DatasetConfig = parse(config, "config")?;
    config.validate().py()?;
    let split = split_of(split)?;
    check_trajectory(&config, operator_id, split, index)?;
    Ok(json(&config.scenario(operator_id, split, index)))
}

/// Every operator of the population of `config` (JSON of `DatasetConfig`): JSON of
/// `[{"id", "known", "params"}]`, known operators first.
#[pyfunction(name = "_drone_operators")]
fn operators(config: &str) -> PyResult<String> {
    let config: DatasetConfig = parse(config, "config")?;
    config.validate().py()?;
    // A struct, not `json!`: `json!` widens the f32 parameters to f64 text, while the
    // dataset's operators print as f32 (the same values, other digits).
    #[derive(Serialize)]
    struct Operator {
        id: usize,
        known: bool,
        params: OperatorParams,
    }
    let ops: Vec<Operator> = (0..config.n_operators())
        .map(|id| Operator {
            id,
            known: config.is_known(id),
            params: config.operator(id),
        })
        .collect();
    Ok(json(&ops))
}

/// The labelled dataset of `config`: a dict with `states` `(N, 16)`, `commands` `(N, 4)`,
/// `poses` `(N, 7)` (float32), `phase` `(N,)` (uint8, 0 approach / 1 descent), and the
/// JSON text of `operators` and `trajectories` (labels, outcome, step range each).
#[pyfunction(name = "_drone_dataset")]
fn dataset<'py>(py: Python<'py>, config: &str) -> PyResult<Bound<'py, PyDict>> {
    let config: DatasetConfig = parse(config, "config")?;
    let data = py
        .detach(|| DroneDataset::generate(&config, &|_, _| {}))
        .py()?;
    let n = data.n_steps();
    let d = PyDict::new(py);
    d.set_item(
        "states",
        output(py, data.states().to_vec(), &[n, STATE_DIM]),
    )?;
    d.set_item(
        "commands",
        output(py, data.commands().to_vec(), &[n, COMMAND_DIM]),
    )?;
    d.set_item("poses", output(py, data.poses().to_vec(), &[n, 7]))?;
    let phase: Vec<u8> = data.phase().iter().map(|p| p.code()).collect();
    d.set_item("phase", output(py, phase, &[n]))?;
    d.set_item("operators", json(&data.operators()))?;
    d.set_item("trajectories", json(&data.trajectories()))?;
    Ok(d)
}

/// The embedded default study (`"default"`) or the appendix's sizes (`"paper"`), as JSON.
#[pyfunction(name = "_drone_study_config")]
fn study_config(profile: &str) -> PyResult<String> {
    match profile {
        "default" => Ok(json(&DroneStudyConfig::default())),
        "paper" => Ok(json(&DroneStudyConfig::paper())),
        other => Err(err(
            Kind::InvalidParameter,
            format!("profile must be default or paper, got {other:?}"),
        )),
    }
}

/// The drone study of `config` (JSON of `DroneStudyConfig`) as `smcd drone run --config`
/// runs it: data, M and R, the selection of the filter and GD settings, the look-ahead
/// grid and what the masks know. JSON of `{"lookahead": [cells], "interpret": [rows],
/// "adaptation": chosen settings}`.
#[pyfunction(name = "_drone_study")]
fn study(py: Python<'_>, config: &str) -> PyResult<String> {
    let config: DroneStudyConfig = parse(config, "config")?;
    config.validate().py()?;
    py.detach(|| -> smcd_core::Result<String> {
        let data = DroneDataset::generate(&config.dataset, &|_, _| {})?;
        let (models, _) = train_models(&data, &config.models, &mut |_, _| {})?;
        let selection = select_adaptation(
            &models,
            &data,
            &config.selection,
            &config.lookahead,
            &|_, _| {},
        )?;
        let chosen = selection.chosen;
        let methods = LearnedMethod::lookahead_methods(&Training::ALL);
        let factory = DroneMethodFactory::new(&models, chosen.clone());
        let look = drone_lookahead(&methods, &factory, &data, &config.lookahead, &|_, _| {})?;
        let interp = drone_interpret(
            &models,
            &chosen.filter,
            &data,
            &config.interpret,
            &|_, _| {},
        )?;
        Ok(json(&serde_json::json!({
            "lookahead": look.cells,
            "interpret": interp.rows,
            "adaptation": chosen,
        })))
    })
    .py()
}

/// Register the drone's classes and functions on `smcd._smcd` as private attributes
/// (outside `__all__`: `smcd.drone` re-exports them).
pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.setattr("_drone_state_names", PyTuple::new(py, STATE_NAMES)?)?;
    m.setattr("_drone_command_names", PyTuple::new(py, COMMAND_NAMES)?)?;
    m.setattr("_DroneEnv", py.get_type::<PyDroneEnv>())?;
    m.setattr("_DronePilot", py.get_type::<PyDronePilot>())?;
    for f in [
        wrap_pyfunction!(scenario, m)?,
        wrap_pyfunction!(operators, m)?,
        wrap_pyfunction!(dataset, m)?,
        wrap_pyfunction!(study_config, m)?,
        wrap_pyfunction!(study, m)?,
    ] {
        let name = f.getattr("__name__")?;
        m.setattr(name.cast::<pyo3::types::PyString>()?, &f)?;
    }
    Ok(())
}
