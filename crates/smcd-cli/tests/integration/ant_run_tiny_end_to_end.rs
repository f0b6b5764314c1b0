//! `smcd ant run` on a tiny configuration: ant.json holds the 18 cells with the keys the
//! issue names, the figure and ant.mcap are written (three crippled episodes, one per
//! adaptation, in 3D with the filter's statistics on SMCD's), a second run reuses the
//! data, model and tuning and gives the same numbers and the same ant.mcap, and bad flags
//! are one-line errors.

use crate::common;

use std::collections::BTreeSet;

const TINY: [&str; 16] = [
    "--transitions",
    "500",
    "--hidden",
    "16",
    "--epochs",
    "1",
    "--episodes",
    "1",
    "--steps",
    "3",
    "--horizon",
    "2",
    "--particles",
    "16",
    "--seed",
    "3",
];

fn run(dir: &std::path::Path) -> (serde_json::Value, String) {
    let mut args = vec!["ant", "run", "--out", dir.to_str().unwrap(), "--json"];
    args.extend(TINY);
    let out = common::smcd(&args);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let json = serde_json::from_slice(&out.stdout).unwrap();
    (json, String::from_utf8_lossy(&out.stderr).into_owned())
}

#[test]
fn ant_run_writes_every_output_and_reuses_its_cache() {
    let dir = tempfile::tempdir().unwrap();
    let (doc, _) = run(dir.path());
    let rows = doc["results"].as_array().unwrap();
    assert_eq!(rows.len(), 18);
    let mut cells = BTreeSet::new();
    for r in rows {
        for key in ["return_mean", "return_std", "speed_mean"] {
            assert!(r[key].as_f64().unwrap().is_finite(), "{key}: {r}");
        }
        assert_eq!(
            (r["episodes"].as_u64(), r["steps"].as_u64()),
            (Some(1), Some(3))
        );
        cells.insert((
            r["planner"].as_str().unwrap().to_string(),
            r["adapt"].as_str().unwrap().to_string(),
            r["setting"].as_str().unwrap().to_string(),
        ));
    }
    assert_eq!(cells.len(), 18);
    for p in ["cem", "mppi", "rs"] {
        for a in ["none", "smcd", "gd"] {
            for s in ["intact", "crippled"] {
                assert!(
                    cells.contains(&(p.into(), a.into(), s.into())),
                    "{p} {a} {s}"
                );
            }
        }
    }
    let config = &doc["config"];
    assert_eq!(config["experiment"]["horizon"], 2);
    assert_eq!(config["dynamics"]["hidden"], serde_json::json!([16]));
    assert_eq!(config["collect"]["episodes"], 2);
    assert!(config["tune"]["rows"].as_array().unwrap().len() > 3);
    let on_disk: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("ant.json")).unwrap())
            .unwrap();
    assert_eq!(on_disk, doc);
    for f in [
        "ant.svg",
        "ant.png",
        "data.safetensors",
        "model.safetensors",
    ] {
        assert!(
            std::fs::metadata(dir.path().join(f)).unwrap().len() > 0,
            "{f}"
        );
    }

    // ant.mcap: three episodes under /ant, SMCD's with the filter's statistics.
    let bytes = std::fs::read(dir.path().join("ant.mcap")).unwrap();
    let summary = mcap::Summary::read(&bytes)
        .unwrap()
        .expect("a summary section");
    let topics: BTreeSet<String> = summary.channels.values().map(|c| c.topic.clone()).collect();
    for method in ["cem_none", "cem_smcd", "cem_gd"] {
        assert!(
            topics
                .iter()
                .any(|t| t.starts_with(&format!("/ant/{method}/"))),
            "{method}: {topics:?}"
        );
    }
    let mut scenes = 0;
    let mut filter_msgs = 0;
    for msg in mcap::MessageStream::new(&bytes).unwrap() {
        let msg = msg.unwrap();
        let topic = &msg.channel.topic;
        if topic.ends_with("/scene") {
            scenes += 1;
        }
        if topic.contains("filter") {
            assert!(topic.starts_with("/ant/cem_smcd/"), "{topic}");
            filter_msgs += 1;
        }
    }
    assert!(
        scenes >= 3 * 3,
        "{scenes} scenes for 3 episodes × 3 steps: {topics:?}"
    );
    assert_eq!(filter_msgs, 3, "{topics:?}");

    // A second run reuses everything and reproduces the numbers and the log.
    let (again, stderr) = run(dir.path());
    let bytes_again = std::fs::read(dir.path().join("ant.mcap")).unwrap();
    assert!(
        bytes_again == bytes,
        "ant.mcap differs between two runs of the same settings"
    );
    assert!(stderr.contains("reusing"), "{stderr}");
    assert!(
        stderr.contains("data.safetensors") && stderr.contains("model.safetensors"),
        "{stderr}"
    );
    let returns = |d: &serde_json::Value| -> Vec<serde_json::Value> {
        d["results"]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| r["returns"].clone())
            .collect()
    };
    assert_eq!(returns(&again), returns(&doc));
}

