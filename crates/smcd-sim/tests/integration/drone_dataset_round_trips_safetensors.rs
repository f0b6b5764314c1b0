//! A dataset survives safetensors: bytes → dataset gives the same dataset and the same
//! bytes, through a file too, with the settings in the metadata and a layout other
//! readers can use (names of every code, trajectory offsets).

use smcd_sim::drone::{COMMAND_DIM, DatasetConfig, DroneDataset, STATE_DIM, Split};

fn small() -> DroneDataset {
    DroneDataset::generate(
        &DatasetConfig {
            n_known_operators: 6,
            n_unknown_operators: 2,
            train_per_operator: 2,
            heldout_per_operator: 1,
            unknown_per_operator: 2,
            seed: 9,
            ..Default::default()
        },
        &|_, _| {},
    )
    .unwrap()
}

#[test]
fn bytes_and_files_round_trip() {
    let data = small();
    let bytes = data.to_safetensors_bytes().unwrap();
    let back = DroneDataset::from_safetensors_bytes(&bytes).unwrap();
    assert_eq!(back, data);
    assert_eq!(back.to_safetensors_bytes().unwrap(), bytes);

    let path = std::env::temp_dir().join(format!(
        "smcd-drone-roundtrip-{}.safetensors",
        std::process::id()
    ));
    data.save(&path).unwrap();
    let loaded = DroneDataset::load(&path);
    std::fs::remove_file(&path).unwrap();
    assert_eq!(loaded.unwrap(), data);
}

#[test]
fn the_file_describes_itself() {
    let data = small();
    let bytes = data.to_safetensors_bytes().unwrap();
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let meta = header.metadata().as_ref().unwrap();
    assert_eq!(meta["format"], "smcd-drone/2");
    let config: DatasetConfig = serde_json::from_str(&meta["config"]).unwrap();
    assert_eq!(&config, data.config());
    let names: Vec<String> = serde_json::from_str(&meta["phase_names"]).unwrap();
    assert_eq!(names, ["approach", "descent"]);
    let dt: f32 = meta["control_dt_s"].parse().unwrap();
    assert_eq!(dt, config.env.control_dt_s());
    assert!((dt - 0.05).abs() < 1e-6);

    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let n = data.n_steps();
    assert_eq!(st.tensor("states").unwrap().shape(), [n, STATE_DIM]);
    assert_eq!(st.tensor("commands").unwrap().shape(), [n, COMMAND_DIM]);
    let offsets: Vec<i64> = st
        .tensor("trajectory_offsets")
        .unwrap()
        .data()
        .chunks_exact(8)
        .map(|c| i64::from_le_bytes(c.try_into().unwrap()))
        .collect();
    assert_eq!(offsets.len(), data.trajectories().len() + 1);
    for (i, t) in data.trajectories().iter().enumerate() {
        assert_eq!(t.steps, offsets[i] as usize..offsets[i + 1] as usize);
    }

    // The behaviour-cloning view: one task per known operator.
    let train = data.training_data(Split::Train).unwrap();
    assert_eq!(train.n_tasks(), 6);
    let steps: usize = data
        .indices(Split::Train)
        .iter()
        .map(|&i| data.trajectory(i).len())
        .sum();
    assert_eq!(train.len(), steps);
    assert_eq!(data.training_data(Split::Unknown).unwrap().n_tasks(), 2);
}
