//! `lfd-vision` as a separate process, driven over zenoh with synthetic frames: blobs, the
//! pixel state in lockstep, the hold of lost values, rejections, one camera per process,
//! SIGTERM.

mod common;

use common::*;
use lfd_msg::camera::{Frame, PixelEncoding};
use lfd_msg::health::Health;
use lfd_msg::topics;
use lfd_msg::vision::{BlobObservation, PixelState, PixelStatus};
use lfd_msg::{ClockKind, Header};
use std::time::Duration;

const MS: u64 = 1_000_000;

async fn setup(
    prefix: &str,
    args: &[&str],
) -> (ServiceProcess, zenoh::Session, Sub, Sub, Sub, Sub) {
    let mut service = ServiceProcess::start(prefix, args);
    let session = connect(&service).await;
    let blobs1 = Sub::new(
        &session,
        topics::VISION_BLOBS.key(prefix, &["cam1"]).unwrap(),
    )
    .await;
    let blobs2 = Sub::new(
        &session,
        topics::VISION_BLOBS.key(prefix, &["cam2"]).unwrap(),
    )
    .await;
    let state = Sub::new(
        &session,
        topics::VISION_PIXEL_STATE.key(prefix, &[]).unwrap(),
    )
    .await;
    let health = health_sub(&session, prefix).await;
    wait_alive(&session, &mut service).await;
    (service, session, blobs1, blobs2, state, health)
}

