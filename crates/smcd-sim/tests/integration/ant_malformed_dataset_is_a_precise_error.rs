//! Loading a malformed dataset file fails with an error that names what is wrong: the
//! metadata key, the tensor, its dtype or shape, or the corrupt container.

use std::collections::HashMap;

use safetensors::Dtype;
use safetensors::tensor::TensorView;
use smcd_core::Error;
use smcd_sim::ant::{AntDataset, CollectConfig, collect};
use smcd_sim::no_progress;

/// The tensors and metadata of a valid file, to be corrupted one piece at a time.
struct Parts {
    tensors: Vec<(String, Dtype, Vec<usize>, Vec<u8>)>,
    meta: HashMap<String, String>,
}

fn valid() -> Parts {
    let data = collect(
        &CollectConfig {
            episodes: 2,
            steps_per_episode: 3,
            ..Default::default()
        },
        &no_progress,
    )
    .unwrap();
    let bytes = data.to_safetensors_bytes().unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let tensors = st
        .tensors()
        .into_iter()
        .map(|(n, v)| (n, v.dtype(), v.shape().to_vec(), v.data().to_vec()))
        .collect();
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    Parts {
        tensors,
        meta: header.metadata().clone().unwrap(),
    }
}

fn build(p: &Parts) -> Vec<u8> {
    let views: Vec<(String, TensorView<'_>)> = p
        .tensors
        .iter()
        .map(|(n, d, s, b)| (n.clone(), TensorView::new(*d, s.clone(), b).unwrap()))
        .collect();
    safetensors::serialize(views, Some(p.meta.clone())).unwrap()
}

fn load(p: &Parts) -> Error {
    AntDataset::from_safetensors_bytes(&build(p)).unwrap_err()
}

fn bad_key(e: &Error) -> &str {
    match e {
        Error::BadMetadata { key, .. } => key,
        other => panic!("expected BadMetadata, got {other:?}"),
    }
}

#[test]
fn the_valid_parts_load() {
    assert_eq!(
        AntDataset::from_safetensors_bytes(&build(&valid()))
            .unwrap()
            .len(),
        6
    );
}

#[test]
fn metadata_errors_name_the_key() {
    let mut p = valid();
    p.meta.insert("format".into(), "smcd-mlp/1".into());
    let e = load(&p);
    assert_eq!(bad_key(&e), "format");
    assert!(e.to_string().contains("smcd-ant-data/1"), "{e}");

    let mut p = valid();
    p.meta.remove("seed");
    assert_eq!(bad_key(&load(&p)), "seed");

    let mut p = valid();
    p.meta.insert("episodes".into(), "two".into());
    let e = load(&p);
    assert_eq!(bad_key(&e), "episodes");
    assert!(e.to_string().contains("\"two\""), "{e}");

    // Data from different physics are refused, naming the setting.
    let mut p = valid();
    p.meta.insert("substeps".into(), "4".into());
    let e = load(&p);
    assert_eq!(bad_key(&e), "substeps");
    assert!(
        e.to_string().contains('4') && e.to_string().contains('5'),
        "{e}"
    );

    let mut p = valid();
    p.meta.insert("cripple".into(), "7".into());
    assert_eq!(bad_key(&load(&p)), "cripple");

    let mut p = valid();
    p.meta.insert("reset_position_noise".into(), "-1".into());
    assert_eq!(bad_key(&load(&p)), "episodes"); // the settings as a whole are invalid

    let mut p = valid();
    p.meta.clear();
    assert_eq!(bad_key(&load(&p)), "format");

    // No metadata at all.
    let p = valid();
    let views: Vec<(String, TensorView<'_>)> = p
        .tensors
        .iter()
        .map(|(n, d, s, b)| (n.clone(), TensorView::new(*d, s.clone(), b).unwrap()))
        .collect();
    let bytes = safetensors::serialize(views, None).unwrap();
    let e = AntDataset::from_safetensors_bytes(&bytes).unwrap_err();
    assert_eq!(bad_key(&e), "__metadata__");
}

#[test]
fn tensor_errors_name_the_tensor() {
    let mut p = valid();
    p.tensors.retain(|t| t.0 != "delta");
    match load(&p) {
        Error::MissingTensor { name } => assert_eq!(name, "delta"),
        e => panic!("{e:?}"),
    }

    let mut p = valid();
    p.tensors
        .push(("reward".into(), Dtype::F32, vec![6], vec![0; 24]));
    match load(&p) {
        Error::UnexpectedTensor { name } => assert_eq!(name, "reward"),
        e => panic!("{e:?}"),
    }

    let mut p = valid();
    let t = p.tensors.iter_mut().find(|t| t.0 == "action").unwrap();
    t.1 = Dtype::I32;
    match load(&p) {
        Error::WrongDtype { name, dtype } => {
            assert_eq!(name, "action");
            assert!(dtype.contains("I32"), "{dtype}");
        }
        e => panic!("{e:?}"),
    }

    // obs as [6, 40]: the shape error says which tensor and what was expected.
    let mut p = valid();
    let t = p.tensors.iter_mut().find(|t| t.0 == "obs").unwrap();
    t.2 = vec![6, 40];
    t.3.truncate(6 * 40 * 4);
    match load(&p) {
        Error::ShapeMismatch {
            what,
            expected,
            got,
        } => {
            assert!(what.contains("\"obs\""), "{what}");
            assert_eq!(expected, "[6, 41]");
            assert_eq!(got, "[6, 40]");
        }
        e => panic!("{e:?}"),
    }

    // More rows than the settings say.
    let mut p = valid();
    p.meta.insert("steps_per_episode".into(), "4".into());
    assert!(matches!(load(&p), Error::ShapeMismatch { .. }));

    // Bookkeeping that disagrees with the row order.
    let mut p = valid();
    let t = p.tensors.iter_mut().find(|t| t.0 == "step").unwrap();
    t.3[4..8].copy_from_slice(&7u32.to_le_bytes());
    match load(&p) {
        Error::ShapeMismatch { what, .. } => assert!(what.contains("row 1"), "{what}"),
        e => panic!("{e:?}"),
    }
}

#[test]
fn corrupt_container_and_missing_file() {
    let bytes = build(&valid());
    let e = AntDataset::from_safetensors_bytes(&bytes[..bytes.len() - 10]).unwrap_err();
    assert!(matches!(e, Error::Safetensors(_)), "{e:?}");
    let e = AntDataset::from_safetensors_bytes(b"not a file").unwrap_err();
    assert!(matches!(e, Error::Safetensors(_)), "{e:?}");
    let e = AntDataset::load("/nonexistent/ant.safetensors").unwrap_err();
    assert!(matches!(e, Error::Io { .. }), "{e:?}");
}
