//! The two-link arm's topics in an MCAP log ([`McapLog`]): the look-ahead grid's cells and
//! repetition 0 of every control method.
//!
//! Topics of a control log, for every method (`<m>` is its slug: `m_smcd`, `oracle_pf`, …):
//!
//! | topic | schema | what |
//! |---|---|---|
//! | `/control/<m>/joint_state` | `smcd.ArmState` (JSON) | q, q̇, u and the true link lengths |
//! | `/control/<m>/target` | `smcd.Target` (JSON) | the moving target |
//! | `/control/<m>/end_effector` | `smcd.EndEffector` (JSON) | true and predicted end effector, errors |
//! | `/control/<m>/error_stats` | `smcd.ControlStats` (JSON) | mean ± std error over every repetition |
//! | `/control/<m>/filter` | `smcd.FilterState` (JSON) | SMCD: ESS, log evidence, MMSE mask |
//! | `/control/<m>/link_estimate` | `smcd.LinkEstimate` (JSON) | Oracle+PF: estimated link lengths |
//! | `/control/<m>/scene` | `foxglove.SceneUpdate` (protobuf) | the arm, its target and trail in 3D |
//! | `/tf` | `foxglove.FrameTransform` (protobuf) | `world` → `arm/<m>`: the arms side by side |
//!
//! A look-ahead log has `/lookahead/cells` (`smcd.LookaheadCell`), one message per cell at
//! log time 0. Open a file in Foxglove and add a 3D panel (display frame `world`) to watch
//! every method's arm follow its target; plot `/control/m_smcd/end_effector.error_m`
//! against time.

use foxglove::messages::{
    FrameTransform, KeyValuePair, LinePrimitive, SceneEntity, SceneUpdate, SpherePrimitive,
    TextPrimitive, line_primitive,
};
use schemars::JsonSchema;
use serde::Serialize;
use smcd_sim::control::ControlTrace;
use smcd_sim::two_link::LinkLengths;

use crate::mcap_log::{Json, JsonMessage, McapLog, finite, nanos, slug, timestamp};
use crate::recording::Recording;
use crate::results::{ControlOutput, LookaheadRow, PredictOutput};
use crate::scene_log::{Pose, color, fox_pose, palette, point3, vec3};

/// Spacing of the arms in the 3D scene (m): reach ≤ 2.5, targets within 1.5 of the base.
const GRID_SPACING_M: f64 = 5.5;
/// Arms per row in the 3D scene.
const GRID_COLUMNS: usize = 4;

/// A planar point.
#[derive(Debug, Clone, Copy, Serialize, JsonSchema)]
struct Xy {
    /// x (m).
    x: f64,
    /// y (m).
    y: f64,
}

impl Xy {
    fn of(p: [f64; 2]) -> Self {
        Xy {
            x: finite(p[0]),
            y: finite(p[1]),
        }
    }
}

/// Link lengths.
#[derive(Debug, Clone, Copy, Serialize, JsonSchema)]
struct Links {
    /// First link (m).
    l1_m: f64,
    /// Second link (m).
    l2_m: f64,
}

impl From<LinkLengths> for Links {
    fn from(l: LinkLengths) -> Self {
        Links {
            l1_m: l.l1_m,
            l2_m: l.l2_m,
        }
    }
}

/// The arm at one control step.
#[derive(Debug, Serialize, JsonSchema)]
struct ArmState {
    /// Method label (Oracle, Oracle+PF, M+None, M+GD, M+SMCD, R+…).
    method: String,
    /// Control step k.
    step: usize,
    /// k · dt (s).
    time_s: f64,
    /// Joint angles [q1, q2] (rad, unwrapped).
    joint_angles_rad: [f64; 2],
    /// Joint velocities (rad/s).
    joint_velocities_rad_s: [f64; 2],
    /// Control u = joint accelerations (rad/s²).
    control_rad_s2: [f64; 2],
    /// True link lengths at this step.
    link_lengths: Links,
}

