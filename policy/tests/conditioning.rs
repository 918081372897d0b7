//! Student-t densities and conditioning against SciPy/NumPy references
//! (`fixtures/bgmm_sklearn.json`, scipy 1.17.1 `multivariate_t`), closed-form identities,
//! Monte Carlo moment checks (fixed seeds), the Dirichlet-process reversion to the prior far
//! from the data, the Jacobian against finite differences, and model files (through `lfd_data`).

use lfd_data::{FileKind, decode_file, encode_file, load_file, save_file};
use nalgebra::{DMatrix, DVector};
use policy::bgmm::{
    BayesianGmm, BgmmParams, Conditioner, CovPrior, MAX_T_VARIANCE_FACTOR, WeightPrior,
};
use policy::{PolicyError, StudentT};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde_json::Value;

mod fixture_json;
use fixture_json::{mat, vec_f};

fn fixtures() -> Value {
    fixture_json::read(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/bgmm_sklearn.json"
    ))
}
fn close(what: &str, got: f64, want: f64, rel: f64) {
    assert!(
        (got - want).abs() <= 1e-9 + rel * want.abs(),
        "{what}: got {got}, want {want} (diff {:e})",
        (got - want).abs()
    );
}

/// The fixture case `idx` fitted exactly as scikit-learn was.
fn fixture_model(fx: &Value, idx: usize) -> (BayesianGmm, DMatrix<f64>) {
    let c = &fx["cases"][idx];
    let data = mat(&c["data"]);
    let k = c["k"].as_u64().unwrap() as usize;
    let mut resp = DMatrix::zeros(data.nrows(), k);
    for (i, l) in c["init_labels"].as_array().unwrap().iter().enumerate() {
        resp[(i, l.as_u64().unwrap() as usize)] = 1.0;
    }
    let prior = if c["prior_type"] == "dirichlet_process" {
        WeightPrior::DirichletProcess
    } else {
        WeightPrior::DirichletDistribution
    };
    let mut p = BgmmParams::new(k)
        .weight_prior(prior)
        .alpha0(c["alpha0"].as_f64().unwrap())
        .kappa0(c["kappa0"].as_f64().unwrap())
        .nu0(c["nu0"].as_f64().unwrap())
        .tol(0.0)
        .max_iter(c["max_iter"].as_u64().unwrap() as usize);
    if c["covariance_prior_given"].as_bool().unwrap() {
        p = p.cov_prior(CovPrior::Matrix(mat(&c["covariance_prior"])));
    }
    if c["mean_prior_given"].as_bool().unwrap() {
        p = p.mean_prior(DVector::from_vec(vec_f(&c["mean_prior"])));
    }
    (
        p.check()
            .unwrap()
            .fit_from_responsibilities(&data, &resp)
            .unwrap(),
        data,
    )
}

fn fixture_t(fx: &Value) -> StudentT {
    let t = &fx["student_t"];
    StudentT::new(
        t["nu"].as_f64().unwrap(),
        DVector::from_vec(vec_f(&t["mean"])),
        mat(&t["scale"]),
    )
    .unwrap()
}

#[test]
fn student_t_log_pdf_and_marginal_match_scipy() {
    let fx = fixtures();
    let f = &fx["student_t"];
    let t = fixture_t(&fx);
    let pts = mat(&f["points"]);
    let dims: Vec<usize> = vec_f(&f["marginal_dims"])
        .iter()
        .map(|v| *v as usize)
        .collect();
    let marg = t.marginal(&dims).unwrap();
    for (i, (lp, mlp)) in vec_f(&f["logpdf"])
        .iter()
        .zip(vec_f(&f["marginal_logpdf"]))
        .enumerate()
    {
        let z = pts.row(i).transpose();
        close("logpdf", t.log_pdf(&z), *lp, 1e-12);
        let zm = DVector::from_fn(dims.len(), |j, _| z[dims[j]]);
        close("marginal logpdf", marg.log_pdf(&zm), mlp, 1e-12);
    }
}

