//! Obstacle outcomes on simulated constructed cases.

use robot_sim::outcome::{
    GraspPose, ObstacleCriteria, ObstacleMonitor, ObstacleState, ObstacleStatus,
};
use robot_sim::panda::{Command, PandaSim};
use robot_sim::scenes::Scene;

#[test]
fn driving_the_peg_into_the_table_is_a_collision() {
    let mut sim = PandaSim::new(Scene::ObstacleNavigation, 2).unwrap();
    let mut m = ObstacleMonitor::new(
        ObstacleCriteria::default(),
        GraspPose::default(),
        &ObstacleState::of(&sim),
    );
    assert_eq!(m.status(), ObstacleStatus::InProgress);
    sim.command(Command::CartesianVelocity {
        v_metres_per_sec: [0.0, 0.0, -0.3],
    })
    .unwrap();
    for _ in 0..300 {
        sim.step(0.01).unwrap();
        if m.update(&ObstacleState::of(&sim)) != ObstacleStatus::InProgress {
            break;
        }
    }
    assert_eq!(m.status(), ObstacleStatus::Collided);
    let table = robot_sim::scenes::geom_id(sim.model(), "table").unwrap();
    assert!(m.collision_geoms().unwrap().contains(&table));
}