impl JsonMessage for ArmState {
    const SCHEMA_NAME: &'static str = "smcd.ArmState";
}

/// The moving target.
#[derive(Debug, Serialize, JsonSchema)]
struct Target {
    /// Method label.
    method: String,
    /// Control step k.
    step: usize,
    /// k · dt (s).
    time_s: f64,
    /// Target position (m).
    position: Xy,
    /// Radius of the target's circle (m).
    radius_m: f64,
}

impl JsonMessage for Target {
    const SCHEMA_NAME: &'static str = "smcd.Target";
}

/// True and predicted end effector.
#[derive(Debug, Serialize, JsonSchema)]
struct EndEffector {
    /// Method label.
    method: String,
    /// Control step k.
    step: usize,
    /// k · dt (s).
    time_s: f64,
    /// True end effector (m).
    true_position: Xy,
    /// The method's prediction at the current joint angles after observing this step (m).
    predicted_position: Xy,
    /// Target (m).
    target: Xy,
    /// |true − target| (m).
    error_m: f64,
    /// |predicted − true| (m).
    prediction_error_m: f64,
}

impl JsonMessage for EndEffector {
    const SCHEMA_NAME: &'static str = "smcd.EndEffector";
}

/// Error statistics over every repetition at one step.
#[derive(Debug, Serialize, JsonSchema)]
struct ControlStats {
    /// Method label.
    method: String,
    /// Control step k.
    step: usize,
    /// k · dt (s).
    time_s: f64,
    /// Repetitions.
    repetitions: usize,
    /// Mean error (m).
    mean_error_m: f64,
    /// Standard deviation (m).
    std_error_m: f64,
}

impl JsonMessage for ControlStats {
    const SCHEMA_NAME: &'static str = "smcd.ControlStats";
}

/// One step of an SMCD filter.
#[derive(Debug, Serialize, JsonSchema)]
struct FilterState {
    /// Method label.
    method: String,
    /// Control step k.
    step: usize,
    /// k · dt (s).
    time_s: f64,
    /// Effective sample size 1/Σw² after the update.
    ess: f64,
    /// ESS / N.
    ess_fraction: f64,
    /// Particles N.
    n_particles: usize,
    /// Accumulated log evidence log p(z_1..k).
    log_evidence: f64,
    /// This step's log p(z_k | z_1..k-1).
    log_evidence_increment: f64,
    /// Largest particle log-likelihood of this step.
    max_log_likelihood: f64,
    /// Whether the particles were resampled.
    resampled: bool,
    /// Mean of the MMSE mask (fraction of units kept).
    mask_mean: f64,
    /// The MMSE mask Σ w_i m_i, in [0, 1]^D.
    mmse_mask: Vec<f32>,
}

impl JsonMessage for FilterState {
    const SCHEMA_NAME: &'static str = "smcd.FilterState";
}

/// One step of Oracle+PF.
#[derive(Debug, Serialize, JsonSchema)]
struct LinkEstimate {
    /// Method label.
    method: String,
    /// Control step k.
    step: usize,
    /// k · dt (s).
    time_s: f64,
    /// Weighted-mean link lengths.
    estimate: Links,
    /// True link lengths.
    truth: Links,
}

impl JsonMessage for LinkEstimate {
    const SCHEMA_NAME: &'static str = "smcd.LinkEstimate";
}

/// One cell of the look-ahead grid.
#[derive(Debug, Serialize, JsonSchema)]
struct LookaheadCell {
    /// Method label (M+S, M+N, M+G, R+S, R+N, R+G).
    method: String,
    /// Burn-in steps BS.
    burn_in: usize,
    /// Look-ahead steps LS.
    lookahead: usize,
    /// Mean over held-out arms of the MSE over the LS predicted steps (m²).
    mse: f64,
    /// Standard deviation over arms (m²).
    mse_std: f64,
}

