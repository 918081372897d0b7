//! Policies `p(u | x, t)` and their fusion (paper Sec. IV, "Product of policy distributions").
//!
//! A [`Policy`] maps a state `x` (and a time step `t`) to a Gaussian over the command `u`, kept
//! with its full precision matrix so that policies can be fused by the product of experts of
//! eq. `pog`:
//!
//! ```text
//! p(u | x, t) ∝ Π_i N(u | μ_i, Λ_i⁻¹) = N(u | μ̄, Λ̄⁻¹),   Λ̄ = Σ_i Λ_i,   μ̄ = Λ̄⁻¹ Σ_i Λ_i μ_i.
//! ```
//!
//! An expert that is unsure (small precision along some direction) has little say along that
//! direction, which is what makes the Bayesian imitation policy fusable: far from the
//! demonstrations its precision vanishes and the other experts take over.
//!
//! The policies of the paper:
//! - [`ImitationPolicy`]: the BGMM conditional `p(u | x)` (eq. `posterior_cond_pred`),
//!   moment matched, or as a Gaussian mixture ([`MixturePolicy`]); [`GmrPolicy`] is its
//!   non-Bayesian (EM GMM + GMR) counterpart for comparisons;
//! - [`optimal_control_policy`] ("Optimal control" and "Time-dependent policy"): a finite-horizon
//!   LQT whose state cost is the negative log-likelihood of a final-state Gaussian, as the
//!   maximum-entropy Gaussian of eq. `LQR_policy` ([`LqtPolicy`]); [`LqrPolicy`] is the
//!   infinite-horizon, time-independent form;
//! - [`ConservativePolicy`] ("Conservative policy"): an LQR whose state cost is a local
//!   quadratic model of `-log p(x | X)`, the BGMM's marginal predictive over the state, which
//!   brings the system back to the demonstrated states.
//!
//! [`ProductPolicy`] fuses any number of policies with [`fuse`]; [`fuse_mixtures`] is the
//! mixture-level product for multimodal policies (paper Sec. IV, after Gales & Airey 2006).
//!
//! The maths of each policy is in its module's docs: [`imitation`], [`control`] and
//! [`conservative`] (the quadratic model of `-log p(x)`, the discount); the Riccati solvers
//! (doubling, closed form, stationary feedforward) are in [`crate::riccati`]. Every type is
//! re-exported here and at the crate root.
//!
//! ```
//! use nalgebra::{DMatrix, DVector};
//! use policy::policies::fuse;
//! use policy::Gaussian;
//!
//! // A confident expert and a vague one: the product follows the confident one.
//! let sure = Gaussian::new(DVector::from_vec(vec![1.0]), DMatrix::from_element(1, 1, 0.01))?;
//! let vague = Gaussian::new(DVector::from_vec(vec![-1.0]), DMatrix::from_element(1, 1, 100.0))?;
//! let fused = fuse(&[sure, vague])?;
//! assert!((fused.mean()[0] - 1.0).abs() < 1e-3);
//! # Ok::<(), policy::PolicyError>(())
//! ```

pub mod conservative;
pub mod control;
pub mod imitation;

use std::fmt::Debug;

use nalgebra::{DMatrix, DVector};

pub use conservative::{ConservativePolicy, StateCost};
pub use control::{LqrPolicy, LqtPolicy, optimal_control_policy};
pub use imitation::{GmrPolicy, ImitationPolicy};

use crate::error::{PolicyError, Result};
use crate::gaussian::{Gaussian, product_of_gaussians};
use crate::mixture::GaussianMixture;

/// A stochastic state-feedback policy: `p(u | x, t)` as a Gaussian (mean and full precision).
///
/// `act` takes `&mut self` so that a policy may keep state between calls (a warm start, a
/// buffer); the result depends only on `(t, x)` for every policy of this module.
/// Implementations are `Send` (a service thread owns them) and `Debug`.
pub trait Policy: Send + Debug {
    /// The length of the state `x`.
    fn state_dim(&self) -> usize;
    /// The length of the command `u`.
    fn command_dim(&self) -> usize;
    /// `p(u | x, t)`. Errors: a state of the wrong length ([`PolicyError::DimensionMismatch`]),
    /// a non-finite state ([`PolicyError::NonFinite`]), and the policy's own numerical failures.
    fn act(&mut self, t: usize, x: &DVector<f64>) -> Result<Gaussian>;
}

/// A policy that can also give its multimodal form `p(u | x, t)` as a Gaussian mixture (paper
/// Sec. IV: "estimated as a mixture of MVN by applying moment matching to each cluster"), for
/// the mixture-level product [`fuse_mixtures`].
pub trait MixturePolicy: Policy {
    /// `p(u | x, t)` as a Gaussian mixture with normalised weights; same errors as
    /// [`Policy::act`].
    fn act_mixture(&mut self, t: usize, x: &DVector<f64>) -> Result<GaussianMixture>;
}

