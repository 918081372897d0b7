//! The variational BGMM against scikit-learn's `BayesianGaussianMixture` (version 1.9.1,
//! `covariance_type='full'`, reg_covar 1e-6), both weight priors, on the committed datasets of
//! `fixtures/bgmm_sklearn.json` (made by `fixtures/make_fixtures.py`).
//!
//! Both sides start from the same one-hot responsibilities and run exactly `max_iter`
//! iterations (`tol = 0`). Tolerance: 1e-6 relative (plus 1e-9 absolute) on weights, means,
//! covariances, degrees of freedom, mean precisions, weight concentrations and the lower bound.

use nalgebra::{DMatrix, DVector};
use policy::bgmm::{BgmmParams, CovPrior, WeightPrior};
use serde_json::Value;

const REL: f64 = 1e-6;
const ABS: f64 = 1e-9;

mod fixture_json;
use fixture_json::{mat, vec_f};

fn fixtures() -> Value {
    fixture_json::read(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/bgmm_sklearn.json"
    ))
}

fn close(what: &str, got: f64, want: f64) {
    assert!(
        (got - want).abs() <= ABS + REL * want.abs(),
        "{what}: got {got}, scikit-learn {want} (diff {:e})",
        (got - want).abs()
    );
}

#[test]
fn fixtures_record_the_sklearn_version() {
    assert_eq!(fixtures()["sklearn_version"].as_str().unwrap(), "1.9.1");
}

#[test]
fn matches_sklearn_on_all_cases() {
    let fx = fixtures();
    let cases = fx["cases"].as_array().unwrap();
    assert_eq!(cases.len(), 4);
    let mut seen_dp = false;
    let mut seen_dd = false;
    for c in cases {
        let name = c["name"].as_str().unwrap();
        let data = mat(&c["data"]);
        let k = c["k"].as_u64().unwrap() as usize;
        let labels: Vec<usize> = c["init_labels"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_u64().unwrap() as usize)
            .collect();
        let mut resp = DMatrix::zeros(data.nrows(), k);
        for (i, &l) in labels.iter().enumerate() {
            resp[(i, l)] = 1.0;
        }
        let prior = match c["prior_type"].as_str().unwrap() {
            "dirichlet_process" => {
                seen_dp = true;
                WeightPrior::DirichletProcess
            }
            _ => {
                seen_dd = true;
                WeightPrior::DirichletDistribution
            }
        };
        let mut p = BgmmParams::new(k)
            .weight_prior(prior)
            .alpha0(c["alpha0"].as_f64().unwrap())
            .kappa0(c["kappa0"].as_f64().unwrap())
            .nu0(c["nu0"].as_f64().unwrap())
            .tol(0.0)
            .max_iter(c["max_iter"].as_u64().unwrap() as usize);
        // Defaults (data mean, empirical covariance) are used where scikit-learn used its own.
        if c["covariance_prior_given"].as_bool().unwrap() {
            p = p.cov_prior(CovPrior::Matrix(mat(&c["covariance_prior"])));
        }
        if c["mean_prior_given"].as_bool().unwrap() {
            p = p.mean_prior(DVector::from_vec(vec_f(&c["mean_prior"])));
        }
        let m = p
            .check()
            .unwrap()
            .fit_from_responsibilities(&data, &resp)
            .unwrap();
        assert_eq!(m.n_iter(), c["max_iter"].as_u64().unwrap() as usize);
        // The resolved priors agree (checks the defaults too).
        for (j, w) in vec_f(&c["mean_prior"]).iter().enumerate() {
            close(&format!("{name} mean_prior[{j}]"), m.mean_prior()[j], *w);
        }
        let t0 = mat(&c["covariance_prior"]);
        for (g, w) in m.cov_prior().iter().zip(t0.iter()) {
            close(&format!("{name} covariance_prior"), *g, *w);
        }
        for (k_, (g, w)) in m.weights().iter().zip(vec_f(&c["weights"])).enumerate() {
            close(&format!("{name} weights[{k_}]"), *g, w);
        }
        for (k_, (g, w)) in m
            .degrees_of_freedom()
            .iter()
            .zip(vec_f(&c["degrees_of_freedom"]))
            .enumerate()
        {
            close(&format!("{name} dof[{k_}]"), *g, w);
        }
        for (k_, (g, w)) in m
            .mean_precision()
            .iter()
            .zip(vec_f(&c["mean_precision"]))
            .enumerate()
        {
            close(&format!("{name} mean_precision[{k_}]"), *g, w);
        }
        let (a, b) = m.weight_concentration();
        for (g, w) in a.iter().zip(vec_f(&c["weight_concentration_a"])) {
            close(&format!("{name} weight_concentration a"), *g, w);
        }
        assert_eq!(b.len(), vec_f(&c["weight_concentration_b"]).len());
        for (g, w) in b.iter().zip(vec_f(&c["weight_concentration_b"])) {
            close(&format!("{name} weight_concentration b"), *g, w);
        }
        let means = mat(&c["means"]);
        for (k_, mk) in m.means().iter().enumerate() {
            for j in 0..data.ncols() {
                close(&format!("{name} means[{k_}][{j}]"), mk[j], means[(k_, j)]);
            }
        }
        let covs: Vec<DMatrix<f64>> = c["covariances"]
            .as_array()
            .unwrap()
            .iter()
            .map(mat)
            .collect();
        for (k_, (g, w)) in m.covariances().iter().zip(&covs).enumerate() {
            for (x, y) in g.iter().zip(w.iter()) {
                close(&format!("{name} covariances[{k_}]"), *x, *y);
            }
        }
        close(
            &format!("{name} lower_bound"),
            m.lower_bound(),
            c["lower_bound"].as_f64().unwrap(),
        );
    }
    assert!(seen_dp && seen_dd);
}

