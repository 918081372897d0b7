//! The tracker on frames rendered by `robot_sim` (MuJoCo, headless) at known poses: centroids
//! within 1.5 px of the pixels projected from MuJoCo's camera model; an occluded blob is
//! flagged partial (`Occlusion::Flag`); a hidden one is `None`; the overlay PNG is written and readable.

use nalgebra::Point3;
use robot_sim::camera::CameraModel;
use robot_sim::mujoco_rs::prelude::*;
use robot_sim::render::{Image, RenderThread, StateSnapshot};
use robot_sim::scenes::{Scene, body_id};
use vision::{StateBuilder, Tracker, TrackerConfig};

struct Shot {
    images: Vec<Image>,
    red_px: Vec<[f64; 2]>,
    blue_px: Vec<[f64; 2]>,
}

fn shoot(renderer: &RenderThread, red: [f64; 3], blue: [f64; 3]) -> Shot {
    let model = Scene::Smoke.load().unwrap();
    let mut data = MjData::new(model.clone());
    let rb = body_id(&model, "red_peg").unwrap();
    let bb = body_id(&model, "blue_top").unwrap();
    data.mocap_pos_mut()[model.body_mocapid()[rb] as usize] = red;
    data.mocap_pos_mut()[model.body_mocapid()[bb] as usize] = blue;
    data.forward();
    let images = renderer.render(StateSnapshot::of(&data)).unwrap();
    let (w, h) = renderer.size();
    let (mut red_px, mut blue_px) = (Vec::new(), Vec::new());
    for cam in ["cam1", "cam2"] {
        let c = CameraModel::from_mujoco(&model, &data, cam, w, h).unwrap();
        let p = |b: usize| {
            let x = data.xpos()[b];
            c.project(&Point3::new(x[0], x[1], x[2])).unwrap()
        };
        red_px.push(p(rb));
        blue_px.push(p(bb));
    }
    Shot {
        images,
        red_px,
        blue_px,
    }
}

fn dist(a: (f64, f64), b: [f64; 2]) -> f64 {
    ((a.0 - b[0]).powi(2) + (a.1 - b[1]).powi(2)).sqrt()
}

#[test]
fn centroids_match_the_projection_within_1_5_px() {
    let model = Scene::Smoke.load().unwrap();
    for (w, h) in [(320, 240), (640, 480)] {
        let renderer = RenderThread::spawn(model.clone(), &["cam1", "cam2"], w, h).unwrap();
        let mut tracker = Tracker::new(TrackerConfig::default()).unwrap();
        let poses = [
            ([0.08, -0.05, 0.12], [-0.06, 0.07, 0.05]),
            ([0.0, 0.0, 0.25], [0.12, 0.1, 0.05]),
            ([-0.12, 0.12, 0.08], [0.1, -0.12, 0.05]),
            ([0.15, 0.15, 0.3], [-0.15, -0.1, 0.05]),
        ];
        for (red, blue) in poses {
            let shot = shoot(&renderer, red, blue);
            for (i, image) in shot.images.iter().enumerate() {
                let seen = tracker
                    .track_rgb(&image.rgb, image.width, image.height)
                    .unwrap();
                let r = seen.red.expect("red");
                let b = seen.blue.expect("blue");
                let (er, eb) = (
                    dist((r.u_px, r.v_px), shot.red_px[i]),
                    dist((b.u_px, b.v_px), shot.blue_px[i]),
                );
                assert!(
                    er < 1.5,
                    "{} {w}x{h} red at {red:?}: {er:.2} px",
                    image.camera
                );
                assert!(
                    eb < 1.5,
                    "{} {w}x{h} blue at {blue:?}: {eb:.2} px",
                    image.camera
                );
                assert!(r.is_valid() && b.is_valid(), "{r:?} {b:?}");
            }
        }
    }
}

