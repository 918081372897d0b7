//! The calibration's random motion, like `robot_sim::demos::peg::jacobian_motion`: per axis,
//! the peg-tip velocity
//!
//! ```text
//! v(t) = sum_{k=1..3} a_k sin(2 pi f_k t + phi_k) + 0.5 (p_0 - p)
//! ```
//!
//! with amplitudes `a_k` uniform in 0-4 cm/s, frequencies `f_k` in 0.15-0.8 Hz and phases in
//! `[0, 2 pi)`, drawn from a seeded ChaCha8 stream; the last term pulls the tip back towards
//! where it started, so that it stays in the cameras' view.
//!
//! ```
//! use lfd_learner::motion::RandomMotion;
//! let m = RandomMotion::new(1, [0.5, 0.0, 0.3]);
//! let v = m.velocity(0.0, &[0.5, 0.0, 0.3]);
//! assert!(v.iter().all(|c| c.abs() <= 3.0 * 0.04));
//! ```

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::f64::consts::TAU;

/// Largest amplitude of one sinusoid (metres per second).
pub const AMPLITUDE_MAX_METRES_PER_SEC: f64 = 0.04;
/// The sinusoids' frequencies (hertz).
pub const FREQUENCY_HZ: std::ops::Range<f64> = 0.15..0.8;
/// Gain of the pull back to the start (per second).
pub const PULL_BACK_GAIN_PER_SEC: f64 = 0.5;

/// Three random sinusoids per axis around a start point (see the module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct RandomMotion {
    /// Per axis, three `(amplitude m/s, frequency Hz, phase rad)`.
    pub waves: [[(f64, f64, f64); 3]; 3],
    /// Where the tip started (world, metres).
    pub start_metres: [f64; 3],
}

impl RandomMotion {
    /// The motion of `seed` around `start_metres`.
    pub fn new(seed: u64, start_metres: [f64; 3]) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let waves = std::array::from_fn(|_| {
            std::array::from_fn(|_| {
                (
                    rng.random_range(0.0..AMPLITUDE_MAX_METRES_PER_SEC),
                    rng.random_range(FREQUENCY_HZ),
                    rng.random_range(0.0..TAU),
                )
            })
        });
        RandomMotion {
            waves,
            start_metres,
        }
    }

    /// The tip velocity to command at `t_secs` with the tip at `tip_metres` (m/s).
    pub fn velocity(&self, t_secs: f64, tip_metres: &[f64; 3]) -> [f64; 3] {
        std::array::from_fn(|axis| {
            self.waves[axis]
                .iter()
                .map(|(a, f, phi)| a * (TAU * f * t_secs + phi).sin())
                .sum::<f64>()
                + PULL_BACK_GAIN_PER_SEC * (self.start_metres[axis] - tip_metres[axis])
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeded_bounded_and_pulled_back() {
        let a = RandomMotion::new(3, [0.0; 3]);
        assert_eq!(a, RandomMotion::new(3, [0.0; 3]));
        assert_ne!(a.waves, RandomMotion::new(4, [0.0; 3]).waves);
        for axis in &a.waves {
            for (amp, f, phi) in axis {
                assert!((0.0..AMPLITUDE_MAX_METRES_PER_SEC).contains(amp));
                assert!(FREQUENCY_HZ.contains(f));
                assert!((0.0..TAU).contains(phi));
            }
        }
        // Displaced by 10 cm in x, the pull back adds -5 cm/s to x only.
        let here = a.velocity(1.3, &[0.0; 3]);
        let off = a.velocity(1.3, &[0.1, 0.0, 0.0]);
        assert!((off[0] - here[0] + 0.05).abs() < 1e-12);
        assert_eq!((off[1], off[2]), (here[1], here[2]));
    }
}
