//! The simulator service as a separate process: `lfd-sim smoke` connects to this test's zenoh
//! session on `tcp/127.0.0.1`, and every frame it publishes decodes, has the declared size, and
//! shows the red and blue blobs where its ground-truth message says they are.

use lfd_bus::BusArgs;
use lfd_msg::camera::Frame;
use lfd_msg::vision::GroundTruthPixels;
use std::collections::HashMap;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use vision::{Tracker, TrackerConfig};
use zenoh::Wait;

#[test]
fn sim_service_publishes_frames_and_ground_truth_that_agree() {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let session = lfd_bus::open(&BusArgs::loopback(&[&endpoint], &[])).unwrap();
    let frames = session
        .declare_subscriber("svc/camera/*/frame")
        .wait()
        .unwrap();
    let truths = session
        .declare_subscriber("svc/sim/*/ground_truth")
        .wait()
        .unwrap();

    let mut child = Command::new(env!("CARGO_BIN_EXE_lfd-sim"))
        .args([
            "--connect",
            &endpoint,
            "--key-prefix",
            "svc",
            "smoke",
            "--frames",
            "4",
        ])
        .args(["--rate-hz", "20"])
        .stdin(Stdio::null())
        .spawn()
        .unwrap();

    let mut tracker = Tracker::new(TrackerConfig::default()).unwrap();
    let mut truth: HashMap<(String, u64), GroundTruthPixels> = HashMap::new();
    let mut got: Vec<Frame> = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(60);
    while got.len() < 8 && Instant::now() < deadline {
        if let Ok(Some(s)) = frames.recv_timeout(Duration::from_millis(50)) {
            got.push(lfd_bus::decode_sample(&s).unwrap());
        }
        while let Ok(Some(s)) = truths.try_recv() {
            let t: GroundTruthPixels = lfd_bus::decode_sample(&s).unwrap();
            truth.insert((t.camera.clone(), t.frame_seq), t);
        }
    }
    let status = child.wait().unwrap();
    assert!(status.success(), "lfd-sim exited with {status}");
    while let Ok(Some(s)) = truths.try_recv() {
        let t: GroundTruthPixels = lfd_bus::decode_sample(&s).unwrap();
        truth.insert((t.camera.clone(), t.frame_seq), t);
    }
    assert_eq!(got.len(), 8, "4 frames from each of 2 cameras");
    for frame in &got {
        assert_eq!((frame.width, frame.height), (320, 240));
        let t = truth
            .get(&(frame.camera.clone(), frame.seq))
            .expect("ground truth for the frame");
        let seen = tracker
            .track_rgb(&frame.data, frame.width, frame.height)
            .unwrap();
        for (name, blob, px) in [("red", seen.red, t.red_px), ("blue", seen.blue, t.blue_px)] {
            let b =
                blob.unwrap_or_else(|| panic!("{} #{}: no {name} blob", frame.camera, frame.seq));
            let err = ((b.u_px - px[0]).powi(2) + (b.v_px - px[1]).powi(2)).sqrt();
            assert!(
                err < 2.0,
                "{} #{} {name}: error {err:.2} px",
                frame.camera,
                frame.seq
            );
        }
    }
    // The objects move between frames.
    let first = &truth[&("cam1".to_owned(), 0)];
    let last = &truth[&("cam1".to_owned(), 3)];
    assert!(
        (first.red_px[0] - last.red_px[0]).abs() + (first.red_px[1] - last.red_px[1]).abs() > 1.0
    );
    session.close().wait().unwrap();
}

#[test]
fn bad_arguments_are_reported() {
    let out = Command::new(env!("CARGO_BIN_EXE_lfd-sim"))
        .args(["--listen", "tcp/127.0.0.1:0", "smoke", "--rate-hz", "0"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("--rate-hz must be a positive number"),
        "{stderr}"
    );
}
