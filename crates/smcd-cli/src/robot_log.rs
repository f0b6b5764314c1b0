//! The drone's and the quadruped's 3D logs, on [`scene_log`](crate::scene_log): what
//! `smcd drone` and `smcd ant` write to `drone.mcap` and `ant.mcap`.
//!
//! - Drone (`/drone/<landing>/…`): a few landings side by side; the drone as its collision
//!   box and four rotor discs (the front pair, `+x`, red), the platform and the ground as
//!   scenery, the trail of the drone's centre, the sticks (`throttle`, `roll`, `pitch`,
//!   `yaw`) on `command` and the phase (`approach`, `descent`) on `phase`.
//! - Quadruped (`/ant/<method>/…`): one episode per adaptation method side by side; every
//!   collision shape of the robot ([`ant_body`]: the crippled leg's in red), the ground,
//!   the torso's trail, the commands and the reward, and where the method has them the
//!   filter's ESS and log evidence and the planner's predicted torso path.
//!
//! A command fills the records ([`DroneLanding`], or [`ant_episode`] plus one
//! [`StepFrame`] per step) and calls [`write_drone_landings`] / [`write_ant_episodes`]
//! after its run, or streams with [`EpisodeWriter`] while it runs.

use anyhow::{Result, ensure};
use foxglove::Channel;
use schemars::JsonSchema;
use serde::Serialize;
use smcd_sim::ant::body::{Geom, GeomShape};
use smcd_sim::ant::{ACTION_DIM, Leg};
use smcd_sim::drone::{
    COMMAND_DIM, COMMAND_NAMES, Command, DroneDataset, EnvConfig, Flight, Phase, Platform,
    SkillClass, Split, Strategy, TrajectoryInfo, TrajectoryView,
};

use crate::mcap_log::{Json, JsonMessage, McapLog, finite, nanos};
use crate::scene_log::{
    Body, Episode, EpisodeFrames, EpisodeWriter, Part, Pose, Shape, StepFrame, palette,
    side_by_side, write_episodes,
};

/// Topic prefix of the drone's landings.
pub const DRONE_PREFIX: &str = "/drone";
/// Topic prefix of the quadruped's episodes.
pub const ANT_PREFIX: &str = "/ant";

/// Colour of the quadruped's intact parts.
pub const ANT_RGBA: [f64; 4] = [0.80, 0.62, 0.38, 1.0];
/// Colour of the crippled leg's parts.
pub const CRIPPLED_RGBA: [f64; 4] = [0.90, 0.10, 0.10, 1.0];
/// Half the side of the quadruped's square ground around the start (m).
pub const ANT_GROUND_HALF_SIDE_M: f64 = 10.0;

const GROUND_RGBA: [f64; 4] = [0.85, 0.85, 0.82, 1.0];
const PLATFORM_RGBA: [f64; 4] = [0.20, 0.45, 0.75, 1.0];
const DRONE_RGBA: [f64; 4] = [0.15, 0.15, 0.15, 1.0];
const FRONT_ROTOR_RGBA: [f64; 4] = [0.85, 0.20, 0.15, 0.8];
const BACK_ROTOR_RGBA: [f64; 4] = [0.55, 0.55, 0.55, 0.8];
/// Colours of the drone's trail by phase code (approach blue, descent orange).
const PHASE_RGBA: [[f64; 4]; 2] = [[0.12, 0.47, 0.71, 0.9], [1.0, 0.50, 0.05, 0.9]];
/// Ground beyond the landing's extent (m).
const DRONE_GROUND_MARGIN_M: f64 = 3.0;

/// A thin box whose top face is the ground plane `z = 0`.
fn ground(centre_xy_m: [f64; 2], half_side_m: [f64; 2]) -> Part {
    const THICKNESS_M: f64 = 0.02;
    Part {
        shape: Shape::Box {
            size_m: [2.0 * half_side_m[0], 2.0 * half_side_m[1], THICKNESS_M],
        },
        pose: Pose::at([centre_xy_m[0], centre_xy_m[1], -0.5 * THICKNESS_M]),
        rgba: GROUND_RGBA,
    }
}

