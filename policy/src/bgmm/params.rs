//! Hyperparameters of the Bayesian GMM: [`BgmmParams`] (consuming setters) -> [`check`]
//! -> [`ValidBgmmParams`] (the only type that can `fit`) -> [`BayesianGmm`].
//!
//! [`check`]: BgmmParams::check

use nalgebra::{DMatrix, DVector};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;
use serde::{Deserialize, Serialize};

use crate::error::{PolicyError, Result};

/// The default seed of the k-means++ initialisation.
pub const DEFAULT_SEED: u64 = 42;

/// Prior over the mixing weights.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum WeightPrior {
    /// Truncated Dirichlet process (stick breaking, `v_k ~ Beta(1, α0)`); scikit-learn's
    /// `weight_concentration_prior_type='dirichlet_process'`. The posterior predictive gets an
    /// extra component, the prior predictive, weighted by the remaining stick mass.
    DirichletProcess,
    /// Symmetric Dirichlet distribution `Dir(α0, .., α0)`; scikit-learn's
    /// `'dirichlet_distribution'`.
    DirichletDistribution,
}

/// The Wishart prior's matrix `T0` (the paper's `T`, added to the scatter matrix in
/// `T_n = T + S + ...`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum CovPrior {
    /// `T0 = ` the empirical covariance of the data (`ddof = 1`), scikit-learn's default.
    Empirical,
    /// `T0 = s I`.
    Isotropic(f64),
    /// `T0` given explicitly (symmetric positive definite, `d x d`).
    Matrix(#[serde(deserialize_with = "crate::serde_matrix::deserialize")] DMatrix<f64>),
}

/// Hyperparameters of the variational Bayesian GMM (full covariances, normal-Wishart prior).
///
/// The model (Bishop 2006, ch. 10.2; paper Sec. III) is
///
/// ```text
/// π ~ Dir(α0) or stick breaking with v_k ~ Beta(1, α0)
/// (μ_k, Λ_k) ~ N(μ_k | μ0, (κ0 Λ_k)⁻¹) W(Λ_k | T0⁻¹, ν0)        (E[Λ_k] = ν0 T0⁻¹)
/// z_n ~ Cat(π),  x_n | z_n = k ~ N(μ_k, Λ_k⁻¹)
/// ```
///
/// and the mean-field posterior keeps the same family with `κ_k = κ0 + N_k`,
/// `ν_k = ν0 + N_k`, `m_k = (κ0 μ0 + N_k x̄_k)/κ_k`,
/// `T_k = T0 + N_k S_k + κ0 N_k/κ_k (x̄_k - μ0)(x̄_k - μ0)ᵀ` (the paper's posterior equations,
/// with responsibilities as soft counts).
///
/// # Mapping to scikit-learn's `BayesianGaussianMixture` (checked against 1.9.1)
///
/// | here | scikit-learn | default here |
/// |---|---|---|
/// | `n_components` (K) | `n_components` | 1 |
/// | `weight_prior` | `weight_concentration_prior_type` | Dirichlet process |
/// | `alpha0` | `weight_concentration_prior` | `1/K` (as scikit-learn) |
/// | `kappa0` | `mean_precision_prior` | 1 (as scikit-learn) |
/// | `nu0` | `degrees_of_freedom_prior` | `d + 2` (scikit-learn: `d`) |
/// | `mean_prior` (μ0) | `mean_prior` | data mean (as scikit-learn) |
/// | `cov_prior` (T0) | `covariance_prior` | empirical covariance (as scikit-learn) |
/// | `reg_covar` | `reg_covar` | 1e-6 (as scikit-learn) |
/// | `max_iter`, `n_init` | `max_iter`, `n_init` | 100, 1 |
/// | `kmeans_iter` | (`KMeans(max_iter=300)` inside `init_params='kmeans'`) | 10 |
/// | `sample_weight` | (none: scikit-learn counts every sample once) | 1 |
/// | `tol` | `tol` | 1e-3 **per data point**, like scikit-learn's `GaussianMixture` (its `BayesianGaussianMixture` applies `tol` to the total lower bound) |
///
/// `covariance_prior` in scikit-learn is exactly `T0`, the matrix *added* to the scatter
/// (`covariances_[k] = (covariance_prior + N_k S_k + ...) / ν_k`): it is the *inverse* of
/// Bishop's Wishart scale `W0`, i.e. a prior "sum of squares" whose natural size is
/// `ν0` times a covariance. scikit-learn's `covariances_[k]` is `T_k / ν_k` (see
/// [`BayesianGmm::covariances`](super::BayesianGmm::covariances)).
///
/// The default `ν0 = d + 2` (instead of scikit-learn's `d`) gives the prior predictive
/// `t_{ν0-d+1}` three degrees of freedom, so that it has a finite covariance: with the
/// Dirichlet process, that is what the conditional reverts to far from the data.
///
/// # Example
///
/// ```
/// use nalgebra::DMatrix;
/// use policy::bgmm::{BgmmParams, WeightPrior};
///
/// // Two clusters in 2-D, around (-3, -3) and (3, 3).
/// let data = DMatrix::from_fn(200, 2, |i, j| {
///     let c = if i % 2 == 0 { -3.0 } else { 3.0 };
///     c + 0.3 * ((i * (j + 3)) as f64 * 1.7).sin()
/// });
/// let model = BgmmParams::new(4)
///     .weight_prior(WeightPrior::DirichletProcess)
///     .max_iter(200)
///     .check()?
///     .fit(&data)?;
/// // Half of the weight is on the left cluster.
/// let left: f64 = model
///     .means()
///     .iter()
///     .zip(model.weights())
///     .filter(|(m, _)| m[0] < 0.0)
///     .map(|(_, w)| w)
///     .sum();
/// assert!((left - 0.5).abs() < 0.05);
/// // Conditioning y on x = -3 gives a mean near -3 (eq. posterior_cond_pred).
/// let cond = model.conditioner(&[0])?;
/// let c = cond.condition(&[-3.0])?;
/// assert!((c.mean()[0] + 3.0).abs() < 0.5);
/// # Ok::<(), policy::PolicyError>(())
/// ```
#[derive(Debug, Clone)]
pub struct BgmmParams<R = ChaCha8Rng> {
    pub(crate) n_components: usize,
    pub(crate) weight_prior: WeightPrior,
    pub(crate) alpha0: Option<f64>,
    pub(crate) kappa0: f64,
    pub(crate) nu0: Option<f64>,
    pub(crate) mean_prior: Option<DVector<f64>>,
    pub(crate) cov_prior: CovPrior,
    pub(crate) reg_covar: f64,
    pub(crate) tol: f64,
    pub(crate) max_iter: usize,
    pub(crate) n_init: usize,
    pub(crate) kmeans_iter: usize,
    pub(crate) sample_weight: f64,
    pub(crate) rng: R,
}

