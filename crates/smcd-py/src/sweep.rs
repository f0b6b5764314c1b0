//! Hyper-parameter sweeps of `smcd-sim` (`smcd.sweep` in Python): the spec, a local run,
//! and the pieces a distributed run is made of (plan, train a model, run one cell, append
//! a row, collect), so that `python/smcd/sweep.py` can send each cell to a Ray task that
//! calls the very same Rust cell function.
//!
//! Rows cross into Python as the JSON lines `sweep.jsonl` holds (serde_json writes every
//! f64 so that it reads back exactly), models as safetensors bytes. Every call that
//! computes releases the GIL. The functions are registered as `_sweep_*` attributes (not
//! in `__all__`); `SweepSpec` is re-exported by `smcd.sweep`.

use std::path::PathBuf;
use std::sync::Arc;

use pyo3::prelude::*;
use pyo3::types::{PyBool, PyBytes, PyDict, PyList, PyTuple, PyType};
use smcd_core::MaskedMlp;
use smcd_sim::sweep::{
    ModelSpec, NoSweepProgress, ParamKind, Protocol, RowWriter, Sampling, SweepDir, SweepRow,
    SweepSpec, Value, collect_rows, plan_sweep, read_rows, run_cell, run_sweep,
};

use crate::errors::{CoreResultExt, Kind, err};

/// A sweep: a protocol (`"train"`, `"filter"`, `"control"`), the values of its swept
/// parameters, all of the grid or a seeded sample of it, and a seed. Checked when made:
/// an unknown parameter, an empty list, a value listed twice or out of range raises
/// `InvalidParameterError` (a `ValueError`) naming the parameter.
#[pyclass(name = "SweepSpec", module = "smcd._smcd", frozen, eq)]
#[derive(Debug, Clone, PartialEq)]
pub struct PySweepSpec {
    pub(crate) inner: SweepSpec,
}

/// A Python number or string as a raw sweep value (checked against its parameter later).
fn value(name: &str, v: &Bound<'_, PyAny>) -> PyResult<Value> {
    if v.is_instance_of::<PyBool>() {
        return Err(err(
            Kind::InvalidParameter,
            format!("invalid argument {name}: expected numbers or names, got {v}"),
        ));
    }
    if let Ok(i) = v.extract::<i64>() {
        return Ok(Value::Int(i));
    }
    if let Ok(f) = v.extract::<f64>() {
        return Ok(Value::Float(f));
    }
    if let Ok(s) = v.extract::<String>() {
        return Ok(Value::Text(s));
    }
    Err(err(
        Kind::InvalidParameter,
        format!("invalid argument {name}: expected numbers or names, got {v}"),
    ))
}

/// A sweep value as a Python int, float or str.
fn to_py<'py>(py: Python<'py>, v: &Value) -> PyResult<Bound<'py, PyAny>> {
    Ok(match v {
        Value::Int(i) => i.into_pyobject(py)?.into_any(),
        Value::Float(f) => f.into_pyobject(py)?.into_any(),
        Value::Text(s) => s.into_pyobject(py)?.into_any(),
    })
}

fn json_loads<'py>(py: Python<'py>, text: &str) -> PyResult<Bound<'py, PyAny>> {
    py.import("json")?.call_method1("loads", (text,))
}

#[pymethods]
impl PySweepSpec {
    /// A sweep of `protocol` over `axes` (parameter name → a list of values, or one
    /// value); `axes=None` is the protocol's embedded default sweep, `{}` the single cell
    /// of defaults. `sample` runs that many cells of the grid drawn under `sample_seed`.
    #[new]
    #[pyo3(signature = (protocol, axes = None, *, sample = None, sample_seed = 0, seed = 0))]
    fn new(
        protocol: &str,
        axes: Option<&Bound<'_, PyDict>>,
        sample: Option<usize>,
        sample_seed: u64,
        seed: u64,
    ) -> PyResult<Self> {
        let protocol: Protocol = protocol.parse().py()?;
        let axes: Vec<(String, Vec<Value>)> = match axes {
            None => protocol
                .default_axes()
                .into_iter()
                .map(|(n, v)| (n.to_string(), v))
                .collect(),
            Some(d) => d
                .iter()
                .map(|(k, v)| {
                    let name: String = k.extract()?;
                    let values = if v.is_instance_of::<pyo3::types::PyString>() {
                        vec![value(&name, &v)?]
                    } else if let Ok(iter) = v.try_iter() {
                        iter.map(|x| value(&name, &x?))
                            .collect::<PyResult<Vec<_>>>()?
                    } else {
                        vec![value(&name, &v)?]
                    };
                    Ok((name, values))
                })
                .collect::<PyResult<_>>()?,
        };
        let sampling = match sample {
            None => Sampling::Grid,
            Some(cells) => Sampling::Random {
                cells,
                seed: sample_seed,
            },
        };
        Ok(PySweepSpec {
            inner: SweepSpec::new(protocol, axes, sampling, seed).py()?,
        })
    }

