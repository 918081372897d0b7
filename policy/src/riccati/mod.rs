//! The Riccati equations of the crate, in one place: the finite-horizon backward recursion of
//! the LQT ([`crate::Lqt`]), the infinite-horizon DARE by value iteration ([`crate::Lqr`]), by
//! doubling with a discount and in closed form for integrator dynamics (the conservative
//! policy, [`crate::ConservativePolicy`]), the stationary feedforward of an affine target
//! ([`crate::LqrPolicy`], the conservative policy) and the stabilisability test. The functions
//! are the crate's own (not public); this page holds their maths.
//!
//! Notation: dynamics `x_{t+1} = A x_t + B u_t + c` (`n` states, `m` commands), state cost
//! `(x - x*)' Q (x - x*)`, control cost `u' R u` (halved or not: the laws are the same),
//! `G = B R⁻¹ B'`. The finite-horizon recursion is in the [`crate::lqt`] docs.
//!
//! # Discounted infinite horizon
//!
//! The cost `Σ_t γ^t ((x_t - x*)' Q (x_t - x*) + u_t' R u_t) / 2` with `γ` in `(0, 1]`. With
//! `V(x) = 1/2 x'Px - s'x + const`, the Bellman equation
//! `V(x) = min_u 1/2 (x - x*)'Q(x - x*) + 1/2 u'Ru + γ V(Ax + Bu + c)` gives, with
//! `H = R + γ B'PB`,
//!
//! ```text
//! P = Q + γ A'PA - γ² A'PB H⁻¹ B'PA       (the DARE of (√γ A, √γ B))
//! K = γ H⁻¹ B'PA,      k = γ H⁻¹ B' (s - P c),
//! s = Q x* + γ (A - BK)' (s - P c)   =>   s = (I - γ (A - BK)')⁻¹ (Q x* - γ (A - BK)' P c),
//! ```
//!
//! and the maximum-entropy policy `N(-K x + k, H⁻¹)`. The gain and `H` are those of the plain
//! DARE of `(√γ A, √γ B)`; the feedforward is not, because `c` is not discounted (the fixed
//! point of the LQT's `s_t` recursion, discounted). For `A = I, c = 0`, `k = K x*`: the DARE
//! gives `(I - γ (I - BK)') P = Q`, so `s = P x*`. `γ = 1` is the undiscounted LQR (every
//! `γ` factor is then an exact multiplication by 1, so the results are bit for bit those
//! without a discount).
//!
//! The LQR exists iff `(√γ A, √γ B)` is stabilisable: every mode `λ` of `A` that `B` cannot
//! move (the Popov-Belevitch-Hautus test: `[A - λI, B]` of rank below `n`) has `√γ |λ| < 1`,
//! and then costs `Q / (1 - γ |λ|²)` along it. With `γ = 1` that excludes `A = I` with a tall
//! `B` (fewer commands than states, e.g. pixel-space servoing with `x` in R^4, `u` in R^3),
//! which a discount makes well defined. The test is made explicitly, once per dynamics:
//! with a tall `B`, `G` is singular only up to rounding and the doubling may converge to the
//! huge `P` of that rounded, barely controllable problem.
//!
//! # The DARE by doubling instead of a warm-started Riccati iteration
//!
//! The Riccati iteration `P <- Q + A'PA - ...` ([`crate::Lqr`]) converges linearly, with rate `ρ(A - BK)²`. For a
//! 1 kHz point mass (`A = I`, `B = dt I`) the closed-loop pole is `1 - dt K ≈ 0.99` or closer to
//! 1 (and closer still far from the data, where `Q` is small), so even from the previous call's
//! `P` (a warm start) it needs hundreds to thousands of iterations to get back to 1e-12. The
//! structure-preserving doubling algorithm (SDA; Chu, Fan, Lin & Wang, "Structure-preserving
//! algorithms for periodic discrete-time algebraic Riccati equations", Int. J. Control 77(8),
//! 2004) computes the `2^j`-step Riccati map directly and converges quadratically: with
//! `G = B R⁻¹ B'` (constant, computed once), `A_0 = √γ A`, `G_0 = γ G`, `H_0 = Q` (the DARE of
//! `(√γ A, √γ B)`; `γ = 1` without a discount),
//!
//! ```text
//! W_j = I + G_j H_j
//! A_{j+1} = A_j W_j⁻¹ A_j
//! G_{j+1} = G_j + A_j W_j⁻¹ G_j A_j'
//! H_{j+1} = H_j + A_j' H_j W_j⁻¹ A_j        -> P,
//! ```
//!
//! so `log2` of the iteration count suffices (about 15-20 doublings for the conservative
//! policy), at a cost that does not depend on the previous call. A warm start saves less than
//! one doubling (the error after `N` steps scales as `ρ^{2N}` times the initial error, and `N`
//! doubles per step), so none is kept: the conservative policy is a pure function of `x`. (`cargo bench -p policy --bench policies`
//! prints the iteration counts: about 700 warm-started Riccati iterations for the 2-D point mass
//! at dt = 10 ms, about 8600 for a 7-joint arm at dt = 1 ms.)
//!
//! # Integrator dynamics: closed form
//!
//! For `A = I` (velocity-controlled points and joints, `x_{t+1} = x_t + B u_t`, the paper's
//! point mass) with `G = B R⁻¹ B' = L L'` positive definite (`B` of full row rank), the
//! discounted DARE has a closed form, computed with one symmetric eigendecomposition instead of
//! the doubling. With `A = I` it reads `P = Q + γ P (I + γ G P)⁻¹`; with `X = L' P L` and the
//! push-through identity `L' P (I + γ L L' P)⁻¹ L = X (I + γX)⁻¹` this is
//! `X = L' Q L + γ X (I + γ X)⁻¹`, so `X` shares the eigenvectors `V` of
//! `M = L' Q L = V diag(m) V'` and its eigenvalues are the positive roots of
//! `γ x² + (1 - γ - γ m) x - m = 0`:
//!
//! ```text
//! x_i = (γ m_i + γ - 1 + sqrt((1 - γ - γ m_i)² + 4 γ m_i)) / (2γ),     P = L⁻ᵀ V diag(x) V' L⁻¹,
//! K = R⁻¹ B' L⁻ᵀ V diag(γx / (1 + γx)) V' L⁻¹,   R + γB'PB = R + (B' L⁻ᵀ V) diag(γx) (B' L⁻ᵀ V)',
//! ```
//!
//! (using `(R + γB'PB)⁻¹ B' = R⁻¹ B' (I + γ P G)⁻¹`; for `γ = 1`, `x_i = (m_i + sqrt(m_i² +
//! 4 m_i)) / 2`, `x / (1 + x)` and `diag(x)`), and for `c = 0` the feedforward is `K x*`.
//! `L⁻¹`, `B' L⁻ᵀ` and `R⁻¹ B' L⁻ᵀ` are computed once per dynamics. The closed form is
//! generalised to every `γ`; it does not apply to a tall `B` (`G` singular), which takes the
//! doubling. The tests check it against the doubling, the crate's Riccati iteration and (with a
//! discount) a discounted value iteration.

