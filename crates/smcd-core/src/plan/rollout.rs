//! Rollouts of a batch of action sequences through a learned dynamics model
//! `[state, action] → state delta`, `s_{t+1} = s_t + f([s_t, a_t])`, under one mask, with
//! a reward on the predicted transitions summed over the horizon.
//!
//! A batch of `n` candidates advances one step as one matrix product per layer (GEMMs
//! over the candidates, not `n` single forward passes). The batch is held feature by
//! feature: the input `[s_t, a_t]` is an `n × (S + A)` column-major matrix (row `i` the
//! candidate `i`), and each layer computes `Z = X Wᵀ` (`n × width`), so that the
//! candidates are the rows of the product's output tiles and the weights are read in
//! place, without being repacked for every product. Two inputs alternate between steps:
//! the last layer's output is added to the state columns of one to give the next step's
//! input in place, and the next actions are written beside it. At step 0 every candidate
//! starts from the same state, so the state part of the first layer is one
//! matrix-vector product shared by all of them.

use std::fmt;
use std::str::FromStr;
use std::sync::Arc;

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};

use super::objective::Objective;
use super::reward::{Reward, Transitions};
use crate::error::{Error, Result, check_finite_f32, check_len, shape};
#[cfg(target_arch = "x86_64")]
use crate::kernels::bf16;
use crate::kernels::grow;
use crate::mlp::{Activation, Mask, MaskedMlp};

/// Working memory of a batched rollout; grows to the largest batch seen, then a rollout
/// allocates nothing.
#[derive(Debug, Default, Clone)]
pub struct RolloutScratch {
    /// Two `n × (S + A)` inputs (column-major), alternating between steps.
    x: [Vec<f32>; 2],
    /// Two `n × width` hidden activations (column-major), alternating between layers.
    h: [Vec<f32>; 2],
    /// `n × S` (column-major): the last layer's output plus its bias.
    delta: Vec<f32>,
    /// The first layer's output for the shared step-0 state, `W0[:, :S] s_0 + b0`.
    shared0: Vec<f32>,
    /// The multiplier of every hidden unit (mask times `1 / (1 - p)`, or 1), layer by
    /// layer.
    scales: Vec<f32>,
    /// The input in the network's units (`n × (S + A)`, column-major), for a model with
    /// a standardisation; at its start, the standardised step-0 state.
    net_input: Vec<f32>,
    /// The working memory of the bf16 products.
    bf16: Bf16Scratch,
}

/// The bf16 products' working memory: row-major activations, the last layer's row-major
/// f32 output, and the per-rollout epilogue vectors padded to whole panels.
#[derive(Debug, Default, Clone)]
struct Bf16Scratch {
    /// Two `n × width` bf16 activations (row-major, rows padded to whole panels),
    /// alternating between layers.
    act: [Vec<u16>; 2],
    /// `n × S` (row-major, padded): the last layer's output plus its bias.
    out: Vec<f32>,
    /// The hidden units' multipliers, each layer padded to whole panels with zeros.
    scales: Vec<f32>,
    /// The first layer's bias for the shared step-0 state, padded.
    shared0: Vec<f32>,
}

/// The arithmetic of a rollout's matrix products.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    /// f32 products (faer), the default.
    #[default]
    F32,
    /// The hidden and output layers' products on bf16 weights and activations with f32
    /// accumulation (AVX-512 BF16's `vdpbf16ps`); the first layer (state and action
    /// inputs), the biases, the activations' sums and the state stay f32. The weights are
    /// rounded to bf16 once, when the precision is set; each layer's output is rounded
    /// once, as the next layer's input. Needs a CPU with AVX-512 BF16 and a ReLU model
    /// of at least two layers. The products run on AMX tiles where the CPU and the OS
    /// offer them (unless the environment variable `SMCD_NO_AMX` is set), else on
    /// AVX-512 BF16; the two sum in different orders, so their results differ by
    /// rounding, each deterministic for any thread count.
    Bf16,
}

