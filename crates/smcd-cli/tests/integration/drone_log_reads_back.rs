//! The `drone.mcap` that `smcd drone run` writes is read back with the mcap crate's
//! readers: its channels and schemas (Foxglove's typed scene messages as protobuf, smcd's
//! own as JSON with schemars' JSON Schemas), one message per step of each logged landing
//! on every per-step channel, the phases and commands against the cached dataset's own
//! labels, the scene's drone, platform and trail, and the metadata record.

use crate::common;

use std::collections::{BTreeMap, BTreeSet};

use foxglove::messages::{FrameTransform, SceneUpdate};
use prost::Message as _;
use serde_json::Value;
use smcd_sim::drone::{COMMAND_NAMES, DroneDataset, Split, Strategy};

/// A small JSON Schema check: types of every present field, recursively, and required keys.
fn validate(schema: &Value, v: &Value, path: &str) {
    if let Some(alts) = schema["oneOf"].as_array() {
        assert!(
            alts.iter().any(|a| a["const"] == *v),
            "{path}: {v} is none of the enum's values"
        );
        return;
    }
    match schema["type"]
        .as_str()
        .unwrap_or_else(|| panic!("{path}: schema without type"))
    {
        "object" => {
            let obj = v
                .as_object()
                .unwrap_or_else(|| panic!("{path}: {v} is not an object"));
            let props = schema["properties"].as_object().expect("properties");
            for key in schema["required"].as_array().into_iter().flatten() {
                let key = key.as_str().unwrap();
                assert!(obj.contains_key(key), "{path}: missing required {key}");
            }
            for (k, x) in obj {
                let sub = props
                    .get(k)
                    .unwrap_or_else(|| panic!("{path}: {k} is not in the schema"));
                validate(sub, x, &format!("{path}.{k}"));
            }
        }
        "array" => {
            for (i, x) in v
                .as_array()
                .unwrap_or_else(|| panic!("{path}: not an array"))
                .iter()
                .enumerate()
            {
                validate(&schema["items"], x, &format!("{path}[{i}]"));
            }
        }
        "number" => assert!(v.is_number(), "{path}: {v} is not a number"),
        "integer" => assert!(v.is_u64() || v.is_i64(), "{path}: {v} is not an integer"),
        "string" => assert!(v.is_string(), "{path}: {v} is not a string"),
        "boolean" => assert!(v.is_boolean(), "{path}: {v} is not a boolean"),
        t => panic!("{path}: unknown type {t}"),
    }
}

