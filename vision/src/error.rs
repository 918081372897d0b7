//! Errors of the vision crate.

/// Everything that can go wrong in `vision`.
#[derive(Debug, thiserror::Error)]
pub enum VisionError {
    /// The frame's buffer does not match its declared size.
    #[error("frame buffer has {got} bytes, {width}x{height} RGB needs {expected}")]
    FrameSize {
        /// Declared width.
        width: u32,
        /// Declared height.
        height: u32,
        /// Needed bytes.
        expected: usize,
        /// Given bytes.
        got: usize,
    },
    /// A configuration value is out of range or the TOML is malformed.
    #[error("invalid tracker configuration: {0}")]
    Config(String),
    /// A camera, video file or image folder could not be opened.
    #[error("cannot open {source_name}: {reason}")]
    SourceUnavailable {
        /// The device, file or folder.
        source_name: String,
        /// Why, and what to check.
        reason: String,
    },
    /// Reading a file failed.
    #[error("I/O error on {path}: {cause}")]
    Io {
        /// The file.
        path: String,
        /// The underlying error (shown in the message, so not also chained as a source).
        cause: std::io::Error,
    },
    /// OpenCV reported an error.
    #[error("OpenCV: {0}")]
    OpenCv(#[from] opencv::Error),
}

/// Checks that an RGB8 buffer holds exactly `width * height` pixels (and is not empty).
pub(crate) fn check_rgb_size(len: usize, width: u32, height: u32) -> Result<(), VisionError> {
    let expected = width as usize * height as usize * 3;
    if len != expected || width == 0 || height == 0 {
        return Err(VisionError::FrameSize {
            width,
            height,
            expected,
            got: len,
        });
    }
    Ok(())
}
