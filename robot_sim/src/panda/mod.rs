//! # The simulated Franka Panda
//!
//! Kinematics from Franka's published modified Denavit-Hartenberg parameters (Craig's
//! convention, Franka "control parameters" documentation; the same numbers are quoted by the
//! Robotics Toolbox's `models.DH.Panda` and the `franka_rust` crate). The transform from frame
//! `i-1` to frame `i` is
//!
//! ```text
//! T(i-1, i) = RotX(alpha_{i-1}) * TransX(a_{i-1}) * RotZ(theta_i) * TransZ(d_i)
//! ```
//!
//! with `theta_i = q_i` for the seven revolute joints and a fixed flange row (`theta = 0`).
//!
//! - [`PANDA_DH`], [`Q_MIN_RAD`], [`Q_MAX_RAD`], [`DQ_MAX_RAD_PER_SEC`], [`DDQ_MAX_RAD_PER_SEC2`],
//!   [`TAU_MAX_NEWTON_METRES`]:
//!   the published tables;
//! - [`forward_kinematics`]: pure-Rust (nalgebra) DH forward kinematics (these tables and
//!   functions live in the MuJoCo-free crate `panda_kinematics`, re-exported here);
//! - [`mjcf`]: the MJCF of the arm, generated from the same table, with a hand holding a peg;
//! - [`ik`]: numerical inverse kinematics of the peg tip;
//! - [`sim`]: [`PandaSim`], the arm in a scene: construction, reset, commands, pushes, steps;
//! - [`control`]: its control laws (joint velocity, differential IK, force with a null-space
//!   posture), pure functions of the arm's state;
//! - [`state`]: what it reports, [`RobotState`] (what a real Panda's driver publishes) and
//!   [`SceneTruth`] (privileged, simulation only).

pub mod control;
pub mod ik;
pub mod mjcf;
pub mod sim;
pub mod state;

pub use sim::{Command, PandaSim, StepInfo, check_push};
pub use state::{ContactInfo, RobotState, SceneTruth};

pub use panda_kinematics::{
    DDQ_MAX_RAD_PER_SEC2, DQ_MAX_RAD_PER_SEC, DhRow, N_JOINTS, PANDA_DH, Q_HOME_RAD, Q_MAX_RAD,
    Q_MIN_RAD, TAU_MAX_NEWTON_METRES, ee_pose, forward_kinematics, within_limits,
};
