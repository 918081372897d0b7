//! Maximum-likelihood Gaussian mixture (EM, full covariances) and Gaussian mixture regression.
//!
//! This is the non-Bayesian baseline of the paper's comparisons (Sec. III, "GMM conditioning",
//! after Sung 2004, Calinon's GMR).
//!
//! **EM** (Bishop, PRML Sec. 9.2.2), as scikit-learn's `GaussianMixture(covariance_type="full")`:
//! - E-step: `log r_nk = log w_k + log N(x_n | mu_k, Sigma_k) - log p(x_n)` (log-sum-exp);
//!   the objective is the mean log-likelihood `(1/N) sum_n log p(x_n)`;
//! - M-step: `N_k = sum_n r_nk + 10 eps`, `w_k = N_k / N`, `mu_k = (1/N_k) sum_n r_nk x_n`,
//!   `Sigma_k = (1/N_k) sum_n r_nk (x_n - mu_k)(x_n - mu_k)^T + reg_covar I`;
//! - stop when the mean log-likelihood changes by less than `tol` between iterations, or after
//!   `max_iter` iterations. Initialisation: k-means++ then Lloyd (hard responsibilities, then one
//!   M-step); `n_init` restarts keep the best mean log-likelihood.
//!
//! **GMR** (Gaussian conditioning; Bishop, PRML eqs. 2.81-2.82): splitting `x = (x_I, x_O)`,
//! `p(x_O | x_I) = sum_k h_k(x_I) N(x_O | mu_O,k + Sigma_OI,k Sigma_II,k^{-1} (x_I - mu_I,k),
//! Sigma_OO,k - Sigma_OI,k Sigma_II,k^{-1} Sigma_IO,k)` with
//! `h_k(x_I) ∝ w_k N(x_I | mu_I,k, Sigma_II,k)`, computed in log space.
//!
//! ```
//! use nalgebra::DMatrix;
//! use policy::gmm::GmmParams;
//!
//! // Two clusters on a line y = 2 x, fitted and conditioned on x.
//! let data = DMatrix::from_fn(40, 2, |i, j| {
//!     let x = if i < 20 { i as f64 * 0.01 } else { 5.0 + i as f64 * 0.01 };
//!     if j == 0 { x } else { 2.0 * x + 0.001 * (i % 3) as f64 }
//! });
//! let gmm = GmmParams::new(2).seed(1).check()?.fit(&data)?;
//! let gmr = gmm.regressor(&[0])?;
//! let y = gmr.condition_moment_matched(&nalgebra::DVector::from_vec(vec![5.3]))?;
//! assert!((y.mean()[0] - 10.6).abs() < 0.05);
//! # Ok::<(), policy::PolicyError>(())
//! ```

use nalgebra::{DMatrix, DVector};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::error::{PolicyError, Result};
use crate::gaussian::{Gaussian, LN_2PI};
use crate::kmeans::kmeans;
use crate::mixture::GaussianMixture;
use crate::numerics::log_sum_exp;

/// Hyperparameters of the EM Gaussian mixture; build with [`GmmParams::new`] and the consuming
/// setters, then [`GmmParams::check`].
#[derive(Clone, Debug, PartialEq)]
pub struct GmmParams {
    n_components: usize,
    reg_covar: f64,
    tol: f64,
    max_iter: usize,
    n_init: usize,
    kmeans_iter: usize,
    seed: u64,
}

/// Checked [`GmmParams`]; only these can fit.
#[derive(Clone, Debug, PartialEq)]
pub struct ValidGmmParams(GmmParams);

