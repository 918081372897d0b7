//! The paper's didactic system: a 2-D velocity-controlled point mass (Sec. I, "a simple 2D
//! velocity controlled system with state as position"),
//!
//! ```text
//! x_{t+1} = x_t + dt u_t,        x = position (2), u = velocity command (2)
//! ```
//!
//! as a [`LinearDynamics`] (`A = I`, `B = dt I`) for the optimal-control policies, with a step
//! and a closed-loop rollout API.

use policy::LinearDynamics;
use policy::nalgebra::{DMatrix, DVector};
use policy::policies::Policy;

use crate::error::{Result, invalid};

/// State and command dimension of the point mass.
pub const DIM: usize = 2;

/// A velocity-controlled point mass `x_{t+1} = x_t + dt u_t` in `dim` dimensions (2 for the
/// figures; 1 for the 1-D conditional of Fig. 3).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointMass {
    dt_secs: f64,
    dim: usize,
}

/// A closed-loop trajectory: states `x_0..x_T` and commands `u_0..u_{T-1}`, with
/// `x_{t+1} = x_t + dt u_t`.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    /// `x_0..x_T`.
    pub states: Vec<DVector<f64>>,
    /// `u_0..u_{T-1}`.
    pub commands: Vec<DVector<f64>>,
}

impl Trajectory {
    /// Number of commands `T`.
    pub fn len(&self) -> usize {
        self.commands.len()
    }

    /// Whether the trajectory has no command.
    pub fn is_empty(&self) -> bool {
        self.commands.is_empty()
    }

    /// The last state `x_T`.
    pub fn last_state(&self) -> &DVector<f64> {
        self.states
            .last()
            .expect("a trajectory always holds its initial state")
    }
}

impl PointMass {
    /// A 2-D point mass with time step `dt_secs > 0`.
    pub fn new(dt_secs: f64) -> Result<Self> {
        Self::with_dim(dt_secs, DIM)
    }

    /// A point mass in `dim >= 1` dimensions with time step `dt_secs > 0`.
    pub fn with_dim(dt_secs: f64, dim: usize) -> Result<Self> {
        if !(dt_secs > 0.0 && dt_secs.is_finite()) {
            return invalid(
                "dt_secs",
                format!("dt = {dt_secs} s must be finite and > 0"),
            );
        }
        if dim == 0 {
            return invalid("dim", "the point mass needs at least one dimension");
        }
        Ok(Self { dt_secs, dim })
    }

    /// The time step in seconds.
    pub fn dt_secs(&self) -> f64 {
        self.dt_secs
    }

    /// The state (and command) dimension.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// `A = I`, `B = dt I`, `c = 0`.
    pub fn dynamics(&self) -> Result<LinearDynamics> {
        Ok(LinearDynamics::new(
            DMatrix::identity(self.dim, self.dim),
            DMatrix::identity(self.dim, self.dim) * self.dt_secs,
            None,
        )?)
    }

    /// One step `x + dt u`.
    pub fn step(&self, x: &DVector<f64>, u: &DVector<f64>) -> Result<DVector<f64>> {
        if x.len() != self.dim || u.len() != self.dim {
            return invalid(
                "state/command",
                format!(
                    "the point mass is {}-D; got a state of {} and a command of {} values",
                    self.dim,
                    x.len(),
                    u.len()
                ),
            );
        }
        if x.iter().chain(u.iter()).any(|v| !v.is_finite()) {
            return invalid("state/command", "a state or command value is not finite");
        }
        Ok(x + u * self.dt_secs)
    }

    /// Runs `steps` steps from `x0`, asking `command(t, x_t)` for each `u_t`.
    pub fn rollout<F>(&self, x0: &DVector<f64>, steps: usize, mut command: F) -> Result<Trajectory>
    where
        F: FnMut(usize, &DVector<f64>) -> Result<DVector<f64>>,
    {
        let mut states = Vec::with_capacity(steps + 1);
        let mut commands = Vec::with_capacity(steps);
        let mut x = x0.clone();
        for t in 0..steps {
            let u = command(t, &x)?;
            let next = self.step(&x, &u)?;
            states.push(std::mem::replace(&mut x, next));
            commands.push(u);
        }
        states.push(x);
        Ok(Trajectory { states, commands })
    }