use nalgebra::{Cholesky, DMatrix, DVector, Dyn};

use crate::error::{PolicyError, Result};

mod integrator;

pub(crate) use integrator::{IntegratorForm, IntegratorLaw};

/// Relative tolerance of the doubling iteration on the largest entry of the change of `H_j`.
const DARE_TOLERANCE: f64 = 1e-12;
/// Doublings before giving up (`2^60` Riccati steps).
const DARE_MAX_DOUBLINGS: usize = 60;

/// `H = R + B' P B`, symmetrised, and its Cholesky factor; `step` names the step in messages.
fn control_hessian(
    r: &DMatrix<f64>,
    b: &DMatrix<f64>,
    p: &DMatrix<f64>,
    step: &str,
) -> Result<(DMatrix<f64>, Cholesky<f64, Dyn>)> {
    let h = r + b.transpose() * p * b;
    let h = (&h + h.transpose()) * 0.5;
    let chol = h
        .clone()
        .cholesky()
        .ok_or_else(|| PolicyError::NotPositiveDefinite {
            context: format!("R + B' P B at {step}"),
            advice: "the value matrix P lost positive semi-definiteness (badly scaled costs or \
                     dynamics); rescale Q and R"
                .into(),
        })?;
    Ok((h, chol))
}

/// Fails with [`PolicyError::NonFinite`] naming `name` and the entry if `m` has a non-finite
/// entry.
fn check_finite(m: &DMatrix<f64>, name: &str) -> Result<()> {
    if let Some(i) = m.iter().position(|v| !v.is_finite()) {
        return Err(PolicyError::NonFinite {
            context: format!(
                "matrix {name}, entry ({}, {})",
                i % m.nrows(),
                i / m.nrows()
            ),
        });
    }
    Ok(())
}

