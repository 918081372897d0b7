//! In-process frame sources (`--source CAMERA=SPEC`): V4L2 cameras, video files and image
//! folders through the `vision` crate's [`FrameSource`]s, each read on its own thread.

use anyhow::{Context, Result, anyhow, bail};
use std::path::PathBuf;
use std::str::FromStr;
use std::time::{Duration, Instant};
use tokio::sync::mpsc;
use vision::source::{CaptureSource, FrameSource, ImageSequence};

/// Where a camera's frames come from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SourceSpec {
    /// `v4l2:/dev/videoN` or `v4l2:N`.
    V4l2(i32),
    /// `video:PATH`.
    Video(PathBuf),
    /// `images:DIR`.
    Images(PathBuf),
}

impl SourceSpec {
    /// Whether the source is paced by itself (a camera) rather than by `--source-fps`.
    pub fn is_live(&self) -> bool {
        matches!(self, SourceSpec::V4l2(_))
    }

    /// Opens the source; a missing device, file or folder is an error naming it.
    pub fn open(&self, period_ns: u64) -> Result<Box<dyn FrameSource>> {
        Ok(match self {
            SourceSpec::V4l2(index) => Box::new(CaptureSource::camera(*index, None)?),
            SourceSpec::Video(path) => Box::new(CaptureSource::video_file(path)?),
            SourceSpec::Images(dir) => Box::new(ImageSequence::open(dir, period_ns)?),
        })
    }
}

impl FromStr for SourceSpec {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let (kind, rest) = s
            .split_once(':')
            .ok_or_else(|| format!("`{s}`: expected v4l2:/dev/videoN, video:PATH or images:DIR"))?;
        if rest.is_empty() {
            return Err(format!("`{s}`: nothing after `{kind}:`"));
        }
        match kind {
            "v4l2" => {
                let index = rest.strip_prefix("/dev/video").unwrap_or(rest);
                index.parse::<i32>().map(SourceSpec::V4l2).map_err(|_| {
                    format!("`{s}`: a V4L2 camera is /dev/videoN or N, with N a number")
                })
            }
            "video" => Ok(SourceSpec::Video(rest.into())),
            "images" => Ok(SourceSpec::Images(rest.into())),
            other => Err(format!(
                "`{s}`: unknown source kind `{other}` (v4l2, video or images)"
            )),
        }
    }
}

/// `CAMERA=SPEC`, the value of `--source`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SourceArg {
    /// The camera name.
    pub camera: String,
    /// Its source.
    pub spec: SourceSpec,
}

impl FromStr for SourceArg {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let (camera, spec) = s
            .split_once('=')
            .ok_or_else(|| format!("`{s}`: expected CAMERA=SPEC, e.g. cam1=v4l2:/dev/video0"))?;
        lfd_msg::check_name("camera", camera)?;
        Ok(SourceArg {
            camera: camera.to_owned(),
            spec: spec.parse()?,
        })
    }
}

/// What a source thread sends to the service.
#[derive(Debug)]
pub enum SourceEvent {
    /// One RGB8 frame, stamped with the wall clock when it was read.
    Frame {
        /// Camera number (state order).
        camera: usize,
        /// Width.
        width: u32,
        /// Height.
        height: u32,
        /// Pixels.
        data: Vec<u8>,
        /// Wall-clock stamp (nanoseconds since the Unix epoch).
        stamp_ns: u64,
    },
    /// A finite source reached its end.
    Ended {
        /// Camera number.
        camera: usize,
    },
    /// The source failed (a camera stopped delivering frames, an unreadable file).
    Failed {
        /// Camera number.
        camera: usize,
        /// What happened, naming the source.
        error: String,
    },
}

/// Reads `source` on a new thread, sending its frames to `tx`: a live source at its own rate,
/// the others every `period` (restarting at the end when `restart` is set). The thread ends
/// at the end of the source, on an error, or when the receiver is gone.
pub fn spawn(
    camera: usize,
    spec: SourceSpec,
    mut source: Box<dyn FrameSource>,
    period: Duration,
    restart: bool,
    tx: mpsc::Sender<SourceEvent>,
) -> Result<std::thread::JoinHandle<()>> {
    let pace = !spec.is_live();
    std::thread::Builder::new()
        .name(format!("source-{camera}"))
        .spawn(move || {
            let mut next = Instant::now();
            loop {
                let event = match source.next_frame() {
                    Ok(Some(f)) => SourceEvent::Frame {
                        camera,
                        width: f.width,
                        height: f.height,
                        data: f.data.to_vec(),
                        stamp_ns: lfd_msg::wall_clock_ns(),
                    },
                    Ok(None) if restart => match spec.open(period.as_nanos() as u64) {
                        Ok(s) => {
                            source = s;
                            continue;
                        }
                        Err(e) => SourceEvent::Failed {
                            camera,
                            error: format!("{e:#}"),
                        },
                    },
                    Ok(None) => SourceEvent::Ended { camera },
                    Err(e) => SourceEvent::Failed {
                        camera,
                        error: format!("{}: {e}", source.name()),
                    },
                };
                let last = !matches!(event, SourceEvent::Frame { .. });
                if tx.blocking_send(event).is_err() || last {
                    return;
                }
                if pace {
                    next += period;
                    let now = Instant::now();
                    match next.checked_duration_since(now) {
                        Some(wait) => std::thread::sleep(wait),
                        None => next = now,
                    }
                }
            }
        })
        .context("starting a source thread")
}

/// Checks the `--source-fps` value and returns the period.
pub fn period(fps: f64) -> Result<Duration> {
    if !(fps.is_finite() && fps > 0.0 && fps <= 10_000.0) {
        bail!("--source-fps must be in (0, 10000], got {fps}");
    }
    Duration::try_from_secs_f64(1.0 / fps).map_err(|e| anyhow!("--source-fps {fps}: {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn specs_parse_and_bad_ones_say_why() {
        let a: SourceArg = "cam1=v4l2:/dev/video2".parse().unwrap();
        assert_eq!(a.camera, "cam1");
        assert_eq!(a.spec, SourceSpec::V4l2(2));
        assert_eq!("v4l2:0".parse::<SourceSpec>().unwrap(), SourceSpec::V4l2(0));
        assert_eq!(
            "images:/tmp/x".parse::<SourceSpec>().unwrap(),
            SourceSpec::Images("/tmp/x".into())
        );
        assert_eq!(
            "video:a.mp4".parse::<SourceSpec>().unwrap(),
            SourceSpec::Video("a.mp4".into())
        );
        for bad in [
            "cam1",
            "cam1=",
            "cam1=v4l2:/dev/videoX",
            "cam1=http:x",
            "a/b=v4l2:0",
        ] {
            assert!(bad.parse::<SourceArg>().is_err(), "{bad}");
        }
    }

    #[test]
    fn missing_sources_are_errors_naming_them() {
        let e = SourceSpec::Images("/nonexistent/folder".into())
            .open(1)
            .err()
            .unwrap();
        assert!(format!("{e:#}").contains("/nonexistent/folder"), "{e:#}");
        let e = SourceSpec::Video("/nonexistent/v.mp4".into())
            .open(1)
            .err()
            .unwrap();
        assert!(format!("{e:#}").contains("/nonexistent/v.mp4"), "{e:#}");
    }
}
