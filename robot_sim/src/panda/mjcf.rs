//! The MJCF of the Panda arm, generated from the DH table so that every scene embeds the same arm.
//!
//! Body `linkI` carries the DH frame `I` (joint `jointI` turns about its local z axis). Its pose in
//! its parent is the fixed part of the modified DH transform,
//! `RotX(alpha) * TransX(a) * TransZ(d)`, i.e. `pos = (a, -sin(alpha) d, cos(alpha) d)` and
//! `quat = (cos(alpha/2), sin(alpha/2), 0, 0)`; the joint's `RotZ(theta)` then acts about the
//! body's z axis through its origin (it commutes with `TransZ(d)`).
//!
//! Geometry: capsules and cylinders approximating the real link shells, masses close to Franka's
//! published link masses (inertias follow from the geom shapes), joint damping and armature, and
//! motor actuators taking joint torques (newton metres) clamped to the torque limits. All arm geoms
//! collide with each other and with the scene (contype = conaffinity = 1); adjacent links are
//! excluded explicitly. The hand (`hand`, rotated -45 degrees about the flange axis, like Franka's)
//! has closed fingers holding a peg (`peg`, red below the fingers: `peg_marker`); the site `ee` sits at the centre of the peg's tip
//! face, the site `flange` at the DH flange frame.

use super::{N_JOINTS, PANDA_DH, Q_MAX_RAD, Q_MIN_RAD, TAU_MAX_NEWTON_METRES};
use std::fmt::Write;

/// Inner radius of the peg-in-hole tube (metres): the insertion criterion's
/// ([`lfd_tasks::outcome::HOLE_RADIUS_METRES`]).
pub const HOLE_RADIUS_METRES: f64 = lfd_tasks::outcome::HOLE_RADIUS_METRES;
/// Peg radius (metres): its diameter is 15 % smaller than the hole's.
pub const PEG_RADIUS_METRES: f64 = 0.85 * HOLE_RADIUS_METRES;
pub use panda_kinematics::PEG_LENGTH_METRES;
/// Length of the peg's red part, from the tip up to just below the fingers (metres). The
/// fingers hide the rest of the peg from some views, so only this part is red: what the
/// cameras track is then never partly hidden by the hand, and its centre is
/// [`PEG_MARKER_CENTRE_FROM_TIP_METRES`] up the axis from the tip.
pub const PEG_MARKER_LENGTH_METRES: f64 = 0.038;
/// Distance from the peg tip to the centre of its red part, along the peg's axis (metres).
pub const PEG_MARKER_CENTRE_FROM_TIP_METRES: f64 = 0.5 * PEG_MARKER_LENGTH_METRES;
pub use panda_kinematics::{EE_OFFSET_METRES, HAND_YAW_RAD, flange_from_ee};

/// Joint damping (newton metre seconds per radian), per joint.
pub const JOINT_DAMPING: [f64; N_JOINTS] = [1.0, 1.0, 1.0, 1.0, 0.5, 0.5, 0.5];
/// Reflected rotor inertia (kilogram square metres), per joint.
pub const JOINT_ARMATURE: [f64; N_JOINTS] = [0.1, 0.1, 0.1, 0.1, 0.05, 0.05, 0.05];

/// Geoms of each link in its own DH frame: (MJCF geom attributes, mass in kilograms).
const LINK_GEOMS: [&[(&str, f64)]; N_JOINTS] = [
    // link1: the shoulder column below frame 1.
    &[(
        r#"type="capsule" fromto="0 0 -0.19 0 0 -0.07" size="0.06""#,
        4.97,
    )],
    // link2: joint-2 housing and the lower upper arm (along -y2, up at q = 0).
    &[
        (
            r#"type="capsule" fromto="0 0 -0.05 0 0 0.05" size="0.06""#,
            0.35,
        ),
        (
            r#"type="capsule" fromto="0 -0.07 0 0 -0.19 0" size="0.055""#,
            0.3,
        ),
    ],
    // link3: the upper arm below frame 3 and the elbow offset.
    &[
        (
            r#"type="capsule" fromto="0 0 -0.1 0 0 -0.04" size="0.055""#,
            2.5,
        ),
        (
            r#"type="capsule" fromto="0.02 0 0 0.0825 0 0" size="0.05""#,
            0.73,
        ),
    ],
    // link4: elbow housing (along z4) and the start of the forearm.
    &[
        (
            r#"type="capsule" fromto="0 0 -0.05 0 0 0.05" size="0.055""#,
            2.5,
        ),
        (
            r#"type="capsule" fromto="-0.02 0.04 0 -0.0825 0.1 0" size="0.05""#,
            1.09,
        ),
    ],
    // link5: the forearm, lying along -z5 up to the wrist.
    &[(
        r#"type="capsule" fromto="0 0 -0.25 0 0 -0.06" size="0.045""#,
        1.23,
    )],
    // link6: wrist housing (along z6) and the offset to joint 7.
    &[
        (
            r#"type="capsule" fromto="0 0 -0.04 0 0 0.04" size="0.045""#,
            1.0,
        ),
        (
            r#"type="capsule" fromto="0.02 0 0 0.088 0 0" size="0.04""#,
            0.67,
        ),
    ],
    // link7: the flange column.
    &[(
        r#"type="cylinder" fromto="0 0 -0.04 0 0 0.1" size="0.045""#,
        0.74,
    )],
];

/// Geom colour of the arm (RGBA).
const ARM_RGBA: &str = "0.92 0.92 0.92 1";
/// Geom colour of the peg's red part (RGBA): pure enough a red for an HSV tracker.
pub const PEG_RGBA: &str = "0.9 0.05 0.05 1";
/// Geom colour of the rest of the peg, between the fingers (RGBA).
const PEG_SHAFT_RGBA: &str = "0.55 0.55 0.58 1";

