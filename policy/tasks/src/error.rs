//! The crate's error type.

use thiserror::Error;

/// Errors of the task recipes; each says what was wrong.
#[derive(Debug, Error)]
pub enum TaskError {
    /// A name (task, expert, combination) that does not parse.
    #[error("{0}")]
    Parse(String),
    /// Data that does not fit the task (dimensions, too few samples, non-finite values).
    #[error("{0}")]
    Data(String),
    /// A model that lacks what the request needs (e.g. no calibration for peg-in-hole).
    #[error("{0}")]
    Model(String),
    /// The maths failed.
    #[error(transparent)]
    Policy(#[from] policy::PolicyError),
    /// Reading or writing a file failed.
    #[error(transparent)]
    File(#[from] lfd_data::DataError),
}

/// `Result` with [`TaskError`].
pub type Result<T, E = TaskError> = std::result::Result<T, E>;
