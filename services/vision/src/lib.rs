//! # lfd-vision: the vision service
//!
//! It tracks the red peg and the blue top of the tube in each camera's frames (the `vision`
//! crate's [`vision::Tracker`]) and publishes what it saw and the two-camera pixel state
//! `x = [du_1, dv_1, du_2, dv_2]` (Pignat & Calinon 2019, Sec. V-B). It is a thin wrapper: the
//! tracking and the hold of lost values are the `vision` crate's; this crate routes frames and
//! converts types.
//!
//! ## Inputs
//!
//! - By default it subscribes to `PREFIX/camera/{camera}/frame` ([`lfd_msg::camera::Frame`])
//!   for each camera of `--cameras` (default `cam1,cam2`; the order is the state order).
//! - `--source CAMERA=SPEC` (repeatable) reads that camera in-process instead:
//!   `v4l2:/dev/videoN` (or `v4l2:N`), `video:PATH` or `images:DIR` (video files and image
//!   folders are paced by `--source-fps`; `--source-loop` restarts them at their end). Such
//!   frames are stamped with the wall clock ([`lfd_msg::ClockKind::Wall`]) when read and are
//!   also published on the camera's frame topic, as a camera driver would, so that recorders
//!   and tools see them. A missing device, file or folder is an error naming it, at start.
//!   Without `--cameras`, the cameras are the `--source` cameras in the order given; with it,
//!   the cameras without a `--source` are subscribed to.
//!
//! ## Outputs
//!
//! - `PREFIX/vision/{camera}/blobs` ([`lfd_msg::vision::BlobObservation`]), one per frame:
//!   header stamp and clock are the frame's, `frame_seq` is the frame header's `seq`; a blob
//!   not seen is `null`.
//! - `PREFIX/vision/pixel_state` ([`lfd_msg::vision::PixelState`]), one per frame, **only when
//!   the process has two cameras**: the pixel state needs both. Running one process per camera
//!   (`--cameras cam1` and `--cameras cam2`) publishes each camera's blobs and no pixel state.
//!   A camera is `fresh` when both blobs are valid in its latest frame, `held` (the last fresh
//!   value, for at most `--max-hold-ms` of the frames' clock) when they are not, `invalid`
//!   (no displacement) after that, before its first valid frame, or when the camera has sent
//!   no frame for longer than the hold time; `x_px` is set only when both cameras have a
//!   displacement.
//! - The skeleton's `PREFIX/health/{name}` (counters `frames_tracked`,
//!   `frames_tracked.CAMERA`, `frames_out_of_order`, `tracker_errors`, the gauge
//!   `tracking_ms_mean`) and the liveliness token `PREFIX/alive/{name}` (name `vision` unless
//!   `--name`).
//!
//! ## Ordering rule (lockstep)
//!
//! **The pixel state stamped T includes every camera's frame stamped <= T that arrived before
//! it.** A pixel state is published after each frame, stamped with the newest frame it
//! includes (usually the frame just processed). So when the simulator in lockstep publishes
//! both cameras' frames of a tick (stamp T) before the robot state, the pixel state published
//! after the *second* of them has both cameras at T; the one published after the first has the
//! first camera at T and the other at its previous frame. A controller waiting for "the pixel
//! state stamped T" should therefore take the last one stamped T before it acts, or check that
//! every camera's `measured_ns` is T (a camera held at T shows an older `measured_ns`).
//!
//! Frames are rejected, counted on the health topic with the reason, and the service goes on:
//! frames older than the camera's latest (out of order; a frame with the same stamp is
//! accepted), frames on another clock than the first frame's, frames whose `camera` field is not
//! the camera of their key, and (by the typed subscriber) undecodable bytes and frames of the
//! wrong size or encoding. A tracker error on a frame is counted (`tracker_errors`) and logged.
//!
//! Frames are processed one at a time, in arrival order within a camera; when frames of both
//! cameras are waiting, the first camera's (state order) goes first. In real time the frame
//! topic keeps only the newest frames of each camera (QoS `latest`, a queue of 2), so a slow
//! tracker skips frames rather than falling behind.
//!
//! ## Examples
//!
//! ```text
//! # Both simulated cameras, from the simulator on this host:
//! lfd-vision --connect tcp/127.0.0.1:7447
//! # Two USB cameras read in-process, frames also published:
//! lfd-vision --source cam1=v4l2:/dev/video0 --source cam2=v4l2:/dev/video2
//! # Replay two image folders at 10 frames per second, forever:
//! lfd-vision --source cam1=images:run1/cam1 --source cam2=images:run1/cam2 \
//!     --source-fps 10 --source-loop
//! # One process per camera (blobs only, no pixel state):
//! lfd-vision --cameras cam1 --name vision-cam1
//! # Custom colour thresholds and a shorter hold:
//! lfd-vision --tracker-config tracker.toml --max-hold-ms 100
//! ```
//!
//! SIGINT and SIGTERM stop it cleanly (exit code 0): the last health message is published and
//! the liveliness token withdrawn. When every camera is an in-process finite source and all
//! of them have ended, it stops too (exit 0); a failing source (a camera that stops
//! delivering) stops it with an error (exit 1).

