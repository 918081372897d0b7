//! The closed-form DARE for integrator dynamics `A = I` with `G = B R⁻¹ B'` positive definite
//! (the maths is in the [`crate::riccati`] docs, "Integrator dynamics: closed form").

use nalgebra::{Cholesky, DMatrix, DVector, Dyn};

use crate::numerics::small;

/// Constant factors of the closed-form DARE solution for `A = I` (see the [`crate::riccati`]
/// docs), with `G = B R⁻¹ B' = L L'`.
#[derive(Debug, Clone)]
pub(crate) struct IntegratorForm {
    /// `L`.
    l: DMatrix<f64>,
    /// `L'`.
    l_t: DMatrix<f64>,
    /// `L⁻¹`.
    l_inv: DMatrix<f64>,
    /// `B' L⁻ᵀ` (`m x n`).
    f: DMatrix<f64>,
    /// `R⁻¹ B' L⁻ᵀ` (`m x n`).
    e: DMatrix<f64>,
}

impl IntegratorForm {
    /// The factors for the dynamics' `A` and `B` if `A = I` exactly and `G` is
    /// well-conditioned positive definite.
    pub(crate) fn new(
        a: &DMatrix<f64>,
        b: &DMatrix<f64>,
        g: &DMatrix<f64>,
        r_chol: &Cholesky<f64, Dyn>,
    ) -> Option<Self> {
        let n = a.nrows();
        if *a != DMatrix::<f64>::identity(n, n) {
            return None;
        }
        let l = g.clone().cholesky()?.unpack();
        let diag = l.diagonal();
        // A nearly singular G (B close to rank deficient) is left to the doubling.
        if diag.min() <= 1e-6 * diag.max() {
            return None;
        }
        let l_inv = l.clone().try_inverse()?;
        let f = b.transpose() * l_inv.transpose();
        let e = r_chol.solve(&f);
        Some(Self {
            l_t: l.transpose(),
            l,
            l_inv,
            f,
            e,
        })
    }

    /// The law for the state cost `Q`, the control cost `r` and the discount `gamma`, into `law`
    /// (sized by [`IntegratorLaw::new`]; no allocation).
    pub(crate) fn solve_into(
        &self,
        q: &DMatrix<f64>,
        r: &DMatrix<f64>,
        gamma: f64,
        law: &mut IntegratorLaw,
    ) {
        // M = L' Q L, symmetrised.
        small::mul_to(q, &self.l, &mut law.nn);
        small::mul_to(&self.l_t, &law.nn, &mut law.m);
        let m = &mut law.m;
        for i in 0..m.nrows() {
            for j in 0..i {
                let v = (m[(i, j)] + m[(j, i)]) * 0.5;
                m[(i, j)] = v;
                m[(j, i)] = v;
            }
        }
        small::symmetric_eigen_into(&law.m, &mut law.eigenvalues, &mut law.v);
        for (x, &m) in law.xs.iter_mut().zip(law.eigenvalues.iter()) {
            *x = integrator_eigenvalue(m.max(0.0), gamma);
        }
        // T = V' L⁻¹, K = (E V) diag(γx / (1 + γx)) T, R + γB'PB = R + (F V) diag(γx) (F V)'.
        small::tr_mul_to(&law.v, &self.l_inv, &mut law.t);
        small::mul_to(&self.e, &law.v, &mut law.ev);
        small::mul_to(&self.f, &law.v, &mut law.fv);
        law.fvx.copy_from(&law.fv);
        for (j, x) in law.xs.iter().enumerate() {
            let gx = gamma * x;
            law.ev.column_mut(j).scale_mut(gx / (1.0 + gx));
            law.fvx.column_mut(j).scale_mut(gx);
        }
        small::mul_to(&law.ev, &law.t, &mut law.gain);
        small::mul_tr_to(&law.fvx, &law.fv, &mut law.h);
        let h = &mut law.h;
        *h += r;
        for i in 0..h.nrows() {
            for j in 0..i {
                let v = 0.5 * (h[(i, j)] + h[(j, i)]);
                h[(i, j)] = v;
                h[(j, i)] = v;
            }
        }
    }