/// The result of the finite-horizon backward recursion ([`backward_recursion`]).
#[derive(Debug, Clone)]
pub(crate) struct BackwardPass {
    /// `P_0..P_T`.
    pub(crate) p: Vec<DMatrix<f64>>,
    /// `s_0..s_T`.
    pub(crate) s: Vec<DVector<f64>>,
    /// `K_0..K_{T-1}`.
    pub(crate) gains: Vec<DMatrix<f64>>,
    /// `k_0..k_{T-1}`.
    pub(crate) offsets: Vec<DVector<f64>>,
    /// `H_t = R + B' P_{t+1} B`, `t = 0..T-1`.
    pub(crate) precisions: Vec<DMatrix<f64>>,
}

/// The backward Riccati recursion with an affine term of the [`crate::lqt`] docs, for
/// `x' = A x + B u + c`, the state weights `q[t]` and targets `targets[t]` (`t = 0..=T`, sizes
/// checked by the caller) and the control weight `r`.
///
/// Errors: `R + B' P_{t+1} B` not positive definite ([`PolicyError::NotPositiveDefinite`]), a
/// non-finite `P_t` ([`PolicyError::NonFinite`]).
pub(crate) fn backward_recursion(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    c: &DVector<f64>,
    q: &[DMatrix<f64>],
    targets: &[DVector<f64>],
    r: &DMatrix<f64>,
) -> Result<BackwardPass> {
    let (n, m) = (a.nrows(), b.ncols());
    let horizon = q.len() - 1;
    let mut p = vec![DMatrix::zeros(n, n); horizon + 1];
    let mut s = vec![DVector::zeros(n); horizon + 1];
    let mut gains = vec![DMatrix::zeros(m, n); horizon];
    let mut offsets = vec![DVector::zeros(m); horizon];
    let mut precisions = vec![DMatrix::zeros(m, m); horizon];
    p[horizon] = q[horizon].clone();
    s[horizon] = &q[horizon] * &targets[horizon];
    for t in (0..horizon).rev() {
        let pn = &p[t + 1];
        let (h, chol) = control_hessian(r, b, pn, &format!("step {t}"))?;
        let bt_p = b.transpose() * pn;
        let gain = chol.solve(&(&bt_p * a));
        let residual = &s[t + 1] - pn * c;
        let offset = chol.solve(&(b.transpose() * &residual));
        let closed = a - b * &gain;
        let pt = &q[t] + a.transpose() * pn * a - a.transpose() * bt_p.transpose() * &gain;
        let pt = (&pt + pt.transpose()) * 0.5;
        check_finite(&pt, &format!("P_{t}"))?;
        s[t] = &q[t] * &targets[t] + closed.transpose() * residual;
        p[t] = pt;
        gains[t] = gain;
        offsets[t] = offset;
        precisions[t] = h;
    }
    Ok(BackwardPass {
        p,
        s,
        gains,
        offsets,
        precisions,
    })
}

/// The result of the Riccati value iteration ([`value_iteration`]).
#[derive(Debug, Clone)]
pub(crate) struct ValueIteration {
    /// The DARE solution `P`.
    pub(crate) p: DMatrix<f64>,
    /// `K = (R + B'PB)⁻¹ B'PA`.
    pub(crate) gain: DMatrix<f64>,
    /// `R + B'PB`.
    pub(crate) precision: DMatrix<f64>,
    /// Iterations used.
    pub(crate) iterations: usize,
}

