//! Helpers shared by the CLI tests: run the `smcd` binary, train tiny models.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// Run `smcd` with `args`.
pub fn smcd(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_smcd"))
        .args(args)
        .output()
        .expect("the smcd binary runs")
}

/// Run `smcd` and insist that it succeeds; returns stdout.
pub fn smcd_ok(args: &[&str]) -> String {
    let out = smcd(args);
    assert!(
        out.status.success(),
        "smcd {args:?} failed ({}):\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).expect("UTF-8 stdout")
}

/// Train a tiny model of `method` into `dir`; returns its path.
pub fn tiny_model(dir: &Path, method: &str) -> PathBuf {
    let path = dir.join(format!("{method}.safetensors"));
    let p = path.to_str().unwrap();
    smcd_ok(&[
        "train",
        "--method",
        method,
        "--out",
        p,
        "--hidden",
        "16",
        "--epochs",
        "1",
        "--tasks",
        "4",
        "--episodes",
        "4",
        "--quiet",
    ]);
    path
}
