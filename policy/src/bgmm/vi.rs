//! Mean-field variational inference for the Bayesian GMM (Bishop 2006, Sec. 10.2), written to
//! reproduce scikit-learn's `BayesianGaussianMixture` (full covariances) step for step.
//!
//! E-step (Bishop eqs. 10.46, 10.64-10.66): with `L_k L_kᵀ = T_k`,
//!
//! ```text
//! ln ρ_nk = E[ln π_k] - d/2 ln 2π - 1/2 ln|T_k| + 1/2 (d ln 2 + Σ_i ψ((ν_k - i)/2) - d/κ_k)
//!           - ν_k/2 |L_k⁻¹ (x_n - m_k)|²,           r_nk = ρ_nk / Σ_j ρ_nj
//! ```
//!
//! with `E[ln π_k] = ψ(α_k) - ψ(Σ α)` (Dirichlet distribution) or
//! `ψ(a_k) - ψ(a_k + b_k) + Σ_{j<k} (ψ(b_j) - ψ(a_j + b_j))` (stick breaking).
//!
//! M-step: soft counts `N_k = Σ_n r_nk (+ 10 ε)`, means `x̄_k`, scatters `S_k` (+ `reg_covar I`),
//! then `α_k = α0 + N_k` or `a_k = 1 + N_k, b_k = α0 + Σ_{j>k} N_j`, `κ_k = κ0 + N_k`,
//! `ν_k = ν0 + N_k`, `m_k = (κ0 μ0 + N_k x̄_k)/κ_k`,
//! `T_k = T0 + N_k S_k + κ0 N_k/κ_k (x̄_k - μ0)(x̄_k - μ0)ᵀ`.
//!
//! Lower bound (scikit-learn's form, up to constants):
//! `-Σ r ln r - Σ_k ln B_W(ν_k, T_k) - ln C(weights) - d/2 Σ_k ln κ_k`.
//!
//! **Speed.** The data are centred once and split into row chunks of 1024 rows that are
//! processed in parallel; the per-chunk sums are combined in chunk order, so a fit does not
//! depend on the number of threads (bitwise). For `d <= 16` each point also gets its quadratic
//! features `q = [x_i x_j (i <= j), x_i, 1]`, so that the E-step's Mahalanobis terms of all components
//! are one matrix product `Q W` and the M-step's sufficient statistics one product `Rᵀ Q`
//! (BLAS-like kernels with runtime AVX/FMA dispatch). Both forms cancel digits when a
//! component is far from the data centre relative to its width; a bound on that error is
//! checked per component and, where it exceeds 1e-7 (log-probabilities, worst case) or 1e-6 (relative,
//! scatter diagonal), that component falls back to the exact centred two-pass computation.

use nalgebra::{DMatrix, DVector};
use rayon::prelude::*;

use super::WeightPrior;
use crate::error::{PolicyError, Result};
use crate::numerics::{cholesky_lower, digamma, ln_beta, ln_gamma, log_det_from_chol};

/// Relative log-responsibility below which a responsibility is set to 0 (e^-50 ≈ 2e-22).
const LOG_RESP_FLOOR: f64 = -50.0;
/// Largest dimension for which the quadratic-feature products are used.
const MAX_FEATURE_DIM: usize = 16;
/// Rows per chunk (the last chunk takes the remainder). Fixed, not derived from the number of
/// threads: the chunks, hence every sum, depend on the data only (see [`Data`]).
const CHUNK_ROWS: usize = 1024;
/// Largest accepted bound on the absolute error of a log-probability from `Q W`.
const MAX_LOGPROB_ERR: f64 = 1e-7;
/// Smallest accepted `S_ii / E[x_i²]` for the one-pass scatter.
const MIN_SCATTER_RATIO: f64 = 1e-6;
/// Below this soft count a component's scatter enters `T_k = T0 + N_k S_k + ..` with a weight
/// so small that the one-pass form is kept (an almost empty component needs no exact pass).
const MIN_EXACT_MASS: f64 = 1e-6;

