//! Variational Bayesian Gaussian mixture model (paper Sec. III; Bishop 2006, Sec. 10.2) with a
//! Dirichlet-distribution or truncated Dirichlet-process prior over the weights, its posterior
//! predictive as a mixture of Student-t (eq. posterior_pred) and conditioning (eqs.
//! marginal_prob_k, mtd_condition_nu .. mtd_condition_scale) in [`condition`].
//!
//! Workflow (linfa style): [`BgmmParams`] -> [`BgmmParams::check`] -> [`ValidBgmmParams::fit`]
//! -> [`BayesianGmm`] -> [`BayesianGmm::conditioner`].
//!
//! Posterior predictive of component `k` (eq. posterior_pred):
//!
//! ```text
//! p(z | Z) = Σ_k π_k t_{ν_k - d + 1}(z | m_k, T_k (κ_k + 1) / (κ_k (ν_k - d + 1)))
//! ```
//!
//! with `π_k = E[π_k]`. With the Dirichlet process, `E[π_k] = a_k/(a_k+b_k) Π_{j<k} b_j/(a_j+b_j)`
//! sums to less than one; the remaining stick mass `Π_k b_k/(a_k+b_k)` goes to an extra
//! component, the prior predictive `t_{ν0-d+1}(μ0, T0 (κ0+1)/(κ0 (ν0-d+1)))`, so that far from
//! the data the (conditional) predictive reverts to the prior.

pub mod condition;
mod params;
mod vi;

use nalgebra::{DMatrix, DVector};
use rand::Rng;
use serde::{Deserialize, Serialize};

pub use condition::{Conditional, ConditionalWorkspace, Conditioner, MAX_T_VARIANCE_FACTOR};
pub use params::{BgmmParams, CovPrior, DEFAULT_SEED, ValidBgmmParams, WeightPrior};

use crate::error::{PolicyError, Result};
use crate::numerics::cholesky_lower;
use crate::student_t::{StudentT, StudentTMixture};
use vi::Prior;

/// A fitted Bayesian GMM: the variational posterior over weights, means and precisions.
///
/// Field names follow scikit-learn where there is a counterpart (see [`BgmmParams`]).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BayesianGmm {
    weight_prior: WeightPrior,
    alpha0: f64,
    kappa0: f64,
    nu0: f64,
    mean_prior: DVector<f64>,
    #[serde(deserialize_with = "crate::serde_matrix::deserialize")]
    cov_prior: DMatrix<f64>,
    /// Dirichlet: `α_k`; Dirichlet process: the Beta parameters `a_k`.
    conc_a: Vec<f64>,
    /// Dirichlet process: the Beta parameters `b_k` (empty for the Dirichlet distribution).
    conc_b: Vec<f64>,
    mean_precision: Vec<f64>,
    degrees_of_freedom: Vec<f64>,
    means: Vec<DVector<f64>>,
    /// `T_k` (the paper's posterior Wishart matrix; scikit-learn's `covariances_[k] * ν_k`).
    #[serde(deserialize_with = "crate::serde_matrix::deserialize_vec")]
    scatter: Vec<DMatrix<f64>>,
    lower_bound: f64,
    n_iter: usize,
    converged: bool,
}

fn check_data(data: &DMatrix<f64>) -> Result<()> {
    let (n, d) = data.shape();
    if d == 0 {
        return Err(PolicyError::NotEnoughData("the data has no columns".into()));
    }
    for j in 0..d {
        for i in 0..n {
            if !data[(i, j)].is_finite() {
                return Err(PolicyError::NonFinite {
                    context: format!(
                        "the data: row {i}, column {j} is {} (rows and columns count from 0); \
                         remove or fix that row",
                        data[(i, j)]
                    ),
                });
            }
        }
    }
    if n <= d {
        return Err(PolicyError::NotEnoughData(format!(
            "{n} points in {d} dimensions: fewer points than dimensions + 1 give a degenerate \
             covariance; give at least {} points",
            d + 1
        )));
    }
    Ok(())
}

