//! The trainer: `init_mlp`, `train_multitask`, `train_reptile` and `evaluate_mse` on
//! numpy data.

use pyo3::prelude::*;
use smcd_core::{
    Dataset, MaskedMlp, MultiTaskConfig, ReptileConfig, TrainProgress, TrainReport, train,
};

use crate::arrays::{self, Accept, Input, shape_error};
use crate::errors::{CoreResultExt, Kind, err};
use crate::model::{PyMaskedMlp, f32_to_py, parse_mask_layers};

/// What a training run did.
#[pyclass(name = "TrainReport", module = "smcd._smcd", frozen)]
#[derive(Debug, Clone)]
pub struct PyTrainReport {
    inner: TrainReport,
}

#[pymethods]
impl PyTrainReport {
    /// Mean training loss (dropout-mode MSE) of every epoch.
    #[getter]
    fn epoch_losses(&self) -> Vec<f64> {
        self.inner
            .epoch_losses
            .iter()
            .map(|&l| f32_to_py(l))
            .collect()
    }
    /// Training throughput, samples per second.
    #[getter]
    fn samples_per_s(&self) -> f64 {
        self.inner.samples_per_s
    }

    fn __repr__(&self) -> String {
        format!(
            "TrainReport(epochs={}, final_loss={}, samples_per_s={:.0})",
            self.inner.epoch_losses.len(),
            self.inner
                .epoch_losses
                .last()
                .map_or_else(|| "None".to_string(), |l| l.to_string()),
            self.inner.samples_per_s
        )
    }
}

/// A list of non-negative integers from any iterable (a list, a numpy integer array).
pub(crate) fn index_list(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<Vec<usize>> {
    let mut out = Vec::new();
    for item in obj.try_iter()? {
        let v: i64 = item?.extract()?;
        out.push(usize::try_from(v).map_err(|_| {
            err(
                Kind::InvalidParameter,
                format!("{what}: entries must be >= 0, got {v}"),
            )
        })?);
    }
    Ok(out)
}

/// `x` `(n, n_in)` and `y` `(n, n_out)` as a dataset for `model`.
fn dataset(
    model: &MaskedMlp,
    x: &Bound<'_, PyAny>,
    y: &Bound<'_, PyAny>,
    task_offsets: Option<&Bound<'_, PyAny>>,
) -> PyResult<Dataset> {
    dataset_of_widths(model.n_in(), model.n_out(), x, y, task_offsets)
}

/// `x` `(n, n_in)` and `y` `(n, n_out)` as a dataset (one task unless `task_offsets`).
pub(crate) fn dataset_of_widths(
    n_in: usize,
    n_out: usize,
    x: &Bound<'_, PyAny>,
    y: &Bound<'_, PyAny>,
    task_offsets: Option<&Bound<'_, PyAny>>,
) -> PyResult<Dataset> {
    let x: Input = arrays::input(x, "x", Accept::Numbers)?;
    let y: Input = arrays::input(y, "y", Accept::Numbers)?;
    let n = match x.shape[..] {
        [n, m] if m == n_in => n,
        _ => {
            return Err(shape_error(
                "x",
                &format!("(n, {n_in}) (n_in = {n_in})"),
                &x.shape,
            ));
        }
    };
    if y.shape[..] != [n, n_out] {
        return Err(shape_error(
            "y",
            &format!("({n}, {n_out}) (n_out = {n_out})"),
            &y.shape,
        ));
    }
    let offsets = match task_offsets.filter(|o| !o.is_none()) {
        Some(o) => index_list(o, "task_offsets")?,
        None => vec![0, n],
    };
    Dataset::new(x.data, y.data, n_in, n_out, offsets).py()
}

/// The trainer's progress hook: calls the Python callable `progress(epoch, epochs, loss)`
/// once per finished epoch (`epoch` counts from 1), reacquiring the GIL for the call. An
/// exception from the callable is kept (the first one) and later calls are skipped.
pub(crate) struct Hook<'a> {
    pub(crate) callback: Option<&'a Py<PyAny>>,
    pub(crate) error: Option<PyErr>,
}

impl Hook<'_> {
    pub(crate) fn call(&mut self, p: &TrainProgress) {
        let Some(cb) = self.callback else { return };
        if self.error.is_some() || p.done != p.per_epoch {
            return;
        }
        let result = Python::attach(|py| {
            cb.bind(py)
                .call1((p.epoch + 1, p.epochs, f32_to_py(p.loss)))
                .map(drop)
        });
        if let Err(e) = result {
            self.error = Some(e);
        }
    }
}

pub(crate) fn check_callable(progress: Option<&Bound<'_, PyAny>>) -> PyResult<Option<Py<PyAny>>> {
    match progress.filter(|p| !p.is_none()) {
        None => Ok(None),
        Some(p) if p.is_callable() => Ok(Some(p.clone().unbind())),
        Some(p) => Err(pyo3::exceptions::PyTypeError::new_err(format!(
            "progress: expected a callable or None, got {}",
            p.get_type().name()?
        ))),
    }
}

