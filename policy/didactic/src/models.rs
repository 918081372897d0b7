//! The models the figures compare, fitted the same way everywhere: the Bayesian GMM (paper
//! Sec. III, Student-t conditional) with a Dirichlet-process or Dirichlet-distribution prior,
//! and the maximum-likelihood GMM with GMR (the non-Bayesian baseline).

use policy::bgmm::CovPrior;
use policy::nalgebra::{DMatrix, DVector};
use policy::{BayesianGmm, BgmmParams, Conditioner, Gaussian, GmmParams, Gmr, WeightPrior};

use crate::error::{Result, invalid};
use crate::system::{Trajectory, dataset};

/// Settings of the Bayesian GMM fits.
#[derive(Debug, Clone, PartialEq)]
pub struct BgmmSettings {
    /// Number of components (the truncation level of the Dirichlet process).
    pub components: usize,
    /// The weight prior.
    pub prior: WeightPrior,
    /// Wishart matrix `T0`; `None`: the empirical covariance of the data (the default).
    pub cov_prior: Option<f64>,
    /// Maximum number of VI iterations.
    pub max_iter: usize,
}

impl BgmmSettings {
    /// `components` components with a Dirichlet process prior and the crate defaults.
    pub fn dirichlet_process(components: usize) -> Self {
        Self {
            components,
            prior: WeightPrior::DirichletProcess,
            cov_prior: None,
            max_iter: 300,
        }
    }

    fn params(&self, seed: u64) -> BgmmParams {
        let mut p = BgmmParams::new(self.components)
            .seed(seed)
            .weight_prior(self.prior)
            .max_iter(self.max_iter)
            .n_init(2);
        if let Some(s) = self.cov_prior {
            p = p.cov_prior(CovPrior::Isotropic(s));
        }
        p
    }

    /// Fits the model to `data` (one row per point) from seeded k-means++ initialisations.
    pub fn fit(&self, data: &DMatrix<f64>, seed: u64) -> Result<BayesianGmm> {
        Ok(self.params(seed).check()?.fit(data)?)
    }

    /// Fits the model to the dataset of `demos` (see [`dataset`]) from the time-bin
    /// initialisation [`kbins`] (`components` must be `groups x bins`).
    pub fn fit_kbins(&self, demos: &[Trajectory], groups: &[usize]) -> Result<BayesianGmm> {
        let n_groups = groups.iter().max().map_or(0, |g| g + 1);
        if n_groups == 0 || !self.components.is_multiple_of(n_groups) {
            return invalid(
                "components",
                format!(
                    "{} components cannot be split evenly into {n_groups} groups of time bins",
                    self.components
                ),
            );
        }
        let resp = kbins(demos, groups, self.components / n_groups)?;
        Ok(self
            .params(0)
            .check()?
            .fit_from_responsibilities(&dataset(demos), &resp)?)
    }
}

/// Fits the EM GMM (`components` components, seeded) and returns its regressor on `inputs`.
pub fn fit_gmr(data: &DMatrix<f64>, components: usize, inputs: &[usize], seed: u64) -> Result<Gmr> {
    let gmm = GmmParams::new(components)
        .seed(seed)
        .n_init(2)
        .max_iter(300)
        .check()?
        .fit(data)?;
    Ok(gmm.regressor(inputs)?)
}

/// The moment-matched conditional of the Bayesian GMM at `x`.
pub fn bgmm_conditional(cond: &Conditioner, x: &DVector<f64>) -> Result<Gaussian> {
    Ok(cond.condition(x.as_slice())?.moment_match()?)
}

/// Time-bin initial responsibilities (pbdlib's `init_hmm_kbins`, per group): the steps of
/// demonstration `i` are cut into `bins` equal time bins, and bin `j` goes to component
/// `groups[i] * bins + j`. The rows follow [`dataset`].
pub fn kbins(demos: &[Trajectory], groups: &[usize], bins: usize) -> Result<DMatrix<f64>> {
    if groups.len() != demos.len() || bins == 0 {
        return invalid(
            "groups",
            "give one group per demonstration and at least one bin",
        );
    }
    let n_groups = groups.iter().max().map_or(0, |g| g + 1);
    let n: usize = demos.iter().map(Trajectory::len).sum();
    let mut r = DMatrix::zeros(n, n_groups * bins);
    let mut row = 0;
    for (demo, &g) in demos.iter().zip(groups) {
        let len = demo.len();
        for t in 0..len {
            r[(row, g * bins + (t * bins / len).min(bins - 1))] = 1.0;
            row += 1;
        }
    }
    Ok(r)
}
