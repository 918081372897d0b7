//! Wiping: the tip's point-mass dynamics, fitted on the demonstrations by least squares, for
//! the conservative policy.
//!
//! Per axis `i`, with the state read at `t`, the force applied for one period `dt` and the
//! next sample's velocity,
//!
//! ```text
//! (v_{t+1,i} - v_{t,i}) / dt = F_i / m_i - (d_i / m_i) v_{t,i} + c_i + e
//! ```
//!
//! is linear in `(1/m_i, -d_i/m_i, c_i)`: the effective mass `m_i` (kg), the damping `d_i`
//! (N s/m) and an acceleration offset `c_i` (m/s², what the gravity and Coriolis compensation
//! leaves). Only the samples in free space are used, whose tip is more than
//! [`CONTACT_BAND_METRES`] above the lowest tip height of the data (the board's surface,
//! which the tip cannot pass): on the board, the board holds `z` and its friction (0.3 times
//! the push, against the motion) is no linear term of this model.
//!
//! Along the board (`x`, `y`), a least-squares fit of the equation above is biased: the
//! demonstrator's force follows the velocity (its `Kd`) and the arm answers a force with more
//! than one mode (a 20 ms impulse of 5 N moves the tip by 6 cm/s in `x` and it is back to
//! rest within 80 ms), so the one-step fit put 4.8-8.0 kg in `x` on data seeds 0-2, and a
//! conservative policy built on that heavier tip pushed with gains the real tip answers
//! with an oscillation at the control rate. The inverse mass is therefore the immediate
//! response, the coefficient of `F_t` in the least squares of `a_t` on
//! `(F_t, F_{t-1}, v_t, v_{t-1}, 1)` (1.57-1.60 kg in `x` and 1.97-2.04 kg in `y` on data seeds
//! 0-2; the impulse: 1.7 and 2.0 kg), and `(d_i, c_i)` the least squares of `a - F / m_i` on
//! `(v, 1)`. Along the normal (`z`) the free-space samples are the descents, too few and
//! too smooth for the lagged fit, and the plain fit of the equation is used. The fit's
//! residual is kept with it.
//!
//! The discrete model used by the conservative policy (state `[p; v]`, command `F`) is
//!
//! ```text
//! p' = p + dt v + dt²/(2 m) F,    v' = (1 - dt d/m) v + dt/m F,
//! ```
//!
//! i.e. `A = [[I, dt I], [0, diag(1 - dt d/m)]]`, `B = [[diag(dt²/2m)], [diag(dt/m)]]`, no
//! offset: the offset `c_i` is fitted (so that it does not bias the mass and the damping) and
//! reported, but with gravity and Coriolis compensated by the force controller
//! (`tau = J' F + c + g`) a constant acceleration is no physical term of the tip. Fitted, it
//! was -0.18 to -0.34 m/s² along `x` on the demonstrations of the services, and a
//! conservative policy planning with it let the tip drift away from its target, balancing
//! an acceleration toward it that the arm does not have (a trace: +0.2 N while the tip
//! drifted off at 1.5 cm/s, 17 cm from the target).

use nalgebra::{DMatrix, DVector};
use policy::LinearDynamics;
use serde::{Deserialize, Serialize};

use crate::{Result, TaskError};

/// Samples whose tip is within this height of the data's lowest tip are taken as touching the
/// board and left out of the fit (metres).
pub const CONTACT_BAND_METRES: f64 = 0.004;

/// The fitted point-mass dynamics of the tip (see the module docs of `wiping`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PointMassFit {
    /// Effective mass per axis (kg).
    pub mass_kg: [f64; 3],
    /// Damping per axis (N s/m).
    pub damping_newton_secs_per_metre: [f64; 3],
    /// Acceleration offset per axis (m/s²): fitted and reported, not used by
    /// [`PointMassFit::dynamics`] (see the module docs).
    pub offset_metres_per_sec2: [f64; 3],
    /// RMS residual of the acceleration per axis (m/s²).
    pub residual_rms_metres_per_sec2: [f64; 3],
    /// RMS of the accelerations that were fitted, per axis (m/s²): the residual's scale.
    pub acceleration_rms_metres_per_sec2: [f64; 3],
    /// Samples used per axis.
    pub n_samples: [usize; 3],
    /// The board's surface: the lowest tip height of the data (metres). Within
    /// [`CONTACT_BAND_METRES`] of it the tip is on the board ([`PointMassFit::on_board`]).
    pub surface_z_metres: f64,
}

