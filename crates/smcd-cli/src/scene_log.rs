//! 3D episodes of rigid bodies in an MCAP log: plain records that a command fills from its
//! simulator ([`Episode`], [`StepFrame`], [`EpisodeFrames`]) and the writer that turns
//! them into Foxglove messages ([`EpisodeWriter`] step by step, [`write_episodes`] for
//! whole episodes side by side). The drone and quadruped logs are built on it
//! ([`robot_log`](crate::robot_log)).
//!
//! Topics of an episode `<e>` (the slug of its name) under a prefix `<p>` (`/ant`,
//! `/drone`):
//!
//! | topic | schema | what |
//! |---|---|---|
//! | `<p>/<e>/scene` | `foxglove.SceneUpdate` | per step: every body's shapes at its pose (entity `bodies`, with a label), the trail of the tracked point (`trail`), the predicted path (`prediction`, empty when none) |
//! | `<p>/<e>/scenery` | `foxglove.SceneUpdate` | once, at the first step: the fixed parts (ground, platform) |
//! | `<p>/<e>/position` | `smcd.Position` | the tracked point (the trail's body origin), m |
//! | `<p>/<e>/command` | `smcd.Command` | the command vector and its component names |
//! | `<p>/<e>/reward` | `smcd.Reward` | reward and return so far |
//! | `<p>/<e>/filter` | `smcd.FilterStats` | an adapter's filter: ESS, log evidence |
//! | `<p>/<e>/phase` | `smcd.Phase` | a phase label |
//! | `/tf` | `foxglove.FrameTransform` | `world` → `<p>/<e>` (without the leading `/`): the episode's offset |
//!
//! A channel appears only if some step has its value. Poses are in the episode's frame
//! (the simulator's world); [`write_episodes`] places the episodes' frames side by side.
//! Colours are per part, so a crippled leg can be drawn red. A capsule is drawn as a
//! cylinder and two spheres (SceneUpdate has no capsule).

use anyhow::{Result, bail, ensure};
use foxglove::Channel;
use foxglove::messages::{
    Color, CubePrimitive, CylinderPrimitive, FrameTransform, KeyValuePair, LinePrimitive, Point3,
    Quaternion, SceneEntity, SceneUpdate, SpherePrimitive, TextPrimitive, Vector3, line_primitive,
};
use schemars::JsonSchema;
use serde::Serialize;

use crate::mcap_log::{Json, JsonMessage, McapLog, finite, nanos, slug, timestamp};

/// A rigid pose: position and orientation as a unit quaternion `[x, y, z, w]` (the layout
/// of Foxglove's `Pose`, of glam and of rapier).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Position (m).
    pub position_m: [f64; 3],
    /// Orientation `[x, y, z, w]`.
    pub rotation_xyzw: [f64; 4],
}

impl Pose {
    /// No translation, no rotation.
    pub const IDENTITY: Pose = Pose {
        position_m: [0.0; 3],
        rotation_xyzw: [0.0, 0.0, 0.0, 1.0],
    };

    /// A translation.
    pub fn at(position_m: [f64; 3]) -> Self {
        Pose {
            position_m,
            ..Pose::IDENTITY
        }
    }

    /// A pose from a simulator's `f32` position and `[x, y, z, w]` quaternion (exact).
    pub fn from_f32(position_m: [f32; 3], rotation_xyzw: [f32; 4]) -> Self {
        Pose {
            position_m: position_m.map(f64::from),
            rotation_xyzw: rotation_xyzw.map(f64::from),
        }
    }

    /// `self ∘ local`: `local` given in this pose's frame, expressed in the parent frame.
    pub fn compose(&self, local: &Pose) -> Pose {
        let p = rotate(self.rotation_xyzw, local.position_m);
        Pose {
            position_m: std::array::from_fn(|i| self.position_m[i] + p[i]),
            rotation_xyzw: quat_mul(self.rotation_xyzw, local.rotation_xyzw),
        }
    }

    /// Foxglove's quaternion of the orientation.
    pub fn orientation(&self) -> Quaternion {
        let [x, y, z, w] = self.rotation_xyzw.map(finite);
        Quaternion { x, y, z, w }
    }
}

/// The Hamilton product `a b` of quaternions `[x, y, z, w]`.
fn quat_mul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    let [ax, ay, az, aw] = a;
    let [bx, by, bz, bw] = b;
    [
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ]
}

/// `v` rotated by the unit quaternion `q` (`[x, y, z, w]`).
fn rotate(q: [f64; 4], v: [f64; 3]) -> [f64; 3] {
    let u = [q[0], q[1], q[2]];
    let cross = |a: [f64; 3], b: [f64; 3]| {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    };
    let t = cross(u, v).map(|c| 2.0 * c);
    let ut = cross(u, t);
    std::array::from_fn(|i| v[i] + q[3] * t[i] + ut[i])
}

