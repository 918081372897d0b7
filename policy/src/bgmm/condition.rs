//! Conditioning the Student-t mixture posterior predictive: `p(y | x)` for any split of the
//! dimensions into inputs `x` and outputs `y` (paper eqs. posterior_cond_pred, marginal_prob_k
//! and mtd_condition_nu .. mtd_condition_scale):
//!
//! ```text
//! p(y | x) = Σ_k p(k | x) t_{ν_k + d_x}(y | μ_{y|x,k}, Σ_{y|x,k})
//! p(k | x) = π_k t_{ν_k}(x | μ_{x,k}, Σ_{xx,k}) / Σ_j π_j t_{ν_j}(x | μ_{x,j}, Σ_{xx,j})
//! μ_{y|x,k} = μ_{y,k} + A_k (x - μ_{x,k}),          A_k = Σ_{yx,k} Σ_{xx,k}⁻¹
//! Σ_{y|x,k} = c_k(x) S_k,   c_k = (ν_k + δ_k)/(ν_k + d_x),   S_k = Σ_{yy,k} - A_k Σ_{xy,k}
//! ```
//!
//! with `δ_k = (x - μ_{x,k})ᵀ Σ_{xx,k}⁻¹ (x - μ_{x,k})`. Everything is in log space
//! (log-sum-exp over `ln π_k + ln t_k(x)`), so a query 1000 standard deviations away from the
//! data still gives finite numbers: the heaviest-tailed component (with the Dirichlet process:
//! the prior predictive) takes the weight, as it should.
//!
//! A [`Conditioner`] caches, per component, `A_k`, `S_k`, the Cholesky factors of `Σ_{xx,k}`
//! and `S_k`, and the log normalisers; a [`Conditional`] holds one query's result and can be
//! re-used for the next query without allocating ([`Conditional::update`]). A conditional
//! borrows its conditioner; to keep the buffers next to the conditioner instead (as
//! [`crate::ImitationPolicy`] does), take them out with [`Conditional::into_workspace`] and
//! pass them to [`Conditioner::condition_with`].
//!
//! **Variance of a Student-t component.** The covariance of `t_ν(μ, Σ)` is `ν/(ν-2) Σ` and does
//! not exist for `ν ≤ 2`. For the moment-matched Gaussian and the per-component Gaussian
//! mixture we use the factor `min(ν/(ν-2), MAX_T_VARIANCE_FACTOR)` (and the cap for `ν ≤ 2`),
//! and [`Conditional::covariance_capped`] reports when the cap was used. With the default
//! `ν0 = d + 2` every conditional component has `ν ≥ 3 + d_x`, so the cap is never reached.

use nalgebra::{DMatrix, DVector};
use rand::Rng;
use rand_distr::{ChiSquared, Distribution, StandardNormal};

use crate::error::{PolicyError, Result};
use crate::gaussian::Gaussian;
use crate::mixture::GaussianMixture;
use crate::numerics::{cholesky_lower, ln_gamma, log_det_from_chol};
use crate::student_t::{StudentT, StudentTMixture, output_dims};

/// Cap on the Student-t variance factor `ν/(ν-2)` (reached for `ν ≤ 20/9`, and used for
/// `ν ≤ 2`, where the covariance is infinite).
pub const MAX_T_VARIANCE_FACTOR: f64 = 10.0;

/// `min(ν/(ν-2), MAX_T_VARIANCE_FACTOR)` and whether the cap was used.
fn variance_factor(nu: f64) -> (f64, bool) {
    if nu > 2.0 {
        let f = nu / (nu - 2.0);
        if f <= MAX_T_VARIANCE_FACTOR {
            return (f, false);
        }
    }
    (MAX_T_VARIANCE_FACTOR, true)
}

