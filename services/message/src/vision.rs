//! Blob detections, the two-camera pixel state, and ground truth in pixel coordinates.
//!
//! Pixel coordinates: `u` to the right, `v` down, origin at the centre of the top-left pixel.

use crate::codec::{CodecError, Message, Validate, check_finite, check_key_name};
use crate::header::Header;
use serde::{Deserialize, Serialize};

/// One detected blob.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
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

/// What the tracker saw in one frame of one camera. A blob that was not seen is `None` (CBOR
/// null), never a guess. `header.stamp_ns` is the frame's capture stamp.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct BlobObservation {
    /// Common header (stamp: the frame's).
    pub header: Header,
    /// Camera name.
    pub camera: String,
    /// `header.seq` of the frame this was computed from.
    pub frame_seq: u64,
    /// The red blob (the peg), if seen.
    pub red: Option<Blob>,
    /// The blue blob (the top of the tube), if seen.
    pub blue: Option<Blob>,
}

/// How one camera's part of the pixel state was obtained.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum PixelStatus {
    /// Measured in the camera's latest frame.
    Fresh,
    /// The latest frame had no valid pair of blobs; this is the last fresh value, held.
    Held,
    /// No valid value within the hold time (or never).
    Invalid,
}

/// One camera's part of the pixel state.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct CameraPixels {
    /// `p_peg - p_hole` in this camera, `[du, dv]` (pixels); `None` when invalid.
    pub displacement_px: Option<[f64; 2]>,
    /// Fresh, held or invalid.
    pub status: PixelStatus,
    /// Stamp of the frame the value was measured in (nanoseconds, the frames' clock); 0 if never.
    pub measured_ns: u64,
    /// Stamp of this camera's newest frame that the state includes, measured or not (0: none
    /// yet). A consumer that needs both cameras at stamp `T` waits for a state whose cameras
    /// both have `frame_ns == T`; `measured_ns < frame_ns` then means the value is held.
    pub frame_ns: u64,
}

/// The peg-in-hole state `x = [du_1, dv_1, du_2, dv_2]` (pixels; paper Sec. V-B) from the two
/// cameras, stamped with the newest frame it includes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct PixelState {
    /// Common header (stamp: the newest frame's).
    pub header: Header,
    /// Camera names, in state order.
    pub cameras: [String; 2],
    /// Per camera, in the same order.
    pub pixels: [CameraPixels; 2],
    /// `[du_1, dv_1, du_2, dv_2]` when both cameras are fresh or held, else `None`.
    pub x_px: Option<[f64; 4]>,
}

impl PixelState {
    /// Whether the state is complete: both cameras' newest frames are at its stamp
    /// (`pixels[i].frame_ns == header.stamp_ns`), so that it is the pixel state of the tick
    /// of that stamp (its `x_px` may still be `None`: no valid pair of blobs). The one rule
    /// that the learner, the expert and the policy server wait for.
    pub fn is_complete(&self) -> bool {
        self.pixels
            .iter()
            .all(|c| c.frame_ns == self.header.stamp_ns)
    }

    /// The stamp the state is complete for ([`PixelState::is_complete`]), or 0 when it is not
    /// complete (0 is never a complete frame's stamp to a consumer that keys by it).
    pub fn complete_stamp(&self) -> u64 {
        if self.is_complete() {
            self.header.stamp_ns
        } else {
            0
        }
    }

    /// Whether the state is complete at `stamp`: stamped `stamp` and complete.
    pub fn complete_at(&self, stamp: u64) -> bool {
        self.header.stamp_ns == stamp && self.is_complete()
    }
}

/// Projected ground-truth pixels of the tracked objects (simulation only).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct GroundTruthPixels {
    /// Common header (stamp: the frame's).
    pub header: Header,
    /// Camera name.
    pub camera: String,
    /// `header.seq` of the frame this belongs to.
    pub frame_seq: u64,
    /// Projection of the red object's centre `[u, v]`; `None` when behind the camera.
    pub red_px: Option<[f64; 2]>,
    /// Projection of the blue object's centre `[u, v]`; `None` when behind the camera.
    pub blue_px: Option<[f64; 2]>,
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
        self.header.validate("BlobObservation")?;
        check_key_name("BlobObservation", "camera", &self.camera)?;
        check_blob("red", &self.red)?;
        check_blob("blue", &self.blue)
    }
}

