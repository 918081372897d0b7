//! Identities of products of experts (paper eq. `pog`; Gales & Airey 2006) and of moment
//! matching, checked against explicit-covariance formulas and Monte Carlo.

use approx::assert_relative_eq;
use nalgebra::{DMatrix, DVector};
use policy::gaussian::{Gaussian, product_of_gaussians};
use policy::{GaussianMixture, PolicyError};
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn random_spd(d: usize, rng: &mut ChaCha8Rng) -> DMatrix<f64> {
    let a = DMatrix::from_fn(d, d, |_, _| rng.random_range(-1.0..1.0));
    &a * a.transpose() + DMatrix::identity(d, d) * 0.3
}

fn random_gaussian(d: usize, rng: &mut ChaCha8Rng) -> Gaussian {
    let mean = DVector::from_fn(d, |_, _| rng.random_range(-3.0..3.0));
    Gaussian::new(mean, random_spd(d, rng)).unwrap()
}

fn random_mixture(k: usize, d: usize, rng: &mut ChaCha8Rng) -> GaussianMixture {
    let w = (0..k).map(|_| rng.random_range(0.1..1.0)).collect();
    let c = (0..k).map(|_| random_gaussian(d, rng)).collect();
    GaussianMixture::new(w, c).unwrap()
}

/// The explicit-inverse reference: `Sigma = (sum Sigma_i^{-1})^{-1}`, `mu = Sigma sum Sigma_i^{-1} mu_i`.
fn explicit_product(experts: &[Gaussian]) -> (DVector<f64>, DMatrix<f64>) {
    let d = experts[0].dim();
    let mut lam = DMatrix::zeros(d, d);
    let mut eta = DVector::zeros(d);
    for g in experts {
        let p = g.cov().clone().try_inverse().unwrap();
        eta += &p * g.mean();
        lam += p;
    }
    let cov = lam.try_inverse().unwrap();
    (&cov * eta, cov)
}

/// `log N(x | mu, S)` with an explicit inverse and determinant.
fn explicit_log_normal(x: &DVector<f64>, mu: &DVector<f64>, s: &DMatrix<f64>) -> f64 {
    let diff = x - mu;
    let q = (diff.transpose() * s.clone().try_inverse().unwrap() * &diff)[0];
    -0.5 * (x.len() as f64 * (2.0 * std::f64::consts::PI).ln() + s.determinant().ln() + q)
}

#[test]
fn product_of_three_matches_explicit_formula_and_is_order_independent() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let gs: Vec<_> = (0..3).map(|_| random_gaussian(7, &mut rng)).collect();
    let p = product_of_gaussians(&gs).unwrap();
    let (mu, cov) = explicit_product(&gs);
    assert_relative_eq!(p.mean(), &mu, epsilon = 1e-9);
    assert_relative_eq!(p.cov(), &cov, epsilon = 1e-9);
    let q = product_of_gaussians(&[gs[2].clone(), gs[0].clone(), gs[1].clone()]).unwrap();
    assert_relative_eq!(p.mean(), q.mean(), epsilon = 1e-10);
    assert_relative_eq!(p.cov(), q.cov(), epsilon = 1e-10);
}

#[test]
fn fused_precision_is_the_sum_of_precisions() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let gs: Vec<_> = (0..4).map(|_| random_gaussian(5, &mut rng)).collect();
    let p = product_of_gaussians(&gs).unwrap();
    let sum = gs
        .iter()
        .fold(DMatrix::zeros(5, 5), |a, g| a + g.precision());
    assert_relative_eq!(p.precision(), sum, epsilon = 1e-9);
    // And the pairwise method agrees with the n-ary function.
    let pair = gs[0].product_with(&gs[1]).unwrap();
    let both = product_of_gaussians(&gs[..2]).unwrap();
    assert_relative_eq!(pair.mean(), both.mean(), epsilon = 1e-12);
}

#[test]
fn product_with_identical_gaussian_halves_the_covariance() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let g = random_gaussian(7, &mut rng);
    let p = product_of_gaussians(&[g.clone(), g.clone()]).unwrap();
    assert_relative_eq!(p.mean(), g.mean(), epsilon = 1e-10);
    assert_relative_eq!(p.cov(), &(g.cov() * 0.5), epsilon = 1e-10);
}

#[test]
fn one_component_mixture_times_gaussian_is_the_gaussian_product() {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let (a, b) = (random_gaussian(7, &mut rng), random_gaussian(7, &mut rng));
    let m = GaussianMixture::single(a.clone())
        .product_with_gaussian(&b)
        .unwrap();
    let p = a.product_with(&b).unwrap();
    assert_eq!(m.components().len(), 1);
    assert_relative_eq!(m.weights()[0], 1.0);
    assert_relative_eq!(m.components()[0].mean(), p.mean(), epsilon = 1e-10);
    assert_relative_eq!(m.components()[0].cov(), p.cov(), epsilon = 1e-10);
}

