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
//! With the dynamics `x_{t+1} = A x_t + B u_t + c`, the control cost `1/2 u' R u` and a
//! discount `γ` in `(0, 1]` (1 by default), the infinite-horizon problem with state cost
//! `1/2 (x - x*)' Q (x - x*)` has the DARE solution
//! `P = Q + γA'PA - γ²A'PB (R + γB'PB)⁻¹ B'PA`, the gain `K = γ (R + γB'PB)⁻¹ B'PA` and the
//! stationary feedforward `k = γ (R + γB'PB)⁻¹ B' (s - P c)`,
//! `s = (I - γ (A - BK)')⁻¹ (Q x* - γ (A - BK)' P c)` (derived in [`crate::riccati`]; for
//! `A = I, c = 0` it is `k = K x*`). The policy is the maximum-entropy Gaussian of eq.
//! `LQR_policy`,
//!
//! ```text
//! p(u | x) = N(-K x + k, (R + γB'PB)⁻¹).
//! ```
//!
//! The quadratic model is rebuilt at every call around the current `x` (a receding,
//! iterative-LQR-like linearisation), so the policy follows the shape of the density, not just
//! one Gaussian around its mean: it pulls toward the nearest high-density region.
//!
//! # Discount
//!
//! Without a discount the LQR exists only if `(A, B)` is stabilisable. With fewer commands
//! than states and `A = I` (pixel-space servoing: `x` in R^4, `u` in R^3, `B = dt J` of rank
//! 3) one direction of `x` cannot be moved and its cost grows without bound; a discount
//! `γ < 1` ([`ConservativePolicy::with_discount`], e.g. 0.98) bounds it by `Q / (1 - γ)` and
//! makes the policy well defined: it moves the state along what `B` reaches, toward the
//! density, and leaves the rest. The dynamics are checked (PBH test) when set, and `act`
//! fails with advice (use a discount, or a smaller one) if the LQR does not exist.
//! [`ConservativePolicy::set_dynamics`] swaps `A, B, c` cheaply for a `B = dt J(x)`
//! re-linearised at every step.
//!
//! # The authors' form: responsible components and a finite horizon
//!
//! [`ConservativePolicy::with_state_cost`] with [`StateCost::Responsible`] builds the state
//! cost as the authors' notebooks do (pbdlib-python, `pop/`): responsibilities with Gaussian
//! kernels on the Student-t scales, `r_k ∝ π_k N(x | μ_k, S_k)` over the components of weight
//! at least `min_weight`, the target `x* = Σ_k r_k μ_k` and `Q = (Σ_k r_k S_k)⁻¹`. Far from the
//! data the nearest components still own the state and the pull back grows with the
//! distance, where the majoriser's fades with a heavy tail.
//! [`ConservativePolicy::with_horizon`] replaces the infinite-horizon LQR by the first command
//! of an `N`-step LQT with that cost at every step, re-solved at every call (a receding
//! horizon; the authors: 10 steps at 20 Hz):
//!
//! ```text
//! P_N = Q, v_N = Q x*;   H = R + γ B'P_{t+1}B,   K_t = γ H⁻¹ B'P_{t+1} A,
//! P_t = Q + γ A'P_{t+1}(A - B K_t),   v_t = Q x* + γ (A - B K_t)'(v_{t+1} - P_{t+1} c),
//! p(u | x) = N(-K_0 x + γ H_0⁻¹ B'(v_1 - P_1 c), H_0⁻¹),
//! ```
//!
//! which needs neither a stabilisable `(A, B)` nor a discount (a test checks it against
//! [`crate::lqt::Lqt`]).
//!
//! # The cost along the plan
//!
//! [`ConservativePolicy::with_relinearisation`] (with a finite horizon) builds the state cost of
//! each step `t` of the horizon around the state planned for that step instead of the current
//! one, `(x*_t, Q_t)` = the quadratic model at `x̂_t`, and iterates: pass 0 plans with the cost
//! at `x` at every step (the form above), each further pass rolls the plan out from `x` with
//! the last pass's feedback law, `x̂_{t+1} = A x̂_t + B (k_t - K_t x̂_t) + c`, and solves the
//! time-varying LQT again (a Gauss-Newton iterative LQR on `-log p(x)`; the policy is the
//! first command of the last pass, with precision `H_0`). For a state of positions and
//! velocities whose density's components lie along a cycle, the plan then runs through the
//! components ahead instead of settling where the current component's cost is least at rest:
//! the limit cycle of the paper's Fig. `cyclic` (a test checks it on an 8-component cycle).
//!
//! # Solving the DARE at every call
//!
//! For `A = I` and `B` of full row rank a closed form (one symmetric eigendecomposition, for
//! every `γ`); otherwise (a tall `B`, any other `A`) the structure-preserving doubling, about
//! 15-20 steps whatever the previous call: see [`crate::riccati`] for both.
//!
//! # Layout
//!
//! This file holds the policy's types, its construction and settings and the [`Policy`]
//! impl; `model.rs` the state cost (the quadratic model at a state, both [`StateCost`]
//! forms); `solve.rs` the command (the LQR, the finite horizon and the plan re-linearised
//! along it, from that cost); `tests.rs` the unit tests.

