//! The peg-in-hole cameras render the red peg and the blue tube top where they project.

use nalgebra::{Point3, Vector3};
use robot_sim::camera::CameraModel;
use robot_sim::panda::{PandaSim, mjcf};
use robot_sim::render::{Image, RenderThread, StateSnapshot};
use robot_sim::scenes::{Scene, site_id};

/// Pixels within `radius` of `centre` satisfying `pred` on their RGB value.
fn count(image: &Image, centre: [f64; 2], radius: i64, pred: impl Fn([u8; 3]) -> bool) -> usize {
    let (cu, cv) = (centre[0].round() as i64, centre[1].round() as i64);
    let mut n = 0;
    for v in (cv - radius)..=(cv + radius) {
        for u in (cu - radius)..=(cu + radius) {
            if u < 0 || v < 0 || u >= image.width as i64 || v >= image.height as i64 {
                continue;
            }
            let i = 3 * (v as usize * image.width as usize + u as usize);
            if pred([image.rgb[i], image.rgb[i + 1], image.rgb[i + 2]]) {
                n += 1;
            }
        }
    }
    n
}

#[test]
fn both_cameras_render_the_peg_and_the_tube_top_at_their_projections() {
    let sim = PandaSim::new(Scene::PegInHole, 0).unwrap();
    let model = sim.model().clone();
    let (w, h) = (320, 240);
    let renderer = RenderThread::spawn(model.clone(), &["cam1", "cam2"], w, h).unwrap();
    let images = renderer.render(StateSnapshot::of(sim.data())).unwrap();
    // The centre of the peg's red part on its axis, and the centre of the blue top band.
    let obs = sim.robot_state();
    let q = obs.ee_quat_wxyz;
    let rot = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
        q[0], q[1], q[2], q[3],
    ));
    let peg_mid = Vector3::from(obs.ee_pos_metres)
        - rot * Vector3::new(0.0, 0.0, mjcf::PEG_MARKER_CENTRE_FROM_TIP_METRES);
    let rim = Vector3::from(sim.data().site_xpos()[site_id(&model, "hole_top").unwrap()]);
    let band = rim - Vector3::new(0.0, 0.0, 0.5 * robot_sim::scenes::TUBE_TOP_HEIGHT_METRES);
    let red = |c: [u8; 3]| c[0] > 120 && c[1] < 60 && c[2] < 60;
    let blue = |c: [u8; 3]| c[2] > 120 && c[0] < 60 && c[1] < 80;
    for image in &images {
        let camera = CameraModel::from_mujoco(&model, sim.data(), &image.camera, w, h).unwrap();
        let peg_px = camera.project(&Point3::from(peg_mid)).unwrap();
        let band_px = camera.project(&Point3::from(band)).unwrap();
        let n_red = count(image, peg_px, 3, red);
        let n_blue = count(image, band_px, 3, blue);
        assert!(
            n_red >= 20,
            "{}: {n_red} red pixels around {peg_px:?}",
            image.camera
        );
        assert!(
            n_blue >= 10,
            "{}: {n_blue} blue pixels around {band_px:?}",
            image.camera
        );
        // The colours are specific: no red around the band, no blue around the peg.
        assert_eq!(count(image, band_px, 3, red), 0, "{}", image.camera);
        assert_eq!(count(image, peg_px, 3, blue), 0, "{}", image.camera);
    }
}

#[test]
fn every_scene_compiles_with_the_render_quality_it_is_given() {
    use robot_sim::scenes::RenderQuality;
    for scene in Scene::ALL {
        for quality in [
            RenderQuality::DEFAULT,
            RenderQuality::MUJOCO,
            RenderQuality {
                multisamples: 2,
                slices: 20,
            },
        ] {
            let model = scene.load_with(quality).unwrap();
            let q = &model.vis().quality;
            assert_eq!(
                (q.offsamples, q.numslices, q.shadowsize),
                (quality.multisamples as i32, quality.slices as i32, 0),
                "{} with {quality:?}",
                scene.name()
            );
        }
        // The default scene is the default quality's.
        let model = scene.load().unwrap();
        let q = &model.vis().quality;
        assert_eq!(
            (q.offsamples, q.numslices),
            (
                RenderQuality::DEFAULT.multisamples as i32,
                RenderQuality::DEFAULT.slices as i32
            ),
            "{}",
            scene.name()
        );
    }
}

#[test]
fn the_physics_does_not_depend_on_the_render_quality() {
    use robot_sim::mujoco_rs::prelude::*;
    use robot_sim::scenes::RenderQuality;
    let run = |quality| {
        let model = Scene::PegInHole.load_with(quality).unwrap();
        let mut data = MjData::new(model);
        data.reset_keyframe(0).unwrap();
        for _ in 0..200 {
            data.step();
        }
        data.qpos().to_vec()
    };
    assert_eq!(run(RenderQuality::DEFAULT), run(RenderQuality::MUJOCO));
}
