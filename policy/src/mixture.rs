//! Finite Gaussian mixtures `p(x) = sum_k w_k N(x | mu_k, Sigma_k)`: density, moment matching,
//! sampling and products of experts.
//!
//! **Moment matching** (paper Sec. IV; Bishop, PRML eqs. 9.x): the single Gaussian with the
//! mixture's first two moments,
//! `mu = sum_k w_k mu_k`, `Sigma = sum_k w_k (Sigma_k + (mu_k - mu)(mu_k - mu)^T)`.
//!
//! **Products** (paper Sec. IV, after Gales & Airey, "Product of Gaussians for speech
//! recognition", Comput. Speech Lang. 20(1), 2006): the product of two mixtures is, after
//! normalisation, the mixture of all `K1 * K2` pairwise products,
//!
//! `p(x) ∝ sum_{i,j} w_i w_j N(mu_i | mu_j, Sigma_i + Sigma_j) N(x | mu_ij, Lambda_ij^{-1})`,
//! `Lambda_ij = Lambda_i + Lambda_j`, `mu_ij = Lambda_ij^{-1} (Lambda_i mu_i + Lambda_j mu_j)`.
//!
//! The weight of a pair is evaluated in log space through one Cholesky factorisation of
//! `Lambda_ij` (the same one that gives `mu_ij`), using
//! `|Sigma_i + Sigma_j| = |Sigma_i| |Lambda_i + Lambda_j| |Sigma_j|` and
//! `(mu_i - mu_j)^T (Sigma_i + Sigma_j)^{-1} (mu_i - mu_j)
//!    = mu_i^T Lambda_i mu_i + mu_j^T Lambda_j mu_j - eta_ij^T Lambda_ij^{-1} eta_ij`,
//! `eta_ij = Lambda_i mu_i + Lambda_j mu_j`; the log weights are normalised by log-sum-exp.

use nalgebra::{DMatrix, DVector};
use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::error::{PolicyError, Result};
use crate::gaussian::{Gaussian, LN_2PI};

/// A finite mixture of Gaussians with normalised weights. Immutable; `Send + Sync`.
///
/// Serialises as `{ "weights": [..], "components": [Gaussian, ..] }` and is re-checked on
/// deserialisation.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(try_from = "MixtureRepr", into = "MixtureRepr")]
pub struct GaussianMixture {
    weights: Vec<f64>,
    log_weights: Vec<f64>,
    components: Vec<Gaussian>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct MixtureRepr {
    weights: Vec<f64>,
    components: Vec<Gaussian>,
}

impl TryFrom<MixtureRepr> for GaussianMixture {
    type Error = PolicyError;
    fn try_from(r: MixtureRepr) -> Result<Self> {
        GaussianMixture::new(r.weights, r.components)
    }
}

impl From<GaussianMixture> for MixtureRepr {
    fn from(m: GaussianMixture) -> Self {
        MixtureRepr {
            weights: m.weights,
            components: m.components,
        }
    }
}

/// Checks that there is at least one component, that all share a dimension and that the
/// number of weights matches.
fn check_components(n_weights: usize, components: &[Gaussian]) -> Result<()> {
    let first = components
        .first()
        .ok_or_else(|| PolicyError::InvalidParameter {
            name: "components",
            reason: "a mixture needs at least one component".into(),
        })?;
    if n_weights != components.len() {
        return Err(PolicyError::DimensionMismatch {
            context: "mixture: number of weights vs number of components".into(),
            expected: components.len(),
            got: n_weights,
        });
    }
    let d = first.dim();
    if let Some((k, g)) = components.iter().enumerate().find(|(_, g)| g.dim() != d) {
        return Err(PolicyError::DimensionMismatch {
            context: format!("mixture component {k} vs component 0"),
            expected: d,
            got: g.dim(),
        });
    }
    Ok(())
}

/// `log sum_k exp(a_k)`, stable; `-inf` if all entries are `-inf`.
pub(crate) fn log_sum_exp(a: &[f64]) -> f64 {
    let m = a.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if m == f64::NEG_INFINITY {
        return m;
    }
    m + a.iter().map(|v| (v - m).exp()).sum::<f64>().ln()
}

impl GaussianMixture {
    /// A mixture from non-negative weights (normalised here to sum to one) and components of
    /// one dimension. Errors: no components, a count mismatch, a negative, NaN or infinite
    /// weight, all weights zero, or components of different dimensions.
    pub fn new(weights: Vec<f64>, components: Vec<Gaussian>) -> Result<Self> {
        check_components(weights.len(), &components)?;
        if let Some((k, w)) = weights
            .iter()
            .enumerate()
            .find(|(_, w)| !w.is_finite() || **w < 0.0)
        {
            return Err(PolicyError::InvalidParameter {
                name: "weights",
                reason: format!("weight {k} is {w}; weights must be finite and non-negative"),
            });
        }
        let total: f64 = weights.iter().sum();
        if total <= 0.0 || !total.is_finite() {
            return Err(PolicyError::InvalidParameter {
                name: "weights",
                reason: format!("the weights sum to {total}; give at least one positive weight"),
            });
        }
        let weights: Vec<f64> = weights.iter().map(|w| w / total).collect();
        let log_weights = weights.iter().map(|w| w.ln()).collect();
        Ok(Self {
            weights,
            log_weights,
            components,
        })
    }

