//! Online gradient descent lowers the prediction error on a task unlike the one the
//! network was trained on; bad observations are rejected without changing its state.

use crate::common;

use common::{naive_forward, normals, random_model};
use smcd_core::{
    Activation, Adapter, EvalAdapter, GdAdapter, GdConfig, MaskSpec, OptimizerKind, TrainableLayers,
};

#[test]
fn gd_adapts_toward_a_shifted_target() {
    let model = random_model(1, &[2, 32, 32, 2], MaskSpec::Last, 0.5, Activation::Relu);
    // The new task: the network's eval-mode output plus an offset and a tilt.
    let target = |x: &[f32]| {
        let x64: Vec<f64> = x.iter().map(|&v| f64::from(v)).collect();
        let y = naive_forward(&model, &x64, None);
        [(y[0] + 1.0 + 0.5 * x64[1]) as f32, (y[1] - 0.8) as f32]
    };
    for (opt, layers) in [
        (OptimizerKind::Adam, TrainableLayers::All),
        (OptimizerKind::Sgd, TrainableLayers::Last),
    ] {
        let cfg = GdConfig {
            lr: if opt == OptimizerKind::Adam {
                1e-2
            } else {
                5e-2
            },
            steps: 2,
            window: 16,
            optimizer: opt,
            layers,
        };
        let mut gd = GdAdapter::new(model.clone(), cfg).unwrap();
        let mut none = EvalAdapter::new(model.clone());
        let err = |a: &mut dyn Adapter| {
            let mut e = 0.0;
            for t in 0..100 {
                let x = normals(9000 + t, 2);
                let z = target(&x);
                let mut y = [0.0f32; 2];
                a.predict_into(&x, &mut y).unwrap();
                e += f64::from((y[0] - z[0]).powi(2) + (y[1] - z[1]).powi(2));
            }
            e / 100.0
        };
        let before = err(&mut gd);
        for t in 0..300 {
            let x = normals(t, 2);
            gd.observe(&x, &target(&x)).unwrap();
            none.observe(&x, &target(&x)).unwrap();
        }
        let after = err(&mut gd);
        let unadapted = err(&mut none);
        assert!((before - unadapted).abs() < 1e-9);
        assert!(
            after < 0.2 * before,
            "{opt:?}/{layers:?}: error {before} -> {after}"
        );
        // Last-layer-only adaptation leaves the hidden layers untouched.
        if layers == TrainableLayers::Last {
            assert_eq!(gd.model().layers()[0], model.layers()[0]);
            assert_eq!(gd.model().layers()[1], model.layers()[1]);
        }
        let snapshot = gd.model().clone();
        assert!(gd.observe(&[0.0, 0.0], &[f32::NAN, 0.0]).is_err());
        assert!(gd.observe(&[0.0], &[0.0, 0.0]).is_err());
        assert_eq!(gd.model(), &snapshot);
        gd.reset().unwrap();
        assert_eq!(gd.model(), &model);
    }
}
