//! `smcd sweep` writes one row a cell to DIR/sweep.jsonl, the heat-maps and the JSON on
//! stdout; a run stopped mid-way (rows cut in the middle of a line) resumes to the same
//! rows; a finished sweep run again runs nothing.

use crate::common;

use serde_json::Value;

fn sweep(out: &str, extra: &[&str]) -> Value {
    let mut args = vec![
        "sweep",
        "train",
        "--latent",
        "8,16",
        "--dropout",
        "0.1,0.5",
        "--tasks",
        "4",
        "--episodes",
        "4",
        "--epochs",
        "1",
        "--quiet",
        "--json",
        "--out",
        out,
    ];
    args.extend_from_slice(extra);
    serde_json::from_str(&common::smcd_ok(&args)).unwrap()
}

/// The rows less their wall times.
fn results(v: &Value) -> Vec<Value> {
    v["rows"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| {
            let mut r = r.clone();
            r.as_object_mut().unwrap().remove("wall_s").unwrap();
            r
        })
        .collect()
}

#[test]
fn rows_heatmaps_and_resume() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("s");
    let o = out.to_str().unwrap();
    let first = sweep(o, &["--threads", "2"]);
    let rows = results(&first);
    assert_eq!(rows.len(), 4);
    assert_eq!(first["spec"]["protocol"], "train");
    for r in &rows {
        let mse = r["metrics"]["heldout_mse"].as_f64().unwrap();
        assert!(mse.is_finite() && mse > 0.0, "{r}");
        assert_eq!(r["params"]["tasks"], 4);
    }
    let text = std::fs::read_to_string(out.join("sweep.jsonl")).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), 4);
    for stem in ["heatmap-heldout_mse.svg", "heatmap-heldout_mse.png"] {
        let len = std::fs::metadata(out.join(stem)).unwrap().len();
        assert!(len > 1000, "{stem}: {len} bytes");
    }
    let svg = std::fs::read_to_string(out.join("heatmap-heldout_mse.svg")).unwrap();
    assert!(
        svg.contains("dropout × latent"),
        "the pair's panel is drawn"
    );

    // Stopped after two rows, half-way through the third; resumed on one thread.
    let mut partial: String = lines[..2].iter().map(|l| format!("{l}\n")).collect();
    partial.push_str(&lines[2][..lines[2].len() / 2]);
    std::fs::write(out.join("sweep.jsonl"), partial).unwrap();
    let resumed = sweep(o, &["--threads", "1"]);
    assert_eq!(results(&resumed), rows);
    let text = std::fs::read_to_string(out.join("sweep.jsonl")).unwrap();
    assert_eq!(text.lines().count(), 4, "each cell once:\n{text}");

    // Nothing left to do: the same rows, with the wall times written the first time.
    let again = sweep(o, &[]);
    assert_eq!(again["rows"], resumed["rows"]);
}