#[test]
fn ant_run_fixed_settings_skip_the_tuning() {
    let dir = tempfile::tempdir().unwrap();
    let mut args = vec![
        "ant",
        "run",
        "--out",
        dir.path().to_str().unwrap(),
        "--json",
    ];
    args.extend(TINY);
    args.extend([
        "--fixed",
        "0.75,0.01,0.002",
        "--planners",
        "rs",
        "--format",
        "svg",
    ]);
    let doc: serde_json::Value = serde_json::from_str(&common::smcd_ok(&args)).unwrap();
    assert!(doc["config"]["tune"].is_null(), "{}", doc["config"]["tune"]);
    let adaptation = &doc["config"]["experiment"]["adaptation"];
    assert_eq!(adaptation["filter"]["sigma_obs"], 0.75);
    assert_eq!(adaptation["filter"]["flip_prob"], 0.01);
    assert_eq!(adaptation["gd"]["lr"].as_f64().unwrap() as f32, 0.002f32);
    assert_eq!(doc["results"].as_array().unwrap().len(), 6);
    assert!(dir.path().join("ant.svg").exists() && !dir.path().join("ant.png").exists());
}

/// Run `smcd` expecting a failure whose stderr is one line; returns it.
fn one_line_error(args: &[&str]) -> String {
    let out = common::smcd(args);
    assert!(!out.status.success(), "{args:?} succeeded");
    let err = String::from_utf8_lossy(&out.stderr).trim().to_string();
    assert_eq!(err.lines().count(), 1, "{err}");
    err
}

#[test]
fn ant_run_bad_flags_are_one_line_errors() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().to_str().unwrap();
    let err = one_line_error(&["ant", "run", "--out", out, "--planners", "cem,random"]);
    assert!(err.contains("random planner reads no model"), "{err}");
    let err = one_line_error(&["ant", "run", "--out", out, "--transitions", "100"]);
    assert!(
        err.contains("--transitions 100 is fewer than one episode of 250 steps"),
        "{err}"
    );
    let err = one_line_error(&["ant", "run", "--out", out, "--fixed", "0,0.01,1e-3"]);
    assert!(err.contains("--fixed 0,0.01,0.001: needs σ > 0"), "{err}");
    let err = one_line_error(&["ant", "run", "--out", out, "--fixed", "0.5,0.01"]);
    assert!(
        err.contains("--fixed takes three values, SIGMA,FLIP_PROB,LR; got 2"),
        "{err}"
    );
    let err = one_line_error(&["ant", "run", "--out", out, "--adapt", "magic"]);
    assert!(err.contains("magic"), "{err}");
    let err = one_line_error(&["ant", "run", "--out", out, "--cripple-cycle", "none,7"]);
    assert_eq!(
        err,
        "error: --cripple-cycle: invalid argument leg: expected none, 0-3 or front-left, front-right, back-left, back-right; got \"7\""
    );
    let err = one_line_error(&["ant", "run", "--out", out, "--test-legs", "3,3"]);
    assert_eq!(
        err,
        "error: invalid argument crippled_legs: needs one or more distinct legs, got [3, 3]"
    );
    // Nothing was collected or trained before the settings were checked.
    assert!(std::fs::read_dir(out).unwrap().next().is_none());
}