/// The DARE `P = Q + A'PA - A'PB (R + B'PB)⁻¹ B'PA` by the Riccati iteration from `P = Q`,
/// until the largest entry of the change is at most `tolerance * max(1, max |P|)`.
///
/// Errors: no convergence in `max_iterations` ([`PolicyError::InvalidParameter`]
/// `max_iterations`), a diverging `P` ([`PolicyError::NonFinite`]), `R + B'PB` not positive
/// definite.
pub(crate) fn value_iteration(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    tolerance: f64,
    max_iterations: usize,
) -> Result<ValueIteration> {
    let mut p = q.clone();
    let mut last_change = f64::INFINITY;
    for k in 1..=max_iterations {
        let (_, chol) = control_hessian(r, b, &p, &format!("iteration {k}"))?;
        let bt_p_a = b.transpose() * &p * a;
        let next = q + a.transpose() * &p * a - bt_p_a.transpose() * chol.solve(&bt_p_a);
        let next = (&next + next.transpose()) * 0.5;
        check_finite(&next, &format!("P at Riccati iteration {k}"))?;
        last_change = (&next - &p).amax();
        p = next;
        if last_change <= tolerance * p.amax().max(1.0) {
            let (precision, chol) = control_hessian(r, b, &p, "convergence")?;
            let gain = chol.solve(&(b.transpose() * &p * a));
            return Ok(ValueIteration {
                p,
                gain,
                precision,
                iterations: k,
            });
        }
    }
    Err(PolicyError::InvalidParameter {
        name: "max_iterations",
        reason: format!(
            "the Riccati iteration did not converge in {max_iterations} iterations (last change \
             {last_change:e}); check that (A, B) is stabilisable and (A, Q) detectable, or \
             raise max_iterations or the tolerance"
        ),
    })
}

/// `(K, H)` of the discounted LQR for the DARE solution `P`: `H = R + γB'PB` (symmetrised),
/// `K = γ H⁻¹ B'PA`.
///
/// Errors: `H` not positive definite ([`PolicyError::NotPositiveDefinite`]).
pub(crate) fn discounted_law(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    r: &DMatrix<f64>,
    p: &DMatrix<f64>,
    gamma: f64,
) -> Result<(DMatrix<f64>, DMatrix<f64>)> {
    let h = r + (b.transpose() * p * b) * gamma;
    let h = (&h + h.transpose()) * 0.5;
    let chol = h
        .clone()
        .cholesky()
        .ok_or_else(|| PolicyError::NotPositiveDefinite {
            context: "R + γB'PB of the infinite-horizon LQR".into(),
            advice: "rescale the control cost R".into(),
        })?;
    let gain = chol.solve(&((b.transpose() * p * a) * gamma));
    Ok((gain, h))
}

/// An infinite-horizon LQR law with discount `gamma`: the value matrix `P`, the gain `K` and
/// the precision `H = R + γB'PB`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct LawRef<'a> {
    /// The discount `γ` (1: none).
    pub(crate) gamma: f64,
    /// `P`.
    pub(crate) p: &'a DMatrix<f64>,
    /// `K`.
    pub(crate) gain: &'a DMatrix<f64>,
    /// `H = R + γB'PB`.
    pub(crate) precision: &'a DMatrix<f64>,
}

/// The stationary feedforward of the discounted affine LQT recursion (see the
/// [module docs](self)) for the dynamics `x' = A x + B u + c`, the state cost
/// `(x - x*)' Q (x - x*)` and the law `law`: the fixed point
/// `s = Q x* + γ (A - BK)' (s - P c)` of the recursion of `s_t`, then
/// `k = γ H⁻¹ B' (s - P c)` (`γ = 1`: undiscounted).
///
/// Errors: `I - γ (A - BK)'` singular or `H` not positive definite (the closed loop is not
/// stabilising) ([`PolicyError::NotPositiveDefinite`]).
pub(crate) fn stationary_feedforward(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    c: &DVector<f64>,
    q: &DMatrix<f64>,
    target: &DVector<f64>,
    law: LawRef<'_>,
) -> Result<DVector<f64>> {
    let n = a.nrows();
    let gamma = law.gamma;
    // γ (A - BK)' (exactly (A - BK)' for γ = 1).
    let closed_t = (a - b * law.gain).transpose() * gamma;
    let pc = law.p * c;
    let rhs = q * target - &closed_t * &pc;
    let s = (DMatrix::identity(n, n) - &closed_t)
        .lu()
        .solve(&rhs)
        .ok_or_else(|| not_stabilising("I - (A - BK)'"))?;
    let h = law
        .precision
        .clone()
        .cholesky()
        .ok_or_else(|| not_stabilising("R + B'PB"))?;
    Ok(h.solve(&((b.transpose() * (s - pc)) * gamma)))
}

fn not_stabilising(what: &str) -> PolicyError {
    PolicyError::NotPositiveDefinite {
        context: format!("{what} of the stationary LQR feedforward is singular"),
        advice: "the closed loop A - BK is not stabilising; check that (A, B) is stabilisable \
                 and the state cost positive definite on its unstable modes"
            .into(),
    }
}

