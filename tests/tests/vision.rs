//! `lfd-vision` as a separate process, driven over zenoh with synthetic frames: blobs, the
//! pixel state in lockstep, the hold of lost values, rejections, one camera per process,
//! SIGTERM, and frames read in-process from a folder of PNGs (`--source CAMERA=images:DIR`).
//! On the harness of every distributed test (`lfd_tests`: its endpoints, bus and waits).

use lfd_msg::camera::{Frame, PixelEncoding};
use lfd_msg::health::Health;
use lfd_msg::topics;
use lfd_msg::vision::{BlobObservation, PixelState, PixelStatus};
use lfd_msg::{ClockKind, Header};
use lfd_tests::{ChildProcess, TIMEOUT, TestBus, Zsub, collect_until, health_until, next_msg};
use std::time::Duration;

const MS: u64 = 1_000_000;
const W: u32 = 320;
const H: u32 = 240;

/// A grey 320x240 RGB image with a red and a blue disc (radius 10) at integer centres.
fn image(red: Option<(i64, i64)>, blue: Option<(i64, i64)>) -> Vec<u8> {
    let mut data = vec![0u8; (W * H * 3) as usize];
    for px in data.chunks_exact_mut(3) {
        px.copy_from_slice(&[150, 150, 145]);
    }
    for (centre, rgb) in [(red, [220u8, 20, 20]), (blue, [20u8, 30, 220])] {
        let Some((cu, cv)) = centre else { continue };
        for v in 0..H as i64 {
            for u in 0..W as i64 {
                if (u - cu).pow(2) + (v - cv).pow(2) <= 100 {
                    let i = ((v * W as i64 + u) * 3) as usize;
                    data[i..i + 3].copy_from_slice(&rgb);
                }
            }
        }
    }
    data
}

/// A simulated-clock frame of `camera`.
fn frame(
    camera: &str,
    seq: u64,
    stamp_ns: u64,
    red: Option<(i64, i64)>,
    blue: Option<(i64, i64)>,
) -> Frame {
    Frame::rgb8(
        Header::new("test", seq, stamp_ns, ClockKind::Sim),
        camera,
        W,
        H,
        image(red, blue),
    )
    .unwrap()
}

async fn put(publisher: &zenoh::pubsub::Publisher<'_>, frame: &Frame) {
    publisher
        .put(lfd_msg::encode(frame).unwrap())
        .await
        .unwrap();
}

fn counter(h: &Health, name: &str) -> f64 {
    h.counters.get(name).copied().unwrap_or(0.0)
}

/// `|a - b| <= 1` pixel, per coordinate.
fn near(a: (f64, f64), b: (i64, i64)) -> bool {
    (a.0 - b.0 as f64).abs() <= 1.0 && (a.1 - b.1 as f64).abs() <= 1.0
}

/// The next message on `sub`, which must come within [`TIMEOUT`].
async fn next<T: lfd_msg::Message>(sub: &Zsub, what: &str) -> T {
    next_msg(sub, TIMEOUT)
        .await
        .unwrap_or_else(|| panic!("no {what} within {TIMEOUT:?}"))
}

/// Whether nothing arrives on `sub` within `d`.
async fn silent_for(sub: &Zsub, d: Duration) -> bool {
    tokio::time::timeout(d, sub.recv_async()).await.is_err()
}

/// The subscriptions of a test of `lfd-vision`.
struct Vision {
    bus: TestBus,
    service: ChildProcess,
    blobs1: Zsub,
    blobs2: Zsub,
    state: Zsub,
    health: Zsub,
}

/// `lfd-vision` with `args`, connected to a fresh test bus, alive and running.
async fn start(test: &str, args: &[&str]) -> Vision {
    let bus = TestBus::open(test).await;
    let blobs1 = bus
        .subscribe(&bus.key(topics::VISION_BLOBS, &["cam1"]))
        .await;
    let blobs2 = bus
        .subscribe(&bus.key(topics::VISION_BLOBS, &["cam2"]))
        .await;
    let state = bus
        .subscribe(&bus.key(topics::VISION_PIXEL_STATE, &[]))
        .await;
    let health = bus.subscribe(&bus.key(topics::HEALTH, &["vision"])).await;
    let service = bus.start("vision", "lfd-vision", args).await;
    Vision {
        bus,
        service,
        blobs1,
        blobs2,
        state,
        health,
    }
}

