//! The crate's shared numerics, one home for what several models use: the special functions
//! (`ln Γ`, digamma `ψ`, `ln B`), a stable log-sum-exp, and the Cholesky helpers (a checked
//! factorisation with typed errors, an unrolled one for small matrices, `ln |Σ|` from the
//! factor, the squared Mahalanobis norm by forward substitution). The allocation-free
//! fixed-size kernels of a control step (products into buffers, in-place Cholesky, a stack
//! eigendecomposition) are in [`small`].
//!
//! `ln Γ(x)`: Lanczos (g = 7, n = 9), relative error below 1e-15 for x > 0; `ψ(x)`: the
//! recurrence up to x ≥ 10, then the asymptotic series.

use std::f64::consts::PI;

use nalgebra::{Cholesky, DMatrix, Dyn};

use crate::error::{PolicyError, Result};

pub(crate) mod small;

// ---------------------------------------------------------------------------------------------
// Special functions.

const LANCZOS_G: f64 = 7.0;
const LANCZOS_COEF: [f64; 9] = [
    0.999_999_999_999_809_9,
    676.520_368_121_885_1,
    -1_259.139_216_722_402_8,
    771.323_428_777_653_1,
    -176.615_029_162_140_6,
    12.507_343_278_686_905,
    -0.138_571_095_265_720_12,
    9.984_369_578_019_572e-6,
    1.505_632_735_149_311_6e-7,
];

