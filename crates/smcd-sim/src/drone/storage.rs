//! Safetensors files of drone datasets (format `smcd-drone/2`).
//!
//! Tensors (`N` steps, `T` trajectories, `O` operators):
//!
//! | name | dtype | shape | content |
//! |---|---|---|---|
//! | `states` | F32 | `[N, 16]` | [`DroneState`](super::DroneState) vectors |
//! | `commands` | F32 | `[N, 4]` | [`Command`](super::Command) vectors |
//! | `poses` | F32 | `[N, 7]` | drone pose `x, y, z, qx, qy, qz, qw` |
//! | `phase` | U8 | `[N]` | 0 approach, 1 descent |
//! | `trajectory_offsets` | I64 | `[T + 1]` | trajectory `i` is steps `offsets[i]..offsets[i + 1]` |
//! | `trajectory_operator` | I64 | `[T]` | operator id |
//! | `trajectory_split` | U8 | `[T]` | 0 train, 1 known held-out, 2 unknown |
//! | `trajectory_index` | I64 | `[T]` | index among the operator's trajectories of the split |
//! | `trajectory_strategy` | U8 | `[T]` | [`Strategy`] code |
//! | `trajectory_skill_class` | U8 | `[T]` | 0 novice, 1 intermediate, 2 expert |
//! | `trajectory_success` | U8 | `[T]` | 1 landed on the platform |
//! | `trajectory_end` | U8 | `[T]` | [`EndReason`] code |
//! | `trajectory_scenario` | F32 | `[T, 9]` | platform `cx, cy, hx, hy, height`, start `x, y, z, yaw` |
//! | `trajectory_outcome` | F32 | `[T, 10]` | final pose (7), final lowest point z, landing error, landing quality |
//! | `trajectory_pilot_descent_step` | I64 | `[T]` | the pilot's own descent start, -1 if none |
//! | `operator_known` | U8 | `[O]` | 1 known |
//! | `operator_strategy` | U8 | `[O]` | [`Strategy`] code |
//! | `operator_skill_level` | F32 | `[O]` | latent skill level |
//! | `operator_skill_score` | F32 | `[O]` | measured skill score |
//! | `operator_skill_class` | U8 | `[O]` | skill class code |
//!
//! The header's `__metadata__` holds `format`, `config` (the [`DatasetConfig`] as JSON),
//! `operators` (every operator's [`OperatorParams`] as a JSON list) and, for readers in
//! other languages, the names of the state and command entries and of every code
//! (`state_names`, `command_names`, `phase_names`, `split_names`, `strategy_names`,
//! `skill_class_names`, `end_names`, JSON lists) and `control_dt_s`. Loading checks every
//! tensor's presence, dtype and shape and every label's consistency, and names what is
//! wrong. The same dataset always gives the same bytes.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use safetensors::{Dtype, SafeTensors, tensor::TensorView};
use smcd_core::weights::sorted_header;
use smcd_core::{Error, Result};

use super::dataset::{DatasetConfig, DroneDataset, OperatorInfo, Split, TrajectoryInfo};
use super::env::{EndReason, Scenario};
use super::labels::{Phase, SkillClass};
use super::operator::{OperatorParams, Strategy};
use super::state::{COMMAND_DIM, COMMAND_NAMES, Platform, Pose, STATE_DIM, STATE_NAMES};

/// The `format` metadata value this version reads and writes.
pub const FORMAT: &str = "smcd-drone/2";

const SCENARIO_COLS: usize = 9;
const OUTCOME_COLS: usize = 10;

fn bad_meta(key: &str, reason: impl Into<String>) -> Error {
    Error::BadMetadata {
        key: key.into(),
        reason: reason.into(),
    }
}

fn bad_data(reason: String) -> Error {
    Error::InvalidArgument {
        name: "drone dataset file",
        reason,
    }
}

fn names(list: impl IntoIterator<Item = &'static str>) -> String {
    serde_json::Value::Array(list.into_iter().map(|s| s.into()).collect()).to_string()
}