fn assert_x(state: &PixelState, want: [f64; 4]) {
    let x = state.x_px.expect("x_px is set");
    for (a, b) in x.iter().zip(want) {
        assert!((a - b).abs() <= 1.0, "x = {x:?}, drawn {want:?}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn blobs_and_the_pixel_state_follow_the_frames_of_each_stamp_then_hold_then_invalidate() {
    let prefix = "vt-lockstep";
    let (_service, session, blobs1, blobs2, state, _health) = setup(prefix, &[]).await;
    let cam1 = frame_publisher(&session, prefix, "cam1").await;
    let cam2 = frame_publisher(&session, prefix, "cam2").await;

    let (r1, b1) = ((100, 80), (200, 150));
    let (r2, b2) = ((60, 60), (250, 200));
    let want = [
        (r1.0 - b1.0) as f64,
        (r1.1 - b1.1) as f64,
        (r2.0 - b2.0) as f64,
        (r2.1 - b2.1) as f64,
    ];
    // Ticks 1 and 2 as the simulator in lockstep publishes them: cam1 then cam2, same stamp.
    for (tick, stamp) in [(0u64, 20 * MS), (1, 40 * MS)] {
        put(&cam1, &frame("cam1", tick, stamp, Some(r1), Some(b1))).await;
        put(&cam2, &frame("cam2", tick, stamp, Some(r2), Some(b2))).await;

        let o1: BlobObservation = blobs1.next().await;
        assert_eq!((o1.camera.as_str(), o1.frame_seq), ("cam1", tick));
        assert_eq!(
            (o1.header.stamp_ns, o1.header.clock),
            (stamp, ClockKind::Sim)
        );
        let (red, blue) = (o1.red.unwrap(), o1.blue.unwrap());
        assert!(near((red.u_px, red.v_px), r1), "{red:?}");
        assert!(near((blue.u_px, blue.v_px), b1), "{blue:?}");
        let o2: BlobObservation = blobs2.next().await;
        assert_eq!((o2.frame_seq, o2.header.stamp_ns), (tick, stamp));
        let (red, blue) = (o2.red.unwrap(), o2.blue.unwrap());
        assert!(near((red.u_px, red.v_px), r2), "{red:?}");
        assert!(near((blue.u_px, blue.v_px), b2), "{blue:?}");

        // One pixel state per frame, both stamped `stamp`; after the second frame both
        // cameras are fresh at that stamp.
        let first: PixelState = state.next().await;
        assert_eq!(first.header.stamp_ns, stamp);
        assert_eq!(first.pixels[0].status, PixelStatus::Fresh);
        assert_eq!(first.pixels[0].measured_ns, stamp);
        let second: PixelState = state.next().await;
        assert_eq!(second.header.stamp_ns, stamp);
        assert_eq!(second.header.clock, ClockKind::Sim);
        assert_eq!(second.cameras, ["cam1".to_string(), "cam2".to_string()]);
        for p in &second.pixels {
            assert_eq!((p.status, p.measured_ns), (PixelStatus::Fresh, stamp));
        }
        assert_x(&second, want);
        if tick == 0 {
            // Before cam2's first frame, cam2 is invalid and so is x.
            assert_eq!(first.pixels[1].status, PixelStatus::Invalid);
            assert_eq!(first.pixels[1].displacement_px, None);
            assert_eq!(first.x_px, None);
        } else {
            assert_eq!(first.pixels[1].measured_ns, 20 * MS);
            assert_x(&first, want);
        }
    }

    // cam1 loses the blue blob: its last value is held (300 ms by default)...
    put(&cam1, &frame("cam1", 2, 140 * MS, Some(r1), None)).await;
    let o: BlobObservation = blobs1.next().await;
    assert!(o.red.is_some() && o.blue.is_none(), "{o:?}");
    let held: PixelState = state.next().await;
    assert_eq!(held.header.stamp_ns, 140 * MS);
    assert_eq!(held.pixels[0].status, PixelStatus::Held);
    assert_eq!(held.pixels[0].measured_ns, 40 * MS);
    assert_x(&held, want);
    // ... and invalid once older than the hold time.
    put(&cam1, &frame("cam1", 3, 400 * MS, Some(r1), None)).await;
    let _: BlobObservation = blobs1.next().await;
    let lost: PixelState = state.next().await;
    assert_eq!(lost.header.stamp_ns, 400 * MS);
    assert_eq!(lost.pixels[0].status, PixelStatus::Invalid);
    assert_eq!(lost.pixels[0].displacement_px, None);
    assert_eq!(lost.x_px, None);
    // cam2 has sent nothing since 40 ms: 360 ms of silence is longer than the hold, so it is
    // invalid too (a camera that stopped is not reported fresh forever).
    assert_eq!(lost.pixels[1].status, PixelStatus::Invalid);
    assert_eq!(lost.pixels[1].frame_ns, 40 * MS);
    // Both cameras back with both blobs: fresh again.
    put(&cam1, &frame("cam1", 4, 420 * MS, Some(r1), Some(b1))).await;
    let _: PixelState = state.next().await;
    put(&cam2, &frame("cam2", 4, 420 * MS, Some(r2), Some(b2))).await;
    let back: PixelState = state.next().await;
    assert_eq!(back.pixels[0].status, PixelStatus::Fresh);
    assert_eq!(back.pixels[1].status, PixelStatus::Fresh);
    assert_x(&back, want);
}

/// Waits for a health message with at least `n` rejections.
async fn rejected_at_least(health: &Sub, n: u64) -> Health {
    health.until(|h: &Health| h.rejected >= n).await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_frames_are_rejected_and_counted_and_the_service_goes_on_then_stops_on_sigterm() {
    let prefix = "vt-reject";
    let (mut service, session, blobs1, _blobs2, state, health) = setup(prefix, &[]).await;
    let cam1 = frame_publisher(&session, prefix, "cam1").await;
    let key = topics::CAMERA_FRAME.key(prefix, &["cam1"]).unwrap();

    put(
        &cam1,
        &frame("cam1", 0, 100 * MS, Some((50, 50)), Some((150, 150))),
    )
    .await;
    let _: BlobObservation = blobs1.next().await;
    let _: PixelState = state.next().await;

    // Malformed bytes.
    cam1.put(b"not a frame at all".to_vec()).await.unwrap();
    let h = rejected_at_least(&health, 1).await;
    assert!(
        h.recent_rejections
            .iter()
            .any(|r| r.key == key && r.reason.contains("decode")),
        "{:?}",
        h.recent_rejections
    );
    // A frame whose buffer does not match its size (encoded around the checks).
    let wrong = Frame {
        header: Header::new("test", 1, 120 * MS, ClockKind::Sim),
        camera: "cam1".into(),
        width: 320,
        height: 240,
        encoding: PixelEncoding::Rgb8,
        data: vec![0; 320 * 200 * 3],
    };
    cam1.put(serde_cbor::to_vec(&wrong).unwrap()).await.unwrap();
    let h = rejected_at_least(&health, 2).await;
    assert!(
        h.recent_rejections
            .iter()
            .any(|r| r.reason.contains("needs 230400 bytes")),
        "{:?}",
        h.recent_rejections
    );
    // A frame older than the last one from the same source: refused by the runtime's
    // freshness check (CONTRACT section 9) before the pipeline sees it.
    put(
        &cam1,
        &frame("cam1", 2, 50 * MS, Some((50, 50)), Some((150, 150))),
    )
    .await;
    let h = rejected_at_least(&health, 3).await;
    assert!(
        h.recent_rejections
            .iter()
            .any(|r| r.key == key && r.reason.starts_with("stale")),
        "{:?}",
        h.recent_rejections
    );
    assert_eq!(counter(&h, "frames_out_of_order"), 0.0);
    assert!(
        blobs1.silent_for(Duration::from_millis(200)).await,
        "a rejected frame was tracked"
    );

    // A new source starts the camera's stream over (a restarted or swapped camera): its first
    // frame is tracked though older than the last one of `test`.
    let mut other = frame("cam1", 0, 60 * MS, Some((70, 50)), Some((150, 150)));
    other.header.source = "test2".into();
    put(&cam1, &other).await;
    let o: BlobObservation = blobs1.next().await;
    assert_eq!(o.header.stamp_ns, 60 * MS);
    assert!(near((o.red.unwrap().u_px, o.red.unwrap().v_px), (70, 50)));

    // Still answering the first source.
    put(
        &cam1,
        &frame("cam1", 3, 150 * MS, Some((60, 50)), Some((150, 150))),
    )
    .await;
    let o: BlobObservation = blobs1.next().await;
    assert_eq!(o.frame_seq, 3);
    assert!(near((o.red.unwrap().u_px, o.red.unwrap().v_px), (60, 50)));

    // The second source again, fresh for itself but older than the camera's latest frame: the
    // pipeline refuses it as out of order.
    let mut late = frame("cam1", 1, 120 * MS, Some((70, 50)), Some((150, 150)));
    late.header.source = "test2".into();
    put(&cam1, &late).await;
    let h = rejected_at_least(&health, 4).await;
    assert!(
        h.recent_rejections
            .iter()
            .any(|r| r.key == key && r.reason.contains("out of order")),
        "{:?}",
        h.recent_rejections
    );
    assert_eq!(counter(&h, "frames_out_of_order"), 1.0);
    assert_eq!(h.rejected_by_key.get(&key), Some(&4));
    assert!(
        blobs1.silent_for(Duration::from_millis(200)).await,
        "a rejected frame was tracked"
    );
    let h = health
        .until(|h: &Health| counter(h, "frames_tracked") >= 3.0)
        .await;
    assert_eq!(counter(&h, "frames_tracked.cam1"), 3.0);
    assert_eq!(counter(&h, "frames_tracked.cam2"), 0.0);
    assert_eq!(h.rejected, 4);
    assert!(counter(&h, "tracking_ms_mean") > 0.0);

    let status = service.terminate(Duration::from_secs(5));
    assert_eq!(status.code(), Some(0), "{status}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn one_camera_publishes_its_blobs_and_no_pixel_state() {
    let prefix = "vt-one";
    let (mut service, session, blobs1, _blobs2, state, _health) =
        setup(prefix, &["--cameras", "cam1"]).await;
    let cam1 = frame_publisher(&session, prefix, "cam1").await;
    put(
        &cam1,
        &frame("cam1", 0, MS, Some((40, 40)), Some((140, 100))),
    )
    .await;
    let o: BlobObservation = blobs1.next().await;
    assert!(near(
        (o.blue.unwrap().u_px, o.blue.unwrap().v_px),
        (140, 100)
    ));
    assert!(state.silent_for(Duration::from_millis(300)).await);
    assert_eq!(service.terminate(Duration::from_secs(5)).code(), Some(0));
}

#[test]
fn a_missing_source_is_an_error_naming_it() {
    let mut service = ServiceProcess::start_piped(
        "vt-missing",
        &["--source", "cam1=images:/nonexistent/frames"],
    );
    let deadline = std::time::Instant::now() + TIMEOUT;
    let status = loop {
        if let Some(status) = service.child.try_wait().unwrap() {
            break status;
        }
        assert!(
            std::time::Instant::now() < deadline,
            "lfd-vision did not exit"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    assert_eq!(status.code(), Some(1));
    let mut stderr = String::new();
    std::io::Read::read_to_string(service.child.stderr.as_mut().unwrap(), &mut stderr).unwrap();
    assert!(stderr.contains("/nonexistent/frames"), "{stderr}");
}

#[test]
fn a_bad_tracker_configuration_is_an_error_naming_the_file() {
    let path = std::env::temp_dir().join(format!("lfd-vision-bad-{}.toml", std::process::id()));
    std::fs::write(&path, "open_kernel_px = 4\n").unwrap();
    let mut service = ServiceProcess::start_piped(
        "vt-badconfig",
        &["--tracker-config", path.to_str().unwrap()],
    );
    let deadline = std::time::Instant::now() + TIMEOUT;
    let status = loop {
        if let Some(status) = service.child.try_wait().unwrap() {
            break status;
        }
        assert!(
            std::time::Instant::now() < deadline,
            "lfd-vision did not exit"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    let _ = std::fs::remove_file(&path);
    assert_eq!(status.code(), Some(1));
    let mut stderr = String::new();
    std::io::Read::read_to_string(service.child.stderr.as_mut().unwrap(), &mut stderr).unwrap();
    assert!(stderr.contains(path.to_str().unwrap()), "{stderr}");
}
