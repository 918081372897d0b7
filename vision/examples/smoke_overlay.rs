//! Renders the smoke scene with the red ball at a given position and writes the tracker's debug
//! overlays of both cameras as PNG files.
//!
//! `cargo run --release -p vision --example smoke_overlay -- OUT_DIR [RED_X RED_Y RED_Z [BLUE_X BLUE_Y BLUE_Z]]`

use robot_sim::mujoco_rs::prelude::*;
use robot_sim::render::{RenderThread, StateSnapshot};
use robot_sim::scenes::{Scene, body_id};
use vision::{Tracker, TrackerConfig};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let out = std::path::PathBuf::from(
        args.first()
            .ok_or("usage: smoke_overlay OUT_DIR [X Y Z [X Y Z]]")?,
    );
    let red: Vec<f64> = args[1..]
        .iter()
        .map(|s| s.parse())
        .collect::<Result<_, _>>()?;
    std::fs::create_dir_all(&out)?;
    let model = Scene::Smoke.load()?;
    let mut data = MjData::new(model.clone());
    for (body, xyz) in [("red_peg", red.get(0..3)), ("blue_top", red.get(3..6))] {
        if let Some(p) = xyz {
            let b = body_id(&model, body)?;
            data.mocap_pos_mut()[model.body_mocapid()[b] as usize] = [p[0], p[1], p[2]];
        }
    }
    data.forward();
    let renderer = RenderThread::spawn(model, &["cam1", "cam2"], 320, 240)?;
    let mut tracker = Tracker::new(TrackerConfig::default())?;
    for image in renderer.render(StateSnapshot::of(&data))? {
        let seen = tracker.track_rgb(&image.rgb, image.width, image.height)?;
        let path = out.join(format!("{}.png", image.camera));
        vision::overlay::save_overlay_png(&path, &mut tracker, &image.rgb, 320, 240, &seen)?;
        println!(
            "{}: red {:?}\n      blue {:?}\n  -> {}",
            image.camera,
            seen.red,
            seen.blue,
            path.display()
        );
    }
    Ok(())
}