use nalgebra::{Cholesky, DMatrix, DVector, Dyn};

use super::{Policy, check_control_cost};
use crate::bgmm::BayesianGmm;
use crate::error::{PolicyError, Result};
use crate::gaussian::Gaussian;
use crate::lqt::LinearDynamics;
use crate::numerics::ln_gamma;
use crate::riccati::{self, IntegratorForm, IntegratorLaw};
use crate::student_t::StudentTMixture;

mod model;
mod solve;
#[cfg(test)]
mod tests;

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
    /// `S_k`.
    scale: DMatrix<f64>,
    /// `π_k`.
    weight: f64,
    /// `ln π_k - 1/2 ln|S_k|` (the Gaussian kernel's constant, for [`StateCost::Responsible`]).
    log_c_gauss: f64,
}

/// How the conservative policy's state cost is built from the state density at `x` (see the
/// [module docs](self)).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum StateCost {
    /// The local quadratic majoriser of `-log p(x)` of the Student-t mixture,
    /// `Q = Σ_k r_k w_k S_k⁻¹`, `x* = Q⁻¹ Σ_k r_k w_k S_k⁻¹ μ_k` (the default).
    #[default]
    Majoriser,
    /// The authors' form (pbdlib-python, `pop/` notebooks): the components whose weight is at
    /// least `min_weight`, responsibilities `r_k ∝ π_k N(x | μ_k, S_k)` (Gaussian kernels on
    /// the Student-t scales, so a far state is still owned by the nearest components and the
    /// pull back does not fade with the distance as a heavy tail's gradient does), the target
    /// `x* = Σ_k r_k μ_k` and `Q = (Σ_k r_k S_k)⁻¹`.
    Responsible {
        /// Components of smaller weight are left out (the authors: 0.01).
        min_weight: f64,
        /// `Some(m)`: the responsibilities come from the marginal over the first `m` state
        /// dimensions only (the position of a `[position; velocity]` state: the authors'
        /// notebooks take them on the position, `marginal_model(slice(0, 2))`), while the
        /// target and `Q` are over the whole state, so that the velocity target is that of the
        /// components owning the position, whatever the current velocity; `None`: the whole
        /// state.
        marginal_dims: Option<usize>,
    },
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
    /// How the state cost is built.
    state_cost: StateCost,
    /// `None`: the infinite-horizon LQR; `Some(n)`: the `n`-step finite-horizon LQT with the
    /// state cost at every step (the first command of the receding horizon).
    horizon: Option<usize>,
    /// With a finite horizon: how many times the state cost is re-built along the planned
    /// rollout ([`ConservativePolicy::with_relinearisation`]); 0: the cost at the current
    /// state at every step.
    relinearisations: usize,
    /// Buffers of [`Policy::act`], reused from call to call.
    scratch: Scratch,
}

