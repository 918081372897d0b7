//! Episode outcomes, from privileged simulator state: peg-in-hole, obstacle navigation in
//! [`obstacle`], board wiping.
//!
//! The criteria, the monitors that need no simulator and each task's verdict live in
//! [`lfd_tasks::outcome`] (one home, shared with the evaluation, which does not link the
//! simulator), re-exported here; the simulator supplies their inputs
//! ([`crate::panda::PandaSim::peg_in_hole_state`], [`ObstacleState::of`],
//! [`crate::panda::SceneTruth::board_normal_force_newtons`]). See [`lfd_tasks::outcome::peg`]
//! and [`lfd_tasks::outcome::wiping`] for the peg-in-hole and wiping criteria.
//!
//! ```
//! use nalgebra::Vector3;
//! use robot_sim::outcome::{PegInHoleCriteria, PegInHoleMonitor, PegInHoleState, PegInHoleStatus};
//!
//! let start = PegInHoleState {
//!     time_secs: 0.0,
//!     tip_in_rim_frame_metres: Vector3::new(0.0, 0.0, 0.05),
//!     receptacle_from_carrier_metres: Vector3::new(0.0, 0.0, 0.015),
//!     receptacle_tilt_rad: 0.0,
//!     peg_touches_receptacle: false,
//! };
//! let mut monitor = PegInHoleMonitor::new(PegInHoleCriteria::default(), &start);
//! let inside = PegInHoleState {
//!     time_secs: 2.0,
//!     tip_in_rim_frame_metres: Vector3::new(0.002, 0.0, -0.02),
//!     ..start
//! };
//! assert_eq!(monitor.update(&inside), PegInHoleStatus::Inserted);
//! assert!(!monitor.touched());
//! ```

pub mod obstacle;

pub use lfd_tasks::outcome::{
    ForceSample, PegInHoleCriteria, PegInHoleMonitor, PegInHoleState, PegInHoleStatus, Verdict,
    VerdictClass, WIPING_CRITERIA, WIPING_PRESSING_FRACTION, WIPING_PRESSING_WINDOW_SECS,
    WipingCriteria, WipingMonitor, WipingSample, obstacle_verdict,
};
pub use obstacle::{GraspPose, ObstacleCriteria, ObstacleMonitor, ObstacleState, ObstacleStatus};
