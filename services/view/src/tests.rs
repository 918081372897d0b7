//! Unit tests of the conversions, the uncertainty summary, the viewer's pairing of detections
//! with the pixel state, and the export (through the SDK's MCAP writer, read back with `mcap`).

use crate::convert::{self, ARM_FRAMES};
use crate::policy_view::PolicyView;
use crate::viewer::{Handled, Route, Viewer, route};
use foxglove::Decode;
use foxglove::messages::{FrameTransforms, ImageAnnotations, RawImage};
use lfd_msg::camera::{Frame, PixelEncoding};
use lfd_msg::policy::{CommandGaussian, ExpertOutput, PolicyOutput};
use lfd_msg::robot::{ControlMode, RobotState};
use lfd_msg::vision::{Blob, BlobObservation, CameraPixels, PixelState, PixelStatus};
use lfd_msg::{ClockKind, Header};
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use std::collections::BTreeMap;

fn header(source: &str, seq: u64, stamp_ns: u64) -> Header {
    Header::new(source, seq, stamp_ns, ClockKind::Sim)
}

fn blob(u: f64, v: f64, partial: bool) -> Blob {
    Blob {
        u_px: u,
        v_px: v,
        area_px: 100.0,
        confidence: 0.9,
        partial,
    }
}

fn blobs(camera: &str, seq: u64, stamp_ns: u64) -> BlobObservation {
    BlobObservation {
        header: header("vision", seq, stamp_ns),
        camera: camera.into(),
        frame_seq: seq,
        red: Some(blob(110.0, 60.0, false)),
        blue: Some(blob(100.0, 80.0, true)),
    }
}

fn pixels(status: PixelStatus, d: Option<[f64; 2]>, frame_ns: u64) -> CameraPixels {
    CameraPixels {
        displacement_px: d,
        status,
        measured_ns: frame_ns,
        frame_ns,
    }
}

fn pixel_state(seq: u64, stamp_ns: u64, frame_ns: [u64; 2]) -> PixelState {
    PixelState {
        header: header("vision", seq, stamp_ns),
        cameras: ["cam1".into(), "cam2".into()],
        pixels: [
            pixels(PixelStatus::Fresh, Some([10.0, -20.0]), frame_ns[0]),
            pixels(PixelStatus::Held, Some([3.0, 4.0]), frame_ns[1]),
        ],
        x_px: Some([10.0, -20.0, 3.0, 4.0]),
    }
}

fn robot_state(q: [f64; 7], stamp_ns: u64) -> RobotState {
    RobotState {
        header: header("sim", 0, stamp_ns),
        tick: 1,
        mode: ControlMode::JointVelocity,
        q_rad: q,
        dq_rad_per_sec: [0.0; 7],
        tau_newton_metres: [0.0; 7],
        ee_pos_metres: [0.4, 0.0, 0.3],
        ee_quat_wxyz: [1.0, 0.0, 0.0, 0.0],
        ee_vel_metres_per_sec: [0.0; 3],
        ee_angvel_rad_per_sec: [0.0; 3],
        ee_force_newtons: [0.0; 3],
        ee_torque_newton_metres: [0.0; 3],
        command_clamped: false,
        torque_saturated: false,
        at_position_limit: false,
        watchdog_hold: false,
    }
}

fn frame(camera: &str, seq: u64, stamp_ns: u64) -> Frame {
    let (w, h) = (4u32, 3u32);
    let data: Vec<u8> = (0..w * h * 3).map(|i| i as u8).collect();
    Frame::rgb8(header("sim", seq, stamp_ns), camera, w, h, data).expect("a valid frame")
}

fn gaussian(mean: Vec<f64>, precision_diag: &[f64]) -> CommandGaussian {
    let n = precision_diag.len();
    let mut precision = vec![0.0; n * n];
    for (i, p) in precision_diag.iter().enumerate() {
        precision[i * n + i] = *p;
    }
    CommandGaussian { mean, precision }
}

