//! Simulator benchmark: physics steps per second per scene and render time per camera.
//!
//! `cargo bench -p robot_sim --bench sim`. Physics: 2 s of simulated time per case at the
//! scenes' 1 kHz timestep ([`TIMESTEP_SECS`]), through [`PandaSim::step`] (control law and
//! physics) for the arm scenes, with the arm holding its posture and moving (a joint velocity
//! sinusoid of 0.5 rad/s on every joint); the smoke scene (no arm) steps `mj_step` directly.
//! Rendering: the peg-in-hole scene through [`RenderThread`], one camera per thread, 50 timed
//! frames after 5 warm-up frames, each at a different posture; median and 90th percentile.

use robot_sim::mujoco_rs::prelude::*;
use robot_sim::panda::{Command, N_JOINTS, PandaSim};
use robot_sim::render::{RenderThread, StateSnapshot};
use robot_sim::scenes::{Scene, TIMESTEP_SECS};
use std::time::{Duration, Instant};

const SIM_SECS: f64 = 2.0;
const FRAMES: usize = 50;
const WARMUP_FRAMES: usize = 5;

fn steps_per_sec(steps: usize, elapsed: Duration) -> f64 {
    steps as f64 / elapsed.as_secs_f64()
}

fn physics(scene: Scene, moving: bool) -> Result<f64, robot_sim::SimError> {
    let steps = (SIM_SECS / TIMESTEP_SECS).round() as usize;
    if !scene.has_arm() {
        let model = scene.load()?;
        let mut data = MjData::new(model);
        let start = Instant::now();
        for _ in 0..steps {
            data.step();
        }
        return Ok(steps_per_sec(steps, start.elapsed()));
    }
    let mut sim = PandaSim::new(scene, 0)?;
    let chunk_secs = 0.01;
    let chunks = (SIM_SECS / chunk_secs).round() as usize;
    let start = Instant::now();
    for k in 0..chunks {
        let command = if moving {
            let t = k as f64 * chunk_secs;
            let dq = 0.5 * (2.0 * std::f64::consts::PI * 0.5 * t).sin();
            Command::JointVelocity {
                dq_rad_per_sec: [dq; N_JOINTS],
            }
        } else {
            Command::Hold
        };
        sim.command(command)?;
        sim.step(chunk_secs)?;
    }
    Ok(steps_per_sec(steps, start.elapsed()))
}

fn percentile(sorted_ms: &[f64], p: f64) -> f64 {
    let i = ((sorted_ms.len() - 1) as f64 * p).round() as usize;
    sorted_ms[i]
}

fn render(camera: &str, width: u32, height: u32) -> Result<(f64, f64), robot_sim::SimError> {
    let mut sim = PandaSim::new(Scene::PegInHole, 1)?;
    let renderer = RenderThread::spawn(sim.model().clone(), &[camera], width, height)?;
    let mut times_ms = Vec::with_capacity(FRAMES);
    sim.command(Command::CartesianVelocity {
        v_metres_per_sec: [0.0, 0.02, -0.02],
    })?;
    for frame in 0..WARMUP_FRAMES + FRAMES {
        sim.step(0.02)?;
        let snapshot = StateSnapshot::of(sim.data());
        let start = Instant::now();
        let images = renderer.render(snapshot)?;
        let elapsed = start.elapsed();
        assert_eq!(images[0].rgb.len(), (3 * width * height) as usize);
        if frame >= WARMUP_FRAMES {
            times_ms.push(elapsed.as_secs_f64() * 1e3);
        }
    }
    times_ms.sort_by(f64::total_cmp);
    Ok((percentile(&times_ms, 0.5), percentile(&times_ms, 0.9)))
}

fn main() -> Result<(), robot_sim::SimError> {
    println!("physics, {SIM_SECS} s simulated at {TIMESTEP_SECS} s per step");
    println!("{:<12} {:<8} {:>14}", "scene", "arm", "steps/s");
    for scene in Scene::ALL {
        let cases: &[(bool, &str)] = if scene.has_arm() {
            &[(false, "holding"), (true, "moving")]
        } else {
            &[(false, "none")]
        };
        for &(moving, label) in cases {
            let rate = physics(scene, moving)?;
            println!("{:<12} {:<8} {:>14.0}", scene.name(), label, rate);
        }
    }
    println!();
    println!("rendering, peg_in_hole scene, {FRAMES} frames per case (RenderThread round trip)");
    println!(
        "{:<8} {:>9} {:>12} {:>9}",
        "camera", "size", "median ms", "p90 ms"
    );
    for (width, height) in [(320, 240), (640, 480)] {
        for camera in ["cam1", "cam2"] {
            let (median, p90) = render(camera, width, height)?;
            println!(
                "{:<8} {:>9} {:>12.2} {:>9.2}",
                camera,
                format!("{width}x{height}"),
                median,
                p90
            );
        }
    }
    Ok(())
}
