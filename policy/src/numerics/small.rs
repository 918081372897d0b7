//! Allocation-free kernels for the small dense matrices of a control step (`d <= 8` typically):
//! products into preallocated outputs, an in-place Cholesky factorisation and solve, and a
//! symmetric eigendecomposition on the stack.
//!
//! Why not nalgebra's operators: for run-time-sized (`DMatrix`) operands larger than 5x5,
//! nalgebra's `*` goes through `matrixmultiply`'s packed, blocked GEMM, whose packing and set-up
//! cost several times the 343 multiply-adds of a 7x7 product, and every operator allocates its
//! result. These kernels are the plain triple loops (sums in increasing index order) writing
//! into buffers the caller keeps between calls.

use nalgebra::{DMatrix, DVector, SMatrix, SymmetricEigen};

/// Runs `$fixed` with `$N` a constant equal to `$n` for `$n` in `1..=8`, else `$dynamic`: the
/// fixed-size instance has its short loops unrolled and vectorised, which for these sizes is
/// most of the cost (the run-time-sized loops spend more on their set-up than on the 7 or so
/// multiply-adds of each).
macro_rules! with_const_dim {
    ($n:expr, $N:ident => $fixed:expr, _ => $dynamic:expr) => {
        match $n {
            1 => {
                const $N: usize = 1;
                $fixed
            }
            2 => {
                const $N: usize = 2;
                $fixed
            }
            3 => {
                const $N: usize = 3;
                $fixed
            }
            4 => {
                const $N: usize = 4;
                $fixed
            }
            5 => {
                const $N: usize = 5;
                $fixed
            }
            6 => {
                const $N: usize = 6;
                $fixed
            }
            7 => {
                const $N: usize = 7;
                $fixed
            }
            8 => {
                const $N: usize = 8;
                $fixed
            }
            _ => $dynamic,
        }
    };
}
pub(crate) use with_const_dim;

/// `out = a b` (`out` already `a.nrows() x b.ncols()`).
pub(crate) fn mul_to(a: &DMatrix<f64>, b: &DMatrix<f64>, out: &mut DMatrix<f64>) {
    debug_assert_eq!(a.ncols(), b.nrows());
    debug_assert_eq!(out.shape(), (a.nrows(), b.ncols()));
    let (a_s, b_s, k) = (a.as_slice(), b.as_slice(), b.nrows());
    with_const_dim!(a.nrows(), N => mul_cols::<N>(a_s, b_s, k, out.as_mut_slice()),
        _ => mul_cols_dyn(a_s, a.nrows(), b_s, k, out.as_mut_slice()))
}

/// Column `j` of `a b` is `Σ_k a[:, k] b[k, j]`, accumulated in increasing `k` (`a` has `N`
/// rows, `b` has `k` rows; column-major slices).
fn mul_cols<const N: usize>(a: &[f64], b: &[f64], k: usize, out: &mut [f64]) {
    let a_cols = a.as_chunks::<N>().0;
    for (o, bc) in out.as_chunks_mut::<N>().0.iter_mut().zip(b.chunks_exact(k)) {
        let mut acc = [0.0; N];
        for (ac, &bkj) in a_cols.iter().zip(bc) {
            for (s, &aik) in acc.iter_mut().zip(ac) {
                *s += aik * bkj;
            }
        }
        *o = acc;
    }
}

/// [`mul_cols`] for `n` rows known at run time only.
fn mul_cols_dyn(a: &[f64], n: usize, b: &[f64], k: usize, out: &mut [f64]) {
    for (oc, bc) in out.chunks_exact_mut(n).zip(b.chunks_exact(k)) {
        oc.fill(0.0);
        for (ac, &bkj) in a.chunks_exact(n).zip(bc) {
            for (o, &aik) in oc.iter_mut().zip(ac) {
                *o += aik * bkj;
            }
        }
    }
}

