//! Scripted expert demonstrators and their datasets.
//!
//! The experts use privileged simulator state (the true hole, target and board poses) and show
//! human-like variability drawn from a seeded `ChaCha8Rng`: random start postures
//! ([`crate::postures`]), random via-points, durations (hence speeds) and force levels, small
//! Gaussian noise on the commands, and partial demonstrations (starts near the goal, recoveries).
//! Each reference path passes through its via-points without stopping and rests only at its
//! start and end ([`ViaPath`]: quintic segments, velocity-continuous knots).
//!
//! All datasets are sampled at [`SAMPLE_PERIOD_SECS`] (50 Hz): at each sample the state `x` is
//! read, the command `u` computed and then applied for one period of physics (50 steps at 1 kHz).
//! A demonstration that fails its success check is redone with the next seed of the stream (at
//! most [`MAX_ATTEMPTS`] times), as a human demonstrator would; the attempts are reported in
//! [`DemoSummary`].
//!
//! - [`peg`]: peg-in-hole, 19 demonstrations of about 3.5 s; `x` = pixel displacements of the peg
//!   tip from the rim centre in `cam1` and `cam2`, `u` = peg-tip velocity; plus 10 s of random
//!   motion for learning the pixel Jacobian;
//! - [`obstacle`]: 13 demonstrations (8 far, 5 local), about 115 s; `x = q`, `u = dq`;
//! - [`wiping`]: 8 demonstrations (one cyclic of three turns, seven recoveries), about 68 s;
//!   `x` = tip position and velocity, `u` = tip force.

pub mod obstacle;
pub mod peg;
pub mod wiping;

use crate::SimError;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// Sampling period of every dataset (seconds): [`lfd_data::DEFAULT_SAMPLE_PERIOD_SECS`], the
/// period [`Dataset::new`] sets.
pub const SAMPLE_PERIOD_SECS: f64 = lfd_data::DEFAULT_SAMPLE_PERIOD_SECS;
/// Attempts per demonstration before the generator gives up.
pub const MAX_ATTEMPTS: usize = 4;

// The data types live in `lfd_data` (no MuJoCo), so that reading demonstrations does not
// link the simulator; they are re-exported here for the demonstrators and their callers.
pub use lfd_data::{Dataset, Demo, PixelSource};
pub use lfd_tasks::Task;

/// The task state x of `task` at `robot` (and the peg-in-hole pixel state), as the controller
/// and the learner build it ([`Task::state_of`]).
fn task_state(task: Task, robot: &crate::panda::RobotState, pixels: Option<[f64; 4]>) -> Vec<f64> {
    let obs = lfd_tasks::Observation {
        t_secs: robot.time_secs,
        q_rad: robot.q_rad,
        ee_pos_metres: robot.ee_pos_metres,
        ee_vel_metres_per_sec: robot.ee_vel_metres_per_sec,
        pixels,
    };
    task.state_of(&obs)
        .expect("every task has a state when its inputs are given")
}

/// How one demonstration went.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DemoSummary {
    /// The seed of the successful attempt.
    pub seed: u64,
    /// Attempts it took (1 when the first one succeeded).
    pub attempts: usize,
    /// What the success check measured.
    pub detail: String,
}

/// Minimum-jerk blend `s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5` and its derivative, `tau` in
/// `[0, 1]`.
pub fn min_jerk(tau: f64) -> (f64, f64) {
    let t = tau.clamp(0.0, 1.0);
    let s = t * t * t * (10.0 - 15.0 * t + 6.0 * t * t);
    let ds = 30.0 * t * t * (1.0 - t) * (1.0 - t);
    (s, ds)
}

/// A path through via-points that passes through the interior ones without stopping: each
/// segment is a quintic Hermite curve with zero acceleration at both knots (the minimum-jerk
/// blend when both knot velocities are zero), the velocity is continuous at the knots, and the
/// path rests (zero velocity) only at its first and last points, and afterwards at the last.
///
/// Knot velocities, per axis, by Steffen's monotone rule (Steffen 1990, "A simple method for
/// monotonic interpolation in one dimension"): with the secant slopes `s_{i-1}`, `s_i` of the
/// neighbouring segments and the non-uniform three-point estimate
/// `c_i = (s_{i-1} d_i + s_i d_{i-1}) / (d_{i-1} + d_i)` (the slope at the knot of the
/// parabola through the three points, close to the Catmull-Rom `(p_{i+1} - p_{i-1}) /
/// (d_{i-1} + d_i)`), `v_i = (sgn s_{i-1} + sgn s_i) min(|s_{i-1}|, |s_i|, |c_i| / 2)`. An
/// axis that turns at a knot stops there (so no axis overshoots its knots: the path stays in
/// the box of each segment's end points and cannot cut a corner past a via-point, e.g. into the
/// obstacle scene's pillars or the peg's rim), the others carry on; each axis is monotone
/// within a segment (with `|v| <= 2 |s|` at both knots the quintic's velocity keeps its sign).
#[derive(Debug, Clone, PartialEq)]
pub struct ViaPath {
    points: Vec<Vector3<f64>>,
    durations_secs: Vec<f64>,
    /// Velocity at every point (metres per second), zero at the first and the last.
    velocities: Vec<Vector3<f64>>,
}

