//! Linear-quadratic tracking (LQT) and the infinite-horizon LQR, as feedback laws and as
//! maximum-entropy Gaussian policies (Pignat & Calinon 2019, Sec. IV, "Optimal control" and
//! "Time-dependent policy"; eq. `LQR_policy`).
//!
//! # Model
//!
//! Discrete-time affine dynamics `x_{t+1} = A x_t + B u_t + c` (state `x` of size `n`, command
//! `u` of size `m`) and, over the horizon `t = 0..T`, the cost
//!
//! ```text
//! J = sum_{t=0}^{T} (x_t - r_t)' Q_t (x_t - r_t) + sum_{t=0}^{T-1} u_t' R u_t
//! ```
//!
//! with `Q_t` symmetric positive semi-definite (zero except at `t = T` for a "final cost only"
//! problem) and `R` symmetric positive definite (for example the inverse covariance of the
//! demonstrated commands).
//!
//! # Backward Riccati recursion with an affine term
//!
//! The cost-to-go is `V_t(x) = x' P_t x - 2 s_t' x + const`, with `P_T = Q_T`, `s_T = Q_T r_T`
//! and, for `t = T-1, ..., 0`,
//!
//! ```text
//! H_t = R + B' P_{t+1} B
//! K_t = H_t^{-1} B' P_{t+1} A
//! k_t = H_t^{-1} B' (s_{t+1} - P_{t+1} c)
//! P_t = Q_t + A' P_{t+1} A - A' P_{t+1} B H_t^{-1} B' P_{t+1} A
//! s_t = Q_t r_t + (A - B K_t)' (s_{t+1} - P_{t+1} c)
//! ```
//!
//! The optimal command is the time-varying affine feedback `u_t = -K_t x_t + k_t`. Every
//! `H_t^{-1}` is applied through a Cholesky factor of `H_t`; no inverse is formed.
//!
//! # Maximum-entropy policy
//!
//! For the cost halved (`J / 2`, which leaves `K_t` and `k_t` unchanged), the maximum-entropy
//! policy `p(u | x) ∝ exp(-Q_t(x, u))`, with `Q_t(x, u)` the state-action cost-to-go, is the
//! Gaussian (Levine & Abbeel 2014; the paper's eq. `LQR_policy`)
//!
//! ```text
//! p(u_t | x_t) = N(-K_t x_t + k_t, (R + B' P_{t+1} B)^{-1}),
//! ```
//!
//! whose precision `H_t` grows along the horizon of a final-cost-only problem, as do the gains
//! (the paper's Fig. 4b). [`Lqt::policy`] returns it as a [`Gaussian`] with precision `H_t`.
//!
//! # Infinite horizon
//!
//! [`Lqr`] iterates the Riccati map `P <- Q + A'PA - A'PB (R + B'PB)^{-1} B'PA` from `P = Q`
//! until the largest entry of the change is at most `tolerance * max(1, max |P|)`, which solves
//! the discrete algebraic Riccati equation (DARE); it fails with a typed error after
//! `max_iterations`. It regulates `x_{t+1} = A x_t + B u_t` to the origin: `u = -K x`.
//!
//! Both recursions are implemented in [`crate::riccati`], with the crate's other Riccati
//! solvers (doubling, closed form for integrators, discount).
//!
//! # Example
//!
//! A 1-D double integrator driven to position 1 at rest, with a cost on the final state only:
//!
//! ```
//! use nalgebra::{DMatrix, DVector};
//! use policy::lqt::{LinearDynamics, Lqt, TrackingCost};
//!
//! let dt = 0.1;
//! let a = DMatrix::from_row_slice(2, 2, &[1.0, dt, 0.0, 1.0]);
//! let b = DMatrix::from_row_slice(2, 1, &[0.5 * dt * dt, dt]);
//! let dynamics = LinearDynamics::new(a, b, None)?;
//! let target = DVector::from_vec(vec![1.0, 0.0]);
//! let cost = TrackingCost::final_only(
//!     50,
//!     DMatrix::identity(2, 2) * 1e6,
//!     target.clone(),
//!     DMatrix::identity(1, 1) * 1e-2,
//! )?;
//! let lqt = Lqt::solve(&dynamics, &cost)?;
//! let rollout = lqt.rollout(&DVector::zeros(2))?;
//! assert!((&rollout.states[50] - &target).norm() < 1e-3);
//! // The policy at t = 0 is a Gaussian over the command, with precision R + B' P_1 B.
//! let p = lqt.policy(0, &DVector::zeros(2))?;
//! assert_eq!(p.dim(), 1);
//! # Ok::<(), policy::PolicyError>(())
//! ```

