//! Safetensors weights files for [`MaskedMlp`] (format `smcd-mlp/1`).
//!
//! Tensors `layers.{i}.weight` (`[out, in]`, F32) and `layers.{i}.bias` (`[out]`, F32);
//! the header's `__metadata__` holds `format = "smcd-mlp/1"`, `activation`, `dropout` and
//! `mask_layout`, the JSON list `[{"layer": k, "width": w}, …]`. A model with a
//! [`Standardization`] adds the four optional tensors `standardize.in_mean`,
//! `standardize.in_std` (`[in]`), `standardize.out_mean` and `standardize.out_std`
//! (`[out]`); a file without them loads as a model without one. Loading checks every
//! shape, dtype and key and names what is wrong.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use safetensors::{Dtype, SafeTensors, tensor::TensorView};

use crate::error::{Error, Result, shape};
use crate::mlp::{Activation, Layer, MaskEntry, MaskSpec, MaskedMlp};
use crate::standardize::Standardization;

/// The names of the standardisation tensors, in [`Standardization::new`]'s order.
const STANDARDIZE: [&str; 4] = [
    "standardize.in_mean",
    "standardize.in_std",
    "standardize.out_mean",
    "standardize.out_std",
];

/// The `format` metadata value this version reads and writes.
pub const FORMAT: &str = "smcd-mlp/1";

fn meta_err(key: &str, reason: impl Into<String>) -> Error {
    Error::BadMetadata {
        key: key.into(),
        reason: reason.into(),
    }
}

/// `bytes` (a safetensors buffer) with its JSON header rewritten with every object's keys
/// in sorted order: `safetensors` writes the metadata from a `HashMap`, whose order
/// changes from one map to the next. The data and their offsets are untouched; the
/// header keeps the format's padding to a multiple of 8 bytes. Every safetensors format of
/// the workspace (models, the VRNN, the task datasets) writes through it.
pub fn sorted_header(bytes: Vec<u8>) -> Vec<u8> {
    fn sort(v: serde_json::Value) -> serde_json::Value {
        match v {
            serde_json::Value::Object(m) => {
                let sorted: BTreeMap<String, serde_json::Value> =
                    m.into_iter().map(|(k, v)| (k, sort(v))).collect();
                serde_json::Value::Object(sorted.into_iter().collect())
            }
            other => other,
        }
    }
    let n = u64::from_le_bytes(bytes[..8].try_into().expect("8 length bytes")) as usize;
    let parsed = std::str::from_utf8(&bytes[8..8 + n])
        .ok()
        .and_then(|h| serde_json::from_str::<serde_json::Value>(h.trim_end()).ok());
    let Some(header) = parsed else {
        return bytes;
    };
    // `to_string` of a `Value` keeps the map's order: sorted here, whether or not
    // serde_json preserves insertion order.
    let mut text = sort(header).to_string().into_bytes();
    text.resize(text.len().next_multiple_of(8), b' ');
    let mut out = Vec::with_capacity(8 + text.len() + bytes.len() - 8 - n);
    out.extend((text.len() as u64).to_le_bytes());
    out.extend(text);
    out.extend_from_slice(&bytes[8 + n..]);
    out
}