/// Precomputed per-component quantities for conditioning on a fixed set of input dimensions.
#[derive(Debug, Clone)]
pub struct Conditioner {
    input_dims: Vec<usize>,
    output_dims: Vec<usize>,
    dx: usize,
    dy: usize,
    log_w: Vec<f64>,
    nu: Vec<f64>,
    mux: Vec<f64>,
    muy: Vec<f64>,
    /// Lower Cholesky factors of Σ_xx, row-major, `K * dx * dx`.
    lxx: Vec<f64>,
    /// A_k = Σ_yx Σ_xx⁻¹, row-major, `K * dy * dx`.
    a: Vec<f64>,
    /// Schur complements S_k, row-major, `K * dy * dy`.
    schur: Vec<f64>,
    /// Lower Cholesky factors of S_k.
    schur_chol: Vec<DMatrix<f64>>,
    /// `ln Γ((ν+dx)/2) - ln Γ(ν/2) - dx/2 ln(νπ) - 1/2 ln|Σ_xx|`.
    log_norm_x: Vec<f64>,
}

impl Conditioner {
    /// Builds the conditioner of a Student-t mixture for the given input dimensions.
    pub fn new(mix: &StudentTMixture, input_dims: &[usize]) -> Result<Self> {
        let first = mix
            .components
            .first()
            .ok_or_else(|| PolicyError::InvalidParameter {
                name: "mixture",
                reason: "the mixture has no component".into(),
            })?;
        let d = first.dim();
        let out = output_dims(d, input_dims)?;
        let (dx, dy) = (input_dims.len(), out.len());
        let k_total = mix.components.len();
        let mut c = Self {
            input_dims: input_dims.to_vec(),
            output_dims: out.clone(),
            dx,
            dy,
            log_w: Vec::with_capacity(k_total),
            nu: Vec::with_capacity(k_total),
            mux: Vec::with_capacity(k_total * dx),
            muy: Vec::with_capacity(k_total * dy),
            lxx: Vec::with_capacity(k_total * dx * dx),
            a: Vec::with_capacity(k_total * dy * dx),
            schur: Vec::with_capacity(k_total * dy * dy),
            schur_chol: Vec::with_capacity(k_total),
            log_norm_x: Vec::with_capacity(k_total),
        };
        for (k, (w, t)) in mix.weights.iter().zip(&mix.components).enumerate() {
            if t.dim() != d {
                return Err(PolicyError::DimensionMismatch {
                    context: format!("component {k} of the mixture"),
                    expected: d,
                    got: t.dim(),
                });
            }
            let s = t.scale();
            let sub = |r: &[usize], cc: &[usize]| {
                DMatrix::from_fn(r.len(), cc.len(), |i, j| s[(r[i], cc[j])])
            };
            let sxx = sub(input_dims, input_dims);
            let syx = sub(&out, input_dims);
            let syy = sub(&out, &out);
            let lxx = cholesky_lower(&sxx, &format!("input block of component {k}"))?;
            // A = Σ_yx Σ_xx⁻¹: solve Σ_xx Aᵀ = Σ_xy with the factor.
            let at = lxx
                .solve_lower_triangular(&syx.transpose())
                .and_then(|y| lxx.transpose().solve_upper_triangular(&y))
                .ok_or_else(|| PolicyError::NotPositiveDefinite {
                    context: format!("input block of component {k}"),
                    advice: "the input dimensions are degenerate".into(),
                })?;
            let a = at.transpose();
            let schur = &syy - &a * syx.transpose();
            let schur = (&schur + schur.transpose()) * 0.5;
            let lyy = cholesky_lower(&schur, &format!("output block of component {k}"))?;
            let nu = t.nu();
            c.log_w.push(w.ln());
            c.nu.push(nu);
            c.mux.extend(input_dims.iter().map(|&i| t.mean()[i]));
            c.muy.extend(out.iter().map(|&i| t.mean()[i]));
            for i in 0..dx {
                for j in 0..dx {
                    c.lxx.push(lxx[(i, j)]);
                }
            }
            for i in 0..dy {
                for j in 0..dx {
                    c.a.push(a[(i, j)]);
                }
            }
            for i in 0..dy {
                for j in 0..dy {
                    c.schur.push(schur[(i, j)]);
                }
            }
            c.schur_chol.push(lyy);
            let dxf = dx as f64;
            c.log_norm_x.push(
                ln_gamma(0.5 * (nu + dxf))
                    - ln_gamma(0.5 * nu)
                    - 0.5 * dxf * (nu * std::f64::consts::PI).ln()
                    - 0.5 * log_det_from_chol(&lxx),
            );
        }
        Ok(c)
    }

