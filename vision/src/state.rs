//! The peg-in-hole state from two cameras:
//! `x = [p_peg,1 - p_hole,1, p_peg,2 - p_hole,2]` (pixels; the paper's Sec. V-B), with
//! per-camera validity and timestamps.
//!
//! A camera's displacement is *fresh* when both its blobs are valid in its latest frame. When
//! they are not (a blob lost, or partial, as when the peg enters the tube and hides part of the
//! blue top), the last fresh value is *held* for at most `max_hold_ns`; after that the camera is
//! *invalid*. A camera whose newest frame is older than `max_hold_ns` at the state's time is
//! *invalid* too, whatever that frame showed: a camera that stopped sending (unplugged, its
//! driver dead) is not reported fresh forever. The state is valid only when both cameras are
//! fresh or held.

use crate::tracker::Detections;

/// How a camera's displacement was obtained.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CameraStatus {
    /// Measured in the camera's latest frame.
    Fresh,
    /// The latest frame had no valid pair; this is the last fresh value, `age_ns` old.
    Held {
        /// Time since the value was measured.
        age_ns: u64,
    },
    /// No valid value within the hold time (or never).
    Invalid,
}

/// One camera's part of the state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraDisplacement {
    /// `p_peg - p_hole` in this camera (pixels; `[du, dv]`); NaN when invalid.
    pub displacement_px: [f64; 2],
    /// When the value was measured (nanoseconds), 0 if never.
    pub measured_ns: u64,
    /// Fresh, held or invalid.
    pub status: CameraStatus,
}

/// The state vector and how it was obtained.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PixelState {
    /// `[du_1, dv_1, du_2, dv_2]` (pixels); NaN entries for invalid cameras.
    pub x: [f64; 4],
    /// The time the state refers to (nanoseconds).
    pub stamp_ns: u64,
    /// Per camera.
    pub cameras: [CameraDisplacement; 2],
}

impl PixelState {
    /// Both cameras fresh or held.
    pub fn is_valid(&self) -> bool {
        self.cameras
            .iter()
            .all(|c| c.status != CameraStatus::Invalid)
    }
}

#[derive(Debug, Clone, Copy, Default)]
struct CameraMemory {
    last_fresh: Option<([f64; 2], u64)>,
    latest_frame_ns: Option<u64>,
    latest_fresh: bool,
}

/// Builds [`PixelState`]s from the two cameras' detections.
#[derive(Debug, Clone)]
pub struct StateBuilder {
    max_hold_ns: u64,
    cameras: [CameraMemory; 2],
}

impl StateBuilder {
    /// A builder that holds a lost camera's last value for at most `max_hold_ns`.
    pub fn new(max_hold_ns: u64) -> Self {
        StateBuilder {
            max_hold_ns,
            cameras: [CameraMemory::default(); 2],
        }
    }

    /// Records camera `camera` (0 or 1)'s detections in a frame taken at `stamp_ns`. Frames
    /// older than the camera's latest are ignored (returns false).
    pub fn update(&mut self, camera: usize, stamp_ns: u64, detections: &Detections) -> bool {
        let Some(mem) = self.cameras.get_mut(camera) else {
            return false;
        };
        if mem.latest_frame_ns.is_some_and(|t| stamp_ns < t) {
            return false;
        }
        mem.latest_frame_ns = Some(stamp_ns);
        let pair = match (detections.red, detections.blue) {
            (Some(r), Some(b)) if r.is_valid() && b.is_valid() => {
                Some([r.u_px - b.u_px, r.v_px - b.v_px])
            }
            _ => None,
        };
        mem.latest_fresh = pair.is_some();
        if let Some(d) = pair {
            mem.last_fresh = Some((d, stamp_ns));
        }
        true
    }

    /// The state at time `now_ns` (usually the latest frame's time).
    pub fn state(&self, now_ns: u64) -> PixelState {
        let silent = |mem: &CameraMemory| {
            mem.latest_frame_ns
                .is_some_and(|f| now_ns.saturating_sub(f) > self.max_hold_ns)
        };
        let camera = |mem: &CameraMemory| match mem.last_fresh {
            _ if silent(mem) => CameraDisplacement {
                displacement_px: [f64::NAN; 2],
                measured_ns: mem.last_fresh.map_or(0, |(_, t)| t),
                status: CameraStatus::Invalid,
            },
            Some((d, t)) if mem.latest_fresh && Some(t) == mem.latest_frame_ns => {
                CameraDisplacement {
                    displacement_px: d,
                    measured_ns: t,
                    status: CameraStatus::Fresh,
                }
            }
            Some((d, t)) if now_ns.saturating_sub(t) <= self.max_hold_ns => CameraDisplacement {
                displacement_px: d,
                measured_ns: t,
                status: CameraStatus::Held {
                    age_ns: now_ns.saturating_sub(t),
                },
            },
            _ => CameraDisplacement {
                displacement_px: [f64::NAN; 2],
                measured_ns: mem.last_fresh.map_or(0, |(_, t)| t),
                status: CameraStatus::Invalid,
            },
        };
        let cameras = [camera(&self.cameras[0]), camera(&self.cameras[1])];
        let [a, b] = [cameras[0].displacement_px, cameras[1].displacement_px];
        PixelState {
            x: [a[0], a[1], b[0], b[1]],
            stamp_ns: now_ns,
            cameras,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tracker::BlobDetection;

    fn blob(u: f64, v: f64) -> BlobDetection {
        BlobDetection {
            u_px: u,
            v_px: v,
            area_px: 100.0,
            solidity: 1.0,
            touches_border: false,
            touches_other: false,
            confidence: 1.0,
            partial: false,
        }
    }

    fn seen(du: f64) -> Detections {
        Detections {
            red: Some(blob(10.0 + du, 20.0)),
            blue: Some(blob(10.0, 20.0)),
        }
    }

    #[test]
    fn a_camera_that_stops_sending_becomes_invalid_after_the_hold_time() {
        let hold = 100;
        let mut b = StateBuilder::new(hold);
        b.update(0, 0, &seen(1.0));
        b.update(1, 0, &seen(2.0));
        let s = b.state(0);
        assert!(s.is_valid());
        assert_eq!(s.x, [1.0, 0.0, 2.0, 0.0]);
        // Camera 0 goes on, camera 1 falls silent.
        b.update(0, 50, &seen(1.5));
        assert_eq!(b.state(50).cameras[1].status, CameraStatus::Fresh);
        b.update(0, 150, &seen(1.5));
        let s = b.state(150);
        assert_eq!(s.cameras[0].status, CameraStatus::Fresh);
        assert_eq!(
            s.cameras[1].status,
            CameraStatus::Invalid,
            "silent for 150 > 100"
        );
        assert!(!s.is_valid());
        assert!(s.x[2].is_nan());
        // It comes back.
        b.update(1, 160, &seen(3.0));
        let s = b.state(160);
        assert!(s.is_valid());
        assert_eq!(s.x[2], 3.0);
    }
}
