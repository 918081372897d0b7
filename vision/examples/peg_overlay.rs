//! Renders the peg-in-hole scene (the Panda at its seeded home posture) and writes the
//! tracker's debug overlays of both cameras as PNG files, with the tracked centroids next to
//! the projections of the peg's axis midpoint and of the tube top's centre.
//!
//! `cargo run --release -p vision --example peg_overlay -- OUT_DIR [SEED] [WIDTH HEIGHT [DZ]]`

use nalgebra::{Point3, Vector3};
use robot_sim::camera::CameraModel;
use robot_sim::panda::PandaSim;
use robot_sim::render::{RenderThread, StateSnapshot};
use robot_sim::scenes::{Scene, site_id};
use vision::{Tracker, TrackerConfig};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let out = std::path::PathBuf::from(
        args.first()
            .ok_or("usage: peg_overlay OUT_DIR [SEED] [W H]")?,
    );
    let seed: u64 = args.get(1).map(|s| s.parse()).transpose()?.unwrap_or(0);
    let (w, h): (u32, u32) = match (args.get(2), args.get(3)) {
        (Some(w), Some(h)) => (w.parse()?, h.parse()?),
        _ => (320, 240),
    };
    std::fs::create_dir_all(&out)?;
    let mut sim = PandaSim::new(Scene::PegInHole, seed)?;
    let model = sim.model().clone();
    if let Some(dz) = args.get(4) {
        // Drive the peg tip over the hole, 10 cm above the rim, then to `dz` metres above it
        // (below it when negative: into the tube).
        let rim = Vector3::from(sim.data().site_xpos()[site_id(&model, "hole_top")?]);
        for target_dz in [0.1, dz.parse::<f64>()?] {
            let target = rim + Vector3::new(0.0, 0.0, target_dz);
            for _ in 0..800 {
                let error = target - Vector3::from(sim.robot_state().ee_pos_metres);
                let v = error * 4.0;
                let v = if v.norm() > 0.25 {
                    v * (0.25 / v.norm())
                } else {
                    v
                };
                let v_metres_per_sec = v.into();
                sim.command(robot_sim::panda::Command::CartesianVelocity { v_metres_per_sec })?;
                sim.step(0.01)?;
            }
        }
    }
    let (peg_mid, band) = sim
        .tracked_points_metres()
        .ok_or("not the peg-in-hole scene")?;
    let renderer = RenderThread::spawn(model.clone(), &["cam1", "cam2"], w, h)?;
    let mut tracker = Tracker::new(TrackerConfig::default())?;
    for image in renderer.render(StateSnapshot::of(sim.data()))? {
        let cam = CameraModel::from_mujoco(&model, sim.data(), &image.camera, w, h)?;
        let seen = tracker.track_rgb(&image.rgb, w, h)?;
        let path = out.join(format!("peg_{}.png", image.camera));
        vision::overlay::save_overlay_png(&path, &mut tracker, &image.rgb, w, h, &seen)?;
        println!(
            "{}: red {:?} (projected peg middle {:?})\n      blue {:?} (projected band centre {:?})\n  -> {}",
            image.camera,
            seen.red
                .map(|b| (b.u_px, b.v_px, b.area_px, b.solidity, b.partial)),
            cam.project(&Point3::from(peg_mid)),
            seen.blue
                .map(|b| (b.u_px, b.v_px, b.area_px, b.solidity, b.partial)),
            cam.project(&Point3::from(band)),
            path.display()
        );
    }
    Ok(())
}