    /// A mixture from unnormalised log weights, normalised by log-sum-exp (so weights far below
    /// `exp(-745)` are fine). Entries may be `-inf` (zero weight), not NaN or `+inf`; at least
    /// one must be finite.
    pub fn from_log_weights(log_w: Vec<f64>, components: Vec<Gaussian>) -> Result<Self> {
        check_components(log_w.len(), &components)?;
        if let Some((k, w)) = log_w
            .iter()
            .enumerate()
            .find(|(_, w)| w.is_nan() || **w == f64::INFINITY)
        {
            return Err(PolicyError::InvalidParameter {
                name: "log_w",
                reason: format!("log weight {k} is {w}; log weights must be finite or -inf"),
            });
        }
        let max = log_w.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        if max == f64::NEG_INFINITY {
            return Err(PolicyError::InvalidParameter {
                name: "log_w",
                reason: "all log weights are -inf; give at least one finite log weight".into(),
            });
        }
        // One exponential per entry: w_k = exp(l_k - max) / sum_j exp(l_j - max).
        let mut weights: Vec<f64> = log_w.iter().map(|v| (v - max).exp()).collect();
        let total: f64 = weights.iter().sum();
        let lse = max + total.ln();
        weights.iter_mut().for_each(|w| *w /= total);
        let log_weights = log_w.iter().map(|v| v - lse).collect();
        Ok(Self {
            weights,
            log_weights,
            components,
        })
    }

    /// A one-component mixture.
    pub fn single(component: Gaussian) -> Self {
        Self {
            weights: vec![1.0],
            log_weights: vec![0.0],
            components: vec![component],
        }
    }

    /// The normalised weights `w_k`.
    pub fn weights(&self) -> &[f64] {
        &self.weights
    }

    /// `log w_k` (accurate even where `w_k` underflows to zero).
    pub fn log_weights(&self) -> &[f64] {
        &self.log_weights
    }

    /// The components `N(mu_k, Sigma_k)`.
    pub fn components(&self) -> &[Gaussian] {
        &self.components
    }

    /// The number of components `K`.
    pub fn len(&self) -> usize {
        self.components.len()
    }

    /// Always false: a mixture has at least one component.
    pub fn is_empty(&self) -> bool {
        self.components.is_empty()
    }

    /// The dimension `d`.
    pub fn dim(&self) -> usize {
        self.components[0].dim()
    }

    /// `log p(x) = log sum_k exp(log w_k + log N(x | mu_k, Sigma_k))`; NaN for a wrong-length
    /// `x` (see [`GaussianMixture::try_log_pdf`]).
    pub fn log_pdf(&self, x: &DVector<f64>) -> f64 {
        if x.len() != self.dim() {
            return f64::NAN;
        }
        let terms: Vec<f64> = self
            .log_weights
            .iter()
            .zip(&self.components)
            .map(|(lw, g)| lw + g.log_pdf(x))
            .collect();
        log_sum_exp(&terms)
    }

    /// [`GaussianMixture::log_pdf`] with typed errors for a wrong length or non-finite entries.
    pub fn try_log_pdf(&self, x: &DVector<f64>) -> Result<f64> {
        self.components[0].try_log_pdf(x)?;
        Ok(self.log_pdf(x))
    }

    /// The mixture's mean `sum_k w_k mu_k`.
    pub fn mean(&self) -> DVector<f64> {
        self.weights
            .iter()
            .zip(&self.components)
            .fold(DVector::zeros(self.dim()), |acc, (w, g)| {
                acc + g.mean() * *w
            })
    }

