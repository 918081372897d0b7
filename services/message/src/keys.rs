//! Key expressions. Every key starts with a configurable prefix (default [`DEFAULT_PREFIX`]) so
//! that several systems can share one zenoh network.

/// The default root of every key.
pub const DEFAULT_PREFIX: &str = "lfd";

/// Rendered (or captured) frames of camera `camera`: [`crate::camera::Frame`].
pub fn camera_frame(prefix: &str, camera: &str) -> String {
    format!("{prefix}/camera/{camera}/frame")
}

/// Blob detections of camera `camera`: [`crate::vision::BlobObservation`].
pub fn camera_blobs(prefix: &str, camera: &str) -> String {
    format!("{prefix}/vision/{camera}/blobs")
}

/// Ground-truth pixel positions of tracked objects (simulation only):
/// [`crate::vision::GroundTruthPixels`].
pub fn camera_ground_truth(prefix: &str, camera: &str) -> String {
    format!("{prefix}/sim/{camera}/ground_truth")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_are_stable() {
        assert_eq!(camera_frame("lfd", "cam1"), "lfd/camera/cam1/frame");
        assert_eq!(camera_blobs("lfd", "cam2"), "lfd/vision/cam2/blobs");
        assert_eq!(camera_ground_truth("x", "c"), "x/sim/c/ground_truth");
    }
}
