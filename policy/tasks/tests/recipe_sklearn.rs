//! The obstacle recipe's prior (block-diagonal covariance prior, sample weights) against
//! scikit-learn's `BayesianGaussianMixture` 1.9.1 on the committed
//! `fixtures/bgmm_recipe_sklearn.json` (made by `fixtures/make_recipe_fixture.py`).
//!
//! The recipe's parameters come from [`lfd_tasks::FitRecipe::bgmm_params`], the function
//! training uses. scikit-learn has no sample weights: the fixture is its fit of the data,
//! and the test fits the data repeated `copies` times with the sample weight `1/copies`, which
//! the tempered likelihood makes the same model. Both start from the same one-hot
//! responsibilities and run exactly `max_iter` iterations. Tolerance 1e-6 relative.

use lfd_tasks::{CovPriorForm, Recipe, SampleWeight, Task};
use nalgebra::DMatrix;
use serde_json::Value;

#[path = "../../tests/fixture_json/mod.rs"]
mod fixture_json;
use fixture_json::{mat, vec_f};

fn fixture() -> Value {
    fixture_json::read(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/bgmm_recipe_sklearn.json"
    ))
}

fn close(what: &str, got: f64, want: f64) {
    assert!(
        (got - want).abs() <= 1e-9 + 1e-6 * want.abs(),
        "{what}: got {got}, scikit-learn {want}"
    );
}

#[test]
fn the_obstacle_recipes_prior_matches_scikit_learn() {
    let fx = fixture();
    assert_eq!(fx["sklearn_version"].as_str().unwrap(), "1.9.1");
    let data = mat(&fx["data"]);
    let (n, d) = data.shape();
    let split = fx["split"].as_u64().unwrap() as usize;
    let k = fx["k"].as_u64().unwrap() as usize;
    let copies = fx["copies"].as_u64().unwrap() as usize;
    let labels: Vec<usize> = fx["init_labels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap() as usize)
        .collect();
    // The obstacle recipe, with the fixture's number of components.
    let mut recipe = Recipe::default_for(Task::Obstacle).imitation;
    assert_eq!(recipe.cov_prior_form, CovPriorForm::BlockDiagonal);
    assert_eq!(recipe.sample_weight, SampleWeight::CorrelationTime);
    assert_eq!(recipe.command_prior_scale, 100.0);
    recipe.n_components = k;
    let repeated = DMatrix::from_fn(n * copies, d, |i, j| data[(i / copies, j)]);
    let resp = DMatrix::from_fn(n * copies, k, |i, c| {
        f64::from(u8::from(labels[i / copies] == c))
    });
    // The copies change neither the data's mean nor (up to ddof) its covariance much, but the
    // prior is built from the data the recipe sees: rebuild it from the original rows.
    let params = recipe
        .bgmm_params(&data, split, 1.0 / copies as f64)
        .unwrap();
    let m = params
        .params()
        .clone()
        .tol(0.0)
        .max_iter(fx["max_iter"].as_u64().unwrap() as usize)
        .check()
        .unwrap()
        .fit_from_responsibilities(&repeated, &resp)
        .unwrap();
    // The prior: 0.01 blockdiag(cov x, 100 cov u), no state-command block.
    let t0 = mat(&fx["covariance_prior"]);
    for (g, w) in m.cov_prior().iter().zip(t0.iter()) {
        close("covariance prior", *g, *w);
    }
    for i in 0..split {
        for j in split..d {
            assert_eq!(m.cov_prior()[(i, j)], 0.0);
        }
    }
    for (c, (g, w)) in m.weights().iter().zip(vec_f(&fx["weights"])).enumerate() {
        close(&format!("weight {c}"), *g, w);
    }
    for (c, (g, w)) in m
        .degrees_of_freedom()
        .iter()
        .zip(vec_f(&fx["degrees_of_freedom"]))
        .enumerate()
    {
        close(&format!("dof {c}"), *g, w);
    }
    for (c, (g, w)) in m
        .mean_precision()
        .iter()
        .zip(vec_f(&fx["mean_precision"]))
        .enumerate()
    {
        close(&format!("mean precision {c}"), *g, w);
    }
    let means = mat(&fx["means"]);
    for (c, mc) in m.means().iter().enumerate() {
        for j in 0..d {
            close(&format!("mean {c}[{j}]"), mc[j], means[(c, j)]);
        }
    }
    let covs: Vec<DMatrix<f64>> = fx["covariances"]
        .as_array()
        .unwrap()
        .iter()
        .map(mat)
        .collect();
    for (c, (g, w)) in m.covariances().iter().zip(&covs).enumerate() {
        for (x, y) in g.iter().zip(w.iter()) {
            close(&format!("covariance {c}"), *x, *y);
        }
    }
}
