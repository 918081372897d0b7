//! The bus's messages as Foxglove's well-known messages: pure functions, no zenoh, no server.
//!
//! - [`raw_image`]: a camera [`Frame`] as a `foxglove.RawImage` (`rgb8`; the frame's bytes
//!   moved, not copied);
//! - [`annotations`]: one camera's tracked blobs ([`BlobObservation`]) and its part of the
//!   pixel state ([`CameraPixels`]) as `foxglove.ImageAnnotations` on that camera's image;
//! - [`arm_transforms`]: the arm's link frames from the joint angles of a [`RobotState`]
//!   (the Panda's DH kinematics, [`panda_kinematics`]) as `foxglove.FrameTransforms`;
//! - [`scene_update`]: the peg, the receptacle and the board as `foxglove.SceneUpdate`
//!   entities, where the scene truth ([`SceneTruth`]) gives them;
//! - [`crate::policy_view`]: the policy's experts as plottable numbers.
//!
//! Stamps: every message carries the stamp of the bus message it comes from
//! (`header.stamp_ns`, the frames' clock: simulation time in simulation), so that an image and
//! its annotations carry the same timestamp.

use foxglove::messages::{
    CircleAnnotation, Color, CubePrimitive, CylinderPrimitive, FrameTransform, FrameTransforms,
    ImageAnnotations, KeyValuePair, Point2, PointsAnnotation, Pose, Quaternion, RawImage,
    SceneEntity, SceneUpdate, TextAnnotation, Timestamp, Vector3, points_annotation,
};
use lfd_msg::camera::{Frame, PixelEncoding};
use lfd_msg::robot::RobotState;
use lfd_msg::sim::SceneTruth;
use lfd_msg::vision::{Blob, BlobObservation, CameraPixels, PixelStatus};
use nalgebra::{Isometry3, UnitQuaternion};
use panda_kinematics::{N_JOINTS, PANDA_DH, PEG_LENGTH_METRES, flange_from_ee};

/// The root frame of the 3-D scene: the world, in which the arm's base stands at the origin.
pub const WORLD_FRAME: &str = "world";
/// The arm's frames, parent first: the base, links 1-7, the flange and the end effector (the
/// peg's tip).
pub const ARM_FRAMES: [&str; N_JOINTS + 3] = [
    "panda_link0",
    "panda_link1",
    "panda_link2",
    "panda_link3",
    "panda_link4",
    "panda_link5",
    "panda_link6",
    "panda_link7",
    "panda_flange",
    "panda_ee",
];

/// The foxglove timestamp of `ns` nanoseconds.
pub fn timestamp(ns: u64) -> Timestamp {
    let sec = u32::try_from(ns / 1_000_000_000).unwrap_or(u32::MAX);
    Timestamp::new(sec, (ns % 1_000_000_000) as u32)
}

/// A camera frame as a `foxglove.RawImage` in the camera's frame (`frame_id` = camera name);
/// the frame's bytes move into the image (no copy).
pub fn raw_image(frame: Frame) -> RawImage {
    let (encoding, bpp) = match frame.encoding {
        PixelEncoding::Rgb8 => ("rgb8", 3),
    };
    RawImage {
        timestamp: Some(timestamp(frame.header.stamp_ns)),
        frame_id: frame.camera,
        width: frame.width,
        height: frame.height,
        encoding: encoding.to_owned(),
        step: frame.width * bpp,
        data: frame.data.into(),
    }
}

fn color(r: f64, g: f64, b: f64, a: f64) -> Color {
    Color { r, g, b, a }
}

fn kv(key: &str, value: impl ToString) -> KeyValuePair {
    KeyValuePair {
        key: key.to_owned(),
        value: value.to_string(),
    }
}

/// Colour of a blob: red (the peg's marker) or blue (the hole's).
fn blob_color(red: bool, alpha: f64) -> Color {
    if red {
        color(1.0, 0.15, 0.1, alpha)
    } else {
        color(0.1, 0.4, 1.0, alpha)
    }
}

