//! The conservative policy (paper Sec. IV, "Conservative policy"): an LQR whose state cost is a
//! local quadratic model of `-log p(x | X)`, the BGMM's marginal predictive over the state.
//!
//! # Quadratic model of the negative log-density
//!
//! The state density is a Student-t mixture (eq. `posterior_pred` marginalised on the state),
//! `p(x) = Σ_k π_k t_{ν_k}(x | μ_k, S_k)` in dimension `d`. With
//! `δ_k(x) = (x - μ_k)' S_k⁻¹ (x - μ_k)`, the responsibilities
//! `r_k(x) = π_k t_k(x) / p(x)` and the Student-t weights `w_k(x) = (ν_k + d) / (ν_k + δ_k(x))`,
//! the exact gradient of `f(x) = -log p(x)` is
//!
//! ```text
//! g(x) = Σ_k r_k w_k S_k⁻¹ (x - μ_k).
//! ```
//!
//! The Hessian of `f` is not positive definite in general (between modes, and in the tails of a
//! Student-t), so the curvature used is the Gauss-Newton / EM-majoriser one, the Hessian with
//! `r_k` and `w_k` frozen at `x`:
//!
//! ```text
//! Q = Σ_k r_k w_k S_k⁻¹   (positive definite),     x* = Q⁻¹ Σ_k r_k w_k S_k⁻¹ μ_k,
//! ```
//!
//! so that `f(x') ≈ 1/2 (x' - x*)' Q (x' - x*) + const` near `x`, with the model's gradient at
//! `x`, `Q (x - x*)`, equal to the exact `g(x)`. It is also the quadratic that an EM step on
//! the Student-t mixture (Gaussian scale mixture) would minimise: `x*` is the point the EM
//! fixed-point iteration of the mode search moves to from `x`. Everything is in log space
//! (`r_k` by log-sum-exp over `ln π_k + ln t_k(x)`), so a state 1000 standard deviations away
//! still gives finite numbers: there `w_k ~ (ν_k + d) / δ_k` and `Q` shrinks like `1 / |x|²`,
//! the cost of a heavy tail, and the policy's precision with it.
//!
//! # The LQR and the policy
//!
//! With the dynamics `x_{t+1} = A x_t + B u_t + c` and the control cost `1/2 u' R u`, the
//! infinite-horizon problem with state cost `1/2 (x - x*)' Q (x - x*)` has the DARE solution
//! `P = Q + A'PA - A'PB (R + B'PB)⁻¹ B'PA`, the gain `K = (R + B'PB)⁻¹ B'PA` and the stationary
//! feedforward `k = (R + B'PB)⁻¹ B' (s - P c)`, `s = (I - (A - BK)')⁻¹ (Q x* - (A - BK)' P c)`
//! (see [`super::LqrPolicy`]; for `A = I, c = 0` it is `k = K x*`). The policy is the
//! maximum-entropy Gaussian of eq. `LQR_policy`,
//!
//! ```text
//! p(u | x) = N(-K x + k, (R + B'PB)⁻¹).
//! ```
//!
//! The quadratic model is rebuilt at every call around the current `x` (a receding,
//! iterative-LQR-like linearisation), so the policy follows the shape of the density, not just
//! one Gaussian around its mean: it pulls toward the nearest high-density region.
//!
//! # Discount
//!
//! The undiscounted LQR exists only if `(A, B)` is stabilisable. With fewer commands than
//! states and `A = I` (pixel-space servoing: `x` in R^4, `u` in R^3, `B = dt J` of rank 3) one
//! direction of `x` cannot be moved and its cost grows without bound. The policy then needs a
//! discount `γ` in `(0, 1)` ([`ConservativePolicy::with_discount`]; default `γ = 1`): the cost
//! `Σ_t γ^t ((x_t - x*)' Q (x_t - x*) + u_t' R u_t) / 2`. With `V(x) = 1/2 x'Px - s'x + const`,
//! the Bellman equation `V(x) = min_u 1/2 (x - x*)'Q(x - x*) + 1/2 u'Ru + γ V(Ax + Bu + c)`
//! gives, with `H = R + γ B'PB`,
//!
//! ```text
//! P = Q + γ A'PA - γ² A'PB H⁻¹ B'PA       (the DARE of (√γ A, √γ B))
//! K = γ H⁻¹ B'PA,      k = γ H⁻¹ B' (s - P c),
//! s = Q x* + γ (A - BK)' (s - P c)   =>   s = (I - γ (A - BK)')⁻¹ (Q x* - γ (A - BK)' P c),
//! p(u | x) = N(-K x + k, H⁻¹),
//! ```
//!
//! (the gain and `H` are those of the plain DARE of `(√γ A, √γ B)`; the feedforward is not,
//! because `c` is not discounted). For `A = I, c = 0` still `k = K x*`: the DARE gives
//! `(I - γ (I - BK)') P = Q`, so `s = P x*`. An uncontrollable mode `λ` of `A` costs
//! `Q / (1 - γ |λ|²)` instead of diverging, so the policy is defined iff `√γ |λ| < 1` for every
//! such mode; the policy checks this by the PBH test (rank of `[A - λI, B]`) when the dynamics
//! are set, and `act` fails with advice (use a discount, or a smaller one) otherwise. `γ = 1`
//! is bit for bit the undiscounted policy.
//!
//! # Solving the DARE: doubling instead of a warm-started Riccati iteration
//!
//! The Riccati iteration `P <- Q + A'PA - ...` converges linearly, with rate `ρ(A - BK)²`. For a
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
//! so `log2` of the iteration count suffices (about 15-20 doublings here), at a cost that does
//! not depend on the previous call. A warm start saves less than one doubling (the error after
//! `N` steps scales as `ρ^{2N}` times the initial error, and `N` doubles per step), so none is
//! kept: the policy is a pure function of `x`. (`cargo bench -p policy --bench policies`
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

