//! `smcd run --tiny` end to end: every output exists and parses, the labels are the paper's
//! (LV+N in look-ahead only), and a second run reuses the cached models, the VRNN of LV+N
//! too (a changed configuration retrains them).

use crate::common;

use std::collections::BTreeSet;
use std::path::Path;
use std::process::Output;

use serde_json::Value;

fn run(out: &Path, extra: &[&str]) -> Output {
    let mut args = vec!["run", "--tiny", "--out", out.to_str().unwrap()];
    args.extend_from_slice(extra);
    let o = common::smcd(&args);
    assert!(
        o.status.success(),
        "smcd run failed:\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

fn labels(v: &Value) -> BTreeSet<String> {
    v["results"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["method"].as_str().unwrap().to_string())
        .collect()
}

fn set(xs: &[&str]) -> BTreeSet<String> {
    xs.iter().map(|s| s.to_string()).collect()
}

#[test]
fn run_tiny_end_to_end() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("smcd-run");
    let first = run(&out, &[]);
    let stdout = String::from_utf8(first.stdout).unwrap();
    let stderr = String::from_utf8(first.stderr).unwrap();
    assert!(stderr.contains("dt = 0.05 s"), "{stderr}");
    assert!(!stderr.contains("warning"), "{stderr}");
    assert_eq!(
        stderr.matches("training (no cached model)").count(),
        3,
        "{stderr}"
    );
    assert!(
        stderr.contains("train LV: training (no cached model)"),
        "{stderr}"
    );
    for needle in [
        "look-ahead MSE",
        "M+S",
        "R+G",
        "LV+N",
        "LV (latent var.)",
        "control: end-effector error",
        "Oracle+PF",
        "R+SMCD",
        "target speed 0.5 rad/s",
    ] {
        assert!(stdout.contains(needle), "summary lacks {needle}:\n{stdout}");
    }

    // Look-ahead results.
    let predict: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("predict.json")).unwrap()).unwrap();
    assert_eq!(
        labels(&predict),
        set(&["M+S", "M+N", "M+G", "R+S", "R+N", "R+G", "LV+N"])
    );
    // 7 methods × 2 burn-ins × 2 look-aheads, LV+N's after the six.
    let rows = predict["results"].as_array().unwrap();
    assert_eq!(rows.len(), 7 * 4);
    assert!(rows[24..].iter().all(|r| r["method"] == "LV+N"));
    for row in &rows[24..] {
        let mse = row["mse"].as_f64().unwrap();
        assert!(mse.is_finite() && mse > 0.0, "{row}");
        assert!(row["mse_std"].as_f64().unwrap().is_finite(), "{row}");
    }
    assert_eq!(predict["config"]["lv_estimate"], "posterior");
    assert_eq!(
        predict["config"]["models"]["vrnn"]["config"]["latent_dim"],
        8
    );
    for row in predict["results"].as_array().unwrap() {
        for key in ["burn_in", "lookahead", "mse", "mse_std"] {
            assert!(row[key].is_number(), "{key} in {row}");
        }
    }
    assert!(predict["config"]["filter"]["n_particles"].is_number());

    // Control results.
    let control: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("control.json")).unwrap()).unwrap();
    assert_eq!(
        labels(&control),
        set(&[
            "Oracle",
            "Oracle+PF",
            "M+None",
            "M+GD",
            "M+SMCD",
            "R+None",
            "R+GD",
            "R+SMCD"
        ])
    );
    assert_eq!(control["results"].as_array().unwrap().len(), 8 * 101);
    assert_eq!(control["config"]["dt_s"], 0.05);
    assert!(control["config"]["models"]["vrnn"].is_null());

    // The MCAP log.
    let bytes = std::fs::read(out.join("run.mcap")).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().expect("a summary");
    let topics: BTreeSet<String> = summary.channels.values().map(|c| c.topic.clone()).collect();
    assert!(
        topics.contains("/lookahead/cells")
            && topics.contains("/control/m_smcd/scene")
            && topics.contains("/tf")
    );
    assert_eq!(
        mcap::MessageStream::new(&bytes).unwrap().count() as u64,
        summary.stats.unwrap().message_count
    );

    // Plots.
    for name in ["lookahead", "control"] {
        let svg = std::fs::read_to_string(out.join(format!("{name}.svg"))).unwrap();
        assert!(
            svg.contains("<svg")
                && svg.contains("<text")
                && svg.contains("time (s)") == (name == "control")
        );
        let png = std::fs::read(out.join(format!("{name}.png"))).unwrap();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
        assert!(png.len() > 20_000, "{name}.png is only {} bytes", png.len());
    }
    let run_json: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("run.json")).unwrap()).unwrap();
    assert_eq!(run_json["models"][0]["cached"], false);
    assert_eq!(run_json["lv_model"]["cached"], false);
    // The VRNN's sidecar, like the others'.
    let lv_model = out.join("model-vrnn.safetensors");
    let sidecar: Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("model-vrnn.safetensors.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(sidecar["format"], "smcd-train-vrnn/1");
    assert_eq!(sidecar["spec"]["training"]["seq_len"], 2);
    assert_eq!(
        sidecar["summary"]["epoch_losses"].as_array().unwrap().len(),
        2
    );
    assert!(sidecar["summary"]["heldout"]["recon_mse"].is_number());
    let lv_before = std::fs::metadata(&lv_model).unwrap().modified().unwrap();

    // A second run reuses both models and leaves their files alone.
    let model = out.join("model-multitask.safetensors");
    let before = std::fs::metadata(&model).unwrap().modified().unwrap();
    let bytes_before = std::fs::read(&model).unwrap();
    let second = run(&out, &[]);
    let stderr = String::from_utf8(second.stderr).unwrap();
    assert_eq!(
        stderr.matches("reusing cached model").count(),
        3,
        "{stderr}"
    );
    assert!(
        stderr.contains("train LV: reusing cached model"),
        "{stderr}"
    );
    assert_eq!(
        std::fs::metadata(&model).unwrap().modified().unwrap(),
        before
    );
    assert_eq!(
        std::fs::metadata(&lv_model).unwrap().modified().unwrap(),
        lv_before
    );
    let run_json: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("run.json")).unwrap()).unwrap();
    assert_eq!(run_json["models"][1]["cached"], true);
    assert_eq!(run_json["lv_model"]["cached"], true);
    // Same seed, same results.
    let predict2: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("predict.json")).unwrap()).unwrap();
    assert_eq!(predict2["results"], predict["results"]);

    // Another seed is another training configuration: both models are retrained.
    let third = run(&out, &["--seed", "3"]);
    let stderr = String::from_utf8(third.stderr).unwrap();
    assert_eq!(
        stderr.matches("the training configuration changed").count(),
        3,
        "{stderr}"
    );
    assert_ne!(std::fs::read(&model).unwrap(), bytes_before);

    // `smcd plot` redraws the figures from the folder.
    let figs = dir.path().join("figs");
    let listed = common::smcd_ok(&[
        "plot",
        out.to_str().unwrap(),
        "--out",
        figs.to_str().unwrap(),
        "--format",
        "svg",
    ]);
    assert_eq!(listed.lines().count(), 2, "{listed}");
    assert!(figs.join("lookahead.svg").exists() && figs.join("control.svg").exists());
}
