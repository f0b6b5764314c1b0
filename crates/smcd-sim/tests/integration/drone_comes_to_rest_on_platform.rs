//! Contact stops the drone: sinking onto the platform it comes to rest with its lowest
//! point at the platform's top and its centre over the face (a successful landing);
//! sinking beside it, it comes to rest on the ground (a failure).

use smcd_sim::drone::{Command, DroneEnv, EndReason, EnvConfig, Platform, Scenario, Step};

const PLATFORM: Platform = Platform {
    centre_xy_m: [1.0, 2.0],
    half_extents_m: [0.4, 0.5],
    height_m: 0.8,
};

fn sink(start: [f32; 3]) -> (Step, DroneEnv) {
    let scenario = Scenario {
        platform: PLATFORM,
        start_position_m: start,
        start_yaw_rad: 0.3,
    };
    let mut env = DroneEnv::new(EnvConfig::default(), &scenario).unwrap();
    let command = Command {
        throttle: -0.15,
        ..Command::CENTRED
    };
    for _ in 0..200 {
        let step = env.step(&command).unwrap();
        if step.terminated || step.truncated {
            return (step, env);
        }
    }
    panic!("did not come to rest in 10 s");
}

#[test]
fn rests_on_the_platform_top_inside_its_face() {
    let (step, env) = sink([1.1, 1.9, 2.0]);
    assert_eq!(step.info.end, Some(EndReason::Rest));
    assert!(step.terminated && !step.truncated);
    assert!(
        step.info.contact.platform && !step.info.contact.ground,
        "{:?}",
        step.info
    );
    let lowest = step.info.lowest_point_z_m;
    assert!(
        (lowest - PLATFORM.height_m).abs() < 5e-3,
        "lowest point {lowest}"
    );
    let p = env.drone_pose().position_m;
    assert!(PLATFORM.contains_xy([p[0], p[1]]), "{p:?}");
    // The centre sits the box's half-height above the top, level.
    let hz = env.config().airframe.collider_half_extents_m[2];
    assert!((p[2] - PLATFORM.height_m - hz).abs() < 5e-3, "{p:?}");
    let v = step.observation.velocity_m_s;
    assert!(
        v.iter().all(|x| x.abs() < env.config().rest_speed_m_s),
        "{v:?}"
    );
    assert!(step.info.on_platform);
    assert_eq!(step.reward, 1.0);
    // Further steps need a reset.
    let mut env = env;
    assert!(env.step(&Command::MOTORS_OFF).is_err());
}

#[test]
fn rests_on_the_ground_beside_the_platform() {
    let (step, env) = sink([2.0, 2.0, 2.0]);
    assert_eq!(step.info.end, Some(EndReason::Rest));
    assert!(
        step.info.contact.ground && !step.info.contact.platform,
        "{:?}",
        step.info
    );
    assert!(step.info.lowest_point_z_m.abs() < 5e-3, "{:?}", step.info);
    assert!(!step.info.on_platform);
    assert_eq!(step.reward, 0.0);
    assert!(env.drone_pose().position_m[2] < PLATFORM.height_m);
}