/// What a logged landing is: the labels of its trajectory in the drone's dataset.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LandingLabels {
    /// Index of the trajectory in the dataset.
    pub trajectory: usize,
    /// The pilot's id in the operator population.
    pub operator_id: usize,
    /// The trajectory's split.
    pub split: Split,
    /// The pilot's landing strategy.
    pub strategy: Strategy,
    /// The pilot's skill class.
    pub skill_class: SkillClass,
    /// Whether the landing ended on the platform's top face.
    pub success: bool,
}

impl LandingLabels {
    /// The labels of trajectory `trajectory`, whose info is `info`.
    pub fn of(trajectory: usize, info: &TrajectoryInfo) -> Self {
        LandingLabels {
            trajectory,
            operator_id: info.operator_id,
            split: info.split,
            strategy: info.strategy,
            skill_class: info.skill_class,
            success: info.success,
        }
    }
}

/// One recorded landing, as the drone's datasets and [`smcd_sim::drone::fly`] hold it.
#[derive(Debug, Clone, Copy)]
pub struct DroneLanding<'a> {
    /// The environment it was flown in (airframe, control step).
    pub env: &'a EnvConfig,
    /// Its labels.
    pub labels: LandingLabels,
    /// The platform.
    pub platform: Platform,
    /// Drone poses, `len × 7` (`[x, y, z, qx, qy, qz, qw]` per step).
    pub poses: &'a [f32],
    /// Commands, `len × COMMAND_DIM` ([`COMMAND_NAMES`] order).
    pub commands: &'a [f32],
    /// Phase per step.
    pub phase: &'a [Phase],
}

impl<'a> DroneLanding<'a> {
    /// Trajectory `trajectory` of a dataset, `view` being `data.trajectory(trajectory)`.
    pub fn from_view(env: &'a EnvConfig, trajectory: usize, view: &TrajectoryView<'a>) -> Self {
        DroneLanding {
            env,
            labels: LandingLabels::of(trajectory, view.info),
            platform: view.info.scenario.platform,
            poses: view.poses,
            commands: view.commands,
            phase: view.phase,
        }
    }

    /// A flight of [`smcd_sim::drone::fly`] with the labels it is logged under.
    pub fn from_flight(env: &'a EnvConfig, flight: &'a Flight, labels: LandingLabels) -> Self {
        DroneLanding {
            env,
            labels,
            platform: flight.scenario.platform,
            poses: &flight.poses,
            commands: &flight.commands,
            phase: &flight.phase,
        }
    }

    /// Steps.
    pub fn len(&self) -> usize {
        self.phase.len()
    }

    /// Whether it has no step.
    pub fn is_empty(&self) -> bool {
        self.phase.is_empty()
    }

    /// The sticks at step `k`.
    fn command(&self, k: usize) -> Command {
        let mut a = [0.0f32; COMMAND_DIM];
        a.copy_from_slice(&self.commands[COMMAND_DIM * k..COMMAND_DIM * (k + 1)]);
        Command::from_array(a)
    }

    /// The drone's centre at step `k` (m).
    fn position_m(&self, k: usize) -> [f64; 3] {
        let p = &self.poses[7 * k..7 * k + 3];
        [p[0], p[1], p[2]].map(f64::from)
    }
}

/// The landings worth logging of a dataset: for each strategy in order, the first
/// non-empty landing with it among the known operators' held-out landings, else among the
/// unknown operators'; at most `max` of them (dataset indices).
pub fn pick_drone_landings(data: &DroneDataset, max: usize) -> Vec<usize> {
    let mut picked = Vec::new();
    for s in Strategy::ALL {
        let first = [Split::KnownHeldout, Split::Unknown]
            .iter()
            .flat_map(|&split| data.indices(split))
            .find(|&i| data.trajectories()[i].strategy == s && !data.trajectory(i).is_empty());
        if let Some(i) = first {
            picked.push(i);
        }
    }
    picked.truncate(max);
    picked
}

