//! Episode outcomes of the board-wiping task: the normal-force trace and the fraction of the
//! circular path wiped with force.
//!
//! The circle (centre `c`, radius `r` on the board) is cut into `n_bins` equal angular bins. A
//! sample with tip `p` and normal force `f_n` wipes the bin of angle `atan2(p_y - c_y, p_x - c_x)`
//! when `| |p_xy - c| - r | <= radial_tol` and `f_n >= force_threshold`. The wiped fraction is the
//! number of bins wiped at least once over `n_bins`.
//!
//! The episode is judged at its time limit ([`WipingMonitor::verdict`]): a success when the
//! tip pressed harder than the threshold in at least [`WIPING_PRESSING_FRACTION`] of the
//! samples of the last [`WIPING_PRESSING_WINDOW_SECS`], else a failure.

use super::{Verdict, VerdictClass};
use serde::{Deserialize, Serialize};
use std::f64::consts::{PI, TAU};

/// Centre of the wiping board's top face (world x, y; metres): the scene's
/// (`robot_sim::scenes` builds the board there) and the wiped circle's.
pub const BOARD_CENTRE_XY_METRES: [f64; 2] = [0.45, 0.0];
/// Height of the wiping board's top face (world z; metres): the scene's.
pub const BOARD_SURFACE_Z_METRES: f64 = 0.15;
/// Half the wiping board's side lengths in x and y (metres): the scene's 0.4 m x 0.6 m board.
pub const BOARD_HALF_SIZE_XY_METRES: [f64; 2] = [0.2, 0.3];

/// The wiping episode succeeds at its time limit when the tip pressed harder than the
/// threshold in at least this fraction of the samples of the last
/// [`WIPING_PRESSING_WINDOW_SECS`].
pub const WIPING_PRESSING_FRACTION: f64 = 0.9;
/// The window at the end of a wiping episode that the pressing fraction is taken over (s).
pub const WIPING_PRESSING_WINDOW_SECS: f64 = 2.0;

/// The wiping criteria: the board's centre, 8 cm radius, 1.5 cm tolerance, 3 N, 36 bins of 10
/// degrees ([`WipingCriteria::default`]).
pub const WIPING_CRITERIA: WipingCriteria = WipingCriteria {
    centre_xy_metres: BOARD_CENTRE_XY_METRES,
    radius_metres: 0.08,
    radial_tol_metres: 0.015,
    force_threshold_newtons: 3.0,
    n_bins: 36,
};

/// The wiping path and thresholds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WipingCriteria {
    /// Circle centre on the board (world x, y, metres).
    pub centre_xy_metres: [f64; 2],
    /// Circle radius (metres).
    pub radius_metres: f64,
    /// Largest distance of the tip from the circle that still wipes it (metres).
    pub radial_tol_metres: f64,
    /// Smallest normal force that wipes (newtons).
    pub force_threshold_newtons: f64,
    /// Number of angular bins.
    pub n_bins: usize,
}

impl Default for WipingCriteria {
    /// [`WIPING_CRITERIA`]: the board's centre, 8 cm radius, 1.5 cm tolerance, 3 N, 36 bins of
    /// 10 degrees.
    fn default() -> Self {
        WIPING_CRITERIA
    }
}

/// One sample of the force trace.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ForceSample {
    /// Simulation time (seconds).
    pub time_secs: f64,
    /// Normal force of the tip on the board (newtons).
    pub normal_force_newtons: f64,
}

/// Accumulates a wiping episode.
#[derive(Debug, Clone)]
pub struct WipingMonitor {
    criteria: WipingCriteria,
    wiped: Vec<bool>,
    trace: Vec<ForceSample>,
}

impl WipingMonitor {
    /// An empty episode (`n_bins` is raised to at least 1).
    pub fn new(criteria: WipingCriteria) -> Self {
        WipingMonitor {
            criteria,
            wiped: vec![false; criteria.n_bins.max(1)],
            trace: Vec::new(),
        }
    }

