//! The generated Panda MJCF against the pure-Rust DH kinematics, and the scenes' contents.

use nalgebra::{Isometry3, Matrix3, Rotation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use robot_sim::mujoco_rs::prelude::*;
use robot_sim::panda::{self, N_JOINTS, PandaSim, Q_HOME_RAD, Q_MAX_RAD, Q_MIN_RAD, mjcf};
use robot_sim::scenes::{Scene, body_id, site_id};

fn configurations() -> Vec<[f64; N_JOINTS]> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let mut qs = vec![
        Q_HOME_RAD,
        [0.0; N_JOINTS],
        [0.5, -0.3, 0.7, -1.8, -0.9, 1.9, -2.0],
        Q_MIN_RAD,
        Q_MAX_RAD,
    ];
    for _ in 0..5 {
        qs.push(std::array::from_fn(|j| {
            rng.random_range(Q_MIN_RAD[j]..Q_MAX_RAD[j])
        }));
    }
    qs
}

fn pose_error(mj_pos: [f64; 3], mj_mat_row_major: [f64; 9], dh: &Isometry3<f64>) -> (f64, f64) {
    let rot = Rotation3::from_matrix_unchecked(Matrix3::from_row_slice(&mj_mat_row_major));
    let pos_err = (Vector3::from(mj_pos) - dh.translation.vector).norm();
    let ang_err = UnitQuaternion::from_rotation_matrix(&rot).angle_to(&dh.rotation);
    (pos_err, ang_err)
}

#[test]
fn mujoco_bodies_and_sites_match_the_dh_forward_kinematics() {
    let model = Scene::Wiping.load().unwrap();
    let mut data = MjData::new(model.clone());
    let links: Vec<usize> = (1..=N_JOINTS)
        .map(|i| body_id(&model, &format!("link{i}")).unwrap())
        .collect();
    let flange = site_id(&model, "flange").unwrap();
    let ee = site_id(&model, "ee").unwrap();
    for q in configurations() {
        data.qpos_mut()[..N_JOINTS].copy_from_slice(&q);
        data.forward();
        let frames = panda::forward_kinematics(&q);
        for (i, &b) in links.iter().enumerate() {
            let (dp, da) = pose_error(data.xpos()[b], data.xmat()[b], &frames[i]);
            assert!(
                dp < 1e-6 && da < 1e-6,
                "link{} at {q:?}: {dp} m, {da} rad",
                i + 1
            );
        }
        let (dp, da) = pose_error(
            data.site_xpos()[flange],
            data.site_xmat()[flange],
            &frames[N_JOINTS],
        );
        assert!(dp < 1e-6 && da < 1e-6, "flange at {q:?}: {dp} m, {da} rad");
        let (dp, da) = pose_error(
            data.site_xpos()[ee],
            data.site_xmat()[ee],
            &panda::ee_pose(&q),
        );
        assert!(dp < 1e-6 && da < 1e-6, "ee at {q:?}: {dp} m, {da} rad");
    }
}

#[test]
fn joint_limits_damping_and_actuators_come_from_the_tables() {
    let model = Scene::PegInHole.load().unwrap();
    for j in 0..N_JOINTS {
        assert_eq!(model.jnt_range()[j], [Q_MIN_RAD[j], Q_MAX_RAD[j]]);
        assert_eq!(model.dof_damping()[j], mjcf::JOINT_DAMPING[j]);
        assert_eq!(model.dof_armature()[j], mjcf::JOINT_ARMATURE[j]);
        let tau = panda::TAU_MAX_NEWTON_METRES[j];
        assert_eq!(model.actuator_ctrlrange()[j], [-tau, tau]);
    }
    // Plausible masses: the real arm with its hand weighs about 18 kg.
    let arm_mass: f64 = (body_id(&model, "link1").unwrap()..=body_id(&model, "hand").unwrap())
        .map(|b| model.body_mass()[b])
        .sum();
    assert!((15.0..21.0).contains(&arm_mass), "{arm_mass} kg");
    for b in 0..model.ffi().nbody as usize {
        let inertia = model.body_inertia()[b];
        assert!(inertia.iter().all(|v| v.is_finite() && *v >= 0.0));
    }
}

