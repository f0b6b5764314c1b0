//! The success label agrees with the final pose, recomputed here from the box's eight
//! corners: success exactly when the lowest corner is within the touch tolerance above
//! the platform's top and the centre is over its face. Over a mixed population both
//! outcomes occur, successes end at rest on the platform, and no failure does.

use smcd_sim::drone::{DatasetConfig, DroneDataset, EndReason, Pose};

fn lowest_corner_z(pose: &Pose, half_extents_m: [f32; 3]) -> f32 {
    let [x, y, z, w] = pose.orientation_xyzw;
    // Third row of the rotation matrix: the world z of each body axis.
    let row = [
        2.0 * (x * z - w * y),
        2.0 * (y * z + w * x),
        1.0 - 2.0 * (x * x + y * y),
    ];
    let mut lowest = f32::INFINITY;
    for corner in 0..8 {
        let sign = |k: usize| if corner >> k & 1 == 1 { 1.0 } else { -1.0 };
        let dz: f32 = (0..3).map(|k| sign(k) * half_extents_m[k] * row[k]).sum();
        lowest = lowest.min(pose.position_m[2] + dz);
    }
    lowest
}

#[test]
fn success_is_the_final_pose_on_the_platform() {
    let config = DatasetConfig {
        n_known_operators: 16,
        n_unknown_operators: 4,
        train_per_operator: 2,
        heldout_per_operator: 1,
        unknown_per_operator: 2,
        seed: 11,
        ..Default::default()
    };
    let data = DroneDataset::generate(&config, &|_, _| {}).unwrap();
    let half = config.env.airframe.collider_half_extents_m;
    let tol = config.env.touch_tolerance_m;
    let (mut landed, mut missed) = (0, 0);
    for t in data.trajectories() {
        let pf = &t.scenario.platform;
        let lowest = lowest_corner_z(&t.final_pose, half);
        assert!(
            (lowest - t.final_lowest_point_z_m).abs() < 1e-4,
            "{lowest} vs {}",
            t.final_lowest_point_z_m
        );
        let p = t.final_pose.position_m;
        let expected = lowest <= pf.height_m + tol && pf.contains_xy([p[0], p[1]]);
        assert_eq!(t.success, expected, "{t:?}");
        if t.success {
            landed += 1;
            assert_eq!(t.end, EndReason::Rest, "{t:?}");
            assert!(t.landing_quality >= 0.5);
        } else {
            missed += 1;
            assert_eq!(t.landing_quality, 0.0);
        }
    }
    assert!(
        landed > 0 && missed > 0,
        "both outcomes: {landed} landed, {missed} missed"
    );
}
