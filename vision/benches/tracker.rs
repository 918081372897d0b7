//! Tracker speed on one thread (`cv::setNumThreads(1)`), on frames rendered by MuJoCo (the
//! smoke scene's two cameras) at 320x240 and 640x480. Prints a table; targets from issue 6:
//! at most 0.5 ms per 320x240 frame and 2 ms per 640x480 frame.
//!
//! Run: `cargo bench -p vision --bench tracker`

use robot_sim::mujoco_rs::prelude::*;
use robot_sim::render::{RenderThread, StateSnapshot};
use robot_sim::scenes::Scene;
use std::time::Instant;
use vision::{Tracker, TrackerConfig};

fn main() {
    opencv::core::set_num_threads(1).expect("cv::setNumThreads");
    let model = Scene::Smoke.load().expect("smoke scene");
    let mut data = MjData::new(model.clone());
    data.forward();
    println!("vision tracker, one thread, frames rendered by MuJoCo (smoke scene, 2 cameras)");
    println!(
        "{:>9}  {:>10}  {:>10}  {:>10}  {:>8}",
        "size", "median ms", "p90 ms", "min ms", "target"
    );
    for ((w, h), target_ms) in [((320, 240), 0.5), ((640, 480), 2.0)] {
        let renderer =
            RenderThread::spawn(model.clone(), &["cam1", "cam2"], w, h).expect("renderer");
        let images = renderer.render(StateSnapshot::of(&data)).expect("render");
        let mut tracker = Tracker::new(TrackerConfig::default()).expect("tracker");
        // Warm up (allocates the scratch images).
        for image in &images {
            tracker.track_rgb(&image.rgb, w, h).expect("track");
        }
        let mut samples = Vec::new();
        for i in 0..400 {
            let image = &images[i % images.len()];
            let t = Instant::now();
            let seen = tracker.track_rgb(&image.rgb, w, h).expect("track");
            samples.push(t.elapsed().as_secs_f64() * 1e3);
            assert!(seen.red.is_some() && seen.blue.is_some());
        }
        samples.sort_by(|a, b| a.total_cmp(b));
        let q = |p: f64| samples[((samples.len() - 1) as f64 * p) as usize];
        println!(
            "{:>9}  {:>10.3}  {:>10.3}  {:>10.3}  {:>8}",
            format!("{w}x{h}"),
            q(0.5),
            q(0.9),
            samples[0],
            format!("{target_ms} ms")
        );
    }
}
