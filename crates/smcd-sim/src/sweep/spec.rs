//! What a sweep is: a protocol, the values of its swept parameters (the axes), all of a
//! grid or a seeded sample of it, and a seed.
//!
//! A [`SweepSpec`] is valid by construction: every axis names a parameter of the
//! protocol (or an alias), once, with at least one value, no value twice, and every value
//! of the parameter's type and in its range; every cell passes the protocol's own checks.
//! So a bad specification fails before any cell runs, with one line that names the
//! parameter.

use serde::{Deserialize, Serialize};
use smcd_core::{Error, Result};

use super::param::{Cell, ParamSpec, Value};
use super::protocols::Protocol;
use crate::two_link::tag;

/// Most cells a sweep may have (a grid of more is a typo, not a plan).
pub const MAX_CELLS: usize = 1_000_000;

/// Which cells of the grid a sweep runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase", tag = "kind")]
pub enum Sampling {
    /// Every cell.
    #[default]
    Grid,
    /// `cells` distinct cells of the grid drawn uniformly under `seed` (run in grid order).
    Random {
        /// How many.
        cells: usize,
        /// Seed of the draw.
        seed: u64,
    },
}

/// One swept parameter and its values, in the order given.
#[derive(Debug, Clone, PartialEq)]
pub struct Axis {
    /// The parameter.
    pub param: &'static ParamSpec,
    /// Its name.
    pub name: &'static str,
    /// Its values (validated).
    pub values: Vec<Value>,
}

/// A sweep: see the module docs. Serialised as
/// `{"protocol": "filter", "axes": {"particles": [50, 200]}, "sampling": {"kind": "grid"},
/// "seed": 0}`, and read back through the same checks.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "SpecFile", into = "SpecFile")]
pub struct SweepSpec {
    protocol: Protocol,
    axes: Vec<Axis>,
    sampling: Sampling,
    seed: u64,
}

/// The serialised form of a [`SweepSpec`].
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct SpecFile {
    protocol: Protocol,
    #[serde(default)]
    axes: serde_json::Map<String, serde_json::Value>,
    #[serde(default)]
    sampling: Sampling,
    #[serde(default)]
    seed: u64,
}

impl TryFrom<SpecFile> for SweepSpec {
    type Error = Error;
    fn try_from(f: SpecFile) -> Result<Self> {
        let axes = f
            .axes
            .into_iter()
            .map(|(name, values)| {
                let values = match values {
                    serde_json::Value::Array(v) => v,
                    one => vec![one],
                };
                let values = values
                    .into_iter()
                    .map(|v| json_value(&name, v))
                    .collect::<Result<Vec<_>>>()?;
                Ok((name, values))
            })
            .collect::<Result<Vec<_>>>()?;
        SweepSpec::new(f.protocol, axes, f.sampling, f.seed)
    }
}

impl From<SweepSpec> for SpecFile {
    fn from(s: SweepSpec) -> Self {
        SpecFile {
            protocol: s.protocol,
            axes: s
                .axes
                .into_iter()
                .map(|a| {
                    let values = a
                        .values
                        .iter()
                        .map(|v| serde_json::to_value(v).expect("a value serialises"))
                        .collect();
                    (a.name.to_string(), serde_json::Value::Array(values))
                })
                .collect(),
            sampling: s.sampling,
            seed: s.seed,
        }
    }
}

/// A JSON number or string as a raw [`Value`] (checked against its parameter later).
fn json_value(name: &str, v: serde_json::Value) -> Result<Value> {
    match v {
        serde_json::Value::Number(n) => match n.as_i64() {
            Some(i) => Ok(Value::Int(i)),
            None => Ok(Value::Float(n.as_f64().unwrap_or(f64::NAN))),
        },
        serde_json::Value::String(s) => Ok(Value::Text(s)),
        other => Err(Error::InvalidArgument {
            name: "axes",
            reason: format!("{name}: expected numbers or names, got {other}"),
        }),
    }
}