impl PointMassFit {
    /// Fits the model on consecutive samples `(x_t, u_t, x_{t+1})` of demonstrations with
    /// states `[p; v]` and commands `F`, sampled every `dt_secs`.
    pub fn fit(demos: &[&lfd_data::Demo], dt_secs: f64) -> Result<Self> {
        let z_min = demos
            .iter()
            .flat_map(|d| d.x.iter().map(|x| x[2]))
            .fold(f64::INFINITY, f64::min);
        let free = |x: &[f64]| x[2] >= z_min + CONTACT_BAND_METRES;
        let mut out = PointMassFit {
            mass_kg: [0.0; 3],
            damping_newton_secs_per_metre: [0.0; 3],
            offset_metres_per_sec2: [0.0; 3],
            residual_rms_metres_per_sec2: [0.0; 3],
            acceleration_rms_metres_per_sec2: [0.0; 3],
            n_samples: [0; 3],
            surface_z_metres: z_min,
        };
        for axis in 0..3 {
            // The acceleration `a` of each free-space step and its regressors.
            let mut steps: Vec<(f64, [f64; 5])> = Vec::new();
            for d in demos {
                for t in 0..d.x.len().saturating_sub(1) {
                    let (x, u, next) = (&d.x[t], &d.u[t], &d.x[t + 1]);
                    if !free(x) {
                        continue;
                    }
                    let a = (next[3 + axis] - x[3 + axis]) / dt_secs;
                    let (f_prev, v_prev) = match t.checked_sub(1) {
                        Some(p) if free(&d.x[p]) => (d.u[p][axis], d.x[p][3 + axis]),
                        _ => (f64::NAN, f64::NAN),
                    };
                    let row = [u[axis], x[3 + axis], 1.0, f_prev, v_prev];
                    if a.is_finite() && row[..3].iter().all(|v| v.is_finite()) {
                        steps.push((a, row));
                    }
                }
            }
            let n = steps.len();
            if n < 10 {
                return Err(TaskError::Data(format!(
                    "wiping dynamics: {n} usable samples in free space on axis {axis}; need at \
                     least 10"
                )));
            }
            // Along the board (x, y): the inverse mass is the immediate response of the
            // acceleration to the force, the coefficient of F_t in the regression on
            // (F_t, F_{t-1}, v_t, v_{t-1}, 1) (see the module docs).
            let inv_mass = if axis < 2 {
                let lagged: Vec<(f64, [f64; 5])> = steps
                    .iter()
                    .filter(|(_, r)| r[3].is_finite() && r[4].is_finite())
                    .map(|(a, r)| (*a, [r[0], r[3], r[1], r[4], 1.0]))
                    .collect();
                let theta = least_squares::<5>(&lagged, axis, "the lagged force and velocity")?;
                Some(theta[0])
            } else {
                None
            };
            let theta = match inv_mass {
                // The damping and offset with the mass fixed: a - F / m = -(d/m) v + c.
                Some(b) => {
                    let rows: Vec<(f64, [f64; 2])> = steps
                        .iter()
                        .map(|(a, r)| (a - b * r[0], [r[1], 1.0]))
                        .collect();
                    let t = least_squares::<2>(&rows, axis, "the velocity")?;
                    [b, t[0], t[1]]
                }
                None => {
                    let rows: Vec<(f64, [f64; 3])> = steps
                        .iter()
                        .map(|(a, r)| (*a, [r[0], r[1], r[2]]))
                        .collect();
                    least_squares::<3>(&rows, axis, "the force and velocity")?
                }
            };
            if !(theta[0] > 0.0 && theta[0].is_finite()) {
                return Err(TaskError::Data(format!(
                    "wiping dynamics: a non-positive inverse mass {} on axis {axis}",
                    theta[0]
                )));
            }
            let (sse, ss) = steps.iter().fold((0.0, 0.0), |(e, s), (a, r)| {
                let p = theta[0] * r[0] + theta[1] * r[1] + theta[2];
                (e + (a - p) * (a - p), s + a * a)
            });
            let m = 1.0 / theta[0];
            out.mass_kg[axis] = m;
            out.damping_newton_secs_per_metre[axis] = -theta[1] * m;
            out.offset_metres_per_sec2[axis] = theta[2];
            out.residual_rms_metres_per_sec2[axis] = (sse / n as f64).sqrt();
            out.acceleration_rms_metres_per_sec2[axis] = (ss / n as f64).sqrt();
            out.n_samples[axis] = n;
        }
        Ok(out)
    }

