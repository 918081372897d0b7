//! Unit tests of [`super`]: mixtures, their products and their moments.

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

fn random_mixture(k: usize, d: usize, seed: u64) -> GaussianMixture {
    use rand::SeedableRng;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let comps = (0..k)
        .map(|_| {
            let a = DMatrix::from_fn(d, d, |_, _| rng.random_range(-1.0..1.0));
            let cov = &a * a.transpose() + DMatrix::identity(d, d) * 0.3;
            let mean = DVector::from_fn(d, |_, _| rng.random_range(-3.0..3.0));
            Gaussian::new(mean, cov).unwrap()
        })
        .collect();
    let w = (0..k).map(|_| rng.random_range(0.1..1.0)).collect();
    GaussianMixture::new(w, comps).unwrap()
}

/// The fixed-size batched kernel (d <= 8) and the run-time-sized one agree to 1e-12 on
/// everything the product exposes, for every batch remainder (K1 * K2 mod 4) and for
/// d = 9 (where both take the run-time-sized path).
#[test]
fn fixed_size_path_equals_generic_path() {
    for d in 1..=9 {
        for (k1, k2) in [(5, 7), (3, 1), (1, 1), (4, 4), (2, 3), (13, 11)] {
            let a = random_mixture(k1, d, 100 + d as u64);
            let b = random_mixture(k2, d, 200 + d as u64 + k2 as u64);
            let fast = mixture_product_impl(&a, &b.components, &b.log_weights, false).unwrap();
            let slow = mixture_product_impl(&a, &b.components, &b.log_weights, true).unwrap();
            assert_eq!(fast.len(), k1 * k2);
            assert_eq!(slow.len(), k1 * k2);
            let x = DVector::from_fn(d, |r, _| 0.3 * r as f64 - 0.5);
            for (lw_f, lw_s) in fast.log_weights().iter().zip(slow.log_weights()) {
                assert_relative_eq!(lw_f, lw_s, epsilon = 1e-12);
            }
            for (w_f, w_s) in fast.weights().iter().zip(slow.weights()) {
                assert_relative_eq!(w_f, w_s, epsilon = 1e-12);
            }
            for (f, s) in fast.components().iter().zip(slow.components()) {
                assert_relative_eq!(f.mean(), s.mean(), epsilon = 1e-12);
                assert_relative_eq!(f.log_det_cov(), s.log_det_cov(), epsilon = 1e-12);
                assert_relative_eq!(f.precision_ref(), s.precision_ref(), epsilon = 1e-12);
                assert_relative_eq!(f.cov(), s.cov(), epsilon = 1e-12);
                assert_relative_eq!(f.log_pdf(&x), s.log_pdf(&x), epsilon = 1e-12);
            }
            assert_relative_eq!(fast.log_pdf(&x), slow.log_pdf(&x), epsilon = 1e-12);
            // And both equal the explicit pairwise product of Gaussians.
            let last = a.components()[k1 - 1]
                .product_with(&b.components()[k2 - 1])
                .unwrap();
            let f = &fast.components()[k1 * k2 - 1];
            assert_relative_eq!(f.mean(), last.mean(), epsilon = 1e-9);
            assert_relative_eq!(f.cov(), last.cov(), epsilon = 1e-9);
        }
    }
}

/// A sum of precisions that is numerically not positive definite (here: a pivot that
/// overflows to infinity, in the first or only in the last row) is a typed error naming the
/// first such pair, on both paths, for every lane position of the batched kernel.
#[test]
fn overflowing_precision_sums_are_errors_on_both_paths() {
    for d in 1..=9 {
        for row in [0, d - 1] {
            let huge = DMatrix::from_fn(d, d, |r, c| match (r == c, r == row) {
                (true, true) => 1e308,
                (true, false) => 1.0,
                _ => 0.0,
            });
            let ok = || Gaussian::from_precision(DVector::zeros(d), DMatrix::identity(d, d));
            let big = || Gaussian::from_precision(DVector::zeros(d), huge.clone());
            for k in 1..=5 {
                // Only pair (k, 0) overflows: left component k and right component 0 are big.
                let left: Vec<_> = (0..=k)
                    .map(|i| if i == k { big() } else { ok() }.unwrap())
                    .collect();
                let right = vec![big().unwrap(), ok().unwrap()];
                let a = GaussianMixture::new(vec![1.0; k + 1], left).unwrap();
                for generic in [false, true] {
                    let err = mixture_product_impl(&a, &right, &[0.0, 0.0], generic)
                        .expect_err("1e308 + 1e308 overflows");
                    let msg = err.to_string();
                    assert!(
                        matches!(err, PolicyError::NotPositiveDefinite { .. }),
                        "{msg}"
                    );
                    assert!(msg.contains(&format!("components {k} and 0")), "{msg}");
                }
            }
        }
    }
}

/// The components of a product keep their mean and packed precision factor in a shared
/// buffer; every method agrees with the same Gaussian built from its mean and precision.
#[test]
fn shared_components_behave_as_owned_gaussians() {
    use rand::SeedableRng;
    for d in [1, 3, 7, 9] {
        let a = random_mixture(3, d, 300 + d as u64);
        let b = random_mixture(2, d, 400 + d as u64);
        let prod = a.product(&b).unwrap();
        // A product of products reads packed factors in `prepare`.
        let again = prod.product(&a).unwrap();
        for c in prod.components().iter().chain(again.components()) {
            let own = Gaussian::from_precision(c.mean().clone(), c.precision()).unwrap();
            assert_eq!(c.dim(), d);
            assert_eq!(c.mean_slice(), own.mean().as_slice());
            assert_relative_eq!(c.log_det_cov(), own.log_det_cov(), epsilon = 1e-10);
            assert_relative_eq!(c.cov(), own.cov(), epsilon = 1e-10);
            let x = DVector::from_fn(d, |r, _| 0.2 * r as f64 - 0.4);
            assert_relative_eq!(c.mahalanobis_sq(&x), own.mahalanobis_sq(&x), epsilon = 1e-9);
            assert_relative_eq!(c.log_pdf(&x), own.log_pdf(&x), epsilon = 1e-9);
            let mut r1 = rand_chacha::ChaCha8Rng::seed_from_u64(5);
            let mut r2 = rand_chacha::ChaCha8Rng::seed_from_u64(5);
            assert_relative_eq!(c.sample(&mut r1), own.sample(&mut r2), epsilon = 1e-9);
            let dims: &[usize] = if d > 1 { &[d - 1, 0] } else { &[0] };
            let (m, m_own) = (c.marginal(dims).unwrap(), own.marginal(dims).unwrap());
            assert_relative_eq!(m.mean(), m_own.mean());
            assert_relative_eq!(m.cov(), m_own.cov(), epsilon = 1e-10);
            let json = serde_json::to_string(c).unwrap();
            let back: Gaussian = serde_json::from_str(&json).unwrap();
            assert_relative_eq!(back.mean(), c.mean());
            assert_relative_eq!(back.cov(), c.cov(), epsilon = 1e-10);
        }
        // Debug shows a component's own entries, not the whole shared buffer.
        let fresh = a.product(&b).unwrap();
        let dbg = format!("{:?}", fresh.components()[1]);
        assert!(dbg.matches(',').count() < shared_len(d) + 10, "{dbg}");
    }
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