impl JsonMessage for LookaheadCell {
    const SCHEMA_NAME: &'static str = "smcd.LookaheadCell";
}

impl From<&LookaheadRow> for LookaheadCell {
    fn from(r: &LookaheadRow) -> Self {
        LookaheadCell {
            method: r.method.clone(),
            burn_in: r.burn_in,
            lookahead: r.lookahead,
            mse: finite(r.mse),
            mse_std: finite(r.mse_std),
        }
    }
}

/// The cells of a look-ahead grid on `/lookahead/cells` (log time 0).
pub fn lookahead(log: &McapLog, out: &PredictOutput) {
    let ch = log.channel::<Json<LookaheadCell>>("/lookahead/cells", None);
    log.advance_to(0);
    for row in &out.results {
        ch.log_with_time(&Json(LookaheadCell::from(row)), 0);
    }
}

/// Repetition 0 of every method of a control experiment, its filters, a 3D scene, and
/// the error statistics over every repetition; messages in time order (every arm's
/// step k before any step k + 1).
pub fn control(log: &McapLog, out: &ControlOutput, rec: &Recording) {
    let dt = out.config.experiment.control.dt_s;
    let reps = out.config.experiment.repetitions;
    let tf = log.channel::<FrameTransform>("/tf", None);
    struct Arm<'a> {
        trace: &'a ControlTrace,
        joint: foxglove::Channel<Json<ArmState>>,
        target: foxglove::Channel<Json<Target>>,
        ee: foxglove::Channel<Json<EndEffector>>,
        stats: foxglove::Channel<Json<ControlStats>>,
        scene: foxglove::Channel<SceneUpdate>,
        filter: Option<foxglove::Channel<Json<FilterState>>>,
        links: Option<foxglove::Channel<Json<LinkEstimate>>>,
        frame: String,
        offset: [f64; 2],
        color: [f64; 3],
    }
    let arms: Vec<Arm> = rec
        .traces
        .iter()
        .enumerate()
        .map(|(i, trace)| {
            let label = trace.method.as_str();
            let s = slug(label);
            let topic = |name: &str| format!("/control/{s}/{name}");
            Arm {
                trace,
                joint: log.channel(&topic("joint_state"), Some(label)),
                target: log.channel(&topic("target"), Some(label)),
                ee: log.channel(&topic("end_effector"), Some(label)),
                stats: log.channel(&topic("error_stats"), Some(label)),
                scene: log.channel(&topic("scene"), Some(label)),
                filter: rec
                    .filters
                    .contains_key(label)
                    .then(|| log.channel(&topic("filter"), Some(label))),
                links: rec
                    .links
                    .contains_key(label)
                    .then(|| log.channel(&topic("link_estimate"), Some(label))),
                frame: format!("arm/{s}"),
                offset: [
                    (i % GRID_COLUMNS) as f64 * GRID_SPACING_M,
                    -((i / GRID_COLUMNS) as f64) * GRID_SPACING_M,
                ],
                color: palette(i),
            }
        })
        .collect();
    let n_steps = rec
        .traces
        .iter()
        .map(|t| t.error_m.len())
        .max()
        .unwrap_or(0);
    for k in 0..n_steps {
        let t = k as f64 * dt;
        let ns = nanos(t);
        log.advance_to(ns);
        for arm in &arms {
            let trace = arm.trace;
            if k >= trace.error_m.len() {
                continue;
            }
            let method = trace.method.clone();
            let q = trace.joint_angles_rad[k];
            arm.joint.log_with_time(
                &Json(ArmState {
                    method: method.clone(),
                    step: k,
                    time_s: t,
                    joint_angles_rad: q,
                    joint_velocities_rad_s: trace.joint_velocities_rad_s[k],
                    control_rad_s2: trace.control_rad_s2[k].map(finite),
                    link_lengths: trace.link_lengths[k].into(),
                }),
                ns,
            );
            let g = trace.target_m[k];
            arm.target.log_with_time(
                &Json(Target {
                    method: method.clone(),
                    step: k,
                    time_s: t,
                    position: Xy::of(g),
                    radius_m: trace.start.radius_m,
                }),
                ns,
            );
            let (x, p) = (trace.end_effector_true_m[k], trace.end_effector_pred_m[k]);
            arm.ee.log_with_time(
                &Json(EndEffector {
                    method: method.clone(),
                    step: k,
                    time_s: t,
                    true_position: Xy::of(x),
                    predicted_position: Xy::of(p),
                    target: Xy::of(g),
                    error_m: trace.error_m[k],
                    prediction_error_m: finite((p[0] - x[0]).hypot(p[1] - x[1])),
                }),
                ns,
            );
            if let Some(row) = out.at(&method, k) {
                arm.stats.log_with_time(
                    &Json(ControlStats {
                        method: method.clone(),
                        step: k,
                        time_s: t,
                        repetitions: reps,
                        mean_error_m: row.mean_error_m,
                        std_error_m: row.std_error_m,
                    }),
                    ns,
                );
            }
            if let (Some(ch), Some(f)) =
                (&arm.filter, rec.filters.get(&method).and_then(|v| v.get(k)))
            {
                ch.log_with_time(
                    &Json(FilterState {
                        method: method.clone(),
                        step: k,
                        time_s: t,
                        ess: finite(f.ess),
                        ess_fraction: finite(f.ess_fraction),
                        n_particles: f.n_particles,
                        log_evidence: finite(f.log_evidence),
                        log_evidence_increment: finite(f.log_evidence_increment),
                        max_log_likelihood: finite(f.max_log_likelihood),
                        resampled: f.resampled,
                        mask_mean: f.mask_mean,
                        mmse_mask: f.mmse_mask.clone(),
                    }),
                    ns,
                );
            }
            if let (Some(ch), Some(e)) = (&arm.links, rec.links.get(&method).and_then(|v| v.get(k)))
            {
                ch.log_with_time(
                    &Json(LinkEstimate {
                        method: method.clone(),
                        step: k,
                        time_s: t,
                        estimate: e.estimate.into(),
                        truth: e.truth.into(),
                    }),
                    ns,
                );
            }
            tf.log_with_time(
                &FrameTransform {
                    timestamp: Some(timestamp(ns)),
                    parent_frame_id: "world".into(),
                    child_frame_id: arm.frame.clone(),
                    translation: Some(vec3([arm.offset[0], arm.offset[1], 0.0])),
                    rotation: Some(Pose::IDENTITY.orientation()),
                },
                ns,
            );
            arm.scene
                .log_with_time(&arm_scene(trace, k, ns, &arm.frame, arm.color), ns);
        }
    }
}