impl GmmParams {
    /// `K` components; defaults as scikit-learn: `reg_covar = 1e-6`, `tol = 1e-3`,
    /// `max_iter = 100`, `n_init = 1`; k-means runs at most 300 Lloyd iterations; seed 0.
    pub fn new(n_components: usize) -> Self {
        Self {
            n_components,
            reg_covar: 1e-6,
            tol: 1e-3,
            max_iter: 100,
            n_init: 1,
            kmeans_iter: 300,
            seed: 0,
        }
    }
    /// Added to the diagonal of every covariance estimate (sklearn `reg_covar`).
    pub fn reg_covar(mut self, v: f64) -> Self {
        self.reg_covar = v;
        self
    }
    /// Convergence threshold on the change of the mean log-likelihood (sklearn `tol`).
    pub fn tol(mut self, v: f64) -> Self {
        self.tol = v;
        self
    }
    /// Maximum number of EM iterations per initialisation.
    pub fn max_iter(mut self, v: usize) -> Self {
        self.max_iter = v;
        self
    }
    /// Number of k-means++ initialisations; the best mean log-likelihood is kept.
    pub fn n_init(mut self, v: usize) -> Self {
        self.n_init = v;
        self
    }
    /// Maximum number of Lloyd iterations of the k-means initialisation.
    pub fn kmeans_iter(mut self, v: usize) -> Self {
        self.kmeans_iter = v;
        self
    }
    /// Seed of the ChaCha8 generator used by [`ValidGmmParams::fit`].
    pub fn seed(mut self, v: u64) -> Self {
        self.seed = v;
        self
    }
    /// Rejects values that cannot work, with what to do instead.
    pub fn check(self) -> Result<ValidGmmParams> {
        let bad = |name, reason: &str| {
            Err(PolicyError::InvalidParameter {
                name,
                reason: reason.into(),
            })
        };
        if self.n_components == 0 {
            return bad("n_components", "must be at least 1");
        }
        if !(self.reg_covar >= 0.0 && self.reg_covar.is_finite()) {
            return bad(
                "reg_covar",
                "must be finite and >= 0 (1e-6 is a good default)",
            );
        }
        if !(self.tol >= 0.0 && self.tol.is_finite()) {
            return bad("tol", "must be finite and >= 0 (1e-3 is a good default)");
        }
        if self.max_iter == 0 {
            return bad("max_iter", "must be at least 1");
        }
        if self.n_init == 0 {
            return bad("n_init", "must be at least 1");
        }
        Ok(ValidGmmParams(self))
    }
}

/// A fitted EM Gaussian mixture (serde: the mixture and the fit's diagnostics).
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct Gmm {
    mixture: GaussianMixture,
    lower_bound: f64,
    n_iter: usize,
    converged: bool,
}

impl Gmm {
    /// The fitted mixture.
    pub fn mixture(&self) -> &GaussianMixture {
        &self.mixture
    }
    /// The mean log-likelihood of the training data at the last E-step (sklearn `lower_bound_`).
    pub fn lower_bound(&self) -> f64 {
        self.lower_bound
    }
    /// EM iterations run (sklearn `n_iter_`).
    pub fn n_iter(&self) -> usize {
        self.n_iter
    }
    /// Whether the tolerance was reached before `max_iter`.
    pub fn converged(&self) -> bool {
        self.converged
    }
    /// Mean log-likelihood `(1/N) sum_n log p(x_n)` of `data` (`N x d`).
    pub fn score(&self, data: &DMatrix<f64>) -> Result<f64> {
        let x = columns(data, self.mixture.dim())?;
        Ok(e_step(&x, &self.mixture)?.0)
    }
    /// GMR for this model, with `inputs` the conditioning dimensions.
    pub fn regressor(&self, inputs: &[usize]) -> Result<Gmr> {
        Gmr::new(&self.mixture, inputs)
    }
}

/// Checks `data` (`N x d`) and returns it as `d x N` (one point per column).
fn columns(data: &DMatrix<f64>, d: usize) -> Result<DMatrix<f64>> {
    if data.ncols() != d {
        return Err(PolicyError::DimensionMismatch {
            context: "GMM data columns".into(),
            expected: d,
            got: data.ncols(),
        });
    }
    for j in 0..data.ncols() {
        for i in 0..data.nrows() {
            if !data[(i, j)].is_finite() {
                return Err(PolicyError::NonFinite {
                    context: format!("GMM data, row {i}, column {j}"),
                });
            }
        }
    }
    Ok(data.transpose())
}