use super::control::stationary_feedforward;
use super::{Policy, check_control_cost, check_state};
use crate::bgmm::BayesianGmm;
use crate::bgmm::special::ln_gamma;
use crate::error::{PolicyError, Result};
use crate::gaussian::Gaussian;
use crate::lqt::LinearDynamics;
use crate::small;
use crate::student_t::StudentTMixture;

/// Relative tolerance of the doubling iteration on the largest entry of the change of `H_j`.
const DARE_TOLERANCE: f64 = 1e-12;
/// Doublings before giving up (`2^60` Riccati steps).
const DARE_MAX_DOUBLINGS: usize = 60;

/// One Student-t component, prepared for the quadratic model.
#[derive(Debug, Clone)]
struct Component {
    /// `ln π_k + ln Γ((ν+d)/2) - ln Γ(ν/2) - d/2 ln(νπ) - 1/2 ln|S|`.
    log_c: f64,
    nu: f64,
    /// `ν + d` (the Student-t weight's numerator).
    nu_d: f64,
    /// `(ν + d) / 2` (the exponent of the Student-t kernel).
    half_nu_d: f64,
    mean: DVector<f64>,
    /// Lower Cholesky factor of `S_k`, row-major (`d * d`, upper triangle zero), with its
    /// diagonal replaced by the reciprocals of the pivots.
    chol_rows: Vec<f64>,
    /// `S_k⁻¹`.
    precision: DMatrix<f64>,
    /// `S_k⁻¹ μ_k`.
    eta: DVector<f64>,
}

/// Conservative policy (paper "Conservative policy"): at each call, the local quadratic model
/// of `-log p(x | X)` around the current `x` (see the [module docs](self)) is the state cost of
/// an infinite-horizon LQR on `dynamics` with control cost `R` and discount `γ` (1 by default,
/// [`ConservativePolicy::with_discount`]); the policy is its maximum-entropy Gaussian
/// `N(-K x + k, (R + γB'PB)⁻¹)`. Time-independent.
#[derive(Debug, Clone)]
pub struct ConservativePolicy {
    density: StudentTMixture,
    components: Vec<Component>,
    dynamics: LinearDynamics,
    control_cost: DMatrix<f64>,
    /// The Cholesky factor of `R` (for [`ConservativePolicy::set_dynamics`]).
    r_chol: Cholesky<f64, Dyn>,
    /// The discount factor `γ` in `(0, 1]`.
    discount: f64,
    /// `B R⁻¹ B'`.
    g: DMatrix<f64>,
    /// The closed form for `A = I` and `G` positive definite, if it applies.
    integrator: Option<IntegratorForm>,
    /// The largest modulus of an eigenvalue of `A` that `B` cannot move (0 if none): the LQR is
    /// defined only if it is below `1 / √γ`.
    uncontrollable: f64,
    /// Whether the dynamics' offset `c` is zero (then the feedforward is `K x*`).
    no_offset: bool,
    /// Buffers of [`Policy::act`], reused from call to call.
    scratch: Scratch,
}

/// The buffers of one [`Policy::act`] call of a [`ConservativePolicy`], kept in the policy (it
/// acts with `&mut self`) so that a control step allocates only the Gaussian it returns. Their
/// contents between calls mean nothing; a clone of the policy gets its own.
#[derive(Clone)]
struct Scratch {
    /// Per component, `ln π_k t_k(x)`, then `f_k = r_k w_k`.
    f: Vec<f64>,
    /// Per component, the Student-t weight `w_k`.
    tw: Vec<f64>,
    /// `L_k⁻¹ (x - μ_k)` (forward substitution).
    y: Vec<f64>,
    /// The curvature `Q`.
    q: DMatrix<f64>,
    /// The Cholesky factor of `Q`.
    q_chol: DMatrix<f64>,
    /// `Σ_k f_k S_k⁻¹ μ_k`, then the target `x* = Q⁻¹ Σ_k f_k S_k⁻¹ μ_k`.
    target: DVector<f64>,
    /// The closed-form law (integrator dynamics only).
    law: Option<IntegratorLaw>,
    /// `K x*` (`m`).
    k_target: Vec<f64>,
    /// `K x` (`m`).
    k_x: Vec<f64>,
}

impl Scratch {
    /// Buffers for `components` density components, a state of dimension `n` and, with the
    /// closed form, a command of dimension `m`.
    fn new(components: usize, n: usize, law: Option<usize>) -> Self {
        let m = law.unwrap_or(0);
        Self {
            f: vec![0.0; components],
            tw: vec![0.0; components],
            y: vec![0.0; n],
            q: DMatrix::zeros(n, n),
            q_chol: DMatrix::zeros(n, n),
            target: DVector::zeros(n),
            law: law.map(|m| IntegratorLaw::new(n, m)),
            k_target: vec![0.0; m],
            k_x: vec![0.0; m],
        }
    }
}

impl std::fmt::Debug for Scratch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // Working memory: no state worth printing.
        f.debug_struct("Scratch").finish_non_exhaustive()
    }
}

/// Constant factors of the closed-form DARE solution for `A = I` (see the module docs), with
/// `G = B R⁻¹ B' = L L'`.
#[derive(Debug, Clone)]
struct IntegratorForm {
    /// `L`.
    l: DMatrix<f64>,
    /// `L'`.
    l_t: DMatrix<f64>,
    /// `L⁻¹`.
    l_inv: DMatrix<f64>,
    /// `B' L⁻ᵀ` (`m x n`).
    f: DMatrix<f64>,
    /// `R⁻¹ B' L⁻ᵀ` (`m x n`).
    e: DMatrix<f64>,
}

impl IntegratorForm {
    /// The factors if `A = I` exactly and `G` is well-conditioned positive definite.
    fn new(
        dynamics: &LinearDynamics,
        g: &DMatrix<f64>,
        r_chol: &Cholesky<f64, Dyn>,
    ) -> Option<Self> {
        let n = dynamics.state_dim();
        if *dynamics.a() != DMatrix::<f64>::identity(n, n) {
            return None;
        }
        let l = g.clone().cholesky()?.unpack();
        let diag = l.diagonal();
        // A nearly singular G (B close to rank deficient) is left to the doubling.
        if diag.min() <= 1e-6 * diag.max() {
            return None;
        }
        let l_inv = l.clone().try_inverse()?;
        let f = dynamics.b().transpose() * l_inv.transpose();
        let e = r_chol.solve(&f);
        Some(Self {
            l_t: l.transpose(),
            l,
            l_inv,
            f,
            e,
        })
    }

