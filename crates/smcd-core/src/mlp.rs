//! The masked multi-layer perceptron: dense layers, an activation between them, and
//! inverted-dropout masks on chosen hidden activations.

use faer::{MatMut, MatRef};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result, check_finite_f32, check_len, parse_name, shape};
use crate::kernels::{grow, matmul_rows};
use crate::standardize::Standardization;

/// The nonlinearity between dense layers (none after the last one).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Activation {
    /// `max(z, 0)` (the default, and the paper's choice).
    #[default]
    Relu,
    /// `tanh(z)`.
    Tanh,
    /// `z` for `z > 0`, else `exp(z) - 1`.
    Elu,
}

impl Activation {
    const ALL: [Self; 3] = [Activation::Relu, Activation::Tanh, Activation::Elu];

    /// The name written to weights files, as [`Display`](std::fmt::Display) writes it and
    /// [`FromStr`](std::str::FromStr) reads it.
    pub fn name(self) -> &'static str {
        match self {
            Activation::Relu => "relu",
            Activation::Tanh => "tanh",
            Activation::Elu => "elu",
        }
    }

    /// Parse a name written by [`Activation::name`] (the same as [`str::parse`], without
    /// the error).
    pub fn from_name(name: &str) -> Option<Self> {
        name.parse().ok()
    }

    #[inline]
    pub(crate) fn apply(self, z: f32) -> f32 {
        match self {
            Activation::Relu => z.max(0.0),
            Activation::Tanh => z.tanh(),
            Activation::Elu => {
                if z > 0.0 {
                    z
                } else {
                    z.exp_m1()
                }
            }
        }
    }

    /// Derivative with respect to the pre-activation `z`.
    #[inline]
    pub(crate) fn derivative(self, z: f32) -> f32 {
        match self {
            Activation::Relu => {
                if z > 0.0 {
                    1.0
                } else {
                    0.0
                }
            }
            Activation::Tanh => {
                let t = z.tanh();
                1.0 - t * t
            }
            Activation::Elu => {
                if z > 0.0 {
                    1.0
                } else {
                    z.exp()
                }
            }
        }
    }
}

/// One dense layer `y = W x + b`, `W` row-major `n_out × n_in`.
#[derive(Debug, Clone, PartialEq)]
pub struct Layer {
    pub(crate) weight: Vec<f32>,
    pub(crate) bias: Vec<f32>,
    pub(crate) n_in: usize,
    pub(crate) n_out: usize,
}

impl Layer {
    /// A layer from a row-major `n_out × n_in` weight and an `n_out` bias.
    pub fn new(weight: Vec<f32>, bias: Vec<f32>, n_out: usize, n_in: usize) -> Result<Self> {
        if n_out == 0 || n_in == 0 {
            return Err(shape(
                "layer shape",
                "n_out > 0 and n_in > 0",
                format!("[{n_out}, {n_in}]"),
            ));
        }
        check_len(
            "layer weight length (n_out * n_in)",
            n_out * n_in,
            weight.len(),
        )?;
        check_len("layer bias length (n_out)", n_out, bias.len())?;
        check_finite_f32("layer weight", &weight)?;
        check_finite_f32("layer bias", &bias)?;
        Ok(Layer {
            weight,
            bias,
            n_in,
            n_out,
        })
    }

    /// Row-major `n_out × n_in` weights.
    pub fn weight(&self) -> &[f32] {
        &self.weight
    }
    /// The bias, length `n_out`.
    pub fn bias(&self) -> &[f32] {
        &self.bias
    }
    /// Input width.
    pub fn n_in(&self) -> usize {
        self.n_in
    }
    /// Output width.
    pub fn n_out(&self) -> usize {
        self.n_out
    }
    pub(crate) fn w(&self) -> MatRef<'_, f32> {
        MatRef::from_row_major_slice(&self.weight, self.n_out, self.n_in)
    }
}

impl std::str::FromStr for Activation {
    type Err = Error;

    /// `"relu" | "tanh" | "elu"`; anything else is an [`Error::InvalidArgument`] naming
    /// `activation` and listing these.
    fn from_str(s: &str) -> Result<Self> {
        parse_name("activation", s, &Self::ALL, Self::name)
    }
}

impl std::fmt::Display for Activation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Which hidden activations carry a dropout mask.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub enum MaskSpec {
    /// The last hidden activation only (the default).
    #[default]
    Last,
    /// Every hidden activation.
    All,
    /// These hidden activations (`0 ..= L-2`, activation `k` follows dense layer `k`).
    Layers(Vec<usize>),
}

impl std::str::FromStr for MaskSpec {
    type Err = Error;