/// A shape in its own frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    /// A box centred on the origin, edges along the axes.
    Box {
        /// Full edge lengths along x, y, z (m).
        size_m: [f64; 3],
    },
    /// A sphere centred on the origin.
    Sphere {
        /// Radius (m).
        radius_m: f64,
    },
    /// A capsule along the local z axis: the segment from `-half_length_m` to
    /// `+half_length_m` with hemispherical caps (drawn as a cylinder and two spheres).
    Capsule {
        /// Radius of the cylinder and the caps (m).
        radius_m: f64,
        /// Half the segment's length (m).
        half_length_m: f64,
    },
    /// A cylinder along the local z axis, centred on the origin.
    Cylinder {
        /// Radius (m).
        radius_m: f64,
        /// Height (m).
        height_m: f64,
    },
}

impl Shape {
    /// A bound on how far the shape reaches from its centre (m).
    fn reach_m(&self) -> f64 {
        match *self {
            Shape::Box { size_m } => 0.5 * size_m.iter().map(|s| s * s).sum::<f64>().sqrt(),
            Shape::Sphere { radius_m } => radius_m,
            Shape::Capsule {
                radius_m,
                half_length_m,
            } => radius_m + half_length_m,
            Shape::Cylinder { radius_m, height_m } => radius_m.hypot(0.5 * height_m),
        }
    }
}

/// One shape of a body (or of the scenery): where it sits and its colour.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Part {
    /// The shape.
    pub shape: Shape,
    /// Its pose in the body's frame (for scenery: in the episode's frame).
    pub pose: Pose,
    /// Colour `[r, g, b, a]` in `[0, 1]`.
    pub rgba: [f64; 4],
}

/// A rigid body as drawn: a name and its parts.
#[derive(Debug, Clone, PartialEq)]
pub struct Body {
    /// Display name (`torso`, `shin_2`, `drone`).
    pub name: String,
    /// Its shapes, in the body's frame.
    pub parts: Vec<Part>,
}

impl Body {
    /// A body of one shape at its origin.
    pub fn single(name: &str, shape: Shape, rgba: [f64; 4]) -> Self {
        Body {
            name: name.to_string(),
            parts: vec![Part {
                shape,
                pose: Pose::IDENTITY,
                rgba,
            }],
        }
    }
}

/// An adapter's particle filter at one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FilterStats {
    /// Effective sample size after the update.
    pub ess: f64,
    /// Particles N.
    pub n_particles: usize,
    /// Accumulated log evidence.
    pub log_evidence: f64,
}

/// One step of an episode.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct StepFrame {
    /// The pose of every body ([`Episode::bodies`] order) in the episode's frame.
    pub poses: Vec<Pose>,
    /// The command of this step ([`Episode::command_names`] order); empty for none.
    pub command: Vec<f64>,
    /// The reward of this step.
    pub reward: Option<f64>,
    /// The adapter's filter after this step.
    pub filter: Option<FilterStats>,
    /// A phase label (`approach`, `descent`).
    pub phase: Option<String>,
    /// A predicted path of the tracked point (a planner's predicted torso positions) in
    /// the episode's frame; empty for none.
    pub predicted_path_m: Vec<[f64; 3]>,
    /// The colour of the trail's point at this step (the drone's trail shows the phase);
    /// `None`: the episode's colour.
    pub trail_rgba: Option<[f64; 4]>,
    /// More text for the step's label in the 3D view (its own lines may follow a `\n`);
    /// empty for none.
    pub note: String,
}

/// What stays the same over an episode.
#[derive(Debug, Clone, PartialEq)]
pub struct Episode {
    /// A label (a method such as `M+SMCD`, or `landing 3`); its slug names the topics.
    pub name: String,
    /// Simulated time per step (s): step k is logged at `k · step_dt_s`.
    pub step_dt_s: f64,
    /// The moving bodies.
    pub bodies: Vec<Body>,
    /// Fixed parts (ground, platform) in the episode's frame.
    pub scenery: Vec<Part>,
    /// The body whose origin is tracked (trail, `position`, label).
    pub tracked_body: Option<usize>,
    /// Names of the command's components.
    pub command_names: Vec<String>,
}

/// An episode with all its steps.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeFrames {
    /// What stays the same.
    pub episode: Episode,
    /// Every step, in order.
    pub steps: Vec<StepFrame>,
}

/// At most this many points in a drawn trail (longer trails are thinned evenly).
pub const MAX_TRAIL_POINTS: usize = 400;

/// The tracked point of an episode.
#[derive(Debug, Serialize, JsonSchema)]
struct Position {
    /// Episode label.
    episode: String,
    /// Step k.
    step: usize,
    /// k · dt (s).
    time_s: f64,
    /// x in the episode's frame (m).
    x_m: f64,
    /// y (m).
    y_m: f64,
    /// z (m).
    z_m: f64,
}

impl JsonMessage for Position {
    const SCHEMA_NAME: &'static str = "smcd.Position";
}