/// `ln Γ(x)` for `x > 0` (reflection formula for `x < 0.5`).
pub(crate) fn ln_gamma(x: f64) -> f64 {
    if x < 0.5 {
        // Γ(x) Γ(1 - x) = π / sin(π x)
        return (PI / (PI * x).sin()).abs().ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let mut a = LANCZOS_COEF[0];
    let t = x + LANCZOS_G + 0.5;
    for (i, c) in LANCZOS_COEF.iter().enumerate().skip(1) {
        a += c / (x + i as f64);
    }
    0.5 * (2.0 * PI).ln() + (x + 0.5) * t.ln() - t + a.ln()
}

/// The digamma function `ψ(x)` for `x > 0`.
pub(crate) fn digamma(mut x: f64) -> f64 {
    let mut result = 0.0;
    while x < 10.0 {
        result -= 1.0 / x;
        x += 1.0;
    }
    let inv = 1.0 / x;
    let inv2 = inv * inv;
    // ψ(x) ~ ln x - 1/(2x) - Σ B_2n / (2n x^2n)
    let series = inv2
        * (1.0 / 12.0
            - inv2
                * (1.0 / 120.0
                    - inv2
                        * (1.0 / 252.0
                            - inv2
                                * (1.0 / 240.0 - inv2 * (1.0 / 132.0 - inv2 * 691.0 / 32_760.0)))));
    result + x.ln() - 0.5 * inv - series
}

/// `ln B(a, b) = ln Γ(a) + ln Γ(b) - ln Γ(a + b)`.
pub(crate) fn ln_beta(a: f64, b: f64) -> f64 {
    ln_gamma(a) + ln_gamma(b) - ln_gamma(a + b)
}

/// `ln Σ exp(v)`, stable (shifted by the largest entry); `-inf` for an empty slice or all
/// `-inf`, `+inf` if an entry is `+inf`.
pub(crate) fn log_sum_exp(v: &[f64]) -> f64 {
    let m = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if !m.is_finite() {
        return m;
    }
    m + v.iter().map(|x| (x - m).exp()).sum::<f64>().ln()
}

// ---------------------------------------------------------------------------------------------
// Cholesky, log-determinant, Mahalanobis.

/// Lower Cholesky factor of a symmetric positive definite matrix, or a typed error.
pub(crate) fn cholesky_lower(m: &DMatrix<f64>, context: &str) -> Result<DMatrix<f64>> {
    if m.iter().any(|v| !v.is_finite()) {
        return Err(PolicyError::NonFinite {
            context: context.to_string(),
        });
    }
    Cholesky::<f64, Dyn>::new(m.clone())
        .map(|c| c.unpack())
        .ok_or_else(|| PolicyError::NotPositiveDefinite {
            context: context.to_string(),
            advice: "check the data for duplicated or constant columns, or increase the \
                     covariance prior"
                .to_string(),
        })
}

/// `ln |Σ|` from the lower Cholesky factor `L` of `Σ`.
pub(crate) fn log_det_from_chol(l: &DMatrix<f64>) -> f64 {
    2.0 * l.diagonal().iter().map(|v| v.ln()).sum::<f64>()
}

/// Squared Mahalanobis norm `|L⁻¹ v|²` by forward substitution (no allocation).
pub(crate) fn mahalanobis_sq(l: &DMatrix<f64>, v: &[f64], buf: &mut [f64]) -> f64 {
    let n = v.len();
    let mut acc = 0.0;
    for i in 0..n {
        let mut s = v[i];
        for j in 0..i {
            s -= l[(i, j)] * buf[j];
        }
        let y = s / l[(i, i)];
        buf[i] = y;
        acc += y * y;
    }
    acc
}

/// The lower Cholesky factor of a symmetric matrix (its lower triangle is read), `None` unless
/// it is numerically positive definite: for `d <= 8` unrolled on the stack (the same
/// Cholesky-Crout operations as [`small::cholesky_in_place`]), nalgebra's beyond. Unchecked
/// for non-finite entries (they make a pivot fail or propagate).
pub(crate) fn cholesky_lower_unrolled(m: DMatrix<f64>) -> Option<DMatrix<f64>> {
    match m.nrows() {
        1 => cholesky_fixed::<1>(m),
        2 => cholesky_fixed::<2>(m),
        3 => cholesky_fixed::<3>(m),
        4 => cholesky_fixed::<4>(m),
        5 => cholesky_fixed::<5>(m),
        6 => cholesky_fixed::<6>(m),
        7 => cholesky_fixed::<7>(m),
        8 => cholesky_fixed::<8>(m),
        _ => m.cholesky().map(|c| c.unpack()),
    }
}

/// The lower Cholesky factor of a symmetric `D x D` matrix (its lower triangle is read),
/// computed on the stack (Cholesky-Crout) and written back into `m`'s storage; `None` unless
/// every pivot is finite and positive.
#[allow(clippy::needless_range_loop)]
fn cholesky_fixed<const D: usize>(mut m: DMatrix<f64>) -> Option<DMatrix<f64>> {
    let mut l = [[0.0; D]; D];
    for c in 0..D {
        for r in c..D {
            l[r][c] = m[(r, c)];
        }
    }
    for r in 0..D {
        for c in 0..r {
            let mut s = l[r][c];
            for k in 0..c {
                s -= l[r][k] * l[c][k];
            }
            l[r][c] = s / l[c][c];
        }
        let mut s = l[r][r];
        for k in 0..r {
            s -= l[r][k] * l[r][k];
        }
        if !(s > 0.0 && s < f64::INFINITY) {
            return None;
        }
        l[r][r] = s.sqrt();
    }
    for c in 0..D {
        for r in 0..D {
            m[(r, c)] = if r >= c { l[r][c] } else { 0.0 };
        }
    }
    Some(m)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gamma_known_values() {
        assert!((ln_gamma(1.0)).abs() < 1e-14);
        assert!((ln_gamma(5.0) - 24f64.ln()).abs() < 1e-13);
        assert!((ln_gamma(0.5) - PI.sqrt().ln()).abs() < 1e-14);
        assert!((ln_gamma(100.5) - 361.435_540_467_777_6).abs() < 1e-10);
    }

    #[test]
    fn digamma_known_values() {
        let euler = 0.577_215_664_901_532_9;
        assert!((digamma(1.0) + euler).abs() < 1e-14);
        assert!((digamma(0.5) + euler + 2.0 * 2f64.ln()).abs() < 1e-13);
        // ψ(x + 1) = ψ(x) + 1/x
        for x in [0.01, 0.3, 2.7, 13.0, 250.0] {
            assert!((digamma(x + 1.0) - digamma(x) - 1.0 / x).abs() < 1e-12);
        }
    }

    #[test]
    fn log_sum_exp_is_stable() {
        assert!((log_sum_exp(&[1000.0, 1000.0]) - (1000.0 + 2f64.ln())).abs() < 1e-12);
        assert_eq!(log_sum_exp(&[]), f64::NEG_INFINITY);
    }

    #[test]
    fn log_sum_exp_of_infinities() {
        assert_eq!(log_sum_exp(&[f64::NEG_INFINITY; 3]), f64::NEG_INFINITY);
        assert_eq!(log_sum_exp(&[0.0, f64::INFINITY]), f64::INFINITY);
        assert!((log_sum_exp(&[f64::NEG_INFINITY, 0.0]) - 0.0).abs() < 1e-15);
    }

    fn spd(n: usize) -> DMatrix<f64> {
        let a = DMatrix::from_fn(n, n, |i, j| ((i * 7 + j * 3) % 5) as f64 * 0.3 - 0.6);
        &a * a.transpose() + DMatrix::identity(n, n) * 0.5
    }

    #[test]
    fn cholesky_helpers_agree_with_nalgebra() {
        for n in [1, 3, 8, 9, 12] {
            let s = spd(n);
            let l = cholesky_lower(&s, "test").unwrap();
            assert!((&l * l.transpose() - &s).amax() < 1e-12);
            let lu = cholesky_lower_unrolled(s.clone()).unwrap();
            assert!((&lu - &l).amax() < 1e-13, "n = {n}");
            assert_eq!(lu.upper_triangle(), DMatrix::from_diagonal(&lu.diagonal()));
            let det = s.determinant();
            assert!((log_det_from_chol(&l) - det.ln()).abs() < 1e-10);
            let v: Vec<f64> = (0..n).map(|i| ((i + 1) as f64 * 0.7).sin()).collect();
            let mut buf = vec![0.0; n];
            let want = {
                let v = nalgebra::DVector::from_column_slice(&v);
                v.dot(&s.clone().lu().solve(&v).unwrap())
            };
            assert!((mahalanobis_sq(&l, &v, &mut buf) - want).abs() < 1e-10 * want);
        }
    }

    #[test]
    fn cholesky_lower_errors_are_typed() {
        let indefinite = DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 2.0, 1.0]);
        assert!(matches!(
            cholesky_lower(&indefinite, "here"),
            Err(PolicyError::NotPositiveDefinite { .. })
        ));
        assert!(cholesky_lower_unrolled(indefinite).is_none());
        let nan = DMatrix::from_element(1, 1, f64::NAN);
        assert!(matches!(
            cholesky_lower(&nan, "here"),
            Err(PolicyError::NonFinite { .. })
        ));
        assert!(cholesky_lower_unrolled(nan).is_none());
    }
}