/// The stabilising solution of the discounted DARE
/// `P = Q + γA'PA - γ²A'PB (R + γB'PB)⁻¹ B'PA` (the DARE of `(√γ A, √γ B)`) by the doubling
/// algorithm of the [module docs](self), with `g = B R⁻¹ B'`; `gamma = 1` is the plain DARE.
pub(crate) fn solve_dare(
    a: &DMatrix<f64>,
    g: &DMatrix<f64>,
    q: &DMatrix<f64>,
    gamma: f64,
) -> Result<DMatrix<f64>> {
    let n = a.nrows();
    // √γ A and γ G (exactly A and G for γ = 1).
    let mut ak = a * gamma.sqrt();
    let mut gk = g * gamma;
    let mut hk = q.clone();
    let mut last_change = f64::INFINITY;
    for j in 1..=DARE_MAX_DOUBLINGS {
        let mut w = &gk * &hk;
        for i in 0..n {
            w[(i, i)] += 1.0;
        }
        let lu = w.lu();
        let x1 = lu.solve(&ak);
        let x2 = lu.solve(&gk);
        let (Some(x1), Some(x2)) = (x1, x2) else {
            return Err(PolicyError::NotPositiveDefinite {
                context: format!("I + G H at doubling step {j} of the Riccati solver"),
                advice: "the state cost or the dynamics are badly scaled; rescale them".into(),
            });
        };
        let h_next = &hk + ak.transpose() * (&hk * &x1);
        let h_next = (&h_next + h_next.transpose()) * 0.5;
        let g_next = &gk + &ak * x2 * ak.transpose();
        gk = (&g_next + g_next.transpose()) * 0.5;
        ak = &ak * x1;
        if let Some(i) = h_next.iter().position(|v| !v.is_finite()) {
            return Err(PolicyError::NonFinite {
                context: format!(
                    "Riccati solution at doubling step {j}, entry ({}, {}); {}",
                    i % n,
                    i / n,
                    not_stabilisable_advice(gamma)
                ),
            });
        }
        last_change = (&h_next - &hk).amax();
        hk = h_next;
        if last_change <= DARE_TOLERANCE * hk.amax() {
            return Ok(hk);
        }
    }
    Err(PolicyError::InvalidParameter {
        name: "dynamics",
        reason: format!(
            "the Riccati doubling did not converge in {DARE_MAX_DOUBLINGS} steps (last change \
             {last_change:e}); {}",
            not_stabilisable_advice(gamma)
        ),
    })
}

/// What to do when the doubling diverges or stalls with the discount `gamma`.
fn not_stabilisable_advice(gamma: f64) -> String {
    if gamma == 1.0 {
        "(A, B) is not stabilisable (a mode of A on or outside the unit circle that B cannot move, \
         e.g. A = I with B of rank < n, fewer commands than states): use a discount, \
         ConservativePolicy::with_discount(gamma) with gamma < 1 (e.g. 0.98)"
            .into()
    } else {
        format!(
            "(A, B) is not stabilisable even with the discount {gamma} (an uncontrollable mode of \
             A of modulus >= 1/sqrt(gamma)): lower the discount or change the dynamics"
        )
    }
}

/// Relative numerical-rank tolerance of the PBH test (on the largest entry of `A` and `B`).
const PBH_TOLERANCE: f64 = 1e-9;
/// A mode of the discounted dynamics `√γ A` within this of the unit circle counts as unstable.
const STABILITY_MARGIN: f64 = 1e-6;

