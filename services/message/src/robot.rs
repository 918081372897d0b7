//! The robot's state and the commands that drive it: what a real Panda driver publishes and
//! accepts, so the simulator and a real robot are interchangeable.
//!
//! Frames: `world` is the robot base frame (z up). Joint order: joint 1 (base) to joint 7.

use crate::codec::{CodecError, MAX_MESSAGE_BYTES, Message, Validate, check_finite};
use crate::header::Header;
use serde::{Deserialize, Serialize};

/// Number of arm joints.
pub const N_JOINTS: usize = 7;

/// Joint velocity limits, joint 1 to 7 (radians per second; Franka's published limits): the
/// `joint_velocity` mode clamps to them (contract section 6).
pub const JOINT_VELOCITY_LIMITS_RAD_PER_SEC: [f64; N_JOINTS] =
    [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61];
/// Largest norm of a `cartesian_velocity` command (metres per second; Franka's published
/// Cartesian velocity limit).
pub const CARTESIAN_SPEED_LIMIT_METRES_PER_SEC: f64 = 1.7;
/// Largest norm of a `cartesian_force` command (newtons).
pub const CARTESIAN_FORCE_LIMIT_NEWTONS: f64 = 60.0;

/// How a control mode's command values are limited (contract section 6): what the driver clamps
/// to, and what a controller should stay within.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CommandLimit {
    /// No values ([`ControlMode::Hold`]).
    None,
    /// Each value within `±limit[i]` (the joint velocities).
    PerValue(&'static [f64]),
    /// The vector's Euclidean norm within the limit (Cartesian velocity and force).
    Norm(f64),
}

impl CommandLimit {
    /// Scales `values` down (keeping their direction) until they are within the limit; returns
    /// whether they were scaled. Non-finite values are not handled here: check them first.
    ///
    /// ```
    /// use lfd_msg::robot::ControlMode;
    /// let mut v = [3.4, 0.0, 0.0];
    /// assert!(ControlMode::CartesianVelocity.limit().clamp(&mut v));
    /// assert!((v[0] - 1.7).abs() < 1e-12);
    /// ```
    pub fn clamp(&self, values: &mut [f64]) -> bool {
        let scale = match self {
            CommandLimit::None => 1.0,
            CommandLimit::PerValue(limits) => values
                .iter()
                .zip(limits.iter())
                .map(|(v, l)| if v.abs() > *l { l / v.abs() } else { 1.0 })
                .fold(1.0, f64::min),
            CommandLimit::Norm(limit) => {
                let norm = values.iter().map(|v| v * v).sum::<f64>().sqrt();
                if norm > *limit { limit / norm } else { 1.0 }
            }
        };
        if scale < 1.0 {
            values.iter_mut().for_each(|v| *v *= scale);
            true
        } else {
            false
        }
    }
}

/// A control mode of the arm, with the length and unit of its command values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum ControlMode {
    /// Hold the current posture (no values). The safe command.
    Hold,
    /// Joint velocities, 7 values (radians per second).
    JointVelocity,
    /// Peg-tip linear velocity in the world frame, 3 values (metres per second); the
    /// orientation is held.
    CartesianVelocity,
    /// Force at the peg tip in the world frame, 3 values (newtons); gravity and Coriolis are
    /// compensated, the orientation is held.
    CartesianForce,
}

impl ControlMode {
    /// Number of command values.
    pub fn len(self) -> usize {
        match self {
            ControlMode::Hold => 0,
            ControlMode::JointVelocity => N_JOINTS,
            ControlMode::CartesianVelocity | ControlMode::CartesianForce => 3,
        }
    }

    /// Whether the mode takes no values (only [`ControlMode::Hold`]).
    pub fn is_empty(self) -> bool {
        self.len() == 0
    }

