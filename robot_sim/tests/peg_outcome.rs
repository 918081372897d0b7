//! Peg-in-hole outcomes on physically simulated constructed cases.

use nalgebra::Vector3;
use robot_sim::outcome::{PegInHoleCriteria, PegInHoleMonitor, PegInHoleStatus};
use robot_sim::panda::{Command, PandaSim, Q_HOME_RAD};
use robot_sim::scenes::Scene;

/// Drives the peg tip to `target` (world, metres) with a proportional Cartesian velocity law,
/// stepping the monitor every 5 ms; stops early on a terminal status.
fn servo_to(
    sim: &mut PandaSim,
    monitor: &mut PegInHoleMonitor,
    target: Vector3<f64>,
    max_secs: f64,
) -> PegInHoleStatus {
    for _ in 0..(max_secs / 0.005) as usize {
        let tip = Vector3::from(sim.observe().ee_pos_metres);
        let mut v = (target - tip) * 4.0;
        if v.norm() > 0.1 {
            v *= 0.1 / v.norm();
        }
        sim.command(Command::CartesianVelocity {
            v_metres_per_sec: v.into(),
        })
        .unwrap();
        sim.step(0.005).unwrap();
        let status = monitor.update(&sim.peg_in_hole_state().unwrap());
        if status != PegInHoleStatus::InProgress {
            return status;
        }
    }
    monitor.status()
}

fn start() -> (PandaSim, PegInHoleMonitor, Vector3<f64>) {
    let mut sim = PandaSim::new(Scene::PegInHole, 0).unwrap();
    sim.set_posture(&Q_HOME_RAD).unwrap();
    sim.step(0.2).unwrap();
    let state = sim.peg_in_hole_state().unwrap();
    let rim = Vector3::from(sim.observe().ee_pos_metres) - state.tip_in_rim_frame_metres;
    let monitor = PegInHoleMonitor::new(PegInHoleCriteria::default(), &state);
    (sim, monitor, rim)
}

#[test]
fn a_clean_insertion_is_detected() {
    let (mut sim, mut monitor, rim) = start();
    let above = rim + Vector3::new(0.0, 0.0, 0.03);
    assert_eq!(
        servo_to(&mut sim, &mut monitor, above, 4.0),
        PegInHoleStatus::InProgress
    );
    let inside = rim + Vector3::new(0.0, 0.0, -0.03);
    assert_eq!(
        servo_to(&mut sim, &mut monitor, inside, 3.0),
        PegInHoleStatus::Inserted
    );
    assert!(
        !monitor.touched(),
        "a centred vertical insertion has 3 mm of clearance"
    );
}

#[test]
fn hitting_the_tube_from_the_side_touches_and_displaces_the_receptacle() {
    let (mut sim, mut monitor, rim) = start();
    // Beside the tube (in -x), level with its upper part, then through it.
    let beside = rim + Vector3::new(-0.08, 0.0, -0.03);
    assert_eq!(
        servo_to(
            &mut sim,
            &mut monitor,
            rim + Vector3::new(-0.08, 0.0, 0.03),
            4.0
        ),
        PegInHoleStatus::InProgress
    );
    assert_eq!(
        servo_to(&mut sim, &mut monitor, beside, 2.0),
        PegInHoleStatus::InProgress
    );
    let through = rim + Vector3::new(0.08, 0.0, -0.03);
    assert_eq!(
        servo_to(&mut sim, &mut monitor, through, 4.0),
        PegInHoleStatus::ReceptacleDisplaced
    );
    assert!(monitor.touched());
}

#[test]
fn hovering_above_the_hole_times_out() {
    let mut sim = PandaSim::new(Scene::PegInHole, 1).unwrap();
    let criteria = PegInHoleCriteria {
        timeout_secs: 1.0,
        ..PegInHoleCriteria::default()
    };
    let mut monitor = PegInHoleMonitor::new(criteria, &sim.peg_in_hole_state().unwrap());
    sim.step(0.995).unwrap();
    assert_eq!(
        monitor.update(&sim.peg_in_hole_state().unwrap()),
        PegInHoleStatus::InProgress
    );
    sim.step(0.01).unwrap();
    assert_eq!(
        monitor.update(&sim.peg_in_hole_state().unwrap()),
        PegInHoleStatus::TimedOut
    );
    assert!(!monitor.touched());
    assert!(
        PandaSim::new(Scene::Wiping, 0)
            .unwrap()
            .peg_in_hole_state()
            .is_none()
    );
}
