//! Bad input gives one clear line on stderr and a non-zero exit code.

mod common;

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