/// The command of a step.
#[derive(Debug, Serialize, JsonSchema)]
struct Command {
    /// Episode label.
    episode: String,
    /// Step k.
    step: usize,
    /// k · dt (s).
    time_s: f64,
    /// Names of the components.
    names: Vec<String>,
    /// The command (plot `values[i]`).
    values: Vec<f64>,
}

impl JsonMessage for Command {
    const SCHEMA_NAME: &'static str = "smcd.Command";
}

/// The reward of a step.
#[derive(Debug, Serialize, JsonSchema)]
struct Reward {
    /// Episode label.
    episode: String,
    /// Step k.
    step: usize,
    /// k · dt (s).
    time_s: f64,
    /// This step's reward.
    reward: f64,
    /// Sum of the rewards of steps 0..=k.
    cumulative_reward: f64,
}

impl JsonMessage for Reward {
    const SCHEMA_NAME: &'static str = "smcd.Reward";
}

/// An adapter's filter after a step.
#[derive(Debug, Serialize, JsonSchema)]
struct FilterStatsMsg {
    /// Episode label.
    episode: String,
    /// Step k.
    step: usize,
    /// k · dt (s).
    time_s: f64,
    /// Effective sample size 1/Σw² after the update.
    ess: f64,
    /// ESS / N.
    ess_fraction: f64,
    /// Particles N.
    n_particles: usize,
    /// Accumulated log evidence.
    log_evidence: f64,
}

impl JsonMessage for FilterStatsMsg {
    const SCHEMA_NAME: &'static str = "smcd.FilterStats";
}

/// A phase label of a step.
#[derive(Debug, Serialize, JsonSchema)]
struct PhaseMsg {
    /// Episode label.
    episode: String,
    /// Step k.
    step: usize,
    /// k · dt (s).
    time_s: f64,
    /// The phase.
    phase: String,
}

impl JsonMessage for PhaseMsg {
    const SCHEMA_NAME: &'static str = "smcd.Phase";
}

/// Foxglove's colour of `[r, g, b, a]`.
pub fn color(rgba: [f64; 4]) -> Color {
    let [r, g, b, a] = rgba;
    Color { r, g, b, a }
}

/// Foxglove's vector of `v` (non-finite components become 0).
pub fn vec3(v: [f64; 3]) -> Vector3 {
    let [x, y, z] = v.map(finite);
    Vector3 { x, y, z }
}

/// Foxglove's point of `p` (non-finite components become 0).
pub fn point3(p: [f64; 3]) -> Point3 {
    let [x, y, z] = p.map(finite);
    Point3 { x, y, z }
}

/// Foxglove's pose of `p`.
pub fn fox_pose(p: &Pose) -> foxglove::messages::Pose {
    foxglove::messages::Pose {
        position: Some(vec3(p.position_m)),
        orientation: Some(p.orientation()),
    }
}

/// A distinct colour per index (RGB in [0, 1]).
pub fn palette(i: usize) -> [f64; 3] {
    const C: [[f64; 3]; 8] = [
        [0.10, 0.10, 0.10],
        [0.50, 0.50, 0.50],
        [0.12, 0.47, 0.71],
        [0.17, 0.63, 0.17],
        [0.84, 0.15, 0.16],
        [0.58, 0.40, 0.74],
        [1.00, 0.50, 0.05],
        [0.55, 0.34, 0.29],
    ];
    C[i % C.len()]
}

/// The primitives of `parts` placed by `at` into `entity`.
fn add_parts<'a>(entity: &mut SceneEntity, at: &Pose, parts: impl IntoIterator<Item = &'a Part>) {
    for part in parts {
        let pose = at.compose(&part.pose);
        let c = Some(color(part.rgba));
        match part.shape {
            Shape::Box { size_m } => entity.cubes.push(CubePrimitive {
                pose: Some(fox_pose(&pose)),
                size: Some(vec3(size_m)),
                color: c,
            }),
            Shape::Sphere { radius_m } => entity.spheres.push(SpherePrimitive {
                pose: Some(fox_pose(&pose)),
                size: Some(vec3([2.0 * radius_m; 3])),
                color: c,
            }),
            Shape::Cylinder { radius_m, height_m } => entity.cylinders.push(CylinderPrimitive {
                pose: Some(fox_pose(&pose)),
                size: Some(vec3([2.0 * radius_m, 2.0 * radius_m, height_m])),
                bottom_scale: 1.0,
                top_scale: 1.0,
                color: c,
            }),
            Shape::Capsule {
                radius_m,
                half_length_m,
            } => {
                entity.cylinders.push(CylinderPrimitive {
                    pose: Some(fox_pose(&pose)),
                    size: Some(vec3([2.0 * radius_m, 2.0 * radius_m, 2.0 * half_length_m])),
                    bottom_scale: 1.0,
                    top_scale: 1.0,
                    color: c,
                });
                for end in [-half_length_m, half_length_m] {
                    entity.spheres.push(SpherePrimitive {
                        pose: Some(fox_pose(&pose.compose(&Pose::at([0.0, 0.0, end])))),
                        size: Some(vec3([2.0 * radius_m; 3])),
                        color: c,
                    });
                }
            }
        }
    }
}

