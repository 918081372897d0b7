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
    /// A command or request with an invalid value; nothing of it was applied (a rejected arm
    /// command switches the arm to hold).
    #[error("rejected {command}: {reason}")]
    InvalidCommand {
        /// The command's kind.
        command: &'static str,
        /// What is wrong with it.
        reason: String,
    },
    /// A step duration that is not a positive multiple of the physics timestep.
    #[error(
        "cannot step by {dt_secs} s: give a finite duration that is a positive multiple of the \
         timestep {timestep_secs} s and at most {max_secs} s"
    )]
    InvalidStep {
        /// Requested duration (seconds).
        dt_secs: f64,
        /// The model's timestep (seconds).
        timestep_secs: f64,
        /// Longest step accepted (seconds).
        max_secs: f64,
    },
    /// The scene has no Panda (e.g. the smoke scene).
    #[error("scene `{0}` has no arm; use one of obstacle, peg_in_hole, wiping")]
    NoArm(&'static str),
    /// The model does not have the arm's joints first, as `PandaSim` requires.
    #[error(
        "the arm's joint {joint} is not at qpos/dof address {expected}: define the arm first in <worldbody>"
    )]
    ArmLayout {
        /// Joint name.
        joint: String,
        /// Expected address.
        expected: usize,
    },
    /// The physics produced non-finite state; the simulation was reset to its home posture.
    #[error(
        "the simulation diverged at t = {time_secs} s (non-finite state); it was reset to the home posture"
    )]
    Diverged {
        /// Simulation time when it was detected (seconds).
        time_secs: f64,
    },
    /// The posture sampler found no valid posture.
    #[error(
        "no valid {task} posture in {attempts} attempts (last rejection: {last_reason}); widen          the sampling region or relax its constraints"
    )]
    NoPosture {
        /// Which sampler.
        task: &'static str,
        /// Attempts made.
        attempts: usize,
        /// Why the last candidate was rejected.
        last_reason: String,
    },
    /// An expert could not plan an episode from the given start.
    #[error(
        "the {task} expert cannot plan from this start: {reason}; start from another posture \
         (e.g. episodes::start_posture) or seed, in the expert's scene"
    )]
    NoPlan {
        /// Which expert.
        task: &'static str,
        /// Why.
        reason: String,
    },
    /// A scripted demonstration did not succeed.
    #[error("the {task} demonstrator failed on demonstration {index}: {reason}; try another seed")]
    DemoFailed {
        /// Which demonstrator.
        task: &'static str,
        /// Index of the demonstration.
        index: usize,
        /// What went wrong.
        reason: String,
    },
    /// A dataset file could not be parsed.
    #[error("cannot parse the dataset: {0}; give JSON written by Dataset::to_json")]
    Dataset(String),
}