/// E-step: mean log-likelihood and the `N x K` log responsibilities.
fn e_step(x: &DMatrix<f64>, m: &GaussianMixture) -> Result<(f64, DMatrix<f64>)> {
    let (d, n) = x.shape();
    let k = m.len();
    let mut log_p = DMatrix::zeros(n, k);
    for (c, (g, lw)) in m.components().iter().zip(m.log_weights()).enumerate() {
        let chol = g.cov().clone().cholesky().ok_or_else(|| not_pd(c))?;
        let mut diff = x.clone();
        for mut col in diff.column_iter_mut() {
            col -= g.mean();
        }
        chol.l_dirty().solve_lower_triangular_mut(&mut diff);
        let base = lw - 0.5 * (d as f64 * LN_2PI + g.log_det_cov());
        for (i, col) in diff.column_iter().enumerate() {
            log_p[(i, c)] = base - 0.5 * col.norm_squared();
        }
    }
    let mut total = 0.0;
    let mut row = vec![0.0; k];
    for i in 0..n {
        for (c, r) in row.iter_mut().enumerate() {
            *r = log_p[(i, c)];
        }
        let lse = log_sum_exp(&row);
        total += lse;
        for c in 0..k {
            log_p[(i, c)] -= lse;
        }
    }
    Ok((total / n as f64, log_p))
}

fn not_pd(c: usize) -> PolicyError {
    PolicyError::NotPositiveDefinite {
        context: format!("covariance of GMM component {c}"),
        advice: "ill-defined empirical covariance; decrease the number of components, or \
                 increase reg_covar"
            .into(),
    }
}

/// M-step from responsibilities `resp` (`N x K`, not logs).
fn m_step(x: &DMatrix<f64>, resp: &DMatrix<f64>, reg: f64) -> Result<GaussianMixture> {
    let (d, n) = x.shape();
    let nk: Vec<f64> = resp
        .column_iter()
        .map(|c| c.sum() + 10.0 * f64::EPSILON)
        .collect();
    let mut comps = Vec::with_capacity(resp.ncols());
    for (c, &nkc) in nk.iter().enumerate() {
        let mean = (x * resp.column(c)) / nkc;
        let mut wdiff = x.clone();
        for (i, mut col) in wdiff.column_iter_mut().enumerate() {
            col -= &mean;
            col *= resp[(i, c)].sqrt();
        }
        let mut cov = &wdiff * wdiff.transpose() / nkc;
        for j in 0..d {
            cov[(j, j)] += reg;
        }
        comps.push(Gaussian::new(mean, cov).map_err(|_| not_pd(c))?);
    }
    GaussianMixture::new(nk.iter().map(|v| v / n as f64).collect(), comps)
}

impl ValidGmmParams {
    /// The checked parameters.
    pub fn params(&self) -> &GmmParams {
        &self.0
    }

    /// Fits with a ChaCha8 generator seeded from the parameters' seed.
    pub fn fit(&self, data: &DMatrix<f64>) -> Result<Gmm> {
        self.fit_with_rng(data, &mut ChaCha8Rng::seed_from_u64(self.0.seed))
    }

    /// Fits with the caller's generator: `n_init` k-means++ initialisations, keeping the best
    /// mean log-likelihood.
    pub fn fit_with_rng<R: Rng + ?Sized>(&self, data: &DMatrix<f64>, rng: &mut R) -> Result<Gmm> {
        let p = &self.0;
        let (n, d) = data.shape();
        if n < p.n_components || n < 2 {
            return Err(PolicyError::NotEnoughData(format!(
                "{n} points for {} components; give at least max(2, K) points or decrease \
                 n_components",
                p.n_components
            )));
        }
        let x = columns(data, d)?;
        let mut best: Option<Gmm> = None;
        for _ in 0..p.n_init {
            let km = kmeans(data, p.n_components, p.kmeans_iter, rng)?;
            let mut resp = DMatrix::zeros(n, p.n_components);
            for (i, &l) in km.labels.iter().enumerate() {
                resp[(i, l)] = 1.0;
            }
            let init = m_step(&x, &resp, p.reg_covar)?;
            let fit = self.em(&x, init)?;
            if best
                .as_ref()
                .is_none_or(|b| fit.lower_bound > b.lower_bound)
            {
                best = Some(fit);
            }
        }
        best.ok_or_else(|| PolicyError::NotEnoughData("no initialisation ran".into()))
    }

