//! The three control modes of `PandaSim` track their commands and respect the limits.

use nalgebra::{UnitQuaternion, Vector3};
use robot_sim::SimError;
use robot_sim::panda::sim::{CARTESIAN_SPEED_MAX_METRES_PER_SEC, FORCE_MAX_NEWTONS};
use robot_sim::panda::{
    Command, DQ_MAX_RAD_PER_SEC, N_JOINTS, PandaSim, Q_MAX_RAD, Q_MIN_RAD, RobotState,
};
use robot_sim::scenes::{BOARD_SURFACE_Z_METRES, Scene};

fn within_limits(obs: &RobotState) -> bool {
    (0..N_JOINTS)
        .all(|j| obs.q_rad[j] >= Q_MIN_RAD[j] - 1e-3 && obs.q_rad[j] <= Q_MAX_RAD[j] + 1e-3)
}

fn quat(obs: &RobotState) -> UnitQuaternion<f64> {
    let [w, x, y, z] = obs.ee_quat_wxyz;
    UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z))
}

#[test]
fn pandasim_is_send() {
    fn assert_send<T: Send>() {}
    assert_send::<PandaSim>();
}

#[test]
fn joint_velocity_is_tracked_within_two_percent() {
    let mut sim = PandaSim::new(Scene::ObstacleNavigation, 1).unwrap();
    let dq = [0.3, -0.2, 0.25, 0.3, -0.4, 0.3, 0.5];
    sim.command(Command::JointVelocity { dq_rad_per_sec: dq })
        .unwrap();
    let info = sim.step(0.3).unwrap();
    assert!(!info.command_clamped && !info.at_position_limit);
    let q1 = sim.robot_state().q_rad;
    sim.step(0.5).unwrap();
    let obs = sim.robot_state();
    for j in 0..N_JOINTS {
        let mean = (obs.q_rad[j] - q1[j]) / 0.5;
        assert!(
            (mean - dq[j]).abs() < 0.02 * dq[j].abs(),
            "joint {j}: {mean} vs {}",
            dq[j]
        );
        let now = obs.dq_rad_per_sec[j];
        assert!(
            (now - dq[j]).abs() < 0.05 * dq[j].abs(),
            "joint {j}: {now} vs {}",
            dq[j]
        );
    }
}

#[test]
fn joint_velocity_is_clamped_to_the_velocity_limits() {
    let mut sim = PandaSim::new(Scene::ObstacleNavigation, 2).unwrap();
    let mut dq = [0.0; N_JOINTS];
    dq[0] = 10.0;
    sim.command(Command::JointVelocity { dq_rad_per_sec: dq })
        .unwrap();
    let info = sim.step(0.2).unwrap();
    assert!(info.command_clamped);
    let q1 = sim.robot_state().q_rad[0];
    sim.step(0.2).unwrap();
    let obs = sim.robot_state();
    let mean = (obs.q_rad[0] - q1) / 0.2;
    assert!(
        (mean - DQ_MAX_RAD_PER_SEC[0]).abs() < 0.03 * DQ_MAX_RAD_PER_SEC[0],
        "{mean}"
    );
    assert!(obs.dq_rad_per_sec[0] <= DQ_MAX_RAD_PER_SEC[0] * 1.02);
}

#[test]
fn joint_velocity_stops_at_the_position_limits() {
    let mut sim = PandaSim::new(Scene::ObstacleNavigation, 3).unwrap();
    // Joint 1 and joint 4 towards their upper limits (the elbow straightens), joint 7 towards
    // its lower limit: motions along which no links meet.
    let mut dq = [0.0; N_JOINTS];
    dq[0] = 2.0;
    dq[3] = 2.0;
    dq[6] = -2.0;
    sim.command(Command::JointVelocity { dq_rad_per_sec: dq })
        .unwrap();
    let mut hit_limit = false;
    for _ in 0..20 {
        hit_limit |= sim.step(0.1).unwrap().at_position_limit;
        assert!(
            within_limits(&sim.robot_state()),
            "{:?}",
            sim.robot_state().q_rad
        );
    }
    let obs = sim.robot_state();
    assert!(hit_limit);
    assert!(sim.self_contacts().is_empty(), "{:?}", sim.self_contacts());
    assert!(
        (obs.q_rad[0] - Q_MAX_RAD[0]).abs() < 0.02,
        "{}",
        obs.q_rad[0]
    );
    assert!(
        (obs.q_rad[3] - Q_MAX_RAD[3]).abs() < 0.02,
        "{}",
        obs.q_rad[3]
    );
    assert!(
        (obs.q_rad[6] - Q_MIN_RAD[6]).abs() < 0.02,
        "{}",
        obs.q_rad[6]
    );
    assert!(
        obs.dq_rad_per_sec.iter().all(|v| v.abs() < 0.05),
        "{:?}",
        obs.dq_rad_per_sec
    );
}

