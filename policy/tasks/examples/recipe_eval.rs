//! Held-out evidence for the recipes: for a grid of BGMM priors and component counts, the mean
//! conditional log-likelihood `log p(u | x)` of held-out demonstrations (leave-some-out folds:
//! demonstration `i` is held out in fold `i mod folds`), on the demonstrations of one data
//! seed:
//!
//! ```text
//! cargo run --release -p lfd_tasks --example recipe_eval -- --task obstacle --data-seed 7
//! ```

#[path = "../tests/common/mod.rs"]
mod common;

use lfd_data::Dataset;
use lfd_tasks::{FitRecipe, Recipe, Task};
use nalgebra::DVector;

fn main() {
    let mut task = Task::Obstacle;
    let mut data_seed = 7u64;
    let mut folds = 3usize;
    let args: Vec<String> = std::env::args().skip(1).collect();
    for w in args.chunks(2) {
        match w[0].as_str() {
            "--task" => task = w[1].parse().unwrap(),
            "--data-seed" => data_seed = w[1].parse().unwrap(),
            "--folds" => folds = w[1].parse().unwrap(),
            o => panic!("unknown argument {o}"),
        }
    }
    let data = common::demonstrations(task, data_seed);
    let base = Recipe::default_for(task).imitation;
    let dx = task.state_dim();
    let mut grid = Vec::new();
    for k in [5usize, 10, 20] {
        for (kappa0, scale) in [(1.0, 1.0), (0.01, 0.01), (1e-3, 1e-3), (0.01, 0.1)] {
            grid.push(FitRecipe {
                n_components: k,
                kappa0,
                cov_prior_scale: scale,
                ..base.clone()
            });
        }
    }
    println!("task {task}, data seed {data_seed}, {folds} folds");
    println!(
        "| K | kappa0 | cov prior scale | held-out log p(u|x) per sample | joint log p(x,u) |"
    );
    println!("|---|---|---|---|---|");
    for r in &grid {
        let (mut cond_sum, mut joint_sum, mut n) = (0.0, 0.0, 0usize);
        for f in 0..folds {
            let mut train = data.clone();
            let mut test = data.clone();
            train.demos = data
                .demos
                .iter()
                .enumerate()
                .filter(|(i, _)| i % folds != f)
                .map(|(_, d)| d.clone())
                .collect();
            test.demos = data
                .demos
                .iter()
                .enumerate()
                .filter(|(i, _)| i % folds == f)
                .map(|(_, d)| d.clone())
                .collect();
            let recipe = Recipe {
                task,
                imitation: r.clone(),
                calibration: None,
            };
            let model = match lfd_tasks::train(&[train], &recipe, &mut |_| {}) {
                Ok(m) => m,
                Err(e) => {
                    eprintln!("fit failed: {e}");
                    continue;
                }
            };
            let (c, j, m) = score(&model.imitation, &test, dx);
            cond_sum += c;
            joint_sum += j;
            n += m;
        }
        println!(
            "| {} | {} | {} | {:.3} | {:.3} |",
            r.n_components,
            r.kappa0,
            r.cov_prior_scale,
            cond_sum / n as f64,
            joint_sum / n as f64
        );
    }
}

fn score(model: &policy::BayesianGmm, test: &Dataset, dx: usize) -> (f64, f64, usize) {
    let dims: Vec<usize> = (0..dx).collect();
    let cond = model.conditioner(&dims).unwrap();
    let joint = model.posterior_predictive().unwrap();
    let (mut c, mut j, mut n) = (0.0, 0.0, 0);
    for d in &test.demos {
        for (x, u) in d.x.iter().zip(&d.u).step_by(2) {
            let cd = cond.condition(x).unwrap();
            c += cd.log_pdf(&DVector::from_column_slice(u)).unwrap();
            let mut z = x.clone();
            z.extend(u);
            j += joint.log_pdf(&DVector::from_vec(z));
            n += 1;
        }
    }
    (c, j, n)
}
