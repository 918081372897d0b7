//! Multivariate normal distributions kept as a mean and a Cholesky factor, and their products.
//!
//! A [`Gaussian`] `N(x | mu, Sigma)` stores the lower Cholesky factor of whichever of the
//! covariance `Sigma = L L^T` or the precision `Lambda = Sigma^{-1} = L_p L_p^T` it was built
//! from, and computes the other one lazily (cached). Every density evaluation, sample and product
//! goes through triangular solves with that factor; no explicit inverse is formed unless the
//! caller asks for [`Gaussian::cov`] of a precision-form Gaussian or [`Gaussian::precision`] of a
//! covariance-form one.
//!
//! With `d = dim()`:
//! - `log N(x | mu, Sigma) = -1/2 (d log 2 pi + log|Sigma| + (x - mu)^T Sigma^{-1} (x - mu))`,
//!   where `(x - mu)^T Sigma^{-1} (x - mu) = |L^{-1} (x - mu)|^2 = |L_p^T (x - mu)|^2`;
//! - entropy `H = d/2 (1 + log 2 pi) + 1/2 log|Sigma|` (Bishop, PRML eq. B.41);
//! - a sample is `mu + L z` or `mu + L_p^{-T} z` with `z ~ N(0, I)`.
//!
//! **Product of Gaussians** (paper eq. `pog`, Sec. IV): the product of `P` experts
//! `N(x | mu_i, Lambda_i^{-1})` is, up to normalisation, `N(x | mu_bar, Lambda_bar^{-1})` with
//!
//! `Lambda_bar = sum_i Lambda_i`,  `mu_bar = Lambda_bar^{-1} sum_i Lambda_i mu_i`,
//!
//! computed with one Cholesky factorisation of `Lambda_bar` (the result is in precision form).
//!
//! The components of a mixture product (see [`crate::mixture`]) keep their means and precision
//! factors (packed lower triangles) in one buffer shared by all of them rather than in one
//! allocation each; the mean is copied into a `DVector` only when [`Gaussian::mean`] asks for
//! it.
//!
//! ```
//! use nalgebra::{DMatrix, DVector};
//! use policy::gaussian::{Gaussian, product_of_gaussians};
//!
//! let a = Gaussian::new(DVector::from_vec(vec![0.0, 0.0]), DMatrix::identity(2, 2))?;
//! let b = Gaussian::new(DVector::from_vec(vec![2.0, 4.0]), DMatrix::identity(2, 2) * 3.0)?;
//! let p = product_of_gaussians(&[a, b])?;
//! // Precisions add: 1 + 1/3 = 4/3, so the covariance is 3/4 I; the mean is precision-weighted.
//! assert!((p.cov()[(0, 0)] - 0.75).abs() < 1e-12);
//! assert!((p.mean()[0] - 0.5).abs() < 1e-12 && (p.mean()[1] - 1.0).abs() < 1e-12);
//! # Ok::<(), policy::PolicyError>(())
//! ```

use std::sync::{Arc, OnceLock};

use nalgebra::{DMatrix, DMatrixView, DVector, DVectorView};
use rand::Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use crate::error::{PolicyError, Result};
use crate::numerics::{cholesky_lower_unrolled, log_det_from_chol};

/// `ln(2 pi)`.
pub(crate) const LN_2PI: f64 = 1.837_877_066_409_345_5;

/// The stored mean and lower Cholesky factor.
#[derive(Clone)]
enum Repr {
    /// Mean and factor owned; the factor is of the covariance (`Sigma = L L^T`) if `is_cov`,
    /// else of the precision (`Lambda = L_p L_p^T`).
    Owned {
        mean: DVector<f64>,
        factor: DMatrix<f64>,
        is_cov: bool,
    },
    /// Mean and precision factor stored in a buffer shared by many Gaussians (the components of
    /// a mixture product share one allocation), at `buf[offset..offset + shared_len(dim)]`: the
    /// mean (`dim` entries), then `L_p` packed by rows (entry `(r, c)`, `c <= r`, at
    /// `r (r + 1) / 2 + c`). The mean as a [`DVector`] is only built if asked for.
    Shared {
        buf: Arc<Vec<f64>>,
        offset: usize,
        dim: usize,
        mean: OnceLock<DVector<f64>>,
    },
}