impl Precision {
    /// `f32` or `bf16` (what [`Precision::from_str`] parses).
    pub fn name(self) -> &'static str {
        match self {
            Precision::F32 => "f32",
            Precision::Bf16 => "bf16",
        }
    }

    /// An error saying that bf16 needs AVX-512 BF16, on a CPU without it.
    pub(crate) fn check_bf16_available() -> Result<()> {
        if Precision::bf16_available() {
            return Ok(());
        }
        Err(Error::InvalidArgument {
            name: "precision",
            reason: "bf16 needs a CPU with AVX-512F, AVX-512BW and AVX-512 BF16 \
                     (avx512_bf16 in /proc/cpuinfo); this one has not: use f32"
                .into(),
        })
    }

    /// Whether this CPU runs the bf16 products.
    pub fn bf16_available() -> bool {
        #[cfg(target_arch = "x86_64")]
        return crate::kernels::bf16::available();
        #[cfg(not(target_arch = "x86_64"))]
        false
    }
}

impl fmt::Display for Precision {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Precision {
    type Err = Error;

    /// `f32` or `bf16`.
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "f32" => Ok(Precision::F32),
            "bf16" => Ok(Precision::Bf16),
            other => Err(Error::InvalidArgument {
                name: "precision",
                reason: format!("unknown precision {other:?} (expected f32 or bf16)"),
            }),
        }
    }
}

/// A model's weights packed for the bf16 products: the first layer in f32 panels, the
/// others in bf16 panels.
#[cfg(target_arch = "x86_64")]
#[derive(Debug)]
struct PackedMlp {
    first: bf16::PackedF32,
    rest: Vec<bf16::PackedBf16>,
}

#[cfg(not(target_arch = "x86_64"))]
#[derive(Debug)]
struct PackedMlp;

/// A model's weights packed once for [`Precision::Bf16`] rollouts
/// ([`PackedWeights::new`]), to be reused by every objective over the same weights
/// ([`ModelRollout::with_packed`]): a control loop whose model does not change between
/// steps (eval mode, or a filter's mask over fixed weights) packs once instead of at
/// every planning call.
#[derive(Debug, Clone)]
pub struct PackedWeights {
    packed: Arc<PackedMlp>,
    /// The shape the weights were packed from: `[n_in, widths…]`.
    widths: Vec<usize>,
}

impl PackedWeights {
    /// Pack `model`'s weights (fails as [`ModelRollout::with_precision`] does).
    pub fn new(model: &MaskedMlp) -> Result<Self> {
        Ok(PackedWeights {
            packed: Arc::new(pack_bf16(model)?),
            widths: widths_of(model),
        })
    }
}

/// `[n_in, widths of every layer…]`.
fn widths_of(model: &MaskedMlp) -> Vec<usize> {
    std::iter::once(model.n_in())
        .chain(model.layers().iter().map(|l| l.n_out()))
        .collect()
}

/// The planning objective of a learned dynamics model: the return of each candidate
/// action sequence rolled out from `state` through `model` under `mask` ([`Mask::Eval`],
/// or one [`Mask::Shared`] mask such as a filter's MMSE mask).
///
/// The model maps `[state, action]` (width `S + A`) to the state delta (width `S`): `S`
/// is its output width, `A` its input width minus `S`.
///
/// # Examples
/// ```
/// use smcd_core::plan::{ActionBounds, LinearDeltaReward, Method, ModelRollout, PlanScratch, Planner};
/// use smcd_core::{Activation, Layer, Mask, MaskSpec, MaskedMlp};
///
/// // A state of 2, an action of 1: the model predicts delta = [a, 0] (a hidden ReLU pair
/// // passes a through as relu(a) - relu(-a)).
/// let model = MaskedMlp::new(
///     vec![
///         Layer::new(vec![0.0, 0.0, 1.0, 0.0, 0.0, -1.0], vec![0.0; 2], 2, 3)?,
///         Layer::new(vec![1.0, -1.0, 0.0, 0.0], vec![0.0; 2], 2, 2)?,
///     ],
///     Activation::Relu,
///     0.0,
///     MaskSpec::Last,
/// )?;
/// let reward = LinearDeltaReward::coordinate(2, 0, 1.0, 0.0)?; // progress of coordinate 0
/// let state = [0.0, 0.0];
/// let objective = ModelRollout::new(&model, Mask::Eval, &state, &reward)?;
/// let mut planner = Planner::new(Method::cem(), 5, ActionBounds::symmetric(1, 1.0)?, 3)?;
/// let action = planner.plan(&objective, &mut PlanScratch::default())?;
/// assert!(action[0] > 0.5, "{action:?}"); // push forward
/// # Ok::<(), smcd_core::Error>(())
/// ```
#[derive(Debug, Clone)]
pub struct ModelRollout<'a, R> {
    model: &'a MaskedMlp,
    mask: Mask<'a>,
    state: &'a [f32],
    reward: &'a R,
    products: Products,
    /// The packed weights under [`Precision::Bf16`].
    packed: Option<Arc<PackedMlp>>,
}

