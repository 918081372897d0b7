//! The step-wise experts driven one tick at a time through only `robot_state()` and
//! `scene_truth()`, as a controller in another process would, complete their tasks; the
//! outcome monitors are fed by the evaluator (the test).

use robot_sim::demos::SAMPLE_PERIOD_SECS;
use robot_sim::experts::{ObstacleExpert, TaskExpert};
use robot_sim::outcome::{
    GraspPose, ObstacleCriteria, ObstacleMonitor, ObstacleState, ObstacleStatus, PegInHoleCriteria,
    PegInHoleMonitor, PegInHoleStatus,
};
use robot_sim::panda::{PandaSim, RobotState, SceneTruth};
use robot_sim::scenes::Scene;

/// What crosses the process boundary: serialised and parsed back, as a service would.
fn received(sim: &PandaSim) -> (RobotState, SceneTruth) {
    let robot = serde_json::to_string(&sim.robot_state()).unwrap();
    let truth = serde_json::to_string(&sim.scene_truth()).unwrap();
    (
        serde_json::from_str(&robot).unwrap(),
        serde_json::from_str(&truth).unwrap(),
    )
}

#[test]
fn the_peg_expert_inserts_the_peg_tick_by_tick() {
    for seed in [1, 2, 3] {
        let mut sim = PandaSim::new(Scene::PegInHole, 0).unwrap();
        sim.reset(seed, None).unwrap();
        let (robot, truth) = received(&sim);
        let mut expert = TaskExpert::plan(Scene::PegInHole, seed, &robot, &truth).unwrap();
        let mut monitor = PegInHoleMonitor::new(
            PegInHoleCriteria::default(),
            &sim.peg_in_hole_state().unwrap(),
        );
        let mut k = 0;
        while monitor.status() == PegInHoleStatus::InProgress && k < 300 {
            let (robot, truth) = received(&sim);
            let command = expert.command(k as f64 * SAMPLE_PERIOD_SECS, &robot, &truth);
            assert!(Scene::PegInHole.allows(&command));
            sim.command(command).unwrap();
            sim.step(SAMPLE_PERIOD_SECS).unwrap();
            monitor.update(&sim.peg_in_hole_state().unwrap());
            k += 1;
        }
        println!("peg seed {seed}: {:?} after {k} ticks", monitor.status());
        assert_eq!(monitor.status(), PegInHoleStatus::Inserted, "seed {seed}");
    }
}

#[test]
fn the_obstacle_expert_reaches_the_grasp_pose_without_collision() {
    for seed in [1, 2] {
        let mut sim = PandaSim::new(Scene::ObstacleNavigation, 0).unwrap();
        sim.reset(seed, None).unwrap();
        let (robot, truth) = received(&sim);
        let mut expert = ObstacleExpert::plan(seed, &robot, &truth).unwrap();
        let mut monitor = ObstacleMonitor::new(
            ObstacleCriteria::default(),
            GraspPose::default(),
            &ObstacleState::from_state(&robot, &truth),
        );
        let n = (expert.duration_secs() / SAMPLE_PERIOD_SECS).round() as usize;
        for k in 0..n {
            let (robot, truth) = received(&sim);
            let command = expert.command(k as f64 * SAMPLE_PERIOD_SECS, &robot, &truth);
            assert!(Scene::ObstacleNavigation.allows(&command));
            sim.command(command).unwrap();
            sim.step(SAMPLE_PERIOD_SECS).unwrap();
            let (robot, truth) = received(&sim);
            monitor.update(&ObstacleState::from_state(&robot, &truth));
        }
        let (robot, truth) = received(&sim);
        let (ep, er) = monitor.errors(&ObstacleState::from_state(&robot, &truth));
        println!(
            "obstacle seed {seed}: {:?}, {ep:.4} m, {er:.4} rad",
            monitor.status()
        );
        assert_eq!(monitor.status(), ObstacleStatus::Reached, "seed {seed}");
        assert_eq!(monitor.collision_geoms(), None);
    }
}

#[test]
fn the_wiping_expert_presses_on_the_board_from_a_recovery_start() {
    let mut sim = PandaSim::new(Scene::Wiping, 0).unwrap();
    sim.reset(5, None).unwrap();
    let (robot, truth) = received(&sim);
    let mut expert = TaskExpert::plan(Scene::Wiping, 5, &robot, &truth).unwrap();
    let n = (expert.duration_secs() / SAMPLE_PERIOD_SECS).round() as usize;
    let mut pressing = 0;
    for k in 0..n {
        let (robot, truth) = received(&sim);
        let command = expert.command(k as f64 * SAMPLE_PERIOD_SECS, &robot, &truth);
        assert!(Scene::Wiping.allows(&command));
        sim.command(command).unwrap();
        sim.step(SAMPLE_PERIOD_SECS).unwrap();
        let truth = sim.scene_truth();
        assert!(
            !truth.arm_collides(),
            "tick {k}: {:?}",
            truth.arm_collision_geoms
        );
        if k >= n - 100 && truth.board_normal_force_newtons.unwrap() > 3.0 {
            pressing += 1;
        }
    }
    assert!(
        pressing >= 99,
        "pressing in {pressing} of the last 100 ticks"
    );
}
