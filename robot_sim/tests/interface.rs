//! The interface a simulator service and a remote controller use: robot state vs scene truth,
//! the external wrench's sign, pushes, resets, allowed modes, episode starts.

use nalgebra::Vector3;
use robot_sim::SimError;
use robot_sim::episodes::start_posture;
use robot_sim::panda::{Command, N_JOINTS, PandaSim, RobotState, ee_pose};
use robot_sim::scenes::{BOARD_CENTRE_XY_METRES, BOARD_SURFACE_Z_METRES, Scene};

fn rotation(s: &RobotState) -> nalgebra::UnitQuaternion<f64> {
    let [w, x, y, z] = s.ee_quat_wxyz;
    nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z))
}

fn lower_to_board(sim: &mut PandaSim) {
    sim.command(Command::CartesianVelocity {
        v_metres_per_sec: [0.0, 0.0, -0.15],
    })
    .unwrap();
    for _ in 0..400 {
        if sim.robot_state().ee_pos_metres[2] < BOARD_SURFACE_Z_METRES + 0.01 {
            break;
        }
        sim.step(0.005).unwrap();
    }
    sim.command(Command::Hold).unwrap();
    sim.step(0.2).unwrap();
}

#[test]
fn pressing_down_on_the_board_reports_an_upward_external_force() {
    let mut sim = PandaSim::new(Scene::Wiping, 7).unwrap();
    lower_to_board(&mut sim);
    let free = sim.robot_state();
    assert_eq!(free.ee_force_newtons, [0.0; 3], "no contact yet");
    sim.command(Command::CartesianForce {
        force_newtons: [0.0, 0.0, -5.0],
    })
    .unwrap();
    sim.step(1.0).unwrap();
    let (mut f, mut t, mut board) = (Vector3::zeros(), Vector3::zeros(), 0.0);
    for _ in 0..100 {
        sim.step(0.005).unwrap();
        let s = sim.robot_state();
        f += Vector3::from(s.ee_force_newtons) / 100.0;
        t += Vector3::from(s.ee_torque_newton_metres) / 100.0;
        board += sim.scene_truth().board_normal_force_newtons.unwrap() / 100.0;
    }
    println!("external force {f:?} N, torque {t:?} N m, board normal force {board} N");
    // The environment pushes the robot up: +z, the size of the pressing force.
    assert!((f.z - 5.0).abs() < 0.25, "F_z = {} N", f.z);
    assert!((f.z - board).abs() < 0.05, "F_z {} vs board {board}", f.z);
    // Friction at rest is small, and the contact is at the tip: little torque about it.
    assert!(f.xy().norm() < 0.5, "{f:?}");
    assert!(t.norm() < 0.05, "{t:?}");
}

#[test]
fn robot_state_velocities_match_finite_differences() {
    let mut sim = PandaSim::new(Scene::PegInHole, 3).unwrap();
    sim.command(Command::JointVelocity {
        dq_rad_per_sec: [0.2, -0.1, 0.15, 0.2, -0.3, 0.2, 0.4],
    })
    .unwrap();
    sim.step(0.3).unwrap();
    let a = sim.robot_state();
    sim.step(0.001).unwrap();
    let b = sim.robot_state();
    let v = (Vector3::from(b.ee_pos_metres) - Vector3::from(a.ee_pos_metres)) / 0.001;
    assert!((v - Vector3::from(a.ee_vel_metres_per_sec)).norm() < 0.01 * v.norm() + 1e-3);
    let qa = rotation(&a);
    let qb = rotation(&b);
    let w = (qb * qa.inverse()).scaled_axis() / 0.001;
    let w_a = Vector3::from(a.ee_angvel_rad_per_sec);
    assert!(w.norm() > 0.1, "the tip turns");
    assert!(
        (w - w_a).norm() < 0.02 * w.norm() + 1e-3,
        "{w:?} vs {w_a:?}"
    );
}