/// How the rollout runs each layer's matrix product: with `par` threads inside faer, and
/// split into `split` blocks of output columns run on rayon's threads.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Products {
    pub(crate) par: Par,
    pub(crate) split: usize,
}

impl Default for Products {
    fn default() -> Self {
        Products {
            par: Par::Seq,
            split: 1,
        }
    }
}

impl<'a, R: Reward> ModelRollout<'a, R> {
    /// The rollout objective from `state` (length `S`, finite) through `model` under
    /// `mask` (eval mode or one shared mask of the model's mask dimension, values in
    /// `[0, 1]`).
    pub fn new(
        model: &'a MaskedMlp,
        mask: Mask<'a>,
        state: &'a [f32],
        reward: &'a R,
    ) -> Result<Self> {
        let s = model.n_out();
        if model.n_in() <= s {
            return Err(shape(
                "model input width (state width + action width)",
                format!("> output width ({s})"),
                model.n_in(),
            ));
        }
        check_len("state length (model output width)", s, state.len())?;
        check_finite_f32("state", state)?;
        if let Some(r) = reward.state_dim() {
            check_len("reward state width (model output width)", s, r)?;
        }
        match mask {
            Mask::Eval => {}
            Mask::Shared(m) => {
                check_len("mask length (mask_dim)", model.mask_dim(), m.len())?;
                if let Some(index) = m.iter().position(|v| !(0.0..=1.0).contains(v)) {
                    return Err(Error::MaskOutOfRange {
                        index,
                        value: f64::from(m[index]),
                    });
                }
            }
            Mask::PerSample(_) => {
                return Err(Error::InvalidArgument {
                    name: "mask",
                    reason: "a rollout takes one mask for every candidate (Shared) or eval mode"
                        .into(),
                });
            }
        }
        Ok(ModelRollout {
            model,
            mask,
            state,
            reward,
            products: Products::default(),
            packed: None,
        })
    }

    /// Run the products in `precision` (default [`Precision::F32`]). [`Precision::Bf16`]
    /// packs the weights to bf16 here, once for every evaluation of this objective; it
    /// fails, naming what is missing, on a CPU without AVX-512 BF16 or for a model that
    /// is not a ReLU network of at least two layers.
    pub fn with_precision(mut self, precision: Precision) -> Result<Self> {
        self.packed = match precision {
            Precision::F32 => None,
            Precision::Bf16 => Some(Arc::new(pack_bf16(self.model)?)),
        };
        Ok(self)
    }

    /// Run the products in bf16 on weights packed before ([`PackedWeights::new`] of this
    /// objective's model, or of a model with the same weights): no packing here. A
    /// packing of another shape is an error; the caller answers for the values.
    pub fn with_packed(mut self, packed: &PackedWeights) -> Result<Self> {
        let widths = widths_of(self.model);
        if packed.widths != widths {
            return Err(shape(
                "packed weights' widths",
                format!("{widths:?} (the model's)"),
                format!("{:?}", packed.widths),
            ));
        }
        self.packed = Some(Arc::clone(&packed.packed));
        Ok(self)
    }

    /// The arithmetic of the products.
    pub fn precision(&self) -> Precision {
        if self.packed.is_some() {
            Precision::Bf16
        } else {
            Precision::F32
        }
    }

    /// Run each matrix product with `par` inside faer (default `Par::Seq`: the planner
    /// already runs chunks of candidates on separate threads). faer's threads were
    /// measured slower than either split on this workload; this is kept to measure it.
    pub fn with_gemm_par(mut self, par: Par) -> Self {
        self.products.par = par;
        self
    }

    /// Split each layer's matrix product into `split ≥ 1` fixed blocks of its output
    /// columns (hidden units), run on rayon's threads (default 1). With one chunk of
    /// candidates per planning iteration, this is how the rollout uses several threads:
    /// each product keeps every candidate as a row of its output tiles (a population
    /// split into chunks leaves a partial tile in every chunk), at the price of waiting
    /// for all blocks after each layer. The blocks depend only on `split`, never on the
    /// thread count.
    pub fn with_product_split(mut self, split: usize) -> Result<Self> {
        super::setting("product split", split as f64, split >= 1, "≥ 1")?;
        self.products.split = split;
        Ok(self)
    }