/// Number of `f64` a [`Gaussian`] of dimension `d` takes in a shared buffer (mean and packed
/// lower factor).
pub(crate) const fn shared_len(d: usize) -> usize {
    d + d * (d + 1) / 2
}

impl std::fmt::Debug for Repr {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Repr::Owned {
                mean,
                factor,
                is_cov,
            } => f
                .debug_struct("Owned")
                .field("mean", mean)
                .field("factor", factor)
                .field("is_cov", is_cov)
                .finish(),
            // Only this Gaussian's part of the shared buffer.
            Repr::Shared {
                buf, offset, dim, ..
            } => f
                .debug_struct("Shared")
                .field(
                    "mean_and_packed_precision_factor",
                    &&buf[*offset..][..shared_len(*dim)],
                )
                .finish(),
        }
    }
}

/// A borrowed lower Cholesky factor: of the covariance (`Sigma = L L^T`) or of the precision
/// (`Lambda = L_p L_p^T`), dense (a `d x d` matrix with a zero strict upper triangle) or packed
/// by rows (entry `(r, c)`, `c <= r`, at `r (r + 1) / 2 + c`; only precision factors are).
#[derive(Clone, Copy, Debug)]
pub(crate) enum FactorRef<'a> {
    Cov(DMatrixView<'a, f64>),
    Precision(DMatrixView<'a, f64>),
    PackedPrecision(&'a [f64]),
}

impl FactorRef<'_> {
    /// Whether this is the factor of the covariance (else of the precision).
    pub(crate) fn is_cov(&self) -> bool {
        matches!(self, FactorRef::Cov(_))
    }

    /// Entry `(r, c)` for `c <= r`.
    pub(crate) fn at(&self, r: usize, c: usize) -> f64 {
        debug_assert!(c <= r);
        match self {
            FactorRef::Cov(l) | FactorRef::Precision(l) => l[(r, c)],
            FactorRef::PackedPrecision(p) => p[r * (r + 1) / 2 + c],
        }
    }
}

/// `L^T x` for `L` packed by rows (`x.len()` = `d`).
fn packed_tr_mul(l: &[f64], x: &[f64]) -> DVector<f64> {
    let d = x.len();
    DVector::from_fn(d, |c, _| {
        (c..d).map(|r| l[r * (r + 1) / 2 + c] * x[r]).sum()
    })
}

/// `y` with `L^T y = z` for `L` packed by rows, by back substitution.
fn packed_tr_solve(l: &[f64], z: &[f64]) -> DVector<f64> {
    let d = z.len();
    let mut y = DVector::zeros(d);
    for r in (0..d).rev() {
        let s: f64 = (r + 1..d).map(|k| l[k * (k + 1) / 2 + r] * y[k]).sum();
        y[r] = (z[r] - s) / l[r * (r + 1) / 2 + r];
    }
    y
}

/// The dense `d x d` lower-triangular matrix of `L` packed by rows.
fn unpack_lower(l: &[f64], d: usize) -> DMatrix<f64> {
    DMatrix::from_fn(
        d,
        d,
        |r, c| if c <= r { l[r * (r + 1) / 2 + c] } else { 0.0 },
    )
}

/// A multivariate normal distribution `N(mu, Sigma)` with a cached Cholesky factor (see the
/// module docs for the maths). Immutable once built; `Send + Sync`.
///
/// Serialises as `{ "mean": [..], "cov": [[..], ..] }` (covariance rows); deserialising checks
/// the sizes, finiteness and positive definiteness and re-factors.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(try_from = "GaussianRepr", into = "GaussianRepr")]
pub struct Gaussian {
    repr: Repr,
    log_det_cov: f64,
    cov: OnceLock<DMatrix<f64>>,
    precision: OnceLock<DMatrix<f64>>,
}

/// The plain serialised form of a [`Gaussian`].
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct GaussianRepr {
    mean: Vec<f64>,
    cov: Vec<Vec<f64>>,
}

impl TryFrom<GaussianRepr> for Gaussian {
    type Error = PolicyError;
    fn try_from(r: GaussianRepr) -> Result<Self> {
        let d = r.mean.len();
        if r.cov.len() != d {
            return Err(PolicyError::DimensionMismatch {
                context: "serialised Gaussian: number of covariance rows vs mean length".into(),
                expected: d,
                got: r.cov.len(),
            });
        }
        for (i, row) in r.cov.iter().enumerate() {
            if row.len() != d {
                return Err(PolicyError::DimensionMismatch {
                    context: format!("serialised Gaussian: length of covariance row {i}"),
                    expected: d,
                    got: row.len(),
                });
            }
        }
        let cov = DMatrix::from_fn(d, d, |i, j| r.cov[i][j]);
        Gaussian::new(DVector::from_vec(r.mean), cov)
    }
}

impl From<Gaussian> for GaussianRepr {
    fn from(g: Gaussian) -> Self {
        let cov = g.cov();
        GaussianRepr {
            mean: g.mean_slice().to_vec(),
            cov: (0..cov.nrows())
                .map(|i| cov.row(i).iter().copied().collect())
                .collect(),
        }
    }
}

/// Checks a mean and a square symmetric matrix of the same size, all finite; returns the
/// symmetrised matrix. `what` names the matrix in messages ("covariance" or "precision").
fn check_mean_matrix(
    mean: &DVector<f64>,
    mut m: DMatrix<f64>,
    what: &'static str,
) -> Result<DMatrix<f64>> {
    let d = mean.len();
    if d == 0 {
        return Err(PolicyError::InvalidParameter {
            name: "mean",
            reason: "a Gaussian needs at least one dimension".into(),
        });
    }
    if m.nrows() != d || m.ncols() != d {
        return Err(PolicyError::DimensionMismatch {
            context: format!(
                "Gaussian {what} ({}x{}) vs mean length",
                m.nrows(),
                m.ncols()
            ),
            expected: d,
            got: if m.nrows() != d { m.nrows() } else { m.ncols() },
        });
    }
    if let Some(i) = mean.iter().position(|v| !v.is_finite()) {
        return Err(PolicyError::NonFinite {
            context: format!("Gaussian mean, entry {i}"),
        });
    }
    if let Some(k) = m.iter().position(|v| !v.is_finite()) {
        return Err(PolicyError::NonFinite {
            context: format!("Gaussian {what}, row {}, column {}", k % d, k / d),
        });
    }
    let scale = m.iter().fold(0.0f64, |a, v| a.max(v.abs()));
    // Check and symmetrise pair by pair, (M + M^T) / 2 in place (the diagonal is unchanged);
    // a pair is checked before it is changed, so an error quotes the given entries.
    let v = m.as_mut_slice();
    for i in 0..d {
        for j in 0..i {
            // Column-major: (i, j) at j d + i.
            let (lo, up) = (v[j * d + i], v[i * d + j]);
            if (lo - up).abs() > 1e-8 * scale {
                return Err(PolicyError::InvalidParameter {
                    name: what,
                    reason: format!(
                        "the matrix is not symmetric: entry ({i},{j}) = {lo} but ({j},{i}) = \
                         {up}; pass (M + M^T) / 2"
                    ),
                });
            }
            let mid = (lo + up) * 0.5;
            v[j * d + i] = mid;
            v[i * d + j] = mid;
        }
    }
    Ok(m)
}

fn cholesky_lower(m: DMatrix<f64>, what: &str) -> Result<DMatrix<f64>> {
    cholesky_lower_unrolled(m).ok_or_else(|| PolicyError::NotPositiveDefinite {
        context: format!("Gaussian {what}"),
        advice: "check the matrix, or add a small multiple of the identity to it \
                 (regularisation)"
            .into(),
    })
}

impl Gaussian {
    /// `N(mean, cov)`. `cov` must be symmetric (to a relative 1e-8; it is then symmetrised),
    /// finite and positive definite, of size `mean.len()`.
    pub fn new(mean: DVector<f64>, cov: DMatrix<f64>) -> Result<Self> {
        let cov = check_mean_matrix(&mean, cov, "covariance")?;
        let l = cholesky_lower(cov.clone(), "covariance")?;
        let log_det_cov = log_det_from_chol(&l);
        let cache = OnceLock::new();
        let _ = cache.set(cov);
        Ok(Self {
            repr: Repr::Owned {
                mean,
                factor: l,
                is_cov: true,
            },
            log_det_cov,
            cov: cache,
            precision: OnceLock::new(),
        })
    }

    /// `N(mean, precision^{-1})`, from a symmetric positive-definite precision matrix.
    pub fn from_precision(mean: DVector<f64>, precision: DMatrix<f64>) -> Result<Self> {
        let precision = check_mean_matrix(&mean, precision, "precision")?;
        let lp = cholesky_lower(precision.clone(), "precision")?;
        let log_det_cov = -log_det_from_chol(&lp);
        let cache = OnceLock::new();
        let _ = cache.set(precision);
        Ok(Self {
            repr: Repr::Owned {
                mean,
                factor: lp,
                is_cov: false,
            },
            log_det_cov,
            cov: OnceLock::new(),
            precision: cache,
        })
    }

    /// From a mean and the lower Cholesky factor `L_p` of the precision, both already checked
    /// (finite, `L_p` lower triangular with a positive diagonal).
    pub(crate) fn from_precision_cholesky(mean: DVector<f64>, lp: DMatrix<f64>) -> Self {
        let log_det_cov = -log_det_from_chol(&lp);
        Self {
            repr: Repr::Owned {
                mean,
                factor: lp,
                is_cov: false,
            },
            log_det_cov,
            cov: OnceLock::new(),
            precision: OnceLock::new(),
        }
    }

    /// A Gaussian whose mean and packed precision factor are at
    /// `buf[offset..offset + shared_len(dim)]` (layout in [`Repr::Shared`]; the factor's
    /// diagonal positive, everything finite), with `log|Sigma|` already known. The buffer is
    /// shared, not copied.
    pub(crate) fn from_shared(
        buf: Arc<Vec<f64>>,
        offset: usize,
        dim: usize,
        log_det_cov: f64,
    ) -> Self {
        debug_assert!(offset + shared_len(dim) <= buf.len());
        Self {
            repr: Repr::Shared {
                buf,
                offset,
                dim,
                mean: OnceLock::new(),
            },
            log_det_cov,
            cov: OnceLock::new(),
            precision: OnceLock::new(),
        }
    }

    /// The precision if it is already known (given, or computed and cached).
    pub(crate) fn precision_if_cached(&self) -> Option<&DMatrix<f64>> {
        self.precision.get()
    }

    /// The lower Cholesky factor (of the covariance or of the precision).
    pub(crate) fn factor_view(&self) -> FactorRef<'_> {
        match &self.repr {
            Repr::Owned {
                factor,
                is_cov: true,
                ..
            } => FactorRef::Cov(factor.as_view()),
            Repr::Owned { factor, .. } => FactorRef::Precision(factor.as_view()),
            Repr::Shared {
                buf, offset, dim, ..
            } => FactorRef::PackedPrecision(&buf[offset + dim..][..dim * (dim + 1) / 2]),
        }
    }

    /// The mean as a slice (never allocates, unlike the first [`Gaussian::mean`] of a mixture
    /// product's component).
    pub(crate) fn mean_slice(&self) -> &[f64] {
        match &self.repr {
            Repr::Owned { mean, .. } => mean.as_slice(),
            Repr::Shared {
                buf, offset, dim, ..
            } => &buf[*offset..][..*dim],
        }
    }

    /// Caches a precision computed elsewhere (from [`Gaussian::factor_view`]) and borrows it;
    /// keeps the cached one if there already is one.
    pub(crate) fn cache_precision(&self, precision: DMatrix<f64>) -> &DMatrix<f64> {
        let _ = self.precision.set(precision);
        self.precision_ref()
    }

    /// The dimension `d`.
    pub fn dim(&self) -> usize {
        match &self.repr {
            Repr::Owned { mean, .. } => mean.len(),
            Repr::Shared { dim, .. } => *dim,
        }
    }

    /// The mean `mu`. (A component of a mixture product keeps its mean in a buffer shared with
    /// the other components; its first call copies it into a cached vector.)
    pub fn mean(&self) -> &DVector<f64> {
        match &self.repr {
            Repr::Owned { mean, .. } => mean,
            Repr::Shared { mean, .. } => {
                mean.get_or_init(|| DVector::from_column_slice(self.mean_slice()))
            }
        }
    }

    /// The covariance `Sigma` (computed from the precision factor on first use if needed).
    pub fn cov(&self) -> &DMatrix<f64> {
        self.cov.get_or_init(|| match self.factor_view() {
            FactorRef::Cov(l) => l * l.transpose(),
            FactorRef::Precision(lp) => {
                let inv = lower_inverse(&lp);
                inv.tr_mul(&inv)
            }
            FactorRef::PackedPrecision(lp) => {
                let inv = lower_inverse(&unpack_lower(lp, self.dim()).as_view());
                inv.tr_mul(&inv)
            }
        })
    }

    /// The precision `Lambda = Sigma^{-1}` (a copy of the cached matrix).
    pub fn precision(&self) -> DMatrix<f64> {
        self.precision_ref().clone()
    }

    /// The precision `Lambda = Sigma^{-1}`, borrowed from the cache.
    ///
    /// Up to `d = 8` it is computed on the stack from the factor (the kernel the mixture
    /// products use, so both give the same matrix), larger ones with nalgebra.
    pub fn precision_ref(&self) -> &DMatrix<f64> {
        let d = self.dim();
        if d <= 8 {
            return self.precision.get_or_init(|| {
                crate::numerics::small::with_const_dim!(d, D => precision_fixed::<D>(self),
                    _ => unreachable!("d <= 8"))
            });
        }
        self.precision.get_or_init(|| match self.factor_view() {
            FactorRef::Cov(l) => {
                let inv = lower_inverse(&l);
                inv.tr_mul(&inv)
            }
            FactorRef::Precision(lp) => lp * lp.transpose(),
            FactorRef::PackedPrecision(lp) => {
                let lp = unpack_lower(lp, self.dim());
                &lp * lp.transpose()
            }
        })
    }

    /// `log |Sigma|`.
    pub fn log_det_cov(&self) -> f64 {
        self.log_det_cov
    }

    /// The squared Mahalanobis distance `(x - mu)^T Sigma^{-1} (x - mu)`; NaN if `x` has the
    /// wrong length (use [`Gaussian::try_log_pdf`] for a typed error).
    pub fn mahalanobis_sq(&self, x: &DVector<f64>) -> f64 {
        if x.len() != self.dim() {
            return f64::NAN;
        }
        let mu = self.mean_slice();
        let diff = DVector::from_fn(x.len(), |r, _| x[r] - mu[r]);
        match self.factor_view() {
            FactorRef::Cov(l) => match l.solve_lower_triangular(&diff) {
                Some(v) => v.norm_squared(),
                None => f64::NAN,
            },
            FactorRef::Precision(lp) => lp.tr_mul(&diff).norm_squared(),
            FactorRef::PackedPrecision(lp) => packed_tr_mul(lp, diff.as_slice()).norm_squared(),
        }
    }

    /// `log N(x | mu, Sigma)`. Returns NaN if `x` has the wrong length (never panics); see
    /// [`Gaussian::try_log_pdf`] for the checked version.
    pub fn log_pdf(&self, x: &DVector<f64>) -> f64 {
        -0.5 * (self.dim() as f64 * LN_2PI + self.log_det_cov + self.mahalanobis_sq(x))
    }

    /// `log N(x | mu, Sigma)`, with a [`PolicyError::DimensionMismatch`] for a wrong-length `x`
    /// and [`PolicyError::NonFinite`] for a NaN or infinite entry.
    pub fn try_log_pdf(&self, x: &DVector<f64>) -> Result<f64> {
        if x.len() != self.dim() {
            return Err(PolicyError::DimensionMismatch {
                context: "Gaussian log_pdf query".into(),
                expected: self.dim(),
                got: x.len(),
            });
        }
        if let Some(i) = x.iter().position(|v| !v.is_finite()) {
            return Err(PolicyError::NonFinite {
                context: format!("Gaussian log_pdf query, entry {i}"),
            });
        }
        Ok(self.log_pdf(x))
    }

    /// Differential entropy `d/2 (1 + log 2 pi) + 1/2 log|Sigma|` in nats.
    pub fn entropy(&self) -> f64 {
        0.5 * (self.dim() as f64 * (1.0 + LN_2PI) + self.log_det_cov)
    }

    /// One sample: `mu + L z` (covariance factor) or `mu + L_p^{-T} z` (precision factor).
    pub fn sample<R: Rng + ?Sized>(&self, rng: &mut R) -> DVector<f64> {
        let z = DVector::from_fn(self.dim(), |_, _| rng.sample::<f64, _>(StandardNormal));
        let mean = DVectorView::from_slice(self.mean_slice(), self.dim());
        match self.factor_view() {
            FactorRef::Cov(l) => mean + l * z,
            FactorRef::Precision(lp) => {
                let y = lp.tr_solve_lower_triangular(&z).unwrap_or(z);
                mean + y
            }
            FactorRef::PackedPrecision(lp) => mean + packed_tr_solve(lp, z.as_slice()),
        }
    }

    /// The product with one other expert (paper eq. `pog` with `P = 2`), normalised.
    pub fn product_with(&self, other: &Gaussian) -> Result<Gaussian> {
        product_of_gaussians_iter([self, other])
    }

    /// The marginal over the dimensions `dims` (in that order): `N(mu[dims], Sigma[dims, dims])`.
    pub fn marginal(&self, dims: &[usize]) -> Result<Gaussian> {
        let d = self.dim();
        if let Some(&bad) = dims.iter().find(|&&i| i >= d) {
            return Err(PolicyError::InvalidParameter {
                name: "dims",
                reason: format!("dimension {bad} is out of range for a {d}-dimensional Gaussian"),
            });
        }
        let cov = self.cov();
        Gaussian::new(
            DVector::from_fn(dims.len(), |i, _| self.mean_slice()[dims[i]]),
            DMatrix::from_fn(dims.len(), dims.len(), |i, j| cov[(dims[i], dims[j])]),
        )
    }
}