    /// Takes one sample (tip position in metres, normal force in newtons).
    pub fn update(&mut self, time_secs: f64, tip_metres: [f64; 3], normal_force_newtons: f64) {
        self.trace.push(ForceSample {
            time_secs,
            normal_force_newtons,
        });
        let c = &self.criteria;
        let dx = tip_metres[0] - c.centre_xy_metres[0];
        let dy = tip_metres[1] - c.centre_xy_metres[1];
        let on_path = ((dx * dx + dy * dy).sqrt() - c.radius_metres).abs() <= c.radial_tol_metres;
        if on_path && normal_force_newtons >= c.force_threshold_newtons {
            let n = self.wiped.len();
            let angle = dy.atan2(dx) + PI; // [0, 2 pi]
            let bin = ((angle / TAU * n as f64) as usize).min(n - 1);
            self.wiped[bin] = true;
        }
    }

    /// Fraction of the circle wiped with force, in `[0, 1]`.
    pub fn wiped_fraction(&self) -> f64 {
        self.wiped.iter().filter(|w| **w).count() as f64 / self.wiped.len() as f64
    }

    /// The normal-force trace.
    pub fn force_trace(&self) -> &[ForceSample] {
        &self.trace
    }

    /// Mean normal force over the samples at or above the threshold (newtons); `None` if none.
    pub fn mean_pressing_force_newtons(&self) -> Option<f64> {
        let pressing: Vec<f64> = self
            .trace
            .iter()
            .map(|s| s.normal_force_newtons)
            .filter(|f| *f >= self.criteria.force_threshold_newtons)
            .collect();
        (!pressing.is_empty()).then(|| pressing.iter().sum::<f64>() / pressing.len() as f64)
    }

    /// Fraction of the samples of the last `window_secs` (up to the newest sample) whose normal
    /// force exceeds the threshold; 0 with no samples.
    pub fn pressing_fraction(&self, window_secs: f64) -> f64 {
        let Some(last) = self.trace.last() else {
            return 0.0;
        };
        let recent = self
            .trace
            .iter()
            .filter(|s| s.time_secs > last.time_secs - window_secs);
        let (n, pressing) = recent.fold((0usize, 0usize), |(n, p), s| {
            let pressed = s.normal_force_newtons > self.criteria.force_threshold_newtons;
            (n + 1, p + usize::from(pressed))
        });
        pressing as f64 / n.max(1) as f64
    }

    /// The episode's verdict at `episode_secs` of an episode of `time_limit_secs` (`None`
    /// before the limit): a success when [`WipingMonitor::pressing_fraction`] over the last
    /// [`WIPING_PRESSING_WINDOW_SECS`] is at least [`WIPING_PRESSING_FRACTION`], else a
    /// failure.
    pub fn verdict(&self, episode_secs: f64, time_limit_secs: f64) -> Option<Verdict> {
        if episode_secs + 1e-9 < time_limit_secs {
            return None;
        }
        let pressing = self.pressing_fraction(WIPING_PRESSING_WINDOW_SECS);
        let wiped = self.wiped_fraction();
        Some(if pressing >= WIPING_PRESSING_FRACTION {
            Verdict::new(
                VerdictClass::Success,
                format!(
                    "pressed in {:.0} % of the last 2 s, wiped {:.0} % of the circle",
                    100.0 * pressing,
                    100.0 * wiped
                ),
            )
        } else {
            Verdict::new(
                VerdictClass::Failure,
                format!(
                    "pressed in only {:.0} % of the last 2 s (needs {:.0} %)",
                    100.0 * pressing,
                    100.0 * WIPING_PRESSING_FRACTION
                ),
            )
        })
    }
}

/// One recorded sample of a wiping episode, as an evaluator records it from the robot state
/// and the simulator's truth of a tick.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WipingSample {
    /// Seconds since the episode started.
    pub episode_secs: f64,
    /// Tip position (world, metres).
    pub tip_metres: [f64; 3],
    /// Normal force of the tip on the board (newtons).
    pub normal_force_newtons: f64,
}