impl DroneDataset {
    /// Serialise to safetensors bytes (module docs).
    pub fn to_safetensors_bytes(&self) -> Result<Vec<u8>> {
        let t = &self.trajectories;
        let o = &self.operators;
        let mut offsets: Vec<i64> = t.iter().map(|x| x.steps.start as i64).collect();
        offsets.push(self.phase.len() as i64);
        let scenario: Vec<f32> = t
            .iter()
            .flat_map(|x| {
                let s = &x.scenario;
                let mut row = s.platform.to_array().to_vec();
                row.extend_from_slice(&s.start_position_m);
                row.push(s.start_yaw_rad);
                row
            })
            .collect();
        let outcome: Vec<f32> = t
            .iter()
            .flat_map(|x| {
                let mut row = x.final_pose.to_array().to_vec();
                row.extend([
                    x.final_lowest_point_z_m,
                    x.landing_error_m,
                    x.landing_quality,
                ]);
                row
            })
            .collect();
        let (n, nt, no) = (self.phase.len(), t.len(), o.len());
        let tensors: Vec<(&str, Dtype, Vec<usize>, Vec<u8>)> = vec![
            (
                "states",
                Dtype::F32,
                vec![n, STATE_DIM],
                f32_bytes(&self.states),
            ),
            (
                "commands",
                Dtype::F32,
                vec![n, COMMAND_DIM],
                f32_bytes(&self.commands),
            ),
            ("poses", Dtype::F32, vec![n, 7], f32_bytes(&self.poses)),
            (
                "phase",
                Dtype::U8,
                vec![n],
                self.phase.iter().map(|p| p.code()).collect(),
            ),
            (
                "trajectory_offsets",
                Dtype::I64,
                vec![nt + 1],
                i64_bytes(&offsets),
            ),
            (
                "trajectory_operator",
                Dtype::I64,
                vec![nt],
                i64_bytes(&t.iter().map(|x| x.operator_id as i64).collect::<Vec<_>>()),
            ),
            (
                "trajectory_split",
                Dtype::U8,
                vec![nt],
                t.iter().map(|x| x.split.code()).collect(),
            ),
            (
                "trajectory_index",
                Dtype::I64,
                vec![nt],
                i64_bytes(&t.iter().map(|x| x.index as i64).collect::<Vec<_>>()),
            ),
            (
                "trajectory_strategy",
                Dtype::U8,
                vec![nt],
                t.iter().map(|x| x.strategy.code()).collect(),
            ),
            (
                "trajectory_skill_class",
                Dtype::U8,
                vec![nt],
                t.iter().map(|x| x.skill_class.code()).collect(),
            ),
            (
                "trajectory_success",
                Dtype::U8,
                vec![nt],
                t.iter().map(|x| u8::from(x.success)).collect(),
            ),
            (
                "trajectory_end",
                Dtype::U8,
                vec![nt],
                t.iter().map(|x| x.end.code()).collect(),
            ),
            (
                "trajectory_scenario",
                Dtype::F32,
                vec![nt, SCENARIO_COLS],
                f32_bytes(&scenario),
            ),
            (
                "trajectory_outcome",
                Dtype::F32,
                vec![nt, OUTCOME_COLS],
                f32_bytes(&outcome),
            ),
            (
                "trajectory_pilot_descent_step",
                Dtype::I64,
                vec![nt],
                i64_bytes(
                    &t.iter()
                        .map(|x| x.pilot_descent_step.map_or(-1, |s| s as i64))
                        .collect::<Vec<_>>(),
                ),
            ),
            (
                "operator_known",
                Dtype::U8,
                vec![no],
                o.iter().map(|x| u8::from(x.known)).collect(),
            ),
            (
                "operator_strategy",
                Dtype::U8,
                vec![no],
                o.iter().map(|x| x.params.strategy.code()).collect(),
            ),
            (
                "operator_skill_level",
                Dtype::F32,
                vec![no],
                f32_bytes(&o.iter().map(|x| x.params.skill_level).collect::<Vec<_>>()),
            ),
            (
                "operator_skill_score",
                Dtype::F32,
                vec![no],
                f32_bytes(&o.iter().map(|x| x.skill_score).collect::<Vec<_>>()),
            ),
            (
                "operator_skill_class",
                Dtype::U8,
                vec![no],
                o.iter().map(|x| x.skill_class.code()).collect(),
            ),
        ];
        let mut views = Vec::with_capacity(tensors.len());
        for (name, dtype, shape, data) in &tensors {
            views.push((
                name.to_string(),
                TensorView::new(*dtype, shape.clone(), data)?,
            ));
        }
        let json = |v: serde_json::Result<String>| {
            v.map_err(|e| bad_meta("config", format!("cannot encode: {e}")))
        };
        let params: Vec<OperatorParams> = o.iter().map(|x| x.params).collect();
        let mut meta = HashMap::new();
        meta.insert("format".to_string(), FORMAT.to_string());
        meta.insert(
            "config".to_string(),
            json(serde_json::to_string(&self.config))?,
        );
        meta.insert(
            "operators".to_string(),
            json(serde_json::to_string(&params))?,
        );
        meta.insert("state_names".to_string(), names(STATE_NAMES));
        meta.insert("command_names".to_string(), names(COMMAND_NAMES));
        meta.insert(
            "phase_names".to_string(),
            names(Phase::ALL.map(Phase::name)),
        );
        meta.insert(
            "split_names".to_string(),
            names(Split::ALL.map(Split::name)),
        );
        meta.insert(
            "strategy_names".to_string(),
            names(Strategy::ALL.map(Strategy::name)),
        );
        meta.insert(
            "skill_class_names".to_string(),
            names(SkillClass::ALL.map(SkillClass::name)),
        );
        meta.insert(
            "end_names".to_string(),
            names(EndReason::ALL.map(EndReason::name)),
        );
        meta.insert(
            "control_dt_s".to_string(),
            format!("{}", self.config.env.control_dt_s()),
        );
        Ok(sorted_header(safetensors::serialize(views, Some(meta))?))
    }

