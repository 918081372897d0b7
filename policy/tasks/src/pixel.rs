//! Peg-in-hole control in pixel space: the linearised dynamics
//! `x_{t+1} = x_t + dt J(x_ee) u_t` (`x` the 4 pixel displacements, `u` the tip velocity,
//! `J` the 4x3 Jacobian of the calibration model), re-linearised at every step, and the two
//! model-based experts on it.
//!
//! # Conservative policy with a tall `B`: a discounted LQR
//!
//! `B = dt J` is 4x3: one direction of the pixel space (locally, the normal of the 3-D
//! manifold of pixel pairs that one point seen by two cameras can make, the epipolar
//! constraint) cannot be controlled, and with `A = I` it is not stable either, so the
//! undiscounted DARE has no solution (its cost grows without bound along that direction; the
//! doubling of `policy::ConservativePolicy` fails there). The conservative expert solves the
//! discounted problem instead, `min Σ_t γ^t (1/2 (x_t - x*)' Q (x_t - x*) + 1/2 u_t' R u_t)`,
//! which is the standard DARE for `Ã = √γ I`, `B̃ = √γ B`:
//!
//! ```text
//! P = Q + γ P - γ² P B (R + γ B'PB)⁻¹ B' P,     K = (R + γ B'PB)⁻¹ γ B' P,
//! p(u | x) = N(-K (x - x*), (R + γ B'PB)⁻¹),
//! ```
//!
//! with `(x*, Q)` the local quadratic model of `-log p(x | X)` (rebuilt at every step around
//! the current `x`): `policy::ConservativePolicy::with_discount(γ)`, whose dynamics are
//! replaced by `B = dt J(x_ee)` at every step (`set_dynamics`). `γ` is [`PIXEL_CS_DISCOUNT`].
//! The tests check it against an independent stack-allocated doubling here.
//!
//! # Optimal control: the final-state LQT in closed form
//!
//! The LQT whose only state cost is `1/2 (x_T - μ_f)' Σ_f⁻¹ (x_T - μ_f)` has, for `A = I`
//! and a `B` held over the remaining horizon, the value matrices `P_T = Σ_f⁻¹` and
//! `P_t = (P_{t+1}⁻¹ + G)⁻¹` (Woodbury on the Riccati step), i.e.
//!
//! ```text
//! P_{t+1} = (Σ_f + (T - t - 1) G)⁻¹,   G = B R⁻¹ B',
//! H_t = R + B' P_{t+1} B,   K_t = H_t⁻¹ B' P_{t+1},   p(u_t | x_t) = N(-K_t (x_t - μ_f), H_t⁻¹),
//! ```
//!
//! (`μ_f` is an equilibrium of `x' = x + Bu`, so the feedforward is `K_t μ_f`), which equals
//! `policy::optimal_control_policy` on the same problem (a test checks it) for the cost of one
//! 4x4 Cholesky instead of a `T`-step recursion. Re-solving over the remaining horizon at every
//! step with the current `B` is then free. Past the horizon (`t >= T`) the law of the last step,
//! `P_{t+1} = Σ_f⁻¹` (a one-step horizon), is kept: it keeps pulling to `μ_f` with its
//! largest precision.

use nalgebra::{Matrix3, Matrix3x4, Matrix4, Matrix4x3};

/// The discount `γ` of the pixel-space conservative policy (about 2 s of look-ahead at
/// 50 Hz, `1/(1-γ)` steps).
pub const PIXEL_CS_DISCOUNT: f64 = 0.99;

/// The OC expert's control cost is this times the task model's `control_cost`.
pub const OC_CONTROL_COST_SCALE: f64 = 1.0;

/// Relative tolerance of the doubling on the change of `H_j`.
#[cfg(test)]
const TOLERANCE: f64 = 1e-12;
/// Doublings at most (`2^60` Riccati steps).
#[cfg(test)]
const MAX_DOUBLINGS: usize = 60;

/// A Gaussian feedback law `N(-K (x - x_ref), H⁻¹)`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Law {
    /// `K` (3x4).
    pub gain: Matrix3x4<f64>,
    /// `H` (3x3).
    pub precision: Matrix3<f64>,
}

fn symmetrised4(m: Matrix4<f64>) -> Matrix4<f64> {
    (m + m.transpose()) * 0.5
}