    /// The state width `S`.
    pub fn state_dim(&self) -> usize {
        self.model.n_out()
    }

    /// The returns of `actions` (`n × H × A`, `n = returns.len()`): the reward summed
    /// over the `H` steps of each candidate's rollout.
    pub fn returns_into(
        &self,
        actions: &[f32],
        returns: &mut [f32],
        scratch: &mut RolloutScratch,
    ) -> Result<()> {
        let n = returns.len();
        let a = self.model.n_in() - self.model.n_out();
        if n == 0 || !actions.len().is_multiple_of(n * a) || actions.is_empty() {
            return Err(shape(
                "actions length (candidates * horizon * action width)",
                format!("a positive multiple of {}", n.max(1) * a),
                actions.len(),
            ));
        }
        check_finite_f32("actions", actions)?;
        self.evaluate(actions, returns, scratch);
        Ok(())
    }

    /// The predicted states of one action sequence (`H × A`): `(H + 1) × S` into
    /// `states`, starting with the initial state.
    pub fn predict_states_into(
        &self,
        actions: &[f32],
        states: &mut [f32],
        scratch: &mut RolloutScratch,
    ) -> Result<()> {
        let (s, a) = (self.model.n_out(), self.model.n_in() - self.model.n_out());
        if actions.is_empty() || !actions.len().is_multiple_of(a) {
            return Err(shape(
                "actions length (horizon * action width)",
                format!("a positive multiple of {a}"),
                actions.len(),
            ));
        }
        check_finite_f32("actions", actions)?;
        let h = actions.len() / a;
        check_len(
            "states length ((horizon + 1) * state width)",
            (h + 1) * s,
            states.len(),
        )?;
        states[..s].copy_from_slice(self.state);
        rollout(
            self.model,
            self.mask,
            self.products,
            self.packed.as_deref(),
            self.state,
            actions,
            1,
            h,
            scratch,
            |steps| {
                let t = steps.step();
                // With one candidate, each column holds one value.
                states[(t + 1) * s..(t + 2) * s].copy_from_slice(&steps.next[..s]);
            },
        );
        Ok(())
    }
}

impl<R: Reward> Objective for ModelRollout<'_, R> {
    type Scratch = RolloutScratch;

    fn action_dim(&self) -> Option<usize> {
        Some(self.model.n_in() - self.model.n_out())
    }

    fn evaluate(&self, actions: &[f32], values: &mut [f32], scratch: &mut RolloutScratch) {
        let n = values.len();
        let a = self.model.n_in() - self.model.n_out();
        let h = actions.len() / (n * a);
        values.fill(0.0);
        let reward = self.reward;
        rollout(
            self.model,
            self.mask,
            self.products,
            self.packed.as_deref(),
            self.state,
            actions,
            n,
            h,
            scratch,
            |steps| reward.accumulate(steps, values),
        );
    }
}

