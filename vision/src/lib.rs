//! # vision: two-camera red/blue blob tracking with OpenCV
//!
//! In the peg-in-hole task the robot sees only pixels: the state is the displacement of the red
//! peg from the blue top of the tube in each of two cameras (Pignat & Calinon 2019, Sec. V-B).
//!
//! - [`tracker`]: HSV thresholds (red's hue wraps around 180), a morphological opening,
//!   external contours, and the largest blob's sub-pixel centroid, area, solidity and
//!   confidence; a blob that is not seen is `None`, a partly hidden one is flagged `partial`.
//!   Where the peg and the tube's top overlap in the image, the default occlusion model
//!   ([`Occlusion::PegInTube`]) counts the peg's pixels inside the top's hull as the top and
//!   measures the peg's visible part, so the state keeps changing down into the hole
//!   ([`Occlusion::Flag`]: every overlap is partial). Colour ranges, minimum areas and the
//!   occlusion model are configurable in TOML.
//! - [`source`]: frames from the simulator (lent without a copy), V4L2 cameras, video files and
//!   image sequences, behind one [`source::FrameSource`] trait.
//! - [`state`]: the state vector `x = [p_peg,1 - p_hole,1, p_peg,2 - p_hole,2]` with timestamps,
//!   per-camera validity and a bounded hold of lost values.
//! - [`overlay`]: PNG overlays of masks, blobs and centroids, for a person to look at.
//!
//! Pixel convention: `u` right, `v` down, `(0, 0)` at the centre of the top-left pixel.
//! No middleware here: services wrap the tracker.

pub mod error;
pub mod overlay;
pub mod source;
pub mod state;
pub mod tracker;

pub use error::VisionError;
pub use state::{CameraStatus, PixelState, StateBuilder};
pub use tracker::{
    BlobDetection, Color, ColorRange, Detections, Occlusion, Tracker, TrackerConfig,
};

/// The OpenCV version this crate was built against, e.g. `4.6.0`.
pub fn opencv_version() -> String {
    opencv::core::get_version_string().unwrap_or_else(|e| format!("unknown ({e})"))
}
