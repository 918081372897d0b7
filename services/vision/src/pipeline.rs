//! The per-frame work of the service, without zenoh: order checks, tracking, and the mapping
//! of the `vision` crate's results to the wire types. The maths (thresholds, centroids, the
//! hold of lost values) stays in `vision`; this module only routes and converts.

use lfd_msg::camera::{Frame, PixelEncoding};
use lfd_msg::vision::{Blob, BlobObservation, CameraPixels, PixelState, PixelStatus};
use lfd_msg::{ClockKind, Header};
use std::time::{Duration, Instant};
use vision::state::CameraDisplacement;
use vision::{BlobDetection, CameraStatus, Detections, StateBuilder, Tracker, TrackerConfig};

/// Why a frame was not processed (it is counted as rejected with this text).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum FrameRejected {
    /// Older than the camera's latest frame.
    OutOfOrder {
        /// The frame's stamp.
        stamp_ns: u64,
        /// The camera's latest stamp.
        latest_ns: u64,
    },
    /// On another clock than the frames before it (sim and wall time cannot be mixed).
    Clock {
        /// The frame's clock.
        found: ClockKind,
        /// The clock of the first frame.
        expected: ClockKind,
    },
    /// The frame's `camera` field does not name the camera of its key.
    WrongCamera {
        /// The camera named in the frame.
        found: String,
        /// The camera of the key.
        expected: String,
    },
}

impl std::fmt::Display for FrameRejected {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            FrameRejected::OutOfOrder {
                stamp_ns,
                latest_ns,
            } => write!(
                f,
                "out of order: frame stamped {stamp_ns} ns is older than this camera's latest \
                 ({latest_ns} ns)"
            ),
            FrameRejected::Clock { found, expected } => write!(
                f,
                "frame on the {found:?} clock, the frames before it were on the {expected:?} \
                 clock"
            ),
            FrameRejected::WrongCamera { found, expected } => write!(
                f,
                "frame names camera `{found}` but came on the key of camera `{expected}`"
            ),
        }
    }
}

/// The outcome of one frame.
#[derive(Debug)]
pub enum Outcome {
    /// Refused before tracking.
    Rejected(FrameRejected),
    /// The tracker failed on it (counted and logged; the service goes on).
    TrackerError(vision::VisionError),
    /// Tracked.
    Tracked(Box<Tracked>),
}

/// What one tracked frame gives.
#[derive(Debug)]
pub struct Tracked {
    /// The blob message (header `seq` 0: the publisher numbers it).
    pub blobs: BlobObservation,
    /// The pixel state after this frame, when the service has two cameras (header `seq` 0).
    pub state: Option<PixelState>,
    /// Time spent in the tracker.
    pub tracking: Duration,
}

/// The state of the service between frames: one tracker, and the two-camera state.
#[derive(Debug)]
pub struct Pipeline {
    source: String,
    cameras: Vec<String>,
    tracker: Tracker,
    state: Option<StateBuilder>,
    latest_ns: Vec<Option<u64>>,
    clock: Option<ClockKind>,
    max_hold_ns: u64,
}

impl Pipeline {
    /// A pipeline for `cameras` (1 or 2, in state order) publishing as `source`; the pixel
    /// state is built only for two cameras, holding a lost value for `max_hold_ns`.
    pub fn new(
        source: impl Into<String>,
        cameras: Vec<String>,
        config: TrackerConfig,
        max_hold_ns: u64,
    ) -> Result<Self, vision::VisionError> {
        let n = cameras.len();
        Ok(Pipeline {
            source: source.into(),
            tracker: Tracker::new(config)?,
            state: (n == 2).then(|| StateBuilder::new(max_hold_ns)),
            latest_ns: vec![None; n],
            cameras,
            clock: None,
            max_hold_ns,
        })
    }

    /// Whether camera number `camera` has had a frame tracked (since the start or the last
    /// [`Self::restart`]).
    pub fn has_seen(&self, camera: usize) -> bool {
        self.latest_ns.get(camera).is_some_and(|l| l.is_some())
    }

    /// Forgets the frames seen so far (their stamps, clock and held values): a camera's
    /// source restarted (e.g. a restarted simulator, whose clock starts again from 0), so
    /// what was kept about the old stream no longer applies.
    pub fn restart(&mut self) {
        self.latest_ns.iter_mut().for_each(|l| *l = None);
        self.clock = None;
        if self.state.is_some() {
            self.state = Some(StateBuilder::new(self.max_hold_ns));
        }
    }

    /// The cameras, in state order.
    pub fn cameras(&self) -> &[String] {
        &self.cameras
    }