#[test]
fn student_t_conditional_matches_numpy_and_scipy() {
    let fx = fixtures();
    let f = &fx["student_t"];
    let t = fixture_t(&fx);
    let inputs: Vec<usize> = vec_f(&f["cond_inputs"])
        .iter()
        .map(|v| *v as usize)
        .collect();
    let x = DVector::from_vec(vec_f(&f["cond_x"]));
    let c = t.condition(&inputs, &x).unwrap();
    close("cond nu", c.nu(), f["cond_nu"].as_f64().unwrap(), 1e-14);
    for (g, w) in c.mean().iter().zip(vec_f(&f["cond_mean"])) {
        close("cond mean", *g, w, 1e-12);
    }
    for (g, w) in c.scale().iter().zip(mat(&f["cond_scale"]).iter()) {
        close("cond scale", *g, *w, 1e-12);
    }
    let ys = mat(&f["cond_points"]);
    for (i, lp) in vec_f(&f["cond_logpdf"]).iter().enumerate() {
        close("cond logpdf", c.log_pdf(&ys.row(i).transpose()), *lp, 1e-12);
    }
}

#[test]
fn single_component_conditioner_equals_closed_form() {
    let fx = fixtures();
    let f = &fx["student_t"];
    let t = fixture_t(&fx);
    let inputs = [1usize, 3];
    let x = vec_f(&f["cond_x"]);
    let closed = t.condition(&inputs, &DVector::from_vec(x.clone())).unwrap();
    let cond = Conditioner::from_student_t(&t, &inputs).unwrap();
    assert_eq!(cond.output_dims(), &[0, 2]);
    let c = cond.condition(&x).unwrap();
    assert_eq!(c.weights(), &[1.0]);
    close("nu", c.component_nu(0), closed.nu(), 1e-15);
    for (g, w) in c.component_mean(0).iter().zip(closed.mean().iter()) {
        close("mean", *g, *w, 1e-12);
    }
    for (g, w) in c.component_scale(0).iter().zip(closed.scale().iter()) {
        close("scale", *g, *w, 1e-12);
    }
    // ln p(x) is the marginal density of the inputs.
    let marg = t.marginal(&inputs).unwrap();
    close(
        "log_px",
        c.log_px(),
        marg.log_pdf(&DVector::from_vec(x)),
        1e-12,
    );
    // The moment match of one component is its mean and ν/(ν-2) Σ.
    let cov = closed.covariance().unwrap();
    for (g, w) in c.covariance().iter().zip(cov.iter()) {
        close("cov", *g, *w, 1e-12);
    }
    assert!(!c.covariance_capped());
}

#[test]
fn fitted_model_conditionals_match_numpy() {
    let fx = fixtures();
    for cset in fx["conditionals"].as_array().unwrap() {
        let name = cset["case"].as_str().unwrap();
        let idx = fx["cases"]
            .as_array()
            .unwrap()
            .iter()
            .position(|c| c["name"] == name)
            .unwrap();
        let (m, _) = fixture_model(&fx, idx);
        let inputs: Vec<usize> = vec_f(&cset["inputs"]).iter().map(|v| *v as usize).collect();
        let cond = m.conditioner(&inputs).unwrap();
        for q in cset["queries"].as_array().unwrap() {
            let x = vec_f(&q["x"]);
            let c = cond.condition(&x).unwrap();
            close(
                &format!("{name} log_px at {x:?}"),
                c.log_px(),
                q["log_px"].as_f64().unwrap(),
                1e-6,
            );
            for (g, w) in c.weights().iter().zip(vec_f(&q["weights"])) {
                assert!((g - w).abs() < 1e-6, "{name} weights at {x:?}: {g} vs {w}");
            }
            for (g, w) in c.mean().iter().zip(vec_f(&q["mean"])) {
                close(&format!("{name} mean at {x:?}"), *g, w, 1e-6);
            }
            for (g, w) in c.covariance().iter().zip(mat(&q["cov"]).iter()) {
                close(&format!("{name} cov at {x:?}"), *g, *w, 1e-6);
            }
            assert!(c.entropy().unwrap().is_finite());
        }
    }
}