    /// Runs EM from given initial parameters (as scikit-learn's `weights_init`, `means_init`,
    /// `precisions_init`), once. `init` must have `n_components` components of the data's
    /// dimension.
    pub fn fit_from_init(&self, data: &DMatrix<f64>, init: &GaussianMixture) -> Result<Gmm> {
        if init.len() != self.0.n_components {
            return Err(PolicyError::DimensionMismatch {
                context: "GMM initial mixture: number of components".into(),
                expected: self.0.n_components,
                got: init.len(),
            });
        }
        if data.nrows() < 2 {
            return Err(PolicyError::NotEnoughData(format!(
                "{} points; give at least 2",
                data.nrows()
            )));
        }
        let x = columns(data, init.dim())?;
        self.em(&x, init.clone())
    }

    fn em(&self, x: &DMatrix<f64>, mut mixture: GaussianMixture) -> Result<Gmm> {
        let p = &self.0;
        let mut lower_bound = f64::NEG_INFINITY;
        let mut converged = false;
        let mut n_iter = 0;
        for it in 1..=p.max_iter {
            n_iter = it;
            let prev = lower_bound;
            let (lb, log_resp) = e_step(x, &mixture)?;
            mixture = m_step(x, &log_resp.map(f64::exp), p.reg_covar)?;
            lower_bound = lb;
            if (lower_bound - prev).abs() < p.tol {
                converged = true;
                break;
            }
        }
        Ok(Gmm {
            mixture,
            lower_bound,
            n_iter,
            converged,
        })
    }
}

/// Per-component precomputation for Gaussian conditioning.
#[derive(Clone, Debug)]
struct GmrComponent {
    /// Marginal over the inputs, `N(mu_I, Sigma_II)`.
    input: Gaussian,
    /// `mu_O`.
    mean_out: DVector<f64>,
    /// Regression matrix `A = Sigma_OI Sigma_II^{-1}` (`d_O x d_I`).
    gain: DMatrix<f64>,
    /// The conditional covariance `Sigma_OO - A Sigma_IO`, as a Gaussian with zero mean.
    cond: Gaussian,
}

/// Gaussian mixture regression: `p(x_O | x_I)` of a [`GaussianMixture`] for a fixed split of the
/// dimensions (see the module docs). Build once, query many times.
#[derive(Clone, Debug)]
pub struct Gmr {
    inputs: Vec<usize>,
    outputs: Vec<usize>,
    log_weights: Vec<f64>,
    comps: Vec<GmrComponent>,
}

impl Gmr {
    /// Prepares conditioning of `mixture` on the dimensions `inputs` (any order, no repeats,
    /// not all dimensions); the outputs are the other dimensions in increasing order.
    pub fn new(mixture: &GaussianMixture, inputs: &[usize]) -> Result<Self> {
        let d = mixture.dim();
        let mut seen = vec![false; d];
        for &i in inputs {
            if i >= d || seen[i] {
                return Err(PolicyError::InvalidParameter {
                    name: "inputs",
                    reason: format!(
                        "input dimension {i} is out of range or repeated (the model has {d} \
                         dimensions)"
                    ),
                });
            }
            seen[i] = true;
        }
        if inputs.is_empty() || inputs.len() == d {
            return Err(PolicyError::InvalidParameter {
                name: "inputs",
                reason: format!(
                    "{} input dimensions of {d}; give at least one input and leave at least \
                     one output",
                    inputs.len()
                ),
            });
        }
        let outputs: Vec<usize> = (0..d).filter(|&i| !seen[i]).collect();
        let mut comps = Vec::with_capacity(mixture.len());
        for (c, g) in mixture.components().iter().enumerate() {
            let cov = g.cov();
            let sub = |r: &[usize], s: &[usize]| {
                DMatrix::from_fn(r.len(), s.len(), |i, j| cov[(r[i], s[j])])
            };
            let input = g.marginal(inputs)?;
            let s_ii = sub(inputs, inputs);
            let s_io = sub(inputs, &outputs);
            let chol = s_ii.cholesky().ok_or_else(|| not_pd(c))?;
            // A^T = Sigma_II^{-1} Sigma_IO.
            let gain = chol.solve(&s_io).transpose();
            let s_oo = sub(&outputs, &outputs);
            let cond_cov = &s_oo - &gain * &s_io;
            let cond_cov = (&cond_cov + cond_cov.transpose()) * 0.5;
            let cond = Gaussian::new(DVector::zeros(outputs.len()), cond_cov)?;
            comps.push(GmrComponent {
                input,
                mean_out: DVector::from_fn(outputs.len(), |i, _| g.mean()[outputs[i]]),
                gain,
                cond,
            });
        }
        Ok(Self {
            inputs: inputs.to_vec(),
            outputs,
            log_weights: mixture.log_weights().to_vec(),
            comps,
        })
    }