/// Colour of a pixel-state status: green fresh, orange held, grey invalid.
pub fn status_color(status: PixelStatus) -> Color {
    match status {
        PixelStatus::Fresh => color(0.2, 0.9, 0.3, 1.0),
        PixelStatus::Held => color(1.0, 0.6, 0.0, 1.0),
        PixelStatus::Invalid => color(0.6, 0.6, 0.6, 1.0),
    }
}

/// The name of a status, as in the contract (`fresh`, `held`, `invalid`).
pub fn status_name(status: PixelStatus) -> &'static str {
    match status {
        PixelStatus::Fresh => "fresh",
        PixelStatus::Held => "held",
        PixelStatus::Invalid => "invalid",
    }
}

fn circle(blob: &Blob, red: bool, stamp: Timestamp) -> CircleAnnotation {
    // A full blob is filled; a partial one (touching the border or partly hidden) only outlined.
    let diameter = (2.0 * (blob.area_px.max(0.0) / std::f64::consts::PI).sqrt()).max(8.0);
    CircleAnnotation {
        timestamp: Some(stamp),
        position: Some(Point2 {
            x: blob.u_px,
            y: blob.v_px,
        }),
        diameter,
        thickness: if blob.partial { 1.5 } else { 3.0 },
        fill_color: Some(blob_color(red, if blob.partial { 0.0 } else { 0.45 })),
        outline_color: Some(blob_color(red, 1.0)),
        metadata: vec![
            kv("blob", if red { "red" } else { "blue" }),
            kv("partial", blob.partial),
            kv("confidence", format!("{:.3}", blob.confidence)),
        ],
    }
}

/// One camera's annotations: a circle per blob seen (red peg marker, blue hole marker; filled
/// when whole, outlined when partial), the line from the hole to the peg when both are seen,
/// and a status text with the camera's part of the pixel state (`fresh` green, `held` orange,
/// `invalid` grey; `du`/`dv`, the displacement `p_peg - p_hole` in pixels, when valid). `pixels`
/// is `None` when no pixel state names the camera (a tracker without the pixel state).
///
/// Everything a test needs is also in the metadata: the message's `frame_seq`, `stamp_ns`
/// and `camera`; each circle's `blob` and `partial`; the text's `status`, `du_px`, `dv_px`.
pub fn annotations(obs: &BlobObservation, pixels: Option<&CameraPixels>) -> ImageAnnotations {
    let stamp = timestamp(obs.header.stamp_ns);
    let mut circles = Vec::new();
    if let Some(b) = &obs.red {
        circles.push(circle(b, true, stamp));
    }
    if let Some(b) = &obs.blue {
        circles.push(circle(b, false, stamp));
    }
    let status = pixels.map(|p| p.status);
    let line_color = status.map_or(color(1.0, 1.0, 1.0, 1.0), status_color);
    let mut points = Vec::new();
    if let (Some(red), Some(blue)) = (&obs.red, &obs.blue) {
        points.push(PointsAnnotation {
            timestamp: Some(stamp),
            r#type: points_annotation::Type::LineList as i32,
            points: vec![
                Point2 {
                    x: blue.u_px,
                    y: blue.v_px,
                },
                Point2 {
                    x: red.u_px,
                    y: red.v_px,
                },
            ],
            outline_color: Some(line_color),
            outline_colors: Vec::new(),
            fill_color: None,
            thickness: 2.0,
            metadata: vec![kv("line", "hole_to_peg")],
        });
    }
    let (text, mut text_meta) = match pixels {
        Some(p) => {
            let name = status_name(p.status);
            let mut meta = vec![kv("status", name)];
            let text = match p.displacement_px {
                Some([du, dv]) => {
                    meta.push(kv("du_px", du));
                    meta.push(kv("dv_px", dv));
                    format!("{} {name} du={du:+.1} dv={dv:+.1}", obs.camera)
                }
                None => format!("{} {name}", obs.camera),
            };
            (text, meta)
        }
        None => (
            format!("{} (no pixel state)", obs.camera),
            vec![kv("status", "none")],
        ),
    };
    text_meta.push(kv("measured_ns", pixels.map_or(0, |p| p.measured_ns)));
    let texts = vec![TextAnnotation {
        timestamp: Some(stamp),
        position: Some(Point2 { x: 8.0, y: 20.0 }),
        text,
        font_size: 14.0,
        text_color: Some(status.map_or(color(1.0, 1.0, 1.0, 1.0), status_color)),
        background_color: Some(color(0.0, 0.0, 0.0, 0.6)),
        metadata: text_meta,
    }];
    ImageAnnotations {
        timestamp: Some(stamp),
        circles,
        points,
        texts,
        metadata: vec![
            kv("camera", &obs.camera),
            kv("frame_seq", obs.frame_seq),
            kv("stamp_ns", obs.header.stamp_ns),
        ],
    }
}