#[test]
fn moment_match_has_the_mixture_moments_monte_carlo() {
    let fx = fixtures();
    let (m, _) = fixture_model(&fx, 2);
    let cond = m.conditioner(&[0, 1]).unwrap();
    // Between clusters: a genuinely multimodal conditional.
    // The grid point where the conditional is most evenly split between two components.
    let second = |x: &[f64]| {
        let mut w = cond.condition(x).unwrap().weights().to_vec();
        w.sort_by(|a, b| b.total_cmp(a));
        w[1]
    };
    let mut best = [0.0, 0.0];
    for i in 0..=36 {
        for j in 0..=36 {
            let x = [-2.0 + 0.25 * i as f64, -2.0 + 0.25 * j as f64];
            if second(&x) > second(&best) {
                best = x;
            }
        }
    }
    let c = cond.condition(&best).unwrap();
    assert!(
        c.weights().iter().filter(|w| **w > 0.05).count() >= 2,
        "{:?}",
        c.weights()
    );
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let n = 200_000;
    let dy = 2;
    let mut mean = DVector::zeros(dy);
    let mut second = DMatrix::zeros(dy, dy);
    for _ in 0..n {
        let y = c.sample(&mut rng);
        mean += &y;
        second += &y * y.transpose();
    }
    mean /= n as f64;
    let cov = second / n as f64 - &mean * mean.transpose();
    let mm = c.moment_match().unwrap();
    let sd = mm.cov().diagonal().map(f64::sqrt);
    for i in 0..dy {
        assert!(
            (mean[i] - mm.mean()[i]).abs() < 5.0 * sd[i] / (n as f64).sqrt() + 1e-3,
            "mean {i}"
        );
        for j in 0..dy {
            let tol = 0.02 * sd[i] * sd[j];
            assert!(
                (cov[(i, j)] - mm.cov()[(i, j)]).abs() < tol,
                "cov {i},{j}: {} vs {}",
                cov[(i, j)],
                mm.cov()[(i, j)]
            );
        }
    }
    // The per-component Gaussian mixture has the same two moments.
    let gm = c.gaussian_mixture().unwrap();
    let g = gm.moment_match();
    for (a, b) in g.mean().iter().zip(mm.mean().iter()) {
        close("gm mean", *a, *b, 1e-9);
    }
    for (a, b) in g.cov().iter().zip(mm.cov().iter()) {
        close("gm cov", *a, *b, 1e-9);
    }
    let h = 0.5
        * (mm.cov() * (2.0 * std::f64::consts::PI * std::f64::consts::E))
            .determinant()
            .ln();
    close("entropy", c.entropy().unwrap(), h, 1e-10);
}

#[test]
fn dp_conditional_far_away_is_finite_and_reverts_to_the_prior() {
    let fx = fixtures();
    let (m, data) = fixture_model(&fx, 0);
    let cond = m.conditioner(&[0]).unwrap();
    let sd = {
        let col = data.column(0);
        let mu = col.mean();
        (col.iter().map(|v| (v - mu).powi(2)).sum::<f64>() / col.len() as f64).sqrt()
    };
    let prior = Conditioner::from_student_t(&m.prior_predictive().unwrap(), &[0]).unwrap();
    for far in [30.0, 100.0, 1000.0] {
        let x = [far * sd];
        let c = cond.condition(&x).unwrap();
        let p = prior.condition(&x).unwrap();
        assert!(c.log_px().is_finite() && c.mean()[0].is_finite());
        assert!(c.covariance().iter().all(|v| v.is_finite()));
        assert!(c.jacobian().iter().all(|v| v.is_finite()));
        let prior_weight = *c.weights().last().unwrap();
        let gap = ((c.mean()[0] - p.mean()[0]) / p.covariance()[(0, 0)].sqrt()).abs()
            + (c.covariance()[(0, 0)] / p.covariance()[(0, 0)] - 1.0).abs();
        assert!(
            gap < 0.05,
            "conditional at {far} sd is not prior-like: gap {gap}"
        );
        if far == 1000.0 {
            // All weight is on the prior component and on the empty (prior-like) ones.
            let nu0 = m.hyperparameters().2;
            let fitted: f64 = (0..m.n_components())
                .filter(|&k| m.degrees_of_freedom()[k] - nu0 > 1.0)
                .map(|k| c.weights()[k])
                .sum();
            assert!(
                fitted < 1e-3 && prior_weight > 0.0,
                "weight on fitted components {fitted}"
            );
            assert!(gap < 0.01, "gap {gap}");
        }
    }
    // Near the data it is not the prior.
    let c = cond.condition(&[data[(0, 0)]]).unwrap();
    let p = prior.condition(&[data[(0, 0)]]).unwrap();
    assert!(c.covariance()[(0, 0)] < 0.5 * p.covariance()[(0, 0)]);
}

