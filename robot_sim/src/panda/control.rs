//! The control laws of [`super::PandaSim`], as pure functions of the arm's state.
//!
//! Every physics step (1 kHz) computes joint torques `tau` (newton metres, clamped to
//! [`TAU_MAX_NEWTON_METRES`](super::TAU_MAX_NEWTON_METRES) by the simulator) for the motors from
//! the current [`Command`](super::Command):
//!
//! - **Joint velocity** (`x = q`, `u = dq`, [`joint_velocity_torque`]): `dq_d` is clamped to
//!   [`DQ_MAX_RAD_PER_SEC`], its rate of change to [`DDQ_MAX_RAD_PER_SEC2`], and to a braking
//!   envelope `|dq_d| <= sqrt(2 ddq_max d)` with `d` the distance to the position limit (less
//!   [`LIMIT_MARGIN_RAD`]), so that every joint stops at its limits. A joint reference `q_r`
//!   integrates `dq_d`. Computed torque:
//!   `tau = M (ddq_d + Kp (q_r - q) + Kd (dq_d - dq)) + b(q, dq) + D dq`, with `M` the joint-space
//!   inertia, `b` MuJoCo's `qfrc_bias` (Coriolis, centrifugal, gravity) and `D` the joint damping.
//! - **Cartesian linear velocity** of the peg tip with the orientation held at the one it had when
//!   the mode was entered ([`differential_ik`]): damped least squares differential IK
//!   `dq = J^T (J J^T + lambda^2 I)^-1 [v_d + Kx (x_r - x); Kr log(R_r R^T)]` with the 6x7 site
//!   Jacobian `J`, `x_r` integrating `v_d`; joints at a position limit that `dq` would push further
//!   are removed from `J` and the solve repeated; `dq` is then scaled down uniformly to the velocity
//!   limits (keeping its direction) and tracked by the joint velocity law.
//! - **Cartesian force** `F` at the peg tip ([`force_torque`]): `tau = J_p^T F + b(q, dq) + D dq +
//!   J_r^T (Kr log(R_r R^T) - Dr w) - Dx J_p^T v + N (Kn (q_0 - q) - Dn dq)`: the commanded force
//!   with gravity, Coriolis and joint damping compensation (as in the joint velocity law), plus an
//!   orientation hold, a light translational damping (zero at rest, so the static force is
//!   exactly `F`) and a posture term in the null space of `J`, with the exact orthogonal projector
//!   `N = I - J^+ J` (`J^+ = J^T (J J^T)^-1` by Cholesky away from singularities, the SVD near
//!   them, [`null_space_projector`]): `(J^T)^+ N = 0`, so the posture term adds no static force at
//!   the tip however far the arm drifts from `q_0` (a damped least squares projector
//!   `I - J^T (J J^T + lambda^2 I)^-1 J` leaks; with it and the joint damping uncompensated,
//!   sliding 2 cm/s along +x on the wiping board lost 0.43 N of the pushed force).
//!
//! The MuJoCo quantities (`M`, `b`, `J`, the tip pose) are passed in as arguments; the laws'
//! internal references live in [`Refs`].

use super::mjcf::JOINT_DAMPING;
use super::sim::StepInfo;
use super::{DDQ_MAX_RAD_PER_SEC2, DQ_MAX_RAD_PER_SEC, N_JOINTS, Q_MAX_RAD, Q_MIN_RAD};
use nalgebra::{Matrix3, Rotation3, SMatrix, SVector, UnitQuaternion, Vector3};

/// A joint-space vector.
pub type Vec7 = SVector<f64, N_JOINTS>;
/// The 6x7 site Jacobian (linear rows first).
pub type Jac6 = SMatrix<f64, 6, N_JOINTS>;
/// A joint-space matrix (e.g. the inertia `M`).
pub type Mat7 = SMatrix<f64, N_JOINTS, N_JOINTS>;

/// Joint reference kept this far inside the position limits (radians).
pub const LIMIT_MARGIN_RAD: f64 = 0.01;
/// Largest peg-tip speed accepted in the Cartesian velocity mode (metres per second; Franka's
/// published Cartesian velocity limit).
pub const CARTESIAN_SPEED_MAX_METRES_PER_SEC: f64 = 1.7;
/// Largest end-effector force accepted in the force mode (newtons).
pub const FORCE_MAX_NEWTONS: f64 = 60.0;

