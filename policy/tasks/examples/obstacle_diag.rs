//! Diagnostics of the obstacle task's policy (the evidence of the crate docs):
//!
//! ```text
//! cargo run --release -p lfd_tasks --example obstacle_diag -- [--data-seed 0] [--seed 100]
//! ```
//!
//! Prints the demonstrations' speeds, how multimodal the imitation conditional is along them,
//! the distance of the evaluation starts (seeds `--seed ..+10`) to the demonstrations, and
//! closed-loop episodes from the demonstrations' own start postures.

#[path = "../tests/common/mod.rs"]
mod common;

use lfd_tasks::{Combination, Controller, Recipe, Task};
use nalgebra::DVector;
use policy::{ImitationPolicy, MixturePolicy, Policy};
use robot_sim::episodes::start_posture;
use robot_sim::scenes::Scene;

fn norm(v: &[f64]) -> f64 {
    v.iter().map(|a| a * a).sum::<f64>().sqrt()
}

fn dist(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<f64>()
        .sqrt()
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let get = |name: &str, default: u64| {
        args.iter()
            .position(|a| a == name)
            .and_then(|i| args.get(i + 1))
            .map(|v| v.parse().expect("a number"))
            .unwrap_or(default)
    };
    let data_seed = get("--data-seed", 0);
    let seed = get("--seed", 100);
    let task = Task::Obstacle;
    let demos = common::demonstrations(task, data_seed);
    let (model, _) = common::trained(task, data_seed, &Recipe::default_for(task));
    if std::env::var("DIAG_WIPE").is_ok() {
        wipe_trace(data_seed, seed);
        return;
    }
    if let Ok(which) = std::env::var("DIAG_TRACE") {
        trace(&model, &demos, &which);
        return;
    }
    let mut im = ImitationPolicy::new(&model.imitation, &(0..7).collect::<Vec<_>>()).unwrap();

    println!("== demonstrations (speed = |dq|_2, rad/s)");
    for (i, d) in demos.demos.iter().enumerate() {
        let speeds: Vec<f64> = d.u.iter().map(|u| norm(u)).collect();
        let peak = speeds.iter().copied().fold(0.0, f64::max);
        let peak_joint =
            d.u.iter()
                .flat_map(|u| u.iter().map(|v| v.abs()))
                .fold(0.0, f64::max);
        let mean = speeds.iter().sum::<f64>() / speeds.len() as f64;
        let slow = speeds.iter().filter(|s| **s < 0.05).count() as f64 / speeds.len() as f64;
        // The first second's mean speed.
        let first: Vec<f64> = speeds.iter().take(50).copied().collect();
        println!(
            "demo {i:2}: {:.1} s, peak speed {peak:.2} (peak joint {peak_joint:.2}), mean \
             {mean:.2}, first-second mean {:.3}, fraction below 0.05 rad/s {:.0} %",
            d.t_secs.len() as f64 * 0.02,
            first.iter().sum::<f64>() / first.len() as f64,
            100.0 * slow
        );
    }

    println!("== the imitation conditional along the far demonstrations");
    println!("(|im mean| vs |demonstrated u|; spread = sqrt(sum_k w_k |mu_k - mu|^2); top w)");
    for (i, d) in demos.demos.iter().take(8).enumerate() {
        let mut line = format!("demo {i}:");
        for frac in [0.0, 0.05, 0.15, 0.3, 0.45, 0.6, 0.8, 0.95] {
            let t = ((d.x.len() - 1) as f64 * frac) as usize;
            let x = DVector::from_column_slice(&d.x[t]);
            let g = im.act(0, &x).unwrap();
            let mix = im.act_mixture(0, &x).unwrap();
            let mean = g.mean();
            let spread = mix
                .weights()
                .iter()
                .zip(mix.components())
                .map(|(w, c)| w * (c.mean() - mean).norm_squared())
                .sum::<f64>()
                .sqrt();
            let top = mix.weights().iter().copied().fold(0.0, f64::max);
            line += &format!(
                " [{frac:.2}: im {:.3} demo {:.3} spread {spread:.3} top {top:.2}]",
                mean.norm(),
                norm(&d.u[t])
            );
        }
        println!("{line}");
    }

    println!("== evaluation starts: distance (rad) to the nearest demonstrated state / start");
    let states: Vec<&Vec<f64>> = demos.demos.iter().flat_map(|d| &d.x).collect();
    let dims: Vec<usize> = (0..7).collect();
    let dynamics = policy::LinearDynamics::new(
        nalgebra::DMatrix::identity(7, 7),
        nalgebra::DMatrix::identity(7, 7) * 0.02,
        None,
    )
    .unwrap();
    let cs = policy::ConservativePolicy::from_bgmm(
        &model.imitation,
        &dims,
        dynamics,
        model.control_cost.clone(),
    )
    .unwrap();
    for s in seed..seed + 10 {
        let q = start_posture(Scene::ObstacleNavigation, s).unwrap();
        let near = states
            .iter()
            .map(|x| dist(x, &q))
            .fold(f64::INFINITY, f64::min);
        let near_start = demos
            .demos
            .iter()
            .take(8)
            .map(|d| dist(&d.x[0], &q))
            .fold(f64::INFINITY, f64::min);
        let xq = DVector::from_column_slice(&q);
        let mix = im.act_mixture(0, &xq).unwrap();
        let mut w = mix.weights().to_vec();
        w.sort_by(|a, b| b.total_cmp(a));
        let (t0, _) = cs.quadratic_model(&xq).unwrap();
        println!(
            "seed {s}: nearest state {near:.3}, nearest far start {near_start:.3}, im weights \
             {:.3?}, cs target |x* - x| {:.3}",
            &w[..3],
            (&t0 - &xq).norm(),
        );
    }
    let mut far_starts = Vec::new();
    for (i, d) in demos.demos.iter().take(8).enumerate() {
        let other = demos
            .demos
            .iter()
            .take(8)
            .enumerate()
            .filter(|(j, _)| *j != i)
            .map(|(_, e)| dist(&e.x[0], &d.x[0]))
            .fold(f64::INFINITY, f64::min);
        far_starts.push(other);
    }
    println!("far demo starts: nearest other far start {far_starts:.3?}");

    let combos = std::env::var("DIAG_COMBOS").unwrap_or_else(|_| "im+cs,im,cs".into());
    for combo in combos.split(',') {
        let combo: Combination = combo.parse().unwrap();
        let mut c = Controller::new(&model, None, &combo).unwrap();
        let mut ok = 0;
        println!("== {combo} from the far demonstrations' own start postures");
        for (i, d) in demos.demos.iter().take(8).enumerate() {
            let q0: [f64; 7] = std::array::from_fn(|j| d.x[0][j]);
            let ep = common::run_episode_from(&mut c, 100 + i as u64, q0);
            ok += ep.success as usize;
            println!(
                "demo start {i}: {} after {:.2} s, peak joint speed {:.2}",
                ep.status, ep.secs, ep.peak_joint_speed
            );
        }
        println!("SUMMARY {combo} from demo starts: {ok}/8");
    }
}