impl Validate for PixelState {
    fn validate(&self) -> Result<(), CodecError> {
        const T: &str = "PixelState";
        self.header.validate(T)?;
        for c in &self.cameras {
            check_key_name(T, "cameras[]", c)?;
        }
        for (i, p) in self.pixels.iter().enumerate() {
            if let Some(d) = &p.displacement_px {
                check_finite(T, &format!("pixels[{i}].displacement_px"), d)?;
            }
            if (p.status == PixelStatus::Invalid) != p.displacement_px.is_none() {
                return Err(CodecError::Invalid {
                    type_name: T,
                    reason: format!(
                        "pixels[{i}]: status {:?} with displacement {:?} (invalid means no value)",
                        p.status, p.displacement_px
                    ),
                });
            }
        }
        let both = self.pixels.iter().all(|p| p.displacement_px.is_some());
        match &self.x_px {
            Some(x) => {
                check_finite(T, "x_px", x)?;
                if !both {
                    return Err(CodecError::Invalid {
                        type_name: T,
                        reason: "x_px is set but a camera is invalid".into(),
                    });
                }
            }
            None if both => {
                return Err(CodecError::Invalid {
                    type_name: T,
                    reason: "both cameras have values but x_px is null".into(),
                });
            }
            None => {}
        }
        Ok(())
    }
}

impl Validate for GroundTruthPixels {
    fn validate(&self) -> Result<(), CodecError> {
        const T: &str = "GroundTruthPixels";
        self.header.validate(T)?;
        check_key_name(T, "camera", &self.camera)?;
        for (name, p) in [("red_px", &self.red_px), ("blue_px", &self.blue_px)] {
            if let Some(p) = p {
                check_finite(T, name, p)?;
            }
        }
        Ok(())
    }
}

impl Message for BlobObservation {
    const NAME: &'static str = "BlobObservation";
    fn header(&self) -> &Header {
        &self.header
    }
}
impl Message for PixelState {
    const NAME: &'static str = "PixelState";
    fn header(&self) -> &Header {
        &self.header
    }
}
impl Message for GroundTruthPixels {
    const NAME: &'static str = "GroundTruthPixels";
    fn header(&self) -> &Header {
        &self.header
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ClockKind;

    fn state(stamp: u64, frames: [u64; 2], valid: bool) -> PixelState {
        let cam = |f: u64| CameraPixels {
            displacement_px: valid.then_some([1.0, 2.0]),
            status: if valid {
                PixelStatus::Fresh
            } else {
                PixelStatus::Invalid
            },
            measured_ns: if valid { f } else { 0 },
            frame_ns: f,
        };
        PixelState {
            header: Header::new("vision", 0, stamp, ClockKind::Sim),
            cameras: ["cam1".into(), "cam2".into()],
            pixels: [cam(frames[0]), cam(frames[1])],
            x_px: valid.then_some([1.0, 2.0, 3.0, 4.0]),
        }
    }

    #[test]
    fn a_pixel_state_is_complete_when_both_frames_are_at_its_stamp() {
        let both = state(80, [80, 80], true);
        assert!(both.is_complete());
        assert_eq!(both.complete_stamp(), 80);
        assert!(both.complete_at(80));
        assert!(!both.complete_at(60));
        // One camera's newest frame is older: not complete, at any stamp.
        for frames in [[80, 60], [60, 80], [60, 60]] {
            let s = state(80, frames, true);
            assert!(!s.is_complete(), "{frames:?}");
            assert_eq!(s.complete_stamp(), 0, "{frames:?}");
            assert!(!s.complete_at(80) && !s.complete_at(60), "{frames:?}");
        }
        // Complete without a valid value: still the tick's pixel state (the consumer counts
        // it as dropped).
        let invalid = state(40, [40, 40], false);
        assert!(invalid.is_complete() && invalid.complete_at(40));
        assert_eq!(invalid.complete_stamp(), 40);
        // Stamp 0 with frames at 0 (no frame yet) keys as 0, which no consumer uses.
        assert_eq!(state(0, [0, 0], false).complete_stamp(), 0);
        assert!(state(0, [0, 0], false).complete_at(0));
    }
}