    /// The law for the state cost `Q`, the control cost `r` and the discount `gamma`, into `law`
    /// (sized by [`IntegratorLaw::new`]; no allocation).
    fn solve_into(&self, q: &DMatrix<f64>, r: &DMatrix<f64>, gamma: f64, law: &mut IntegratorLaw) {
        // M = L' Q L, symmetrised.
        small::mul_to(q, &self.l, &mut law.nn);
        small::mul_to(&self.l_t, &law.nn, &mut law.m);
        let m = &mut law.m;
        for i in 0..m.nrows() {
            for j in 0..i {
                let v = (m[(i, j)] + m[(j, i)]) * 0.5;
                m[(i, j)] = v;
                m[(j, i)] = v;
            }
        }
        small::symmetric_eigen_into(&law.m, &mut law.eigenvalues, &mut law.v);
        for (x, &m) in law.xs.iter_mut().zip(law.eigenvalues.iter()) {
            *x = integrator_eigenvalue(m.max(0.0), gamma);
        }
        // T = V' L⁻¹, K = (E V) diag(γx / (1 + γx)) T, R + γB'PB = R + (F V) diag(γx) (F V)'.
        small::tr_mul_to(&law.v, &self.l_inv, &mut law.t);
        small::mul_to(&self.e, &law.v, &mut law.ev);
        small::mul_to(&self.f, &law.v, &mut law.fv);
        law.fvx.copy_from(&law.fv);
        for (j, x) in law.xs.iter().enumerate() {
            let gx = gamma * x;
            law.ev.column_mut(j).scale_mut(gx / (1.0 + gx));
            law.fvx.column_mut(j).scale_mut(gx);
        }
        small::mul_to(&law.ev, &law.t, &mut law.gain);
        small::mul_tr_to(&law.fvx, &law.fv, &mut law.h);
        let h = &mut law.h;
        *h += r;
        for i in 0..h.nrows() {
            for j in 0..i {
                let v = 0.5 * (h[(i, j)] + h[(j, i)]);
                h[(i, j)] = v;
                h[(j, i)] = v;
            }
        }
    }

    /// The law for the state cost `Q`, the control cost `r` and the discount `gamma`
    /// (allocating).
    #[cfg(test)]
    fn solve(&self, q: &DMatrix<f64>, r: &DMatrix<f64>, gamma: f64) -> IntegratorLaw {
        let mut law = IntegratorLaw::new(self.f.ncols(), self.f.nrows());
        self.solve_into(q, r, gamma, &mut law);
        law
    }
}

/// The positive root `x` of `x = m + γ x / (1 + γ x)`, i.e. of `γ x² + (1 - γ - γ m) x - m = 0`,
/// for `m >= 0` (an eigenvalue of `L' P L` in the closed form, see the module docs). For `γ = 1`
/// it is `(m + sqrt(m² + 4m)) / 2`, computed with the same operations as before the discount
/// existed; for `b = 1 - γ - γ m > 0` the cancellation-free `2m / (b + sqrt(b² + 4γm))`.
fn integrator_eigenvalue(m: f64, gamma: f64) -> f64 {
    if gamma == 1.0 {
        return 0.5 * (m + (m * m + 4.0 * m).sqrt());
    }
    let b = (1.0 - gamma) - gamma * m;
    let root = (b * b + 4.0 * gamma * m).sqrt();
    if b > 0.0 {
        2.0 * m / (b + root)
    } else {
        (root - b) / (2.0 * gamma)
    }
}

