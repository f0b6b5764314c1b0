//! Sticks at the hover throttle hold a level drone where it is: over 10 s (200 control
//! steps) it drifts less than 1 mm, while 0.02 of throttle either way moves it by more
//! than a metre (so the bound is not loose).

use smcd_sim::drone::{Command, DroneEnv, EnvConfig, Platform, Scenario};

fn hover_scenario() -> Scenario {
    Scenario {
        platform: Platform {
            centre_xy_m: [20.0, 0.0],
            half_extents_m: [0.5, 0.5],
            height_m: 0.5,
        },
        start_position_m: [1.0, -2.0, 8.0],
        start_yaw_rad: 0.7,
    }
}

/// Position after 10 s at `throttle`, sticks otherwise centred.
fn after_10_s(config: EnvConfig, throttle: f32) -> [f32; 3] {
    let mut env = DroneEnv::new(config, &hover_scenario()).unwrap();
    let steps = (10.0 / config.control_dt_s()).round() as usize;
    let command = Command {
        throttle,
        ..Command::CENTRED
    };
    for _ in 0..steps {
        let step = env.step(&command).unwrap();
        assert!(step.info.end.is_none(), "ended early: {:?}", step.info);
    }
    env.drone_pose().position_m
}

fn drift(p: [f32; 3]) -> f32 {
    let s = hover_scenario().start_position_m;
    (0..3).map(|i| (p[i] - s[i]).powi(2)).sum::<f32>().sqrt()
}

#[test]
fn hover_throttle_holds_altitude() {
    // Thrust-to-weight 2: the hover stick is the centre.
    let config = EnvConfig::default();
    assert_eq!(
        config
            .angle_mode
            .throttle_for(&config.airframe, config.airframe.hover_thrust_n()),
        0.0
    );
    let d = drift(after_10_s(config, 0.0));
    assert!(d < 1e-3, "drifted {d} m in 10 s at the hover throttle");
    for off in [-0.02, 0.02] {
        let p = after_10_s(config, off);
        let dz = p[2] - hover_scenario().start_position_m[2];
        assert!(
            dz * off > 0.0 && dz.abs() > 1.0,
            "throttle {off}: dz = {dz}"
        );
    }
}

#[test]
fn hover_throttle_of_another_airframe_holds_altitude() {
    // Thrust-to-weight 2.5: hover at (2 / 2.5) - 1 = -0.2.
    let mut config = EnvConfig::default();
    config.airframe.thrust_to_weight = 2.5;
    let hover = config
        .angle_mode
        .throttle_for(&config.airframe, config.airframe.hover_thrust_n());
    assert!((hover + 0.2).abs() < 1e-6, "{hover}");
    let d = drift(after_10_s(config, hover));
    assert!(
        d < 1e-3,
        "drifted {d} m in 10 s at the hover throttle {hover}"
    );
}