#[test]
fn occlusion_gives_a_partial_flag_and_hiding_gives_none() {
    let model = Scene::Smoke.load().unwrap();
    let renderer = RenderThread::spawn(model, &["cam1", "cam2"], 320, 240).unwrap();
    // A ball in front of a disc is not the peg-in-hole scene's occlusion: the tracker that
    // flags every overlap.
    let mut tracker = Tracker::new(TrackerConfig {
        occlusion: vision::Occlusion::Flag,
        ..TrackerConfig::default()
    })
    .unwrap();
    // The red ball between cam1 and the blue disc, offset by about its radius: it hides about
    // half of the disc.
    let blue = [-0.06, 0.07, 0.05];
    let red = [0.06, 0.085, 0.1];
    let shot = shoot(&renderer, red, blue);
    let seen = tracker.track_rgb(&shot.images[0].rgb, 320, 240).unwrap();
    let b = seen.blue.expect("part of the disc is still visible");
    assert!(b.touches_other && b.partial && !b.is_valid(), "{b:?}");
    // Which of two overlapping blobs is in front is not known: the ball is flagged too.
    assert!(seen.red.unwrap().touches_other);
    // The same disc unoccluded (cam2 sees it clear) is valid.
    let clear = tracker.track_rgb(&shot.images[1].rgb, 320, 240).unwrap();
    assert!(clear.blue.unwrap().is_valid());

    // The state builder holds cam1's last valid displacement, then gives up.
    let mut state = StateBuilder::new(200_000_000);
    let clear = shoot(&renderer, [0.08, -0.05, 0.12], blue);
    for (cam, image) in clear.images.iter().enumerate() {
        let seen = tracker.track_rgb(&image.rgb, 320, 240).unwrap();
        state.update(cam, 0, &seen);
    }
    assert!(state.state(0).is_valid());
    let x0 = state.state(0).x;
    for (cam, image) in shot.images.iter().enumerate() {
        let seen = tracker.track_rgb(&image.rgb, 320, 240).unwrap();
        state.update(cam, 100_000_000, &seen);
    }
    let s = state.state(100_000_000);
    assert_eq!(
        s.cameras[0].status,
        vision::CameraStatus::Held {
            age_ns: 100_000_000
        }
    );
    assert_eq!(&s.x[..2], &x0[..2]);
    assert!(!state.state(300_000_001).is_valid());

    // Below the table: not seen at all.
    let hidden = shoot(&renderer, [0.0, 0.0, -1.0], blue);
    for image in &hidden.images {
        let seen = tracker.track_rgb(&image.rgb, 320, 240).unwrap();
        assert!(seen.red.is_none(), "{}", image.camera);
    }
}

#[test]
fn the_overlay_png_is_written_with_the_markers() {
    let model = Scene::Smoke.load().unwrap();
    let renderer = RenderThread::spawn(model, &["cam1", "cam2"], 320, 240).unwrap();
    let shot = shoot(&renderer, [0.08, -0.05, 0.12], [-0.06, 0.07, 0.05]);
    let image = &shot.images[0];
    let mut tracker = Tracker::new(TrackerConfig::default()).unwrap();
    let seen = tracker.track_rgb(&image.rgb, 320, 240).unwrap();
    let dir = std::env::temp_dir().join(format!("lfd-overlay-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("cam1.png");
    vision::overlay::save_overlay_png(&path, &mut tracker, &image.rgb, 320, 240, &seen).unwrap();
    let back = opencv::imgcodecs::imread_def(path.to_str().unwrap()).unwrap();
    use opencv::prelude::*;
    assert_eq!((back.cols(), back.rows()), (320, 240));
    // The centre cross of the red blob is drawn in green (BGR 0,255,0), antialiased.
    let r = seen.red.unwrap();
    let px = *back
        .at_2d::<opencv::core::Vec3b>(r.v_px.round() as i32, r.u_px.round() as i32)
        .unwrap();
    assert!(px[1] > 150 && px[2] < 150, "{px:?}");
    let err = vision::overlay::save_overlay_png(
        "/nonexistent/dir/x.png",
        &mut tracker,
        &image.rgb,
        320,
        240,
        &seen,
    );
    assert!(err.is_err());
}
