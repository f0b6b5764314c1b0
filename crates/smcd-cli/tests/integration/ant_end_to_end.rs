//! `smcd ant collect → train → eval` on a tiny configuration: the files it writes load,
//! the JSON results are consistent, the trained model carries its standardisation, the
//! same seed gives the same results, and bad flags are exact one-line errors.

use crate::common;

use smcd_core::MaskedMlp;

fn json(args: &[&str]) -> serde_json::Value {
    serde_json::from_str(&common::smcd_ok(args)).unwrap()
}

#[test]
fn collect_train_eval_tiny() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("d.safetensors");
    let model = dir.path().join("m.safetensors");
    let (data_s, model_s) = (data.to_str().unwrap(), model.to_str().unwrap());
    let c = json(&[
        "ant",
        "collect",
        "--episodes",
        "4",
        "--steps",
        "30",
        "--out",
        data_s,
        "--json",
        "-q",
    ]);
    assert_eq!(c["transitions"], 120);
    let t = json(&[
        "ant",
        "train",
        "--data",
        data_s,
        "--hidden",
        "16",
        "--epochs",
        "2",
        "--batch-size",
        "16",
        "--rollouts",
        "2",
        "--rollout-steps",
        "5",
        "--out",
        model_s,
        "--json",
        "-q",
    ]);
    // 4 episodes, the last 10 % rounded down: none held out.
    assert_eq!(t["report"]["train_transitions"], 120);
    assert_eq!(t["report"]["epoch_losses"].as_array().unwrap().len(), 2);
    assert_eq!(t["rollout"]["rmse_per_step"].as_array().unwrap().len(), 5);
    let m = MaskedMlp::load(&model).unwrap();
    assert_eq!((m.n_in(), m.n_out()), (49, 41));
    let st = m
        .standardization()
        .expect("the model carries its standardisation");
    assert!(st.in_std().iter().all(|s| *s > 0.0));

    let eval = |planner: &str| {
        json(&[
            "ant",
            "eval",
            "--planner",
            planner,
            "--model",
            model_s,
            "--episodes",
            "2",
            "--steps",
            "4",
            "--horizon",
            "3",
            "--json",
            "-q",
            "--seed",
            "7",
        ])
    };
    for planner in ["cem", "mppi", "rs", "random"] {
        let r = eval(planner);
        let eps = r["episodes"].as_array().unwrap();
        assert_eq!(eps.len(), 2);
        let returns: Vec<f64> = eps
            .iter()
            .map(|e| e["return_sum"].as_f64().unwrap())
            .collect();
        for e in eps {
            let rewards = e["rewards"].as_array().unwrap();
            assert_eq!(rewards.len(), 4);
            let sum: f64 = rewards.iter().map(|v| v.as_f64().unwrap()).sum();
            assert!((sum - e["return_sum"].as_f64().unwrap()).abs() < 1e-9);
        }
        let mean = returns.iter().sum::<f64>() / 2.0;
        assert!((r["return_mean"].as_f64().unwrap() - mean).abs() < 1e-9);
        // The same seed gives the same episodes.
        assert_eq!(eval(planner)["episodes"], r["episodes"], "{planner}");
    }
    // The human-readable summary.
    let text = common::smcd_ok(&[
        "ant",
        "eval",
        "--planner",
        "random",
        "--episodes",
        "1",
        "--steps",
        "3",
        "-q",
    ]);
    assert!(
        text.contains("return") && text.contains("forward speed"),
        "{text}"
    );
}

fn one_line_error(args: &[&str], want: &str) {
    let out = common::smcd(args);
    assert!(!out.status.success(), "smcd {args:?} succeeded");
    let stderr = String::from_utf8(out.stderr).unwrap();
    assert_eq!(stderr.trim_end(), want, "smcd {args:?}");
    assert!(out.stdout.is_empty());
}

#[test]
fn bad_flags_are_exact_one_line_errors() {
    one_line_error(
        &["ant", "eval", "--planner", "bogus"],
        "error: invalid value 'bogus' for '--planner <PLANNER>': invalid argument planner: expected cem, mppi, rs or random, got \"bogus\"",
    );
    one_line_error(
        &["ant", "eval", "--planner", "random", "--cripple", "7"],
        "error: invalid value '7' for '--cripple <CRIPPLE>': invalid argument leg: expected 0-3 or front-left, front-right, back-left, back-right; got \"7\"",
    );
    one_line_error(
        &[
            "ant",
            "eval",
            "--planner",
            "random",
            "--episodes",
            "0",
            "-q",
        ],
        "error: invalid argument episodes: episodes and steps must be at least 1, got 0 and 100",
    );
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("none.safetensors");
    let out = common::smcd(&["ant", "eval", "--model", missing.to_str().unwrap(), "-q"]);
    let stderr = String::from_utf8(out.stderr).unwrap();
    assert_eq!(out.status.code(), Some(1));
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(
        stderr.starts_with(&format!("error: reading {}", missing.display())),
        "{stderr}"
    );
}