fn line_strip(points: Vec<Point3>, thickness_m: f64, rgba: [f64; 4]) -> LinePrimitive {
    LinePrimitive {
        r#type: line_primitive::Type::LineStrip as i32,
        pose: Some(fox_pose(&Pose::IDENTITY)),
        thickness: thickness_m,
        scale_invariant: false,
        points,
        color: Some(color(rgba)),
        colors: Vec::new(),
        indices: Vec::new(),
    }
}

/// The indices of `len` points thinned evenly to at most `max` (the last kept).
fn thinned_indices(len: usize, max: usize) -> Vec<usize> {
    let stride = len.div_ceil(max.max(2) - 1).max(1);
    let mut out: Vec<usize> = (0..len).step_by(stride).collect();
    if len > 0 && !(len - 1).is_multiple_of(stride) {
        out.push(len - 1);
    }
    out
}

/// `points` thinned evenly to at most `max` (the last kept).
fn thinned(points: &[[f64; 3]], max: usize) -> Vec<Point3> {
    thinned_indices(points.len(), max)
        .into_iter()
        .map(|i| point3(points[i]))
        .collect()
}

/// The channel `<root>/<name>`, made when first used (so a channel appears only with
/// messages, in the file and on a live server).
fn lazy<T: foxglove::Encode>(log: &McapLog, root: &str, name: &str, episode: &str) -> Channel<T> {
    log.channel(&format!("{root}/{name}"), Some(episode))
}

/// Writes one episode step by step: call [`EpisodeWriter::step`] for steps 0, 1, … as the
/// command runs them (several episodes may be written from several threads). Nothing is
/// buffered: with a live server each step is on screen as soon as it is written.
#[derive(Debug)]
pub struct EpisodeWriter<'a> {
    log: &'a McapLog,
    episode: Episode,
    frame: String,
    offset_m: [f64; 3],
    rgb: [f64; 3],
    tf: Channel<FrameTransform>,
    scene: Channel<SceneUpdate>,
    scenery: Channel<SceneUpdate>,
    position: Option<Channel<Json<Position>>>,
    command: Option<Channel<Json<Command>>>,
    reward: Option<Channel<Json<Reward>>>,
    filter: Option<Channel<Json<FilterStatsMsg>>>,
    phase: Option<Channel<Json<PhaseMsg>>>,
    topic_root: String,
    start_s: f64,
    next_step: usize,
    trail_m: Vec<[f64; 3]>,
    /// Per trail point, its colour if its step gave one.
    trail_rgba: Vec<Option<[f64; 4]>>,
    return_sum: f64,
}

impl<'a> EpisodeWriter<'a> {
    /// A writer of `episode` under `prefix` (`/ant`), its frame placed at `offset_m` in
    /// `world`, labelled in colour `rgb`.
    pub fn new(
        log: &'a McapLog,
        prefix: &str,
        episode: Episode,
        offset_m: [f64; 3],
        rgb: [f64; 3],
    ) -> Result<Self> {
        ensure!(
            episode.step_dt_s.is_finite() && episode.step_dt_s > 0.0,
            "episode {}: step_dt_s must be positive, got {}",
            episode.name,
            episode.step_dt_s
        );
        if let Some(b) = episode.tracked_body {
            ensure!(
                b < episode.bodies.len(),
                "episode {}: tracked body {b} of {} bodies",
                episode.name,
                episode.bodies.len()
            );
        }
        let root = format!("{}/{}", prefix.trim_end_matches('/'), slug(&episode.name));
        let frame = root.trim_start_matches('/').to_string();
        let name = Some(episode.name.as_str());
        let topic = |t: &str| format!("{root}/{t}");
        Ok(EpisodeWriter {
            tf: log.channel("/tf", None),
            scene: log.channel(&topic("scene"), name),
            scenery: log.channel(&topic("scenery"), name),
            position: None,
            command: None,
            reward: None,
            filter: None,
            phase: None,
            log,
            episode,
            frame,
            offset_m,
            rgb,
            topic_root: root,
            start_s: 0.0,
            next_step: 0,
            trail_m: Vec::new(),
            trail_rgba: Vec::new(),
            return_sum: 0.0,
        })
    }

    /// Log step k at `start_s + k · step_dt_s` instead of `k · step_dt_s` (for episodes
    /// written one after another in one log); the messages' `step` stays k.
    pub fn starting_at(mut self, start_s: f64) -> Self {
        self.start_s = start_s;
        self
    }

    /// The topics' common prefix, `<prefix>/<slug>`.
    pub fn topic_root(&self) -> &str {
        &self.topic_root
    }

    /// The episode's frame id (the topic root without its leading `/`).
    pub fn frame_id(&self) -> &str {
        &self.frame
    }