use nalgebra::{DMatrix, DVector};

use crate::error::{PolicyError, Result};
use crate::gaussian::Gaussian;
use crate::riccati;

/// Relative tolerance on the symmetry of `Q` and `R`.
const SYMMETRY_TOL: f64 = 1e-9;

fn check_finite_matrix(m: &DMatrix<f64>, name: &str) -> Result<()> {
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

fn check_finite_vector(v: &DVector<f64>, name: &str) -> Result<()> {
    if let Some(i) = v.iter().position(|x| !x.is_finite()) {
        return Err(PolicyError::NonFinite {
            context: format!("vector {name}, entry {i}"),
        });
    }
    Ok(())
}

fn check_shape(m: &DMatrix<f64>, name: &str, rows: usize, cols: usize) -> Result<()> {
    if m.nrows() != rows {
        return Err(PolicyError::DimensionMismatch {
            context: format!("rows of {name} ({}x{})", m.nrows(), m.ncols()),
            expected: rows,
            got: m.nrows(),
        });
    }
    if m.ncols() != cols {
        return Err(PolicyError::DimensionMismatch {
            context: format!("columns of {name} ({}x{})", m.nrows(), m.ncols()),
            expected: cols,
            got: m.ncols(),
        });
    }
    Ok(())
}

fn check_len(v: &DVector<f64>, name: &str, len: usize) -> Result<()> {
    if v.len() != len {
        return Err(PolicyError::DimensionMismatch {
            context: format!("length of {name}"),
            expected: len,
            got: v.len(),
        });
    }
    Ok(())
}

/// Checks that a square finite matrix is symmetric to a relative [`SYMMETRY_TOL`] and returns
/// it symmetrised.
fn symmetrised(m: &DMatrix<f64>, name: &str) -> Result<DMatrix<f64>> {
    let scale = m.amax().max(1.0);
    let asym = (m - m.transpose()).amax();
    if asym > SYMMETRY_TOL * scale {
        return Err(PolicyError::InvalidParameter {
            name: "cost matrix",
            reason: format!(
                "{name} is not symmetric (largest |M - M'| entry {asym:e}); pass (M + M') / 2"
            ),
        });
    }
    Ok((m + m.transpose()) * 0.5)
}

/// Checks a state-cost weight: `n x n`, finite, symmetric, positive semi-definite.
fn checked_state_weight(q: &DMatrix<f64>, name: &str, n: usize) -> Result<DMatrix<f64>> {
    check_shape(q, name, n, n)?;
    check_finite_matrix(q, name)?;
    let q = symmetrised(q, name)?;
    let min_eig = q.clone().symmetric_eigen().eigenvalues.min();
    if min_eig < -1e-12 * q.amax().max(1.0) {
        return Err(PolicyError::NotPositiveDefinite {
            context: format!("{name} (smallest eigenvalue {min_eig:e})"),
            advice: "a state cost weight must be positive semi-definite; use zero for no cost \
                     at this step"
                .into(),
        });
    }
    Ok(q)
}

/// Checks a control-cost weight: `m x m`, finite, symmetric, positive definite.
fn checked_control_weight(r: &DMatrix<f64>, m: usize) -> Result<DMatrix<f64>> {
    check_shape(r, "R", m, m)?;
    check_finite_matrix(r, "R")?;
    let r = symmetrised(r, "R")?;
    if r.clone().cholesky().is_none() {
        return Err(PolicyError::NotPositiveDefinite {
            context: "control cost R".into(),
            advice: "R must be positive definite (every command must cost something); add a \
                     small multiple of the identity"
                .into(),
        });
    }
    Ok(r)
}

/// Affine discrete-time dynamics `x_{t+1} = A x_t + B u_t + c`.
#[derive(Debug, Clone, PartialEq)]
pub struct LinearDynamics {
    a: DMatrix<f64>,
    b: DMatrix<f64>,
    c: DVector<f64>,
}

impl LinearDynamics {
    /// `A` is `n x n`, `B` is `n x m`, `c` (zero if `None`) has length `n`; `n, m >= 1` and
    /// every entry finite.
    pub fn new(a: DMatrix<f64>, b: DMatrix<f64>, c: Option<DVector<f64>>) -> Result<Self> {
        let n = a.nrows();
        if n == 0 || b.ncols() == 0 {
            return Err(PolicyError::InvalidParameter {
                name: "dynamics",
                reason: "the state and the command need at least one dimension each".into(),
            });
        }
        check_shape(&a, "A", n, n)?;
        check_shape(&b, "B", n, b.ncols())?;
        check_finite_matrix(&a, "A")?;
        check_finite_matrix(&b, "B")?;
        let c = c.unwrap_or_else(|| DVector::zeros(n));
        check_len(&c, "c", n)?;
        check_finite_vector(&c, "c")?;
        Ok(Self { a, b, c })
    }

    /// The state dimension `n`.
    pub fn state_dim(&self) -> usize {
        self.a.nrows()
    }

    /// The command dimension `m`.
    pub fn control_dim(&self) -> usize {
        self.b.ncols()
    }

    /// `A`.
    pub fn a(&self) -> &DMatrix<f64> {
        &self.a
    }

    /// `B`.
    pub fn b(&self) -> &DMatrix<f64> {
        &self.b
    }

    /// `c`.
    pub fn c(&self) -> &DVector<f64> {
        &self.c
    }

    /// `A x + B u + c`.
    pub fn step(&self, x: &DVector<f64>, u: &DVector<f64>) -> Result<DVector<f64>> {
        check_len(x, "state x", self.state_dim())?;
        check_len(u, "command u", self.control_dim())?;
        Ok(&self.a * x + &self.b * u + &self.c)
    }
}

/// The tracking cost of an LQT problem over a horizon `T`: state weights `Q_0..Q_T` and targets
/// `r_0..r_T` (`T + 1` of each) and one control weight `R`.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackingCost {
    q: Vec<DMatrix<f64>>,
    targets: Vec<DVector<f64>>,
    r: DMatrix<f64>,
}

