//! Sample messages shared by the wire-format and contract tests.

#![allow(dead_code)]

use lfd_msg::robot::{ControlMode, RobotState};
use lfd_msg::sim::{EpisodePhase, EpisodeStatus, OutcomeClass, SceneTruth};
use lfd_msg::vision::Blob;
use lfd_msg::{ClockKind, Header};
use std::collections::BTreeMap;

pub fn h() -> Header {
    Header::new("t", 1, 2, ClockKind::Sim)
}

pub fn blob() -> Blob {
    Blob {
        u_px: 1.5,
        v_px: 2.0,
        area_px: 10.0,
        confidence: 1.0,
        partial: false,
    }
}

pub fn robot_state() -> RobotState {
    RobotState {
        header: h(),
        tick: 3,
        mode: ControlMode::JointVelocity,
        q_rad: [0.5; 7],
        dq_rad_per_sec: [0.0; 7],
        tau_newton_metres: [1.0; 7],
        ee_pos_metres: [0.5, 0.0, 0.25],
        ee_quat_wxyz: [1.0, 0.0, 0.0, 0.0],
        ee_vel_metres_per_sec: [0.0; 3],
        ee_angvel_rad_per_sec: [0.0; 3],
        ee_force_newtons: [0.0, 0.0, 5.0],
        ee_torque_newton_metres: [0.0; 3],
        command_clamped: false,
        torque_saturated: false,
        at_position_limit: false,
        watchdog_hold: true,
    }
}

pub fn episode_status() -> EpisodeStatus {
    EpisodeStatus {
        header: h(),
        episode: 1,
        seed: 7,
        scene: "peg_in_hole".into(),
        phase: EpisodePhase::Ended,
        ticks: 100,
        time_secs: 2.0,
        outcome: Some(OutcomeClass::SuccessTouch),
        reason: "inserted".into(),
        metrics: BTreeMap::from([("depth_metres".to_owned(), 0.25)]),
    }
}

pub fn scene_truth() -> SceneTruth {
    SceneTruth {
        header: h(),
        scene: "wiping".into(),
        episode: 1,
        tick: 3,
        arm_collision: false,
        rim_pos_metres: None,
        rim_axis: None,
        receptacle_pos_metres: None,
        receptacle_quat_wxyz: None,
        carrier_pos_metres: None,
        peg_marker_metres: None,
        tube_top_metres: None,
        peg_touches_receptacle: None,
        board_normal_force_newtons: Some(5.0),
    }
}