impl MaskedMlp {
    /// Serialise to safetensors bytes. The same model always gives the same bytes (the
    /// header's keys are written in sorted order).
    pub fn to_safetensors_bytes(&self) -> Result<Vec<u8>> {
        let mut bytes: Vec<(String, Vec<u8>, Vec<usize>)> = self
            .layers
            .iter()
            .enumerate()
            .flat_map(|(i, l)| {
                [
                    (
                        format!("layers.{i}.weight"),
                        le_bytes(&l.weight),
                        vec![l.n_out, l.n_in],
                    ),
                    (format!("layers.{i}.bias"), le_bytes(&l.bias), vec![l.n_out]),
                ]
            })
            .collect();
        if let Some(st) = &self.standardization {
            let parts = [st.in_mean(), st.in_std(), st.out_mean(), st.out_std()];
            for (name, v) in STANDARDIZE.iter().zip(parts) {
                bytes.push((name.to_string(), le_bytes(v), vec![v.len()]));
            }
        }
        let mut views = Vec::with_capacity(bytes.len());
        for (name, data, shape) in &bytes {
            views.push((
                name.clone(),
                TensorView::new(Dtype::F32, shape.clone(), data)?,
            ));
        }
        let layout: Vec<serde_json::Value> = self
            .layout
            .entries()
            .iter()
            .map(|e| serde_json::json!({"layer": e.layer, "width": e.width}))
            .collect();
        let mut meta = HashMap::new();
        meta.insert("format".to_string(), FORMAT.to_string());
        meta.insert("activation".to_string(), self.activation.name().to_string());
        meta.insert("dropout".to_string(), format!("{}", self.dropout));
        meta.insert(
            "mask_layout".to_string(),
            serde_json::Value::Array(layout).to_string(),
        );
        Ok(sorted_header(safetensors::serialize(views, Some(meta))?))
    }