fn vector(v: &nalgebra::Vector3<f64>) -> Vector3 {
    Vector3 {
        x: v.x,
        y: v.y,
        z: v.z,
    }
}

fn quaternion(q: &UnitQuaternion<f64>) -> Quaternion {
    Quaternion {
        x: q.i,
        y: q.j,
        z: q.k,
        w: q.w,
    }
}

fn pose(iso: &Isometry3<f64>) -> Pose {
    Pose {
        position: Some(vector(&iso.translation.vector)),
        orientation: Some(quaternion(&iso.rotation)),
    }
}

fn transform(stamp: Timestamp, parent: &str, child: &str, iso: &Isometry3<f64>) -> FrameTransform {
    FrameTransform {
        timestamp: Some(stamp),
        parent_frame_id: parent.to_owned(),
        child_frame_id: child.to_owned(),
        translation: Some(vector(&iso.translation.vector)),
        rotation: Some(quaternion(&iso.rotation)),
    }
}

/// The arm's frames as a chain of transforms, each in its parent ([`ARM_FRAMES`]): the base in
/// the world (identity: the scenes put it at the origin), link `i` in link `i-1` (the DH
/// transform of joint `i` at `q_i`), the flange in link 7, the end effector in the flange.
/// Composed, they are `panda_kinematics::forward_kinematics` (a test checks it).
pub fn arm_transforms(state: &RobotState) -> FrameTransforms {
    let stamp = timestamp(state.header.stamp_ns);
    let mut transforms = Vec::with_capacity(ARM_FRAMES.len());
    transforms.push(transform(
        stamp,
        WORLD_FRAME,
        ARM_FRAMES[0],
        &Isometry3::identity(),
    ));
    for (i, dh) in PANDA_DH.iter().enumerate() {
        let theta = if i < N_JOINTS { state.q_rad[i] } else { 0.0 };
        transforms.push(transform(
            stamp,
            ARM_FRAMES[i],
            ARM_FRAMES[i + 1],
            &dh.transform(theta),
        ));
    }
    transforms.push(transform(
        stamp,
        ARM_FRAMES[N_JOINTS + 1],
        ARM_FRAMES[N_JOINTS + 2],
        &flange_from_ee(),
    ));
    FrameTransforms { transforms }
}

/// Display sizes of the scene's objects (metres): the tube's outer radius and height, the
/// receptacle's base plate, the board's thickness. The positions come from the scene truth;
/// these sizes only draw it.
const TUBE_OUTER_RADIUS_METRES: f64 = lfd_tasks::outcome::HOLE_RADIUS_METRES + 0.006;
const TUBE_HEIGHT_METRES: f64 = 0.08;
const RECEPTACLE_BASE_METRES: [f64; 3] = [0.1, 0.1, 0.02];
const BOARD_THICKNESS_METRES: f64 = 0.02;

fn entity(stamp: Timestamp, frame: &str, id: &str) -> SceneEntity {
    SceneEntity {
        timestamp: Some(stamp),
        frame_id: frame.to_owned(),
        id: id.to_owned(),
        frame_locked: true,
        ..Default::default()
    }
}

fn size(x: f64, y: f64, z: f64) -> Option<Vector3> {
    Some(Vector3 { x, y, z })
}