    /// The spec from its dict form (`to_dict`): `{"protocol": ..., "axes": {...},
    /// "sampling": {"kind": "grid"} | {"kind": "random", "cells": n, "seed": s}, "seed": s}`.
    #[staticmethod]
    fn from_dict(py: Python<'_>, spec: &Bound<'_, PyAny>) -> PyResult<Self> {
        let text: String = py
            .import("json")?
            .call_method1("dumps", (spec,))?
            .extract()?;
        Self::from_json(&text)
    }

    /// The spec from its JSON form (`to_json`).
    #[staticmethod]
    fn from_json(text: &str) -> PyResult<Self> {
        Ok(PySweepSpec {
            inner: SweepSpec::from_json(text).py()?,
        })
    }

    /// The JSON form.
    fn to_json(&self) -> String {
        self.inner.to_json()
    }

    /// The dict form.
    fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        json_loads(py, &self.inner.to_json())
    }

    /// The protocol's name.
    #[getter]
    fn protocol(&self) -> &'static str {
        self.inner.protocol().name()
    }

    /// The seed every cell runs under.
    #[getter]
    fn seed(&self) -> u64 {
        self.inner.seed()
    }

    /// The swept parameters and their values, in the protocol's order.
    #[getter]
    fn axes<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        for a in self.inner.axes() {
            let values = a
                .values
                .iter()
                .map(|v| to_py(py, v))
                .collect::<PyResult<Vec<_>>>()?;
            d.set_item(a.name, PyList::new(py, values)?)?;
        }
        Ok(d)
    }

    /// Number of cells the sweep runs.
    #[getter]
    fn n_cells(&self) -> usize {
        self.inner.cells().len()
    }

    /// The cells, in order: every parameter's value, by name.
    fn cells<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyList>> {
        let cells = PyList::empty(py);
        for c in self.inner.cells() {
            let d = PyDict::new(py);
            for (k, v) in &c.params {
                d.set_item(k, to_py(py, v)?)?;
            }
            cells.append(d)?;
        }
        Ok(cells)
    }

    /// Pickles as its JSON form (Ray sends specs to its workers this way).
    fn __reduce__<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        let from_json = py.get_type::<PySweepSpec>().getattr("from_json")?;
        PyTuple::new(
            py,
            [
                from_json,
                PyTuple::new(py, [self.inner.to_json()])?.into_any(),
            ],
        )
    }

    fn __repr__(&self) -> String {
        format!("SweepSpec.from_json({:?})", self.inner.to_json())
    }
}

fn sweep_dir(out: Option<PathBuf>) -> Option<SweepDir> {
    out.map(SweepDir::new)
}

/// Run `f` on a pool of `threads` workers (default: rayon's global pool).
fn with_threads<T: Send>(
    threads: Option<usize>,
    f: impl FnOnce() -> smcd_core::Result<T> + Send,
) -> PyResult<T> {
    match threads {
        None => f().py(),
        Some(0) => Err(err(
            Kind::InvalidParameter,
            "threads must be at least 1, got 0",
        )),
        Some(n) => rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()
            .map_err(|e| err(Kind::Smcd, format!("starting {n} worker threads: {e}")))?
            .install(f)
            .py(),
    }
}

fn row_json(row: &SweepRow) -> String {
    serde_json::to_string(row).expect("a row serialises")
}

fn parse_row(text: &str) -> PyResult<SweepRow> {
    serde_json::from_str(text).map_err(|e| {
        err(
            Kind::InvalidParameter,
            format!("invalid argument row: not a sweep row ({e})"),
        )
    })
}

/// Run `spec` here, on `threads` threads (default: every core): each distinct model
/// trained once, the cells in parallel, each row appended to `out/sweep.jsonl` as it
/// finishes (a sweep started again skips the rows already there). Returns every cell's
/// row as JSON, in the spec's order.
#[pyfunction(name = "_sweep_run")]
#[pyo3(signature = (spec, out = None, threads = None))]
fn run(
    py: Python<'_>,
    spec: &PySweepSpec,
    out: Option<PathBuf>,
    threads: Option<usize>,
) -> PyResult<Vec<String>> {
    let dir = sweep_dir(out);
    let outcome = py.detach(|| {
        with_threads(threads, || {
            run_sweep(&spec.inner, dir.as_ref(), &NoSweepProgress)
        })
    })?;
    Ok(outcome.rows.iter().map(row_json).collect())
}