    /// Write the next step (the first also writes the scenery).
    pub fn step(&mut self, frame: &StepFrame) -> Result<()> {
        let (log, root) = (self.log, &self.topic_root);
        let ep = &self.episode;
        let k = self.next_step;
        ensure!(
            frame.poses.len() == ep.bodies.len(),
            "episode {} step {k}: {} poses for {} bodies",
            ep.name,
            frame.poses.len(),
            ep.bodies.len()
        );
        if !frame.command.is_empty() && frame.command.len() != ep.command_names.len() {
            bail!(
                "episode {} step {k}: a command of {} values for {} names",
                ep.name,
                frame.command.len(),
                ep.command_names.len()
            );
        }
        let t = self.start_s + k as f64 * ep.step_dt_s;
        let ns = nanos(t);
        self.log.advance_to(ns);
        let channel_head = || (ep.name.clone(), k, t);
        self.tf.log_with_time(
            &FrameTransform {
                timestamp: Some(timestamp(ns)),
                parent_frame_id: "world".into(),
                child_frame_id: self.frame.clone(),
                translation: Some(vec3(self.offset_m)),
                rotation: Some(Pose::IDENTITY.orientation()),
            },
            ns,
        );
        let entity = |id: &str| SceneEntity {
            timestamp: Some(timestamp(ns)),
            frame_id: self.frame.clone(),
            id: id.to_string(),
            lifetime: None,
            frame_locked: true,
            metadata: vec![KeyValuePair {
                key: "episode".into(),
                value: ep.name.clone(),
            }],
            ..Default::default()
        };
        if k == 0 && !ep.scenery.is_empty() {
            let mut scenery = entity("scenery");
            add_parts(&mut scenery, &Pose::IDENTITY, &ep.scenery);
            self.scenery.log_with_time(
                &SceneUpdate {
                    deletions: Vec::new(),
                    entities: vec![scenery],
                },
                ns,
            );
        }
        let mut bodies = entity("bodies");
        for (body, pose) in ep.bodies.iter().zip(&frame.poses) {
            add_parts(&mut bodies, pose, &body.parts);
        }
        let tracked = ep.tracked_body.map(|b| frame.poses[b].position_m);
        let mut label = format!("{}  k={k}", ep.name);
        if let Some(r) = frame.reward {
            self.return_sum += r;
            label += &format!("  return {:.2}", self.return_sum);
        }
        if let Some(p) = &frame.phase {
            label += &format!("  {p}");
        }
        if !frame.note.is_empty() {
            label += &format!("\n{}", frame.note);
        }
        let above = tracked.unwrap_or([0.0; 3]);
        bodies.texts.push(TextPrimitive {
            pose: Some(fox_pose(&Pose::at([above[0], above[1], above[2] + 0.8]))),
            billboard: true,
            font_size: 14.0,
            scale_invariant: true,
            color: Some(color([self.rgb[0], self.rgb[1], self.rgb[2], 1.0])),
            text: label,
        });
        let mut trail = entity("trail");
        if let Some(p) = tracked {
            self.trail_m.push(p);
            self.trail_rgba.push(frame.trail_rgba);
            if self.trail_m.len() >= 2 {
                let own = [self.rgb[0], self.rgb[1], self.rgb[2], 0.8];
                let mut line = line_strip(thinned(&self.trail_m, MAX_TRAIL_POINTS), 0.02, own);
                if self.trail_rgba.iter().any(Option::is_some) {
                    line.colors = thinned_indices(self.trail_m.len(), MAX_TRAIL_POINTS)
                        .into_iter()
                        .map(|i| color(self.trail_rgba[i].unwrap_or(own)))
                        .collect();
                }
                trail.lines.push(line);
            }
            let (episode, step, time_s) = channel_head();
            self.position
                .get_or_insert_with(|| lazy(log, root, "position", &ep.name))
                .log_with_time(
                    &Json(Position {
                        episode,
                        step,
                        time_s,
                        x_m: finite(p[0]),
                        y_m: finite(p[1]),
                        z_m: finite(p[2]),
                    }),
                    ns,
                );
        }
        let mut prediction = entity("prediction");
        if frame.predicted_path_m.len() >= 2 {
            prediction.lines.push(line_strip(
                frame.predicted_path_m.iter().map(|&p| point3(p)).collect(),
                0.025,
                [1.0, 0.75, 0.0, 0.9],
            ));
        }
        self.scene.log_with_time(
            &SceneUpdate {
                deletions: Vec::new(),
                entities: vec![bodies, trail, prediction],
            },
            ns,
        );
        if !frame.command.is_empty() {
            let (episode, step, time_s) = channel_head();
            self.command
                .get_or_insert_with(|| lazy(log, root, "command", &ep.name))
                .log_with_time(
                    &Json(Command {
                        episode,
                        step,
                        time_s,
                        names: ep.command_names.clone(),
                        values: frame.command.iter().map(|&v| finite(v)).collect(),
                    }),
                    ns,
                );
        }
        if let Some(r) = frame.reward {
            let (episode, step, time_s) = channel_head();
            self.reward
                .get_or_insert_with(|| lazy(log, root, "reward", &ep.name))
                .log_with_time(
                    &Json(Reward {
                        episode,
                        step,
                        time_s,
                        reward: finite(r),
                        cumulative_reward: finite(self.return_sum),
                    }),
                    ns,
                );
        }
        if let Some(f) = frame.filter {
            let (episode, step, time_s) = channel_head();
            self.filter
                .get_or_insert_with(|| lazy(log, root, "filter", &ep.name))
                .log_with_time(
                    &Json(FilterStatsMsg {
                        episode,
                        step,
                        time_s,
                        ess: finite(f.ess),
                        ess_fraction: finite(f.ess / f.n_particles.max(1) as f64),
                        n_particles: f.n_particles,
                        log_evidence: finite(f.log_evidence),
                    }),
                    ns,
                );
        }
        if let Some(p) = &frame.phase {
            let (episode, step, time_s) = channel_head();
            self.phase
                .get_or_insert_with(|| lazy(log, root, "phase", &ep.name))
                .log_with_time(
                    &Json(PhaseMsg {
                        episode,
                        step,
                        time_s,
                        phase: p.clone(),
                    }),
                    ns,
                );
        }
        self.next_step += 1;
        Ok(())
    }
}

