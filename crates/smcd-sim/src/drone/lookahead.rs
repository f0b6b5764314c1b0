//! Look-ahead prediction of the pilots' commands (appendix B.4): over a grid of burn-in
//! ratio × prediction-horizon ratio of each trajectory's length, for the held-out
//! trajectories of known operators and for unknown operators.
//!
//! For a trajectory of `T` steps, a method's adapter observes `(state, command)` for the
//! first `b = ⌊r_b T⌋` steps, then predicts the commands of the next `h = max(1, ⌊r_h T⌋)`
//! steps from their states (the two-link look-ahead's structure,
//! [`experiments::lookahead_grid`](crate::experiments::lookahead_grid)). The
//! trajectory's error is the RMSE over those `h` steps and the 4 sticks (stick units);
//! a cell reports its mean and population standard deviation over the group's
//! trajectories. Ratios are used rather than steps because landings differ in length
//! (about 100 to 550 steps on the default dataset).
//!
//! ## Determinism
//! Units (one method on one trajectory) run in parallel with the `parallel` feature;
//! each unit's adapter gets a seed derived from the protocol seed and the trajectory's
//! index, the same for every method, and statistics are reduced in trajectory order. The
//! result is bit-identical for any number of threads.

use serde::{Deserialize, Serialize};
use smcd_core::{Adapter, Error, Result};

use super::dataset::{DroneDataset, Split, TrajectoryView};
use super::methods::DroneMethodFactory;
use super::state::COMMAND_DIM;
use super::streams;
use crate::methods::{LabelStyle, LearnedMethod};
use crate::protocol::{Progress, map_units, mean_std};

/// Which operators a test trajectory comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OperatorGroup {
    /// Held-out trajectories of operators whose other trajectories trained the model.
    Known,
    /// Operators never seen in training.
    Unknown,
}

impl OperatorGroup {
    /// Both, known first.
    pub const ALL: [OperatorGroup; 2] = [OperatorGroup::Known, OperatorGroup::Unknown];

    /// The lowercase name (`known`, `unknown`), as serde writes it.
    pub fn name(self) -> &'static str {
        match self {
            OperatorGroup::Known => "known",
            OperatorGroup::Unknown => "unknown",
        }
    }

    /// The dataset split of its test trajectories.
    pub fn split(self) -> Split {
        match self {
            OperatorGroup::Known => Split::KnownHeldout,
            OperatorGroup::Unknown => Split::Unknown,
        }
    }
}

/// Burn-in steps `⌊ratio · len⌋`, at most `len - 1` (so at least one step is left to
/// predict).
pub fn burn_in_steps(ratio: f64, len: usize) -> usize {
    ((ratio * len as f64).floor() as usize).min(len.saturating_sub(1))
}

/// Horizon steps `max(1, ⌊ratio · len⌋)`, at most the `len - burn_in` steps left.
pub fn horizon_steps(ratio: f64, burn_in: usize, len: usize) -> usize {
    ((ratio * len as f64).floor() as usize)
        .max(1)
        .min(len - burn_in)
}

/// Settings of the drone look-ahead grid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DroneLookaheadConfig {
    /// Burn-in ratios `r_b` in `[0, 1)` (sorted and deduplicated in the result; 0
    /// predicts from the prior).
    pub burn_in_ratios: Vec<f64>,
    /// Horizon ratios `r_h` in `(0, 1]`; the largest burn-in plus the largest horizon
    /// ratio must not exceed 1.
    pub horizon_ratios: Vec<f64>,
    /// Seed of the units' adapters.
    pub seed: u64,
}

impl Default for DroneLookaheadConfig {
    /// Burn-in 0.1, 0.25, 0.5 × horizon 0.1, 0.25, 0.5 (the paper's figure 10 uses
    /// ratios; it does not list them).
    fn default() -> Self {
        DroneLookaheadConfig {
            burn_in_ratios: vec![0.1, 0.25, 0.5],
            horizon_ratios: vec![0.1, 0.25, 0.5],
            seed: 1,
        }
    }
}

/// `v` sorted and deduplicated.
pub(crate) fn sorted_ratios(v: &[f64]) -> Vec<f64> {
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    v.dedup();
    v
}

impl DroneLookaheadConfig {
    /// The same grid for the paper profile (its figure gives no ratios).
    pub fn paper() -> Self {
        Self::default()
    }

