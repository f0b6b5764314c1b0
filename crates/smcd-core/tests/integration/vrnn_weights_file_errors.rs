//! VRNN safetensors files (`smcd-vrnn/1`): a model round-trips bit for bit through bytes
//! and files, the same model always gives the same bytes, and each kind of bad file is
//! its own precise error (never a panic).

use std::collections::HashMap;

use safetensors::{Dtype, tensor::TensorView};
use smcd_core::vrnn::{Vrnn, VrnnConfig};
use smcd_core::{Activation, Error};

fn config() -> VrnnConfig {
    VrnnConfig {
        latent_dim: 3,
        state_dim: 5,
        feature_dim: 4,
        hidden_width: 6,
        hidden_layers: 1,
        activation: Activation::Elu,
        ..Default::default()
    }
}

fn model() -> Vrnn {
    Vrnn::init(config(), 9).unwrap()
}

/// Every tensor of `model()` as raw bytes, to rebuild files with one thing wrong.
fn parts() -> Vec<(String, Dtype, Vec<usize>, Vec<u8>)> {
    model()
        .tensors()
        .map(|(name, shape, values)| {
            let bytes = values.iter().flat_map(|v| v.to_le_bytes()).collect();
            (name.to_string(), Dtype::F32, shape.to_vec(), bytes)
        })
        .collect()
}

fn meta() -> HashMap<String, String> {
    HashMap::from([
        ("format".into(), "smcd-vrnn/1".into()),
        ("config".into(), serde_json::to_string(&config()).unwrap()),
    ])
}

