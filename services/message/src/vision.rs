//! Blob detections and ground truth in pixel coordinates.
//!
//! Pixel coordinates: `u` to the right, `v` down, origin at the centre of the top-left pixel.

use crate::codec::{CodecError, Validate};
use serde::{Deserialize, Serialize};

/// One detected blob.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Blob {
    /// Sub-pixel centroid, horizontal (pixels).
    pub u_px: f64,
    /// Sub-pixel centroid, vertical (pixels).
    pub v_px: f64,
    /// Area of the blob's contour (pixels).
    pub area_px: f64,
    /// Confidence in [0, 1] (1: a clean, large, compact blob).
    pub confidence: f64,
    /// Only partly visible (occluded or cut by the image border): reported, but its centroid is
    /// not the object's, so consumers should not use it as a measurement.
    #[serde(default)]
    pub partial: bool,
}

/// What the tracker saw in one frame of one camera. A blob that was not seen is `None`,
/// never a guess.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BlobObservation {
    /// Camera name.
    pub camera: String,
    /// `seq` of the frame this was computed from.
    pub frame_seq: u64,
    /// `stamp_ns` of that frame.
    pub stamp_ns: u64,
    /// The red blob (the peg), if seen.
    pub red: Option<Blob>,
    /// The blue blob (the top of the tube), if seen.
    pub blue: Option<Blob>,
}

/// Projected ground-truth pixels of the tracked objects (simulation only).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GroundTruthPixels {
    /// Camera name.
    pub camera: String,
    /// `seq` of the frame this belongs to.
    pub frame_seq: u64,
    /// Projection of the red object's centre `[u, v]`.
    pub red_px: [f64; 2],
    /// Projection of the blue object's centre `[u, v]`.
    pub blue_px: [f64; 2],
}

fn check_blob(which: &str, blob: &Option<Blob>) -> Result<(), CodecError> {
    if let Some(b) = blob {
        let finite = [b.u_px, b.v_px, b.area_px, b.confidence]
            .iter()
            .all(|x| x.is_finite());
        if !finite || b.area_px < 0.0 || !(0.0..=1.0).contains(&b.confidence) {
            return Err(CodecError::Invalid {
                type_name: "BlobObservation",
                reason: format!("{which} blob has non-finite or out-of-range fields: {b:?}"),
            });
        }
    }
    Ok(())
}

impl Validate for BlobObservation {
    fn validate(&self) -> Result<(), CodecError> {
        check_blob("red", &self.red)?;
        check_blob("blue", &self.blue)
    }
}

impl Validate for GroundTruthPixels {
    fn validate(&self) -> Result<(), CodecError> {
        if self
            .red_px
            .iter()
            .chain(&self.blue_px)
            .all(|x| x.is_finite())
        {
            Ok(())
        } else {
            Err(CodecError::Invalid {
                type_name: "GroundTruthPixels",
                reason: "non-finite pixel coordinate".into(),
            })
        }
    }
}