/// The xy box `[min_x, min_y, max_x, max_y]` that an episode's bodies and scenery span.
fn extent_xy(ep: &EpisodeFrames) -> [f64; 4] {
    let mut b = [
        f64::INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
    ];
    let mut add = |p: [f64; 3], r: f64| {
        if p[0].is_finite() && p[1].is_finite() {
            b[0] = b[0].min(p[0] - r);
            b[1] = b[1].min(p[1] - r);
            b[2] = b[2].max(p[0] + r);
            b[3] = b[3].max(p[1] + r);
        }
    };
    for part in &ep.episode.scenery {
        add(part.pose.position_m, part.shape.reach_m());
    }
    for step in &ep.steps {
        for (body, pose) in ep.episode.bodies.iter().zip(&step.poses) {
            for part in &body.parts {
                add(pose.compose(&part.pose).position_m, part.shape.reach_m());
            }
        }
    }
    if b[0] > b[2] { [0.0; 4] } else { b }
}

/// The gap between the cells of [`side_by_side`] (m).
const GAP_M: f64 = 1.0;

/// The offsets of `episodes` side by side: a grid of ⌈√n⌉ columns (rows going −y), each
/// cell the size of the largest episode's xy extent plus a gap.
pub fn side_by_side(episodes: &[EpisodeFrames]) -> Vec<[f64; 3]> {
    let extents: Vec<[f64; 4]> = episodes.iter().map(extent_xy).collect();
    let cell = |i: usize| {
        extents
            .iter()
            .map(|e| e[i + 2] - e[i])
            .fold(0.0f64, f64::max)
            + GAP_M
    };
    let (w, h) = (cell(0), cell(1));
    let cols = (episodes.len() as f64).sqrt().ceil().max(1.0) as usize;
    extents
        .iter()
        .enumerate()
        .map(|(i, e)| {
            let (c, r) = ((i % cols) as f64, (i / cols) as f64);
            // Cell (c, r)'s lower-left corner, minus the episode's own lower-left corner.
            [c * w - e[0], -r * h - e[1], 0.0]
        })
        .collect()
}

