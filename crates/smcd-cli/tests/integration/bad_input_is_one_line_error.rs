//! Bad input gives one clear line on stderr and a non-zero exit code.

use crate::common;

fn one_line_error(args: &[&str], needle: &str) -> i32 {
    let out = common::smcd(args);
    assert!(!out.status.success(), "smcd {args:?} succeeded");
    let stderr = String::from_utf8(out.stderr).unwrap();
    let lines: Vec<&str> = stderr.lines().filter(|l| !l.trim().is_empty()).collect();
    assert_eq!(
        lines.len(),
        1,
        "smcd {args:?} printed {} lines:\n{stderr}",
        lines.len()
    );
    assert!(lines[0].starts_with("error: "), "{stderr}");
    assert!(lines[0].contains(needle), "{:?} lacks {needle:?}", lines[0]);
    assert!(out.stdout.is_empty(), "results on stdout despite the error");
    out.status.code().unwrap()
}

#[test]
fn unknown_training_method() {
    let code = one_line_error(
        &["train", "--method", "bogus", "--out", "x.safetensors"],
        "bogus",
    );
    assert_eq!(code, 2);
}

#[test]
fn unknown_latent_estimate() {
    let commands: [&[&str]; 2] = [&["predict", "--lv", "lv.safetensors"], &["run"]];
    for (command, bad) in commands
        .iter()
        .flat_map(|c| ["bogus", "recent:0", "recent"].map(|bad| (c, bad)))
    {
        let args: Vec<&str> = command
            .iter()
            .copied()
            .chain(["--lv-estimate", bad])
            .collect();
        let out = common::smcd(&args);
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        assert_eq!(
            String::from_utf8(out.stderr).unwrap(),
            format!(
                "error: invalid value '{bad}' for '--lv-estimate <LV_ESTIMATE>': invalid argument latent_estimate: expected \"posterior\", \"prior\" or \"recent:N\" (N >= 1 observations), got \"{bad}\"\n"
            )
        );
        assert!(out.stdout.is_empty());
    }
}

#[test]
fn unknown_training_method_lists_the_vrnn() {
    one_line_error(
        &["train", "--method", "vae", "--out", "x.safetensors"],
        "expected one of \"multitask\", \"reptile\", \"vrnn\" (or \"lv\"), got \"vae\"",
    );
}

#[test]
fn missing_model_file() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("nope.safetensors");
    let code = one_line_error(
        &["predict", "--multitask", missing.to_str().unwrap()],
        "does not exist",
    );
    assert_eq!(code, 1);
}

#[test]
fn missing_or_wrong_lv_model_file() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("nope.safetensors");
    let code = one_line_error(
        &["predict", "--lv", missing.to_str().unwrap()],
        "does not exist",
    );
    assert_eq!(code, 1);
    // A dropout MLP is not a VRNN.
    let m = common::tiny_model(dir.path(), "multitask");
    one_line_error(
        &["predict", "--lv", m.to_str().unwrap()],
        &format!("loading VRNN {}", m.display()),
    );
}

#[test]
fn corrupt_model_file() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.safetensors");
    std::fs::write(&bad, b"not a safetensors file").unwrap();
    let code = one_line_error(
        &[
            "control",
            "--reptile",
            bad.to_str().unwrap(),
            "--repetitions",
            "1",
        ],
        "bad.safetensors",
    );
    assert_eq!(code, 1);
}

#[test]
fn no_model_given() {
    one_line_error(&["control"], "--multitask");
}

#[test]
fn bad_numbers() {
    let dir = tempfile::tempdir().unwrap();
    let m = common::tiny_model(dir.path(), "multitask");
    one_line_error(
        &["predict", "-m", m.to_str().unwrap(), "--lookahead", "0"],
        "lookahead",
    );
    one_line_error(
        &["control", "-m", m.to_str().unwrap(), "--flip-prob", "2"],
        "flip_prob",
    );
    one_line_error(
        &["predict", "-m", m.to_str().unwrap(), "--particles", "x"],
        "--particles",
    );
}

#[test]
fn plot_of_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let junk = dir.path().join("junk.json");
    std::fs::write(&junk, "{\"results\": []}").unwrap();
    one_line_error(&["plot", junk.to_str().unwrap()], "no results");
    one_line_error(
        &["plot", dir.path().join("absent").to_str().unwrap()],
        "does not exist",
    );
}

/// A build without the `live` feature refuses `--live` before any work, saying how to get it.
#[cfg(not(feature = "live"))]
#[test]
fn live_without_the_feature() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let code = one_line_error(
        &[
            "run",
            "--tiny",
            "--live",
            "--quiet",
            "--out",
            out.to_str().unwrap(),
        ],
        "--live needs smcd built with the `live` feature (cargo build --release -p smcd-cli --features live)",
    );
    assert_eq!(code, 1);
    assert!(!out.join("model-multitask.safetensors").exists());
}

/// A bad sweep specification is the exact one-line error, before any cell runs: the
/// output folder is not even created.
#[test]
fn bad_sweep_specifications() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("sweep");
    let o = out.to_str().unwrap();
    let cases: [(&[&str], &str, i32); 6] = [
        (
            &["sweep", "train", "--width", "8", "--out", o],
            "error: unexpected argument '--width' found",
            2,
        ),
        (
            &["sweep", "train", "--latent", "", "--out", o],
            "error: invalid argument latent: needs at least one value",
            1,
        ),
        (
            &["sweep", "filter", "--flip-prob", "0.01,1.5", "--out", o],
            "error: invalid argument flip_prob: must be a number in [0, 1], got 1.5",
            1,
        ),
        (
            &["sweep", "filter", "--particles", "50,200,50", "--out", o],
            "error: invalid argument particles: lists 50 twice",
            1,
        ),
        (
            &["sweep", "control", "--dt-s", "0", "--out", o],
            "error: invalid argument dt_s: must be a number in (0, 1], got 0.0",
            1,
        ),
        (
            &[
                "sweep", "train", "--latent", "8", "--metric", "loss", "--out", o,
            ],
            "error: --metric \"loss\": the train protocol has no such metric (it has heldout_mse, train_mse)",
            1,
        ),
    ];
    for (args, want, code) in cases {
        let got = one_line_error(args, want);
        assert_eq!(got, code, "smcd {args:?}");
        let stderr = String::from_utf8(common::smcd(args).stderr).unwrap();
        assert_eq!(stderr.trim_end(), want, "smcd {args:?}");
        assert!(!out.exists(), "smcd {args:?} created the output folder");
    }
}
