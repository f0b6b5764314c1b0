//! `smcd.MaskedMlp`: the network, from arrays, safetensors or PyTorch.

use std::path::PathBuf;
use std::sync::Arc;

use numpy::PyArrayDyn;
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict, PyString, PyTuple, PyType};
use smcd_core::{Activation, Layer, Mask, MaskSpec, MaskedMlp, Standardization, Workspace};

use crate::arrays::{self, Accept, Input, fmt_shape, output, shape_error, vector_or_batch};
use crate::errors::{CoreResultExt, Kind, Origin, err, map_error};

/// A dense network whose hidden activations can carry dropout masks.
///
/// `weights[i]` is the `(out_i, in_i)` matrix of dense layer `i`, `biases[i]` its
/// `(out_i,)` bias; the activation sits between layers (none after the last). Hidden
/// activation `k` (the output of layer `k`, `0 <= k <= L-2`) carries a mask when `k` is in
/// `mask_layers` (`"last"`: the last hidden activation, `"all"`: every one). A masked unit
/// `j` is multiplied by `m_j / (1 - dropout)` (inverted dropout, as PyTorch's `nn.Dropout`
/// in training mode); `mask=None` is eval mode.
#[pyclass(name = "MaskedMlp", module = "smcd._smcd", frozen, eq)]
#[derive(Debug, Clone, PartialEq)]
pub struct PyMaskedMlp {
    pub(crate) inner: Arc<MaskedMlp>,
}

/// A mask argument copied out of Python.
#[derive(Debug)]
pub(crate) enum MaskArg {
    Eval,
    Shared(Vec<f32>),
    PerSample(Vec<f32>),
}

impl MaskArg {
    pub(crate) fn as_mask(&self) -> Mask<'_> {
        match self {
            MaskArg::Eval => Mask::Eval,
            MaskArg::Shared(m) => Mask::Shared(m),
            MaskArg::PerSample(m) => Mask::PerSample(m),
        }
    }
}

/// Parse `mask=None | (D,) | (B, D)` for a batch of `batch` inputs (`batched`: `x` was 2-D).
fn mask_arg(
    mask: Option<&Bound<'_, PyAny>>,
    d: usize,
    batch: usize,
    batched: bool,
) -> PyResult<MaskArg> {
    let Some(mask) = mask.filter(|m| !m.is_none()) else {
        return Ok(MaskArg::Eval);
    };
    let m = arrays::input(mask, "mask", Accept::NumbersAndBools)?;
    match m.shape[..] {
        [n] if n == d => Ok(MaskArg::Shared(m.data)),
        [b, n] if batched && b == batch && n == d => Ok(MaskArg::PerSample(m.data)),
        _ => {
            let expected = if batched {
                format!("({d},) or ({batch}, {d}) (mask_dim = {d})")
            } else {
                format!("({d},) (mask_dim = {d})")
            };
            Err(shape_error("mask", &expected, &m.shape))
        }
    }
}

/// `mask_layers`: a name smcd-core's `MaskSpec` parses (`"last"`, `"all"`, …) or a list
/// of hidden activation indices.
pub(crate) fn parse_mask_layers(obj: &Bound<'_, PyAny>) -> PyResult<MaskSpec> {
    if let Ok(s) = obj.cast::<PyString>() {
        return s.to_cow()?.parse().py();
    }
    let mut layers = Vec::new();
    for item in obj.try_iter()? {
        let k: i64 = item?.extract()?;
        let k = usize::try_from(k).map_err(|_| {
            err(
                Kind::InvalidParameter,
                format!("mask_layers: indices must be >= 0, got {k}"),
            )
        })?;
        layers.push(k);
    }
    Ok(MaskSpec::Layers(layers))
}

/// The shortest decimal that reads back as the f32 (so 0.1 stays 0.1 in Python).
pub(crate) fn f32_to_py(v: f32) -> f64 {
    format!("{v}").parse().unwrap_or(f64::from(v))
}

impl PyMaskedMlp {
    pub(crate) fn from_core(model: MaskedMlp) -> Self {
        PyMaskedMlp {
            inner: Arc::new(model),
        }
    }
}

