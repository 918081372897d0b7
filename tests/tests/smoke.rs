//! The smoke path through every heavy dependency, for real: MuJoCo loads a scene and renders
//! two cameras headless, OpenCV finds the red and the blue blob at the pixels projected from
//! MuJoCo's camera model, and zenoh carries a CBOR-encoded frame and its detections between
//! two sessions on `tcp/127.0.0.1` with multicast scouting off.

use lfd_bus::BusArgs;
use lfd_msg::camera::Frame;
use lfd_msg::topics::{CAMERA_FRAME, VISION_BLOBS};
use lfd_msg::vision::{Blob, BlobObservation};
use lfd_msg::{ClockKind, Header};
use nalgebra::Point3;
use robot_sim::camera::CameraModel;
use robot_sim::mujoco_rs::prelude::*;
use robot_sim::render::{Image, RenderThread, StateSnapshot};
use robot_sim::scenes::{Scene, body_id};
use std::time::Duration;
use vision::{Detections, Tracker, TrackerConfig};

/// Maximum centroid error against the projected centre (pixels). The ball's image is a disc
/// whose centroid is the projected centre up to perspective (sub-pixel here); the disc's top
/// and side are both visible, which moves its centroid by about a pixel.
const TOLERANCE_PX: f64 = 2.0;

struct Rendered {
    images: Vec<Image>,
    cameras: Vec<CameraModel>,
    red_world: Point3<f64>,
    blue_world: Point3<f64>,
}

fn render_smoke(width: u32, height: u32, red: [f64; 3], blue: [f64; 3]) -> Rendered {
    let model = Scene::Smoke.load().unwrap();
    let mut data = MjData::new(model.clone());
    let red_body = body_id(&model, "red_peg").unwrap();
    let blue_body = body_id(&model, "blue_top").unwrap();
    data.mocap_pos_mut()[model.body_mocapid()[red_body] as usize] = red;
    data.mocap_pos_mut()[model.body_mocapid()[blue_body] as usize] = blue;
    data.forward();
    let renderer = RenderThread::spawn(model.clone(), &["cam1", "cam2"], width, height).unwrap();
    let images = renderer.render(StateSnapshot::of(&data)).unwrap();
    let cameras = ["cam1", "cam2"]
        .iter()
        .map(|c| CameraModel::from_mujoco(&model, &data, c, width, height).unwrap())
        .collect();
    let p = |b: usize| {
        let x = data.xpos()[b];
        Point3::new(x[0], x[1], x[2])
    };
    Rendered {
        images,
        cameras,
        red_world: p(red_body),
        blue_world: p(blue_body),
    }
}

fn track(image: &Image) -> Detections {
    let mut tracker = Tracker::new(TrackerConfig::default()).unwrap();
    tracker
        .track_rgb(&image.rgb, image.width, image.height)
        .unwrap()
}

fn assert_near(what: &str, got: (f64, f64), want: [f64; 2]) {
    let err = ((got.0 - want[0]).powi(2) + (got.1 - want[1]).powi(2)).sqrt();
    assert!(
        err <= TOLERANCE_PX,
        "{what}: tracked ({:.2}, {:.2}), projected ({:.2}, {:.2}), error {err:.2} px",
        got.0,
        got.1,
        want[0],
        want[1]
    );
}

#[test]
fn both_cameras_see_both_blobs_at_the_projected_pixels() {
    for (width, height) in [(320, 240), (640, 480)] {
        for (red, blue) in [
            ([0.08, -0.05, 0.12], [-0.06, 0.07, 0.05]),
            ([-0.1, 0.1, 0.2], [0.1, -0.08, 0.05]),
        ] {
            let r = render_smoke(width, height, red, blue);
            assert_eq!(r.images.len(), 2);
            for (image, cam) in r.images.iter().zip(&r.cameras) {
                assert_eq!(image.rgb.len(), (width * height * 3) as usize);
                let seen = track(image);
                let red_px = cam.project(&r.red_world).unwrap();
                let blue_px = cam.project(&r.blue_world).unwrap();
                assert!(cam.in_image(red_px) && cam.in_image(blue_px));
                let red_blob = seen
                    .red
                    .unwrap_or_else(|| panic!("{}: no red blob", cam.name));
                let blue_blob = seen
                    .blue
                    .unwrap_or_else(|| panic!("{}: no blue blob", cam.name));
                let what = format!("{} {width}x{height} red", cam.name);
                assert_near(&what, (red_blob.u_px, red_blob.v_px), red_px);
                let what = format!("{} {width}x{height} blue", cam.name);
                assert_near(&what, (blue_blob.u_px, blue_blob.v_px), blue_px);
                assert!(red_blob.area_px > 30.0 && red_blob.confidence > 0.5);
            }
            // The two cameras look from different sides: the pixels differ.
            let a = track(&r.images[0]).red.unwrap();
            let b = track(&r.images[1]).red.unwrap();
            assert!((a.u_px - b.u_px).abs() + (a.v_px - b.v_px).abs() > 5.0);
        }
    }
}

