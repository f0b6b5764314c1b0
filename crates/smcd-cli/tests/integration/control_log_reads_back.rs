//! The MCAP logs that `smcd control --log` and `smcd predict --log` write are read back with
//! the mcap crate's readers: channels, schemas and encodings, message counts, compression,
//! the metadata record, every JSON message against its channel's JSON Schema, the
//! protobuf messages decoded with the Foxglove SDK's types, and the values against the
//! run's own `--json` results.

use crate::common;

use std::collections::{BTreeMap, BTreeSet};

use foxglove::messages::{FrameTransform, SceneUpdate};
use prost::Message as _;
use serde_json::Value;

const STEPS: usize = 12;
const DT_NS: u64 = 50_000_000;

const METHODS: [(&str, &str); 8] = [
    ("oracle", "Oracle"),
    ("oracle_pf", "Oracle+PF"),
    ("m_none", "M+None"),
    ("m_gd", "M+GD"),
    ("m_smcd", "M+SMCD"),
    ("r_none", "R+None"),
    ("r_gd", "R+GD"),
    ("r_smcd", "R+SMCD"),
];

/// A small JSON Schema check: types of every present field, recursively, and required keys.
fn validate(schema: &Value, v: &Value, path: &str) {
    match schema["type"]
        .as_str()
        .unwrap_or_else(|| panic!("{path}: schema without a single type: {schema}"))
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
            let items = v
                .as_array()
                .unwrap_or_else(|| panic!("{path}: not an array"));
            if let Some(n) = schema["minItems"].as_u64() {
                assert!(items.len() as u64 >= n, "{path}: fewer than {n} items");
            }
            if let Some(n) = schema["maxItems"].as_u64() {
                assert!(items.len() as u64 <= n, "{path}: more than {n} items");
            }
            for (i, x) in items.iter().enumerate() {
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

/// Every message of a log: (topic, log time, payload), in file order; and the summary.
fn read(bytes: &[u8]) -> (Vec<(String, u64, Vec<u8>)>, mcap::Summary) {
    let summary = mcap::Summary::read(bytes)
        .unwrap()
        .expect("a summary section");
    let msgs = mcap::MessageStream::new(bytes)
        .unwrap()
        .map(|m| {
            let m = m.unwrap();
            (m.channel.topic.clone(), m.log_time, m.data.to_vec())
        })
        .collect();
    (msgs, summary)
}

/// Schemas by topic, checking encodings: smcd's own as JSON with a JSON Schema,
/// Foxglove's as protobuf. Returns the JSON Schemas of the JSON channels.
fn schemas(summary: &mcap::Summary, expected: &BTreeMap<String, &str>) -> BTreeMap<String, Value> {
    let mut got = BTreeSet::new();
    let mut json = BTreeMap::new();
    for ch in summary.channels.values() {
        let schema = ch.schema.as_ref().expect("every channel has a schema");
        let name = expected.get(&ch.topic).copied().unwrap_or("unexpected");
        assert_eq!(schema.name, name, "schema of {}", ch.topic);
        got.insert(ch.topic.clone());
        if name.starts_with("foxglove.") {
            assert_eq!(ch.message_encoding, "protobuf", "{}", ch.topic);
            assert_eq!(schema.encoding, "protobuf", "{}", ch.topic);
        } else {
            assert_eq!(ch.message_encoding, "json", "{}", ch.topic);
            assert_eq!(schema.encoding, "jsonschema", "{}", ch.topic);
            let s: Value = serde_json::from_slice(&schema.data).unwrap();
            assert_eq!(s["title"], name);
            json.insert(ch.topic.clone(), s);
        }
    }
    assert_eq!(got, expected.keys().cloned().collect::<BTreeSet<_>>());
    json
}

#[test]
fn control_log_reads_back() {
    let dir = tempfile::tempdir().unwrap();
    let m = common::tiny_model(dir.path(), "multitask");
    let r = common::tiny_model(dir.path(), "reptile");
    let log = dir.path().join("control.mcap");
    let stdout = common::smcd_ok(&[
        "control",
        "-m",
        m.to_str().unwrap(),
        "-r",
        r.to_str().unwrap(),
        "--repetitions",
        "3",
        "--steps",
        &STEPS.to_string(),
        "--particles",
        "24",
        "--seed",
        "5",
        "--log",
        log.to_str().unwrap(),
        "--json",
        "--quiet",
    ]);
    let out: Value = serde_json::from_str(&stdout).unwrap();
    let results = out["results"].as_array().unwrap();
    assert_eq!(results.len(), 8 * STEPS);
    let row = |method: &str, k: usize| {
        results
            .iter()
            .find(|r| r["method"] == method && r["step"] == k)
            .unwrap_or_else(|| panic!("no result row {method} {k}"))
    };

    let bytes = std::fs::read(&log).unwrap();
    let (msgs, summary) = read(&bytes);

    // Channels, schemas and encodings.
    let mut expected: BTreeMap<String, &str> = BTreeMap::new();
    expected.insert("/tf".into(), "foxglove.FrameTransform");
    for (m, _) in METHODS {
        for (topic, schema) in [
            ("joint_state", "smcd.ArmState"),
            ("target", "smcd.Target"),
            ("end_effector", "smcd.EndEffector"),
            ("error_stats", "smcd.ControlStats"),
            ("scene", "foxglove.SceneUpdate"),
        ] {
            expected.insert(format!("/control/{m}/{topic}"), schema);
        }
    }
    for m in ["m_smcd", "r_smcd"] {
        expected.insert(format!("/control/{m}/filter"), "smcd.FilterState");
    }
    expected.insert(
        "/control/oracle_pf/link_estimate".into(),
        "smcd.LinkEstimate",
    );
    let json_schemas = schemas(&summary, &expected);
    for ch in summary.channels.values() {
        if ch.topic.starts_with("/control/") {
            let label = METHODS
                .iter()
                .find(|(s, _)| ch.topic.split('/').nth(2) == Some(*s))
                .unwrap()
                .1;
            assert_eq!(ch.metadata["method"], label, "{}", ch.topic);
        }
    }

    // Statistics: message counts per channel, times in simulated time, zstd chunks.
    let stats = summary.stats.as_ref().expect("statistics");
    assert_eq!(stats.metadata_count, 1);
    for (id, count) in &stats.channel_message_counts {
        let topic = &summary.channels[id].topic;
        let want = if topic == "/tf" { 8 * STEPS } else { STEPS } as u64;
        assert_eq!(*count, want, "messages on {topic}");
    }
    let total: u64 = stats.channel_message_counts.values().sum();
    assert_eq!(stats.message_count, total);
    assert_eq!(stats.message_start_time, 0);
    assert_eq!(stats.message_end_time, (STEPS as u64 - 1) * DT_NS);
    assert!(!summary.chunk_indexes.is_empty());
    assert!(
        summary
            .chunk_indexes
            .iter()
            .all(|c| c.compression == "zstd")
    );

    // Every message: JSON that fits its schema, protobuf that decodes; per-topic counts;
    // log time k · dt; the values against the results and against each other.
    let mut counts: BTreeMap<String, u64> = BTreeMap::new();
    let mut last_time: BTreeMap<String, u64> = BTreeMap::new();
    let mut end_effector: BTreeMap<(String, u64), [f64; 2]> = BTreeMap::new();
    let mut target: BTreeMap<(String, u64), [f64; 2]> = BTreeMap::new();
    let mut scenes = Vec::new();
    let mut frames: BTreeMap<String, [f64; 3]> = BTreeMap::new();
    let mut stats_checked = 0;
    let xy = |v: &Value| [v["x"].as_f64().unwrap(), v["y"].as_f64().unwrap()];
    for (topic, time, data) in &msgs {
        *counts.entry(topic.clone()).or_default() += 1;
        let prev = last_time.insert(topic.clone(), *time).unwrap_or(0);
        assert!(*time >= prev, "log times rise on {topic}");
        assert_eq!(time % DT_NS, 0, "{topic}: log time {time} is not k · dt");
        if topic == "/tf" {
            let tf = FrameTransform::decode(&data[..]).unwrap();
            assert_eq!(tf.parent_frame_id, "world");
            let t = tf.translation.unwrap();
            assert_eq!(tf.timestamp.unwrap().total_nanos(), *time);
            let q = tf.rotation.unwrap();
            assert_eq!([q.x, q.y, q.z, q.w], [0.0, 0.0, 0.0, 1.0]);
            frames.insert(tf.child_frame_id.clone(), [t.x, t.y, t.z]);
            continue;
        }
        if topic.ends_with("/scene") {
            let scene = SceneUpdate::decode(&data[..]).unwrap();
            scenes.push((topic.clone(), *time, scene));
            continue;
        }
        let v: Value = serde_json::from_slice(data).unwrap();
        validate(&json_schemas[topic], &v, topic);
        let method = v["method"].as_str().unwrap().to_string();
        let k = v["step"].as_u64().unwrap();
        assert_eq!(k * DT_NS, *time, "{topic}: step and log time");
        assert_eq!(v["time_s"].as_f64().unwrap(), k as f64 * 0.05, "{topic}");
        match topic.rsplit('/').next().unwrap() {
            "error_stats" => {
                let r = row(&method, k as usize);
                assert_eq!(v["mean_error_m"], r["mean_error_m"], "{topic} {k}");
                assert_eq!(v["std_error_m"], r["std_error_m"], "{topic} {k}");
                assert_eq!(v["repetitions"], 3);
                stats_checked += 1;
            }
            "end_effector" => {
                let (x, g) = (xy(&v["true_position"]), xy(&v["target"]));
                let err = (x[0] - g[0]).hypot(x[1] - g[1]);
                assert!((v["error_m"].as_f64().unwrap() - err).abs() < 1e-12);
                end_effector.insert((method, k), x);
            }
            "target" => {
                target.insert((method, k), xy(&v["position"]));
            }
            "filter" => {
                assert_eq!(v["mmse_mask"].as_array().unwrap().len(), 16);
                let ess = v["ess"].as_f64().unwrap();
                assert!((1.0..=24.0 + 1e-9).contains(&ess));
                assert_eq!(v["n_particles"], 24);
            }
            "joint_state" => {
                let l = &v["link_lengths"];
                assert!(l["l1_m"].as_f64().unwrap() > 0.0 && l["l2_m"].as_f64().unwrap() > 0.0);
            }
            "link_estimate" => {
                assert!(v["estimate"]["l1_m"].as_f64().unwrap() > 0.0);
            }
            other => panic!("unexpected topic {other}"),
        }
    }
    assert_eq!(stats_checked, 8 * STEPS);
    for (topic, n) in &counts {
        let want = if topic == "/tf" { 8 * STEPS } else { STEPS } as u64;
        assert_eq!(*n, want, "streamed messages on {topic}");
    }
    // The 3D scene draws what the JSON channels say: the end effector and the target
    // spheres where `end_effector` and `target` put them, in the arm's own frame.
    assert_eq!(scenes.len(), 8 * STEPS);
    for (topic, time, scene) in &scenes {
        let (slug, label) = METHODS
            .iter()
            .find(|(s, _)| topic == &format!("/control/{s}/scene"))
            .unwrap();
        let k = time / DT_NS;
        let e = &scene.entities[0];
        assert_eq!(e.frame_id, format!("arm/{slug}"));
        assert_eq!(e.metadata[0].value, *label);
        assert!(!e.lines.is_empty());
        assert_eq!(e.spheres.len(), 5);
        let at = |i: usize| {
            let p = e.spheres[i].pose.unwrap().position.unwrap();
            [p.x, p.y]
        };
        // serde_json's default float parser may be one ulp off the written value; the
        // protobuf doubles are exact.
        let same = |a: [f64; 2], b: [f64; 2]| {
            (0..2).all(|i| (a[i] - b[i]).abs() <= 4.0 * f64::EPSILON * a[i].abs().max(1.0))
        };
        let (x, g) = (
            end_effector[&(label.to_string(), k)],
            target[&(label.to_string(), k)],
        );
        assert!(same(at(2), x), "{topic} {k}: {:?} vs {x:?}", at(2));
        assert!(same(at(4), g), "{topic} {k}: {:?} vs {g:?}", at(4));
    }
    // The arms side by side: distinct offsets, one frame per method.
    assert_eq!(frames.len(), 8);
    let offsets: BTreeSet<String> = frames.values().map(|o| format!("{o:?}")).collect();
    assert_eq!(offsets.len(), 8);
    assert_eq!(frames["arm/oracle"], [0.0, 0.0, 0.0]);

    // The metadata record: configuration, seed, version.
    assert_eq!(summary.metadata_indexes.len(), 1);
    let meta = mcap::read::metadata(&bytes, &summary.metadata_indexes[0]).unwrap();
    assert_eq!(meta.name, "smcd");
    assert_eq!(meta.metadata["version"], env!("CARGO_PKG_VERSION"));
    assert_eq!(meta.metadata["seed"], "5");
    assert_eq!(meta.metadata["dt_s"], "0.05");
    assert!(meta.metadata["command"].contains("control"));
    let config: Value = serde_json::from_str(&meta.metadata["config"]).unwrap();
    assert_eq!(config["experiment"]["repetitions"], 3);
    assert_eq!(config["filter"]["n_particles"], 24);
    assert_eq!(config, out["config"]);
}

#[test]
fn predict_log_reads_back() {
    let dir = tempfile::tempdir().unwrap();
    let m = common::tiny_model(dir.path(), "multitask");
    let log = dir.path().join("grid.mcap");
    let stdout = common::smcd_ok(&[
        "predict",
        "-m",
        m.to_str().unwrap(),
        "--tasks",
        "3",
        "--burn-in",
        "0,2",
        "--lookahead",
        "1,3",
        "--particles",
        "16",
        "--log",
        log.to_str().unwrap(),
        "--json",
        "--quiet",
    ]);
    let out: Value = serde_json::from_str(&stdout).unwrap();
    let results = out["results"].as_array().unwrap();
    assert_eq!(results.len(), 3 * 2 * 2);
    let bytes = std::fs::read(&log).unwrap();
    let (msgs, summary) = read(&bytes);
    let expected = BTreeMap::from([("/lookahead/cells".to_string(), "smcd.LookaheadCell")]);
    let json_schemas = schemas(&summary, &expected);
    // One message per cell, at log time 0, equal to the result rows in order.
    assert_eq!(msgs.len(), results.len());
    for ((topic, time, data), row) in msgs.iter().zip(results) {
        assert_eq!(*time, 0);
        let v: Value = serde_json::from_slice(data).unwrap();
        validate(&json_schemas[topic], &v, topic);
        assert_eq!(&v, row);
    }
    let meta = mcap::read::metadata(&bytes, &summary.metadata_indexes[0]).unwrap();
    let config: Value = serde_json::from_str(&meta.metadata["config"]).unwrap();
    assert_eq!(config, out["config"]);
    assert!(!meta.metadata.contains_key("dt_s"));
}
