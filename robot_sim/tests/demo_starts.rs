//! The starts of the scripted demonstrator's demonstrations (`demonstration_start_posture`):
//! deterministic in (seed, index), each in the region its index calls for; where peg-in-hole
//! demonstrations move the receptacle (`demonstration_receptacle_target`).

use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use robot_sim::episodes::{
    DEMO_PEG_TILT_MAX_RAD, demonstration_receptacle_target, demonstration_start_posture,
};
use robot_sim::panda::PandaSim;
use robot_sim::postures::StartRegion;
use robot_sim::scenes::{
    BOARD_CENTRE_XY_METRES, BOARD_SURFACE_Z_METRES, CARRIER_START_METRES, Scene, site_id,
};

/// The tip position and the peg's tilt from pointing straight down, at posture `q`.
fn tip_and_tilt(sim: &mut PandaSim, q: &[f64; 7]) -> ([f64; 3], f64) {
    sim.set_posture(q).unwrap();
    let s = sim.robot_state();
    let [w, x, y, z] = s.ee_quat_wxyz;
    let r = UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z));
    let axis = r * Vector3::z();
    let tilt = axis.angle(&-Vector3::z());
    assert!(sim.arm_contacts().is_empty(), "start touches the scene");
    (s.ee_pos_metres, tilt)
}

#[test]
fn demonstration_starts_are_deterministic_and_differ_by_index() {
    for scene in [Scene::PegInHole, Scene::ObstacleNavigation, Scene::Wiping] {
        let a = demonstration_start_posture(scene, 7, 1).unwrap();
        let b = demonstration_start_posture(scene, 7, 1).unwrap();
        assert_eq!(a, b, "{scene:?}");
        let c = demonstration_start_posture(scene, 7, 2).unwrap();
        assert_ne!(a, c, "{scene:?}: index 1 and 2 start alike");
        let d = demonstration_start_posture(scene, 8, 1).unwrap();
        assert_ne!(a, d, "{scene:?}: seeds 7 and 8 start alike");
    }
    assert!(demonstration_start_posture(Scene::Smoke, 1, 0).is_err());
}

#[test]
fn peg_demonstrations_start_in_the_region_or_above_the_rim_every_fifth() {
    let mut sim = PandaSim::new(Scene::PegInHole, 0).unwrap();
    let model = sim.model().clone();
    let rim = sim.data().site_xpos()[site_id(&model, "hole_top").unwrap()];
    let region = StartRegion::peg_in_hole(rim);
    for index in 0..10 {
        let q = demonstration_start_posture(Scene::PegInHole, 3, index).unwrap();
        let (tip, tilt) = tip_and_tilt(&mut sim, &q);
        assert!(
            tilt <= DEMO_PEG_TILT_MAX_RAD + 1e-3,
            "index {index}: tilt {tilt}"
        );
        if index % 5 == 4 {
            let above = tip[2] - rim[2];
            assert!(
                (0.045 - 1e-3..=0.075 + 1e-3).contains(&above),
                "index {index}: {above}"
            );
            let off_axis = ((tip[0] - rim[0]).powi(2) + (tip[1] - rim[1]).powi(2)).sqrt();
            assert!(
                off_axis <= 0.03 * 2f64.sqrt() + 1e-3,
                "index {index}: {off_axis}"
            );
        } else {
            assert!(region.contains(&tip, 1e-3), "index {index}: {tip:?}");
        }
    }
}

#[test]
fn obstacle_demonstrations_start_far_then_near_the_goal() {
    let mut sim = PandaSim::new(Scene::ObstacleNavigation, 0).unwrap();
    for index in [0, 7, 8, 12] {
        let q = demonstration_start_posture(Scene::ObstacleNavigation, 5, index).unwrap();
        let (tip, _) = tip_and_tilt(&mut sim, &q);
        let (inside, outside) = if index < 8 {
            (StartRegion::obstacle_far(), StartRegion::obstacle_local())
        } else {
            (StartRegion::obstacle_local(), StartRegion::obstacle_far())
        };
        assert!(inside.contains(&tip, 1e-3), "index {index}: {tip:?}");
        assert!(!outside.contains(&tip, 0.0), "index {index}: {tip:?}");
    }
}

#[test]
fn wiping_demonstrations_start_cyclic_then_recovering_from_off_and_on_the_board() {
    let mut sim = PandaSim::new(Scene::Wiping, 0).unwrap();
    let [cx, cy] = BOARD_CENTRE_XY_METRES;
    let q = demonstration_start_posture(Scene::Wiping, 9, 0).unwrap();
    let (tip, tilt) = tip_and_tilt(&mut sim, &q);
    assert!(
        (tip[0] - (cx + 0.08)).abs() < 2e-3 && (tip[1] - cy).abs() < 2e-3,
        "{tip:?}"
    );
    let above = tip[2] - BOARD_SURFACE_Z_METRES;
    assert!((0.03 - 2e-3..=0.05 + 2e-3).contains(&above), "{above}");
    assert!(tilt < 0.01, "{tilt}");
    // Odd recoveries from off the board, even ones from just above it, off the circle.
    for seed in [9, 10] {
        for index in 1..8 {
            let q = demonstration_start_posture(Scene::Wiping, seed, index).unwrap();
            let (tip, _) = tip_and_tilt(&mut sim, &q);
            let d = ((tip[0] - cx).powi(2) + (tip[1] - cy).powi(2)).sqrt();
            let above = tip[2] - BOARD_SURFACE_Z_METRES;
            assert!(d <= 0.15 + 2e-3, "index {index}: {d}");
            let heights = if index % 2 == 1 {
                0.05..=0.12
            } else {
                assert!((d - 0.08).abs() >= 0.02 - 2e-3, "index {index}: {d}");
                0.003..=0.008
            };
            assert!(
                (heights.start() - 2e-3..=heights.end() + 2e-3).contains(&above),
                "seed {seed} index {index}: {above} m above the board"
            );
        }
    }
}

#[test]
fn every_second_peg_demonstration_moves_the_receptacle_3_to_6_cm() {
    let mut angles = Vec::new();
    for seed in 0..20 {
        for index in 0..19 {
            let t = demonstration_receptacle_target(Scene::PegInHole, seed, index);
            assert_eq!(t.is_some(), index % 2 == 1, "seed {seed} index {index}");
            let Some([x, y]) = t else { continue };
            assert_eq!(
                t,
                demonstration_receptacle_target(Scene::PegInHole, seed, index)
            );
            let (dx, dy) = (x - CARRIER_START_METRES[0], y - CARRIER_START_METRES[1]);
            let d = dx.hypot(dy);
            assert!(
                (0.03..=0.06).contains(&d),
                "seed {seed} index {index}: {d} m"
            );
            angles.push(dy.atan2(dx));
        }
    }
    // All directions: every quadrant holds some of the 180 targets.
    for q in 0..4 {
        let lo = -std::f64::consts::PI + q as f64 * std::f64::consts::FRAC_PI_2;
        let n = angles
            .iter()
            .filter(|a| (lo..lo + std::f64::consts::FRAC_PI_2).contains(*a))
            .count();
        assert!(n > 20, "quadrant {q}: {n} of {}", angles.len());
    }
    assert_ne!(
        demonstration_receptacle_target(Scene::PegInHole, 1, 1),
        demonstration_receptacle_target(Scene::PegInHole, 2, 1)
    );
    for scene in [Scene::ObstacleNavigation, Scene::Wiping] {
        assert_eq!(demonstration_receptacle_target(scene, 1, 1), None);
    }
}