    /// The wire name (`joint_velocity`, ...).
    pub fn name(self) -> &'static str {
        match self {
            ControlMode::Hold => "hold",
            ControlMode::JointVelocity => "joint_velocity",
            ControlMode::CartesianVelocity => "cartesian_velocity",
            ControlMode::CartesianForce => "cartesian_force",
        }
    }

    /// The documented limit of the mode's values (contract section 6; the simulator's).
    pub fn limit(self) -> CommandLimit {
        match self {
            ControlMode::Hold => CommandLimit::None,
            ControlMode::JointVelocity => {
                CommandLimit::PerValue(&JOINT_VELOCITY_LIMITS_RAD_PER_SEC)
            }
            ControlMode::CartesianVelocity => {
                CommandLimit::Norm(CARTESIAN_SPEED_LIMIT_METRES_PER_SEC)
            }
            ControlMode::CartesianForce => CommandLimit::Norm(CARTESIAN_FORCE_LIMIT_NEWTONS),
        }
    }

    /// Unit of the values.
    pub fn unit(self) -> &'static str {
        match self {
            ControlMode::Hold => "-",
            ControlMode::JointVelocity => "rad/s",
            ControlMode::CartesianVelocity => "m/s",
            ControlMode::CartesianForce => "N",
        }
    }
}

/// The arm's state at one control tick.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct RobotState {
    /// Common header (stamp: when the state was measured).
    pub header: Header,
    /// Control tick of the driver: +1 per published state, from 0 at the driver's start (the
    /// simulator also restarts it at 0 with each episode). Commands answer a tick.
    pub tick: u64,
    /// The mode of the command being applied.
    pub mode: ControlMode,
    /// Joint positions (radians).
    pub q_rad: [f64; N_JOINTS],
    /// Joint velocities (radians per second).
    pub dq_rad_per_sec: [f64; N_JOINTS],
    /// Motor torques applied over the last physics step (newton metres).
    pub tau_newton_metres: [f64; N_JOINTS],
    /// Peg-tip (end-effector) position, world frame (metres).
    pub ee_pos_metres: [f64; 3],
    /// Peg-tip orientation, world from end-effector, unit quaternion `w, x, y, z`.
    pub ee_quat_wxyz: [f64; 4],
    /// Peg-tip linear velocity, world frame (metres per second).
    pub ee_vel_metres_per_sec: [f64; 3],
    /// Peg-tip angular velocity, world frame (radians per second).
    pub ee_angvel_rad_per_sec: [f64; 3],
    /// External force at the tip, world frame (newtons): the force the environment exerts on
    /// the robot (pressing down on a table reads `+z`).
    pub ee_force_newtons: [f64; 3],
    /// External torque about the tip, world frame (newton metres), same convention.
    pub ee_torque_newton_metres: [f64; 3],
    /// The last command was clamped to a velocity, acceleration or force limit.
    pub command_clamped: bool,
    /// A motor torque was clamped to its limit during the last tick.
    pub torque_saturated: bool,
    /// A joint was held at its position limit during the last tick.
    pub at_position_limit: bool,
    /// The arm is holding because no valid command arrived in time (watchdog or lockstep
    /// timeout), not because it was asked to.
    pub watchdog_hold: bool,
}

/// A command to the arm, valid until the next one (or until the driver's watchdog expires).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct RobotCommand {
    /// Common header (stamp: when the command was computed; `clock` of the state it answers).
    pub header: Header,
    /// The [`RobotState::tick`] this command answers. In lockstep the simulator applies a
    /// command only to the tick it names; in real time it is informative (latency).
    pub tick: u64,
    /// Control mode.
    pub mode: ControlMode,
    /// Values in the mode's unit; exactly [`ControlMode::len`] of them, all finite.
    pub values: Vec<f64>,
}

