//! Peg-in-hole outcomes.
//!
//! With `p` the peg tip in the receptacle frame, origin at the centre of the tube's rim and `z`
//! along the tube's axis (up), the peg is **inserted** when `p_z <= -insertion_depth` and
//! `sqrt(p_x^2 + p_y^2) < hole_radius`. The receptacle is **displaced** when its position
//! relative to the carrier plate moved by more than `displacement_max` since the start of the
//! episode, or its axis tilted by more than `tilt_max` from the vertical. The peg is **stuck**
//! when it has stayed in contact with the receptacle for `stuck_secs` while its tip moved less
//! than `stuck_progress` (e.g. pressing on the rim). The episode **times out** at `timeout`.
//! **Touched** (any contact of the peg with the receptacle) is not terminal: it is remembered
//! and reported with the outcome ([`PegInHoleMonitor::verdict`]: inserted after a touch is
//! [`VerdictClass::SuccessTouch`]).

use super::{Verdict, VerdictClass};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// Inner radius of the peg-in-hole tube (metres): the scene's (`robot_sim::panda::mjcf`
/// builds the tube with it) and the insertion criterion's.
pub const HOLE_RADIUS_METRES: f64 = 0.02;

/// Thresholds of the peg-in-hole outcomes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PegInHoleCriteria {
    /// Depth of the tip below the rim that counts as inserted (metres).
    pub insertion_depth_metres: f64,
    /// Radius of the hole (metres).
    pub hole_radius_metres: f64,
    /// Largest displacement of the receptacle on its carrier before the episode fails (metres).
    pub displacement_max_metres: f64,
    /// Largest tilt of the receptacle before the episode fails (radians).
    pub tilt_max_rad: f64,
    /// Episode duration (seconds).
    pub timeout_secs: f64,
    /// Time in contact without progress after which the peg is stuck (seconds).
    pub stuck_secs: f64,
    /// Tip motion that counts as progress while in contact (metres).
    pub stuck_progress_metres: f64,
}

impl Default for PegInHoleCriteria {
    /// 1 cm insertion, the scene's hole, 2 cm displacement, 0.2 rad tilt, 10 s; stuck after
    /// 2 s in contact with less than 2 mm of progress.
    fn default() -> Self {
        PegInHoleCriteria {
            insertion_depth_metres: 0.01,
            hole_radius_metres: HOLE_RADIUS_METRES,
            displacement_max_metres: 0.02,
            tilt_max_rad: 0.2,
            timeout_secs: 10.0,
            stuck_secs: 2.0,
            stuck_progress_metres: 0.002,
        }
    }
}

/// The privileged state the outcome is decided on.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PegInHoleState {
    /// Simulation time (seconds).
    pub time_secs: f64,
    /// Peg tip in the rim frame (origin at the rim's centre, z along the tube's axis; metres).
    pub tip_in_rim_frame_metres: Vector3<f64>,
    /// Receptacle position minus carrier position, world frame (metres).
    pub receptacle_from_carrier_metres: Vector3<f64>,
    /// Angle between the tube's axis and the world's vertical (radians).
    pub receptacle_tilt_rad: f64,
    /// Whether the peg is in contact with any geom of the receptacle.
    pub peg_touches_receptacle: bool,
}

/// Where an episode stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum PegInHoleStatus {
    /// Not decided yet.
    InProgress,
    /// The peg tip is inside the tube, below the rim (success).
    Inserted,
    /// The receptacle was knocked off its place (failure).
    ReceptacleDisplaced,
    /// The peg stayed in contact with the receptacle without progress (failure).
    Stuck,
    /// The episode's time ran out (failure).
    TimedOut,
}

/// Follows one episode; the first terminal status sticks.
#[derive(Debug, Clone)]
pub struct PegInHoleMonitor {
    criteria: PegInHoleCriteria,
    start_time_secs: f64,
    start_offset_metres: Vector3<f64>,
    touched: bool,
    first_touch_secs: Option<f64>,
    /// While in contact: when and where the tip last made progress.
    contact_anchor: Option<(f64, Vector3<f64>)>,
    status: PegInHoleStatus,
}

impl PegInHoleMonitor {
    /// Starts monitoring at `start` (its receptacle offset is the reference for displacement).
    pub fn new(criteria: PegInHoleCriteria, start: &PegInHoleState) -> Self {
        let mut monitor = PegInHoleMonitor {
            criteria,
            start_time_secs: start.time_secs,
            start_offset_metres: start.receptacle_from_carrier_metres,
            touched: false,
            first_touch_secs: None,
            contact_anchor: None,
            status: PegInHoleStatus::InProgress,
        };
        monitor.update(start);
        monitor
    }