type Trainer<C> = fn(
    &mut MaskedMlp,
    &Dataset,
    &C,
    &mut dyn FnMut(&TrainProgress),
) -> smcd_core::Result<TrainReport>;

/// Train a copy of `model` with the GIL released; `(trained, report)`.
fn run<C: Sync>(
    py: Python<'_>,
    model: &PyMaskedMlp,
    data: Dataset,
    config: C,
    progress: Option<Py<PyAny>>,
    trainer: Trainer<C>,
) -> PyResult<(PyMaskedMlp, PyTrainReport)> {
    let mut trained = (*model.inner).clone();
    let (result, error) = py.detach(|| {
        let mut hook = Hook {
            callback: progress.as_ref(),
            error: None,
        };
        let result = trainer(&mut trained, &data, &config, &mut |p| hook.call(p));
        (result, hook.error)
    });
    if let Some(e) = error {
        return Err(e);
    }
    let report = result.py()?;
    Ok((
        PyMaskedMlp::from_core(trained),
        PyTrainReport { inner: report },
    ))
}

/// A network with PyTorch's default `nn.Linear` initialisation, deterministic under `seed`.
#[pyfunction]
#[pyo3(signature = (widths, *, activation = "relu", dropout = 0.5, mask_layers = None, seed = 0))]
#[pyo3(text_signature = "(widths, *, activation='relu', dropout=0.5, mask_layers='last', seed=0)")]
pub(crate) fn init_mlp(
    widths: &Bound<'_, PyAny>,
    activation: &str,
    dropout: f64,
    mask_layers: Option<&Bound<'_, PyAny>>,
    seed: u64,
) -> PyResult<PyMaskedMlp> {
    let widths = index_list(widths, "widths")?;
    let spec = match mask_layers.filter(|m| !m.is_none()) {
        Some(m) => parse_mask_layers(m)?,
        None => smcd_core::MaskSpec::Last,
    };
    let activation: smcd_core::Activation = activation.parse().py()?;
    let model = train::init_mlp(&widths, activation, dropout as f32, spec, seed).py()?;
    Ok(PyMaskedMlp::from_core(model))
}

/// Multi-task (pooled) minibatch Adam with dropout masks on a copy of `model`.
#[pyfunction]
#[pyo3(signature = (model, x, y, *, epochs = 100, batch_size = 64, lr = 1e-4, seed = 0, task_offsets = None, progress = None))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn train_multitask(
    py: Python<'_>,
    model: &PyMaskedMlp,
    x: &Bound<'_, PyAny>,
    y: &Bound<'_, PyAny>,
    epochs: usize,
    batch_size: usize,
    lr: f64,
    seed: u64,
    task_offsets: Option<&Bound<'_, PyAny>>,
    progress: Option<&Bound<'_, PyAny>>,
) -> PyResult<(PyMaskedMlp, PyTrainReport)> {
    let progress = check_callable(progress)?;
    let data = dataset(&model.inner, x, y, task_offsets)?;
    let config = MultiTaskConfig {
        epochs,
        batch_size,
        lr: lr as f32,
        seed,
    };
    run(py, model, data, config, progress, train::train_multitask)
}

/// Reptile (first-order meta-learning) over the tasks of `task_offsets`, on a copy of `model`.
#[pyfunction]
#[pyo3(signature = (
    model, x, y, *, task_offsets, epochs = 100, batch_size = 64, inner_lr = 0.02,
    inner_epochs = 1, outer_lr_start = 0.1, outer_lr_end = 0.0, seed = 0, progress = None
))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn train_reptile(
    py: Python<'_>,
    model: &PyMaskedMlp,
    x: &Bound<'_, PyAny>,
    y: &Bound<'_, PyAny>,
    task_offsets: &Bound<'_, PyAny>,
    epochs: usize,
    batch_size: usize,
    inner_lr: f64,
    inner_epochs: usize,
    outer_lr_start: f64,
    outer_lr_end: f64,
    seed: u64,
    progress: Option<&Bound<'_, PyAny>>,
) -> PyResult<(PyMaskedMlp, PyTrainReport)> {
    let progress = check_callable(progress)?;
    let data = dataset(&model.inner, x, y, Some(task_offsets))?;
    let config = ReptileConfig {
        epochs,
        batch_size,
        inner_lr: inner_lr as f32,
        inner_epochs,
        outer_lr_start: outer_lr_start as f32,
        outer_lr_end: outer_lr_end as f32,
        seed,
    };
    run(py, model, data, config, progress, train::train_reptile)
}

/// Eval-mode mean squared error of `model` on `x` `(n, n_in)`, `y` `(n, n_out)`.
#[pyfunction]
pub(crate) fn evaluate_mse(
    py: Python<'_>,
    model: &PyMaskedMlp,
    x: &Bound<'_, PyAny>,
    y: &Bound<'_, PyAny>,
) -> PyResult<f64> {
    let data = dataset(&model.inner, x, y, None)?;
    let model = &*model.inner;
    let mse = py
        .detach(|| train::evaluate_mse(model, &data, 0..data.len()))
        .py()?;
    Ok(f64::from(mse))
}
