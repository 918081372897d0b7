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

use std::sync::Arc;

use nalgebra::{DMatrix, DVector};
use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::error::{PolicyError, Result};
use crate::gaussian::{Gaussian, LN_2PI, precision_fixed, shared_len};
use crate::numerics::log_sum_exp;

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

/// Per-component quantities for the product kernel, column-major `d x d` precision blocks.
struct Prepared {
    /// `Lambda_k`, `K * d * d`, column-major (entry `(r, c)` at `c * d + r`).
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
        let lam = match g.precision_if_cached() {
            Some(lam) => lam,
            None => match d {
                1 => g.cache_precision(precision_fixed::<1>(g)),
                2 => g.cache_precision(precision_fixed::<2>(g)),
                3 => g.cache_precision(precision_fixed::<3>(g)),
                4 => g.cache_precision(precision_fixed::<4>(g)),
                5 => g.cache_precision(precision_fixed::<5>(g)),
                6 => g.cache_precision(precision_fixed::<6>(g)),
                7 => g.cache_precision(precision_fixed::<7>(g)),
                8 => g.cache_precision(precision_fixed::<8>(g)),
                _ => g.precision_ref(),
            },
        };
        let (lam, mu) = (lam.as_slice(), g.mean_slice());
        p.precision.extend_from_slice(lam);
        // eta = Lambda mu, column by column (each entry summed over c = 0..d in order).
        let e0 = p.eta.len();
        p.eta.resize(e0 + d, 0.0);
        let eta = &mut p.eta[e0..];
        for (col, m) in lam.chunks_exact(d).zip(mu) {
            for (e, v) in eta.iter_mut().zip(col) {
                *e += v * m;
            }
        }
        let quad: f64 = eta.iter().zip(mu).map(|(e, m)| e * m).sum();
        p.offset.push(lw - 0.5 * (g.log_det_cov() + quad));
    }
    p
}

/// Largest dimension served by the fixed-size kernel ([`batch_kernel`]); larger ones use the
/// run-time-sized [`pair_kernel`].
const MAX_FIXED_DIM: usize = 8;

/// Pairs processed together by [`batch_kernel`]: independent factorisations interleaved so
/// that the latency of the square roots, divisions and dependent updates of one overlaps the
/// others (and pairs of lanes share SIMD instructions).
const LANES: usize = 4;

/// The output of the pair loop: everything the product mixture's components are built from,
/// appended pair after pair (output order `i * K2 + j`) to buffers allocated once at their
/// final size (no output-sized zero fill).
struct PairsOut {
    /// Unnormalised log weight of each pair.
    log_w: Vec<f64>,
    /// `log |Lambda_ij|` of each pair.
    log_det_lam: Vec<f64>,
    /// Per pair, [`shared_len`]`(d)` entries: `mu_ij`, then the lower Cholesky factor of
    /// `Lambda_ij` packed by rows (entry `(r, c)`, `c <= r`, at `r (r + 1) / 2 + c`). The
    /// layout a [`Gaussian`] reads from a shared buffer ([`Gaussian::from_shared`]).
    data: Vec<f64>,
}

impl PairsOut {
    fn with_capacity(n: usize, d: usize) -> Self {
        Self {
            log_w: Vec::with_capacity(n),
            log_det_lam: Vec::with_capacity(n),
            data: Vec::with_capacity(n * shared_len(d)),
        }
    }
}

fn not_pd(i: usize, j: usize) -> PolicyError {
    PolicyError::NotPositiveDefinite {
        context: format!("sum of precisions of components {i} and {j} in a mixture product"),
        advice: "the components' covariances are too ill-conditioned; regularise them".into(),
    }
}

/// The pairwise product kernel. `lam_*` are column-major (as in [`Prepared`]; only their lower
/// triangles are read); `a` (row-major) receives `Lambda_i + Lambda_j` and is
/// overwritten by its lower Cholesky factor (its strict upper triangle is left untouched); `w`
/// receives `L^{-1} eta` and then `mu_ij`; `inv` receives `1 / L_rr`.
/// Returns `(log|Lambda_ij|, eta^T Lambda_ij^{-1} eta)`, or `None` if `Lambda_ij` is not
/// numerically positive definite. [`batch_kernel`] performs the same operations in the same
/// order (so the two agree to the last bit).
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
            let mut s = lam_i[c * d + r] + lam_j[c * d + r];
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

/// Run-time-sized loop over all pairs (any `d`).
fn all_pairs_dyn(d: usize, left: &Prepared, right: &Prepared, out: &mut PairsOut) -> Result<()> {
    let (k1, k2) = (left.offset.len(), right.offset.len());
    let mut a = vec![0.0; d * d];
    let mut w = vec![0.0; d];
    let mut inv = vec![0.0; d];
    let norm = -0.5 * d as f64 * LN_2PI;
    for i in 0..k1 {
        let (lam_i, eta_i) = (&left.precision[i * d * d..], &left.eta[i * d..]);
        for j in 0..k2 {
            let (lam_j, eta_j) = (&right.precision[j * d * d..], &right.eta[j * d..]);
            let (log_det_lam, quad) =
                pair_kernel(d, lam_i, lam_j, eta_i, eta_j, &mut a, &mut w, &mut inv)
                    .ok_or_else(|| not_pd(i, j))?;
            out.log_w
                .push(norm + left.offset[i] + right.offset[j] - 0.5 * log_det_lam + 0.5 * quad);
            out.log_det_lam.push(log_det_lam);
            out.data.extend_from_slice(&w);
            // `a` is row-major: row `r`'s lower part is `a[r * d..=r * d + r]`.
            for r in 0..d {
                out.data.extend_from_slice(&a[r * d..=r * d + r]);
            }
        }
    }
    Ok(())
}

