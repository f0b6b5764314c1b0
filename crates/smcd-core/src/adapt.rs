//! Online adaptation methods behind one trait: the SMCD filter, no adaptation (eval mode)
//! and online gradient descent on the weights.

use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result, check_finite_f32, check_len};
use crate::filter::{PredictMode, SmcdFilter};
use crate::mlp::{Gradients, Mask, MaskedMlp, Workspace};
use crate::optim::{Optimizer, OptimizerKind, TrainableLayers};

/// An online adaptation method: it observes `(x, z)` pairs and predicts at new inputs.
///
/// `x` has the model's input width, `z` and predictions its output width; Jacobians are
/// row-major `n_out × n_in`. Implementations never change state on an `Err`.
pub trait Adapter: Send {
    /// A short label (`"SMCD"`, `"None"`, `"GD"`, …).
    fn name(&self) -> &str;
    /// Input width.
    fn n_in(&self) -> usize;
    /// Output width.
    fn n_out(&self) -> usize;
    /// Take one observation `z` made at input `x`.
    fn observe(&mut self, x: &[f32], z: &[f32]) -> Result<()>;
    /// Predict at `x` with the current estimate.
    fn predict_into(&mut self, x: &[f32], out: &mut [f32]) -> Result<()>;
    /// The input Jacobian of the current estimate at `x`.
    fn jacobian_into(&mut self, x: &[f32], out: &mut [f32]) -> Result<()>;
    /// Forget everything observed (start a new task).
    fn reset(&mut self) -> Result<()>;
}

/// The SMCD filter as an [`Adapter`]: predictions with a chosen [`PredictMode`],
/// Jacobians under the MMSE mask. `reset` rebuilds the filter from its configuration.
///
/// # Examples
///
/// ```
/// use smcd_core::{Adapter, FilterConfig, PredictMode, SmcdAdapter, SmcdFilter};
///
/// # fn model() -> smcd_core::Result<smcd_core::MaskedMlp> {
/// #     use smcd_core::{Activation, Layer, MaskSpec, MaskedMlp};
/// #     let w0: Vec<f32> = (0..32).map(|i| ((i * 7 % 11) as f32 - 5.0) / 5.0).collect();
/// #     let w1: Vec<f32> = (0..32).map(|i| ((i * 5 % 13) as f32 - 6.0) / 8.0).collect();
/// #     let layers = vec![Layer::new(w0, vec![0.1; 16], 16, 2)?, Layer::new(w1, vec![0.0; 2], 2, 16)?];
/// #     MaskedMlp::new(layers, Activation::Relu, 0.5, MaskSpec::Last)
/// # }
/// # fn main() -> smcd_core::Result<()> {
/// let filter = SmcdFilter::new(model()?, FilterConfig { n_particles: 50, ..Default::default() })?;
/// let mut smcd = SmcdAdapter::new(filter, PredictMode::Mmse);
/// smcd.observe(&[0.2, -0.4], &[0.5, 0.1])?;
/// let (mut y, mut jac) = ([0.0; 2], [0.0; 4]);
/// smcd.predict_into(&[0.2, -0.4], &mut y)?;
/// smcd.jacobian_into(&[0.2, -0.4], &mut jac)?;
/// assert_eq!(smcd.filter().steps(), 1);
/// smcd.reset()?;
/// assert_eq!(smcd.filter().steps(), 0);
/// # Ok(()) }
/// ```
#[derive(Debug)]
pub struct SmcdAdapter {
    filter: SmcdFilter,
    mode: PredictMode,
    label: String,
}

impl SmcdAdapter {
    /// Wrap a filter.
    pub fn new(filter: SmcdFilter, mode: PredictMode) -> Self {
        SmcdAdapter {
            filter,
            mode,
            label: "SMCD".into(),
        }
    }
    /// The filter inside.
    pub fn filter(&self) -> &SmcdFilter {
        &self.filter
    }
    /// Mutable access to the filter inside.
    pub fn filter_mut(&mut self) -> &mut SmcdFilter {
        &mut self.filter
    }
    /// Use another label.
    pub fn with_label(mut self, label: impl Into<String>) -> Self {
        self.label = label.into();
        self
    }
}

impl Adapter for SmcdAdapter {
    fn name(&self) -> &str {
        &self.label
    }
    fn n_in(&self) -> usize {
        self.filter.model().n_in()
    }
    fn n_out(&self) -> usize {
        self.filter.model().n_out()
    }
    fn observe(&mut self, x: &[f32], z: &[f32]) -> Result<()> {
        self.filter.step(x, z).map(|_| ())
    }
    fn predict_into(&mut self, x: &[f32], out: &mut [f32]) -> Result<()> {
        self.filter.predict_into(x, self.mode, out)
    }
    fn jacobian_into(&mut self, x: &[f32], out: &mut [f32]) -> Result<()> {
        self.filter.jacobian_into(x, out)
    }
    fn reset(&mut self) -> Result<()> {
        self.filter = SmcdFilter::new(
            Arc::clone(self.filter.model()),
            self.filter.config().clone(),
        )?;
        Ok(())
    }
}

