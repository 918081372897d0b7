//! Deciding an episode's outcome from the scene's monitors, in the contract's outcome classes.
//! No criteria here: each task's verdict is `lfd_tasks::outcome`'s (re-exported as
//! `robot_sim::outcome`, where the evaluation reads it too); this feeds the monitors with the
//! simulator's state and maps the verdict's class onto [`OutcomeClass`].

use lfd_msg::sim::OutcomeClass;
use robot_sim::outcome::{
    GraspPose, ObstacleCriteria, ObstacleMonitor, ObstacleState, PegInHoleCriteria,
    PegInHoleMonitor, VerdictClass, WIPING_PRESSING_WINDOW_SECS, WipingCriteria, WipingMonitor,
    obstacle_verdict,
};
use robot_sim::panda::PandaSim;
use robot_sim::scenes::Scene;
use std::collections::BTreeMap;

/// Default time limit per scene (seconds of simulated time).
pub fn default_time_limit_secs(scene: Scene) -> f64 {
    match scene {
        Scene::PegInHole => PegInHoleCriteria::default().timeout_secs,
        Scene::ObstacleNavigation => ObstacleCriteria::default().timeout_secs,
        Scene::Wiping => 20.0,
        Scene::Smoke => 10.0,
    }
}

/// How long a demonstration episode (a reset with `demonstration`) goes on after its
/// success before it ends (seconds of simulated time), so that a recorded demonstration
/// comes to rest at the goal as the simulator's own demonstrators' do
/// (`robot_sim::demos`: the motion ends 0.6 s before the demonstration): obstacle 0.6 s.
/// Peg-in-hole and wiping: 0 (peg-in-hole ends at the insertion; wiping at its time limit).
pub fn demonstration_settle_secs(scene: Scene) -> f64 {
    match scene {
        Scene::ObstacleNavigation => 0.6,
        Scene::PegInHole | Scene::Wiping | Scene::Smoke => 0.0,
    }
}

/// Wiping: the time limit of the first demonstration episode, the cyclic one (seconds): the
/// expert's 2 s approach and about three turns of 6.5-7.5 s, as the paper's one "circular
/// cyclic motion" (`robot_sim::demos::wiping`: three turns).
pub const WIPING_CYCLIC_DEMONSTRATION_SECS: f64 = 23.0;
/// Wiping: the time limit of the other demonstration episodes, the recoveries (seconds): the
/// expert's 2 s approach to the circle and 4.5 s along it, as `robot_sim::demos::wiping`'s.
/// With the cyclic one, 8 demonstrations are 23 + 7 x 6.5 = 68.5 s (the paper: 68 s).
pub const WIPING_RECOVERY_DEMONSTRATION_SECS: f64 = 6.5;

/// The default time limit of demonstration episode `index` (a reset with `demonstration`)
/// when the request gives none: wiping's demonstrations last what the paper's did
/// ([`WIPING_CYCLIC_DEMONSTRATION_SECS`] for the first, [`WIPING_RECOVERY_DEMONSTRATION_SECS`]
/// for the others) instead of the evaluation's 20 s; `None` (the scene's default) for the
/// other scenes, whose demonstrations end at their success.
pub fn demonstration_time_limit_secs(scene: Scene, index: u32) -> Option<f64> {
    match scene {
        Scene::Wiping if index == 0 => Some(WIPING_CYCLIC_DEMONSTRATION_SECS),
        Scene::Wiping => Some(WIPING_RECOVERY_DEMONSTRATION_SECS),
        _ => None,
    }
}

/// The wiping episode succeeds at its time limit when the tip pressed harder than the
/// threshold in at least this fraction of the samples of the last 2 s
/// (`lfd_tasks::outcome`'s).
pub use robot_sim::outcome::WIPING_PRESSING_FRACTION;

/// What an episode's monitor says after one tick.
#[derive(Debug, Clone, PartialEq)]
pub struct Verdict {
    /// The class.
    pub class: OutcomeClass,
    /// For a person.
    pub reason: String,
}

impl From<robot_sim::outcome::Verdict> for Verdict {
    /// The task's verdict in the contract's outcome classes (one to one).
    fn from(v: robot_sim::outcome::Verdict) -> Self {
        Verdict {
            class: match v.class {
                VerdictClass::Success => OutcomeClass::Success,
                VerdictClass::SuccessTouch => OutcomeClass::SuccessTouch,
                VerdictClass::Failure => OutcomeClass::Failure,
                VerdictClass::Timeout => OutcomeClass::Timeout,
            },
            reason: v.reason,
        }
    }
}