/// `G = B R⁻¹ B'` (symmetrised), the closed form if it applies to `dynamics` and the largest
/// uncontrollable mode ([`largest_uncontrollable_mode`]).
fn control_factors(
    dynamics: &LinearDynamics,
    r_chol: &Cholesky<f64, Dyn>,
) -> Result<(DMatrix<f64>, Option<IntegratorForm>, f64)> {
    let b = dynamics.b();
    let g = b * r_chol.solve(&b.transpose());
    let g = (&g + g.transpose()) * 0.5;
    let integrator = IntegratorForm::new(dynamics, &g, r_chol);
    let uncontrollable = largest_uncontrollable_mode(dynamics.a(), b)?;
    Ok((g, integrator, uncontrollable))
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
fn largest_uncontrollable_mode(a: &DMatrix<f64>, b: &DMatrix<f64>) -> Result<f64> {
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

/// The closed-form LQR law for integrator dynamics, with the intermediate products of
/// [`IntegratorForm::solve_into`]: the policy keeps one and overwrites it at every call, so the
/// closed form allocates nothing.
#[derive(Debug, Clone)]
struct IntegratorLaw {
    /// `K`.
    gain: DMatrix<f64>,
    /// `R + B'PB`.
    h: DMatrix<f64>,
    /// `T = V' L⁻¹`.
    t: DMatrix<f64>,
    /// The eigenvalues of `X = L' P L`.
    xs: DVector<f64>,
    /// `Q L` (`n x n`).
    nn: DMatrix<f64>,
    /// `M = L' Q L`.
    m: DMatrix<f64>,
    /// The eigenvalues `m_i` of `M`.
    eigenvalues: DVector<f64>,
    /// The eigenvectors `V` of `M`.
    v: DMatrix<f64>,
    /// `E V diag(x / (1 + x))` (`m x n`).
    ev: DMatrix<f64>,
    /// `F V` (`m x n`).
    fv: DMatrix<f64>,
    /// `F V diag(x)` (`m x n`).
    fvx: DMatrix<f64>,
}

impl IntegratorLaw {
    /// Buffers for a state of dimension `n` and a command of dimension `m`.
    fn new(n: usize, m: usize) -> Self {
        Self {
            gain: DMatrix::zeros(m, n),
            h: DMatrix::zeros(m, m),
            t: DMatrix::zeros(n, n),
            xs: DVector::zeros(n),
            nn: DMatrix::zeros(n, n),
            m: DMatrix::zeros(n, n),
            eigenvalues: DVector::zeros(n),
            v: DMatrix::zeros(n, n),
            ev: DMatrix::zeros(m, n),
            fv: DMatrix::zeros(m, n),
            fvx: DMatrix::zeros(m, n),
        }
    }

    /// `P = T' diag(x) T` (only needed for the feedforward when `c != 0`).
    fn value_matrix(&self) -> DMatrix<f64> {
        let mut tx = self.t.clone();
        for (i, x) in self.xs.iter().enumerate() {
            tx.row_mut(i).scale_mut(*x);
        }
        self.t.tr_mul(&tx)
    }
}

impl ConservativePolicy {
    /// From the state density `p(x | X)` (a Student-t mixture over the state), the dynamics and
    /// the control cost `R` (`m x m`, symmetric positive definite).
    ///
    /// Errors: an empty mixture or weights that are not positive and finite
    /// ([`PolicyError::InvalidParameter`]); components or dynamics of another state dimension,
    /// `R` of the wrong size ([`PolicyError::DimensionMismatch`]); `R` not symmetric positive
    /// definite ([`PolicyError::NotPositiveDefinite`], [`PolicyError::InvalidParameter`]).
    pub fn new(
        state_density: StudentTMixture,
        dynamics: LinearDynamics,
        control_cost: DMatrix<f64>,
    ) -> Result<Self> {
        let n = dynamics.state_dim();
        let m = dynamics.control_dim();
        if state_density.components.is_empty() {
            return Err(PolicyError::InvalidParameter {
                name: "state_density",
                reason: "the state density has no component".into(),
            });
        }
        if state_density.weights.len() != state_density.components.len() {
            return Err(PolicyError::DimensionMismatch {
                context: "state density: number of weights vs number of components".into(),
                expected: state_density.components.len(),
                got: state_density.weights.len(),
            });
        }
        let df = n as f64;
        let mut components = Vec::with_capacity(state_density.components.len());
        for (k, (w, t)) in state_density
            .weights
            .iter()
            .zip(&state_density.components)
            .enumerate()
        {
            if t.dim() != n {
                return Err(PolicyError::DimensionMismatch {
                    context: format!(
                        "state density component {k} vs the dynamics' state dimension"
                    ),
                    expected: n,
                    got: t.dim(),
                });
            }
            if !(w.is_finite() && *w > 0.0) {
                return Err(PolicyError::InvalidParameter {
                    name: "state_density",
                    reason: format!("weight {k} is {w}; weights must be positive and finite"),
                });
            }
            let chol =
                t.scale()
                    .clone()
                    .cholesky()
                    .ok_or_else(|| PolicyError::NotPositiveDefinite {
                        context: format!("scale of state density component {k}"),
                        advice: "increase the covariance prior of the model".into(),
                    })?;
            let precision = chol.inverse();
            let precision = (&precision + precision.transpose()) * 0.5;
            let l = chol.unpack();
            let log_det = 2.0 * l.diagonal().iter().map(|v| v.ln()).sum::<f64>();
            let nu = t.nu();
            components.push(Component {
                log_c: w.ln() + ln_gamma(0.5 * (nu + df))
                    - ln_gamma(0.5 * nu)
                    - 0.5 * df * (nu * std::f64::consts::PI).ln()
                    - 0.5 * log_det,
                nu,
                nu_d: nu + df,
                half_nu_d: 0.5 * (nu + df),
                eta: &precision * t.mean(),
                mean: t.mean().clone(),
                chol_rows: (0..n)
                    .flat_map(|i| {
                        let l = &l;
                        (0..n).map(move |j| if i == j { 1.0 / l[(i, i)] } else { l[(i, j)] })
                    })
                    .collect(),
                precision,
            });
        }
        check_control_cost(&control_cost, m)?;
        if let Some(i) = control_cost.iter().position(|v| !v.is_finite()) {
            return Err(PolicyError::NonFinite {
                context: format!("control cost R, entry ({}, {})", i % m, i / m),
            });
        }
        let asym = (&control_cost - control_cost.transpose()).amax();
        if asym > 1e-9 * control_cost.amax().max(1.0) {
            return Err(PolicyError::InvalidParameter {
                name: "control_cost",
                reason: format!(
                    "R is not symmetric (largest |R - R'| entry {asym:e}); pass (R + R') / 2"
                ),
            });
        }
        let control_cost = (&control_cost + control_cost.transpose()) * 0.5;
        let r_chol =
            control_cost
                .clone()
                .cholesky()
                .ok_or_else(|| PolicyError::NotPositiveDefinite {
                    context: "control cost R".into(),
                    advice: "R must be positive definite (every command must cost something); add \
                         a small multiple of the identity"
                        .into(),
                })?;
        let (g, integrator, uncontrollable) = control_factors(&dynamics, &r_chol)?;
        let scratch = Scratch::new(components.len(), n, integrator.as_ref().map(|_| m));
        Ok(Self {
            density: state_density,
            components,
            no_offset: dynamics.c().iter().all(|v| *v == 0.0),
            dynamics,
            control_cost,
            r_chol,
            discount: 1.0,
            g,
            integrator,
            uncontrollable,
            scratch,
        })
    }

    /// The same policy for the discounted cost `Σ_t γ^t (x'Qx + u'Ru) / 2` (see the
    /// [module docs](self)): `γ = 1` (the default) is the undiscounted LQR, bit for bit; `γ < 1`
    /// makes the policy well defined when `(A, B)` is not stabilisable, e.g. `A = I` with a tall
    /// `B` (fewer commands than states: one direction of the state cannot be moved, its cost is
    /// then `Q / (1 - γ)` instead of infinite).
    ///
    /// Errors: `γ` not finite or outside `(0, 1]` ([`PolicyError::InvalidParameter`]).
    pub fn with_discount(mut self, gamma: f64) -> Result<Self> {
        if !(gamma.is_finite() && gamma > 0.0 && gamma <= 1.0) {
            return Err(PolicyError::InvalidParameter {
                name: "gamma",
                reason: format!(
                    "the discount factor must be in (0, 1], got {gamma}; use 1 for no discount \
                     and e.g. 0.98 to 0.999 when (A, B) is not stabilisable"
                ),
            });
        }
        self.discount = gamma;
        Ok(self)
    }

    /// Replaces the dynamics (same state and command dimensions) and re-derives what depends on
    /// them (`G = B R⁻¹ B'`, the closed form for `A = I`), keeping the prepared density: for a
    /// `B = dt J(x)` re-linearised at every control step.
    ///
    /// Errors: another state or command dimension ([`PolicyError::DimensionMismatch`]), the
    /// eigenvalues of `A` not found ([`PolicyError::InvalidParameter`]); the policy is unchanged
    /// then.
    pub fn set_dynamics(&mut self, dynamics: LinearDynamics) -> Result<()> {
        let (n, m) = (self.dynamics.state_dim(), self.dynamics.control_dim());
        if dynamics.state_dim() != n {
            return Err(PolicyError::DimensionMismatch {
                context: "state dimension of the new dynamics vs the conservative policy's".into(),
                expected: n,
                got: dynamics.state_dim(),
            });
        }
        if dynamics.control_dim() != m {
            return Err(PolicyError::DimensionMismatch {
                context: "command dimension of the new dynamics vs the conservative policy's"
                    .into(),
                expected: m,
                got: dynamics.control_dim(),
            });
        }
        let (g, integrator, uncontrollable) = control_factors(&dynamics, &self.r_chol)?;
        if integrator.is_some() != self.scratch.law.is_some() {
            self.scratch = Scratch::new(self.components.len(), n, integrator.as_ref().map(|_| m));
        }
        self.no_offset = dynamics.c().iter().all(|v| *v == 0.0);
        self.dynamics = dynamics;
        self.g = g;
        self.integrator = integrator;
        self.uncontrollable = uncontrollable;
        Ok(())
    }

    /// From a BGMM: the state density is the marginal of its posterior predictive
    /// ([`BayesianGmm::posterior_predictive`], with the prior component of a Dirichlet
    /// process) over the columns `state_dims`, in that order.
    ///
    /// Errors: as [`ConservativePolicy::new`], and `state_dims` out of range.
    pub fn from_bgmm(
        model: &BayesianGmm,
        state_dims: &[usize],
        dynamics: LinearDynamics,
        control_cost: DMatrix<f64>,
    ) -> Result<Self> {
        let predictive = model.posterior_predictive()?;
        let components = predictive
            .components
            .iter()
            .map(|t| t.marginal(state_dims))
            .collect::<Result<Vec<_>>>()?;
        Self::new(
            StudentTMixture {
                weights: predictive.weights,
                components,
            },
            dynamics,
            control_cost,
        )
    }

    /// The state density `p(x | X)`.
    pub fn state_density(&self) -> &StudentTMixture {
        &self.density
    }

    /// The dynamics.
    pub fn dynamics(&self) -> &LinearDynamics {
        &self.dynamics
    }

    /// The control cost `R`.
    pub fn control_cost(&self) -> &DMatrix<f64> {
        &self.control_cost
    }

    /// The discount factor `γ` (1 unless set by [`ConservativePolicy::with_discount`]).
    pub fn discount(&self) -> f64 {
        self.discount
    }

    /// The quadratic model at `x`: `(x*, Q)` with
    /// `-log p(x') ≈ 1/2 (x' - x*)' Q (x' - x*) + const` near `x`, `Q = Σ_k r_k w_k S_k⁻¹`
    /// and `Q (x - x*)` the exact gradient of `-log p` at `x` (see the [module docs](self)).
    ///
    /// Errors: `x` of the wrong length or not finite; `Q` not numerically positive definite
    /// (a state so far away that every `w_k` underflows, beyond about 1e150 standard
    /// deviations) ([`PolicyError::NotPositiveDefinite`]).
    pub fn quadratic_model(&self, x: &DVector<f64>) -> Result<(DVector<f64>, DMatrix<f64>)> {
        let mut s = Scratch::new(self.components.len(), self.dynamics.state_dim(), None);
        self.quadratic_model_into(x, &mut s)?;
        Ok((s.target, s.q))
    }

    /// [`ConservativePolicy::quadratic_model`] into `s.target` and `s.q`, without allocating.
    fn quadratic_model_into(&self, x: &DVector<f64>, s: &mut Scratch) -> Result<()> {
        let n = self.dynamics.state_dim();
        check_state(x, n, "ConservativePolicy")?;
        let (x, y) = (x.as_slice(), &mut s.y);
        for ((c, f), tw) in self.components.iter().zip(&mut s.f).zip(&mut s.tw) {
            let (l, mean) = (&c.chol_rows, c.mean.as_slice());
            let delta = small::with_const_dim!(n, N => mahalanobis_sq_fixed::<N>(l, x, mean),
                _ => mahalanobis_sq(l, x, mean, y));
            *f = c.log_c - c.half_nu_d * (delta / c.nu).ln_1p();
            *tw = c.nu_d / (c.nu + delta);
        }
        let max = s.f.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let mut sum = 0.0;
        for v in &mut s.f {
            *v = (*v - max).exp();
            sum += *v;
        }
        // f_k = r_k w_k; terms below 1e-17 of the largest change no entry of Q by more than
        // a rounding error of it (near the data most components are that small).
        for (v, w) in s.f.iter_mut().zip(&s.tw) {
            *v *= w / sum;
        }
        let cutoff = 1e-17 * s.f.iter().copied().fold(0.0, f64::max);
        s.q.fill(0.0);
        s.target.fill(0.0);
        for (c, &f) in self.components.iter().zip(&s.f) {
            if f <= cutoff {
                continue;
            }
            for (qv, pv) in s.q.as_mut_slice().iter_mut().zip(c.precision.as_slice()) {
                *qv += f * pv;
            }
            for (bv, ev) in s.target.iter_mut().zip(c.eta.iter()) {
                *bv += f * ev;
            }
        }
        s.q_chol.copy_from(&s.q);
        if !small::cholesky_in_place(&mut s.q_chol) {
            return Err(PolicyError::NotPositiveDefinite {
                context: "curvature Q of the conservative policy's quadratic model".into(),
                advice: "the state is so far from the data that the density's curvature \
                         underflows; bring the state back or add a fallback expert"
                    .into(),
            });
        }
        small::cholesky_solve_in_place(&s.q_chol, s.target.as_mut_slice());
        Ok(())
    }

    /// [`Policy::act`] with the buffers `s`.
    fn act_with(&self, x: &DVector<f64>, s: &mut Scratch) -> Result<Gaussian> {
        self.check_stabilisable()?;
        self.quadratic_model_into(x, s)?;
        if let (Some(form), Some(law)) = (&self.integrator, s.law.as_mut()) {
            form.solve_into(&s.q, &self.control_cost, self.discount, law);
            if self.no_offset {
                // With A = I and c = 0 every state is an equilibrium: k = K x*.
                small::mul_vec_to(&law.gain, s.target.as_slice(), &mut s.k_target);
            } else {
                let p = law.value_matrix();
                let k = stationary_feedforward(
                    &self.dynamics,
                    self.discount,
                    &s.q,
                    &s.target,
                    &p,
                    &law.gain,
                    &law.h,
                )?;
                s.k_target.copy_from_slice(k.as_slice());
            }
            small::mul_vec_to(&law.gain, x.as_slice(), &mut s.k_x);
            let mean = DVector::from_iterator(
                s.k_x.len(),
                s.k_target.iter().zip(&s.k_x).map(|(k, kx)| k - kx),
            );
            return Gaussian::from_precision(mean, law.h.clone());
        }
        let (p, gain, h) = self.general_lqr(&s.q)?;
        let k = stationary_feedforward(
            &self.dynamics,
            self.discount,
            &s.q,
            &s.target,
            &p,
            &gain,
            &h,
        )?;
        Gaussian::from_precision(k - gain * x, h)
    }
}

/// `δ = |y|²` with `L y = x - μ` by forward substitution, for `L` in the layout of
/// `Component::chol_rows` (row-major, reciprocal diagonal); `y` is a buffer of length `d`.
fn mahalanobis_sq(l: &[f64], x: &[f64], mean: &[f64], y: &mut [f64]) -> f64 {
    let n = x.len();
    let mut delta = 0.0;
    for (i, row) in l.chunks_exact(n).enumerate() {
        let dot: f64 = row[..i].iter().zip(&y[..i]).map(|(l, yj)| l * yj).sum();
        let yi = ((x[i] - mean[i]) - dot) * row[i];
        y[i] = yi;
        delta += yi * yi;
    }
    delta
}

/// [`mahalanobis_sq`] for `N`-dimensional states (the same operations, unrolled).
#[inline(always)]
fn mahalanobis_sq_fixed<const N: usize>(l: &[f64], x: &[f64], mean: &[f64]) -> f64 {
    let rows: &[[f64; N]; N] = l.as_chunks::<N>().0.try_into().expect("a d x d factor");
    let (x, mean): (&[f64; N], &[f64; N]) = (
        x.try_into().expect("a d-vector"),
        mean.try_into().expect("a d-vector"),
    );
    let mut y = [0.0; N];
    let mut delta = 0.0;
    for i in 0..N {
        let dot: f64 = rows[i][..i].iter().zip(&y[..i]).map(|(l, yj)| l * yj).sum();
        let yi = ((x[i] - mean[i]) - dot) * rows[i][i];
        y[i] = yi;
        delta += yi * yi;
    }
    delta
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

impl ConservativePolicy {
    /// Fails unless the discounted `(√γ A, √γ B)` is stabilisable (no LQR otherwise).
    fn check_stabilisable(&self) -> Result<()> {
        let lambda = self.uncontrollable;
        if lambda * self.discount.sqrt() < 1.0 - STABILITY_MARGIN {
            return Ok(());
        }
        Err(if self.discount == 1.0 {
            PolicyError::InvalidParameter {
                name: "dynamics",
                reason: format!(
                    "the LQR of the conservative policy is not defined: {}",
                    not_stabilisable_advice(1.0)
                ),
            }
        } else {
            PolicyError::InvalidParameter {
                name: "gamma",
                reason: format!(
                    "the LQR of the conservative policy is not defined: A has a mode of modulus \
                     {lambda} that B cannot move and the discount {} does not damp it; use \
                     gamma < {} (1 / |λ|²)",
                    self.discount,
                    ((1.0 - STABILITY_MARGIN) / lambda).powi(2)
                ),
            }
        })
    }

    /// `(P, K, R + B'PB)` of the infinite-horizon LQR with state cost `Q` by the doubling (see
    /// the [module docs](self)).
    fn general_lqr(&self, q: &DMatrix<f64>) -> Result<(DMatrix<f64>, DMatrix<f64>, DMatrix<f64>)> {
        let (a, b, gamma) = (self.dynamics.a(), self.dynamics.b(), self.discount);
        let p = solve_dare(a, &self.g, q, gamma)?;
        let h = &self.control_cost + (b.transpose() * &p * b) * gamma;
        let h = (&h + h.transpose()) * 0.5;
        let chol = h
            .clone()
            .cholesky()
            .ok_or_else(|| PolicyError::NotPositiveDefinite {
                context: "R + B'PB of the conservative policy".into(),
                advice: "rescale the control cost R".into(),
            })?;
        let gain = chol.solve(&((b.transpose() * &p * a) * gamma));
        Ok((p, gain, h))
    }
}

impl Policy for ConservativePolicy {
    fn state_dim(&self) -> usize {
        self.dynamics.state_dim()
    }

    fn command_dim(&self) -> usize {
        self.dynamics.control_dim()
    }

    fn act(&mut self, _t: usize, x: &DVector<f64>) -> Result<Gaussian> {
        // The buffers are moved out for the call (an empty `Scratch` allocates nothing) and
        // put back whatever the outcome.
        let mut s = std::mem::replace(&mut self.scratch, Scratch::new(0, 0, None));
        let out = self.act_with(x, &mut s);
        self.scratch = s;
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random_spd(n: usize, scale: f64, rng: &mut ChaCha8Rng) -> DMatrix<f64> {
        let a = DMatrix::from_fn(n, n, |_, _| rng.random_range(-1.0..1.0));
        (&a * a.transpose() + DMatrix::identity(n, n) * 0.2) * scale
    }

    /// `Q + A'PA - A'PB (R + B'PB)⁻¹ B'PA - P`.
    fn dare_residual(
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

    #[test]
    fn integrator_closed_form_equals_the_doubling() {
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        for n in [1, 2, 3, 7] {
            let a = DMatrix::identity(n, n);
            let b = DMatrix::identity(n, n) * 0.01
                + DMatrix::from_fn(n, n, |_, _| rng.random_range(-0.003..0.003));
            let dynamics = LinearDynamics::new(a.clone(), b.clone(), None).unwrap();
            let r = random_spd(n, 0.5, &mut rng);
            let r_chol = r.clone().cholesky().unwrap();
            let g = &b * r_chol.solve(&b.transpose());
            let form = IntegratorForm::new(&dynamics, &g, &r_chol).expect("closed form applies");
            // From a tiny to a large state cost (far from and close to the data).
            for scale in [1e-8, 1e-3, 1.0, 1e4] {
                let q = random_spd(n, scale, &mut rng);
                let law = form.solve(&q, &r, 1.0);
                let (p, gain, h) = (law.value_matrix(), law.gain, law.h);
                let p_sda = solve_dare(&a, &g, &q, 1.0).unwrap();
                let err = (&p - &p_sda).amax();
                assert!(
                    err < 1e-8 * p_sda.amax(),
                    "n = {n}, Q scale {scale}: P error {err:e}"
                );
                let res = dare_residual(&a, &b, &q, &r, &p).amax();
                assert!(res < 1e-9 * p.amax().max(q.amax()), "residual {res:e}");
                let h_want = &r + b.transpose() * &p_sda * &b;
                let k_want = h_want
                    .clone()
                    .lu()
                    .solve(&(b.transpose() * &p_sda))
                    .unwrap();
                assert!((&h - &h_want).amax() < 1e-9 * h_want.amax());
                assert!(
                    (&gain - &k_want).amax() < 1e-7 * k_want.amax(),
                    "gain at {scale}"
                );
            }
        }
        // Not for A != I or a rank-deficient B.
        let r = DMatrix::identity(1, 1);
        let r_chol = r.clone().cholesky().unwrap();
        let b = DMatrix::from_row_slice(2, 1, &[0.0, 0.1]);
        let g = &b * r_chol.solve(&b.transpose());
        let dynamics = LinearDynamics::new(DMatrix::identity(2, 2), b, None).unwrap();
        assert!(IntegratorForm::new(&dynamics, &g, &r_chol).is_none());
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
    fn discounted_integrator_closed_form_equals_the_doubling() {
        let mut rng = ChaCha8Rng::seed_from_u64(14);
        for n in [1, 3, 4] {
            let a = DMatrix::identity(n, n);
            let b = DMatrix::identity(n, n) * 0.02
                + DMatrix::from_fn(n, n, |_, _| rng.random_range(-0.005..0.005));
            let dynamics = LinearDynamics::new(a.clone(), b.clone(), None).unwrap();
            let r = random_spd(n, 1e-2, &mut rng);
            let r_chol = r.clone().cholesky().unwrap();
            let g = &b * r_chol.solve(&b.transpose());
            let form = IntegratorForm::new(&dynamics, &g, &r_chol).expect("closed form applies");
            for gamma in [0.999, 0.98, 0.5, 0.01] {
                for scale in [1e-8, 1e-3, 1.0, 1e4] {
                    let q = random_spd(n, scale, &mut rng);
                    let law = form.solve(&q, &r, gamma);
                    let p = law.value_matrix();
                    let p_sda = solve_dare(&a, &g, &q, gamma).unwrap();
                    let err = (&p - &p_sda).amax();
                    assert!(
                        err < 1e-8 * p_sda.amax(),
                        "n = {n}, gamma {gamma}, Q scale {scale}: P error {err:e}"
                    );
                    let h_want = &r + b.transpose() * &p_sda * &b * gamma;
                    let k_want = h_want
                        .clone()
                        .lu()
                        .solve(&(b.transpose() * &p_sda * gamma))
                        .unwrap();
                    assert!((&law.h - &h_want).amax() < 1e-9 * h_want.amax());
                    assert!(
                        (&law.gain - &k_want).amax() < 1e-7 * k_want.amax(),
                        "gain at gamma {gamma}, scale {scale}"
                    );
                }
            }
        }
        // γ = 1 is the undiscounted root, bit for bit.
        for m in [0.0f64, 1e-12, 0.3, 7.0, 1e9] {
            let x = 0.5 * (m + (m * m + 4.0 * m).sqrt());
            assert_eq!(integrator_eigenvalue(m, 1.0).to_bits(), x.to_bits());
        }
    }

    #[test]
    fn discounted_feedforward_equals_the_augmented_state_lqr() {
        // With the offset c as a state, z = (x, 1), A_z = [A c; 0 1], B_z = [B; 0] and
        // Q_z = [Q -Qx*; -x*'Q x*'Qx*]: the discounted LQR of z gives u = -K x - K_1, so the
        // feedforward is -K_1 (the mode 1 of A_z is damped by the discount).
        let density = StudentTMixture {
            weights: vec![0.4, 0.6],
            components: vec![
                crate::StudentT::new(
                    5.0,
                    DVector::from_vec(vec![0.5, -0.5]),
                    DMatrix::identity(2, 2) * 0.2,
                )
                .unwrap(),
                crate::StudentT::new(
                    3.0,
                    DVector::from_vec(vec![-0.5, 0.2]),
                    DMatrix::from_row_slice(2, 2, &[0.3, 0.1, 0.1, 0.2]),
                )
                .unwrap(),
            ],
        };
        let c = DVector::from_vec(vec![0.002, -0.001]);
        let integrator = LinearDynamics::new(
            DMatrix::identity(2, 2),
            DMatrix::identity(2, 2) * 0.05,
            Some(c),
        )
        .unwrap();
        let damped = LinearDynamics::new(
            DMatrix::from_row_slice(2, 2, &[1.0, 0.05, -0.02, 0.97]),
            DMatrix::from_row_slice(2, 1, &[0.0, 0.05]),
            Some(DVector::from_vec(vec![0.01, -0.02])),
        )
        .unwrap();
        for (dynamics, closed_form) in [(integrator, true), (damped, false)] {
            let (n, m) = (dynamics.state_dim(), dynamics.control_dim());
            let r = DMatrix::identity(m, m) * 0.1;
            for gamma in [0.99, 0.9] {
                let mut policy =
                    ConservativePolicy::new(density.clone(), dynamics.clone(), r.clone())
                        .unwrap()
                        .with_discount(gamma)
                        .unwrap();
                assert_eq!(policy.integrator.is_some(), closed_form);
                let x = DVector::from_vec(vec![1.0, 2.0]);
                let (target, q) = policy.quadratic_model(&x).unwrap();
                let mut az = DMatrix::identity(n + 1, n + 1);
                az.view_mut((0, 0), (n, n)).copy_from(dynamics.a());
                az.view_mut((0, n), (n, 1)).copy_from(dynamics.c());
                let mut bz = DMatrix::zeros(n + 1, m);
                bz.view_mut((0, 0), (n, m)).copy_from(dynamics.b());
                let qx = &q * &target;
                let mut qz = DMatrix::zeros(n + 1, n + 1);
                qz.view_mut((0, 0), (n, n)).copy_from(&q);
                qz.view_mut((0, n), (n, 1)).copy_from(&(-&qx));
                qz.view_mut((n, 0), (1, n)).copy_from(&(-qx.transpose()));
                qz[(n, n)] = target.dot(&qx);
                let gz = &bz * r.clone().cholesky().unwrap().solve(&bz.transpose());
                let pz = solve_dare(&az, &gz, &qz, gamma).unwrap();
                let hz = &r + bz.transpose() * &pz * &bz * gamma;
                let kz = hz
                    .clone()
                    .cholesky()
                    .unwrap()
                    .solve(&(bz.transpose() * &pz * &az * gamma));
                let mut xz = DVector::from_element(n + 1, 1.0);
                xz.rows_mut(0, n).copy_from(&x);
                let want = -(&kz * &xz);
                let got = policy.act(0, &x).unwrap();
                assert!(
                    (got.mean() - &want).amax() < 1e-8 * want.amax(),
                    "gamma {gamma}: {} vs {want}",
                    got.mean()
                );
                assert!((got.precision() - &hz).amax() < 1e-9 * hz.amax());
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
        // ... so the policy needs γ < 1 / 1.2²; the error says so.
        let density = StudentTMixture {
            weights: vec![1.0],
            components: vec![
                crate::StudentT::new(5.0, DVector::zeros(2), DMatrix::identity(2, 2)).unwrap(),
            ],
        };
        let dynamics = LinearDynamics::new(a, b, None).unwrap();
        let r = DMatrix::identity(1, 1);
        let policy = ConservativePolicy::new(density, dynamics, r).unwrap();
        let x = DVector::from_vec(vec![0.1, 0.2]);
        let err = policy
            .clone()
            .with_discount(0.9)
            .unwrap()
            .act(0, &x)
            .unwrap_err();
        assert!(
            matches!(err, PolicyError::InvalidParameter { name: "gamma", .. }),
            "{err}"
        );
        assert!(
            policy
                .clone()
                .with_discount(0.6)
                .unwrap()
                .act(0, &x)
                .is_ok()
        );
    }

    #[test]
    fn integrator_with_an_offset_uses_the_stationary_feedforward() {
        // x' = x + dt u + c: holding any state costs the command -c/dt; the law must match a
        // long-horizon LQT of the same quadratic model.
        let density = StudentTMixture {
            weights: vec![1.0],
            components: vec![
                crate::StudentT::new(
                    5.0,
                    DVector::from_vec(vec![0.5, -0.5]),
                    DMatrix::identity(2, 2) * 0.2,
                )
                .unwrap(),
            ],
        };
        let c = DVector::from_vec(vec![0.002, -0.001]);
        let dynamics = LinearDynamics::new(
            DMatrix::identity(2, 2),
            DMatrix::identity(2, 2) * 0.05,
            Some(c),
        )
        .unwrap();
        let r = DMatrix::identity(2, 2) * 0.1;
        let mut policy = ConservativePolicy::new(density, dynamics.clone(), r.clone()).unwrap();
        assert!(policy.integrator.is_some());
        let x = DVector::from_vec(vec![1.0, 2.0]);
        let (target, q) = policy.quadratic_model(&x).unwrap();
        let horizon = 3000;
        let cost =
            crate::TrackingCost::new(vec![q; horizon + 1], vec![target; horizon + 1], r).unwrap();
        let want = crate::Lqt::solve(&dynamics, &cost)
            .unwrap()
            .policy(0, &x)
            .unwrap();
        let got = policy.act(0, &x).unwrap();
        assert!(
            (got.mean() - want.mean()).amax() < 1e-8 * want.mean().amax(),
            "{} vs {}",
            got.mean(),
            want.mean()
        );
    }
}