    /// `Ok` if the grid is well posed, else an [`Error::InvalidArgument`] naming the list.
    pub fn validate(&self) -> Result<()> {
        let invalid = |name, reason: String| Err(Error::InvalidArgument { name, reason });
        let b = &self.burn_in_ratios;
        if b.is_empty() || !b.iter().all(|r| (0.0..1.0).contains(r)) {
            return invalid(
                "lookahead.burn_in_ratios",
                format!("needs at least one entry, each in [0, 1), got {b:?}"),
            );
        }
        let h = &self.horizon_ratios;
        if h.is_empty() || !h.iter().all(|r| *r > 0.0 && *r <= 1.0) {
            return invalid(
                "lookahead.horizon_ratios",
                format!("needs at least one entry, each in (0, 1], got {h:?}"),
            );
        }
        let max = |v: &[f64]| v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        if max(b) + max(h) > 1.0 {
            return invalid(
                "lookahead.horizon_ratios",
                format!(
                    "the largest burn-in ratio ({}) plus the largest horizon ratio ({}) exceed 1",
                    max(b),
                    max(h)
                ),
            );
        }
        Ok(())
    }
}

/// One cell of the grid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DroneLookaheadCell {
    /// Method label.
    pub method: String,
    /// Known (held-out trajectories) or unknown operators.
    pub operators: OperatorGroup,
    /// Burn-in ratio.
    pub burn_in_ratio: f64,
    /// Horizon ratio.
    pub horizon_ratio: f64,
    /// Mean over trajectories of the trajectory's command RMSE (stick units).
    pub rmse: f64,
    /// Population standard deviation of the trajectory RMSE over trajectories.
    pub rmse_std: f64,
    /// Trajectories in the group.
    pub n_trajectories: usize,
}

/// The grid: one cell per (method, group, burn-in, horizon), methods in the given order,
/// then known before unknown, then burn-in ascending, then horizon ascending.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DroneLookaheadResult {
    /// The configuration (ratios sorted and deduplicated).
    pub config: DroneLookaheadConfig,
    /// Method labels in order.
    pub methods: Vec<String>,
    /// The cells.
    pub cells: Vec<DroneLookaheadCell>,
}

impl DroneLookaheadResult {
    /// The cell of `(method, operators, burn-in ratio, horizon ratio)`.
    pub fn cell(
        &self,
        method: &str,
        operators: OperatorGroup,
        burn_in_ratio: f64,
        horizon_ratio: f64,
    ) -> Option<&DroneLookaheadCell> {
        self.cells.iter().find(|c| {
            c.method == method
                && c.operators == operators
                && c.burn_in_ratio == burn_in_ratio
                && c.horizon_ratio == horizon_ratio
        })
    }

