//! With the motors off the drone falls as theory says: without drag
//! `z(t) = z0 - g t² / 2`, with linear drag `c` (k = c / m)
//! `z(t) = z0 - (g / k) t + (g / k²)(1 - e^{-k t})`, each within the error bound of a
//! first-order integrator, `g · dt · t / 2` (dt the 5 ms physics step), over 1 s.

use smcd_sim::drone::{Command, DroneEnv, EnvConfig, GRAVITY_M_S2, Platform, Scenario};

const Z0_M: f32 = 10.0;

fn fall(config: EnvConfig) -> Vec<(f32, f32, f32)> {
    let scenario = Scenario {
        platform: Platform {
            centre_xy_m: [20.0, 0.0],
            half_extents_m: [0.5, 0.5],
            height_m: 0.5,
        },
        start_position_m: [0.0, 0.0, Z0_M],
        start_yaw_rad: 0.0,
    };
    let mut env = DroneEnv::new(config, &scenario).unwrap();
    (1..=20)
        .map(|k| {
            let step = env.step(&Command::MOTORS_OFF).unwrap();
            let t = k as f32 * config.control_dt_s();
            (
                t,
                env.drone_pose().position_m[2],
                step.observation.velocity_m_s[2],
            )
        })
        .collect()
}

#[test]
fn free_fall_without_drag_is_parabolic() {
    let mut config = EnvConfig::default();
    config.airframe.linear_drag_n_s_per_m = 0.0;
    let g = GRAVITY_M_S2;
    for (t, z, vz) in fall(config) {
        let exact = Z0_M - 0.5 * g * t * t;
        let bound = 0.5 * g * config.physics_dt_s * t;
        assert!(
            (z - exact).abs() <= bound,
            "t = {t}: z = {z}, theory {exact}, bound {bound}"
        );
        assert!(
            (vz + g * t).abs() <= 1e-3 * (1.0 + g * t),
            "t = {t}: v = {vz}, theory {}",
            -g * t
        );
    }
    let (t, z, _) = *fall(config).last().unwrap();
    assert!(
        (t - 1.0).abs() < 1e-6 && Z0_M - z > 4.8,
        "fell {} m in 1 s",
        Z0_M - z
    );
}

#[test]
fn free_fall_with_linear_drag_matches_the_closed_form() {
    let config = EnvConfig::default();
    let g = GRAVITY_M_S2;
    let k = config.airframe.linear_drag_n_s_per_m / config.airframe.mass_kg;
    assert!(k > 0.5, "the default drag is large enough to show: k = {k}");
    for (t, z, vz) in fall(config) {
        let exact = Z0_M - g / k * t + g / (k * k) * (1.0 - (-k * t).exp());
        let bound = 0.5 * g * config.physics_dt_s * t;
        assert!(
            (z - exact).abs() <= bound,
            "t = {t}: z = {z}, theory {exact}, bound {bound}"
        );
        let v_exact = -g / k * (1.0 - (-k * t).exp());
        assert!(
            (vz - v_exact).abs() <= 0.01 * g * t,
            "t = {t}: v = {vz}, theory {v_exact}"
        );
    }
    // Drag made a difference the bound can see.
    let (t, z, _) = *fall(config).last().unwrap();
    let vacuum = Z0_M - 0.5 * g * t * t;
    assert!(z - vacuum > 10.0 * 0.5 * g * config.physics_dt_s * t);
}
