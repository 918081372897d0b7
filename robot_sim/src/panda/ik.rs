//! Inverse kinematics of the peg tip from the DH model (no simulator needed).
//!
//! Damped least squares on the geometric Jacobian of [`super::ee_pose`]: for revolute joint `i`
//! with axis `z_i` through `o_i` (frame `i` of the DH table), `J_i = [z_i x (p - o_i); z_i]`. Each
//! iteration solves `dq = J^T (J J^T + lambda^2 I)^-1 [p_t - p; log(R_t R^T)]`, limits the step
//! to [`IK_STEP_MAX_RAD`] and clamps `q` to the joint limits less [`IK_LIMIT_MARGIN_RAD`].

use super::{N_JOINTS, Q_MAX_RAD, Q_MIN_RAD, ee_pose, forward_kinematics};
use nalgebra::{Isometry3, SMatrix, SVector, Vector3};

/// Largest joint change per iteration (radians).
pub const IK_STEP_MAX_RAD: f64 = 0.2;
/// Solutions stay this far inside the joint limits (radians).
pub const IK_LIMIT_MARGIN_RAD: f64 = 0.05;
/// Position tolerance of a converged solution (metres).
pub const IK_POSITION_TOL_METRES: f64 = 1e-4;
/// Orientation tolerance of a converged solution (radians).
pub const IK_ORIENTATION_TOL_RAD: f64 = 1e-3;
const IK_LAMBDA: f64 = 0.02;
const IK_MAX_ITERATIONS: usize = 300;

/// The 6x7 geometric Jacobian of the peg tip (linear rows first), base frame.
pub fn ee_jacobian(q_rad: &[f64; N_JOINTS]) -> SMatrix<f64, 6, N_JOINTS> {
    let frames = forward_kinematics(q_rad);
    let p = ee_pose(q_rad).translation.vector;
    let mut jac = SMatrix::<f64, 6, N_JOINTS>::zeros();
    for (i, frame) in frames.iter().take(N_JOINTS).enumerate() {
        let z = frame.rotation * Vector3::z();
        let o = frame.translation.vector;
        jac.fixed_view_mut::<3, 1>(0, i)
            .copy_from(&z.cross(&(p - o)));
        jac.fixed_view_mut::<3, 1>(3, i).copy_from(&z);
    }
    jac
}

/// Position (metres) and orientation (radians) errors of the tip at `q_rad` from `target`.
pub fn pose_error(q_rad: &[f64; N_JOINTS], target: &Isometry3<f64>) -> (f64, f64) {
    let pose = ee_pose(q_rad);
    (
        (target.translation.vector - pose.translation.vector).norm(),
        (target.rotation * pose.rotation.inverse()).angle(),
    )
}

/// Joint angles placing the peg tip at `target` (base frame), starting from `q_init_rad`; `None`
/// if the iteration does not reach the tolerances within the joint limits.
pub fn solve(target: &Isometry3<f64>, q_init_rad: &[f64; N_JOINTS]) -> Option<[f64; N_JOINTS]> {
    let mut q = *q_init_rad;
    for _ in 0..IK_MAX_ITERATIONS {
        let pose = ee_pose(&q);
        let mut e = SVector::<f64, 6>::zeros();
        let ep = target.translation.vector - pose.translation.vector;
        let er = (target.rotation * pose.rotation.inverse()).scaled_axis();
        if ep.norm() < IK_POSITION_TOL_METRES && er.norm() < IK_ORIENTATION_TOL_RAD {
            return Some(q);
        }
        e.fixed_rows_mut::<3>(0).copy_from(&ep);
        e.fixed_rows_mut::<3>(3).copy_from(&er);
        let jac = ee_jacobian(&q);
        let jjt = jac * jac.transpose() + SMatrix::<f64, 6, 6>::identity() * IK_LAMBDA.powi(2);
        let mut dq = jac.transpose() * jjt.cholesky()?.solve(&e);
        let largest = dq.amax();
        if largest > IK_STEP_MAX_RAD {
            dq *= IK_STEP_MAX_RAD / largest;
        }
        for j in 0..N_JOINTS {
            q[j] = (q[j] + dq[j]).clamp(
                Q_MIN_RAD[j] + IK_LIMIT_MARGIN_RAD,
                Q_MAX_RAD[j] - IK_LIMIT_MARGIN_RAD,
            );
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::panda::Q_HOME_RAD;
    use nalgebra::{Translation3, UnitQuaternion};

    #[test]
    fn jacobian_matches_finite_differences() {
        let q = [0.3, -0.5, 0.2, -2.0, 0.1, 1.8, 0.5];
        let jac = ee_jacobian(&q);
        let h = 1e-6;
        for j in 0..N_JOINTS {
            let mut qp = q;
            qp[j] += h;
            let dp = (ee_pose(&qp).translation.vector - ee_pose(&q).translation.vector) / h;
            assert!(
                (dp - jac.fixed_view::<3, 1>(0, j)).norm() < 1e-5,
                "joint {j}"
            );
        }
    }

    #[test]
    fn solves_a_reachable_pose_to_tolerance() {
        let home = ee_pose(&Q_HOME_RAD);
        let target = Isometry3::from_parts(
            Translation3::from(home.translation.vector + Vector3::new(0.1, -0.15, -0.1)),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.3) * home.rotation,
        );
        let q = solve(&target, &Q_HOME_RAD).expect("reachable");
        let (ep, er) = pose_error(&q, &target);
        assert!(ep < IK_POSITION_TOL_METRES && er < IK_ORIENTATION_TOL_RAD);
        let far = Isometry3::from_parts(Translation3::new(2.0, 0.0, 0.5), home.rotation);
        assert!(solve(&far, &Q_HOME_RAD).is_none(), "2 m is out of reach");
    }
}