    /// `"last"`, `"all"`, `"none"` (no masks: `Layers([])`) or the hidden activation
    /// indices separated by commas (`"0,1"`); anything else is an
    /// [`Error::InvalidArgument`] naming `mask_layers` and saying what is accepted. Whether
    /// the indices fit a network is checked when the network is built.
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "last" => Ok(MaskSpec::Last),
            "all" => Ok(MaskSpec::All),
            "none" => Ok(MaskSpec::Layers(Vec::new())),
            _ => s
                .split(',')
                .map(|k| k.trim().parse::<usize>())
                .collect::<std::result::Result<Vec<_>, _>>()
                .map(MaskSpec::Layers)
                .map_err(|_| Error::InvalidArgument {
                    name: "mask_layers",
                    reason: format!(
                        "expected \"last\", \"all\", \"none\" or hidden activation indices separated by commas (\"0,1\"), got {s:?}"
                    ),
                }),
        }
    }
}

impl std::fmt::Display for MaskSpec {
    /// `last`, `all`, `none` or the indices separated by commas: what
    /// [`FromStr`](std::str::FromStr) reads.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            MaskSpec::Last => f.write_str("last"),
            MaskSpec::All => f.write_str("all"),
            MaskSpec::Layers(layers) if layers.is_empty() => f.write_str("none"),
            MaskSpec::Layers(layers) => {
                for (i, k) in layers.iter().enumerate() {
                    if i > 0 {
                        f.write_str(",")?;
                    }
                    write!(f, "{k}")?;
                }
                Ok(())
            }
        }
    }
}

/// Where the masks sit: a list of `(hidden activation index, width)` and their offsets in
/// the flat mask vector of dimension [`MaskLayout::dim`].
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct MaskLayout {
    entries: Vec<MaskEntry>,
}

/// One masked hidden activation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct MaskEntry {
    /// Hidden activation index (the output of dense layer `layer`).
    pub layer: usize,
    /// Its width.
    pub width: usize,
    /// Offset of its first unit in the flat mask.
    #[serde(skip)]
    pub offset: usize,
}

impl MaskLayout {
    /// Build from `(layer, width)` pairs; layers must be strictly increasing.
    pub fn from_entries(pairs: &[(usize, usize)]) -> Result<Self> {
        let mut entries = Vec::with_capacity(pairs.len());
        let mut offset = 0;
        for (i, &(layer, width)) in pairs.iter().enumerate() {
            if i > 0 && layer <= pairs[i - 1].0 {
                return Err(Error::InvalidMaskLayout {
                    reason: format!("masked layers must be strictly increasing, got {pairs:?}"),
                });
            }
            entries.push(MaskEntry {
                layer,
                width,
                offset,
            });
            offset += width;
        }
        Ok(MaskLayout { entries })
    }

    /// The masked activations in order.
    pub fn entries(&self) -> &[MaskEntry] {
        &self.entries
    }

    /// The mask dimension `D` (sum of widths).
    pub fn dim(&self) -> usize {
        self.entries.last().map_or(0, |e| e.offset + e.width)
    }

    /// The entry for hidden activation `layer`, if it is masked.
    pub fn entry_for(&self, layer: usize) -> Option<&MaskEntry> {
        self.entries.iter().find(|e| e.layer == layer)
    }

    /// The hidden activation indices that carry a mask.
    pub fn layers(&self) -> Vec<usize> {
        self.entries.iter().map(|e| e.layer).collect()
    }
}