#[test]
fn jacobian_matches_finite_differences() {
    let fx = fixtures();
    let (m, _) = fixture_model(&fx, 2);
    let cond = m.conditioner(&[0, 1]).unwrap();
    for x in [[0.3, -0.2], [2.5, 4.0], [5.0, 4.5], [20.0, -10.0]] {
        let c = cond.condition(&x).unwrap();
        let j = c.jacobian();
        let h = 1e-6;
        for s in 0..2 {
            let mut xp = x;
            let mut xm = x;
            xp[s] += h;
            xm[s] -= h;
            let mp = cond.condition(&xp).unwrap().mean().to_vec();
            let mm = cond.condition(&xm).unwrap().mean().to_vec();
            for r in 0..2 {
                let fd = (mp[r] - mm[r]) / (2.0 * h);
                assert!(
                    (j[(r, s)] - fd).abs() < 1e-6 * (1.0 + fd.abs()),
                    "J[{r},{s}] at {x:?}: {} vs {fd}",
                    j[(r, s)]
                );
            }
        }
    }
}

#[test]
fn update_reuses_the_conditional() {
    let fx = fixtures();
    let (m, _) = fixture_model(&fx, 2);
    let cond = m.conditioner(&[0, 1]).unwrap();
    let mut c = cond.condition(&[0.0, 0.0]).unwrap();
    c.update(&[5.0, 5.0]).unwrap();
    let fresh = cond.condition(&[5.0, 5.0]).unwrap();
    assert_eq!(c.mean(), fresh.mean());
    assert_eq!(c.log_px(), fresh.log_px());
    assert!(matches!(
        c.update(&[1.0]),
        Err(PolicyError::DimensionMismatch { .. })
    ));
    assert!(matches!(
        c.update(&[f64::NAN, 1.0]),
        Err(PolicyError::NonFinite { .. })
    ));
    assert!(m.conditioner(&[0, 1, 2, 3]).is_err());
    assert!(m.conditioner(&[7]).is_err());
    assert!(m.conditioner(&[1, 1]).is_err());
}

#[test]
fn heavy_tails_are_capped_and_flagged() {
    // ν = 0.5 jointly, ν = 1.5 after conditioning on one input: no covariance exists.
    let t = StudentT::new(
        0.5,
        DVector::from_vec(vec![0.0, 1.0]),
        DMatrix::identity(2, 2),
    )
    .unwrap();
    let c = Conditioner::from_student_t(&t, &[0]).unwrap();
    let q = c.condition(&[2.0]).unwrap();
    assert!(q.covariance_capped());
    let s = q.component_scale(0)[(0, 0)];
    close(
        "capped var",
        q.covariance()[(0, 0)],
        MAX_T_VARIANCE_FACTOR * s,
        1e-12,
    );
}

