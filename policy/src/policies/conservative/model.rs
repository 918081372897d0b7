//! The state cost of the conservative policy: the local quadratic model `(x*, Q)` of
//! `-log p(x)` at a state, as the majoriser of the Student-t mixture or as the authors'
//! responsible components ([`StateCost`]); see the [parent module](super).

use nalgebra::{DMatrix, DVector};

use super::{ConservativePolicy, Scratch, StateCost};
use crate::error::{PolicyError, Result};
use crate::numerics::small;
use crate::policies::check_state;

impl ConservativePolicy {
    /// The quadratic model at `x`: `(x*, Q)` with
    /// `-log p(x') ≈ 1/2 (x' - x*)' Q (x' - x*) + const` near `x`, `Q = Σ_k r_k w_k S_k⁻¹`
    /// and `Q (x - x*)` the exact gradient of `-log p` at `x` (see the [module docs](super)).
    ///
    /// Errors: `x` of the wrong length or not finite; `Q` not numerically positive definite
    /// (a state so far away that every `w_k` underflows, beyond about 1e150 standard
    /// deviations) ([`PolicyError::NotPositiveDefinite`]).
    pub fn quadratic_model(&self, x: &DVector<f64>) -> Result<(DVector<f64>, DMatrix<f64>)> {
        let mut s = Scratch::new(self.components.len(), self.dynamics.state_dim(), None);
        self.quadratic_model_into(x, &mut s)?;
        Ok((s.target, s.q))
    }

    /// [`ConservativePolicy::quadratic_model`] into `s.target` and `s.q`, without allocating.
    pub(super) fn quadratic_model_into(&self, x: &DVector<f64>, s: &mut Scratch) -> Result<()> {
        let n = self.dynamics.state_dim();
        check_state(x, n, "ConservativePolicy")?;
        if let StateCost::Responsible {
            min_weight,
            marginal_dims,
        } = self.state_cost
        {
            return self.responsible_model_into(x, min_weight, marginal_dims, s);
        }
        let (x, y) = (x.as_slice(), &mut s.y);
        for ((c, f), tw) in self.components.iter().zip(&mut s.f).zip(&mut s.tw) {
            let (l, mean) = (&c.chol_rows, c.mean.as_slice());
            let delta = small::with_const_dim!(n, N => mahalanobis_sq_fixed::<N>(l, x, mean),
                _ => mahalanobis_sq(l, x, mean, y));
            *f = c.log_c - c.half_nu_d * (delta / c.nu).ln_1p();
            *tw = c.nu_d / (c.nu + delta);
        }
        let max = s.f.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let mut sum = 0.0;
        for v in &mut s.f {
            *v = (*v - max).exp();
            sum += *v;
        }
        // f_k = r_k w_k; terms below 1e-17 of the largest change no entry of Q by more than
        // a rounding error of it (near the data most components are that small).
        for (v, w) in s.f.iter_mut().zip(&s.tw) {
            *v *= w / sum;
        }
        let cutoff = 1e-17 * s.f.iter().copied().fold(0.0, f64::max);
        s.q.fill(0.0);
        s.target.fill(0.0);
        for (c, &f) in self.components.iter().zip(&s.f) {
            if f <= cutoff {
                continue;
            }
            for (qv, pv) in s.q.as_mut_slice().iter_mut().zip(c.precision.as_slice()) {
                *qv += f * pv;
            }
            for (bv, ev) in s.target.iter_mut().zip(c.eta.iter()) {
                *bv += f * ev;
            }
        }
        s.q_chol.copy_from(&s.q);
        if !small::cholesky_in_place(&mut s.q_chol) {
            return Err(PolicyError::NotPositiveDefinite {
                context: "curvature Q of the conservative policy's quadratic model".into(),
                advice: "the state is so far from the data that the density's curvature \
                         underflows; bring the state back or add a fallback expert"
                    .into(),
            });
        }
        small::cholesky_solve_in_place(&s.q_chol, s.target.as_mut_slice());
        Ok(())
    }

