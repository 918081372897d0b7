//! Frame sources behind one trait: frames pushed by the simulator (lent without a copy),
//! V4L2 cameras, video files and image sequences (through OpenCV's `VideoCapture` and
//! `imread`, converted from BGR to RGB).

use crate::VisionError;
use opencv::core::Mat;
use opencv::imgproc;
use opencv::prelude::*;
use opencv::videoio::{self, VideoCapture};
use std::path::{Path, PathBuf};

/// A borrowed RGB8 frame: row-major, top row first, no padding.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RgbFrame<'a> {
    /// Pixels, `width * height * 3` bytes.
    pub data: &'a [u8],
    /// Width (pixels).
    pub width: u32,
    /// Height (pixels).
    pub height: u32,
    /// Capture time (nanoseconds; the source's clock).
    pub stamp_ns: u64,
    /// Frame counter of the source.
    pub seq: u64,
}

/// Anything that yields frames. `next_frame` lends the frame until the next call, so sources
/// that already hold RGB bytes (the simulator's) hand them over without a copy.
pub trait FrameSource: Send {
    /// A name for messages (device, file, folder, camera).
    fn name(&self) -> &str;
    /// The next frame, or `None` at the end of a finite source.
    fn next_frame(&mut self) -> Result<Option<RgbFrame<'_>>, VisionError>;
}

/// Frames pushed in by their producer (the simulator service pushes each received frame).
#[derive(Debug, Default)]
pub struct PushedFrames {
    name: String,
    pending: std::collections::VecDeque<(Vec<u8>, u32, u32, u64)>,
    current: Vec<u8>,
    current_size: (u32, u32, u64),
    seq: u64,
}

impl PushedFrames {
    /// An empty source.
    pub fn new(name: impl Into<String>) -> Self {
        PushedFrames {
            name: name.into(),
            ..Default::default()
        }
    }

    /// Queues one RGB8 frame (checked); the bytes are moved, not copied.
    pub fn push(
        &mut self,
        rgb: Vec<u8>,
        width: u32,
        height: u32,
        stamp_ns: u64,
    ) -> Result<(), VisionError> {
        crate::error::check_rgb_size(rgb.len(), width, height)?;
        self.pending.push_back((rgb, width, height, stamp_ns));
        Ok(())
    }
}

impl FrameSource for PushedFrames {
    fn name(&self) -> &str {
        &self.name
    }

    fn next_frame(&mut self) -> Result<Option<RgbFrame<'_>>, VisionError> {
        let Some((rgb, w, h, stamp)) = self.pending.pop_front() else {
            return Ok(None);
        };
        self.current = rgb;
        self.current_size = (w, h, stamp);
        let seq = self.seq;
        self.seq += 1;
        Ok(Some(RgbFrame {
            data: &self.current,
            width: w,
            height: h,
            stamp_ns: stamp,
            seq,
        }))
    }
}

/// A `VideoCapture`: a V4L2 camera or a video file.
pub struct CaptureSource {
    name: String,
    capture: VideoCapture,
    bgr: Mat,
    rgb: Mat,
    seq: u64,
    live: bool,
    start: std::time::Instant,
}

impl std::fmt::Debug for CaptureSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CaptureSource")
            .field("name", &self.name)
            .field("seq", &self.seq)
            .finish()
    }
}

impl CaptureSource {
    /// Opens V4L2 camera `/dev/video{index}`, optionally asking for a resolution.
    pub fn camera(index: i32, size: Option<(u32, u32)>) -> Result<Self, VisionError> {
        let name = format!("camera /dev/video{index} (V4L2)");
        let mut capture = VideoCapture::new(index, videoio::CAP_V4L2)?;
        if !capture.is_opened()? {
            let exists = Path::new(&format!("/dev/video{index}")).exists();
            return Err(VisionError::SourceUnavailable {
                source_name: name,
                reason: if exists {
                    "the device exists but did not open: is another program using it, and may \
                     this user read it (group video)?"
                        .into()
                } else {
                    "no such device: check the cable and `ls /dev/video*`".into()
                },
            });
        }
        if let Some((w, h)) = size {
            capture.set(videoio::CAP_PROP_FRAME_WIDTH, w as f64)?;
            capture.set(videoio::CAP_PROP_FRAME_HEIGHT, h as f64)?;
        }
        Ok(Self::wrap(name, capture, true))
    }

    /// Opens a video file.
    pub fn video_file(path: impl AsRef<Path>) -> Result<Self, VisionError> {
        let path = path.as_ref();
        let name = format!("video file {}", path.display());
        if !path.is_file() {
            return Err(VisionError::SourceUnavailable {
                source_name: name,
                reason: "no such file".into(),
            });
        }
        let capture = VideoCapture::from_file(path.as_os_str(), videoio::CAP_ANY)?;
        if !capture.is_opened()? {
            return Err(VisionError::SourceUnavailable {
                source_name: name,
                reason: "OpenCV cannot decode it (unsupported codec or container?)".into(),
            });
        }
        Ok(Self::wrap(name, capture, false))
    }