    /// Takes one state into account and returns the status.
    pub fn update(&mut self, state: &PegInHoleState) -> PegInHoleStatus {
        if state.peg_touches_receptacle && !self.touched {
            self.touched = true;
            self.first_touch_secs = Some(state.time_secs);
        }
        if self.status != PegInHoleStatus::InProgress {
            return self.status;
        }
        let c = &self.criteria;
        let p = state.tip_in_rim_frame_metres;
        let stuck = if state.peg_touches_receptacle {
            let anchor = match self.contact_anchor {
                Some((t, at)) if (p - at).norm() < c.stuck_progress_metres => (t, at),
                _ => (state.time_secs, p),
            };
            self.contact_anchor = Some(anchor);
            state.time_secs - anchor.0 >= c.stuck_secs
        } else {
            self.contact_anchor = None;
            false
        };
        let displacement = (state.receptacle_from_carrier_metres - self.start_offset_metres).norm();
        self.status = if displacement > c.displacement_max_metres
            || state.receptacle_tilt_rad > c.tilt_max_rad
        {
            PegInHoleStatus::ReceptacleDisplaced
        } else if p.z <= -c.insertion_depth_metres && p.xy().norm() < c.hole_radius_metres {
            PegInHoleStatus::Inserted
        } else if stuck {
            PegInHoleStatus::Stuck
        } else if state.time_secs - self.start_time_secs >= c.timeout_secs {
            PegInHoleStatus::TimedOut
        } else {
            PegInHoleStatus::InProgress
        };
        self.status
    }

    /// The current status.
    pub fn status(&self) -> PegInHoleStatus {
        self.status
    }

    /// Whether the peg has touched the receptacle during the episode.
    pub fn touched(&self) -> bool {
        self.touched
    }

    /// When the peg first touched the receptacle (seconds), if it did.
    pub fn first_touch_secs(&self) -> Option<f64> {
        self.first_touch_secs
    }

    /// The episode's verdict once decided (`None` in progress), after the state of
    /// `now_secs` (simulation time): inserted after a touch at or before `now_secs` is
    /// [`VerdictClass::SuccessTouch`], inserted without one [`VerdictClass::Success`];
    /// displaced or stuck [`VerdictClass::Failure`]; timed out [`VerdictClass::Timeout`] (the
    /// reason names `time_limit_secs`).
    pub fn verdict(&self, now_secs: f64, time_limit_secs: f64) -> Option<Verdict> {
        let touched_before = self.first_touch_secs.is_some_and(|t| t <= now_secs);
        match self.status {
            PegInHoleStatus::InProgress => None,
            PegInHoleStatus::Inserted if touched_before => Some(Verdict::new(
                VerdictClass::SuccessTouch,
                "inserted after touching the receptacle (not displaced)",
            )),
            PegInHoleStatus::Inserted => Some(Verdict::new(
                VerdictClass::Success,
                "inserted without a touch",
            )),
            PegInHoleStatus::ReceptacleDisplaced => Some(Verdict::new(
                VerdictClass::Failure,
                "the receptacle was displaced or tilted",
            )),
            PegInHoleStatus::Stuck => Some(Verdict::new(
                VerdictClass::Failure,
                "stuck in contact with the receptacle",
            )),
            PegInHoleStatus::TimedOut => Some(Verdict::new(
                VerdictClass::Timeout,
                format!("not inserted within {time_limit_secs} s"),
            )),
        }
    }
}