    /// [`StateCost::Responsible`]'s target and curvature into `s.target` and `s.q`.
    fn responsible_model_into(
        &self,
        x: &DVector<f64>,
        min_weight: f64,
        marginal_dims: Option<usize>,
        s: &mut Scratch,
    ) -> Result<()> {
        let (xs, y) = (x.as_slice(), &mut s.y);
        let n = xs.len();
        for (c, f) in self.components.iter().zip(&mut s.f) {
            *f = if c.weight < min_weight {
                f64::NEG_INFINITY
            } else if let Some(m) = marginal_dims.filter(|m| *m < n) {
                // The leading m x m block of S_k has the leading block of its Cholesky factor:
                // forward substitution on the first m rows (their stored diagonals are the
                // pivots' reciprocals), and ln|S_pp| = 2 Σ_{i<m} ln L_ii.
                let l = &c.chol_rows;
                let (mut delta, mut log_det_half) = (0.0, 0.0);
                for i in 0..m {
                    let mut r = xs[i] - c.mean[i];
                    for j in 0..i {
                        r -= l[i * n + j] * y[j];
                    }
                    y[i] = r * l[i * n + i];
                    delta += y[i] * y[i];
                    log_det_half -= l[i * n + i].ln();
                }
                c.weight.ln() - log_det_half - 0.5 * delta
            } else {
                let (l, mean) = (&c.chol_rows, c.mean.as_slice());
                let delta = small::with_const_dim!(n, N => mahalanobis_sq_fixed::<N>(l, xs, mean),
                    _ => mahalanobis_sq(l, xs, mean, y));
                c.log_c_gauss - 0.5 * delta
            };
        }
        let max = s.f.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        if !max.is_finite() {
            return Err(PolicyError::NonFinite {
                context: "the conservative policy's responsibilities at this state".into(),
            });
        }
        let mut sum = 0.0;
        for v in &mut s.f {
            *v = (*v - max).exp();
            sum += *v;
        }
        let mut cov = DMatrix::<f64>::zeros(n, n);
        s.target.fill(0.0);
        for (c, f) in self.components.iter().zip(&mut s.f) {
            *f /= sum;
            if *f < 1e-17 {
                continue;
            }
            cov += &c.scale * *f;
            s.target.axpy(*f, &c.mean, 1.0);
        }
        let chol = cov
            .cholesky()
            .ok_or_else(|| PolicyError::NotPositiveDefinite {
                context: "the responsible components' covariance of the conservative policy".into(),
                advice: "increase the covariance prior of the model".into(),
            })?;
        let q = chol.inverse();
        s.q.copy_from(&((&q + q.transpose()) * 0.5));
        Ok(())
    }
}

/// `δ = |y|²` with `L y = x - μ` by forward substitution, for `L` in the layout of
/// `Component::chol_rows` (row-major, reciprocal diagonal); `y` is a buffer of length `d`.
fn mahalanobis_sq(l: &[f64], x: &[f64], mean: &[f64], y: &mut [f64]) -> f64 {
    let n = x.len();
    let mut delta = 0.0;
    for (i, row) in l.chunks_exact(n).enumerate() {
        let dot: f64 = row[..i].iter().zip(&y[..i]).map(|(l, yj)| l * yj).sum();
        let yi = ((x[i] - mean[i]) - dot) * row[i];
        y[i] = yi;
        delta += yi * yi;
    }
    delta
}

/// [`mahalanobis_sq`] for `N`-dimensional states (the same operations, unrolled).
#[inline(always)]
fn mahalanobis_sq_fixed<const N: usize>(l: &[f64], x: &[f64], mean: &[f64]) -> f64 {
    let rows: &[[f64; N]; N] = l.as_chunks::<N>().0.try_into().expect("a d x d factor");
    let (x, mean): (&[f64; N], &[f64; N]) = (
        x.try_into().expect("a d-vector"),
        mean.try_into().expect("a d-vector"),
    );
    let mut y = [0.0; N];
    let mut delta = 0.0;
    for i in 0..N {
        let dot: f64 = rows[i][..i].iter().zip(&y[..i]).map(|(l, yj)| l * yj).sum();
        let yi = ((x[i] - mean[i]) - dot) * rows[i][i];
        y[i] = yi;
        delta += yi * yi;
    }
    delta
}
