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
        | Error::InvalidStd { .. }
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

#[cfg(test)]
mod tests {
    use std::path::PathBuf;

    use pyo3::exceptions::{PyFileNotFoundError, PyTypeError, PyValueError};
    use pyo3::types::PyTypeMethods;

    use super::*;

    fn class_name(py: Python<'_>, e: &PyErr) -> String {
        e.get_type(py).name().unwrap().to_string()
    }

    #[test]
    fn every_core_error_maps_to_its_class() {
        Python::initialize();
        Python::attach(|py| {
            let shape = || Error::ShapeMismatch {
                what: "x".into(),
                expected: "2".into(),
                got: "3".into(),
            };
            let corrupt = smcd_core::MaskedMlp::from_safetensors_bytes(b"garbage").unwrap_err();
            assert!(matches!(corrupt, Error::Safetensors(_)));
            let cases: Vec<(Error, &str)> = vec![
                (shape(), "ShapeError"),
                (
                    Error::NonFinite {
                        what: "observation",
                        index: 1,
                        value: f64::NAN,
                    },
                    "NonFiniteError",
                ),
                (Error::InvalidSigma { value: 0.0 }, "InvalidParameterError"),
                (
                    Error::InvalidFlipProb { value: 2.0 },
                    "InvalidParameterError",
                ),
                (
                    Error::InvalidEssThreshold { value: 2.0 },
                    "InvalidParameterError",
                ),
                (Error::ZeroParticles, "InvalidParameterError"),
                (
                    Error::InvalidDropout { value: 1.0 },
                    "InvalidParameterError",
                ),
                (
                    Error::MaskOutOfRange {
                        index: 0,
                        value: 2.0,
                    },
                    "InvalidParameterError",
                ),
                (
                    Error::InvalidMaskLayout { reason: "r".into() },
                    "InvalidParameterError",
                ),
                (Error::NoLayers, "InvalidParameterError"),
                (Error::EmptyMaskLayout, "InvalidParameterError"),
                (
                    Error::InvalidArgument {
                        name: "mask",
                        reason: "r".into(),
                    },
                    "InvalidParameterError",
                ),
                (Error::AllLikelihoodsNonFinite, "DegenerateWeightsError"),
                (
                    Error::MissingTensor { name: "t".into() },
                    "WeightsFileError",
                ),
                (
                    Error::UnexpectedTensor { name: "t".into() },
                    "WeightsFileError",
                ),
                (
                    Error::WrongDtype {
                        name: "t".into(),
                        dtype: "F64".into(),
                    },
                    "WeightsFileError",
                ),
                (
                    Error::BadMetadata {
                        key: "k".into(),
                        reason: "r".into(),
                    },
                    "WeightsFileError",
                ),
                (corrupt, "WeightsFileError"),
            ];
            let smcd = class(py, Kind::Smcd).unwrap();
            for (error, name) in cases {
                let text = error.to_string();
                let e = map_error(error, Origin::Call);
                assert_eq!(class_name(py, &e), name);
                assert!(e.get_type(py).is_subclass(&smcd).unwrap());
                assert_eq!(e.value(py).to_string(), text);
            }
            // Value errors are ValueErrors, dtype errors TypeErrors.
            assert!(map_error(shape(), Origin::Call).is_instance_of::<PyValueError>(py));
            assert!(err(Kind::Dtype, "d").is_instance_of::<PyTypeError>(py));
            // In a weights file every content error is a WeightsFileError naming the file.
            let path = PathBuf::from("model.safetensors");
            let e = map_error(shape(), Origin::WeightsFile(Some(&path)));
            assert_eq!(class_name(py, &e), "WeightsFileError");
            assert!(e.value(py).to_string().starts_with("model.safetensors: "));
            // I/O errors are OSError subclasses with errno and filename.
            let io = Error::Io {
                path: path.clone(),
                source: std::io::Error::from_raw_os_error(2),
            };
            let e = map_error(io, Origin::WeightsFile(Some(&path)));
            // (Python's OSError(errno, …) constructor picks the subclass.)
            assert!(e.value(py).is_instance_of::<PyFileNotFoundError>());
            let filename = e.value(py).getattr("filename").unwrap();
            assert_eq!(filename.extract::<String>().unwrap(), "model.safetensors");
        });
    }
}
