//! The MCAP that `smcd control --log` writes is read back with the mcap crate's readers:
//! channels, schemas, message counts, compression, the metadata record, and every message
//! against its channel's JSON Schema.

mod common;

use std::collections::{BTreeMap, BTreeSet};

use serde_json::Value;

const STEPS: usize = 12;

const METHODS: [&str; 8] = [
    "oracle",
    "oracle_pf",
    "m_none",
    "m_gd",
    "m_smcd",
    "r_none",
    "r_gd",
    "r_smcd",
];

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
    assert_eq!(out["results"].as_array().unwrap().len(), 8 * STEPS);

    let bytes = std::fs::read(&log).unwrap();
    let summary = mcap::Summary::read(&bytes)
        .unwrap()
        .expect("a summary section");

    // Channels and schemas.
    let mut expected: BTreeMap<String, &str> = BTreeMap::new();
    expected.insert("/tf".into(), "foxglove.FrameTransform");
    for m in METHODS {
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
    let mut got: BTreeMap<String, &str> = BTreeMap::new();
    let mut schemas_by_channel = BTreeMap::new();
    for ch in summary.channels.values() {
        assert_eq!(ch.message_encoding, "json", "{}", ch.topic);
        let schema = ch.schema.as_ref().expect("every channel has a schema");
        assert_eq!(schema.encoding, "jsonschema");
        let name = expected.get(&ch.topic).copied().unwrap_or("unexpected");
        assert_eq!(schema.name, name, "schema of {}", ch.topic);
        got.insert(ch.topic.clone(), name);
        let s: Value = serde_json::from_slice(&schema.data).unwrap();
        schemas_by_channel.insert(ch.id, s);
    }
    assert_eq!(
        got.keys().collect::<BTreeSet<_>>(),
        expected.keys().collect::<BTreeSet<_>>()
    );

    // Statistics: message counts per channel.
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
    assert_eq!(
        stats.message_end_time,
        ((STEPS - 1) as f64 * 0.05 * 1e9).round() as u64
    );
    assert!(!summary.chunk_indexes.is_empty());
    assert!(
        summary
            .chunk_indexes
            .iter()
            .all(|c| c.compression == "zstd")
    );

    // Every message, streamed: JSON that fits its schema; per-topic counts; time order.
    let mut counts: BTreeMap<String, u64> = BTreeMap::new();
    let mut last_time = BTreeMap::new();
    for msg in mcap::MessageStream::new(&bytes).unwrap() {
        let msg = msg.unwrap();
        let v: Value = serde_json::from_slice(&msg.data).unwrap();
        validate(&schemas_by_channel[&msg.channel.id], &v, &msg.channel.topic);
        *counts.entry(msg.channel.topic.clone()).or_default() += 1;
        let prev = last_time.insert(msg.channel.id, msg.log_time).unwrap_or(0);
        assert!(
            msg.log_time >= prev,
            "log times rise on {}",
            msg.channel.topic
        );
        if msg.channel.topic == "/control/m_smcd/filter" {
            assert_eq!(v["mmse_mask"].as_array().unwrap().len(), 16);
            let ess = v["ess"].as_f64().unwrap();
            assert!((1.0..=24.0 + 1e-9).contains(&ess));
        }
        if msg.channel.topic == "/control/m_smcd/scene" {
            let e = &v["entities"][0];
            assert_eq!(e["frame_id"], "arm/m_smcd");
            assert!(!e["lines"].as_array().unwrap().is_empty());
            assert!(e["spheres"].as_array().unwrap().len() >= 3);
        }
    }
    for (topic, n) in &counts {
        let want = if topic == "/tf" { 8 * STEPS } else { STEPS } as u64;
        assert_eq!(*n, want, "streamed messages on {topic}");
    }

    // The metadata record: configuration, seed, version.
    assert_eq!(summary.metadata_indexes.len(), 1);
    let meta = mcap::read::metadata(&bytes, &summary.metadata_indexes[0]).unwrap();
    assert_eq!(meta.name, "smcd");
    assert_eq!(meta.metadata["version"], env!("CARGO_PKG_VERSION"));
    assert_eq!(meta.metadata["seed"], "5");
    assert_eq!(meta.metadata["dt_s"], "0.05");
    let config: Value = serde_json::from_str(&meta.metadata["config"]).unwrap();
    assert_eq!(config["experiment"]["repetitions"], 3);
    assert_eq!(config["filter"]["n_particles"], 24);
    assert_eq!(config, out["config"]);
}