/// The phase of one step of a landing, with the landing's labels (`<root>/phase`).
#[derive(Debug, Serialize, JsonSchema)]
struct DronePhase {
    /// Index of the landing in the log (its topics are `/drone/landing_<landing>/…`).
    landing: usize,
    /// Index of the landing in the dataset.
    trajectory: usize,
    /// The pilot's id in the operator population.
    operator_id: usize,
    /// `train`, `known_heldout` or `unknown`.
    split: String,
    /// The pilot's landing strategy.
    strategy: String,
    /// `novice`, `intermediate` or `expert`.
    skill_class: String,
    /// Whether the landing ended on the platform's top face.
    success: bool,
    /// Control step k.
    step: usize,
    /// k · control_dt_s (s).
    time_s: f64,
    /// `approach` or `descent`.
    phase: String,
    /// 0 approach, 1 descent (plot it against time to see the switch).
    phase_code: u8,
    /// Height of the drone's centre above the platform's top face (m).
    height_above_platform_m: f64,
    /// Horizontal distance from the drone's centre to the platform's centre (m).
    horizontal_distance_m: f64,
}

impl JsonMessage for DronePhase {
    const SCHEMA_NAME: &'static str = "smcd.DronePhase";
}

/// The pilot's sticks at one step of a landing, each in [-1, 1] (`<root>/command`).
#[derive(Debug, Serialize, JsonSchema)]
struct DroneCommand {
    /// Index of the landing in the log.
    landing: usize,
    /// Control step k.
    step: usize,
    /// k · control_dt_s (s).
    time_s: f64,
    /// Collective thrust stick (0 = hover).
    throttle: f64,
    /// Bank-angle set-point stick (1 = the angle mode's maximum tilt).
    roll: f64,
    /// Pitch-angle set-point stick (1 = the angle mode's maximum tilt).
    pitch: f64,
    /// Yaw-rate set-point stick (1 = the angle mode's maximum yaw rate).
    yaw: f64,
}

impl JsonMessage for DroneCommand {
    const SCHEMA_NAME: &'static str = "smcd.DroneCommand";
}

/// The drone as drawn: its collision box and four rotor discs on top.
fn drone_body(env: &EnvConfig) -> Body {
    let a = &env.airframe;
    let half = a.collider_half_extents_m.map(f64::from);
    let mut parts = vec![Part {
        shape: Shape::Box {
            size_m: half.map(|h| 2.0 * h),
        },
        pose: Pose::IDENTITY,
        rgba: DRONE_RGBA,
    }];
    let rotor_radius_m = 0.4 * f64::from(a.arm_length_m);
    for p in a.rotor_positions_m() {
        parts.push(Part {
            shape: Shape::Cylinder {
                radius_m: rotor_radius_m,
                height_m: 0.01,
            },
            pose: Pose::at([f64::from(p[0]), f64::from(p[1]), half[2] + 0.01]),
            rgba: if p[0] > 0.0 {
                FRONT_ROTOR_RGBA
            } else {
                BACK_ROTOR_RGBA
            },
        });
    }
    Body {
        name: "drone".into(),
        parts,
    }
}