/// Roll `n` candidates (`actions`: `n × h × A`, candidate-major) out from `state`,
/// calling `on_step` with each step's transitions.
#[allow(clippy::too_many_arguments)]
fn rollout(
    model: &MaskedMlp,
    mask: Mask<'_>,
    products: Products,
    packed: Option<&PackedMlp>,
    state: &[f32],
    actions: &[f32],
    n: usize,
    h: usize,
    scratch: &mut RolloutScratch,
    mut on_step: impl FnMut(&Transitions<'_>),
) {
    let s = model.n_out();
    let w = model.n_in();
    let a = w - s;
    grow(&mut scratch.x[0], n * w);
    grow(&mut scratch.x[1], n * w);
    grow(&mut scratch.delta, n * s);
    unit_scales(model, mask, &mut scratch.scales);
    match model.standardization() {
        None => shared_first_layer(model, state, &mut scratch.shared0),
        Some(st) => {
            grow(&mut scratch.net_input, s);
            let net_state = &mut scratch.net_input[..s];
            for (((o, &x), &m), &sd) in net_state
                .iter_mut()
                .zip(state)
                .zip(st.in_mean())
                .zip(st.in_std())
            {
                *o = (x - m) / sd;
            }
            shared_first_layer(model, net_state, &mut scratch.shared0);
        }
    }
    if packed.is_some() {
        pad_panels(model, &scratch.scales, &scratch.shared0, &mut scratch.bf16);
    }
    // Step 0's input: the shared state and the first actions.
    {
        let x0 = &mut scratch.x[0][..n * w];
        for (j, &sj) in state.iter().enumerate() {
            x0[j * n..(j + 1) * n].fill(sj);
        }
        write_actions(actions, 0, h, a, &mut x0[s * n..]);
    }
    for t in 0..h {
        let (cur, next) = {
            let (x0, x1) = scratch.x.split_at_mut(1);
            if t % 2 == 0 {
                (&mut x0[0], &mut x1[0])
            } else {
                (&mut x1[0], &mut x0[0])
            }
        };
        let delta = &mut scratch.delta[..n * s];
        predict_delta(
            model,
            products,
            packed,
            &scratch.scales,
            t == 0,
            &scratch.shared0,
            &cur[..n * w],
            n,
            &mut scratch.h,
            &mut scratch.bf16,
            &mut scratch.net_input,
            delta,
        );
        // The next input: the state columns advanced in place, then the next actions.
        for ((o, &si), &di) in next[..n * s]
            .iter_mut()
            .zip(&cur[..n * s])
            .zip(delta.iter())
        {
            *o = si + di;
        }
        if t + 1 < h {
            write_actions(actions, t + 1, h, a, &mut next[s * n..n * w]);
        }
        on_step(&Transitions {
            step: t,
            n,
            state_dim: s,
            action_dim: a,
            input: &cur[..n * w],
            next: &next[..n * w],
            delta,
        });
    }
}

/// Step `t`'s actions of every candidate (`actions`: `n × h × a`) as `a` columns of `n`.
fn write_actions(actions: &[f32], t: usize, h: usize, a: usize, out: &mut [f32]) {
    let n = actions.len() / (h * a);
    for d in 0..a {
        let col = &mut out[d * n..(d + 1) * n];
        for (i, o) in col.iter_mut().enumerate() {
            *o = actions[(i * h + t) * a + d];
        }
    }
}

/// The multiplier of every hidden unit under `mask`, layer after layer.
fn unit_scales(model: &MaskedMlp, mask: Mask<'_>, scales: &mut Vec<f32>) {
    let layers = model.layers();
    let total: usize = layers[..layers.len() - 1].iter().map(|l| l.n_out()).sum();
    grow(scales, total);
    let mut off = 0;
    for (k, layer) in layers[..layers.len() - 1].iter().enumerate() {
        let out = &mut scales[off..off + layer.n_out()];
        match (model.layout().entry_for(k), mask) {
            (Some(e), Mask::Shared(m)) => {
                let scale = model.mask_scale();
                for (o, &mj) in out.iter_mut().zip(&m[e.offset..e.offset + layer.n_out()]) {
                    *o = mj * scale;
                }
            }
            _ => out.fill(1.0),
        }
        off += layer.n_out();
    }
}

/// `W0[:, :S] s_0 + b0`: the first layer's output for the state every candidate starts
/// from (the action columns are added per candidate).
fn shared_first_layer(model: &MaskedMlp, state: &[f32], out: &mut Vec<f32>) {
    let l0 = &model.layers()[0];
    let s = state.len();
    grow(out, l0.n_out());
    let out = &mut out[..l0.n_out()];
    for ((o, row), &b) in out
        .iter_mut()
        .zip(l0.weight().chunks_exact(l0.n_in()))
        .zip(l0.bias())
    {
        let mut acc = 0.0f32;
        for (wi, si) in row[..s].iter().zip(state) {
            acc += wi * si;
        }
        *o = acc + b;
    }
}

/// The model's predicted state delta for a batch: `delta = f(input)`, `input` `n × (S +
/// A)` and `delta` `n × S`, both column-major. With `shared0`, every row's state is the
/// step-0 state whose first-layer output (with the bias) it holds, and only the action
/// columns are multiplied.
///
/// This is the one place that evaluates the model's layers (the rest of the rollout sees
/// only its inputs and outputs): the maths of [`MaskedMlp::forward`] for a shared mask or
/// eval mode, as one matrix product per layer, `Z = X Wᵀ`, with the bias, activation and
/// mask scale fused into one pass over its output. A model's standardisation is applied
/// to `input` (into `net_input`) and undone on `delta`.
#[allow(clippy::too_many_arguments)]
fn predict_delta(
    model: &MaskedMlp,
    products: Products,
    packed: Option<&PackedMlp>,
    scales: &[f32],
    step0: bool,
    shared0: &[f32],
    input: &[f32],
    n: usize,
    hidden: &mut [Vec<f32>; 2],
    bf16_scratch: &mut Bf16Scratch,
    net_input: &mut Vec<f32>,
    delta: &mut [f32],
) {
    let input: &[f32] = match model.standardization() {
        None => input,
        Some(st) => {
            grow(net_input, input.len());
            let cols = net_input[..input.len()].chunks_exact_mut(n);
            for (((o, x), &m), &sd) in cols
                .zip(input.chunks_exact(n))
                .zip(st.in_mean())
                .zip(st.in_std())
            {
                for (o, &x) in o.iter_mut().zip(x) {
                    *o = (x - m) / sd;
                }
            }
            &net_input[..input.len()]
        }
    };
    match packed {
        None => {
            let shared0 = if step0 { Some(shared0) } else { None };
            predict_network_delta(model, products, scales, shared0, input, n, hidden, delta)
        }
        Some(packed) => {
            predict_network_delta_bf16(packed, products, step0, input, n, bf16_scratch, delta)
        }
    }
    if let Some(st) = model.standardization() {
        for ((col, &m), &sd) in delta
            .chunks_exact_mut(n)
            .zip(st.out_mean())
            .zip(st.out_std())
        {
            for v in col {
                *v = *v * sd + m;
            }
        }
    }
}

/// [`predict_delta`] in the network's units.
#[allow(clippy::too_many_arguments)]
fn predict_network_delta(
    model: &MaskedMlp,
    products: Products,
    scales: &[f32],
    shared0: Option<&[f32]>,
    input: &[f32],
    n: usize,
    hidden: &mut [Vec<f32>; 2],
    delta: &mut [f32],
) {
    let layers = model.layers();
    let last = layers.len() - 1;
    let s = model.n_out();
    let act = model.activation();
    let mut off = 0;
    for (l, layer) in layers.iter().enumerate() {
        let (n_in, n_out) = (layer.n_in(), layer.n_out());
        // Wᵀ: `n_in × n_out`, column `o` the weights of output `o`.
        let wt = MatRef::from_row_major_slice(layer.weight(), n_out, n_in).transpose();
        let (src, dst) = {
            let (h0, h1) = hidden.split_at_mut(1);
            if l % 2 == 0 {
                (&mut h1[0], &mut h0[0])
            } else {
                (&mut h0[0], &mut h1[0])
            }
        };
        let dst: &mut [f32] = if l == last {
            &mut *delta
        } else {
            grow(dst, n_out * n);
            &mut dst[..n_out * n]
        };
        let x: MatRef<'_, f32> = if l == 0 {
            MatRef::from_column_major_slice(input, n, n_in)
        } else {
            MatRef::from_column_major_slice(&src[..n_in * n], n, n_in)
        };
        let (x, wt, bias) = match (l, shared0) {
            // Only the action columns: the state's part is in `sh`, with the bias.
            (0, Some(sh)) => (
                x.subcols(s, n_in - s),
                wt.subrows(s, n_in - s),
                &sh[..n_out],
            ),
            _ => (x, wt, layer.bias()),
        };
        let epilogue = if l == last {
            Epilogue::Bias
        } else {
            Epilogue::Hidden {
                scales: &scales[off..off + n_out],
                act,
            }
        };
        off += n_out;
        layer_product(products, x, wt, bias, epilogue, dst, 0, products.split);
    }
}

