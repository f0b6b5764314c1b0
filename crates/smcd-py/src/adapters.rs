//! `smcd.EvalAdapter` and `smcd.GdAdapter`: the baselines of the experiments, with the
//! same `observe` / `predict` / `jacobian` shape as `SmcdFilter`.

use std::sync::Arc;

use numpy::PyArrayDyn;
use pyo3::prelude::*;
use smcd_core::{Adapter, EvalAdapter, GdAdapter, GdConfig};

use crate::arrays::{self, Accept, exact};
use crate::errors::CoreResultExt;
use crate::model::{PyMaskedMlp, f32_to_py};

/// `GdConfig` from the keyword arguments shared by `GdAdapter` and the experiments (the
/// names parse as smcd-core parses them).
pub(crate) fn gd_config(
    lr: f64,
    steps: usize,
    window: usize,
    optimizer: &str,
    layers: &str,
) -> PyResult<GdConfig> {
    Ok(GdConfig {
        lr: lr as f32,
        steps,
        window,
        optimizer: optimizer.parse().py()?,
        layers: layers.parse().py()?,
    })
}

/// `observe(x, z)` with `x` `(n_in,)`, `z` `(n_out,)`; the GIL is released.
pub(crate) fn observe(
    adapter: &mut dyn Adapter,
    py: Python<'_>,
    x: &Bound<'_, PyAny>,
    z: &Bound<'_, PyAny>,
) -> PyResult<()> {
    let x = arrays::input(x, "x", Accept::Numbers)?;
    let z = arrays::input(z, "z", Accept::Numbers)?;
    exact(&x, "x", &[adapter.n_in()])?;
    exact(&z, "z", &[adapter.n_out()])?;
    py.detach(|| adapter.observe(&x.data, &z.data)).py()
}

/// `predict(x)`: `(n_in,)` → `(n_out,)`, `(B, n_in)` → `(B, n_out)`.
pub(crate) fn predict<'py>(
    adapter: &mut dyn Adapter,
    py: Python<'py>,
    x: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
    let (n_in, n_out) = (adapter.n_in(), adapter.n_out());
    let x = arrays::input(x, "x", Accept::Numbers)?;
    arrays::map_rows(py, &x, n_in, &[n_out], |_, xb, yb| {
        adapter.predict_into(xb, yb)
    })
}

/// `jacobian(x)`: `(n_in,)` → `(n_out, n_in)`, `(B, n_in)` → `(B, n_out, n_in)`.
pub(crate) fn jacobian<'py>(
    adapter: &mut dyn Adapter,
    py: Python<'py>,
    x: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
    let (n_in, n_out) = (adapter.n_in(), adapter.n_out());
    let x = arrays::input(x, "x", Accept::Numbers)?;
    arrays::map_rows(py, &x, n_in, &[n_out, n_in], |_, xb, jb| {
        adapter.jacobian_into(xb, jb)
    })
}

/// No adaptation: the network in eval mode (no dropout masks).
///
/// `observe` only checks its input (shape and finiteness); `predict` and `jacobian` are
/// `model.forward(x)` and `model.jacobian(x)`. The baseline "None" of the experiments.
#[pyclass(name = "EvalAdapter", module = "smcd._smcd")]
#[derive(Debug)]
pub struct PyEvalAdapter {
    model: Arc<smcd_core::MaskedMlp>,
    inner: EvalAdapter,
}

#[pymethods]
impl PyEvalAdapter {
    #[new]
    fn new(model: &PyMaskedMlp) -> Self {
        PyEvalAdapter {
            model: Arc::clone(&model.inner),
            inner: EvalAdapter::new(Arc::clone(&model.inner)),
        }
    }

    /// Check one observation: `x` `(n_in,)`, `z` `(n_out,)`. Nothing adapts.
    fn observe(
        &mut self,
        py: Python<'_>,
        x: &Bound<'_, PyAny>,
        z: &Bound<'_, PyAny>,
    ) -> PyResult<()> {
        observe(&mut self.inner, py, x, z)
    }