/// A landing as an episode named `name`: the drone, the platform and a ground spanning the
/// flight, and per step the drone's pose with a note of the labels, the phase and the
/// sticks on its label. The sticks and the phase go on the drone's own channels
/// ([`write_drone_landings`]), not in the frames.
pub fn drone_episode(name: &str, landing: &DroneLanding) -> Result<EpisodeFrames> {
    let n = landing.len();
    ensure!(n > 0, "landing {name}: no steps");
    ensure!(
        landing.poses.len() == 7 * n && landing.commands.len() == COMMAND_DIM * n,
        "landing {name}: {} phases, {} pose values (want {}), {} command values (want {})",
        n,
        landing.poses.len(),
        7 * n,
        landing.commands.len(),
        COMMAND_DIM * n
    );
    let l = &landing.labels;
    let who = format!(
        "operator {} ({}, {}), {}",
        l.operator_id,
        l.strategy.name(),
        l.skill_class.name(),
        if l.success { "lands" } else { "misses" }
    );
    let steps: Vec<StepFrame> = (0..n)
        .map(|k| {
            let p = &landing.poses[7 * k..7 * k + 7];
            let c = landing.command(k);
            StepFrame {
                poses: vec![Pose::from_f32([p[0], p[1], p[2]], [p[3], p[4], p[5], p[6]])],
                trail_rgba: Some(PHASE_RGBA[usize::from(landing.phase[k].code())]),
                note: format!(
                    "{who}\n{}  thr {:+.2} roll {:+.2} pitch {:+.2} yaw {:+.2}",
                    landing.phase[k].name(),
                    c.throttle,
                    c.roll,
                    c.pitch,
                    c.yaw
                ),
                ..Default::default()
            }
        })
        .collect();
    let pf = &landing.platform;
    let (c, h) = (
        pf.centre_xy_m.map(f64::from),
        pf.half_extents_m.map(f64::from),
    );
    let height = f64::from(pf.height_m);
    // The ground spans the flight and the platform, plus a margin.
    let mut lo = [c[0] - h[0], c[1] - h[1]];
    let mut hi = [c[0] + h[0], c[1] + h[1]];
    for s in &steps {
        let p = s.poses[0].position_m;
        for i in 0..2 {
            if p[i].is_finite() {
                lo[i] = lo[i].min(p[i]);
                hi[i] = hi[i].max(p[i]);
            }
        }
    }
    let scenery = vec![
        ground(
            [0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1])],
            [
                0.5 * (hi[0] - lo[0]) + DRONE_GROUND_MARGIN_M,
                0.5 * (hi[1] - lo[1]) + DRONE_GROUND_MARGIN_M,
            ],
        ),
        Part {
            shape: Shape::Box {
                size_m: [2.0 * h[0], 2.0 * h[1], height],
            },
            pose: Pose::at([c[0], c[1], 0.5 * height]),
            rgba: PLATFORM_RGBA,
        },
    ];
    Ok(EpisodeFrames {
        episode: Episode {
            name: name.to_string(),
            step_dt_s: f64::from(landing.env.control_dt_s()),
            bodies: vec![drone_body(landing.env)],
            scenery,
            tracked_body: Some(0),
            command_names: COMMAND_NAMES.iter().map(|s| s.to_string()).collect(),
        },
        steps,
    })
}

/// Write `landings` (named `landing 0`, `landing 1`, …) side by side under `/drone`: each
/// one's episode ([`drone_episode`]: `scene`, `scenery`, `position`, `/tf`), and per step
/// its phase with the landing's labels (`phase`, `smcd.DronePhase`) and its sticks
/// (`command`, `smcd.DroneCommand`), every landing's step k before any step k + 1.
pub fn write_drone_landings(log: &McapLog, landings: &[DroneLanding]) -> Result<()> {
    let episodes = landings
        .iter()
        .enumerate()
        .map(|(i, l)| drone_episode(&format!("landing {i}"), l))
        .collect::<Result<Vec<_>>>()?;
    let offsets = side_by_side(&episodes);
    struct Landing<'a> {
        writer: EpisodeWriter<'a>,
        phase: Channel<Json<DronePhase>>,
        command: Channel<Json<DroneCommand>>,
    }
    let mut logged = episodes
        .iter()
        .zip(offsets)
        .enumerate()
        .map(|(i, (ep, offset))| {
            let writer = EpisodeWriter::new(
                log,
                DRONE_PREFIX,
                ep.episode.clone(),
                offset,
                palette(i + 2),
            )?;
            let name = Some(ep.episode.name.as_str());
            let topic = |t: &str| format!("{}/{t}", writer.topic_root());
            Ok(Landing {
                phase: log.channel(&topic("phase"), name),
                command: log.channel(&topic("command"), name),
                writer,
            })
        })
        .collect::<Result<Vec<_>>>()?;
    let n_steps = landings.iter().map(DroneLanding::len).max().unwrap_or(0);
    for k in 0..n_steps {
        for (i, ((landing, ep), out)) in landings.iter().zip(&episodes).zip(&mut logged).enumerate()
        {
            if k >= landing.len() {
                continue;
            }
            // The episode writer's log time of step k.
            let time_s = k as f64 * ep.episode.step_dt_s;
            let ns = nanos(time_s);
            out.writer.step(&ep.steps[k])?;
            let l = &landing.labels;
            let platform = &landing.platform;
            let p = landing.position_m(k);
            let c = platform.centre_xy_m.map(f64::from);
            let phase = landing.phase[k];
            out.phase.log_with_time(
                &Json(DronePhase {
                    landing: i,
                    trajectory: l.trajectory,
                    operator_id: l.operator_id,
                    split: l.split.name().to_string(),
                    strategy: l.strategy.name().to_string(),
                    skill_class: l.skill_class.name().to_string(),
                    success: l.success,
                    step: k,
                    time_s,
                    phase: phase.name().to_string(),
                    phase_code: phase.code(),
                    height_above_platform_m: finite(p[2] - f64::from(platform.height_m)),
                    horizontal_distance_m: finite((p[0] - c[0]).hypot(p[1] - c[1])),
                }),
                ns,
            );
            let sticks = landing.command(k);
            out.command.log_with_time(
                &Json(DroneCommand {
                    landing: i,
                    step: k,
                    time_s,
                    throttle: finite(f64::from(sticks.throttle)),
                    roll: finite(f64::from(sticks.roll)),
                    pitch: finite(f64::from(sticks.pitch)),
                    yaw: finite(f64::from(sticks.yaw)),
                }),
                ns,
            );
        }
    }
    Ok(())
}

