//! `smcd drone run --tiny` and `smcd interpret --tiny` end to end: every file is written,
//! the JSON has the keys the issue gives, a second run reuses the cached data and models
//! (with the same results), a changed seed regenerates, and bad flags are one-line errors.

use crate::common;

use std::collections::BTreeSet;
use std::path::Path;
use std::process::Output;

use serde_json::Value;

fn run(args: &[&str]) -> (String, String) {
    let o: Output = common::smcd(args);
    let stderr = String::from_utf8(o.stderr).unwrap();
    assert!(o.status.success(), "smcd {args:?} failed:\n{stderr}");
    (String::from_utf8(o.stdout).unwrap(), stderr)
}

fn read_json(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn keys(v: &Value) -> BTreeSet<String> {
    v.as_object().unwrap().keys().cloned().collect()
}

fn has_keys(row: &Value, want: &[&str]) {
    let k = keys(row);
    for w in want {
        assert!(k.contains(*w), "row lacks {w}: {row}");
    }
}

fn finite_in(v: &Value, lo: f64, hi: f64) -> f64 {
    let x = v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"));
    assert!(
        x.is_finite() && x >= lo && x <= hi,
        "{x} not in [{lo}, {hi}]"
    );
    x
}

#[test]
fn drone_run_tiny_end_to_end_and_cached() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("drone");
    let o = out.to_str().unwrap();
    let (stdout, stderr) = run(&["drone", "run", "--tiny", "--out", o]);
    assert!(
        stderr.contains("data: generating (no cached data)"),
        "{stderr}"
    );
    assert!(
        stderr.contains("train M and R: training (no cached models)"),
        "{stderr}"
    );
    for needle in [
        "look-ahead command RMSE",
        "known operators",
        "unknown operators",
        "what the masks know",
        "per-operator fine-tuning",
        "R+G",
    ] {
        assert!(stdout.contains(needle), "summary lacks {needle}:\n{stdout}");
    }
    for f in [
        "drone.json",
        "drone-lookahead.svg",
        "drone-lookahead.png",
        "drone-interpret.svg",
        "drone-interpret.png",
        "drone-data.safetensors",
        "drone-data.safetensors.json",
        "drone-model-multitask.safetensors",
        "drone-model-reptile.safetensors",
        "drone-models.json",
        "drone.mcap",
    ] {
        let p = out.join(f);
        assert!(
            p.is_file() && std::fs::metadata(&p).unwrap().len() > 0,
            "{f} missing"
        );
    }
    let v = read_json(&out.join("drone.json"));
    for k in ["lookahead", "interpret", "config"] {
        assert!(keys(&v).contains(k), "drone.json lacks {k}");
    }
    assert_eq!(v["config"]["command"], "drone run");
    assert_eq!(v["config"]["profile"], "tiny");
    let look = v["lookahead"].as_array().unwrap();
    // 6 methods × 2 groups × 2 burn-in × 2 horizon ratios.
    assert_eq!(look.len(), 6 * 2 * 2 * 2);
    let mut methods = BTreeSet::new();
    let mut groups = BTreeSet::new();
    for r in look {
        has_keys(
            r,
            &[
                "method",
                "operators",
                "burn_in_ratio",
                "horizon_ratio",
                "rmse",
                "rmse_std",
            ],
        );
        methods.insert(r["method"].as_str().unwrap().to_string());
        groups.insert(r["operators"].as_str().unwrap().to_string());
        finite_in(&r["rmse"], 1e-9, 2.0);
        finite_in(&r["rmse_std"], 0.0, 2.0);
        finite_in(&r["burn_in_ratio"], 0.0, 1.0);
        finite_in(&r["horizon_ratio"], 0.0, 1.0);
    }
    let want: BTreeSet<String> = ["M+S", "M+N", "M+G", "R+S", "R+N", "R+G"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    assert_eq!(methods, want);
    assert_eq!(
        groups,
        ["known", "unknown"].iter().map(|s| s.to_string()).collect()
    );
    let interp = v["interpret"].as_array().unwrap();
    // 2 burn-in ratios × 2 groups × 4 labels.
    assert_eq!(interp.len(), 2 * 2 * 4);
    let mut labels = BTreeSet::new();
    for r in interp {
        has_keys(r, &["label", "accuracy", "chance", "state_baseline"]);
        labels.insert(r["label"].as_str().unwrap().to_string());
        for k in ["accuracy", "chance", "state_baseline"] {
            finite_in(&r[k], 0.0, 1.0);
        }
    }
    assert_eq!(
        labels,
        ["phase", "skill", "strategy", "success"]
            .iter()
            .map(|s| s.to_string())
            .collect()
    );

    // Second run: the cached data and models, the same numbers.
    let (_, stderr2) = run(&["drone", "run", "--tiny", "--out", o, "--quiet"]);
    assert!(stderr2.is_empty(), "--quiet printed: {stderr2}");
    let (_, stderr2) = run(&["drone", "run", "--tiny", "--out", o]);
    assert!(stderr2.contains("data: reusing cached"), "{stderr2}");
    assert!(
        stderr2.contains("train M and R: reusing cached models"),
        "{stderr2}"
    );
    let v2 = read_json(&out.join("drone.json"));
    assert_eq!(v2["lookahead"], v["lookahead"]);
    assert_eq!(v2["interpret"], v["interpret"]);
    assert_eq!(v2["training"], v["training"]);

    // Another seed is another study: regenerated and retrained; --retrain forces.
    let (_, stderr3) = run(&["drone", "run", "--tiny", "--out", o, "--seed", "1"]);
    assert!(
        stderr3.contains("data: generating (the dataset configuration changed)"),
        "{stderr3}"
    );
    assert!(
        stderr3.contains("training (the dataset configuration changed)"),
        "{stderr3}"
    );
    let v3 = read_json(&out.join("drone.json"));
    assert_ne!(v3["lookahead"], v["lookahead"]);
    let (_, stderr4) = run(&[
        "drone",
        "run",
        "--tiny",
        "--out",
        o,
        "--seed",
        "1",
        "--retrain",
    ]);
    assert!(
        stderr4.contains("data: generating (--retrain)"),
        "{stderr4}"
    );
    assert_eq!(
        read_json(&out.join("drone.json"))["lookahead"],
        v3["lookahead"]
    );

    // --json prints drone.json itself.
    let (json, _) = run(&[
        "drone", "run", "--tiny", "--out", o, "--seed", "1", "--json", "--quiet",
    ]);
    let printed: Value = serde_json::from_str(&json).unwrap();
    assert_eq!(printed["lookahead"], v3["lookahead"]);
}

#[test]
fn interpret_tiny_end_to_end_and_cached() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("interpret");
    let o = out.to_str().unwrap();
    let (stdout, stderr) = run(&["interpret", "--tiny", "--out", o]);
    assert_eq!(
        stderr.matches("training (no cached model)").count(),
        2,
        "{stderr}"
    );
    assert!(stdout.contains("top-k accuracy"), "{stdout}");
    assert!(stdout.contains("chance"), "{stdout}");
    for f in [
        "interpret.json",
        "interpret.svg",
        "interpret.png",
        "interpret-model-8.safetensors",
        "interpret-model-16.safetensors.json",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let v = read_json(&out.join("interpret.json"));
    assert!(keys(&v).contains("results") && keys(&v).contains("config"));
    assert_eq!(v["config"]["command"], "interpret");
    let rows = v["results"].as_array().unwrap();
    assert_eq!(rows.len(), 2 * 4, "2 widths × k = 1..4");
    for r in rows {
        has_keys(r, &["latent", "k", "accuracy", "chance"]);
        finite_in(&r["accuracy"], 0.0, 1.0);
        let k = r["k"].as_u64().unwrap() as f64;
        // 12 held-out arms: chance k / 11.
        assert!((finite_in(&r["chance"], 0.0, 1.0) - k / 11.0).abs() < 1e-12);
    }
    let (_, stderr2) = run(&["interpret", "--tiny", "--out", o]);
    assert_eq!(
        stderr2.matches("reusing cached model").count(),
        2,
        "{stderr2}"
    );
    assert_eq!(
        read_json(&out.join("interpret.json"))["results"],
        v["results"]
    );
}

fn one_line_error(args: &[&str], needle: &str) -> i32 {
    let out = common::smcd(args);
    assert!(!out.status.success(), "smcd {args:?} succeeded");
    let stderr = String::from_utf8(out.stderr).unwrap();
    let lines: Vec<&str> = stderr.lines().filter(|l| !l.trim().is_empty()).collect();
    assert_eq!(lines.len(), 1, "smcd {args:?} printed:\n{stderr}");
    assert!(lines[0].starts_with("error: "), "{stderr}");
    assert!(lines[0].contains(needle), "{:?} lacks {needle:?}", lines[0]);
    assert!(out.stdout.is_empty(), "results on stdout despite the error");
    out.status.code().unwrap()
}

#[test]
fn bad_flags_are_one_line_errors() {
    let dir = tempfile::tempdir().unwrap();
    let o = dir.path().join("x");
    let o = o.to_str().unwrap();
    assert_eq!(
        one_line_error(&["drone", "run", "--profile", "huge", "--out", o], "huge"),
        2
    );
    assert_eq!(
        one_line_error(
            &["drone", "run", "--tiny", "--threads", "0", "--out", o],
            "--threads"
        ),
        1
    );
    assert_eq!(
        one_line_error(&["drone", "run", "--seed", "minus", "--out", o], "minus"),
        2
    );
    let missing = dir.path().join("nope.json");
    assert_eq!(
        one_line_error(
            &[
                "drone",
                "run",
                "--config",
                missing.to_str().unwrap(),
                "--out",
                o
            ],
            "nope.json"
        ),
        1
    );
    let bad = dir.path().join("bad.json");
    std::fs::write(&bad, "{\"dataset\": 3}").unwrap();
    assert_eq!(
        one_line_error(
            &[
                "drone",
                "run",
                "--config",
                bad.to_str().unwrap(),
                "--out",
                o
            ],
            "not a drone study configuration"
        ),
        1
    );
    assert_eq!(
        one_line_error(
            &["interpret", "--tiny", "--threads", "0", "--out", o],
            "--threads"
        ),
        1
    );
    assert_eq!(
        one_line_error(&["interpret", "--profile", "nope", "--out", o], "nope"),
        2
    );
    assert!(
        !Path::new(o).exists(),
        "a failed command created its folder"
    );
}