/// The buffers of one [`Policy::act`] call of a [`ConservativePolicy`], kept in the policy (it
/// acts with `&mut self`) so that a control step of the default form (the majoriser, the
/// infinite horizon) allocates only the Gaussian it returns; [`StateCost::Responsible`] and
/// the finite horizon allocate their small matrices per call. Their contents between calls
/// mean nothing; a clone of the policy gets its own.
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

/// `G = B R⁻¹ B'` (symmetrised), the closed form if it applies to `dynamics` and the largest
/// uncontrollable mode of `A` (the PBH test of [`crate::riccati`]).
fn control_factors(
    dynamics: &LinearDynamics,
    r_chol: &Cholesky<f64, Dyn>,
) -> Result<(DMatrix<f64>, Option<IntegratorForm>, f64)> {
    let b = dynamics.b();
    let g = b * r_chol.solve(&b.transpose());
    let g = (&g + g.transpose()) * 0.5;
    let integrator = IntegratorForm::new(dynamics.a(), b, &g, r_chol);
    let uncontrollable = riccati::largest_uncontrollable_mode(dynamics.a(), b)?;
    Ok((g, integrator, uncontrollable))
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
            let scale = t.scale().clone();
            components.push(Component {
                scale,
                weight: *w,
                log_c_gauss: w.ln() - 0.5 * log_det,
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
            state_cost: StateCost::Majoriser,
            horizon: None,
            relinearisations: 0,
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

    /// The same policy with another state cost ([`StateCost`]; default
    /// [`StateCost::Majoriser`]).
    ///
    /// Errors: a `min_weight` not in `[0, 1)`, or one that leaves out every component, a
    /// `marginal_dims` of 0 or above the state's dimension ([`PolicyError::InvalidParameter`]).
    pub fn with_state_cost(mut self, cost: StateCost) -> Result<Self> {
        if let StateCost::Responsible {
            min_weight,
            marginal_dims,
        } = cost
        {
            let n = self.dynamics.state_dim();
            if let Some(m) = marginal_dims
                && !(1..=n).contains(&m)
            {
                return Err(PolicyError::InvalidParameter {
                    name: "marginal_dims",
                    reason: format!(
                        "marginal_dims = {m}: the responsibilities' marginal must cover 1 to {n} \
                         (the state's dimension) leading dimensions"
                    ),
                });
            }
            let max = self.components.iter().map(|c| c.weight).fold(0.0, f64::max);
            if !(min_weight.is_finite() && (0.0..1.0).contains(&min_weight)) || max < min_weight {
                return Err(PolicyError::InvalidParameter {
                    name: "min_weight",
                    reason: format!(
                        "min_weight = {min_weight}: must be in [0, 1) and at most the largest \
                         component weight ({max}); the authors use 0.01"
                    ),
                });
            }
        }
        self.state_cost = cost;
        Ok(self)
    }

    /// The same policy as the first command of an `steps`-step finite-horizon LQT (the state
    /// cost at every step and at the end, re-solved at every call: a receding horizon, as in
    /// the authors' notebooks, 10 steps) instead of the infinite-horizon LQR. The finite
    /// horizon needs no stabilisable `(A, B)` and no discount.
    ///
    /// Errors: `steps = 0` ([`PolicyError::InvalidParameter`]).
    pub fn with_horizon(mut self, steps: usize) -> Result<Self> {
        if steps == 0 {
            return Err(PolicyError::InvalidParameter {
                name: "horizon",
                reason: "a horizon of 0 steps: give at least 1".into(),
            });
        }
        self.horizon = Some(steps);
        Ok(self)
    }

    /// With the finite horizon ([`ConservativePolicy::with_horizon`], to be set first): the
    /// state cost of each step of the horizon is the quadratic model of `-log p` around the
    /// state planned for that step, re-built `passes` times (a Gauss-Newton iterative LQR on
    /// `-log p(x)`): pass 0 plans with the cost at the current state at every step, each pass
    /// then rolls the plan out from `x` with its feedback law and re-builds the cost at every
    /// step around the rolled-out states (see the [module docs](self)). A density whose
    /// components carry velocities (a `[position; velocity]` state) then lays the plan along
    /// the components it visits, so a limit cycle is followed, not stopped at.
    ///
    /// Errors: no finite horizon set ([`PolicyError::InvalidParameter`]).
    pub fn with_relinearisation(mut self, passes: usize) -> Result<Self> {
        if self.horizon.is_none() && passes > 0 {
            return Err(PolicyError::InvalidParameter {
                name: "passes",
                reason: "re-building the state cost along the plan needs a finite horizon:                          call with_horizon first"
                    .into(),
            });
        }
        self.relinearisations = passes;
        Ok(self)
    }

    /// The number of re-builds of the state cost along the plan (0 unless set by
    /// [`ConservativePolicy::with_relinearisation`]).
    pub fn relinearisations(&self) -> usize {
        self.relinearisations
    }

    /// The state cost in use.
    pub fn state_cost(&self) -> StateCost {
        self.state_cost
    }

    /// The finite horizon in steps, if any.
    pub fn horizon(&self) -> Option<usize> {
        self.horizon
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

    /// From a BGMM: the state density is the marginal over the columns `state_dims` (in that
    /// order) of its fitted components' posterior predictive (eq. `posterior_pred`), **without
    /// the Dirichlet process's prior component** ([`BayesianGmm::posterior_predictive`]'s
    /// last one), the weights renormalised.
    ///
    /// Why without it: the prior component is the predictive of a new cluster that no
    /// demonstration has visited, centred on the prior mean (the data's mean) with the
    /// heaviest tails of the mixture (`ν0 - d + 1` degrees of freedom, 3 with the recipes'
    /// `ν0 = d + 2`). However small its weight (1.7e-4 in the obstacle model), those tails make
    /// it the most responsible component everywhere off the data, so the local quadratic's
    /// target became the data's mean: for the obstacle task a joint-space point between the
    /// start region and the goal, which the arm reached through the pillar (im+cs collided in
    /// 30 of 60 episodes at the tuning starts and 25 of 60 at the report starts; without the
    /// prior component in 0 and 0; see `policy/tasks/README.md`). The conservative policy is
    /// meant to return to the states where the imitation policy is known (paper Sec. IV), which
    /// are the fitted components. The imitation policy keeps the prior component: there it is
    /// how its uncertainty grows far from the data.
    ///
    /// [`ConservativePolicy::from_bgmm_with_prior`] keeps it.
    ///
    /// Errors: as [`ConservativePolicy::new`], and `state_dims` out of range.
    pub fn from_bgmm(
        model: &BayesianGmm,
        state_dims: &[usize],
        dynamics: LinearDynamics,
        control_cost: DMatrix<f64>,
    ) -> Result<Self> {
        Self::from_predictive(model, state_dims, dynamics, control_cost, false)
    }

    /// As [`ConservativePolicy::from_bgmm`] but the state density is the whole posterior
    /// predictive, the Dirichlet process's prior component included (off the data the
    /// policy then pulls toward the prior mean, the data's mean).
    pub fn from_bgmm_with_prior(
        model: &BayesianGmm,
        state_dims: &[usize],
        dynamics: LinearDynamics,
        control_cost: DMatrix<f64>,
    ) -> Result<Self> {
        Self::from_predictive(model, state_dims, dynamics, control_cost, true)
    }

    fn from_predictive(
        model: &BayesianGmm,
        state_dims: &[usize],
        dynamics: LinearDynamics,
        control_cost: DMatrix<f64>,
        with_prior: bool,
    ) -> Result<Self> {
        let predictive = model.posterior_predictive()?;
        let fitted = if with_prior {
            predictive.components.len()
        } else {
            model.n_components()
        };
        let components = predictive
            .components
            .iter()
            .take(fitted)
            .map(|t| t.marginal(state_dims))
            .collect::<Result<Vec<_>>>()?;
        let mut weights: Vec<f64> = predictive.weights.into_iter().take(fitted).collect();
        let total: f64 = weights.iter().sum();
        if total > 0.0 && total.is_finite() {
            for w in &mut weights {
                *w /= total;
            }
        }
        Self::new(
            StudentTMixture {
                weights,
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