impl Vision {
    /// A publisher of `camera`'s frames, once the service subscribes to them.
    async fn camera(&self, camera: &str) -> zenoh::pubsub::Publisher<'static> {
        self.bus
            .matched_publisher(&self.bus.key(topics::CAMERA_FRAME, &[camera]), TIMEOUT)
            .await
    }

    /// SIGTERM; the exit status, which must come within 5 s.
    fn terminate(&mut self) -> std::process::ExitStatus {
        self.service.signal("TERM");
        self.service
            .wait_timeout(Duration::from_secs(5))
            .unwrap_or_else(|| {
                panic!(
                    "lfd-vision did not exit on SIGTERM:\n{}",
                    self.service.log()
                )
            })
    }
}

fn assert_x(state: &PixelState, want: [f64; 4]) {
    let x = state.x_px.expect("x_px is set");
    for (a, b) in x.iter().zip(want) {
        assert!((a - b).abs() <= 1.0, "x = {x:?}, drawn {want:?}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn blobs_and_the_pixel_state_follow_the_frames_of_each_stamp_then_hold_then_invalidate() {
    let v = start("vt_lockstep", &[]).await;
    let cam1 = v.camera("cam1").await;
    let cam2 = v.camera("cam2").await;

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

        let o1: BlobObservation = next(&v.blobs1, "cam1 blobs").await;
        assert_eq!((o1.camera.as_str(), o1.frame_seq), ("cam1", tick));
        assert_eq!(
            (o1.header.stamp_ns, o1.header.clock),
            (stamp, ClockKind::Sim)
        );
        let (red, blue) = (o1.red.unwrap(), o1.blue.unwrap());
        assert!(near((red.u_px, red.v_px), r1), "{red:?}");
        assert!(near((blue.u_px, blue.v_px), b1), "{blue:?}");
        let o2: BlobObservation = next(&v.blobs2, "cam2 blobs").await;
        assert_eq!((o2.frame_seq, o2.header.stamp_ns), (tick, stamp));
        let (red, blue) = (o2.red.unwrap(), o2.blue.unwrap());
        assert!(near((red.u_px, red.v_px), r2), "{red:?}");
        assert!(near((blue.u_px, blue.v_px), b2), "{blue:?}");

        // One pixel state per frame, both stamped `stamp`; after the second frame both
        // cameras are fresh at that stamp.
        let first: PixelState = next(&v.state, "pixel state").await;
        assert_eq!(first.header.stamp_ns, stamp);
        assert_eq!(first.pixels[0].status, PixelStatus::Fresh);
        assert_eq!(first.pixels[0].measured_ns, stamp);
        let second: PixelState = next(&v.state, "pixel state").await;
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
    let o: BlobObservation = next(&v.blobs1, "cam1 blobs").await;
    assert!(o.red.is_some() && o.blue.is_none(), "{o:?}");
    let held: PixelState = next(&v.state, "pixel state").await;
    assert_eq!(held.header.stamp_ns, 140 * MS);
    assert_eq!(held.pixels[0].status, PixelStatus::Held);
    assert_eq!(held.pixels[0].measured_ns, 40 * MS);
    assert_x(&held, want);
    // ... and invalid once older than the hold time.
    put(&cam1, &frame("cam1", 3, 400 * MS, Some(r1), None)).await;
    let _: BlobObservation = next(&v.blobs1, "cam1 blobs").await;
    let lost: PixelState = next(&v.state, "pixel state").await;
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
    let _: PixelState = next(&v.state, "pixel state").await;
    put(&cam2, &frame("cam2", 4, 420 * MS, Some(r2), Some(b2))).await;
    let back: PixelState = next(&v.state, "pixel state").await;
    assert_eq!(back.pixels[0].status, PixelStatus::Fresh);
    assert_eq!(back.pixels[1].status, PixelStatus::Fresh);
    assert_x(&back, want);
}

/// The first health message with at least `n` rejections.
async fn rejected_at_least(health: &Zsub, n: u64) -> Health {
    health_until(health, TIMEOUT, |h| h.rejected >= n)
        .await
        .unwrap_or_else(|| panic!("no health counting {n} rejections within {TIMEOUT:?}"))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_frames_are_rejected_and_counted_and_the_service_goes_on_then_stops_on_sigterm() {
    let mut v = start("vt_reject", &[]).await;
    let cam1 = v.camera("cam1").await;
    let key = v.bus.key(topics::CAMERA_FRAME, &["cam1"]);

    put(
        &cam1,
        &frame("cam1", 0, 100 * MS, Some((50, 50)), Some((150, 150))),
    )
    .await;
    let _: BlobObservation = next(&v.blobs1, "cam1 blobs").await;
    let _: PixelState = next(&v.state, "pixel state").await;

    // Malformed bytes.
    cam1.put(b"not a frame at all".to_vec()).await.unwrap();
    let h = rejected_at_least(&v.health, 1).await;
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
    let h = rejected_at_least(&v.health, 2).await;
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
    let h = rejected_at_least(&v.health, 3).await;
    assert!(
        h.recent_rejections
            .iter()
            .any(|r| r.key == key && r.reason.starts_with("stale")),
        "{:?}",
        h.recent_rejections
    );
    assert_eq!(counter(&h, "frames_out_of_order"), 0.0);
    // The service counted the rejection before it would have published blobs for it: none.
    assert!(
        silent_for(&v.blobs1, Duration::from_millis(200)).await,
        "a rejected frame was tracked"
    );

    // A new source starts the camera's stream over (a restarted or swapped camera): its first
    // frame is tracked though older than the last one of `test`.
    let mut other = frame("cam1", 0, 60 * MS, Some((70, 50)), Some((150, 150)));
    other.header.source = "test2".into();
    put(&cam1, &other).await;
    let o: BlobObservation = next(&v.blobs1, "cam1 blobs").await;
    assert_eq!(o.header.stamp_ns, 60 * MS);
    assert!(near((o.red.unwrap().u_px, o.red.unwrap().v_px), (70, 50)));

    // Still answering the first source.
    put(
        &cam1,
        &frame("cam1", 3, 150 * MS, Some((60, 50)), Some((150, 150))),
    )
    .await;
    let o: BlobObservation = next(&v.blobs1, "cam1 blobs").await;
    assert_eq!(o.frame_seq, 3);
    assert!(near((o.red.unwrap().u_px, o.red.unwrap().v_px), (60, 50)));

    // The second source again, fresh for itself but older than the camera's latest frame: the
    // pipeline refuses it as out of order.
    let mut late = frame("cam1", 1, 120 * MS, Some((70, 50)), Some((150, 150)));
    late.header.source = "test2".into();
    put(&cam1, &late).await;
    let h = rejected_at_least(&v.health, 4).await;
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
        silent_for(&v.blobs1, Duration::from_millis(200)).await,
        "a rejected frame was tracked"
    );
    let h = health_until(&v.health, TIMEOUT, |h| counter(h, "frames_tracked") >= 3.0)
        .await
        .expect("a health counting 3 tracked frames");
    assert_eq!(counter(&h, "frames_tracked.cam1"), 3.0);
    assert_eq!(counter(&h, "frames_tracked.cam2"), 0.0);
    assert_eq!(h.rejected, 4);
    assert!(counter(&h, "tracking_ms_mean") > 0.0);

    let status = v.terminate();
    assert_eq!(status.code(), Some(0), "{status}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn one_camera_publishes_its_blobs_and_no_pixel_state() {
    let mut v = start("vt_one", &["--cameras", "cam1"]).await;
    let cam1 = v.camera("cam1").await;
    put(
        &cam1,
        &frame("cam1", 0, MS, Some((40, 40)), Some((140, 100))),
    )
    .await;
    let o: BlobObservation = next(&v.blobs1, "cam1 blobs").await;
    assert!(near(
        (o.blue.unwrap().u_px, o.blue.unwrap().v_px),
        (140, 100)
    ));
    assert!(silent_for(&v.state, Duration::from_millis(300)).await);
    assert_eq!(v.terminate().code(), Some(0));
}

/// `lfd-vision` started with `args` that it must refuse: its exit code and log.
async fn refused_start(test: &str, args: &[&str]) -> (Option<i32>, String) {
    let bus = TestBus::open(test).await;
    let mut all: Vec<String> = args.iter().map(|s| (*s).to_owned()).collect();
    all.extend(bus.service_args());
    let mut service = ChildProcess::spawn("vision", "lfd-vision", &all);
    let status = service
        .wait_timeout(TIMEOUT)
        .unwrap_or_else(|| panic!("lfd-vision did not exit:\n{}", service.log()));
    (status.code(), service.log())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_missing_source_is_an_error_naming_it() {
    let (code, log) = refused_start(
        "vt_missing",
        &["--source", "cam1=images:/nonexistent/frames"],
    )
    .await;
    assert_eq!(code, Some(1), "{log}");
    assert!(log.contains("/nonexistent/frames"), "{log}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_bad_tracker_configuration_is_an_error_naming_the_file() {
    let path = lfd_tests::temp_dir("vt_badconfig").join("tracker.toml");
    std::fs::write(&path, "open_kernel_px = 4\n").unwrap();
    let (code, log) = refused_start(
        "vt_badconfig",
        &["--tracker-config", path.to_str().unwrap()],
    )
    .await;
    assert_eq!(code, Some(1), "{log}");
    assert!(log.contains(path.to_str().unwrap()), "{log}");
}

/// Writes `rgb` (320x240) as a PNG with OpenCV (which wants BGR).
fn write_png(path: &std::path::Path, rgb: &[u8]) {
    use opencv::core::{Mat, Vec3b, Vector};
    let mut bgr = rgb.to_vec();
    for px in bgr.chunks_exact_mut(3) {
        px.swap(0, 2);
    }
    let mat = Mat::new_rows_cols_with_bytes::<Vec3b>(H as i32, W as i32, &bgr).unwrap();
    assert!(opencv::imgcodecs::imwrite(path.to_str().unwrap(), &mat, &Vector::new()).unwrap());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_image_folder_gives_blobs_frames_and_a_pixel_state() {
    let dir = lfd_tests::temp_dir("vt_images");
    let drawn = [((100, 80), (200, 150)), ((120, 90), (210, 60))];
    for (i, (red, blue)) in drawn.iter().enumerate() {
        write_png(
            &dir.join(format!("{i:03}.png")),
            &image(Some(*red), Some(*blue)),
        );
    }
    let spec1 = format!("cam1=images:{}", dir.display());
    let spec2 = format!("cam2=images:{}", dir.display());
    let bus = TestBus::open("vt_images").await;
    let blobs = bus
        .subscribe(&bus.key(topics::VISION_BLOBS, &["cam1"]))
        .await;
    let frames = bus
        .subscribe(&bus.key(topics::CAMERA_FRAME, &["cam2"]))
        .await;
    let state = bus
        .subscribe(&bus.key(topics::VISION_PIXEL_STATE, &[]))
        .await;
    let mut service = bus
        .start(
            "vision",
            "lfd-vision",
            &[
                "--source",
                &spec1,
                "--source",
                &spec2,
                "--source-fps",
                "20",
                "--source-loop",
            ],
        )
        .await;

    // Both images are seen (the folder loops), each blob within a pixel of its disc.
    let mut seen = [false; 2];
    for _ in 0..20 {
        let o: BlobObservation = next(&blobs, "cam1 blobs").await;
        assert_eq!(o.header.clock, ClockKind::Wall);
        let (red, blue) = (o.red.unwrap(), o.blue.unwrap());
        let i = drawn
            .iter()
            .position(|(r, b)| near((red.u_px, red.v_px), *r) && near((blue.u_px, blue.v_px), *b))
            .unwrap_or_else(|| panic!("blobs {red:?} {blue:?} match no drawn disc"));
        seen[i] = true;
        if seen == [true, true] {
            break;
        }
    }
    assert_eq!(seen, [true, true]);

    let f: Frame = next(&frames, "cam2 frame").await;
    assert_eq!((f.camera.as_str(), f.width, f.height), ("cam2", W, H));
    assert_eq!(f.header.clock, ClockKind::Wall);
    assert_eq!(f.header.source, "vision");

    let s = collect_until(&state, TIMEOUT, |s: &PixelState| {
        s.pixels.iter().all(|p| p.status == PixelStatus::Fresh)
    })
    .await
    .expect("a pixel state with both cameras fresh")
    .pop()
    .unwrap();
    assert_eq!(s.header.clock, ClockKind::Wall);
    assert!(s.x_px.is_some());

    service.signal("TERM");
    let status = service.wait_timeout(Duration::from_secs(5));
    assert_eq!(status.and_then(|s| s.code()), Some(0), "{}", service.log());
    let _ = std::fs::remove_dir_all(&dir);
}
