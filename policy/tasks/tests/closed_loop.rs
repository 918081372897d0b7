//! The learned pixel Jacobian against the cameras' true one, the pixel-space conservative
//! policy on the linearised dynamics, and short closed-loop episodes against `PandaSim`.

mod common;

use lfd_tasks::{Combination, Controller, Observation, Recipe, Task};
use nalgebra::{DMatrix, Point3, Vector3};
use robot_sim::episodes::start_posture;
use robot_sim::panda::PandaSim;
use robot_sim::scenes::Scene;

/// Largest relative Frobenius error of the learned Jacobian at start-region points.
const JACOBIAN_REL_TOL: f64 = 0.15;

fn true_jacobian(sim: &PandaSim, cams: &[robot_sim::camera::CameraModel]) -> DMatrix<f64> {
    // The peg's tracked point moves one to one with the tip (orientation held).
    let peg = sim.tracked_points_metres().unwrap().0;
    let h = 1e-5;
    DMatrix::from_fn(4, 3, |r, c| {
        let cam = &cams[r / 2];
        let mut plus = peg;
        let mut minus = peg;
        plus[c] += h;
        minus[c] -= h;
        let p = cam.project(&Point3::from(plus)).unwrap()[r % 2];
        let m = cam.project(&Point3::from(minus)).unwrap()[r % 2];
        (p - m) / (2.0 * h)
    })
}

#[test]
fn learned_pixel_jacobian_matches_the_cameras() {
    let (_, cal) = common::trained(Task::PegInHole, 0, &Recipe::default_for(Task::PegInHole));
    let cal = cal.unwrap();
    let mut sim = PandaSim::new(Scene::PegInHole, 0).unwrap();
    let cams = common::cameras(&sim);
    let mut worst: f64 = 0.0;
    let mut sum = 0.0;
    let n = 10;
    for seed in 0..n {
        let q = start_posture(Scene::PegInHole, 500 + seed).unwrap();
        sim.set_posture(&q).unwrap();
        let tip = sim.robot_state().ee_pos_metres;
        let want = true_jacobian(&sim, &cams);
        let got = cal.jacobian(&tip).unwrap();
        let err = (&got - &want).norm() / want.norm();
        println!("start {seed}: tip {tip:.3?}, relative Frobenius error {err:.3}");
        worst = worst.max(err);
        sum += err;
    }
    println!("mean {:.3}, worst {worst:.3}", sum / n as f64);
    assert!(worst < JACOBIAN_REL_TOL, "worst relative error {worst}");
}

/// Distance (px) from `x` to the nearest demonstrated state.
fn nearest(demos: &lfd_data::Dataset, x: &[f64; 4]) -> f64 {
    demos
        .demos
        .iter()
        .flat_map(|d| &d.x)
        .map(|s| {
            s.iter()
                .zip(x)
                .map(|(a, b)| (a - b) * (a - b))
                .sum::<f64>()
                .sqrt()
        })
        .fold(f64::INFINITY, f64::min)
}

#[test]
fn pixel_conservative_policy_with_a_tall_b_returns_to_the_data() {
    let recipe = Recipe::default_for(Task::PegInHole);
    let (model, cal) = common::trained(Task::PegInHole, 0, &recipe);
    let cal = cal.unwrap();
    let demos = common::demonstrations(Task::PegInHole, 0);
    let mut c = Controller::new(&model, Some(&cal), &"cs".parse().unwrap()).unwrap();
    let mut sim = PandaSim::new(Scene::PegInHole, 0).unwrap();
    let cams = common::cameras(&sim);
    // Start-region starts (up to 18 cm above the rim, 10 cm aside), consistent pixels. A start
    // pushed off the data's 3-D manifold (e.g. +25 px in du1 only) is not brought back: the
    // off-manifold part cannot be moved and the law diverges (34 -> 91 px measured); the
    // crate docs note it.
    for (seed, push_px) in [(600, 0.0), (601, 0.0), (604, 0.0), (605, 0.0)] {
        let q = start_posture(Scene::PegInHole, seed).unwrap();
        sim.set_posture(&q).unwrap();
        let mut x_ee = Vector3::from(sim.robot_state().ee_pos_metres);
        let mut x = common::pixel_state(&cams, &sim).unwrap();
        // A far start: pushed off the manifold of the data too.
        x[0] += push_px;
        x[3] -= push_px;
        let d0 = nearest(&demos, &x);
        c.reset();
        for k in 0..400 {
            let obs = Observation {
                t_secs: k as f64 * 0.02,
                q_rad: [0.0; 7],
                ee_pos_metres: x_ee.into(),
                ee_vel_metres_per_sec: [0.0; 3],
                pixels: Some(x),
            };
            let u = c.step(&obs).unwrap().fused.mean().clone();
            let j = cal.jacobian(&x_ee.into()).unwrap();
            let dx = &j * &u * 0.02;
            for i in 0..4 {
                x[i] += dx[i];
            }
            x_ee += Vector3::new(u[0], u[1], u[2]) * 0.02;
        }
        let d1 = nearest(&demos, &x);
        println!("start {seed} (push {push_px} px): {d0:.1} px -> {d1:.1} px from the data");
        // The direction off the data's manifold that B cannot move stays: only closer, not 0.
        assert!(
            d1.is_finite() && d1 < d0,
            "start {seed}: {d0:.1} -> {d1:.1} px"
        );
    }
}