    /// Eval-mode prediction: `(n_in,)` → `(n_out,)`, `(B, n_in)` → `(B, n_out)`.
    fn predict<'py>(
        &mut self,
        py: Python<'py>,
        x: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        predict(&mut self.inner, py, x)
    }

    /// Eval-mode input Jacobian: `(n_in,)` → `(n_out, n_in)`, `(B, n_in)` → `(B, n_out, n_in)`.
    fn jacobian<'py>(
        &mut self,
        py: Python<'py>,
        x: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        jacobian(&mut self.inner, py, x)
    }

    /// Nothing to reset.
    fn reset(&mut self) -> PyResult<()> {
        self.inner.reset().py()
    }

    /// The network.
    #[getter]
    fn model(&self) -> PyMaskedMlp {
        PyMaskedMlp {
            inner: Arc::clone(&self.model),
        }
    }

    fn __repr__(&self) -> String {
        format!(
            "EvalAdapter(n_in={}, n_out={})",
            self.model.n_in(),
            self.model.n_out()
        )
    }
}

/// Online gradient descent on a copy of the network.
///
/// Each `observe(x, z)` stores the pair in a ring buffer of the last `window`
/// observations and takes `steps` optimiser steps (`"adam"` or `"sgd"`, learning rate
/// `lr`) on the eval-mode MSE over the buffer, updating every layer (`layers="all"`) or
/// the output layer only (`"last"`). `reset()` restores the initial network. Bad input
/// raises before anything changes.
#[pyclass(name = "GdAdapter", module = "smcd._smcd")]
#[derive(Debug)]
pub struct PyGdAdapter {
    inner: GdAdapter,
    config: GdConfig,
}

#[pymethods]
impl PyGdAdapter {
    #[new]
    #[pyo3(signature = (model, *, lr = 1e-3, steps = 1, window = 16, optimizer = "adam", layers = "all"))]
    fn new(
        model: &PyMaskedMlp,
        lr: f64,
        steps: usize,
        window: usize,
        optimizer: &str,
        layers: &str,
    ) -> PyResult<Self> {
        let config = gd_config(lr, steps, window, optimizer, layers)?;
        let inner = GdAdapter::new(Arc::clone(&model.inner), config.clone()).py()?;
        Ok(PyGdAdapter { inner, config })
    }

    /// Observe `x` `(n_in,)`, `z` `(n_out,)` and take the gradient steps.
    fn observe(
        &mut self,
        py: Python<'_>,
        x: &Bound<'_, PyAny>,
        z: &Bound<'_, PyAny>,
    ) -> PyResult<()> {
        observe(&mut self.inner, py, x, z)
    }

    /// Prediction of the adapted network: `(n_in,)` → `(n_out,)`, `(B, n_in)` → `(B, n_out)`.
    fn predict<'py>(
        &mut self,
        py: Python<'py>,
        x: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        predict(&mut self.inner, py, x)
    }

    /// Input Jacobian of the adapted network: `(n_in,)` → `(n_out, n_in)`,
    /// `(B, n_in)` → `(B, n_out, n_in)`.
    fn jacobian<'py>(
        &mut self,
        py: Python<'py>,
        x: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        jacobian(&mut self.inner, py, x)
    }

    /// Restore the initial network, clear the buffer and the optimiser state.
    fn reset(&mut self) -> PyResult<()> {
        self.inner.reset().py()
    }

    /// A copy of the adapted network.
    #[getter]
    fn model(&self) -> PyMaskedMlp {
        PyMaskedMlp::from_core(self.inner.model().clone())
    }
    /// Learning rate.
    #[getter]
    fn lr(&self) -> f64 {
        f32_to_py(self.config.lr)
    }
    /// Optimiser steps per observation.
    #[getter]
    fn steps(&self) -> usize {
        self.config.steps
    }
    /// Observations in the ring buffer.
    #[getter]
    fn window(&self) -> usize {
        self.config.window
    }
    /// `"adam"` or `"sgd"`.
    #[getter]
    fn optimizer(&self) -> String {
        self.config.optimizer.to_string()
    }
    /// `"all"` or `"last"`.
    #[getter]
    fn layers(&self) -> String {
        self.config.layers.to_string()
    }

    fn __repr__(&self) -> String {
        format!(
            "GdAdapter(lr={}, steps={}, window={}, optimizer={:?}, layers={:?})",
            self.lr(),
            self.steps(),
            self.window(),
            self.optimizer(),
            self.layers()
        )
    }
}
