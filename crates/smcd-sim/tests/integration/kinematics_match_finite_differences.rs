//! The two-link forward kinematics has the textbook values, and its analytic Jacobian
//! (f64 and f32 entry points) matches central finite differences of the kinematics.

use smcd_core::rng::Rng;
use smcd_sim::LinkLengths;

#[test]
fn forward_kinematics_known_values() {
    let arm = LinkLengths::new(0.7, 1.3);
    let x = arm.end_effector([0.0, 0.0]);
    assert!((x[0] - 2.0).abs() < 1e-15 && x[1].abs() < 1e-15);
    let x = arm.end_effector([std::f64::consts::FRAC_PI_2, -std::f64::consts::FRAC_PI_2]);
    assert!(
        (x[0] - 1.3).abs() < 1e-12 && (x[1] - 0.7).abs() < 1e-12,
        "{x:?}"
    );
    let x = arm.end_effector([0.3, std::f64::consts::PI]);
    let reach = (x[0] * x[0] + x[1] * x[1]).sqrt();
    assert!(
        (reach - 0.6).abs() < 1e-12,
        "folded arm reaches |l1 - l2|, got {reach}"
    );
}

#[test]
fn jacobian_matches_central_differences() {
    let mut rng = Rng::from_seed(7);
    let h = 1e-6;
    for _ in 0..500 {
        let arm = LinkLengths::new(0.3 + 1.4 * rng.uniform(), 0.3 + 1.4 * rng.uniform());
        let q = [
            (rng.uniform() * 2.0 - 1.0) * 4.0,
            (rng.uniform() * 2.0 - 1.0) * 4.0,
        ];
        let j = arm.jacobian(q);
        for c in 0..2 {
            let (mut qp, mut qm) = (q, q);
            qp[c] += h;
            qm[c] -= h;
            let (xp, xm) = (arm.end_effector(qp), arm.end_effector(qm));
            for r in 0..2 {
                let fd = (xp[r] - xm[r]) / (2.0 * h);
                assert!(
                    (j[r][c] - fd).abs() < 1e-8,
                    "J[{r}][{c}] = {} vs fd {fd} at {q:?}",
                    j[r][c]
                );
            }
        }
        // f32 entry points: same values, row-major.
        let qf = [q[0] as f32, q[1] as f32];
        let jf = arm.jacobian_f32(&qf);
        let j64 = arm.jacobian([f64::from(qf[0]), f64::from(qf[1])]);
        let xf = arm.end_effector_f32(&qf);
        let x64 = arm.end_effector([f64::from(qf[0]), f64::from(qf[1])]);
        for r in 0..2 {
            assert_eq!(xf[r], x64[r] as f32);
            for c in 0..2 {
                assert_eq!(jf[2 * r + c], j64[r][c] as f32);
            }
        }
    }
}

#[test]
fn jacobian_determinant_is_l1_l2_sin_q2() {
    let arm = LinkLengths::new(0.8, 1.2);
    for &(q1, q2) in &[(0.1, 0.5), (-2.0, 1.4), (3.0, -0.2), (0.0, 0.0)] {
        let j = arm.jacobian([q1, q2]);
        let det = j[0][0] * j[1][1] - j[0][1] * j[1][0];
        assert!((det - 0.8 * 1.2 * f64::sin(q2)).abs() < 1e-12);
    }
}