    /// Runs `steps` steps of a policy's mean command `E[u | x_t, t]` from `x0`.
    pub fn rollout_policy(
        &self,
        policy: &mut dyn Policy,
        x0: &DVector<f64>,
        steps: usize,
    ) -> Result<Trajectory> {
        self.rollout(x0, steps, |t, x| Ok(policy.act(t, x)?.mean().clone()))
    }

    /// The trajectory that visits the given positions: `u_t = (x_{t+1} - x_t) / dt`, so that
    /// the point mass replays it exactly (used by the demonstration generators).
    pub fn trajectory_through(&self, positions: Vec<DVector<f64>>) -> Result<Trajectory> {
        if positions.len() < 2 {
            return invalid("positions", "a trajectory needs at least two positions");
        }
        if let Some(p) = positions.iter().find(|p| p.len() != self.dim) {
            return invalid(
                "positions",
                format!("a {}-D position for a {}-D point mass", p.len(), self.dim),
            );
        }
        let commands = positions
            .windows(2)
            .map(|w| (&w[1] - &w[0]) / self.dt_secs)
            .collect();
        Ok(Trajectory {
            states: positions,
            commands,
        })
    }
}

/// The empirical covariance of the demonstrated commands (`ddof = 1`), e.g. for the control
/// cost `R = Σ_u⁻¹` ("the negative log-likelihood of the distribution of control commands
/// during the demonstrations", paper Sec. V-B).
pub fn command_covariance(demos: &[Trajectory]) -> Result<DMatrix<f64>> {
    let us: Vec<&DVector<f64>> = demos.iter().flat_map(|d| d.commands.iter()).collect();
    if us.len() < 2 {
        return invalid("demos", "need at least two commands for a covariance");
    }
    let n = us.len() as f64;
    let mean = us.iter().fold(DVector::zeros(us[0].len()), |a, u| a + *u) / n;
    let cov = us
        .iter()
        .fold(DMatrix::zeros(mean.len(), mean.len()), |a, u| {
            let e = *u - &mean;
            a + &e * e.transpose()
        })
        / (n - 1.0);
    Ok(cov)
}

/// The dataset of a set of demonstrations: one row `[x_t, u_t]` per command (`2 dim` columns).
pub fn dataset(demos: &[Trajectory]) -> DMatrix<f64> {
    let n: usize = demos.iter().map(Trajectory::len).sum();
    let d = demos.first().map_or(0, |t| t.states[0].len());
    let mut data = DMatrix::zeros(n, 2 * d);
    let mut row = 0;
    for demo in demos {
        for (x, u) in demo.states.iter().zip(&demo.commands) {
            for j in 0..d {
                data[(row, j)] = x[j];
                data[(row, d + j)] = u[j];
            }
            row += 1;
        }
    }
    data
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rollout_integrates_the_commands() {
        let pm = PointMass::new(0.1).unwrap();
        let traj = pm
            .rollout(&DVector::from_vec(vec![1.0, 2.0]), 10, |_, _| {
                Ok(DVector::from_vec(vec![1.0, -1.0]))
            })
            .unwrap();
        assert_eq!(traj.states.len(), 11);
        assert!((traj.last_state() - DVector::from_vec(vec![2.0, 1.0])).norm() < 1e-12);
        let dyn_step = pm
            .dynamics()
            .unwrap()
            .step(&traj.states[0], &traj.commands[0])
            .unwrap();
        assert!((dyn_step - &traj.states[1]).norm() < 1e-15);
    }

    #[test]
    fn replayed_positions_give_the_dataset() {
        let pm = PointMass::new(0.5).unwrap();
        let p = |a: f64, b: f64| DVector::from_vec(vec![a, b]);
        let t = pm
            .trajectory_through(vec![p(0.0, 0.0), p(1.0, 0.0), p(1.0, 2.0)])
            .unwrap();
        let d = dataset(&[t]);
        assert_eq!(d.shape(), (2, 4));
        assert_eq!(
            d.row(1).iter().copied().collect::<Vec<_>>(),
            [1.0, 0.0, 0.0, 4.0]
        );
        assert!(PointMass::new(0.0).is_err());
        assert!(pm.step(&p(0.0, 0.0), &DVector::zeros(3)).is_err());
    }
}
