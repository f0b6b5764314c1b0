//! A malformed dataset file is an error that names what is wrong: a missing or extra
//! tensor, a wrong shape or dtype, bad offsets, an unknown code, a label that disagrees
//! with its operator, bad metadata, truncated bytes.

use std::collections::HashMap;

use safetensors::{Dtype, SafeTensors, tensor::TensorView};
use smcd_core::Error;
use smcd_sim::drone::{DatasetConfig, DroneDataset};

fn valid() -> Vec<u8> {
    DroneDataset::generate(
        &DatasetConfig {
            n_known_operators: 3,
            n_unknown_operators: 1,
            train_per_operator: 1,
            heldout_per_operator: 1,
            unknown_per_operator: 1,
            seed: 2,
            ..Default::default()
        },
        &|_, _| {},
    )
    .unwrap()
    .to_safetensors_bytes()
    .unwrap()
}

type Tensors = Vec<(String, Dtype, Vec<usize>, Vec<u8>)>;

/// The valid file's tensors and metadata, edited by `edit`, serialised again.
fn rebuilt(edit: impl FnOnce(&mut Tensors, &mut HashMap<String, String>)) -> Vec<u8> {
    let bytes = valid();
    let (_, header) = SafeTensors::read_metadata(&bytes).unwrap();
    let mut meta = header.metadata().clone().unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let mut tensors: Tensors = st
        .iter()
        .map(|(k, v)| {
            (
                k.to_string(),
                v.dtype(),
                v.shape().to_vec(),
                v.data().to_vec(),
            )
        })
        .collect();
    edit(&mut tensors, &mut meta);
    let views: Vec<(String, TensorView<'_>)> = tensors
        .iter()
        .map(|(k, d, s, b)| (k.clone(), TensorView::new(*d, s.clone(), b).unwrap()))
        .collect();
    safetensors::serialize(views, Some(meta)).unwrap()
}

fn tensor<'a>(t: &'a mut Tensors, name: &str) -> &'a mut (String, Dtype, Vec<usize>, Vec<u8>) {
    t.iter_mut().find(|x| x.0 == name).unwrap()
}

fn load_err(bytes: &[u8]) -> (Error, String) {
    let e = DroneDataset::from_safetensors_bytes(bytes).unwrap_err();
    let msg = e.to_string();
    (e, msg)
}

#[test]
fn the_rebuilt_valid_file_loads() {
    assert!(DroneDataset::from_safetensors_bytes(&rebuilt(|_, _| {})).is_ok());
}

#[test]
fn missing_and_extra_tensors_are_named() {
    let (e, _) = load_err(&rebuilt(|t, _| t.retain(|x| x.0 != "phase")));
    assert!(
        matches!(e, Error::MissingTensor { ref name } if name == "phase"),
        "{e}"
    );
    let (e, _) = load_err(&rebuilt(|t, _| {
        t.push(("bogus".into(), Dtype::U8, vec![1], vec![0]))
    }));
    assert!(
        matches!(e, Error::UnexpectedTensor { ref name } if name == "bogus"),
        "{e}"
    );
}

#[test]
fn wrong_shapes_and_dtypes_are_named() {
    // Commands with 3 columns instead of 4.
    let (e, msg) = load_err(&rebuilt(|t, _| {
        let c = tensor(t, "commands");
        let n = c.2[0];
        c.2 = vec![n, 3];
        c.3.truncate(n * 3 * 4);
    }));
    assert!(matches!(e, Error::ShapeMismatch { .. }), "{e}");
    assert!(
        msg.contains("\"commands\"") && msg.contains(", 4]") && msg.contains(", 3]"),
        "{msg}"
    );
    // States as F64.
    let (e, _) = load_err(&rebuilt(|t, _| {
        let s = tensor(t, "states");
        s.1 = Dtype::F64;
        s.3.resize(s.3.len() * 2, 0);
    }));
    assert!(
        matches!(e, Error::WrongDtype { ref name, .. } if name == "states"),
        "{e}"
    );
    // Phase as I16 (same byte count as half the steps).
    let (e, msg) = load_err(&rebuilt(|t, _| {
        let p = tensor(t, "phase");
        p.1 = Dtype::I16;
        p.3.resize(p.2[0] * 2, 0);
    }));
    assert!(matches!(e, Error::ShapeMismatch { .. }), "{e}");
    assert!(
        msg.contains("dtype of tensor \"phase\"") && msg.contains("U8"),
        "{msg}"
    );
    // One trajectory too few per-trajectory entries.
    let (e, msg) = load_err(&rebuilt(|t, _| {
        let s = tensor(t, "trajectory_success");
        s.2[0] -= 1;
        s.3.pop();
    }));
    assert!(matches!(e, Error::ShapeMismatch { .. }), "{e}");
    assert!(msg.contains("trajectory_success"), "{msg}");
}

#[test]
fn bad_values_are_named_with_their_index() {
    let (_, msg) = load_err(&rebuilt(|t, _| tensor(t, "phase").3[3] = 7));
    assert!(msg.contains("phase[3] = 7"), "{msg}");
    let (_, msg) = load_err(&rebuilt(|t, _| {
        // offsets[2] := offsets[1]: trajectory 1 empty.
        let o = tensor(t, "trajectory_offsets");
        let second: [u8; 8] = o.3[8..16].try_into().unwrap();
        o.3[16..24].copy_from_slice(&second);
    }));
    assert!(
        msg.contains("trajectory_offsets") && msg.contains("offsets[1]"),
        "{msg}"
    );
    let (_, msg) = load_err(&rebuilt(|t, _| {
        let c = tensor(t, "trajectory_skill_class");
        c.3[2] = (c.3[2] + 1) % 3;
    }));
    assert!(
        msg.contains("trajectory 2") && msg.contains("trajectory_skill_class"),
        "{msg}"
    );
    let (_, msg) = load_err(&rebuilt(|t, _| tensor(t, "trajectory_split").3[0] = 2));
    assert!(
        msg.contains("trajectory 0") && msg.contains("trajectory_split"),
        "{msg}"
    );
}

#[test]
fn bad_metadata_and_bytes_are_named() {
    let (e, _) = load_err(&rebuilt(|_, m| {
        m.insert("format".into(), "smcd-mlp/1".into());
    }));
    assert!(
        matches!(e, Error::BadMetadata { ref key, .. } if key == "format"),
        "{e}"
    );
    let (e, _) = load_err(&rebuilt(|_, m| {
        m.remove("config");
    }));
    assert!(
        matches!(e, Error::BadMetadata { ref key, .. } if key == "config"),
        "{e}"
    );
    let (e, _) = load_err(&rebuilt(|_, m| {
        m.insert("operators".into(), "[]".into());
    }));
    assert!(
        matches!(e, Error::BadMetadata { ref key, .. } if key == "operators"),
        "{e}"
    );
    let bytes = valid();
    let (e, _) = load_err(&bytes[..bytes.len() - 10]);
    assert!(matches!(e, Error::Safetensors(_)), "{e}");
}