impl<R: Rng + Clone> ValidBgmmParams<R> {
    fn prior(&self, data: &DMatrix<f64>) -> Result<Prior> {
        let p = &self.0;
        let (n, d) = data.shape();
        let mean = match &p.mean_prior {
            Some(m) if m.len() != d => {
                return Err(PolicyError::DimensionMismatch {
                    context: "mean_prior vs data columns".into(),
                    expected: d,
                    got: m.len(),
                });
            }
            Some(m) => m.clone(),
            None => DVector::from_fn(d, |j, _| data.column(j).mean()),
        };
        let t0 = match &p.cov_prior {
            CovPrior::Empirical => {
                let mu = DVector::from_fn(d, |j, _| data.column(j).mean());
                let c = DMatrix::from_fn(n, d, |i, j| data[(i, j)] - mu[j]);
                (c.transpose() * &c) / (n as f64 - 1.0)
            }
            CovPrior::Isotropic(s) => DMatrix::identity(d, d) * *s,
            CovPrior::Matrix(m) => {
                if m.shape() != (d, d) {
                    return Err(PolicyError::DimensionMismatch {
                        context: "cov_prior vs data columns".into(),
                        expected: d,
                        got: m.nrows(),
                    });
                }
                m.clone()
            }
        };
        cholesky_lower(&t0, "the covariance prior T0").map_err(|_| {
            PolicyError::NotPositiveDefinite {
                context: "the covariance prior T0".into(),
                advice: "with the default (empirical) prior, a constant or duplicated column \
                         makes it singular: drop that column or give --cov-prior S"
                    .into(),
            }
        })?;
        let nu0 = p.nu0.unwrap_or(d as f64 + 2.0);
        if nu0 <= d as f64 - 1.0 {
            return Err(PolicyError::InvalidParameter {
                name: "nu0",
                reason: format!("nu0 = {nu0} must be greater than d - 1 = {}", d - 1),
            });
        }
        Ok(Prior {
            weight_prior: p.weight_prior,
            alpha0: p.alpha0.unwrap_or(1.0 / p.n_components as f64),
            kappa0: p.kappa0,
            nu0,
            mean,
            t0,
            reg_covar: p.reg_covar,
            sample_weight: p.sample_weight,
        })
    }

    fn build(prior: Prior, post: vi::Posterior, lb: f64, n_iter: usize, conv: bool) -> BayesianGmm {
        BayesianGmm {
            weight_prior: prior.weight_prior,
            alpha0: prior.alpha0,
            kappa0: prior.kappa0,
            nu0: prior.nu0,
            mean_prior: prior.mean,
            cov_prior: prior.t0,
            conc_a: post.conc_a,
            conc_b: post.conc_b,
            mean_precision: post.kappa,
            degrees_of_freedom: post.nu,
            means: post.means,
            scatter: post.t,
            lower_bound: lb,
            n_iter,
            converged: conv,
        }
    }

    /// Fits the model to `data` (`N x d`, one point per row): `n_init` k-means++ restarts
    /// (labels as one-hot initial responsibilities, as scikit-learn's `init_params='kmeans'`),
    /// keeping the restart with the best lower bound.
    pub fn fit(&self, data: &DMatrix<f64>) -> Result<BayesianGmm> {
        check_data(data)?;
        let p = &self.0;
        let (n, _) = data.shape();
        let k = p.n_components;
        if n < k {
            return Err(PolicyError::NotEnoughData(format!(
                "K = {k} components but only {n} points: decrease K to at most {n}"
            )));
        }
        let prior = self.prior(data)?;
        let mut rng = p.rng.clone();
        let mut best: Option<(vi::Posterior, f64, usize, bool)> = None;
        let mut last_err = None;
        for _ in 0..p.n_init {
            let km = crate::kmeans::kmeans(data, k, p.kmeans_iter, &mut rng)?;
            let mut r = DMatrix::zeros(n, k);
            for (i, &l) in km.labels.iter().enumerate() {
                r[(i, l)] = 1.0;
            }
            match vi::run(data, &prior, &r, p.tol, p.max_iter) {
                Ok(res) => {
                    if best.as_ref().is_none_or(|b| res.1 > b.1) {
                        best = Some(res);
                    }
                }
                Err(e) => last_err = Some(e),
            }
        }
        match (best, last_err) {
            (Some((post, lb, it, conv)), _) => Ok(Self::build(prior, post, lb, it, conv)),
            (None, Some(e)) => Err(e),
            (None, None) => unreachable!("n_init >= 1 is checked"),
        }
    }