/// The normal-Wishart and weight prior, resolved against the data.
#[derive(Debug, Clone)]
pub(crate) struct Prior {
    pub weight_prior: WeightPrior,
    pub alpha0: f64,
    pub kappa0: f64,
    pub nu0: f64,
    pub mean: DVector<f64>,
    pub t0: DMatrix<f64>,
    pub reg_covar: f64,
    /// Observations each data point counts for (the tempered likelihood's power, in (0, 1]).
    pub sample_weight: f64,
}

/// Variational posterior parameters.
#[derive(Debug, Clone)]
pub(crate) struct Posterior {
    pub conc_a: Vec<f64>,
    pub conc_b: Vec<f64>,
    pub kappa: Vec<f64>,
    pub nu: Vec<f64>,
    pub means: Vec<DVector<f64>>,
    pub t: Vec<DMatrix<f64>>,
    pub chol: Vec<DMatrix<f64>>,
}

/// The data, centred and split into row chunks, with their quadratic features.
///
/// Determinism: the chunks are [`CHUNK_ROWS`] consecutive rows in row order, whatever the
/// number of threads; each chunk is reduced on its own (one thread, fixed order) and the
/// per-chunk results are combined in chunk order on one thread (collected into a `Vec` first,
/// never by rayon's `reduce`, whose tree follows the work splitting). A fit is therefore
/// bitwise the same for any rayon pool (the tests fit in pools of 1 to 4 threads).
#[derive(Debug)]
pub(crate) struct Data {
    d: usize,
    shift: DVector<f64>,
    /// Centred points, one `nb x d` matrix per chunk.
    xs: Vec<DMatrix<f64>>,
    /// Features `[x_i x_j (i <= j), x_i, 1]`, one `nb x F` matrix per chunk (empty if
    /// `d > MAX_FEATURE_DIM`).
    qs: Vec<DMatrix<f64>>,
    /// The transposes of `qs` (`F x nb`).
    qts: Vec<DMatrix<f64>>,
    /// `max_n |x_n - shift|`.
    radius: f64,
}

impl Data {
    pub fn new(x: &DMatrix<f64>) -> Self {
        let (n, d) = x.shape();
        let shift = DVector::from_fn(d, |j, _| x.column(j).mean());
        let mut xs = Vec::with_capacity(n.div_ceil(CHUNK_ROWS));
        let mut a = 0;
        while a < n {
            let nb = CHUNK_ROWS.min(n - a);
            xs.push(DMatrix::from_fn(nb, d, |i, j| x[(a + i, j)] - shift[j]));
            a += nb;
        }
        let radius = xs
            .iter()
            .flat_map(|c| c.row_iter().map(|r| r.norm()).collect::<Vec<_>>())
            .fold(0.0, f64::max);
        let qs = if d <= MAX_FEATURE_DIM {
            xs.par_iter()
                .map(|c| {
                    let nb = c.nrows();
                    let f = n_features(d);
                    let mut q = DMatrix::zeros(nb, f);
                    let mut p = 0;
                    for i in 0..d {
                        for j in i..d {
                            for r in 0..nb {
                                q[(r, p)] = c[(r, i)] * c[(r, j)];
                            }
                            p += 1;
                        }
                    }
                    for i in 0..d {
                        q.column_mut(p + i).copy_from(&c.column(i));
                    }
                    q.column_mut(f - 1).fill(1.0);
                    q
                })
                .collect()
        } else {
            Vec::new()
        };
        let qts = qs.iter().map(|q| q.transpose()).collect();
        Self {
            d,
            shift,
            xs,
            qs,
            qts,
            radius,
        }
    }

    /// Splits an `N x K` matrix into the (transposed) chunks of this data.
    pub fn split(&self, r: &DMatrix<f64>) -> Resp {
        let mut chunks = Vec::with_capacity(self.xs.len());
        let mut a = 0;
        for c in &self.xs {
            chunks.push(r.rows(a, c.nrows()).transpose());
            a += c.nrows();
        }
        Resp {
            k: r.ncols(),
            chunks,
        }
    }
}

