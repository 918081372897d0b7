//! Shared by the policy crate's bench binaries and profiling examples: the timing loop and the
//! synthetic demonstrations of the control-step cases and the rest of their setup. Included with `#[path]`/`mod common;`,
//! so each includer uses what it needs.

use std::time::{Duration, Instant};

use nalgebra::{DMatrix, DVector};
use policy::LinearDynamics;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// Median time per call in microseconds, over batches filling about 0.3 s.
pub fn median_us(mut f: impl FnMut()) -> f64 {
    let mut per_batch = 1usize;
    loop {
        let t = Instant::now();
        for _ in 0..per_batch {
            f();
        }
        if t.elapsed() > Duration::from_millis(10) {
            break;
        }
        per_batch *= 2;
    }
    let mut samples = Vec::new();
    let start = Instant::now();
    while samples.len() < 5 || (start.elapsed() < Duration::from_millis(300) && samples.len() < 200)
    {
        let t = Instant::now();
        for _ in 0..per_batch {
            f();
        }
        samples.push(t.elapsed().as_secs_f64() * 1e6 / per_batch as f64);
    }
    samples.sort_by(f64::total_cmp);
    samples[samples.len() / 2]
}

/// Demonstrations of a `d`-dimensional state and its velocity command: 8 demonstrations of
/// 250 steps, each joint a phase-shifted sinusoid (2-D: arcs of the unit circle). Columns:
/// `x_0..x_{d-1}, u_0..u_{d-1}`.
pub fn demonstrations(d: usize, rng: &mut ChaCha8Rng) -> DMatrix<f64> {
    let (demos, steps) = (8, 250);
    let mut data = DMatrix::zeros(demos * steps, 2 * d);
    for demo in 0..demos {
        let phases: Vec<f64> = (0..d).map(|_| rng.random_range(-0.2..0.2)).collect();
        let amplitude: Vec<f64> = (0..d).map(|_| rng.random_range(0.8..1.2)).collect();
        for s in 0..steps {
            let row = demo * steps + s;
            let th = std::f64::consts::PI * s as f64 / steps as f64;
            for j in 0..d {
                let ph = th + j as f64 * std::f64::consts::FRAC_PI_2 + phases[j];
                data[(row, j)] = amplitude[j] * ph.cos() + rng.random_range(-0.02..0.02);
                data[(row, d + j)] = -0.5 * amplitude[j] * ph.sin() + rng.random_range(-0.02..0.02);
            }
        }
    }
    data
}

/// The rest of a control-step case for `data` from [`demonstrations`]: the control cost `R`
/// (the inverse variance of the demonstrated commands), the integrator dynamics
/// `x' = x + dt u`, and 64 query states, alternately near the data (0.05 std) and far from it
/// (5 std), drawn from `rng`.
pub fn control_step_setup(
    data: &DMatrix<f64>,
    d: usize,
    dt_secs: f64,
    rng: &mut ChaCha8Rng,
) -> (DMatrix<f64>, LinearDynamics, Vec<DVector<f64>>) {
    let control_cost = DMatrix::from_fn(d, d, |i, j| {
        if i != j {
            return 0.0;
        }
        let col = data.column(d + i);
        let mean = col.mean();
        1.0 / col.iter().map(|v| (v - mean).powi(2)).sum::<f64>() * col.len() as f64
    });
    let dynamics = LinearDynamics::new(
        DMatrix::identity(d, d),
        DMatrix::identity(d, d) * dt_secs,
        None,
    )
    .expect("dynamics");
    let std: Vec<f64> = (0..d)
        .map(|j| {
            let col = data.column(j);
            let m = col.mean();
            (col.iter().map(|v| (v - m).powi(2)).sum::<f64>() / col.len() as f64).sqrt()
        })
        .collect();
    let states = (0..64)
        .map(|i| {
            let row = rng.random_range(0..data.nrows());
            let reach = if i % 2 == 0 { 0.05 } else { 5.0 };
            DVector::from_fn(d, |j, _| {
                data[(row, j)] + reach * std[j] * rng.random_range(-1.0..1.0)
            })
        })
        .collect();
    (control_cost, dynamics, states)
}