fn build(
    parts: &[(String, Dtype, Vec<usize>, Vec<u8>)],
    meta: Option<HashMap<String, String>>,
) -> Vec<u8> {
    let views: Vec<(String, TensorView<'_>)> = parts
        .iter()
        .map(|(n, dt, s, b)| (n.clone(), TensorView::new(*dt, s.clone(), b).unwrap()))
        .collect();
    safetensors::serialize(views, meta).unwrap()
}

fn load(parts: &[(String, Dtype, Vec<usize>, Vec<u8>)], meta: HashMap<String, String>) -> Error {
    Vrnn::from_safetensors_bytes(&build(parts, Some(meta))).unwrap_err()
}

fn index_of(name: &str) -> usize {
    parts().iter().position(|p| p.0 == name).unwrap()
}

#[test]
fn round_trip_is_bit_exact_through_bytes_and_files() {
    let m = model();
    let bytes = m.to_safetensors_bytes().unwrap();
    for _ in 0..10 {
        assert_eq!(m.to_safetensors_bytes().unwrap(), bytes);
    }
    let back = Vrnn::from_safetensors_bytes(&bytes).unwrap();
    let bits = |m: &Vrnn| m.params().iter().map(|v| v.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&back), bits(&m));
    assert_eq!(back.config(), m.config());
    // A file written by another writer (tensors and keys in any order) loads the same.
    let mut p = parts();
    p.reverse();
    assert_eq!(
        Vrnn::from_safetensors_bytes(&build(&p, Some(meta()))).unwrap(),
        m
    );

    let dir = std::env::temp_dir().join(format!("smcd-vrnn-weights-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("lvn.safetensors");
    m.save(&path).unwrap();
    assert_eq!(std::fs::read(&path).unwrap(), bytes);
    assert_eq!(Vrnn::load(&path).unwrap(), m);
    let e = Vrnn::load(dir.join("missing.safetensors")).unwrap_err();
    assert!(matches!(e, Error::Io { .. }), "{e}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn wrong_shape_names_the_tensor_and_both_shapes() {
    let mut p = parts();
    let i = index_of("encoder.layers.0.weight");
    // [6, 13] (2·4 features + 5 state) declared [13, 6]: same size, wrong shape.
    p[i].2 = vec![13, 6];
    match load(&p, meta()) {
        Error::ShapeMismatch {
            what,
            expected,
            got,
        } => assert_eq!(
            (what.as_str(), expected.as_str(), got.as_str()),
            ("encoder.layers.0.weight", "[6, 13]", "[13, 6]")
        ),
        other => panic!("{other}"),
    }
    let mut p = parts();
    let i = index_of("gru.bias_hh");
    p[i].2 = vec![14];
    p[i].3.truncate(14 * 4);
    let e = load(&p, meta());
    assert_eq!(
        e.to_string(),
        "shape mismatch for gru.bias_hh: expected [15], got [14]"
    );
}

#[test]
fn wrong_dtype() {
    let mut p = parts();
    let i = index_of("decoder.log_sigma");
    p[i].1 = Dtype::I32;
    let e = load(&p, meta());
    assert!(
        matches!(&e, Error::WrongDtype { name, dtype } if name == "decoder.log_sigma" && dtype == "I32"),
        "{e}"
    );
}

#[test]
fn missing_and_unexpected_tensors() {
    let mut p = parts();
    p.remove(index_of("prior.layers.1.bias"));
    let e = load(&p, meta());
    assert!(
        matches!(&e, Error::MissingTensor { name } if name == "prior.layers.1.bias"),
        "{e}"
    );
    let mut p = parts();
    p.push((
        "prior.layers.2.weight".into(),
        Dtype::F32,
        vec![1],
        vec![0; 4],
    ));
    let e = load(&p, meta());
    assert!(
        matches!(&e, Error::UnexpectedTensor { name } if name == "prior.layers.2.weight"),
        "{e}"
    );
    // The configuration decides which tensors belong: with one more hidden layer (of 6,
    // the width of the file's prior head), the file lacks the prior's new head.
    let mut m = meta();
    let deeper = VrnnConfig {
        hidden_layers: 2,
        ..config()
    };
    m.insert("config".into(), serde_json::to_string(&deeper).unwrap());
    let e = load(&parts(), m);
    assert!(
        matches!(&e, Error::MissingTensor { name } if name == "prior.layers.2.weight"),
        "{e}"
    );
}

#[test]
fn bad_metadata() {
    let e = Vrnn::from_safetensors_bytes(&build(&parts(), None)).unwrap_err();
    assert!(
        matches!(&e, Error::BadMetadata { key, .. } if key == "__metadata__"),
        "{e}"
    );
    // An MLP file is not a VRNN file.
    let mut m = meta();
    m.insert("format".into(), "smcd-mlp/1".into());
    assert_eq!(
        load(&parts(), m).to_string(),
        "bad metadata \"format\": expected \"smcd-vrnn/1\", got \"smcd-mlp/1\""
    );
    let mut m = meta();
    m.remove("config");
    assert_eq!(
        load(&parts(), m).to_string(),
        "bad metadata \"config\": missing"
    );
    for bad in [
        "{",
        r#"{"n_in": 2}"#,
        r#"{"n_in":2,"n_out":2,"latent_dim":3,"state_dim":5,"feature_dim":4,"hidden_width":6,"hidden_layers":1,"activation":"sigmoid"}"#,
        r#"{"n_in":2,"n_out":2,"latent_dim":3,"state_dim":5,"feature_dim":4,"hidden_width":6,"hidden_layers":1,"activation":"elu","extra":1}"#,
    ] {
        let mut m = meta();
        m.insert("config".into(), bad.into());
        let e = load(&parts(), m);
        assert!(
            matches!(&e, Error::BadMetadata { key, reason } if key == "config" && reason.starts_with("not a VRNN configuration")),
            "{bad}: {e}"
        );
    }
    let mut m = meta();
    let zero = VrnnConfig {
        latent_dim: 0,
        ..config()
    };
    m.insert("config".into(), serde_json::to_string(&zero).unwrap());
    assert_eq!(
        load(&parts(), m).to_string(),
        "bad metadata \"config\": invalid argument latent_dim: must be at least 1"
    );
}

#[test]
fn non_finite_weight() {
    let mut p = parts();
    let i = index_of("features.x.bias");
    p[i].3[4..8].copy_from_slice(&f32::NAN.to_le_bytes());
    let offset: usize = parts()[..i].iter().map(|t| t.3.len() / 4).sum();
    let e = load(&p, meta());
    assert!(
        matches!(e, Error::NonFinite { what: "VRNN parameters", index, .. } if index == offset + 1),
        "{e}"
    );
}

#[test]
fn corrupt_bytes() {
    let good = model().to_safetensors_bytes().unwrap();
    for bad in [
        vec![],
        vec![1, 2, 3],
        {
            let mut b = good.clone();
            b[8] = b'!';
            b
        },
        {
            let mut b = good.clone();
            b.truncate(b.len() - 5);
            b
        },
    ] {
        let e = Vrnn::from_safetensors_bytes(&bad).unwrap_err();
        assert!(matches!(e, Error::Safetensors(_)), "{e}");
    }
}