#[test]
fn a_nan_command_is_rejected_and_the_robot_holds_still() {
    let mut sim = PandaSim::new(Scene::PegInHole, 4).unwrap();
    sim.command(Command::JointVelocity {
        dq_rad_per_sec: [0.3; N_JOINTS],
    })
    .unwrap();
    sim.step(0.2).unwrap();
    for bad in [
        Command::JointVelocity {
            dq_rad_per_sec: [0.1, f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0],
        },
        Command::CartesianVelocity {
            v_metres_per_sec: [f64::INFINITY, 0.0, 0.0],
        },
        Command::CartesianForce {
            force_newtons: [0.0, 0.0, f64::NAN],
        },
    ] {
        let err = sim.command(bad).unwrap_err();
        assert!(matches!(err, SimError::InvalidCommand { .. }), "{err}");
        assert_eq!(sim.current_command(), Command::Hold);
        // Let the motion from before the rejection decay, then the arm stays put.
        sim.step(0.3).unwrap();
        let before = sim.robot_state();
        sim.step(0.5).unwrap();
        let after = sim.robot_state();
        for j in 0..N_JOINTS {
            assert!((after.q_rad[j] - before.q_rad[j]).abs() < 1e-3, "joint {j}");
            assert!(after.q_rad[j].is_finite() && after.dq_rad_per_sec[j].abs() < 1e-2);
        }
    }
}

#[test]
fn cartesian_velocity_is_tracked_with_the_orientation_held() {
    let mut sim = PandaSim::new(Scene::PegInHole, 5).unwrap();
    let v = Vector3::new(0.05, 0.03, -0.04);
    let start = sim.robot_state();
    sim.command(Command::CartesianVelocity {
        v_metres_per_sec: v.into(),
    })
    .unwrap();
    sim.step(0.3).unwrap();
    let p1 = Vector3::from(sim.robot_state().ee_pos_metres);
    sim.step(1.0).unwrap();
    let obs = sim.robot_state();
    let mean = (Vector3::from(obs.ee_pos_metres) - p1) / 1.0;
    assert!(
        mean.normalize().dot(&v.normalize()) > 0.999,
        "{mean} vs {v}"
    );
    assert!(
        (mean.norm() - v.norm()).abs() < 0.03 * v.norm(),
        "{mean} vs {v}"
    );
    let now = Vector3::from(obs.ee_vel_metres_per_sec);
    assert!((now - v).norm() < 0.05 * v.norm(), "{now} vs {v}");
    let turned = quat(&obs).angle_to(&quat(&start));
    assert!(turned < 0.01, "orientation drifted by {turned} rad");
}

#[test]
fn cartesian_velocity_respects_speed_and_joint_limits() {
    let mut sim = PandaSim::new(Scene::PegInHole, 6).unwrap();
    // Far above the reachable workspace: the arm stretches until the elbow reaches its limit.
    sim.command(Command::CartesianVelocity {
        v_metres_per_sec: [0.0, 0.0, 5.0],
    })
    .unwrap();
    let mut clamped = false;
    for _ in 0..30 {
        let info = sim.step(0.1).unwrap();
        clamped |= info.command_clamped;
        let obs = sim.robot_state();
        assert!(within_limits(&obs), "{:?}", obs.q_rad);
        let speed = Vector3::from(obs.ee_vel_metres_per_sec).norm();
        assert!(
            speed <= CARTESIAN_SPEED_MAX_METRES_PER_SEC * 1.05,
            "{speed}"
        );
        for (j, (dq, limit)) in obs
            .dq_rad_per_sec
            .iter()
            .zip(DQ_MAX_RAD_PER_SEC)
            .enumerate()
        {
            assert!(
                dq.abs() <= limit * 1.05,
                "joint {j}: {dq} rad/s at t {}",
                obs.time_secs
            );
        }
    }
    assert!(clamped);
    let obs = sim.robot_state();
    assert!(obs.ee_pos_metres[2] > 0.7, "{:?}", obs.ee_pos_metres);
}

/// Lowers the peg tip to `height_metres` above the board with the Cartesian velocity mode.
fn lower_to_board(sim: &mut PandaSim, height_metres: f64) {
    sim.command(Command::CartesianVelocity {
        v_metres_per_sec: [0.0, 0.0, -0.15],
    })
    .unwrap();
    for _ in 0..400 {
        if sim.robot_state().ee_pos_metres[2] < BOARD_SURFACE_Z_METRES + height_metres {
            break;
        }
        sim.step(0.005).unwrap();
    }
    sim.command(Command::Hold).unwrap();
    sim.step(0.2).unwrap();
    assert!(sim.robot_state().ee_pos_metres[2] < BOARD_SURFACE_Z_METRES + height_metres + 0.005);
}

