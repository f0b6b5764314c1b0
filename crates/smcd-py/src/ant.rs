//! The quadruped of `smcd-sim` (`smcd.ant` in Python) and the planners of `smcd-core`.
//!
//! `_AntCore` is one simulated robot (`python/smcd/ant.py` wraps it in the gymnasium API);
//! `Planner` runs CEM, MPPI or random shooting through a `MaskedMlp` dynamics model with
//! a linear reward on the predicted state delta. Both release the GIL while they compute.

use numpy::PyArrayDyn;
use pyo3::prelude::*;
use smcd_core::plan::{self, ActionBounds, LinearDeltaReward, Method, ModelRollout, PlanScratch};
use smcd_core::{Mask, MaskedMlp};
use smcd_sim::ant::{ACTION_DIM, AntConfig, AntEnv, Leg, OBS_DIM};

use crate::arrays::{self, Accept, exact, output};
use crate::errors::CoreResultExt;
use crate::model::PyMaskedMlp;

/// One quadruped (the core of `smcd.ant.AntEnv`).
#[pyclass(name = "_AntCore", module = "smcd._smcd")]
pub(crate) struct PyAntCore {
    env: AntEnv,
}

fn leg_arg(leg: Option<&Bound<'_, PyAny>>) -> PyResult<Option<Leg>> {
    let Some(leg) = leg.filter(|l| !l.is_none()) else {
        return Ok(None);
    };
    let text: String = leg.str()?.to_cow()?.into_owned();
    Ok(Some(text.parse().py()?))
}

#[pymethods]
impl PyAntCore {
    #[new]
    #[pyo3(signature = (cripple_leg = None, seed = 0))]
    fn new(cripple_leg: Option<&Bound<'_, PyAny>>, seed: u64) -> PyResult<Self> {
        let config = AntConfig {
            cripple: leg_arg(cripple_leg)?,
            ..AntConfig::default()
        };
        Ok(PyAntCore {
            env: AntEnv::new(config, seed).py()?,
        })
    }

    /// Reset (from the environment's own seed stream, or a fresh one for `seed`) and
    /// return the 41-value observation (float32).
    #[pyo3(signature = (seed = None))]
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        seed: Option<u64>,
    ) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        if let Some(seed) = seed {
            let config = self.env.config().clone();
            self.env = AntEnv::new(config, seed).py()?;
        }
        let env = &mut self.env;
        let obs = py.detach(|| env.reset());
        Ok(output(py, obs.to_vec(), &[OBS_DIM]))
    }

    /// One control step with `action` `(8,)`: `(observation, reward)`.
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        action: &Bound<'py, PyAny>,
    ) -> PyResult<(Bound<'py, PyArrayDyn<f32>>, f64)> {
        let a = arrays::input(action, "action", Accept::Numbers)?;
        exact(&a, "action", &[ACTION_DIM])?;
        let env = &mut self.env;
        let step = py.detach(|| env.step(&a.data)).py()?;
        Ok((
            output(py, step.observation.to_vec(), &[OBS_DIM]),
            step.reward,
        ))
    }

    /// The crippled leg's index, or `None`.
    #[getter]
    fn cripple_leg(&self) -> Option<usize> {
        self.env.cripple().map(Leg::index)
    }

    /// The torso's centre of mass (m).
    fn torso_com(&self) -> [f32; 3] {
        self.env.torso_com_m()
    }
}

/// A planner over action sequences of `horizon` steps of `action_dim` actions in
/// `[low, high]`: `method` is `"cem"`, `"mppi"` or `"rs"` with smcd-core's default
/// settings. Each `plan` call warm-starts from the previous solution shifted by one step.
#[pyclass(name = "Planner", module = "smcd._smcd")]
pub(crate) struct PyPlanner {
    planner: plan::Planner,
    scratch: PlanScratch<plan::RolloutScratch>,
}

#[pymethods]
impl PyPlanner {
    #[new]
    #[pyo3(signature = (method, horizon, action_dim, *, low = -1.0, high = 1.0, seed = 0))]
    fn new(
        method: &str,
        horizon: usize,
        action_dim: usize,
        low: f32,
        high: f32,
        seed: u64,
    ) -> PyResult<Self> {
        let method: Method = method.parse().py()?;
        let bounds = ActionBounds::new(vec![low; action_dim], vec![high; action_dim]).py()?;
        Ok(PyPlanner {
            planner: plan::Planner::new(method, horizon, bounds, seed).py()?,
            scratch: PlanScratch::default(),
        })
    }

    /// The first action `(A,)` of the best sequence from `state` `(S,)` through `model`
    /// (`[state, action] → state delta`, eval mode or one shared `mask`), maximising the
    /// sum over the horizon of `reward_weights · delta + reward_offset`.
    #[pyo3(signature = (model, state, reward_weights, reward_offset = 0.0, mask = None))]
    fn plan<'py>(
        &mut self,
        py: Python<'py>,
        model: &PyMaskedMlp,
        state: &Bound<'py, PyAny>,
        reward_weights: &Bound<'py, PyAny>,
        reward_offset: f32,
        mask: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        let m: &MaskedMlp = &model.inner;
        let state = arrays::input(state, "state", Accept::Numbers)?;
        exact(&state, "state", &[m.n_out()])?;
        let w = arrays::input(reward_weights, "reward_weights", Accept::Numbers)?;
        exact(&w, "reward_weights", &[m.n_out()])?;
        let mask = match mask.filter(|v| !v.is_none()) {
            None => None,
            Some(v) => {
                let v = arrays::input(v, "mask", Accept::NumbersAndBools)?;
                exact(&v, "mask", &[m.mask_dim()])?;
                Some(v.data)
            }
        };
        let reward = LinearDeltaReward::new(w.data, reward_offset).py()?;
        let (planner, scratch) = (&mut self.planner, &mut self.scratch);
        let action = py
            .detach(|| -> smcd_core::Result<Vec<f32>> {
                let mask = mask.as_deref().map_or(Mask::Eval, Mask::Shared);
                let objective = ModelRollout::new(m, mask, &state.data, &reward)?;
                Ok(planner.plan(&objective, scratch)?.to_vec())
            })
            .py()?;
        let n = action.len();
        Ok(output(py, action, &[n]))
    }

    /// The last call's whole solution `(horizon, A)`.
    fn solution<'py>(&self, py: Python<'py>) -> Bound<'py, PyArrayDyn<f32>> {
        let a = self.planner.bounds().dim();
        let s = self.planner.solution().to_vec();
        let h = s.len() / a;
        output(py, s, &[h, a])
    }

    /// Forget the previous solution (a new episode).
    fn reset(&mut self) {
        self.planner.reset();
    }

    /// The method's name.
    #[getter]
    fn method(&self) -> &'static str {
        self.planner.method().name()
    }
}

/// Register the classes on `smcd._smcd`.
pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    // Set, not added: `smcd.ant` re-exports these, so they stay out of `_smcd.__all__`
    // (which the top-level package mirrors), as the drone's classes do.
    let py = m.py();
    m.setattr("_AntCore", py.get_type::<PyAntCore>())?;
    m.setattr("Planner", py.get_type::<PyPlanner>())?;
    m.setattr("_ANT_OBS_DIM", OBS_DIM)?;
    m.setattr("_ANT_ACTION_DIM", ACTION_DIM)?;
    Ok(())
}
