//! `lfd demo`: the smoke demo through the services.
//!
//! This process opens a zenoh peer session on loopback and starts the simulator service
//! (`lfd-sim smoke`) connected to it. The simulator renders its two cameras and publishes
//! frames and ground-truth pixels; this process tracks the red and blue blobs in every frame,
//! publishes the detections, and prints what came back on the detections channel next to the
//! ground truth.

use anyhow::{Context, Result, bail};
use lfd_bus::BusArgs;
use lfd_msg::camera::Frame;
use lfd_msg::keys;
use lfd_msg::vision::{Blob, BlobObservation, GroundTruthPixels};
use std::collections::HashMap;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use vision::{Tracker, TrackerConfig};
use zenoh::Wait;

/// Arguments of `lfd demo`.
#[derive(Debug, clap::Args)]
pub struct DemoArgs {
    /// Frames per camera.
    #[arg(long, default_value_t = 10)]
    frames: u64,
    /// Frames per second.
    #[arg(long, default_value_t = 10.0)]
    rate_hz: f64,
    /// The simulator binary (default: `lfd-sim` next to this executable).
    #[arg(long)]
    sim_bin: Option<PathBuf>,
    #[command(flatten)]
    bus: BusArgs,
}

const CAMERAS: [&str; 2] = ["cam1", "cam2"];

/// Kills the child process if the demo stops early.
struct ChildGuard(Child);

