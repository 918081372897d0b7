//! Errors of the simulator crate.

/// Everything that can go wrong in `robot_sim`.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// MuJoCo rejected a model.
    #[error("cannot load the MJCF model {name}: {reason}")]
    Model {
        /// Scene or file name.
        name: String,
        /// MuJoCo's message.
        reason: String,
    },
    /// A named object (camera, body, site, ...) is not in the model.
    #[error("the model has no {kind} named `{name}` (it has: {available})")]
    UnknownName {
        /// Object kind.
        kind: &'static str,
        /// The name asked for.
        name: String,
        /// The names the model has.
        available: String,
    },
    /// The offscreen renderer could not be created or used.
    #[error(
        "offscreen rendering failed: {0}. Headless rendering needs the Mesa EGL runtime \
             (apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri, or run deploy/setup.sh)"
    )]
    Render(String),
    /// The requested image is larger than the model's offscreen buffer.
    #[error(
        "render size {width}x{height} exceeds the model's offscreen buffer \
             {max_width}x{max_height}; raise <visual><global offwidth/offheight> in the MJCF"
    )]
    RenderSize {
        /// Requested width.
        width: u32,
        /// Requested height.
        height: u32,
        /// Model's offwidth.
        max_width: u32,
        /// Model's offheight.
        max_height: u32,
    },
    /// The render thread stopped (it panicked or was shut down).
    #[error("the render thread is not running")]
    RenderThreadGone,
    /// A state vector of the wrong size.
    #[error("{what} has {got} values, the model needs {expected}")]
    StateSize {
        /// Which vector.
        what: &'static str,
        /// Expected length.
        expected: usize,
        /// Given length.
        got: usize,
    },
}