    /// The conditioning dimensions, in query order.
    pub fn inputs(&self) -> &[usize] {
        &self.inputs
    }

    /// The output dimensions, in increasing order.
    pub fn outputs(&self) -> &[usize] {
        &self.outputs
    }

    /// `p(x_O | x_I = x)` as a mixture, and `log p(x_I = x)`.
    pub fn condition_with_marginal(&self, x: &DVector<f64>) -> Result<(GaussianMixture, f64)> {
        let first = &self.comps[0].input;
        first.try_log_pdf(x)?;
        let mut log_h = Vec::with_capacity(self.comps.len());
        let mut comps = Vec::with_capacity(self.comps.len());
        for (c, lw) in self.comps.iter().zip(&self.log_weights) {
            log_h.push(lw + c.input.log_pdf(x));
            let mean = &c.mean_out + &c.gain * (x - c.input.mean());
            comps.push(Gaussian::new(mean, c.cond.cov().clone())?);
        }
        let log_px = log_sum_exp(&log_h);
        if !log_px.is_finite() {
            return Err(PolicyError::NonFinite {
                context: "GMR marginal density of the query (all components underflow)".into(),
            });
        }
        Ok((GaussianMixture::from_log_weights(log_h, comps)?, log_px))
    }

    /// `p(x_O | x_I = x)` as a Gaussian mixture (responsibilities in log space).
    pub fn condition(&self, x: &DVector<f64>) -> Result<GaussianMixture> {
        Ok(self.condition_with_marginal(x)?.0)
    }

    /// The moment-matched single Gaussian of [`Gmr::condition`].
    pub fn condition_moment_matched(&self, x: &DVector<f64>) -> Result<Gaussian> {
        Ok(self.condition(x)?.moment_match())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    fn spd(d: usize, seed: u64) -> DMatrix<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let a = DMatrix::from_fn(d, d, |_, _| rng.random_range(-1.0..1.0));
        &a * a.transpose() + DMatrix::identity(d, d) * 0.5
    }

    #[test]
    fn single_component_gmr_is_the_closed_form() {
        let cov = spd(4, 3);
        let mean = DVector::from_vec(vec![1.0, -1.0, 0.5, 2.0]);
        let m = GaussianMixture::single(Gaussian::new(mean.clone(), cov.clone()).unwrap());
        // Inputs {2, 0} in that order; outputs {1, 3}.
        let gmr = Gmr::new(&m, &[2, 0]).unwrap();
        assert_eq!(gmr.outputs(), &[1, 3]);
        let x = DVector::from_vec(vec![0.3, 0.9]);
        let (i, o) = ([2usize, 0], [1usize, 3]);
        let s =
            |r: &[usize], c: &[usize]| DMatrix::from_fn(r.len(), c.len(), |a, b| cov[(r[a], c[b])]);
        let s_ii_inv = s(&i, &i).try_inverse().unwrap();
        let mu_i = DVector::from_vec(vec![mean[2], mean[0]]);
        let mu_o = DVector::from_vec(vec![mean[1], mean[3]]);
        let want_mean = &mu_o + s(&o, &i) * &s_ii_inv * (&x - &mu_i);
        let want_cov = s(&o, &o) - s(&o, &i) * &s_ii_inv * s(&i, &o);
        let got = gmr.condition_moment_matched(&x).unwrap();
        assert_relative_eq!(got.mean(), &want_mean, epsilon = 1e-12);
        assert_relative_eq!(got.cov(), &want_cov, epsilon = 1e-12);
        let (_, log_px) = gmr.condition_with_marginal(&x).unwrap();
        let marg = Gaussian::new(mu_i, s(&i, &i)).unwrap();
        assert_relative_eq!(log_px, marg.log_pdf(&x), epsilon = 1e-12);
    }

