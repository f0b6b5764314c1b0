//! Choosing the adaptation settings on the *known* operators' held-out trajectories,
//! never on the unknown operators'.
//!
//! Each candidate filter (particles × flip probability × σ) runs `M+S` over the look-ahead
//! grid on the known held-out trajectories, and each candidate GD learning rate runs
//! `M+G` there; the score of a candidate is its RMSE averaged over every trajectory and
//! cell, and the lowest score wins (the first candidate in the listed order on a tie).
//! The chosen filter serves `R+S` and the chosen rate `R+G` too (tuning them on the
//! Reptile network would cost as much again). The known group's look-ahead numbers are
//! then mildly optimistic for the adapted methods (a handful of settings chosen on those
//! very trajectories); the unknown group's are untouched.

use serde::{Deserialize, Serialize};
use smcd_core::{Error, FilterConfig, GdConfig, Result, SigmaObs};

use super::behaviour::DroneModels;
use super::dataset::{DroneDataset, Split};
use super::lookahead::{DroneLookaheadConfig, sorted_ratios, unit_rmse};
use super::methods::{DroneMethodFactory, default_adaptation};
use crate::methods::{Adaptation, AdaptationConfig, LearnedMethod, Training};
use crate::protocol::Progress;

/// The candidates of [`select_adaptation`] and the settings they vary from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SelectionConfig {
    /// Everything not varied (resampling, predict mode, GD window and optimiser, seeds).
    pub base: AdaptationConfig,
    /// Candidate particle counts.
    pub n_particles: Vec<usize>,
    /// Candidate bit-flip probabilities.
    pub flip_probs: Vec<f64>,
    /// Candidate observation noise σ, in stick units.
    pub sigma_obs: Vec<f64>,
    /// Candidate GD learning rates.
    pub gd_lrs: Vec<f32>,
}

impl Default for SelectionConfig {
    /// 100 or 400 particles; flip 0.002, 0.01, 0.03; σ 0.05, 0.1, 0.2, 0.4 sticks (the
    /// no-adaptation network's errors are about 0.05–0.1); GD lr 1e-5, 1e-4, 1e-3.
    fn default() -> Self {
        SelectionConfig {
            base: default_adaptation(),
            n_particles: vec![100, 400],
            flip_probs: vec![0.002, 0.01, 0.03],
            sigma_obs: vec![0.05, 0.1, 0.2, 0.4],
            gd_lrs: vec![1e-5, 1e-4, 1e-3],
        }
    }
}

impl SelectionConfig {
    /// The same candidates with 200 or 1000 particles.
    pub fn paper() -> Self {
        SelectionConfig {
            n_particles: vec![200, 1000],
            ..Self::default()
        }
    }

    /// Every candidate filter, particles outermost, then flip probability, then σ.
    pub fn filters(&self) -> Vec<FilterConfig> {
        let mut v = Vec::new();
        for &n_particles in &self.n_particles {
            for &flip_prob in &self.flip_probs {
                for &s in &self.sigma_obs {
                    v.push(FilterConfig {
                        n_particles,
                        flip_prob,
                        sigma_obs: SigmaObs::Scalar(s),
                        ..self.base.filter.clone()
                    });
                }
            }
        }
        v
    }

    /// Every candidate GD setting, in the listed order.
    pub fn gds(&self) -> Vec<GdConfig> {
        self.gd_lrs
            .iter()
            .map(|&lr| GdConfig {
                lr,
                ..self.base.gd.clone()
            })
            .collect()
    }

    /// `Ok` if every list has an entry and every candidate is valid, else the error naming
    /// the list.
    pub fn validate(&self) -> Result<()> {
        let invalid = |name, reason: String| Err(Error::InvalidArgument { name, reason });
        if self.n_particles.is_empty() || self.n_particles.contains(&0) {
            return invalid(
                "selection.n_particles",
                format!(
                    "needs at least one entry, each >= 1, got {:?}",
                    self.n_particles
                ),
            );
        }
        if self.flip_probs.is_empty() || !self.flip_probs.iter().all(|p| (0.0..=1.0).contains(p)) {
            return invalid(
                "selection.flip_probs",
                format!(
                    "needs at least one entry, each in [0, 1], got {:?}",
                    self.flip_probs
                ),
            );
        }
        if self.sigma_obs.is_empty() || !self.sigma_obs.iter().all(|s| s.is_finite() && *s > 0.0) {
            return invalid(
                "selection.sigma_obs",
                format!(
                    "needs at least one entry, each finite and > 0, got {:?}",
                    self.sigma_obs
                ),
            );
        }
        if self.gd_lrs.is_empty() || !self.gd_lrs.iter().all(|l| l.is_finite() && *l > 0.0) {
            return invalid(
                "selection.gd_lrs",
                format!(
                    "needs at least one entry, each finite and > 0, got {:?}",
                    self.gd_lrs
                ),
            );
        }
        if self.base.gd.window == 0 {
            return invalid("selection.base.gd.window", "must be at least 1".into());
        }
        if !(0.0..=1.0).contains(&self.base.filter.ess_threshold) {
            return Err(Error::InvalidEssThreshold {
                value: self.base.filter.ess_threshold,
            });
        }
        Ok(())
    }
}

