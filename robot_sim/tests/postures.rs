//! Seeded initial postures: deterministic, and every one valid when checked independently.

use nalgebra::Point3;
use robot_sim::camera::CameraModel;
use robot_sim::panda::{self, PandaSim};
use robot_sim::postures::{PostureSampler, StartRegion};
use robot_sim::scenes::{Scene, site_id};

#[test]
fn peg_in_hole_postures_are_deterministic_and_valid() {
    let a = PostureSampler::peg_in_hole(11)
        .unwrap()
        .sample_n(12)
        .unwrap();
    let b = PostureSampler::peg_in_hole(11)
        .unwrap()
        .sample_n(12)
        .unwrap();
    assert_eq!(a, b);
    let c = PostureSampler::peg_in_hole(12)
        .unwrap()
        .sample_n(1)
        .unwrap();
    assert_ne!(a[0], c[0]);
    // Independent check in a fresh simulator.
    let mut sim = PandaSim::new(Scene::PegInHole, 0).unwrap();
    let model = sim.model().clone();
    let rim = sim.data().site_xpos()[site_id(&model, "hole_top").unwrap()];
    let cams: Vec<CameraModel> = ["cam1", "cam2"]
        .iter()
        .map(|c| CameraModel::from_mujoco(&model, sim.data(), c, 320, 240).unwrap())
        .collect();
    let mut spread = 0.0f64;
    for p in &a {
        assert!(panda::within_limits(&p.q_rad));
        sim.set_posture(&p.q_rad).unwrap();
        assert!(sim.arm_contacts().is_empty(), "{p:?}");
        let tip = sim.robot_state().ee_pos_metres;
        assert!((tip[0] - p.tip_metres[0]).abs() < 1e-9);
        let above = tip[2] - rim[2];
        assert!((0.045..=0.19).contains(&above), "{above} m above the rim");
        assert!((tip[0] - rim[0]).abs() < 0.11 && (tip[1] - rim[1]).abs() < 0.11);
        // The peg points down within the sampled tilt.
        let q = sim.robot_state().ee_quat_wxyz;
        let rot = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            q[0], q[1], q[2], q[3],
        ));
        assert!((rot * nalgebra::Vector3::z()).z < -0.99);
        for cam in &cams {
            for point in [tip, rim] {
                let px = cam.project(&Point3::from(point)).unwrap();
                assert!(cam.in_image(px), "{} {px:?}", cam.name);
            }
        }
        spread = spread.max((tip[0] - a[0].tip_metres[0]).abs());
    }
    assert!(spread > 0.02, "postures are spread out ({spread} m)");
}

#[test]
fn obstacle_far_postures_are_deterministic_and_valid() {
    let region = StartRegion::obstacle_far();
    let a = PostureSampler::obstacle(region, 3)
        .unwrap()
        .sample_n(8)
        .unwrap();
    let b = PostureSampler::obstacle(region, 3)
        .unwrap()
        .sample_n(8)
        .unwrap();
    assert_eq!(a, b);
    let mut sim = PandaSim::new(Scene::ObstacleNavigation, 0).unwrap();
    for p in &a {
        assert!(panda::within_limits(&p.q_rad));
        sim.set_posture(&p.q_rad).unwrap();
        assert!(sim.arm_contacts().is_empty());
        let tip = sim.robot_state().ee_pos_metres;
        assert!(region.contains(&tip, 1e-3), "{tip:?}");
        // The far side of the pillars (they stand at y = 0.02 and y = -0.1).
        assert!(tip[1] > 0.2);
    }
}
