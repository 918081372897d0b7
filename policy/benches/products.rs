//! Products-of-experts benchmark: this crate against a vectorised NumPy reference
//! (`policy/bench/products_reference.py`) on the same data, in one run.
//!
//! `cargo bench -p policy --bench products`
//!
//! Cases (d = 7): product of two 25-component mixtures (target <= 150 us), 25-component mixture
//! times a Gaussian (target <= 15 us), product of 3 Gaussians. Each Rust case is timed twice:
//! "warm" reuses the input mixtures, whose components cache their precision matrices after the
//! first product; "cold" rebuilds the inputs from means and covariances inside the timed loop
//! (Cholesky factorisation, checks and precision of every input component included), which is
//! what the NumPy side does on every call. The Python side runs through `bench/python-env.sh`;
//! if it is unavailable, the Rust table is still printed.

use std::hint::black_box;
use std::path::Path;
use std::process::Command;

use nalgebra::{DMatrix, DVector};
use policy::GaussianMixture;
use policy::gaussian::{Gaussian, product_of_gaussians};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::{Value, json};

#[allow(dead_code)]
mod common;
use common::median_us;

const D: usize = 7;
const K: usize = 25;

/// Raw inputs: weights, means, covariances.
struct Raw {
    weights: Vec<f64>,
    means: Vec<DVector<f64>>,
    covs: Vec<DMatrix<f64>>,
}

impl Raw {
    fn random(k: usize, rng: &mut ChaCha8Rng) -> Self {
        let mut raw = Raw {
            weights: vec![],
            means: vec![],
            covs: vec![],
        };
        for _ in 0..k {
            raw.weights.push(rng.random_range(0.1..1.0));
            raw.means
                .push(DVector::from_fn(D, |_, _| rng.random_range(-2.0..2.0)));
            let a = DMatrix::from_fn(D, D, |_, _| rng.random_range(-0.5..0.5));
            raw.covs
                .push(&a * a.transpose() + DMatrix::identity(D, D) * 0.2);
        }
        raw
    }

    fn gaussians(&self) -> Vec<Gaussian> {
        self.means
            .iter()
            .zip(&self.covs)
            .map(|(m, c)| Gaussian::new(m.clone(), c.clone()).expect("SPD by construction"))
            .collect()
    }

    fn mixture(&self) -> GaussianMixture {
        GaussianMixture::new(self.weights.clone(), self.gaussians()).expect("valid mixture")
    }

    fn to_json(&self) -> Value {
        let covs: Vec<Vec<Vec<f64>>> = self
            .covs
            .iter()
            .map(|c| (0..D).map(|i| c.row(i).iter().copied().collect()).collect())
            .collect();
        let means: Vec<Vec<f64>> = self
            .means
            .iter()
            .map(|m| m.iter().copied().collect())
            .collect();
        json!({ "weights": self.weights, "means": means, "covs": covs })
    }
}

/// Runs the NumPy reference on `data`; `Err` explains why it could not.
fn run_python(data: &Value) -> Result<Value, String> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("bench");
    let env = Command::new("bash")
        .arg(dir.join("python-env.sh"))
        .output()
        .map_err(|e| format!("cannot run python-env.sh: {e}"))?;
    if !env.status.success() {
        return Err(format!(
            "python-env.sh failed: {}",
            String::from_utf8_lossy(&env.stderr).trim()
        ));
    }
    let python = String::from_utf8_lossy(&env.stdout).trim().to_string();
    let path =
        std::env::temp_dir().join(format!("policy-products-bench-{}.json", std::process::id()));
    std::fs::write(&path, data.to_string()).map_err(|e| format!("cannot write {path:?}: {e}"))?;
    let out = Command::new(&python)
        .arg(dir.join("products_reference.py"))
        .arg(&path)
        .env("OMP_NUM_THREADS", "1")
        .env("OPENBLAS_NUM_THREADS", "1")
        .output()
        .map_err(|e| format!("cannot run {python}: {e}"));
    let _ = std::fs::remove_file(&path);
    let out = out?;
    if !out.status.success() {
        return Err(format!(
            "products_reference.py failed: {}",
            String::from_utf8_lossy(&out.stderr).trim()
        ));
    }
    serde_json::from_slice(&out.stdout).map_err(|e| format!("bad JSON from the reference: {e}"))
}

