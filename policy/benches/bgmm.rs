//! BGMM benchmark: this crate against scikit-learn / NumPy on the same data, in one run.
//!
//! `cargo bench -p policy --bench bgmm` (release profile). The Python side runs
//! `bench/bgmm_reference.py` with the interpreter from `bench/python-env.sh` (which creates
//! the venv once); without it, only this crate's numbers are printed.
//!
//! Measured: VI time per iteration and a whole fit (N = 6400, d = 7, K = 25, Dirichlet
//! process); one conditional query (d_x = 4, d_y = 3, K = 25) to the Student-t mixture and to
//! the moment-matched Gaussian; fit time against N and K.

use std::path::Path;
use std::process::Command;
use std::time::Instant;

use lfd_data::matrix::write_npy;
use nalgebra::DMatrix;
use policy::bgmm::{BgmmParams, WeightPrior};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

/// `n` points in `d` dimensions from `c` random Gaussian clusters.
fn make_data(n: usize, d: usize, c: usize, seed: u64) -> DMatrix<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let centers = DMatrix::from_fn(c, d, |_, _| rng.random_range(-10.0..10.0));
    let mixes: Vec<DMatrix<f64>> = (0..c)
        .map(|_| DMatrix::from_fn(d, d, |_, _| 0.5 * rng.sample::<f64, _>(StandardNormal)))
        .collect();
    let mut x = DMatrix::zeros(n, d);
    for i in 0..n {
        let k = i % c;
        let g = nalgebra::DVector::from_fn(d, |_, _| rng.sample::<f64, _>(StandardNormal));
        let p = &mixes[k] * g;
        for j in 0..d {
            x[(i, j)] = centers[(k, j)] + p[j];
        }
    }
    x
}

/// Median wall time of `reps` runs of `f`, in seconds.
fn time<F: FnMut()>(reps: usize, mut f: F) -> f64 {
    let mut t: Vec<f64> = (0..reps)
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64()
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t[t.len() / 2]
}

fn one_hot(labels: &[usize], k: usize) -> DMatrix<f64> {
    let mut r = DMatrix::zeros(labels.len(), k);
    for (i, &l) in labels.iter().enumerate() {
        r[(i, l)] = 1.0;
    }
    r
}

