//! Safetensors weights: a model round-trips bit for bit, and each kind of bad file is its
//! own precise error (never a panic).

use crate::common;

use std::collections::HashMap;

use common::random_model;
use safetensors::{Dtype, SafeTensors, tensor::TensorView};
use smcd_core::{Activation, Error, MaskSpec, MaskedMlp};

fn model() -> MaskedMlp {
    random_model(4, &[3, 10, 12, 2], MaskSpec::All, 0.25, Activation::Tanh)
}

/// Tensors of `model()` as raw bytes, to rebuild files with one thing wrong.
fn parts() -> Vec<(String, Dtype, Vec<usize>, Vec<u8>)> {
    let m = model();
    let mut v = Vec::new();
    for (i, l) in m.layers().iter().enumerate() {
        let wb: Vec<u8> = l.weight().iter().flat_map(|x| x.to_le_bytes()).collect();
        let bb: Vec<u8> = l.bias().iter().flat_map(|x| x.to_le_bytes()).collect();
        v.push((
            format!("layers.{i}.weight"),
            Dtype::F32,
            vec![l.n_out(), l.n_in()],
            wb,
        ));
        v.push((format!("layers.{i}.bias"), Dtype::F32, vec![l.n_out()], bb));
    }
    v
}

fn meta() -> HashMap<String, String> {
    HashMap::from([
        ("format".into(), "smcd-mlp/1".into()),
        ("activation".into(), "tanh".into()),
        ("dropout".into(), "0.25".into()),
        (
            "mask_layout".into(),
            r#"[{"layer":0,"width":10},{"layer":1,"width":12}]"#.into(),
        ),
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

/// The same model gives the same bytes every time (the header's keys in sorted order),
/// and the safetensors reader takes them.
#[test]
fn the_same_model_always_gives_the_same_bytes() {
    let m = model();
    let first = m.to_safetensors_bytes().unwrap();
    for _ in 0..20 {
        assert_eq!(m.to_safetensors_bytes().unwrap(), first);
    }
    let n = u64::from_le_bytes(first[..8].try_into().unwrap()) as usize;
    assert_eq!(n % 8, 0);
    let header = std::str::from_utf8(&first[8..8 + n]).unwrap();
    let keys = ["activation", "dropout", "format", "mask_layout"];
    let at: Vec<usize> = keys
        .iter()
        .map(|k| header.find(&format!("\"{k}\"")).unwrap())
        .collect();
    assert!(
        at.windows(2).all(|w| w[0] < w[1]),
        "metadata keys out of order: {header}"
    );
    let st = SafeTensors::deserialize(&first).unwrap();
    assert_eq!(st.len(), 2 * m.layers().len());
}

#[test]
fn round_trip_is_bit_exact_and_hand_built_file_loads() {
    let m = model();
    let bytes = m.to_safetensors_bytes().unwrap();
    let back = MaskedMlp::from_safetensors_bytes(&bytes).unwrap();
    assert_eq!(back, m);
    let hand = MaskedMlp::from_safetensors_bytes(&build(&parts(), Some(meta()))).unwrap();
    assert_eq!(hand, m);
    let dir = std::env::temp_dir().join(format!("smcd-weights-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("m.safetensors");
    m.save(&path).unwrap();
    assert_eq!(MaskedMlp::load(&path).unwrap(), m);
    let e = MaskedMlp::load(dir.join("missing.safetensors")).unwrap_err();
    assert!(matches!(e, Error::Io { .. }), "{e}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn wrong_shape() {
    let mut p = parts();
    // layers.1.weight declared [12, 9]: does not chain with layers.0 (10 outputs).
    p[2].2 = vec![12, 9];
    p[2].3.truncate(12 * 9 * 4);
    let e = MaskedMlp::from_safetensors_bytes(&build(&p, Some(meta()))).unwrap_err();
    match e {
        Error::ShapeMismatch {
            what,
            expected,
            got,
        } => {
            assert!(what.starts_with("layers.1.weight input width"), "{what}");
            assert_eq!((expected.as_str(), got.as_str()), ("10", "9"));
        }
        other => panic!("{other}"),
    }
    let mut p = parts();
    p[1].2 = vec![5, 2];
    let e = MaskedMlp::from_safetensors_bytes(&build(&p, Some(meta()))).unwrap_err();
    assert!(
        matches!(&e, Error::ShapeMismatch { what, .. } if what == "layers.0.bias"),
        "{e}"
    );
}

#[test]
fn wrong_dtype() {
    let mut p = parts();
    p[0].1 = Dtype::I32;
    let e = MaskedMlp::from_safetensors_bytes(&build(&p, Some(meta()))).unwrap_err();
    assert!(
        matches!(&e, Error::WrongDtype { name, dtype } if name == "layers.0.weight" && dtype == "I32"),
        "{e}"
    );
}

#[test]
fn missing_and_unexpected_tensors() {
    let mut p = parts();
    p.remove(3);
    let e = MaskedMlp::from_safetensors_bytes(&build(&p, Some(meta()))).unwrap_err();
    assert!(
        matches!(&e, Error::MissingTensor { name } if name == "layers.1.bias"),
        "{e}"
    );
    let mut p = parts();
    p.push(("extra".into(), Dtype::F32, vec![1], vec![0; 4]));
    let e = MaskedMlp::from_safetensors_bytes(&build(&p, Some(meta()))).unwrap_err();
    assert!(
        matches!(&e, Error::UnexpectedTensor { name } if name == "extra"),
        "{e}"
    );
}

#[test]
fn bad_metadata() {
    let e = MaskedMlp::from_safetensors_bytes(&build(&parts(), None)).unwrap_err();
    assert!(
        matches!(&e, Error::BadMetadata { key, .. } if key == "__metadata__"),
        "{e}"
    );
    for (key, value) in [
        ("format", "smcd-mlp/9"),
        ("activation", "sigmoid"),
        ("dropout", "half"),
        ("mask_layout", "[1, 2"),
    ] {
        let mut m = meta();
        m.insert(key.into(), value.into());
        let e = MaskedMlp::from_safetensors_bytes(&build(&parts(), Some(m))).unwrap_err();
        assert!(
            matches!(&e, Error::BadMetadata { key: k, .. } if k == key),
            "{key}: {e}"
        );
    }
    let mut m = meta();
    m.remove("dropout");
    let e = MaskedMlp::from_safetensors_bytes(&build(&parts(), Some(m))).unwrap_err();
    assert!(
        matches!(&e, Error::BadMetadata { key, reason } if key == "dropout" && reason == "missing"),
        "{e}"
    );
    let mut m = meta();
    m.insert("dropout".into(), "1.0".into());
    let e = MaskedMlp::from_safetensors_bytes(&build(&parts(), Some(m))).unwrap_err();
    assert!(
        matches!(e, Error::InvalidDropout { value } if value == 1.0),
        "{e}"
    );
    let mut m = meta();
    m.insert("mask_layout".into(), r#"[{"layer":0,"width":11}]"#.into());
    let e = MaskedMlp::from_safetensors_bytes(&build(&parts(), Some(m))).unwrap_err();
    assert!(
        matches!(&e, Error::ShapeMismatch { what, .. } if what == "mask_layout width of layer 0"),
        "{e}"
    );
    let mut m = meta();
    m.insert("mask_layout".into(), r#"[{"layer":2,"width":2}]"#.into());
    let e = MaskedMlp::from_safetensors_bytes(&build(&parts(), Some(m))).unwrap_err();
    assert!(matches!(e, Error::InvalidMaskLayout { .. }), "{e}");
}

#[test]
fn corrupt_header_and_truncation() {
    let good = model().to_safetensors_bytes().unwrap();
    for bad in [
        vec![],
        vec![1, 2, 3],
        {
            let mut b = good.clone();
            b[8] = b'!'; // header JSON no longer parses
            b
        },
        {
            let mut b = good.clone();
            b.truncate(b.len() - 5);
            b
        },
        {
            let mut b = good.clone();
            b[0..8].copy_from_slice(&u64::MAX.to_le_bytes());
            b
        },
    ] {
        let e = MaskedMlp::from_safetensors_bytes(&bad).unwrap_err();
        assert!(matches!(e, Error::Safetensors(_)), "{e}");
    }
}