/// What follows a layer's product, column by column.
#[derive(Clone, Copy)]
pub(crate) enum Epilogue<'a> {
    /// Nothing (the products alone, for the benchmark).
    None,
    /// `z + b`.
    Bias,
    /// `act(z + b) · scale`.
    Hidden { scales: &'a [f32], act: Activation },
}

/// `out = x wt` then the epilogue, for the output columns `c0 .. c0 + wt.ncols()`
/// (`out` holds just those columns), split into `parts` blocks on rayon's threads.
#[allow(clippy::too_many_arguments)]
pub(crate) fn layer_product(
    products: Products,
    x: MatRef<'_, f32>,
    wt: MatRef<'_, f32>,
    bias: &[f32],
    epilogue: Epilogue<'_>,
    out: &mut [f32],
    c0: usize,
    parts: usize,
) {
    let n = x.nrows();
    let cols = wt.ncols();
    if parts <= 1 || cols < 2 {
        matmul(
            MatMut::from_column_major_slice_mut(out, n, cols),
            Accum::Replace,
            x,
            wt,
            1.0,
            products.par,
        );
        let b = &bias[c0..c0 + cols];
        match epilogue {
            Epilogue::None => {}
            Epilogue::Bias => bias_columns(out, n, b),
            Epilogue::Hidden { scales, act } => {
                bias_act_scale_columns(out, n, b, &scales[c0..c0 + cols], act)
            }
        }
        return;
    }
    let left = parts / 2;
    let mid = cols * left / parts;
    let (o0, o1) = out.split_at_mut(mid * n);
    let (w0, w1) = (wt.subcols(0, mid), wt.subcols(mid, cols - mid));
    #[cfg(feature = "parallel")]
    rayon::join(
        || layer_product(products, x, w0, bias, epilogue, o0, c0, left),
        || layer_product(products, x, w1, bias, epilogue, o1, c0 + mid, parts - left),
    );
    #[cfg(not(feature = "parallel"))]
    {
        layer_product(products, x, w0, bias, epilogue, o0, c0, left);
        layer_product(products, x, w1, bias, epilogue, o1, c0 + mid, parts - left);
    }
}