    /// Parse safetensors bytes written by [`MaskedMlp::to_safetensors_bytes`] (or any
    /// writer following the same format).
    pub fn from_safetensors_bytes(bytes: &[u8]) -> Result<Self> {
        let (_, header) = SafeTensors::read_metadata(bytes)?;
        let st = SafeTensors::deserialize(bytes)?;
        let meta = header.metadata().as_ref().ok_or_else(|| {
            meta_err(
                "__metadata__",
                "missing (expected format, activation, dropout, mask_layout)",
            )
        })?;
        let get = |key: &str| meta.get(key).ok_or_else(|| meta_err(key, "missing"));
        let format = get("format")?;
        if format != FORMAT {
            return Err(meta_err(
                "format",
                format!("expected {FORMAT:?}, got {format:?}"),
            ));
        }
        let act_name = get("activation")?;
        let activation = Activation::from_name(act_name).ok_or_else(|| {
            meta_err(
                "activation",
                format!("unknown activation {act_name:?} (relu, tanh, elu)"),
            )
        })?;
        let dropout_s = get("dropout")?;
        let dropout: f32 = dropout_s
            .trim()
            .parse()
            .map_err(|_| meta_err("dropout", format!("not a number: {dropout_s:?}")))?;
        let layout_s = get("mask_layout")?;
        let entries: Vec<MaskEntry> = serde_json::from_str(layout_s).map_err(|e| {
            meta_err(
                "mask_layout",
                format!("not a JSON list of {{layer, width}}: {e}"),
            )
        })?;

        // Collect tensors by layer index; reject anything unexpected.
        let mut by_layer: BTreeMap<usize, (Option<TensorView<'_>>, Option<TensorView<'_>>)> =
            BTreeMap::new();
        let mut stats: [Option<TensorView<'_>>; 4] = Default::default();
        for (name, view) in st.iter() {
            if let Some(k) = STANDARDIZE.iter().position(|s| *s == name) {
                stats[k] = Some(view);
                continue;
            }
            let parsed = name
                .strip_prefix("layers.")
                .and_then(|rest| rest.split_once('.'))
                .and_then(|(i, kind)| i.parse::<usize>().ok().map(|i| (i, kind)));
            match parsed {
                Some((i, "weight")) => by_layer.entry(i).or_default().0 = Some(view),
                Some((i, "bias")) => by_layer.entry(i).or_default().1 = Some(view),
                _ => {
                    return Err(Error::UnexpectedTensor {
                        name: name.to_string(),
                    });
                }
            }
        }
        let n_layers = by_layer.keys().next_back().map_or(0, |&i| i + 1);
        if n_layers == 0 {
            return Err(Error::MissingTensor {
                name: "layers.0.weight".into(),
            });
        }
        let mut layers = Vec::with_capacity(n_layers);
        for i in 0..n_layers {
            let (w, b) = by_layer.remove(&i).unwrap_or((None, None));
            let wname = format!("layers.{i}.weight");
            let bname = format!("layers.{i}.bias");
            let w = w.ok_or_else(|| Error::MissingTensor {
                name: wname.clone(),
            })?;
            let b = b.ok_or_else(|| Error::MissingTensor {
                name: bname.clone(),
            })?;
            let wdata = f32_tensor(&wname, &w)?;
            let bdata = f32_tensor(&bname, &b)?;
            let (n_out, n_in) = match *w.shape() {
                [o, i] => (o, i),
                _ => {
                    return Err(shape(
                        wname,
                        "2 dimensions [out, in]",
                        format!("{:?}", w.shape()),
                    ));
                }
            };
            if b.shape() != [n_out] {
                return Err(shape(
                    bname,
                    format!("[{n_out}]"),
                    format!("{:?}", b.shape()),
                ));
            }
            if let Some(prev) = layers.last().map(|l: &Layer| l.n_out)
                && prev != n_in
            {
                return Err(shape(
                    format!("{wname} input width (layers.{}.weight rows)", i - 1),
                    prev,
                    n_in,
                ));
            }
            layers.push(Layer::new(wdata, bdata, n_out, n_in)?);
        }
        for e in &entries {
            if e.layer + 1 >= n_layers {
                return Err(Error::InvalidMaskLayout {
                    reason: format!(
                        "mask layer {} is not a hidden activation of a {n_layers}-layer network",
                        e.layer
                    ),
                });
            }
            let width = layers[e.layer].n_out;
            if e.width != width {
                return Err(shape(
                    format!("mask_layout width of layer {}", e.layer),
                    width,
                    e.width,
                ));
            }
        }
        let (n_in, n_out) = (layers[0].n_in, layers[n_layers - 1].n_out);
        let spec = MaskSpec::Layers(entries.iter().map(|e| e.layer).collect());
        let model = MaskedMlp::new(layers, activation, dropout, spec)?;
        let standardization = match stats {
            [None, None, None, None] => None,
            _ => {
                let mut v: [Vec<f32>; 4] = Default::default();
                for (k, view) in stats.iter().enumerate() {
                    let name = STANDARDIZE[k];
                    let view = view
                        .as_ref()
                        .ok_or_else(|| Error::MissingTensor { name: name.into() })?;
                    let width = if k < 2 { n_in } else { n_out };
                    if view.shape() != [width] {
                        return Err(shape(
                            name,
                            format!("[{width}]"),
                            format!("{:?}", view.shape()),
                        ));
                    }
                    v[k] = f32_tensor(name, view)?;
                }
                let [in_mean, in_std, out_mean, out_std] = v;
                Some(Standardization::new(in_mean, in_std, out_mean, out_std)?)
            }
        };
        model.with_standardization(standardization)
    }

    /// Write a safetensors file (to a temporary file first, then renamed into place, so an
    /// interrupted save never leaves a truncated model).
    pub fn save(&self, path: impl AsRef<Path>) -> Result<()> {
        let path = path.as_ref();
        let bytes = self.to_safetensors_bytes()?;
        let io = |source| Error::Io {
            path: path.to_path_buf(),
            source,
        };
        let mut tmp = path.as_os_str().to_owned();
        tmp.push(".tmp");
        std::fs::write(&tmp, &bytes).map_err(io)?;
        std::fs::rename(&tmp, path).map_err(io)
    }

    /// Read a safetensors file.
    pub fn load(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|source| Error::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_safetensors_bytes(&bytes)
    }
}

pub(crate) fn f32_tensor(name: &str, view: &TensorView<'_>) -> Result<Vec<f32>> {
    if view.dtype() != Dtype::F32 {
        return Err(Error::WrongDtype {
            name: name.into(),
            dtype: format!("{:?}", view.dtype()),
        });
    }
    Ok(view
        .data()
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect())
}

pub(crate) fn le_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}
