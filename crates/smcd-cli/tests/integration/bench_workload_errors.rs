//! `smcd bench --workload DIR` and `--plan`: bad input is one exact line on stderr; a good
//! workload runs and reports what the filter met.

use crate::common;

use std::collections::HashMap;
use std::path::Path;

use safetensors::tensor::TensorView;
use safetensors::{Dtype, serialize_to_file};
use smcd_core::{Activation, Layer, MaskSpec, MaskedMlp};

/// A 3 → 8 → 8 → 2 ReLU model with masks on both hidden layers.
fn write_model(dir: &Path) {
    let layer = |o: usize, i: usize| {
        let w = (0..o * i)
            .map(|k| ((k * 7 % 11) as f32 - 5.0) * 0.1)
            .collect();
        Layer::new(w, vec![0.05; o], o, i).unwrap()
    };
    let model = MaskedMlp::new(
        vec![layer(8, 3), layer(8, 8), layer(2, 8)],
        Activation::Relu,
        0.5,
        MaskSpec::All,
    )
    .unwrap();
    model.save(dir.join("model.safetensors")).unwrap();
}

/// Observations `x` [rows, n_in] and `y` [rows, n_out] with the exporter's metadata.
fn write_observations(dir: &Path, rows: usize, n_in: usize, n_out: usize) {
    let x: Vec<u8> = (0..rows * n_in)
        .flat_map(|k| ((k as f32 * 0.37).sin()).to_le_bytes())
        .collect();
    let y: Vec<u8> = (0..rows * n_out)
        .flat_map(|k| ((k as f32 * 0.11).cos()).to_le_bytes())
        .collect();
    let tensors = [
        (
            "x",
            TensorView::new(Dtype::F32, vec![rows, n_in], &x).unwrap(),
        ),
        (
            "y",
            TensorView::new(Dtype::F32, vec![rows, n_out], &y).unwrap(),
        ),
    ];
    let meta = HashMap::from([
        ("sigma_obs".to_string(), "0.5".to_string()),
        ("flip_prob".to_string(), "0.01".to_string()),
    ]);
    serialize_to_file(tensors, Some(meta), &dir.join("observations.safetensors")).unwrap();
}

/// Run `smcd args`, insist on failure with exactly `expected` as its one line on stderr
/// and nothing on stdout.
fn exact_error(args: &[&str], expected: &str) {
    let out = common::smcd(args);
    assert!(!out.status.success(), "smcd {args:?} succeeded");
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8(out.stderr).unwrap();
    assert_eq!(stderr, format!("error: {expected}\n"), "smcd {args:?}");
    assert!(out.stdout.is_empty(), "results on stdout despite the error");
}

#[test]
fn missing_workload_files() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().to_str().unwrap();
    exact_error(
        &["bench", "--workload", d],
        &format!(
            "{d}/model.safetensors does not exist (write the workload with smcd_peers.py --export {d})"
        ),
    );
    write_model(dir.path());
    exact_error(
        &["bench", "--workload", d],
        &format!(
            "{d}/observations.safetensors does not exist (write the workload with smcd_peers.py --export {d})"
        ),
    );
}

#[test]
fn observations_of_the_wrong_shape() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().to_str().unwrap();
    write_model(dir.path());
    write_observations(dir.path(), 10, 2, 2);
    exact_error(
        &["bench", "--workload", d, "--steps", "2"],
        &format!(
            "{d}/observations.safetensors: x is [10, 2] and y [10, 2], but the model maps 3 inputs to 2 outputs"
        ),
    );
}

#[test]
fn more_steps_than_observations() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().to_str().unwrap();
    write_model(dir.path());
    write_observations(dir.path(), 10, 3, 2);
    exact_error(
        &["bench", "--workload", d, "--steps", "8"],
        &format!(
            "--steps 8 needs 11 observations (3 warm-up steps first), but {d}/observations.safetensors has 10: at most --steps 7"
        ),
    );
}

#[test]
fn peers_cannot_run_an_exported_workload() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().to_str().unwrap();
    exact_error(
        &["bench", "--workload", d, "--peers", "jax"],
        "--peers runs the random workload; with --workload run smcd_peers.py beside smcd bench (bench/compare.sh does)",
    );
}

#[test]
fn unknown_planner() {
    exact_error(
        &["bench", "--plan", "newton"],
        "invalid argument planner: unknown planner \"newton\" (expected cem, mppi or rs)",
    );
    exact_error(
        &["bench", "--plan", "cem", "--calls", "0"],
        "--calls must be at least 1",
    );
}

#[test]
fn a_workload_runs_and_reports_what_the_filter_met() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().to_str().unwrap();
    write_model(dir.path());
    write_observations(dir.path(), 8, 3, 2);
    let out = common::smcd_ok(&[
        "bench",
        "--workload",
        d,
        "--particles",
        "64",
        "--steps",
        "5",
        "--threads",
        "2",
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["workload"], d);
    assert_eq!(v["masked"], "all");
    assert_eq!(v["widths"], serde_json::json!([3, 8, 8, 2]));
    let ess = v["ess_median"].as_f64().unwrap();
    assert!((1.0..=64.0).contains(&ess), "ESS {ess}");
    let ancestors = v["distinct_ancestors_median"].as_f64().unwrap();
    assert!((1.0..=64.0).contains(&ancestors), "ancestors {ancestors}");
    let evaluated = v["evaluated_bases_median"].as_f64().unwrap();
    assert!(
        (1.0..=64.0).contains(&evaluated),
        "bases evaluated {evaluated}"
    );
    for key in [
        "median_step_ms",
        "median_step_after_jacobian_ms",
        "median_jacobian_ms",
        "median_step_plus_jacobian_ms",
        "gemm_only_ms",
    ] {
        assert!(v[key].as_f64().unwrap() > 0.0, "{key} = {}", v[key]);
    }
    // The step's phases, each a median over the same steps.
    let phases = v["median_phase_ms"].as_object().unwrap();
    let mut names: Vec<&str> = phases.keys().map(String::as_str).collect();
    names.sort_unstable();
    assert_eq!(
        names,
        [
            "bases",
            "estimates",
            "prefix",
            "resampling",
            "transition",
            "weighting"
        ]
    );
    for (k, ms) in phases {
        let ms = ms.as_f64().unwrap();
        assert!(ms.is_finite() && ms >= 0.0, "{k} = {ms}");
    }
    assert!(phases["transition"].as_f64().unwrap() > 0.0);
}
