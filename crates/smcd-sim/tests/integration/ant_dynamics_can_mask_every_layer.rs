//! The quadruped's dynamics model can carry its dropout masks on every hidden layer
//! (`DynamicsConfig::masked`): the trained model's mask covers both hidden layers, the
//! setting round-trips through JSON as text (absent in older files: the last layer), and
//! SMCD adapts such a model in the control loop.

use smcd_core::MaskSpec;
use smcd_sim::ant::{CollectConfig, DynamicsConfig, collect, run_experiment, train_dynamics};
use smcd_sim::methods::Adaptation;

#[test]
fn every_layer_masked_model_trains_serialises_and_adapts() {
    let data = collect(
        &CollectConfig {
            episodes: 4,
            steps_per_episode: 40,
            ..Default::default()
        },
        &|_, _| {},
    )
    .unwrap();
    let config = DynamicsConfig {
        hidden: vec![16, 8],
        dropout: 0.2,
        masked: MaskSpec::All,
        epochs: 1,
        batch_size: 32,
        holdout_fraction: 0.25,
        ..Default::default()
    };
    let (model, _) = train_dynamics(&data, &config, &mut |_| {}).unwrap();
    assert_eq!(model.mask_dim(), 16 + 8);
    assert_eq!(model.layout().layers(), vec![0, 1]);

    let json = serde_json::to_value(&config).unwrap();
    assert_eq!(json["masked"], "all");
    let back: DynamicsConfig = serde_json::from_value(json.clone()).unwrap();
    assert_eq!(back, config);
    let mut old = json;
    old.as_object_mut().unwrap().remove("masked");
    let old: DynamicsConfig = serde_json::from_value(old).unwrap();
    assert_eq!(old.masked, MaskSpec::Last);

    let mut experiment = smcd_sim::ant::ExperimentConfig {
        planners: vec![smcd_sim::ant::PlannerKind::Rs],
        adaptations: vec![Adaptation::Smcd],
        episodes: 1,
        steps: 3,
        horizon: 2,
        ..Default::default()
    };
    experiment.adaptation.filter.n_particles = 8;
    let result = run_experiment(&std::sync::Arc::new(model), &experiment, &|_, _| {}).unwrap();
    assert_eq!(result.results.len(), 2);
    assert!(result.results.iter().all(|c| c.return_mean.is_finite()));
}