/// Joint velocity law: proportional gain (1/s^2) and derivative gain (1/s), critically damped.
const KP_JOINT: f64 = 900.0;
const KD_JOINT: f64 = 60.0;
/// The joint reference never leads the measured position by more than this (radians).
const MAX_TRACKING_ERROR_RAD: f64 = 0.2;
/// Differential IK: damping (metres), position and orientation feedback gains (1/s).
const DLS_LAMBDA: f64 = 0.05;
const KX_CART: f64 = 20.0;
const KR_CART: f64 = 20.0;
/// Differential IK: the position reference leads the tip by at most this (metres).
const X_REF_LEAD_MAX_METRES: f64 = 0.02;
/// Force mode: orientation stiffness (N m/rad) and damping (N m s/rad), translational damping
/// (N s/m), null-space posture stiffness (N m/rad) and damping (N m s/rad).
const KR_FORCE: f64 = 30.0;
const DR_FORCE: f64 = 2.0;
const DX_FORCE: f64 = 10.0;
const KN_FORCE: f64 = 5.0;
const DN_FORCE: f64 = 1.0;
/// Singular values of the site Jacobian below this count as zero in the null-space projector.
const NULL_SPACE_SV_MIN: f64 = 1e-6;
/// Force mode: the null-space projector is solved through the Cholesky factor of `J J^T` while
/// every diagonal entry of the factor exceeds this fraction of the largest (condition number of
/// `J J^T` below about 1e6); otherwise through the SVD.
const CHOLESKY_RATIO_MIN: f64 = 1e-3;

/// The internal references of the active control mode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Refs {
    /// Joint position reference `q_r` (radians).
    pub q_ref: Vec7,
    /// The previous step's desired joint velocity (radians per second).
    pub dq_d_prev: Vec7,
    /// Tip position reference `x_r` (world, metres).
    pub x_ref: Vector3<f64>,
    /// Tip orientation reference `R_r` (world from tip).
    pub rot_ref: UnitQuaternion<f64>,
    /// Force mode: the null-space posture `q_0` (radians).
    pub q_posture: Vec7,
}

impl Refs {
    /// References holding the current state: `q_r = q_0 = q`, `dq_d = dq`, `x_r = x`, `R_r = R`.
    pub fn hold(q: Vec7, dq: Vec7, x: Vector3<f64>, rot: &Matrix3<f64>) -> Self {
        Refs {
            q_ref: q,
            dq_d_prev: dq,
            x_ref: x,
            rot_ref: rotation(rot),
            q_posture: q,
        }
    }
}

/// The unit quaternion of a rotation matrix.
pub fn rotation(rot: &Matrix3<f64>) -> UnitQuaternion<f64> {
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*rot))
}

/// The orientation error `log(R_r R^T)` as a rotation vector (world frame, radians).
pub fn orientation_error(refs: &Refs, rot: &Matrix3<f64>) -> Vector3<f64> {
    (refs.rot_ref * rotation(rot).inverse()).scaled_axis()
}