/// One episode's monitor.
#[derive(Debug)]
pub enum Judge {
    /// Peg-in-hole.
    Peg(PegInHoleMonitor),
    /// Obstacle navigation.
    Obstacle(ObstacleMonitor),
    /// Wiping: judged at the time limit.
    Wiping(WipingMonitor),
}

impl Judge {
    /// Starts judging an episode of `sim`'s scene at its current state, with `time_limit_secs`.
    pub fn new(sim: &PandaSim, time_limit_secs: f64) -> Option<Judge> {
        match sim.scene() {
            Scene::PegInHole => {
                let criteria = PegInHoleCriteria {
                    timeout_secs: time_limit_secs,
                    ..PegInHoleCriteria::default()
                };
                let state = sim.peg_in_hole_state()?;
                Some(Judge::Peg(PegInHoleMonitor::new(criteria, &state)))
            }
            Scene::ObstacleNavigation => {
                let criteria = ObstacleCriteria {
                    timeout_secs: time_limit_secs,
                    ..ObstacleCriteria::default()
                };
                Some(Judge::Obstacle(ObstacleMonitor::new(
                    criteria,
                    GraspPose::default(),
                    &ObstacleState::of(sim),
                )))
            }
            Scene::Wiping => Some(Judge::Wiping(WipingMonitor::new(WipingCriteria::default()))),
            Scene::Smoke => None,
        }
    }

    /// Takes the state after a tick into account; `Some` once the episode is decided.
    pub fn update(
        &mut self,
        sim: &PandaSim,
        episode_secs: f64,
        time_limit_secs: f64,
    ) -> Option<Verdict> {
        let verdict = match self {
            Judge::Peg(m) => {
                let state = sim.peg_in_hole_state()?;
                m.update(&state);
                m.verdict(state.time_secs, time_limit_secs)
            }
            Judge::Obstacle(m) => {
                let status = m.update(&ObstacleState::of(sim));
                obstacle_verdict(status, time_limit_secs, || match m.collision_geoms() {
                    Some([a, b]) => format!(
                        "collision between {} and {}",
                        sim.geom_label(a),
                        sim.geom_label(b)
                    ),
                    None => "collision".into(),
                })
            }
            Judge::Wiping(m) => {
                let truth = sim.scene_truth();
                m.update(
                    truth.time_secs,
                    sim.robot_state().ee_pos_metres,
                    truth.board_normal_force_newtons.unwrap_or(0.0),
                );
                m.verdict(episode_secs, time_limit_secs)
            }
        };
        verdict.map(Verdict::from)
    }

    /// Task metrics so far, by name with units.
    pub fn metrics(&self, sim: &PandaSim) -> BTreeMap<String, f64> {
        let mut out = BTreeMap::new();
        match self {
            Judge::Peg(m) => {
                if let Some(s) = sim.peg_in_hole_state() {
                    out.insert("tip_depth_metres".into(), -s.tip_in_rim_frame_metres.z);
                    out.insert(
                        "tip_radial_metres".into(),
                        s.tip_in_rim_frame_metres.xy().norm(),
                    );
                    out.insert("receptacle_tilt_rad".into(), s.receptacle_tilt_rad);
                }
                if let Some(t) = m.first_touch_secs() {
                    out.insert("first_touch_secs".into(), t);
                }
                out.insert("touched".into(), f64::from(u8::from(m.touched())));
            }
            Judge::Obstacle(m) => {
                let (ep, er) = m.errors(&ObstacleState::of(sim));
                out.insert("position_error_metres".into(), ep);
                out.insert("orientation_error_rad".into(), er);
            }
            Judge::Wiping(m) => {
                out.insert("wiped_fraction".into(), m.wiped_fraction());
                out.insert(
                    "pressing_fraction_last_2s".into(),
                    m.pressing_fraction(WIPING_PRESSING_WINDOW_SECS),
                );
                if let Some(f) = m.mean_pressing_force_newtons() {
                    out.insert("mean_pressing_force_newtons".into(), f);
                }
            }
        }
        out
    }
}