pub mod input;
pub mod pipeline;

use anyhow::{Context, Result, anyhow, bail};
use input::{SourceArg, SourceEvent};
use lfd_msg::camera::Frame;
use lfd_msg::health::ServiceState;
use lfd_msg::topics;
use lfd_msg::{ClockKind, Header};
use lfd_service::{Publisher, Service, ServiceArgs, Subscriber, tracing};
use pipeline::{FrameRejected, Outcome, Pipeline};
use std::path::PathBuf;
use tokio::sync::mpsc;

/// The command line of `lfd-vision`.
#[derive(Debug, clap::Parser)]
#[command(
    name = "lfd-vision",
    version,
    about = "Tracks the red and blue blobs in two cameras and publishes the pixel state"
)]
pub struct Cli {
    /// The common service flags.
    #[command(flatten)]
    pub service: ServiceArgs,
    /// Cameras, comma-separated, in state order (1 or 2; the pixel state needs 2). Default:
    /// the `--source` cameras, else `cam1,cam2`.
    #[arg(long, value_delimiter = ',', value_name = "CAM[,CAM]")]
    pub cameras: Option<Vec<String>>,
    /// Read a camera in-process instead of subscribing to its frames: `CAMERA=v4l2:/dev/videoN`,
    /// `CAMERA=v4l2:N`, `CAMERA=video:PATH` or `CAMERA=images:DIR` (repeatable).
    #[arg(long = "source", value_name = "CAMERA=SPEC")]
    pub sources: Vec<SourceArg>,
    /// Frame rate of video files and image folders given with `--source` (frames per second).
    #[arg(long, default_value_t = 30.0)]
    pub source_fps: f64,
    /// Restart video files and image folders at their end.
    #[arg(long)]
    pub source_loop: bool,
    /// Tracker configuration (TOML, see `vision::TrackerConfig`); default: the built-in one.
    #[arg(long, value_name = "FILE.toml")]
    pub tracker_config: Option<PathBuf>,
    /// How long a lost camera's last value is held (milliseconds of the frames' clock).
    #[arg(long, default_value_t = 300)]
    pub max_hold_ms: u64,
}

/// Where one camera's frames come from.
#[derive(Debug)]
enum CameraInput {
    Subscribed,
    Source(input::SourceSpec),
}

fn camera_inputs(cli: &Cli) -> Result<(Vec<String>, Vec<CameraInput>)> {
    let cameras = match &cli.cameras {
        Some(c) => c.clone(),
        None if !cli.sources.is_empty() => cli.sources.iter().map(|s| s.camera.clone()).collect(),
        None => vec!["cam1".into(), "cam2".into()],
    };
    if cameras.is_empty() || cameras.len() > 2 {
        bail!(
            "--cameras: give 1 or 2 cameras (the pixel state needs 2), got {}",
            cameras.len()
        );
    }
    for (i, c) in cameras.iter().enumerate() {
        lfd_msg::check_name("camera", c).map_err(|e| anyhow!("--cameras: {e}"))?;
        if cameras[..i].contains(c) {
            bail!("--cameras: camera `{c}` is given twice");
        }
    }
    let mut inputs: Vec<CameraInput> = cameras.iter().map(|_| CameraInput::Subscribed).collect();
    for s in &cli.sources {
        let Some(i) = cameras.iter().position(|c| *c == s.camera) else {
            bail!(
                "--source {}: camera `{}` is not in --cameras {}",
                s.camera,
                s.camera,
                cameras.join(",")
            );
        };
        if matches!(inputs[i], CameraInput::Source(_)) {
            bail!("--source: camera `{}` has two sources", s.camera);
        }
        inputs[i] = CameraInput::Source(s.spec.clone());
    }
    Ok((cameras, inputs))
}