fn n_features(d: usize) -> usize {
    d * (d + 1) / 2 + d + 1
}

/// Responsibilities, one `K x nb` matrix per chunk of [`Data`] (a point's K values are
/// contiguous).
#[derive(Debug, Clone)]
pub(crate) struct Resp {
    pub k: usize,
    pub chunks: Vec<DMatrix<f64>>,
}

/// 4-accumulator dot product (vectorises without fast-math).
#[inline]
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0f64; 4];
    let ca = a.chunks_exact(4);
    let cb = b.chunks_exact(4);
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for l in 0..4 {
            acc[l] += x[l] * y[l];
        }
    }
    let mut s = (acc[0] + acc[1]) + (acc[2] + acc[3]);
    for (x, y) in ra.iter().zip(rb) {
        s += x * y;
    }
    s
}

/// Exact centred two-pass soft count, mean (centred coordinates) and scatter of component `k`.
fn exact_stats(
    data: &Data,
    resp: &Resp,
    k: usize,
    reg_covar: f64,
) -> (f64, DVector<f64>, DMatrix<f64>) {
    let d = data.d;
    let mut nk = 0.0;
    let mut sx = vec![0.0; d];
    for (x, r) in data.xs.iter().zip(&resp.chunks) {
        let rk: Vec<f64> = r.row(k).iter().copied().collect();
        nk += rk.iter().sum::<f64>();
        for (j, s) in sx.iter_mut().enumerate() {
            *s += dot(&rk, x.column(j).as_slice());
        }
    }
    let nk = nk + 10.0 * f64::EPSILON;
    let mean: Vec<f64> = sx.iter().map(|s| s / nk).collect();
    let mut s = DMatrix::<f64>::zeros(d, d);
    for (x, r) in data.xs.iter().zip(&resp.chunks) {
        let nb = x.nrows();
        let rk: Vec<f64> = r.row(k).iter().copied().collect();
        let mut cen = vec![0.0; d * nb];
        let mut wcen = vec![0.0; d * nb];
        for j in 0..d {
            let col = x.column(j);
            let col = col.as_slice();
            for (((c, w), v), ri) in cen[j * nb..(j + 1) * nb]
                .iter_mut()
                .zip(&mut wcen[j * nb..(j + 1) * nb])
                .zip(col)
                .zip(&rk)
            {
                *c = v - mean[j];
                *w = ri * *c;
            }
        }
        for i in 0..d {
            for j in i..d {
                s[(i, j)] += dot(&wcen[i * nb..(i + 1) * nb], &cen[j * nb..(j + 1) * nb]);
            }
        }
    }
    for i in 0..d {
        for j in i..d {
            let v = s[(i, j)] / nk;
            s[(i, j)] = v;
            s[(j, i)] = v;
        }
        s[(i, i)] += reg_covar;
    }
    (nk, DVector::from_vec(mean), s)
}