/// The discounted LQR law for `x' = x + B u` with state cost `Q` and control cost `R`
/// (see the module docs); `None` when the doubling breaks down or does not converge. The
/// controller uses `policy::ConservativePolicy::with_discount`, which solves the same problem;
/// this stack-allocated solver is the tests' independent reference for it.
#[cfg(test)]
pub(crate) fn discounted_lqr(
    b: &Matrix4x3<f64>,
    r: &Matrix3<f64>,
    r_inv: &Matrix3<f64>,
    q: &Matrix4<f64>,
    gamma: f64,
) -> Option<Law> {
    let mut ak = Matrix4::<f64>::identity() * gamma.sqrt();
    let mut gk = symmetrised4(b * r_inv * b.transpose() * gamma);
    let mut hk = *q;
    let mut converged = false;
    for _ in 0..MAX_DOUBLINGS {
        let w = Matrix4::identity() + gk * hk;
        let lu = w.lu();
        let x1 = lu.solve(&ak)?;
        let x2 = lu.solve(&gk)?;
        let h_next = symmetrised4(hk + ak.transpose() * hk * x1);
        gk = symmetrised4(gk + ak * x2 * ak.transpose());
        ak *= x1;
        if !h_next.iter().all(|v| v.is_finite()) {
            return None;
        }
        let change = (h_next - hk).amax();
        hk = h_next;
        if change <= TOLERANCE * hk.amax() {
            converged = true;
            break;
        }
    }
    if !converged {
        return None;
    }
    let bp = b.transpose() * hk;
    let h = r + bp * b * gamma;
    let h = (h + h.transpose()) * 0.5;
    let gain = h.cholesky()?.solve(&(bp * gamma));
    Some(Law { gain, precision: h })
}

