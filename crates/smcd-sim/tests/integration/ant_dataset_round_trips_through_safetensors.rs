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
        cripple_cycle: Vec::new(),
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

/// Multi-task data: episode `e` cripples `cycle[e % len]`, the cycle round-trips through
/// the metadata, and each episode's rows are what a lone episode with that leg crippled
/// gives (its seed and action stream are the episode's, its leg the cycle's).
#[test]
fn cripple_cycle_round_trips_and_cripples_each_episode() {
    let cycle = vec![None, Some(Leg::FrontLeft), Some(Leg::BackLeft)];
    let config = CollectConfig {
        episodes: 4,
        steps_per_episode: 15,
        seed: 9,
        cripple_cycle: cycle.clone(),
        ..Default::default()
    };
    assert_eq!(config.cripple_of_episode(3), None);
    assert_eq!(config.cripple_of_episode(2), Some(Leg::BackLeft));
    let data = collect(&config, &no_progress).unwrap();
    let bytes = data.to_safetensors_bytes().unwrap();
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let meta = header.metadata().as_ref().unwrap();
    assert_eq!(meta["cripple_cycle"], "none,0,2");
    assert_eq!(meta["cripple"], "none");
    let back = AntDataset::from_safetensors_bytes(&bytes).unwrap();
    assert_eq!(back.config().cripple_cycle, cycle);
    assert_eq!(back, data);

    // Episode e of the cycle is episode e of a collection crippling that leg throughout.
    for e in 0..4 {
        let single = collect(
            &CollectConfig {
                env: AntConfig {
                    cripple: config.cripple_of_episode(e),
                    ..AntConfig::default()
                },
                cripple_cycle: Vec::new(),
                ..config.clone()
            },
            &no_progress,
        )
        .unwrap();
        let rows = e * 15 * 41..(e + 1) * 15 * 41;
        assert_eq!(&data.obs()[rows.clone()], &single.obs()[rows.clone()]);
        assert_eq!(&data.deltas()[rows.clone()], &single.deltas()[rows]);
    }
    // The crippled leg's joints really ignore their commands: leg 0's episode differs
    // from the intact robot's under the same seed and actions.
    let intact = collect(
        &CollectConfig {
            cripple_cycle: Vec::new(),
            ..config.clone()
        },
        &no_progress,
    )
    .unwrap();
    let rows = 15 * 41..2 * 15 * 41;
    assert_ne!(&data.deltas()[rows.clone()], &intact.deltas()[rows]);
}

#[test]
fn cripple_cycle_beside_a_fixed_leg_is_an_error() {
    let config = CollectConfig {
        episodes: 2,
        steps_per_episode: 3,
        env: AntConfig {
            cripple: Some(Leg::BackRight),
            ..AntConfig::default()
        },
        cripple_cycle: vec![None, Some(Leg::FrontLeft)],
        ..Default::default()
    };
    let err = collect(&config, &no_progress).unwrap_err().to_string();
    assert_eq!(
        err,
        "invalid argument cripple_cycle: give either a crippled leg for every episode (3) or a cycle of legs, not both"
    );
}