/// The verdict of a recorded wiping episode of `time_limit_secs`: its samples in time order
/// (one per control tick after the start), judged as [`WipingMonitor`] judges them while the
/// episode runs (the first decided verdict; `None` if the recording ends before the limit).
pub fn judge_trace<'a>(
    criteria: WipingCriteria,
    time_limit_secs: f64,
    samples: impl IntoIterator<Item = &'a WipingSample>,
) -> Option<Verdict> {
    let mut monitor = WipingMonitor::new(criteria);
    for s in samples {
        monitor.update(s.episode_secs, s.tip_metres, s.normal_force_newtons);
        if let Some(v) = monitor.verdict(s.episode_secs, time_limit_secs) {
            return Some(v);
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    fn on_circle(angle: f64, radius: f64) -> [f64; 3] {
        let [cx, cy] = BOARD_CENTRE_XY_METRES;
        [cx + radius * angle.cos(), cy + radius * angle.sin(), 0.15]
    }

    #[test]
    fn a_full_pressed_turn_wipes_everything_and_half_a_turn_half() {
        let mut m = WipingMonitor::new(WipingCriteria::default());
        for k in 0..720 {
            let a = TAU * k as f64 / 720.0;
            m.update(k as f64 * 0.01, on_circle(a, 0.085), 10.0);
        }
        assert_eq!(m.wiped_fraction(), 1.0);
        assert_eq!(m.force_trace().len(), 720);
        assert_eq!(m.mean_pressing_force_newtons(), Some(10.0));
        let mut m = WipingMonitor::new(WipingCriteria::default());
        for k in 0..360 {
            m.update(0.0, on_circle(PI * (k as f64 + 0.5) / 360.0, 0.08), 10.0);
        }
        assert!((m.wiped_fraction() - 0.5).abs() < 1e-12);
    }

    #[test]
    fn no_force_or_off_the_path_wipes_nothing() {
        let mut m = WipingMonitor::new(WipingCriteria::default());
        for k in 0..720 {
            let a = TAU * k as f64 / 720.0;
            m.update(0.0, on_circle(a, 0.08), 2.9);
            m.update(0.0, on_circle(a, 0.1), 20.0);
            m.update(0.0, on_circle(a, 0.06), 20.0);
        }
        assert_eq!(m.wiped_fraction(), 0.0);
        assert!(m.mean_pressing_force_newtons().unwrap() > 19.0);
        assert_eq!(
            WipingMonitor::new(WipingCriteria::default()).mean_pressing_force_newtons(),
            None
        );
    }

    #[test]
    fn judged_at_the_time_limit_on_the_last_2_s() {
        // 5 s at 50 Hz on the circle: 10 N, then 0 N from 3.5 s (the last 1.5 s of 2 s).
        let trace = |lift_at: f64| -> Vec<WipingSample> {
            (1..=250)
                .map(|k| {
                    let t = k as f64 * 0.02;
                    WipingSample {
                        episode_secs: t,
                        tip_metres: on_circle(t, 0.08),
                        normal_force_newtons: if t < lift_at { 10.0 } else { 0.0 },
                    }
                })
                .collect()
        };
        let c = WipingCriteria::default();
        assert_eq!(c, WIPING_CRITERIA);
        let v = judge_trace(c, 5.0, &trace(99.0)).unwrap();
        assert_eq!(v.class, VerdictClass::Success, "{}", v.reason);
        let v = judge_trace(c, 5.0, &trace(3.5)).unwrap();
        assert_eq!(v.class, VerdictClass::Failure, "{}", v.reason);
        assert!(v.reason.contains("needs 90 %"), "{}", v.reason);
        // Lifted for 0.1 s of the last 2 s: still at least 90 %.
        let v = judge_trace(c, 5.0, &trace(4.9)).unwrap();
        assert_eq!(v.class, VerdictClass::Success, "{}", v.reason);
        // Before the limit: undecided.
        assert_eq!(judge_trace(c, 6.0, &trace(99.0)), None);
    }
}