/// Soft counts, means and scatter matrices of each component (scikit-learn's
/// `_estimate_gaussian_parameters`, full covariances: `N_k = Σ r + 10 ε`,
/// `x̄_k = Σ r x / N_k`, `S_k = Σ r (x - x̄_k)(x - x̄_k)ᵀ / N_k + reg_covar I`).
#[allow(clippy::type_complexity)]
pub(crate) fn stats(
    data: &Data,
    resp: &Resp,
    reg_covar: f64,
) -> (Vec<f64>, Vec<DVector<f64>>, Vec<DMatrix<f64>>) {
    let d = data.d;
    let k_total = resp.k;
    let mut out: Vec<(f64, DVector<f64>, DMatrix<f64>)> = if data.qs.is_empty() {
        (0..k_total)
            .into_par_iter()
            .map(|k| exact_stats(data, resp, k, reg_covar))
            .collect()
    } else {
        // M = Rᵀ Q (K x F): Σ r x_i x_j, Σ r x_i, Σ r; per chunk in parallel, summed in chunk
        // order (a fixed order: see `Data`).
        let parts: Vec<DMatrix<f64>> = data
            .qs
            .par_iter()
            .zip(&resp.chunks)
            .map(|(q, r)| r * q)
            .collect();
        let mut m = DMatrix::zeros(k_total, n_features(d));
        for part in &parts {
            m += part;
        }
        let f = n_features(d);
        let pairs = f - d - 1;
        (0..k_total)
            .into_par_iter()
            .map(|k| {
                let sr = m[(k, f - 1)];
                let nk = sr + 10.0 * f64::EPSILON;
                let mean = DVector::from_fn(d, |i, _| m[(k, pairs + i)] / nk);
                // Σ r (x - x̄)(x - x̄)ᵀ = Σ r x xᵀ - (2 N_k - Σ r) x̄ x̄ᵀ.
                let c = 2.0 - sr / nk;
                let mut s = DMatrix::zeros(d, d);
                let mut p = 0;
                let mut ok = true;
                for i in 0..d {
                    for j in i..d {
                        let exx = m[(k, p)] / nk;
                        let v = exx - c * mean[i] * mean[j];
                        if i == j
                            && sr > MIN_EXACT_MASS
                            && (v.is_nan() || v <= MIN_SCATTER_RATIO * exx)
                        {
                            ok = false;
                        }
                        s[(i, j)] = v;
                        s[(j, i)] = v;
                        p += 1;
                    }
                }
                if !ok {
                    return exact_stats(data, resp, k, reg_covar);
                }
                for i in 0..d {
                    s[(i, i)] += reg_covar;
                }
                (nk, mean, s)
            })
            .collect()
    };
    let mut nks = Vec::with_capacity(k_total);
    let mut xks = Vec::with_capacity(k_total);
    let mut sks = Vec::with_capacity(k_total);
    for (a, mut b, c) in out.drain(..) {
        b += &data.shift;
        nks.push(a);
        xks.push(b);
        sks.push(c);
    }
    (nks, xks, sks)
}

/// The M-step updates from the statistics (scikit-learn's `_estimate_weights`,
/// `_estimate_means`, `_estimate_wishart_full`).
pub(crate) fn update(
    prior: &Prior,
    nk: &[f64],
    xk: &[DVector<f64>],
    sk: &[DMatrix<f64>],
) -> Result<Posterior> {
    let k_total = nk.len();
    let (conc_a, conc_b) = match prior.weight_prior {
        WeightPrior::DirichletProcess => {
            let mut b = vec![0.0; k_total];
            let mut tail = 0.0;
            for k in (0..k_total).rev() {
                b[k] = prior.alpha0 + tail;
                tail += nk[k];
            }
            (nk.iter().map(|n| 1.0 + n).collect(), b)
        }
        WeightPrior::DirichletDistribution => {
            (nk.iter().map(|n| prior.alpha0 + n).collect(), Vec::new())
        }
    };
    let kappa: Vec<f64> = nk.iter().map(|n| prior.kappa0 + n).collect();
    let nu: Vec<f64> = nk.iter().map(|n| prior.nu0 + n).collect();
    let mut means = Vec::with_capacity(k_total);
    let mut t = Vec::with_capacity(k_total);
    let mut chol = Vec::with_capacity(k_total);
    for k in 0..k_total {
        means.push((&prior.mean * prior.kappa0 + &xk[k] * nk[k]) / kappa[k]);
        let diff = &xk[k] - &prior.mean;
        let tk = &prior.t0
            + &sk[k] * nk[k]
            + (&diff * diff.transpose()) * (nk[k] * prior.kappa0 / kappa[k]);
        let l = cholesky_lower(&tk, &format!("component {k} of the variational posterior"))
            .map_err(|_| PolicyError::NotPositiveDefinite {
                context: format!("the Wishart matrix of component {k}"),
                advice: "the fitted covariance is ill-defined: decrease the number of \
                         components, increase the covariance prior or reg_covar, or check the \
                         data for constant or duplicated columns"
                    .to_string(),
            })?;
        t.push(tk);
        chol.push(l);
    }
    Ok(Posterior {
        conc_a,
        conc_b,
        kappa,
        nu,
        means,
        t,
        chol,
    })
}