    fn wrap(name: String, capture: VideoCapture, live: bool) -> Self {
        CaptureSource {
            name,
            capture,
            bgr: Mat::default(),
            rgb: Mat::default(),
            seq: 0,
            live,
            start: std::time::Instant::now(),
        }
    }
}

fn lend_rgb<'a>(
    bgr: &Mat,
    rgb: &'a mut Mat,
    stamp_ns: u64,
    seq: u64,
) -> Result<RgbFrame<'a>, VisionError> {
    if bgr.typ() != opencv::core::CV_8UC3 {
        return Err(VisionError::Config(format!(
            "the source gave an image of OpenCV type {}, expected 8-bit BGR",
            bgr.typ()
        )));
    }
    imgproc::cvt_color_def(bgr, rgb, imgproc::COLOR_BGR2RGB)?;
    let (width, height) = (rgb.cols() as u32, rgb.rows() as u32);
    Ok(RgbFrame {
        data: rgb.data_bytes()?,
        width,
        height,
        stamp_ns,
        seq,
    })
}

impl FrameSource for CaptureSource {
    fn name(&self) -> &str {
        &self.name
    }

    fn next_frame(&mut self) -> Result<Option<RgbFrame<'_>>, VisionError> {
        if !self.capture.read(&mut self.bgr)? || self.bgr.empty() {
            if self.live {
                return Err(VisionError::SourceUnavailable {
                    source_name: self.name.clone(),
                    reason: "the camera stopped delivering frames".into(),
                });
            }
            return Ok(None);
        }
        let stamp_ns = if self.live {
            self.start.elapsed().as_nanos() as u64
        } else {
            (self.capture.get(videoio::CAP_PROP_POS_MSEC)? * 1e6) as u64
        };
        let seq = self.seq;
        self.seq += 1;
        lend_rgb(&self.bgr, &mut self.rgb, stamp_ns, seq).map(Some)
    }
}

/// A folder of images (PNG, JPEG, ...), read in file-name order; `period_ns` spaces their
/// timestamps.
#[derive(Debug)]
pub struct ImageSequence {
    name: String,
    files: Vec<PathBuf>,
    next: usize,
    period_ns: u64,
    bgr: Mat,
    rgb: Mat,
}

impl ImageSequence {
    /// Lists `*.png`, `*.jpg`, `*.jpeg`, `*.bmp` in `dir`.
    pub fn open(dir: impl AsRef<Path>, period_ns: u64) -> Result<Self, VisionError> {
        let dir = dir.as_ref();
        let name = format!("image folder {}", dir.display());
        let entries = std::fs::read_dir(dir).map_err(|e| VisionError::SourceUnavailable {
            source_name: name.clone(),
            reason: e.to_string(),
        })?;
        let mut files: Vec<PathBuf> = entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| {
                p.extension().and_then(|e| e.to_str()).is_some_and(|e| {
                    matches!(
                        e.to_ascii_lowercase().as_str(),
                        "png" | "jpg" | "jpeg" | "bmp"
                    )
                })
            })
            .collect();
        files.sort();
        if files.is_empty() {
            return Err(VisionError::SourceUnavailable {
                source_name: name,
                reason: "no .png, .jpg, .jpeg or .bmp files in it".into(),
            });
        }
        Ok(ImageSequence {
            name,
            files,
            next: 0,
            period_ns,
            bgr: Mat::default(),
            rgb: Mat::default(),
        })
    }

    /// Number of images.
    pub fn len(&self) -> usize {
        self.files.len()
    }

    /// Whether the folder held no image (never true: `open` refuses empty folders).
    pub fn is_empty(&self) -> bool {
        self.files.is_empty()
    }
}

impl FrameSource for ImageSequence {
    fn name(&self) -> &str {
        &self.name
    }

    fn next_frame(&mut self) -> Result<Option<RgbFrame<'_>>, VisionError> {
        let Some(path) = self.files.get(self.next) else {
            return Ok(None);
        };
        self.bgr = opencv::imgcodecs::imread(path.as_os_str(), opencv::imgcodecs::IMREAD_COLOR)?;
        if self.bgr.empty() {
            return Err(VisionError::SourceUnavailable {
                source_name: path.display().to_string(),
                reason: "not a readable image".into(),
            });
        }
        let seq = self.next as u64;
        self.next += 1;
        lend_rgb(&self.bgr, &mut self.rgb, seq * self.period_ns, seq).map(Some)
    }
}