/// One collision shape of the quadruped as a body (each shape has its own world pose, as
/// `AntEnv::geoms()` gives them), red if it belongs to the crippled leg.
pub fn ant_body(name: &str, shape: Shape, crippled: bool) -> Body {
    Body::single(name, shape, if crippled { CRIPPLED_RGBA } else { ANT_RGBA })
}

/// Whether shape `i` of [`AntEnv::geoms`](smcd_sim::ant::AntEnv::geoms) belongs to `leg`:
/// after the torso sphere come each leg's aux, thigh and shin capsules, in
/// [`Leg::ALL`] order.
fn geom_of_leg(i: usize, leg: Leg) -> bool {
    i > 0 && (i - 1) / 3 == leg.index()
}

/// The quadruped as drawn: one body per collision shape of
/// [`AntEnv::geoms`](smcd_sim::ant::AntEnv::geoms) (in its order, the torso first), the
/// crippled leg's aux, thigh and shin in red.
pub fn ant_bodies(geoms: &[Geom], cripple: Option<Leg>) -> Vec<Body> {
    geoms
        .iter()
        .enumerate()
        .map(|(i, g)| {
            let shape = match g.shape {
                GeomShape::Sphere { radius_m } => Shape::Sphere {
                    radius_m: f64::from(radius_m),
                },
                GeomShape::Capsule {
                    radius_m,
                    half_length_m,
                } => Shape::Capsule {
                    radius_m: f64::from(radius_m),
                    half_length_m: f64::from(half_length_m),
                },
            };
            ant_body(
                g.name,
                shape,
                cripple.is_some_and(|leg| geom_of_leg(i, leg)),
            )
        })
        .collect()
}

/// The world poses of the shapes of [`ant_bodies`], for [`StepFrame::poses`] (exact).
pub fn ant_poses(geoms: &[Geom]) -> Vec<Pose> {
    geoms
        .iter()
        .map(|g| Pose::from_f32(g.position_m, g.rotation_xyzw))
        .collect()
}

/// Names of the quadruped's eight commands in action order: `hip_<leg>` and
/// `ankle_<leg>` by [`Leg::index`] (as its shapes are named `thigh_<leg>`, `shin_<leg>`).
pub fn ant_command_names() -> Vec<String> {
    (0..ACTION_DIM)
        .map(|i| {
            Leg::ALL
                .iter()
                .find_map(|leg| {
                    let [hip, ankle] = leg.action_indices();
                    let joint = if i == hip {
                        "hip"
                    } else if i == ankle {
                        "ankle"
                    } else {
                        return None;
                    };
                    Some(format!("{joint}_{}", leg.index()))
                })
                .unwrap_or_else(|| format!("u{i}"))
        })
        .collect()
}

