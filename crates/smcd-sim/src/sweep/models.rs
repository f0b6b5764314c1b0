//! The models a sweep's cells use, keyed by everything that determines them, and the
//! folder they are cached in.
//!
//! A cell that needs a trained network names it by a [`ModelSpec`]: the data, the network
//! and the optimiser settings, seeds included. Training is deterministic, so equal specs
//! give bit-identical models, and a sweep trains each distinct spec once, before the cells
//! that use it run (`run_sweep` in the parent module). With an output folder the models are
//! also kept as safetensors files named after their spec, so a restarted sweep loads
//! instead of retraining.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use smcd_core::train::{self, Dataset};
use smcd_core::{Activation, Error, MaskSpec, MaskedMlp, MultiTaskConfig, ReptileConfig, Result};

use crate::methods::Training;
use crate::two_link::{BabblingConfig, babbling_dataset, heldout_babbling};

/// A two-link arm model: `2 → d × depth → 2`, ReLU, dropout (and masks) on the last
/// hidden layer, trained on motor-babbling data by multi-task Adam or Reptile. The same
/// description as `smcd train`'s model sidecar, less what is fixed here (the task, the
/// activation and the mask layout).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TwoLinkModelSpec {
    /// Multi-task or Reptile.
    pub training: Training,
    /// Layer widths, input to output.
    pub widths: Vec<usize>,
    /// Dropout rate p.
    pub dropout: f32,
    /// The training set.
    pub data: BabblingConfig,
    /// Seed of the initial weights.
    pub init_seed: u64,
    /// Multi-task settings (training = multitask).
    pub multitask: Option<MultiTaskConfig>,
    /// Reptile settings (training = reptile).
    pub reptile: Option<ReptileConfig>,
}

/// The settings of a [`TwoLinkModelSpec`], as a sweep's parameters give them.
#[derive(Debug, Clone, PartialEq)]
pub struct TwoLinkTraining {
    /// Multi-task or Reptile.
    pub training: Training,
    /// Hidden width d.
    pub hidden: usize,
    /// Hidden layers.
    pub depth: usize,
    /// Dropout rate p.
    pub dropout: f32,
    /// Multi-task: Adam's learning rate; Reptile: the inner SGD rate (as `smcd train --lr`).
    pub lr: f32,
    /// Minibatch size.
    pub batch_size: usize,
    /// Epochs (Reptile: outer epochs, each visiting every task).
    pub epochs: usize,
    /// Training arms.
    pub tasks: usize,
    /// Babbling episodes per arm.
    pub episodes: usize,
    /// Steps per episode.
    pub episode_steps: usize,
    /// Reptile: the outer step size at the start (annealed linearly to 0).
    pub outer_lr: f32,
    /// Reptile: inner epochs over a task's data.
    pub inner_epochs: usize,
    /// Seed of the data, the initial weights and the training streams.
    pub seed: u64,
}

impl TwoLinkTraining {
    /// The model these settings train, described as `smcd train` describes the same
    /// settings (so `smcd train` with these options trains the same network).
    pub fn spec(&self) -> TwoLinkModelSpec {
        let mut widths = vec![2];
        widths.extend(std::iter::repeat_n(self.hidden, self.depth));
        widths.push(2);
        let data = BabblingConfig {
            n_tasks: self.tasks,
            episodes_per_task: self.episodes,
            steps_per_episode: self.episode_steps,
            seed: self.seed,
            ..Default::default()
        };
        let (multitask, reptile) = match self.training {
            Training::Multitask => (
                Some(MultiTaskConfig {
                    epochs: self.epochs,
                    batch_size: self.batch_size,
                    lr: self.lr,
                    seed: self.seed,
                }),
                None,
            ),
            Training::Reptile => (
                None,
                Some(ReptileConfig {
                    epochs: self.epochs,
                    batch_size: self.batch_size,
                    inner_lr: self.lr,
                    inner_epochs: self.inner_epochs,
                    outer_lr_start: self.outer_lr,
                    outer_lr_end: 0.0,
                    seed: self.seed,
                }),
            ),
        };
        TwoLinkModelSpec {
            training: self.training,
            widths,
            dropout: self.dropout,
            data,
            init_seed: self.seed,
            multitask,
            reptile,
        }
    }
}

