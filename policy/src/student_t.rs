//! The multivariate Student-t distribution `t_ν(z | μ, Σ)`, the building block of the Bayesian
//! GMM's posterior predictive (paper eqs. mvn_posterior_pred_t and posterior_pred).
//!
//! Density, with `p = dim(z)` and `δ = (z - μ)ᵀ Σ⁻¹ (z - μ)`:
//!
//! ```text
//! ln t_ν(z | μ, Σ) = ln Γ((ν + p)/2) - ln Γ(ν/2) - p/2 ln(ν π) - 1/2 ln|Σ| - (ν + p)/2 ln(1 + δ/ν)
//! ```
//!
//! Marginals are Student-t with the same ν and the sub-blocks of μ and Σ; conditionals are
//! Student-t with (Roth 2012, paper eqs. mtd_condition_nu .. mtd_condition_scale)
//!
//! ```text
//! ν_{y|x} = ν + d_x
//! μ_{y|x} = μ_y + Σ_yx Σ_xx⁻¹ (x - μ_x)
//! Σ_{y|x} = (ν + δ_x) / (ν + d_x) · (Σ_yy - Σ_yx Σ_xx⁻¹ Σ_xy),   δ_x = (x - μ_x)ᵀ Σ_xx⁻¹ (x - μ_x)
//! ```
//!
//! The covariance exists only for `ν > 2` and is `ν / (ν - 2) · Σ`.