/// The largest modulus of an eigenvalue `λ` of `A` that `B` cannot move, i.e. with
/// `[A - λI, B]` of numerical rank below `n` (the Popov-Belevitch-Hautus test), or 0 if every
/// mode is controllable. `(√γ A, √γ B)` is stabilisable iff it is below `1 / √γ`.
///
/// Why not let the doubling find out: with `A = I` and a tall `B`, `G = B R⁻¹ B'` is singular
/// only up to rounding, and the doubling may converge to the huge `P` of that rounded
/// (barely controllable) problem, whose gains are meaningless.
pub(crate) fn largest_uncontrollable_mode(a: &DMatrix<f64>, b: &DMatrix<f64>) -> Result<f64> {
    use nalgebra::Complex;
    let (n, m) = (a.nrows(), b.ncols());
    let tol = PBH_TOLERANCE * a.amax().max(b.amax());
    let schur = nalgebra::Schur::try_new(a.clone(), f64::EPSILON, 1000 * n).ok_or_else(|| {
        PolicyError::InvalidParameter {
            name: "dynamics",
            reason: "the eigenvalues of A did not converge (Schur decomposition); check A".into(),
        }
    })?;
    let mut seen: Vec<Complex<f64>> = Vec::with_capacity(n);
    let mut largest = 0.0;
    for &lambda in schur.complex_eigenvalues().iter() {
        // A = I: one test for the n equal eigenvalues.
        if lambda.norm() <= largest || seen.contains(&lambda) {
            continue;
        }
        seen.push(lambda);
        let pbh = DMatrix::from_fn(n, n + m, |i, j| {
            if j < n {
                Complex::new(a[(i, j)], 0.0) - if i == j { lambda } else { Complex::ZERO }
            } else {
                Complex::new(b[(i, j - n)], 0.0)
            }
        });
        let svd =
            nalgebra::SVD::try_new(pbh, false, false, f64::EPSILON, 1000 * n).ok_or_else(|| {
                PolicyError::InvalidParameter {
                    name: "dynamics",
                    reason: "the singular values of [A - λI, B] did not converge; check A and B"
                        .into(),
                }
            })?;
        if svd.singular_values.min() <= tol {
            largest = lambda.norm();
        }
    }
    Ok(largest)
}

