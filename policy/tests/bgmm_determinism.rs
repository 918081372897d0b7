//! A variational BGMM fit is bitwise the same whatever the number of rayon threads: the data
//! are chunked by a fixed number of rows and the per-chunk sums are combined in chunk order
//! (see `bgmm::vi::Data`). Fits in pools of 1 to 4 threads are compared with `f64::to_bits`.

use nalgebra::DMatrix;
use policy::bgmm::{BayesianGmm, BgmmParams, WeightPrior};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

/// `n` points in `d` dimensions around `c` random centres, anisotropic.
fn clusters(n: usize, d: usize, c: usize, seed: u64) -> DMatrix<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let centres = DMatrix::from_fn(c, d, |_, _| rng.random_range(-8.0..8.0));
    let mut x = DMatrix::zeros(n, d);
    for i in 0..n {
        let k = i % c;
        for j in 0..d {
            let z: f64 = rng.sample(StandardNormal);
            x[(i, j)] = centres[(k, j)] + z * (0.3 + 0.2 * j as f64);
        }
    }
    x
}

/// Every fitted number of the model as bits: weights, means, scatters, degrees of freedom,
/// mean precisions, weight concentrations, the lower bound and the iteration count.
fn fingerprint(m: &BayesianGmm) -> Vec<u64> {
    let mut out: Vec<f64> = m.weights();
    for mean in m.means() {
        out.extend(mean.iter());
    }
    for s in m.scatter() {
        out.extend(s.iter());
    }
    out.extend(m.degrees_of_freedom());
    out.extend(m.mean_precision());
    let (a, b) = m.weight_concentration();
    out.extend(a);
    out.extend(b);
    out.push(m.lower_bound());
    out.push(m.n_iter() as f64);
    out.iter().map(|v| v.to_bits()).collect()
}

fn fit_in_pool(threads: usize, data: &DMatrix<f64>, params: &BgmmParams) -> BayesianGmm {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    assert_eq!(pool.current_num_threads(), threads);
    let params = params.clone().check().unwrap();
    pool.install(|| params.fit(data).unwrap())
}

fn assert_same_fit_for_1_to_4_threads(data: &DMatrix<f64>, params: &BgmmParams) {
    let reference = fingerprint(&fit_in_pool(1, data, params));
    for threads in 2..=4 {
        let got = fingerprint(&fit_in_pool(threads, data, params));
        assert_eq!(got.len(), reference.len());
        if let Some(i) = got.iter().zip(&reference).position(|(a, b)| a != b) {
            panic!(
                "{threads} threads: entry {i} of the fit differs from one thread's: {} vs {}",
                f64::from_bits(got[i]),
                f64::from_bits(reference[i])
            );
        }
    }
}

#[test]
fn fit_is_bitwise_identical_for_1_to_4_threads() {
    // Many chunks (9000 rows), the quadratic-feature path (d <= 16), both weight priors.
    let data = clusters(9000, 3, 5, 1);
    for prior in [
        WeightPrior::DirichletProcess,
        WeightPrior::DirichletDistribution,
    ] {
        let params = BgmmParams::new(8).weight_prior(prior).max_iter(60).seed(3);
        assert_same_fit_for_1_to_4_threads(&data, &params);
    }
}

#[test]
fn fit_is_bitwise_identical_for_1_to_4_threads_in_high_dimension() {
    // d > 16: the exact two-pass statistics, no feature products.
    let data = clusters(4500, 17, 3, 2);
    let params = BgmmParams::new(4).max_iter(30).seed(4);
    assert_same_fit_for_1_to_4_threads(&data, &params);
}