/// One candidate filter's score.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FilterScore {
    /// Particles.
    pub n_particles: usize,
    /// Bit-flip probability.
    pub flip_prob: f64,
    /// Observation noise σ (sticks).
    pub sigma_obs: f64,
    /// `M+S` RMSE averaged over the known held-out trajectories and the grid's cells.
    pub rmse: f64,
}

/// One candidate GD setting's score.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GdScore {
    /// Learning rate.
    pub lr: f32,
    /// `M+G` RMSE averaged over the known held-out trajectories and the grid's cells.
    pub rmse: f64,
}

/// What [`select_adaptation`] chose, and every candidate's score.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Selection {
    /// The base settings with the best filter and GD rate.
    pub chosen: AdaptationConfig,
    /// Every candidate filter, in [`SelectionConfig::filters`] order.
    pub filters: Vec<FilterScore>,
    /// Every candidate GD rate, in order.
    pub gd: Vec<GdScore>,
    /// Known held-out trajectories scored.
    pub n_trajectories: usize,
}

/// Score every candidate of `config` with the multi-task network over `grid` on the known
/// held-out trajectories of `data` (module docs) and return the best. `progress` counts
/// (candidate, trajectory) units.
///
/// # Errors
/// A bad configuration or grid, or a dataset without known held-out trajectories.
pub fn select_adaptation(
    models: &DroneModels,
    data: &DroneDataset,
    config: &SelectionConfig,
    grid: &DroneLookaheadConfig,
    progress: Progress<'_>,
) -> Result<Selection> {
    config.validate()?;
    grid.validate()?;
    let known = data.indices(Split::KnownHeldout);
    if known.is_empty() {
        return Err(Error::InvalidArgument {
            name: "data",
            reason: "the dataset has no known_heldout trajectories".into(),
        });
    }
    let filters = config.filters();
    let gds = config.gds();
    // One factory per candidate: M+S with each filter, then M+G with each rate.
    let factories: Vec<DroneMethodFactory> = filters
        .iter()
        .map(|f| AdaptationConfig {
            filter: f.clone(),
            ..config.base.clone()
        })
        .chain(gds.iter().map(|g| AdaptationConfig {
            gd: g.clone(),
            ..config.base.clone()
        }))
        .map(|a| DroneMethodFactory::new(models, a))
        .collect();
    let m_smcd = LearnedMethod::new(Training::Multitask, Adaptation::Smcd);
    let m_gd = LearnedMethod::new(Training::Multitask, Adaptation::Gd);
    let methods: Vec<(LearnedMethod, &DroneMethodFactory)> = factories
        .iter()
        .enumerate()
        .map(|(i, f)| (if i < filters.len() { m_smcd } else { m_gd }, f))
        .collect();
    for (m, f) in &methods {
        f.check(&[*m])?;
    }
    let (bs, hs) = (
        sorted_ratios(&grid.burn_in_ratios),
        sorted_ratios(&grid.horizon_ratios),
    );
    let units = unit_rmse(&methods, data, &known, &bs, &hs, grid.seed, progress)?;
    let n = known.len();
    let score = |m: usize| {
        let v: Vec<f64> = units[m * n..(m + 1) * n]
            .iter()
            .flatten()
            .copied()
            .collect();
        v.iter().sum::<f64>() / v.len() as f64
    };
    let filter_scores: Vec<FilterScore> = filters
        .iter()
        .enumerate()
        .map(|(m, f)| FilterScore {
            n_particles: f.n_particles,
            flip_prob: f.flip_prob,
            sigma_obs: match f.sigma_obs {
                SigmaObs::Scalar(s) => s,
                SigmaObs::PerOutput(_) => unreachable!("candidates are scalar"),
            },
            rmse: score(m),
        })
        .collect();
    let gd_scores: Vec<GdScore> = gds
        .iter()
        .enumerate()
        .map(|(g, c)| GdScore {
            lr: c.lr,
            rmse: score(filters.len() + g),
        })
        .collect();
    let best = |scores: &mut dyn Iterator<Item = f64>| {
        let mut best = (0, f64::INFINITY);
        for (i, s) in scores.enumerate() {
            if s < best.1 {
                best = (i, s);
            }
        }
        best.0
    };
    let f = best(&mut filter_scores.iter().map(|s| s.rmse));
    let g = best(&mut gd_scores.iter().map(|s| s.rmse));
    Ok(Selection {
        chosen: AdaptationConfig {
            filter: filters[f].clone(),
            predict_mode: config.base.predict_mode,
            gd: gds[g].clone(),
            ..Default::default()
        },
        filters: filter_scores,
        gd: gd_scores,
        n_trajectories: n,
    })
}
