//! numpy in and out: inputs are copied once into owned `Vec<f32>` (converting other
//! float or integer dtypes), so the GIL can be released while Rust works on them; outputs
//! are float32 (float64 for weights, bool for masks) arrays that own their Rust buffer.

use numpy::ndarray::{ArrayD, IxDyn};
use numpy::prelude::*;
use numpy::{Element, PyArrayDyn, PyUntypedArray};
use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;

use crate::errors::{Kind, err};

/// An input array copied out of Python: row-major data and its shape.
#[derive(Debug, Clone)]
pub(crate) struct Input {
    pub data: Vec<f32>,
    pub shape: Vec<usize>,
}

/// Which dtypes an input accepts besides float32.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Accept {
    /// Floats and integers (inputs, observations, weights).
    Numbers,
    /// Floats, integers and bools (masks).
    NumbersAndBools,
}

static NUMPY: PyOnceLock<Py<PyModule>> = PyOnceLock::new();

fn numpy(py: Python<'_>) -> PyResult<&Bound<'_, PyModule>> {
    Ok(NUMPY
        .get_or_try_init(py, || py.import("numpy").map(Bound::unbind))?
        .bind(py))
}

/// Format a shape the way numpy prints it: `(3,)`, `(2, 4)`.
pub(crate) fn fmt_shape(shape: &[usize]) -> String {
    match shape {
        [n] => format!("({n},)"),
        _ => {
            let parts: Vec<String> = shape.iter().map(usize::to_string).collect();
            format!("({})", parts.join(", "))
        }
    }
}

fn copy_out<T: Element + Copy>(arr: &Bound<'_, PyArrayDyn<T>>) -> PyResult<(Vec<T>, Vec<usize>)> {
    let ro = arr.try_readonly()?;
    let shape = ro.shape().to_vec();
    // `as_slice` also accepts Fortran order, whose memory order is not row-major.
    let data = match ro.as_slice() {
        Ok(s) if arr.is_c_contiguous() => s.to_vec(),
        // Fortran order, or a strided view: walk it in logical (row-major) order.
        _ => ro.as_array().iter().copied().collect(),
    };
    Ok((data, shape))
}

/// Copy `obj` (a numpy array or anything `numpy.asarray` takes) as float32.
pub(crate) fn input(obj: &Bound<'_, PyAny>, what: &str, accept: Accept) -> PyResult<Input> {
    if let Ok(arr) = obj.cast::<PyArrayDyn<f32>>() {
        let (data, shape) = copy_out(arr)?;
        return Ok(Input { data, shape });
    }
    let py = obj.py();
    let np = numpy(py)?;
    let arr = match obj.cast::<PyUntypedArray>() {
        Ok(a) => a.clone(),
        Err(_) => np
            .call_method1("asarray", (obj,))?
            .cast_into::<PyUntypedArray>()?,
    };
    let dtype = arr.dtype();
    let ok = match dtype.kind() {
        b'f' | b'i' | b'u' => true,
        b'b' => accept == Accept::NumbersAndBools,
        _ => false,
    };
    if !ok {
        let allowed = match accept {
            Accept::Numbers => "a float or integer array",
            Accept::NumbersAndBools => "a float, integer or bool array",
        };
        return Err(err(
            Kind::Dtype,
            format!("{what}: expected {allowed} (float32 is used as is), got dtype {dtype}"),
        ));
    }
    let converted = arr.call_method1("astype", (np.getattr("float32")?,))?;
    let (data, shape) = copy_out(converted.cast::<PyArrayDyn<f32>>()?)?;
    Ok(Input { data, shape })
}

/// Copy `obj` as float64 (for the kinematics, which run in f64): floats and integers.
pub(crate) fn input_f64(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<(Vec<f64>, Vec<usize>)> {
    if let Ok(arr) = obj.cast::<PyArrayDyn<f64>>() {
        return copy_out(arr);
    }
    let x = input(obj, what, Accept::Numbers)?;
    // Re-read through numpy at float64 so float64 input keeps its precision.
    let np = numpy(obj.py())?;
    let converted = np.call_method1("asarray", (obj, np.getattr("float64")?))?;
    match converted.cast::<PyArrayDyn<f64>>() {
        Ok(arr) => copy_out(arr),
        Err(_) => Ok((x.data.into_iter().map(f64::from).collect(), x.shape)),
    }
}

/// A shape error naming what was expected and what was given.
pub(crate) fn shape_error(what: &str, expected: &str, got: &[usize]) -> PyErr {
    err(
        Kind::Shape,
        format!("{what}: expected shape {expected}, got {}", fmt_shape(got)),
    )
}

/// An input of shape `(n,)` or `(B, n)`: returns the batch size and whether it was 2-D.
pub(crate) fn vector_or_batch(x: &Input, what: &str, n: usize) -> PyResult<(usize, bool)> {
    match x.shape[..] {
        [m] if m == n => Ok((1, false)),
        [b, m] if m == n => Ok((b, true)),
        _ => Err(shape_error(what, &format!("({n},) or (B, {n})"), &x.shape)),
    }
}

/// An input of exactly `shape`.
pub(crate) fn exact(x: &Input, what: &str, shape: &[usize]) -> PyResult<()> {
    if x.shape == shape {
        Ok(())
    } else {
        Err(shape_error(what, &fmt_shape(shape), &x.shape))
    }
}

/// Apply `f(row index, input row, output row)` to every row of an `(n_in,)` or
/// `(B, n_in)` input with the GIL released; each row's output has `row_shape`, and the
/// result is `row_shape` or `(B, *row_shape)` accordingly. The one place that batches a
/// per-input Rust call (predictions, Jacobians) for Python.
pub(crate) fn map_rows<'py>(
    py: Python<'py>,
    x: &Input,
    n_in: usize,
    row_shape: &[usize],
    mut f: impl FnMut(usize, &[f32], &mut [f32]) -> smcd_core::Result<()> + Send,
) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
    use crate::errors::CoreResultExt;
    let (batch, batched) = vector_or_batch(x, "x", n_in)?;
    let per_row: usize = row_shape.iter().product();
    let out = py
        .detach(|| -> smcd_core::Result<Vec<f32>> {
            let mut out = vec![0.0; batch * per_row];
            for (b, (xb, ob)) in x
                .data
                .chunks_exact(n_in)
                .zip(out.chunks_exact_mut(per_row))
                .enumerate()
            {
                f(b, xb, ob)?;
            }
            Ok(out)
        })
        .py()?;
    let mut shape = Vec::with_capacity(row_shape.len() + 1);
    if batched {
        shape.push(batch);
    }
    shape.extend_from_slice(row_shape);
    Ok(output(py, out, &shape))
}

/// A new array of `shape` owning `data`.
pub(crate) fn output<'py, T: Element>(
    py: Python<'py>,
    data: Vec<T>,
    shape: &[usize],
) -> Bound<'py, PyArrayDyn<T>> {
    ArrayD::from_shape_vec(IxDyn(shape), data)
        .expect("output length matches its shape")
        .into_pyarray(py)
}