/// The `<default>` class `panda` used by the arm's joints and geoms.
pub fn defaults_xml() -> String {
    format!(
        r#"<default class="panda">
      <joint type="hinge" axis="0 0 1" limited="true"/>
      <geom contype="1" conaffinity="1" condim="3" friction="0.8 0.01 0.001" rgba="{ARM_RGBA}"/>
    </default>"#
    )
}

/// The arm's body tree (base `link0` and links 1-7 with the hand), for the `<worldbody>`,
/// with the base at `base_pos_metres`.
pub fn arm_xml(base_pos_metres: [f64; 3]) -> String {
    let [bx, by, bz] = base_pos_metres;
    let mut xml = String::new();
    let _ = writeln!(
        xml,
        r#"<body name="link0" childclass="panda" pos="{bx} {by} {bz}">
      <geom name="link0_geom" type="cylinder" fromto="0 0 0 0 0 0.14" size="0.07" mass="3.0"/>"#
    );
    for i in 0..N_JOINTS {
        let dh = PANDA_DH[i];
        let (s, c) = dh.alpha_rad.sin_cos();
        let (hs, hc) = (0.5 * dh.alpha_rad).sin_cos();
        let n = i + 1;
        let _ = writeln!(
            xml,
            r#"<body name="link{n}" pos="{:.9} {:.9} {:.9}" quat="{hc:.12} {hs:.12} 0 0">
      <joint name="joint{n}" range="{} {}" damping="{}" armature="{}"/>"#,
            dh.a_metres,
            -s * dh.d_metres,
            c * dh.d_metres,
            Q_MIN_RAD[i],
            Q_MAX_RAD[i],
            JOINT_DAMPING[i],
            JOINT_ARMATURE[i],
        );
        for (k, (attrs, mass)) in LINK_GEOMS[i].iter().enumerate() {
            let _ = writeln!(
                xml,
                r#"<geom name="link{n}_geom{k}" {attrs} mass="{mass}"/>"#
            );
        }
    }
    // The flange and the hand, fixed to link 7.
    let flange = PANDA_DH[N_JOINTS];
    let (hs, hc) = (0.5 * HAND_YAW_RAD).sin_cos();
    let finger_y = PEG_RADIUS_METRES + 0.008;
    let peg_centre = EE_OFFSET_METRES - 0.5 * PEG_LENGTH_METRES;
    // The red part: a visual-only sleeve 0.2 mm proud of the collision cylinder, ending
    // 0.2 mm past the tip so the tip face is red too.
    let marker_centre = EE_OFFSET_METRES + 0.0002 - PEG_MARKER_CENTRE_FROM_TIP_METRES;
    let marker_half = PEG_MARKER_CENTRE_FROM_TIP_METRES;
    let marker_radius = PEG_RADIUS_METRES + 0.0002;
    let _ = writeln!(
        xml,
        r#"<site name="flange" pos="0 0 {d}" size="0.005" rgba="0 1 0 0.5"/>
      <body name="hand" pos="0 0 {d}" quat="{hc:.12} 0 0 {hs:.12}">
        <geom name="hand_geom" type="box" pos="0 0 0.03" size="0.025 0.09 0.03" mass="0.6"/>
        <geom name="finger_left" type="box" pos="0 {finger_y:.4} 0.085" size="0.01 0.008 0.025" mass="0.02"/>
        <geom name="finger_right" type="box" pos="0 -{finger_y:.4} 0.085" size="0.01 0.008 0.025" mass="0.02"/>
        <geom name="peg" type="cylinder" pos="0 0 {peg_centre:.4}" size="{PEG_RADIUS_METRES:.4} {:.4}" mass="0.05" rgba="{PEG_SHAFT_RGBA}"/>
        <geom name="peg_marker" type="cylinder" pos="0 0 {marker_centre:.4}" size="{marker_radius:.4} {marker_half:.4}" mass="0" contype="0" conaffinity="0" rgba="{PEG_RGBA}"/>
        <site name="ee" pos="0 0 {EE_OFFSET_METRES}" size="0.004" rgba="1 1 0 1"/>
      </body>"#,
        0.5 * PEG_LENGTH_METRES,
        d = flange.d_metres,
    );
    for _ in 0..=N_JOINTS {
        xml.push_str("</body>\n");
    }
    xml
}

/// `<exclude>` pairs for adjacent bodies (their shells overlap at the joints by design).
pub fn contact_xml() -> String {
    let mut xml = String::new();
    for i in 0..N_JOINTS {
        let _ = writeln!(xml, r#"<exclude body1="link{i}" body2="link{}"/>"#, i + 1);
    }
    xml.push_str("<exclude body1=\"link7\" body2=\"hand\"/>\n");
    xml
}

/// Motor actuators `motor1..motor7` taking joint torques (newton metres), clamped to the limits.
pub fn actuator_xml() -> String {
    let mut xml = String::new();
    for (i, tau) in TAU_MAX_NEWTON_METRES.iter().enumerate() {
        let n = i + 1;
        let _ = writeln!(
            xml,
            r#"<motor name="motor{n}" joint="joint{n}" ctrllimited="true" ctrlrange="-{tau} {tau}"/>"#
        );
    }
    xml
}

/// A keyframe body for `<keyframe>`: `qpos` with the arm at `q_rad` and `rest` appended.
pub fn key_qpos(q_rad: &[f64; N_JOINTS], rest: &[f64]) -> String {
    q_rad
        .iter()
        .chain(rest.iter())
        .map(|v| format!("{v}"))
        .collect::<Vec<_>>()
        .join(" ")
}