/// `out = aᵀ b` (`out` already `a.ncols() x b.ncols()`): dot products of columns.
pub(crate) fn tr_mul_to(a: &DMatrix<f64>, b: &DMatrix<f64>, out: &mut DMatrix<f64>) {
    debug_assert_eq!(a.nrows(), b.nrows());
    debug_assert_eq!(out.shape(), (a.ncols(), b.ncols()));
    let (a_s, b_s, rows) = (a.as_slice(), b.as_slice(), out.nrows());
    let out = out.as_mut_slice();
    with_const_dim!(a.nrows(), M => {
        let a_cols = a_s.as_chunks::<M>().0;
        for (oc, bc) in out.chunks_exact_mut(rows).zip(b_s.as_chunks::<M>().0) {
            for (o, ac) in oc.iter_mut().zip(a_cols) {
                *o = dot(ac, bc);
            }
        }
    }, _ => {
        let m = a.nrows();
        for (oc, bc) in out.chunks_exact_mut(rows).zip(b_s.chunks_exact(m)) {
            for (o, ac) in oc.iter_mut().zip(a_s.chunks_exact(m)) {
                *o = dot(ac, bc);
            }
        }
    })
}

/// `Σ_i x_i y_i`, summed in increasing `i`.
#[inline(always)]
fn dot(x: &[f64], y: &[f64]) -> f64 {
    x.iter().zip(y).fold(0.0, |s, (a, b)| s + a * b)
}

/// `out = a bᵀ` (`out` already `a.nrows() x b.nrows()`).
pub(crate) fn mul_tr_to(a: &DMatrix<f64>, b: &DMatrix<f64>, out: &mut DMatrix<f64>) {
    debug_assert_eq!(a.ncols(), b.ncols());
    debug_assert_eq!(out.shape(), (a.nrows(), b.nrows()));
    let (n, p) = (a.nrows(), b.nrows());
    let (a_s, b_s) = (a.as_slice(), b.as_slice());
    let out = out.as_mut_slice();
    out.fill(0.0);
    // Column j of the product is Σ_k a[:, k] b[j, k], accumulated in increasing k.
    with_const_dim!(n, N => {
        let out_cols = out.as_chunks_mut::<N>().0;
        for (ac, bc) in a_s.as_chunks::<N>().0.iter().zip(b_s.chunks_exact(p)) {
            for (oc, &bjk) in out_cols.iter_mut().zip(bc) {
                for (o, &aik) in oc.iter_mut().zip(ac) {
                    *o += aik * bjk;
                }
            }
        }
    }, _ => {
        for (ac, bc) in a_s.chunks_exact(n).zip(b_s.chunks_exact(p)) {
            for (oc, &bjk) in out.chunks_exact_mut(n).zip(bc) {
                for (o, &aik) in oc.iter_mut().zip(ac) {
                    *o += aik * bjk;
                }
            }
        }
    })
}

/// `out = a v` (`out` already of length `a.nrows()`).
pub(crate) fn mul_vec_to(a: &DMatrix<f64>, v: &[f64], out: &mut [f64]) {
    debug_assert_eq!(a.ncols(), v.len());
    debug_assert_eq!(out.len(), a.nrows());
    out.fill(0.0);
    for (ac, &vk) in a.as_slice().chunks_exact(a.nrows()).zip(v) {
        for (o, &aik) in out.iter_mut().zip(ac) {
            *o += aik * vk;
        }
    }
}

/// Replaces the lower triangle of the symmetric matrix `a` (its lower triangle is read) by its
/// Cholesky factor `L` (`a = L Lᵀ`) and zeroes the strict upper triangle (Cholesky-Crout, row
/// by row). `false` unless every pivot is positive and finite (`a` is then left partly
/// overwritten).
pub(crate) fn cholesky_in_place(a: &mut DMatrix<f64>) -> bool {
    let n = a.nrows();
    debug_assert_eq!(a.ncols(), n);
    for r in 0..n {
        for c in 0..r {
            let mut s = a[(r, c)];
            for k in 0..c {
                s -= a[(r, k)] * a[(c, k)];
            }
            a[(r, c)] = s / a[(c, c)];
        }
        let mut s = a[(r, r)];
        for k in 0..r {
            s -= a[(r, k)] * a[(r, k)];
        }
        if !(s > 0.0 && s < f64::INFINITY) {
            return false;
        }
        a[(r, r)] = s.sqrt();
        for c in r + 1..n {
            a[(r, c)] = 0.0;
        }
    }
    true
}

/// Solves `L Lᵀ x = b` in place (`b` becomes `x`) with the lower factor of
/// [`cholesky_in_place`].
pub(crate) fn cholesky_solve_in_place(l: &DMatrix<f64>, b: &mut [f64]) {
    let n = l.nrows();
    debug_assert_eq!(b.len(), n);
    // L y = b.
    for r in 0..n {
        let mut s = b[r];
        for k in 0..r {
            s -= l[(r, k)] * b[k];
        }
        b[r] = s / l[(r, r)];
    }
    // Lᵀ x = y.
    for r in (0..n).rev() {
        let mut s = b[r];
        for k in r + 1..n {
            s -= l[(k, r)] * b[k];
        }
        b[r] = s / l[(r, r)];
    }
}