/// The joint velocity law (module docs): the torque tracking `dq_d` (before the torque limits);
/// updates `refs.q_ref` and `refs.dq_d_prev`. `mass` is `M`, `bias` is `b(q, dq)`.
#[allow(clippy::too_many_arguments)]
pub fn joint_velocity_torque(
    refs: &mut Refs,
    mut dq_d: Vec7,
    q: &Vec7,
    dq: &Vec7,
    mass: &Mat7,
    bias: &Vec7,
    dt_secs: f64,
    info: &mut StepInfo,
) -> Vec7 {
    let prev = refs.dq_d_prev;
    for j in 0..N_JOINTS {
        let lo = Q_MIN_RAD[j] + LIMIT_MARGIN_RAD;
        let hi = Q_MAX_RAD[j] - LIMIT_MARGIN_RAD;
        let acc = DDQ_MAX_RAD_PER_SEC2[j];
        let dv = acc * dt_secs;
        dq_d[j] = dq_d[j].clamp(prev[j] - dv, prev[j] + dv);
        // Braking envelope: the joint can always stop before its limit at `acc`.
        let r = refs.q_ref[j];
        let up = (2.0 * acc * (hi - r).max(0.0)).sqrt();
        let down = -(2.0 * acc * (r - lo).max(0.0)).sqrt();
        if dq_d[j] > up || dq_d[j] < down {
            info.at_position_limit = true;
            dq_d[j] = dq_d[j].clamp(down, up);
        }
        let r = (r + dq_d[j] * dt_secs).clamp(lo, hi);
        refs.q_ref[j] = r.clamp(q[j] - MAX_TRACKING_ERROR_RAD, q[j] + MAX_TRACKING_ERROR_RAD);
    }
    let ddq_ff = (dq_d - prev) / dt_secs;
    refs.dq_d_prev = dq_d;
    let acc = ddq_ff + (refs.q_ref - q) * KP_JOINT + (dq_d - dq) * KD_JOINT;
    mass * acc + bias + Vec7::from(JOINT_DAMPING).component_mul(dq)
}

/// Differential IK (module docs): the joint velocities for the tip velocity `v` (world, metres
/// per second) at tip position `x` and orientation `rot` with site Jacobian `jac`; updates
/// `refs.x_ref`.
#[allow(clippy::too_many_arguments)]
pub fn differential_ik(
    refs: &mut Refs,
    v: Vector3<f64>,
    x: &Vector3<f64>,
    rot: &Matrix3<f64>,
    jac: &Jac6,
    q: &Vec7,
    dt_secs: f64,
    info: &mut StepInfo,
) -> Vec7 {
    refs.x_ref += v * dt_secs;
    // Keep the position reference within reach of the tip (e.g. when blocked by a contact).
    let lead = refs.x_ref - x;
    if lead.norm() > X_REF_LEAD_MAX_METRES {
        refs.x_ref = x + lead * (X_REF_LEAD_MAX_METRES / lead.norm());
    }
    let mut task = SVector::<f64, 6>::zeros();
    task.fixed_rows_mut::<3>(0)
        .copy_from(&(v + (refs.x_ref - x) * KX_CART));
    task.fixed_rows_mut::<3>(3)
        .copy_from(&(orientation_error(refs, rot) * KR_CART));
    let mut active = [true; N_JOINTS];
    let mut dq = Vec7::zeros();
    for _ in 0..N_JOINTS {
        let mut j_active = *jac;
        for (c, on) in active.iter().enumerate() {
            if !on {
                j_active.column_mut(c).fill(0.0);
            }
        }
        dq = dls_solve(&j_active, &task);
        let mut changed = false;
        for c in 0..N_JOINTS {
            let at_lo = q[c] <= Q_MIN_RAD[c] + 2.0 * LIMIT_MARGIN_RAD && dq[c] < 0.0;
            let at_hi = q[c] >= Q_MAX_RAD[c] - 2.0 * LIMIT_MARGIN_RAD && dq[c] > 0.0;
            if active[c] && (at_lo || at_hi) {
                active[c] = false;
                changed = true;
            }
        }
        if !changed {
            break;
        }
        info.at_position_limit = true;
    }
    // Uniform scaling to the velocity limits keeps the direction of the tip's motion.
    let ratio = (0..N_JOINTS)
        .map(|c| dq[c].abs() / DQ_MAX_RAD_PER_SEC[c])
        .fold(0.0, f64::max);
    if ratio > 1.0 {
        info.command_clamped = true;
        dq /= ratio;
    }
    dq
}

/// The force law (module docs): the torque applying `f` (world, newtons) at the tip, with the
/// site Jacobian `jac`, tip orientation `rot` and `bias` `b(q, dq)`.
pub fn force_torque(
    refs: &Refs,
    f: Vector3<f64>,
    jac: &Jac6,
    rot: &Matrix3<f64>,
    q: &Vec7,
    dq: &Vec7,
    bias: &Vec7,
) -> Vec7 {
    let jp = jac.fixed_rows::<3>(0);
    let jr = jac.fixed_rows::<3>(3);
    let v = jp * dq;
    let w = jr * dq;
    let torque_rot = orientation_error(refs, rot) * KR_FORCE - w * DR_FORCE;
    let posture = (refs.q_posture - q) * KN_FORCE - dq * DN_FORCE;
    jp.transpose() * (f - v * DX_FORCE)
        + jr.transpose() * torque_rot
        + bias
        + Vec7::from(JOINT_DAMPING).component_mul(dq)
        + null_space_projector(jac) * posture
}