    /// The law for the state cost `Q`, the control cost `r` and the discount `gamma`
    /// (allocating).
    #[cfg(test)]
    fn solve(&self, q: &DMatrix<f64>, r: &DMatrix<f64>, gamma: f64) -> IntegratorLaw {
        let mut law = IntegratorLaw::new(self.f.ncols(), self.f.nrows());
        self.solve_into(q, r, gamma, &mut law);
        law
    }
}

/// The positive root `x` of `x = m + γ x / (1 + γ x)`, i.e. of `γ x² + (1 - γ - γ m) x - m = 0`,
/// for `m >= 0` (an eigenvalue of `L' P L` in the closed form, see the [`crate::riccati`]
/// docs). For `γ = 1` it is `(m + sqrt(m² + 4m)) / 2`, computed with the same operations as
/// before the discount existed; for `b = 1 - γ - γ m > 0` the cancellation-free
/// `2m / (b + sqrt(b² + 4γm))`.
fn integrator_eigenvalue(m: f64, gamma: f64) -> f64 {
    if gamma == 1.0 {
        return 0.5 * (m + (m * m + 4.0 * m).sqrt());
    }
    let b = (1.0 - gamma) - gamma * m;
    let root = (b * b + 4.0 * gamma * m).sqrt();
    if b > 0.0 {
        2.0 * m / (b + root)
    } else {
        (root - b) / (2.0 * gamma)
    }
}

/// The closed-form LQR law for integrator dynamics, with the intermediate products of
/// `IntegratorForm::solve_into`: the policy keeps one and overwrites it at every call, so the
/// closed form allocates nothing.
#[derive(Debug, Clone)]
pub(crate) struct IntegratorLaw {
    /// `K`.
    gain: DMatrix<f64>,
    /// `R + γB'PB`.
    h: DMatrix<f64>,
    /// `T = V' L⁻¹`.
    t: DMatrix<f64>,
    /// The eigenvalues of `X = L' P L`.
    xs: DVector<f64>,
    /// `Q L` (`n x n`).
    nn: DMatrix<f64>,
    /// `M = L' Q L`.
    m: DMatrix<f64>,
    /// The eigenvalues `m_i` of `M`.
    eigenvalues: DVector<f64>,
    /// The eigenvectors `V` of `M`.
    v: DMatrix<f64>,
    /// `E V diag(γx / (1 + γx))` (`m x n`).
    ev: DMatrix<f64>,
    /// `F V` (`m x n`).
    fv: DMatrix<f64>,
    /// `F V diag(γx)` (`m x n`).
    fvx: DMatrix<f64>,
}

impl IntegratorLaw {
    /// Buffers for a state of dimension `n` and a command of dimension `m`.
    pub(crate) fn new(n: usize, m: usize) -> Self {
        Self {
            gain: DMatrix::zeros(m, n),
            h: DMatrix::zeros(m, m),
            t: DMatrix::zeros(n, n),
            xs: DVector::zeros(n),
            nn: DMatrix::zeros(n, n),
            m: DMatrix::zeros(n, n),
            eigenvalues: DVector::zeros(n),
            v: DMatrix::zeros(n, n),
            ev: DMatrix::zeros(m, n),
            fv: DMatrix::zeros(m, n),
            fvx: DMatrix::zeros(m, n),
        }
    }

    /// The gain `K`.
    pub(crate) fn gain(&self) -> &DMatrix<f64> {
        &self.gain
    }

    /// The precision `R + γB'PB`.
    pub(crate) fn precision(&self) -> &DMatrix<f64> {
        &self.h
    }