#[pymethods]
impl PyMaskedMlp {
    #[new]
    #[pyo3(signature = (weights, biases, *, dropout, mask_layers, activation = "relu"))]
    fn new(
        weights: &Bound<'_, PyAny>,
        biases: &Bound<'_, PyAny>,
        dropout: f64,
        mask_layers: &Bound<'_, PyAny>,
        activation: &str,
    ) -> PyResult<Self> {
        let activation: Activation = activation.parse().py()?;
        let spec = parse_mask_layers(mask_layers)?;
        let ws: Vec<Input> = weights
            .try_iter()?
            .enumerate()
            .map(|(i, w)| arrays::input(&w?, &format!("weights[{i}]"), Accept::Numbers))
            .collect::<PyResult<_>>()?;
        let bs: Vec<Input> = biases
            .try_iter()?
            .enumerate()
            .map(|(i, b)| arrays::input(&b?, &format!("biases[{i}]"), Accept::Numbers))
            .collect::<PyResult<_>>()?;
        if ws.len() != bs.len() {
            return Err(err(
                Kind::Shape,
                format!(
                    "weights and biases: expected one bias per weight, got {} weights and {} biases",
                    ws.len(),
                    bs.len()
                ),
            ));
        }
        let mut layers = Vec::with_capacity(ws.len());
        for (i, (w, b)) in ws.into_iter().zip(bs).enumerate() {
            let (n_out, n_in) = match w.shape[..] {
                [o, n] => (o, n),
                _ => return Err(shape_error(&format!("weights[{i}]"), "(out, in)", &w.shape)),
            };
            if i > 0 {
                let prev: &Layer = &layers[i - 1];
                if n_in != prev.n_out() {
                    return Err(shape_error(
                        &format!("weights[{i}]"),
                        &format!(
                            "(out, {}) to follow weights[{}] of shape {}",
                            prev.n_out(),
                            i - 1,
                            fmt_shape(&[prev.n_out(), prev.n_in()])
                        ),
                        &w.shape,
                    ));
                }
            }
            if b.shape != [n_out] {
                return Err(shape_error(
                    &format!("biases[{i}]"),
                    &fmt_shape(&[n_out]),
                    &b.shape,
                ));
            }
            layers.push(Layer::new(w.data, b.data, n_out, n_in).py()?);
        }
        let dropout = dropout as f32;
        Ok(Self::from_core(
            MaskedMlp::new(layers, activation, dropout, spec).py()?,
        ))
    }

    /// Read a safetensors file (format `smcd-mlp/1`).
    #[staticmethod]
    fn load(py: Python<'_>, path: PathBuf) -> PyResult<Self> {
        let result = py.detach(|| MaskedMlp::load(&path));
        result
            .map(Self::from_core)
            .map_err(|e| map_error(e, Origin::WeightsFile(Some(&path))))
    }