#[test]
fn force_mode_presses_on_the_board_with_the_commanded_normal_force() {
    let mut sim = PandaSim::new(Scene::Wiping, 7).unwrap();
    lower_to_board(&mut sim, 0.01);
    assert_eq!(sim.scene_truth().board_normal_force_newtons, Some(0.0));
    let touch = sim
        .model()
        .name_to_id(
            robot_sim::mujoco_rs::prelude::MjtObjBase::mjOBJ_SENSOR,
            "board_touch",
        )
        .unwrap();
    let adr = sim.model().sensor_adr()[touch] as usize;
    for force in [5.0, 15.0, 30.0] {
        sim.command(Command::CartesianForce {
            force_newtons: [0.0, 0.0, -force],
        })
        .unwrap();
        sim.step(1.0).unwrap();
        let mut sum = 0.0;
        let mut touch_sum = 0.0;
        for _ in 0..100 {
            sim.step(0.005).unwrap();
            sum += sim.scene_truth().board_normal_force_newtons.unwrap();
            touch_sum += sim.data().sensordata()[adr];
        }
        let mean = sum / 100.0;
        assert!((mean - force).abs() < 0.05 * force, "{mean} N vs {force} N");
        assert!(
            (touch_sum / 100.0 - force).abs() < 0.05 * force,
            "touch sensor {touch_sum}"
        );
        let tip = sim.robot_state().ee_pos_metres[2];
        assert!(
            (tip - BOARD_SURFACE_Z_METRES).abs() < 0.003,
            "tip at {tip} m"
        );
    }
}

#[test]
fn force_commands_are_clamped_and_the_arm_stays_finite() {
    let mut sim = PandaSim::new(Scene::Wiping, 8).unwrap();
    lower_to_board(&mut sim, 0.01);
    sim.command(Command::CartesianForce {
        force_newtons: [0.0, 0.0, -1000.0],
    })
    .unwrap();
    let info = sim.step(1.0).unwrap();
    assert!(info.command_clamped);
    let mut sum = 0.0;
    for _ in 0..100 {
        sim.step(0.005).unwrap();
        sum += sim.scene_truth().board_normal_force_newtons.unwrap();
    }
    let mean = sum / 100.0;
    assert!(
        mean < FORCE_MAX_NEWTONS * 1.1 && mean > FORCE_MAX_NEWTONS * 0.8,
        "{mean} N"
    );
    let obs = sim.robot_state();
    assert!(
        obs.q_rad
            .iter()
            .chain(obs.tau_newton_metres.iter())
            .all(|v| v.is_finite())
    );
    assert!(within_limits(&obs));
}

#[test]
fn steps_must_be_positive_multiples_of_the_timestep() {
    let mut sim = PandaSim::new(Scene::Wiping, 9).unwrap();
    for dt in [0.0, -0.01, f64::NAN, f64::INFINITY, 0.0015, 100.0] {
        assert!(
            matches!(sim.step(dt), Err(SimError::InvalidStep { .. })),
            "{dt}"
        );
    }
    assert_eq!(sim.step(0.004).unwrap().substeps, 4);
}

#[test]
fn the_seed_determines_the_run() {
    let run = |seed| {
        let mut sim = PandaSim::new(Scene::ObstacleNavigation, seed).unwrap();
        sim.command(Command::CartesianVelocity {
            v_metres_per_sec: [0.02, 0.0, 0.0],
        })
        .unwrap();
        sim.step(0.1).unwrap();
        sim.robot_state()
    };
    assert_eq!(run(11), run(11));
    assert_ne!(run(11).q_rad, run(12).q_rad);
}

#[test]
fn the_carrier_moves_the_free_standing_receptacle() {
    let mut sim = PandaSim::new(Scene::PegInHole, 10).unwrap();
    sim.step(0.2).unwrap();
    let start = Vector3::from(sim.scene_truth().receptacle_pos_metres.unwrap());
    let target = [0.5, 0.1];
    sim.set_carrier_target(target).unwrap();
    sim.step(0.25).unwrap();
    let midway = Vector3::from(sim.scene_truth().receptacle_pos_metres.unwrap());
    // Position control of a ramp lags by about v kv / kp = 0.2 * 170 / 3000 m.
    assert!((midway.y - start.y - 0.05).abs() < 0.015, "{midway}");
    sim.step(0.5).unwrap();
    let end = Vector3::from(sim.scene_truth().receptacle_pos_metres.unwrap());
    assert!((end.y - start.y - 0.1).abs() < 0.005, "{end}");
    assert!(
        (end.x - start.x).abs() < 0.002 && (end.z - start.z).abs() < 0.002,
        "{end}"
    );
    assert!(sim.set_carrier_target([f64::NAN, 0.0]).is_err());
    assert!(
        sim.set_carrier_target([0.5, 0.5]).is_err(),
        "beyond the carrier's travel"
    );
    let mut wiping = PandaSim::new(Scene::Wiping, 0).unwrap();
    assert!(wiping.set_carrier_target(target).is_err());
}
