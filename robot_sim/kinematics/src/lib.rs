//! # The Franka Panda's kinematics, without MuJoCo
//!
//! Kinematics from Franka's published modified Denavit-Hartenberg parameters (Craig's
//! convention, Franka "control parameters" documentation; the same numbers are quoted by the
//! Robotics Toolbox's `models.DH.Panda` and the `franka_rust` crate). The transform from frame
//! `i-1` to frame `i` is
//!
//! ```text
//! T(i-1, i) = RotX(alpha_{i-1}) * TransX(a_{i-1}) * RotZ(theta_i) * TransZ(d_i)
//! ```
//!
//! with `theta_i = q_i` for the seven revolute joints and a fixed flange row (`theta = 0`).
//! The simulated arm (`robot_sim`, whose MJCF is generated from the same table) and the tools
//! that must not link MuJoCo (the `lfd` command line's live view and its exports) share it.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use std::f64::consts::FRAC_PI_2;

/// Number of arm joints.
pub const N_JOINTS: usize = 7;

/// One row of the modified DH table (Craig's convention): `a_{i-1}` and `alpha_{i-1}` place the
/// joint axis relative to the previous frame, `d_i` is the offset along the joint axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DhRow {
    /// Link length `a_{i-1}` along the previous x axis (metres).
    pub a_metres: f64,
    /// Link offset `d_i` along the joint axis (metres).
    pub d_metres: f64,
    /// Link twist `alpha_{i-1}` about the previous x axis (radians).
    pub alpha_rad: f64,
}

impl DhRow {
    /// The frame `i` in frame `i-1` for joint angle `theta_rad`.
    pub fn transform(&self, theta_rad: f64) -> Isometry3<f64> {
        let rot_x = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), self.alpha_rad);
        let rot_z = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), theta_rad);
        Isometry3::from_parts(Translation3::new(self.a_metres, 0.0, 0.0), rot_x)
            * Isometry3::from_parts(Translation3::new(0.0, 0.0, self.d_metres), rot_z)
    }
}

const fn row(a_metres: f64, d_metres: f64, alpha_rad: f64) -> DhRow {
    DhRow {
        a_metres,
        d_metres,
        alpha_rad,
    }
}

/// Franka Panda modified DH table: joints 1-7, then the flange (fixed, `theta = 0`).
pub const PANDA_DH: [DhRow; N_JOINTS + 1] = [
    row(0.0, 0.333, 0.0),
    row(0.0, 0.0, -FRAC_PI_2),
    row(0.0, 0.316, FRAC_PI_2),
    row(0.0825, 0.0, FRAC_PI_2),
    row(-0.0825, 0.384, -FRAC_PI_2),
    row(0.0, 0.0, FRAC_PI_2),
    row(0.088, 0.0, FRAC_PI_2),
    row(0.0, 0.107, 0.0),
];

/// Lower joint position limits (radians).
pub const Q_MIN_RAD: [f64; N_JOINTS] = [
    -2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973,
];
/// Upper joint position limits (radians).
pub const Q_MAX_RAD: [f64; N_JOINTS] = [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973];
/// Joint velocity limits (radians per second).
pub const DQ_MAX_RAD_PER_SEC: [f64; N_JOINTS] = [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61];
/// Joint acceleration limits (radians per second squared).
pub const DDQ_MAX_RAD_PER_SEC2: [f64; N_JOINTS] = [15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0];
/// Joint torque limits (newton metres).
pub const TAU_MAX_NEWTON_METRES: [f64; N_JOINTS] = [87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0];

/// A comfortable posture (radians): flange pointing down, about 0.3 m in front of the base.
pub const Q_HOME_RAD: [f64; N_JOINTS] = [
    0.0,
    -std::f64::consts::FRAC_PI_4,
    0.0,
    -3.0 * std::f64::consts::FRAC_PI_4,
    0.0,
    FRAC_PI_2,
    std::f64::consts::FRAC_PI_4,
];

/// The frames of links 1..7 and of the flange in the base frame, for joint angles `q_rad`.
///
/// Element `i` (0-based) is frame `i + 1` of the DH table; element 7 is the flange.
pub fn forward_kinematics(q_rad: &[f64; N_JOINTS]) -> [Isometry3<f64>; N_JOINTS + 1] {
    let mut frames = [Isometry3::identity(); N_JOINTS + 1];
    let mut base_from_frame = Isometry3::identity();
    for (i, dh) in PANDA_DH.iter().enumerate() {
        let theta = if i < N_JOINTS { q_rad[i] } else { 0.0 };
        base_from_frame *= dh.transform(theta);
        frames[i] = base_from_frame;
    }
    frames
}

/// The end-effector (peg tip) pose in the base frame: the flange times [`flange_from_ee`].
pub fn ee_pose(q_rad: &[f64; N_JOINTS]) -> Isometry3<f64> {
    forward_kinematics(q_rad)[N_JOINTS] * flange_from_ee()
}

/// Whether `q_rad` lies within the joint position limits.
pub fn within_limits(q_rad: &[f64; N_JOINTS]) -> bool {
    q_rad
        .iter()
        .zip(Q_MIN_RAD.iter().zip(Q_MAX_RAD.iter()))
        .all(|(q, (lo, hi))| q >= lo && q <= hi)
}

/// Length of the peg the hand holds (metres): from its tip, at the end effector, up the
/// end effector's -z axis.
pub const PEG_LENGTH_METRES: f64 = 0.09;
/// Distance from the flange to the peg tip along the flange's z axis (metres).
pub const EE_OFFSET_METRES: f64 = 0.15;
/// Rotation of the hand about the flange's z axis (radians), as on the real robot.
pub const HAND_YAW_RAD: f64 = -std::f64::consts::FRAC_PI_4;

/// The pose of the `ee` site (peg tip) in the flange frame.
pub fn flange_from_ee() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(0.0, 0.0, EE_OFFSET_METRES),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), HAND_YAW_RAD),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zero_posture_flange_is_the_sum_of_the_link_lengths() {
        // At q = 0 the arm is straight up: x = a4 + a5 + a7, z = d1 + d3 + d5 - d_flange,
        // and the flange's z axis points down.
        let flange = forward_kinematics(&[0.0; N_JOINTS])[N_JOINTS];
        let p = flange.translation.vector;
        assert!((p - Vector3::new(0.088, 0.0, 0.333 + 0.316 + 0.384 - 0.107)).norm() < 1e-12);
        let z_axis = flange.rotation * Vector3::z();
        assert!((z_axis - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-12);
        assert!(
            !within_limits(&[0.0; N_JOINTS]),
            "q4 = 0 is outside its range"
        );
        assert!(within_limits(&Q_HOME_RAD));
    }
}
