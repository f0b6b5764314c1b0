//! Model-predictive planners: the cross-entropy method ([`Method::Cem`]), MPPI
//! ([`Method::Mppi`]) and random shooting ([`Method::RandomShooting`]) over action
//! sequences within bounds, and the batched rollout of a learned dynamics model that
//! they maximise ([`ModelRollout`]).
//!
//! The planners know no task: a [`Planner`] maximises any [`Objective`], a value for each
//! of a batch of action sequences `[B, H, A]`, within [`ActionBounds`], warm-started from
//! its previous solution. [`ModelRollout`] is the objective of model-based control: the
//! return of each sequence rolled out through a [`MaskedMlp`](crate::MaskedMlp)
//! `[state, action] → state delta` under one mask (eval mode, or a filter's MMSE mask),
//! with a [`Reward`] on the predicted transitions, as one matrix product per layer and
//! step over a chunk of candidates.
//!
//! ```
//! use smcd_core::plan::{ActionBounds, LinearDeltaReward, Method, ModelRollout, PlanScratch, Planner};
//! use smcd_core::{Activation, Mask, MaskSpec, train::init_mlp};
//!
//! # fn main() -> smcd_core::Result<()> {
//! // A (random, untrained) dynamics model of a state of 4 and an action of 2.
//! let model = init_mlp(&[6, 32, 4], Activation::Relu, 0.5, MaskSpec::Last, 0)?;
//! let reward = LinearDeltaReward::coordinate(4, 0, 1.0, 0.0)?; // progress of coordinate 0
//! let mut planner = Planner::new(Method::cem(), 10, ActionBounds::symmetric(2, 1.0)?, 0)?;
//! let mut scratch = PlanScratch::default();
//! let mut state = vec![0.0f32; 4];
//! for _ in 0..3 {
//!     let objective = ModelRollout::new(&model, Mask::Eval, &state, &reward)?;
//!     let action = planner.plan(&objective, &mut scratch)?.to_vec();
//!     // ... apply `action` to the system, observe the next state ...
//!     # state[0] += action[0] * 0.1;
//! }
//! # Ok(()) }
//! ```
//!
//! ## Threads and determinism
//! A planning call samples its population and evaluates it in chunks of
//! [`Planner::chunk_size`] candidates on rayon's current pool (with the default `parallel`
//! feature); each chunk is one batch through the objective. A model rollout runs each
//! chunk's matrix products on the chunk's thread, or splits each product into blocks of
//! output columns over the threads ([`ModelRollout::with_product_split`]). Every
//! candidate's random numbers come from its own stream keyed by `(seed, call, iteration,
//! candidate)`, chunks and blocks depend only on the settings, and the ranking breaks ties
//! by candidate index, so the result is bit-identical for any thread count.
//!
//! ## Precision
//! The rollout's products are f32 by default; [`ModelRollout::with_precision`] with
//! [`Precision::Bf16`] runs them on bf16 weights and activations with f32 sums (AMX or
//! AVX-512 BF16), about three times faster on the quadruped-sized model where AMX is
//! available.
//!
//! ## When not to use it
//! These are sampling planners for a few hundred candidates through a small dense model
//! on the CPU; they do not differentiate through the model (no gradient-based trajectory
//! optimisation) and they plan one action sequence per call (no tree or policy search).

mod bench;
mod bounds;
mod cem;
mod mppi;
mod objective;
mod planner;
mod reward;
mod rollout;
mod sample;
mod shooting;

pub use bench::{PeerWorkload, PlanBench, bench_plan, peer_model};
pub use bounds::ActionBounds;
pub use cem::CemConfig;
pub use mppi::MppiConfig;
pub use objective::{FnObjective, Objective, PlanScratch};
pub use planner::{DEFAULT_CHUNK_SIZE, Method, Planner};
pub use reward::{Candidate, FnReward, LinearDeltaReward, Reward, Transitions};
pub use rollout::{ModelRollout, PackedWeights, Precision, RolloutScratch};
pub use shooting::ShootingConfig;

use crate::error::{Error, Result};

/// `Ok` when `ok`, else the error naming the planner setting `name`.
pub(crate) fn setting(
    name: &'static str,
    value: f64,
    ok: bool,
    expected: impl Into<String>,
) -> Result<()> {
    if ok {
        Ok(())
    } else {
        Err(Error::InvalidPlannerSetting {
            name,
            value,
            expected: expected.into(),
        })
    }
}
