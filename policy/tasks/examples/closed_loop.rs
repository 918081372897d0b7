//! Closed-loop evaluation of a task's fused policy against the simulator, in-process:
//!
//! ```text
//! cargo run --release -p lfd_tasks --example closed_loop -- --task peg-in-hole \
//!     --combo im+cs+oc --episodes 10 --seed 1000 [--data-seed 0]
//! ```
//!
//! Trains (or loads from `target/lfd_tasks_cache`) the task's models with its default recipe on
//! the demonstrations of `--data-seed`, then runs `--episodes` episodes from the start postures
//! of seeds `--seed`, `--seed + 1`, ... and prints one line per episode and a summary.

#[path = "../tests/common/mod.rs"]
mod common;

use lfd_tasks::{Combination, Controller, Recipe, Task};

fn main() {
    let mut task = Task::PegInHole;
    let mut combo: Option<Combination> = None;
    let mut episodes = 10u64;
    let mut seed = 1000u64;
    let mut data_seed = 0u64;
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut i = 0;
    while i < args.len() {
        let v = args.get(i + 1).cloned().unwrap_or_default();
        match args[i].as_str() {
            "--task" => task = v.parse().unwrap_or_else(|e| panic!("{e}")),
            "--combo" => combo = Some(v.parse().unwrap_or_else(|e| panic!("{e}"))),
            "--episodes" => episodes = v.parse().expect("--episodes N"),
            "--seed" => seed = v.parse().expect("--seed N"),
            "--data-seed" => data_seed = v.parse().expect("--data-seed N"),
            other => panic!("unknown argument {other}"),
        }
        i += 2;
    }
    let combo_arg = combo;
    let combo = combo_arg.unwrap_or_else(|| task.default_combination());
    let mut recipe = Recipe::default_for(task);
    // Tuning aids: LFD_K, LFD_KAPPA0, LFD_COV_SCALE override the imitation recipe.
    let env = |k: &str| std::env::var(k).ok().and_then(|v| v.parse::<f64>().ok());
    if let Some(k) = env("LFD_K") {
        recipe.imitation.n_components = k as usize;
    }
    if let Some(k) = env("LFD_KAPPA0") {
        recipe.imitation.kappa0 = k;
    }
    if let Some(s) = env("LFD_COV_SCALE") {
        recipe.imitation.cov_prior_scale = s;
    }
    let (mut model, mut calibration) = common::trained(task, data_seed, &recipe);
    // Tuning aid: LFD_MODEL=FILE evaluates that task model instead (e.g. the one `lfd train`
    // wrote from service-recorded demonstrations, to compare with the services' episodes).
    if let Ok(path) = std::env::var("LFD_MODEL") {
        model = lfd_tasks::TaskModel::load(std::path::Path::new(&path)).expect("LFD_MODEL");
    }
    // Tuning aid: LFD_CALIBRATION=FILE uses that camera calibration (e.g. `lfd calibrate`'s).
    if let Ok(path) = std::env::var("LFD_CALIBRATION") {
        calibration = Some(
            lfd_tasks::CalibrationModel::load(std::path::Path::new(&path))
                .expect("LFD_CALIBRATION"),
        );
    }
    // Tuning aid: LFD_R_SCALE multiplies the model's control cost (every expert's R).
    if let Some(s) = std::env::var("LFD_R_SCALE")
        .ok()
        .and_then(|v| v.parse::<f64>().ok())
    {
        model.control_cost *= s;
    }
    // Tuning aid: LFD_R_ZZ_SCALE multiplies the control cost along z (D R D, D = diag(1, 1,
    // sqrt(s))), on top of the controller's own normal-force scale for wiping.
    if let Some(s) = env("LFD_R_ZZ_SCALE") {
        let d = nalgebra::DMatrix::from_diagonal(&nalgebra::DVector::from_vec(vec![
            1.0,
            1.0,
            s.sqrt(),
        ]));
        model.control_cost = &d * &model.control_cost * &d;
    }
    if let Some(fit) = &model.wiping_dynamics {
        println!("wiping dynamics: {fit:?}");
    }
    let mut controller =
        Controller::new(&model, calibration.as_ref(), &combo).unwrap_or_else(|e| panic!("{e}"));
    // Tuning aid: LFD_W_IM, LFD_W_CS, LFD_W_OC, LFD_W_GMR scale the experts' precisions.
    for (var, kind) in [
        ("LFD_W_IM", lfd_tasks::ExpertKind::Imitation),
        ("LFD_W_CS", lfd_tasks::ExpertKind::Conservative),
        ("LFD_W_OC", lfd_tasks::ExpertKind::OptimalControl),
        ("LFD_W_GMR", lfd_tasks::ExpertKind::Gmr),
    ] {
        if let Some(w) = env(var) {
            controller.set_precision_scale(kind, w).unwrap();
        }
    }
    // Tuning aid: LFD_FUSION=mixture (Fusion::MixtureMode) or moment (Fusion::MomentMatch).
    if std::env::var("LFD_FUSION").as_deref() == Ok("mixture") {
        controller.set_fusion(lfd_tasks::Fusion::MixtureMode);
    }
    if std::env::var("LFD_FUSION").as_deref() == Ok("moment") {
        controller.set_fusion(lfd_tasks::Fusion::MomentMatch);
    }
    let mut results = Vec::new();
    for s in seed..seed + episodes {
        let ep = common::run_episode(&mut controller, s);
        println!(
            "{task} {combo} seed {s}: {} after {:.2} s, touched {}, peak command {:.3}, peak joint \
             speed {:.2} rad/s, step errors {}",
            ep.status, ep.secs, ep.touched, ep.peak_command, ep.peak_joint_speed, ep.step_errors
        );
        results.push(ep);
    }
    let n = results.len() as f64;
    let ok = results.iter().filter(|e| e.success).count();
    let clean = results.iter().filter(|e| e.success && !e.touched).count();
    let steps: Vec<f64> = results.iter().flat_map(|e| e.step_secs.clone()).collect();
    let peak = results
        .iter()
        .map(|e| e.peak_joint_speed)
        .fold(0.0, f64::max);
    let peak_cmd = results.iter().map(|e| e.peak_command).fold(0.0, f64::max);
    println!(
        "SUMMARY {task} {combo} seeds {seed}..{}: success {ok}/{} ({:.0} %), without touching \
         {clean}, peak joint speed {peak:.2} rad/s, peak command {peak_cmd:.3}, step p50 {:.1} us \
         p99 {:.1} us",
        seed + episodes,
        results.len(),
        100.0 * ok as f64 / n,
        1e6 * common::percentile(&steps, 50.0),
        1e6 * common::percentile(&steps, 99.0)
    );
    if task == Task::Wiping {
        let f = results.iter().map(|e| e.mean_normal_force).sum::<f64>() / n;
        let demo = common::demonstrated_normal_force(&common::demonstrations(task, data_seed));
        let pressed: Vec<f64> = results.iter().filter_map(|e| e.pressing_force).collect();
        let fp = pressed.iter().sum::<f64>() / pressed.len().max(1) as f64;
        println!(
            "WIPING {combo}: mean normal force {f:.2} N, while pressing {fp:.2} N ({} of {} \
             episodes pressed; demonstrated {demo:.2} N)",
            pressed.len(),
            results.len()
        );
    }
}