/// Steffen's monotone slope at a knot from the secant slopes `a` (before) and `b` (after) and
/// the segment durations `da`, `db`.
fn steffen_slope(a: f64, b: f64, da: f64, db: f64) -> f64 {
    if a * b <= 0.0 {
        return 0.0;
    }
    let c = (a * db + b * da) / (da + db);
    a.signum() * 2.0 * a.abs().min(b.abs()).min(0.5 * c.abs())
}

impl ViaPath {
    /// `points.len() == durations_secs.len() + 1`, durations positive.
    pub fn new(points: Vec<Vector3<f64>>, durations_secs: Vec<f64>) -> Self {
        assert_eq!(
            points.len(),
            durations_secs.len() + 1,
            "one duration per segment"
        );
        assert!(
            durations_secs.iter().all(|d| *d > 0.0),
            "positive durations"
        );
        let n = points.len();
        let mut velocities = vec![Vector3::zeros(); n];
        for i in 1..n.saturating_sub(1) {
            let (da, db) = (durations_secs[i - 1], durations_secs[i]);
            let a = (points[i] - points[i - 1]) / da;
            let b = (points[i + 1] - points[i]) / db;
            velocities[i] = Vector3::from_fn(|k, _| steffen_slope(a[k], b[k], da, db));
        }
        ViaPath {
            points,
            durations_secs,
            velocities,
        }
    }

    /// Total duration of the motion (seconds).
    pub fn duration_secs(&self) -> f64 {
        self.durations_secs.iter().sum()
    }

    /// Position (metres) and velocity (metres per second) at `t_secs`.
    pub fn eval(&self, t_secs: f64) -> (Vector3<f64>, Vector3<f64>) {
        let mut t0 = 0.0;
        for (i, d) in self.durations_secs.iter().enumerate() {
            if t_secs < t0 + d {
                let t = ((t_secs - t0) / d).clamp(0.0, 1.0);
                let (t2, t3) = (t * t, t * t * t);
                // Quintic Hermite basis with zero knot accelerations: the end points' weight
                // is the minimum-jerk blend, `h0` and `h1` weigh the knot velocities (times d).
                let (s, ds) = min_jerk(t);
                let h0 = t - 6.0 * t3 + 8.0 * t3 * t - 3.0 * t3 * t2;
                let dh0 = 1.0 - 18.0 * t2 + 32.0 * t3 - 15.0 * t3 * t;
                let h1 = -4.0 * t3 + 7.0 * t3 * t - 3.0 * t3 * t2;
                let dh1 = -12.0 * t2 + 28.0 * t3 - 15.0 * t3 * t;
                let (p0, p1) = (self.points[i], self.points[i + 1]);
                let (v0, v1) = (self.velocities[i], self.velocities[i + 1]);
                let delta = p1 - p0;
                let p = p0 + delta * s + (v0 * h0 + v1 * h1) * *d;
                let v = delta * (ds / d) + v0 * dh0 + v1 * dh1;
                return (p, v);
            }
            t0 += d;
        }
        (
            *self.points.last().expect("at least one point"),
            Vector3::zeros(),
        )
    }
}