/// The eigendecomposition `m = V diag(values) Vᵀ` of a symmetric matrix, into `values` and
/// `vectors` (same order as nalgebra's [`SymmetricEigen`], unsorted).
///
/// For `n <= 8` the decomposition runs on a stack copy (`SMatrix<f64, n, n>`): the same
/// nalgebra algorithm (Householder tridiagonalisation, implicit symmetric QR) with the same
/// operations in the same order, hence bit-for-bit the result of `m.symmetric_eigen()` (a
/// test checks it), without its dozen heap allocations and with the loops unrolled.
pub(crate) fn symmetric_eigen_into(
    m: &DMatrix<f64>,
    values: &mut DVector<f64>,
    vectors: &mut DMatrix<f64>,
) {
    macro_rules! fixed {
        ($($n:literal)*) => {
            match m.nrows() {
                $($n => {
                    let e = SymmetricEigen::new(SMatrix::<f64, $n, $n>::from_fn(|r, c| m[(r, c)]));
                    values.copy_from(&e.eigenvalues);
                    vectors.copy_from(&e.eigenvectors);
                })*
                _ => {
                    let e = m.clone().symmetric_eigen();
                    values.copy_from(&e.eigenvalues);
                    vectors.copy_from(&e.eigenvectors);
                }
            }
        };
    }
    fixed!(1 2 3 4 5 6 7 8);
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random(r: usize, c: usize, rng: &mut ChaCha8Rng) -> DMatrix<f64> {
        DMatrix::from_fn(r, c, |_, _| rng.random_range(-1.0..1.0))
    }

    #[test]
    fn products_equal_nalgebra() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for (n, k, m) in [(1, 1, 1), (2, 3, 4), (7, 7, 7), (5, 9, 3)] {
            let (a, b) = (random(n, k, &mut rng), random(k, m, &mut rng));
            let mut out = DMatrix::zeros(n, m);
            mul_to(&a, &b, &mut out);
            assert!((&out - &a * &b).amax() < 1e-14);
            let at = a.transpose();
            tr_mul_to(&at, &b, &mut out);
            assert!((&out - &a * &b).amax() < 1e-14);
            let bt = b.transpose();
            mul_tr_to(&a, &bt, &mut out);
            assert!((&out - &a * &b).amax() < 1e-14);
            let v = random(k, 1, &mut rng);
            let mut w = vec![0.0; n];
            mul_vec_to(&a, v.as_slice(), &mut w);
            assert!((DVector::from_vec(w) - &a * &v).amax() < 1e-14);
        }
    }

    #[test]
    fn cholesky_solves_and_rejects_indefinite_matrices() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        for n in [1, 2, 7, 10] {
            let a = random(n, n, &mut rng);
            let s = &a * a.transpose() + DMatrix::identity(n, n) * 0.1;
            let mut l = s.clone();
            assert!(cholesky_in_place(&mut l));
            assert!((&l * l.transpose() - &s).amax() < 1e-13);
            assert_eq!(l.upper_triangle(), DMatrix::from_diagonal(&l.diagonal()));
            let b = random(n, 1, &mut rng);
            let mut x = b.as_slice().to_vec();
            cholesky_solve_in_place(&l, &mut x);
            assert!((&s * DVector::from_vec(x) - &b).amax() < 1e-10);
        }
        let mut indefinite = DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 2.0, 1.0]);
        assert!(!cholesky_in_place(&mut indefinite));
        let mut nan = DMatrix::from_element(1, 1, f64::NAN);
        assert!(!cholesky_in_place(&mut nan));
    }

    #[test]
    fn stack_eigendecomposition_is_bitwise_nalgebras() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for n in 1..=10 {
            for _ in 0..20 {
                let a = random(n, n, &mut rng);
                let m = &a * a.transpose();
                let m = (&m + m.transpose()) * 0.5;
                let want = m.clone().symmetric_eigen();
                let (mut values, mut vectors) = (DVector::zeros(n), DMatrix::zeros(n, n));
                symmetric_eigen_into(&m, &mut values, &mut vectors);
                assert_eq!(values, want.eigenvalues, "n = {n}");
                assert_eq!(vectors, want.eigenvectors, "n = {n}");
            }
        }
    }
}