/// The scene's objects as entities: the peg in the hand (in `panda_ee`, with every scene
/// that has a peg: peg-in-hole), the receptacle (its base plate and tube, where the truth gives
/// its pose), the board (wiping, at `lfd_tasks::outcome`'s board geometry; it goes red while
/// the tip presses it).
pub fn scene_update(truth: &SceneTruth) -> SceneUpdate {
    let stamp = timestamp(truth.header.stamp_ns);
    let mut entities = Vec::new();
    if let (Some(p), Some(q)) = (truth.receptacle_pos_metres, truth.receptacle_quat_wxyz) {
        let rot =
            UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[0], q[1], q[2], q[3]));
        let at = |z: f64| {
            let offset = rot * nalgebra::Vector3::new(0.0, 0.0, z);
            Isometry3::from_parts(
                (nalgebra::Vector3::new(p[0], p[1], p[2]) + offset).into(),
                rot,
            )
        };
        let mut e = entity(stamp, WORLD_FRAME, "receptacle");
        e.cubes.push(CubePrimitive {
            pose: Some(pose(&at(0.0))),
            size: size(
                RECEPTACLE_BASE_METRES[0],
                RECEPTACLE_BASE_METRES[1],
                RECEPTACLE_BASE_METRES[2],
            ),
            color: Some(color(0.55, 0.55, 0.6, 1.0)),
        });
        let d = 2.0 * TUBE_OUTER_RADIUS_METRES;
        e.cylinders.push(CylinderPrimitive {
            pose: Some(pose(&at(
                0.5 * RECEPTACLE_BASE_METRES[2] + 0.5 * TUBE_HEIGHT_METRES
            ))),
            size: size(d, d, TUBE_HEIGHT_METRES),
            bottom_scale: 1.0,
            top_scale: 1.0,
            color: Some(color(0.05, 0.1, 0.9, 0.8)),
        });
        entities.push(e);
    }
    if truth.peg_marker_metres.is_some() || truth.rim_pos_metres.is_some() {
        let mut e = entity(stamp, ARM_FRAMES[N_JOINTS + 2], "peg");
        let d = 2.0 * 0.85 * lfd_tasks::outcome::HOLE_RADIUS_METRES;
        e.cylinders.push(CylinderPrimitive {
            pose: Some(pose(&Isometry3::translation(
                0.0,
                0.0,
                -0.5 * PEG_LENGTH_METRES,
            ))),
            size: size(d, d, PEG_LENGTH_METRES),
            bottom_scale: 1.0,
            top_scale: 1.0,
            color: Some(color(0.9, 0.1, 0.1, 1.0)),
        });
        entities.push(e);
    }
    if let Some(force) = truth.board_normal_force_newtons {
        use lfd_tasks::outcome::{
            BOARD_CENTRE_XY_METRES, BOARD_HALF_SIZE_XY_METRES, BOARD_SURFACE_Z_METRES,
        };
        let mut e = entity(stamp, WORLD_FRAME, "board");
        let pressed = force > lfd_tasks::outcome::WIPING_CRITERIA.force_threshold_newtons;
        e.cubes.push(CubePrimitive {
            pose: Some(pose(&Isometry3::translation(
                BOARD_CENTRE_XY_METRES[0],
                BOARD_CENTRE_XY_METRES[1],
                BOARD_SURFACE_Z_METRES - 0.5 * BOARD_THICKNESS_METRES,
            ))),
            size: size(
                2.0 * BOARD_HALF_SIZE_XY_METRES[0],
                2.0 * BOARD_HALF_SIZE_XY_METRES[1],
                BOARD_THICKNESS_METRES,
            ),
            color: Some(if pressed {
                color(1.0, 0.75, 0.75, 1.0)
            } else {
                color(0.97, 0.97, 0.97, 1.0)
            }),
        });
        e.metadata.push(kv("normal_force_newtons", force));
        entities.push(e);
    }
    SceneUpdate {
        deletions: Vec::new(),
        entities,
    }
}