/// A mask argument for forward passes, Jacobians and gradients.
#[derive(Debug, Clone, Copy)]
pub enum Mask<'a> {
    /// Eval mode: every masked unit at its expected value `1 - p` (no adaptation).
    Eval,
    /// One mask of dimension `D`, binary or real-valued in `[0, 1]`, for the whole batch.
    Shared(&'a [f32]),
    /// One mask per input row: `B × D` row-major.
    PerSample(&'a [f32]),
}

/// A dense ReLU (or tanh/ELU) network whose hidden activations can carry dropout masks.
///
/// Mask convention (inverted dropout, as PyTorch's `nn.Dropout` in training mode): unit
/// `j` of a masked activation is multiplied by `m_j / (1 - p)`. With `m = 1 - p`
/// everywhere ([`Mask::Eval`]) the network is the eval-mode network.
#[derive(Debug, Clone, PartialEq)]
pub struct MaskedMlp {
    pub(crate) layers: Vec<Layer>,
    pub(crate) activation: Activation,
    pub(crate) dropout: f32,
    pub(crate) layout: MaskLayout,
    /// Input and target statistics the model applies around its layers, if any.
    pub(crate) standardization: Option<Box<Standardization>>,
}

impl MaskedMlp {
    /// A network from its layers (shapes must chain), activation, training dropout rate
    /// `p ∈ [0, 1)` and the activations that carry masks.
    pub fn new(
        layers: Vec<Layer>,
        activation: Activation,
        dropout: f32,
        masks: MaskSpec,
    ) -> Result<Self> {
        if layers.is_empty() {
            return Err(Error::NoLayers);
        }
        if !(0.0..1.0).contains(&dropout) {
            return Err(Error::InvalidDropout {
                value: f64::from(dropout),
            });
        }
        for i in 1..layers.len() {
            if layers[i].n_in != layers[i - 1].n_out {
                return Err(shape(
                    format!("layer {i} input width (layer {} output width)", i - 1),
                    layers[i - 1].n_out,
                    layers[i].n_in,
                ));
            }
        }
        let n_hidden = layers.len() - 1;
        let positions: Vec<usize> = match masks {
            MaskSpec::Last => {
                if n_hidden == 0 {
                    return Err(Error::InvalidMaskLayout {
                        reason: "a network with one layer has no hidden activation to mask".into(),
                    });
                }
                vec![n_hidden - 1]
            }
            MaskSpec::All => (0..n_hidden).collect(),
            MaskSpec::Layers(v) => v,
        };
        for &k in &positions {
            if k >= n_hidden {
                return Err(Error::InvalidMaskLayout {
                    reason: format!(
                        "mask layer {k} is not a hidden activation (valid: 0..={})",
                        n_hidden as isize - 1
                    ),
                });
            }
        }
        let pairs: Vec<(usize, usize)> = positions.iter().map(|&k| (k, layers[k].n_out)).collect();
        let layout = MaskLayout::from_entries(&pairs)?;
        Ok(MaskedMlp {
            layers,
            activation,
            dropout,
            layout,
            standardization: None,
        })
    }

    /// This model with `standardization` (or none): from then on it computes
    /// `net((x - in_mean) / in_std) * out_std + out_mean`, see [`crate::standardize`].
    /// The statistics' widths must be the model's input and output widths.
    pub fn with_standardization(
        mut self,
        standardization: Option<Standardization>,
    ) -> Result<Self> {
        self.set_standardization(standardization)?;
        Ok(self)
    }

    /// Replace the model's standardisation (see [`MaskedMlp::with_standardization`]).
    pub fn set_standardization(&mut self, standardization: Option<Standardization>) -> Result<()> {
        if let Some(st) = &standardization {
            check_len("standardisation input width (n_in)", self.n_in(), st.n_in())?;
            check_len(
                "standardisation output width (n_out)",
                self.n_out(),
                st.n_out(),
            )?;
        }
        self.standardization = standardization.map(Box::new);
        Ok(())
    }

    /// The statistics the model standardises its inputs and targets with, if any.
    pub fn standardization(&self) -> Option<&Standardization> {
        self.standardization.as_deref()
    }

    /// The dense layers.
    pub fn layers(&self) -> &[Layer] {
        &self.layers
    }
    /// Mutable access to the layers' parameters (for training); shapes cannot change.
    pub fn params_mut(&mut self) -> impl Iterator<Item = (&mut [f32], &mut [f32])> {
        self.layers
            .iter_mut()
            .map(|l| (l.weight.as_mut_slice(), l.bias.as_mut_slice()))
    }
    /// The activation between layers.
    pub fn activation(&self) -> Activation {
        self.activation
    }
    /// The training dropout rate `p`.
    pub fn dropout(&self) -> f32 {
        self.dropout
    }
    /// The mask layout.
    pub fn layout(&self) -> &MaskLayout {
        &self.layout
    }
    /// The mask dimension `D`.
    pub fn mask_dim(&self) -> usize {
        self.layout.dim()
    }
    /// Input width.
    pub fn n_in(&self) -> usize {
        self.layers[0].n_in
    }
    /// Output width.
    pub fn n_out(&self) -> usize {
        self.layers[self.layers.len() - 1].n_out
    }
    /// Total number of weights and biases.
    pub fn n_params(&self) -> usize {
        self.layers
            .iter()
            .map(|l| l.weight.len() + l.bias.len())
            .sum()
    }
    /// The inverted-dropout scale `1 / (1 - p)`.
    pub fn mask_scale(&self) -> f32 {
        1.0 / (1.0 - self.dropout)
    }
    pub(crate) fn max_width(&self) -> usize {
        self.layers
            .iter()
            .map(|l| l.n_out.max(l.n_in))
            .max()
            .unwrap_or(0)
    }

    fn check_mask(&self, mask: Mask<'_>, batch: usize) -> Result<()> {
        let d = self.mask_dim();
        let values = match mask {
            Mask::Eval => return Ok(()),
            Mask::Shared(m) => {
                check_len("mask length (mask_dim)", d, m.len())?;
                m
            }
            Mask::PerSample(m) => {
                check_len(
                    "per-sample masks length (batch * mask_dim)",
                    batch * d,
                    m.len(),
                )?;
                m
            }
        };
        match values.iter().position(|v| !(0.0..=1.0).contains(v)) {
            None => Ok(()),
            Some(index) => Err(Error::MaskOutOfRange {
                index,
                value: f64::from(values[index]),
            }),
        }
    }

    fn check_batch(&self, x: &[f32], batch: usize) -> Result<()> {
        check_len("input length (batch * n_in)", batch * self.n_in(), x.len())?;
        check_finite_f32("input", x)
    }

    /// Apply activation and mask scaling to the pre-activations `z` (`width × batch`,
    /// column per sample) of hidden activation `k`, writing `a`.
    fn activate(&self, k: usize, z: &[f32], a: &mut [f32], batch: usize, mask: Mask<'_>) {
        let act = self.activation;
        let width = self.layers[k].n_out;
        let entry = self.layout.entry_for(k);
        let scale = self.mask_scale();
        for b in 0..batch {
            let zc = &z[b * width..(b + 1) * width];
            let ac = &mut a[b * width..(b + 1) * width];
            let m: Option<&[f32]> = match (entry, mask) {
                (None, _) | (_, Mask::Eval) => None,
                (Some(e), Mask::Shared(m)) => Some(&m[e.offset..e.offset + width]),
                (Some(e), Mask::PerSample(m)) => {
                    let d = self.mask_dim();
                    Some(&m[b * d + e.offset..b * d + e.offset + width])
                }
            };
            match m {
                None => {
                    for (a, &z) in ac.iter_mut().zip(zc) {
                        *a = act.apply(z);
                    }
                }
                Some(m) => {
                    for ((a, &z), &mj) in ac.iter_mut().zip(zc).zip(m) {
                        *a = act.apply(z) * (mj * scale);
                    }
                }
            }
        }
    }

    /// The multiplier of hidden unit `j` of activation `k` for sample `b` under `mask`.
    #[inline]
    fn unit_scale(&self, k: usize, j: usize, b: usize, mask: Mask<'_>) -> f32 {
        match (self.layout.entry_for(k), mask) {
            (None, _) | (_, Mask::Eval) => 1.0,
            (Some(e), Mask::Shared(m)) => m[e.offset + j] * self.mask_scale(),
            (Some(e), Mask::PerSample(m)) => {
                m[b * self.mask_dim() + e.offset + j] * self.mask_scale()
            }
        }
    }

    /// Run the batch forward pass storing every layer's pre- and post-activations.
    fn forward_store(&self, x: &[f32], batch: usize, mask: Mask<'_>, ws: &mut Workspace) {
        ws.ensure(self, batch);
        let n_layers = self.layers.len();
        for l in 0..n_layers {
            let layer = &self.layers[l];
            let z = &mut ws.z[l][..layer.n_out * batch];
            {
                let input: &[f32] = if l == 0 {
                    x
                } else {
                    &ws.a[l - 1][..layer.n_in * batch]
                };
                dense_forward(layer, input, batch, z);
            }
            if l + 1 < n_layers {
                let a = &mut ws.a[l][..layer.n_out * batch];
                self.activate(l, z, a, batch, mask);
            }
        }
    }

    /// Forward a batch: `x` is `batch × n_in` row-major, `out` is `batch × n_out`.
    /// Uses `ws` for intermediate values and allocates nothing once it has grown.
    pub fn forward_into(
        &self,
        x: &[f32],
        batch: usize,
        mask: Mask<'_>,
        out: &mut [f32],
        ws: &mut Workspace,
    ) -> Result<()> {
        self.check_batch(x, batch)?;
        self.check_mask(mask, batch)?;
        check_len(
            "output length (batch * n_out)",
            batch * self.n_out(),
            out.len(),
        )?;
        let last = self.layers.len() - 1;
        match &self.standardization {
            None => {
                self.forward_store(x, batch, mask, ws);
                out.copy_from_slice(&ws.z[last][..batch * self.n_out()]);
            }
            Some(st) => {
                let mut xs = std::mem::take(&mut ws.x_std);
                grow(&mut xs, x.len());
                st.inputs_into(x, &mut xs[..x.len()]);
                self.forward_store(&xs[..x.len()], batch, mask, ws);
                ws.x_std = xs;
                out.copy_from_slice(&ws.z[last][..batch * self.n_out()]);
                st.outputs_in_place(out);
            }
        }
        Ok(())
    }

    /// Forward a batch, allocating the output (convenience for [`MaskedMlp::forward_into`]).
    ///
    /// # Examples
    ///
    /// ```
    /// use smcd_core::{Activation, Layer, Mask, MaskSpec, MaskedMlp};
    ///
    /// # fn main() -> smcd_core::Result<()> {
    /// // 2 → 2 → 1: y = relu(x0 + x1) + relu(x0 - x1), dropout 0.5 on the hidden layer.
    /// let hidden = Layer::new(vec![1.0, 1.0, 1.0, -1.0], vec![0.0, 0.0], 2, 2)?;
    /// let out = Layer::new(vec![1.0, 1.0], vec![0.0], 1, 2)?;
    /// let model = MaskedMlp::new(vec![hidden, out], Activation::Relu, 0.5, MaskSpec::Last)?;
    /// // Two inputs, row-major; eval mode scales nothing (a mask of 1 - p everywhere).
    /// let y = model.forward(&[1.0, 0.5, 0.0, 2.0], 2, Mask::Eval)?;
    /// assert_eq!(y, [2.0, 2.0]);
    /// // With unit 1 dropped, unit 0 is scaled by 1 / (1 - p) = 2.
    /// let y = model.forward(&[1.0, 0.5], 1, Mask::Shared(&[1.0, 0.0]))?;
    /// assert_eq!(y, [3.0]);
    /// # Ok(()) }
    /// ```
    pub fn forward(&self, x: &[f32], batch: usize, mask: Mask<'_>) -> Result<Vec<f32>> {
        let mut out = vec![0.0; batch * self.n_out()];
        let mut ws = Workspace::default();
        self.forward_into(x, batch, mask, &mut out, &mut ws)?;
        Ok(out)
    }

    /// The input Jacobian `∂f/∂x` at one input `x` under `mask` (shared or eval), written
    /// row-major `n_out × n_in` into `jac`. Forward-mode: the value and the `n_in`
    /// tangents travel through each layer as one small matrix product.
    pub fn input_jacobian_into(
        &self,
        x: &[f32],
        mask: Mask<'_>,
        jac: &mut [f32],
        ws: &mut Workspace,
    ) -> Result<()> {
        self.input_jacobian_with_panels(x, mask, jac, ws, &[])
    }

    /// [`MaskedMlp::input_jacobian_into`] with some layers' weights in panels (see
    /// [`MaskedMlp::jacobian_from`]).
    pub(crate) fn input_jacobian_with_panels(
        &self,
        x: &[f32],
        mask: Mask<'_>,
        jac: &mut [f32],
        ws: &mut Workspace,
        panels: &[Vec<f32>],
    ) -> Result<()> {
        check_len("input length (n_in)", self.n_in(), x.len())?;
        check_finite_f32("input", x)?;
        if matches!(mask, Mask::PerSample(_)) {
            return Err(Error::InvalidArgument {
                name: "mask",
                reason: "the Jacobian of one input takes a shared mask or eval mode".into(),
            });
        }
        self.check_mask(mask, 1)?;
        check_len(
            "jacobian length (n_out * n_in)",
            self.n_out() * self.n_in(),
            jac.len(),
        )?;
        ws.ensure_jacobian(self);
        let n_in = self.n_in();
        let cols = n_in + 1;
        // Column 0: the value; columns 1..=n_in: tangents. Start from [x | I].
        let cur = &mut ws.jac_a;
        cur[..n_in * cols].fill(0.0);
        match &self.standardization {
            None => cur[..n_in].copy_from_slice(x),
            Some(st) => st.inputs_into(x, &mut cur[..n_in]),
        }
        for i in 0..n_in {
            cur[(i + 1) * n_in + i] = 1.0;
        }
        self.jacobian_from(0, mask, jac, ws, panels);
        Ok(())
    }

    /// Forward-mode Jacobian from layer `from` on: `ws.jac_a` holds the input of layer
    /// `from` and its tangents, `[value | ∂/∂x_1 | …]` column-major, in the network's
    /// (standardised) units; `jac` is written in raw units, `∂y/∂x`. `panels[l]`, where
    /// present and not empty, is layer `l`'s weight in panels ([`crate::kernels::pack_panels`],
    /// a filter's prefix keeps them): in a ReLU network (about half the units dead, value
    /// and tangents) its product with more than four columns then reads only the live
    /// units' columns ([`crate::kernels::panel_gemm`]).
    pub(crate) fn jacobian_from(
        &self,
        from: usize,
        mask: Mask<'_>,
        jac: &mut [f32],
        ws: &mut Workspace,
        panels: &[Vec<f32>],
    ) {
        let n_in = self.n_in();
        let cols = n_in + 1;
        let n_layers = self.layers.len();
        for l in from..n_layers {
            let layer = &self.layers[l];
            let (src, dst) = (
                &ws.jac_a[..layer.n_in * cols],
                &mut ws.jac_b[..layer.n_out * cols],
            );
            if cols <= 4 {
                // Value and tangents in one pass over each weight row.
                crate::kernels::rows_dot_par(
                    &layer.weight,
                    layer.n_out,
                    layer.n_in,
                    src,
                    cols,
                    dst,
                    &mut ws.rows_scratch,
                );
            } else if let Some(packed) = panels
                .get(l)
                .filter(|p| !p.is_empty() && self.activation == Activation::Relu)
            {
                crate::kernels::panel_gemm::panel_gemm(
                    packed,
                    layer.n_out,
                    layer.n_in,
                    src,
                    cols,
                    dst,
                    &mut ws.jac_panels,
                );
            } else {
                // Fixed blocks of rows, on rayon's threads when the product is large (a
                // wide model's d × d layers): the same bits for any pool.
                matmul_rows(
                    MatMut::from_column_major_slice_mut(dst, layer.n_out, cols),
                    layer.w(),
                    MatRef::from_column_major_slice(src, layer.n_in, cols),
                );
            }
            let (value, tangents) = dst.split_at_mut(layer.n_out);
            for (v, &b) in value.iter_mut().zip(&layer.bias) {
                *v += b;
            }
            if l + 1 < n_layers {
                grow(&mut ws.jac_d, layer.n_out);
                let d = &mut ws.jac_d[..layer.n_out];
                for (j, (v, d)) in value.iter_mut().zip(d.iter_mut()).enumerate() {
                    let z = *v;
                    let s = self.unit_scale(l, j, 0, mask);
                    *d = self.activation.derivative(z) * s;
                    *v = self.activation.apply(z) * s;
                }
                // Tangent by tangent (each a contiguous column), not unit by unit across
                // them.
                for column in tangents.chunks_exact_mut(layer.n_out).take(n_in) {
                    for (t, &d) in column.iter_mut().zip(&*d) {
                        *t *= d;
                    }
                }
                std::mem::swap(&mut ws.jac_a, &mut ws.jac_b);
            } else {
                // tangents is column-major n_out × n_in; write row-major.
                for o in 0..layer.n_out {
                    for i in 0..n_in {
                        jac[o * n_in + i] = tangents[i * layer.n_out + o];
                    }
                }
                if let Some(st) = &self.standardization {
                    // ∂y/∂x = diag(out_std) · ∂y'/∂x' · diag(1 / in_std).
                    for (row, &so) in jac.chunks_exact_mut(n_in).zip(st.out_std()) {
                        for (v, &si) in row.iter_mut().zip(st.in_std()) {
                            *v = *v * so / si;
                        }
                    }
                }
            }
        }
    }

    /// The input Jacobian, allocating (convenience for [`MaskedMlp::input_jacobian_into`]).
    pub fn input_jacobian(&self, x: &[f32], mask: Mask<'_>) -> Result<Vec<f32>> {
        let mut jac = vec![0.0; self.n_out() * self.n_in()];
        let mut ws = Workspace::default();
        self.input_jacobian_into(x, mask, &mut jac, &mut ws)?;
        Ok(jac)
    }

    /// Mean squared error over the `batch × n_out` outputs (PyTorch's `MSELoss`) and its
    /// gradient with respect to every weight and bias, under `mask`. Gradients are
    /// written (not accumulated) into `grads`, which must match the model's shapes.
    ///
    /// `x` and `y` are in raw units; with a standardisation the error is measured in
    /// standardised target units (the network's own loss).
    pub fn loss_and_grad(
        &self,
        x: &[f32],
        y: &[f32],
        batch: usize,
        mask: Mask<'_>,
        grads: &mut Gradients,
        ws: &mut Workspace,
    ) -> Result<f32> {
        self.check_batch(x, batch)?;
        check_len(
            "target length (batch * n_out)",
            batch * self.n_out(),
            y.len(),
        )?;
        check_finite_f32("target", y)?;
        self.check_mask(mask, batch)?;
        grads.check(self)?;
        if batch == 0 {
            return Err(shape("batch size", "> 0", 0));
        }
        let Some(st) = &self.standardization else {
            return Ok(self.loss_and_grad_checked(x, y, batch, mask, grads, ws, usize::MAX));
        };
        let (mut xs, mut ys) = (std::mem::take(&mut ws.x_std), std::mem::take(&mut ws.y_std));
        grow(&mut xs, x.len());
        grow(&mut ys, y.len());
        st.inputs_into(x, &mut xs[..x.len()]);
        st.targets_into(y, &mut ys[..y.len()]);
        let loss = self.loss_and_grad_checked(
            &xs[..x.len()],
            &ys[..y.len()],
            batch,
            mask,
            grads,
            ws,
            usize::MAX,
        );
        (ws.x_std, ws.y_std) = (xs, ys);
        Ok(loss)
    }

    /// [`MaskedMlp::loss_and_grad`] on input already checked and in the network's
    /// (standardised) units: shapes match, values are
    /// finite, masks lie in [0, 1] and `batch > 0` (the trainer's own minibatches, drawn
    /// from a validated dataset with masks it made).
    ///
    /// The weight gradient of a layer with at least `defer_from` weights is not formed:
    /// its `dZ` is kept instead ([`Workspace::kept_dz`]), for the caller to form the
    /// gradient block by block where it uses it.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn loss_and_grad_checked(
        &self,
        x: &[f32],
        y: &[f32],
        batch: usize,
        mask: Mask<'_>,
        grads: &mut Gradients,
        ws: &mut Workspace,
        defer_from: usize,
    ) -> f32 {
        self.forward_store(x, batch, mask, ws);
        let n_layers = self.layers.len();
        let n_out = self.n_out();
        let norm = 2.0 / (batch * n_out) as f32;
        let mut loss = 0.0f64;
        {
            let pred = &ws.z[n_layers - 1][..batch * n_out];
            let dz = &mut ws.dz_a[..batch * n_out];
            for ((d, &p), &t) in dz.iter_mut().zip(pred).zip(y) {
                let e = p - t;
                loss += f64::from(e * e);
                *d = norm * e;
            }
        }
        for l in (0..n_layers).rev() {
            let layer = &self.layers[l];
            let input: &[f32] = if l == 0 {
                x
            } else {
                &ws.a[l - 1][..layer.n_in * batch]
            };
            let dz = &ws.dz_a[..layer.n_out * batch];
            if layer.weight.len() >= defer_from {
                if ws.dz_kept.len() <= l {
                    ws.dz_kept.resize_with(l + 1, Vec::new);
                }
                grow(&mut ws.dz_kept[l], dz.len());
                ws.dz_kept[l][..dz.len()].copy_from_slice(dz);
            } else {
                // dW = dZ · Aᵀ
                matmul_rows(
                    MatMut::from_row_major_slice_mut(
                        &mut grads.weights[l],
                        layer.n_out,
                        layer.n_in,
                    ),
                    MatRef::from_column_major_slice(dz, layer.n_out, batch),
                    MatRef::from_column_major_slice(input, layer.n_in, batch).transpose(),
                );
            }
            let db = &mut grads.biases[l];
            db.fill(0.0);
            for b in 0..batch {
                for (g, &d) in db
                    .iter_mut()
                    .zip(&dz[b * layer.n_out..(b + 1) * layer.n_out])
                {
                    *g += d;
                }
            }
            if l > 0 {
                // dA = Wᵀ dZ, then through the mask scale and activation derivative.
                let da = &mut ws.dz_b[..layer.n_in * batch];
                matmul_rows(
                    MatMut::from_column_major_slice_mut(da, layer.n_in, batch),
                    layer.w().transpose(),
                    MatRef::from_column_major_slice(dz, layer.n_out, batch),
                );
                let k = l - 1;
                let width = layer.n_in;
                let zk = &ws.z[k];
                let entry = self.layout.entry_for(k).copied();
                let (scale, d, act) = (self.mask_scale(), self.mask_dim(), self.activation);
                for b in 0..batch {
                    let col = &mut da[b * width..(b + 1) * width];
                    let zc = &zk[b * width..(b + 1) * width];
                    let m: Option<&[f32]> = match (entry, mask) {
                        (None, _) | (_, Mask::Eval) => None,
                        (Some(e), Mask::Shared(m)) => Some(&m[e.offset..e.offset + width]),
                        (Some(e), Mask::PerSample(m)) => {
                            Some(&m[b * d + e.offset..b * d + e.offset + width])
                        }
                    };
                    match m {
                        None => {
                            for (v, &z) in col.iter_mut().zip(zc) {
                                *v *= act.derivative(z);
                            }
                        }
                        Some(m) => {
                            for ((v, &z), &mj) in col.iter_mut().zip(zc).zip(m) {
                                *v *= act.derivative(z) * (mj * scale);
                            }
                        }
                    }
                }
                std::mem::swap(&mut ws.dz_a, &mut ws.dz_b);
            }
        }
        (loss / (batch * n_out) as f64) as f32
    }
}