#[test]
fn model_file_round_trip_and_inconsistent_models() {
    // Model files go through lfd_data's codec (the envelope's corruption errors are tested
    // there); here: the model survives it bit for bit, and `validate` catches a payload that
    // decodes but is not a consistent model.
    let fx = fixtures();
    let (m, _) = fixture_model(&fx, 2);
    let dir = std::env::temp_dir().join(format!("policy-io-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("model.lfd");
    save_file(&path, FileKind::BgmmModel, &m).unwrap();
    let back: BayesianGmm = load_file(&path, FileKind::BgmmModel).unwrap();
    back.validate().unwrap();
    let (a, b) = (
        m.conditioner(&[0, 1]).unwrap(),
        back.conditioner(&[0, 1]).unwrap(),
    );
    let (ca, cb) = (
        a.condition(&[1.0, 2.0]).unwrap(),
        b.condition(&[1.0, 2.0]).unwrap(),
    );
    assert_eq!(ca.mean(), cb.mean());
    assert_eq!(ca.log_px(), cb.log_px());
    assert_eq!(m.lower_bound(), back.lower_bound());
    assert_eq!(m.weights(), back.weights());
    // A model whose fields disagree (one mean too short) decodes but does not validate. (A
    // `DVector` is serialised as `[data, nrows, ncols]`.)
    let mut v: serde_json::Value = serde_json::to_value(&m).unwrap();
    v["means"][0][0].as_array_mut().unwrap().pop();
    v["means"][0][1] = (m.dim() - 1).into();
    let bytes = encode_file(FileKind::BgmmModel, &v);
    let bad: BayesianGmm = decode_file(FileKind::BgmmModel, &bytes, "bad.lfd").unwrap();
    let e = bad.validate().unwrap_err();
    assert!(
        matches!(e, PolicyError::InvalidParameter { name: "model", .. }),
        "{e}"
    );
    assert!(e.to_string().contains("inconsistent model"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A BGMM on `d`-dimensional data: `k` clusters of random centres and shapes.
fn random_model(d: usize, k: usize, seed: u64) -> (BayesianGmm, Vec<f64>) {
    use rand::Rng;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let centres: Vec<Vec<f64>> = (0..k)
        .map(|_| (0..d).map(|_| rng.random_range(-3.0..3.0)).collect())
        .collect();
    let mix = DMatrix::from_fn(d, d, |_, _| rng.random_range(-0.5..0.5));
    let n = 60 * k;
    let data = DMatrix::from_fn(n, d, |i, j| {
        let z: f64 = (0..d)
            .map(|c| mix[(j, c)] * rng.random_range(-1.0..1.0))
            .sum();
        centres[i % k][j] + z + 0.1 * rng.random_range(-1.0..1.0)
    });
    let std = (0..d)
        .map(|j| {
            let col = data.column(j);
            let m = col.mean();
            (col.iter().map(|v| (v - m).powi(2)).sum::<f64>() / n as f64).sqrt()
        })
        .collect();
    let model = BgmmParams::new(k + 2)
        .max_iter(60)
        .check()
        .unwrap()
        .fit(&data)
        .unwrap();
    (model, std)
}

#[test]
fn workspace_conditioning_equals_condition_near_and_far() {
    use rand::Rng;
    let mut rng = ChaCha8Rng::seed_from_u64(77);
    // Input and output counts on both sides of the fixed-size kernels' limit (8).
    for (d, dx) in [(3, 1), (4, 2), (14, 7), (11, 9), (12, 3)] {
        let (model, std) = random_model(d, 4, d as u64);
        let inputs: Vec<usize> = (0..dx).collect();
        let cond = model.conditioner(&inputs).unwrap();
        // A workspace sized for another conditioner first: it is resized.
        let mut ws = model
            .conditioner(&[d - 1])
            .unwrap()
            .condition(&[0.0])
            .unwrap()
            .into_workspace();
        for reach in [0.1, 1.0, 10.0, 1000.0] {
            for _ in 0..5 {
                let x: Vec<f64> = (0..dx)
                    .map(|j| reach * std[j] * rng.random_range(-1.0..1.0))
                    .collect();
                let fresh = cond.condition(&x).unwrap();
                let reused = cond.condition_with(&x, ws).unwrap();
                let scale = fresh.covariance().amax();
                assert_eq!(reused.log_px(), fresh.log_px());
                assert_eq!(reused.weights(), fresh.weights());
                for (a, b) in reused.mean().iter().zip(fresh.mean()) {
                    assert!((a - b).abs() <= 1e-12 * (1.0 + b.abs()));
                }
                assert!((reused.covariance() - fresh.covariance()).amax() <= 1e-12 * scale);
                // The moment match against its definition, from the components.
                let mean = DVector::from_column_slice(fresh.mean());
                let mut want = DMatrix::zeros(d - dx, d - dx);
                for k in 0..fresh.n_components() {
                    let w = fresh.weights()[k];
                    let nu = fresh.component_nu(k);
                    let f = if nu > 2.0 {
                        (nu / (nu - 2.0)).min(MAX_T_VARIANCE_FACTOR)
                    } else {
                        MAX_T_VARIANCE_FACTOR
                    };
                    let dm = DVector::from_column_slice(fresh.component_mean(k)) - &mean;
                    want += (fresh.component_scale(k) * f + &dm * dm.transpose()) * w;
                }
                let got = fresh.moment_match().unwrap();
                let err = (got.cov() - &want).amax();
                assert!(
                    err <= 1e-12 * want.amax(),
                    "d = {d}, dx = {dx}, reach {reach}: covariance error {err:e}"
                );
                assert_eq!(got.cov(), &got.cov().transpose());
                ws = reused.into_workspace();
            }
        }
    }
}