/// Fails unless `(√γ A, √γ B)` is stabilisable (no LQR otherwise), given the largest
/// uncontrollable mode `lambda` of `A` ([`largest_uncontrollable_mode`]); `who` names the
/// caller in the message.
pub(crate) fn check_stabilisable(lambda: f64, gamma: f64, who: &str) -> Result<()> {
    if lambda * gamma.sqrt() < 1.0 - STABILITY_MARGIN {
        return Ok(());
    }
    Err(if gamma == 1.0 {
        PolicyError::InvalidParameter {
            name: "dynamics",
            reason: format!(
                "the LQR of {who} is not defined: {}",
                not_stabilisable_advice(1.0)
            ),
        }
    } else {
        PolicyError::InvalidParameter {
            name: "gamma",
            reason: format!(
                "the LQR of {who} is not defined: A has a mode of modulus {lambda} that B \
                 cannot move and the discount {gamma} does not damp it; use gamma < {} \
                 (1 / |λ|²)",
                ((1.0 - STABILITY_MARGIN) / lambda).powi(2)
            ),
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    pub(super) fn random_spd(n: usize, scale: f64, rng: &mut ChaCha8Rng) -> DMatrix<f64> {
        let a = DMatrix::from_fn(n, n, |_, _| rng.random_range(-1.0..1.0));
        (&a * a.transpose() + DMatrix::identity(n, n) * 0.2) * scale
    }

    /// `Q + A'PA - A'PB (R + B'PB)⁻¹ B'PA - P`.
    pub(super) fn dare_residual(
        a: &DMatrix<f64>,
        b: &DMatrix<f64>,
        q: &DMatrix<f64>,
        r: &DMatrix<f64>,
        p: &DMatrix<f64>,
    ) -> DMatrix<f64> {
        let h = r + b.transpose() * p * b;
        let bpa = b.transpose() * p * a;
        q + a.transpose() * p * a - bpa.transpose() * h.lu().solve(&bpa).unwrap() - p
    }

    #[test]
    fn doubling_solves_the_dare() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for (n, m) in [(2, 1), (4, 2), (7, 7)] {
            let a = DMatrix::identity(n, n)
                + DMatrix::from_fn(n, n, |_, _| rng.random_range(-0.05..0.05));
            let b = DMatrix::from_fn(n, m, |_, _| rng.random_range(-0.1..0.1));
            let q = random_spd(n, 1.0, &mut rng);
            let r = random_spd(m, 0.1, &mut rng);
            let g = &b * r.clone().cholesky().unwrap().solve(&b.transpose());
            let p = solve_dare(&a, &g, &q, 1.0).unwrap();
            let res = dare_residual(&a, &b, &q, &r, &p).amax();
            assert!(res < 1e-9 * p.amax(), "n = {n}, m = {m}: residual {res:e}");
            assert!(p.clone().cholesky().is_some(), "P is positive definite");
        }
    }

    /// The discounted Riccati value iteration
    /// `P <- Q + γA'PA - γ²A'PB (R + γB'PB)⁻¹ B'PA` from `P = Q`, to a relative 1e-15.
    fn discounted_value_iteration(
        a: &DMatrix<f64>,
        b: &DMatrix<f64>,
        q: &DMatrix<f64>,
        r: &DMatrix<f64>,
        gamma: f64,
    ) -> DMatrix<f64> {
        let mut p = q.clone();
        for _ in 0..200_000 {
            let h = r + b.transpose() * &p * b * gamma;
            let bpa = b.transpose() * &p * a;
            let next = q + a.transpose() * &p * a * gamma
                - bpa.transpose() * h.cholesky().unwrap().solve(&bpa) * (gamma * gamma);
            let next = (&next + next.transpose()) * 0.5;
            let change = (&next - &p).amax();
            p = next;
            if change <= 1e-15 * p.amax() {
                return p;
            }
        }
        panic!("the value iteration did not converge");
    }

    /// A fixed 4 x 3 pixel-like Jacobian of rank 3.
    fn pixel_jacobian() -> DMatrix<f64> {
        DMatrix::from_row_slice(
            4,
            3,
            &[1.0, 0.2, 0.0, 0.1, 0.9, 0.3, 0.8, 0.0, 0.5, 0.0, 0.7, -0.4],
        )
    }

    #[test]
    fn discounted_doubling_equals_the_discounted_value_iteration() {
        let mut rng = ChaCha8Rng::seed_from_u64(13);
        // A = I with a tall B (not stabilisable without a discount), then a general A.
        let tall = (
            DMatrix::identity(4, 4),
            pixel_jacobian() * 0.02,
            DMatrix::identity(3, 3) * 1e-3,
        );
        let general = (
            DMatrix::identity(3, 3) + DMatrix::from_fn(3, 3, |_, _| rng.random_range(-0.1..0.1)),
            DMatrix::from_fn(3, 2, |_, _| rng.random_range(-0.1..0.1)),
            random_spd(2, 0.1, &mut rng),
        );
        for (a, b, r) in [tall, general] {
            let g = &b * r.clone().cholesky().unwrap().solve(&b.transpose());
            for gamma in [0.98, 0.9, 0.5] {
                for scale in [1e-3, 1.0, 1e3] {
                    let q = random_spd(a.nrows(), scale, &mut rng);
                    let p = solve_dare(&a, &g, &q, gamma).unwrap();
                    let want = discounted_value_iteration(&a, &b, &q, &r, gamma);
                    let err = (&p - &want).amax();
                    assert!(
                        err < 1e-8 * want.amax(),
                        "gamma {gamma}, Q scale {scale}: P error {err:e} (|P| {:e})",
                        want.amax()
                    );
                    // The plain DARE of (√γ A, √γ B).
                    let res = dare_residual(&(&a * gamma.sqrt()), &(&b * gamma.sqrt()), &q, &r, &p)
                        .amax();
                    assert!(res < 1e-9 * p.amax(), "residual {res:e}");
                }
            }
        }
    }

    #[test]
    fn the_pbh_test_finds_the_modes_b_cannot_move() {
        let b = pixel_jacobian() * 0.02;
        assert_eq!(
            largest_uncontrollable_mode(&DMatrix::identity(4, 4), &b).unwrap(),
            1.0
        );
        let square = DMatrix::identity(4, 4) * 0.02;
        assert_eq!(
            largest_uncontrollable_mode(&DMatrix::identity(4, 4), &square).unwrap(),
            0.0
        );
        // The double integrator is controllable from its acceleration.
        let a = DMatrix::from_row_slice(2, 2, &[1.0, 0.1, 0.0, 1.0]);
        let b = DMatrix::from_row_slice(2, 1, &[0.005, 0.1]);
        assert_eq!(largest_uncontrollable_mode(&a, &b).unwrap(), 0.0);
        // A mode of 1.2 that B does not reach; the controllable one (0.5) does not count.
        let a = DMatrix::from_row_slice(2, 2, &[1.2, 0.0, 0.0, 0.5]);
        let b = DMatrix::from_row_slice(2, 1, &[0.0, 1.0]);
        let lambda = largest_uncontrollable_mode(&a, &b).unwrap();
        assert!((lambda - 1.2).abs() < 1e-12);
    }
}