/// `L^{-1}` of a lower-triangular matrix with a positive diagonal.
fn lower_inverse(l: &DMatrixView<'_, f64>) -> DMatrix<f64> {
    let d = l.nrows();
    l.solve_lower_triangular(&DMatrix::identity(d, d))
        .unwrap_or_else(|| DMatrix::from_element(d, d, f64::NAN))
}

/// The normalised product of Gaussian experts, paper eq. `pog`:
/// `Lambda_bar = sum_i Lambda_i`, `mu_bar = Lambda_bar^{-1} sum_i Lambda_i mu_i`, with full
/// precision matrices, solved through one Cholesky factorisation of `Lambda_bar`. The result is
/// in precision form (its covariance is computed on first use).
///
/// Errors: no experts ([`PolicyError::InvalidParameter`]), experts of different dimensions
/// ([`PolicyError::DimensionMismatch`]), `Lambda_bar` numerically not positive definite
/// ([`PolicyError::NotPositiveDefinite`]).
pub fn product_of_gaussians(experts: &[Gaussian]) -> Result<Gaussian> {
    product_of_gaussians_iter(experts)
}

/// [`product_of_gaussians`] over anything that iterates over `&Gaussian` (no slice needed).
pub fn product_of_gaussians_iter<'a, I>(experts: I) -> Result<Gaussian>
where
    I: IntoIterator<Item = &'a Gaussian>,
{
    let mut iter = experts.into_iter();
    let first = iter.next().ok_or_else(|| PolicyError::InvalidParameter {
        name: "experts",
        reason: "the product of Gaussians needs at least one expert".into(),
    })?;
    let d = first.dim();
    let mut lambda = first.precision();
    let mut eta = first.precision_ref() * first.mean();
    for (i, g) in iter.enumerate() {
        if g.dim() != d {
            return Err(PolicyError::DimensionMismatch {
                context: format!("product of Gaussians, expert {}", i + 1),
                expected: d,
                got: g.dim(),
            });
        }
        let p = g.precision_ref();
        lambda += p;
        eta += p * g.mean();
    }
    let chol = lambda
        .cholesky()
        .ok_or_else(|| PolicyError::NotPositiveDefinite {
            context: "sum of the experts' precisions in the product of Gaussians".into(),
            advice: "the experts' precisions are too ill-conditioned to add; regularise their \
                 covariances"
                .into(),
        })?;
    let mean = chol.solve(&eta);
    if mean.iter().any(|v| !v.is_finite()) {
        return Err(PolicyError::NonFinite {
            context: "mean of the product of Gaussians".into(),
        });
    }
    Ok(Gaussian::from_precision_cholesky(mean, chol.unpack()))
}

