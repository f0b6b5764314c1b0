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
use smcd_sim::drone::{
    COMMAND_DIM, COMMAND_NAMES, EnvConfig, Flight, Phase, Platform, TrajectoryView,
};

use crate::mcap_log::McapLog;
use crate::scene_log::{
    Body, Episode, EpisodeFrames, EpisodeWriter, Part, Pose, Shape, StepFrame, write_episodes,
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

/// One recorded landing, as the drone's datasets and [`smcd_sim::drone::fly`] hold it.
#[derive(Debug, Clone, Copy)]
pub struct DroneLanding<'a> {
    /// The environment it was flown in (airframe, control step).
    pub env: &'a EnvConfig,
    /// The platform.
    pub platform: Platform,
    /// Drone poses, `len × 7` (`[x, y, z, qx, qy, qz, qw]` per step).
    pub poses: &'a [f32],
    /// Commands, `len × COMMAND_DIM`.
    pub commands: &'a [f32],
    /// Phase per step.
    pub phase: &'a [Phase],
}

impl<'a> DroneLanding<'a> {
    /// A trajectory of a dataset.
    pub fn from_view(env: &'a EnvConfig, view: &TrajectoryView<'a>) -> Self {
        DroneLanding {
            env,
            platform: view.info.scenario.platform,
            poses: view.poses,
            commands: view.commands,
            phase: view.phase,
        }
    }

    /// A flight of [`smcd_sim::drone::fly`].
    pub fn from_flight(env: &'a EnvConfig, flight: &'a Flight) -> Self {
        DroneLanding {
            env,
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
/// flight, the sticks and the phase per step.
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
    let steps: Vec<StepFrame> = (0..n)
        .map(|k| {
            let p = &landing.poses[7 * k..7 * k + 7];
            StepFrame {
                poses: vec![Pose::from_f32([p[0], p[1], p[2]], [p[3], p[4], p[5], p[6]])],
                command: landing.commands[COMMAND_DIM * k..COMMAND_DIM * (k + 1)]
                    .iter()
                    .map(|&c| f64::from(c))
                    .collect(),
                phase: Some(landing.phase[k].name().to_string()),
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

/// Write `landings` (named `landing 0`, `landing 1`, …) side by side under `/drone`.
pub fn write_drone_landings(log: &McapLog, landings: &[DroneLanding]) -> Result<()> {
    let episodes = landings
        .iter()
        .enumerate()
        .map(|(i, l)| drone_episode(&format!("landing {i}"), l))
        .collect::<Result<Vec<_>>>()?;
    write_episodes(log, DRONE_PREFIX, &episodes)
}

/// One collision shape of the quadruped as a body (each shape has its own world pose, as
/// `AntEnv::geoms()` gives them), red if it belongs to the crippled leg.
pub fn ant_body(name: &str, shape: Shape, crippled: bool) -> Body {
    Body::single(name, shape, if crippled { CRIPPLED_RGBA } else { ANT_RGBA })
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
    use crate::mcap_log::tests::{TestConfig, read_topics};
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
            .map(|f| DroneLanding::from_flight(&config.env, f))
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
        assert_eq!(kinds["/drone/landing_1/phase"][0], "smcd.Phase");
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
            let want: Vec<f64> = f.command(m).iter().map(|&c| f64::from(c)).collect();
            assert_eq!(cmd["values"], serde_json::json!(want));
            assert_eq!(cmd["names"][0], "throttle");
            let phase: Value =
                serde_json::from_slice(&topics[&format!("{root}/phase")][m].1).unwrap();
            assert_eq!(phase["phase"], f.phase[m].name());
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

    #[test]
    fn a_landing_of_mismatched_lengths_is_an_error() {
        let env = EnvConfig::default();
        let poses = [0.0f32; 7];
        let landing = DroneLanding {
            env: &env,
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
