//! LV+N: a latent-variable baseline, a variational recurrent neural network (VRNN, Chung
//! et al. 2015) conditioned on the joint angles (appendix A.3).
//!
//! Where SMCD infers a dropout mask, this model infers a low-dimensional latent `z` (8 in
//! the paper) and a recurrent state `h` from the observations, and predicts the end
//! effector `y` from the joint angles `x` under them. Per step `t`, from `h_0 = 0`:
//!
//! ```text
//! features   φ_x = act(W x + b),  φ_y = act(W y + b),  φ_z = act(W z + b)
//! prior      p(z_t | h_{t-1})            = N(μ_p, σ_p²),  [μ_p, ρ_p] = prior(h_{t-1})
//! encoder    q(z_t | x_t, y_t, h_{t-1})  = N(μ_q, σ_q²),  [μ_q, ρ_q] = encoder([φ_x, φ_y, h_{t-1}])
//! decoder    p(y_t | x_t, z_t, h_{t-1})  = N(μ_y, σ_y²),  μ_y = decoder([φ_x, φ_z, h_{t-1}])
//! recurrence h_t = GRU([φ_x, φ_y, φ_z], h_{t-1})
//! ```
//!
//! `σ = softplus(ρ) + 10⁻³` for the prior and the encoder; the decoder's `σ_y` is one
//! learned value per output (`decoder.log_sigma`, homoscedastic): the bound then fits
//! the noise left once the latent has explained what it can, with no hand-set weight
//! between reconstruction and KL. The prior, encoder and decoder are MLPs with
//! `hidden_layers` hidden layers of `hidden_width` units.
//!
//! The recurrent cell is a GRU rather than a tanh RNN: it is what VRNN implementations
//! use, and its update gate can carry what the first observation said about the arm
//! into later steps unchanged (`h' = h` when the gate is 1), where a tanh cell must
//! rewrite its whole state every step. With the paper's sequences of length 2 the
//! recurrence runs once per training sequence, so this mostly matters at run time, when
//! the state is carried through a burn-in of many steps.
//!
//! - [`Vrnn`]: the parameters ([`Vrnn::init`], [`Vrnn::new`]), saved as safetensors
//!   (format `smcd-vrnn/1`, [`Vrnn::save`], [`Vrnn::load`]).
//! - [`train_vrnn`]: the ELBO with the reparameterisation trick, Adam, minibatches of
//!   length-`seq_len` windows of consecutive samples of one task (paper: 2), gradients
//!   by hand-written backpropagation through time; deterministic under a seed for any
//!   number of threads.
//! - [`evaluate_vrnn`]: the bound and the reconstruction error on held-out data.
//! - [`VrnnAdapter`]: the model as an [`crate::Adapter`]; what it predicts with is a
//!   [`LatentEstimate`] (`posterior`, `prior` or `recent:N` by name).
//!
//! ```
//! use smcd_core::vrnn::{LatentEstimate, Vrnn, VrnnAdapter, VrnnConfig, VrnnTrainConfig, train_vrnn};
//! use smcd_core::{Adapter, Dataset};
//!
//! # fn main() -> smcd_core::Result<()> {
//! // Two tasks of 40 samples: y = a · (cos x₀, sin x₁) with a task's own `a`.
//! let (mut x, mut y) = (Vec::new(), Vec::new());
//! for (task, a) in [0.6f32, 1.4].into_iter().enumerate() {
//!     for i in 0..40 {
//!         let q = [(i * 7 + task) as f32 * 0.3, (i * 3) as f32 * 0.2];
//!         x.extend(q);
//!         y.extend([a * q[0].cos(), a * q[1].sin()]);
//!     }
//! }
//! let data = Dataset::new(x, y, 2, 2, vec![0, 40, 80])?;
//! let config = VrnnConfig { state_dim: 8, feature_dim: 8, hidden_width: 16, ..Default::default() };
//! let mut model = Vrnn::init(config, 0)?;
//! let train = VrnnTrainConfig { epochs: 3, batch_size: 8, ..Default::default() };
//! let report = train_vrnn(&mut model, &data, &train, &mut |_| {})?;
//! assert_eq!(report.epoch_losses.len(), 3);
//!
//! let mut adapter = VrnnAdapter::new(model, LatentEstimate::PosteriorMean)?;
//! adapter.observe(&[0.1, 0.2], &[0.59, 0.12])?;
//! let mut y_hat = [0.0f32; 2];
//! adapter.predict_into(&[0.3, -0.1], &mut y_hat)?;
//! # Ok(()) }
//! ```

mod adapter;
mod arch;
mod elbo;
mod net;
mod real;
mod train;
mod weights;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result, check_finite_f32, check_len};
use crate::mlp::Activation;
use crate::rng::{Domain, Rng};

pub use adapter::{LatentEstimate, VrnnAdapter};
pub use train::{VrnnEvaluation, VrnnTrainConfig, VrnnTrainReport, evaluate_vrnn, train_vrnn};
pub use weights::FORMAT;

use arch::Arch;

