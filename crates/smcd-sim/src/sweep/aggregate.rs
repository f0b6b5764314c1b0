//! Views of a sweep's rows for figures: a metric over one swept parameter or a pair,
//! averaged over the others (as the appendix's sweep figures show them).

use serde::Serialize;

use super::param::Value;
use super::rows::SweepRow;
use super::spec::Axis;

/// A metric averaged over every parameter but `a` and `b`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PairMeans {
    /// The first parameter (the columns of `mean`).
    pub a: &'static str,
    /// Its values, in the sweep's order.
    pub a_values: Vec<Value>,
    /// The second parameter (the rows of `mean`).
    pub b: &'static str,
    /// Its values, in the sweep's order.
    pub b_values: Vec<Value>,
    /// `mean[j][i]`: the mean of the metric over the rows with `b = b_values[j]` and
    /// `a = a_values[i]` (`None` where no row has it).
    pub mean: Vec<Vec<Option<f64>>>,
    /// How many rows went into each mean.
    pub count: Vec<Vec<usize>>,
}

/// A metric averaged over every parameter but `a`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Marginal {
    /// The parameter.
    pub a: &'static str,
    /// Its values, in the sweep's order.
    pub a_values: Vec<Value>,
    /// The mean of the metric at each value (`None` where no row has it).
    pub mean: Vec<Option<f64>>,
    /// How many rows went into each mean.
    pub count: Vec<usize>,
}

/// The rows' `metric` at each of `axis`' values: `(value index, metric)` per row that has
/// both (failed cells and rows without the metric are left out).
fn indexed<'a>(
    rows: &'a [SweepRow],
    metric: &'a str,
    axes: &'a [&'a Axis],
) -> impl Iterator<Item = (Vec<usize>, f64)> + 'a {
    rows.iter().filter_map(move |r| {
        let v = *r.result.metrics.get(metric)?;
        let idx = axes
            .iter()
            .map(|a| {
                let value = r.result.params.get(a.name)?;
                a.values.iter().position(|x| x == value)
            })
            .collect::<Option<Vec<usize>>>()?;
        Some((idx, v))
    })
}

/// The mean of `metric` over the rows at each pair of values of `a` and `b`, summed in row
/// order.
pub fn pair_means(rows: &[SweepRow], metric: &str, a: &Axis, b: &Axis) -> PairMeans {
    let (na, nb) = (a.values.len(), b.values.len());
    let mut sum = vec![vec![0.0f64; na]; nb];
    let mut count = vec![vec![0usize; na]; nb];
    for (idx, v) in indexed(rows, metric, &[a, b]) {
        sum[idx[1]][idx[0]] += v;
        count[idx[1]][idx[0]] += 1;
    }
    let mean = sum
        .iter()
        .zip(&count)
        .map(|(s, c)| {
            s.iter()
                .zip(c)
                .map(|(&s, &c)| (c > 0).then(|| s / c as f64))
                .collect()
        })
        .collect();
    PairMeans {
        a: a.name,
        a_values: a.values.clone(),
        b: b.name,
        b_values: b.values.clone(),
        mean,
        count,
    }
}

/// The mean of `metric` over the rows at each value of `a`, summed in row order.
pub fn marginal_means(rows: &[SweepRow], metric: &str, a: &Axis) -> Marginal {
    let n = a.values.len();
    let mut sum = vec![0.0f64; n];
    let mut count = vec![0usize; n];
    for (idx, v) in indexed(rows, metric, &[a]) {
        sum[idx[0]] += v;
        count[idx[0]] += 1;
    }
    Marginal {
        a: a.name,
        a_values: a.values.clone(),
        mean: sum
            .iter()
            .zip(&count)
            .map(|(&s, &c)| (c > 0).then(|| s / c as f64))
            .collect(),
        count,
    }
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use super::*;
    use crate::sweep::protocols::{Metrics, Protocol};
    use crate::sweep::rows::CellResult;
    use crate::sweep::spec::{Sampling, SweepSpec};

    /// A 2 × 3 × 2 grid whose metric is a known function of the cell, and means worked
    /// out by hand.
    #[test]
    fn pair_and_marginal_means_match_hand_computed_ones() {
        let spec = SweepSpec::from_strings(
            Protocol::Train,
            vec![
                ("latent".into(), vec!["8".into(), "16".into()]),
                (
                    "dropout".into(),
                    vec!["0.1".into(), "0.3".into(), "0.5".into()],
                ),
                ("lr".into(), vec!["0.001".into(), "0.01".into()]),
            ],
            Sampling::Grid,
            0,
        )
        .unwrap();
        // metric = latent + 100·dropout + 1000·lr, except one cell that failed.
        let rows: Vec<SweepRow> = spec
            .cells()
            .into_iter()
            .map(|c| {
                let v =
                    c.int("latent") as f64 + 100.0 * c.float("dropout") + 1000.0 * c.float("lr");
                let failed =
                    c.int("latent") == 16 && c.float("dropout") == 0.5 && c.float("lr") == 0.01;
                SweepRow {
                    result: CellResult {
                        protocol: Protocol::Train,
                        params: c.params,
                        seed: 0,
                        metrics: if failed {
                            Metrics::new()
                        } else {
                            BTreeMap::from([("heldout_mse".to_string(), v)])
                        },
                        error: failed.then(|| "diverged".to_string()),
                    },
                    wall_s: 1.0,
                }
            })
            .collect();
        let [latent, dropout, lr] = [0, 1, 2].map(|i| &spec.axes()[i]);
        let pm = pair_means(&rows, "heldout_mse", latent, dropout);
        assert_eq!((pm.a, pm.b), ("latent", "dropout"));
        assert_eq!(pm.count, [[2, 2], [2, 2], [2, 1]]);
        // (latent 8, dropout 0.1): mean of 8 + 10 + 1 and 8 + 10 + 10 = 23.5.
        let close = |x: Option<f64>, want: f64| {
            let x = x.unwrap();
            assert!((x - want).abs() < 1e-9, "{x} vs {want}");
        };
        close(pm.mean[0][0], 23.5);
        close(pm.mean[1][0], 43.5);
        close(pm.mean[2][1], 16.0 + 50.0 + 1.0); // only lr 0.001 survived
        close(pm.mean[2][0], 63.5);
        let m = marginal_means(&rows, "heldout_mse", lr);
        assert_eq!(m.count, [6, 5]);
        // lr 0.001: latent mean 12, dropout mean 30, + 1 → 43.
        close(m.mean[0], 43.0);
        // lr 0.01: (8+10+10) + (8+30+10) + (8+50+10) + (16+10+10) + (16+30+10) = 236, / 5.
        close(m.mean[1], 236.0 / 5.0);
        let none = marginal_means(&rows, "train_mse", lr);
        assert_eq!(none.mean, [None, None]);
        assert_eq!(none.count, [0, 0]);
    }
}