fn policy_output(experts: Vec<(&str, CommandGaussian)>, fused: CommandGaussian) -> PolicyOutput {
    PolicyOutput {
        header: header("policy", 0, 5_000_000),
        tick: 5,
        task: "peg_in_hole".into(),
        combination: "im+cs".into(),
        model_version: 1,
        calibration_version: 1,
        mode: ControlMode::CartesianVelocity,
        command: fused.mean.clone(),
        safe_reason: None,
        fused: Some(fused),
        experts: experts
            .into_iter()
            .map(|(name, gaussian)| ExpertOutput {
                name: name.into(),
                gaussian,
            })
            .collect(),
        compute_ns: 1_500_000,
    }
}

fn iso(t: &FrameTransforms, child: &str) -> Isometry3<f64> {
    let f = t
        .transforms
        .iter()
        .find(|f| f.child_frame_id == child)
        .unwrap_or_else(|| panic!("no transform to {child}"));
    let p = f.translation.as_ref().expect("translation");
    let q = f.rotation.as_ref().expect("rotation");
    Isometry3::from_parts(
        Translation3::new(p.x, p.y, p.z),
        UnitQuaternion::from_quaternion(Quaternion::new(q.w, q.x, q.y, q.z)),
    )
}

#[test]
fn the_arm_transforms_compose_to_the_forward_kinematics() {
    let q = [0.3, -0.5, 0.2, -2.0, 0.1, 1.6, 0.7];
    let tf = convert::arm_transforms(&robot_state(q, 42));
    assert_eq!(tf.transforms.len(), ARM_FRAMES.len());
    // Each transform's parent is the previous frame's child: one chain from the world.
    assert_eq!(tf.transforms[0].parent_frame_id, "world");
    for w in tf.transforms.windows(2) {
        assert_eq!(w[1].parent_frame_id, w[0].child_frame_id);
    }
    let fk = panda_kinematics::forward_kinematics(&q);
    let mut world_from = Isometry3::identity();
    for (i, name) in ARM_FRAMES.iter().enumerate() {
        world_from *= iso(&tf, name);
        if (1..=8).contains(&i) {
            let expected = fk[i - 1];
            assert!(
                (world_from.translation.vector - expected.translation.vector).norm() < 1e-9,
                "{name}: {world_from} vs {expected}"
            );
            assert!(
                world_from.rotation.angle_to(&expected.rotation) < 1e-9,
                "{name}"
            );
        }
    }
    let ee = panda_kinematics::ee_pose(&q);
    assert!((world_from.translation.vector - ee.translation.vector).norm() < 1e-9);
    assert_eq!(tf.transforms[0].timestamp.unwrap().total_nanos(), 42);
}

fn meta<'a>(m: &'a [foxglove::messages::KeyValuePair], key: &str) -> Option<&'a str> {
    m.iter().find(|k| k.key == key).map(|k| k.value.as_str())
}

