//! The exception tree of `smcd` and the one place where `smcd_core::Error` becomes a
//! Python exception.
//!
//! ```text
//! SmcdError(Exception)
//! ├── ShapeError(SmcdError, ValueError)             a length or shape does not match
//! ├── NonFiniteError(SmcdError, ValueError)         NaN or infinity in an input
//! ├── InvalidParameterError(SmcdError, ValueError)  a setting out of range, a bad layout
//! ├── DtypeError(SmcdError, TypeError)              an array of a dtype smcd cannot use
//! ├── WeightsFileError(SmcdError)                   a weights file that cannot be read
//! └── DegenerateWeightsError(SmcdError)             every particle's likelihood non-finite
//! ```
//!
//! The classes derive from the matching built-in exception as well, so `except ValueError`
//! keeps working for code that does not know smcd. I/O failures stay `OSError` (with
//! `errno` and `filename`), as Python's own file functions raise them.

use std::path::Path;

use pyo3::exceptions::PyOSError;
use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;
use pyo3::types::{PyDict, PyTuple, PyType};
use smcd_core::Error;

/// The module the exception classes say they come from.
const MODULE: &str = "smcd._smcd";

/// Which exception class to raise.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Kind {
    Smcd,
    Shape,
    NonFinite,
    InvalidParameter,
    Dtype,
    WeightsFile,
    DegenerateWeights,
}

/// The classes, created once per interpreter.
#[derive(Debug)]
struct Classes {
    smcd: Py<PyType>,
    shape: Py<PyType>,
    non_finite: Py<PyType>,
    invalid_parameter: Py<PyType>,
    dtype: Py<PyType>,
    weights_file: Py<PyType>,
    degenerate_weights: Py<PyType>,
}

static CLASSES: PyOnceLock<Classes> = PyOnceLock::new();

fn new_class<'py>(
    py: Python<'py>,
    name: &str,
    bases: &[&Bound<'py, PyAny>],
    doc: &str,
) -> PyResult<Py<PyType>> {
    let dict = PyDict::new(py);
    dict.set_item("__module__", MODULE)?;
    dict.set_item("__doc__", doc)?;
    let bases = PyTuple::new(py, bases)?;
    let class = py.get_type::<PyType>().call1((name, bases, dict))?;
    Ok(class.cast_into::<PyType>()?.unbind())
}

fn create(py: Python<'_>) -> PyResult<Classes> {
    let exception = py.get_type::<pyo3::exceptions::PyException>().into_any();
    let value_error = py.get_type::<pyo3::exceptions::PyValueError>().into_any();
    let type_error = py.get_type::<pyo3::exceptions::PyTypeError>().into_any();
    let smcd = new_class(
        py,
        "SmcdError",
        &[&exception],
        "Base class of every error smcd raises (except OSError for files).",
    )?;
    let base = smcd.bind(py).clone().into_any();
    Ok(Classes {
        shape: new_class(
            py,
            "ShapeError",
            &[&base, &value_error],
            "An array or sequence has the wrong shape or length.",
        )?,
        non_finite: new_class(
            py,
            "NonFiniteError",
            &[&base, &value_error],
            "An input contains NaN or infinity.",
        )?,
        invalid_parameter: new_class(
            py,
            "InvalidParameterError",
            &[&base, &value_error],
            "A setting is out of range or a layout is not valid for the network.",
        )?,
        dtype: new_class(
            py,
            "DtypeError",
            &[&base, &type_error],
            "An array has a dtype smcd cannot convert to float32.",
        )?,
        weights_file: new_class(
            py,
            "WeightsFileError",
            &[&base],
            "A weights file is corrupt, incomplete or not an smcd-mlp/1 model.",
        )?,
        degenerate_weights: new_class(
            py,
            "DegenerateWeightsError",
            &[&base],
            "Every particle produced a non-finite likelihood; the step was not applied.",
        )?,
        smcd,
    })
}

