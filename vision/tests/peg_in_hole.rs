//! The tracker on the peg-in-hole scene rendered by `robot_sim` with the Panda driven to known
//! peg positions: the red centroid is within 1.5 px of the projected centre of the peg's red part
//! and the blue centroid within 1.5 px of the projected centre of the tube's blue top, in both
//! cameras; with the peg going down into the tube, the default tracker keeps measuring (the
//! tube's top behind the peg, the peg's visible part), so the state keeps changing down into
//! the hole; the flagging tracker flags the hidden blob instead, and the state builder holds the
//! last valid state.

use nalgebra::{Point3, Vector3};
use robot_sim::camera::CameraModel;
use robot_sim::panda::{Command, PandaSim};
use robot_sim::render::{Image, RenderThread, StateSnapshot};
use robot_sim::scenes::{Scene, site_id};
use vision::{CameraStatus, Occlusion, StateBuilder, Tracker, TrackerConfig};

const W: u32 = 320;
const H: u32 = 240;

/// Drives the peg tip to `target` (world, metres) with Cartesian velocity commands.
fn drive_to(sim: &mut PandaSim, target: Vector3<f64>) {
    for _ in 0..800 {
        let error = target - Vector3::from(sim.robot_state().ee_pos_metres);
        if error.norm() < 5e-4 {
            break;
        }
        let v = error * 4.0;
        let v = if v.norm() > 0.25 {
            v * (0.25 / v.norm())
        } else {
            v
        };
        sim.command(Command::CartesianVelocity {
            v_metres_per_sec: v.into(),
        })
        .unwrap();
        sim.step(0.01).unwrap();
    }
    sim.command(Command::CartesianVelocity {
        v_metres_per_sec: [0.0; 3],
    })
    .unwrap();
    sim.step(0.05).unwrap();
}

fn hole_top(sim: &PandaSim) -> Vector3<f64> {
    Vector3::from(sim.data().site_xpos()[site_id(sim.model(), "hole_top").unwrap()])
}

/// (centre of the peg's red part, centre of the blue top) in the world.
fn truth(sim: &PandaSim) -> (Point3<f64>, Point3<f64>) {
    let (peg, top) = sim.tracked_points_metres().expect("peg-in-hole scene");
    (Point3::from(peg), Point3::from(top))
}

fn render(renderer: &RenderThread, sim: &PandaSim) -> Vec<Image> {
    renderer.render(StateSnapshot::of(sim.data())).unwrap()
}

fn err(b: &vision::BlobDetection, px: [f64; 2]) -> f64 {
    ((b.u_px - px[0]).powi(2) + (b.v_px - px[1]).powi(2)).sqrt()
}

#[test]
fn peg_and_hole_centroids_match_their_projections() {
    let mut sim = PandaSim::new(Scene::PegInHole, 1).unwrap();
    let renderer = RenderThread::spawn(sim.model().clone(), &["cam1", "cam2"], W, H).unwrap();
    let mut tracker = Tracker::new(TrackerConfig::default()).unwrap();
    let top = hole_top(&sim);
    for offset in [
        [0.0, 0.0, 0.12],
        [0.05, -0.04, 0.15],
        [-0.04, 0.05, 0.1],
        [0.03, 0.03, 0.2],
    ] {
        drive_to(&mut sim, top + Vector3::from(offset));
        let (peg, band) = truth(&sim);
        for image in render(&renderer, &sim) {
            let cam =
                CameraModel::from_mujoco(sim.model(), sim.data(), &image.camera, W, H).unwrap();
            let seen = tracker.track_rgb(&image.rgb, W, H).unwrap();
            let red = seen
                .red
                .unwrap_or_else(|| panic!("{} {offset:?}: no peg", image.camera));
            let blue = seen
                .blue
                .unwrap_or_else(|| panic!("{} {offset:?}: no tube", image.camera));
            assert!(
                red.is_valid() && blue.is_valid(),
                "{} {offset:?}: {red:?} {blue:?}",
                image.camera
            );
            let (er, eb) = (
                err(&red, cam.project(&peg).unwrap()),
                err(&blue, cam.project(&band).unwrap()),
            );
            assert!(
                er < 1.5,
                "{} {offset:?}: peg centroid off by {er:.2} px",
                image.camera
            );
            assert!(
                eb < 1.5,
                "{} {offset:?}: tube top centroid off by {eb:.2} px",
                image.camera
            );
        }
    }
}