    /// A conditioner for a single Student-t (one-component mixture).
    pub fn from_student_t(t: &StudentT, input_dims: &[usize]) -> Result<Self> {
        Self::new(
            &StudentTMixture {
                weights: vec![1.0],
                components: vec![t.clone()],
            },
            input_dims,
        )
    }

    /// The input dimensions `x`.
    pub fn input_dims(&self) -> &[usize] {
        &self.input_dims
    }
    /// The output dimensions `y` (increasing order).
    pub fn output_dims(&self) -> &[usize] {
        &self.output_dims
    }
    /// Number of components (with the Dirichlet process, including the prior component).
    pub fn n_components(&self) -> usize {
        self.nu.len()
    }

    /// Conditions on `x` (values of the input dimensions, in their order).
    pub fn condition(&self, x: &[f64]) -> Result<Conditional<'_>> {
        self.condition_with(x, ConditionalWorkspace::default())
    }

    /// [`Conditioner::condition`] in the buffers of `workspace`, which are resized to this
    /// conditioner if needed and otherwise not reallocated: with the workspace of a previous
    /// query ([`Conditional::into_workspace`]) a query allocates nothing. The result is the
    /// same as [`Conditioner::condition`]'s, bit for bit. On an error the workspace is
    /// dropped.
    pub fn condition_with(
        &self,
        x: &[f64],
        mut workspace: ConditionalWorkspace,
    ) -> Result<Conditional<'_>> {
        workspace.fit(self.n_components(), self.dx, self.dy);
        let mut c = Conditional {
            cond: self,
            ws: workspace,
        };
        c.update(x)?;
        Ok(c)
    }
}

/// The buffers of a [`Conditional`]: one query's weights, component means, scale factors and
/// forward-substitution solutions. A [`Conditional`] borrows its [`Conditioner`], so it cannot
/// be kept next to it (in a policy, say); its workspace can, and
/// [`Conditioner::condition_with`] turns it back into a conditional without allocating.
#[derive(Clone, Default)]
pub struct ConditionalWorkspace {
    x: Vec<f64>,
    log_px: f64,
    log_w: Vec<f64>,
    weights: Vec<f64>,
    means: Vec<f64>,
    factor: Vec<f64>,
    sol: Vec<f64>,
    delta: Vec<f64>,
    mean: Vec<f64>,
    diff: Vec<f64>,
}

impl ConditionalWorkspace {
    /// Sizes the buffers for `k` components, `dx` inputs and `dy` outputs (no-op if they
    /// already are).
    fn fit(&mut self, k: usize, dx: usize, dy: usize) {
        self.x.resize(dx, 0.0);
        self.log_w.resize(k, 0.0);
        self.weights.resize(k, 0.0);
        self.means.resize(k * dy, 0.0);
        self.factor.resize(k, 0.0);
        self.sol.resize(k * dx, 0.0);
        self.delta.resize(k, 0.0);
        self.mean.resize(dy, 0.0);
        self.diff.resize(dx, 0.0);
    }
}

impl std::fmt::Debug for ConditionalWorkspace {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // Working memory; the query's results are printed by `Conditional`.
        f.debug_struct("ConditionalWorkspace")
            .field("components", &self.weights.len())
            .finish_non_exhaustive()
    }
}