/// Runs `attempt(seed)` with seeds drawn from `seeds` until it succeeds.
fn with_retries<T>(
    task: &'static str,
    index: usize,
    seeds: &mut impl FnMut() -> u64,
    mut attempt: impl FnMut(u64) -> Result<(T, String), String>,
) -> Result<(T, DemoSummary), SimError> {
    let mut last = String::new();
    for attempts in 1..=MAX_ATTEMPTS {
        let seed = seeds();
        match attempt(seed) {
            Ok((value, detail)) => {
                return Ok((
                    value,
                    DemoSummary {
                        seed,
                        attempts,
                        detail,
                    },
                ));
            }
            Err(reason) => last = reason,
        }
    }
    Err(SimError::DemoFailed {
        task,
        index,
        reason: last,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn via_path_passes_through_its_points_and_rests_only_at_the_ends() {
        // x turns at the second point, y carries on through it and the third.
        let pts = vec![
            Vector3::zeros(),
            Vector3::new(1.0, 1.0, 0.0),
            Vector3::new(0.0, 3.0, 1.0),
            Vector3::new(0.5, 4.0, 1.0),
        ];
        let durs = vec![1.0, 2.0, 1.5];
        let p = ViaPath::new(pts.clone(), durs.clone());
        assert_eq!(p.duration_secs(), 4.5);
        let (a, va) = p.eval(0.0);
        assert_eq!((a, va), (Vector3::zeros(), Vector3::zeros()));
        assert_eq!(p.eval(4.5), (pts[3], Vector3::zeros()));
        assert_eq!(p.eval(10.0), (pts[3], Vector3::zeros()));
        // Just before the end it is (almost) at rest: the last knot velocity is zero.
        assert!(p.eval(4.5 - 1e-6).1.norm() < 1e-9);
        let mut t_knot = 0.0;
        for (i, d) in durs.iter().enumerate().take(2) {
            t_knot += d;
            let (x, v) = p.eval(t_knot);
            assert!((x - pts[i + 1]).norm() < 1e-12, "knot {}", i + 1);
            // Velocity continuous at the knot, and non-zero (y does not turn).
            let (_, v_before) = p.eval(t_knot - 1e-7);
            assert!((v - v_before).norm() < 1e-5, "{v} vs {v_before}");
            assert!(v.y > 0.1, "moves through knot {}: {v}", i + 1);
            // Steffen: y's secant slopes 1 and 1 (knot 1: c = 1, v = 1), 1 and 2/3 (knot 2:
            // c = (1.5 + 4/3) / 3.5, v = c).
            let expected_y = [1.0, (1.5 + 4.0 / 3.0) / 3.5][i];
            assert!((v.y - expected_y).abs() < 1e-12, "{}", v.y);
        }
        // x turns at the second point: it stops there in x only.
        assert!(p.eval(1.0).1.x.abs() < 1e-12);
        // Velocity is the derivative of the position, and each axis is monotone per segment
        // (no overshoot of the knots).
        let h = 1e-6;
        let mut t0 = 0.0;
        for (i, d) in durs.iter().enumerate() {
            for k in 0..=100 {
                let t = t0 + d * (0.005 + 0.99 * k as f64 / 100.0);
                let (x, v) = p.eval(t);
                let fd = (p.eval(t + h).0 - p.eval(t - h).0) / (2.0 * h);
                assert!((fd - v).norm() < 1e-6, "t {t}: {fd} vs {v}");
                for ax in 0..3 {
                    let (lo, hi) = (
                        pts[i][ax].min(pts[i + 1][ax]),
                        pts[i][ax].max(pts[i + 1][ax]),
                    );
                    assert!(
                        x[ax] >= lo - 1e-12 && x[ax] <= hi + 1e-12,
                        "t {t} axis {ax}"
                    );
                }
            }
            t0 += d;
        }
        // Two points: the minimum-jerk segment.
        let q = ViaPath::new(vec![Vector3::zeros(), Vector3::x()], vec![1.0]);
        let (m, vm) = q.eval(0.5);
        assert!((m.x - 0.5).abs() < 1e-12 && (vm.x - 1.875).abs() < 1e-12);
    }

    #[test]
    fn dataset_rows_and_json_round_trip() {
        let mut d = Dataset::new("t", None, &["a"], &["b", "c"]);
        let mut demo = Demo {
            t_secs: vec![],
            x: vec![],
            u: vec![],
        };
        demo.push(0.0, vec![1.0], vec![2.0, 3.0]);
        demo.push(0.02, vec![4.0], vec![5.0, 6.0]);
        d.demos.push(demo);
        assert_eq!(d.to_rows(), vec![vec![1.0, 2.0, 3.0], vec![4.0, 5.0, 6.0]]);
        assert!((d.total_duration_secs() - 0.04).abs() < 1e-12);
        assert_eq!(Dataset::from_json(&d.to_json()).unwrap(), d);
        assert!(Dataset::from_json("{").is_err());
    }
}
