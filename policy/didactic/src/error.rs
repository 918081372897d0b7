//! The crate's error type: every fallible call returns [`DidacticError`], whose message says
//! what went wrong and what to do.

use std::path::PathBuf;

use policy::PolicyError;
use thiserror::Error;

/// Errors of the didactic system, the figure computations and the plotting.
#[derive(Debug, Error)]
pub enum DidacticError {
    /// An error of the `policy` crate (fitting, conditioning, control).
    #[error(transparent)]
    Policy(#[from] PolicyError),
    /// A configuration value out of its valid range.
    #[error("invalid parameter `{name}`: {reason}")]
    InvalidParameter {
        /// The parameter's name.
        name: &'static str,
        /// What is wrong and what to do.
        reason: String,
    },
    /// The font file for the figure text is missing or unreadable.
    #[error(
        "cannot read the font {path}: {cause}; install the Debian package fonts-dejavu-core \
         (deploy/setup.sh installs it) or pass another TrueType font"
    )]
    FontMissing {
        /// The font file.
        path: PathBuf,
        /// The underlying error.
        cause: std::io::Error,
    },
    /// The font file exists but is not a font the renderer can parse.
    #[error(
        "{path} is not a TrueType/OpenType font the renderer can parse; reinstall the Debian \
         package fonts-dejavu-core"
    )]
    BadFont {
        /// The font file.
        path: PathBuf,
    },
    /// Drawing or encoding a figure failed.
    #[error("drawing {path}: {reason}")]
    Plot {
        /// The PNG being drawn.
        path: PathBuf,
        /// The plotting backend's message.
        reason: String,
    },
    /// Creating the output directory failed.
    #[error("cannot create the output directory {path}: {cause}")]
    Io {
        /// The directory.
        path: PathBuf,
        /// The underlying error.
        cause: std::io::Error,
    },
}

/// Short alias used throughout the crate.
pub type Result<T, E = DidacticError> = std::result::Result<T, E>;

/// An [`DidacticError::InvalidParameter`].
pub(crate) fn invalid<T>(name: &'static str, reason: impl Into<String>) -> Result<T> {
    Err(DidacticError::InvalidParameter {
        name,
        reason: reason.into(),
    })
}