/// [`pair_kernel`] for `LANES` pairs at once with a compile-time dimension `D`: lane `l` takes
/// `Lambda_a[l] + Lambda_b[l]` (column-major: `lam[c][r]` is entry `(r, c)`) and
/// `eta_a[l] + eta_b[l]`. Fills `fac[r][c][l]` (`c <= r`) with
/// the lower Cholesky factor and `mu[r][l]` with the mean; returns per lane
/// `(log|Lambda|, eta^T Lambda^{-1} eta, positive definite)`. Same operations, same order as
/// [`pair_kernel`] (which stops at the first pivot that is not finite and positive; here such
/// a lane runs to the end and yields NaNs or infinities in its own lane only).
#[inline(always)]
#[allow(clippy::needless_range_loop, clippy::type_complexity)]
fn batch_kernel<const D: usize>(
    lam_a: [&[[f64; D]; D]; LANES],
    lam_b: [&[[f64; D]; D]; LANES],
    eta_a: [&[f64; D]; LANES],
    eta_b: [&[f64; D]; LANES],
    fac: &mut [[[f64; LANES]; D]; D],
    mu: &mut [[f64; LANES]; D],
) -> ([f64; LANES], [f64; LANES], [bool; LANES]) {
    let mut inv = [[0.0; LANES]; D];
    let mut det = [1.0; LANES];
    for r in 0..D {
        for c in 0..r {
            let mut s = [0.0; LANES];
            for l in 0..LANES {
                s[l] = lam_a[l][c][r] + lam_b[l][c][r];
            }
            for k in 0..c {
                for l in 0..LANES {
                    s[l] -= fac[r][k][l] * fac[c][k][l];
                }
            }
            for l in 0..LANES {
                fac[r][c][l] = s[l] * inv[c][l];
            }
        }
        let mut s = [0.0; LANES];
        for l in 0..LANES {
            s[l] = lam_a[l][r][r] + lam_b[l][r][r];
        }
        for k in 0..r {
            for l in 0..LANES {
                s[l] -= fac[r][k][l] * fac[r][k][l];
            }
        }
        for l in 0..LANES {
            let v = s[l].sqrt();
            fac[r][r][l] = v;
            inv[r][l] = 1.0 / v;
            det[l] *= s[l];
        }
    }
    let mut log_det = [0.0; LANES];
    for l in 0..LANES {
        log_det[l] = if det[l].is_normal() {
            det[l].ln()
        } else {
            (0..D).map(|r| 2.0 * fac[r][r][l].ln()).sum()
        };
    }
    // Positive definite (every pivot `s` finite and positive) iff `log|Lambda|` is finite:
    // - if so, `det` is positive and either normal (finite `ln`) or not, and then every
    //   `2 ln L_rr` is finite;
    // - a zero, infinite or NaN pivot makes `det` not normal and its `ln L_rr` non-finite;
    // - a negative pivot makes `L_rr` NaN, hence every later pivot and `det` NaN, except in
    //   the last row, where `det < 0` has a NaN `ln` (and a non-normal `det` a NaN `ln L_rr`).
    let ok = log_det.map(f64::is_finite);
    let mut quad = [0.0; LANES];
    for r in 0..D {
        let mut s = [0.0; LANES];
        for l in 0..LANES {
            s[l] = eta_a[l][r] + eta_b[l][r];
        }
        for k in 0..r {
            for l in 0..LANES {
                s[l] -= fac[r][k][l] * mu[k][l];
            }
        }
        for l in 0..LANES {
            let y = s[l] * inv[r][l];
            mu[r][l] = y;
            quad[l] += y * y;
        }
    }
    for r in (0..D).rev() {
        let mut s = mu[r];
        for k in r + 1..D {
            for l in 0..LANES {
                s[l] -= fac[k][r][l] * mu[k][l];
            }
        }
        for l in 0..LANES {
            mu[r][l] = s[l] * inv[r][l];
        }
    }
    (log_det, quad, ok)
}

/// Per-input-component blocks of a [`Prepared`] as fixed-size arrays.
type Blocks<'a, const D: usize> = Vec<(&'a [[f64; D]; D], &'a [f64; D])>;

fn blocks<const D: usize>(p: &Prepared) -> Blocks<'_, D> {
    let lam: &[[f64; D]] = p.precision.as_chunks::<D>().0;
    let eta: &[[f64; D]] = p.eta.as_chunks::<D>().0;
    lam.chunks_exact(D)
        .zip(eta)
        .map(|(l, e)| (l.try_into().expect("D rows"), e))
        .collect()
}