/// No adaptation: the eval-mode network.
///
/// # Examples
///
/// ```
/// use smcd_core::{Adapter, EvalAdapter, Mask};
///
/// # fn model() -> smcd_core::Result<smcd_core::MaskedMlp> {
/// #     use smcd_core::{Activation, Layer, MaskSpec, MaskedMlp};
/// #     let w0: Vec<f32> = (0..32).map(|i| ((i * 7 % 11) as f32 - 5.0) / 5.0).collect();
/// #     let w1: Vec<f32> = (0..32).map(|i| ((i * 5 % 13) as f32 - 6.0) / 8.0).collect();
/// #     let layers = vec![Layer::new(w0, vec![0.1; 16], 16, 2)?, Layer::new(w1, vec![0.0; 2], 2, 16)?];
/// #     MaskedMlp::new(layers, Activation::Relu, 0.5, MaskSpec::Last)
/// # }
/// # fn main() -> smcd_core::Result<()> {
/// let model = model()?;
/// let mut none = EvalAdapter::new(model.clone());
/// none.observe(&[0.2, -0.4], &[0.5, 0.1])?; // checked, then ignored
/// let mut y = [0.0; 2];
/// none.predict_into(&[0.3, 0.1], &mut y)?;
/// assert_eq!(y.to_vec(), model.forward(&[0.3, 0.1], 1, Mask::Eval)?);
/// # Ok(()) }
/// ```
#[derive(Debug, Clone)]
pub struct EvalAdapter {
    model: Arc<MaskedMlp>,
    ws: Workspace,
    label: String,
}

impl EvalAdapter {
    /// The eval-mode network of `model`.
    pub fn new(model: impl Into<Arc<MaskedMlp>>) -> Self {
        EvalAdapter {
            model: model.into(),
            ws: Workspace::default(),
            label: "None".into(),
        }
    }
    /// Use another label.
    pub fn with_label(mut self, label: impl Into<String>) -> Self {
        self.label = label.into();
        self
    }
}

impl Adapter for EvalAdapter {
    fn name(&self) -> &str {
        &self.label
    }
    fn n_in(&self) -> usize {
        self.model.n_in()
    }
    fn n_out(&self) -> usize {
        self.model.n_out()
    }
    fn observe(&mut self, x: &[f32], z: &[f32]) -> Result<()> {
        check_len("input length (n_in)", self.model.n_in(), x.len())?;
        check_len("observation length (n_out)", self.model.n_out(), z.len())?;
        check_finite_f32("input", x)?;
        check_finite_f32("observation", z)
    }
    fn predict_into(&mut self, x: &[f32], out: &mut [f32]) -> Result<()> {
        self.model.forward_into(x, 1, Mask::Eval, out, &mut self.ws)
    }
    fn jacobian_into(&mut self, x: &[f32], out: &mut [f32]) -> Result<()> {
        self.model
            .input_jacobian_into(x, Mask::Eval, out, &mut self.ws)
    }
    fn reset(&mut self) -> Result<()> {
        Ok(())
    }
}

/// Settings of online gradient descent (`docs/architecture.md`, "Adaptation methods").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GdConfig {
    /// Learning rate η.
    pub lr: f32,
    /// Gradient steps after each observation (K).
    pub steps: usize,
    /// Sliding window of the last W observations.
    pub window: usize,
    /// SGD or Adam.
    pub optimizer: OptimizerKind,
    /// All layers or the output layer only.
    pub layers: TrainableLayers,
}

impl Default for GdConfig {
    fn default() -> Self {
        GdConfig {
            lr: 1e-3,
            steps: 1,
            window: 16,
            optimizer: OptimizerKind::Adam,
            layers: TrainableLayers::All,
        }
    }
}