/// One component's part of [`Conditional::update`]: the forward substitution `L y = x - μ_x`
/// into `sol` (`L` row-major, `dx x dx`), the location `μ_y + A (x - μ_x)` into `means` (`A`
/// row-major, `dy x dx`), and `δ = |y|²` returned. `diff` is a buffer of length `dx`.
#[allow(clippy::too_many_arguments)]
fn component_update_dyn(
    l: &[f64],
    mux: &[f64],
    a: &[f64],
    muy: &[f64],
    x: &[f64],
    sol: &mut [f64],
    means: &mut [f64],
    diff: &mut [f64],
) -> f64 {
    let dx = x.len();
    for ((d, xj), mj) in diff.iter_mut().zip(x).zip(mux) {
        *d = xj - mj;
    }
    let mut delta = 0.0;
    for (i, row) in l.chunks_exact(dx).enumerate() {
        let mut s = diff[i];
        for (lij, yj) in row[..i].iter().zip(&sol[..i]) {
            s -= lij * yj;
        }
        let y = s / row[i];
        sol[i] = y;
        delta += y * y;
    }
    for ((m, row), mu) in means.iter_mut().zip(a.chunks_exact(dx)).zip(muy) {
        let mut s = *mu;
        for (aij, dj) in row.iter().zip(diff.iter()) {
            s += aij * dj;
        }
        *m = s;
    }
    delta
}

/// [`component_update_dyn`] for `DX` inputs: the same operations in the same order, with the
/// short loops unrolled.
#[inline(always)]
fn component_update<const DX: usize>(
    l: &[f64],
    mux: &[f64],
    a: &[f64],
    muy: &[f64],
    x: &[f64],
    sol: &mut [f64],
    means: &mut [f64],
) -> f64 {
    let rows: &[[f64; DX]; DX] = l.as_chunks::<DX>().0.try_into().expect("a dx x dx factor");
    let (x, mux): (&[f64; DX], &[f64; DX]) = (
        x.try_into().expect("dx inputs"),
        mux.try_into().expect("dx inputs"),
    );
    let sol: &mut [f64; DX] = sol.try_into().expect("dx inputs");
    let mut diff = [0.0; DX];
    for j in 0..DX {
        diff[j] = x[j] - mux[j];
    }
    let mut delta = 0.0;
    for i in 0..DX {
        let mut s = diff[i];
        for j in 0..i {
            s -= rows[i][j] * sol[j];
        }
        let y = s / rows[i][i];
        sol[i] = y;
        delta += y * y;
    }
    for ((m, row), mu) in means.iter_mut().zip(a.as_chunks::<DX>().0).zip(muy) {
        let mut s = *mu;
        for j in 0..DX {
            s += row[j] * diff[j];
        }
        *m = s;
    }
    delta
}

/// `out += f S + w d dᵀ` with `d = m - mean` (`S`, `out` row-major `dy x dy`): one component's
/// term of [`Conditional::covariance_into`].
fn add_component_cov_dyn(f: f64, s: &[f64], w: f64, m: &[f64], mean: &[f64], out: &mut [f64]) {
    let dy = m.len();
    for (i, (s_row, out_row)) in s.chunks_exact(dy).zip(out.chunks_exact_mut(dy)).enumerate() {
        let wdi = w * (m[i] - mean[i]);
        for ((o, sij), (mj, mean_j)) in out_row.iter_mut().zip(s_row).zip(m.iter().zip(mean)) {
            *o += f * sij + wdi * (mj - mean_j);
        }
    }
}

/// [`add_component_cov_dyn`] for `DY` outputs: the same operations, unrolled.
#[inline(always)]
fn add_component_cov<const DY: usize>(
    f: f64,
    s: &[f64],
    w: f64,
    m: &[f64],
    mean: &[f64],
    out: &mut [f64],
) {
    let s: &[[f64; DY]; DY] = s.as_chunks::<DY>().0.try_into().expect("a dy x dy scale");
    let out: &mut [[f64; DY]; DY] = out
        .as_chunks_mut::<DY>()
        .0
        .try_into()
        .expect("a dy x dy covariance");
    let (m, mean): (&[f64; DY], &[f64; DY]) = (
        m.try_into().expect("dy outputs"),
        mean.try_into().expect("dy outputs"),
    );
    let mut d = [0.0; DY];
    for i in 0..DY {
        d[i] = m[i] - mean[i];
    }
    for i in 0..DY {
        let wdi = w * d[i];
        for j in 0..DY {
            out[i][j] += f * s[i][j] + wdi * d[j];
        }
    }
}

