//! Each stick moves the drone the way its documentation says, in both directions: from
//! a level hover, held for 1 s, throttle up climbs; pitch forward flies along the
//! heading; roll right flies to the heading's right; yaw left turns counter-clockwise.
//! The attitude settles at the set-point (stick × 30°).

use smcd_sim::drone::{Command, DroneEnv, DroneState, EnvConfig, Platform, Scenario};

fn hold(command: Command, yaw_rad: f32) -> DroneState {
    let config = EnvConfig::default();
    let scenario = Scenario {
        platform: Platform {
            centre_xy_m: [20.0, 0.0],
            half_extents_m: [0.5, 0.5],
            height_m: 0.5,
        },
        start_position_m: [0.0, 0.0, 5.0],
        start_yaw_rad: yaw_rad,
    };
    let mut env = DroneEnv::new(config, &scenario).unwrap();
    let mut state = env.state();
    for _ in 0..20 {
        state = env.step(&command).unwrap().observation;
    }
    state
}

fn cmd(throttle: f32, roll: f32, pitch: f32, yaw: f32) -> Command {
    Command {
        throttle,
        roll,
        pitch,
        yaw,
    }
}

#[test]
fn throttle_moves_vertically() {
    for sign in [1.0f32, -1.0] {
        let s = hold(cmd(0.2 * sign, 0.0, 0.0, 0.0), 0.0);
        let v = s.velocity_m_s;
        assert!(v[2] * sign > 0.5, "throttle {sign}: v = {v:?}");
        assert!(
            v[0].abs() < 1e-3 && v[1].abs() < 1e-3,
            "throttle {sign}: v = {v:?}"
        );
    }
}

#[test]
fn pitch_and_roll_move_along_and_across_the_heading() {
    let tilt = 0.3 * 30f32.to_radians();
    for yaw in [0.0f32, std::f32::consts::FRAC_PI_2, -2.0] {
        let forward = [yaw.cos(), yaw.sin()];
        let right = [yaw.sin(), -yaw.cos()];
        for sign in [1.0f32, -1.0] {
            let s = hold(cmd(0.0, 0.0, 0.3 * sign, 0.0), yaw);
            let v = s.velocity_m_s;
            let along = v[0] * forward[0] + v[1] * forward[1];
            let across = v[0] * right[0] + v[1] * right[1];
            assert!(along * sign > 0.5, "pitch {sign} at yaw {yaw}: v = {v:?}");
            assert!(across.abs() < 0.01, "pitch {sign} at yaw {yaw}: v = {v:?}");
            assert!(
                (s.pitch_rad - sign * tilt).abs() < 0.01,
                "pitch angle {}",
                s.pitch_rad
            );

            let s = hold(cmd(0.0, 0.3 * sign, 0.0, 0.0), yaw);
            let v = s.velocity_m_s;
            let along = v[0] * forward[0] + v[1] * forward[1];
            let across = v[0] * right[0] + v[1] * right[1];
            assert!(across * sign > 0.5, "roll {sign} at yaw {yaw}: v = {v:?}");
            assert!(along.abs() < 0.01, "roll {sign} at yaw {yaw}: v = {v:?}");
            assert!(
                (s.roll_rad - sign * tilt).abs() < 0.01,
                "roll angle {}",
                s.roll_rad
            );
        }
    }
}

#[test]
fn yaw_turns_counter_clockwise_for_positive_sticks() {
    for sign in [1.0f32, -1.0] {
        let s = hold(cmd(0.0, 0.0, 0.0, 0.3 * sign), 0.0);
        // Rate set-point 0.3 · 90°/s ≈ 0.47 rad/s held 1 s, less the loop's lag.
        assert!(s.yaw_rad * sign > 0.35, "yaw {sign}: {}", s.yaw_rad);
        assert!((s.body_rates_rad_s[2] - sign * 0.3 * 90f32.to_radians()).abs() < 0.02);
        let v = s.velocity_m_s;
        assert!(
            v.iter().all(|x| x.abs() < 1e-3),
            "a turn alone does not move: {v:?}"
        );
    }
}