/// Checked hyperparameters: the only type that can fit a model (see [`BgmmParams`]).
#[derive(Debug, Clone)]
pub struct ValidBgmmParams<R = ChaCha8Rng>(pub(crate) BgmmParams<R>);

impl BgmmParams<ChaCha8Rng> {
    /// Defaults for `k` components (see the table above), seeded with [`DEFAULT_SEED`].
    pub fn new(k: usize) -> Self {
        Self {
            n_components: k,
            weight_prior: WeightPrior::DirichletProcess,
            alpha0: None,
            kappa0: 1.0,
            nu0: None,
            mean_prior: None,
            cov_prior: CovPrior::Empirical,
            reg_covar: 1e-6,
            tol: 1e-3,
            max_iter: 100,
            n_init: 1,
            kmeans_iter: 10,
            sample_weight: 1.0,
            rng: ChaCha8Rng::seed_from_u64(DEFAULT_SEED),
        }
    }

    /// Reseeds the default generator (`ChaCha8Rng::seed_from_u64(seed)`).
    pub fn seed(mut self, seed: u64) -> Self {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        self
    }
}

impl<R: Rng + Clone> BgmmParams<R> {
    /// Uses another (seeded) generator for the k-means++ initialisation.
    pub fn with_rng<R2: Rng + Clone>(self, rng: R2) -> BgmmParams<R2> {
        BgmmParams {
            n_components: self.n_components,
            weight_prior: self.weight_prior,
            alpha0: self.alpha0,
            kappa0: self.kappa0,
            nu0: self.nu0,
            mean_prior: self.mean_prior,
            cov_prior: self.cov_prior,
            reg_covar: self.reg_covar,
            tol: self.tol,
            max_iter: self.max_iter,
            n_init: self.n_init,
            kmeans_iter: self.kmeans_iter,
            sample_weight: self.sample_weight,
            rng,
        }
    }
    /// Number of components K (the truncation level with the Dirichlet process).
    pub fn n_components(mut self, k: usize) -> Self {
        self.n_components = k;
        self
    }
    /// Dirichlet process or Dirichlet distribution over the weights.
    pub fn weight_prior(mut self, p: WeightPrior) -> Self {
        self.weight_prior = p;
        self
    }
    /// Weight concentration α0 (> 0); default `1/K`.
    pub fn alpha0(mut self, a: f64) -> Self {
        self.alpha0 = Some(a);
        self
    }
    /// Mean precision κ0 (> 0).
    pub fn kappa0(mut self, k: f64) -> Self {
        self.kappa0 = k;
        self
    }
    /// Wishart degrees of freedom ν0 (> d - 1); default `d + 2`.
    pub fn nu0(mut self, nu: f64) -> Self {
        self.nu0 = Some(nu);
        self
    }
    /// Prior mean μ0; default the data mean.
    pub fn mean_prior(mut self, m: DVector<f64>) -> Self {
        self.mean_prior = Some(m);
        self
    }
    /// Wishart matrix T0 (scikit-learn's `covariance_prior`).
    pub fn cov_prior(mut self, c: CovPrior) -> Self {
        self.cov_prior = c;
        self
    }
    /// Added to the diagonal of each component's scatter `S_k` (as scikit-learn).
    pub fn reg_covar(mut self, r: f64) -> Self {
        self.reg_covar = r;
        self
    }
    /// Stop when the lower bound changes by less than `tol` per data point; 0 runs `max_iter`.
    pub fn tol(mut self, t: f64) -> Self {
        self.tol = t;
        self
    }
    /// Maximum number of VI iterations per restart.
    pub fn max_iter(mut self, n: usize) -> Self {
        self.max_iter = n;
        self
    }
    /// Number of restarts (k-means++ initialisations); the best lower bound is kept.
    pub fn n_init(mut self, n: usize) -> Self {
        self.n_init = n;
        self
    }