    /// Whether a tip at height `z` (metres) is on the board: within [`CONTACT_BAND_METRES`]
    /// of [`PointMassFit::surface_z_metres`].
    pub fn on_board(&self, z: f64) -> bool {
        z < self.surface_z_metres + CONTACT_BAND_METRES
    }

    /// The discrete dynamics over `dt_secs` of a tip on the board: along `x` and `y` as
    /// [`PointMassFit::dynamics`], while the board holds the height and stops the normal
    /// velocity whatever the normal force (`z' = z`, `v_z' = 0`: the rows of `z` and `v_z`
    /// do not depend on `F_z`). A conservative policy planning with it has no say on the
    /// normal force beyond its control cost: pressing is not its business (the paper: the
    /// conservative policy alone circles "without applying any force against the board").
    pub fn contact_dynamics(&self, dt_secs: f64) -> Result<LinearDynamics> {
        let free = self.dynamics(dt_secs)?;
        let (mut a, mut b) = (free.a().clone(), free.b().clone());
        for row in [2, 5] {
            a.row_mut(row).fill(0.0);
            b.row_mut(row).fill(0.0);
        }
        a[(2, 2)] = 1.0;
        Ok(LinearDynamics::new(a, b, None)?)
    }

    /// The discrete dynamics over `dt_secs` (see the module docs).
    pub fn dynamics(&self, dt_secs: f64) -> Result<LinearDynamics> {
        let dt = dt_secs;
        let mut a = DMatrix::identity(6, 6);
        let mut b = DMatrix::zeros(6, 3);
        for i in 0..3 {
            let m = self.mass_kg[i];
            a[(i, 3 + i)] = dt;
            a[(3 + i, 3 + i)] = 1.0 - dt * self.damping_newton_secs_per_metre[i] / m;
            b[(i, i)] = 0.5 * dt * dt / m;
            b[(3 + i, i)] = dt / m;
        }
        Ok(LinearDynamics::new(a, b, None)?)
    }
}

/// The least-squares solution of `a = theta' r` over `rows` (by the SVD of the design
/// matrix: the lagged regressors are strongly correlated).
fn least_squares<const N: usize>(
    rows: &[(f64, [f64; N])],
    axis: usize,
    what: &str,
) -> Result<[f64; N]> {
    let design = DMatrix::from_fn(rows.len(), N, |i, j| rows[i].1[j]);
    let target = DVector::from_iterator(rows.len(), rows.iter().map(|r| r.0));
    let svd = design.svd(true, true);
    let largest = svd.singular_values.max();
    let rank = svd
        .singular_values
        .iter()
        .filter(|s| **s > 1e-10 * largest)
        .count();
    let theta = svd
        .solve(&target, 1e-10 * largest)
        .ok()
        .filter(|_| rank == N);
    let theta = theta.ok_or_else(|| {
        TaskError::Data(format!(
            "wiping dynamics: {what} on axis {axis} do not vary enough to fit a mass \
             ({} samples)",
            rows.len()
        ))
    })?;
    Ok(std::array::from_fn(|i| theta[i]))
}

/// Time after which the cyclic wiping demonstration (the dataset's first) is on the board and
/// pressing, for [`demonstrated_normal_force`] (seconds from its start).
pub const DEMONSTRATED_FORCE_AFTER_SECS: f64 = 2.0;