use nalgebra::{Cholesky, DMatrix, DVector};
use rand::Rng;
use rand_distr::{ChiSquared, Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::error::{PolicyError, Result};
use crate::numerics::{cholesky_lower, ln_gamma, log_det_from_chol, log_sum_exp, mahalanobis_sq};

/// A multivariate Student-t distribution with degrees of freedom `nu`, location `mean` and scale
/// matrix `scale` (not the covariance: that is `nu / (nu - 2) * scale` for `nu > 2`).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(try_from = "StudentTRaw", into = "StudentTRaw")]
pub struct StudentT {
    nu: f64,
    mean: DVector<f64>,
    scale: DMatrix<f64>,
    /// Lower Cholesky factor of `scale`.
    chol: DMatrix<f64>,
    /// `ln Γ((ν+p)/2) - ln Γ(ν/2) - p/2 ln(νπ) - 1/2 ln|Σ|`.
    log_norm: f64,
}

#[derive(Serialize, Deserialize)]
struct StudentTRaw {
    nu: f64,
    mean: DVector<f64>,
    #[serde(deserialize_with = "crate::serde_matrix::deserialize")]
    scale: DMatrix<f64>,
}

impl TryFrom<StudentTRaw> for StudentT {
    type Error = PolicyError;
    fn try_from(r: StudentTRaw) -> Result<Self> {
        StudentT::new(r.nu, r.mean, r.scale)
    }
}

impl From<StudentT> for StudentTRaw {
    fn from(t: StudentT) -> Self {
        StudentTRaw {
            nu: t.nu,
            mean: t.mean,
            scale: t.scale,
        }
    }
}

/// Checks a split of `0..dim` into the given input dimensions and returns the output
/// dimensions (all the others, in increasing order).
pub fn output_dims(dim: usize, input_dims: &[usize]) -> Result<Vec<usize>> {
    let mut seen = vec![false; dim];
    for &i in input_dims {
        if i >= dim {
            return Err(PolicyError::InvalidParameter {
                name: "input_dims",
                reason: format!(
                    "input column {i} does not exist: the model has {dim} columns (0..{dim})"
                ),
            });
        }
        if seen[i] {
            return Err(PolicyError::InvalidParameter {
                name: "input_dims",
                reason: format!("input column {i} is listed twice"),
            });
        }
        seen[i] = true;
    }
    if input_dims.is_empty() {
        return Err(PolicyError::InvalidParameter {
            name: "input_dims",
            reason: "no input column given: list at least one".to_string(),
        });
    }
    let out: Vec<usize> = (0..dim).filter(|&i| !seen[i]).collect();
    if out.is_empty() {
        return Err(PolicyError::InvalidParameter {
            name: "input_dims",
            reason: format!("all {dim} columns are inputs: leave at least one output column"),
        });
    }
    Ok(out)
}

impl StudentT {
    /// A Student-t with `nu > 0`, a finite mean and a symmetric positive definite scale.
    pub fn new(nu: f64, mean: DVector<f64>, scale: DMatrix<f64>) -> Result<Self> {
        let p = mean.len();
        if !(nu > 0.0 && nu.is_finite()) {
            return Err(PolicyError::InvalidParameter {
                name: "nu",
                reason: format!("degrees of freedom must be positive and finite, got {nu}"),
            });
        }
        if p == 0 {
            return Err(PolicyError::InvalidParameter {
                name: "mean",
                reason: "a Student-t needs at least one dimension".to_string(),
            });
        }
        if scale.nrows() != p || scale.ncols() != p {
            return Err(PolicyError::DimensionMismatch {
                context: "Student-t scale matrix".to_string(),
                expected: p,
                got: if scale.nrows() != p {
                    scale.nrows()
                } else {
                    scale.ncols()
                },
            });
        }
        if mean.iter().any(|v| !v.is_finite()) {
            return Err(PolicyError::NonFinite {
                context: "Student-t mean".to_string(),
            });
        }
        let chol = cholesky_lower(&scale, "Student-t scale matrix")?;
        let pf = p as f64;
        let log_norm = ln_gamma(0.5 * (nu + pf))
            - ln_gamma(0.5 * nu)
            - 0.5 * pf * (nu * std::f64::consts::PI).ln()
            - 0.5 * log_det_from_chol(&chol);
        Ok(Self {
            nu,
            mean,
            scale,
            chol,
            log_norm,
        })
    }

    /// Dimension `p`.
    pub fn dim(&self) -> usize {
        self.mean.len()
    }
    /// Degrees of freedom `ν`.
    pub fn nu(&self) -> f64 {
        self.nu
    }
    /// Location `μ`.
    pub fn mean(&self) -> &DVector<f64> {
        &self.mean
    }
    /// Scale matrix `Σ`.
    pub fn scale(&self) -> &DMatrix<f64> {
        &self.scale
    }

    /// The covariance `ν/(ν-2) Σ`, which exists only for `ν > 2` (`None` otherwise).
    pub fn covariance(&self) -> Option<DMatrix<f64>> {
        (self.nu > 2.0).then(|| &self.scale * (self.nu / (self.nu - 2.0)))
    }

    /// `ln t_ν(z | μ, Σ)`; panics if `z` has the wrong length.
    pub fn log_pdf(&self, z: &DVector<f64>) -> f64 {
        assert_eq!(z.len(), self.dim(), "StudentT::log_pdf: wrong dimension");
        let diff: Vec<f64> = z.iter().zip(self.mean.iter()).map(|(a, b)| a - b).collect();
        let mut buf = vec![0.0; diff.len()];
        let delta = mahalanobis_sq(&self.chol, &diff, &mut buf);
        self.log_norm - 0.5 * (self.nu + self.dim() as f64) * (delta / self.nu).ln_1p()
    }

    /// The marginal over `dims` (in the order given): same ν, sub-blocks of μ and Σ.
    pub fn marginal(&self, dims: &[usize]) -> Result<Self> {
        if let Some(&bad) = dims.iter().find(|&&i| i >= self.dim()) {
            return Err(PolicyError::InvalidParameter {
                name: "dims",
                reason: format!("dimension {bad} does not exist (dimension {})", self.dim()),
            });
        }
        let mean = DVector::from_iterator(dims.len(), dims.iter().map(|&i| self.mean[i]));
        let scale = DMatrix::from_fn(dims.len(), dims.len(), |i, j| {
            self.scale[(dims[i], dims[j])]
        });
        Self::new(self.nu, mean, scale)
    }

    /// The conditional of the remaining dimensions (in increasing order) given the values `x`
    /// of `input_dims` (eqs. mtd_condition_nu .. mtd_condition_scale).
    pub fn condition(&self, input_dims: &[usize], x: &DVector<f64>) -> Result<Self> {
        let out = output_dims(self.dim(), input_dims)?;
        if x.len() != input_dims.len() {
            return Err(PolicyError::DimensionMismatch {
                context: "Student-t conditioning query".to_string(),
                expected: input_dims.len(),
                got: x.len(),
            });
        }
        let sub = |r: &[usize], c: &[usize]| {
            DMatrix::from_fn(r.len(), c.len(), |i, j| self.scale[(r[i], c[j])])
        };
        let sxx = sub(input_dims, input_dims);
        let syx = sub(&out, input_dims);
        let syy = sub(&out, &out);
        let chol = Cholesky::new(sxx).ok_or_else(|| PolicyError::NotPositiveDefinite {
            context: "input block of the Student-t scale".to_string(),
            advice: "the input dimensions are degenerate".to_string(),
        })?;
        let dx = DVector::from_iterator(
            input_dims.len(),
            input_dims
                .iter()
                .zip(x.iter())
                .map(|(&i, v)| v - self.mean[i]),
        );
        let sol = chol.solve(&dx); // Σ_xx⁻¹ (x - μ_x)
        let delta = dx.dot(&sol);
        let a = chol.solve(&syx.transpose()).transpose(); // Σ_yx Σ_xx⁻¹
        let mean = DVector::from_iterator(out.len(), out.iter().map(|&i| self.mean[i])) + &a * dx;
        let dxf = input_dims.len() as f64;
        let schur = syy - &a * syx.transpose();
        let schur = (&schur + schur.transpose()) * 0.5;
        let scale = schur * ((self.nu + delta) / (self.nu + dxf));
        Self::new(self.nu + dxf, mean, scale)
    }

    /// One sample: `μ + L g / sqrt(u / ν)` with `g ~ N(0, I)`, `u ~ χ²_ν`.
    pub fn sample<R: Rng + ?Sized>(&self, rng: &mut R) -> DVector<f64> {
        let g = DVector::from_fn(self.dim(), |_, _| rng.sample::<f64, _>(StandardNormal));
        let u = ChiSquared::new(self.nu)
            .map(|c| c.sample(rng))
            .unwrap_or(self.nu);
        &self.mean + (&self.chol * g) / (u / self.nu).sqrt()
    }
}

/// A weighted mixture of Student-t distributions, e.g. the posterior predictive of eq.
/// posterior_pred, `p(z) = Σ_k π_k t_{ν_k}(z | μ_k, Σ_k)`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct StudentTMixture {
    /// Normalised weights `π_k`.
    pub weights: Vec<f64>,
    /// The components.
    pub components: Vec<StudentT>,
}

impl StudentTMixture {
    /// `ln Σ_k π_k t_k(z)` by log-sum-exp.
    pub fn log_pdf(&self, z: &DVector<f64>) -> f64 {
        let terms: Vec<f64> = self
            .weights
            .iter()
            .zip(&self.components)
            .map(|(w, c)| w.ln() + c.log_pdf(z))
            .collect();
        log_sum_exp(&terms)
    }
}