#[test]
fn an_object_out_of_view_is_reported_missing() {
    // The red ball far below the table: hidden from both cameras.
    let r = render_smoke(320, 240, [0.0, 0.0, -1.0], [-0.06, 0.07, 0.05]);
    for image in &r.images {
        let seen = track(image);
        assert!(seen.red.is_none(), "{}: {:?}", image.camera, seen.red);
        assert!(seen.blue.is_some(), "{}", image.camera);
    }
}

#[test]
fn a_render_size_beyond_the_offscreen_buffer_is_an_error() {
    let model = Scene::Smoke.load().unwrap();
    let err = RenderThread::spawn(model.clone(), &["cam1"], 1280, 960).unwrap_err();
    assert!(err.to_string().contains("offwidth"), "{err}");
    let err = RenderThread::spawn(model, &["nope"], 320, 240).unwrap_err();
    assert!(err.to_string().contains("cam1, cam2"), "{err}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn frame_and_detections_cross_zenoh_between_two_sessions() {
    let r = render_smoke(320, 240, [0.08, -0.05, 0.12], [-0.06, 0.07, 0.05]);
    let image = &r.images[0];
    let seen = track(image);
    let to_blob = |d: vision::BlobDetection| Blob {
        u_px: d.u_px,
        v_px: d.v_px,
        area_px: d.area_px,
        confidence: d.confidence,
        partial: d.partial,
    };
    let frame = Frame::rgb8(
        Header::new("test", 0, 0, ClockKind::Sim),
        &image.camera,
        image.width,
        image.height,
        image.rgb.clone(),
    )
    .unwrap();
    let obs = BlobObservation {
        header: Header::new("test", 0, 0, ClockKind::Sim),
        camera: image.camera.clone(),
        frame_seq: 0,
        red: seen.red.map(to_blob),
        blue: seen.blue.map(to_blob),
    };

    let endpoint = lfd_tests::Endpoints::next();
    let a_args = BusArgs::loopback(&[&endpoint], &[]);
    let b_args = BusArgs::loopback(&["tcp/127.0.0.1:0"], &[&endpoint]);
    let json = format!("{}", a_args.config().unwrap());
    assert!(json.contains(&endpoint));
    assert_eq!(
        a_args
            .config()
            .unwrap()
            .get_json("scouting/multicast/enabled")
            .unwrap(),
        "false"
    );
    let a = zenoh::open(a_args.config().unwrap()).await.unwrap();
    let b = zenoh::open(b_args.config().unwrap()).await.unwrap();

    let frame_key = CAMERA_FRAME.key("test", &[&image.camera]).unwrap();
    let blobs_key = VISION_BLOBS.key("test", &[&image.camera]).unwrap();
    let frames = a.declare_subscriber(&frame_key).await.unwrap();
    let blobs = a.declare_subscriber(&blobs_key).await.unwrap();
    let frame_pub = b.declare_publisher(&frame_key).await.unwrap();
    let blobs_pub = b.declare_publisher(&blobs_key).await.unwrap();
    tokio::time::timeout(Duration::from_secs(10), async {
        while !(frame_pub.matching_status().await.unwrap().matching()
            && blobs_pub.matching_status().await.unwrap().matching())
        {
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    })
    .await
    .expect("the subscriber never matched");

    frame_pub
        .put(lfd_msg::encode(&frame).unwrap())
        .await
        .unwrap();
    blobs_pub.put(lfd_msg::encode(&obs).unwrap()).await.unwrap();

    let got_frame = tokio::time::timeout(Duration::from_secs(10), frames.recv_async())
        .await
        .expect("no frame within 10 s")
        .unwrap();
    let got_frame: Frame = lfd_msg::decode(&got_frame.payload().to_bytes()).unwrap();
    assert_eq!(got_frame, frame);
    // The received pixels still show the blobs where they were.
    assert_eq!(track(image), {
        let mut t = Tracker::new(TrackerConfig::default()).unwrap();
        t.track_rgb(&got_frame.data, got_frame.width, got_frame.height)
            .unwrap()
    });

    let got_obs = tokio::time::timeout(Duration::from_secs(10), blobs.recv_async())
        .await
        .expect("no detections within 10 s")
        .unwrap();
    let got_obs: BlobObservation = lfd_msg::decode(&got_obs.payload().to_bytes()).unwrap();
    assert_eq!(got_obs, obs);
    let red = got_obs.red.expect("red blob");
    assert_near(
        "decoded red",
        (red.u_px, red.v_px),
        r.cameras[0].project(&r.red_world).unwrap(),
    );

    b.close().await.unwrap();
    a.close().await.unwrap();
}