    /// Fits from given initial responsibilities (`N x K`, rows summing to one), one run, no
    /// k-means: used to reproduce scikit-learn exactly (its `_initialize(X, resp)`).
    pub fn fit_from_responsibilities(
        &self,
        data: &DMatrix<f64>,
        resp: &DMatrix<f64>,
    ) -> Result<BayesianGmm> {
        check_data(data)?;
        let p = &self.0;
        if resp.nrows() != data.nrows() {
            return Err(PolicyError::DimensionMismatch {
                context: "responsibility rows vs data rows".into(),
                expected: data.nrows(),
                got: resp.nrows(),
            });
        }
        if resp.ncols() != p.n_components {
            return Err(PolicyError::DimensionMismatch {
                context: "responsibility columns vs K".into(),
                expected: p.n_components,
                got: resp.ncols(),
            });
        }
        if resp.iter().any(|v| !(v.is_finite() && *v >= 0.0)) {
            return Err(PolicyError::NonFinite {
                context: "initial responsibilities (must be finite and >= 0)".into(),
            });
        }
        let prior = self.prior(data)?;
        let (post, lb, it, conv) = vi::run(data, &prior, resp, p.tol, p.max_iter)?;
        Ok(Self::build(prior, post, lb, it, conv))
    }
}

impl BayesianGmm {
    /// Data dimension `d`.
    pub fn dim(&self) -> usize {
        self.mean_prior.len()
    }
    /// Number of fitted components K (without the Dirichlet process' prior component).
    pub fn n_components(&self) -> usize {
        self.means.len()
    }
    /// The weight prior.
    pub fn weight_prior(&self) -> WeightPrior {
        self.weight_prior
    }
    /// `(α0, κ0, ν0)`.
    pub fn hyperparameters(&self) -> (f64, f64, f64) {
        (self.alpha0, self.kappa0, self.nu0)
    }
    /// μ0.
    pub fn mean_prior(&self) -> &DVector<f64> {
        &self.mean_prior
    }
    /// T0 (scikit-learn's `covariance_prior`).
    pub fn cov_prior(&self) -> &DMatrix<f64> {
        &self.cov_prior
    }
    /// Expected weights normalised over the K components: scikit-learn's `weights_`.
    pub fn weights(&self) -> Vec<f64> {
        let (w, _) = self.predictive_weights();
        let s: f64 = w.iter().sum();
        w.iter().map(|v| v / s).collect()
    }
    /// `(E[π_k], remaining stick mass)`: with the Dirichlet process the K weights sum to
    /// `1 - remaining`; with the Dirichlet distribution `remaining = 0`.
    pub fn predictive_weights(&self) -> (Vec<f64>, f64) {
        match self.weight_prior {
            WeightPrior::DirichletDistribution => {
                let s: f64 = self.conc_a.iter().sum();
                (self.conc_a.iter().map(|a| a / s).collect(), 0.0)
            }
            WeightPrior::DirichletProcess => {
                let mut rest = 1.0;
                let mut w = Vec::with_capacity(self.conc_a.len());
                for (a, b) in self.conc_a.iter().zip(&self.conc_b) {
                    w.push(rest * a / (a + b));
                    rest *= b / (a + b);
                }
                (w, rest)
            }
        }
    }
    /// Posterior means `m_k` (scikit-learn's `means_`).
    pub fn means(&self) -> &[DVector<f64>] {
        &self.means
    }
    /// `T_k / ν_k`, scikit-learn's `covariances_`.
    pub fn covariances(&self) -> Vec<DMatrix<f64>> {
        self.scatter
            .iter()
            .zip(&self.degrees_of_freedom)
            .map(|(t, nu)| t / *nu)
            .collect()
    }
    /// The posterior Wishart matrices `T_k`.
    pub fn scatter(&self) -> &[DMatrix<f64>] {
        &self.scatter
    }
    /// `ν_k` (scikit-learn's `degrees_of_freedom_`).
    pub fn degrees_of_freedom(&self) -> &[f64] {
        &self.degrees_of_freedom
    }
    /// `κ_k` (scikit-learn's `mean_precision_`).
    pub fn mean_precision(&self) -> &[f64] {
        &self.mean_precision
    }
    /// scikit-learn's `weight_concentration_`: `(a, b)` for the Dirichlet process, `(α, [])`
    /// for the Dirichlet distribution.
    pub fn weight_concentration(&self) -> (&[f64], &[f64]) {
        (&self.conc_a, &self.conc_b)
    }
    /// The final lower bound (scikit-learn's `lower_bound_`, a total, not per point).
    pub fn lower_bound(&self) -> f64 {
        self.lower_bound
    }
    /// Iterations run in the kept restart.
    pub fn n_iter(&self) -> usize {
        self.n_iter
    }
    /// Whether the kept restart converged before `max_iter`.
    pub fn converged(&self) -> bool {
        self.converged
    }

