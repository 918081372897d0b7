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

use nalgebra::{Cholesky, DMatrix, DVector, Dyn};

use super::{Policy, check_control_cost, check_state};
use crate::bgmm::BayesianGmm;
use crate::error::{PolicyError, Result};
use crate::gaussian::Gaussian;
use crate::lqt::LinearDynamics;
use crate::numerics::{ln_gamma, small};
use crate::riccati::{self, IntegratorForm, IntegratorLaw, LawRef};
use crate::student_t::StudentTMixture;

/// The feedback law `(K_t, k_t)` of one step of a finite-horizon LQT: `u_t = k_t - K_t x_t`.
type StepLaw = (DMatrix<f64>, DVector<f64>);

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
        if let StateCost::Responsible {
            min_weight,
            marginal_dims,
        } = self.state_cost
        {
            return self.responsible_model_into(x, min_weight, marginal_dims, s);
        }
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

    /// [`StateCost::Responsible`]'s target and curvature into `s.target` and `s.q`.
    fn responsible_model_into(
        &self,
        x: &DVector<f64>,
        min_weight: f64,
        marginal_dims: Option<usize>,
        s: &mut Scratch,
    ) -> Result<()> {
        let (xs, y) = (x.as_slice(), &mut s.y);
        let n = xs.len();
        for (c, f) in self.components.iter().zip(&mut s.f) {
            *f = if c.weight < min_weight {
                f64::NEG_INFINITY
            } else if let Some(m) = marginal_dims.filter(|m| *m < n) {
                // The leading m x m block of S_k has the leading block of its Cholesky factor:
                // forward substitution on the first m rows (their stored diagonals are the
                // pivots' reciprocals), and ln|S_pp| = 2 Σ_{i<m} ln L_ii.
                let l = &c.chol_rows;
                let (mut delta, mut log_det_half) = (0.0, 0.0);
                for i in 0..m {
                    let mut r = xs[i] - c.mean[i];
                    for j in 0..i {
                        r -= l[i * n + j] * y[j];
                    }
                    y[i] = r * l[i * n + i];
                    delta += y[i] * y[i];
                    log_det_half -= l[i * n + i].ln();
                }
                c.weight.ln() - log_det_half - 0.5 * delta
            } else {
                let (l, mean) = (&c.chol_rows, c.mean.as_slice());
                let delta = small::with_const_dim!(n, N => mahalanobis_sq_fixed::<N>(l, xs, mean),
                    _ => mahalanobis_sq(l, xs, mean, y));
                c.log_c_gauss - 0.5 * delta
            };
        }
        let max = s.f.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        if !max.is_finite() {
            return Err(PolicyError::NonFinite {
                context: "the conservative policy's responsibilities at this state".into(),
            });
        }
        let mut sum = 0.0;
        for v in &mut s.f {
            *v = (*v - max).exp();
            sum += *v;
        }
        let mut cov = DMatrix::<f64>::zeros(n, n);
        s.target.fill(0.0);
        for (c, f) in self.components.iter().zip(&mut s.f) {
            *f /= sum;
            if *f < 1e-17 {
                continue;
            }
            cov += &c.scale * *f;
            s.target.axpy(*f, &c.mean, 1.0);
        }
        let chol = cov
            .cholesky()
            .ok_or_else(|| PolicyError::NotPositiveDefinite {
                context: "the responsible components' covariance of the conservative policy".into(),
                advice: "increase the covariance prior of the model".into(),
            })?;
        let q = chol.inverse();
        s.q.copy_from(&((&q + q.transpose()) * 0.5));
        Ok(())
    }

    /// The backward pass of the `steps`-step LQT whose state cost at step `t` is
    /// `cost(t) = (Q_t, Q_t x*_t)`: `P_N = Q_N`, `v_N = Q_N x*_N`; `H_t = R + γ B'P_{t+1}B`,
    /// `K_t = γ H_t⁻¹ B'P_{t+1}A`, `k_t = γ H_t⁻¹ B'(v_{t+1} - P_{t+1}c)`,
    /// `P_t = Q_t + γ A'P_{t+1}(A - B K_t)`, `v_t = Q_t x*_t + γ (A - B K_t)'(v_{t+1} -
    /// P_{t+1}c)`. Returns the law `(K_t, k_t)` of every step (`u_t = k_t - K_t x_t`) and
    /// `H_0`, the first command's precision.
    fn backward_pass<'c>(
        &self,
        steps: usize,
        cost: &dyn Fn(usize) -> (&'c DMatrix<f64>, &'c DVector<f64>),
    ) -> Result<(Vec<StepLaw>, DMatrix<f64>)> {
        let (a, b, c) = (self.dynamics.a(), self.dynamics.b(), self.dynamics.c());
        let gamma = self.discount;
        let (q_end, qz_end) = cost(steps);
        let (mut p, mut v) = (q_end.clone(), qz_end.clone());
        let mut gains = Vec::with_capacity(steps);
        let mut first = None;
        for t in (0..steps).rev() {
            let pb = &p * b;
            let h = &self.control_cost + b.tr_mul(&pb) * gamma;
            let h = (&h + h.transpose()) * 0.5;
            let hc = h
                .clone()
                .cholesky()
                .ok_or_else(|| PolicyError::NotPositiveDefinite {
                    context: "R + B'PB of the conservative policy's finite horizon".into(),
                    advice: "R must be positive definite".into(),
                })?;
            let k = hc.solve(&(pb.transpose() * a)) * gamma;
            let w = &v - &p * c;
            let ff = hc.solve(&(b.transpose() * &w)) * gamma;
            if t == 0 {
                first = Some(h);
            } else {
                let acl = a - b * &k;
                let (qt, qzt) = cost(t);
                let p_next = qt + (a.transpose() * &p * &acl) * gamma;
                v = qzt + acl.transpose() * w * gamma;
                p = (&p_next + p_next.transpose()) * 0.5;
            }
            gains.push((k, ff));
        }
        gains.reverse();
        Ok((gains, first.expect("steps >= 1")))
    }

    /// The first command of the `steps`-step LQT with the state cost `(x*, Q)` of `s` at every
    /// step ([`ConservativePolicy::backward_pass`]): `u = k_0 - K_0 x` with precision `H_0`.
    fn finite_horizon(&self, x: &DVector<f64>, steps: usize, s: &Scratch) -> Result<Gaussian> {
        let qz = &s.q * &s.target;
        let (gains, h) = self.backward_pass(steps, &|_| (&s.q, &qz))?;
        let (k, ff) = &gains[0];
        Gaussian::from_precision(ff - k * x, h)
    }

    /// The first command of the `steps`-step LQT whose state cost at step `t` is the
    /// quadratic model around the planned `x_t`, re-built `passes` times along the rollout
    /// (see [`ConservativePolicy::with_relinearisation`]; the backward pass of
    /// [`ConservativePolicy::backward_pass`]), then `x_{t+1} = A x_t + B(k_t - K_t x_t) + c`
    /// from `x_0 = x`.
    fn finite_horizon_along_plan(
        &self,
        x: &DVector<f64>,
        steps: usize,
        passes: usize,
        s: &mut Scratch,
    ) -> Result<Gaussian> {
        let (a, b, c) = (self.dynamics.a(), self.dynamics.b(), self.dynamics.c());
        // Pass 0: the cost at x at every step, built once.
        self.quadratic_model_into(x, s)?;
        let qz = &s.q * &s.target;
        let mut law = self.backward_pass(steps, &|_| (&s.q, &qz))?;
        let mut plan = vec![x.clone(); steps + 1];
        for _ in 0..passes {
            // The rollout from x with the last pass's law, then the cost around each planned
            // state (the backward pass reads the cost of steps 1 to N only).
            for (t, (k, ff)) in law.0.iter().enumerate() {
                let u = ff - k * &plan[t];
                plan[t + 1] = a * &plan[t] + b * u + c;
            }
            let mut costs = Vec::with_capacity(steps);
            for xt in &plan[1..] {
                self.quadratic_model_into(xt, s)?;
                let qz = &s.q * &s.target;
                costs.push((s.q.clone(), qz));
            }
            law = self.backward_pass(steps, &|t| (&costs[t - 1].0, &costs[t - 1].1))?;
        }
        let (gains, h) = law;
        let (k, ff) = &gains[0];
        Gaussian::from_precision(ff - k * x, h)
    }

    /// [`Policy::act`] with the buffers `s`.
    fn act_with(&self, x: &DVector<f64>, s: &mut Scratch) -> Result<Gaussian> {
        if let Some(steps) = self.horizon {
            if self.relinearisations > 0 {
                return self.finite_horizon_along_plan(x, steps, self.relinearisations, s);
            }
            self.quadratic_model_into(x, s)?;
            return self.finite_horizon(x, steps, s);
        }
        riccati::check_stabilisable(
            self.uncontrollable,
            self.discount,
            "the conservative policy",
        )?;
        self.quadratic_model_into(x, s)?;
        let (a, b, c) = (self.dynamics.a(), self.dynamics.b(), self.dynamics.c());
        let gamma = self.discount;
        if let (Some(form), Some(law)) = (&self.integrator, s.law.as_mut()) {
            form.solve_into(&s.q, &self.control_cost, gamma, law);
            if self.no_offset {
                // With A = I and c = 0 every state is an equilibrium: k = K x*.
                small::mul_vec_to(law.gain(), s.target.as_slice(), &mut s.k_target);
            } else {
                let p = law.value_matrix();
                let law_ref = LawRef {
                    gamma,
                    p: &p,
                    gain: law.gain(),
                    precision: law.precision(),
                };
                let k = riccati::stationary_feedforward(a, b, c, &s.q, &s.target, law_ref)?;
                s.k_target.copy_from_slice(k.as_slice());
            }
            small::mul_vec_to(law.gain(), x.as_slice(), &mut s.k_x);
            let mean = DVector::from_iterator(
                s.k_x.len(),
                s.k_target.iter().zip(&s.k_x).map(|(k, kx)| k - kx),
            );
            return Gaussian::from_precision(mean, law.precision().clone());
        }
        // The doubling ([`crate::riccati`]).
        let p = riccati::solve_dare(a, &self.g, &s.q, gamma)?;
        let (gain, h) = riccati::discounted_law(a, b, &self.control_cost, &p, gamma)?;
        let law = LawRef {
            gamma,
            p: &p,
            gain: &gain,
            precision: &h,
        };
        let k = riccati::stationary_feedforward(a, b, c, &s.q, &s.target, law)?;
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
                let pz = riccati::solve_dare(&az, &gz, &qz, gamma).unwrap();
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
    fn a_mode_the_discount_does_not_damp_is_a_typed_error() {
        // A mode of 1.2 that B does not reach: the policy needs γ < 1 / 1.2²; the error says so.
        let a = DMatrix::from_row_slice(2, 2, &[1.2, 0.0, 0.0, 0.5]);
        let b = DMatrix::from_row_slice(2, 1, &[0.0, 1.0]);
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

    fn two_component_density() -> StudentTMixture {
        StudentTMixture {
            weights: vec![0.3, 0.695, 0.005],
            components: vec![
                crate::StudentT::new(
                    6.0,
                    DVector::from_vec(vec![0.5, -0.5]),
                    DMatrix::from_row_slice(2, 2, &[0.2, 0.05, 0.05, 0.1]),
                )
                .unwrap(),
                crate::StudentT::new(
                    4.0,
                    DVector::from_vec(vec![-0.5, 0.2]),
                    DMatrix::from_row_slice(2, 2, &[0.3, 0.1, 0.1, 0.2]),
                )
                .unwrap(),
                crate::StudentT::new(
                    0.3,
                    DVector::from_vec(vec![5.0, 5.0]),
                    DMatrix::identity(2, 2) * 0.01,
                )
                .unwrap(),
            ],
        }
    }

    /// `x' = x + 0.05 u` in 2-D.
    fn integrator_2d() -> LinearDynamics {
        LinearDynamics::new(
            DMatrix::identity(2, 2),
            DMatrix::identity(2, 2) * 0.05,
            None,
        )
        .unwrap()
    }

    #[test]
    fn responsible_cost_is_the_weighted_mean_and_covariance_of_the_heavy_components() {
        let density = two_component_density();
        let dynamics = integrator_2d();
        let policy = ConservativePolicy::new(density.clone(), dynamics, DMatrix::identity(2, 2))
            .unwrap()
            .with_state_cost(StateCost::Responsible {
                min_weight: 0.01,
                marginal_dims: None,
            })
            .unwrap();
        // The third component (weight 0.005 < 0.01) sits on x: it is left out all the same.
        let x = DVector::from_vec(vec![5.0, 5.0]);
        let (target, q) = policy.quadratic_model(&x).unwrap();
        let gauss = |k: usize| {
            let t = &density.components[k];
            let g = crate::Gaussian::new(t.mean().clone(), t.scale().clone()).unwrap();
            density.weights[k].ln() + g.log_pdf(&x)
        };
        let (l0, l1) = (gauss(0), gauss(1));
        let m = l0.max(l1);
        let (r0, r1) = ((l0 - m).exp(), (l1 - m).exp());
        let (r0, r1) = (r0 / (r0 + r1), r1 / (r0 + r1));
        let c = &density.components;
        let want_target = c[0].mean() * r0 + c[1].mean() * r1;
        let want_cov = c[0].scale() * r0 + c[1].scale() * r1;
        assert!(
            (&target - &want_target).norm() < 1e-12,
            "{target} vs {want_target}"
        );
        let cov = q.clone().try_inverse().unwrap();
        assert!((&cov - &want_cov).norm() < 1e-10, "{cov} vs {want_cov}");
        // A min_weight above every component's weight is refused.
        let dynamics = policy.dynamics().clone();
        let e = ConservativePolicy::new(density, dynamics, DMatrix::identity(2, 2))
            .unwrap()
            .with_state_cost(StateCost::Responsible {
                min_weight: 0.8,
                marginal_dims: None,
            })
            .unwrap_err();
        assert!(e.to_string().contains("min_weight"), "{e}");
    }

    #[test]
    fn responsible_cost_on_a_marginal_takes_the_responsibilities_of_the_leading_dimensions() {
        let density = two_component_density();
        let dynamics = integrator_2d();
        let make = |m| {
            ConservativePolicy::new(density.clone(), dynamics.clone(), DMatrix::identity(2, 2))
                .unwrap()
                .with_state_cost(StateCost::Responsible {
                    min_weight: 0.01,
                    marginal_dims: Some(m),
                })
        };
        let policy = make(1).unwrap();
        // x1 far from both components' second coordinates: on the whole state it would
        // decide; on the marginal of x0 only x0 counts.
        let x = DVector::from_vec(vec![0.1, 40.0]);
        let (target, q) = policy.quadratic_model(&x).unwrap();
        let c = &density.components;
        let gauss = |k: usize| {
            let (mu, var) = (c[k].mean()[0], c[k].scale()[(0, 0)]);
            density.weights[k].ln() - 0.5 * var.ln() - 0.5 * (x[0] - mu) * (x[0] - mu) / var
        };
        let (l0, l1) = (gauss(0), gauss(1));
        let m = l0.max(l1);
        let (r0, r1) = ((l0 - m).exp(), (l1 - m).exp());
        let (r0, r1) = (r0 / (r0 + r1), r1 / (r0 + r1));
        assert!(
            r0 > 0.3 && r1 > 0.3,
            "both components share x0 = 0.1: {r0} {r1}"
        );
        let want_target = c[0].mean() * r0 + c[1].mean() * r1;
        let want_cov = c[0].scale() * r0 + c[1].scale() * r1;
        assert!(
            (&target - &want_target).norm() < 1e-12,
            "{target} vs {want_target}"
        );
        let cov = q.try_inverse().unwrap();
        assert!((&cov - &want_cov).norm() < 1e-10, "{cov} vs {want_cov}");
        // The whole state's marginal is the plain responsible cost.
        let all =
            ConservativePolicy::new(density.clone(), dynamics.clone(), DMatrix::identity(2, 2))
                .unwrap()
                .with_state_cost(StateCost::Responsible {
                    min_weight: 0.01,
                    marginal_dims: None,
                })
                .unwrap();
        let y = DVector::from_vec(vec![0.3, -0.1]);
        let (a, qa) = all.quadratic_model(&y).unwrap();
        let (b, qb) = make(2).unwrap().quadratic_model(&y).unwrap();
        assert!((&a - &b).norm() < 1e-12 && (&qa - &qb).norm() < 1e-9 * qa.norm());
        for bad in [0, 3] {
            let e = make(bad).unwrap_err();
            assert!(e.to_string().contains("marginal_dims"), "{e}");
        }
    }

    #[test]
    fn finite_horizon_is_the_first_command_of_the_lqt_with_the_cost_at_every_step() {
        let density = two_component_density();
        let damped = LinearDynamics::new(
            DMatrix::from_row_slice(2, 2, &[1.0, 0.05, -0.02, 0.97]),
            DMatrix::from_row_slice(2, 1, &[0.0, 0.05]),
            Some(DVector::from_vec(vec![0.01, -0.02])),
        )
        .unwrap();
        for dynamics in [damped, integrator_2d()] {
            let m = dynamics.control_dim();
            let r = DMatrix::identity(m, m) * 0.3;
            for cost in [
                StateCost::Majoriser,
                StateCost::Responsible {
                    min_weight: 0.01,
                    marginal_dims: None,
                },
            ] {
                for steps in [1usize, 10] {
                    let mut policy =
                        ConservativePolicy::new(density.clone(), dynamics.clone(), r.clone())
                            .unwrap()
                            .with_state_cost(cost)
                            .unwrap()
                            .with_horizon(steps)
                            .unwrap();
                    let x = DVector::from_vec(vec![1.0, -2.0]);
                    let (target, q) = policy.quadratic_model(&x).unwrap();
                    let lqt = crate::lqt::Lqt::solve(
                        &dynamics,
                        &crate::lqt::TrackingCost::new(
                            vec![q; steps + 1],
                            vec![target; steps + 1],
                            r.clone(),
                        )
                        .unwrap(),
                    )
                    .unwrap();
                    let want = lqt.policy(0, &x).unwrap();
                    let got = policy.act(0, &x).unwrap();
                    assert!(
                        (got.mean() - want.mean()).norm() < 1e-9 * (1.0 + want.mean().norm()),
                        "{cost:?} {steps}: {} vs {}",
                        got.mean(),
                        want.mean()
                    );
                    assert!(
                        (got.precision_ref() - want.precision_ref()).norm()
                            < 1e-9 * want.precision_ref().norm()
                    );
                }
            }
        }
        let p = ConservativePolicy::new(
            density,
            LinearDynamics::new(DMatrix::identity(2, 2), DMatrix::identity(2, 2), None).unwrap(),
            DMatrix::identity(2, 2),
        )
        .unwrap();
        assert!(p.with_horizon(0).is_err());
    }

    /// A limit cycle in `[position; velocity]` (2-D): eight Student-t components along the unit
    /// circle, each the moments of its arc's states `(cos θ, sin θ, -sin θ, cos θ)` (angular
    /// speed 1 rad/s) plus a little noise; double-integrator dynamics.
    fn limit_cycle() -> (StudentTMixture, LinearDynamics) {
        let n_k = 8;
        let mut components = Vec::new();
        for k in 0..n_k {
            let centre = 2.0 * std::f64::consts::PI * k as f64 / n_k as f64;
            let half = std::f64::consts::PI / n_k as f64;
            let states: Vec<DVector<f64>> = (0..41)
                .map(|i| {
                    let th = centre - half + 2.0 * half * i as f64 / 40.0;
                    DVector::from_vec(vec![th.cos(), th.sin(), -th.sin(), th.cos()])
                })
                .collect();
            let mean = states.iter().fold(DVector::zeros(4), |a, x| a + x) / states.len() as f64;
            let cov = states.iter().fold(DMatrix::zeros(4, 4), |a, x| {
                a + (x - &mean) * (x - &mean).transpose()
            }) / states.len() as f64
                + DMatrix::identity(4, 4) * 0.03f64.powi(2);
            components.push(crate::StudentT::new(20.0, mean, cov).unwrap());
        }
        let dt = 0.05;
        let mut a = DMatrix::identity(4, 4);
        let mut b = DMatrix::zeros(4, 2);
        for i in 0..2 {
            a[(i, 2 + i)] = dt;
            b[(i, i)] = 0.5 * dt * dt;
            b[(2 + i, i)] = dt;
        }
        let density = StudentTMixture {
            weights: vec![1.0 / n_k as f64; n_k],
            components,
        };
        (density, LinearDynamics::new(a, b, None).unwrap())
    }

    /// Runs `policy` for `steps` steps from `x` on `dynamics` with its mean command: the
    /// angle travelled (rad, unwrapped) and the mean distance to the unit circle over the
    /// second half.
    fn run_on_cycle(
        policy: &mut ConservativePolicy,
        dynamics: &LinearDynamics,
        mut x: DVector<f64>,
        steps: usize,
    ) -> (f64, f64) {
        let (mut angle, mut last) = (0.0, x[1].atan2(x[0]));
        let mut off = Vec::new();
        for t in 0..steps {
            let u = policy.act(0, &x).unwrap().mean().clone();
            x = dynamics.step(&x, &u).unwrap();
            let th = x[1].atan2(x[0]);
            let mut d = th - last;
            if d > std::f64::consts::PI {
                d -= 2.0 * std::f64::consts::PI;
            } else if d < -std::f64::consts::PI {
                d += 2.0 * std::f64::consts::PI;
            }
            angle += d;
            last = th;
            if t >= steps / 2 {
                off.push(((x[0] * x[0] + x[1] * x[1]).sqrt() - 1.0).abs());
            }
        }
        (angle, off.iter().sum::<f64>() / off.len() as f64)
    }

    #[test]
    fn the_cost_along_the_plan_follows_a_limit_cycle_at_its_speed() {
        let (density, dynamics) = limit_cycle();
        let r = DMatrix::identity(2, 2) * 0.1;
        let make = |passes| {
            ConservativePolicy::new(density.clone(), dynamics.clone(), r.clone())
                .unwrap()
                .with_horizon(20)
                .unwrap()
                .with_relinearisation(passes)
                .unwrap()
        };
        // From rest on the circle and from rest outside it, 20 s at the density's 1 rad/s.
        for x0 in [vec![1.0, 0.0, 0.0, 0.0], vec![0.0, -1.6, 0.0, 0.0]] {
            let x0 = DVector::from_vec(x0);
            let (turned, off) = run_on_cycle(&mut make(3), &dynamics, x0.clone(), 400);
            assert!(
                (turned - 20.0).abs() < 2.0 && off < 0.1,
                "along the plan: {turned:.2} rad in 20 s, {off:.3} off the circle"
            );
            // With the cost at the current state only, the plan cannot see the cycle go on:
            // it lags behind it.
            let (lagging, _) = run_on_cycle(&mut make(0), &dynamics, x0, 400);
            assert!(
                lagging < turned - 1.0,
                "the cost at the state: {lagging:.2} rad against {turned:.2}"
            );
        }
    }

    #[test]
    fn the_cost_along_the_plan_of_a_quadratic_cost_is_the_plain_finite_horizon() {
        // One Gaussian-kernel component: the cost is the same at every state, so re-building
        // it along the plan changes nothing.
        let density = two_component_density();
        let dynamics = integrator_2d();
        let make = |passes| {
            ConservativePolicy::new(density.clone(), dynamics.clone(), DMatrix::identity(2, 2))
                .unwrap()
                .with_state_cost(StateCost::Responsible {
                    min_weight: 0.5,
                    marginal_dims: None,
                })
                .unwrap()
                .with_horizon(10)
                .unwrap()
                .with_relinearisation(passes)
                .unwrap()
        };
        let x = DVector::from_vec(vec![1.0, -2.0]);
        let (a, b) = (make(0).act(0, &x).unwrap(), make(4).act(0, &x).unwrap());
        assert!(
            (a.mean() - b.mean()).norm() < 1e-9,
            "{} vs {}",
            a.mean(),
            b.mean()
        );
        assert!((a.precision_ref() - b.precision_ref()).norm() < 1e-9);
        let e = ConservativePolicy::new(density, dynamics, DMatrix::identity(2, 2))
            .unwrap()
            .with_relinearisation(2)
            .unwrap_err();
        assert!(e.to_string().contains("with_horizon"), "{e}");
    }
}