/// The demonstrated normal force of wiping (newtons): the mean of `-F_z` (the command pushing
/// down) over the dataset's first demonstration, the cyclic one, after
/// [`DEMONSTRATED_FORCE_AFTER_SECS`] (its descent); on the board the normal force balances it.
/// `None` for a dataset without a sample there or without a 3-D command.
pub fn demonstrated_normal_force(dataset: &lfd_data::Dataset) -> Option<f64> {
    let demo = dataset.demos.first()?;
    let f: Vec<f64> = demo
        .t_secs
        .iter()
        .zip(&demo.u)
        .filter(|(t, u)| **t > DEMONSTRATED_FORCE_AFTER_SECS && u.len() == 3)
        .map(|(_, u)| -u[2])
        .collect();
    (!f.is_empty()).then(|| f.iter().sum::<f64>() / f.len() as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Demonstrations of a simulated tip, `v' = v + dt (F / m - d v / m + c) - echo dt F_prev / m`
    /// per axis (`echo` > 0: part of each force's effect is undone at the next step, as the
    /// arm's other modes do) plus a little process noise, driven by a PD controller on a slow
    /// reference plus white noise, above the board (`z > 0.2`).
    fn demos(mass: [f64; 3], damping: [f64; 3], echo: f64) -> Vec<lfd_data::Demo> {
        let dt = 0.02;
        let mut state: u64 = 7;
        let mut noise = move || {
            // A small LCG, uniform in [-1, 1), summed for a bell shape.
            let mut u = || {
                state = state
                    .wrapping_mul(6_364_136_223_846_793_005)
                    .wrapping_add(1_442_695_040_888_963_407);
                (state >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
            };
            u() + u() + u()
        };
        (0..4)
            .map(|k| {
                let mut demo = lfd_data::Demo::default();
                let mut p = [0.4, 0.0, 0.3 + 0.01 * k as f64];
                let mut v = [0.0; 3];
                let mut f_prev = [0.0; 3];
                for t in 0..500 {
                    let time = t as f64 * dt;
                    let mut f = [0.0; 3];
                    for i in 0..3 {
                        let r = 0.05 * (0.7 * time + i as f64 + k as f64).sin();
                        let dr = 0.035 * (0.7 * time + i as f64 + k as f64).cos();
                        f[i] = 300.0 * (r - (p[i] - [0.4, 0.0, 0.3][i]))
                            + 30.0 * (dr - v[i])
                            + 2.0 * noise();
                    }
                    let mut x = p.to_vec();
                    x.extend(v);
                    demo.push(time, x, f.to_vec());
                    for i in 0..3 {
                        let a = f[i] / mass[i] - damping[i] * v[i] / mass[i] + 0.01
                            - echo * f_prev[i] / mass[i];
                        p[i] += dt * v[i];
                        v[i] += dt * a + 1e-4 * noise();
                    }
                    f_prev = f;
                }
                demo
            })
            .collect()
    }

    #[test]
    fn the_fit_recovers_a_point_mass_under_feedback() {
        let (m, d) = ([2.0, 3.0, 5.0], [15.0, 10.0, 12.0]);
        let data = demos(m, d, 0.0);
        let refs: Vec<&lfd_data::Demo> = data.iter().collect();
        let fit = PointMassFit::fit(&refs, 0.02).unwrap();
        for i in 0..3 {
            let (em, ed) = (fit.mass_kg[i], fit.damping_newton_secs_per_metre[i]);
            assert!(
                (em - m[i]).abs() < 0.03 * m[i],
                "axis {i}: mass {em} vs {}",
                m[i]
            );
            assert!(
                (ed - d[i]).abs() < 0.05 * d[i],
                "axis {i}: damping {ed} vs {}",
                d[i]
            );
            assert!((fit.offset_metres_per_sec2[i] - 0.01).abs() < 0.01);
        }
    }

    #[test]
    fn along_the_board_the_mass_is_the_immediate_response_to_the_force() {
        // Half of each force's effect undone at the next step (the plain model has no term
        // for it): the lagged fit's immediate response is still the true mass.
        let (m, d) = ([2.0, 2.0, 5.0], [15.0, 10.0, 12.0]);
        let data = demos(m, d, 0.5);
        let refs: Vec<&lfd_data::Demo> = data.iter().collect();
        let fit = PointMassFit::fit(&refs, 0.02).unwrap();
        for (i, (em, m)) in fit.mass_kg.iter().zip(m).take(2).enumerate() {
            assert!((em - m).abs() < 0.05 * m, "axis {i}: mass {em} vs {m}");
        }
    }
}