/// The final-state LQT law with `remaining` steps to the horizon (at least 1 is used) for
/// `x' = x + B u`, final covariance `Σ_f` and control cost `R` (see the module docs).
pub(crate) fn final_state_lqt(
    b: &Matrix4x3<f64>,
    r: &Matrix3<f64>,
    r_inv: &Matrix3<f64>,
    sigma_f: &Matrix4<f64>,
    remaining: usize,
) -> Option<Law> {
    let k = remaining.max(1) - 1;
    let g = b * r_inv * b.transpose();
    let s = symmetrised4(sigma_f + g * k as f64);
    // P = S⁻¹ through its Cholesky factor: B'P = (S⁻¹ B)'.
    let s_chol = s.cholesky()?;
    let pb = s_chol.solve(b); // P B (4x3)
    let h = r + b.transpose() * pb;
    let h = (h + h.transpose()) * 0.5;
    let gain = h.cholesky()?.solve(&pb.transpose());
    Some(Law { gain, precision: h })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{DMatrix, DVector, Vector4};
    use policy::{Gaussian, LinearDynamics, optimal_control_policy};

    fn sample_b() -> Matrix4x3<f64> {
        // A plausible dt J: two cameras, 300 px/m, dt = 0.02 s.
        Matrix4x3::new(
            6.0, -0.5, 0.3, 0.4, 1.0, -5.5, -0.8, 6.2, 0.2, 0.3, 0.6, -5.8,
        )
    }

    fn spd4(scale: f64) -> Matrix4<f64> {
        let a = Matrix4::new(
            1.0, 0.2, -0.1, 0.3, 0.0, 0.9, 0.1, -0.2, 0.3, 0.0, 1.1, 0.1, -0.2, 0.1, 0.0, 0.8,
        );
        (a * a.transpose() + Matrix4::identity() * 0.1) * scale
    }

    #[test]
    fn discounted_lqr_solves_the_discounted_riccati_equation() {
        let b = sample_b();
        let r = Matrix3::from_diagonal(&nalgebra::Vector3::new(400.0, 500.0, 600.0));
        let r_inv = r.try_inverse().unwrap();
        for scale in [1e-4, 1e-2, 1.0, 1e2] {
            let q = spd4(scale);
            let law = discounted_lqr(&b, &r, &r_inv, &q, 0.99).expect("converges");
            // Plain value iteration of the discounted Riccati map.
            let mut p = q;
            for _ in 0..20_000 {
                let h = r + b.transpose() * p * b * 0.99;
                let bp = b.transpose() * p;
                p = q + p * 0.99 - bp.transpose() * h.try_inverse().unwrap() * bp * 0.99 * 0.99;
                p = (p + p.transpose()) * 0.5;
            }
            let h = r + b.transpose() * p * b * 0.99;
            let k = h.try_inverse().unwrap() * b.transpose() * p * 0.99;
            let err = (k - law.gain).amax() / k.amax();
            assert!(err < 1e-6, "Q scale {scale}: gain error {err:e}");
            assert!((h - law.precision).amax() < 1e-6 * h.amax());
        }
        // Undiscounted, the uncontrollable direction makes it diverge.
        assert!(discounted_lqr(&b, &r, &r_inv, &spd4(1.0), 1.0).is_none());
    }

    #[test]
    fn policy_crate_discounted_conservative_policy_agrees() {
        use policy::{ConservativePolicy, StudentT, StudentTMixture};
        let b = sample_b();
        let r = Matrix3::from_diagonal(&nalgebra::Vector3::new(400.0, 500.0, 600.0));
        let r_inv = r.try_inverse().unwrap();
        let density = StudentTMixture {
            weights: vec![0.4, 0.6],
            components: vec![
                StudentT::new(
                    6.0,
                    DVector::from_vec(vec![0.0, 1.0, 2.0, -1.0]),
                    DMatrix::from_column_slice(4, 4, spd4(4.0).as_slice()),
                )
                .unwrap(),
                StudentT::new(
                    9.0,
                    DVector::from_vec(vec![10.0, -5.0, 8.0, 3.0]),
                    DMatrix::from_column_slice(4, 4, spd4(9.0).as_slice()),
                )
                .unwrap(),
            ],
        };
        let dynamics = |b: &Matrix4x3<f64>| {
            LinearDynamics::new(
                DMatrix::identity(4, 4),
                DMatrix::from_column_slice(4, 3, b.as_slice()),
                None,
            )
            .unwrap()
        };
        let mut cs = ConservativePolicy::new(
            density,
            dynamics(&Matrix4x3::identity()),
            DMatrix::from_column_slice(3, 3, r.as_slice()),
        )
        .unwrap()
        .with_discount(0.99)
        .unwrap();
        cs.set_dynamics(dynamics(&b)).unwrap();
        for x in [[1.0, 2.0, 3.0, 4.0], [30.0, -20.0, 10.0, 0.0]] {
            let x = DVector::from_column_slice(&x);
            let got = policy::Policy::act(&mut cs, 0, &x).unwrap();
            let (target, q) = cs.quadratic_model(&x).unwrap();
            let q = Matrix4::from_column_slice(q.as_slice());
            let law = discounted_lqr(&b, &r, &r_inv, &q, 0.99).unwrap();
            let e = Vector4::from_fn(|i, _| x[i] - target[i]);
            let want = -(law.gain * e);
            let err = (DVector::from_column_slice(want.as_slice()) - got.mean()).amax();
            assert!(err < 1e-7 * want.amax(), "mean {} vs {want}", got.mean());
            let hp = DMatrix::from_column_slice(3, 3, law.precision.as_slice());
            assert!((hp - got.precision_ref()).amax() < 1e-7 * law.precision.amax());
        }
    }

    #[test]
    fn final_state_lqt_equals_the_policy_crate_lqt() {
        let b = sample_b();
        let r = Matrix3::from_diagonal(&nalgebra::Vector3::new(400.0, 500.0, 600.0));
        let r_inv = r.try_inverse().unwrap();
        let sigma = spd4(0.5);
        let mu = Vector4::new(1.0, -2.0, 0.5, 3.0);
        let horizon = 60;
        let dynamics = LinearDynamics::new(
            DMatrix::identity(4, 4),
            DMatrix::from_column_slice(4, 3, b.as_slice()),
            None,
        )
        .unwrap();
        let target = Gaussian::new(
            DVector::from_column_slice(mu.as_slice()),
            DMatrix::from_column_slice(4, 4, sigma.as_slice()),
        )
        .unwrap();
        let mut oc = optimal_control_policy(
            &dynamics,
            &target,
            horizon,
            DMatrix::from_column_slice(3, 3, r.as_slice()),
        )
        .unwrap();
        let x = Vector4::new(20.0, 10.0, -15.0, 5.0);
        for t in [0, 1, 30, horizon - 1] {
            let want =
                policy::Policy::act(&mut oc, t, &DVector::from_column_slice(x.as_slice())).unwrap();
            let law = final_state_lqt(&b, &r, &r_inv, &sigma, horizon - t).unwrap();
            let mean = -(law.gain * (x - mu));
            let err = (DVector::from_column_slice(mean.as_slice()) - want.mean()).amax();
            assert!(
                err < 1e-9 * want.mean().amax().max(1e-9),
                "t = {t}: {err:e}"
            );
            let hp = DMatrix::from_column_slice(3, 3, law.precision.as_slice());
            assert!((hp - want.precision_ref()).amax() < 1e-9 * law.precision.amax());
        }
    }
}
