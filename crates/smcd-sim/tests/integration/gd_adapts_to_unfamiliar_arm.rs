//! Online gradient descent (`GdAdapter`) lowers the prediction error of a model trained
//! on arms near the nominal one when it meets an arm unlike any training task.

use crate::common;

use std::sync::Arc;

use smcd_core::rng::Rng;
use smcd_core::{Adapter, EvalAdapter, GdAdapter, GdConfig};
use smcd_sim::two_link::babbling_trajectory;
use smcd_sim::{LinkLengths, TaskDistribution, Trajectory};

fn mse(adapter: &mut dyn Adapter, test: &Trajectory) -> f64 {
    let mut y = [0.0f32; 2];
    let mut total = 0.0;
    for t in 0..test.len() {
        adapter.predict_into(test.q(t), &mut y).unwrap();
        total += (0..2)
            .map(|i| f64::from(y[i] - test.truth(t)[i]).powi(2))
            .sum::<f64>();
    }
    total / (2 * test.len()) as f64
}

#[test]
fn gd_lowers_error_on_an_unfamiliar_arm() {
    // Training arms: links N(1, 0.05²), i.e. all close to the nominal arm.
    let narrow = TaskDistribution {
        std_m: 0.05,
        ..Default::default()
    };
    let model = Arc::new(common::trained_model(64, 50, 20, 10, narrow, 3));
    let arm = LinkLengths::new(0.5, 1.6);
    let stream = babbling_trajectory(arm, 300, 1.0, 0.001, &mut Rng::from_seed(10));
    let test = babbling_trajectory(arm, 200, 1.0, 0.0, &mut Rng::from_seed(11));

    let mut none = EvalAdapter::new(Arc::clone(&model));
    let mut gd = GdAdapter::new(Arc::clone(&model), GdConfig::default()).unwrap();
    let before = mse(&mut gd, &test);
    assert_eq!(
        before,
        mse(&mut none, &test),
        "GD starts from the trained model"
    );
    for t in 0..stream.len() {
        none.observe(stream.q(t), stream.obs(t)).unwrap();
        gd.observe(stream.q(t), stream.obs(t)).unwrap();
    }
    let (after_none, after_gd) = (mse(&mut none, &test), mse(&mut gd, &test));
    eprintln!("test MSE: before {before:.5}, None {after_none:.5}, GD {after_gd:.5}");
    assert_eq!(after_none, before, "no adaptation stays put");
    assert!(after_gd < 0.6 * before, "GD: {before} -> {after_gd}");
    gd.reset().unwrap();
    assert_eq!(
        mse(&mut gd, &test),
        before,
        "reset restores the trained model"
    );
}