    fn predictive_t(
        nu: f64,
        kappa: f64,
        mean: &DVector<f64>,
        t: &DMatrix<f64>,
    ) -> Result<StudentT> {
        let d = mean.len() as f64;
        let dof = nu - d + 1.0;
        StudentT::new(dof, mean.clone(), t * ((kappa + 1.0) / (kappa * dof)))
    }

    /// Component `k` of the posterior predictive (eq. posterior_pred).
    pub fn predictive_component(&self, k: usize) -> Result<StudentT> {
        if k >= self.n_components() {
            return Err(PolicyError::InvalidParameter {
                name: "k",
                reason: format!("component {k} does not exist (K = {})", self.n_components()),
            });
        }
        Self::predictive_t(
            self.degrees_of_freedom[k],
            self.mean_precision[k],
            &self.means[k],
            &self.scatter[k],
        )
    }

    /// The prior predictive `t_{ν0-d+1}(μ0, T0 (κ0+1)/(κ0 (ν0-d+1)))`.
    pub fn prior_predictive(&self) -> Result<StudentT> {
        Self::predictive_t(self.nu0, self.kappa0, &self.mean_prior, &self.cov_prior)
    }

    /// The posterior predictive as a Student-t mixture (eq. posterior_pred); with the
    /// Dirichlet process the last component is the prior predictive, weighted by the remaining
    /// stick mass.
    pub fn posterior_predictive(&self) -> Result<StudentTMixture> {
        let (mut weights, rest) = self.predictive_weights();
        let mut components = (0..self.n_components())
            .map(|k| self.predictive_component(k))
            .collect::<Result<Vec<_>>>()?;
        if rest > 0.0 {
            weights.push(rest);
            components.push(self.prior_predictive()?);
        }
        Ok(StudentTMixture {
            weights,
            components,
        })
    }