/// `column_o += bias_o` for the `bias.len()` columns of `n` values in `z`.
fn bias_columns(z: &mut [f32], n: usize, bias: &[f32]) {
    pulp::Arch::new().dispatch(
        #[inline(always)]
        || {
            for (col, &b) in z.chunks_exact_mut(n).zip(bias) {
                for v in col {
                    *v += b;
                }
            }
        },
    )
}

/// `column_o = act(column_o + bias_o) · scale_o` for the columns of `n` values in `z`.
fn bias_act_scale_columns(z: &mut [f32], n: usize, bias: &[f32], scale: &[f32], act: Activation) {
    match act {
        Activation::Relu => pulp::Arch::new().dispatch(
            #[inline(always)]
            || {
                for ((col, &b), &m) in z.chunks_exact_mut(n).zip(bias).zip(scale) {
                    for v in col {
                        *v = (*v + b).max(0.0) * m;
                    }
                }
            },
        ),
        _ => {
            for ((col, &b), &m) in z.chunks_exact_mut(n).zip(bias).zip(scale) {
                for v in col {
                    *v = act.apply(*v + b) * m;
                }
            }
        }
    }
}

/// The weights of `model` packed for [`Precision::Bf16`], or why it cannot run there.
fn pack_bf16(model: &MaskedMlp) -> Result<PackedMlp> {
    Precision::check_bf16_available()?;
    if model.activation() != Activation::Relu || model.layers().len() < 2 {
        return Err(Error::InvalidArgument {
            name: "precision",
            reason: format!(
                "bf16 runs ReLU networks of at least two layers, not {:?} with {} layer(s)",
                model.activation(),
                model.layers().len()
            ),
        });
    }
    #[cfg(target_arch = "x86_64")]
    {
        let layers = model.layers();
        let l0 = &layers[0];
        Ok(PackedMlp {
            first: bf16::PackedF32::new(l0.weight(), l0.bias(), l0.n_out(), l0.n_in()),
            rest: layers[1..]
                .iter()
                .map(|l| bf16::PackedBf16::new(l.weight(), l.bias(), l.n_out(), l.n_in()))
                .collect(),
        })
    }
    #[cfg(not(target_arch = "x86_64"))]
    Ok(PackedMlp)
}