    /// `P = T' diag(x) T` (only needed for the feedforward when `c != 0`).
    pub(crate) fn value_matrix(&self) -> DMatrix<f64> {
        let mut tx = self.t.clone();
        for (i, x) in self.xs.iter().enumerate() {
            tx.row_mut(i).scale_mut(*x);
        }
        self.t.tr_mul(&tx)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::riccati::solve_dare;
    use crate::riccati::tests::{dare_residual, random_spd};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn integrator_closed_form_equals_the_doubling() {
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        for n in [1, 2, 3, 7] {
            let a = DMatrix::identity(n, n);
            let b = DMatrix::identity(n, n) * 0.01
                + DMatrix::from_fn(n, n, |_, _| rng.random_range(-0.003..0.003));
            let r = random_spd(n, 0.5, &mut rng);
            let r_chol = r.clone().cholesky().unwrap();
            let g = &b * r_chol.solve(&b.transpose());
            let form = IntegratorForm::new(&a, &b, &g, &r_chol).expect("closed form applies");
            // From a tiny to a large state cost (far from and close to the data).
            for scale in [1e-8, 1e-3, 1.0, 1e4] {
                let q = random_spd(n, scale, &mut rng);
                let law = form.solve(&q, &r, 1.0);
                let (p, gain, h) = (law.value_matrix(), law.gain, law.h);
                let p_sda = solve_dare(&a, &g, &q, 1.0).unwrap();
                let err = (&p - &p_sda).amax();
                assert!(
                    err < 1e-8 * p_sda.amax(),
                    "n = {n}, Q scale {scale}: P error {err:e}"
                );
                let res = dare_residual(&a, &b, &q, &r, &p).amax();
                assert!(res < 1e-9 * p.amax().max(q.amax()), "residual {res:e}");
                let h_want = &r + b.transpose() * &p_sda * &b;
                let k_want = h_want
                    .clone()
                    .lu()
                    .solve(&(b.transpose() * &p_sda))
                    .unwrap();
                assert!((&h - &h_want).amax() < 1e-9 * h_want.amax());
                assert!(
                    (&gain - &k_want).amax() < 1e-7 * k_want.amax(),
                    "gain at {scale}"
                );
            }
        }
        // Not for A != I or a rank-deficient B.
        let r = DMatrix::identity(1, 1);
        let r_chol = r.clone().cholesky().unwrap();
        let b = DMatrix::from_row_slice(2, 1, &[0.0, 0.1]);
        let g = &b * r_chol.solve(&b.transpose());
        assert!(IntegratorForm::new(&DMatrix::identity(2, 2), &b, &g, &r_chol).is_none());
    }

    #[test]
    fn discounted_integrator_closed_form_equals_the_doubling() {
        let mut rng = ChaCha8Rng::seed_from_u64(14);
        for n in [1, 3, 4] {
            let a = DMatrix::identity(n, n);
            let b = DMatrix::identity(n, n) * 0.02
                + DMatrix::from_fn(n, n, |_, _| rng.random_range(-0.005..0.005));
            let r = random_spd(n, 1e-2, &mut rng);
            let r_chol = r.clone().cholesky().unwrap();
            let g = &b * r_chol.solve(&b.transpose());
            let form = IntegratorForm::new(&a, &b, &g, &r_chol).expect("closed form applies");
            for gamma in [0.999, 0.98, 0.5, 0.01] {
                for scale in [1e-8, 1e-3, 1.0, 1e4] {
                    let q = random_spd(n, scale, &mut rng);
                    let law = form.solve(&q, &r, gamma);
                    let p = law.value_matrix();
                    let p_sda = solve_dare(&a, &g, &q, gamma).unwrap();
                    let err = (&p - &p_sda).amax();
                    assert!(
                        err < 1e-8 * p_sda.amax(),
                        "n = {n}, gamma {gamma}, Q scale {scale}: P error {err:e}"
                    );
                    let h_want = &r + b.transpose() * &p_sda * &b * gamma;
                    let k_want = h_want
                        .clone()
                        .lu()
                        .solve(&(b.transpose() * &p_sda * gamma))
                        .unwrap();
                    assert!((&law.h - &h_want).amax() < 1e-9 * h_want.amax());
                    assert!(
                        (&law.gain - &k_want).amax() < 1e-7 * k_want.amax(),
                        "gain at gamma {gamma}, scale {scale}"
                    );
                }
            }
        }
        // γ = 1 is the undiscounted root, bit for bit.
        for m in [0.0f64, 1e-12, 0.3, 7.0, 1e9] {
            let x = 0.5 * (m + (m * m + 4.0 * m).sqrt());
            assert_eq!(integrator_eigenvalue(m, 1.0).to_bits(), x.to_bits());
        }
    }
}
