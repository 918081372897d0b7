//! Optimal-control policies (paper Sec. IV, "Optimal control" and "Time-dependent policy"): the
//! finite-horizon LQT and the infinite-horizon LQR as maximum-entropy Gaussian policies
//! (eq. `LQR_policy`). The Riccati solvers (and the stationary feedforward of [`LqrPolicy`]) are
//! in [`crate::riccati`].

use nalgebra::{DMatrix, DVector};

use super::{Policy, check_control_cost, check_state};
use crate::error::{PolicyError, Result};
use crate::gaussian::Gaussian;
use crate::lqt::{LinearDynamics, Lqr, Lqt, TrackingCost};
use crate::riccati::{self, LawRef};

/// Finite-horizon LQT as a time-varying policy: at step `t < T` the maximum-entropy Gaussian
/// `N(-K_t x + k_t, (R + B' P_{t+1} B)⁻¹)` of [`Lqt::policy`] (eq. `LQR_policy`); for
/// `t >= T` it keeps the last step's law (`t = T - 1`).
#[derive(Debug, Clone)]
pub struct LqtPolicy {
    lqt: Lqt,
}

impl LqtPolicy {
    /// Wraps a solved LQT problem.
    pub fn new(lqt: Lqt) -> Self {
        Self { lqt }
    }

    /// The solved problem (gains, precisions, value functions).
    pub fn lqt(&self) -> &Lqt {
        &self.lqt
    }
}

impl Policy for LqtPolicy {
    fn state_dim(&self) -> usize {
        self.lqt.dynamics().state_dim()
    }

    fn command_dim(&self) -> usize {
        self.lqt.dynamics().control_dim()
    }

    fn act(&mut self, t: usize, x: &DVector<f64>) -> Result<Gaussian> {
        check_state(x, self.state_dim(), "LqtPolicy")?;
        // The horizon is at least 1 (TrackingCost checks it).
        self.lqt.policy(t.min(self.lqt.horizon() - 1), x)
    }
}

/// Optimal control (paper "Optimal control"): the LQT over `horizon` steps whose only state
/// cost is the negative log-likelihood of the final-state distribution `target = N(μ*, Σ*)`,
///
/// ```text
/// c(x_0..x_T, u) = 1/2 (x_T - μ*)' Σ*⁻¹ (x_T - μ*) + 1/2 Σ_t u_t' R u_t,
/// ```
///
/// i.e. [`TrackingCost::final_only`] with `Q_T = Σ*⁻¹`, `r_T = μ*`. With the halved cost of
/// the [`crate::lqt`] docs this is exactly the negative log-likelihood (up to a constant), so the
/// maximum-entropy policy `N(-K_t x + k_t, (R + B' P_{t+1} B)⁻¹)` has gains and precisions
/// that grow along time (the paper's Fig. 4b).
///
/// Errors: `target` not of the state dimension, `control_cost` not `m x m` symmetric positive
/// definite ([`PolicyError::DimensionMismatch`], [`PolicyError::NotPositiveDefinite`]),
/// `horizon = 0` ([`PolicyError::InvalidParameter`]).
pub fn optimal_control_policy(
    dynamics: &LinearDynamics,
    target: &Gaussian,
    horizon: usize,
    control_cost: DMatrix<f64>,
) -> Result<LqtPolicy> {
    if target.dim() != dynamics.state_dim() {
        return Err(PolicyError::DimensionMismatch {
            context: "final-state target distribution vs the dynamics' state".into(),
            expected: dynamics.state_dim(),
            got: target.dim(),
        });
    }
    let m = dynamics.control_dim();
    check_control_cost(&control_cost, m)?;
    let cost = TrackingCost::final_only(
        horizon,
        target.precision_ref().clone(),
        target.mean().clone(),
        control_cost,
    )?;
    Ok(LqtPolicy::new(Lqt::solve(dynamics, &cost)?))
}

/// Infinite-horizon LQR as a time-independent policy tracking a fixed `target` `x*`:
///
/// ```text
/// p(u | x) = N(-K x + k, (R + B'PB)⁻¹),
/// ```
///
/// with `P`, `K` of the [`Lqr`] and `k` the stationary feedforward of the affine LQT recursion
/// (the [`crate::lqt`] docs) far from its horizon's end, `s = Q x* + (A - BK)' s`:
///
/// ```text
/// k = (R + B'PB)⁻¹ B' s,   s = (I - (A - BK)')⁻¹ Q x*.
/// ```
///
/// When `x*` is an equilibrium of the free dynamics (`A x* = x*`, e.g. a position at rest, or
/// any state of `x_{t+1} = x_t + dt u`) this is `k = K x*`, i.e. `u = -K (x - x*)`. Otherwise
/// no zero-cost equilibrium exists and `k` is the limit of the finite-horizon feedforward, which
/// trades the state cost against the command needed to hold the state. [`Lqr`] itself requires
/// `c = 0`, so no offset term is needed here (see [`super::ConservativePolicy`] for `c != 0`).
#[derive(Debug, Clone)]
pub struct LqrPolicy {
    lqr: Lqr,
    target: DVector<f64>,
    feedforward: DVector<f64>,
}

impl LqrPolicy {
    /// Tracks `target` with the solved `lqr`.
    ///
    /// Errors: `target` of the wrong length ([`PolicyError::DimensionMismatch`]) or not finite
    /// ([`PolicyError::NonFinite`]); a closed loop `A - BK` with an eigenvalue 1 (not
    /// stabilising) ([`PolicyError::NotPositiveDefinite`]).
    pub fn new(lqr: Lqr, target: DVector<f64>) -> Result<Self> {
        let dynamics = lqr.dynamics();
        check_state(&target, dynamics.state_dim(), "LqrPolicy (target)")?;
        let law = LawRef {
            gamma: 1.0,
            p: lqr.value_matrix(),
            gain: lqr.gain(),
            precision: lqr.precision(),
        };
        let feedforward = riccati::stationary_feedforward(
            dynamics.a(),
            dynamics.b(),
            dynamics.c(),
            lqr.state_weight(),
            &target,
            law,
        )?;
        Ok(Self {
            lqr,
            target,
            feedforward,
        })
    }

    /// The solved LQR.
    pub fn lqr(&self) -> &Lqr {
        &self.lqr
    }

    /// The target `x*`.
    pub fn target(&self) -> &DVector<f64> {
        &self.target
    }

    /// The feedforward `k` (`u = -K x + k`).
    pub fn feedforward(&self) -> &DVector<f64> {
        &self.feedforward
    }
}

impl Policy for LqrPolicy {
    fn state_dim(&self) -> usize {
        self.lqr.dynamics().state_dim()
    }

    fn command_dim(&self) -> usize {
        self.lqr.dynamics().control_dim()
    }

    fn act(&mut self, _t: usize, x: &DVector<f64>) -> Result<Gaussian> {
        check_state(x, self.state_dim(), "LqrPolicy")?;
        let mean = &self.feedforward - self.lqr.gain() * x;
        Gaussian::from_precision(mean, self.lqr.precision().clone())
    }
}