    /// Write [`DroneDataset::to_safetensors_bytes`] to `path`.
    pub fn save(&self, path: impl AsRef<Path>) -> Result<()> {
        let path = path.as_ref();
        std::fs::write(path, self.to_safetensors_bytes()?).map_err(|source| Error::Io {
            path: path.to_path_buf(),
            source,
        })
    }

    /// Read a dataset written by [`DroneDataset::save`].
    pub fn load(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|source| Error::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_safetensors_bytes(&bytes)
    }

    /// Parse safetensors bytes in the format of the module docs, checking everything.
    pub fn from_safetensors_bytes(bytes: &[u8]) -> Result<Self> {
        let (_, header) = SafeTensors::read_metadata(bytes)?;
        let st = SafeTensors::deserialize(bytes)?;
        let meta = header.metadata().as_ref().ok_or_else(|| {
            bad_meta(
                "__metadata__",
                "missing (expected format, config, operators)",
            )
        })?;
        let get = |key: &str| meta.get(key).ok_or_else(|| bad_meta(key, "missing"));
        let format = get("format")?;
        if format != FORMAT {
            return Err(bad_meta(
                "format",
                format!("expected {FORMAT:?}, got {format:?}"),
            ));
        }
        let config: DatasetConfig = serde_json::from_str(get("config")?)
            .map_err(|e| bad_meta("config", format!("not a dataset config: {e}")))?;
        let params: Vec<OperatorParams> = serde_json::from_str(get("operators")?).map_err(|e| {
            bad_meta(
                "operators",
                format!("not a list of operator parameters: {e}"),
            )
        })?;

        let mut tensors: BTreeMap<String, TensorView<'_>> =
            st.iter().map(|(k, v)| (k.to_string(), v)).collect();
        let mut take =
            |name: &str, dtype: Dtype, shape: &[Option<usize>]| -> Result<TensorView<'_>> {
                let view = tensors
                    .remove(name)
                    .ok_or_else(|| Error::MissingTensor { name: name.into() })?;
                if view.dtype() != dtype {
                    return Err(if dtype == Dtype::F32 {
                        Error::WrongDtype {
                            name: name.into(),
                            dtype: format!("{:?}", view.dtype()),
                        }
                    } else {
                        Error::ShapeMismatch {
                            what: format!("dtype of tensor {name:?}"),
                            expected: format!("{dtype:?}"),
                            got: format!("{:?}", view.dtype()),
                        }
                    });
                }
                let got = view.shape();
                let fits = got.len() == shape.len()
                    && got
                        .iter()
                        .zip(shape)
                        .all(|(g, e)| e.is_none_or(|e| e == *g));
                if !fits {
                    let expected: Vec<String> = shape
                        .iter()
                        .map(|e| e.map_or_else(|| "_".to_string(), |e| e.to_string()))
                        .collect();
                    return Err(Error::ShapeMismatch {
                        what: format!("tensor {name:?}"),
                        expected: format!("[{}]", expected.join(", ")),
                        got: format!("{got:?}"),
                    });
                }
                Ok(view)
            };