fn max_abs_diff(rust: impl Iterator<Item = f64>, py: &Value) -> f64 {
    let py: Vec<f64> = py
        .as_array()
        .map(|a| a.iter().flat_map(flatten).collect())
        .unwrap_or_default();
    let rust: Vec<f64> = rust.collect();
    if py.len() != rust.len() {
        return f64::NAN;
    }
    rust.iter()
        .zip(&py)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max)
}

fn flatten(v: &Value) -> Vec<f64> {
    match v {
        Value::Array(a) => a.iter().flat_map(flatten).collect(),
        other => other.as_f64().into_iter().collect(),
    }
}

fn main() {
    let mut rng = ChaCha8Rng::seed_from_u64(2019);
    let (a, b, g, p) = (
        Raw::random(K, &mut rng),
        Raw::random(K, &mut rng),
        Raw::random(1, &mut rng),
        Raw::random(3, &mut rng),
    );
    let (ma, mb) = (a.mixture(), b.mixture());
    let gg = g.gaussians().remove(0);
    let pg = p.gaussians();

    let mm = ma.product(&mb).expect("product");
    let mg = ma.product_with_gaussian(&gg).expect("product");
    let pp = product_of_gaussians(&pg).expect("product");

    let rust = [
        (
            "mixture(25) x mixture(25), d=7",
            median_us(|| {
                black_box(black_box(&ma).product(black_box(&mb)).unwrap());
            }),
            median_us(|| {
                black_box(a.mixture().product(&b.mixture()).unwrap());
            }),
            "mix_mix_us",
            Some(150.0),
        ),
        (
            "mixture(25) x Gaussian, d=7",
            median_us(|| {
                black_box(
                    black_box(&ma)
                        .product_with_gaussian(black_box(&gg))
                        .unwrap(),
                );
            }),
            median_us(|| {
                black_box(
                    a.mixture()
                        .product_with_gaussian(&g.gaussians()[0])
                        .unwrap(),
                );
            }),
            "mix_gauss_us",
            Some(15.0),
        ),
        (
            "product of 3 Gaussians, d=7",
            median_us(|| {
                black_box(product_of_gaussians(black_box(&pg)).unwrap().cov());
            }),
            median_us(|| {
                black_box(product_of_gaussians(&p.gaussians()).unwrap().cov());
            }),
            "pog3_us",
            None,
        ),
    ];

    let data = json!({ "a": a.to_json(), "b": b.to_json(), "g": g.to_json(), "pog": p.to_json() });
    let py = run_python(&data);

    println!();
    println!(
        "{:<32} {:>11} {:>11} {:>9} {:>11} {:>12} {:>12}",
        "case", "rust warm", "rust cold", "target", "numpy", "numpy/warm", "numpy/cold"
    );
    for (name, warm, cold, key, target) in &rust {
        let target = target.map_or("-".to_string(), |t| format!("{t:.0} us"));
        match &py {
            Ok(v) => {
                let np = v[*key].as_f64().unwrap_or(f64::NAN);
                println!(
                    "{name:<32} {warm:>8.2} us {cold:>8.2} us {target:>9} {np:>8.1} us \
                     {:>11.1}x {:>11.1}x",
                    np / warm,
                    np / cold
                );
            }
            Err(_) => println!("{name:<32} {warm:>8.2} us {cold:>8.2} us {target:>9}"),
        }
    }
    match &py {
        Ok(v) => {
            println!(
                "\nNumPy {} (single-threaded BLAS). Max |rust - numpy|: mixture x mixture weights \
                 {:.1e}, means {:.1e}; mixture x Gaussian weights {:.1e}; 3-Gaussian mean {:.1e}, \
                 cov {:.1e}.",
                v["numpy"].as_str().unwrap_or("?"),
                max_abs_diff(mm.weights().iter().copied(), &v["mix_mix_weights"]),
                max_abs_diff(
                    mm.components().iter().flat_map(|c| c
                        .mean()
                        .iter()
                        .copied()
                        .collect::<Vec<_>>()),
                    &v["mix_mix_means"]
                ),
                max_abs_diff(mg.weights().iter().copied(), &v["mix_gauss_weights"]),
                max_abs_diff(pp.mean().iter().copied(), &v["pog3_mean"]),
                max_abs_diff(pp.cov().transpose().iter().copied(), &v["pog3_cov"]),
            );
        }
        Err(e) => println!("\nNumPy reference unavailable ({e}); only the Rust side is shown."),
    }
}
