//! The crate's error type. Every fallible operation returns [`PolicyError`]; messages say what
//! was wrong and, where there is one, what to do about it.

use thiserror::Error;

/// Errors of the `policy` crate.
#[derive(Debug, Error)]
pub enum PolicyError {
    /// A hyperparameter or an argument is out of its valid range.
    #[error("invalid parameter `{name}`: {reason}")]
    InvalidParameter {
        /// The parameter's name, as the user spells it.
        name: &'static str,
        /// What is wrong and what to do.
        reason: String,
    },
    /// Vectors or matrices whose sizes do not fit together.
    #[error("dimension mismatch in {context}: expected {expected}, got {got}")]
    DimensionMismatch {
        /// Where the mismatch was found.
        context: String,
        /// The size that was expected.
        expected: usize,
        /// The size that was given.
        got: usize,
    },
    /// A value that is NaN or infinite where a finite number is needed.
    #[error("non-finite value in {context}")]
    NonFinite {
        /// Where the value was found (for data: row and column).
        context: String,
    },
    /// A matrix that should be symmetric positive definite is not.
    #[error("matrix is not positive definite in {context}; {advice}")]
    NotPositiveDefinite {
        /// Which matrix.
        context: String,
        /// What to do (e.g. increase the covariance prior or the regularisation).
        advice: String,
    },
    /// Not enough data for the requested model.
    #[error("not enough data: {0}")]
    NotEnoughData(String),
}

/// Short alias used throughout the crate.
pub type Result<T, E = PolicyError> = std::result::Result<T, E>;
