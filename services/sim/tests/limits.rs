//! The command limits of the contract (`lfd_msg::robot`, what controllers such as lfd-policy
//! clamp to) are the simulator's own (`robot_sim::panda`).

use lfd_msg::robot::{CommandLimit, ControlMode};
use robot_sim::panda::{DQ_MAX_RAD_PER_SEC, control};

#[test]
fn contract_limits_equal_the_simulators() {
    assert_eq!(
        ControlMode::JointVelocity.limit(),
        CommandLimit::PerValue(&DQ_MAX_RAD_PER_SEC)
    );
    assert_eq!(
        ControlMode::CartesianVelocity.limit(),
        CommandLimit::Norm(control::CARTESIAN_SPEED_MAX_METRES_PER_SEC)
    );
    assert_eq!(
        ControlMode::CartesianForce.limit(),
        CommandLimit::Norm(control::FORCE_MAX_NEWTONS)
    );
    assert_eq!(ControlMode::Hold.limit(), CommandLimit::None);
}

#[test]
fn clamping_keeps_the_direction_and_respects_each_joint() {
    let mut dq = [4.35, 0.0, -1.0, 0.0, 0.0, 0.0, 2.61];
    assert!(ControlMode::JointVelocity.limit().clamp(&mut dq));
    // Joint 1 was twice its limit: everything is halved.
    assert!((dq[0] - 2.175).abs() < 1e-12, "{dq:?}");
    assert!((dq[2] + 0.5).abs() < 1e-12, "{dq:?}");
    assert!((dq[6] - 1.305).abs() < 1e-12, "{dq:?}");
    for (v, l) in dq.iter().zip(DQ_MAX_RAD_PER_SEC) {
        assert!(v.abs() <= l + 1e-12);
    }
    let mut f = [30.0, 40.0, 0.0];
    assert!(!ControlMode::CartesianForce.limit().clamp(&mut f));
    assert_eq!(f, [30.0, 40.0, 0.0]);
    let mut f = [60.0, 80.0, 0.0];
    assert!(ControlMode::CartesianForce.limit().clamp(&mut f));
    assert!(
        (f[0] - 36.0).abs() < 1e-12 && (f[1] - 48.0).abs() < 1e-12,
        "{f:?}"
    );
}