/// Prints the trace of one im+cs episode every half second (env `DIAG_TRACE=demo_index` or
/// `seed:N`).
pub fn trace(model: &lfd_tasks::TaskModel, demos: &lfd_data::Dataset, which: &str) {
    let q0: [f64; 7] = if let Some(s) = which.strip_prefix("seed:") {
        start_posture(Scene::ObstacleNavigation, s.parse().unwrap()).unwrap()
    } else {
        let d = &demos.demos[which.parse::<usize>().unwrap()];
        std::array::from_fn(|j| d.x[0][j])
    };
    let combo: Combination = std::env::var("DIAG_TRACE_COMBO")
        .unwrap_or_else(|_| "im+cs".into())
        .parse()
        .unwrap();
    let mut c = Controller::new(model, None, &combo).unwrap();
    let states: Vec<&Vec<f64>> = demos.demos.iter().flat_map(|d| &d.x).collect();
    let mut k = 0usize;
    let ep = common::run_episode_traced(&mut c, 100, q0, &mut |obs, step| {
        if k.is_multiple_of(25) {
            let near = states
                .iter()
                .map(|x| dist(x, &obs.q_rad))
                .fold(f64::INFINITY, f64::min);
            let mut line = format!(
                "t {:5.2} tip [{:.3}, {:.3}, {:.3}] near {near:.3} |u| {:.3}",
                obs.t_secs,
                obs.ee_pos_metres[0],
                obs.ee_pos_metres[1],
                obs.ee_pos_metres[2],
                step.fused.mean().norm()
            );
            for (kind, g) in &step.experts {
                line += &format!(
                    " {}: |mean| {:.3} tr(prec) {:.3e}",
                    kind.short(),
                    g.mean().norm(),
                    g.precision_ref().trace()
                );
            }
            println!("{line}");
        }
        k += 1;
    });
    println!("trace: {} after {:.2} s", ep.status, ep.secs);
}

/// Wiping im+cs from the start of `seed`: every 2 s the tip height and, along z, each
/// expert's mean force and precision (`DIAG_WIPE=1`).
fn wipe_trace(data_seed: u64, seed: u64) {
    let task = Task::Wiping;
    let (model, _) = common::trained(task, data_seed, &Recipe::default_for(task));
    let mut c = Controller::new(&model, None, &"im+cs".parse().unwrap()).unwrap();
    println!(
        "R (control cost) diag {:.4?}",
        model.control_cost.diagonal().as_slice()
    );
    let q0 = start_posture(Scene::Wiping, seed).unwrap();
    let mut k = 0usize;
    common::run_episode_traced(&mut c, seed, q0, &mut |obs, step| {
        if k.is_multiple_of(100) {
            let mut line = format!(
                "t {:5.2} z {:.4} vz {:+.3} fused Fz {:+.2} (prec_zz {:.3})",
                obs.t_secs,
                obs.ee_pos_metres[2],
                obs.ee_vel_metres_per_sec[2],
                step.fused.mean()[2],
                step.fused.precision_ref()[(2, 2)]
            );
            for (kind, g) in &step.experts {
                line += &format!(
                    " {}: F [{:+.2}, {:+.2}, {:+.2}] prec diag [{:.3}, {:.3}, {:.3}]",
                    kind.short(),
                    g.mean()[0],
                    g.mean()[1],
                    g.mean()[2],
                    g.precision_ref()[(0, 0)],
                    g.precision_ref()[(1, 1)],
                    g.precision_ref()[(2, 2)]
                );
            }
            println!("{line}");
        }
        k += 1;
    });
}