fn python_reference(manifest: &Path, data: &Path) -> Option<serde_json::Value> {
    let env = manifest.join("bench/python-env.sh");
    let py = Command::new("bash").arg(&env).output().ok()?;
    if !py.status.success() {
        eprintln!(
            "python-env.sh failed: {}",
            String::from_utf8_lossy(&py.stderr)
        );
        return None;
    }
    let py = String::from_utf8(py.stdout).ok()?.trim().to_string();
    let out = Command::new(py)
        .arg(manifest.join("bench/bgmm_reference.py"))
        .arg(data)
        .env("OMP_NUM_THREADS", "2")
        .output()
        .ok()?;
    if !out.status.success() {
        eprintln!(
            "bgmm_reference.py failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        return None;
    }
    serde_json::from_slice(&out.stdout).ok()
}

fn main() {
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR"));
    let (n, d, k) = (6400, 7, 25);
    let data = make_data(n, d, 10, 1);
    let tmp = std::env::temp_dir().join(format!("policy-bgmm-bench-{}.npy", std::process::id()));
    std::fs::write(&tmp, write_npy(&data, false)).unwrap();

    // Per-iteration time from a fixed initialisation: (t(21 it) - t(1 it)) / 20.
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let km = policy::kmeans::kmeans(&data, k, 100, &mut rng).unwrap();
    let resp = one_hot(&km.labels, k);
    let fit_iters = |it: usize| {
        let p = BgmmParams::new(k).tol(0.0).max_iter(it).check().unwrap();
        time(7, || {
            std::hint::black_box(p.fit_from_responsibilities(&data, &resp).unwrap());
        })
    };
    let per_iter = (fit_iters(21) - fit_iters(1)) / 20.0;
    let params = BgmmParams::new(k)
        .weight_prior(WeightPrior::DirichletProcess)
        .check()
        .unwrap();
    let mut model = None;
    let whole = time(5, || model = Some(params.fit(&data).unwrap()));
    let model = model.unwrap();

    // Conditional queries: x = columns 0..4, y = columns 4..7.
    let cond = model.conditioner(&[0, 1, 2, 3]).unwrap();
    let queries: Vec<[f64; 4]> = (0..256)
        .map(|i| {
            let r = i * 25 % n;
            [data[(r, 0)], data[(r, 1)], data[(r, 2)], data[(r, 3)]]
        })
        .collect();
    let mut c = cond.condition(&queries[0]).unwrap();
    let reps = 200_000;
    let t_mix = time(5, || {
        for i in 0..reps {
            c.update(&queries[i % queries.len()]).unwrap();
            std::hint::black_box(c.mean());
        }
    }) / reps as f64;
    let mut cov = [0.0; 9];
    let t_mm = time(5, || {
        for i in 0..reps {
            c.update(&queries[i % queries.len()]).unwrap();
            c.covariance_into(&mut cov);
            std::hint::black_box(&cov);
        }
    }) / reps as f64;

    let reference = python_reference(manifest, &tmp);
    let _ = std::fs::remove_file(&tmp);
    let get = |key: &str| reference.as_ref().and_then(|r| r[key].as_f64());

    println!(
        "\nBGMM benchmark (N = {n}, d = {d}, K = {k}, Dirichlet process; {} rayon threads)",
        rayon::current_num_threads()
    );
    println!("| measure | policy (Rust) | reference (Python) | speed-up |");
    println!("|---|---|---|---|");
    let row = |name: &str, ours: f64, theirs: Option<f64>, unit: &str, scale: f64| {
        let (t, r) = match theirs {
            Some(v) => (
                format!("{:.3} {unit}", v * scale),
                format!("{:.1}x", v / ours),
            ),
            None => ("n/a".into(), "n/a".into()),
        };
        println!("| {name} | {:.3} {unit} | {t} | {r} |", ours * scale);
    };
    row(
        "VI iteration (sklearn)",
        per_iter,
        get("sklearn_per_iter_s"),
        "ms",
        1e3,
    );
    row(
        &format!(
            "whole fit, k-means++ + {} it (sklearn: kmeans + its iterations)",
            model.n_iter()
        ),
        whole,
        get("sklearn_fit_s"),
        "ms",
        1e3,
    );
    row(
        "conditional query -> t-mixture (NumPy)",
        t_mix,
        get("numpy_cond_t_s"),
        "us",
        1e6,
    );
    row(
        "conditional query -> moment-matched Gaussian (NumPy)",
        t_mm,
        get("numpy_cond_mm_s"),
        "us",
        1e6,
    );
    if let Some(it) = get("sklearn_fit_iters") {
        println!("(sklearn's own fit ran {it} iterations; its tol is on the total lower bound)");
    }

    println!(
        "\nFit time (k-means++ init + VI to tol 1e-3 per point, max 100 it, n_init 1), d = {d}"
    );
    println!("| N \\ K | 5 | 25 | 100 |");
    println!("|---|---|---|---|");
    for &nn in &[640usize, 6400, 64000] {
        let x = make_data(nn, d, 10, 2);
        let mut cells = Vec::new();
        for &kk in &[5usize, 25, 100] {
            let p = BgmmParams::new(kk).check().unwrap();
            let reps = if nn * kk > 1_000_000 { 1 } else { 3 };
            let mut it = 0;
            let t = time(reps, || it = p.fit(&x).unwrap().n_iter());
            cells.push(format!(
                "{:.1} ms ({it} it, {:.2} ms total/it)",
                t * 1e3,
                t * 1e3 / it as f64
            ));
        }
        println!("| {nn} | {} |", cells.join(" | "));
    }
}
