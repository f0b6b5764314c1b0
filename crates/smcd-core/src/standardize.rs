//! Per-feature standardisation of a model's inputs and targets, carried by the model.
//!
//! A [`MaskedMlp`](crate::MaskedMlp) with a [`Standardization`] computes
//! `y = net((x - in_mean) / in_std) * out_std + out_mean`: every public entry point takes
//! and returns raw units (`forward`, `input_jacobian`, `loss_and_grad`, the filter's
//! `step` and predictions, the planners' rollouts, training), and the network itself
//! (its layers) works in standardised units. Losses are in standardised target units:
//! the training loss, and the filter's likelihood, whose `sigma_obs` is a standard
//! deviation in standardised target units (so one noise level fits targets of very
//! different scales).

use crate::error::{Error, Result, check_finite_f32, check_len, shape};

/// The mean and standard deviation of each input and each target feature.
#[derive(Debug, Clone, PartialEq)]
pub struct Standardization {
    in_mean: Vec<f32>,
    in_std: Vec<f32>,
    out_mean: Vec<f32>,
    out_std: Vec<f32>,
}

/// A standard deviation below this (relative to 1) is taken as a constant feature, whose
/// standard deviation is set to 1 (it is only centred).
const CONSTANT_FEATURE_STD: f64 = 1e-8;

impl Standardization {
    /// Statistics from their four vectors: means finite, standard deviations finite and
    /// positive, `in_*` of one length and `out_*` of another.
    pub fn new(
        in_mean: Vec<f32>,
        in_std: Vec<f32>,
        out_mean: Vec<f32>,
        out_std: Vec<f32>,
    ) -> Result<Self> {
        check_len(
            "in_std length (in_mean length)",
            in_mean.len(),
            in_std.len(),
        )?;
        check_len(
            "out_std length (out_mean length)",
            out_mean.len(),
            out_std.len(),
        )?;
        check_finite_f32("in_mean", &in_mean)?;
        check_finite_f32("out_mean", &out_mean)?;
        for (what, v) in [("in_std", &in_std), ("out_std", &out_std)] {
            if let Some(index) = v.iter().position(|s| !(s.is_finite() && *s > 0.0)) {
                return Err(Error::InvalidStd {
                    what,
                    index,
                    value: f64::from(v[index]),
                });
            }
        }
        Ok(Standardization {
            in_mean,
            in_std,
            out_mean,
            out_std,
        })
    }

    /// The statistics of a data set: `x` is `rows × n_in` and `y` `rows × n_out`
    /// (row-major), `rows ≥ 1`. Means and population standard deviations are summed in
    /// f64 in row order; a constant feature gets a standard deviation of 1.
    pub fn fit(x: &[f32], y: &[f32], n_in: usize, n_out: usize) -> Result<Self> {
        if n_in == 0 || n_out == 0 || x.is_empty() || !x.len().is_multiple_of(n_in) {
            return Err(shape(
                "inputs length (rows * n_in, rows >= 1)",
                format!("a positive multiple of {n_in}"),
                x.len(),
            ));
        }
        let rows = x.len() / n_in;
        check_len("targets length (rows * n_out)", rows * n_out, y.len())?;
        check_finite_f32("inputs", x)?;
        check_finite_f32("targets", y)?;
        let (in_mean, in_std) = column_stats(x, n_in);
        let (out_mean, out_std) = column_stats(y, n_out);
        Self::new(in_mean, in_std, out_mean, out_std)
    }

    /// Input width.
    pub fn n_in(&self) -> usize {
        self.in_mean.len()
    }
    /// Target width.
    pub fn n_out(&self) -> usize {
        self.out_mean.len()
    }
    /// Per-input mean.
    pub fn in_mean(&self) -> &[f32] {
        &self.in_mean
    }
    /// Per-input standard deviation.
    pub fn in_std(&self) -> &[f32] {
        &self.in_std
    }
    /// Per-target mean.
    pub fn out_mean(&self) -> &[f32] {
        &self.out_mean
    }
    /// Per-target standard deviation.
    pub fn out_std(&self) -> &[f32] {
        &self.out_std
    }

    /// `raw` (rows of `n_in`) into standardised inputs `(x - in_mean) / in_std`, in `out`.
    pub fn inputs_into(&self, raw: &[f32], out: &mut [f32]) {
        affine_rows(raw, out, &self.in_mean, &self.in_std);
    }
    /// `raw` (rows of `n_out`) into standardised targets `(y - out_mean) / out_std`.
    pub fn targets_into(&self, raw: &[f32], out: &mut [f32]) {
        affine_rows(raw, out, &self.out_mean, &self.out_std);
    }
    /// Standardised outputs (rows of `n_out`) back into raw units, in place:
    /// `y * out_std + out_mean`.
    pub fn outputs_in_place(&self, y: &mut [f32]) {
        for row in y.chunks_exact_mut(self.out_mean.len()) {
            for ((v, &m), &s) in row.iter_mut().zip(&self.out_mean).zip(&self.out_std) {
                *v = *v * s + m;
            }
        }
    }
}

fn affine_rows(raw: &[f32], out: &mut [f32], mean: &[f32], std: &[f32]) {
    debug_assert_eq!(raw.len(), out.len());
    for (o, r) in out
        .chunks_exact_mut(mean.len())
        .zip(raw.chunks_exact(mean.len()))
    {
        for (((o, &r), &m), &s) in o.iter_mut().zip(r).zip(mean).zip(std) {
            *o = (r - m) / s;
        }
    }
}

fn column_stats(v: &[f32], width: usize) -> (Vec<f32>, Vec<f32>) {
    let rows = v.len() / width;
    let mut sum = vec![0.0f64; width];
    for row in v.chunks_exact(width) {
        for (s, &x) in sum.iter_mut().zip(row) {
            *s += f64::from(x);
        }
    }
    let mean: Vec<f64> = sum.iter().map(|s| s / rows as f64).collect();
    let mut sq = vec![0.0f64; width];
    for row in v.chunks_exact(width) {
        for ((s, &x), &m) in sq.iter_mut().zip(row).zip(&mean) {
            let d = f64::from(x) - m;
            *s += d * d;
        }
    }
    let std = sq
        .iter()
        .zip(&mean)
        .map(|(s, m)| {
            let sd = (s / rows as f64).sqrt();
            if sd <= CONSTANT_FEATURE_STD * m.abs().max(1.0) {
                1.0
            } else {
                sd as f32
            }
        })
        .collect();
    (mean.iter().map(|&m| m as f32).collect(), std)
}
