//! Each task's verdict: the success and failure criteria of an episode and the decisions on
//! them, in one place, from the measured state alone (no MuJoCo): the simulator's episode
//! judge (`lfd_sim::episode`, fed by `robot_sim`'s privileged state, which re-exports these
//! types as `robot_sim::outcome`) and the evaluation (`lfd eval`, which does not link the
//! simulator) read them from here.
//!
//! - [`peg`]: peg-in-hole, inserted (with or without a touch), receptacle displaced, stuck,
//!   timed out ([`PegInHoleMonitor`], [`PegInHoleMonitor::verdict`]);
//! - [`obstacle`]: obstacle navigation, reached, collided, timed out ([`ObstacleCriteria`],
//!   [`obstacle_verdict`]; the monitor of the tip's pose is `robot_sim::outcome::ObstacleMonitor`,
//!   which reads the grasp pose from the scene);
//! - [`wiping`]: board wiping, judged at the time limit: pressing in at least
//!   [`WIPING_PRESSING_FRACTION`] of the last [`WIPING_PRESSING_WINDOW_SECS`]
//!   ([`WipingMonitor`], [`WipingMonitor::verdict`]).
//!
//! A verdict replayed from a recorded episode ([`peg::judge_trace`], [`wiping::judge_trace`]) is
//! the one the simulator's judge gave while the episode ran (`lfd_tests`' `verdicts` test).

pub mod obstacle;
pub mod peg;
pub mod wiping;

pub use obstacle::{ObstacleCriteria, ObstacleStatus, obstacle_verdict};
pub use peg::{
    HOLE_RADIUS_METRES, PegInHoleCriteria, PegInHoleMonitor, PegInHoleState, PegInHoleStatus,
};
pub use wiping::{
    BOARD_CENTRE_XY_METRES, BOARD_HALF_SIZE_XY_METRES, BOARD_SURFACE_Z_METRES, ForceSample,
    WIPING_CRITERIA, WIPING_PRESSING_FRACTION, WIPING_PRESSING_WINDOW_SECS, WipingCriteria,
    WipingMonitor, WipingSample,
};

use serde::{Deserialize, Serialize};

/// The class of a decided episode (the contract's outcome classes that a task's criteria
/// decide; `lfd_sim` maps them one to one onto `lfd_msg::sim::OutcomeClass`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum VerdictClass {
    /// The task was done without touching what must not be touched.
    Success,
    /// Peg-in-hole: inserted after touching the receptacle (not displaced).
    SuccessTouch,
    /// The task failed (collision, displaced receptacle, stuck, not pressing).
    Failure,
    /// The episode's time ran out before the task was done.
    Timeout,
}

impl VerdictClass {
    /// Whether the class is a success ([`VerdictClass::Success`] or
    /// [`VerdictClass::SuccessTouch`]).
    pub fn is_success(self) -> bool {
        matches!(self, VerdictClass::Success | VerdictClass::SuccessTouch)
    }
}

/// A decided episode: its class and, for a person, why.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Verdict {
    /// The class.
    pub class: VerdictClass,
    /// For a person.
    pub reason: String,
}

impl Verdict {
    fn new(class: VerdictClass, reason: impl Into<String>) -> Self {
        Verdict {
            class,
            reason: reason.into(),
        }
    }
}