    /// The mixture's covariance `sum_k w_k (Sigma_k + (mu_k - mu)(mu_k - mu)^T)`.
    pub fn covariance(&self) -> DMatrix<f64> {
        let mu = self.mean();
        let d = self.dim();
        let mut cov = DMatrix::zeros(d, d);
        for (w, g) in self.weights.iter().zip(&self.components) {
            let diff = g.mean() - &mu;
            cov += g.cov() * *w;
            cov.ger(*w, &diff, &diff, 1.0);
        }
        cov
    }

    /// The moment-matched single Gaussian (see the module docs). The covariance is a positive
    /// combination of positive-definite matrices; should rounding make it fail the Cholesky
    /// factorisation (condition numbers near 1e16), a jitter of 1e-12 times its mean diagonal,
    /// increased tenfold until it factors, is added to the diagonal.
    pub fn moment_match(&self) -> Gaussian {
        let mean = self.mean();
        let cov = self.covariance();
        let d = self.dim();
        let mut jitter = 1e-12 * cov.trace().abs().max(f64::MIN_POSITIVE) / d as f64;
        let mut attempt = cov.clone();
        loop {
            match Gaussian::new(mean.clone(), attempt) {
                Ok(g) => return g,
                Err(_) if jitter.is_finite() => {
                    attempt = &cov + DMatrix::identity(d, d) * jitter;
                    jitter *= 10.0;
                }
                // Unreachable for a mixture of valid components: the components' own
                // covariance is then returned rather than panicking.
                Err(_) => return self.components[0].clone(),
            }
        }
    }

    /// Index of the component that a uniform `u` in `[0, 1)` falls into.
    fn component_at(&self, u: f64) -> usize {
        let mut acc = 0.0;
        for (k, w) in self.weights.iter().enumerate() {
            acc += w;
            if u < acc {
                return k;
            }
        }
        self.weights.iter().rposition(|&w| w > 0.0).unwrap_or(0)
    }

    /// One sample: a component `k ~ Cat(w)`, then `x ~ N(mu_k, Sigma_k)`.
    pub fn sample<R: Rng + ?Sized>(&self, rng: &mut R) -> DVector<f64> {
        let k = self.component_at(rng.random::<f64>());
        self.components[k].sample(rng)
    }

    /// The product with one Gaussian expert: `K` components with weights
    /// `w_k N(mu_k | mu, Sigma_k + Sigma)` (see the module docs), normalised.
    pub fn product_with_gaussian(&self, g: &Gaussian) -> Result<GaussianMixture> {
        mixture_product(self, std::slice::from_ref(g), &[0.0])
    }

