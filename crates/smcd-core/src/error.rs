//! The one error type of `smcd-core`.

use std::path::PathBuf;

/// Everything that can go wrong in `smcd-core`. Bad input is always an `Err`, never a
/// panic, and a method that returns an error leaves its receiver exactly as it was.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A length or dimension does not match what the model or filter expects.
    #[error("shape mismatch for {what}: expected {expected}, got {got}")]
    ShapeMismatch {
        /// What was measured, e.g. `"observation length"` or `"layers.1.weight"`.
        what: String,
        /// The expected size, written out (`"2"`, `"[64, 2]"`).
        expected: String,
        /// The size that was given.
        got: String,
    },
    /// An input contains NaN or infinity.
    #[error("{what} contains a non-finite value ({value}) at index {index}")]
    NonFinite {
        /// Which input, e.g. `"observation"`.
        what: &'static str,
        /// The first offending index.
        index: usize,
        /// The offending value.
        value: f64,
    },
    /// The observation noise standard deviation must be finite and positive.
    #[error("sigma_obs must be finite and > 0, got {value}")]
    InvalidSigma {
        /// The rejected value.
        value: f64,
    },
    /// The bit-flip probability must lie in [0, 1].
    #[error("flip_prob must lie in [0, 1], got {value}")]
    InvalidFlipProb {
        /// The rejected value.
        value: f64,
    },
    /// The ESS threshold (fraction of N) must lie in [0, 1].
    #[error("ess_threshold must lie in [0, 1], got {value}")]
    InvalidEssThreshold {
        /// The rejected value.
        value: f64,
    },
    /// A filter needs at least one particle.
    #[error("n_particles must be at least 1, got 0")]
    ZeroParticles,
    /// The dropout rate must lie in [0, 1).
    #[error("dropout rate must lie in [0, 1), got {value}")]
    InvalidDropout {
        /// The rejected value.
        value: f64,
    },
    /// A real-valued mask entry lies outside [0, 1].
    #[error("mask value {value} at index {index} lies outside [0, 1]")]
    MaskOutOfRange {
        /// Index into the mask.
        index: usize,
        /// The offending value.
        value: f64,
    },
    /// The mask layout is not valid for this network.
    #[error("invalid mask layout: {reason}")]
    InvalidMaskLayout {
        /// What is wrong.
        reason: String,
    },
    /// A network needs at least one layer.
    #[error("a network needs at least one layer")]
    NoLayers,
    /// The model has no masked units, so there is nothing to filter.
    #[error("the model has an empty mask layout (mask dimension 0); a filter needs masks")]
    EmptyMaskLayout,
    /// Every particle's likelihood was non-finite (the network produced NaN or infinity).
    #[error("every particle produced a non-finite likelihood; the step was not applied")]
    AllLikelihoodsNonFinite,
    /// A weights file lacks a tensor the layout needs.
    #[error("missing tensor {name:?} in weights file")]
    MissingTensor {
        /// The tensor's name.
        name: String,
    },
    /// A weights file holds a tensor nobody asked for.
    #[error("unexpected tensor {name:?} in weights file")]
    UnexpectedTensor {
        /// The tensor's name.
        name: String,
    },
    /// A tensor has a dtype other than F32.
    #[error("tensor {name:?} has dtype {dtype}, expected F32")]
    WrongDtype {
        /// The tensor's name.
        name: String,
        /// The dtype found.
        dtype: String,
    },
    /// The safetensors metadata is missing a key or holds a bad value.
    #[error("bad metadata {key:?}: {reason}")]
    BadMetadata {
        /// The metadata key.
        key: String,
        /// What is wrong with it.
        reason: String,
    },
    /// The safetensors container itself is corrupt.
    #[error("corrupt safetensors data: {0}")]
    Safetensors(#[from] safetensors::SafeTensorError),
    /// Reading or writing a file failed.
    #[error("i/o error on {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A planner setting lies outside its range.
    #[error("planner setting {name} = {value} is out of range: expected {expected}")]
    InvalidPlannerSetting {
        /// The setting, e.g. `"cem.elites"`.
        name: &'static str,
        /// The rejected value.
        value: f64,
        /// The valid range, written out (`"2 ..= population (200)"`).
        expected: String,
    },
    /// A standardisation's standard deviation is not a finite positive number.
    #[error("standardisation {what}[{index}] = {value} must be finite and > 0")]
    InvalidStd {
        /// Which statistic, `"in_std"` or `"out_std"`.
        what: &'static str,
        /// The feature's index.
        index: usize,
        /// The rejected value.
        value: f64,
    },
    /// Any other invalid argument, named.
    #[error("invalid argument {name}: {reason}")]
    InvalidArgument {
        /// The argument.
        name: &'static str,
        /// What is wrong.
        reason: String,
    },
}

/// `Result` with [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

pub(crate) fn shape(what: impl Into<String>, expected: impl ToString, got: impl ToString) -> Error {
    Error::ShapeMismatch {
        what: what.into(),
        expected: expected.to_string(),
        got: got.to_string(),
    }
}

pub(crate) fn check_len(what: &str, expected: usize, got: usize) -> Result<()> {
    if expected == got {
        Ok(())
    } else {
        Err(shape(what, expected, got))
    }
}

pub(crate) fn check_finite_f32(what: &'static str, xs: &[f32]) -> Result<()> {
    match xs.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(index) => Err(Error::NonFinite {
            what,
            index,
            value: f64::from(xs[index]),
        }),
    }
}

/// The variant of `all` whose `name` is `text`: the one parser behind the `FromStr` of every
/// config enum (each enum's `name` is its one list of names, shared with its `Display`). An
/// unknown name is an [`Error::InvalidArgument`] for `what` that lists the accepted names.
pub(crate) fn parse_name<T: Copy>(
    what: &'static str,
    text: &str,
    all: &[T],
    name: impl Fn(T) -> &'static str,
) -> Result<T> {
    all.iter()
        .copied()
        .find(|&v| name(v) == text)
        .ok_or_else(|| Error::InvalidArgument {
            name: what,
            reason: format!(
                "expected one of {}, got {text:?}",
                all.iter()
                    .map(|&v| format!("{:?}", name(v)))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        })
}