/// The shape of a [`Vrnn`]. The defaults are the two-link arm's (2 joint angles in, 2
/// end-effector coordinates out) with the paper's latent of 8; the widths give 66,948
/// parameters, about the multi-task model of `smcd run` (2 → 256 → 256 → 2: 67,074).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VrnnConfig {
    /// Input width (`x`, the joint angles).
    pub n_in: usize,
    /// Output width (`y`, the end effector).
    pub n_out: usize,
    /// Latent width (`z`).
    pub latent_dim: usize,
    /// Recurrent state width (`h`, the GRU's).
    pub state_dim: usize,
    /// Width of each feature extractor's output (`φ_x`, `φ_y`, `φ_z`).
    pub feature_dim: usize,
    /// Width of the hidden layers of the prior, encoder and decoder.
    pub hidden_width: usize,
    /// Hidden layers of the prior, encoder and decoder (0: each is one linear layer).
    pub hidden_layers: usize,
    /// Activation of the feature extractors and hidden layers.
    pub activation: Activation,
}

impl Default for VrnnConfig {
    fn default() -> Self {
        VrnnConfig {
            n_in: 2,
            n_out: 2,
            latent_dim: 8,
            state_dim: 64,
            feature_dim: 32,
            hidden_width: 64,
            hidden_layers: 2,
            activation: Activation::Relu,
        }
    }
}

impl VrnnConfig {
    /// Every width must be at least 1.
    pub fn validate(&self) -> Result<()> {
        let widths = [
            ("n_in", self.n_in),
            ("n_out", self.n_out),
            ("latent_dim", self.latent_dim),
            ("state_dim", self.state_dim),
            ("feature_dim", self.feature_dim),
            ("hidden_width", self.hidden_width),
        ];
        for (name, w) in widths {
            if w == 0 {
                return Err(Error::InvalidArgument {
                    name,
                    reason: "must be at least 1".into(),
                });
            }
        }
        Ok(())
    }
}

/// A VRNN's configuration and parameters (one flat `f32` vector; [`Vrnn::tensors`]
/// names its pieces).
#[derive(Debug, Clone, PartialEq)]
pub struct Vrnn {
    config: VrnnConfig,
    arch: Arch,
    params: Vec<f32>,
}

/// Stream index of the initial weights.
const INIT_STREAM: u64 = 0x5652_4E4E_0001;

impl Vrnn {
    /// Fresh weights: dense layers like PyTorch's `nn.Linear` (uniform in `±1/√fan_in`),
    /// the GRU like `nn.GRU` (uniform in `±1/√state_dim`), `ln σ_y = 0`.
    ///
    /// ```
    /// use smcd_core::vrnn::{Vrnn, VrnnConfig};
    /// let model = Vrnn::init(VrnnConfig::default(), 7).unwrap();
    /// assert_eq!(model.n_params(), 66_948);
    /// ```
    pub fn init(config: VrnnConfig, seed: u64) -> Result<Self> {
        config.validate()?;
        let arch = Arch::new(&config);
        let mut rng = Rng::stream(seed, Domain::User, 0, INIT_STREAM);
        let mut params = vec![0.0f32; arch.n_params];
        for t in &arch.tensors {
            for p in &mut params[t.range()] {
                *p = ((rng.uniform() * 2.0 - 1.0) * t.init_bound) as f32;
            }
        }
        Ok(Vrnn {
            config,
            arch,
            params,
        })
    }

    /// A model from its configuration and flat parameters (in the order of
    /// [`Vrnn::tensors`]).
    ///
    /// ```
    /// use smcd_core::vrnn::{Vrnn, VrnnConfig};
    /// let a = Vrnn::init(VrnnConfig::default(), 1).unwrap();
    /// let b = Vrnn::new(a.config().clone(), a.params().to_vec()).unwrap();
    /// assert_eq!(a, b);
    /// assert!(Vrnn::new(VrnnConfig::default(), vec![0.0; 3]).is_err());
    /// ```
    pub fn new(config: VrnnConfig, params: Vec<f32>) -> Result<Self> {
        config.validate()?;
        let arch = Arch::new(&config);
        check_len("VRNN parameter count", arch.n_params, params.len())?;
        check_finite_f32("VRNN parameters", &params)?;
        Ok(Vrnn {
            config,
            arch,
            params,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &VrnnConfig {
        &self.config
    }
    /// Number of parameters.
    pub fn n_params(&self) -> usize {
        self.params.len()
    }
    /// All parameters, tensor after tensor.
    pub fn params(&self) -> &[f32] {
        &self.params
    }
    /// Input width.
    pub fn n_in(&self) -> usize {
        self.config.n_in
    }
    /// Output width.
    pub fn n_out(&self) -> usize {
        self.config.n_out
    }
    /// Every tensor as `(name, shape, values)`, in parameter order (weights row-major
    /// `[out, in]`).
    pub fn tensors(&self) -> impl Iterator<Item = (&str, &[usize], &[f32])> {
        self.arch
            .tensors
            .iter()
            .map(|t| (t.name.as_str(), t.shape.as_slice(), &self.params[t.range()]))
    }
    /// The values of the tensor `name`.
    pub fn tensor(&self, name: &str) -> Option<&[f32]> {
        self.arch
            .tensors
            .iter()
            .find(|t| t.name == name)
            .map(|t| &self.params[t.range()])
    }
    /// The decoder's observation noise `σ_y` per output.
    pub fn sigma_y(&self) -> Vec<f32> {
        let n = self.config.n_out;
        self.params[self.arch.log_sigma..self.arch.log_sigma + n]
            .iter()
            .map(|v| v.exp())
            .collect()
    }

    pub(crate) fn arch(&self) -> &Arch {
        &self.arch
    }
    pub(crate) fn params_mut(&mut self) -> &mut [f32] {
        &mut self.params
    }
}

#[cfg(test)]
mod tests;