    /// The product with another mixture: `K1 * K2` components, component `i * K2 + j` being the
    /// product of `self`'s component `i` and `other`'s component `j` (see the module docs).
    pub fn product(&self, other: &GaussianMixture) -> Result<GaussianMixture> {
        mixture_product(self, &other.components, &other.log_weights)
    }
}

/// Per-component quantities for the product kernel, row-major, `d x d` precision blocks.
struct Prepared {
    /// `Lambda_k`, `K * d * d`, row-major.
    precision: Vec<f64>,
    /// `eta_k = Lambda_k mu_k`, `K * d`.
    eta: Vec<f64>,
    /// `log w_k - 1/2 (log|Sigma_k| + mu_k^T Lambda_k mu_k)`.
    offset: Vec<f64>,
}

fn prepare(components: &[Gaussian], log_weights: &[f64]) -> Prepared {
    let d = components[0].dim();
    let k = components.len();
    let mut p = Prepared {
        precision: Vec::with_capacity(k * d * d),
        eta: Vec::with_capacity(k * d),
        offset: Vec::with_capacity(k),
    };
    for (g, lw) in components.iter().zip(log_weights) {
        let lam = g.precision_ref();
        let mu = g.mean();
        let mut quad = 0.0;
        for r in 0..d {
            let mut e = 0.0;
            for c in 0..d {
                let v = lam[(r, c)];
                p.precision.push(v);
                e += v * mu[c];
            }
            p.eta.push(e);
            quad += e * mu[r];
        }
        p.offset.push(lw - 0.5 * (g.log_det_cov() + quad));
    }
    p
}

/// The pairwise product kernel on row-major buffers. `a` receives `Lambda_i + Lambda_j` and is
/// overwritten by its lower Cholesky factor (its strict upper triangle must be zero and is
/// left untouched); `w` receives `L^{-1} eta` and then `mu_ij`; `inv`
/// receives `1 / L_rr`.
/// Returns `(log|Lambda_ij|, eta^T Lambda_ij^{-1} eta)`, or `None` if `Lambda_ij` is not
/// numerically positive definite. `#[inline(always)]` so that a call with a constant `d`
/// compiles to fully unrolled loops.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn pair_kernel(
    d: usize,
    lam_i: &[f64],
    lam_j: &[f64],
    eta_i: &[f64],
    eta_j: &[f64],
    a: &mut [f64],
    w: &mut [f64],
    inv: &mut [f64],
) -> Option<(f64, f64)> {
    let (lam_i, lam_j, eta_i, eta_j) = (&lam_i[..d * d], &lam_j[..d * d], &eta_i[..d], &eta_j[..d]);
    let (a, w, inv) = (&mut a[..d * d], &mut w[..d], &mut inv[..d]);
    // Cholesky-Crout on the lower triangle of Lambda_i + Lambda_j; `inv` holds 1 / L_cc.
    let mut det = 1.0;
    for r in 0..d {
        for c in 0..r {
            let mut s = lam_i[r * d + c] + lam_j[r * d + c];
            for k in 0..c {
                s -= a[r * d + k] * a[c * d + k];
            }
            a[r * d + c] = s * inv[c];
        }
        let mut s = lam_i[r * d + r] + lam_j[r * d + r];
        for k in 0..r {
            s -= a[r * d + k] * a[r * d + k];
        }
        // Also rejects NaN: `s > 0` is false for it.
        if !s.is_finite() || s.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
            return None;
        }
        let l = s.sqrt();
        a[r * d + r] = l;
        inv[r] = 1.0 / l;
        det *= s;
    }
    // |Lambda| = prod L_rr^2; one logarithm unless the product leaves the normal range.
    let log_det = if det.is_normal() {
        det.ln()
    } else {
        (0..d).map(|r| 2.0 * a[r * d + r].ln()).sum()
    };
    // Forward solve L y = eta.
    let mut quad = 0.0;
    for r in 0..d {
        let mut s = eta_i[r] + eta_j[r];
        for k in 0..r {
            s -= a[r * d + k] * w[k];
        }
        let y = s * inv[r];
        w[r] = y;
        quad += y * y;
    }
    // Backward solve L^T mu = y.
    for r in (0..d).rev() {
        let mut s = w[r];
        for k in r + 1..d {
            s -= a[k * d + r] * w[k];
        }
        w[r] = s * inv[r];
    }
    Some((log_det, quad))
}

/// Runs the kernel for all pairs; `d` is a parameter so that calls with a literal dimension get
/// specialised copies of the inlined kernel.
#[inline(always)]
fn all_pairs(
    d: usize,
    left: &Prepared,
    right: &Prepared,
    log_w: &mut Vec<f64>,
    comps: &mut Vec<Gaussian>,
) -> Result<()> {
    let (k1, k2) = (left.offset.len(), right.offset.len());
    let mut a = vec![0.0; d * d];
    let mut w = vec![0.0; d];
    let mut inv = vec![0.0; d];
    let norm = -0.5 * d as f64 * LN_2PI;
    for i in 0..k1 {
        let (lam_i, eta_i) = (&left.precision[i * d * d..], &left.eta[i * d..]);
        for j in 0..k2 {
            let (lam_j, eta_j) = (&right.precision[j * d * d..], &right.eta[j * d..]);
            let (log_det_lam, quad) = pair_kernel(
                d, lam_i, lam_j, eta_i, eta_j, &mut a, &mut w, &mut inv,
            )
            .ok_or_else(|| PolicyError::NotPositiveDefinite {
                context: format!(
                    "sum of precisions of components {i} and {j} in a mixture product"
                ),
                advice: "the components' covariances are too ill-conditioned; \
                                 regularise them"
                    .into(),
            })?;
            log_w.push(norm + left.offset[i] + right.offset[j] - 0.5 * log_det_lam + 0.5 * quad);
            let lp = DMatrix::from_fn(d, d, |r, c| a[r * d + c]);
            comps.push(Gaussian::from_precision_cholesky_log_det(
                DVector::from_column_slice(&w),
                lp,
                -log_det_lam,
            ));
        }
    }
    Ok(())
}