/// `E[ln π_k]`.
pub(crate) fn expected_log_weights(weight_prior: WeightPrior, a: &[f64], b: &[f64]) -> Vec<f64> {
    match weight_prior {
        WeightPrior::DirichletProcess => {
            let mut acc = 0.0;
            let mut out = Vec::with_capacity(a.len());
            for k in 0..a.len() {
                let ds = digamma(a[k] + b[k]);
                out.push(digamma(a[k]) - ds + acc);
                acc += digamma(b[k]) - ds;
            }
            out
        }
        WeightPrior::DirichletDistribution => {
            let ds = digamma(a.iter().sum());
            a.iter().map(|&v| digamma(v) - ds).collect()
        }
    }
}

/// E-step: responsibilities and `-Σ r ln r`.
pub(crate) fn e_step(data: &Data, prior: &Prior, post: &Posterior) -> (Resp, f64) {
    let d = data.d;
    let k_total = post.nu.len();
    let df = d as f64;
    let log_w = expected_log_weights(prior.weight_prior, &post.conc_a, &post.conc_b);
    let f = n_features(d);
    let pairs = f.saturating_sub(d + 1);
    // Per component: G = sqrt(ν) L⁻¹ (Λ = Gᵀ G = ν T⁻¹), centred mean, constant, and the
    // feature weights W (F x K) where the bound on the cancellation error allows them.
    let mut g_all = Vec::with_capacity(k_total);
    let mut c_all = Vec::with_capacity(k_total);
    let mut konst = vec![0.0; k_total];
    let mut use_q = vec![false; k_total];
    let mut w = DMatrix::zeros(k_total, if data.qs.is_empty() { 0 } else { f });
    for k in 0..k_total {
        let l = &post.chol[k];
        let linv = l
            .clone()
            .solve_lower_triangular(&DMatrix::identity(d, d))
            .unwrap_or_else(|| DMatrix::identity(d, d));
        let g = linv * post.nu[k].sqrt();
        let mc = &post.means[k] - &data.shift;
        let c = &g * &mc;
        let log_lambda: f64 = df * 2f64.ln()
            + (0..d)
                .map(|i| digamma(0.5 * (post.nu[k] - i as f64)))
                .sum::<f64>();
        konst[k] =
            log_w[k] - 0.5 * df * (2.0 * std::f64::consts::PI).ln() - 0.5 * log_det_from_chol(l)
                + 0.5 * (log_lambda - df / post.kappa[k]);
        if !data.qs.is_empty() {
            let bound = f64::EPSILON * f as f64 * (g.norm() * data.radius + c.norm()).powi(2);
            if bound <= MAX_LOGPROB_ERR {
                use_q[k] = true;
                let lam = g.tr_mul(&g);
                let b = &lam * &mc;
                let mut p = 0;
                for i in 0..d {
                    for j in i..d {
                        w[(k, p)] = if i == j {
                            -0.5 * lam[(i, i)]
                        } else {
                            -lam[(i, j)]
                        };
                        p += 1;
                    }
                }
                for i in 0..d {
                    w[(k, pairs + i)] = b[i];
                }
                w[(k, f - 1)] = konst[k] - 0.5 * mc.dot(&b);
            }
        }
        g_all.push(g);
        c_all.push(c);
    }
    let all_q = use_q.iter().all(|u| *u);
    let results: Vec<(DMatrix<f64>, f64)> = data
        .xs
        .par_iter()
        .enumerate()
        .map(|(ci, x)| {
            let nb = x.nrows();
            let mut l = if data.qs.is_empty() {
                DMatrix::zeros(k_total, nb)
            } else {
                &w * &data.qts[ci]
            };
            if !all_q {
                let mut acc = vec![0.0; nb];
                let mut out = vec![0.0; nb];
                for k in (0..k_total).filter(|&k| !use_q[k]) {
                    let g = &g_all[k];
                    out.fill(0.0);
                    for i in 0..d {
                        acc.fill(-c_all[k][i]);
                        for j in 0..=i {
                            let gij = g[(i, j)];
                            for (s, v) in acc.iter_mut().zip(x.column(j).iter()) {
                                *s += gij * v;
                            }
                        }
                        for (o, s) in out.iter_mut().zip(&acc) {
                            *o += s * s;
                        }
                    }
                    for (i, o) in out.iter().enumerate() {
                        l[(k, i)] = konst[k] - 0.5 * o;
                    }
                }
            }
            // Normalise each point's column in log space.
            let mut ent = 0.0;
            for col in l.as_mut_slice().chunks_exact_mut(k_total) {
                let m = col.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                let mut s = 0.0;
                let mut t = 0.0;
                for v in col.iter_mut() {
                    let lm = *v - m;
                    // Responsibilities below e^-50 relative to the row's largest (about 2e-22)
                    // are set to 0: no exponential, and no change beyond 1e-20 anywhere.
                    let e = if lm < LOG_RESP_FLOOR { 0.0 } else { lm.exp() };
                    *v = e;
                    s += e;
                    t += e * lm;
                }
                // -Σ_k r ln r with ln r = lm - ln s and Σ_k r = 1.
                ent -= t / s - s.ln();
                let inv = 1.0 / s;
                for v in col.iter_mut() {
                    *v *= inv;
                }
            }
            (l, ent)
        })
        .collect();
    let entropy = results.iter().map(|r| r.1).sum();
    (
        Resp {
            k: k_total,
            chunks: results.into_iter().map(|r| r.0).collect(),
        },
        entropy,
    )
}