impl RobotState {
    /// An arm at rest at `q_rad` with its tip at `ee_pos_metres` (identity orientation): every
    /// velocity, torque and force zero, no flag set. For tools and tests that play a robot.
    pub fn at_rest(
        header: Header,
        tick: u64,
        mode: ControlMode,
        q_rad: [f64; N_JOINTS],
        ee_pos_metres: [f64; 3],
    ) -> Self {
        RobotState {
            header,
            tick,
            mode,
            q_rad,
            dq_rad_per_sec: [0.0; N_JOINTS],
            tau_newton_metres: [0.0; N_JOINTS],
            ee_pos_metres,
            ee_quat_wxyz: [1.0, 0.0, 0.0, 0.0],
            ee_vel_metres_per_sec: [0.0; 3],
            ee_angvel_rad_per_sec: [0.0; 3],
            ee_force_newtons: [0.0; 3],
            ee_torque_newton_metres: [0.0; 3],
            command_clamped: false,
            torque_saturated: false,
            at_position_limit: false,
            watchdog_hold: false,
        }
    }
}

impl RobotCommand {
    /// The safe command ([`ControlMode::Hold`]) for `tick`.
    pub fn hold(header: Header, tick: u64) -> Self {
        RobotCommand {
            header,
            tick,
            mode: ControlMode::Hold,
            values: Vec::new(),
        }
    }
}

/// The header and tick of a robot state that failed to decode or validate (a NaN, an array of
/// the wrong length, a missing field), so that a controller can still answer its tick with
/// `hold` (deploy/CONTRACT.md, section 10b). `None` when even those are unreadable: not CBOR,
/// no `tick`, a header of another schema version or with an invalid source name.
pub fn answerable_state(bytes: &[u8]) -> Option<(Header, u64)> {
    #[derive(Deserialize)]
    struct HeaderAndTick {
        header: Header,
        tick: u64,
    }
    if bytes.len() > MAX_MESSAGE_BYTES {
        return None;
    }
    let stub: HeaderAndTick = lfd_cbor::from_slice(bytes).ok()?;
    stub.header.validate("RobotState").ok()?;
    Some((stub.header, stub.tick))
}

impl Validate for RobotState {
    fn validate(&self) -> Result<(), CodecError> {
        const T: &str = "RobotState";
        self.header.validate(T)?;
        check_finite(T, "q_rad", &self.q_rad)?;
        check_finite(T, "dq_rad_per_sec", &self.dq_rad_per_sec)?;
        check_finite(T, "tau_newton_metres", &self.tau_newton_metres)?;
        check_finite(T, "ee_pos_metres", &self.ee_pos_metres)?;
        check_finite(T, "ee_quat_wxyz", &self.ee_quat_wxyz)?;
        check_finite(T, "ee_vel_metres_per_sec", &self.ee_vel_metres_per_sec)?;
        check_finite(T, "ee_angvel_rad_per_sec", &self.ee_angvel_rad_per_sec)?;
        check_finite(T, "ee_force_newtons", &self.ee_force_newtons)?;
        check_finite(T, "ee_torque_newton_metres", &self.ee_torque_newton_metres)?;
        let norm = self.ee_quat_wxyz.iter().map(|v| v * v).sum::<f64>().sqrt();
        if (norm - 1.0).abs() > 1e-3 {
            return Err(CodecError::Invalid {
                type_name: T,
                reason: format!("ee_quat_wxyz has norm {norm}, not a unit quaternion"),
            });
        }
        Ok(())
    }
}

impl Validate for RobotCommand {
    fn validate(&self) -> Result<(), CodecError> {
        const T: &str = "RobotCommand";
        self.header.validate(T)?;
        if self.values.len() != self.mode.len() {
            return Err(CodecError::Invalid {
                type_name: T,
                reason: format!(
                    "mode {} takes {} values ({}), got {}",
                    self.mode.name(),
                    self.mode.len(),
                    self.mode.unit(),
                    self.values.len()
                ),
            });
        }
        check_finite(T, "values", &self.values)
    }
}

impl Message for RobotState {
    const NAME: &'static str = "RobotState";
    fn header(&self) -> &Header {
        &self.header
    }
}
impl Message for RobotCommand {
    const NAME: &'static str = "RobotCommand";
    fn header(&self) -> &Header {
        &self.header
    }
}