/// An episode of the quadruped under adaptation method `method`: `bodies` (from
/// [`ant_body`]; the first is the torso, whose trail is drawn), the ground, and the names of
/// the commands. Each step's [`StepFrame`] then holds the shapes' poses, the commands, the
/// reward, and where the method has them the filter and the predicted torso path.
pub fn ant_episode(
    method: &str,
    step_dt_s: f64,
    bodies: Vec<Body>,
    command_names: Vec<String>,
) -> Episode {
    Episode {
        name: method.to_string(),
        step_dt_s,
        tracked_body: (!bodies.is_empty()).then_some(0),
        bodies,
        scenery: vec![ground([0.0, 0.0], [ANT_GROUND_HALF_SIDE_M; 2])],
        command_names,
    }
}

/// Write the quadruped's episodes (one per method, from [`ant_episode`]) side by side
/// under `/ant`.
pub fn write_ant_episodes(log: &McapLog, episodes: &[EpisodeFrames]) -> Result<()> {
    write_episodes(log, ANT_PREFIX, episodes)
}

/// A writer that streams one quadruped episode under `/ant` while it runs; episode `index`
/// is placed `index` ground widths along `-y`.
pub fn ant_episode_writer<'a>(
    log: &'a McapLog,
    episode: Episode,
    index: usize,
) -> Result<EpisodeWriter<'a>> {
    let offset = [
        0.0,
        -(index as f64) * (2.0 * ANT_GROUND_HALF_SIDE_M + 1.0),
        0.0,
    ];
    EpisodeWriter::new(
        log,
        ANT_PREFIX,
        episode,
        offset,
        crate::scene_log::palette(index + 2),
    )
}

#[cfg(test)]
mod tests {
    use prost::Message as _;
    use serde_json::Value;
    use smcd_sim::drone::{DatasetConfig, Split};

    use super::*;
    use crate::mcap_log::json_schema;
    use crate::mcap_log::tests::{TestConfig, check_foxglove_readable, read_topics};
    use crate::scene_log::FilterStats;
    use foxglove::messages::{FrameTransform, SceneUpdate};

