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
    // LFD_COV_FORM=block|data, LFD_CMD_PRIOR_SCALE, LFD_WEIGHT=corr|all, LFD_ALPHA0,
    // LFD_NU0_OFFSET override the same fields of the imitation recipe.
    match std::env::var("LFD_COV_FORM").as_deref() {
        Ok("block") => recipe.imitation.cov_prior_form = lfd_tasks::CovPriorForm::BlockDiagonal,
        Ok("data") => recipe.imitation.cov_prior_form = lfd_tasks::CovPriorForm::DataCovariance,
        _ => {}
    }
    if let Some(s) = env("LFD_CMD_PRIOR_SCALE") {
        recipe.imitation.command_prior_scale = s;
    }
    match std::env::var("LFD_WEIGHT").as_deref() {
        Ok("corr") => recipe.imitation.sample_weight = lfd_tasks::SampleWeight::CorrelationTime,
        Ok("all") => recipe.imitation.sample_weight = lfd_tasks::SampleWeight::All,
        _ => {}
    }
    if let Some(a) = env("LFD_ALPHA0") {
        recipe.imitation.alpha0 = a;
    }
    if let Some(o) = env("LFD_NU0_OFFSET") {
        recipe.imitation.nu0_offset = o;
    }
    if let Some(s) = env("LFD_FIT_SEED") {
        recipe.imitation.seed = s as u64;
    }
    let (mut model, mut calibration) = common::trained(task, data_seed, &recipe);
    {
        let d = common::demonstrations(task, data_seed);
        let demos: Vec<&lfd_data::Demo> = d.demos.iter().collect();
        let dof: Vec<String> = model
            .imitation
            .degrees_of_freedom()
            .iter()
            .zip(model.imitation.weights())
            .filter(|(_, w)| *w > 0.01)
            .map(|(n, w)| format!("{n:.0}@{w:.2}"))
            .collect();
        println!(
            "model: correlation time {:.0} samples, {} samples; components (nu@weight) {}",
            lfd_tasks::correlation_time_samples(&demos),
            demos.iter().map(|d| d.len()).sum::<usize>(),
            dof.join(" ")
        );
    }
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
    // Tuning aid: LFD_PRINT_MODEL prints each fitted component: weight, degrees of freedom,
    // mean and standard deviations.
    if std::env::var("LFD_PRINT_MODEL").is_ok() {
        let covs = model.imitation.covariances();
        for (k, ((m, c), (w, nu))) in model
            .imitation
            .means()
            .iter()
            .zip(&covs)
            .zip(
                model
                    .imitation
                    .weights()
                    .iter()
                    .zip(model.imitation.degrees_of_freedom()),
            )
            .enumerate()
        {
            let f = |v: Vec<f64>| {
                v.iter()
                    .map(|x| format!("{x:.3}"))
                    .collect::<Vec<_>>()
                    .join(" ")
            };
            println!(
                "component {k}: weight {w:.3} nu {nu:.0} mean [{}] sd [{}]",
                f(m.iter().copied().collect()),
                f(c.diagonal().iter().map(|v| v.sqrt()).collect())
            );
        }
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
    // Tuning aid: LFD_WIPE_MASS=mx,my,mz and LFD_WIPE_DAMP=dx,dy,dz override the fitted tip
    // dynamics of wiping.
    let triple = |k: &str| {
        std::env::var(k).ok().map(|v| {
            let p: Vec<f64> = v.split(',').map(|x| x.parse().expect(k)).collect();
            [p[0], p[1], p[2]]
        })
    };
    if let Some(fit) = model.wiping_dynamics.as_mut() {
        if let Some(m) = triple("LFD_WIPE_MASS") {
            fit.mass_kg = m;
        }
        if let Some(d) = triple("LFD_WIPE_DAMP") {
            fit.damping_newton_secs_per_metre = d;
        }
        // LFD_WIPE_NO_OFFSET: the fitted acceleration offset set to zero.
        if std::env::var("LFD_WIPE_NO_OFFSET").is_ok() {
            fit.offset_metres_per_sec2 = [0.0; 3];
        }
    }
    if let Some(fit) = &model.wiping_dynamics {
        println!("wiping dynamics: {fit:?}");
    }
    // Tuning aids: LFD_CS_COST=responsible[:min_weight[:marginal_dims]]|majoriser, LFD_CS_HORIZON_SECS,
    // LFD_CS_R_SCALE build the conservative expert.
    let mut cs_options = lfd_tasks::ConservativeOptions::default_for(task);
    if let Ok(v) = std::env::var("LFD_CS_COST") {
        let mut parts = v.split(':');
        cs_options.state_cost = match parts.next() {
            Some("responsible") => policy::StateCost::Responsible {
                min_weight: parts
                    .next()
                    .map_or(0.01, |w| w.parse().expect("min weight")),
                marginal_dims: parts.next().map(|m| m.parse().expect("marginal dims")),
            },
            _ => policy::StateCost::Majoriser,
        };
    }
    if let Some(h) = env("LFD_CS_HORIZON_SECS") {
        cs_options.horizon_secs = (h > 0.0).then_some(h);
    }
    if let Some(n) = env("LFD_CS_RELIN") {
        cs_options.relinearisations = n as usize;
    }
    if let Some(r) = env("LFD_CS_R_SCALE") {
        cs_options.control_cost_scale = r;
    }
    // LFD_CS_PRIOR=0|1 (the prior component in the state density), LFD_CS_NORMAL_SCALE (the
    // wiping normal control cost scale).
    if let Some(v) = env("LFD_CS_PRIOR") {
        cs_options.prior_component = v != 0.0;
    }
    if let Some(v) = env("LFD_CS_NORMAL_SCALE") {
        cs_options.normal_cost_scale = v;
    }
    if let Some(v) = env("LFD_CS_CONTACT") {
        cs_options.contact_dynamics = v != 0.0;
    }
    if std::env::var("LFD_CS_R_DIAG").is_ok() {
        cs_options.diagonal_control_cost = true;
    }
    let mut controller =
        Controller::with_options(&model, calibration.as_ref(), &combo, &cs_options)
            .unwrap_or_else(|e| panic!("{e}"));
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
    // Tuning aid: LFD_TRACE=SEED prints every second of that episode: each expert's mean
    // norm and precision trace, the fused mean norm.
    let trace_seed = env("LFD_TRACE").map(|v| v as u64);
    // LFD_TRACE_EVERY: the trace's period in steps (25 unless set).
    let trace_every = env("LFD_TRACE_EVERY").map_or(25, |v| v.max(1.0) as usize);
    for s in seed..seed + episodes {
        let ep = if trace_seed == Some(s) {
            let q0 = robot_sim::episodes::start_posture(common::scene(task), s).unwrap();
            let mut k = 0usize;
            common::run_episode_traced(&mut controller, s, q0, &mut |obs, step| {
                if k.is_multiple_of(trace_every) {
                    let parts: Vec<String> = step
                        .experts
                        .iter()
                        .map(|(e, g)| {
                            format!(
                                "{} |m| {:.3} trP {:.2e}",
                                e.short(),
                                g.mean().norm(),
                                g.precision_ref().trace()
                            )
                        })
                        .collect();
                    // Along the imitation mean's direction: each expert's precision and mean.
                    let dir = step.experts[0].1.mean().normalize();
                    let along: Vec<String> = step
                        .experts
                        .iter()
                        .map(|(e, g)| {
                            format!(
                                "{} {:.3}@{:.1e}",
                                e.short(),
                                g.mean().dot(&dir),
                                dir.dot(&(g.precision_ref() * &dir))
                            )
                        })
                        .collect();
                    println!("ALONG {}", along.join(" "));
                    if task == Task::Obstacle {
                        use policy::MixturePolicy;
                        let mut im = policy::ImitationPolicy::new(
                            &model.imitation,
                            &(0..7).collect::<Vec<_>>(),
                        )
                        .unwrap();
                        let x = nalgebra::DVector::from_column_slice(&obs.q_rad);
                        let mix = im.act_mixture(0, &x).unwrap();
                        let comps: Vec<String> = mix
                            .weights()
                            .iter()
                            .zip(mix.components())
                            .enumerate()
                            .filter(|(_, (w, _))| **w > 0.05)
                            .map(|(k, (w, g))| {
                                format!(
                                    "k{k} w{w:.2} m{:.3} sd{:.3}",
                                    g.mean().dot(&dir),
                                    dir.dot(&(g.cov() * &dir)).sqrt()
                                )
                            })
                            .collect();
                        println!("MIX {}", comps.join(" | "));
                    }
                    if task == Task::Wiping {
                        // The conservative expert's quadratic model at x: its target x*.
                        let build = if cs_options.prior_component {
                            policy::ConservativePolicy::from_bgmm_with_prior
                        } else {
                            policy::ConservativePolicy::from_bgmm
                        };
                        let cs = build(
                            &model.imitation,
                            &(0..6).collect::<Vec<_>>(),
                            model
                                .wiping_dynamics
                                .as_ref()
                                .unwrap()
                                .dynamics(model.dt_secs)
                                .unwrap(),
                            model.control_cost.clone(),
                        )
                        .unwrap()
                        .with_state_cost(cs_options.state_cost)
                        .unwrap();
                        let x = nalgebra::DVector::from_iterator(
                            6,
                            obs.ee_pos_metres
                                .iter()
                                .chain(&obs.ee_vel_metres_per_sec)
                                .copied(),
                        );
                        let (t, _) = cs.quadratic_model(&x).unwrap();
                        let u = step.fused.mean();
                        println!(
                            "CS x [{:.3} {:.3} {:.3} | {:.3} {:.3} {:.3}] x* [{:.3} {:.3} {:.3} | \
                             {:.3} {:.3} {:.3}] u [{:.1} {:.1} {:.1}]",
                            x[0],
                            x[1],
                            x[2],
                            x[3],
                            x[4],
                            x[5],
                            t[0],
                            t[1],
                            t[2],
                            t[3],
                            t[4],
                            t[5],
                            u[0],
                            u[1],
                            u[2]
                        );
                    }
                    println!(
                        "TRACE t {:.2} ee [{:.3} {:.3} {:.3}] {} | fused |m| {:.3}",
                        obs.t_secs,
                        obs.ee_pos_metres[0],
                        obs.ee_pos_metres[1],
                        obs.ee_pos_metres[2],
                        parts.join(" | "),
                        step.fused.mean().norm()
                    );
                    let fmt = |v: &[f64]| {
                        v.iter()
                            .map(|a| format!("{a:.2}"))
                            .collect::<Vec<_>>()
                            .join(" ")
                    };
                    println!(
                        "STATE q [{}] fused [{}] im [{}]",
                        fmt(&obs.q_rad),
                        fmt(step.fused.mean().as_slice()),
                        fmt(step.experts[0].1.mean().as_slice())
                    );
                }
                k += 1;
            })
        } else {
            common::run_episode(&mut controller, s)
        };
        println!(
            "{task} {combo} seed {s}: {} after {:.2} s, touched {}, peak command {:.3}, peak joint \
             speed {:.2} rad/s, step errors {}",
            ep.status, ep.secs, ep.touched, ep.peak_command, ep.peak_joint_speed, ep.step_errors
        );
        if task == Task::Wiping {
            println!(
                "  wiping seed {s}: force {:.2} N, pressing {:.2}, circle distance {:.1} cm, {:.2} \
                 turns, wiped {:.0} %",
                ep.mean_normal_force,
                ep.pressing,
                100.0 * ep.circle_distance,
                ep.turns,
                100.0 * ep.wiped
            );
        }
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
        let cd = results.iter().map(|e| e.circle_distance).sum::<f64>() / n;
        let turns = results.iter().map(|e| e.turns).sum::<f64>() / n;
        let wiped = results.iter().map(|e| e.wiped).sum::<f64>() / n;
        println!(
            "WIPING {combo}: mean normal force {f:.2} N, while pressing {fp:.2} N ({} of {} \
             episodes pressed; demonstrated {demo:.2} N); circle distance {:.1} cm, {turns:.2} \
             turns in the last window, wiped {:.0} %",
            pressed.len(),
            results.len(),
            100.0 * cd,
            100.0 * wiped
        );
    }
}