/// Write whole episodes under `prefix`, side by side ([`side_by_side`]), step by step in
/// time order (every episode's step k before any step k + 1).
pub fn write_episodes(log: &McapLog, prefix: &str, episodes: &[EpisodeFrames]) -> Result<()> {
    let offsets = side_by_side(episodes);
    let mut writers = episodes
        .iter()
        .zip(offsets)
        .enumerate()
        .map(|(i, (ep, offset))| {
            EpisodeWriter::new(log, prefix, ep.episode.clone(), offset, palette(i + 2))
        })
        .collect::<Result<Vec<_>>>()?;
    // Steps in time order; episodes of different step lengths interleave by time.
    let mut next = vec![0usize; episodes.len()];
    loop {
        let due = episodes
            .iter()
            .enumerate()
            .filter(|(i, ep)| next[*i] < ep.steps.len())
            .min_by(|(i, a), (j, b)| {
                let ta = next[*i] as f64 * a.episode.step_dt_s;
                let tb = next[*j] as f64 * b.episode.step_dt_s;
                ta.total_cmp(&tb)
            })
            .map(|(i, _)| i);
        let Some(i) = due else { break };
        writers[i].step(&episodes[i].steps[next[i]])?;
        next[i] += 1;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use prost::Message as _;
    use serde_json::Value;

    use super::*;
    use crate::mcap_log::json_schema;
    use crate::mcap_log::tests::{TestConfig, check_foxglove_readable, read_topics};

    fn close(a: [f64; 3], b: [f64; 3]) -> bool {
        (0..3).all(|i| (a[i] - b[i]).abs() < 1e-12)
    }

    #[test]
    fn poses_compose_as_rigid_transforms() {
        // A quarter turn about z takes x to y.
        let s = std::f64::consts::FRAC_1_SQRT_2;
        let turn = Pose {
            position_m: [1.0, 2.0, 3.0],
            rotation_xyzw: [0.0, 0.0, s, s],
        };
        let p = turn.compose(&Pose::at([1.0, 0.0, 0.0]));
        assert!(close(p.position_m, [1.0, 3.0, 3.0]), "{p:?}");
        // Two quarter turns are a half turn: x goes to -x.
        let half = turn.compose(&turn);
        assert!(close(
            rotate(half.rotation_xyzw, [1.0, 0.0, 0.0]),
            [-1.0, 0.0, 0.0]
        ));
        assert!(close(
            Pose::IDENTITY.compose(&turn).position_m,
            turn.position_m
        ));
    }

    #[test]
    fn trails_are_thinned_evenly_and_keep_the_last_point() {
        let pts: Vec<[f64; 3]> = (0..1000).map(|i| [i as f64, 0.0, 0.0]).collect();
        let t = thinned(&pts, MAX_TRAIL_POINTS);
        assert!(t.len() <= MAX_TRAIL_POINTS + 1, "{}", t.len());
        assert_eq!(t.first().unwrap().x, 0.0);
        assert_eq!(t.last().unwrap().x, 999.0);
        assert_eq!(thinned(&pts[..10], MAX_TRAIL_POINTS).len(), 10);
    }

    /// Every schema the episodes' logs write is one Foxglove's JSON Schema reader takes.
    #[test]
    fn schemas_are_readable_by_foxglove() {
        for (name, schema) in [
            (Position::SCHEMA_NAME, json_schema::<Position>()),
            (Command::SCHEMA_NAME, json_schema::<Command>()),
            (Reward::SCHEMA_NAME, json_schema::<Reward>()),
            (FilterStatsMsg::SCHEMA_NAME, json_schema::<FilterStatsMsg>()),
            (PhaseMsg::SCHEMA_NAME, json_schema::<PhaseMsg>()),
        ] {
            assert_eq!(schema["title"], name);
            check_foxglove_readable(&schema, name);
        }
    }

    /// A capsule body spinning about z, two episodes of different lengths: the file has
    /// the topics, one scene per step, the capsule drawn as a cylinder and two spheres at
    /// its pose, the episodes side by side without overlap, and the rewards summed.
    #[test]
    fn episodes_read_back() {
        let capsule = Shape::Capsule {
            radius_m: 0.1,
            half_length_m: 0.3,
        };
        let make = |name: &str, n: usize| {
            let steps = (0..n)
                .map(|k| {
                    let a = 0.1 * k as f64;
                    StepFrame {
                        poses: vec![Pose {
                            position_m: [k as f64 * 0.5, 0.0, 1.0],
                            rotation_xyzw: [0.0, 0.0, (a / 2.0).sin(), (a / 2.0).cos()],
                        }],
                        command: vec![k as f64, -1.0],
                        reward: Some(1.0),
                        filter: None,
                        phase: Some(if k < 2 { "approach" } else { "descent" }.into()),
                        predicted_path_m: vec![[0.0; 3], [1.0, 1.0, 1.0]],
                        trail_rgba: (k == 1).then_some([1.0, 0.0, 0.0, 1.0]),
                        note: String::new(),
                    }
                })
                .collect();
            EpisodeFrames {
                episode: Episode {
                    name: name.into(),
                    step_dt_s: 0.05,
                    bodies: vec![Body::single("rod", capsule, [0.5, 0.5, 0.5, 1.0])],
                    scenery: vec![Part {
                        shape: Shape::Box {
                            size_m: [4.0, 4.0, 0.02],
                        },
                        pose: Pose::at([0.0, 0.0, -0.01]),
                        rgba: [0.8, 0.8, 0.8, 1.0],
                    }],
                    tracked_body: Some(0),
                    command_names: vec!["a".into(), "b".into()],
                },
                steps,
            }
        };
        let episodes = [make("M+SMCD", 5), make("M+None", 3)];
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("episodes.mcap");
        let log = McapLog::create(Some(&path), &TestConfig { seed: 3 }, None).unwrap();
        write_episodes(&log, "/test", &episodes).unwrap();
        log.finish().unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let (topics, kinds) = read_topics(&bytes);
        let mut want = vec!["/tf".to_string()];
        for e in ["m_smcd", "m_none"] {
            for t in ["scene", "scenery", "position", "command", "reward", "phase"] {
                want.push(format!("/test/{e}/{t}"));
            }
        }
        want.sort();
        assert_eq!(topics.keys().cloned().collect::<Vec<_>>(), want);
        assert_eq!(kinds["/test/m_smcd/scene"][0], "foxglove.SceneUpdate");
        assert_eq!(kinds["/test/m_smcd/scene"][2], "protobuf");
        assert_eq!(kinds["/tf"][0], "foxglove.FrameTransform");
        assert_eq!(kinds["/test/m_smcd/command"][0], "smcd.Command");
        assert_eq!(topics["/tf"].len(), 8);
        assert_eq!(topics["/test/m_smcd/scene"].len(), 5);
        assert_eq!(topics["/test/m_none/scene"].len(), 3);
        assert_eq!(topics["/test/m_none/scenery"].len(), 1);
        // Log times are k · dt.
        let times: Vec<u64> = topics["/test/m_smcd/scene"].iter().map(|m| m.0).collect();
        assert_eq!(times, (0..5).map(|k| k * 50_000_000).collect::<Vec<u64>>());
        // Step 3 of M+SMCD: the capsule at its pose, its caps 0.3 m along its axis.
        let scene = SceneUpdate::decode(&topics["/test/m_smcd/scene"][3].1[..]).unwrap();
        let bodies = &scene.entities[0];
        assert_eq!(bodies.frame_id, "test/m_smcd");
        let src = episodes[0].steps[3].poses[0];
        let cyl = bodies.cylinders[0].pose.unwrap();
        let p = cyl.position.unwrap();
        assert_eq!([p.x, p.y, p.z], src.position_m);
        let q = cyl.orientation.unwrap();
        assert_eq!([q.x, q.y, q.z, q.w], src.rotation_xyzw);
        assert_eq!(bodies.cylinders[0].size.unwrap().z, 0.6);
        assert_eq!(bodies.spheres.len(), 2);
        let top = bodies.spheres[1].pose.unwrap().position.unwrap();
        assert!(close([top.x, top.y, top.z], [1.5, 0.0, 1.3]));
        // The trail has the four points so far, step 1's in its own colour; the
        // prediction is drawn.
        let trail = &scene.entities[1].lines[0];
        assert_eq!(trail.points.len(), 4);
        let reds: Vec<f64> = trail.colors.iter().map(|c| c.r).collect();
        let own = palette(2)[0];
        assert_eq!(reds, [own, 1.0, own, own]);
        assert_eq!(scene.entities[2].lines[0].points.len(), 2);
        // Frames side by side: the two episodes' extents do not overlap.
        let tf: Vec<FrameTransform> = topics["/tf"]
            .iter()
            .map(|m| FrameTransform::decode(&m.1[..]).unwrap())
            .collect();
        let x0 = tf
            .iter()
            .find(|t| t.child_frame_id == "test/m_smcd")
            .unwrap();
        let x1 = tf
            .iter()
            .find(|t| t.child_frame_id == "test/m_none")
            .unwrap();
        let (e0, e1) = (extent_xy(&episodes[0]), extent_xy(&episodes[1]));
        let (o0, o1) = (x0.translation.unwrap(), x1.translation.unwrap());
        assert!(e0[2] + o0.x <= e1[0] + o1.x || e0[3] + o0.y <= e1[1] + o1.y);
        // Channels: the return sums the rewards; the command has its names.
        let last: Value = serde_json::from_slice(&topics["/test/m_smcd/reward"][4].1).unwrap();
        assert_eq!(last["cumulative_reward"], 5.0);
        let cmd: Value = serde_json::from_slice(&topics["/test/m_smcd/command"][2].1).unwrap();
        assert_eq!(cmd["values"], serde_json::json!([2.0, -1.0]));
        assert_eq!(cmd["names"], serde_json::json!(["a", "b"]));
        let phase: Value = serde_json::from_slice(&topics["/test/m_none/phase"][2].1).unwrap();
        assert_eq!(phase["phase"], "descent");
    }

    #[test]
    fn malformed_steps_are_errors() {
        let dir = tempfile::tempdir().unwrap();
        let log = McapLog::create(
            Some(&dir.path().join("bad.mcap")),
            &TestConfig { seed: 3 },
            None,
        )
        .unwrap();
        let episode = Episode {
            name: "x".into(),
            step_dt_s: 0.05,
            bodies: vec![Body::single("b", Shape::Sphere { radius_m: 0.1 }, [1.0; 4])],
            scenery: Vec::new(),
            tracked_body: None,
            command_names: vec!["u".into()],
        };
        let mut w = EpisodeWriter::new(&log, "/t", episode.clone(), [0.0; 3], [0.0; 3]).unwrap();
        let err = w.step(&StepFrame::default()).unwrap_err();
        assert_eq!(err.to_string(), "episode x step 0: 0 poses for 1 bodies");
        let err = w
            .step(&StepFrame {
                poses: vec![Pose::IDENTITY],
                command: vec![1.0, 2.0],
                ..Default::default()
            })
            .unwrap_err();
        assert_eq!(
            err.to_string(),
            "episode x step 0: a command of 2 values for 1 names"
        );
        let bad = Episode {
            tracked_body: Some(1),
            ..episode
        };
        let err = EpisodeWriter::new(&log, "/t", bad, [0.0; 3], [0.0; 3]).unwrap_err();
        assert_eq!(err.to_string(), "episode x: tracked body 1 of 1 bodies");
    }
}