    /// Two landings of the default dataset's first operator, flown by smcd-sim, written and
    /// read back: the topics and schemas, one scene, command and phase per step, a decoded
    /// drone pose equal to the simulator's, the sticks and phases equal to the flight's.
    #[test]
    fn drone_landings_read_back() {
        let config = DatasetConfig::default();
        let flights: Vec<Flight> = (0..2)
            .map(|i| config.flight(0, Split::Train, i).unwrap())
            .collect();
        let landings: Vec<DroneLanding> = flights
            .iter()
            .enumerate()
            .map(|(i, f)| {
                let labels = LandingLabels {
                    trajectory: 10 + i,
                    operator_id: 0,
                    split: Split::Train,
                    strategy: Strategy::ALL[i],
                    skill_class: SkillClass::Expert,
                    success: f.success,
                };
                DroneLanding::from_flight(&config.env, f, labels)
            })
            .collect();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("drone.mcap");
        let log = McapLog::create(Some(&path), &TestConfig { seed: 0 }, None).unwrap();
        write_drone_landings(&log, &landings).unwrap();
        log.finish().unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let (topics, kinds) = read_topics(&bytes);
        let mut want = vec!["/tf".to_string()];
        for e in ["landing_0", "landing_1"] {
            for t in ["scene", "scenery", "position", "command", "phase"] {
                want.push(format!("/drone/{e}/{t}"));
            }
        }
        want.sort();
        assert_eq!(topics.keys().cloned().collect::<Vec<_>>(), want);
        assert_eq!(
            kinds["/drone/landing_0/scene"],
            ["foxglove.SceneUpdate", "protobuf", "protobuf"].map(String::from)
        );
        assert_eq!(kinds["/drone/landing_1/phase"][0], "smcd.DronePhase");
        assert_eq!(kinds["/drone/landing_1/command"][0], "smcd.DroneCommand");
        let n: Vec<usize> = flights.iter().map(Flight::len).collect();
        assert!(n.iter().all(|&n| n > 20), "{n:?}");
        assert_eq!(topics["/tf"].len(), n[0] + n[1]);
        for (i, f) in flights.iter().enumerate() {
            let root = format!("/drone/landing_{i}");
            assert_eq!(topics[&format!("{root}/scene")].len(), n[i]);
            assert_eq!(topics[&format!("{root}/command")].len(), n[i]);
            assert_eq!(topics[&format!("{root}/scenery")].len(), 1);
            // The last step's drone box and the sticks and phase of a middle step.
            let k = n[i] - 1;
            let (t, data) = &topics[&format!("{root}/scene")][k];
            // The simulator's own control step (0.005 s · 10 in f32: 0.049999997 s).
            let dt_s = f64::from(config.env.control_dt_s());
            assert_eq!(*t, (k as f64 * dt_s * 1e9).round() as u64);
            let scene = SceneUpdate::decode(&data[..]).unwrap();
            let cube = scene.entities[0].cubes[0].pose.unwrap();
            let (p, q) = (cube.position.unwrap(), cube.orientation.unwrap());
            let src = f.pose(k);
            assert_eq!([p.x, p.y, p.z], src.position_m.map(f64::from));
            assert_eq!([q.x, q.y, q.z, q.w], src.orientation_xyzw.map(f64::from));
            assert_eq!(scene.entities[0].cylinders.len(), 4, "rotor discs");
            let m = n[i] / 2;
            let cmd: Value =
                serde_json::from_slice(&topics[&format!("{root}/command")][m].1).unwrap();
            for (name, &want) in COMMAND_NAMES.iter().zip(f.command(m)) {
                assert_eq!(cmd[*name], f64::from(want), "{name}");
            }
            assert_eq!(cmd["landing"], i);
            assert_eq!(cmd["step"], m);
            let phase: Value =
                serde_json::from_slice(&topics[&format!("{root}/phase")][m].1).unwrap();
            assert_eq!(phase["phase"], f.phase[m].name());
            assert_eq!(phase["phase_code"], f.phase[m].code());
            assert_eq!(phase["trajectory"], 10 + i);
            assert_eq!(phase["strategy"], Strategy::ALL[i].name());
            assert_eq!(phase["success"], f.success);
            let z = f64::from(f.pose(m).position_m[2]) - f64::from(f.scenario.platform.height_m);
            assert_eq!(phase["height_above_platform_m"], z);
            // The platform stands where the scenario put it.
            let scenery =
                SceneUpdate::decode(&topics[&format!("{root}/scenery")][0].1[..]).unwrap();
            let platform = scenery.entities[0].cubes[1].pose.unwrap().position.unwrap();
            let c = f.scenario.platform.centre_xy_m;
            assert_eq!([platform.x, platform.y], c.map(f64::from));
        }
        let tf = FrameTransform::decode(&topics["/tf"][0].1[..]).unwrap();
        assert_eq!(tf.parent_frame_id, "world");
    }

    /// The drone's own messages have schemas Foxglove's JSON Schema reader takes, and the
    /// sticks' fields are the simulator's command names in order.
    #[test]
    fn drone_schemas_are_readable_by_foxglove() {
        for (name, schema) in [
            (DronePhase::SCHEMA_NAME, json_schema::<DronePhase>()),
            (DroneCommand::SCHEMA_NAME, json_schema::<DroneCommand>()),
        ] {
            assert_eq!(schema["title"], name);
            check_foxglove_readable(&schema, name);
        }
        let fields: Vec<String> = json_schema::<DroneCommand>()["properties"]
            .as_object()
            .unwrap()
            .keys()
            .cloned()
            .collect();
        for name in COMMAND_NAMES {
            assert!(fields.iter().any(|f| f == name), "{name} in {fields:?}");
        }
    }

    #[test]
    fn a_landing_of_mismatched_lengths_is_an_error() {
        let env = EnvConfig::default();
        let poses = [0.0f32; 7];
        let landing = DroneLanding {
            env: &env,
            labels: LandingLabels {
                trajectory: 0,
                operator_id: 0,
                split: Split::Train,
                strategy: Strategy::ALL[0],
                skill_class: SkillClass::Novice,
                success: false,
            },
            platform: Platform::from_array([5.0, 0.0, 0.5, 0.5, 0.5]),
            poses: &poses,
            commands: &[0.0; 3],
            phase: &[Phase::Approach],
        };
        let err = drone_episode("landing 0", &landing).unwrap_err();
        assert_eq!(
            err.to_string(),
            "landing landing 0: 1 phases, 7 pose values (want 7), 3 command values (want 4)"
        );
    }

