//! # smcd-core
//!
//! Sequential Monte Carlo Dropout (SMCD): adapt a dropout-trained MLP online by
//! tracking a particle filter over its dropout masks. Each step flips mask bits at random,
//! weights each particle by how well its masked network predicts the newest observation,
//! and resamples; the weighted mean mask (MMSE) gives one adapted network. Adaptation is
//! gradient-free and costs `N` batched forward passes.
//!
//! - [`MaskedMlp`]: the network (dense layers, ReLU/tanh/ELU, inverted-dropout masks on
//!   chosen hidden activations), batch forward, input Jacobian, loss gradients, and
//!   safetensors I/O ([`weights`]).
//! - [`SmcdFilter`]: the filter, bit-packed masks, geometric-skip bit flips, log-space
//!   weights, four resampling schemes ([`Resampling`]), deterministic for any thread count.
//! - [`Adapter`]: one trait for online adaptation, implemented by the filter
//!   ([`SmcdAdapter`]), the eval-mode network ([`EvalAdapter`]) and online gradient descent
//!   ([`GdAdapter`]).
//! - [`train`]: multi-task minibatch Adam and Reptile, deterministic under a seed.
//!
//! ```
//! use smcd_core::{Activation, FilterConfig, Layer, Mask, MaskSpec, MaskedMlp, PredictMode, SmcdFilter};
//!
//! # fn main() -> smcd_core::Result<()> {
//! // A 2 → 16 → 2 network with a mask on its hidden layer.
//! let w0: Vec<f32> = (0..32).map(|i| ((i * 7 % 11) as f32 - 5.0) / 5.0).collect();
//! let w1: Vec<f32> = (0..32).map(|i| ((i * 5 % 13) as f32 - 6.0) / 8.0).collect();
//! let model = MaskedMlp::new(
//!     vec![Layer::new(w0, vec![0.1; 16], 16, 2)?, Layer::new(w1, vec![0.0; 2], 2, 16)?],
//!     Activation::Relu,
//!     0.5,
//!     MaskSpec::Last,
//! )?;
//! // Observations from the same network under a hidden "true" mask.
//! let truth: Vec<f32> = (0..16).map(|j| (j % 3 != 0) as u8 as f32).collect();
//! let config = FilterConfig { n_particles: 200, flip_prob: 0.01, sigma_obs: 0.05.into(), ..Default::default() };
//! let mut filter = SmcdFilter::new(model.clone(), config)?;
//! for t in 0..30 {
//!     let x = [(t as f32 * 0.7).sin(), (t as f32 * 0.3).cos()];
//!     let z = model.forward(&x, 1, Mask::Shared(&truth))?;
//!     let report = filter.step(&x, &z)?;
//!     assert!(report.ess >= 1.0);
//! }
//! let y = filter.predict(&[0.2, -0.4], PredictMode::Mmse)?;
//! assert_eq!(y.len(), 2);
//! # Ok(()) }
//! ```
//!
//! ## When not to use it
//! smcd-core is a CPU library for small dense networks (the paper's models: a few layers,
//! widths up to a few thousand). It does not train convolutional or recurrent networks,
//! does not run on GPUs, and its particle batch is held in memory; for a network too big to
//! run `N` times per control step, adapt fewer layers (the default masks only the last
//! hidden layer, which costs about one forward pass per step).
//!
//! ## Threads and determinism
//! With the default `parallel` feature, particles are split into fixed chunks of
//! [`filter::CHUNK`] and processed on the current rayon pool (wrap calls in
//! `ThreadPool::install` to choose the pool). Every random number comes from a stream keyed
//! by `(seed, step, particle)` (see [`rng`]), so results are bit-identical for any thread
//! count. A steady-state step allocates nothing.
#![warn(missing_docs)]

#[doc = include_str!("../../../README.md")]
#[cfg(doctest)]
pub struct ReadmeDoctests;

pub mod adapt;
mod engine;
pub mod error;
pub mod filter;
mod kernels;
pub mod mlp;
pub mod optim;
pub mod plan;
pub mod resample;
pub mod rng;
pub mod standardize;
mod team;
pub mod train;
pub mod vrnn;
pub mod weights;

pub use adapt::{Adapter, EvalAdapter, GdAdapter, GdConfig, ModelView, SmcdAdapter};
pub use error::{Error, Result};
pub use filter::{
    FilterConfig, MaskInit, PredictMode, SigmaObs, SmcdFilter, StepPhases, StepReport,
};
pub use mlp::{
    Activation, Gradients, Layer, Mask, MaskEntry, MaskLayout, MaskSpec, MaskedMlp, Workspace,
};
pub use optim::{OptimizerKind, TrainableLayers};
pub use resample::Resampling;
pub use standardize::Standardization;
pub use train::{Dataset, MultiTaskConfig, ReptileConfig, TrainProgress, TrainReport};
pub use vrnn::{LatentEstimate, Vrnn, VrnnAdapter, VrnnConfig, VrnnTrainConfig};