#[test]
fn annotations_mark_each_blob_and_the_camera_status() {
    let obs = blobs("cam1", 7, 1_000);
    let p = pixels(PixelStatus::Fresh, Some([10.0, -20.0]), 1_000);
    let a = convert::annotations(&obs, Some(&p));
    assert_eq!(a.timestamp.unwrap().total_nanos(), 1_000);
    assert_eq!(meta(&a.metadata, "frame_seq"), Some("7"));
    assert_eq!(a.circles.len(), 2);
    let red = &a.circles[0];
    assert_eq!(meta(&red.metadata, "blob"), Some("red"));
    assert_eq!(meta(&red.metadata, "partial"), Some("false"));
    assert_eq!(
        red.position.as_ref().map(|p| (p.x, p.y)),
        Some((110.0, 60.0))
    );
    assert!(
        red.fill_color.as_ref().unwrap().a > 0.0,
        "a whole blob is filled"
    );
    let blue = &a.circles[1];
    assert_eq!(meta(&blue.metadata, "blob"), Some("blue"));
    assert_eq!(meta(&blue.metadata, "partial"), Some("true"));
    assert_eq!(
        blue.fill_color.as_ref().unwrap().a,
        0.0,
        "a partial blob is outlined"
    );
    assert!(blue.thickness < red.thickness);
    // The line from the hole to the peg.
    let line = &a.points[0].points;
    assert_eq!(
        (line[0].x, line[0].y, line[1].x, line[1].y),
        (100.0, 80.0, 110.0, 60.0)
    );
    let text = &a.texts[0];
    assert_eq!(meta(&text.metadata, "status"), Some("fresh"));
    assert_eq!(meta(&text.metadata, "du_px"), Some("10"));
    assert_eq!(meta(&text.metadata, "dv_px"), Some("-20"));
    assert!(text.text.contains("fresh"), "{}", text.text);
    // Held and invalid are drawn differently from fresh and from each other.
    let held = convert::annotations(
        &obs,
        Some(&pixels(PixelStatus::Held, Some([1.0, 1.0]), 1_000)),
    );
    let invalid = convert::annotations(&obs, Some(&pixels(PixelStatus::Invalid, None, 1_000)));
    assert_eq!(meta(&held.texts[0].metadata, "status"), Some("held"));
    assert_eq!(meta(&invalid.texts[0].metadata, "status"), Some("invalid"));
    assert_eq!(meta(&invalid.texts[0].metadata, "du_px"), None);
    let colors: Vec<_> = [&a, &held, &invalid]
        .iter()
        .map(|x| {
            let c = x.texts[0].text_color.as_ref().unwrap();
            (
                (c.r * 100.0) as i32,
                (c.g * 100.0) as i32,
                (c.b * 100.0) as i32,
            )
        })
        .collect();
    assert!(colors[0] != colors[1] && colors[1] != colors[2] && colors[0] != colors[2]);
}

#[test]
fn raw_images_keep_size_encoding_and_bytes() {
    let f = frame("cam2", 3, 9_000);
    let img = convert::raw_image(f.clone());
    assert_eq!((img.width, img.height, img.step), (4, 3, 12));
    assert_eq!(img.encoding, "rgb8");
    assert_eq!(img.frame_id, "cam2");
    assert_eq!(&img.data[..], &f.data[..]);
    assert_eq!(f.encoding, PixelEncoding::Rgb8);
}

#[test]
fn policy_view_std_logdet_and_shares_follow_the_precisions() {
    // Diagonal precisions: the fused precision is their sum, each share the ratio.
    let im = gaussian(vec![1.0, 0.0], &[4.0, 1.0]);
    let cs = gaussian(vec![0.0, 2.0], &[1.0, 3.0]);
    let fused = gaussian(vec![0.8, 1.5], &[5.0, 4.0]);
    let v = PolicyView::of(&policy_output(vec![("im", im), ("cs", cs)], fused));
    let im = &v.experts["im"];
    let std = im.std.as_ref().unwrap();
    assert!((std[0] - 0.5).abs() < 1e-12 && (std[1] - 1.0).abs() < 1e-12);
    assert!((im.logdet_cov.unwrap() + 4.0f64.ln()).abs() < 1e-12);
    assert!((im.trace_cov.unwrap() - 1.25).abs() < 1e-12);
    // share = tr(Λ̄⁻¹ Λ_im) / 2 = (4/5 + 1/4) / 2.
    assert!((im.share.unwrap() - (0.8 + 0.25) / 2.0).abs() < 1e-12);
    let cs = &v.experts["cs"];
    assert!((im.share.unwrap() + cs.share.unwrap() - 1.0).abs() < 1e-12);
    assert!((v.fused.as_ref().unwrap().share.unwrap() - 1.0).abs() < 1e-12);
    assert_eq!(v.mode, "cartesian_velocity");
    assert!((v.compute_ms - 1.5).abs() < 1e-12);
}

