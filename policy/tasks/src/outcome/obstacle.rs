//! Obstacle-navigation outcomes: the thresholds, the statuses and the verdict.
//!
//! The episode **collides** (failure) at the first contact of an arm geom with anything: itself,
//! the table, a pillar or the object to grasp. It **reaches** the grasp pose (success) when the
//! peg tip is within `position_tol` of the target position and the angle of
//! `R_target R_tip^T` is below `orientation_tol`. It **times out** at `timeout`. The monitor
//! that compares the tip's pose with the scene's grasp pose is
//! `robot_sim::outcome::ObstacleMonitor`.

use super::{Verdict, VerdictClass};
use serde::{Deserialize, Serialize};

/// Thresholds of the obstacle-navigation outcomes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ObstacleCriteria {
    /// Position tolerance at the grasp pose (metres).
    pub position_tol_metres: f64,
    /// Orientation tolerance at the grasp pose (radians).
    pub orientation_tol_rad: f64,
    /// Episode duration (seconds).
    pub timeout_secs: f64,
}

impl Default for ObstacleCriteria {
    /// 1 cm, 0.1 rad, 30 s.
    fn default() -> Self {
        ObstacleCriteria {
            position_tol_metres: 0.01,
            orientation_tol_rad: 0.1,
            timeout_secs: 30.0,
        }
    }
}

/// Where an obstacle-navigation episode stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ObstacleStatus {
    /// Not decided yet.
    InProgress,
    /// The tip is at the grasp pose within tolerance (success).
    Reached,
    /// The arm touched itself or the scene (failure).
    Collided,
    /// The episode's time ran out (failure).
    TimedOut,
}

/// The verdict of an obstacle-navigation episode in `status` (`None` in progress): reached is
/// [`VerdictClass::Success`], collided [`VerdictClass::Failure`] (the reason from `collision`,
/// which names what touched), timed out [`VerdictClass::Timeout`] (the reason names
/// `time_limit_secs`).
pub fn obstacle_verdict(
    status: ObstacleStatus,
    time_limit_secs: f64,
    collision: impl FnOnce() -> String,
) -> Option<Verdict> {
    match status {
        ObstacleStatus::InProgress => None,
        ObstacleStatus::Reached => Some(Verdict::new(
            VerdictClass::Success,
            "grasp pose reached without collision",
        )),
        ObstacleStatus::Collided => Some(Verdict::new(VerdictClass::Failure, collision())),
        ObstacleStatus::TimedOut => Some(Verdict::new(
            VerdictClass::Timeout,
            format!("grasp pose not reached within {time_limit_secs} s"),
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_status_has_its_class() {
        let none = || "collision".to_owned();
        assert_eq!(
            obstacle_verdict(ObstacleStatus::InProgress, 30.0, none),
            None
        );
        let v = obstacle_verdict(ObstacleStatus::Reached, 30.0, none).unwrap();
        assert_eq!(v.class, VerdictClass::Success);
        let v = obstacle_verdict(ObstacleStatus::Collided, 30.0, || "a and b".into()).unwrap();
        assert_eq!(
            (v.class, v.reason.as_str()),
            (VerdictClass::Failure, "a and b")
        );
        let v = obstacle_verdict(ObstacleStatus::TimedOut, 12.5, none).unwrap();
        assert_eq!(v.class, VerdictClass::Timeout);
        assert!(v.reason.contains("12.5 s"), "{}", v.reason);
    }
}