#[test]
fn peg_is_red_and_fifteen_percent_thinner_than_the_hole() {
    let model = Scene::PegInHole.load().unwrap();
    let peg = robot_sim::scenes::geom_id(&model, "peg").unwrap();
    let radius = model.geom_size()[peg][0];
    assert!((2.0 * radius - 0.85 * 2.0 * mjcf::HOLE_RADIUS_METRES).abs() < 1e-4);
    // The red part below the fingers is a visual-only sleeve over the collision cylinder.
    let marker = robot_sim::scenes::geom_id(&model, "peg_marker").unwrap();
    let rgba = model.geom_rgba()[marker];
    assert!(rgba[0] > 0.8 && rgba[1] < 0.1 && rgba[2] < 0.1, "{rgba:?}");
    assert_eq!(
        (
            model.geom_contype()[marker],
            model.geom_conaffinity()[marker]
        ),
        (0, 0)
    );
    assert!((model.geom_size()[marker][0] - radius).abs() < 5e-4);
    let shaft = model.geom_rgba()[peg];
    assert!(
        !(shaft[0] > 0.5 && shaft[1] < 0.3),
        "the part between the fingers is not red"
    );
    // The tube's walls leave an inner clearance of the hole's radius.
    let wall = robot_sim::scenes::geom_id(&model, "tube_top0").unwrap();
    let inner = model.geom_pos()[wall][0] - model.geom_size()[wall][0];
    assert!((inner - mjcf::HOLE_RADIUS_METRES).abs() < 1e-6, "{inner}");
}

#[test]
fn all_scenes_load_and_the_arm_starts_free_of_contacts() {
    for scene in Scene::ALL {
        let model = scene.load().unwrap();
        assert!(model.ffi().nbody > 1, "{}", scene.name());
        if !scene.has_arm() {
            assert!(PandaSim::new(scene, 0).is_err());
            continue;
        }
        let mut sim = PandaSim::new(scene, 0).unwrap();
        assert!(
            sim.arm_contacts().is_empty(),
            "{}: {:?}",
            scene.name(),
            sim.arm_contacts()
        );
        // The scene settles without the arm touching anything.
        sim.step(0.5).unwrap();
        assert!(
            sim.arm_contacts().is_empty(),
            "{}: {:?}",
            scene.name(),
            sim.arm_contacts()
        );
    }
}

#[test]
fn self_collision_is_detected_when_the_wrist_folds_onto_the_arm() {
    let mut sim = PandaSim::new(Scene::Wiping, 0).unwrap();
    // Elbow fully folded with the wrist turned back: the hand meets the upper arm.
    sim.set_posture(&[0.0, 0.0, 0.0, -3.0, 0.0, 0.0, 0.0])
        .unwrap();
    let contacts = sim.self_contacts();
    assert!(!contacts.is_empty(), "no self-contact in a folded posture");
    sim.set_posture(&Q_HOME_RAD).unwrap();
    assert!(sim.self_contacts().is_empty());
}

#[test]
fn peg_in_hole_scene_has_the_cameras_and_a_free_receptacle() {
    let model = Scene::PegInHole.load().unwrap();
    for cam in ["cam1", "cam2"] {
        robot_sim::camera::camera_id(&model, cam).unwrap();
    }
    let receptacle = body_id(&model, "receptacle").unwrap();
    assert_eq!(model.body_jntnum()[receptacle], 1);
    let joint = model.body_jntadr()[receptacle] as usize;
    assert_eq!(model.jnt_type()[joint], MjtJoint::mjJNT_FREE);
    let carrier = body_id(&model, "receptacle_carrier").unwrap();
    assert_eq!(model.body_jntnum()[carrier], 2);
    let joint = model.body_jntadr()[carrier] as usize;
    assert_eq!(model.jnt_type()[joint], MjtJoint::mjJNT_SLIDE);
    assert_eq!(model.vis().global.offwidth, 640);
    assert_eq!(model.vis().global.offheight, 480);
}

#[test]
fn both_cameras_see_the_peg_and_the_tube_top_at_home() {
    use robot_sim::camera::CameraModel;
    let sim = PandaSim::new(Scene::PegInHole, 0).unwrap();
    let model = sim.model();
    let tip = nalgebra::Point3::from(Vector3::from(sim.robot_state().ee_pos_metres));
    let rim_site = site_id(model, "hole_top").unwrap();
    let rim = nalgebra::Point3::from(Vector3::from(sim.data().site_xpos()[rim_site]));
    for cam in ["cam1", "cam2"] {
        let camera = CameraModel::from_mujoco(model, sim.data(), cam, 320, 240).unwrap();
        for (what, point) in [("peg tip", tip), ("rim", rim)] {
            let px = camera.project(&point).unwrap();
            assert!(camera.in_image(px), "{cam}: {what} at {px:?}");
            // Not at the border: a tracked blob needs room around it.
            assert!(
                px[0] > 20.0 && px[0] < 300.0 && px[1] > 20.0 && px[1] < 220.0,
                "{cam}: {what} {px:?}"
            );
        }
    }
}