#[test]
fn policy_view_of_a_precision_without_covariance_is_null_not_infinite() {
    // An expert with no opinion along the second dimension.
    let oc = gaussian(vec![0.0, 0.0], &[2.0, 0.0]);
    let im = gaussian(vec![1.0, 1.0], &[1.0, 1.0]);
    let fused = gaussian(vec![0.3, 1.0], &[3.0, 1.0]);
    let v = PolicyView::of(&policy_output(vec![("im", im), ("oc", oc)], fused));
    let oc = &v.experts["oc"];
    assert_eq!(
        (oc.std.clone(), oc.logdet_cov, oc.trace_cov),
        (None, None, None)
    );
    let total = oc.share.unwrap() + v.experts["im"].share.unwrap();
    assert!((total - 1.0).abs() < 1e-12);
    // It serialises (JSON has no infinities).
    let json = serde_json::to_string(&v).unwrap();
    assert!(json.contains("\"logdet_cov\":null"), "{json}");
}

#[test]
fn keys_route_to_their_views() {
    assert_eq!(
        route("lfd", "lfd/camera/cam1/frame"),
        Some(Route::Frame("cam1".into()))
    );
    assert_eq!(
        route("lfd", "lfd/vision/cam2/blobs"),
        Some(Route::Blobs("cam2".into()))
    );
    assert_eq!(
        route("lfd", "lfd/vision/pixel_state"),
        Some(Route::PixelState)
    );
    assert_eq!(route("a/b", "a/b/robot/state"), Some(Route::RobotState));
    assert_eq!(
        route("lfd", "lfd/health/sim"),
        Some(Route::Health("sim".into()))
    );
    assert_eq!(route("lfd", "lfd/robot/command"), Some(Route::Other));
    assert_eq!(route("lfd", "lfd/no/such/key"), None);
    assert_eq!(route("lfd", "other/robot/state"), None);
}

/// Runs `feed` on a viewer whose context writes an MCAP file, and returns each topic's
/// messages (log time, bytes) and each channel's (encoding, schema name, schema encoding).
type Channels = BTreeMap<String, (String, String, String)>;
type Messages = BTreeMap<String, Vec<(u64, Vec<u8>)>>;

fn read_mcap(path: &std::path::Path) -> (Channels, Messages) {
    let bytes = std::fs::read(path).unwrap();
    let mut channels = Channels::new();
    let mut messages = Messages::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let schema = m.channel.schema.as_ref();
        channels.insert(
            m.channel.topic.clone(),
            (
                m.channel.message_encoding.clone(),
                schema.map(|s| s.name.clone()).unwrap_or_default(),
                schema.map(|s| s.encoding.clone()).unwrap_or_default(),
            ),
        );
        messages
            .entry(m.channel.topic.clone())
            .or_default()
            .push((m.log_time, m.data.into_owned()));
    }
    (channels, messages)
}

fn viewer_to_mcap(path: &std::path::Path, feed: impl FnOnce(&mut Viewer)) -> (Channels, Messages) {
    let ctx = foxglove::Context::new();
    let writer = ctx.mcap_writer().create_new_buffered_file(path).unwrap();
    let mut viewer = Viewer::new(&ctx, "lfd").unwrap();
    feed(&mut viewer);
    writer.close().unwrap();
    read_mcap(path)
}

fn enc<T: serde::Serialize + lfd_msg::Validate>(m: &T) -> Vec<u8> {
    lfd_msg::encode(m).unwrap()
}