/// `z = W · input + b` for a batch stored column per sample.
pub(crate) fn dense_forward(layer: &Layer, input: &[f32], batch: usize, z: &mut [f32]) {
    matmul_rows(
        MatMut::from_column_major_slice_mut(z, layer.n_out, batch),
        layer.w(),
        MatRef::from_column_major_slice(input, layer.n_in, batch),
    );
    for col in z.chunks_exact_mut(layer.n_out) {
        for (v, &b) in col.iter_mut().zip(&layer.bias) {
            *v += b;
        }
    }
}

/// Gradients of every layer's weight (row-major, as the weight) and bias.
#[derive(Debug, Clone, PartialEq)]
pub struct Gradients {
    /// Per layer, `n_out × n_in` row-major.
    pub weights: Vec<Vec<f32>>,
    /// Per layer, `n_out`.
    pub biases: Vec<Vec<f32>>,
}

impl Gradients {
    /// Zero gradients shaped like `model`.
    pub fn zeros_like(model: &MaskedMlp) -> Self {
        Gradients {
            weights: model
                .layers
                .iter()
                .map(|l| vec![0.0; l.weight.len()])
                .collect(),
            biases: model
                .layers
                .iter()
                .map(|l| vec![0.0; l.bias.len()])
                .collect(),
        }
    }

