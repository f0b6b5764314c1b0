//! The latent-variable baseline LV+N: `smcd.Vrnn` (the model, safetensors format
//! `smcd-vrnn/1`), `smcd.train_vrnn` (the ELBO with Adam, GIL released) and its
//! `smcd.VrnnTrainReport`, `smcd.evaluate_vrnn` (the bound on held-out data), and `smcd.VrnnAdapter` (the model with its latent inferred from
//! the observations, the same `observe` / `predict` / `jacobian` shape as the other
//! adapters).

use std::path::PathBuf;
use std::sync::Arc;

use numpy::PyArrayDyn;
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict, PyTuple};
use smcd_core::vrnn::{
    LatentEstimate, Vrnn, VrnnAdapter, VrnnConfig, VrnnTrainConfig, VrnnTrainReport, evaluate_vrnn,
    train_vrnn,
};
use smcd_core::{Adapter, Dataset};

use crate::adapters::{jacobian, observe, predict};
use crate::arrays::output;
use crate::errors::{CoreResultExt, Origin, map_error};
use crate::model::f32_to_py;
use crate::training::{Hook, check_callable, dataset_of_widths};

/// A variational recurrent network (VRNN) of the end effector `y` given the joint angles
/// `x`: a GRU state, a latent `z` with a learned prior, an encoder and a decoder.
///
/// `Vrnn(*, n_in=2, n_out=2, latent_dim=8, …, seed=0)` draws fresh weights
/// (deterministic under `seed`); train it with `train_vrnn`, run it with `VrnnAdapter`.
#[pyclass(name = "Vrnn", module = "smcd._smcd", frozen, eq)]
#[derive(Debug, Clone, PartialEq)]
pub struct PyVrnn {
    pub(crate) inner: Arc<Vrnn>,
}

impl PyVrnn {
    fn from_core(model: Vrnn) -> Self {
        PyVrnn {
            inner: Arc::new(model),
        }
    }
}

#[pymethods]
impl PyVrnn {
    #[new]
    #[pyo3(signature = (
        *, n_in = 2, n_out = 2, latent_dim = 8, state_dim = 64, feature_dim = 32,
        hidden_width = 64, hidden_layers = 2, activation = "relu", seed = 0
    ))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        n_in: usize,
        n_out: usize,
        latent_dim: usize,
        state_dim: usize,
        feature_dim: usize,
        hidden_width: usize,
        hidden_layers: usize,
        activation: &str,
        seed: u64,
    ) -> PyResult<Self> {
        let config = VrnnConfig {
            n_in,
            n_out,
            latent_dim,
            state_dim,
            feature_dim,
            hidden_width,
            hidden_layers,
            activation: activation.parse().py()?,
        };
        Ok(Self::from_core(Vrnn::init(config, seed).py()?))
    }

    /// Read a safetensors file (format `smcd-vrnn/1`).
    #[staticmethod]
    fn load(py: Python<'_>, path: PathBuf) -> PyResult<Self> {
        let result = py.detach(|| Vrnn::load(&path));
        result
            .map(Self::from_core)
            .map_err(|e| map_error(e, Origin::WeightsFile(Some(&path))))
    }

    /// Write a safetensors file (format `smcd-vrnn/1`).
    fn save(&self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        let model = Arc::clone(&self.inner);
        py.detach(move || model.save(&path)).py()
    }

    /// The safetensors bytes `save` would write.
    fn to_bytes<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyBytes>> {
        let bytes = self.inner.to_safetensors_bytes().py()?;
        Ok(PyBytes::new(py, &bytes))
    }

    /// A model from safetensors bytes.
    #[staticmethod]
    fn from_bytes(data: &[u8]) -> PyResult<Self> {
        Vrnn::from_safetensors_bytes(data)
            .map(Self::from_core)
            .map_err(|e| map_error(e, Origin::WeightsFile(None)))
    }

    /// Input width (`x`).
    #[getter]
    fn n_in(&self) -> usize {
        self.inner.n_in()
    }
    /// Output width (`y`).
    #[getter]
    fn n_out(&self) -> usize {
        self.inner.n_out()
    }
    /// Latent width (`z`).
    #[getter]
    fn latent_dim(&self) -> usize {
        self.inner.config().latent_dim
    }
    /// Recurrent state width (`h`).
    #[getter]
    fn state_dim(&self) -> usize {
        self.inner.config().state_dim
    }
    /// Width of each feature extractor's output.
    #[getter]
    fn feature_dim(&self) -> usize {
        self.inner.config().feature_dim
    }
    /// Width of the hidden layers of the prior, encoder and decoder.
    #[getter]
    fn hidden_width(&self) -> usize {
        self.inner.config().hidden_width
    }
    /// Hidden layers of the prior, encoder and decoder.
    #[getter]
    fn hidden_layers(&self) -> usize {
        self.inner.config().hidden_layers
    }
    /// `"relu"`, `"tanh"` or `"elu"`.
    #[getter]
    fn activation(&self) -> &'static str {
        self.inner.config().activation.name()
    }
    /// Number of parameters.
    #[getter]
    fn n_params(&self) -> usize {
        self.inner.n_params()
    }
    /// The decoder's observation noise `σ_y` per output, `(n_out,)` float32.
    #[getter]
    fn sigma_y<'py>(&self, py: Python<'py>) -> Bound<'py, PyArrayDyn<f32>> {
        let s = self.inner.sigma_y();
        let n = s.len();
        output(py, s, &[n])
    }
    /// Every tensor by its name in the weights file (`"gru.weight_hh"`, …), float32
    /// copies of their shapes.
    #[getter]
    fn tensors<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        for (name, shape, values) in self.inner.tensors() {
            d.set_item(name, output(py, values.to_vec(), shape))?;
        }
        Ok(d)
    }

    fn __repr__(&self) -> String {
        let c = self.inner.config();
        format!(
            "Vrnn(n_in={}, n_out={}, latent_dim={}, state_dim={}, feature_dim={}, hidden_width={}, hidden_layers={}, activation={:?})",
            c.n_in,
            c.n_out,
            c.latent_dim,
            c.state_dim,
            c.feature_dim,
            c.hidden_width,
            c.hidden_layers,
            c.activation.name()
        )
    }

    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyTuple>> {
        let py = slf.py();
        let bytes = slf.get().to_bytes(py)?;
        let ctor = py.get_type::<Self>().getattr("from_bytes")?;
        PyTuple::new(py, [ctor, PyTuple::new(py, [bytes])?.into_any()])
    }
}

