//! Profiling driver for one policy control step (not a benchmark: no timing): the cases of
//! `benches/policies.rs` (same data, models and states: seed 2019, the 2-D point mass at
//! dt = 10 ms, then the 7-joint arm at dt = 1 ms, BGMM K = 25), each step run `N` times
//! (default 64, one pass over the 64 bench states) inside `steps_<d>d` (imitation +
//! conservative + fusion, `ProductPolicy::act`), and its parts inside `imitation_<d>d`,
//! `conservative_<d>d` and `fusion_<d>d` (the two experts' Gaussians at each state, fused
//! again with their precisions cached). Instructions per call with callgrind:
//!
//! ```sh
//! cargo build --release -p policy --example policy_step_profile
//! target/release/examples/policy_step_profile 1 /tmp     # fit once, save the models in /tmp
//! valgrind --tool=callgrind --toggle-collect='policy_step_profile::steps_7d' \
//!     target/release/examples/policy_step_profile 64 /tmp
//! # instructions per step = "Collected" / 64
//! ```
//!
//! With `--collect-atstart=no` and one `--toggle-collect` per function, `callgrind_annotate
//! --inclusive=yes` gives every part at once.

use std::hint::black_box;
use std::path::{Path, PathBuf};

use lfd_data::{FileKind, load_file, save_file};
use nalgebra::{DMatrix, DVector};
use policy::bgmm::{BayesianGmm, BgmmParams};
use policy::policies::{ConservativePolicy, ImitationPolicy, Policy, ProductPolicy, fuse};
use policy::{Gaussian, LinearDynamics};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

#[allow(dead_code)]
#[path = "../benches/common/mod.rs"]
mod common;
use common::{control_step_setup, demonstrations};

/// The bench's case: the fitted model, the dynamics, `R` and the 64 states. With a
/// `model_dir`, the fitted model is loaded from (or saved to) `model_dir/step_<d>d.lfd`, which
/// saves the fit's minutes under valgrind.
fn case(
    d: usize,
    dt: f64,
    rng: &mut ChaCha8Rng,
    model_dir: Option<&Path>,
) -> (BayesianGmm, LinearDynamics, DMatrix<f64>, Vec<DVector<f64>>) {
    let data = demonstrations(d, rng);
    let fit = || {
        BgmmParams::new(25)
            .max_iter(200)
            .check()
            .expect("valid parameters")
            .fit(&data)
            .expect("fit")
    };
    let model = match model_dir.map(|dir| dir.join(format!("step_{d}d.lfd"))) {
        Some(path) if path.exists() => {
            let model: BayesianGmm = load_file(&path, FileKind::BgmmModel).expect("cached model");
            model.validate().expect("a consistent cached model");
            model
        }
        Some(path) => {
            let model = fit();
            save_file(&path, FileKind::BgmmModel, &model).expect("save the model");
            model
        }
        None => fit(),
    };
    let (r, dynamics, states) = control_step_setup(&data, d, dt, rng);
    (model, dynamics, r, states)
}

/// `n` calls of `f` over the states, cycling.
fn run(states: &[DVector<f64>], n: usize, mut f: impl FnMut(&DVector<f64>)) {
    for i in 0..n {
        f(black_box(&states[i % states.len()]));
    }
}

macro_rules! parts {
    ($steps:ident, $imitation:ident, $conservative:ident, $fusion:ident) => {
        #[inline(never)]
        fn $steps(p: &mut ProductPolicy, states: &[DVector<f64>], n: usize) {
            run(states, n, |x| {
                black_box(p.act(0, x).unwrap());
            });
        }
        #[inline(never)]
        fn $imitation(p: &mut ImitationPolicy, states: &[DVector<f64>], n: usize) {
            run(states, n, |x| {
                black_box(p.act(0, x).unwrap());
            });
        }
        #[inline(never)]
        fn $conservative(p: &mut ConservativePolicy, states: &[DVector<f64>], n: usize) {
            run(states, n, |x| {
                black_box(p.act(0, x).unwrap());
            });
        }
        #[inline(never)]
        fn $fusion(pairs: &[[Gaussian; 2]], n: usize) {
            for i in 0..n {
                black_box(fuse(black_box(&pairs[i % pairs.len()])).unwrap());
            }
        }
    };
}
/// The measured functions of one case.
type Parts = (
    fn(&mut ProductPolicy, &[DVector<f64>], usize),
    fn(&mut ImitationPolicy, &[DVector<f64>], usize),
    fn(&mut ConservativePolicy, &[DVector<f64>], usize),
    fn(&[[Gaussian; 2]], usize),
);
parts!(steps_2d, imitation_2d, conservative_2d, fusion_2d);
parts!(steps_7d, imitation_7d, conservative_7d, fusion_7d);

fn main() {
    let n: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(64);
    let model_dir = std::env::args().nth(2).map(PathBuf::from);
    let mut rng = ChaCha8Rng::seed_from_u64(2019);
    for (d, dt) in [(2, 0.01), (7, 0.001)] {
        let (model, dynamics, r, states) = case(d, dt, &mut rng, model_dir.as_deref());
        let dims: Vec<usize> = (0..d).collect();
        let mut imitation = ImitationPolicy::new(&model, &dims).expect("imitation");
        let mut conservative =
            ConservativePolicy::from_bgmm(&model, &dims, dynamics, r).expect("conservative");
        let mut product = ProductPolicy::new(vec![
            Box::new(imitation.clone()),
            Box::new(conservative.clone()),
        ])
        .expect("product");
        let pairs: Vec<[Gaussian; 2]> = states
            .iter()
            .map(|x| {
                [
                    imitation.act(0, x).unwrap(),
                    conservative.act(0, x).unwrap(),
                ]
            })
            .collect();
        let (steps, imit, cons, fus): Parts = if d == 2 {
            (steps_2d, imitation_2d, conservative_2d, fusion_2d)
        } else {
            (steps_7d, imitation_7d, conservative_7d, fusion_7d)
        };
        // The imitation's Gaussians cache their precision in the first product, as in the
        // bench's fusion row (which fuses the same two Gaussians again and again).
        for pair in &pairs {
            black_box(fuse(pair).unwrap());
        }
        steps(&mut product, &states, n);
        imit(&mut imitation, &states, n);
        cons(&mut conservative, &states, n);
        fus(&pairs, n);
    }
}
