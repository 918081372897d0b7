//! Deciding an episode's outcome from the scene's monitors (robot_sim's outcome module), in the
//! contract's outcome classes. No maths here: the monitors decide, this maps.

use lfd_msg::sim::OutcomeClass;
use robot_sim::outcome::{
    GraspPose, ObstacleCriteria, ObstacleMonitor, ObstacleState, ObstacleStatus, PegInHoleCriteria,
    PegInHoleMonitor, PegInHoleStatus, WipingCriteria, WipingMonitor,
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
/// threshold in at least this fraction of the samples of the last 2 s.
pub const WIPING_PRESSING_FRACTION: f64 = 0.9;
/// The window at the end of a wiping episode that the pressing fraction is taken over (s).
const PRESSING_WINDOW_SECS: f64 = 2.0;

/// What an episode's monitor says after one tick.
#[derive(Debug, Clone, PartialEq)]
pub struct Verdict {
    /// The class.
    pub class: OutcomeClass,
    /// For a person.
    pub reason: String,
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
        match self {
            Judge::Peg(m) => {
                let state = sim.peg_in_hole_state()?;
                let status = m.update(&state);
                let touched_before = m.first_touch_secs().is_some_and(|t| t <= state.time_secs);
                let verdict = |class, reason: String| Some(Verdict { class, reason });
                match status {
                    PegInHoleStatus::InProgress => None,
                    PegInHoleStatus::Inserted if touched_before => verdict(
                        OutcomeClass::SuccessTouch,
                        "inserted after touching the receptacle (not displaced)".into(),
                    ),
                    PegInHoleStatus::Inserted => {
                        verdict(OutcomeClass::Success, "inserted without a touch".into())
                    }
                    PegInHoleStatus::ReceptacleDisplaced => verdict(
                        OutcomeClass::Failure,
                        "the receptacle was displaced or tilted".into(),
                    ),
                    PegInHoleStatus::Stuck => verdict(
                        OutcomeClass::Failure,
                        "stuck in contact with the receptacle".into(),
                    ),
                    PegInHoleStatus::TimedOut => verdict(
                        OutcomeClass::Timeout,
                        format!("not inserted within {time_limit_secs} s"),
                    ),
                }
            }
            Judge::Obstacle(m) => match m.update(&ObstacleState::of(sim)) {
                ObstacleStatus::InProgress => None,
                ObstacleStatus::Reached => Some(Verdict {
                    class: OutcomeClass::Success,
                    reason: "grasp pose reached without collision".into(),
                }),
                ObstacleStatus::Collided => Some(Verdict {
                    class: OutcomeClass::Failure,
                    reason: match m.collision_geoms() {
                        Some([a, b]) => format!(
                            "collision between {} and {}",
                            sim.geom_label(a),
                            sim.geom_label(b)
                        ),
                        None => "collision".into(),
                    },
                }),
                ObstacleStatus::TimedOut => Some(Verdict {
                    class: OutcomeClass::Timeout,
                    reason: format!("grasp pose not reached within {time_limit_secs} s"),
                }),
            },
            Judge::Wiping(m) => {
                let truth = sim.scene_truth();
                m.update(
                    truth.time_secs,
                    sim.robot_state().ee_pos_metres,
                    truth.board_normal_force_newtons.unwrap_or(0.0),
                );
                if episode_secs + 1e-9 < time_limit_secs {
                    return None;
                }
                let pressing = m.pressing_fraction(PRESSING_WINDOW_SECS);
                let wiped = m.wiped_fraction();
                Some(if pressing >= WIPING_PRESSING_FRACTION {
                    Verdict {
                        class: OutcomeClass::Success,
                        reason: format!(
                            "pressed in {:.0} % of the last 2 s, wiped {:.0} % of the circle",
                            100.0 * pressing,
                            100.0 * wiped
                        ),
                    }
                } else {
                    Verdict {
                        class: OutcomeClass::Failure,
                        reason: format!(
                            "pressed in only {:.0} % of the last 2 s (needs {:.0} %)",
                            100.0 * pressing,
                            100.0 * WIPING_PRESSING_FRACTION
                        ),
                    }
                })
            }
        }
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
                    m.pressing_fraction(PRESSING_WINDOW_SECS),
                );
                if let Some(f) = m.mean_pressing_force_newtons() {
                    out.insert("mean_pressing_force_newtons".into(), f);
                }
            }
        }
        out
    }
}