    /// Whether a pixel state is published (two cameras).
    pub fn has_state(&self) -> bool {
        self.state.is_some()
    }

    /// Processes `frame` of camera number `camera`: checks its order, clock and camera name,
    /// tracks it, updates the state.
    pub fn process(&mut self, camera: usize, frame: &Frame) -> Outcome {
        let expected = &self.cameras[camera];
        if frame.camera != *expected {
            return Outcome::Rejected(FrameRejected::WrongCamera {
                found: frame.camera.clone(),
                expected: expected.clone(),
            });
        }
        let (stamp_ns, clock) = (frame.header.stamp_ns, frame.header.clock);
        if let Some(expected) = self.clock
            && expected != clock
        {
            return Outcome::Rejected(FrameRejected::Clock {
                found: clock,
                expected,
            });
        }
        if let Some(latest_ns) = self.latest_ns[camera]
            && stamp_ns < latest_ns
        {
            return Outcome::Rejected(FrameRejected::OutOfOrder {
                stamp_ns,
                latest_ns,
            });
        }
        debug_assert_eq!(frame.encoding, PixelEncoding::Rgb8);
        let started = Instant::now();
        let detections = match self
            .tracker
            .track_rgb(&frame.data, frame.width, frame.height)
        {
            Ok(d) => d,
            Err(e) => return Outcome::TrackerError(e),
        };
        let tracking = started.elapsed();
        self.clock = Some(clock);
        self.latest_ns[camera] = Some(stamp_ns);
        let header = Header::new(self.source.clone(), 0, stamp_ns, clock);
        let blobs = blob_observation(header, expected, frame.header.seq, &detections);
        let state = self.state.as_mut().map(|builder| {
            builder.update(camera, stamp_ns, &detections);
            // Stamped with the newest frame it includes (the other camera's may be newer
            // when frames of two stamps interleave).
            let now = self
                .latest_ns
                .iter()
                .flatten()
                .copied()
                .max()
                .unwrap_or(stamp_ns);
            let header = Header::new(self.source.clone(), 0, now, clock);
            let cameras = [self.cameras[0].clone(), self.cameras[1].clone()];
            let frame_ns = [
                self.latest_ns[0].unwrap_or(0),
                self.latest_ns.get(1).copied().flatten().unwrap_or(0),
            ];
            pixel_state(header, cameras, &builder.state(now), frame_ns)
        });
        Outcome::Tracked(Box::new(Tracked {
            blobs,
            state,
            tracking,
        }))
    }
}

fn blob(d: &BlobDetection) -> Blob {
    Blob {
        u_px: d.u_px,
        v_px: d.v_px,
        area_px: d.area_px,
        confidence: d.confidence.clamp(0.0, 1.0),
        partial: d.partial,
    }
}

/// The wire message of one frame's detections.
pub fn blob_observation(
    header: Header,
    camera: &str,
    frame_seq: u64,
    d: &Detections,
) -> BlobObservation {
    BlobObservation {
        header,
        camera: camera.to_owned(),
        frame_seq,
        red: d.red.as_ref().map(blob),
        blue: d.blue.as_ref().map(blob),
    }
}

fn camera_pixels(c: &CameraDisplacement, frame_ns: u64) -> CameraPixels {
    let status = match c.status {
        CameraStatus::Fresh => PixelStatus::Fresh,
        CameraStatus::Held { .. } => PixelStatus::Held,
        CameraStatus::Invalid => PixelStatus::Invalid,
    };
    CameraPixels {
        displacement_px: (status != PixelStatus::Invalid).then_some(c.displacement_px),
        status,
        measured_ns: c.measured_ns,
        frame_ns,
    }
}

