//! Every setting of the drone study in one place: the dataset, the networks, the
//! adaptation candidates, the look-ahead grid and the interpretability protocol, with the
//! embedded default and the appendix's sizes.
//!
//! The stages, in order (`examples/drone_protocols.rs` runs them):
//! 1. [`DroneDataset::generate`](super::DroneDataset::generate) with `dataset`;
//! 2. [`train_models`](super::train_models) with `models` (M and R);
//! 3. [`select_adaptation`](super::select_adaptation) with `selection` over the
//!    `lookahead` grid, on the known operators' held-out trajectories;
//! 4. [`drone_lookahead`](super::drone_lookahead) of the registry's look-ahead methods
//!    ([`LearnedMethod::lookahead_methods`](crate::methods::LearnedMethod::lookahead_methods))
//!    with the chosen settings;
//! 5. [`drone_interpret`](super::drone_interpret) with the chosen filter and `interpret`.
//!
//! The default ran the whole of it in 198 s and 214 s (two runs) on 2 cores shared with
//! other work (load average 4–10): data 3–6 s, training M and R 101–110 s, selection
//! 49–54 s, look-ahead 10–23 s, interpretation 22–32 s. The paper profile takes hours (its networks are 4 times wider,
//! its data 1.8 times larger and it trains 10 and 25 times as many epochs).

use serde::{Deserialize, Serialize};
use smcd_core::Result;

use super::behaviour::BehaviourConfig;
use super::dataset::DatasetConfig;
use super::interpret::InterpretConfig;
use super::lookahead::DroneLookaheadConfig;
use super::select::SelectionConfig;

/// The settings of the drone study (module docs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DroneStudyConfig {
    /// The operators and their landings.
    pub dataset: DatasetConfig,
    /// The behaviour-cloning networks and their training.
    pub models: BehaviourConfig,
    /// Candidate adaptation settings, scored on known held-out trajectories.
    pub selection: SelectionConfig,
    /// The look-ahead grid (also the selection's score).
    pub lookahead: DroneLookaheadConfig,
    /// What the masks know.
    pub interpret: InterpretConfig,
}

impl Default for DroneStudyConfig {
    /// The embedded default: 48 known operators × (8 training + 2 held-out) landings and
    /// 16 unknown operators × 4 (544 landings, about 129 000 steps), the default networks
    /// ([`BehaviourConfig::default`]), selection over 24 filters and 3 GD rates
    /// ([`SelectionConfig::default`]), the default grid and interpretation ratios.
    fn default() -> Self {
        DroneStudyConfig {
            dataset: DatasetConfig {
                n_known_operators: 48,
                n_unknown_operators: 16,
                train_per_operator: 8,
                heldout_per_operator: 2,
                unknown_per_operator: 4,
                ..DatasetConfig::default()
            },
            models: BehaviourConfig::default(),
            selection: SelectionConfig::default(),
            lookahead: DroneLookaheadConfig::default(),
            interpret: InterpretConfig::default(),
        }
    }
}

impl DroneStudyConfig {
    /// The appendix's sizes: our paper-scale dataset ([`DatasetConfig::paper`]), 512-wide
    /// networks, dropout 0.5, lr 1e-4, batch 64, 400 epochs of M and 1000 of R
    /// ([`BehaviourConfig::paper`]), filters with 200 or 1000 particles.
    pub fn paper() -> Self {
        DroneStudyConfig {
            dataset: DatasetConfig::paper(),
            models: BehaviourConfig::paper(),
            selection: SelectionConfig::paper(),
            lookahead: DroneLookaheadConfig::paper(),
            interpret: InterpretConfig::paper(),
        }
    }

    /// `Ok` if every part is usable, else the first error, naming the setting.
    pub fn validate(&self) -> Result<()> {
        self.dataset.validate()?;
        self.models.validate()?;
        self.selection.validate()?;
        self.lookahead.validate()?;
        self.interpret.validate()
    }
}
