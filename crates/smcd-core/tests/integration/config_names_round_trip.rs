//! Every config enum reads back what it writes: `Display` then `FromStr` is the identity,
//! `Display` is the name serde writes (so a name in a JSON config, on the command line and
//! in Python is one name), and an unknown name is an `InvalidArgument` naming the setting
//! and listing every accepted name.

use std::fmt::Display;
use std::str::FromStr;

use smcd_core::vrnn::LatentEstimate;
use smcd_core::{
    Activation, Error, MaskInit, MaskSpec, OptimizerKind, PredictMode, Resampling, TrainableLayers,
};

/// `values` with their expected names: Display, FromStr and serde agree; `bad` is rejected
/// with an error for `setting` that lists every name.
fn check<T>(values: &[(T, &str)], setting: &str, serde_name: impl Fn(&T) -> String)
where
    T: Display + FromStr<Err = Error> + PartialEq + std::fmt::Debug,
{
    for (value, name) in values {
        assert_eq!(value.to_string(), *name);
        assert_eq!(&name.parse::<T>().unwrap(), value);
        assert_eq!(serde_name(value), *name, "serde and Display disagree");
    }
    match "bogus".parse::<T>().unwrap_err() {
        Error::InvalidArgument { name, reason } => {
            assert_eq!(name, setting);
            for (_, n) in values {
                assert!(reason.contains(&format!("{n:?}")), "{reason} lacks {n}");
            }
            assert!(reason.ends_with("got \"bogus\""), "{reason}");
        }
        e => panic!("{setting}: {e:?}"),
    }
}

fn serde_string<T: serde::Serialize>(v: &T) -> String {
    serde_json::to_value(v)
        .unwrap()
        .as_str()
        .unwrap()
        .to_string()
}

#[test]
fn unit_enums_round_trip() {
    use Resampling::*;
    check(
        &[
            (Systematic, "systematic"),
            (Stratified, "stratified"),
            (Multinomial, "multinomial"),
            (Residual, "residual"),
        ],
        "resampling",
        serde_string,
    );
    check(
        &[
            (PredictMode::Mmse, "mmse"),
            (PredictMode::Binarized, "binarized"),
            (PredictMode::Mixture, "mixture"),
        ],
        "predict_mode",
        serde_string,
    );
    check(
        &[(MaskInit::Prior, "prior"), (MaskInit::AllOnes, "all_ones")],
        "init",
        serde_string,
    );
    // OptimizerKind is written as `{"kind": "adam"}`.
    check(
        &[(OptimizerKind::Sgd, "sgd"), (OptimizerKind::Adam, "adam")],
        "optimizer",
        |v| {
            serde_json::to_value(v).unwrap()["kind"]
                .as_str()
                .unwrap()
                .to_string()
        },
    );
    check(
        &[
            (TrainableLayers::All, "all"),
            (TrainableLayers::Last, "last"),
        ],
        "layers",
        serde_string,
    );
    check(
        &[
            (Activation::Relu, "relu"),
            (Activation::Tanh, "tanh"),
            (Activation::Elu, "elu"),
        ],
        "activation",
        serde_string,
    );
    // The older Option-returning parsers are the same parser.
    assert_eq!(Resampling::from_name("residual"), Some(Residual));
    assert_eq!(
        PredictMode::from_name("mixture"),
        Some(PredictMode::Mixture)
    );
    assert_eq!(Activation::from_name("tanh"), Some(Activation::Tanh));
    assert_eq!(Resampling::from_name("Residual"), None);
}

#[test]
fn mask_specs_round_trip() {
    for (spec, name) in [
        (MaskSpec::Last, "last"),
        (MaskSpec::All, "all"),
        (MaskSpec::Layers(vec![]), "none"),
        (MaskSpec::Layers(vec![1]), "1"),
        (MaskSpec::Layers(vec![0, 2]), "0,2"),
    ] {
        assert_eq!(spec.to_string(), name);
        assert_eq!(name.parse::<MaskSpec>().unwrap(), spec);
    }
    assert_eq!(
        " 0, 1".parse::<MaskSpec>().unwrap(),
        MaskSpec::Layers(vec![0, 1])
    );
    for bad in ["first", "", "0,,1", "-1", "1.5"] {
        match bad.parse::<MaskSpec>().unwrap_err() {
            Error::InvalidArgument { name, reason } => {
                assert_eq!(name, "mask_layers");
                assert!(reason.contains("\"last\", \"all\", \"none\""), "{reason}");
                assert!(reason.ends_with(&format!("got {bad:?}")), "{reason}");
            }
            e => panic!("{bad}: {e:?}"),
        }
    }
}

#[test]
fn latent_estimates_round_trip() {
    for (estimate, name) in [
        (LatentEstimate::PosteriorMean, "posterior"),
        (LatentEstimate::PriorMean, "prior"),
        (
            LatentEstimate::RecentPriorMean { observations: 1 },
            "recent:1",
        ),
        (
            LatentEstimate::RecentPriorMean { observations: 12 },
            "recent:12",
        ),
    ] {
        assert_eq!(estimate.to_string(), name);
        assert_eq!(name.parse::<LatentEstimate>().unwrap(), estimate);
        assert_eq!(serde_string(&estimate), name, "serde and Display disagree");
        let back: LatentEstimate = serde_json::from_value(serde_json::json!(name)).unwrap();
        assert_eq!(back, estimate);
    }
    assert_eq!(LatentEstimate::default(), LatentEstimate::PosteriorMean);
    for bad in [
        "bogus",
        "recent",
        "recent:",
        "recent:0",
        "recent:-1",
        "recent:x",
        "Prior",
        "",
    ] {
        match bad.parse::<LatentEstimate>().unwrap_err() {
            Error::InvalidArgument { name, reason } => {
                assert_eq!(name, "latent_estimate");
                assert_eq!(
                    reason,
                    format!(
                        "expected \"posterior\", \"prior\" or \"recent:N\" (N >= 1 observations), got {bad:?}"
                    )
                );
            }
            e => panic!("{bad}: {e:?}"),
        }
    }
    assert!(serde_json::from_value::<LatentEstimate>(serde_json::json!("recent:0")).is_err());
}
