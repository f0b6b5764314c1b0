//! A collected dataset saved as safetensors loads back identical (tensors, bookkeeping and
//! settings), and one dataset always serialises to the same bytes.

use smcd_sim::ant::{AntConfig, AntDataset, CollectConfig, Leg, collect};
use smcd_sim::no_progress;

#[test]
fn dataset_round_trips() {
    let config = CollectConfig {
        episodes: 3,
        steps_per_episode: 20,
        seed: 5,
        env: AntConfig {
            cripple: Some(Leg::FrontRight),
            reset_position_noise: 0.05,
            reset_velocity_noise_std: 0.2,
        },
    };
    let data = collect(&config, &no_progress).unwrap();
    let bytes = data.to_safetensors_bytes().unwrap();
    assert_eq!(bytes, data.to_safetensors_bytes().unwrap());
    let back = AntDataset::from_safetensors_bytes(&bytes).unwrap();
    assert_eq!(back, data);
    assert_eq!(back.config(), &config);

    let dir = std::env::temp_dir().join(format!("smcd-ant-roundtrip-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("ant.safetensors");
    data.save(&path).unwrap();
    let loaded = AntDataset::load(&path).unwrap();
    assert_eq!(loaded, data);
    std::fs::remove_dir_all(&dir).unwrap();

    // The layout the docs promise, read with the plain safetensors reader.
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    assert_eq!(st.tensor("obs").unwrap().shape(), [60, 41]);
    assert_eq!(st.tensor("action").unwrap().shape(), [60, 8]);
    assert_eq!(st.tensor("delta").unwrap().shape(), [60, 41]);
    assert_eq!(
        st.tensor("episode").unwrap().dtype(),
        safetensors::Dtype::U32
    );
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let meta = header.metadata().as_ref().unwrap();
    assert_eq!(meta["format"], "smcd-ant-data/1");
    assert_eq!(meta["cripple"], "1");
    assert_eq!(meta["episodes"], "3");
    // Model inputs are [obs, action] rows.
    let x = data.model_inputs();
    assert_eq!(x.len(), 60 * 49);
    assert_eq!(&x[49..49 + 41], data.transition(1).0);
    assert_eq!(&x[49 + 41..98], data.transition(1).1);
}