fn rgb(c: [f64; 3], a: f64) -> foxglove::messages::Color {
    color([c[0], c[1], c[2], a])
}

fn sphere(x: f64, y: f64, diameter: f64, c: foxglove::messages::Color) -> SpherePrimitive {
    SpherePrimitive {
        pose: Some(fox_pose(&Pose::at([x, y, 0.0]))),
        size: Some(vec3([diameter; 3])),
        color: Some(c),
    }
}

fn line(
    kind: line_primitive::Type,
    points: Vec<foxglove::messages::Point3>,
    thickness: f64,
    c: foxglove::messages::Color,
) -> LinePrimitive {
    LinePrimitive {
        r#type: kind as i32,
        pose: Some(fox_pose(&Pose::IDENTITY)),
        thickness,
        scale_invariant: false,
        points,
        color: Some(c),
        colors: Vec::new(),
        indices: Vec::new(),
    }
}

/// The arm at step `k` of `trace`: links as a line strip, joints, the true and predicted
/// end effector and the target as spheres, the target's circle and the end effector's trail
/// as lines, and a label.
fn arm_scene(trace: &ControlTrace, k: usize, ns: u64, frame: &str, c: [f64; 3]) -> SceneUpdate {
    let q = trace.joint_angles_rad[k];
    let l = trace.link_lengths[k];
    let elbow = [l.l1_m * q[0].cos(), l.l1_m * q[0].sin()];
    let x = trace.end_effector_true_m[k];
    let p = trace.end_effector_pred_m[k];
    let g = trace.target_m[k];
    let r = trace.start.radius_m;
    let circle = (0..72)
        .map(|j| {
            let a = j as f64 * std::f64::consts::TAU / 72.0;
            point3([r * a.cos(), r * a.sin(), 0.0])
        })
        .collect();
    let trail: Vec<_> = trace.end_effector_true_m[..=k]
        .iter()
        .map(|e| point3([e[0], e[1], 0.0]))
        .collect();
    let mut lines = vec![
        line(
            line_primitive::Type::LineStrip,
            vec![
                point3([0.0, 0.0, 0.0]),
                point3([elbow[0], elbow[1], 0.0]),
                point3([x[0], x[1], 0.0]),
            ],
            0.06,
            rgb(c, 1.0),
        ),
        line(
            line_primitive::Type::LineLoop,
            circle,
            0.01,
            rgb([0.6, 0.6, 0.6], 0.8),
        ),
    ];
    if trail.len() >= 2 {
        lines.push(line(
            line_primitive::Type::LineStrip,
            trail,
            0.015,
            rgb(c, 0.5),
        ));
    }
    let spheres = vec![
        sphere(0.0, 0.0, 0.16, rgb([0.2, 0.2, 0.2], 1.0)),
        sphere(elbow[0], elbow[1], 0.12, rgb([0.3, 0.3, 0.3], 1.0)),
        sphere(x[0], x[1], 0.12, rgb(c, 1.0)),
        sphere(finite(p[0]), finite(p[1]), 0.10, rgb([1.0, 0.85, 0.0], 0.6)),
        sphere(g[0], g[1], 0.16, rgb([0.9, 0.1, 0.1], 0.9)),
    ];
    let label = format!("{}  k={k}  error {:.3} m", trace.method, trace.error_m[k]);
    SceneUpdate {
        deletions: Vec::new(),
        entities: vec![SceneEntity {
            timestamp: Some(timestamp(ns)),
            frame_id: frame.to_string(),
            id: "arm".into(),
            lifetime: None,
            frame_locked: true,
            metadata: vec![KeyValuePair {
                key: "method".into(),
                value: trace.method.clone(),
            }],
            spheres,
            lines,
            texts: vec![TextPrimitive {
                pose: Some(fox_pose(&Pose::at([0.0, 2.8, 0.0]))),
                billboard: true,
                font_size: 16.0,
                scale_invariant: true,
                color: Some(rgb(c, 1.0)),
                text: label,
            }],
            ..Default::default()
        }],
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mcap_log::json_schema;
    use crate::mcap_log::tests::check_foxglove_readable;

    /// Every schema the arm's log writes is one Foxglove's JSON Schema reader takes.
    #[test]
    fn schemas_are_readable_by_foxglove() {
        for (name, schema) in [
            (ArmState::SCHEMA_NAME, json_schema::<ArmState>()),
            (Target::SCHEMA_NAME, json_schema::<Target>()),
            (EndEffector::SCHEMA_NAME, json_schema::<EndEffector>()),
            (ControlStats::SCHEMA_NAME, json_schema::<ControlStats>()),
            (FilterState::SCHEMA_NAME, json_schema::<FilterState>()),
            (LinkEstimate::SCHEMA_NAME, json_schema::<LinkEstimate>()),
            (LookaheadCell::SCHEMA_NAME, json_schema::<LookaheadCell>()),
        ] {
            assert_eq!(schema["title"], name);
            check_foxglove_readable(&schema, name);
        }
    }
}
