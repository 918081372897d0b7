//! The policy's output as plottable numbers: for each expert and for the fused product, the
//! mean, the standard deviation of each command dimension, the log-determinant and the trace
//! of the covariance, and each expert's share of the fused command.
//!
//! The policy server sends each expert's Gaussian as a mean and a precision `Λ_i`; the product
//! of experts is `Λ̄ = Σ_i Λ_i`, `μ̄ = Λ̄⁻¹ Σ_i Λ_i μ_i` (paper Sec. IV). Here
//!
//! - `std[d] = sqrt((Λ⁻¹)_dd)`, `logdet_cov = -log det Λ`, `trace_cov = tr Λ⁻¹`: where the
//!   imitation is sure (the demonstrations' states) its `logdet_cov` is low; away from them its
//!   Student-t predictive widens and `logdet_cov` rises;
//! - `share = tr(Λ̄⁻¹ Λ_i) / n`: the fused mean is `Σ_i W_i μ_i` with `W_i = Λ̄⁻¹ Λ_i` and
//!   `Σ_i W_i = I`, so the shares of the experts add up to 1; the expert with the larger share
//!   is the one steering (the imitation near the data, the conservative policy away from it).
//!
//! A precision that is not positive definite (an expert with no opinion in some direction)
//! has no covariance: its `std`, `logdet_cov` and `trace_cov` are `null`, its share is still
//! defined (it is the precision that weighs).

use lfd_msg::policy::{CommandGaussian, PolicyOutput};
use nalgebra::DMatrix;
use serde::Serialize;
use std::collections::BTreeMap;

/// One Gaussian over the command, summarised.
#[derive(Debug, Clone, PartialEq, Serialize, schemars::JsonSchema)]
pub struct GaussianView {
    /// Mean, per command dimension.
    pub mean: Vec<f64>,
    /// Standard deviation per dimension (`sqrt` of the covariance's diagonal); `null` when the
    /// precision is not positive definite.
    pub std: Option<Vec<f64>>,
    /// `log det Σ = -log det Λ` (nats); `null` when the precision is not positive definite.
    pub logdet_cov: Option<f64>,
    /// `tr Σ`; `null` when the precision is not positive definite.
    pub trace_cov: Option<f64>,
    /// Share of the fused command, `tr(Λ̄⁻¹ Λ_i) / n` (the shares of the experts add up to 1;
    /// 1 for the fused Gaussian itself); `null` without a fused Gaussian.
    pub share: Option<f64>,
}

/// What the `/policy` channel carries for one policy output (`lfd.view.PolicyView`).
#[derive(Debug, Clone, PartialEq, Serialize, schemars::JsonSchema)]
pub struct PolicyView {
    /// The robot state's tick.
    pub tick: u64,
    /// The robot state's stamp (nanoseconds).
    pub stamp_ns: u64,
    /// Task name.
    pub task: String,
    /// The combination in use, e.g. `im+cs+oc`.
    pub combination: String,
    /// The control mode of the command sent (`hold` for the safe command).
    pub mode: String,
    /// Why the safe command was sent, if it was.
    pub safe_reason: Option<String>,
    /// The command sent.
    pub command: Vec<f64>,
    /// The fused product of experts (null with the safe command).
    pub fused: Option<GaussianView>,
    /// Each expert by its short name (`im`, `cs`, `oc`, `gmr`).
    pub experts: BTreeMap<String, GaussianView>,
    /// The policy server's time from state to command (milliseconds).
    pub compute_ms: f64,
}

/// The precision of `g` as an `n x n` matrix (`None` if its sizes disagree).
fn precision(g: &CommandGaussian) -> Option<DMatrix<f64>> {
    let n = g.mean.len();
    (g.precision.len() == n * n).then(|| DMatrix::from_row_slice(n, n, &g.precision))
}

fn summarise(g: &CommandGaussian, fused_cov: Option<&DMatrix<f64>>) -> GaussianView {
    let n = g.mean.len();
    let lambda = precision(g);
    let chol = lambda.clone().and_then(|l| l.cholesky());
    let (std, logdet_cov, trace_cov) = match &chol {
        Some(c) => {
            let cov = c.inverse();
            let logdet: f64 = c.l().diagonal().iter().map(|d| 2.0 * d.ln()).sum();
            let std: Vec<f64> = cov.diagonal().iter().map(|v| v.max(0.0).sqrt()).collect();
            (Some(std), Some(-logdet), Some(cov.trace()))
        }
        None => (None, None, None),
    };
    let share = match (fused_cov, &lambda) {
        (Some(cov), Some(l)) if n > 0 && cov.nrows() == n => Some((cov * l).trace() / n as f64),
        _ => None,
    };
    GaussianView {
        mean: g.mean.clone(),
        std,
        logdet_cov,
        trace_cov,
        share,
    }
}

/// Finite or `None` (JSON has no infinities).
fn finite(v: Option<f64>) -> Option<f64> {
    v.filter(|x| x.is_finite())
}

impl PolicyView {
    /// Summarises a policy output.
    pub fn of(out: &PolicyOutput) -> PolicyView {
        let fused_cov = out
            .fused
            .as_ref()
            .and_then(precision)
            .and_then(|l| l.cholesky())
            .map(|c| c.inverse());
        let clean = |mut g: GaussianView| {
            g.logdet_cov = finite(g.logdet_cov);
            g.trace_cov = finite(g.trace_cov);
            g.share = finite(g.share);
            if let Some(s) = &g.std
                && s.iter().any(|v| !v.is_finite())
            {
                g.std = None;
            }
            g
        };
        PolicyView {
            tick: out.tick,
            stamp_ns: out.header.stamp_ns,
            task: out.task.clone(),
            combination: out.combination.clone(),
            mode: serde_json::to_value(out.mode)
                .ok()
                .and_then(|v| v.as_str().map(str::to_owned))
                .unwrap_or_default(),
            safe_reason: out.safe_reason.clone(),
            command: out.command.clone(),
            fused: out
                .fused
                .as_ref()
                .map(|g| clean(summarise(g, fused_cov.as_ref()))),
            experts: out
                .experts
                .iter()
                .map(|e| {
                    (
                        e.name.clone(),
                        clean(summarise(&e.gaussian, fused_cov.as_ref())),
                    )
                })
                .collect(),
            compute_ms: out.compute_ns as f64 * 1e-6,
        }
    }
}