/// What is left to do: `{"pending": [cell index], "models": [model key], "cached":
/// [bool], "cell_models": [[model index] per pending cell], "reused": n}`. With `out`,
/// `spec.json` is written and a partial last row of `sweep.jsonl` cut off.
#[pyfunction(name = "_sweep_plan")]
#[pyo3(signature = (spec, out = None))]
fn plan<'py>(
    py: Python<'py>,
    spec: &PySweepSpec,
    out: Option<PathBuf>,
) -> PyResult<Bound<'py, PyDict>> {
    let dir = sweep_dir(out);
    let plan = py
        .detach(|| {
            let plan = plan_sweep(&spec.inner, dir.as_ref())?;
            if let Some(d) = &dir {
                RowWriter::open(&d.rows_path())?;
            }
            Ok(plan)
        })
        .py()?;
    let d = PyDict::new(py);
    d.set_item("pending", plan.pending.clone())?;
    d.set_item(
        "models",
        plan.models.iter().map(|m| m.spec.key()).collect::<Vec<_>>(),
    )?;
    d.set_item(
        "cached",
        plan.models.iter().map(|m| m.cached).collect::<Vec<_>>(),
    )?;
    d.set_item("cell_models", plan.cell_models.clone())?;
    d.set_item("reused", plan.done.iter().flatten().count())?;
    Ok(d)
}

/// Train the model named by `key` (from `_sweep_plan`) on `threads` threads; its
/// safetensors bytes.
#[pyfunction(name = "_sweep_train_model")]
#[pyo3(signature = (key, threads = None))]
fn train_model<'py>(
    py: Python<'py>,
    key: &str,
    threads: Option<usize>,
) -> PyResult<Bound<'py, PyBytes>> {
    let spec = ModelSpec::from_key(key).py()?;
    let bytes = py.detach(|| with_threads(threads, || spec.train()?.to_safetensors_bytes()))?;
    Ok(PyBytes::new(py, &bytes))
}

/// The bytes of the model named by `key` in `out/models/`, or `None`.
#[pyfunction(name = "_sweep_cached_model")]
fn cached_model<'py>(
    py: Python<'py>,
    out: PathBuf,
    key: &str,
) -> PyResult<Option<Bound<'py, PyBytes>>> {
    let spec = ModelSpec::from_key(key).py()?;
    let bytes = py.detach(|| SweepDir::new(out).models().load_bytes(&spec));
    Ok(bytes.map(|b| PyBytes::new(py, &b)))
}

/// Keep the model named by `key` (safetensors bytes) in `out/models/`.
#[pyfunction(name = "_sweep_save_model")]
fn save_model(py: Python<'_>, out: PathBuf, key: &str, data: &[u8]) -> PyResult<()> {
    let spec = ModelSpec::from_key(key).py()?;
    let data = data.to_vec();
    py.detach(|| {
        let model = MaskedMlp::from_safetensors_bytes(&data)?;
        SweepDir::new(out).models().save(&spec, &model)
    })
    .py()
}

/// Run cell `index` of `spec` with its models (safetensors bytes, in the order of
/// `_sweep_plan`'s `cell_models`) on `threads` threads; the row as JSON.
#[pyfunction(name = "_sweep_run_cell")]
#[pyo3(signature = (spec, index, models, threads = None))]
fn run_one_cell(
    py: Python<'_>,
    spec: &PySweepSpec,
    index: usize,
    models: Vec<Vec<u8>>,
    threads: Option<usize>,
) -> PyResult<String> {
    let row = py.detach(|| {
        with_threads(threads, || {
            let models = models
                .iter()
                .map(|b| MaskedMlp::from_safetensors_bytes(b).map(Arc::new))
                .collect::<smcd_core::Result<Vec<_>>>()?;
            run_cell(&spec.inner, index, &models)
        })
    })?;
    Ok(row_json(&row))
}

/// Append one row (JSON, as `_sweep_run_cell` returns it) to `out/sweep.jsonl`.
#[pyfunction(name = "_sweep_append_row")]
fn append_row(py: Python<'_>, out: PathBuf, row: &str) -> PyResult<()> {
    let row = parse_row(row)?;
    py.detach(|| RowWriter::open(&SweepDir::new(out).rows_path())?.append(&row))
        .py()
}

