//! `smcd ant eval --mcap FILE` logs its episodes in 3D: the file is read back with the mcap
//! crate and the SDK's protobuf types. Its topics and schemas, one scene, command and
//! reward per step, the episodes one after another in time, the crippled leg's three
//! shapes red, and the torso's decoded pose equal to the simulator's: replaying the logged
//! commands on a fresh environment of the episode's seed gives the logged poses and rewards
//! bit for bit. Logging does not change the evaluation's numbers.

use crate::common;

use std::collections::{BTreeMap, BTreeSet};

use foxglove::messages::SceneUpdate;
use prost::Message as _;
use serde_json::Value;
use smcd_sim::ant::{AntConfig, AntEnv, CONTROL_DT_S, Leg};

const EPISODES: usize = 2;
const STEPS: usize = 12;
const SEED: u64 = 5;

#[test]
fn ant_eval_log_reads_back() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ant.mcap");
    let (episodes, steps, seed) = (EPISODES.to_string(), STEPS.to_string(), SEED.to_string());
    let args = [
        "ant",
        "eval",
        "--planner",
        "random",
        "--episodes",
        &episodes,
        "--steps",
        &steps,
        "--cripple",
        "back-left",
        "--seed",
        &seed,
        "--json",
        "-q",
    ];
    let plain: Value = serde_json::from_str(&common::smcd_ok(&args)).unwrap();
    let mut logged_args = args.to_vec();
    logged_args.extend(["--mcap", path.to_str().unwrap()]);
    let logged: Value = serde_json::from_str(&common::smcd_ok(&logged_args)).unwrap();
    assert_eq!(plain, logged, "logging changes the evaluation");

    let bytes = std::fs::read(&path).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().expect("a summary");
    let mut want: BTreeMap<String, &str> = BTreeMap::new();
    want.insert("/tf".into(), "foxglove.FrameTransform");
    for e in 0..EPISODES {
        for (name, schema) in [
            ("scene", "foxglove.SceneUpdate"),
            ("scenery", "foxglove.SceneUpdate"),
            ("position", "smcd.Position"),
            ("command", "smcd.Command"),
            ("reward", "smcd.Reward"),
        ] {
            want.insert(format!("/ant/episode_{e}/{name}"), schema);
        }
    }
    let topics: BTreeSet<String> = summary.channels.values().map(|c| c.topic.clone()).collect();
    assert_eq!(topics, want.keys().cloned().collect::<BTreeSet<_>>());
    for ch in summary.channels.values() {
        let schema = ch.schema.as_ref().expect("a schema");
        assert_eq!(schema.name, want[&ch.topic], "{}", ch.topic);
    }
    let stats = summary.stats.as_ref().unwrap();
    for (id, count) in &stats.channel_message_counts {
        let topic = &summary.channels[id].topic;
        let n = match topic.rsplit('/').next().unwrap() {
            "tf" => EPISODES * STEPS,
            "scenery" => 1,
            _ => STEPS,
        };
        assert_eq!(*count, n as u64, "messages on {topic}");
    }

    // Per episode and step: the scene, the command and the reward.
    let mut scenes: Vec<Vec<(u64, SceneUpdate)>> = vec![Vec::new(); EPISODES];
    let mut commands: Vec<Vec<Value>> = vec![Vec::new(); EPISODES];
    let mut rewards: Vec<Vec<Value>> = vec![Vec::new(); EPISODES];
    for msg in mcap::MessageStream::new(&bytes).unwrap() {
        let msg = msg.unwrap();
        let parts: Vec<&str> = msg.channel.topic.split('/').collect();
        if parts.len() < 4 {
            continue;
        }
        let e: usize = parts[2].strip_prefix("episode_").unwrap().parse().unwrap();
        match parts[3] {
            "scene" => scenes[e].push((msg.log_time, SceneUpdate::decode(&msg.data[..]).unwrap())),
            "command" => commands[e].push(serde_json::from_slice(&msg.data).unwrap()),
            "reward" => rewards[e].push(serde_json::from_slice(&msg.data).unwrap()),
            _ => {}
        }
    }
    let config = AntConfig {
        cripple: Some(Leg::BackLeft),
        ..AntConfig::default()
    };
    for e in 0..EPISODES {
        let mut env = AntEnv::new(config.clone(), SEED + e as u64).unwrap();
        env.reset();
        let mut return_sum = 0.0;
        for k in 0..STEPS {
            let (t, scene) = &scenes[e][k];
            let due = ((e * STEPS + k) as f64 * CONTROL_DT_S * 1e9).round() as u64;
            assert_eq!(
                *t, due,
                "episode {e} step {k}: episodes play one after another"
            );
            let cmd = &commands[e][k];
            assert_eq!(cmd["step"], k);
            // MJCF actuator order: leg l's hip and ankle at (2 l + 2) mod 8 and the next.
            assert_eq!(cmd["names"][6], "hip_2");
            assert_eq!(cmd["names"][1], "ankle_3");
            let u: Vec<f32> = cmd["values"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap() as f32)
                .collect();
            assert_eq!(u.len(), 8);
            for i in Leg::BackLeft.action_indices() {
                assert_eq!(u[i], 0.0, "the crippled leg's command {i}");
            }
            let step = env.step(&u).unwrap();
            return_sum += step.reward;
            assert_eq!(rewards[e][k]["reward"], step.reward);
            assert_eq!(
                rewards[e][k]["reward"].as_f64().unwrap(),
                logged["episodes"][e]["rewards"][k].as_f64().unwrap()
            );
            let geoms = env.geoms();
            let bodies = &scene.entities[0];
            assert_eq!(bodies.frame_id, format!("ant/episode_{e}"));
            // The torso sphere first, then each capsule as a cylinder and two caps.
            assert_eq!(bodies.spheres.len(), 1 + 2 * 12);
            assert_eq!(bodies.cylinders.len(), 12);
            let torso = bodies.spheres[0].pose.unwrap();
            let (p, q) = (torso.position.unwrap(), torso.orientation.unwrap());
            assert_eq!([p.x, p.y, p.z], geoms[0].position_m.map(f64::from));
            assert_eq!([q.x, q.y, q.z, q.w], geoms[0].rotation_xyzw.map(f64::from));
            // Capsule j is shape j + 1; back-left (leg 2) has shapes 7, 8, 9.
            let red: Vec<usize> = bodies
                .cylinders
                .iter()
                .enumerate()
                .filter(|(_, c)| c.color.unwrap().g < 0.2)
                .map(|(j, _)| j + 1)
                .collect();
            assert_eq!(red, [7, 8, 9], "the crippled leg's shapes are red");
            let shin = bodies.cylinders[8].pose.unwrap().position.unwrap();
            assert_eq!([shin.x, shin.y, shin.z], geoms[9].position_m.map(f64::from));
        }
        let last = &rewards[e][STEPS - 1]["cumulative_reward"];
        assert!((last.as_f64().unwrap() - return_sum).abs() < 1e-9);
    }

    // The metadata record names the command and its settings.
    let meta = mcap::read::metadata(&bytes, &summary.metadata_indexes[0]).unwrap();
    assert_eq!(meta.metadata["seed"], SEED.to_string());
    let config: Value = serde_json::from_str(&meta.metadata["config"]).unwrap();
    assert_eq!(config["command"], "ant eval");
    assert_eq!(config["eval"], logged["config"]);
}