    /// Mean over a method's cells of a group (a one-number summary for ranking).
    pub fn mean_rmse(&self, method: &str, operators: OperatorGroup) -> Option<f64> {
        let v: Vec<f64> = self
            .cells
            .iter()
            .filter(|c| c.method == method && c.operators == operators)
            .map(|c| c.rmse)
            .collect();
        (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
    }
}

/// The seed of every method's unit on trajectory `i` (its index in the dataset).
pub(crate) fn unit_seed(seed: u64, i: usize) -> u64 {
    streams::stream(seed, streams::ADAPTER, i as u64, 0).next_u64()
}

/// One method on one trajectory: per (burn-in, horizon) cell, in that order, the RMSE.
fn trajectory_rmse(
    method: LearnedMethod,
    factory: &DroneMethodFactory,
    seed: u64,
    t: &TrajectoryView<'_>,
    burn_in_ratios: &[f64],
    horizon_ratios: &[f64],
) -> Result<Vec<f64>> {
    let mut adapter = factory.build(method, seed)?;
    let len = t.len();
    let mut out = Vec::with_capacity(burn_in_ratios.len() * horizon_ratios.len());
    let mut pred = [0.0f32; COMMAND_DIM];
    // cum[s] = squared error summed over the first s predicted steps and every stick.
    let mut cum = Vec::with_capacity(len + 1);
    let mut seen = 0;
    for &br in burn_in_ratios {
        let b = burn_in_steps(br, len);
        while seen < b {
            adapter.observe(t.state(seen), t.command(seen))?;
            seen += 1;
        }
        let hs: Vec<usize> = horizon_ratios
            .iter()
            .map(|&hr| horizon_steps(hr, b, len))
            .collect();
        let h_max = hs.iter().copied().max().unwrap_or(1);
        cum.clear();
        cum.push(0.0f64);
        for s in 0..h_max {
            adapter.predict_into(t.state(b + s), &mut pred)?;
            let e: f64 = pred
                .iter()
                .zip(t.command(b + s))
                .map(|(&p, &c)| f64::from(p - c).powi(2))
                .sum();
            cum.push(cum[s] + e);
        }
        for h in hs {
            out.push((cum[h] / (h * COMMAND_DIM) as f64).sqrt());
        }
    }
    Ok(out)
}

/// Every method (each with its factory) on every trajectory of `trajectories` (dataset
/// indices): unit `m * trajectories.len() + j` holds method `m` on trajectory
/// `trajectories[j]`, one RMSE per (burn-in, horizon) cell. The ratios must be sorted.
pub(crate) fn unit_rmse(
    methods: &[(LearnedMethod, &DroneMethodFactory)],
    data: &DroneDataset,
    trajectories: &[usize],
    burn_in_ratios: &[f64],
    horizon_ratios: &[f64],
    seed: u64,
    progress: Progress<'_>,
) -> Result<Vec<Vec<f64>>> {
    let n = trajectories.len();
    map_units(methods.len() * n, progress, |u| {
        let (m, j) = (u / n, u % n);
        let i = trajectories[j];
        let (method, factory) = methods[m];
        trajectory_rmse(
            method,
            factory,
            unit_seed(seed, i),
            &data.trajectory(i),
            burn_in_ratios,
            horizon_ratios,
        )
    })
}

/// The drone look-ahead grid (module docs) for `methods`, built by `factory`, on the known
/// operators' held-out trajectories and the unknown operators' trajectories of `data`,
/// labelled in [`LabelStyle::Short`] (`M+S`). `progress` counts (method, trajectory)
/// units.
///
/// # Errors
/// A bad configuration, no methods, bad adaptation settings, a dataset without known
/// held-out or unknown trajectories, or an adapter's error.
pub fn drone_lookahead(
    methods: &[LearnedMethod],
    factory: &DroneMethodFactory,
    data: &DroneDataset,
    config: &DroneLookaheadConfig,
    progress: Progress<'_>,
) -> Result<DroneLookaheadResult> {
    config.validate()?;
    if methods.is_empty() {
        return Err(Error::InvalidArgument {
            name: "methods",
            reason: "needs at least one method".into(),
        });
    }
    factory.check(methods)?;
    let config = DroneLookaheadConfig {
        burn_in_ratios: sorted_ratios(&config.burn_in_ratios),
        horizon_ratios: sorted_ratios(&config.horizon_ratios),
        seed: config.seed,
    };
    let groups = group_indices(data)?;
    let all: Vec<usize> = groups.iter().flat_map(|(_, v)| v.iter().copied()).collect();
    let (bs, hs) = (&config.burn_in_ratios, &config.horizon_ratios);
    let with_factory: Vec<_> = methods.iter().map(|&m| (m, factory)).collect();
    let units = unit_rmse(&with_factory, data, &all, bs, hs, config.seed, progress)?;
    let labels: Vec<String> = methods.iter().map(|m| m.label(LabelStyle::Short)).collect();
    let n = all.len();
    let mut cells = Vec::with_capacity(methods.len() * 2 * bs.len() * hs.len());
    for (m, label) in labels.iter().enumerate() {
        let mut first = 0;
        for (group, members) in &groups {
            let mine = &units[m * n + first..m * n + first + members.len()];
            first += members.len();
            for (bi, &b) in bs.iter().enumerate() {
                for (hi, &h) in hs.iter().enumerate() {
                    let c = bi * hs.len() + hi;
                    let (rmse, rmse_std) = mean_std(mine.iter().map(|u| u[c]));
                    cells.push(DroneLookaheadCell {
                        method: label.clone(),
                        operators: *group,
                        burn_in_ratio: b,
                        horizon_ratio: h,
                        rmse,
                        rmse_std,
                        n_trajectories: members.len(),
                    });
                }
            }
        }
    }
    Ok(DroneLookaheadResult {
        methods: labels,
        config,
        cells,
    })
}

/// The test trajectories of each group, in dataset order.
pub(crate) fn group_indices(data: &DroneDataset) -> Result<Vec<(OperatorGroup, Vec<usize>)>> {
    OperatorGroup::ALL
        .iter()
        .map(|&g| {
            let v = data.indices(g.split());
            if v.is_empty() {
                Err(Error::InvalidArgument {
                    name: "data",
                    reason: format!("the dataset has no {} trajectories", g.split().name()),
                })
            } else {
                Ok((g, v))
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn steps_fit_in_the_trajectory() {
        assert_eq!(burn_in_steps(0.25, 100), 25);
        assert_eq!(horizon_steps(0.1, 25, 100), 10);
        assert_eq!(horizon_steps(0.001, 25, 100), 1, "at least one step");
        for len in 1..60 {
            for b in [0.0, 0.1, 0.25, 0.5, 0.7, 0.9] {
                for h in [0.1, 0.3, 0.5] {
                    if b + h > 1.0 {
                        continue;
                    }
                    let bs = burn_in_steps(b, len);
                    let hs = horizon_steps(h, bs, len);
                    assert!(hs >= 1 && bs + hs <= len, "{b} {h} {len}");
                }
            }
        }
    }
}
