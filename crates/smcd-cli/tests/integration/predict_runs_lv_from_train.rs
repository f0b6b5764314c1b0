//! `smcd train --method vrnn` writes a VRNN and its sidecar, `smcd predict --lv` runs it as
//! LV+N, and `--lv-estimate` chooses what it predicts with (the same before any
//! observation, different after a burn-in).

use crate::common;

use serde_json::Value;

fn lv_rows(out: &str) -> Vec<(usize, usize, f64)> {
    let v: Value = serde_json::from_str(out).unwrap();
    v["results"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| {
            assert_eq!(r["method"], "LV+N");
            (
                r["burn_in"].as_u64().unwrap() as usize,
                r["lookahead"].as_u64().unwrap() as usize,
                r["mse"].as_f64().unwrap(),
            )
        })
        .collect()
}

#[test]
fn predict_runs_lv_from_train() {
    let dir = tempfile::tempdir().unwrap();
    let lv = dir.path().join("lv.safetensors");
    let lv_path = lv.to_str().unwrap();
    let trained = common::smcd_ok(&[
        "train",
        "--method",
        "lv",
        "--out",
        lv_path,
        "--tasks",
        "4",
        "--episodes",
        "4",
        "--epochs",
        "2",
        "--latent",
        "4",
        "--json",
        "-q",
    ]);
    let trained: Value = serde_json::from_str(&trained).unwrap();
    assert_eq!(trained["spec"]["config"]["latent_dim"], 4);
    assert_eq!(trained["spec"]["training"]["epochs"], 2);
    assert_eq!(trained["summary"]["samples"], 4 * 4 * 10);
    let sidecar: Value = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("lv.safetensors.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(sidecar["format"], "smcd-train-vrnn/1");
    assert_eq!(sidecar["spec"], trained["spec"]);

    let predict = |estimate: &str| {
        let out = common::smcd_ok(&[
            "predict",
            "--lv",
            lv_path,
            "--lv-estimate",
            estimate,
            "--tasks",
            "3",
            "--burn-in",
            "0,4",
            "--lookahead",
            "1,3",
            "--json",
            "-q",
        ]);
        let v: Value = serde_json::from_str(&out).unwrap();
        assert_eq!(v["config"]["lv_estimate"], estimate);
        assert_eq!(v["config"]["models"]["vrnn"]["path"], lv_path);
        assert!(v["config"]["models"]["multitask"].is_null());
        lv_rows(&out)
    };
    let posterior = predict("posterior");
    let recent = predict("recent:1");
    assert_eq!(posterior.len(), 4);
    for (p, r) in posterior.iter().zip(&recent) {
        assert_eq!((p.0, p.1), (r.0, r.1));
        assert!(p.2.is_finite() && p.2 > 0.0);
        if p.0 == 0 {
            // Before any observation both are the prior's mean at h_0.
            assert_eq!(p.2, r.2, "burn-in 0, look-ahead {}", p.1);
        } else {
            assert_ne!(p.2, r.2, "burn-in {}, look-ahead {}", p.0, p.1);
        }
    }
    // Beside an M model, LV+N comes after M+S, M+N, M+G.
    let m = common::tiny_model(dir.path(), "multitask");
    let out = common::smcd_ok(&[
        "predict",
        "-m",
        m.to_str().unwrap(),
        "--lv",
        lv_path,
        "--tasks",
        "2",
        "--burn-in",
        "0",
        "--lookahead",
        "1",
        "--particles",
        "16",
        "--json",
        "-q",
    ]);
    let v: Value = serde_json::from_str(&out).unwrap();
    let methods: Vec<&str> = v["results"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["method"].as_str().unwrap())
        .collect();
    assert_eq!(methods, ["M+S", "M+N", "M+G", "LV+N"]);
}
