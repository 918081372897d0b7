//! The learner's outputs: versioned models for the policy server, and the progress of its
//! jobs (calibration, recording demonstrations, training).

use crate::codec::{CodecError, Message, Validate, check_finite, check_key_name, check_len};
use crate::header::Header;
use crate::sim::MAX_TEXT_BYTES;
use serde::{Deserialize, Serialize};

/// Largest model file carried by a [`ModelUpdate`] (bytes).
pub const MAX_MODEL_BYTES: usize = 16 << 20;

/// A new version of a model, on `learner/model/{model}` (`obstacle`, `peg_in_hole`, `wiping`:
/// the task models; `calibration`: the peg-in-hole camera model).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct ModelUpdate {
    /// Common header (wall clock: when the model was written).
    pub header: Header,
    /// The model's name, as in the key.
    pub model: String,
    /// Version, from 1, increasing by one with each model the learner writes under that name.
    /// A policy server takes an update only if it is newer than the model it has.
    pub version: u64,
    /// The model file exactly as written to disk: an lfd file envelope (`lfd-model-task` or
    /// `lfd-model-calibration`, with its own CRC-32), CBOR byte string.
    #[serde(with = "serde_bytes")]
    #[schemars(schema_with = "crate::codec::byte_string_schema")]
    pub file: Vec<u8>,
    /// Provenance for people: what it was fitted on, e.g. `19 demonstrations (tracker)`.
    pub summary: String,
}

/// Which job a [`LearnerProgress`] is about.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum LearnerJob {
    /// Random motion and the camera model (peg-in-hole).
    Calibrate,
    /// Recording demonstrations of the scripted expert.
    Record,
    /// Fitting a task's models.
    Train,
}

/// Progress of a learner job, on `learner/progress`: a few per second while it runs, and one
/// with `finished` true at its end.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct LearnerProgress {
    /// Common header (wall clock).
    pub header: Header,
    /// The job.
    pub job: LearnerJob,
    /// The task (`obstacle`, `peg_in_hole`, `wiping`).
    pub task: String,
    /// The current stage, e.g. `random motion`, `demonstration 3/19`, `imitation bgmm`.
    pub stage: String,
    /// Work done in the job (in `unit`).
    pub done: f64,
    /// Work of the job in total (in `unit`; an upper bound when it may stop early).
    pub total: f64,
    /// The unit of `done` and `total`, e.g. `s`, `demonstrations`, `iterations`.
    pub unit: String,
    /// Free text for people (at most 1024 bytes).
    pub message: String,
    /// The job is over (successfully if `error` is null).
    pub finished: bool,
    /// Why the job failed (null while running or when it succeeded).
    pub error: Option<String>,
}

impl Validate for ModelUpdate {
    fn validate(&self) -> Result<(), CodecError> {
        const T: &str = "ModelUpdate";
        self.header.validate(T)?;
        check_key_name(T, "model", &self.model)?;
        if self.version == 0 {
            return Err(CodecError::Invalid {
                type_name: T,
                reason: "version is 0 (versions start at 1)".into(),
            });
        }
        check_len(T, "file", self.file.len(), MAX_MODEL_BYTES)?;
        check_len(T, "summary", self.summary.len(), MAX_TEXT_BYTES)
    }
}

impl Validate for LearnerProgress {
    fn validate(&self) -> Result<(), CodecError> {
        const T: &str = "LearnerProgress";
        self.header.validate(T)?;
        check_key_name(T, "task", &self.task)?;
        check_len(T, "stage", self.stage.len(), MAX_TEXT_BYTES)?;
        check_len(T, "unit", self.unit.len(), 64)?;
        check_len(T, "message", self.message.len(), MAX_TEXT_BYTES)?;
        check_finite(T, "done", &[self.done, self.total])?;
        if let Some(e) = &self.error {
            check_len(T, "error", e.len(), MAX_TEXT_BYTES)?;
        }
        if self.done < 0.0 || self.total < 0.0 {
            return Err(CodecError::Invalid {
                type_name: T,
                reason: format!("negative progress {} / {}", self.done, self.total),
            });
        }
        Ok(())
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
message!(ModelUpdate, LearnerProgress);