impl SweepSpec {
    /// A sweep of `protocol` over `axes` (parameter name or alias → values; the other
    /// parameters keep their defaults; no axes: the single cell of defaults). Axes are
    /// ordered as the protocol declares its parameters, whatever order they come in, so
    /// a grid's order does not depend on how it was written.
    ///
    /// # Errors
    /// [`Error::InvalidArgument`], before anything runs: an unknown parameter (named
    /// `parameter`), a parameter given twice, an empty list or a value listed twice (named
    /// by the parameter), a value of the wrong type or out of range ([`ParamSpec::coerce`]),
    /// a grid of more than [`MAX_CELLS`] cells (`axes`), a sample of 0 or of more cells than
    /// the grid has (`sample`), or a cell the protocol rejects.
    pub fn new(
        protocol: Protocol,
        axes: Vec<(String, Vec<Value>)>,
        sampling: Sampling,
        seed: u64,
    ) -> Result<Self> {
        let mut checked: Vec<Axis> = Vec::with_capacity(axes.len());
        for (name, values) in axes {
            let param = protocol
                .param(&name)
                .ok_or_else(|| Error::InvalidArgument {
                    name: "parameter",
                    reason: format!(
                        "the {protocol} protocol has no parameter {name:?} (it has {})",
                        protocol
                            .params()
                            .iter()
                            .map(|p| p.name)
                            .collect::<Vec<_>>()
                            .join(", ")
                    ),
                })?;
            let invalid = |reason: String| Error::InvalidArgument {
                name: param.name,
                reason,
            };
            if checked.iter().any(|a| a.name == param.name) {
                return Err(invalid("is given twice".into()));
            }
            if values.is_empty() {
                return Err(invalid("needs at least one value".into()));
            }
            let values = values
                .into_iter()
                .map(|v| param.coerce(v))
                .collect::<Result<Vec<_>>>()?;
            for (i, v) in values.iter().enumerate() {
                if values[..i].contains(v) {
                    return Err(invalid(format!("lists {v} twice")));
                }
            }
            checked.push(Axis {
                param,
                name: param.name,
                values,
            });
        }
        let order = |a: &Axis| protocol.params().iter().position(|p| p.name == a.name);
        checked.sort_by_key(order);
        let grid = checked
            .iter()
            .try_fold(1usize, |n, a| n.checked_mul(a.values.len()))
            .filter(|&n| n <= MAX_CELLS)
            .ok_or_else(|| Error::InvalidArgument {
                name: "axes",
                reason: format!("the grid has more than {MAX_CELLS} cells"),
            })?;
        if let Sampling::Random { cells, .. } = sampling
            && (cells == 0 || cells > grid)
        {
            return Err(Error::InvalidArgument {
                name: "sample",
                reason: format!("asks for {cells} cells; the grid has {grid} (need 1 ..= {grid})"),
            });
        }
        let spec = SweepSpec {
            protocol,
            axes: checked,
            sampling,
            seed,
        };
        for cell in spec.cells() {
            protocol.implementation().check_cell(&cell, seed)?;
        }
        Ok(spec)
    }

    /// [`SweepSpec::new`] from the command line's strings (`"1e-4"`, `"measured"`).
    pub fn from_strings(
        protocol: Protocol,
        axes: Vec<(String, Vec<String>)>,
        sampling: Sampling,
        seed: u64,
    ) -> Result<Self> {
        let axes = axes
            .into_iter()
            .map(|(name, values)| (name, values.into_iter().map(Value::Text).collect()))
            .collect();
        SweepSpec::new(protocol, axes, sampling, seed)
    }

    /// The protocol's embedded default sweep ([`Protocol::default_axes`]).
    pub fn default_for(protocol: Protocol, seed: u64) -> Self {
        let axes = protocol
            .default_axes()
            .into_iter()
            .map(|(n, v)| (n.to_string(), v))
            .collect();
        SweepSpec::new(protocol, axes, Sampling::Grid, seed)
            .expect("every protocol's default sweep is valid (tested)")
    }

