//! A bad sweep specification is an exact one-line error, from the command line's strings
//! and from JSON alike, before anything runs (a `SweepSpec` that exists is valid, and no
//! folder is touched).

use smcd_sim::sweep::{Protocol, Sampling, SweepSpec};

fn from_strings(protocol: Protocol, name: &str, values: &[&str]) -> String {
    SweepSpec::from_strings(
        protocol,
        vec![(
            name.to_string(),
            values.iter().map(|v| v.to_string()).collect(),
        )],
        Sampling::Grid,
        0,
    )
    .unwrap_err()
    .to_string()
}

fn from_json(text: &str) -> String {
    SweepSpec::from_json(text).unwrap_err().to_string()
}

#[test]
fn unknown_parameter() {
    let want = "invalid argument parameter: the filter protocol has no parameter \"sigma\" (it has particles, flip_prob, sigma_obs, heldout_tasks, burn_in, lookahead, training, latent, depth, dropout, lr, batch_size, epochs, tasks, episodes, episode_steps, outer_lr, inner_epochs)";
    assert_eq!(from_strings(Protocol::Filter, "sigma", &["0.1"]), want);
    assert_eq!(
        from_json(r#"{"protocol": "filter", "axes": {"sigma": [0.1]}}"#),
        want
    );
}

#[test]
fn empty_list() {
    let want = "invalid argument lr: needs at least one value";
    assert_eq!(from_strings(Protocol::Train, "lr", &[]), want);
    assert_eq!(
        from_json(r#"{"protocol": "train", "axes": {"lr": []}}"#),
        want
    );
}

#[test]
fn value_out_of_range() {
    assert_eq!(
        from_strings(Protocol::Control, "dt_s", &["0.05", "0"]),
        "invalid argument dt_s: must be a number in (0, 1], got 0.0"
    );
    assert_eq!(
        from_json(r#"{"protocol": "filter", "axes": {"flip_prob": [0.01, 1.5]}}"#),
        "invalid argument flip_prob: must be a number in [0, 1], got 1.5"
    );
    assert_eq!(
        from_strings(Protocol::Train, "latent", &["64", "big"]),
        "invalid argument latent: expected an integer, got \"big\""
    );
}

#[test]
fn duplicate_value_or_parameter() {
    assert_eq!(
        from_strings(Protocol::Filter, "particles", &["50", "200", "50"]),
        "invalid argument particles: lists 50 twice"
    );
    // 1e-3 and 0.001 are the same value.
    assert_eq!(
        from_json(r#"{"protocol": "train", "axes": {"lr": ["1e-3", 0.001]}}"#),
        "invalid argument lr: lists 0.001 twice"
    );
}

#[test]
fn unknown_protocol_or_field() {
    let e = from_json(r#"{"protocol": "drone", "axes": {}}"#);
    assert!(
        e.starts_with("invalid argument sweep_spec: unknown variant `drone`"),
        "{e}"
    );
    assert!(!e.contains('\n'));
}
