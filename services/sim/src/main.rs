//! `lfd-sim`: the simulator service.
//!
//! It steps a MuJoCo scene, renders its cameras headless on a render thread and publishes each
//! frame ([`lfd_msg::camera::Frame`] on `PREFIX/camera/CAM/frame`) with the projected ground
//! truth of the tracked objects ([`lfd_msg::vision::GroundTruthPixels`] on
//! `PREFIX/sim/CAM/ground_truth`), exactly what a real camera driver would publish plus the
//! privileged ground truth a real system does not have.

use anyhow::{Context, Result, bail};
use clap::Parser;
use lfd_bus::BusArgs;
use lfd_msg::camera::Frame;
use lfd_msg::keys;
use lfd_msg::vision::GroundTruthPixels;
use nalgebra::Point3;
use robot_sim::camera::CameraModel;
use robot_sim::mujoco_rs::prelude::*;
use robot_sim::render::{RenderThread, StateSnapshot};
use robot_sim::scenes::{Scene, body_id};
use std::time::{Duration, Instant};
use zenoh::Wait;

#[derive(Debug, Parser)]
#[command(name = "lfd-sim", version, about = "The MuJoCo simulator service")]
struct Cli {
    #[command(flatten)]
    bus: BusArgs,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, clap::Subcommand)]
enum Command {
    /// Smoke scene: move a red ball and a blue disc, render `cam1` and `cam2`, publish frames
    /// and ground truth.
    Smoke(SmokeArgs),
}

#[derive(Debug, clap::Args)]
struct SmokeArgs {
    /// Number of frames per camera (0: run until stopped).
    #[arg(long, default_value_t = 10)]
    frames: u64,
    /// Frames per second.
    #[arg(long, default_value_t = 10.0)]
    rate_hz: f64,
    /// Image width (pixels).
    #[arg(long, default_value_t = 320)]
    width: u32,
    /// Image height (pixels).
    #[arg(long, default_value_t = 240)]
    height: u32,
    /// How long to wait for a subscriber of the frames before publishing anyway (seconds).
    #[arg(long, default_value_t = 10.0)]
    wait_subscriber_secs: f64,
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Smoke(args) => run_smoke(&cli.bus, &args),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("lfd-sim: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

/// Where the smoke scene's objects are at time `t` (seconds): slow circles on the table.
fn smoke_object_positions(t: f64) -> ([f64; 3], [f64; 3]) {
    let w = 0.8;
    let red = [
        0.08 + 0.06 * (w * t).cos(),
        -0.05 + 0.06 * (w * t).sin(),
        0.12,
    ];
    let blue = [
        -0.06 + 0.05 * (w * t).sin(),
        0.07 - 0.05 * (w * t).cos(),
        0.05,
    ];
    (red, blue)
}

fn run_smoke(bus: &BusArgs, args: &SmokeArgs) -> Result<()> {
    if !(args.rate_hz > 0.0 && args.rate_hz.is_finite()) {
        bail!("--rate-hz must be a positive number, got {}", args.rate_hz);
    }
    let scene = Scene::Smoke;
    let model = scene.load()?;
    let cameras = ["cam1", "cam2"];
    let renderer = RenderThread::spawn(model.clone(), &cameras, args.width, args.height)
        .context("starting the offscreen renderer")?;
    let red_body = body_id(&model, "red_peg")?;
    let blue_body = body_id(&model, "blue_top")?;
    let red_mocap = model.body_mocapid()[red_body] as usize;
    let blue_mocap = model.body_mocapid()[blue_body] as usize;
    let mut data = MjData::new(model.clone());

    let session = lfd_bus::open(bus)?;
    let frame_keys: Vec<String> = cameras
        .iter()
        .map(|c| keys::camera_frame(&bus.prefix, c))
        .collect();
    let publishers = frame_keys
        .iter()
        .map(|k| {
            session
                .declare_publisher(k.clone())
                .congestion_control(zenoh::qos::CongestionControl::Block)
                .wait()
        })
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| anyhow::anyhow!("declaring the frame publishers: {e}"))?;
    let wait = Duration::from_secs_f64(args.wait_subscriber_secs.max(0.0));
    for (publisher, key) in publishers.iter().zip(&frame_keys) {
        if !lfd_bus::wait_for_subscriber(publisher, wait) {
            eprintln!("lfd-sim: no subscriber on {key} after {wait:?}; publishing anyway");
        }
    }

    let period = Duration::from_secs_f64(1.0 / args.rate_hz);
    let dt = model.opt().timestep;
    let start = Instant::now();
    let mut seq = 0u64;
    while args.frames == 0 || seq < args.frames {
        // Advance the physics to the frame's time.
        let frame_time = seq as f64 / args.rate_hz;
        while data.time() + 0.5 * dt < frame_time {
            let (red, blue) = smoke_object_positions(data.time());
            data.mocap_pos_mut()[red_mocap] = red;
            data.mocap_pos_mut()[blue_mocap] = blue;
            data.step();
        }
        let (red, blue) = smoke_object_positions(data.time());
        data.mocap_pos_mut()[red_mocap] = red;
        data.mocap_pos_mut()[blue_mocap] = blue;
        data.forward();
        let images = renderer.render(StateSnapshot::of(&data))?;
        let stamp_ns = (data.time() * 1e9).round() as u64;
        for ((image, publisher), camera) in images.into_iter().zip(&publishers).zip(&cameras) {
            let cam = CameraModel::from_mujoco(&model, &data, camera, args.width, args.height)?;
            let project = |p: [f64; 3]| {
                cam.project(&Point3::new(p[0], p[1], p[2]))
                    .unwrap_or([f64::NAN, f64::NAN])
            };
            let truth = GroundTruthPixels {
                camera: (*camera).to_owned(),
                frame_seq: seq,
                red_px: project(data.xpos()[red_body]),
                blue_px: project(data.xpos()[blue_body]),
            };
            lfd_bus::put(
                &session,
                &keys::camera_ground_truth(&bus.prefix, camera),
                &truth,
            )?;
            let frame = Frame::rgb8(
                image.camera,
                seq,
                stamp_ns,
                image.width,
                image.height,
                image.rgb,
            )?;
            publisher
                .put(lfd_msg::encode(&frame)?)
                .wait()
                .map_err(|e| anyhow::anyhow!("publishing a frame of {camera}: {e}"))?;
        }
        seq += 1;
        let next = start + period * seq as u32;
        if let Some(sleep) = next.checked_duration_since(Instant::now()) {
            std::thread::sleep(sleep);
        }
    }
    // Give the last messages time to leave before the session closes.
    std::thread::sleep(Duration::from_millis(200));
    session
        .close()
        .wait()
        .map_err(|e| anyhow::anyhow!("closing the session: {e}"))?;
    Ok(())
}