#[test]
fn peg_im_cs_oc_inserts_the_peg() {
    let task = Task::PegInHole;
    let (model, cal) = common::trained(task, 0, &Recipe::default_for(task));
    let combo: Combination = "im+cs+oc".parse().unwrap();
    let mut c = Controller::new(&model, cal.as_ref(), &combo).unwrap();
    // In-process, on projected pixels, the default recipe (the block-diagonal, decorrelated
    // prior) inserted 8 of these 10 (15 of 2000-2019; crate docs): at least 7.
    let mut inserted = 0;
    for seed in 2000..2010 {
        let ep = common::run_episode(&mut c, seed);
        println!("{seed}: {} in {:.2} s", ep.status, ep.secs);
        inserted += usize::from(ep.success);
        assert_eq!(ep.step_errors, 0);
    }
    assert!(inserted >= 7, "{inserted} of 10 inserted");
}

/// The paper's claim for the obstacle task (Sec. V-A): fused with the conservative policy,
/// the imitation reaches the grasp pose from far starts, while the non-Bayesian GMR policy
/// (and the imitation alone) leave the demonstrated states and collide or stall. Data seed
/// 0, far starts 2000-2005 (not tuning seeds): im+cs 5 of 6 reached without a collision
/// (2000 stalls); gmr 0 of 6 (5 collisions), im 0 of 6.
#[test]
fn obstacle_im_cs_reaches_where_gmr_and_imitation_alone_fail() {
    let task = Task::Obstacle;
    let (model, _) = common::trained(task, 0, &Recipe::default_for(task));
    let run = |combo: &str| {
        let mut c = Controller::new(&model, None, &combo.parse().unwrap()).unwrap();
        (2000..2006)
            .map(|seed| {
                let ep = common::run_episode(&mut c, seed);
                println!("{combo} {seed}: {} in {:.2} s", ep.status, ep.secs);
                assert_eq!(ep.step_errors, 0);
                ep
            })
            .collect::<Vec<_>>()
    };
    let fused = run("im+cs");
    let gmr = run("gmr");
    let im = run("im");
    let reached = |eps: &[common::Episode]| eps.iter().filter(|e| e.success).count();
    let collided = |eps: &[common::Episode]| {
        eps.iter()
            .filter(|e| e.status.starts_with("Collided"))
            .count()
    };
    assert!(
        reached(&fused) >= 5,
        "im+cs reached {} of 6",
        reached(&fused)
    );
    assert_eq!(collided(&fused), 0, "im+cs collided");
    assert!(reached(&gmr) <= 1, "gmr reached {} of 6", reached(&gmr));
    assert!(collided(&gmr) >= 3, "gmr collided {} of 6", collided(&gmr));
    assert!(reached(&im) <= 1, "im reached {} of 6", reached(&im));
}

/// Wiping (paper Sec. V-C, Fig. 8): the product presses with about the demonstrated force
/// and wipes the circle, where imitation alone drifts off it; the conservative policy alone
/// circles near the circle without pressing. Data seed 0, starts 2000-2005 (not tuning seeds),
/// 20 s each, means over the last 10 s; measured: see the asserts' messages (printed).
#[test]
fn wiping_im_cs_presses_and_wipes_where_imitation_drifts_and_cs_circles_without_pressing() {
    let task = Task::Wiping;
    let (model, _) = common::trained(task, 0, &Recipe::default_for(task));
    let demonstrated = common::demonstrated_normal_force(&common::demonstrations(task, 0));
    struct Means {
        force: f64,
        distance: f64,
        turns: f64,
        wiped: f64,
    }
    let run = |combo: &str| {
        let mut c = Controller::new(&model, None, &combo.parse().unwrap()).unwrap();
        let eps: Vec<common::Episode> = (2000..2006)
            .map(|seed| {
                let ep = common::run_episode(&mut c, seed);
                println!(
                    "{combo} {seed}: {}; {:.1} cm from the circle, {:.2} turns",
                    ep.status,
                    100.0 * ep.circle_distance,
                    ep.turns
                );
                assert_eq!(ep.step_errors, 0);
                ep
            })
            .collect();
        let n = eps.len() as f64;
        let mean = |f: &dyn Fn(&common::Episode) -> f64| eps.iter().map(f).sum::<f64>() / n;
        Means {
            force: mean(&|e| e.mean_normal_force),
            distance: mean(&|e| e.circle_distance),
            turns: mean(&|e| e.turns),
            wiped: mean(&|e| e.wiped),
        }
    };
    let fused = run("im+cs");
    let im = run("im");
    let cs = run("cs");
    println!(
        "demonstrated {demonstrated:.2} N; im+cs {:.2} N {:.3} m wiped {:.2}; im {:.3} m; cs {:.2} \
         N {:.3} m {:.2} turns",
        fused.force, fused.distance, fused.wiped, im.distance, cs.force, cs.distance, cs.turns
    );
    assert!(
        fused.force > 0.6 * demonstrated && fused.force < 1.3 * demonstrated,
        "im+cs presses {:.2} N against the demonstrated {demonstrated:.2} N",
        fused.force
    );
    assert!(
        fused.wiped >= 0.5,
        "im+cs wiped {:.2} of the circle",
        fused.wiped
    );
    assert!(
        im.distance > 3.0 * fused.distance,
        "imitation alone {:.3} m from the circle, the product {:.3} m",
        im.distance,
        fused.distance
    );
    assert!(
        cs.force < 0.5,
        "the conservative policy alone presses {:.2} N",
        cs.force
    );
    assert!(
        cs.distance <= 0.03 && cs.turns > 0.2,
        "the conservative policy alone: {:.3} m from the circle, {:.2} turns in 10 s",
        cs.distance,
        cs.turns
    );
}