/// What a VRNN training run did; every value is per step of a window, averaged over an
/// epoch.
#[pyclass(name = "VrnnTrainReport", module = "smcd._smcd", frozen)]
#[derive(Debug, Clone)]
pub struct PyVrnnTrainReport {
    inner: VrnnTrainReport,
}

#[pymethods]
impl PyVrnnTrainReport {
    /// The negative ELBO per step of every epoch (the loss minimised).
    #[getter]
    fn epoch_losses(&self) -> Vec<f64> {
        self.inner
            .epoch_losses
            .iter()
            .map(|&v| f32_to_py(v))
            .collect()
    }
    /// Its KL part per step of every epoch (near 0: the latent is not used).
    #[getter]
    fn epoch_kl(&self) -> Vec<f64> {
        self.inner.epoch_kl.iter().map(|&v| f32_to_py(v)).collect()
    }
    /// The decoder's squared error per output at the sampled latent, every epoch.
    #[getter]
    fn epoch_mse(&self) -> Vec<f64> {
        self.inner.epoch_mse.iter().map(|&v| f32_to_py(v)).collect()
    }
    /// Window steps per second over the whole run.
    #[getter]
    fn samples_per_s(&self) -> f64 {
        self.inner.samples_per_s
    }
    /// Wall time of every epoch, in seconds.
    #[getter]
    fn epoch_seconds(&self) -> Vec<f64> {
        self.inner.epoch_seconds.clone()
    }

    fn __repr__(&self) -> String {
        format!(
            "VrnnTrainReport(epochs={}, final_loss={}, final_kl={}, samples_per_s={:.0})",
            self.inner.epoch_losses.len(),
            self.inner
                .epoch_losses
                .last()
                .map_or_else(|| "None".to_string(), |l| l.to_string()),
            self.inner
                .epoch_kl
                .last()
                .map_or_else(|| "None".to_string(), |l| l.to_string()),
            self.inner.samples_per_s
        )
    }
}

/// Train a copy of `model` on the ELBO: windows of `seq_len` consecutive samples of one
/// task (`task_offsets`, as `train_multitask` takes them; the paper's `seq_len` is 2),
/// Adam at `lr`. Returns `(trained, report)`; `model` is unchanged. The GIL is released;
/// the result is the same for any number of threads.
#[pyfunction(name = "train_vrnn")]
#[pyo3(signature = (
    model, x, y, *, task_offsets = None, epochs = 200, batch_size = 64, lr = 1e-3,
    seq_len = 2, seed = 0, progress = None
))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn train_vrnn_py(
    py: Python<'_>,
    model: &PyVrnn,
    x: &Bound<'_, PyAny>,
    y: &Bound<'_, PyAny>,
    task_offsets: Option<&Bound<'_, PyAny>>,
    epochs: usize,
    batch_size: usize,
    lr: f64,
    seq_len: usize,
    seed: u64,
    progress: Option<&Bound<'_, PyAny>>,
) -> PyResult<(PyVrnn, PyVrnnTrainReport)> {
    let progress = check_callable(progress)?;
    let data: Dataset =
        dataset_of_widths(model.inner.n_in(), model.inner.n_out(), x, y, task_offsets)?;
    let config = VrnnTrainConfig {
        epochs,
        batch_size,
        lr: lr as f32,
        seq_len,
        seed,
    };
    let mut trained = (*model.inner).clone();
    let (result, error) = py.detach(|| {
        let mut hook = Hook {
            callback: progress.as_ref(),
            error: None,
        };
        let result = train_vrnn(&mut trained, &data, &config, &mut |p| hook.call(p));
        (result, hook.error)
    });
    if let Some(e) = error {
        return Err(e);
    }
    let report = result.py()?;
    Ok((
        PyVrnn::from_core(trained),
        PyVrnnTrainReport { inner: report },
    ))
}