/// Online gradient descent on the weights, dropout off, over a sliding window.
///
/// # Examples
///
/// ```
/// use smcd_core::{Adapter, GdAdapter, GdConfig};
///
/// # fn model() -> smcd_core::Result<smcd_core::MaskedMlp> {
/// #     use smcd_core::{Activation, Layer, MaskSpec, MaskedMlp};
/// #     let w0: Vec<f32> = (0..32).map(|i| ((i * 7 % 11) as f32 - 5.0) / 5.0).collect();
/// #     let w1: Vec<f32> = (0..32).map(|i| ((i * 5 % 13) as f32 - 6.0) / 8.0).collect();
/// #     let layers = vec![Layer::new(w0, vec![0.1; 16], 16, 2)?, Layer::new(w1, vec![0.0; 2], 2, 16)?];
/// #     MaskedMlp::new(layers, Activation::Relu, 0.5, MaskSpec::Last)
/// # }
/// # fn main() -> smcd_core::Result<()> {
/// let config = GdConfig { lr: 1e-2, steps: 5, ..Default::default() };
/// let mut gd = GdAdapter::new(model()?, config)?;
/// let (x, z) = ([0.2, -0.4], [0.5, 0.1]);
/// let error = |gd: &mut GdAdapter| -> smcd_core::Result<f32> {
///     let mut y = [0.0; 2];
///     gd.predict_into(&x, &mut y)?;
///     Ok((y[0] - z[0]).powi(2) + (y[1] - z[1]).powi(2))
/// };
/// let before = error(&mut gd)?;
/// gd.observe(&x, &z)?;
/// assert!(error(&mut gd)? < before);
/// gd.reset()?; // back to the initial weights
/// assert_eq!(error(&mut gd)?, before);
/// # Ok(()) }
/// ```
#[derive(Debug, Clone)]
pub struct GdAdapter {
    initial: Arc<MaskedMlp>,
    model: MaskedMlp,
    config: GdConfig,
    opt: Optimizer,
    grads: Gradients,
    ws: Workspace,
    xs: Vec<f32>,
    zs: Vec<f32>,
    seen: usize,
    label: String,
}

impl GdAdapter {
    /// Adapt a copy of `model` with `config`.
    pub fn new(model: impl Into<Arc<MaskedMlp>>, config: GdConfig) -> Result<Self> {
        if !(config.lr.is_finite() && config.lr > 0.0) {
            return Err(Error::InvalidArgument {
                name: "lr",
                reason: format!("must be finite and > 0, got {}", config.lr),
            });
        }
        if config.window == 0 {
            return Err(Error::InvalidArgument {
                name: "window",
                reason: "must be at least 1".into(),
            });
        }
        let initial = model.into();
        let model = (*initial).clone();
        let opt = Optimizer::new(config.optimizer, config.layers, &model);
        let grads = Gradients::zeros_like(&model);
        let (n_in, n_out, w) = (model.n_in(), model.n_out(), config.window);
        Ok(GdAdapter {
            initial,
            opt,
            grads,
            ws: Workspace::default(),
            xs: vec![0.0; w * n_in],
            zs: vec![0.0; w * n_out],
            seen: 0,
            model,
            config,
            label: "GD".into(),
        })
    }
    /// The adapted network.
    pub fn model(&self) -> &MaskedMlp {
        &self.model
    }
    /// Use another label.
    pub fn with_label(mut self, label: impl Into<String>) -> Self {
        self.label = label.into();
        self
    }
}

impl Adapter for GdAdapter {
    fn name(&self) -> &str {
        &self.label
    }
    fn n_in(&self) -> usize {
        self.model.n_in()
    }
    fn n_out(&self) -> usize {
        self.model.n_out()
    }
    fn observe(&mut self, x: &[f32], z: &[f32]) -> Result<()> {
        let (n_in, n_out) = (self.model.n_in(), self.model.n_out());
        check_len("input length (n_in)", n_in, x.len())?;
        check_len("observation length (n_out)", n_out, z.len())?;
        check_finite_f32("input", x)?;
        check_finite_f32("observation", z)?;
        let slot = self.seen % self.config.window;
        self.xs[slot * n_in..(slot + 1) * n_in].copy_from_slice(x);
        self.zs[slot * n_out..(slot + 1) * n_out].copy_from_slice(z);
        self.seen += 1;
        let batch = self.seen.min(self.config.window);
        for _ in 0..self.config.steps {
            self.model.loss_and_grad(
                &self.xs[..batch * n_in],
                &self.zs[..batch * n_out],
                batch,
                Mask::Eval,
                &mut self.grads,
                &mut self.ws,
            )?;
            self.opt.step(&mut self.model, &self.grads, self.config.lr);
        }
        Ok(())
    }
    fn predict_into(&mut self, x: &[f32], out: &mut [f32]) -> Result<()> {
        self.model.forward_into(x, 1, Mask::Eval, out, &mut self.ws)
    }
    fn jacobian_into(&mut self, x: &[f32], out: &mut [f32]) -> Result<()> {
        self.model
            .input_jacobian_into(x, Mask::Eval, out, &mut self.ws)
    }
    fn reset(&mut self) -> Result<()> {
        self.model = (*self.initial).clone();
        self.opt.reset();
        self.seen = 0;
        Ok(())
    }
}