impl TwoLinkModelSpec {
    /// Generate the data and train the model.
    ///
    /// # Errors
    /// Bad settings (from the data generator or the trainer), or a spec whose method's
    /// settings are missing.
    pub fn train(&self) -> Result<MaskedMlp> {
        let data = babbling_dataset(&self.data)?;
        let mut model = train::init_mlp(
            &self.widths,
            Activation::Relu,
            self.dropout,
            MaskSpec::Last,
            self.init_seed,
        )?;
        match (self.training, &self.multitask, &self.reptile) {
            (Training::Multitask, Some(c), _) => {
                train::train_multitask(&mut model, &data, c, &mut |_| {})?;
            }
            (Training::Reptile, _, Some(c)) => {
                train::train_reptile(&mut model, &data, c, &mut |_| {})?;
            }
            _ => {
                return Err(Error::InvalidArgument {
                    name: "model",
                    reason: format!("no {} settings in the model spec", self.training),
                });
            }
        }
        Ok(model)
    }

    /// The training set.
    pub fn training_data(&self) -> Result<Dataset> {
        babbling_dataset(&self.data)
    }

    /// The held-out set `smcd train` reports on: fresh arms from the same distribution
    /// ([`heldout_babbling`]).
    pub fn heldout_data(&self) -> Result<Dataset> {
        babbling_dataset(&heldout_babbling(&self.data))
    }
}

/// A model a cell needs, named by everything that determines it. Other tasks' protocols
/// add their own variants.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ModelSpec {
    /// A two-link arm model.
    TwoLink(TwoLinkModelSpec),
}

impl ModelSpec {
    /// The spec as canonical JSON: equal specs, equal keys.
    pub fn key(&self) -> String {
        serde_json::to_string(self).expect("a model spec serialises")
    }

    /// Parse a key written by [`ModelSpec::key`].
    ///
    /// # Errors
    /// [`Error::InvalidArgument`] naming `model_key` if it is not a model spec.
    pub fn from_key(key: &str) -> Result<Self> {
        serde_json::from_str(key).map_err(|e| Error::InvalidArgument {
            name: "model_key",
            reason: format!("not a model spec ({e})"),
        })
    }

    /// A file name for the model: 16 hex digits of a hash of its key.
    pub fn file_stem(&self) -> String {
        format!("{:016x}", fnv1a64(self.key().as_bytes()))
    }

    /// Train the model.
    ///
    /// # Errors
    /// As [`TwoLinkModelSpec::train`].
    pub fn train(&self) -> Result<MaskedMlp> {
        match self {
            ModelSpec::TwoLink(spec) => spec.train(),
        }
    }
}