/// The bound of `model` on `x`, `y` (tasks by `task_offsets`, one task if `None`), cut
/// into consecutive windows of `seq_len` samples from each task's start, with the latent
/// at the encoder's mean: a dict with `neg_elbo` and `kl` (per step), `recon_mse` (the
/// decoder's squared error per output) and `windows`. Deterministic; the GIL is released.
#[pyfunction(name = "evaluate_vrnn")]
#[pyo3(signature = (model, x, y, *, task_offsets = None, seq_len = 2))]
pub(crate) fn evaluate_vrnn_py<'py>(
    py: Python<'py>,
    model: &PyVrnn,
    x: &Bound<'py, PyAny>,
    y: &Bound<'py, PyAny>,
    task_offsets: Option<&Bound<'py, PyAny>>,
    seq_len: usize,
) -> PyResult<Bound<'py, PyDict>> {
    let data: Dataset =
        dataset_of_widths(model.inner.n_in(), model.inner.n_out(), x, y, task_offsets)?;
    let model = &*model.inner;
    let eval = py.detach(|| evaluate_vrnn(model, &data, seq_len)).py()?;
    let d = PyDict::new(py);
    d.set_item("neg_elbo", eval.neg_elbo)?;
    d.set_item("kl", eval.kl)?;
    d.set_item("recon_mse", eval.recon_mse)?;
    d.set_item("windows", eval.windows)?;
    Ok(d)
}

/// LV+N: a trained `Vrnn` whose latent and recurrent state are inferred from the
/// observations, its weights unchanged.
///
/// `observe(x, z)` runs the encoder and the recurrence on the newest observation;
/// `predict` and `jacobian` use the latent `estimate` names (`"posterior"`: the encoder's
/// mean at the newest observation, the appendix's reading; `"prior"`: the prior's mean for
/// the next step; `"recent:N"`: the prior's mean from a state that has seen only the last
/// `N` observations) and leave the state alone. `reset()` returns to the initial state.
#[pyclass(name = "VrnnAdapter", module = "smcd._smcd")]
#[derive(Debug)]
pub struct PyVrnnAdapter {
    inner: VrnnAdapter,
}

#[pymethods]
impl PyVrnnAdapter {
    #[new]
    #[pyo3(signature = (model, *, estimate = "posterior"))]
    fn new(model: &PyVrnn, estimate: &str) -> PyResult<Self> {
        let estimate: LatentEstimate = estimate.parse().py()?;
        let inner = VrnnAdapter::new(Arc::clone(&model.inner), estimate).py()?;
        Ok(PyVrnnAdapter { inner })
    }

    /// Observe `x` `(n_in,)`, `z` `(n_out,)`: update the state and the latent.
    fn observe(
        &mut self,
        py: Python<'_>,
        x: &Bound<'_, PyAny>,
        z: &Bound<'_, PyAny>,
    ) -> PyResult<()> {
        observe(&mut self.inner, py, x, z)
    }

    /// Prediction under the current latent: `(n_in,)` → `(n_out,)`, `(B, n_in)` →
    /// `(B, n_out)`.
    fn predict<'py>(
        &mut self,
        py: Python<'py>,
        x: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        predict(&mut self.inner, py, x)
    }

    /// Input Jacobian under the current latent: `(n_in,)` → `(n_out, n_in)`,
    /// `(B, n_in)` → `(B, n_out, n_in)`.
    fn jacobian<'py>(
        &mut self,
        py: Python<'py>,
        x: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        jacobian(&mut self.inner, py, x)
    }

    /// Back to the initial state (no observation).
    fn reset(&mut self) -> PyResult<()> {
        self.inner.reset().py()
    }

    /// The model.
    #[getter]
    fn model(&self) -> PyVrnn {
        PyVrnn {
            inner: Arc::clone(self.inner.model()),
        }
    }
    /// What predictions use: `"posterior"`, `"prior"` or `"recent:N"`.
    #[getter]
    fn estimate(&self) -> String {
        self.inner.estimate().to_string()
    }
    /// The latent the predictions use now, `(latent_dim,)` float32.
    #[getter]
    fn latent<'py>(&self, py: Python<'py>) -> Bound<'py, PyArrayDyn<f32>> {
        let z = self.inner.latent().to_vec();
        let n = z.len();
        output(py, z, &[n])
    }
    /// The recurrent state after the observations so far, `(state_dim,)` float32.
    #[getter]
    fn state<'py>(&self, py: Python<'py>) -> Bound<'py, PyArrayDyn<f32>> {
        let h = self.inner.state().to_vec();
        let n = h.len();
        output(py, h, &[n])
    }
    /// Observations since the last reset.
    #[getter]
    fn observations(&self) -> usize {
        self.inner.observations()
    }

    fn __repr__(&self) -> String {
        format!(
            "VrnnAdapter(estimate={:?}, observations={})",
            self.estimate(),
            self.observations()
        )
    }
}