/// The class for `kind`.
pub(crate) fn class(py: Python<'_>, kind: Kind) -> PyResult<Bound<'_, PyType>> {
    let c = CLASSES.get_or_try_init(py, || create(py))?;
    let class = match kind {
        Kind::Smcd => &c.smcd,
        Kind::Shape => &c.shape,
        Kind::NonFinite => &c.non_finite,
        Kind::InvalidParameter => &c.invalid_parameter,
        Kind::Dtype => &c.dtype,
        Kind::WeightsFile => &c.weights_file,
        Kind::DegenerateWeights => &c.degenerate_weights,
    };
    Ok(class.bind(py).clone())
}

/// Add every class to the module.
pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    for (name, kind) in [
        ("SmcdError", Kind::Smcd),
        ("ShapeError", Kind::Shape),
        ("NonFiniteError", Kind::NonFinite),
        ("InvalidParameterError", Kind::InvalidParameter),
        ("DtypeError", Kind::Dtype),
        ("WeightsFileError", Kind::WeightsFile),
        ("DegenerateWeightsError", Kind::DegenerateWeights),
    ] {
        m.add(name, class(py, kind)?)?;
    }
    Ok(())
}

/// An exception of class `kind` with `message`.
pub(crate) fn err(kind: Kind, message: impl Into<String>) -> PyErr {
    let message = message.into();
    Python::attach(|py| match class(py, kind) {
        Ok(class) => PyErr::from_type(class, message),
        Err(e) => e,
    })
}

/// Where a core error came from: a call, or reading a weights file.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Origin<'a> {
    Call,
    WeightsFile(Option<&'a Path>),
}

/// The one mapping from `smcd_core::Error` to Python.
pub(crate) fn map_error(error: Error, origin: Origin<'_>) -> PyErr {
    let message = error.to_string();
    let kind = match &error {
        Error::Io { path, source } => {
            let errno = source.raw_os_error().unwrap_or(0);
            // OSError(errno, strerror, filename) picks the subclass (FileNotFoundError, …).
            return PyOSError::new_err((errno, source.to_string(), path.display().to_string()));
        }
        Error::ShapeMismatch { .. } => Kind::Shape,
        Error::NonFinite { .. } => Kind::NonFinite,
        Error::InvalidSigma { .. }
        | Error::InvalidFlipProb { .. }
        | Error::InvalidEssThreshold { .. }
        | Error::ZeroParticles
        | Error::InvalidDropout { .. }
        | Error::MaskOutOfRange { .. }
        | Error::InvalidMaskLayout { .. }
        | Error::NoLayers
        | Error::EmptyMaskLayout
        | Error::InvalidArgument { .. } => Kind::InvalidParameter,
        Error::AllLikelihoodsNonFinite => Kind::DegenerateWeights,
        Error::MissingTensor { .. }
        | Error::UnexpectedTensor { .. }
        | Error::WrongDtype { .. }
        | Error::BadMetadata { .. }
        | Error::Safetensors(_) => Kind::WeightsFile,
        // `Error` is non-exhaustive: a variant added later is still an SmcdError.
        _ => Kind::Smcd,
    };
    match origin {
        Origin::Call => err(kind, message),
        // Anything wrong with a file's contents (a bad shape, layout or dropout rate
        // included) is a WeightsFileError.
        Origin::WeightsFile(Some(path)) => {
            err(Kind::WeightsFile, format!("{}: {message}", path.display()))
        }
        Origin::WeightsFile(None) => err(Kind::WeightsFile, message),
    }
}

/// `smcd_core::Result<T>` → `PyResult<T>` through [`map_error`].
pub(crate) trait CoreResultExt<T> {
    /// Map an error from a call.
    fn py(self) -> PyResult<T>;
}

impl<T> CoreResultExt<T> for smcd_core::Result<T> {
    fn py(self) -> PyResult<T> {
        self.map_err(|e| map_error(e, Origin::Call))
    }
}