#[test]
fn drone_log_reads_back() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("drone");
    let stdout = common::smcd_ok(&[
        "drone",
        "run",
        "--tiny",
        "--out",
        out.to_str().unwrap(),
        "--seed",
        "3",
    ]);
    assert!(stdout.contains("drone.mcap"), "files list lacks drone.mcap");
    let data = DroneDataset::load(out.join("drone-data.safetensors")).unwrap();
    let dt_s = f64::from(data.config().env.control_dt_s());

    // The landings the log should show: per strategy, its first held-out or unknown landing.
    let mut want: Vec<usize> = Vec::new();
    for s in Strategy::ALL {
        let mut candidates = data.indices(Split::KnownHeldout);
        candidates.extend(data.indices(Split::Unknown));
        if let Some(i) = candidates
            .into_iter()
            .find(|&i| data.trajectories()[i].strategy == s)
        {
            want.push(i);
        }
    }
    assert!(
        want.len() >= 2,
        "the tiny study has landings of several strategies"
    );

    let bytes = std::fs::read(out.join("drone.mcap")).unwrap();
    let summary = mcap::Summary::read(&bytes)
        .unwrap()
        .expect("a summary section");
    // Topic → (schema name, encoding of the messages).
    let mut expected: BTreeMap<String, (&str, &str)> = BTreeMap::new();
    expected.insert("/tf".into(), ("foxglove.FrameTransform", "protobuf"));
    for i in 0..want.len() {
        for (name, schema, encoding) in [
            ("scene", "foxglove.SceneUpdate", "protobuf"),
            ("scenery", "foxglove.SceneUpdate", "protobuf"),
            ("position", "smcd.Position", "json"),
            ("phase", "smcd.DronePhase", "json"),
            ("command", "smcd.DroneCommand", "json"),
        ] {
            expected.insert(format!("/drone/landing_{i}/{name}"), (schema, encoding));
        }
    }
    let mut json_schemas = BTreeMap::new();
    let mut topics = BTreeSet::new();
    for ch in summary.channels.values() {
        let schema = ch.schema.as_ref().expect("every channel has a schema");
        let (name, encoding) = expected[&ch.topic];
        assert_eq!(schema.name, name, "schema of {}", ch.topic);
        assert_eq!(ch.message_encoding, encoding, "{}", ch.topic);
        if encoding == "json" {
            assert_eq!(schema.encoding, "jsonschema", "{}", ch.topic);
            json_schemas.insert(
                ch.id,
                serde_json::from_slice::<Value>(&schema.data).unwrap(),
            );
        } else {
            assert_eq!(schema.encoding, "protobuf", "{}", ch.topic);
        }
        topics.insert(ch.topic.clone());
    }
    assert_eq!(topics, expected.keys().cloned().collect::<BTreeSet<_>>());

    // Message counts: one per step of each landing on its per-step channels, the scenery
    // once, /tf one per landing-step.
    let lens: Vec<usize> = want.iter().map(|&i| data.trajectory(i).len()).collect();
    let stats = summary.stats.as_ref().expect("statistics");
    assert_eq!(stats.metadata_count, 1);
    let landing_of = |topic: &str| -> (usize, String) {
        let parts: Vec<&str> = topic.split('/').collect();
        let i = parts[2].strip_prefix("landing_").unwrap().parse().unwrap();
        (i, parts[3].to_string())
    };
    for (id, count) in &stats.channel_message_counts {
        let topic = &summary.channels[id].topic;
        let n = if topic == "/tf" {
            lens.iter().sum::<usize>()
        } else {
            let (i, name) = landing_of(topic);
            if name == "scenery" { 1 } else { lens[i] }
        };
        assert_eq!(*count, n as u64, "messages on {topic}");
    }
    let longest = *lens.iter().max().unwrap();
    assert_eq!(
        stats.message_end_time,
        ((longest - 1) as f64 * dt_s * 1e9).round() as u64
    );

    // Every message fits its schema, and says what the dataset says at its step.
    let mut phase_changes = vec![0usize; want.len()];
    let mut last_phase: Vec<Option<String>> = vec![None; want.len()];
    let mut scenes = vec![0usize; want.len()];
    let mut commands = vec![0usize; want.len()];
    for msg in mcap::MessageStream::new(&bytes).unwrap() {
        let msg = msg.unwrap();
        let topic = msg.channel.topic.as_str();
        if topic == "/tf" {
            let tf = FrameTransform::decode(&msg.data[..]).unwrap();
            assert_eq!(tf.parent_frame_id, "world");
            assert!(tf.child_frame_id.starts_with("drone/landing_"));
            continue;
        }
        let (i, name) = landing_of(topic);
        let view = data.trajectory(want[i]);
        let info = view.info;
        let plat = info.scenario.platform;
        let at_step = |k: usize| (k as f64 * dt_s * 1e9).round() as u64;
        if let Some(schema) = json_schemas.get(&msg.channel.id) {
            let v: Value = serde_json::from_slice(&msg.data).unwrap();
            validate(schema, &v, topic);
            let k = v["step"].as_u64().unwrap() as usize;
            assert_eq!(msg.log_time, at_step(k), "{topic} step {k}");
            match name.as_str() {
                "phase" => {
                    assert_eq!(v["landing"], i);
                    assert_eq!(v["trajectory"], want[i]);
                    assert_eq!(v["operator_id"], info.operator_id);
                    assert_eq!(v["split"], info.split.name());
                    assert_eq!(v["strategy"], info.strategy.name());
                    assert_eq!(v["skill_class"], info.skill_class.name());
                    assert_eq!(v["success"], info.success);
                    assert_eq!(v["phase"], view.phase[k].name());
                    assert_eq!(v["phase_code"], view.phase[k].code());
                    let p = v["phase"].as_str().unwrap().to_string();
                    if last_phase[i].as_ref().is_some_and(|q| *q != p) {
                        phase_changes[i] += 1;
                    }
                    last_phase[i] = Some(p);
                    let z = view.pose(k).position_m[2] - plat.height_m;
                    let got = v["height_above_platform_m"].as_f64().unwrap();
                    assert!((got - f64::from(z)).abs() < 1e-6, "{got} vs {z}");
                }
                "command" => {
                    assert_eq!(k, commands[i], "commands in step order");
                    commands[i] += 1;
                    let sticks = view.command(k);
                    for (j, name) in COMMAND_NAMES.iter().enumerate() {
                        // The f32 stick, exactly (JSON's f64 text parses back within an f64 ulp).
                        assert_eq!(v[*name].as_f64().unwrap() as f32, sticks[j], "{name}");
                    }
                }
                "position" => {
                    let p = view.pose(k).position_m;
                    assert_eq!(v["z_m"].as_f64().unwrap(), f64::from(p[2]));
                }
                other => panic!("unexpected JSON topic {other}"),
            }
            continue;
        }
        let scene = SceneUpdate::decode(&msg.data[..]).unwrap();
        match name.as_str() {
            "scene" => {
                let k = scenes[i];
                scenes[i] += 1;
                assert_eq!(msg.log_time, at_step(k), "{topic} step {k}");
                let bodies = &scene.entities[0];
                assert_eq!(bodies.frame_id, format!("drone/landing_{i}"));
                assert_eq!(bodies.cubes.len(), 1, "the drone's box");
                assert_eq!(bodies.cylinders.len(), 4, "four rotors");
                // The drone's box at the dataset's pose, exactly.
                let pose = view.pose(k);
                let cube = bodies.cubes[0].pose.unwrap();
                let (p, q) = (cube.position.unwrap(), cube.orientation.unwrap());
                assert_eq!([p.x, p.y, p.z], pose.position_m.map(f64::from));
                assert_eq!([q.x, q.y, q.z, q.w], pose.orientation_xyzw.map(f64::from));
                // The label names the step's phase; the trail has every step so far.
                assert!(bodies.texts[0].text.contains(view.phase[k].name()));
                if k > 0 {
                    let trail = &scene.entities[1].lines[0];
                    // Up to 399 points every one is drawn; longer trails are thinned.
                    let n = trail.points.len();
                    if k < 399 {
                        assert_eq!(n, k + 1, "trail of step {k}");
                        // Coloured by phase: a point has the first one's colour iff it has
                        // its phase.
                        assert_eq!(trail.colors.len(), n);
                        for (j, c) in trail.colors.iter().enumerate() {
                            assert_eq!(
                                c == &trail.colors[0],
                                view.phase[j] == view.phase[0],
                                "trail colour of step {j}"
                            );
                        }
                    } else {
                        assert!(n <= 401, "trail of step {k}: {n} points");
                    }
                }
            }
            "scenery" => {
                let platform = &scene.entities[0].cubes[1];
                let size = platform.size.unwrap();
                assert!((size.z - f64::from(plat.height_m)).abs() < 1e-6);
                let c = platform.pose.unwrap().position.unwrap();
                assert_eq!([c.x, c.y], plat.centre_xy_m.map(f64::from));
            }
            other => panic!("unexpected scene topic {other}"),
        }
    }
    assert_eq!(scenes, lens);
    assert_eq!(commands, lens);
    for (i, &j) in want.iter().enumerate() {
        // The log shows the dataset's phase sequence: as many switches as it has.
        let ph = data.trajectory(j).phase;
        let switches = ph.windows(2).filter(|w| w[0] != w[1]).count();
        assert_eq!(phase_changes[i], switches, "landing {i}");
    }
    assert!(
        phase_changes.iter().any(|&c| c > 0),
        "some landing switches phase (so the trail's colours are tested)"
    );

    // The metadata record carries the study's configuration.
    let meta = mcap::read::metadata(&bytes, &summary.metadata_indexes[0]).unwrap();
    assert_eq!(meta.name, "smcd");
    assert_eq!(meta.metadata["seed"], "3");
    let config: Value = serde_json::from_str(&meta.metadata["config"]).unwrap();
    let json: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("drone.json")).unwrap()).unwrap();
    assert_eq!(config, json["config"]);
}