/// Everything the main loop reacts to.
#[derive(Debug)]
enum Input {
    /// A frame received on the frame topic.
    Wire {
        camera: usize,
        frame: Frame,
        /// The first frame of its source (or of a restarted source).
        first: bool,
    },
    /// An event of an in-process source.
    Source(SourceEvent),
}

/// Runs the service until SIGINT/SIGTERM (or the end of its finite sources).
pub async fn run(cli: Cli) -> Result<()> {
    let (cameras, inputs) = camera_inputs(&cli)?;
    let config = match &cli.tracker_config {
        Some(path) => vision::TrackerConfig::from_toml_file(path)
            .with_context(|| format!("--tracker-config {}", path.display()))?,
        None => vision::TrackerConfig::default(),
    };
    // Tracking runs inline on the runtime's threads: keep OpenCV from starting its own pool.
    opencv::core::set_num_threads(1).context("cv::setNumThreads(1)")?;
    let period = input::period(cli.source_fps)?;
    // Open the sources before joining the network, so a missing device fails at once.
    let mut opened = Vec::new();
    for (i, input) in inputs.iter().enumerate() {
        if let CameraInput::Source(spec) = input {
            let source = spec
                .open(period.as_nanos() as u64)
                .with_context(|| format!("--source {}", cameras[i]))?;
            opened.push((i, spec.clone(), source));
        }
    }

    let service = Service::start("vision", &cli.service).await?;
    let result = serve(&service, &cli, cameras, &inputs, config, opened, period).await;
    if let Err(e) = &result {
        tracing::error!(error = %format!("{e:#}"), "stopping on an error");
    }
    service.stop().await?;
    result
}