/// The wire message of the `vision` crate's state: an invalid camera has no displacement,
/// and `x_px` is set only when both cameras have one.
pub fn pixel_state(
    header: Header,
    cameras: [String; 2],
    s: &vision::PixelState,
    frame_ns: [u64; 2],
) -> PixelState {
    let pixels = [
        camera_pixels(&s.cameras[0], frame_ns[0]),
        camera_pixels(&s.cameras[1], frame_ns[1]),
    ];
    let x_px = match (pixels[0].displacement_px, pixels[1].displacement_px) {
        (Some(a), Some(b)) => Some([a[0], a[1], b[0], b[1]]),
        _ => None,
    };
    PixelState {
        header,
        cameras,
        pixels,
        x_px,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use lfd_msg::Validate;

    fn frame(
        camera: &str,
        stamp_ns: u64,
        red: Option<(u32, u32)>,
        blue: Option<(u32, u32)>,
    ) -> Frame {
        let (w, h) = (64u32, 48u32);
        let mut data = vec![150u8; (w * h * 3) as usize];
        for (centre, rgb) in [(red, [220, 20, 20]), (blue, [20, 30, 220])] {
            let Some((cu, cv)) = centre else { continue };
            for v in 0..h {
                for u in 0..w {
                    let (du, dv) = (u as i64 - cu as i64, v as i64 - cv as i64);
                    if du * du + dv * dv <= 25 {
                        let i = ((v * w + u) * 3) as usize;
                        data[i..i + 3].copy_from_slice(&rgb);
                    }
                }
            }
        }
        Frame::rgb8(
            Header::new("test", 0, stamp_ns, ClockKind::Sim),
            camera,
            w,
            h,
            data,
        )
        .unwrap()
    }

    fn tracked(o: Outcome) -> Tracked {
        match o {
            Outcome::Tracked(t) => *t,
            other => panic!("not tracked: {other:?}"),
        }
    }

    fn pipeline() -> Pipeline {
        Pipeline::new(
            "vision",
            vec!["cam1".into(), "cam2".into()],
            TrackerConfig::default(),
            300_000_000,
        )
        .unwrap()
    }

    #[test]
    fn two_frames_of_a_stamp_give_both_cameras_fresh_at_that_stamp() {
        let mut p = pipeline();
        let s1 = tracked(p.process(0, &frame("cam1", 10, Some((20, 20)), Some((40, 30)))))
            .state
            .unwrap();
        assert_eq!(s1.pixels[0].status, PixelStatus::Fresh);
        assert_eq!(s1.pixels[1].status, PixelStatus::Invalid);
        assert_eq!(s1.x_px, None);
        s1.validate().unwrap();
        let t = tracked(p.process(1, &frame("cam2", 10, Some((30, 10)), Some((10, 20)))));
        let (blobs, s2) = (t.blobs, t.state.unwrap());
        blobs.validate().unwrap();
        s2.validate().unwrap();
        assert_eq!(s2.header.stamp_ns, 10);
        assert!(
            s2.pixels
                .iter()
                .all(|c| c.status == PixelStatus::Fresh && c.measured_ns == 10)
        );
        let x = s2.x_px.unwrap();
        let want = [-20.0, -10.0, 20.0, -10.0];
        for (a, b) in x.iter().zip(want) {
            assert!((a - b).abs() < 0.01, "{x:?}");
        }
    }

    #[test]
    fn older_frames_other_clocks_and_other_cameras_are_refused() {
        let mut p = pipeline();
        assert!(matches!(
            p.process(0, &frame("cam1", 10, None, None)),
            Outcome::Tracked(_)
        ));
        assert!(matches!(
            p.process(0, &frame("cam1", 9, None, None)),
            Outcome::Rejected(FrameRejected::OutOfOrder { .. })
        ));
        assert!(matches!(
            p.process(1, &frame("cam1", 11, None, None)),
            Outcome::Rejected(FrameRejected::WrongCamera { .. })
        ));
        let mut wall = frame("cam2", 11, None, None);
        wall.header.clock = ClockKind::Wall;
        assert!(matches!(
            p.process(1, &wall),
            Outcome::Rejected(FrameRejected::Clock { .. })
        ));
        // The same stamp again is not older: accepted.
        assert!(matches!(
            p.process(0, &frame("cam1", 10, None, None)),
            Outcome::Tracked(_)
        ));
    }

    #[test]
    fn interleaved_stamps_are_stamped_with_the_newest_frame_included() {
        let mut p = pipeline();
        let seen = (Some((20, 20)), Some((40, 30)));
        tracked(p.process(0, &frame("cam1", 10, seen.0, seen.1)));
        tracked(p.process(1, &frame("cam2", 10, seen.0, seen.1)));
        // cam1's frame of 20 arrives before cam2's.
        let s = tracked(p.process(0, &frame("cam1", 20, seen.0, seen.1)))
            .state
            .unwrap();
        assert_eq!(s.header.stamp_ns, 20);
        assert_eq!([s.pixels[0].measured_ns, s.pixels[1].measured_ns], [20, 10]);
        let s = tracked(p.process(1, &frame("cam2", 20, seen.0, seen.1)))
            .state
            .unwrap();
        assert_eq!(s.header.stamp_ns, 20);
        assert_eq!([s.pixels[0].measured_ns, s.pixels[1].measured_ns], [20, 20]);
    }

    #[test]
    fn one_camera_publishes_no_state() {
        let mut p =
            Pipeline::new("vision", vec!["cam1".into()], TrackerConfig::default(), 0).unwrap();
        assert!(!p.has_state());
        let t = tracked(p.process(0, &frame("cam1", 1, Some((20, 20)), None)));
        assert!(t.state.is_none());
    }
}