    /// Checks the internal consistency of a model (used after loading one from a file).
    pub fn validate(&self) -> Result<()> {
        let d = self.dim();
        let k = self.n_components();
        let bad = |what: &str| PolicyError::InvalidParameter {
            name: "model",
            reason: format!("inconsistent model: {what}"),
        };
        if d == 0 || k == 0 {
            return Err(bad("no dimension or no component"));
        }
        if self.cov_prior.shape() != (d, d)
            || self.conc_a.len() != k
            || self.mean_precision.len() != k
            || self.degrees_of_freedom.len() != k
            || self.scatter.len() != k
            || self.means.iter().any(|m| m.len() != d)
            || self.scatter.iter().any(|t| t.shape() != (d, d))
        {
            return Err(bad("array sizes do not agree"));
        }
        if self.weight_prior == WeightPrior::DirichletProcess && self.conc_b.len() != k {
            return Err(bad("the Dirichlet process needs K Beta parameters b"));
        }
        let pos = |v: &[f64]| v.iter().all(|x| x.is_finite() && *x > 0.0);
        let all_positive = pos(&self.conc_a)
            && pos(&self.conc_b)
            && pos(&self.mean_precision)
            && pos(&[self.alpha0, self.kappa0]);
        if !all_positive {
            return Err(bad("concentrations and precisions must be positive"));
        }
        if self
            .degrees_of_freedom
            .iter()
            .chain([&self.nu0])
            .any(|&nu| nu.is_nan() || nu <= d as f64 - 1.0)
        {
            return Err(bad("degrees of freedom must exceed d - 1"));
        }
        self.posterior_predictive().map(|_| ())
    }

    /// A precomputed conditioner for `p(y | x)` with `x` the given input dimensions and `y`
    /// the others, in increasing order (see [`Conditioner`]).
    pub fn conditioner(&self, input_dims: &[usize]) -> Result<Conditioner> {
        Conditioner::new(&self.posterior_predictive()?, input_dims)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn assert_send_sync<T: Send + Sync>() {}

    #[test]
    fn types_are_send_sync() {
        assert_send_sync::<BayesianGmm>();
        assert_send_sync::<BgmmParams>();
        assert_send_sync::<Conditioner>();
        assert_send_sync::<Conditional<'static>>();
    }

    #[test]
    fn check_rejects_bad_values() {
        let e = BgmmParams::new(0).check().unwrap_err().to_string();
        assert!(e.contains("K = 0"), "{e}");
        assert!(BgmmParams::new(2).alpha0(-1.0).check().is_err());
        assert!(BgmmParams::new(2).kappa0(0.0).check().is_err());
        assert!(BgmmParams::new(2).max_iter(0).check().is_err());
        assert!(BgmmParams::new(2).tol(f64::NAN).check().is_err());
        assert!(
            BgmmParams::new(2)
                .cov_prior(CovPrior::Isotropic(0.0))
                .check()
                .is_err()
        );
    }

    #[test]
    fn fit_rejects_bad_data() {
        let p = BgmmParams::new(2).check().unwrap();
        let mut x = DMatrix::from_fn(20, 2, |i, j| (i * 3 + j) as f64 % 7.0);
        x[(5, 1)] = f64::NAN;
        let e = p.fit(&x).unwrap_err().to_string();
        assert!(e.contains("row 5, column 1"), "{e}");
        let few = DMatrix::from_fn(3, 3, |i, j| (i + j * j) as f64);
        assert!(matches!(p.fit(&few), Err(PolicyError::NotEnoughData(_))));
        let p30 = BgmmParams::new(30).check().unwrap();
        assert!(matches!(
            p30.fit(&DMatrix::from_fn(20, 2, |i, j| (i * j) as f64)),
            Err(PolicyError::NotEnoughData(_))
        ));
    }

    #[test]
    fn stick_weights_and_prior_mass_sum_to_one() {
        let x = DMatrix::from_fn(60, 2, |i, j| {
            ((i * 13 + j * 5) % 17) as f64 + if i < 30 { 0.0 } else { 40.0 }
        });
        let m = BgmmParams::new(4).check().unwrap().fit(&x).unwrap();
        let (w, rest) = m.predictive_weights();
        assert!(rest > 0.0);
        assert!((w.iter().sum::<f64>() + rest - 1.0).abs() < 1e-12);
        assert_eq!(m.posterior_predictive().unwrap().components.len(), 5);
        m.validate().unwrap();
    }
}
