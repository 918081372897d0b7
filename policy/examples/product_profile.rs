//! Profiling driver for the mixture products (not a benchmark: no timing): the data of
//! `benches/products.rs` (d = 7, seed 2019), the products run `N` times (default 20) inside
//! `products` (mixture(25) x mixture(25)) and `gauss_products` (mixture(25) x Gaussian), after
//! one warm-up call each. Instructions per product with callgrind:
//!
//! ```sh
//! cargo build --release -p policy --example product_profile
//! valgrind --tool=callgrind --toggle-collect='product_profile::products' \
//!     target/release/examples/product_profile 20
//! # instructions per product = "Collected" / 20
//! ```

use std::hint::black_box;

use nalgebra::{DMatrix, DVector};
use policy::GaussianMixture;
use policy::gaussian::Gaussian;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const D: usize = 7;

fn mixture(k: usize, rng: &mut ChaCha8Rng) -> GaussianMixture {
    let mut w = vec![];
    let mut comps = vec![];
    for _ in 0..k {
        w.push(rng.random_range(0.1..1.0));
        let m = DVector::from_fn(D, |_, _| rng.random_range(-2.0..2.0));
        let a = DMatrix::from_fn(D, D, |_, _| rng.random_range(-0.5..0.5));
        comps.push(Gaussian::new(m, &a * a.transpose() + DMatrix::identity(D, D) * 0.2).unwrap());
    }
    GaussianMixture::new(w, comps).unwrap()
}

#[inline(never)]
fn products(a: &GaussianMixture, b: &GaussianMixture, n: usize) {
    for _ in 0..n {
        black_box(black_box(a).product(black_box(b)).unwrap());
    }
}

#[inline(never)]
fn gauss_products(a: &GaussianMixture, g: &Gaussian, n: usize) {
    for _ in 0..n {
        black_box(black_box(a).product_with_gaussian(black_box(g)).unwrap());
    }
}

fn main() {
    let n: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(20);
    let mut rng = ChaCha8Rng::seed_from_u64(2019);
    let (a, b) = (mixture(25, &mut rng), mixture(25, &mut rng));
    let g = mixture(1, &mut rng).components()[0].clone();
    // Warm: precisions cached.
    black_box(a.product(&b).unwrap());
    black_box(a.product_with_gaussian(&g).unwrap());
    products(&a, &b, n);
    gauss_products(&a, &g, n);
}