#[test]
fn detections_are_annotated_once_per_frame_with_the_pixel_state_of_that_frame() {
    let dir = tempdir("pairing");
    let (channels, messages) = viewer_to_mcap(&dir.join("v.mcap"), |v| {
        // Frame 1: blobs first, then the state including both cameras' frame 1.
        v.handle(
            "lfd/vision/cam1/blobs",
            &enc(&blobs("cam1", 1, 100)),
            Some(1),
        )
        .unwrap();
        v.handle(
            "lfd/vision/cam2/blobs",
            &enc(&blobs("cam2", 1, 100)),
            Some(2),
        )
        .unwrap();
        v.handle(
            "lfd/vision/pixel_state",
            &enc(&pixel_state(1, 100, [100, 100])),
            Some(3),
        )
        .unwrap();
        // The same state again (or another state of the same frames): no second annotation.
        v.handle(
            "lfd/vision/pixel_state",
            &enc(&pixel_state(2, 100, [100, 100])),
            Some(4),
        )
        .unwrap();
        // Frame 2: the state of cam1's frame 2 comes first, then cam1's blobs.
        v.handle(
            "lfd/vision/pixel_state",
            &enc(&pixel_state(3, 200, [200, 100])),
            Some(5),
        )
        .unwrap();
        v.handle(
            "lfd/vision/cam1/blobs",
            &enc(&blobs("cam1", 2, 200)),
            Some(6),
        )
        .unwrap();
        // A frame, a robot state, a command the view does not show.
        v.handle(
            "lfd/camera/cam1/frame",
            &enc(&frame("cam1", 2, 200)),
            Some(7),
        )
        .unwrap();
        v.handle(
            "lfd/robot/state",
            &enc(&robot_state([0.1; 7], 200)),
            Some(8),
        )
        .unwrap();
        let cmd = lfd_msg::robot::RobotCommand {
            header: header("policy", 0, 200),
            tick: 1,
            mode: ControlMode::Hold,
            values: vec![],
        };
        assert_eq!(
            v.handle("lfd/robot/command", &enc(&cmd), Some(9)).unwrap(),
            Handled::Skipped
        );
        // Bad input: an error naming the key, nothing logged.
        let err = v
            .handle("lfd/vision/pixel_state", b"\xff\x00", Some(10))
            .unwrap_err();
        assert!(
            err.to_string().starts_with("`lfd/vision/pixel_state`"),
            "{err}"
        );
        assert!(v.handle("lfd/nope", b"", None).is_err());
    });
    let status = |m: &(u64, Vec<u8>)| {
        let a = ImageAnnotations::decode(&m.1[..]).unwrap();
        let s = meta(&a.texts[0].metadata, "status").unwrap().to_owned();
        (a.timestamp.unwrap().total_nanos(), s)
    };
    let cam1: Vec<_> = messages["/camera/cam1/annotations"]
        .iter()
        .map(status)
        .collect();
    let cam2: Vec<_> = messages["/camera/cam2/annotations"]
        .iter()
        .map(status)
        .collect();
    // Before the first state names the cameras, a detection is annotated alone (`none`); the
    // state of its frame annotates it again; each frame once with its state.
    let s = |t: u64, x: &str| (t, x.to_owned());
    assert_eq!(cam1, vec![s(100, "none"), s(100, "fresh"), s(200, "fresh")]);
    assert_eq!(cam2, vec![s(100, "none"), s(100, "held")]);
    let cam1 = &messages["/camera/cam1/annotations"];
    let cam2 = &messages["/camera/cam2/annotations"];
    let a = ImageAnnotations::decode(&cam1[2].1[..]).unwrap();
    assert_eq!(a.timestamp.unwrap().total_nanos(), 200);
    assert_eq!(meta(&a.texts[0].metadata, "status"), Some("fresh"));
    let b = ImageAnnotations::decode(&cam2[1].1[..]).unwrap();
    assert_eq!(meta(&b.texts[0].metadata, "status"), Some("held"));
    assert_eq!(meta(&b.texts[0].metadata, "du_px"), Some("3"));
    let img = RawImage::decode(&messages["/camera/cam1/image"][0].1[..]).unwrap();
    assert_eq!(
        (img.width, img.height, img.encoding.as_str()),
        (4, 3, "rgb8")
    );
    assert_eq!(messages["/camera/cam1/image"][0].0, 7, "the log time given");
    let tf = FrameTransforms::decode(&messages["/tf"][0].1[..]).unwrap();
    assert_eq!(tf.transforms.len(), ARM_FRAMES.len());
    assert_eq!(
        channels["/camera/cam1/image"],
        (
            "protobuf".into(),
            "foxglove.RawImage".into(),
            "protobuf".into()
        )
    );
    assert_eq!(
        channels["/pixel_state"],
        ("json".into(), "PixelState".into(), "jsonschema".into())
    );
    assert_eq!(
        messages["/pixel_state"].len(),
        3,
        "the bad one is not logged"
    );
    let _ = std::fs::remove_dir_all(dir);
}