/// Weights `w_i w_j N(mu_i | mu_j, S_i + S_j)`, normalised, with an explicit `S_i + S_j`.
fn brute_force_weights(a: &GaussianMixture, b: &GaussianMixture) -> Vec<f64> {
    let mut w = Vec::new();
    for (wi, gi) in a.weights().iter().zip(a.components()) {
        for (wj, gj) in b.weights().iter().zip(b.components()) {
            let s = gi.cov() + gj.cov();
            w.push(wi * wj * explicit_log_normal(gi.mean(), gj.mean(), &s).exp());
        }
    }
    let total: f64 = w.iter().sum();
    w.iter().map(|v| v / total).collect()
}

#[test]
fn mixture_times_mixture_matches_brute_force() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for d in [1, 3, 7, 9] {
        let a = random_mixture(4, d, &mut rng);
        let b = random_mixture(5, d, &mut rng);
        let p = a.product(&b).unwrap();
        assert_eq!(p.components().len(), 20);
        let w = brute_force_weights(&a, &b);
        for (got, want) in p.weights().iter().zip(&w) {
            assert_relative_eq!(*got, *want, epsilon = 1e-10, max_relative = 1e-8);
        }
        // Component (i, j) is the Gaussian product of a_i and b_j.
        for i in 0..4 {
            for j in 0..5 {
                let (mu, cov) =
                    explicit_product(&[a.components()[i].clone(), b.components()[j].clone()]);
                let c = &p.components()[i * 5 + j];
                assert_relative_eq!(c.mean(), &mu, epsilon = 1e-8);
                assert_relative_eq!(c.cov(), &cov, epsilon = 1e-8);
            }
        }
        // The product density is proportional to the pointwise product of the densities.
        let x = DVector::from_fn(d, |_, _| rng.random_range(-1.0..1.0));
        let y = DVector::from_fn(d, |_, _| rng.random_range(-1.0..1.0));
        let lhs = p.log_pdf(&x) - p.log_pdf(&y);
        let rhs = a.log_pdf(&x) + b.log_pdf(&x) - a.log_pdf(&y) - b.log_pdf(&y);
        assert_relative_eq!(lhs, rhs, epsilon = 1e-8);
    }
}

#[test]
fn mixture_products_are_order_independent() {
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let a = random_mixture(3, 7, &mut rng);
    let b = random_mixture(4, 7, &mut rng);
    let (ab, ba) = (a.product(&b).unwrap(), b.product(&a).unwrap());
    for i in 0..3 {
        for j in 0..4 {
            let (x, y) = (&ab.components()[i * 4 + j], &ba.components()[j * 3 + i]);
            assert_relative_eq!(
                ab.weights()[i * 4 + j],
                ba.weights()[j * 3 + i],
                epsilon = 1e-12
            );
            assert_relative_eq!(x.mean(), y.mean(), epsilon = 1e-10);
        }
    }
    let g = random_gaussian(7, &mut rng);
    let ag = a.product_with_gaussian(&g).unwrap();
    let ga = GaussianMixture::single(g).product(&a).unwrap();
    for k in 0..3 {
        assert_relative_eq!(ag.weights()[k], ga.weights()[k], epsilon = 1e-12);
        assert_relative_eq!(
            ag.components()[k].cov(),
            ga.components()[k].cov(),
            epsilon = 1e-10
        );
    }
}

#[test]
fn weights_far_apart_stay_finite_in_log_space() {
    // Components 1e3 standard deviations apart: the direct weights underflow to 0 / 0.
    let a = GaussianMixture::new(
        vec![0.5, 0.5],
        vec![
            Gaussian::new(DVector::from_vec(vec![0.0]), DMatrix::identity(1, 1)).unwrap(),
            Gaussian::new(DVector::from_vec(vec![1.0]), DMatrix::identity(1, 1)).unwrap(),
        ],
    )
    .unwrap();
    let far = Gaussian::new(DVector::from_vec(vec![2000.0]), DMatrix::identity(1, 1)).unwrap();
    let p = a.product_with_gaussian(&far).unwrap();
    assert!(p.weights().iter().all(|w| w.is_finite()));
    // log w_1 - log w_0 = (2000^2 - 1999^2) / 4 = 999.75 exactly.
    assert_relative_eq!(
        p.log_weights()[1] - p.log_weights()[0],
        999.75,
        epsilon = 1e-8
    );
}