/// FNV-1a, 64 bits: a stable hash for file names (not for security).
fn fnv1a64(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// A folder of trained models: `<stem>.safetensors` and `<stem>.json` (the spec's key, to
/// tell a hash collision or a foreign file from the model wanted).
#[derive(Debug, Clone)]
pub struct ModelCache {
    dir: PathBuf,
}

fn io_error(path: &Path, source: std::io::Error) -> Error {
    Error::Io {
        path: path.to_path_buf(),
        source,
    }
}

impl ModelCache {
    /// The cache in `dir` (created when the first model is saved).
    pub fn new(dir: impl Into<PathBuf>) -> Self {
        ModelCache { dir: dir.into() }
    }

    /// The folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    fn paths(&self, spec: &ModelSpec) -> (PathBuf, PathBuf) {
        let stem = spec.file_stem();
        (
            self.dir.join(format!("{stem}.safetensors")),
            self.dir.join(format!("{stem}.json")),
        )
    }

    /// The cached model of `spec`, if there is one whose key is `spec`'s. A file that cannot
    /// be read as the model is treated as absent (the model is then trained again and the
    /// file replaced).
    pub fn load(&self, spec: &ModelSpec) -> Option<MaskedMlp> {
        let (weights, key) = self.paths(spec);
        let stored = std::fs::read_to_string(&key).ok()?;
        if stored.trim_end() != spec.key() {
            return None;
        }
        MaskedMlp::load(&weights).ok()
    }

    /// The cached model's safetensors bytes, if [`ModelCache::load`] would find it.
    pub fn load_bytes(&self, spec: &ModelSpec) -> Option<Vec<u8>> {
        let (weights, _) = self.paths(spec);
        self.load(spec)?;
        std::fs::read(weights).ok()
    }

    /// Keep `model` as the model of `spec`. Each file is written under a temporary name and
    /// renamed into place, so a reader never sees half a file.
    ///
    /// # Errors
    /// [`Error::Io`] if the folder or a file cannot be written.
    pub fn save(&self, spec: &ModelSpec, model: &MaskedMlp) -> Result<()> {
        std::fs::create_dir_all(&self.dir).map_err(|e| io_error(&self.dir, e))?;
        let (weights, key) = self.paths(spec);
        let write = |path: &Path, bytes: &[u8]| -> Result<()> {
            let tmp = path.with_extension(format!("tmp{}", std::process::id()));
            std::fs::write(&tmp, bytes).map_err(|e| io_error(&tmp, e))?;
            std::fs::rename(&tmp, path).map_err(|e| io_error(path, e))
        };
        write(&weights, &model.to_safetensors_bytes()?)?;
        write(&key, (spec.key() + "\n").as_bytes())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny(seed: u64) -> TwoLinkTraining {
        TwoLinkTraining {
            training: Training::Multitask,
            hidden: 8,
            depth: 2,
            dropout: 0.5,
            lr: 1e-3,
            batch_size: 16,
            epochs: 1,
            tasks: 2,
            episodes: 2,
            episode_steps: 5,
            outer_lr: 0.1,
            inner_epochs: 1,
            seed,
        }
    }

    #[test]
    fn keys_tell_specs_apart_and_parse_back() {
        let a = ModelSpec::TwoLink(tiny(0).spec());
        let b = ModelSpec::TwoLink(tiny(1).spec());
        assert_ne!(a.key(), b.key());
        assert_ne!(a.file_stem(), b.file_stem());
        assert_eq!(ModelSpec::from_key(&a.key()).unwrap(), a);
        assert_eq!(a.file_stem().len(), 16);
        let e = ModelSpec::from_key("{}").unwrap_err().to_string();
        assert!(
            e.starts_with("invalid argument model_key: not a model spec"),
            "{e}"
        );
    }

    #[test]
    fn a_cached_model_is_the_trained_one_and_a_foreign_key_is_a_miss() {
        let dir = tempfile::tempdir().unwrap();
        let cache = ModelCache::new(dir.path().join("models"));
        let spec = ModelSpec::TwoLink(tiny(3).spec());
        assert!(cache.load(&spec).is_none());
        let model = spec.train().unwrap();
        cache.save(&spec, &model).unwrap();
        let back = cache.load(&spec).unwrap();
        assert_eq!(
            back.to_safetensors_bytes().unwrap(),
            model.to_safetensors_bytes().unwrap()
        );
        assert_eq!(
            cache.load_bytes(&spec).unwrap(),
            model.to_safetensors_bytes().unwrap()
        );
        // Same file name, another key: not this model.
        let key = dir
            .path()
            .join("models")
            .join(format!("{}.json", spec.file_stem()));
        std::fs::write(&key, "{\"two_link\": null}\n").unwrap();
        assert!(cache.load(&spec).is_none());
    }
}