        let states_v = take("states", Dtype::F32, &[None, Some(STATE_DIM)])?;
        let n = states_v.shape()[0];
        let states = f32_values(&states_v);
        let commands = f32_values(&take(
            "commands",
            Dtype::F32,
            &[Some(n), Some(COMMAND_DIM)],
        )?);
        let poses = f32_values(&take("poses", Dtype::F32, &[Some(n), Some(7)])?);
        let phase_codes = take("phase", Dtype::U8, &[Some(n)])?.data().to_vec();
        let offsets_v = take("trajectory_offsets", Dtype::I64, &[None])?;
        let offsets = i64_values(&offsets_v);
        let nt = config.n_trajectories();
        if offsets.len() != nt + 1 {
            return Err(Error::ShapeMismatch {
                what: "tensor \"trajectory_offsets\" (trajectories in the config + 1)".into(),
                expected: format!("[{}]", nt + 1),
                got: format!("[{}]", offsets.len()),
            });
        }
        let operator_ids = i64_values(&take("trajectory_operator", Dtype::I64, &[Some(nt)])?);
        let splits = take("trajectory_split", Dtype::U8, &[Some(nt)])?
            .data()
            .to_vec();
        let indices = i64_values(&take("trajectory_index", Dtype::I64, &[Some(nt)])?);
        let strategies = take("trajectory_strategy", Dtype::U8, &[Some(nt)])?
            .data()
            .to_vec();
        let t_classes = take("trajectory_skill_class", Dtype::U8, &[Some(nt)])?
            .data()
            .to_vec();
        let successes = take("trajectory_success", Dtype::U8, &[Some(nt)])?
            .data()
            .to_vec();
        let ends = take("trajectory_end", Dtype::U8, &[Some(nt)])?
            .data()
            .to_vec();
        let scenario = f32_values(&take(
            "trajectory_scenario",
            Dtype::F32,
            &[Some(nt), Some(SCENARIO_COLS)],
        )?);
        let outcome = f32_values(&take(
            "trajectory_outcome",
            Dtype::F32,
            &[Some(nt), Some(OUTCOME_COLS)],
        )?);
        let descent = i64_values(&take(
            "trajectory_pilot_descent_step",
            Dtype::I64,
            &[Some(nt)],
        )?);
        let no = config.n_operators();
        let known = take("operator_known", Dtype::U8, &[Some(no)])?
            .data()
            .to_vec();
        let op_strategy = take("operator_strategy", Dtype::U8, &[Some(no)])?
            .data()
            .to_vec();
        let op_level = f32_values(&take("operator_skill_level", Dtype::F32, &[Some(no)])?);
        let op_score = f32_values(&take("operator_skill_score", Dtype::F32, &[Some(no)])?);
        let op_class = take("operator_skill_class", Dtype::U8, &[Some(no)])?
            .data()
            .to_vec();
        if let Some(name) = tensors.keys().next() {
            return Err(Error::UnexpectedTensor { name: name.clone() });
        }
        if params.len() != no {
            return Err(bad_meta(
                "operators",
                format!("holds {} operators, the config {no}", params.len()),
            ));
        }

        let phase = phase_codes
            .iter()
            .enumerate()
            .map(|(i, &c)| {
                Phase::from_code(c).ok_or_else(|| {
                    bad_data(format!(
                        "phase[{i}] = {c} is not a phase code (0 approach, 1 descent)"
                    ))
                })
            })
            .collect::<Result<Vec<_>>>()?;
        for (i, w) in offsets.windows(2).enumerate() {
            if w[0] >= w[1] {
                return Err(bad_data(format!(
                    "trajectory_offsets must rise strictly (every trajectory has a step): offsets[{i}] = {} >= offsets[{}] = {}",
                    w[0],
                    i + 1,
                    w[1]
                )));
            }
        }
        if offsets[0] != 0 || offsets[nt] != n as i64 {
            return Err(bad_data(format!(
                "trajectory_offsets must run from 0 to the step count {n}, got {} .. {}",
                offsets[0], offsets[nt]
            )));
        }