    /// Lloyd iterations of the k-means initialisation after k-means++ seeding (default 10;
    /// 0 labels each point by its nearest seed). The VI refines the clusters anyway, so a
    /// rough partition is enough.
    pub fn kmeans_iter(mut self, n: usize) -> Self {
        self.kmeans_iter = n;
        self
    }

    /// How many observations each data point counts for, `w` in `(0, 1]` (default 1): the
    /// likelihood of the data is raised to the power `w` (a tempered, or "power", likelihood),
    /// so the soft counts become `N_k = w Σ_n r_nk` and everything the posterior gets from
    /// them shrinks with it (`κ_k = κ0 + N_k`, `ν_k = ν0 + N_k`, the weights), while the
    /// components' means and scatter matrices per count are unchanged.
    ///
    /// Why: samples taken along a trajectory are not independent. A demonstration sampled at
    /// 50 Hz whose commands decorrelate in 0.5 s holds about one independent observation per
    /// 25 samples; counting all 25 makes the posterior 25 times too sure (the Student-t
    /// degrees of freedom `ν_k - d + 1` grow with the count, so the predictive hardly widens
    /// off the data). With `w` = one over the samples per correlation time, `N_k` is the
    /// number of effectively independent observations (the effective sample size) and the
    /// uncertainty away from the data grows as it would for that many independent points.
    /// `w = 1/m` on data in which each point appears `m` times gives the fit of the data
    /// without the copies (a test checks this identity).
    pub fn sample_weight(mut self, w: f64) -> Self {
        self.sample_weight = w;
        self
    }

    /// Rejects out-of-range values with a message that says what to do.
    pub fn check(self) -> Result<ValidBgmmParams<R>> {
        let bad = |name: &'static str, reason: String| {
            Err(PolicyError::InvalidParameter { name, reason })
        };
        if self.n_components == 0 {
            return bad(
                "k",
                "K = 0: the number of components must be at least 1".into(),
            );
        }
        if let Some(a) = self.alpha0
            && !(a > 0.0 && a.is_finite())
        {
            return bad(
                "alpha0",
                format!("alpha0 = {a}: the weight concentration must be > 0"),
            );
        }
        if !(self.kappa0 > 0.0 && self.kappa0.is_finite()) {
            return bad(
                "kappa0",
                format!("kappa0 = {}: the mean precision must be > 0", self.kappa0),
            );
        }
        if let Some(nu) = self.nu0
            && !nu.is_finite()
        {
            return bad("nu0", format!("nu0 = {nu}: must be finite and > d - 1"));
        }
        match &self.cov_prior {
            CovPrior::Isotropic(s) if !(*s > 0.0 && s.is_finite()) => {
                return bad(
                    "cov_prior",
                    format!("cov-prior = {s}: the scale must be > 0"),
                );
            }
            _ => {}
        }
        if !(self.reg_covar >= 0.0 && self.reg_covar.is_finite()) {
            return bad(
                "reg_covar",
                format!("reg_covar = {}: must be >= 0", self.reg_covar),
            );
        }
        if !(self.tol >= 0.0 && self.tol.is_finite()) {
            return bad(
                "tol",
                format!(
                    "tol = {}: must be >= 0 (0 runs max_iter iterations)",
                    self.tol
                ),
            );
        }
        if self.max_iter == 0 {
            return bad(
                "max_iter",
                "max_iter = 0: run at least one iteration".into(),
            );
        }
        if !(self.sample_weight > 0.0 && self.sample_weight <= 1.0) {
            return bad(
                "sample_weight",
                format!(
                    "sample_weight = {}: must be in (0, 1] (1: every sample is an independent \
                     observation; 1/m: m consecutive samples count as one)",
                    self.sample_weight
                ),
            );
        }
        if self.n_init == 0 {
            return bad(
                "n_init",
                "n_init = 0: make at least one initialisation".into(),
            );
        }
        Ok(ValidBgmmParams(self))
    }
}

impl<R> ValidBgmmParams<R> {
    /// The checked parameters.
    pub fn params(&self) -> &BgmmParams<R> {
        &self.0
    }
}
