//! Scripted expert demonstrators and their datasets.
//!
//! The experts use privileged simulator state (the true hole, target and board poses) and show
//! human-like variability drawn from a seeded `ChaCha8Rng`: random start postures
//! ([`crate::postures`]), random via-points, durations (hence speeds) and force levels, small
//! Gaussian noise on the commands, and partial demonstrations (starts near the goal, recoveries).
//! Each reference path is a chain of minimum-jerk segments between via-points ([`ViaPath`]).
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

/// A path through via-points, each segment a minimum-jerk motion of its own duration; it rests
/// at the last point afterwards.
#[derive(Debug, Clone, PartialEq)]
pub struct ViaPath {
    points: Vec<Vector3<f64>>,
    durations_secs: Vec<f64>,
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
        ViaPath {
            points,
            durations_secs,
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
                let (s, ds) = min_jerk((t_secs - t0) / d);
                let delta = self.points[i + 1] - self.points[i];
                return (self.points[i] + delta * s, delta * (ds / d));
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
    fn via_path_passes_through_its_points_at_rest() {
        let p = ViaPath::new(
            vec![Vector3::zeros(), Vector3::x(), Vector3::new(1.0, 2.0, 0.0)],
            vec![1.0, 2.0],
        );
        assert_eq!(p.duration_secs(), 3.0);
        let (a, va) = p.eval(0.0);
        assert_eq!((a, va), (Vector3::zeros(), Vector3::zeros()));
        let (b, vb) = p.eval(1.0);
        assert!((b - Vector3::x()).norm() < 1e-12 && vb.norm() < 1e-12);
        let (m, vm) = p.eval(0.5);
        assert!((m.x - 0.5).abs() < 1e-12 && (vm.x - 1.875).abs() < 1e-12);
        assert_eq!(p.eval(10.0).0, Vector3::new(1.0, 2.0, 0.0));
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