#[test]
fn kmeans_init_fit_finds_the_three_clusters() {
    let fx = fixtures();
    let data = mat(&fx["cases"][0]["data"]);
    let m = BgmmParams::new(6)
        .n_init(3)
        .seed(7)
        .check()
        .unwrap()
        .fit(&data)
        .unwrap();
    let big: Vec<f64> = m.weights().into_iter().filter(|w| *w > 0.05).collect();
    assert_eq!(big.len(), 3, "weights {:?}", m.weights());
    for w in big {
        assert!((w - 1.0 / 3.0).abs() < 0.03);
    }
    // Same seed, same model.
    let m2 = BgmmParams::new(6)
        .n_init(3)
        .seed(7)
        .check()
        .unwrap()
        .fit(&data)
        .unwrap();
    assert_eq!(m.lower_bound(), m2.lower_bound());
    assert!(m.converged());
}

#[test]
fn more_restarts_never_lower_the_bound() {
    let fx = fixtures();
    let data = mat(&fx["cases"][2]["data"]);
    let one = BgmmParams::new(6)
        .seed(3)
        .check()
        .unwrap()
        .fit(&data)
        .unwrap();
    let five = BgmmParams::new(6)
        .seed(3)
        .n_init(5)
        .check()
        .unwrap()
        .fit(&data)
        .unwrap();
    // The first restart of both uses the same generator state.
    assert!(five.lower_bound() >= one.lower_bound() - 1e-9);
}

/// `sample_weight = 1/m` on data in which every point appears `m` times is the fit of the
/// data without the copies (the tempered likelihood counts each copy for `1/m`): same
/// weights, means, covariances, degrees of freedom and mean precisions, from the same
/// initial responsibilities.
#[test]
fn a_sample_weight_of_one_over_m_undoes_m_copies_of_each_point() {
    let fx = fixtures();
    let data = mat(&fx["cases"][0]["data"]);
    let (n, d) = data.shape();
    let m = 4;
    let copies = DMatrix::from_fn(n * m, d, |i, j| data[(i / m, j)]);
    let k = 3;
    // One-hot initial responsibilities from the first coordinate's terciles.
    let mut sorted: Vec<f64> = data.column(0).iter().copied().collect();
    sorted.sort_by(f64::total_cmp);
    let (a, b) = (sorted[n / 3], sorted[2 * n / 3]);
    let label = |x: f64| usize::from(x > a) + usize::from(x > b);
    let resp = DMatrix::from_fn(n, k, |i, c| f64::from(u8::from(label(data[(i, 0)]) == c)));
    let resp_copies = DMatrix::from_fn(n * m, k, |i, c| resp[(i / m, c)]);
    let params = || {
        BgmmParams::new(k)
            .weight_prior(WeightPrior::DirichletProcess)
            .alpha0(1.0)
            .kappa0(0.01)
            .cov_prior(CovPrior::Isotropic(0.5))
            .tol(0.0)
            .max_iter(30)
    };
    let plain = params()
        .check()
        .unwrap()
        .fit_from_responsibilities(&data, &resp)
        .unwrap();
    let weighted = params()
        .sample_weight(1.0 / m as f64)
        .check()
        .unwrap()
        .fit_from_responsibilities(&copies, &resp_copies)
        .unwrap();
    let unweighted = params()
        .check()
        .unwrap()
        .fit_from_responsibilities(&copies, &resp_copies)
        .unwrap();
    for c in 0..k {
        close("weight", weighted.weights()[c], plain.weights()[c]);
        close(
            "dof",
            weighted.degrees_of_freedom()[c],
            plain.degrees_of_freedom()[c],
        );
        close(
            "kappa",
            weighted.mean_precision()[c],
            plain.mean_precision()[c],
        );
        for (g, w) in weighted.means()[c].iter().zip(plain.means()[c].iter()) {
            close("mean", *g, *w);
        }
        for (g, w) in weighted.covariances()[c]
            .iter()
            .zip(plain.covariances()[c].iter())
        {
            close("covariance", *g, *w);
        }
    }
    close("lower bound", weighted.lower_bound(), plain.lower_bound());
    // Without the weight, the copies count m times: m times the degrees of freedom gained.
    let gained = |g: &policy::BayesianGmm, c: usize| g.degrees_of_freedom()[c] - (d as f64 + 2.0);
    for c in 0..k {
        let want = m as f64 * gained(&plain, c);
        assert!(
            (gained(&unweighted, c) - want).abs() < 1e-6 * want.max(1.0),
            "component {c}: {} vs {want}",
            gained(&unweighted, c)
        );
    }
    // A weight outside (0, 1] is refused with a message.
    for w in [0.0, -1.0, 1.5, f64::NAN] {
        let e = params().sample_weight(w).check().unwrap_err().to_string();
        assert!(e.contains("sample_weight"), "{e}");
    }
}