    /// Gradients for no layers (a placeholder that holds nothing).
    pub fn empty() -> Self {
        Gradients {
            weights: Vec::new(),
            biases: Vec::new(),
        }
    }

    /// `self += scale · other` (shapes must match).
    pub fn add_scaled(&mut self, other: &Gradients, scale: f32) {
        for (a, b) in self
            .weights
            .iter_mut()
            .zip(&other.weights)
            .chain(self.biases.iter_mut().zip(&other.biases))
        {
            for (x, &y) in a.iter_mut().zip(b) {
                *x += scale * y;
            }
        }
    }

    /// Set every entry to zero.
    pub fn zero(&mut self) {
        for g in self.weights.iter_mut().chain(self.biases.iter_mut()) {
            g.fill(0.0);
        }
    }

    fn check(&self, model: &MaskedMlp) -> Result<()> {
        check_len(
            "gradient layer count",
            model.layers.len(),
            self.weights.len(),
        )?;
        check_len(
            "gradient layer count",
            model.layers.len(),
            self.biases.len(),
        )?;
        for (i, l) in model.layers.iter().enumerate() {
            check_len(
                &format!("gradient of layers.{i}.weight"),
                l.weight.len(),
                self.weights[i].len(),
            )?;
            check_len(
                &format!("gradient of layers.{i}.bias"),
                l.bias.len(),
                self.biases[i].len(),
            )?;
        }
        Ok(())
    }
}