/// The conditional `p(y | x)` at one query `x`: a Student-t mixture, with its moment match,
/// per-component Gaussians, `ln p(x)`, samples and the Jacobian of the mean.
#[derive(Clone)]
pub struct Conditional<'a> {
    cond: &'a Conditioner,
    ws: ConditionalWorkspace,
}

impl std::fmt::Debug for Conditional<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let ws = &self.ws;
        f.debug_struct("Conditional")
            .field("cond", &self.cond)
            .field("x", &ws.x)
            .field("log_px", &ws.log_px)
            .field("log_w", &ws.log_w)
            .field("weights", &ws.weights)
            .field("means", &ws.means)
            .field("factor", &ws.factor)
            .field("sol", &ws.sol)
            .field("delta", &ws.delta)
            .field("mean", &ws.mean)
            .field("diff", &ws.diff)
            .finish()
    }
}

impl Conditional<'_> {
    /// Recomputes the conditional at a new query without allocating.
    pub fn update(&mut self, x: &[f64]) -> Result<()> {
        let c = self.cond;
        let (dx, dy) = (c.dx, c.dy);
        if x.len() != dx {
            return Err(PolicyError::DimensionMismatch {
                context: "conditioning query (number of input values)".into(),
                expected: dx,
                got: x.len(),
            });
        }
        if let Some(j) = x.iter().position(|v| !v.is_finite()) {
            return Err(PolicyError::NonFinite {
                context: format!("query input {j}"),
            });
        }
        self.ws.x.copy_from_slice(x);
        let dxf = dx as f64;
        let ws = &mut self.ws;
        let per_component = c
            .lxx
            .chunks_exact(dx * dx)
            .zip(c.mux.chunks_exact(dx))
            .zip(c.a.chunks_exact(dy * dx).zip(c.muy.chunks_exact(dy)))
            .zip(
                ws.sol
                    .chunks_exact_mut(dx)
                    .zip(ws.means.chunks_exact_mut(dy)),
            );
        for (k, (((l, mux), (a, muy)), (sol, means))) in per_component.enumerate() {
            // L y = x - μ_x (y kept in sol for the Jacobian), δ = |y|², μ_y + A (x - μ_x).
            let delta = crate::numerics::small::with_const_dim!(dx, DX =>
                component_update::<DX>(l, mux, a, muy, x, sol, means),
                _ => component_update_dyn(l, mux, a, muy, x, sol, means, &mut ws.diff));
            let nu = c.nu[k];
            ws.delta[k] = delta;
            ws.factor[k] = (nu + delta) / (nu + dxf);
            ws.log_w[k] = c.log_w[k] + c.log_norm_x[k] - 0.5 * (nu + dxf) * (delta / nu).ln_1p();
        }
        // Log-sum-exp and the weights with one exponential per component.
        let m = self
            .ws
            .log_w
            .iter()
            .copied()
            .fold(f64::NEG_INFINITY, f64::max);
        let mut sum = 0.0;
        for (w, lw) in self.ws.weights.iter_mut().zip(&self.ws.log_w) {
            *w = (lw - m).exp();
            sum += *w;
        }
        self.ws.log_px = m + sum.ln();
        let inv = 1.0 / sum;
        self.ws.mean.fill(0.0);
        for k in 0..c.nu.len() {
            self.ws.weights[k] *= inv;
            let w = self.ws.weights[k];
            for i in 0..dy {
                self.ws.mean[i] += w * self.ws.means[k * dy + i];
            }
        }
        Ok(())
    }

    /// The buffers, for the next query ([`Conditioner::condition_with`]).
    pub fn into_workspace(self) -> ConditionalWorkspace {
        self.ws
    }

    /// The query `x`.
    pub fn query(&self) -> &[f64] {
        &self.ws.x
    }
    /// `ln p(x)`, the marginal log density of the query (Σ_k π_k t_k(x)).
    pub fn log_px(&self) -> f64 {
        self.ws.log_px
    }
    /// `p(k | x)` (eq. marginal_prob_k).
    pub fn weights(&self) -> &[f64] {
        &self.ws.weights
    }
    /// Number of components.
    pub fn n_components(&self) -> usize {
        self.ws.weights.len()
    }
    /// Degrees of freedom of conditional component `k`, `ν_k + d_x` (eq. mtd_condition_nu).
    pub fn component_nu(&self, k: usize) -> f64 {
        self.cond.nu[k] + self.cond.dx as f64
    }
    /// Location of conditional component `k` (eq. mtd_condition_mean).
    pub fn component_mean(&self, k: usize) -> &[f64] {
        &self.ws.means[k * self.cond.dy..(k + 1) * self.cond.dy]
    }
    /// Scale of conditional component `k`, `c_k S_k` (eq. mtd_condition_scale).
    pub fn component_scale(&self, k: usize) -> DMatrix<f64> {
        let dy = self.cond.dy;
        DMatrix::from_row_slice(dy, dy, &self.cond.schur[k * dy * dy..(k + 1) * dy * dy])
            * self.ws.factor[k]
    }
    /// Conditional component `k` as a Student-t.
    pub fn component(&self, k: usize) -> Result<StudentT> {
        StudentT::new(
            self.component_nu(k),
            DVector::from_column_slice(self.component_mean(k)),
            self.component_scale(k),
        )
    }
    /// The conditional as a Student-t mixture (eq. posterior_cond_pred).
    pub fn to_student_t_mixture(&self) -> Result<StudentTMixture> {
        let components = (0..self.n_components())
            .map(|k| self.component(k))
            .collect::<Result<_>>()?;
        Ok(StudentTMixture {
            weights: self.ws.weights.clone(),
            components,
        })
    }
    /// `ln p(y | x)` of the Student-t mixture.
    pub fn log_pdf(&self, y: &DVector<f64>) -> Result<f64> {
        Ok(self.to_student_t_mixture()?.log_pdf(y))
    }

    /// The mean `E[y | x] = Σ_k p(k|x) μ_{y|x,k}` of the moment-matched Gaussian.
    pub fn mean(&self) -> &[f64] {
        &self.ws.mean
    }

    /// Whether any component with non-zero weight needed the variance cap (`ν ≤ 20/9`).
    pub fn covariance_capped(&self) -> bool {
        (0..self.n_components())
            .any(|k| self.ws.weights[k] > 0.0 && variance_factor(self.component_nu(k)).1)
    }

    /// The moment-matched covariance
    /// `Σ_k p(k|x) (f(ν_k) c_k S_k + (μ_k - μ̄)(μ_k - μ̄)ᵀ)`, row-major into `out`
    /// (`d_y * d_y`), without allocating.
    pub fn covariance_into(&self, out: &mut [f64]) {
        let dy = self.cond.dy;
        out.fill(0.0);
        let per_component = self
            .cond
            .schur
            .chunks_exact(dy * dy)
            .zip(self.ws.means.chunks_exact(dy))
            .zip(&self.ws.weights);
        for (k, ((s, m), &w)) in per_component.enumerate() {
            if w == 0.0 {
                continue;
            }
            let f = variance_factor(self.component_nu(k)).0 * self.ws.factor[k] * w;
            let mean = &self.ws.mean;
            crate::numerics::small::with_const_dim!(dy, DY => add_component_cov::<DY>(f, s, w, m, mean, out),
                _ => add_component_cov_dyn(f, s, w, m, mean, out));
        }
        // The lower triangle mirrored: exactly symmetric. (The upper triangle's own sums
        // differ from it by the rounding of (w d_j) d_i versus (w d_i) d_j.)
        for i in 0..dy {
            for j in 0..i {
                out[j * dy + i] = out[i * dy + j];
            }
        }
    }

    /// The moment-matched covariance as a matrix.
    pub fn covariance(&self) -> DMatrix<f64> {
        let dy = self.cond.dy;
        let mut cov = DMatrix::zeros(dy, dy);
        // Symmetric: row-major and column-major are the same layout.
        self.covariance_into(cov.as_mut_slice());
        cov
    }

    /// The moment-matched single Gaussian.
    pub fn moment_match(&self) -> Result<Gaussian> {
        Gaussian::new(DVector::from_column_slice(&self.ws.mean), self.covariance())
    }

    /// Entropy of the moment-matched Gaussian, `1/2 ln |2 π e Σ|`.
    pub fn entropy(&self) -> Result<f64> {
        Ok(self.moment_match()?.entropy())
    }

    /// The per-component Gaussian mixture: component `k` has the mean and the covariance
    /// `f(ν_k) c_k S_k` of conditional Student-t `k` (see the module docs for `f`).
    pub fn gaussian_mixture(&self) -> Result<GaussianMixture> {
        let dy = self.cond.dy;
        let comps = (0..self.n_components())
            .map(|k| {
                let f = variance_factor(self.component_nu(k)).0;
                Gaussian::new(
                    DVector::from_column_slice(&self.ws.means[k * dy..(k + 1) * dy]),
                    self.component_scale(k) * f,
                )
            })
            .collect::<Result<Vec<_>>>()?;
        GaussianMixture::new(self.ws.weights.clone(), comps)
    }

    /// One sample of `y ~ p(y | x)` (component by `p(k|x)`, then a Student-t draw).
    pub fn sample<R: Rng + ?Sized>(&self, rng: &mut R) -> DVector<f64> {
        let u: f64 = rng.random();
        let mut acc = 0.0;
        let mut k = self.n_components() - 1;
        for (i, w) in self.ws.weights.iter().enumerate() {
            acc += w;
            if u < acc {
                k = i;
                break;
            }
        }
        let dy = self.cond.dy;
        let nu = self.component_nu(k);
        let g = DVector::from_fn(dy, |_, _| rng.sample::<f64, _>(StandardNormal));
        let chi = ChiSquared::new(nu).map(|c| c.sample(rng)).unwrap_or(nu);
        let scale = (self.ws.factor[k] / (chi / nu)).sqrt();
        DVector::from_column_slice(self.component_mean(k)) + (&self.cond.schur_chol[k] * g) * scale
    }

    /// The Jacobian `d E[y|x] / dx` (`d_y x d_x`):
    /// `Σ_k w_k A_k + Σ_k w_k (μ_k - μ̄) g_kᵀ` with `w_k = p(k|x)` and
    /// `g_k = ∇_x ln t_k(x) = -(ν_k + d_x) Σ_xx⁻¹ (x - μ_x) / (ν_k + δ_k)`.
    pub fn jacobian(&self) -> DMatrix<f64> {
        let c = self.cond;
        let (dx, dy) = (c.dx, c.dy);
        let mut j = DMatrix::zeros(dy, dx);
        for k in 0..self.n_components() {
            let w = self.ws.weights[k];
            if w == 0.0 {
                continue;
            }
            let gk = -(c.nu[k] + dx as f64) / (c.nu[k] + self.ws.delta[k]);
            let a = &c.a[k * dy * dx..(k + 1) * dy * dx];
            // Backward: Lᵀ s = y gives s = Σ_xx⁻¹ (x - μ_x).
            let l = &c.lxx[k * dx * dx..(k + 1) * dx * dx];
            let mut sol = self.ws.sol[k * dx..(k + 1) * dx].to_vec();
            for i in (0..dx).rev() {
                let mut s = sol[i];
                for j in i + 1..dx {
                    s -= l[j * dx + i] * sol[j];
                }
                sol[i] = s / l[i * dx + i];
            }
            for r in 0..dy {
                let dm = self.ws.means[k * dy + r] - self.ws.mean[r];
                for s in 0..dx {
                    j[(r, s)] += w * (a[r * dx + s] + dm * gk * sol[s]);
                }
            }
        }
        j
    }
}