impl Drop for ChildGuard {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

fn sim_binary(explicit: Option<PathBuf>) -> Result<PathBuf> {
    if let Some(p) = explicit {
        return Ok(p);
    }
    let exe = std::env::current_exe().context("locating this executable")?;
    let candidate = exe.with_file_name("lfd-sim");
    if candidate.exists() {
        Ok(candidate)
    } else {
        bail!(
            "the simulator binary {} does not exist: build it with `cargo build --release --workspace --bins`, or pass --sim-bin",
            candidate.display()
        )
    }
}

/// The centroid's distance to the truth, for whole blobs only (a partial blob's centroid is
/// not the object's, and the tracker says so).
fn err_px(blob: &Option<Blob>, truth: [f64; 2]) -> Option<f64> {
    blob.filter(|b| !b.partial)
        .map(|b| ((b.u_px - truth[0]).powi(2) + (b.v_px - truth[1]).powi(2)).sqrt())
}

fn describe(blob: &Option<Blob>, truth: Option<[f64; 2]>) -> String {
    match (blob, truth) {
        (Some(b), Some(t)) if b.partial => format!(
            "({:6.1},{:6.1}) truth ({:6.1},{:6.1}) partial (occluded or cut), not a measurement",
            b.u_px, b.v_px, t[0], t[1],
        ),
        (Some(b), Some(t)) => format!(
            "({:6.1},{:6.1}) truth ({:6.1},{:6.1}) err {:4.2} px",
            b.u_px,
            b.v_px,
            t[0],
            t[1],
            err_px(blob, t).unwrap_or(f64::NAN)
        ),
        (Some(b), None) => format!("({:6.1},{:6.1})", b.u_px, b.v_px),
        (None, _) => "not seen".to_owned(),
    }
}

/// Runs the demo.
pub fn run(args: DemoArgs) -> Result<()> {
    let sim = sim_binary(args.sim_bin.clone())?;
    let mut bus = args.bus.clone();
    if bus.listen.is_empty() {
        bus.listen.push(lfd_bus::free_loopback_endpoint()?);
    }
    let endpoint = bus.listen[0].clone();
    let session = lfd_bus::open(&bus)?;
    let prefix = bus.prefix.clone();

    let frames = session
        .declare_subscriber(format!("{prefix}/camera/*/frame"))
        .wait()
        .map_err(|e| anyhow::anyhow!("subscribing to frames: {e}"))?;
    let truths = session
        .declare_subscriber(format!("{prefix}/sim/*/ground_truth"))
        .wait()
        .map_err(|e| anyhow::anyhow!("subscribing to ground truth: {e}"))?;
    let detections = session
        .declare_subscriber(format!("{prefix}/vision/*/blobs"))
        .wait()
        .map_err(|e| anyhow::anyhow!("subscribing to detections: {e}"))?;

    println!(
        "lfd demo: zenoh peer on {endpoint}; starting {} smoke",
        sim.display()
    );
    let child = Command::new(&sim)
        .args(["--connect", &endpoint, "--key-prefix", &prefix, "smoke"])
        .args([
            "--frames",
            &args.frames.to_string(),
            "--rate-hz",
            &args.rate_hz.to_string(),
        ])
        .stdin(Stdio::null())
        .spawn()
        .with_context(|| format!("starting {}", sim.display()))?;
    let mut child = ChildGuard(child);

    let mut tracker = Tracker::new(TrackerConfig::default())?;
    let mut truth_of: HashMap<(String, u64), GroundTruthPixels> = HashMap::new();
    let expected = args.frames * CAMERAS.len() as u64;
    let (mut tracked, mut printed, mut partial) = (0u64, 0u64, 0u64);
    let mut errors = Vec::new();
    let deadline =
        Instant::now() + Duration::from_secs_f64(30.0 + args.frames as f64 / args.rate_hz.max(0.1));
    let drain_truths = |truth_of: &mut HashMap<(String, u64), GroundTruthPixels>| {
        while let Ok(Some(sample)) = truths.try_recv() {
            match lfd_bus::decode_sample::<GroundTruthPixels>(&sample) {
                Ok(t) => {
                    truth_of.insert((t.camera.clone(), t.frame_seq), t);
                }
                Err(e) => eprintln!("lfd demo: dropping a ground-truth message: {e}"),
            }
        }
    };
    while printed < expected && Instant::now() < deadline {
        if let Ok(Some(sample)) = frames.recv_timeout(Duration::from_millis(20)) {
            match lfd_bus::decode_sample::<Frame>(&sample) {
                Ok(frame) => {
                    let seen = tracker.track_rgb(&frame.data, frame.width, frame.height)?;
                    let to_blob = |d: vision::BlobDetection| Blob {
                        u_px: d.u_px,
                        v_px: d.v_px,
                        area_px: d.area_px,
                        confidence: d.confidence,
                        partial: d.partial,
                    };
                    let obs = BlobObservation {
                        camera: frame.camera.clone(),
                        frame_seq: frame.seq,
                        stamp_ns: frame.stamp_ns,
                        red: seen.red.map(to_blob),
                        blue: seen.blue.map(to_blob),
                    };
                    lfd_bus::put(&session, &keys::camera_blobs(&prefix, &frame.camera), &obs)?;
                    tracked += 1;
                }
                Err(e) => eprintln!("lfd demo: dropping a frame: {e}"),
            }
        }
        while let Ok(Some(sample)) = detections.try_recv() {
            let obs = match lfd_bus::decode_sample::<BlobObservation>(&sample) {
                Ok(o) => o,
                Err(e) => {
                    eprintln!("lfd demo: dropping a detection: {e}");
                    continue;
                }
            };
            // The simulator publishes a frame's ground truth just before the frame.
            drain_truths(&mut truth_of);
            let truth = truth_of.remove(&(obs.camera.clone(), obs.frame_seq));
            if let Some(t) = &truth {
                errors.extend(err_px(&obs.red, t.red_px));
                errors.extend(err_px(&obs.blue, t.blue_px));
            }
            partial += [obs.red, obs.blue]
                .iter()
                .flatten()
                .filter(|b| b.partial)
                .count() as u64;
            println!(
                "{} #{:03} t={:5.2}s  red {}  blue {}",
                obs.camera,
                obs.frame_seq,
                obs.stamp_ns as f64 * 1e-9,
                describe(&obs.red, truth.as_ref().map(|t| t.red_px)),
                describe(&obs.blue, truth.as_ref().map(|t| t.blue_px)),
            );
            printed += 1;
        }
        if let Ok(Some(status)) = child.0.try_wait()
            && !status.success()
        {
            bail!("the simulator exited with {status} (`lfd doctor` checks what it needs)");
        }
    }
    let _ = session.close().wait();
    let status = child.0.wait().context("waiting for the simulator")?;
    if !status.success() {
        bail!("the simulator exited with {status} (`lfd doctor` checks what it needs)");
    }
    let max = errors.iter().cloned().fold(0.0, f64::max);
    let mean = errors.iter().sum::<f64>() / errors.len().max(1) as f64;
    println!(
        "lfd demo: tracked {tracked} of {expected} frames, printed {printed} detections; \
         centroid error vs projected ground truth: mean {mean:.2} px, max {max:.2} px over {} \
         whole blobs ({partial} partial blobs flagged and left out)",
        errors.len()
    );
    if printed < expected {
        bail!("only {printed} of {expected} detections arrived");
    }
    Ok(())
}
