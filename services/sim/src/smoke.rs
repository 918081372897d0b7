//! The smoke scene: a red ball and a blue disc circling on a table under two fixed cameras; no
//! arm. Frames and ground-truth pixels only, at the camera rate, for checking the tracker and
//! the transport end to end.

use crate::Cli;
use anyhow::{Context, Result};
use lfd_msg::ClockKind;
use lfd_msg::camera::Frame;
use lfd_msg::topics::{self, Qos};
use lfd_msg::vision::GroundTruthPixels;
use lfd_service::Service;
use nalgebra::Point3;
use robot_sim::camera::CameraModel;
use robot_sim::mujoco_rs::prelude::*;
use robot_sim::render::{RenderThread, StateSnapshot};
use robot_sim::scenes::{Scene, body_id};
use std::time::{Duration, Instant};

const CAMERAS: [&str; 2] = ["cam1", "cam2"];

/// Where the smoke scene's objects are at time `t` (seconds): slow circles on the table.
fn object_positions(t: f64) -> ([f64; 3], [f64; 3]) {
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

/// Runs the smoke scene until `--frames` frames per camera were published or a signal.
pub async fn run(cli: &Cli) -> Result<()> {
    let service = Service::start("sim", &cli.service).await?;
    let rate_hz = cli.camera_hz.unwrap_or(10.0).max(0.1);
    let qos = if cli.lockstep {
        Qos::Reliable
    } else {
        Qos::Latest
    };
    let mut frames = Vec::new();
    let mut truths = Vec::new();
    for cam in CAMERAS {
        frames.push(
            service
                .publisher_with_qos(topics::CAMERA_FRAME, &[cam], qos)
                .await?,
        );
        truths.push(service.publisher(topics::SIM_GROUND_TRUTH, &[cam]).await?);
    }
    let model = Scene::Smoke.load()?;
    let renderer = RenderThread::spawn(model.clone(), &CAMERAS, cli.width, cli.height)
        .context("starting the offscreen renderer")?;
    let red_body = body_id(&model, "red_peg")?;
    let blue_body = body_id(&model, "blue_top")?;
    let red_mocap = model.body_mocapid()[red_body] as usize;
    let blue_mocap = model.body_mocapid()[blue_body] as usize;
    let mut data = MjData::new(model.clone());
    // A subscriber that joins late misses the first frames: wait a little for one.
    for f in &frames {
        if !f.wait_for_subscriber(Duration::from_secs(10)).await {
            tracing::warn!(key = f.key(), "no subscriber after 10 s; publishing anyway");
        }
    }
    service.set_state(lfd_msg::health::ServiceState::Running);
    let period = Duration::from_secs_f64(1.0 / rate_hz);
    let dt = model.opt().timestep;
    let start = Instant::now();
    let mut seq = 0u64;
    while (cli.frames == 0 || seq < cli.frames) && !service.is_shutting_down() {
        let frame_time = seq as f64 / rate_hz;
        while data.time() + 0.5 * dt < frame_time {
            let (red, blue) = object_positions(data.time());
            data.mocap_pos_mut()[red_mocap] = red;
            data.mocap_pos_mut()[blue_mocap] = blue;
            data.step();
        }
        let (red, blue) = object_positions(data.time());
        data.mocap_pos_mut()[red_mocap] = red;
        data.mocap_pos_mut()[blue_mocap] = blue;
        data.forward();
        let images = renderer.render(StateSnapshot::of(&data))?;
        let stamp_ns = (data.time() * 1e9).round() as u64;
        for (i, image) in images.into_iter().enumerate() {
            let cam = CameraModel::from_mujoco(&model, &data, CAMERAS[i], cli.width, cli.height)?;
            let project = |p: [f64; 3]| cam.project(&Point3::new(p[0], p[1], p[2]));
            let truth = GroundTruthPixels {
                header: truths[i].next_header(stamp_ns, ClockKind::Sim),
                camera: CAMERAS[i].to_owned(),
                frame_seq: seq,
                red_px: project(data.xpos()[red_body]),
                blue_px: project(data.xpos()[blue_body]),
            };
            truths[i].put(&truth).await?;
            let frame = Frame::rgb8(
                frames[i].next_header(stamp_ns, ClockKind::Sim),
                image.camera,
                image.width,
                image.height,
                image.rgb,
            )?;
            frames[i].put(&frame).await?;
        }
        service.health().add("frames", 2.0);
        seq += 1;
        let next = start + period.mul_f64(seq as f64);
        if let Some(sleep) = next.checked_duration_since(Instant::now()) {
            tokio::select! {
                _ = tokio::time::sleep(sleep) => {}
                _ = service.shutdown_requested() => {}
            }
        }
    }
    service.stop().await
}