    /// Write a safetensors file (format `smcd-mlp/1`).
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
        MaskedMlp::from_safetensors_bytes(data)
            .map(Self::from_core)
            .map_err(|e| map_error(e, Origin::WeightsFile(None)))
    }

    /// A model from a PyTorch `nn.Sequential` (Linear, ReLU/Tanh/ELU, Dropout) or a
    /// state dict of one (`0.weight`, `0.bias`, `3.weight`, …).
    #[classmethod]
    #[pyo3(signature = (obj, *, mask_layers = None, dropout = None, activation = None))]
    fn from_torch(
        _cls: &Bound<'_, PyType>,
        obj: &Bound<'_, PyAny>,
        mask_layers: Option<&Bound<'_, PyAny>>,
        dropout: Option<f64>,
        activation: Option<&str>,
    ) -> PyResult<Self> {
        let py = obj.py();
        let helper = py.import("smcd._torch")?;
        let parts = helper.call_method1("extract", (obj, mask_layers, dropout, activation))?;
        let (weights, biases, dropout, mask_layers, activation): (
            Bound<'_, PyAny>,
            Bound<'_, PyAny>,
            f64,
            Bound<'_, PyAny>,
            String,
        ) = parts.extract()?;
        Self::new(&weights, &biases, dropout, &mask_layers, &activation)
    }

    /// Forward `x` of shape `(n_in,)` or `(B, n_in)`; `mask` is `None` (eval mode), a
    /// `(mask_dim,)` mask for every row, or `(B, mask_dim)` masks, values in [0, 1].
    #[pyo3(signature = (x, mask = None))]
    fn forward<'py>(
        &self,
        py: Python<'py>,
        x: &Bound<'py, PyAny>,
        mask: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        let model = &*self.inner;
        let x = arrays::input(x, "x", Accept::Numbers)?;
        let (batch, batched) = vector_or_batch(&x, "x", model.n_in())?;
        let mask = mask_arg(mask, model.mask_dim(), batch, batched)?;
        let y = py
            .detach(|| model.forward(&x.data, batch, mask.as_mask()))
            .py()?;
        let shape = if batched {
            vec![batch, model.n_out()]
        } else {
            vec![model.n_out()]
        };
        Ok(output(py, y, &shape))
    }

    /// The standardisation the model applies around its layers, as a dict of float32
    /// arrays `in_mean`, `in_std` `(n_in,)`, `out_mean`, `out_std` `(n_out,)`, or `None`.
    /// `forward` and `jacobian` take and return raw units; see `with_standardization`.
    #[getter]
    fn standardization<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        let Some(st) = self.inner.standardization() else {
            return Ok(None);
        };
        let d = PyDict::new(py);
        for (k, v) in [
            ("in_mean", st.in_mean()),
            ("in_std", st.in_std()),
            ("out_mean", st.out_mean()),
            ("out_std", st.out_std()),
        ] {
            d.set_item(k, output(py, v.to_vec(), &[v.len()]))?;
        }
        Ok(Some(d))
    }

    /// A copy computing `net((x - in_mean) / in_std) * out_std + out_mean`, the
    /// statistics saved with the weights (`in_std`, `out_std` > 0); all four `None`
    /// removes the standardisation.
    #[pyo3(signature = (in_mean = None, in_std = None, out_mean = None, out_std = None))]
    fn with_standardization(
        &self,
        in_mean: Option<&Bound<'_, PyAny>>,
        in_std: Option<&Bound<'_, PyAny>>,
        out_mean: Option<&Bound<'_, PyAny>>,
        out_std: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let model = (*self.inner).clone();
        let st = match (in_mean, in_std, out_mean, out_std) {
            (None, None, None, None) => None,
            (Some(a), Some(b), Some(c), Some(d)) => {
                let (n_in, n_out) = (model.n_in(), model.n_out());
                let mut v = Vec::with_capacity(4);
                for (name, obj, n) in [
                    ("in_mean", a, n_in),
                    ("in_std", b, n_in),
                    ("out_mean", c, n_out),
                    ("out_std", d, n_out),
                ] {
                    let x = arrays::input(obj, name, Accept::Numbers)?;
                    arrays::exact(&x, name, &[n])?;
                    v.push(x.data);
                }
                let [a, b, c, d]: [Vec<f32>; 4] = v.try_into().expect("four statistics");
                Some(Standardization::new(a, b, c, d).py()?)
            }
            _ => {
                return Err(err(
                    Kind::InvalidParameter,
                    "with_standardization: give all four of in_mean, in_std, out_mean, out_std, or none",
                ));
            }
        };
        Ok(PyMaskedMlp::from_core(model.with_standardization(st).py()?))
    }

    /// The input Jacobian: `(n_in,)` → `(n_out, n_in)`, `(B, n_in)` → `(B, n_out, n_in)`.
    #[pyo3(signature = (x, mask = None))]
    fn jacobian<'py>(
        &self,
        py: Python<'py>,
        x: &Bound<'py, PyAny>,
        mask: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        let model = &*self.inner;
        let (n_in, n_out, d) = (model.n_in(), model.n_out(), model.mask_dim());
        let x = arrays::input(x, "x", Accept::Numbers)?;
        let (batch, batched) = vector_or_batch(&x, "x", n_in)?;
        let mask = mask_arg(mask, d, batch, batched)?;
        let mut ws = Workspace::default();
        arrays::map_rows(py, &x, n_in, &[n_out, n_in], |b, xb, jb| {
            let m = match &mask {
                MaskArg::PerSample(m) => Mask::Shared(&m[b * d..(b + 1) * d]),
                other => other.as_mask(),
            };
            model.input_jacobian_into(xb, m, jb, &mut ws)
        })
    }

    /// Mask dimension `D` (the summed width of the masked activations).
    #[getter]
    fn mask_dim(&self) -> usize {
        self.inner.mask_dim()
    }
    /// Input width.
    #[getter]
    fn n_in(&self) -> usize {
        self.inner.n_in()
    }
    /// Output width.
    #[getter]
    fn n_out(&self) -> usize {
        self.inner.n_out()
    }
    /// Widths from input to output, e.g. `[2, 256, 256, 2]`.
    #[getter]
    fn layer_sizes(&self) -> Vec<usize> {
        let layers = self.inner.layers();
        std::iter::once(layers[0].n_in())
            .chain(layers.iter().map(Layer::n_out))
            .collect()
    }
    /// Training dropout rate `p`.
    #[getter]
    fn dropout(&self) -> f64 {
        f32_to_py(self.inner.dropout())
    }
    /// Hidden activations that carry a mask.
    #[getter]
    fn mask_layers(&self) -> Vec<usize> {
        self.inner.layout().layers()
    }
    /// `"relu"`, `"tanh"` or `"elu"`.
    #[getter]
    fn activation(&self) -> &'static str {
        self.inner.activation().name()
    }
    /// Weight matrices, `(out_i, in_i)` float32 copies.
    #[getter]
    fn weights<'py>(&self, py: Python<'py>) -> Vec<Bound<'py, PyArrayDyn<f32>>> {
        self.inner
            .layers()
            .iter()
            .map(|l| output(py, l.weight().to_vec(), &[l.n_out(), l.n_in()]))
            .collect()
    }
    /// Biases, `(out_i,)` float32 copies.
    #[getter]
    fn biases<'py>(&self, py: Python<'py>) -> Vec<Bound<'py, PyArrayDyn<f32>>> {
        self.inner
            .layers()
            .iter()
            .map(|l| output(py, l.bias().to_vec(), &[l.n_out()]))
            .collect()
    }

    fn __repr__(&self) -> String {
        let sizes: Vec<String> = self.layer_sizes().iter().map(usize::to_string).collect();
        format!(
            "MaskedMlp({}, activation={:?}, dropout={}, mask_layers={:?})",
            sizes.join(" -> "),
            self.activation(),
            self.dropout(),
            self.mask_layers()
        )
    }

    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyTuple>> {
        let py = slf.py();
        let bytes = slf.get().to_bytes(py)?;
        let ctor = py.get_type::<Self>().getattr("from_bytes")?;
        PyTuple::new(py, [ctor, PyTuple::new(py, [bytes])?.into_any()])
    }
}
