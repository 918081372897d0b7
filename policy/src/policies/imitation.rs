//! Imitation policies: the Bayesian GMM conditional (paper eq. `posterior_cond_pred`) and, for
//! comparisons, the EM GMM with Gaussian mixture regression.

use nalgebra::DVector;

use super::{MixturePolicy, Policy, check_state};
use crate::bgmm::{BayesianGmm, ConditionalWorkspace, Conditioner};
use crate::error::Result;
use crate::gaussian::Gaussian;
use crate::gmm::{Gmm, Gmr};
use crate::mixture::GaussianMixture;

/// Imitation: the BGMM conditional `p(u | x)` of eq. `posterior_cond_pred`, a Student-t mixture
/// over the model's non-state columns. Time-independent.
///
/// - [`Policy::act`]: its moment match ([`crate::Conditional::moment_match`]), the Gaussian with
///   the mixture's mean and covariance `Σ_k p(k|x) (ν_k/(ν_k-2) Σ_{u|x,k} + (μ_k - μ̄)(μ_k - μ̄)ᵀ)`;
/// - [`MixturePolicy::act_mixture`]: one Gaussian per Student-t component, with the component's
///   location and covariance `ν_k/(ν_k-2) Σ_{u|x,k}` ([`crate::Conditional::gaussian_mixture`]).
///
/// The state `x` holds the values of the model columns `state_dims`, in that order; the command
/// `u` is the other columns, in increasing order. Far from the demonstrations the conditional
/// scale grows with the Mahalanobis distance (eq. `mtd_condition_scale`), so the precision
/// vanishes and a fused expert takes over.
///
/// The policy keeps the buffers of its last query (a [`ConditionalWorkspace`]), so that an
/// `act` allocates only the Gaussian it returns.
#[derive(Debug, Clone)]
pub struct ImitationPolicy {
    conditioner: Conditioner,
    workspace: ConditionalWorkspace,
}

impl ImitationPolicy {
    /// Conditions `model`'s posterior predictive on the columns `state_dims`.
    ///
    /// Errors: `state_dims` empty, repeated, out of range or covering every column
    /// ([`crate::PolicyError::InvalidParameter`]); a degenerate component.
    pub fn new(model: &BayesianGmm, state_dims: &[usize]) -> Result<Self> {
        Ok(Self {
            conditioner: model.conditioner(state_dims)?,
            workspace: ConditionalWorkspace::default(),
        })
    }

    /// The conditioner (its input dimensions are the state, its outputs the command).
    pub fn conditioner(&self) -> &Conditioner {
        &self.conditioner
    }
}

impl Policy for ImitationPolicy {
    fn state_dim(&self) -> usize {
        self.conditioner.input_dims().len()
    }

    fn command_dim(&self) -> usize {
        self.conditioner.output_dims().len()
    }

    fn act(&mut self, _t: usize, x: &DVector<f64>) -> Result<Gaussian> {
        check_state(x, self.state_dim(), "ImitationPolicy")?;
        // The workspace is moved into the conditional and back (an empty one is allocated
        // again at the next call only if conditioning failed, which check_state rules out).
        let ws = std::mem::take(&mut self.workspace);
        let cond = self.conditioner.condition_with(x.as_slice(), ws)?;
        let out = cond.moment_match();
        self.workspace = cond.into_workspace();
        out
    }
}

impl MixturePolicy for ImitationPolicy {
    fn act_mixture(&mut self, _t: usize, x: &DVector<f64>) -> Result<GaussianMixture> {
        check_state(x, self.state_dim(), "ImitationPolicy")?;
        self.conditioner.condition(x.as_slice())?.gaussian_mixture()
    }
}

/// Non-Bayesian imitation (EM GMM + GMR), for the paper's comparisons (Fig. 1b): the
/// conditional `p(u | x)` of a Gaussian mixture. Its covariance does not grow away from the
/// data, so in a product it keeps its say where it knows nothing. Time-independent.
///
/// [`Policy::act`] gives the moment match of [`Gmr::condition`], [`MixturePolicy::act_mixture`]
/// the mixture itself.
#[derive(Debug, Clone)]
pub struct GmrPolicy {
    gmr: Gmr,
}

impl GmrPolicy {
    /// Conditions `gmm` on the columns `state_dims` (the state, in that order); the command is
    /// the other columns, in increasing order.
    ///
    /// Errors: invalid `state_dims` ([`crate::PolicyError::InvalidParameter`]).
    pub fn new(gmm: &Gmm, state_dims: &[usize]) -> Result<Self> {
        Ok(Self {
            gmr: gmm.regressor(state_dims)?,
        })
    }

    /// The regressor.
    pub fn gmr(&self) -> &Gmr {
        &self.gmr
    }
}

impl Policy for GmrPolicy {
    fn state_dim(&self) -> usize {
        self.gmr.inputs().len()
    }

    fn command_dim(&self) -> usize {
        self.gmr.outputs().len()
    }

    fn act(&mut self, _t: usize, x: &DVector<f64>) -> Result<Gaussian> {
        check_state(x, self.state_dim(), "GmrPolicy")?;
        self.gmr.condition_moment_matched(x)
    }
}

impl MixturePolicy for GmrPolicy {
    fn act_mixture(&mut self, _t: usize, x: &DVector<f64>) -> Result<GaussianMixture> {
        check_state(x, self.state_dim(), "GmrPolicy")?;
        self.gmr.condition(x)
    }
}