/// The normalised product of `left` with the mixture (`right`, `right_log_w`).
fn mixture_product(
    left: &GaussianMixture,
    right: &[Gaussian],
    right_log_w: &[f64],
) -> Result<GaussianMixture> {
    let d = left.dim();
    if right[0].dim() != d {
        return Err(PolicyError::DimensionMismatch {
            context: "product of a mixture with another expert".into(),
            expected: d,
            got: right[0].dim(),
        });
    }
    let lp = prepare(&left.components, &left.log_weights);
    let rp = prepare(right, right_log_w);
    let n = left.len() * right.len();
    let mut log_w = Vec::with_capacity(n);
    let mut comps = Vec::with_capacity(n);
    match d {
        2 => all_pairs(2, &lp, &rp, &mut log_w, &mut comps)?,
        3 => all_pairs(3, &lp, &rp, &mut log_w, &mut comps)?,
        4 => all_pairs(4, &lp, &rp, &mut log_w, &mut comps)?,
        6 => all_pairs(6, &lp, &rp, &mut log_w, &mut comps)?,
        7 => all_pairs(7, &lp, &rp, &mut log_w, &mut comps)?,
        _ => all_pairs(d, &lp, &rp, &mut log_w, &mut comps)?,
    }
    if let Some(c) = comps
        .iter()
        .position(|g| g.mean().iter().any(|v| !v.is_finite()))
    {
        return Err(PolicyError::NonFinite {
            context: format!("mean of product component {c}"),
        });
    }
    GaussianMixture::from_log_weights(log_w, comps)
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    fn g(mean: &[f64], var: f64) -> Gaussian {
        Gaussian::new(
            DVector::from_column_slice(mean),
            DMatrix::identity(mean.len(), mean.len()) * var,
        )
        .unwrap()
    }

    #[test]
    fn construction_normalises_and_rejects_bad_weights() {
        let m = GaussianMixture::new(vec![1.0, 3.0], vec![g(&[0.0], 1.0), g(&[1.0], 1.0)]).unwrap();
        assert_relative_eq!(m.weights()[1], 0.75);
        let l = GaussianMixture::from_log_weights(
            vec![-1000.0, -1000.0 + 3f64.ln()],
            vec![g(&[0.0], 1.0), g(&[1.0], 1.0)],
        )
        .unwrap();
        assert_relative_eq!(l.weights()[1], 0.75, epsilon = 1e-12);
        let two = || vec![g(&[0.0], 1.0), g(&[1.0], 1.0)];
        assert!(GaussianMixture::new(vec![-1.0, 2.0], two()).is_err());
        assert!(GaussianMixture::new(vec![f64::NAN, 2.0], two()).is_err());
        assert!(GaussianMixture::new(vec![0.0, 0.0], two()).is_err());
        assert!(GaussianMixture::new(vec![1.0], two()).is_err());
        assert!(GaussianMixture::new(vec![], vec![]).is_err());
        assert!(GaussianMixture::from_log_weights(vec![f64::NEG_INFINITY; 2], two()).is_err());
        assert!(GaussianMixture::from_log_weights(vec![f64::NAN, 0.0], two()).is_err());
        assert!(matches!(
            GaussianMixture::new(vec![1.0, 1.0], vec![g(&[0.0], 1.0), g(&[0.0, 1.0], 1.0)]),
            Err(PolicyError::DimensionMismatch { .. })
        ));
    }

    #[test]
    fn log_pdf_is_the_weighted_sum() {
        let m = GaussianMixture::new(vec![0.3, 0.7], vec![g(&[0.0], 1.0), g(&[2.0], 0.5)]).unwrap();
        let x = DVector::from_vec(vec![0.7]);
        let expect = (0.3 * m.components()[0].log_pdf(&x).exp()
            + 0.7 * m.components()[1].log_pdf(&x).exp())
        .ln();
        assert_relative_eq!(m.log_pdf(&x), expect, epsilon = 1e-13);
        // Far away: finite in log space even though both densities underflow.
        assert!(m.log_pdf(&DVector::from_vec(vec![1e5])).is_finite());
        assert!(m.log_pdf(&DVector::zeros(2)).is_nan());
        assert!(m.try_log_pdf(&DVector::zeros(2)).is_err());
    }
}
