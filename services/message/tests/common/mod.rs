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

pub fn command_gaussian() -> lfd_msg::policy::CommandGaussian {
    lfd_msg::policy::CommandGaussian {
        mean: vec![0.5, -1.0],
        precision: vec![4.0, 0.0, 0.0, 2.0],
    }
}

pub fn policy_output() -> lfd_msg::policy::PolicyOutput {
    lfd_msg::policy::PolicyOutput {
        header: h(),
        tick: 3,
        task: "wiping".into(),
        combination: "im+cs".into(),
        model_version: 2,
        calibration_version: 0,
        mode: ControlMode::CartesianForce,
        command: vec![0.5, -1.0, 0.0],
        safe_reason: None,
        fused: Some(command_gaussian()),
        experts: vec![lfd_msg::policy::ExpertOutput {
            name: "im".into(),
            gaussian: command_gaussian(),
        }],
        compute_ns: 150_000,
    }
}

pub fn policy_request() -> lfd_msg::policy::PolicyRequest {
    lfd_msg::policy::PolicyRequest {
        header: h(),
        action: lfd_msg::policy::PolicyAction::SetCombination,
        combination: Some("im+oc".into()),
    }
}

pub fn policy_reply() -> lfd_msg::policy::PolicyReply {
    lfd_msg::policy::PolicyReply {
        header: h(),
        task: "peg_in_hole".into(),
        combination: "im+oc".into(),
        experts: vec!["im".into(), "cs".into(), "oc".into()],
        model_version: 2,
        calibration_version: 1,
        commands: 140,
        safe_commands: 1,
    }
}

pub fn model_update() -> lfd_msg::learner::ModelUpdate {
    lfd_msg::learner::ModelUpdate {
        header: h(),
        model: "calibration".into(),
        version: 1,
        file: vec![0xa4, 0x01],
        summary: "10 s of random motion (tracker)".into(),
    }
}

pub fn learner_progress() -> lfd_msg::learner::LearnerProgress {
    lfd_msg::learner::LearnerProgress {
        header: h(),
        job: lfd_msg::learner::LearnerJob::Record,
        task: "obstacle".into(),
        stage: "demonstration 3/13".into(),
        done: 2.0,
        total: 13.0,
        unit: "demonstrations".into(),
        message: String::new(),
        finished: false,
        error: None,
    }
}