async fn serve(
    service: &Service,
    cli: &Cli,
    cameras: Vec<String>,
    inputs: &[CameraInput],
    config: vision::TrackerConfig,
    opened: Vec<(
        usize,
        input::SourceSpec,
        Box<dyn vision::source::FrameSource>,
    )>,
    period: std::time::Duration,
) -> Result<()> {
    let health = service.health().clone();
    let mut pipeline = Pipeline::new(
        service.name(),
        cameras.clone(),
        config,
        cli.max_hold_ms.saturating_mul(1_000_000),
    )?;
    let mut blob_pubs = Vec::new();
    for c in &cameras {
        blob_pubs.push(service.publisher(topics::VISION_BLOBS, &[c]).await?);
    }
    let state_pub = match pipeline.has_state() {
        true => Some(service.publisher(topics::VISION_PIXEL_STATE, &[]).await?),
        false => None,
    };
    let mut frame_pubs: Vec<Option<Publisher<Frame>>> = cameras.iter().map(|_| None).collect();
    let mut frame_keys = Vec::new();
    for c in &cameras {
        frame_keys.push(service.key(topics::CAMERA_FRAME, &[c])?);
        health.set(&format!("frames_tracked.{c}"), 0.0);
    }
    for (name, value) in [
        ("frames_tracked", 0.0),
        ("frames_out_of_order", 0.0),
        ("tracker_errors", 0.0),
        ("tracking_ms_mean", 0.0),
    ] {
        health.set(name, value);
    }

    // One subscriber per subscribed camera, polled in camera order (`biased`): zenoh hands
    // the samples of one link over in order, so when both cameras' frames of a tick are
    // waiting, the first camera's is processed first.
    let mut subs: Vec<Option<Subscriber<Frame>>> = Vec::new();
    for (i, input) in inputs.iter().enumerate() {
        subs.push(match input {
            CameraInput::Subscribed => Some(
                service
                    .subscriber(topics::CAMERA_FRAME, Some(&[&cameras[i]]))
                    .await?,
            ),
            CameraInput::Source(_) => None,
        });
    }
    let (source_tx, mut source_rx) = mpsc::channel::<SourceEvent>(4);
    let mut live_sources = opened.len();
    for (i, spec, source) in opened {
        frame_pubs[i] = Some(
            service
                .publisher(topics::CAMERA_FRAME, &[&cameras[i]])
                .await?,
        );
        input::spawn(i, spec, source, period, cli.source_loop, source_tx.clone())?;
    }
    drop(source_tx);
    let subscribed = inputs.iter().any(|i| matches!(i, CameraInput::Subscribed));

    service.set_state(ServiceState::Running);
    tracing::info!(
        cameras = %cameras.join(","),
        pixel_state = pipeline.has_state(),
        "tracking"
    );
    let mut tracked: u64 = 0;
    let mut tracking_ms_sum = 0.0;
    loop {
        let input = tokio::select! {
            biased;
            _ = service.shutdown_requested() => break Ok(()),
            f = next_wire_frame(subs.first()) => match f {
                Some((frame, first)) => Input::Wire { camera: 0, frame, first },
                None => break Ok(()),
            },
            f = next_wire_frame(subs.get(1)) => match f {
                Some((frame, first)) => Input::Wire { camera: 1, frame, first },
                None => break Ok(()),
            },
            Some(event) = source_rx.recv() => Input::Source(event),
        };
        let (camera, frame) = match input {
            Input::Wire {
                camera,
                frame,
                first,
            } => {
                if first && pipeline.has_seen(camera) {
                    tracing::info!(camera = %cameras[camera], source = %frame.header.source,
                        "the camera's source restarted: the pipeline starts over");
                    pipeline.restart();
                }
                (camera, frame)
            }
            Input::Source(SourceEvent::Frame {
                camera,
                width,
                height,
                data,
                stamp_ns,
            }) => {
                let Some(publisher) = &frame_pubs[camera] else {
                    continue;
                };
                let header = publisher.next_header(stamp_ns, ClockKind::Wall);
                let frame = Frame::rgb8(header, cameras[camera].clone(), width, height, data)
                    .context("a source frame")?;
                publisher.put(&frame).await?;
                (camera, frame)
            }
            Input::Source(SourceEvent::Ended { camera }) => {
                tracing::info!(camera = %cameras[camera], "source ended");
                live_sources -= 1;
                if live_sources == 0 && !subscribed {
                    tracing::info!("every source ended");
                    break Ok(());
                }
                continue;
            }
            Input::Source(SourceEvent::Failed { camera, error }) => {
                break Err(anyhow!(
                    "source of camera `{}` failed: {error}",
                    cameras[camera]
                ));
            }
        };
        match pipeline.process(camera, &frame) {
            Outcome::Rejected(why) => {
                if matches!(why, FrameRejected::OutOfOrder { .. }) {
                    health.add("frames_out_of_order", 1.0);
                }
                health.reject(&frame_keys[camera], &why.to_string());
            }
            Outcome::TrackerError(e) => {
                health.add("tracker_errors", 1.0);
                tracing::error!(camera = %cameras[camera], seq = frame.header.seq, error = %e,
                    "tracker error");
            }
            Outcome::Tracked(t) => {
                let pipeline::Tracked {
                    mut blobs,
                    state,
                    tracking,
                } = *t;
                tracked += 1;
                tracking_ms_sum += tracking.as_secs_f64() * 1e3;
                health.add("frames_tracked", 1.0);
                health.add(&format!("frames_tracked.{}", cameras[camera]), 1.0);
                health.set("tracking_ms_mean", tracking_ms_sum / tracked as f64);
                let p = &blob_pubs[camera];
                blobs.header = renumber(p, &blobs.header);
                p.put(&blobs).await?;
                if let (Some(mut s), Some(p)) = (state, &state_pub) {
                    s.header = renumber(p, &s.header);
                    p.put(&s).await?;
                }
            }
        }
    }
}

/// The next valid frame of a subscribed camera, and whether it is the first of its source (or
/// of a restarted source); never resolves for a camera read in-process.
/// `None` when the session closed. Cancel-safe (a frame is taken only when it resolves).
async fn next_wire_frame(sub: Option<&Option<Subscriber<Frame>>>) -> Option<(Frame, bool)> {
    match sub {
        Some(Some(s)) => s.recv().await.map(|r| (r.msg, r.first_from_source)),
        _ => std::future::pending().await,
    }
}

fn renumber<T: lfd_msg::Message>(p: &Publisher<T>, h: &Header) -> Header {
    p.next_header(h.stamp_ns, h.clock)
}
