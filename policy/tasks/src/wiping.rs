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
//! is a linear least-squares problem in `(1/m_i, -d_i/m_i, c_i)`: the effective mass `m_i`
//! (kg), the damping `d_i` (N s/m) and an acceleration offset `c_i` (m/s², what the gravity
//! and Coriolis compensation leaves). Samples in contact with the board do not follow this
//! model along its normal (the board holds `z`): for the `z` axis only the samples whose tip
//! is more than [`CONTACT_BAND_METRES`] above the lowest tip height of the data (the board's
//! surface, which the tip cannot pass) are used. The fit's residual is kept with it.
//!
//! The discrete model used by the conservative policy (state `[p; v]`, command `F`) is
//!
//! ```text
//! p' = p + dt v + dt²/(2 m) F,    v' = (1 - dt d/m) v + dt/m F + dt c,
//! ```
//!
//! i.e. `A = [[I, dt I], [0, diag(1 - dt d/m)]]`, `B = [[diag(dt²/2m)], [diag(dt/m)]]`,
//! `c = [dt²/2 c; dt c]`.

use nalgebra::{DMatrix, DVector, Matrix3, Vector3};
use policy::LinearDynamics;
use serde::{Deserialize, Serialize};

use crate::{Result, TaskError};

/// Samples whose tip is within this height of the data's lowest tip are taken as touching the
/// board and left out of the `z` fit (metres).
pub const CONTACT_BAND_METRES: f64 = 0.004;

/// The fitted point-mass dynamics of the tip (see the module docs of `wiping`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PointMassFit {
    /// Effective mass per axis (kg).
    pub mass_kg: [f64; 3],
    /// Damping per axis (N s/m).
    pub damping_newton_secs_per_metre: [f64; 3],
    /// Acceleration offset per axis (m/s²).
    pub offset_metres_per_sec2: [f64; 3],
    /// RMS residual of the acceleration per axis (m/s²).
    pub residual_rms_metres_per_sec2: [f64; 3],
    /// RMS of the accelerations that were fitted, per axis (m/s²): the residual's scale.
    pub acceleration_rms_metres_per_sec2: [f64; 3],
    /// Samples used per axis.
    pub n_samples: [usize; 3],
}

impl PointMassFit {
    /// Fits the model on consecutive samples `(x_t, u_t, x_{t+1})` of demonstrations with
    /// states `[p; v]` and commands `F`, sampled every `dt_secs`.
    pub fn fit(demos: &[&lfd_data::Demo], dt_secs: f64) -> Result<Self> {
        let z_min = demos
            .iter()
            .flat_map(|d| d.x.iter().map(|x| x[2]))
            .fold(f64::INFINITY, f64::min);
        let mut out = PointMassFit {
            mass_kg: [0.0; 3],
            damping_newton_secs_per_metre: [0.0; 3],
            offset_metres_per_sec2: [0.0; 3],
            residual_rms_metres_per_sec2: [0.0; 3],
            acceleration_rms_metres_per_sec2: [0.0; 3],
            n_samples: [0; 3],
        };
        for axis in 0..3 {
            let mut ata = Matrix3::<f64>::zeros();
            let mut atb = Vector3::<f64>::zeros();
            let mut rows = Vec::new();
            for d in demos {
                for t in 0..d.x.len().saturating_sub(1) {
                    let (x, u, next) = (&d.x[t], &d.u[t], &d.x[t + 1]);
                    if axis == 2 && (x[2] < z_min + CONTACT_BAND_METRES) {
                        continue;
                    }
                    let a = (next[3 + axis] - x[3 + axis]) / dt_secs;
                    let row = Vector3::new(u[axis], x[3 + axis], 1.0);
                    if !(a.is_finite() && row.iter().all(|v| v.is_finite())) {
                        continue;
                    }
                    ata += row * row.transpose();
                    atb += row * a;
                    rows.push((row, a));
                }
            }
            let n = rows.len();
            if n < 10 {
                return Err(TaskError::Data(format!(
                    "wiping dynamics: {n} usable samples on axis {axis}; need at least 10"
                )));
            }
            let theta = ata.cholesky().map(|c| c.solve(&atb)).ok_or_else(|| {
                TaskError::Data(format!(
                    "wiping dynamics: the force and velocity on axis {axis} do not vary \
                     enough to fit a mass"
                ))
            })?;
            if !(theta[0] > 0.0 && theta[0].is_finite()) {
                return Err(TaskError::Data(format!(
                    "wiping dynamics: a non-positive inverse mass {} on axis {axis}",
                    theta[0]
                )));
            }
            let (sse, ss) = rows.iter().fold((0.0, 0.0), |(e, s), (row, a)| {
                let r = a - row.dot(&theta);
                (e + r * r, s + a * a)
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

    /// The discrete dynamics over `dt_secs` (see the module docs).
    pub fn dynamics(&self, dt_secs: f64) -> Result<LinearDynamics> {
        let dt = dt_secs;
        let mut a = DMatrix::identity(6, 6);
        let mut b = DMatrix::zeros(6, 3);
        let mut c = DVector::zeros(6);
        for i in 0..3 {
            let m = self.mass_kg[i];
            a[(i, 3 + i)] = dt;
            a[(3 + i, 3 + i)] = 1.0 - dt * self.damping_newton_secs_per_metre[i] / m;
            b[(i, i)] = 0.5 * dt * dt / m;
            b[(3 + i, i)] = dt / m;
            c[i] = 0.5 * dt * dt * self.offset_metres_per_sec2[i];
            c[3 + i] = dt * self.offset_metres_per_sec2[i];
        }
        Ok(LinearDynamics::new(a, b, Some(c))?)
    }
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
