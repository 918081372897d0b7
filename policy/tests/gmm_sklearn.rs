//! The EM Gaussian mixture against scikit-learn 1.9.1 (`GaussianMixture`, `covariance_type =
//! "full"`, NumPy 2.4.6), fixture made by `tests/fixtures/make_gmm_fixtures.py`.
//!
//! Both sides start from the same weights, means and covariances (sklearn: `weights_init`,
//! `means_init`, `precisions_init = inv(covariances)`), so EM is deterministic on both sides.
//! Tolerance: 1e-8 absolute on weights, means and covariances (the two implementations differ
//! only by floating-point rounding), 1e-9 on the mean log-likelihood; the iteration count and
//! the convergence flag must be equal.

use approx::assert_abs_diff_eq;
use nalgebra::{DMatrix, DVector};
use policy::gaussian::Gaussian;
use policy::{GaussianMixture, GmmParams};
use serde_json::Value;

fn matrix(v: &Value) -> DMatrix<f64> {
    let rows: Vec<Vec<f64>> = serde_json::from_value(v.clone()).unwrap();
    DMatrix::from_fn(rows.len(), rows[0].len(), |i, j| rows[i][j])
}

fn fixture() -> Value {
    let text = include_str!("fixtures/gmm_sklearn.json");
    serde_json::from_str(text).unwrap()
}

fn init_mixture(f: &Value) -> GaussianMixture {
    let w: Vec<f64> = serde_json::from_value(f["init"]["weights"].clone()).unwrap();
    let means = matrix(&f["init"]["means"]);
    let covs = f["init"]["covariances"].as_array().unwrap();
    let comps = (0..w.len())
        .map(|k| {
            Gaussian::new(
                DVector::from_iterator(means.ncols(), means.row(k).iter().copied()),
                matrix(&covs[k]),
            )
            .unwrap()
        })
        .collect();
    GaussianMixture::new(w, comps).unwrap()
}

fn check_case(name: &str) {
    let f = fixture();
    assert_eq!(f["sklearn_version"], "1.9.1");
    let data = matrix(&f["data"]);
    let case = &f["cases"][name];
    let gmm = GmmParams::new(3)
        .tol(case["tol"].as_f64().unwrap())
        .max_iter(case["max_iter"].as_u64().unwrap() as usize)
        .reg_covar(f["reg_covar"].as_f64().unwrap())
        .check()
        .unwrap()
        .fit_from_init(&data, &init_mixture(&f))
        .unwrap();
    assert_eq!(
        gmm.n_iter() as u64,
        case["n_iter"].as_u64().unwrap(),
        "{name}"
    );
    assert_eq!(
        gmm.converged(),
        case["converged"].as_bool().unwrap(),
        "{name}"
    );
    assert_abs_diff_eq!(
        gmm.lower_bound(),
        case["lower_bound"].as_f64().unwrap(),
        epsilon = 1e-9
    );
    assert_abs_diff_eq!(
        gmm.score(&data).unwrap(),
        case["score"].as_f64().unwrap(),
        epsilon = 1e-9
    );
    let w: Vec<f64> = serde_json::from_value(case["weights"].clone()).unwrap();
    let means = matrix(&case["means"]);
    let covs = case["covariances"].as_array().unwrap();
    for (k, c) in gmm.mixture().components().iter().enumerate() {
        assert_abs_diff_eq!(gmm.mixture().weights()[k], w[k], epsilon = 1e-8);
        let m = DVector::from_iterator(3, means.row(k).iter().copied());
        assert_abs_diff_eq!(c.mean(), &m, epsilon = 1e-8);
        assert_abs_diff_eq!(c.cov(), &matrix(&covs[k]), epsilon = 1e-8);
    }
}

#[test]
fn em_matches_sklearn_for_a_fixed_number_of_iterations() {
    check_case("fixed_iters");
}

#[test]
fn em_matches_sklearn_stopping_rule() {
    check_case("converged");
}

#[test]
fn kmeans_initialised_fit_reaches_sklearn_optimum() {
    // From k-means++ instead of the fixture's initial parameters, a converged fit on these
    // three well-separated clusters reaches the same mean log-likelihood as sklearn's
    // converged fit, to within sklearn's stopping tolerance (1e-3).
    let f = fixture();
    let data = matrix(&f["data"]);
    let gmm = GmmParams::new(3)
        .n_init(3)
        .seed(5)
        .check()
        .unwrap()
        .fit(&data)
        .unwrap();
    let want = f["cases"]["converged"]["score"].as_f64().unwrap();
    assert_abs_diff_eq!(gmm.score(&data).unwrap(), want, epsilon = 2e-3);
}