/// The precision of a `D`-dimensional Gaussian from its Cholesky factor, on the stack:
/// `Lambda = L^{-T} L^{-1}` for a covariance factor `L`, `L_p L_p^T` for a precision factor.
#[allow(clippy::needless_range_loop)]
pub(crate) fn precision_fixed<const D: usize>(g: &Gaussian) -> DMatrix<f64> {
    let f = g.factor_view();
    let is_cov = f.is_cov();
    let mut l = [[0.0; D]; D];
    for r in 0..D {
        for c in 0..=r {
            l[r][c] = f.at(r, c);
        }
    }
    let mut lam = [[0.0; D]; D];
    if is_cov {
        // M = L^{-1} (lower), column by column: L m_c = e_c.
        let mut m = [[0.0; D]; D];
        for c in 0..D {
            m[c][c] = 1.0 / l[c][c];
            for r in c + 1..D {
                let mut s = 0.0;
                for k in c..r {
                    s -= l[r][k] * m[k][c];
                }
                m[r][c] = s / l[r][r];
            }
        }
        // Lambda = M^T M.
        for r in 0..D {
            for c in 0..=r {
                let mut s = 0.0;
                for k in r..D {
                    s += m[k][r] * m[k][c];
                }
                lam[r][c] = s;
                lam[c][r] = s;
            }
        }
    } else {
        for r in 0..D {
            for c in 0..=r {
                let mut s = 0.0;
                for k in 0..=c {
                    s += l[r][k] * l[c][k];
                }
                lam[r][c] = s;
                lam[c][r] = s;
            }
        }
    }
    DMatrix::from_fn(D, D, |r, c| lam[r][c])
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use std::f64::consts::PI;

    fn spd(d: usize, seed: u64) -> DMatrix<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let a = DMatrix::from_fn(d, d, |_, _| rng.random_range(-1.0..1.0));
        &a * a.transpose() + DMatrix::identity(d, d) * 0.5
    }

    #[test]
    fn log_pdf_matches_closed_form_and_forms_agree() {
        let cov = spd(3, 1);
        let mean = DVector::from_vec(vec![1.0, -2.0, 0.5]);
        let g = Gaussian::new(mean.clone(), cov.clone()).unwrap();
        let h = Gaussian::from_precision(mean.clone(), cov.clone().try_inverse().unwrap()).unwrap();
        let x = DVector::from_vec(vec![0.3, 0.1, -1.0]);
        let diff = &x - &mean;
        let inv = cov.clone().try_inverse().unwrap();
        let expect = -0.5
            * (3.0 * (2.0 * PI).ln()
                + cov.determinant().ln()
                + (diff.transpose() * inv * &diff)[0]);
        assert_relative_eq!(g.log_pdf(&x), expect, epsilon = 1e-12);
        assert_relative_eq!(h.log_pdf(&x), expect, epsilon = 1e-11);
        assert_relative_eq!(h.cov(), &cov, epsilon = 1e-11);
        assert_relative_eq!(g.entropy(), h.entropy(), epsilon = 1e-11);
        assert_relative_eq!(
            g.entropy(),
            0.5 * (3.0 * (1.0 + (2.0 * PI).ln()) + cov.determinant().ln()),
            epsilon = 1e-12
        );
        assert!(g.log_pdf(&DVector::zeros(2)).is_nan());
        assert!(g.try_log_pdf(&DVector::zeros(2)).is_err());
    }

    #[test]
    fn samples_have_the_right_moments() {
        let cov = spd(2, 4);
        let mean = DVector::from_vec(vec![3.0, -1.0]);
        for g in [
            Gaussian::new(mean.clone(), cov.clone()).unwrap(),
            Gaussian::from_precision(mean.clone(), cov.clone().try_inverse().unwrap()).unwrap(),
        ] {
            let mut rng = ChaCha8Rng::seed_from_u64(11);
            let n = 40_000;
            let xs: Vec<_> = (0..n).map(|_| g.sample(&mut rng)).collect();
            let m = xs.iter().fold(DVector::zeros(2), |a, x| a + x) / n as f64;
            let c = xs.iter().fold(DMatrix::zeros(2, 2), |a, x| {
                a + (x - &m) * (x - &m).transpose()
            }) / n as f64;
            // Standard errors are ~ sqrt(var / n) < 0.02 here: 0.05 is > 2.5 s.e.
            assert_relative_eq!(m, mean, epsilon = 0.05);
            assert_relative_eq!(c, cov, epsilon = 0.08);
        }
    }

    #[test]
    fn bad_inputs_are_typed_errors() {
        let m = DVector::zeros(2);
        assert!(matches!(
            Gaussian::new(m.clone(), DMatrix::identity(3, 3)),
            Err(PolicyError::DimensionMismatch { .. })
        ));
        let mut nan = DMatrix::identity(2, 2);
        nan[(1, 0)] = f64::NAN;
        assert!(matches!(
            Gaussian::new(m.clone(), nan),
            Err(PolicyError::NonFinite { .. })
        ));
        let asym = DMatrix::from_row_slice(2, 2, &[1.0, 0.5, 0.0, 1.0]);
        assert!(matches!(
            Gaussian::new(m.clone(), asym),
            Err(PolicyError::InvalidParameter { .. })
        ));
        let indef = DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 2.0, 1.0]);
        assert!(matches!(
            Gaussian::from_precision(m.clone(), indef),
            Err(PolicyError::NotPositiveDefinite { .. })
        ));
        assert!(Gaussian::new(DVector::zeros(0), DMatrix::zeros(0, 0)).is_err());
        assert!(matches!(
            product_of_gaussians(&[]),
            Err(PolicyError::InvalidParameter { .. })
        ));
    }

    #[test]
    fn serde_round_trip_and_rejects_bad_json() {
        let g = Gaussian::new(DVector::from_vec(vec![1.0, 2.0]), spd(2, 9)).unwrap();
        let json = serde_json::to_string(&g).unwrap();
        let back: Gaussian = serde_json::from_str(&json).unwrap();
        assert_eq!(back.mean(), g.mean());
        assert_relative_eq!(back.cov(), g.cov(), epsilon = 1e-15);
        assert!(serde_json::from_str::<Gaussian>(r#"{"mean":[0,0],"cov":[[1,0],[0]]}"#).is_err());
        assert!(serde_json::from_str::<Gaussian>(r#"{"mean":[0],"cov":[[-1]]}"#).is_err());
    }

    #[test]
    fn is_send_and_sync() {
        fn check<T: Send + Sync>() {}
        check::<Gaussian>();
    }
}