/// Caller-owned scratch for forward passes, Jacobians and gradients. It grows to the
/// largest batch seen and is reused without allocating afterwards.
#[derive(Debug, Default, Clone)]
pub struct Workspace {
    z: Vec<Vec<f32>>,
    a: Vec<Vec<f32>>,
    dz_a: Vec<f32>,
    dz_b: Vec<f32>,
    pub(crate) jac_a: Vec<f32>,
    jac_b: Vec<f32>,
    /// A layer's activation derivatives (times its mask scale) in the Jacobian.
    jac_d: Vec<f32>,
    /// The Jacobian's products from panels.
    jac_panels: crate::kernels::panel_gemm::PanelGemmScratch,
    rows_scratch: Vec<f32>,
    /// Per layer, the `dZ` kept by a deferred weight gradient (`n_out × batch`).
    dz_kept: Vec<Vec<f32>>,
    /// Standardised inputs and targets of a model with a standardisation.
    x_std: Vec<f32>,
    y_std: Vec<f32>,
}

impl Workspace {
    /// Layer `l`'s `dZ` (`n_out × batch`, column per sample) as kept by the last
    /// [`MaskedMlp::loss_and_grad_checked`] that deferred its weight gradient.
    pub(crate) fn kept_dz(&self, l: usize) -> &[f32] {
        &self.dz_kept[l]
    }

    /// The input of layer `l > 0` in the last forward pass (`n_in × batch`).
    pub(crate) fn layer_input(&self, l: usize) -> &[f32] {
        &self.a[l - 1]
    }

    fn ensure(&mut self, model: &MaskedMlp, batch: usize) {
        let n = model.layers.len();
        if self.z.len() < n {
            self.z.resize_with(n, Vec::new);
            self.a.resize_with(n, Vec::new);
        }
        for (l, layer) in model.layers.iter().enumerate() {
            grow(&mut self.z[l], layer.n_out * batch);
            grow(&mut self.a[l], layer.n_out * batch);
        }
        let w = model.max_width() * batch;
        grow(&mut self.dz_a, w);
        grow(&mut self.dz_b, w);
    }

    pub(crate) fn ensure_jacobian(&mut self, model: &MaskedMlp) {
        let w = model.max_width() * (model.n_in() + 1);
        grow(&mut self.jac_a, w);
        grow(&mut self.jac_b, w);
        grow(&mut self.rows_scratch, (model.max_width() + 64) * 4);
    }
}