#[test]
fn the_flagging_tracker_holds_the_state_when_the_peg_is_inside_the_tube() {
    let mut sim = PandaSim::new(Scene::PegInHole, 2).unwrap();
    let renderer = RenderThread::spawn(sim.model().clone(), &["cam1", "cam2"], W, H).unwrap();
    let mut tracker = Tracker::new(TrackerConfig {
        occlusion: Occlusion::Flag,
        ..TrackerConfig::default()
    })
    .unwrap();
    let mut state = StateBuilder::new(500_000_000);
    let top = hole_top(&sim);

    drive_to(&mut sim, top + Vector3::new(0.0, 0.0, 0.1));
    for (cam, image) in render(&renderer, &sim).iter().enumerate() {
        let seen = tracker.track_rgb(&image.rgb, W, H).unwrap();
        state.update(cam, 0, &seen);
    }
    let above = state.state(0);
    assert!(
        above
            .cameras
            .iter()
            .all(|c| c.status == CameraStatus::Fresh),
        "{above:?}"
    );

    // Tip 3 cm below the rim: the lower part of the peg is inside the tube, whose wall hides it,
    // and the peg hides part of the blue top.
    drive_to(&mut sim, top - Vector3::new(0.0, 0.0, 0.03));
    for (cam, image) in render(&renderer, &sim).iter().enumerate() {
        let seen = tracker.track_rgb(&image.rgb, W, H).unwrap();
        let flagged = [seen.red, seen.blue]
            .iter()
            .any(|b| b.is_none_or(|b| !b.is_valid()));
        assert!(flagged, "{}: {:?}", image.camera, seen);
        state.update(cam, 100_000_000, &seen);
    }
    let inside = state.state(100_000_000);
    for c in &inside.cameras {
        assert_eq!(
            c.status,
            CameraStatus::Held {
                age_ns: 100_000_000
            }
        );
    }
    assert_eq!(inside.x, above.x, "the last valid state, not a guess");
}

#[test]
fn the_default_tracker_measures_the_peg_down_into_the_tube() {
    let mut sim = PandaSim::new(Scene::PegInHole, 2).unwrap();
    let renderer = RenderThread::spawn(sim.model().clone(), &["cam1", "cam2"], W, H).unwrap();
    let mut tracker = Tracker::new(TrackerConfig::default()).unwrap();
    let top = hole_top(&sim);
    drive_to(&mut sim, top + Vector3::new(0.0, 0.0, 0.1));
    // The tip from 3 cm above the rim to 1.5 cm below it (the success depth is 1 cm): every
    // frame of both cameras measured, the tube top's centroid within 1 px of its projection,
    // the peg's vertical displacement growing at every step in both cameras.
    let mut previous_dv: Option<[f64; 2]> = None;
    for (k, dz) in [0.03, 0.015, 0.005, -0.005, -0.015].into_iter().enumerate() {
        drive_to(&mut sim, top + Vector3::new(0.0, 0.0, dz));
        let mut state = StateBuilder::new(500_000_000);
        let (_, band) = truth(&sim);
        for (cam, image) in render(&renderer, &sim).iter().enumerate() {
            let seen = tracker.track_rgb(&image.rgb, W, H).unwrap();
            let (red, blue) = (seen.red.unwrap(), seen.blue.unwrap());
            assert!(
                red.is_valid() && blue.is_valid(),
                "{} tip {dz} m above the rim: {red:?} {blue:?}",
                image.camera
            );
            let model =
                CameraModel::from_mujoco(sim.model(), sim.data(), &image.camera, W, H).unwrap();
            let eb = err(&blue, model.project(&band).unwrap());
            assert!(
                eb < 1.0,
                "{} tip {dz} m: tube top off by {eb:.2} px",
                image.camera
            );
            state.update(cam, k as u64, &seen);
        }
        let s = state.state(k as u64);
        assert!(
            s.cameras.iter().all(|c| c.status == CameraStatus::Fresh),
            "{s:?}"
        );
        let dv = [s.x[1], s.x[3]];
        if let Some(before) = previous_dv {
            for c in 0..2 {
                assert!(
                    dv[c] > before[c] + 0.5,
                    "camera {c}, tip {dz} m: dv {} after {}",
                    dv[c],
                    before[c]
                );
            }
        }
        previous_dv = Some(dv);
    }
}