    /// The spec from its JSON form (see the type's docs).
    ///
    /// # Errors
    /// Malformed JSON or any error of [`SweepSpec::new`].
    pub fn from_json(text: &str) -> Result<Self> {
        // Parsed in two stages so that a bad axis keeps its own error, not serde's text.
        let file: SpecFile = serde_json::from_str(text).map_err(|e| Error::InvalidArgument {
            name: "sweep_spec",
            reason: e.to_string(),
        })?;
        SweepSpec::try_from(file)
    }

    /// The JSON form.
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("a spec serialises")
    }

    /// The protocol.
    pub fn protocol(&self) -> Protocol {
        self.protocol
    }

    /// The swept parameters, in the protocol's order.
    pub fn axes(&self) -> &[Axis] {
        &self.axes
    }

    /// All of the grid or a sample of it.
    pub fn sampling(&self) -> Sampling {
        self.sampling
    }

    /// The seed every cell runs under (cells are paired: they see the same data, tasks and
    /// noise, and differ only in their parameters).
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// Cells of the full grid.
    pub fn grid_len(&self) -> usize {
        self.axes.iter().map(|a| a.values.len()).product()
    }

    /// Grid indices of the cells this sweep runs, ascending.
    fn grid_indices(&self) -> Vec<usize> {
        let n = self.grid_len();
        match self.sampling {
            Sampling::Grid => (0..n).collect(),
            Sampling::Random { cells, seed } => {
                // A partial Fisher–Yates shuffle: the first `cells` of a uniform permutation.
                let mut idx: Vec<usize> = (0..n).collect();
                let mut rng = tag::stream(seed, tag::SWEEP_SAMPLE, 0, 0);
                for i in 0..cells {
                    let j = i + (rng.next_u64() % (n - i) as u64) as usize;
                    idx.swap(i, j);
                }
                idx.truncate(cells);
                idx.sort_unstable();
                idx
            }
        }
    }

    /// The cells, in grid order (the first axis varies slowest): every parameter of the
    /// protocol, swept or at its default.
    pub fn cells(&self) -> Vec<Cell> {
        let defaults: Vec<(String, Value)> = self
            .protocol
            .params()
            .iter()
            .map(|p| (p.name.to_string(), p.default_value()))
            .collect();
        self.grid_indices()
            .into_iter()
            .map(|mut g| {
                let mut cell = Cell {
                    params: defaults.iter().cloned().collect(),
                };
                for a in self.axes.iter().rev() {
                    let k = a.values.len();
                    cell.params
                        .insert(a.name.to_string(), a.values[g % k].clone());
                    g /= k;
                }
                cell
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn strings(axes: &[(&str, &str)]) -> Vec<(String, Vec<String>)> {
        axes.iter()
            .map(|(n, v)| {
                let values = if v.is_empty() {
                    vec![]
                } else {
                    v.split(',').map(str::to_string).collect()
                };
                (n.to_string(), values)
            })
            .collect()
    }

    fn error(protocol: Protocol, axes: &[(&str, &str)], sampling: Sampling) -> String {
        SweepSpec::from_strings(protocol, strings(axes), sampling, 0)
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn bad_specifications_are_one_line_errors_naming_the_parameter() {
        let grid = Sampling::Grid;
        let e = error(Protocol::Train, &[("width", "64")], grid);
        assert!(
            e.starts_with(
                "invalid argument parameter: the train protocol has no parameter \"width\" (it has training, latent, depth,"
            ),
            "{e}"
        );
        assert_eq!(
            error(Protocol::Train, &[("latent", "")], grid),
            "invalid argument latent: needs at least one value"
        );
        assert_eq!(
            error(Protocol::Train, &[("dropout", "0.1,1.5")], grid),
            "invalid argument dropout: must be a number in [0, 1), got 1.5"
        );
        assert_eq!(
            error(Protocol::Train, &[("latent", "64,256,64")], grid),
            "invalid argument latent: lists 64 twice"
        );
        assert_eq!(
            error(Protocol::Train, &[("latent", "64"), ("hidden", "32")], grid),
            "invalid argument latent: is given twice"
        );
        assert_eq!(
            error(Protocol::Filter, &[("particles", "0,10")], grid),
            "invalid argument particles: must be an integer in [1, 1000000], got 0"
        );
        assert_eq!(
            error(Protocol::Control, &[("feedback", "measured,guessed")], grid),
            "invalid argument feedback: expected one of \"measured\", \"predicted\", got \"guessed\""
        );
        assert_eq!(
            error(
                Protocol::Train,
                &[("latent", "8,16")],
                Sampling::Random { cells: 3, seed: 0 }
            ),
            "invalid argument sample: asks for 3 cells; the grid has 2 (need 1 ..= 2)"
        );
        assert_eq!(
            error(
                Protocol::Train,
                &[("tasks", "100000"), ("episodes", "1000")],
                grid
            ),
            "invalid argument tasks: tasks × episodes × episode_steps = 1000000000 training samples, more than 50000000"
        );
        for e in [
            error(Protocol::Train, &[("width", "64")], grid),
            error(Protocol::Control, &[("dt_s", "0")], grid),
        ] {
            assert!(!e.contains('\n'), "{e}");
        }
    }

    #[test]
    fn grids_nest_in_declaration_order_and_samples_are_seeded_subsets() {
        let spec = SweepSpec::from_strings(
            Protocol::Train,
            strings(&[("lr", "1e-4,1e-3"), ("latent", "8,16,32")]),
            Sampling::Grid,
            0,
        )
        .unwrap();
        assert_eq!(
            spec.axes().iter().map(|a| a.name).collect::<Vec<_>>(),
            ["latent", "lr"]
        );
        let cells = spec.cells();
        assert_eq!(cells.len(), 6);
        let pairs: Vec<(i64, f64)> = cells
            .iter()
            .map(|c| (c.int("latent"), c.float("lr")))
            .collect();
        assert_eq!(
            pairs,
            [
                (8, 1e-4),
                (8, 1e-3),
                (16, 1e-4),
                (16, 1e-3),
                (32, 1e-4),
                (32, 1e-3)
            ]
        );
        assert!(cells.iter().all(|c| c.int("epochs") == 10));
        let sample = |seed| {
            SweepSpec::from_strings(
                Protocol::Train,
                strings(&[("lr", "1e-4,1e-3"), ("latent", "8,16,32")]),
                Sampling::Random { cells: 4, seed },
                0,
            )
            .unwrap()
            .cells()
        };
        let a = sample(1);
        assert_eq!(a.len(), 4);
        assert_eq!(a, sample(1));
        assert!(a.iter().all(|c| cells.contains(c)));
        for (i, c) in a.iter().enumerate() {
            assert!(!a[..i].contains(c), "a sample has no duplicate cells");
        }
        assert!(
            (2..20).any(|s| sample(s) != a),
            "the seed changes the sample"
        );
    }

    #[test]
    fn specs_round_trip_through_json_with_the_same_checks() {
        for p in Protocol::ALL {
            let spec = SweepSpec::default_for(p, 3);
            assert!(spec.grid_len() >= 8, "{p}");
            let back = SweepSpec::from_json(&spec.to_json()).unwrap();
            assert_eq!(back, spec);
            assert_eq!(back.cells(), spec.cells());
        }
        let spec = SweepSpec::from_json(
            r#"{"protocol": "filter", "axes": {"sigma_obs": [0.05, 1], "particles": 10},
               "sampling": {"kind": "random", "cells": 1, "seed": 4}, "seed": 2}"#,
        )
        .unwrap();
        assert_eq!(spec.grid_len(), 2);
        assert_eq!(spec.cells().len(), 1);
        assert_eq!(
            spec.axes()[1].values,
            [Value::Float(0.05), Value::Float(1.0)]
        );
        let e = SweepSpec::from_json(r#"{"protocol": "filter", "axes": {"particles": [0]}}"#)
            .unwrap_err()
            .to_string();
        assert_eq!(
            e,
            "invalid argument particles: must be an integer in [1, 1000000], got 0"
        );
        let e = SweepSpec::from_json(r#"{"protocol": "filter", "axis": {}}"#)
            .unwrap_err()
            .to_string();
        assert!(e.contains("unknown field `axis`"), "{e}");
    }
}