fn tempdir(tag: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("lfd-view-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn an_export_keeps_every_raw_channel_and_adds_the_views() {
    use lfd_recorder::writer::RecordingWriter;
    let dir = tempdir("export");
    let input = dir.join("in.mcap");
    let mut w = RecordingWriter::create(&input, "rec/x", Default::default()).unwrap();
    let wall = 1_766_000_000_000_000_000u64;
    let msgs: Vec<(&str, Vec<u8>)> = vec![
        ("rec/x/camera/cam1/frame", enc(&frame("cam1", 0, 100))),
        ("rec/x/vision/cam1/blobs", enc(&blobs("cam1", 0, 100))),
        (
            "rec/x/vision/pixel_state",
            enc(&pixel_state(0, 100, [100, 0])),
        ),
        ("rec/x/robot/state", enc(&robot_state([0.2; 7], 100))),
        (
            "rec/x/policy/output",
            enc(&policy_output(
                vec![("im", gaussian(vec![1.0; 3], &[1.0; 3]))],
                gaussian(vec![1.0; 3], &[1.0; 3]),
            )),
        ),
    ];
    for (i, (key, bytes)) in msgs.iter().enumerate() {
        w.write(key, bytes, wall + i as u64).unwrap();
    }
    w.finish().unwrap();
    let output = dir.join("out.mcap");
    // The prefix comes from the recording's channel metadata (here not the default `lfd`).
    let summary = crate::export::export(&input, &output, None).unwrap();
    assert_eq!((summary.read, summary.raw), (5, 5));
    assert!(summary.rejected.is_empty(), "{:?}", summary.rejected);
    let (channels, messages) = read_mcap(&output);
    // The raw channels as they were, byte for byte, at the recorder's receive times.
    for (i, (key, bytes)) in msgs.iter().enumerate() {
        assert_eq!(channels[*key].0, "cbor", "{key}");
        assert_eq!(channels[*key].2, "jsonschema", "{key}");
        assert_eq!(
            messages[*key],
            vec![(wall + i as u64, bytes.clone())],
            "{key}"
        );
    }
    assert_eq!(channels["rec/x/robot/state"].1, "RobotState");
    // Beside them, the view.
    for topic in ["/camera/cam1/image", "/tf", "/policy", "/pixel_state"] {
        assert_eq!(messages[topic].len(), 1, "{topic}");
    }
    // The detection alone (before the state), then with the state of its frame.
    assert_eq!(messages["/camera/cam1/annotations"].len(), 2);
    let policy: serde_json::Value = serde_json::from_slice(&messages["/policy"][0].1).unwrap();
    assert_eq!(policy["experts"]["im"]["share"], 1.0);
    // An existing output is refused, a missing input named.
    let again = crate::export::export(&input, &output, None).unwrap_err();
    assert!(again.to_string().contains("exists"), "{again}");
    let missing =
        crate::export::export(&dir.join("none.mcap"), &dir.join("x.mcap"), None).unwrap_err();
    assert!(missing.to_string().contains("none.mcap"), "{missing}");
    let _ = std::fs::remove_dir_all(dir);
}

/// The topics and message paths the layout file names, each checked against what the view
/// serves: a topic of [`crate::viewer::CHANNELS`] (with a camera or service name in place of
/// the placeholder), and for `/policy` a path into the JSON of a real [`PolicyView`].
#[test]
fn the_foxglove_layout_names_only_served_topics_and_fields() {
    let layout: serde_json::Value =
        serde_json::from_str(include_str!("../../../deploy/foxglove/lfd.json")).unwrap();
    let served = |topic: &str| {
        crate::viewer::CHANNELS.iter().any(|(pattern, _, _)| {
            let p: Vec<&str> = pattern.split('/').collect();
            let t: Vec<&str> = topic.split('/').collect();
            p.len() == t.len()
                && p.iter()
                    .zip(&t)
                    .all(|(p, t)| p == t || (p.starts_with('{') && !t.is_empty()))
        })
    };
    let view = serde_json::to_value(PolicyView::of(&policy_output(
        ["im", "cs", "oc"]
            .map(|n| (n, gaussian(vec![0.0; 3], &[1.0; 3])))
            .to_vec(),
        gaussian(vec![0.0; 3], &[3.0; 3]),
    )))
    .unwrap();
    let mut topics = Vec::new();
    let mut paths = Vec::new();
    for (id, panel) in layout["configById"].as_object().unwrap() {
        if let Some(image) = panel.get("imageMode") {
            if let Some(t) = image.get("imageTopic").and_then(|t| t.as_str()) {
                topics.push(t.to_owned());
            }
            if let Some(a) = image.get("annotations").and_then(|a| a.as_object()) {
                topics.extend(a.keys().cloned());
            }
        }
        if let Some(t) = panel.get("topics").and_then(|t| t.as_object()) {
            topics.extend(t.keys().cloned());
        }
        if let Some(p) = panel.get("topicPath") {
            topics.push(p.as_str().unwrap().to_owned());
        }
        for p in panel
            .get("paths")
            .and_then(|p| p.as_array())
            .into_iter()
            .flatten()
        {
            paths.push((id.clone(), p["value"].as_str().unwrap().to_owned()));
        }
    }
    assert!(topics.len() >= 6, "{topics:?}");
    for t in &topics {
        assert!(
            served(t),
            "the layout names {t}, which the view does not serve"
        );
    }
    assert!(paths.len() >= 6, "{paths:?}");
    for (id, path) in &paths {
        let rest = path
            .strip_prefix("/policy.")
            .unwrap_or_else(|| panic!("{id}: {path} is not a /policy path"));
        let mut v = &view;
        for part in rest.split('.') {
            let (name, index) = match part.split_once('[') {
                Some((n, i)) => (n, Some(i.trim_end_matches(']').parse::<usize>().unwrap())),
                None => (part, None),
            };
            v = &v[name];
            if let Some(i) = index {
                v = &v[i];
            }
        }
        assert!(v.is_number(), "{id}: {path} is {v} in a PolicyView");
    }
}

#[test]
fn a_source_is_watched_only_while_a_sink_subscribes_to_its_channels() {
    let ctx = foxglove::Context::new();
    let mut viewer = Viewer::new(&ctx, "lfd").unwrap();
    let watch = viewer.sink_watch();
    viewer.create_channels(&["cam1", "cam2"]).unwrap();
    for source in crate::viewer::Source::ALL {
        assert!(!watch.watched(source), "no sink yet: {source:?}");
    }
    // Without a sink a frame is not decoded: even garbage passes as nothing logged.
    assert_eq!(
        viewer
            .handle("lfd/camera/cam1/frame", b"not cbor", None)
            .unwrap(),
        Handled::Logged(0)
    );
    let dir = tempdir("watch");
    let writer = ctx
        .mcap_writer()
        .create_new_buffered_file(dir.join("w.mcap"))
        .unwrap();
    for source in crate::viewer::Source::ALL {
        assert!(
            watch.watched(source),
            "an MCAP writer subscribes to every channel: {source:?}"
        );
    }
    assert!(
        viewer
            .handle("lfd/camera/cam1/frame", b"not cbor", None)
            .is_err()
    );
    writer.close().unwrap();
    assert!(
        !watch.watched(crate::viewer::Source::Frames),
        "the writer closed"
    );
    let _ = std::fs::remove_dir_all(dir);
}

fn truth(scene: &str) -> lfd_msg::sim::SceneTruth {
    lfd_msg::sim::SceneTruth {
        header: header("sim", 0, 77),
        scene: scene.into(),
        episode: 1,
        tick: 0,
        arm_collision: false,
        rim_pos_metres: None,
        rim_axis: None,
        receptacle_pos_metres: None,
        receptacle_quat_wxyz: None,
        carrier_pos_metres: None,
        peg_marker_metres: None,
        tube_top_metres: None,
        peg_touches_receptacle: None,
        board_normal_force_newtons: None,
    }
}

#[test]
fn the_scene_shows_what_the_truth_gives() {
    // Peg-in-hole: the receptacle at its pose, the peg in the hand.
    let mut t = truth("peg_in_hole");
    t.receptacle_pos_metres = Some([0.5, 0.1, 0.02]);
    let half = std::f64::consts::FRAC_PI_4;
    t.receptacle_quat_wxyz = Some([half.cos(), 0.0, 0.0, half.sin()]);
    t.peg_marker_metres = Some([0.5, 0.1, 0.2]);
    let u = convert::scene_update(&t);
    let ids: Vec<&str> = u.entities.iter().map(|e| e.id.as_str()).collect();
    assert_eq!(ids, ["receptacle", "peg"]);
    let receptacle = &u.entities[0];
    assert_eq!(receptacle.frame_id, "world");
    let base = receptacle.cubes[0].pose.as_ref().unwrap();
    let p = base.position.as_ref().unwrap();
    assert_eq!((p.x, p.y, p.z), (0.5, 0.1, 0.02));
    let q = base.orientation.as_ref().unwrap();
    assert!((q.w - half.cos()).abs() < 1e-12 && (q.z - half.sin()).abs() < 1e-12);
    // The tube stands on the plate, along the receptacle's z axis.
    let tube = receptacle.cylinders[0].pose.as_ref().unwrap();
    let tp = tube.position.as_ref().unwrap();
    assert!((tp.x - 0.5).abs() < 1e-12 && (tp.y - 0.1).abs() < 1e-12 && tp.z > 0.02);
    assert_eq!(u.entities[1].frame_id, "panda_ee");
    assert_eq!(u.entities[0].timestamp.unwrap().total_nanos(), 77);
    // Wiping: the board, pink while pressed harder than the threshold.
    let mut w = truth("wiping");
    w.board_normal_force_newtons = Some(0.0);
    let idle = convert::scene_update(&w);
    w.board_normal_force_newtons = Some(10.0);
    let pressed = convert::scene_update(&w);
    assert_eq!(idle.entities.len(), 1);
    assert_eq!(idle.entities[0].id, "board");
    let c = |u: &foxglove::messages::SceneUpdate| u.entities[0].cubes[0].color.unwrap();
    assert!(c(&idle).g > c(&pressed).g, "pressed is redder");
    let board = idle.entities[0].cubes[0].pose.as_ref().unwrap();
    let z = board.position.as_ref().unwrap().z;
    assert!(
        z < lfd_tasks::outcome::BOARD_SURFACE_Z_METRES,
        "the top face at the surface"
    );
    // Obstacle: nothing the truth gives.
    assert!(
        convert::scene_update(&truth("obstacle"))
            .entities
            .is_empty()
    );
}