#[test]
fn a_lateral_push_moves_the_held_tip_and_the_arm_recovers() {
    let mut sim = PandaSim::new(Scene::ObstacleNavigation, 4).unwrap();
    sim.step(0.5).unwrap();
    let before = Vector3::from(sim.robot_state().ee_pos_metres);
    sim.apply_wrench([0.0, 30.0, 0.0], [0.0; 3], 0.2).unwrap();
    assert!(sim.push_active());
    let mut largest: f64 = 0.0;
    for _ in 0..20 {
        sim.step(0.01).unwrap();
        let tip = Vector3::from(sim.robot_state().ee_pos_metres);
        largest = largest.max((tip - before).norm());
    }
    assert!(!sim.push_active(), "cleared after 0.2 s");
    assert_eq!(sim.data().xfrc_applied().iter().flatten().sum::<f64>(), 0.0);
    sim.step(2.0).unwrap();
    let after = Vector3::from(sim.robot_state().ee_pos_metres);
    println!(
        "push: largest displacement {:.2} mm, after 2 s {:.3} mm",
        largest * 1e3,
        (after - before).norm() * 1e3
    );
    assert!(
        largest > 5e-3,
        "the push moved the tip {largest} m (measured 19.6 mm)"
    );
    // Hold tracks the joint reference it had: back within 0.5 mm.
    assert!((after - before).norm() < 5e-4, "{after:?} vs {before:?}");
}

#[test]
fn invalid_pushes_are_rejected() {
    let mut sim = PandaSim::new(Scene::Wiping, 1).unwrap();
    for (f, t, d) in [
        ([f64::NAN, 0.0, 0.0], [0.0; 3], 0.1),
        ([0.0; 3], [0.0, f64::INFINITY, 0.0], 0.1),
        ([0.0; 3], [0.0; 3], f64::NAN),
        ([201.0, 0.0, 0.0], [0.0; 3], 0.1),
        ([0.0; 3], [0.0; 3], 0.0),
        ([0.0; 3], [0.0; 3], -1.0),
        ([0.0; 3], [0.0; 3], 10.5),
    ] {
        let err = sim.apply_wrench(f, t, d).unwrap_err();
        assert!(matches!(err, SimError::InvalidCommand { .. }), "{err}");
        assert!(!sim.push_active());
    }
    sim.apply_wrench([120.0, 0.0, 160.0], [1.0, 0.0, 0.0], 10.0)
        .unwrap();
}

fn run(sim: &mut PandaSim) -> Vec<RobotState> {
    let commands = [
        Command::JointVelocity {
            dq_rad_per_sec: [0.1, 0.1, -0.1, 0.2, 0.0, -0.2, 0.3],
        },
        Command::Hold,
        Command::CartesianVelocity {
            v_metres_per_sec: [0.02, -0.03, 0.01],
        },
    ];
    let mut states = vec![sim.robot_state()];
    for (i, c) in commands.iter().enumerate() {
        sim.command(*c).unwrap();
        if i == 1 {
            sim.apply_wrench([10.0, 0.0, 0.0], [0.0; 3], 0.05).unwrap();
        }
        for _ in 0..10 {
            sim.step(0.02).unwrap();
            states.push(sim.robot_state());
        }
    }
    states
}

#[test]
fn resets_are_deterministic_and_forget_the_previous_episode() {
    for scene in [Scene::PegInHole, Scene::ObstacleNavigation, Scene::Wiping] {
        let mut a = PandaSim::new(scene, 1).unwrap();
        let mut b = PandaSim::new(scene, 2).unwrap();
        a.reset(11, None).unwrap();
        b.reset(11, None).unwrap();
        assert_eq!(a.robot_state(), b.robot_state(), "{scene:?}");
        assert_eq!(a.scene_truth(), b.scene_truth(), "{scene:?}");
        let first = run(&mut a);
        assert_eq!(first, run(&mut b), "{scene:?}: same seed, same commands");
        if scene == Scene::PegInHole {
            a.set_carrier_target([0.55, 0.05]).unwrap();
            a.step(0.5).unwrap();
        }
        // Reset after an episode, against a fresh simulator's reset.
        a.reset(11, None).unwrap();
        let mut fresh = PandaSim::new(scene, 3).unwrap();
        fresh.reset(11, None).unwrap();
        assert_eq!(a.robot_state(), fresh.robot_state(), "{scene:?}");
        assert_eq!(a.scene_truth(), fresh.scene_truth(), "{scene:?}");
        assert_eq!(a.robot_state().time_secs, 0.0);
        assert_eq!(a.current_command(), Command::Hold);
        assert!(!a.push_active());
        assert_eq!(run(&mut a), first, "{scene:?}: replay after reset");
        // The posture is the scene's start for the seed, or the one given.
        assert_eq!(a.robot_state().q_rad.len(), N_JOINTS);
        a.reset(11, None).unwrap();
        assert_eq!(a.robot_state().q_rad, start_posture(scene, 11).unwrap());
        let q = start_posture(scene, 12).unwrap();
        a.reset(0, Some(q)).unwrap();
        assert_eq!(a.robot_state().q_rad, q);
        assert_eq!(a.robot_state().dq_rad_per_sec, [0.0; N_JOINTS]);
    }
}