    /// A quadruped-shaped episode (a sphere torso and capsule limbs, one leg crippled)
    /// written side by side for two methods: the crippled leg's shapes are red, the
    /// filter and the predicted path are logged where given, poses read back exactly.
    #[test]
    fn ant_episodes_read_back() {
        let shapes: Vec<(String, Shape, bool)> =
            std::iter::once(("torso".to_string(), Shape::Sphere { radius_m: 0.25 }, false))
                .chain((0..12).map(|i| {
                    (
                        format!("limb_{i}"),
                        Shape::Capsule {
                            radius_m: 0.08,
                            half_length_m: 0.2,
                        },
                        i / 3 == 2,
                    )
                }))
                .collect();
        let bodies: Vec<Body> = shapes.iter().map(|(n, s, c)| ant_body(n, *s, *c)).collect();
        let names: Vec<String> = (0..8).map(|i| format!("u{i}")).collect();
        let steps = |filtered: bool| -> Vec<StepFrame> {
            (0..6)
                .map(|k| StepFrame {
                    poses: (0..13)
                        .map(|b| {
                            Pose::from_f32(
                                [0.1 * k as f32, 0.3 * b as f32, 0.55],
                                [0.0, 0.0, 0.0, 1.0],
                            )
                        })
                        .collect(),
                    command: vec![0.5; 8],
                    reward: Some(0.05 + 0.01 * k as f64),
                    filter: filtered.then_some(FilterStats {
                        ess: 10.0,
                        n_particles: 20,
                        log_evidence: -(k as f64),
                    }),
                    phase: None,
                    predicted_path_m: if filtered {
                        vec![[0.0, 0.0, 0.5], [0.5, 0.0, 0.5], [1.0, 0.0, 0.5]]
                    } else {
                        Vec::new()
                    },
                    trail_rgba: None,
                    note: String::new(),
                })
                .collect()
        };
        let episodes = [
            EpisodeFrames {
                episode: ant_episode("M+SMCD", 0.05, bodies.clone(), names.clone()),
                steps: steps(true),
            },
            EpisodeFrames {
                episode: ant_episode("M+None", 0.05, bodies, names),
                steps: steps(false),
            },
        ];
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("ant.mcap");
        let log = McapLog::create(Some(&path), &TestConfig { seed: 0 }, None).unwrap();
        write_ant_episodes(&log, &episodes).unwrap();
        log.finish().unwrap();
        let (topics, _) = read_topics(&std::fs::read(&path).unwrap());
        assert!(topics.contains_key("/ant/m_smcd/filter"));
        assert!(!topics.contains_key("/ant/m_none/filter"));
        assert_eq!(topics["/ant/m_smcd/reward"].len(), 6);
        let filter: Value = serde_json::from_slice(&topics["/ant/m_smcd/filter"][4].1).unwrap();
        assert_eq!(filter["ess_fraction"], 0.5);
        assert_eq!(filter["log_evidence"], -4.0);
        for (topic, predicted) in [("/ant/m_smcd/scene", 3), ("/ant/m_none/scene", 0)] {
            let scene = SceneUpdate::decode(&topics[topic][5].1[..]).unwrap();
            let bodies = &scene.entities[0];
            // Torso sphere + 12 capsules of a cylinder and two spheres each.
            assert_eq!(bodies.spheres.len(), 1 + 24);
            assert_eq!(bodies.cylinders.len(), 12);
            let red = bodies
                .cylinders
                .iter()
                .filter(|c| c.color.unwrap().r == CRIPPLED_RGBA[0])
                .count();
            assert_eq!(red, 3, "the crippled leg's three limbs");
            let torso = bodies.spheres[0].pose.unwrap().position.unwrap();
            assert_eq!(
                [torso.x, torso.y, torso.z],
                episodes[0].steps[5].poses[0].position_m
            );
            let pred = scene.entities[2]
                .lines
                .first()
                .map_or(0, |l| l.points.len());
            assert_eq!(pred, predicted, "{topic}");
        }
    }
}