impl TrackingCost {
    /// `q[t]` and `targets[t]` for `t = 0..=T` (so `T = q.len() - 1 >= 1`), each `Q_t`
    /// symmetric positive semi-definite of the targets' size `n`; `R` symmetric positive
    /// definite. Sizes against the dynamics are checked by [`Lqt::solve`].
    pub fn new(q: Vec<DMatrix<f64>>, targets: Vec<DVector<f64>>, r: DMatrix<f64>) -> Result<Self> {
        if q.len() < 2 {
            return Err(PolicyError::InvalidParameter {
                name: "q",
                reason: format!(
                    "need the weights Q_0..Q_T of a horizon T >= 1 (at least 2), got {}",
                    q.len()
                ),
            });
        }
        if targets.len() != q.len() {
            return Err(PolicyError::DimensionMismatch {
                context: "number of targets r_t vs number of state weights Q_t".into(),
                expected: q.len(),
                got: targets.len(),
            });
        }
        let n = targets[0].len();
        if n == 0 {
            return Err(PolicyError::InvalidParameter {
                name: "targets",
                reason: "the state needs at least one dimension".into(),
            });
        }
        let mut checked = Vec::with_capacity(q.len());
        for (t, (qt, rt)) in q.iter().zip(&targets).enumerate() {
            check_len(rt, &format!("target r_{t}"), n)?;
            check_finite_vector(rt, &format!("target r_{t}"))?;
            checked.push(checked_state_weight(qt, &format!("Q_{t}"), n)?);
        }
        let r = checked_control_weight(&r, r.nrows())?;
        Ok(Self {
            q: checked,
            targets,
            r,
        })
    }

    /// A cost on the final state only: `Q_t = 0` for `t < T`, `Q_T = q_final`, `r_T = target`.
    pub fn final_only(
        horizon: usize,
        q_final: DMatrix<f64>,
        target: DVector<f64>,
        r: DMatrix<f64>,
    ) -> Result<Self> {
        if horizon == 0 {
            return Err(PolicyError::InvalidParameter {
                name: "horizon",
                reason: "the horizon T must be at least 1 step".into(),
            });
        }
        let n = target.len();
        let mut q = vec![DMatrix::zeros(n, n); horizon];
        q.push(q_final);
        let targets = vec![target; horizon + 1];
        Self::new(q, targets, r)
    }

    /// The horizon `T` (number of commands).
    pub fn horizon(&self) -> usize {
        self.q.len() - 1
    }

    /// `Q_t`, `t = 0..=T`.
    pub fn state_weights(&self) -> &[DMatrix<f64>] {
        &self.q
    }

    /// `r_t`, `t = 0..=T`.
    pub fn targets(&self) -> &[DVector<f64>] {
        &self.targets
    }

    /// `R`.
    pub fn control_weight(&self) -> &DMatrix<f64> {
        &self.r
    }
}