/// The orthogonal projector `I - J^+ J` onto the null space of `J`. A torque `N tau` has
/// `(J^T)^+ N tau = 0`: no static wrench at the tip.
///
/// This runs at every physics step in force mode. Away from singularities, `J` has full row
/// rank and `J^+ = J^T (J J^T)^-1`, solved with the Cholesky factor `L` of the (undamped)
/// `J J^T`; when a diagonal entry of `L` falls below `CHOLESKY_RATIO_MIN` (1e-3) times the largest,
/// `J J^T` is too ill-conditioned for that, and the projector comes from the SVD, whose
/// singular values below `NULL_SPACE_SV_MIN` (1e-6) count as zero, so it stays exact there too.
pub fn null_space_projector(jac: &Jac6) -> Mat7 {
    let identity = Mat7::identity();
    if let Some(ch) = (jac * jac.transpose()).cholesky() {
        let l_diag = ch.l_dirty().diagonal();
        if l_diag.min() > CHOLESKY_RATIO_MIN * l_diag.max() {
            return identity - jac.transpose() * ch.solve(jac);
        }
    }
    let svd = jac.transpose().svd(true, false);
    let u = svd.u.expect("SVD computed with U");
    let mut null = identity;
    for (i, sv) in svd.singular_values.iter().enumerate() {
        if *sv > NULL_SPACE_SV_MIN {
            let col = u.column(i);
            null -= col * col.transpose();
        }
    }
    null
}

/// Damped least squares: `J^T (J J^T + lambda^2 I)^-1 e` (zero if the system cannot be solved).
pub fn dls_solve(jac: &Jac6, task: &SVector<f64, 6>) -> Vec7 {
    let jjt = jac * jac.transpose() + SMatrix::<f64, 6, 6>::identity() * DLS_LAMBDA.powi(2);
    match jjt.cholesky() {
        Some(ch) => jac.transpose() * ch.solve(task),
        None => Vec7::zeros(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `I - U U^T` over the SVD's left singular vectors of `J^T` above the cut-off: the
    /// reference projector.
    fn svd_projector(jac: &Jac6) -> SMatrix<f64, N_JOINTS, N_JOINTS> {
        let svd = jac.transpose().svd(true, false);
        let u = svd.u.unwrap();
        let mut null = SMatrix::<f64, N_JOINTS, N_JOINTS>::identity();
        for (i, sv) in svd.singular_values.iter().enumerate() {
            if *sv > NULL_SPACE_SV_MIN {
                null -= u.column(i) * u.column(i).transpose();
            }
        }
        null
    }

    fn check_projector(jac: &Jac6, what: &str) {
        let n = null_space_projector(jac);
        let reference = svd_projector(jac);
        assert!(
            (n - reference).amax() < 1e-9,
            "{what}: differs from the SVD projector"
        );
        assert!((n * n - n).amax() < 1e-9, "{what}: not idempotent");
        assert!((n - n.transpose()).amax() < 1e-12, "{what}: not symmetric");
        assert!((jac * n).amax() < 1e-9, "{what}: J N != 0");
    }

    #[test]
    fn null_space_projector_is_exact_at_full_rank_and_at_a_singularity() {
        // A full-rank Jacobian (the Cholesky path).
        let full =
            Jac6::from_fn(|i, j| ((i * 7 + j) as f64 * 0.7).sin() + if i == j { 1.0 } else { 0.0 });
        check_projector(&full, "full rank");
        // Two equal rows: rank 5, J J^T singular (the SVD path).
        let mut singular = full;
        let row = singular.row(0).into_owned();
        singular.set_row(1, &row);
        check_projector(&singular, "rank 5");
        let n = null_space_projector(&singular);
        assert!(
            (n.trace() - 2.0).abs() < 1e-9,
            "rank 5 leaves a 2-D null space"
        );
    }
}