/// The variational lower bound (scikit-learn's `_compute_lower_bound`).
pub(crate) fn lower_bound(prior: &Prior, post: &Posterior, entropy: f64, d: usize) -> f64 {
    let df = d as f64;
    let mut log_wishart = 0.0;
    for k in 0..post.nu.len() {
        let nu = post.nu[k];
        let log_det_prec_chol = -0.5 * log_det_from_chol(&post.chol[k]);
        log_wishart -= nu * log_det_prec_chol
            + nu * df * 0.5 * 2f64.ln()
            + (0..d).map(|i| ln_gamma(0.5 * (nu - i as f64))).sum::<f64>();
    }
    let log_norm_weight = match prior.weight_prior {
        WeightPrior::DirichletProcess => -post
            .conc_a
            .iter()
            .zip(&post.conc_b)
            .map(|(&a, &b)| ln_beta(a, b))
            .sum::<f64>(),
        WeightPrior::DirichletDistribution => {
            ln_gamma(post.conc_a.iter().sum())
                - post.conc_a.iter().map(|&a| ln_gamma(a)).sum::<f64>()
        }
    };
    entropy
        - log_wishart
        - log_norm_weight
        - 0.5 * df * post.kappa.iter().map(|k| k.ln()).sum::<f64>()
}

/// One restart: from initial responsibilities (`N x K`) to convergence or `max_iter`.
/// Returns the posterior, the final lower bound, the iterations run and whether it converged.
pub(crate) fn run(
    x: &DMatrix<f64>,
    prior: &Prior,
    resp0: &DMatrix<f64>,
    tol_per_point: f64,
    max_iter: usize,
) -> Result<(Posterior, f64, usize, bool)> {
    let w = prior.sample_weight;
    let n = x.nrows() as f64 * w;
    let d = x.ncols();
    let data = Data::new(x);
    // With a sample weight w the soft counts are w Σ_n r_nk; the means and scatters per count
    // do not change (see `BgmmParams::sample_weight`).
    let weighted = |(mut nk, xk, sk): (Vec<f64>, Vec<DVector<f64>>, Vec<DMatrix<f64>>)| {
        if w != 1.0 {
            nk.iter_mut().for_each(|v| *v *= w);
        }
        (nk, xk, sk)
    };
    let (nk, xk, sk) = weighted(stats(&data, &data.split(resp0), prior.reg_covar));
    let mut post = update(prior, &nk, &xk, &sk)?;
    let mut lb = f64::NEG_INFINITY;
    let mut converged = false;
    let mut n_iter = 0;
    for it in 1..=max_iter {
        n_iter = it;
        let prev = lb;
        let (resp, ent) = e_step(&data, prior, &post);
        let (nk, xk, sk) = weighted(stats(&data, &resp, prior.reg_covar));
        post = update(prior, &nk, &xk, &sk)?;
        lb = lower_bound(prior, &post, ent * w, d);
        if !lb.is_finite() {
            return Err(PolicyError::NonFinite {
                context: format!(
                    "the variational lower bound at iteration {it}; check the data scale and \
                     the priors"
                ),
            });
        }
        if ((lb - prev) / n).abs() < tol_per_point {
            converged = true;
            break;
        }
    }
    Ok((post, lb, n_iter, converged))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn two_clusters(offset: f64, spread: f64) -> (DMatrix<f64>, DMatrix<f64>) {
        let n = 600;
        let x = DMatrix::from_fn(n, 2, |i, j| {
            let c = if i % 2 == 0 { -offset } else { offset };
            c + spread * ((i * (j + 2)) as f64 * 0.7).sin()
        });
        let r = DMatrix::from_fn(n, 2, |i, k| if i % 2 == k { 1.0 } else { 0.0 });
        (x, r)
    }

    fn check_stats_against_exact(offset: f64, spread: f64) {
        let (x, r) = two_clusters(offset, spread);
        let data = Data::new(&x);
        assert!(!data.qs.is_empty());
        let resp = data.split(&r);
        let (nk, xk, sk) = stats(&data, &resp, 0.0);
        for k in 0..2 {
            let (n2, mut x2, s2) = exact_stats(&data, &resp, k, 0.0);
            x2 += &data.shift;
            assert!((nk[k] - n2).abs() < 1e-9 * n2);
            assert!((&xk[k] - x2).norm() < 1e-12 * (offset + 1.0));
            assert!(
                (&sk[k] - &s2).norm() < 1e-8 * s2.norm(),
                "{} vs {}",
                sk[k],
                s2
            );
        }
    }

    #[test]
    fn one_pass_statistics_equal_the_exact_ones() {
        // Well conditioned: the one-pass form is used.
        check_stats_against_exact(3.0, 1.0);
        // Far clusters, tiny spread: the guard falls back to the exact pass.
        check_stats_against_exact(1e4, 1e-3);
    }

    #[test]
    fn e_step_is_accurate_for_narrow_far_components() {
        let (x, r) = two_clusters(1e4, 1e-3);
        let data = Data::new(&x);
        let prior = Prior {
            weight_prior: WeightPrior::DirichletDistribution,
            alpha0: 1.0,
            kappa0: 1.0,
            nu0: 4.0,
            mean: DVector::zeros(2),
            t0: DMatrix::identity(2, 2) * 1e-6,
            reg_covar: 1e-12,
            sample_weight: 1.0,
        };
        let (nk, xk, sk) = stats(&data, &data.split(&r), prior.reg_covar);
        let post = update(&prior, &nk, &xk, &sk).unwrap();
        let (resp, ent) = e_step(&data, &prior, &post);
        assert!(ent.is_finite());
        let mut a = 0;
        for c in &resp.chunks {
            for i in 0..c.ncols() {
                let k = (a + i) % 2;
                assert!(
                    (c[(k, i)] - 1.0).abs() < 1e-12,
                    "point {} resp {}",
                    a + i,
                    c[(k, i)]
                );
            }
            a += c.ncols();
        }
    }
}