/// A solved finite-horizon LQT problem: the time-varying affine feedback `u_t = -K_t x_t + k_t`
/// and its maximum-entropy Gaussian policy (see the [module docs](self)).
#[derive(Debug, Clone)]
pub struct Lqt {
    dynamics: LinearDynamics,
    /// `P_0..P_T`.
    p: Vec<DMatrix<f64>>,
    /// `s_0..s_T`.
    s: Vec<DVector<f64>>,
    /// `K_0..K_{T-1}`.
    gains: Vec<DMatrix<f64>>,
    /// `k_0..k_{T-1}`.
    offsets: Vec<DVector<f64>>,
    /// `H_t = R + B' P_{t+1} B`, `t = 0..T-1`: the policy precisions.
    precisions: Vec<DMatrix<f64>>,
}

impl Lqt {
    /// Runs the backward Riccati recursion of the module docs. Fails with
    /// [`PolicyError::DimensionMismatch`] if the cost's sizes do not fit the dynamics.
    pub fn solve(dynamics: &LinearDynamics, cost: &TrackingCost) -> Result<Self> {
        let n = dynamics.state_dim();
        let m = dynamics.control_dim();
        check_len(&cost.targets[0], "targets r_t (state dimension)", n)?;
        check_shape(&cost.r, "R", m, m)?;
        let pass = riccati::backward_recursion(
            &dynamics.a,
            &dynamics.b,
            &dynamics.c,
            &cost.q,
            &cost.targets,
            &cost.r,
        )?;
        Ok(Self {
            dynamics: dynamics.clone(),
            p: pass.p,
            s: pass.s,
            gains: pass.gains,
            offsets: pass.offsets,
            precisions: pass.precisions,
        })
    }

    /// The horizon `T`: commands exist for `t = 0..T`.
    pub fn horizon(&self) -> usize {
        self.gains.len()
    }

    /// The dynamics the problem was solved for.
    pub fn dynamics(&self) -> &LinearDynamics {
        &self.dynamics
    }

    /// The value matrices `P_0..P_T` (`V_t(x) = x' P_t x - 2 s_t' x + const`).
    pub fn value_matrices(&self) -> &[DMatrix<f64>] {
        &self.p
    }

    /// The value vectors `s_0..s_T`.
    pub fn value_vectors(&self) -> &[DVector<f64>] {
        &self.s
    }

    /// The feedback gains `K_0..K_{T-1}` (`m x n`).
    pub fn gains(&self) -> &[DMatrix<f64>] {
        &self.gains
    }

    /// The feedforward terms `k_0..k_{T-1}`.
    pub fn offsets(&self) -> &[DVector<f64>] {
        &self.offsets
    }

    /// The policy precisions `H_t = R + B' P_{t+1} B`, `t = 0..T-1`.
    pub fn precisions(&self) -> &[DMatrix<f64>] {
        &self.precisions
    }

    fn check_step(&self, t: usize) -> Result<()> {
        if t >= self.horizon() {
            return Err(PolicyError::InvalidParameter {
                name: "t",
                reason: format!(
                    "time step {t} is past the horizon; commands exist for t = 0..{}",
                    self.horizon()
                ),
            });
        }
        Ok(())
    }

    /// The optimal command `u_t = -K_t x + k_t`.
    pub fn command(&self, t: usize, x: &DVector<f64>) -> Result<DVector<f64>> {
        self.check_step(t)?;
        check_len(x, "state x", self.dynamics.state_dim())?;
        check_finite_vector(x, "state x")?;
        Ok(&self.offsets[t] - &self.gains[t] * x)
    }

    /// The maximum-entropy policy `p(u_t | x) = N(-K_t x + k_t, (R + B' P_{t+1} B)^{-1})`
    /// (eq. `LQR_policy`), built from its precision.
    pub fn policy(&self, t: usize, x: &DVector<f64>) -> Result<Gaussian> {
        let mean = self.command(t, x)?;
        Gaussian::from_precision(mean, self.precisions[t].clone())
    }

    /// Applies the feedback law from `x0` on the nominal dynamics.
    pub fn rollout(&self, x0: &DVector<f64>) -> Result<Rollout> {
        let mut states = Vec::with_capacity(self.horizon() + 1);
        let mut commands = Vec::with_capacity(self.horizon());
        let mut x = x0.clone();
        for t in 0..self.horizon() {
            let u = self.command(t, &x)?;
            let next = self.dynamics.step(&x, &u)?;
            states.push(x);
            commands.push(u);
            x = next;
        }
        states.push(x);
        Ok(Rollout { states, commands })
    }
}

