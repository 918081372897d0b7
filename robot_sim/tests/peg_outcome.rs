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
        let tip = Vector3::from(sim.robot_state().ee_pos_metres);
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
    let rim = Vector3::from(sim.robot_state().ee_pos_metres) - state.tip_in_rim_frame_metres;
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

#[test]
fn pressing_on_the_rim_without_progress_is_stuck() {
    let (mut sim, mut monitor, rim) = start();
    // Over the tube's wall (hole radius 2 cm, wall 6 mm), then down onto it.
    let over_wall = rim + Vector3::new(0.03, 0.0, 0.03);
    assert_eq!(
        servo_to(&mut sim, &mut monitor, over_wall, 4.0),
        PegInHoleStatus::InProgress
    );
    let into_wall = rim + Vector3::new(0.03, 0.0, -0.003);
    let status = servo_to(&mut sim, &mut monitor, into_wall, 4.0);
    assert_eq!(
        status,
        PegInHoleStatus::Stuck,
        "{:?}",
        sim.peg_in_hole_state()
    );
    assert!(monitor.touched());
}

/// A constructed state: the tip at `p` in the rim frame, touching or not.
fn state(t: f64, p: [f64; 3], touching: bool) -> robot_sim::outcome::PegInHoleState {
    robot_sim::outcome::PegInHoleState {
        time_secs: t,
        tip_in_rim_frame_metres: Vector3::from(p),
        receptacle_from_carrier_metres: Vector3::new(0.0, 0.0, 0.015),
        receptacle_tilt_rad: 0.0,
        peg_touches_receptacle: touching,
    }
}

#[test]
fn contact_with_progress_or_breaks_is_not_stuck() {
    let criteria = PegInHoleCriteria::default();
    // Sliding along the rim: 5 mm every half second, always in contact.
    let mut m = PegInHoleMonitor::new(criteria, &state(0.0, [0.03, 0.0, 0.0], true));
    for k in 1..=8 {
        let s = state(0.5 * k as f64, [0.03 - 0.005 * k as f64, 0.0, 0.01], true);
        assert_eq!(m.update(&s), PegInHoleStatus::InProgress, "step {k}");
    }
    // Touching on and off at the same place: each break restarts the clock.
    let mut m = PegInHoleMonitor::new(criteria, &state(0.0, [0.03, 0.0, 0.0], true));
    for k in 1..=8 {
        let s = state(0.5 * k as f64, [0.03, 0.0, 0.0], k % 3 != 0);
        assert_eq!(m.update(&s), PegInHoleStatus::InProgress, "step {k}");
    }
    // Pressing still: stuck once 2 s have passed.
    let mut m = PegInHoleMonitor::new(criteria, &state(0.0, [0.03, 0.0, 0.0], true));
    assert_eq!(
        m.update(&state(1.9, [0.0301, 0.0, 0.0], true)),
        PegInHoleStatus::InProgress
    );
    assert_eq!(
        m.update(&state(2.0, [0.0302, 0.0, 0.0], true)),
        PegInHoleStatus::Stuck
    );
}