        let mut operators = Vec::with_capacity(no);
        for id in 0..no {
            let strategy = Strategy::from_code(op_strategy[id]).ok_or_else(|| {
                bad_data(format!(
                    "operator_strategy[{id}] = {} is not a strategy code",
                    op_strategy[id]
                ))
            })?;
            let skill_class = SkillClass::from_code(op_class[id]).ok_or_else(|| {
                bad_data(format!(
                    "operator_skill_class[{id}] = {} is not a skill class code",
                    op_class[id]
                ))
            })?;
            let p = params[id];
            if p.strategy != strategy || p.skill_level.to_bits() != op_level[id].to_bits() {
                return Err(bad_data(format!(
                    "operator {id}: tensors say strategy {strategy}, level {}; the metadata says {}, {}",
                    op_level[id], p.strategy, p.skill_level
                )));
            }
            if (known[id] == 1) != config.is_known(id) || known[id] > 1 {
                return Err(bad_data(format!(
                    "operator_known[{id}] = {}, but the config has {} known operators",
                    known[id], config.n_known_operators
                )));
            }
            operators.push(OperatorInfo {
                id,
                known: config.is_known(id),
                params: p,
                skill_score: op_score[id],
                skill_class,
            });
        }

        let mut trajectories = Vec::with_capacity(nt);
        for i in 0..nt {
            let (id, split, index) = config.trajectory_key(i);
            let what = |field: &str, got: String, want: String| {
                bad_data(format!("trajectory {i}: {field} is {got}, expected {want}"))
            };
            if operator_ids[i] != id as i64 {
                return Err(what(
                    "trajectory_operator",
                    operator_ids[i].to_string(),
                    id.to_string(),
                ));
            }
            if splits[i] != split.code() {
                return Err(what(
                    "trajectory_split",
                    splits[i].to_string(),
                    format!("{} ({})", split.code(), split.name()),
                ));
            }
            if indices[i] != index as i64 {
                return Err(what(
                    "trajectory_index",
                    indices[i].to_string(),
                    index.to_string(),
                ));
            }
            let op = &operators[id];
            if strategies[i] != op.params.strategy.code() {
                return Err(what(
                    "trajectory_strategy",
                    strategies[i].to_string(),
                    format!("operator {id}'s {}", op.params.strategy.code()),
                ));
            }
            if t_classes[i] != op.skill_class.code() {
                return Err(what(
                    "trajectory_skill_class",
                    t_classes[i].to_string(),
                    format!("operator {id}'s {}", op.skill_class.code()),
                ));
            }
            if successes[i] > 1 {
                return Err(what(
                    "trajectory_success",
                    successes[i].to_string(),
                    "0 or 1".into(),
                ));
            }
            let end = EndReason::from_code(ends[i]).ok_or_else(|| {
                what(
                    "trajectory_end",
                    ends[i].to_string(),
                    "an end code 0..4".into(),
                )
            })?;
            let s = &scenario[i * SCENARIO_COLS..(i + 1) * SCENARIO_COLS];
            let r = &outcome[i * OUTCOME_COLS..(i + 1) * OUTCOME_COLS];
            let d = descent[i];
            if d < -1 {
                return Err(what(
                    "trajectory_pilot_descent_step",
                    d.to_string(),
                    "-1 or a step".into(),
                ));
            }
            trajectories.push(TrajectoryInfo {
                operator_id: id,
                split,
                index,
                strategy: op.params.strategy,
                skill_class: op.skill_class,
                success: successes[i] == 1,
                end,
                scenario: Scenario {
                    platform: Platform::from_array([s[0], s[1], s[2], s[3], s[4]]),
                    start_position_m: [s[5], s[6], s[7]],
                    start_yaw_rad: s[8],
                },
                final_pose: Pose::from_array(std::array::from_fn(|k| r[k])),
                final_lowest_point_z_m: r[7],
                landing_error_m: r[8],
                landing_quality: r[9],
                pilot_descent_step: usize::try_from(d).ok(),
                steps: offsets[i] as usize..offsets[i + 1] as usize,
            });
        }
        Ok(DroneDataset {
            config,
            operators,
            trajectories,
            states,
            commands,
            poses,
            phase,
        })
    }
}

fn f32_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn i64_bytes(v: &[i64]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn f32_values(view: &TensorView<'_>) -> Vec<f32> {
    view.data()
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
        .collect()
}

fn i64_values(view: &TensorView<'_>) -> Vec<i64> {
    view.data()
        .chunks_exact(8)
        .map(|c| i64::from_le_bytes(c.try_into().expect("8 bytes")))
        .collect()
}