/// The per-rollout epilogue vectors of the bf16 products, padded to whole panels: the
/// hidden units' multipliers (zero in the padding) and the step-0 first-layer bias.
fn pad_panels(model: &MaskedMlp, scales: &[f32], shared0: &[f32], out: &mut Bf16Scratch) {
    #[cfg(target_arch = "x86_64")]
    {
        let layers = model.layers();
        let hidden = &layers[..layers.len() - 1];
        let total: usize = hidden
            .iter()
            .map(|l| bf16::panels(l.n_out()) * bf16::NR)
            .sum();
        out.scales.clear();
        out.scales.resize(total, 0.0);
        let (mut src, mut dst) = (0, 0);
        for l in hidden {
            out.scales[dst..dst + l.n_out()].copy_from_slice(&scales[src..src + l.n_out()]);
            src += l.n_out();
            dst += bf16::panels(l.n_out()) * bf16::NR;
        }
        let n0 = layers[0].n_out();
        out.shared0.clear();
        out.shared0.resize(bf16::panels(n0) * bf16::NR, 0.0);
        out.shared0[..n0].copy_from_slice(&shared0[..n0]);
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (model, scales, shared0, out);
}

/// [`predict_network_delta`] on the bf16 products ([`Precision::Bf16`]); at `step0`,
/// every row's state is the step-0 state whose first-layer output is in the padded
/// `scratch.shared0`.
#[allow(clippy::too_many_arguments)]
fn predict_network_delta_bf16(
    packed: &PackedMlp,
    products: Products,
    step0: bool,
    input: &[f32],
    n: usize,
    scratch: &mut Bf16Scratch,
    delta: &mut [f32],
) {
    #[cfg(target_arch = "x86_64")]
    {
        use bf16::{NR, panels};
        let split = products.split;
        let first = &packed.first;
        let widest = packed
            .rest
            .iter()
            .map(|l| l.input_stride())
            .max()
            .unwrap_or(0);
        // Rows rounded up to the AMX kernel's blocks, which compute and drop the extra.
        let rows = n.div_ceil(bf16::AMX_ROWS) * bf16::AMX_ROWS;
        grow(&mut scratch.act[0], rows * widest);
        grow(&mut scratch.act[1], rows * widest);
        let (a0, a1) = scratch.act.split_at_mut(1);
        let (mut src, mut dst) = (&mut a0[0], &mut a1[0]);
        let s = packed.rest.last().map_or(0, |l| l.n_out);
        let (k0, bias0) = if step0 {
            (s, &scratch.shared0[..])
        } else {
            (0, &first.bias[..])
        };
        let mut off = 0;
        let p0 = panels(first.n_out) * NR;
        // Each layer writes its rows at the next layer's input stride.
        let stride = |i: usize| packed.rest[i].input_stride();
        // SAFETY: `pack_bf16` checked the CPU; the buffers hold `n` rows of every width.
        unsafe {
            bf16::first_layer(
                first,
                k0,
                input,
                n,
                bias0,
                &scratch.scales[..p0],
                src,
                stride(0),
                split,
            );
        }
        off += p0;
        let (hidden, last) = packed.rest.split_at(packed.rest.len() - 1);
        for (i, layer) in hidden.iter().enumerate() {
            let p = panels(layer.n_out) * NR;
            // SAFETY: as above.
            unsafe {
                let scales = &scratch.scales[off..off + p];
                bf16::hidden_layer(layer, src, n, scales, dst, stride(i + 1), split);
            }
            off += p;
            std::mem::swap(&mut src, &mut dst);
        }
        let last = &last[0];
        let ld = panels(last.n_out) * NR;
        grow(&mut scratch.out, n * ld);
        // SAFETY: as above.
        unsafe { bf16::last_layer(last, src, n, &mut scratch.out, ld, split) };
        for (j, col) in delta.chunks_exact_mut(n).enumerate() {
            for (i, d) in col.iter_mut().enumerate() {
                *d = scratch.out[i * ld + j];
            }
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (packed, products, step0, input, n, scratch, delta);
}

/// The bf16 products of one batch alone, for the benchmark: a forward pass of `n` rows
/// through the packed layers, every layer's epilogue fused as in a rollout.
pub(crate) struct Bf16Products {
    packed: PackedMlp,
    scratch: Bf16Scratch,
    input: Vec<f32>,
    delta: Vec<f32>,
    n: usize,
}

impl Bf16Products {
    pub(crate) fn new(model: &MaskedMlp, n: usize) -> Result<Self> {
        let packed = pack_bf16(model)?;
        let mut scratch = Bf16Scratch::default();
        let mut scales = Vec::new();
        unit_scales(model, Mask::Eval, &mut scales);
        let shared0 = vec![0.0f32; model.layers()[0].n_out()];
        pad_panels(model, &scales, &shared0, &mut scratch);
        Ok(Bf16Products {
            packed,
            scratch,
            input: vec![0.01f32; n * model.n_in()],
            delta: vec![0.0f32; n * model.n_out()],
            n,
        })
    }

    pub(crate) fn forward(&mut self, products: Products) {
        predict_network_delta_bf16(
            &self.packed,
            products,
            false,
            &self.input,
            self.n,
            &mut self.scratch,
            &mut self.delta,
        );
    }
}