/// The verdict of a recorded peg-in-hole episode: its states in time order, the first the
/// episode's start, judged as [`PegInHoleMonitor`] judges them while the episode runs (the
/// first decided verdict; `None` if the recording ends undecided). The time limit is
/// `criteria.timeout_secs`.
pub fn judge_trace<'a>(
    criteria: PegInHoleCriteria,
    states: impl IntoIterator<Item = &'a PegInHoleState>,
) -> Option<Verdict> {
    let mut states = states.into_iter();
    let start = states.next()?;
    let mut monitor = PegInHoleMonitor::new(criteria, start);
    for s in states {
        monitor.update(s);
        if let Some(v) = monitor.verdict(s.time_secs, criteria.timeout_secs) {
            return Some(v);
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(time_secs: f64, tip: [f64; 3]) -> PegInHoleState {
        PegInHoleState {
            time_secs,
            tip_in_rim_frame_metres: Vector3::from(tip),
            receptacle_from_carrier_metres: Vector3::new(0.0, 0.0, 0.015),
            receptacle_tilt_rad: 0.0,
            peg_touches_receptacle: false,
        }
    }

    #[test]
    fn a_clean_insertion_succeeds_without_a_touch() {
        let mut m =
            PegInHoleMonitor::new(PegInHoleCriteria::default(), &state(0.0, [0.0, 0.0, 0.1]));
        assert_eq!(
            m.update(&state(1.0, [0.001, 0.0, 0.002])),
            PegInHoleStatus::InProgress
        );
        assert_eq!(
            m.update(&state(1.5, [0.001, 0.0, -0.009])),
            PegInHoleStatus::InProgress
        );
        assert_eq!(
            m.update(&state(2.0, [0.001, 0.001, -0.011])),
            PegInHoleStatus::Inserted
        );
        assert!(!m.touched());
        // Terminal: a later timeout does not change it.
        assert_eq!(
            m.update(&state(20.0, [0.0, 0.0, 0.1])),
            PegInHoleStatus::Inserted
        );
    }

    #[test]
    fn a_touch_is_remembered_and_a_tip_beside_the_tube_is_not_inserted() {
        let mut m =
            PegInHoleMonitor::new(PegInHoleCriteria::default(), &state(0.0, [0.0, 0.0, 0.1]));
        let mut touching = state(1.0, [0.02, 0.0, 0.0]);
        touching.peg_touches_receptacle = true;
        assert_eq!(m.update(&touching), PegInHoleStatus::InProgress);
        assert_eq!(m.first_touch_secs(), Some(1.0));
        // Below the rim but outside the tube.
        assert_eq!(
            m.update(&state(2.0, [0.04, 0.0, -0.03])),
            PegInHoleStatus::InProgress
        );
        assert_eq!(
            m.update(&state(3.0, [0.0, 0.0, -0.03])),
            PegInHoleStatus::Inserted
        );
        assert!(m.touched());
        assert_eq!(m.first_touch_secs(), Some(1.0));
    }

    #[test]
    fn a_knocked_or_tilted_receptacle_fails_even_with_the_tip_inside() {
        let criteria = PegInHoleCriteria::default();
        let start = state(0.0, [0.0, 0.0, 0.1]);
        let mut m = PegInHoleMonitor::new(criteria, &start);
        let mut knocked = state(1.0, [0.0, 0.0, -0.03]);
        knocked.receptacle_from_carrier_metres += Vector3::new(0.021, 0.0, 0.0);
        assert_eq!(m.update(&knocked), PegInHoleStatus::ReceptacleDisplaced);
        let mut m = PegInHoleMonitor::new(criteria, &start);
        let mut nudged = state(1.0, [0.0, 0.0, 0.05]);
        nudged.receptacle_from_carrier_metres += Vector3::new(0.015, 0.0, 0.0);
        assert_eq!(m.update(&nudged), PegInHoleStatus::InProgress);
        let mut tilted = state(1.5, [0.0, 0.0, 0.05]);
        tilted.receptacle_tilt_rad = 0.3;
        assert_eq!(m.update(&tilted), PegInHoleStatus::ReceptacleDisplaced);
    }

    #[test]
    fn the_episode_times_out() {
        let criteria = PegInHoleCriteria {
            timeout_secs: 3.0,
            ..PegInHoleCriteria::default()
        };
        let mut m = PegInHoleMonitor::new(criteria, &state(1.0, [0.0, 0.0, 0.1]));
        assert_eq!(
            m.update(&state(3.9, [0.0, 0.0, 0.05])),
            PegInHoleStatus::InProgress
        );
        assert_eq!(
            m.update(&state(4.0, [0.0, 0.0, 0.05])),
            PegInHoleStatus::TimedOut
        );
        assert_eq!(m.status(), PegInHoleStatus::TimedOut);
    }

    #[test]
    fn the_verdict_tells_a_touch_and_names_the_time_limit() {
        let c = PegInHoleCriteria::default();
        let start = state(0.0, [0.0, 0.0, 0.1]);
        let mut touching = state(1.0, [0.0, 0.0, 0.0]);
        touching.peg_touches_receptacle = true;
        let inside = state(2.0, [0.0, 0.0, -0.02]);
        let clean = judge_trace(c, &[start, inside]).unwrap();
        assert_eq!(clean.class, VerdictClass::Success);
        let touched = judge_trace(c, &[start, touching, inside]).unwrap();
        assert_eq!(touched.class, VerdictClass::SuccessTouch);
        let short = PegInHoleCriteria {
            timeout_secs: 1.5,
            ..c
        };
        let late = judge_trace(short, &[start, state(1.6, [0.0, 0.0, 0.05]), inside]).unwrap();
        assert_eq!(late.class, VerdictClass::Timeout);
        assert!(late.reason.contains("1.5 s"), "{}", late.reason);
        assert_eq!(judge_trace(c, &[start, state(1.0, [0.0, 0.0, 0.05])]), None);
        let mut m = PegInHoleMonitor::new(c, &start);
        m.update(&touching);
        m.update(&inside);
        // A touch recorded after `now_secs` does not count.
        assert_eq!(m.verdict(0.5, 10.0).unwrap().class, VerdictClass::Success);
    }
}