/// Checks that a control cost `R` is `m x m` (`m` the dynamics' command dimension).
pub(crate) fn check_control_cost(control_cost: &DMatrix<f64>, m: usize) -> Result<()> {
    if control_cost.shape() != (m, m) {
        return Err(PolicyError::DimensionMismatch {
            context: format!(
                "control cost R ({}x{}) vs the dynamics' command",
                control_cost.nrows(),
                control_cost.ncols()
            ),
            expected: m,
            got: if control_cost.nrows() != m {
                control_cost.nrows()
            } else {
                control_cost.ncols()
            },
        });
    }
    Ok(())
}

/// Checks that a state has length `n` and finite entries; `who` names the policy in messages.
pub(crate) fn check_state(x: &DVector<f64>, n: usize, who: &str) -> Result<()> {
    if x.len() != n {
        return Err(PolicyError::DimensionMismatch {
            context: format!("state x given to {who}"),
            expected: n,
            got: x.len(),
        });
    }
    if let Some(i) = x.iter().position(|v| !v.is_finite()) {
        return Err(PolicyError::NonFinite {
            context: format!("state x given to {who}, entry {i} ({})", x[i]),
        });
    }
    Ok(())
}

/// Fusion of Gaussian policies: the product of experts of eq. `pog`, `Λ̄ = Σ_i Λ_i`,
/// `μ̄ = Λ̄⁻¹ Σ_i Λ_i μ_i` (= [`product_of_gaussians`]); the result is in precision form.
///
/// Errors: no expert ([`PolicyError::InvalidParameter`]), experts of different dimensions
/// ([`PolicyError::DimensionMismatch`]), `Λ̄` not numerically positive definite.
pub fn fuse(experts: &[Gaussian]) -> Result<Gaussian> {
    product_of_gaussians(experts)
}

/// Mixture-level fusion for multimodal policies: the normalised product of the mixtures,
/// `K_1 K_2 ... K_P` components (component order as [`GaussianMixture::product`], folded left
/// to right); wrap a Gaussian as [`GaussianMixture::single`]. One expert is returned as is.
///
/// Errors: no expert ([`PolicyError::InvalidParameter`]), experts of different dimensions
/// ([`PolicyError::DimensionMismatch`]).
pub fn fuse_mixtures(experts: &[GaussianMixture]) -> Result<GaussianMixture> {
    let (first, rest) = experts
        .split_first()
        .ok_or_else(|| PolicyError::InvalidParameter {
            name: "experts",
            reason: "the product of mixtures needs at least one expert".into(),
        })?;
    let d = first.dim();
    let mut acc = first.clone();
    for (i, m) in rest.iter().enumerate() {
        if m.dim() != d {
            return Err(PolicyError::DimensionMismatch {
                context: format!("product of mixtures, expert {}", i + 1),
                expected: d,
                got: m.dim(),
            });
        }
        acc = acc.product(m)?;
    }
    Ok(acc)
}

/// Product of experts over policies (eq. `pog`, full precisions): at every call each expert
/// acts and the Gaussians are fused with [`fuse`].
#[derive(Debug)]
pub struct ProductPolicy {
    experts: Vec<Box<dyn Policy>>,
}

impl ProductPolicy {
    /// At least one expert, all with the same state and command dimensions.
    ///
    /// Errors: no expert ([`PolicyError::InvalidParameter`] `experts`), an expert whose state or
    /// command dimension differs from the first one's ([`PolicyError::DimensionMismatch`]).
    pub fn new(experts: Vec<Box<dyn Policy>>) -> Result<Self> {
        let first = experts
            .first()
            .ok_or_else(|| PolicyError::InvalidParameter {
                name: "experts",
                reason: "a product of policies needs at least one expert".into(),
            })?;
        let (n, m) = (first.state_dim(), first.command_dim());
        for (i, e) in experts.iter().enumerate().skip(1) {
            if e.state_dim() != n {
                return Err(PolicyError::DimensionMismatch {
                    context: format!("state dimension of expert {i} vs expert 0 ({e:?})"),
                    expected: n,
                    got: e.state_dim(),
                });
            }
            if e.command_dim() != m {
                return Err(PolicyError::DimensionMismatch {
                    context: format!("command dimension of expert {i} vs expert 0 ({e:?})"),
                    expected: m,
                    got: e.command_dim(),
                });
            }
        }
        Ok(Self { experts })
    }

    /// The experts, in the order given.
    pub fn experts(&self) -> &[Box<dyn Policy>] {
        &self.experts
    }

    /// The fused Gaussian and each expert's Gaussian, in the experts' order (for plotting and
    /// diagnostics).
    pub fn act_experts(&mut self, t: usize, x: &DVector<f64>) -> Result<(Gaussian, Vec<Gaussian>)> {
        check_state(x, self.state_dim(), "ProductPolicy")?;
        let each = self
            .experts
            .iter_mut()
            .map(|e| e.act(t, x))
            .collect::<Result<Vec<_>>>()?;
        Ok((fuse(&each)?, each))
    }
}

impl Policy for ProductPolicy {
    fn state_dim(&self) -> usize {
        self.experts[0].state_dim()
    }

    fn command_dim(&self) -> usize {
        self.experts[0].command_dim()
    }

    fn act(&mut self, t: usize, x: &DVector<f64>) -> Result<Gaussian> {
        Ok(self.act_experts(t, x)?.0)
    }
}