/// Fixed-size loop over all pairs (output order `i * K2 + j`), `LANES` consecutive pairs at a
/// time, the last batch padded by repeating the last pair.
#[allow(clippy::needless_range_loop)]
fn all_pairs_fixed<const D: usize>(
    left: &Prepared,
    right: &Prepared,
    out: &mut PairsOut,
) -> Result<()> {
    let k2 = right.offset.len();
    let n = left.offset.len() * k2;
    let (lb, rb) = (blocks::<D>(left), blocks::<D>(right));
    let norm = -0.5 * D as f64 * LN_2PI;
    let mut fac = [[[0.0; LANES]; D]; D];
    let mut mu = [[0.0; LANES]; D];
    // Splitting the pairs over two threads (`rayon::join`) was measured slower here (2 loaded
    // cores; building the output components stays serial): one thread.
    // (i, j) of the next pair.
    let (mut i, mut j) = (0, 0);
    let mut start = 0;
    while start < n {
        let mut ij = [(0, 0); LANES];
        for slot in ij.iter_mut() {
            *slot = (i, j);
            if i * k2 + j + 1 < n {
                j += 1;
                if j == k2 {
                    (i, j) = (i + 1, 0);
                }
            }
        }
        let a: [_; LANES] = std::array::from_fn(|l| lb[ij[l].0]);
        let b: [_; LANES] = std::array::from_fn(|l| rb[ij[l].1]);
        let (log_det, quad, ok) = batch_kernel::<D>(
            a.map(|x| x.0),
            b.map(|x| x.0),
            a.map(|x| x.1),
            b.map(|x| x.1),
            &mut fac,
            &mut mu,
        );
        let live = LANES.min(n - start);
        if let Some(l) = ok[..live].iter().position(|&o| !o) {
            return Err(not_pd(ij[l].0, ij[l].1));
        }
        for l in 0..live {
            let (i, j) = ij[l];
            out.log_w
                .push(norm + left.offset[i] + right.offset[j] - 0.5 * log_det[l] + 0.5 * quad[l]);
            out.log_det_lam.push(log_det[l]);
        }
        // Per live lane: the mean, then the factor packed by rows (the batch's few cache lines
        // are zero-filled by `resize`, then overwritten).
        let len = shared_len(D);
        let base = out.data.len();
        out.data.resize(base + live * len, 0.0);
        for (l, dst) in out.data[base..].chunks_exact_mut(len).enumerate() {
            let (m, f) = dst.split_at_mut(D);
            for r in 0..D {
                m[r] = mu[r][l];
                let row = &mut f[r * (r + 1) / 2..][..=r];
                for c in 0..=r {
                    row[c] = fac[r][c][l];
                }
            }
        }
        start += LANES;
    }
    Ok(())
}

/// The pair loop, on the fixed-size kernel for `d <= MAX_FIXED_DIM` unless `generic`.
fn all_pairs(left: &Prepared, right: &Prepared, d: usize, generic: bool) -> Result<PairsOut> {
    let mut out = PairsOut::with_capacity(left.offset.len() * right.offset.len(), d);
    if generic || d > MAX_FIXED_DIM {
        all_pairs_dyn(d, left, right, &mut out)?;
        return Ok(out);
    }
    match d {
        1 => all_pairs_fixed::<1>(left, right, &mut out)?,
        2 => all_pairs_fixed::<2>(left, right, &mut out)?,
        3 => all_pairs_fixed::<3>(left, right, &mut out)?,
        4 => all_pairs_fixed::<4>(left, right, &mut out)?,
        5 => all_pairs_fixed::<5>(left, right, &mut out)?,
        6 => all_pairs_fixed::<6>(left, right, &mut out)?,
        7 => all_pairs_fixed::<7>(left, right, &mut out)?,
        _ => all_pairs_fixed::<8>(left, right, &mut out)?,
    }
    Ok(out)
}

/// The normalised product of `left` with the mixture (`right`, `right_log_w`).
fn mixture_product(
    left: &GaussianMixture,
    right: &[Gaussian],
    right_log_w: &[f64],
) -> Result<GaussianMixture> {
    mixture_product_impl(left, right, right_log_w, false)
}

/// [`mixture_product`], on the run-time-sized kernel only if `generic`.
fn mixture_product_impl(
    left: &GaussianMixture,
    right: &[Gaussian],
    right_log_w: &[f64],
    generic: bool,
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
    let out = all_pairs(&lp, &rp, d, generic)?;
    let len = shared_len(d);
    if let Some(p) = out
        .data
        .chunks_exact(len)
        .position(|c| c[..d].iter().any(|v| !v.is_finite()))
    {
        return Err(PolicyError::NonFinite {
            context: format!("mean of product component {p}"),
        });
    }
    let data = Arc::new(out.data);
    let comps = out
        .log_det_lam
        .iter()
        .enumerate()
        .map(|(p, ld)| Gaussian::from_shared(Arc::clone(&data), p * len, d, -ld))
        .collect();
    GaussianMixture::from_log_weights(out.log_w, comps)
}

#[cfg(test)]
mod tests;
