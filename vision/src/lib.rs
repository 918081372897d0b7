//! # vision: red/blue blob tracking with OpenCV
//!
//! Finds the red peg and the blue top of the tube in RGB frames: HSV thresholds (with red's hue
//! wrap-around), a morphological opening, external contours, and the largest blob's sub-pixel
//! centroid (image moments of the opened mask inside the blob's contour), its area and a
//! confidence. A colour that is not seen is reported as `None`, never guessed.
//!
//! Pixel convention: `u` right, `v` down, `(0, 0)` at the centre of the top-left pixel.
//! No middleware here: services wrap the tracker.

pub mod tracker;

pub use tracker::{BlobDetection, ColorRange, Detections, Tracker, TrackerConfig, VisionError};

/// The OpenCV version this crate was built against, e.g. `4.6.0`.
pub fn opencv_version() -> String {
    opencv::core::get_version_string().unwrap_or_else(|e| format!("unknown ({e})"))
}
