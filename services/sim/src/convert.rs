//! robot_sim's state types to the wire types of the contract (field for field).

use lfd_msg::Header;
use lfd_msg::robot::{ControlMode, RobotState};
use lfd_msg::sim::SceneTruth;
use robot_sim::panda::{self, Command};

/// The wire mode of a robot_sim command.
pub fn mode_of(command: &Command) -> ControlMode {
    match command {
        Command::Hold => ControlMode::Hold,
        Command::JointVelocity { .. } => ControlMode::JointVelocity,
        Command::CartesianVelocity { .. } => ControlMode::CartesianVelocity,
        Command::CartesianForce { .. } => ControlMode::CartesianForce,
    }
}

/// A wire command (already validated: the mode's length, finite) as a robot_sim command.
pub fn command_of(mode: ControlMode, values: &[f64]) -> Command {
    let arr3 = || [values[0], values[1], values[2]];
    match mode {
        ControlMode::Hold => Command::Hold,
        ControlMode::JointVelocity => {
            let mut dq = [0.0; panda::N_JOINTS];
            dq.copy_from_slice(&values[..panda::N_JOINTS]);
            Command::JointVelocity { dq_rad_per_sec: dq }
        }
        ControlMode::CartesianVelocity => Command::CartesianVelocity {
            v_metres_per_sec: arr3(),
        },
        ControlMode::CartesianForce => Command::CartesianForce {
            force_newtons: arr3(),
        },
    }
}

/// Per-tick flags that are not part of robot_sim's state.
#[derive(Debug, Clone, Copy, Default)]
pub struct TickFlags {
    /// Command clamped during the tick.
    pub command_clamped: bool,
    /// Torque saturated during the tick.
    pub torque_saturated: bool,
    /// A joint at its position limit during the tick.
    pub at_position_limit: bool,
    /// Holding because no valid command arrived in time.
    pub watchdog_hold: bool,
}

/// The wire robot state.
pub fn robot_state(
    header: Header,
    tick: u64,
    command: &Command,
    s: &panda::RobotState,
    flags: TickFlags,
) -> RobotState {
    RobotState {
        header,
        tick,
        mode: mode_of(command),
        q_rad: s.q_rad,
        dq_rad_per_sec: s.dq_rad_per_sec,
        tau_newton_metres: s.tau_newton_metres,
        ee_pos_metres: s.ee_pos_metres,
        ee_quat_wxyz: s.ee_quat_wxyz,
        ee_vel_metres_per_sec: s.ee_vel_metres_per_sec,
        ee_angvel_rad_per_sec: s.ee_angvel_rad_per_sec,
        ee_force_newtons: s.ee_force_newtons,
        ee_torque_newton_metres: s.ee_torque_newton_metres,
        command_clamped: flags.command_clamped,
        torque_saturated: flags.torque_saturated,
        at_position_limit: flags.at_position_limit,
        watchdog_hold: flags.watchdog_hold,
    }
}

/// The wire scene truth.
pub fn scene_truth(
    header: Header,
    scene: &str,
    episode: u64,
    tick: u64,
    t: &panda::SceneTruth,
) -> SceneTruth {
    SceneTruth {
        header,
        scene: scene.to_owned(),
        episode,
        tick,
        arm_collision: t.arm_collision_geoms.is_some(),
        rim_pos_metres: t.rim_pos_metres,
        rim_axis: t.rim_axis,
        receptacle_pos_metres: t.receptacle_pos_metres,
        receptacle_quat_wxyz: t.receptacle_quat_wxyz,
        carrier_pos_metres: t.carrier_pos_metres,
        peg_marker_metres: t.peg_marker_metres,
        tube_top_metres: t.tube_top_metres,
        peg_touches_receptacle: t.peg_touches_receptacle,
        board_normal_force_newtons: t.board_normal_force_newtons,
    }
}

/// A wire robot state as robot_sim's (for controllers that run robot_sim's experts).
pub fn robot_state_of(s: &RobotState) -> panda::RobotState {
    panda::RobotState {
        time_secs: s.header.stamp_ns as f64 * 1e-9,
        q_rad: s.q_rad,
        dq_rad_per_sec: s.dq_rad_per_sec,
        tau_newton_metres: s.tau_newton_metres,
        ee_pos_metres: s.ee_pos_metres,
        ee_quat_wxyz: s.ee_quat_wxyz,
        ee_vel_metres_per_sec: s.ee_vel_metres_per_sec,
        ee_angvel_rad_per_sec: s.ee_angvel_rad_per_sec,
        ee_force_newtons: s.ee_force_newtons,
        ee_torque_newton_metres: s.ee_torque_newton_metres,
    }
}

/// A wire scene truth as robot_sim's. The wire carries whether the arm collides, not which
/// geoms: a collision comes back as geoms `[0, 0]`.
pub fn scene_truth_of(t: &SceneTruth) -> panda::SceneTruth {
    panda::SceneTruth {
        time_secs: t.header.stamp_ns as f64 * 1e-9,
        board_normal_force_newtons: t.board_normal_force_newtons,
        receptacle_pos_metres: t.receptacle_pos_metres,
        receptacle_quat_wxyz: t.receptacle_quat_wxyz,
        carrier_pos_metres: t.carrier_pos_metres,
        rim_pos_metres: t.rim_pos_metres,
        rim_axis: t.rim_axis,
        peg_marker_metres: t.peg_marker_metres,
        tube_top_metres: t.tube_top_metres,
        peg_touches_receptacle: t.peg_touches_receptacle,
        arm_collision_geoms: t.arm_collision.then_some([0, 0]),
    }
}
