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
//! The E-step runs over blocks of rows in parallel; the M-step over components in parallel.

use nalgebra::{DMatrix, DVector};
use rayon::prelude::*;

use super::WeightPrior;
use super::special::{digamma, ln_beta, ln_gamma};
use crate::error::{PolicyError, Result};
use crate::student_t::{cholesky_lower, log_det_from_chol};

/// Rows per E-step block.
pub(crate) const BLOCK: usize = 256;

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

/// Responsibilities in row blocks: block `b` (rows `a..e`) holds `r[k][i]` at
/// `a*K + k*(e-a) + (i-a)`.
#[derive(Debug, Clone)]
pub(crate) struct Resp {
    pub k: usize,
    pub data: Vec<f64>,
}

impl Resp {
    /// From an `N x K` matrix (rows are points).
    pub fn from_matrix(r: &DMatrix<f64>) -> Self {
        let (n, k) = r.shape();
        let mut data = vec![0.0; n * k];
        for (bi, chunk) in data.chunks_mut(BLOCK * k).enumerate() {
            let a = bi * BLOCK;
            let nb = chunk.len() / k;
            for c in 0..k {
                for i in 0..nb {
                    chunk[c * nb + i] = r[(a + i, c)];
                }
            }
        }
        Self { k, data }
    }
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

/// Soft counts, means and scatter matrices of each component (scikit-learn's
/// `_estimate_gaussian_parameters`, full covariances).
#[allow(clippy::type_complexity)]
pub(crate) fn stats(
    x: &DMatrix<f64>,
    resp: &Resp,
    reg_covar: f64,
) -> (Vec<f64>, Vec<DVector<f64>>, Vec<DMatrix<f64>>) {
    let (n, d) = x.shape();
    let k_total = resp.k;
    let xs = x.as_slice();
    let per: Vec<(f64, DVector<f64>, DMatrix<f64>)> = (0..k_total)
        .into_par_iter()
        .map(|k| {
            let mut nk = 0.0;
            let mut sx = vec![0.0; d];
            for (bi, chunk) in resp.data.chunks(BLOCK * k_total).enumerate() {
                let a = bi * BLOCK;
                let nb = chunk.len() / k_total;
                let r = &chunk[k * nb..(k + 1) * nb];
                nk += r.iter().sum::<f64>();
                for (j, s) in sx.iter_mut().enumerate() {
                    *s += dot(r, &xs[j * n + a..j * n + a + nb]);
                }
            }
            let nk = nk + 10.0 * f64::EPSILON;
            let mean: Vec<f64> = sx.iter().map(|s| s / nk).collect();
            let mut s = DMatrix::<f64>::zeros(d, d);
            let mut cen = vec![0.0; d * BLOCK];
            let mut wcen = vec![0.0; d * BLOCK];
            for (bi, chunk) in resp.data.chunks(BLOCK * k_total).enumerate() {
                let a = bi * BLOCK;
                let nb = chunk.len() / k_total;
                let r = &chunk[k * nb..(k + 1) * nb];
                for j in 0..d {
                    let col = &xs[j * n + a..j * n + a + nb];
                    let c = &mut cen[j * nb..(j + 1) * nb];
                    let w = &mut wcen[j * nb..(j + 1) * nb];
                    for i in 0..nb {
                        c[i] = col[i] - mean[j];
                        w[i] = r[i] * c[i];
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
        })
        .collect();
    let mut nks = Vec::with_capacity(k_total);
    let mut xks = Vec::with_capacity(k_total);
    let mut sks = Vec::with_capacity(k_total);
    for (a, b, c) in per {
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
pub(crate) fn e_step(x: &DMatrix<f64>, prior: &Prior, post: &Posterior) -> (Resp, f64) {
    let (n, d) = x.shape();
    let k_total = post.nu.len();
    let xs = x.as_slice();
    let df = d as f64;
    let log_w = expected_log_weights(prior.weight_prior, &post.conc_a, &post.conc_b);
    // Per component: G = sqrt(ν) L⁻¹ (row-major lower triangle), c = G m, constant.
    let mut g_all = vec![0.0; k_total * d * d];
    let mut c_all = vec![0.0; k_total * d];
    let mut konst = vec![0.0; k_total];
    for k in 0..k_total {
        let l = &post.chol[k];
        let linv = l
            .clone()
            .solve_lower_triangular(&DMatrix::identity(d, d))
            .unwrap_or_else(|| DMatrix::identity(d, d));
        let s = post.nu[k].sqrt();
        let g = linv * s;
        let c = &g * &post.means[k];
        for i in 0..d {
            for j in 0..=i {
                g_all[k * d * d + i * d + j] = g[(i, j)];
            }
            c_all[k * d + i] = c[i];
        }
        let log_lambda: f64 = df * 2f64.ln()
            + (0..d)
                .map(|i| digamma(0.5 * (post.nu[k] - i as f64)))
                .sum::<f64>();
        konst[k] =
            log_w[k] - 0.5 * df * (2.0 * std::f64::consts::PI).ln() - 0.5 * log_det_from_chol(l)
                + 0.5 * (log_lambda - df / post.kappa[k]);
    }
    let mut data = vec![0.0; n * k_total];
    let entropy: f64 = data
        .par_chunks_mut(BLOCK * k_total)
        .enumerate()
        .map(|(bi, chunk)| {
            let a = bi * BLOCK;
            let nb = chunk.len() / k_total;
            let mut acc = vec![0.0; nb];
            for k in 0..k_total {
                let out = &mut chunk[k * nb..(k + 1) * nb];
                out.fill(0.0);
                let g = &g_all[k * d * d..(k + 1) * d * d];
                for i in 0..d {
                    acc.fill(-c_all[k * d + i]);
                    for j in 0..=i {
                        let gij = g[i * d + j];
                        let col = &xs[j * n + a..j * n + a + nb];
                        for (s, v) in acc.iter_mut().zip(col) {
                            *s += gij * v;
                        }
                    }
                    for (o, s) in out.iter_mut().zip(&acc) {
                        *o += s * s;
                    }
                }
                let kk = konst[k];
                for o in out.iter_mut() {
                    *o = kk - 0.5 * *o;
                }
            }
            // Normalise each row in log space.
            let mut ent = 0.0;
            for i in 0..nb {
                let mut m = f64::NEG_INFINITY;
                for k in 0..k_total {
                    m = m.max(chunk[k * nb + i]);
                }
                let mut s = 0.0;
                let mut t = 0.0;
                for k in 0..k_total {
                    let lm = chunk[k * nb + i] - m;
                    let e = lm.exp();
                    chunk[k * nb + i] = e;
                    s += e;
                    t += e * lm;
                }
                // -Σ_k r ln r with ln r = lm - ln s and Σ_k r = 1.
                let ln_s = s.ln();
                ent -= t / s - ln_s;
                let inv = 1.0 / s;
                for k in 0..k_total {
                    chunk[k * nb + i] *= inv;
                }
            }
            ent
        })
        .sum();
    (Resp { k: k_total, data }, entropy)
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

/// One restart: from initial responsibilities to convergence or `max_iter`.
/// Returns the posterior, the final lower bound, the iterations run and whether it converged.
pub(crate) fn run(
    x: &DMatrix<f64>,
    prior: &Prior,
    resp0: &Resp,
    tol_per_point: f64,
    max_iter: usize,
) -> Result<(Posterior, f64, usize, bool)> {
    let n = x.nrows() as f64;
    let d = x.ncols();
    let (nk, xk, sk) = stats(x, resp0, prior.reg_covar);
    let mut post = update(prior, &nk, &xk, &sk)?;
    let mut lb = f64::NEG_INFINITY;
    let mut converged = false;
    let mut n_iter = 0;
    for it in 1..=max_iter {
        n_iter = it;
        let prev = lb;
        let (resp, ent) = e_step(x, prior, &post);
        let (nk, xk, sk) = stats(x, &resp, prior.reg_covar);
        post = update(prior, &nk, &xk, &sk)?;
        lb = lower_bound(prior, &post, ent, d);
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