/// A trajectory of the feedback law on the nominal dynamics ([`Lqt::rollout`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Rollout {
    /// `x_0..x_T`.
    pub states: Vec<DVector<f64>>,
    /// `u_0..u_{T-1}`.
    pub commands: Vec<DVector<f64>>,
}

/// Stopping rule of the infinite-horizon Riccati iteration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RiccatiIteration {
    /// Stop when the largest entry of `|P_{k+1} - P_k|` is at most `tolerance * max(1, max |P|)`.
    pub tolerance: f64,
    /// Fail after this many iterations.
    pub max_iterations: usize,
}

impl Default for RiccatiIteration {
    /// `tolerance = 1e-13`, `max_iterations = 100_000`.
    fn default() -> Self {
        Self {
            tolerance: 1e-13,
            max_iterations: 100_000,
        }
    }
}

/// The infinite-horizon discrete LQR for `x_{t+1} = A x_t + B u_t` and the cost
/// `sum_t x_t' Q x_t + u_t' R u_t`: `P` solves the DARE
/// `P = Q + A'PA - A'PB (R + B'PB)^{-1} B'PA`, `u = -K x` with `K = (R + B'PB)^{-1} B'PA`.
#[derive(Debug, Clone)]
pub struct Lqr {
    dynamics: LinearDynamics,
    q: DMatrix<f64>,
    p: DMatrix<f64>,
    gain: DMatrix<f64>,
    precision: DMatrix<f64>,
    iterations: usize,
}

impl Lqr {
    /// Iterates the Riccati map from `P = Q` (see the [module docs](self)). The dynamics must
    /// have `c = 0` (shift the state to an equilibrium first). Fails with
    /// [`PolicyError::InvalidParameter`] (`max_iterations`) if it does not converge, as when
    /// `(A, B)` is not stabilisable, and with [`PolicyError::NonFinite`] if `P` diverges.
    pub fn solve(
        dynamics: &LinearDynamics,
        q: &DMatrix<f64>,
        r: &DMatrix<f64>,
        iteration: RiccatiIteration,
    ) -> Result<Self> {
        let n = dynamics.state_dim();
        let m = dynamics.control_dim();
        if dynamics.c.iter().any(|v| *v != 0.0) {
            return Err(PolicyError::InvalidParameter {
                name: "c",
                reason: "the infinite-horizon LQR regulates x_{t+1} = A x + B u to the origin; \
                         shift the state to an equilibrium so that c = 0, or use Lqt"
                    .into(),
            });
        }
        if !(iteration.tolerance.is_finite() && iteration.tolerance > 0.0) {
            return Err(PolicyError::InvalidParameter {
                name: "tolerance",
                reason: format!("must be finite and positive, got {}", iteration.tolerance),
            });
        }
        let q = checked_state_weight(q, "Q", n)?;
        let r = checked_control_weight(r, m)?;
        let sol = riccati::value_iteration(
            &dynamics.a,
            &dynamics.b,
            &q,
            &r,
            iteration.tolerance,
            iteration.max_iterations,
        )?;
        Ok(Self {
            dynamics: dynamics.clone(),
            q,
            p: sol.p,
            gain: sol.gain,
            precision: sol.precision,
            iterations: sol.iterations,
        })
    }

    /// The dynamics the problem was solved for (with `c = 0`).
    pub fn dynamics(&self) -> &LinearDynamics {
        &self.dynamics
    }

    /// The state weight `Q` (symmetrised).
    pub fn state_weight(&self) -> &DMatrix<f64> {
        &self.q
    }

    /// The DARE solution `P`.
    pub fn value_matrix(&self) -> &DMatrix<f64> {
        &self.p
    }

    /// `K = (R + B'PB)^{-1} B'PA`.
    pub fn gain(&self) -> &DMatrix<f64> {
        &self.gain
    }

    /// The policy precision `R + B'PB`.
    pub fn precision(&self) -> &DMatrix<f64> {
        &self.precision
    }

    /// Riccati iterations used.
    pub fn iterations(&self) -> usize {
        self.iterations
    }

    /// `u = -K x`.
    pub fn command(&self, x: &DVector<f64>) -> Result<DVector<f64>> {
        check_len(x, "state x", self.p.nrows())?;
        check_finite_vector(x, "state x")?;
        Ok(-(&self.gain * x))
    }

    /// The maximum-entropy policy `N(-K x, (R + B'PB)^{-1})`.
    pub fn policy(&self, x: &DVector<f64>) -> Result<Gaussian> {
        Gaussian::from_precision(self.command(x)?, self.precision.clone())
    }
}
