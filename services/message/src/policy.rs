//! The policy server's outputs and control: the fused command distribution with each expert's
//! (what plots and debugging need), and the queryable that reports or switches the
//! combination of experts at run time.
//!
//! Gaussians travel as a mean and a full precision matrix (row-major), the form in which
//! experts are fused (`Λ̄ = Σ Λ_i`, `μ̄ = Λ̄⁻¹ Σ Λ_i μ_i`).

use crate::codec::{CodecError, Message, Validate, check_finite, check_key_name, check_len};
use crate::header::Header;
use crate::sim::MAX_TEXT_BYTES;
use serde::{Deserialize, Serialize};

/// Largest command dimension a policy output may carry.
pub const MAX_COMMAND_DIM: usize = 16;
/// Most experts in one output.
pub const MAX_EXPERTS: usize = 8;

/// A Gaussian over the command: mean and full precision (row-major, `n x n`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct CommandGaussian {
    /// Mean, in the command's unit (`n` values).
    pub mean: Vec<f64>,
    /// Precision matrix, row-major (`n * n` values, symmetric), in 1 / unit².
    pub precision: Vec<f64>,
}

/// One expert's distribution in a [`PolicyOutput`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct ExpertOutput {
    /// The expert's short name: `im` (imitation), `cs` (conservative), `oc` (optimal
    /// control), `gmr` (GMM regression).
    pub name: String,
    /// Its command distribution.
    pub gaussian: CommandGaussian,
}

/// What the policy server computed for one robot state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct PolicyOutput {
    /// Common header (stamp and clock: the robot state's).
    pub header: Header,
    /// The robot state's tick (the command sent names the same tick).
    pub tick: u64,
    /// Task name (`obstacle`, `peg_in_hole`, `wiping`).
    pub task: String,
    /// The combination in use, e.g. `im+cs+oc`.
    pub combination: String,
    /// Version of the task model in use (0: none loaded).
    pub model_version: u64,
    /// Peg-in-hole: version of the calibration model in use (0: none or not used).
    pub calibration_version: u64,
    /// The control mode of the command sent (`hold` when the safe command was sent).
    pub mode: crate::robot::ControlMode,
    /// The command sent (the fused mean, clamped to the mode's limit; empty for `hold`).
    pub command: Vec<f64>,
    /// Why the safe command was sent instead of the policy's (null when it was not).
    pub safe_reason: Option<String>,
    /// The fused distribution (null with the safe command).
    pub fused: Option<CommandGaussian>,
    /// Each expert's distribution, in the combination's order (empty with the safe command).
    pub experts: Vec<ExpertOutput>,
    /// Time from receiving the state to publishing the command (nanoseconds, wall clock).
    pub compute_ns: u64,
}

/// What a [`PolicyRequest`] asks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum PolicyAction {
    /// Report the status without changing anything.
    Status,
    /// Switch to `combination` from the next state on.
    SetCombination,
}

/// The payload of a query on `policy/control`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct PolicyRequest {
    /// Common header (wall clock).
    pub header: Header,
    /// What to do.
    pub action: PolicyAction,
    /// SetCombination: the experts joined by `+`, e.g. `im+cs+oc`.
    #[serde(default)]
    pub combination: Option<String>,
}

/// The policy server's answer to a [`PolicyRequest`] (a refused request is a query error
/// whose text says why).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct PolicyReply {
    /// Common header (wall clock).
    pub header: Header,
    /// Task name.
    pub task: String,
    /// The combination in use after the request.
    pub combination: String,
    /// The experts this task can combine (short names).
    pub experts: Vec<String>,
    /// Version of the task model in use (0: none).
    pub model_version: u64,
    /// Version of the calibration model in use (0: none or not used).
    pub calibration_version: u64,
    /// States answered with the policy's command so far.
    pub commands: u64,
    /// States answered with the safe command so far.
    pub safe_commands: u64,
}

fn check_gaussian(t: &'static str, what: &str, g: &CommandGaussian) -> Result<(), CodecError> {
    let n = g.mean.len();
    check_len(t, what, n, MAX_COMMAND_DIM)?;
    if g.precision.len() != n * n {
        return Err(CodecError::Invalid {
            type_name: t,
            reason: format!(
                "{what}: a mean of {n} values needs a precision of {} values, got {}",
                n * n,
                g.precision.len()
            ),
        });
    }
    check_finite(t, what, &g.mean)?;
    check_finite(t, what, &g.precision)
}

impl Validate for PolicyOutput {
    fn validate(&self) -> Result<(), CodecError> {
        const T: &str = "PolicyOutput";
        self.header.validate(T)?;
        check_key_name(T, "task", &self.task)?;
        check_len(T, "combination", self.combination.len(), 64)?;
        if self.command.len() != self.mode.len() {
            return Err(CodecError::Invalid {
                type_name: T,
                reason: format!(
                    "mode {} takes {} values, the command has {}",
                    self.mode.name(),
                    self.mode.len(),
                    self.command.len()
                ),
            });
        }
        check_finite(T, "command", &self.command)?;
        if let Some(r) = &self.safe_reason {
            check_len(T, "safe_reason", r.len(), MAX_TEXT_BYTES)?;
        }
        if let Some(g) = &self.fused {
            check_gaussian(T, "fused", g)?;
        }
        check_len(T, "experts", self.experts.len(), MAX_EXPERTS)?;
        for e in &self.experts {
            check_key_name(T, "experts[].name", &e.name)?;
            check_gaussian(T, "experts[].gaussian", &e.gaussian)?;
        }
        Ok(())
    }
}

impl Validate for PolicyRequest {
    fn validate(&self) -> Result<(), CodecError> {
        const T: &str = "PolicyRequest";
        self.header.validate(T)?;
        match (&self.action, &self.combination) {
            (PolicyAction::SetCombination, None) => Err(CodecError::Invalid {
                type_name: T,
                reason: "action set_combination needs `combination`".into(),
            }),
            (_, Some(c)) => check_len(T, "combination", c.len(), 64),
            _ => Ok(()),
        }
    }
}

impl Validate for PolicyReply {
    fn validate(&self) -> Result<(), CodecError> {
        const T: &str = "PolicyReply";
        self.header.validate(T)?;
        check_key_name(T, "task", &self.task)?;
        check_len(T, "combination", self.combination.len(), 64)?;
        check_len(T, "experts", self.experts.len(), MAX_EXPERTS)
    }
}

macro_rules! message {
    ($($t:ident),*) => {$(
        impl Message for $t {
            const NAME: &'static str = stringify!($t);
            fn header(&self) -> &Header {
                &self.header
            }
        }
    )*};
}
message!(PolicyOutput, PolicyRequest, PolicyReply);