#[test]
fn moment_match_equals_sample_moments() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let m = random_mixture(3, 3, &mut rng);
    let g = m.moment_match();
    let n = 200_000;
    let xs: Vec<_> = (0..n).map(|_| m.sample(&mut rng)).collect();
    let mean = xs.iter().fold(DVector::zeros(3), |a, x| a + x) / n as f64;
    let cov = xs.iter().fold(DMatrix::zeros(3, 3), |a, x| {
        a + (x - &mean) * (x - &mean).transpose()
    }) / n as f64;
    // Entries of the covariance are O(1..10); with n = 2e5 the Monte Carlo standard error is
    // below 0.02 for the mean and 0.05 for the covariance: tolerances 0.05 and 0.12.
    assert_relative_eq!(g.mean(), &mean, epsilon = 0.05);
    assert_relative_eq!(g.cov(), &cov, epsilon = 0.12);
    // A one-component mixture moment-matches to itself.
    let one = GaussianMixture::single(m.components()[0].clone()).moment_match();
    assert_relative_eq!(one.cov(), m.components()[0].cov(), epsilon = 1e-12);
}

#[test]
fn bad_dimensions_and_nan_are_typed_errors() {
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let a = random_mixture(2, 3, &mut rng);
    let b = random_mixture(2, 4, &mut rng);
    assert!(matches!(
        a.product(&b),
        Err(PolicyError::DimensionMismatch { .. })
    ));
    let g4 = random_gaussian(4, &mut rng);
    assert!(matches!(
        a.product_with_gaussian(&g4),
        Err(PolicyError::DimensionMismatch { .. })
    ));
    let g3 = random_gaussian(3, &mut rng);
    assert!(matches!(
        product_of_gaussians(&[g3, g4]),
        Err(PolicyError::DimensionMismatch { .. })
    ));
    let mut mean = DVector::zeros(3);
    mean[1] = f64::NAN;
    assert!(matches!(
        Gaussian::new(mean, DMatrix::identity(3, 3)),
        Err(PolicyError::NonFinite { .. })
    ));
}

#[test]
fn serde_round_trip_of_a_mixture() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let m = random_mixture(3, 2, &mut rng);
    let back: GaussianMixture = serde_json::from_str(&serde_json::to_string(&m).unwrap()).unwrap();
    assert_eq!(back.weights(), m.weights());
    assert_relative_eq!(
        back.components()[2].cov(),
        m.components()[2].cov(),
        epsilon = 1e-15
    );
    assert!(
        serde_json::from_str::<GaussianMixture>(
            r#"{"weights":[-1],"components":[{"mean":[0],"cov":[[1]]}]}"#
        )
        .is_err()
    );
}

fn arb_gaussian(d: usize) -> impl Strategy<Value = Gaussian> {
    (
        prop::collection::vec(-5.0..5.0f64, d),
        prop::collection::vec(-1.0..1.0f64, d * d),
        0.05..2.0f64,
    )
        .prop_map(move |(m, a, ridge)| {
            let a = DMatrix::from_vec(d, d, a);
            let cov = &a * a.transpose() + DMatrix::identity(d, d) * ridge;
            Gaussian::new(DVector::from_vec(m), cov).unwrap()
        })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// Products of Gaussians commute: p(a, b, c) = p(c, a, b).
    #[test]
    fn prop_product_commutes(a in arb_gaussian(4), b in arb_gaussian(4), c in arb_gaussian(4)) {
        let p = product_of_gaussians(&[a.clone(), b.clone(), c.clone()]).unwrap();
        let q = product_of_gaussians(&[c, a, b]).unwrap();
        prop_assert!((p.mean() - q.mean()).amax() < 1e-8 * (1.0 + p.mean().amax()));
        prop_assert!((p.cov() - q.cov()).amax() < 1e-8 * (1.0 + p.cov().amax()));
    }

    /// The fused covariance is below each expert's: x' S x <= x' S_i x for all x (Loewner
    /// order), checked through the smallest eigenvalue of S_i - S.
    #[test]
    fn prop_fusion_reduces_uncertainty(a in arb_gaussian(3), b in arb_gaussian(3)) {
        let p = a.product_with(&b).unwrap();
        for g in [&a, &b] {
            let diff = g.cov() - p.cov();
            let min_eig = diff.symmetric_eigenvalues().min();
            prop_assert!(min_eig > -1e-9 * g.cov().amax());
        }
        prop_assert!(p.entropy() <= a.entropy().min(b.entropy()) + 1e-9);
    }

    /// Mixture x mixture weights sum to one and match the brute-force formula.
    #[test]
    fn prop_mixture_product_weights(a in arb_gaussian(2), b in arb_gaussian(2),
                                    c in arb_gaussian(2), w in 0.05..0.95f64) {
        let m = GaussianMixture::new(vec![w, 1.0 - w], vec![a, b]).unwrap();
        let n = GaussianMixture::single(c);
        let p = m.product(&n).unwrap();
        let bf = brute_force_weights(&m, &n);
        prop_assert!((p.weights().iter().sum::<f64>() - 1.0).abs() < 1e-12);
        for (x, y) in p.weights().iter().zip(&bf) {
            prop_assert!((x - y).abs() < 1e-9);
        }
    }
}