#[test]
fn start_postures_are_deterministic_and_in_their_regions() {
    for seed in 0..4 {
        for scene in [Scene::PegInHole, Scene::ObstacleNavigation, Scene::Wiping] {
            assert_eq!(
                start_posture(scene, seed).unwrap(),
                start_posture(scene, seed).unwrap()
            );
        }
        let far = ee_pose(&start_posture(Scene::ObstacleNavigation, seed).unwrap());
        let tip: [f64; 3] = far.translation.vector.into();
        assert!(robot_sim::postures::StartRegion::obstacle_far().contains(&tip, 2e-3));
        // Wiping: off the board, 5-12 cm above it, within 15 cm of its centre, tip down.
        let q = start_posture(Scene::Wiping, seed).unwrap();
        let mut sim = PandaSim::new(Scene::Wiping, 0).unwrap();
        sim.set_posture(&q).unwrap();
        let s = sim.robot_state();
        let [cx, cy] = BOARD_CENTRE_XY_METRES;
        let [x, y, z] = s.ee_pos_metres;
        assert!(
            (x - cx).hypot(y - cy) < 0.15 + 1e-3,
            "{:?}",
            s.ee_pos_metres
        );
        let height = z - BOARD_SURFACE_Z_METRES;
        assert!((0.05 - 1e-3..0.12 + 1e-3).contains(&height), "{height}");
        assert!(sim.arm_contacts().is_empty());
        assert_eq!(sim.scene_truth().board_normal_force_newtons, Some(0.0));
        let down = rotation(&s) * Vector3::z();
        assert!(down.z < -0.999, "peg axis {down:?}");
    }
    assert!(matches!(
        start_posture(Scene::Smoke, 0),
        Err(SimError::NoArm(_))
    ));
}

#[test]
fn each_scene_allows_its_control_modes() {
    let hold = Command::Hold;
    let joint = Command::JointVelocity {
        dq_rad_per_sec: [0.0; N_JOINTS],
    };
    let cart = Command::CartesianVelocity {
        v_metres_per_sec: [0.0; 3],
    };
    let force = Command::CartesianForce {
        force_newtons: [0.0; 3],
    };
    let table = [
        (Scene::ObstacleNavigation, [true, true, false, false]),
        (Scene::PegInHole, [true, true, true, false]),
        (Scene::Wiping, [true, false, true, true]),
        (Scene::Smoke, [false; 4]),
    ];
    for (scene, allowed) in table {
        for (command, expected) in [hold, joint, cart, force].iter().zip(allowed) {
            assert_eq!(scene.allows(command), expected, "{scene:?} {command:?}");
        }
    }
}

#[test]
fn scene_truth_has_the_scene_specific_fields_only_in_its_scene() {
    let peg = PandaSim::new(Scene::PegInHole, 1).unwrap();
    let t = peg.scene_truth();
    let (marker, top) = peg.tracked_points_metres().unwrap();
    assert_eq!(t.peg_marker_metres, Some(marker.into()));
    assert_eq!(t.tube_top_metres, Some(top.into()));
    assert_eq!(t.peg_touches_receptacle, Some(false));
    let axis = Vector3::from(t.rim_axis.unwrap());
    assert!((axis.norm() - 1.0).abs() < 1e-9 && axis.z > 0.999);
    let state = peg.peg_in_hole_state().unwrap();
    let rim = Vector3::from(t.rim_pos_metres.unwrap());
    let tip = Vector3::from(peg.robot_state().ee_pos_metres);
    assert!(((tip - rim).dot(&axis) - state.tip_in_rim_frame_metres.z).abs() < 1e-12);
    assert!(t.receptacle_quat_wxyz.is_some() && t.carrier_pos_metres.is_some());
    assert!(t.board_normal_force_newtons.is_none() && !t.arm_collides());
    let wiping = PandaSim::new(Scene::Wiping, 1).unwrap().scene_truth();
    assert!(wiping.rim_pos_metres.is_none() && wiping.receptacle_pos_metres.is_none());
    assert_eq!(wiping.peg_touches_receptacle, None);
    assert_eq!(wiping.board_normal_force_newtons, Some(0.0));
}