    #[test]
    fn two_component_responsibilities_and_far_queries() {
        let a = Gaussian::new(DVector::from_vec(vec![0.0, 0.0]), spd(2, 1)).unwrap();
        let b = Gaussian::new(DVector::from_vec(vec![3.0, 1.0]), spd(2, 2)).unwrap();
        let m = GaussianMixture::new(vec![0.4, 0.6], vec![a.clone(), b.clone()]).unwrap();
        let gmr = Gmr::new(&m, &[0]).unwrap();
        let x = DVector::from_vec(vec![1.2]);
        let c = gmr.condition(&x).unwrap();
        let pa = 0.4 * a.marginal(&[0]).unwrap().log_pdf(&x).exp();
        let pb = 0.6 * b.marginal(&[0]).unwrap().log_pdf(&x).exp();
        assert_relative_eq!(c.weights()[0], pa / (pa + pb), epsilon = 1e-12);
        // 1000 standard deviations away: both densities underflow, log space stays finite.
        let far = gmr.condition(&DVector::from_vec(vec![3000.0])).unwrap();
        assert!(far.weights().iter().all(|w| w.is_finite()));
        assert!(gmr.condition(&DVector::from_vec(vec![f64::NAN])).is_err());
        assert!(gmr.condition(&DVector::zeros(2)).is_err());
    }

    #[test]
    fn bad_splits_and_params_are_rejected() {
        let m = GaussianMixture::single(Gaussian::new(DVector::zeros(3), spd(3, 5)).unwrap());
        assert!(Gmr::new(&m, &[]).is_err());
        assert!(Gmr::new(&m, &[0, 1, 2]).is_err());
        assert!(Gmr::new(&m, &[0, 0]).is_err());
        assert!(Gmr::new(&m, &[3]).is_err());
        assert!(GmmParams::new(0).check().is_err());
        assert!(GmmParams::new(2).reg_covar(-1.0).check().is_err());
        assert!(GmmParams::new(2).tol(f64::NAN).check().is_err());
        assert!(GmmParams::new(2).max_iter(0).check().is_err());
        assert!(GmmParams::new(2).n_init(0).check().is_err());
        let p = GmmParams::new(3).check().unwrap();
        assert!(matches!(
            p.fit(&DMatrix::zeros(2, 2)),
            Err(PolicyError::NotEnoughData(_))
        ));
        let mut nan = DMatrix::from_fn(10, 2, |i, j| (i * 2 + j) as f64);
        nan[(7, 1)] = f64::NAN;
        match p.fit(&nan) {
            Err(PolicyError::NonFinite { context }) => assert!(context.contains("row 7")),
            other => panic!("expected NonFinite, got {other:?}"),
        }
    }

    #[test]
    fn em_increases_the_likelihood_and_is_seeded() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let data = DMatrix::from_fn(300, 2, |i, _| {
            (i % 3) as f64 * 4.0 + rng.sample::<f64, _>(rand_distr::StandardNormal)
        });
        let p = GmmParams::new(3)
            .n_init(2)
            .seed(9)
            .tol(1e-8)
            .check()
            .unwrap();
        let a = p.fit(&data).unwrap();
        let b = p.fit(&data).unwrap();
        assert_eq!(a.mixture().weights(), b.mixture().weights());
        assert!(a.converged());
        let one = GmmParams::new(3)
            .max_iter(1)
            .seed(9)
            .check()
            .unwrap()
            .fit(&data)
            .unwrap();
        assert!(a.score(&data).unwrap() >= one.score(&data).unwrap() - 1e-12);
    }
}
