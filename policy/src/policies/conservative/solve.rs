//! The command of the conservative policy: the LQR (closed form or doubling) or the
//! finite-horizon LQT, optionally re-linearised along the plan, solved with the state cost of
//! [`super::model`] at every call; see the [parent module](super).

use nalgebra::{DMatrix, DVector};

use super::{ConservativePolicy, Scratch};
use crate::error::{PolicyError, Result};
use crate::gaussian::Gaussian;
use crate::numerics::small;
use crate::riccati::{self, LawRef};

/// The feedback law `(K_t, k_t)` of one step of a finite-horizon LQT: `u_t = k_t - K_t x_t`.
type StepLaw = (DMatrix<f64>, DVector<f64>);

impl ConservativePolicy {
    /// The backward pass of the `steps`-step LQT whose state cost at step `t` is
    /// `cost(t) = (Q_t, Q_t x*_t)`: `P_N = Q_N`, `v_N = Q_N x*_N`; `H_t = R + γ B'P_{t+1}B`,
    /// `K_t = γ H_t⁻¹ B'P_{t+1}A`, `k_t = γ H_t⁻¹ B'(v_{t+1} - P_{t+1}c)`,
    /// `P_t = Q_t + γ A'P_{t+1}(A - B K_t)`, `v_t = Q_t x*_t + γ (A - B K_t)'(v_{t+1} -
    /// P_{t+1}c)`. Returns the law `(K_t, k_t)` of every step (`u_t = k_t - K_t x_t`) and
    /// `H_0`, the first command's precision.
    fn backward_pass<'c>(
        &self,
        steps: usize,
        cost: &dyn Fn(usize) -> (&'c DMatrix<f64>, &'c DVector<f64>),
    ) -> Result<(Vec<StepLaw>, DMatrix<f64>)> {
        let (a, b, c) = (self.dynamics.a(), self.dynamics.b(), self.dynamics.c());
        let gamma = self.discount;
        let (q_end, qz_end) = cost(steps);
        let (mut p, mut v) = (q_end.clone(), qz_end.clone());
        let mut gains = Vec::with_capacity(steps);
        let mut first = None;
        for t in (0..steps).rev() {
            let pb = &p * b;
            let h = &self.control_cost + b.tr_mul(&pb) * gamma;
            let h = (&h + h.transpose()) * 0.5;
            let hc = h
                .clone()
                .cholesky()
                .ok_or_else(|| PolicyError::NotPositiveDefinite {
                    context: "R + B'PB of the conservative policy's finite horizon".into(),
                    advice: "R must be positive definite".into(),
                })?;
            let k = hc.solve(&(pb.transpose() * a)) * gamma;
            let w = &v - &p * c;
            let ff = hc.solve(&(b.transpose() * &w)) * gamma;
            if t == 0 {
                first = Some(h);
            } else {
                let acl = a - b * &k;
                let (qt, qzt) = cost(t);
                let p_next = qt + (a.transpose() * &p * &acl) * gamma;
                v = qzt + acl.transpose() * w * gamma;
                p = (&p_next + p_next.transpose()) * 0.5;
            }
            gains.push((k, ff));
        }
        gains.reverse();
        Ok((gains, first.expect("steps >= 1")))
    }

    /// The first command of the `steps`-step LQT with the state cost `(x*, Q)` of `s` at every
    /// step ([`ConservativePolicy::backward_pass`]): `u = k_0 - K_0 x` with precision `H_0`.
    fn finite_horizon(&self, x: &DVector<f64>, steps: usize, s: &Scratch) -> Result<Gaussian> {
        let qz = &s.q * &s.target;
        let (gains, h) = self.backward_pass(steps, &|_| (&s.q, &qz))?;
        let (k, ff) = &gains[0];
        Gaussian::from_precision(ff - k * x, h)
    }

    /// The first command of the `steps`-step LQT whose state cost at step `t` is the
    /// quadratic model around the planned `x_t`, re-built `passes` times along the rollout
    /// (see [`ConservativePolicy::with_relinearisation`]; the backward pass of
    /// [`ConservativePolicy::backward_pass`]), then `x_{t+1} = A x_t + B(k_t - K_t x_t) + c`
    /// from `x_0 = x`.
    fn finite_horizon_along_plan(
        &self,
        x: &DVector<f64>,
        steps: usize,
        passes: usize,
        s: &mut Scratch,
    ) -> Result<Gaussian> {
        let (a, b, c) = (self.dynamics.a(), self.dynamics.b(), self.dynamics.c());
        // Pass 0: the cost at x at every step, built once.
        self.quadratic_model_into(x, s)?;
        let qz = &s.q * &s.target;
        let mut law = self.backward_pass(steps, &|_| (&s.q, &qz))?;
        let mut plan = vec![x.clone(); steps + 1];
        for _ in 0..passes {
            // The rollout from x with the last pass's law, then the cost around each planned
            // state (the backward pass reads the cost of steps 1 to N only).
            for (t, (k, ff)) in law.0.iter().enumerate() {
                let u = ff - k * &plan[t];
                plan[t + 1] = a * &plan[t] + b * u + c;
            }
            let mut costs = Vec::with_capacity(steps);
            for xt in &plan[1..] {
                self.quadratic_model_into(xt, s)?;
                let qz = &s.q * &s.target;
                costs.push((s.q.clone(), qz));
            }
            law = self.backward_pass(steps, &|t| (&costs[t - 1].0, &costs[t - 1].1))?;
        }
        let (gains, h) = law;
        let (k, ff) = &gains[0];
        Gaussian::from_precision(ff - k * x, h)
    }

    /// [`Policy::act`] with the buffers `s`.
    pub(super) fn act_with(&self, x: &DVector<f64>, s: &mut Scratch) -> Result<Gaussian> {
        if let Some(steps) = self.horizon {
            if self.relinearisations > 0 {
                return self.finite_horizon_along_plan(x, steps, self.relinearisations, s);
            }
            self.quadratic_model_into(x, s)?;
            return self.finite_horizon(x, steps, s);
        }
        riccati::check_stabilisable(
            self.uncontrollable,
            self.discount,
            "the conservative policy",
        )?;
        self.quadratic_model_into(x, s)?;
        let (a, b, c) = (self.dynamics.a(), self.dynamics.b(), self.dynamics.c());
        let gamma = self.discount;
        if let (Some(form), Some(law)) = (&self.integrator, s.law.as_mut()) {
            form.solve_into(&s.q, &self.control_cost, gamma, law);
            if self.no_offset {
                // With A = I and c = 0 every state is an equilibrium: k = K x*.
                small::mul_vec_to(law.gain(), s.target.as_slice(), &mut s.k_target);
            } else {
                let p = law.value_matrix();
                let law_ref = LawRef {
                    gamma,
                    p: &p,
                    gain: law.gain(),
                    precision: law.precision(),
                };
                let k = riccati::stationary_feedforward(a, b, c, &s.q, &s.target, law_ref)?;
                s.k_target.copy_from_slice(k.as_slice());
            }
            small::mul_vec_to(law.gain(), x.as_slice(), &mut s.k_x);
            let mean = DVector::from_iterator(
                s.k_x.len(),
                s.k_target.iter().zip(&s.k_x).map(|(k, kx)| k - kx),
            );
            return Gaussian::from_precision(mean, law.precision().clone());
        }
        // The doubling ([`crate::riccati`]).
        let p = riccati::solve_dare(a, &self.g, &s.q, gamma)?;
        let (gain, h) = riccati::discounted_law(a, b, &self.control_cost, &p, gamma)?;
        let law = LawRef {
            gamma,
            p: &p,
            gain: &gain,
            precision: &h,
        };
        let k = riccati::stationary_feedforward(a, b, c, &s.q, &s.target, law)?;
        Gaussian::from_precision(k - gain * x, h)
    }
}