/// The rows of `spec`'s cells among `rows` (JSON) and, with `out`, the rows already in
/// `out/sweep.jsonl` (those first), in the spec's order, each cell once.
#[pyfunction(name = "_sweep_collect")]
#[pyo3(signature = (spec, rows, out = None))]
fn collect(
    py: Python<'_>,
    spec: &PySweepSpec,
    rows: Vec<String>,
    out: Option<PathBuf>,
) -> PyResult<Vec<String>> {
    let new = rows
        .iter()
        .map(|r| parse_row(r))
        .collect::<PyResult<Vec<_>>>()?;
    let rows = py
        .detach(|| -> smcd_core::Result<Vec<SweepRow>> {
            let mut all = match &out {
                Some(o) => read_rows(&SweepDir::new(o).rows_path())?.rows,
                None => Vec::new(),
            };
            all.extend(new);
            Ok(collect_rows(&spec.inner, all))
        })
        .py()?;
    Ok(rows.iter().map(row_json).collect())
}

/// The parameters of `protocol`: one dict each with `name`, `aliases`, `kind` (`"int"`,
/// `"float"`, `"choice"`), `range` (as errors write it), `unit`, `doc`, `default` and
/// `sweep_default` (the embedded default sweep's values, or `None`).
#[pyfunction(name = "_sweep_parameters")]
fn parameters<'py>(py: Python<'py>, protocol: &str) -> PyResult<Bound<'py, PyList>> {
    let protocol: Protocol = protocol.parse().py()?;
    let out = PyList::empty(py);
    for p in protocol.params() {
        let d = PyDict::new(py);
        d.set_item("name", p.name)?;
        d.set_item("aliases", p.aliases.to_vec())?;
        d.set_item(
            "kind",
            match p.kind {
                ParamKind::Int { .. } => "int",
                ParamKind::Float { .. } => "float",
                ParamKind::Choice { .. } => "choice",
            },
        )?;
        d.set_item("range", p.kind.describe())?;
        d.set_item("unit", p.unit)?;
        d.set_item("doc", p.doc)?;
        d.set_item("default", to_py(py, &p.default_value())?)?;
        match p.sweep_default_values() {
            Some(values) => {
                let values = values
                    .iter()
                    .map(|v| to_py(py, v))
                    .collect::<PyResult<Vec<_>>>()?;
                d.set_item("sweep_default", PyList::new(py, values)?)?;
            }
            None => d.set_item("sweep_default", py.None())?,
        }
        out.append(d)?;
    }
    Ok(out)
}

/// The metrics of `protocol`: dicts with `name`, `doc` and `lower_is_better`, the one
/// figures show by default first.
#[pyfunction(name = "_sweep_metrics")]
fn metrics<'py>(py: Python<'py>, protocol: &str) -> PyResult<Bound<'py, PyList>> {
    let protocol: Protocol = protocol.parse().py()?;
    let out = PyList::empty(py);
    for m in protocol.metrics() {
        let d = PyDict::new(py);
        d.set_item("name", m.name)?;
        d.set_item("doc", m.doc)?;
        d.set_item("lower_is_better", m.lower_is_better)?;
        out.append(d)?;
    }
    Ok(out)
}

/// Register `SweepSpec`, `_sweep_protocols` and the `_sweep_*` functions (as attributes
/// only: they stay out of `__all__`, `smcd.sweep` re-exports them).
pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    let class: Bound<'_, PyType> = py.get_type::<PySweepSpec>();
    m.setattr("SweepSpec", class)?;
    m.setattr(
        "_sweep_protocols",
        PyTuple::new(py, Protocol::ALL.map(|p| p.name()))?,
    )?;
    for f in [
        wrap_pyfunction!(run, m)?,
        wrap_pyfunction!(plan, m)?,
        wrap_pyfunction!(train_model, m)?,
        wrap_pyfunction!(cached_model, m)?,
        wrap_pyfunction!(save_model, m)?,
        wrap_pyfunction!(run_one_cell, m)?,
        wrap_pyfunction!(append_row, m)?,
        wrap_pyfunction!(collect, m)?,
        wrap_pyfunction!(parameters, m)?,
        wrap_pyfunction!(metrics, m)?,
    ] {
        let name = f.getattr("__name__")?;
        m.setattr(name.cast::<pyo3::types::PyString>()?, &f)?;
    }
    Ok(())
}
