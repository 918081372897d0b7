//! Episode outcomes of the obstacle-navigation task.
//!
//! The episode **collides** (failure) at the first contact of an arm geom with anything: itself,
//! the table, a pillar or the object to grasp. It **reaches** the grasp pose (success) when the
//! peg tip is within `position_tol` of the target position and the angle of
//! `R_target R_tip^T` is below `orientation_tol`. It **times out** at `timeout`. The criteria,
//! the statuses and the verdict are [`lfd_tasks::outcome::obstacle`]'s; the monitor here
//! compares the tip's pose with the scene's grasp pose.

use crate::panda::{PandaSim, RobotState, SceneTruth};
use crate::postures::tip_down_rotation;
use crate::scenes::GRASP_TARGET_METRES;
pub use lfd_tasks::outcome::{ObstacleCriteria, ObstacleStatus};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};

/// The pose the peg tip must reach: above the object, peg pointing down (world frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GraspPose {
    /// Position (metres).
    pub position_metres: Vector3<f64>,
    /// Orientation, world from tip.
    pub rotation: UnitQuaternion<f64>,
}

impl Default for GraspPose {
    /// The scene's `grasp_target` ([`GRASP_TARGET_METRES`]) with the home orientation.
    fn default() -> Self {
        GraspPose {
            position_metres: Vector3::from(GRASP_TARGET_METRES),
            rotation: tip_down_rotation(),
        }
    }
}

/// The state the outcome is decided on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObstacleState {
    /// Simulation time (seconds).
    pub time_secs: f64,
    /// Peg-tip position (world, metres).
    pub tip_metres: Vector3<f64>,
    /// Peg-tip orientation, world from tip.
    pub tip_rotation: UnitQuaternion<f64>,
    /// The geoms of the first arm contact (self or scene), if any.
    pub collision_geoms: Option<[usize; 2]>,
}

impl ObstacleState {
    /// Reads the state of a simulation (any arm contact counts as a collision).
    pub fn of(sim: &PandaSim) -> Self {
        Self::from_state(&sim.robot_state(), &sim.scene_truth())
    }

    /// The state from what a remote evaluator receives: the tip's pose from the robot state,
    /// the collision from [`SceneTruth::arm_collision_geoms`] (in the obstacle scene, any arm
    /// contact).
    pub fn from_state(robot: &RobotState, truth: &SceneTruth) -> Self {
        let q = robot.ee_quat_wxyz;
        ObstacleState {
            time_secs: robot.time_secs,
            tip_metres: Vector3::from(robot.ee_pos_metres),
            tip_rotation: UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3])),
            collision_geoms: truth.arm_collision_geoms,
        }
    }
}

/// Follows one episode; the first terminal status sticks.
#[derive(Debug, Clone)]
pub struct ObstacleMonitor {
    criteria: ObstacleCriteria,
    target: GraspPose,
    start_time_secs: f64,
    status: ObstacleStatus,
    collision_geoms: Option<[usize; 2]>,
}

impl ObstacleMonitor {
    /// Starts monitoring at `start`.
    pub fn new(criteria: ObstacleCriteria, target: GraspPose, start: &ObstacleState) -> Self {
        let mut monitor = ObstacleMonitor {
            criteria,
            target,
            start_time_secs: start.time_secs,
            status: ObstacleStatus::InProgress,
            collision_geoms: None,
        };
        monitor.update(start);
        monitor
    }

    /// Position (metres) and orientation (radians) errors of a state from the grasp pose.
    pub fn errors(&self, state: &ObstacleState) -> (f64, f64) {
        (
            (state.tip_metres - self.target.position_metres).norm(),
            (self.target.rotation * state.tip_rotation.inverse()).angle(),
        )
    }

    /// Takes one state into account and returns the status.
    pub fn update(&mut self, state: &ObstacleState) -> ObstacleStatus {
        if self.status != ObstacleStatus::InProgress {
            return self.status;
        }
        let (ep, er) = self.errors(state);
        self.status = if let Some(geoms) = state.collision_geoms {
            self.collision_geoms = Some(geoms);
            ObstacleStatus::Collided
        } else if ep < self.criteria.position_tol_metres && er < self.criteria.orientation_tol_rad {
            ObstacleStatus::Reached
        } else if state.time_secs - self.start_time_secs >= self.criteria.timeout_secs {
            ObstacleStatus::TimedOut
        } else {
            ObstacleStatus::InProgress
        };
        self.status
    }

    /// The current status.
    pub fn status(&self) -> ObstacleStatus {
        self.status
    }

    /// The geoms of the collision that ended the episode, if one did.
    pub fn collision_geoms(&self) -> Option<[usize; 2]> {
        self.collision_geoms
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(t: f64, tip: [f64; 3], yaw_rad: f64) -> ObstacleState {
        ObstacleState {
            time_secs: t,
            tip_metres: Vector3::from(tip),
            tip_rotation: UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_rad)
                * tip_down_rotation(),
            collision_geoms: None,
        }
    }

    #[test]
    fn reaching_needs_both_position_and_orientation() {
        let [x, y, z] = GRASP_TARGET_METRES;
        let c = ObstacleCriteria::default();
        let start = state(0.0, [0.4, 0.3, 0.25], 0.0);
        let mut m = ObstacleMonitor::new(c, GraspPose::default(), &start);
        assert_eq!(m.status(), ObstacleStatus::InProgress);
        // Right place, wrong orientation.
        assert_eq!(
            m.update(&state(1.0, [x, y, z + 0.005], 0.2)),
            ObstacleStatus::InProgress
        );
        // Right orientation, 1.5 cm off.
        assert_eq!(
            m.update(&state(2.0, [x + 0.015, y, z], 0.0)),
            ObstacleStatus::InProgress
        );
        assert_eq!(
            m.update(&state(3.0, [x + 0.005, y, z - 0.005], 0.05)),
            ObstacleStatus::Reached
        );
        assert_eq!(
            m.update(&state(99.0, [0.0, 0.0, 0.0], 0.0)),
            ObstacleStatus::Reached
        );
    }

    #[test]
    fn a_collision_fails_even_at_the_target_and_a_slow_episode_times_out() {
        let c = ObstacleCriteria {
            timeout_secs: 5.0,
            ..ObstacleCriteria::default()
        };
        let start = state(0.0, [0.4, 0.3, 0.25], 0.0);
        let mut m = ObstacleMonitor::new(c, GraspPose::default(), &start);
        let mut hit = state(1.0, GRASP_TARGET_METRES, 0.0);
        hit.collision_geoms = Some([3, 40]);
        assert_eq!(m.update(&hit), ObstacleStatus::Collided);
        assert_eq!(m.collision_geoms(), Some([3, 40]));
        let mut m = ObstacleMonitor::new(c, GraspPose::default(), &start);
        assert_eq!(
            m.update(&state(4.9, [0.4, 0.0, 0.3], 0.0)),
            ObstacleStatus::InProgress
        );
        assert_eq!(
            m.update(&state(5.0, [0.4, 0.0, 0.3], 0.0)),
            ObstacleStatus::TimedOut
        );
    }
}
