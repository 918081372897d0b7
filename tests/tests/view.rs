//! The live view from outside: a Python client of the Foxglove WebSocket protocol
//! (`tests/python/foxglove_client.py`: `websockets` and `protobuf`, no project code) connects to
//! the `lfd-view` that `lfd run peg-in-hole --view` starts, checks the advertised channels and
//! schemas, and decodes camera frames and annotations, which must match what is on the bus
//! (the frames, the tracked blobs and the pixel state, seen by this test's own zenoh session);
//! and viewers that connect and disconnect at once, or subscribe and read nothing, harm neither
//! the run nor another viewer.
//!
//! Needs `deploy/python-env.sh` (the venv with websockets and protobuf) and the release
//! binaries (`cargo build --release --workspace --bins`).

mod common;

use common::drivers::{python, repo};
use lfd_msg::camera::Frame;
use lfd_msg::vision::{BlobObservation, PixelState, PixelStatus};
use lfd_tests::{ChildProcess, Endpoints, TestBus, unique_prefix};
use serde_json::Value;
use std::collections::BTreeMap;
use std::process::{Command, Output, Stdio};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// `lfd run peg-in-hole --policy expert --realtime --view` with `episodes`, on its own
/// endpoint, prefix and view port.
fn start_run(test: &str, episodes: u32) -> (ChildProcess, String, String, u16) {
    let endpoint = Endpoints::next();
    let prefix = unique_prefix(test);
    let port = lfd_tests::free_tcp_port();
    let args: Vec<String> = [
        "run",
        "peg-in-hole",
        "--policy",
        "expert",
        "--episodes",
        &episodes.to_string(),
        "--realtime",
        "--view",
        "--view-port",
        &port.to_string(),
        "--listen",
        &endpoint,
        "--key-prefix",
        &prefix,
    ]
    .iter()
    .map(|s| (*s).to_owned())
    .collect();
    let mut lfd = ChildProcess::spawn("lfd", "lfd", &args);
    assert!(
        lfd.wait_output("zenoh peer listening", Duration::from_secs(30)),
        "{}",
        lfd.log()
    );
    (lfd, endpoint, prefix, port)
}

fn client(port: u16, args: &[&str]) -> Command {
    let mut c = Command::new(python());
    c.arg(repo().join("tests/python/foxglove_client.py"))
        .args([
            "--url",
            &format!("ws://127.0.0.1:{port}"),
            "--timeout",
            "90",
        ])
        .args(args);
    c
}

fn run_client(port: u16, args: &[&str]) -> Output {
    client(port, args)
        .output()
        .expect("running the Python Foxglove client")
}

fn json_lines(out: &Output) -> Vec<Value> {
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect()
}

fn text(out: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

fn kv(list: &Value, key: &str) -> Option<String> {
    list.as_array()?
        .iter()
        .find_map(|e| (e["key"] == key).then(|| e["value"].as_str().unwrap_or_default().to_owned()))
}

/// What this test's own session saw on the bus, by stamp.
#[derive(Default)]
struct Seen {
    frames: BTreeMap<(String, u64), (u32, u32, usize)>,
    blobs: BTreeMap<(String, u64), BlobObservation>,
    states: Vec<PixelState>,
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_foxglove_client_sees_the_cameras_and_the_detections_of_a_peg_in_hole_run() {
    let (mut lfd, endpoint, prefix, port) = start_run("view", 3);
    let bus = TestBus::connect(&endpoint, &prefix).await;
    let seen = Arc::new(Mutex::new(Seen::default()));
    let mut subs = Vec::new();
    for (key, kind) in [
        (format!("{prefix}/camera/*/frame"), 0),
        (format!("{prefix}/vision/*/blobs"), 1),
        (format!("{prefix}/vision/pixel_state"), 2),
    ] {
        let seen = seen.clone();
        let sub = bus
            .session
            .declare_subscriber(key)
            .callback(move |s| {
                let bytes = s.payload().to_bytes();
                let mut seen = seen.lock().unwrap();
                match kind {
                    0 => {
                        if let Ok(f) = lfd_msg::decode::<Frame>(&bytes) {
                            seen.frames.insert(
                                (f.camera.clone(), f.header.stamp_ns),
                                (f.width, f.height, f.data.len()),
                            );
                        }
                    }
                    1 => {
                        if let Ok(b) = lfd_msg::decode::<BlobObservation>(&bytes) {
                            seen.blobs.insert((b.camera.clone(), b.header.stamp_ns), b);
                        }
                    }
                    _ => {
                        if let Ok(p) = lfd_msg::decode::<PixelState>(&bytes) {
                            seen.states.push(p);
                        }
                    }
                }
            })
            .await
            .expect("a subscriber");
        subs.push(sub);
    }
    assert!(
        lfd.wait_output("view is alive", Duration::from_secs(60)),
        "{}",
        lfd.log()
    );
    let wanted = [
        ("/camera/cam1/image", "protobuf", "foxglove.RawImage"),
        ("/camera/cam2/image", "protobuf", "foxglove.RawImage"),
        (
            "/camera/cam1/annotations",
            "protobuf",
            "foxglove.ImageAnnotations",
        ),
        (
            "/camera/cam2/annotations",
            "protobuf",
            "foxglove.ImageAnnotations",
        ),
        ("/tf", "protobuf", "foxglove.FrameTransforms"),
        ("/scene", "protobuf", "foxglove.SceneUpdate"),
        ("/pixel_state", "json", "PixelState"),
        ("/robot/state", "json", "RobotState"),
        ("/health/vision", "json", "Health"),
    ];
    let topics: Vec<&str> = wanted.iter().map(|w| w.0).collect();
    let (channels, frames) = tokio::task::spawn_blocking(move || {
        let channels = run_client(port, &["channels", "--wait-topics", &topics.join(",")]);
        let frames = run_client(
            port,
            &[
                "subscribe",
                "--topics",
                "/camera/cam1/image,/camera/cam1/annotations,/camera/cam2/annotations",
                "--count",
                "40",
            ],
        );
        (channels, frames)
    })
    .await
    .unwrap();
    lfd.signal("TERM");
    let _ = lfd.wait_timeout(Duration::from_secs(30));
    assert!(channels.status.success(), "{}", text(&channels));
    assert!(
        frames.status.success(),
        "{}\n---- lfd run ----\n{}",
        text(&frames),
        lfd.log()
    );

    // The advertised channels and schemas.
    let advertised: BTreeMap<String, (String, String)> = json_lines(&channels)
        .iter()
        .find(|l| l["event"] == "channels")
        .and_then(|l| l["channels"].as_array().cloned())
        .expect("a channels line")
        .iter()
        .map(|c| {
            (
                c["topic"].as_str().unwrap_or_default().to_owned(),
                (
                    c["encoding"].as_str().unwrap_or_default().to_owned(),
                    c["schemaName"].as_str().unwrap_or_default().to_owned(),
                ),
            )
        })
        .collect();
    for (topic, encoding, schema) in wanted {
        assert_eq!(
            advertised.get(topic),
            Some(&(encoding.to_owned(), schema.to_owned())),
            "{topic} in {advertised:?}"
        );
    }

    // Frames and annotations against the bus.
    let seen = seen.lock().unwrap();
    let (mut images, mut matched, mut fresh) = (0, 0, 0);
    for line in json_lines(&frames) {
        if line["event"] != "message" {
            continue;
        }
        let m = &line["message"];
        let stamp = line["stamp_ns"].as_u64().expect("a stamp");
        match line["topic"].as_str() {
            Some("/camera/cam1/image") => {
                let key = ("cam1".to_owned(), stamp);
                let (w, h, len) = seen.frames[&key];
                assert_eq!(m["width"].as_u64(), Some(u64::from(w)), "{line}");
                assert_eq!(m["height"].as_u64(), Some(u64::from(h)), "{line}");
                assert_eq!(m["encoding"], "rgb8", "{line}");
                assert_eq!(m["step"].as_u64(), Some(u64::from(3 * w)), "{line}");
                assert_eq!(m["data_len"].as_u64(), Some(len as u64), "{line}");
                assert_eq!(m["frame_id"], "cam1");
                images += 1;
            }
            Some(topic) => {
                let camera = kv(&m["metadata"], "camera").expect("a camera");
                assert!(topic.contains(&camera), "{topic}: {camera}");
                let blobs = &seen.blobs[&(camera.clone(), stamp)];
                // Each circle at its blob's centroid, partial as the tracker said.
                let circles = m["circles"].as_array().cloned().unwrap_or_default();
                let expected: Vec<_> = [("red", &blobs.red), ("blue", &blobs.blue)]
                    .into_iter()
                    .filter_map(|(c, b)| b.as_ref().map(|b| (c, b)))
                    .collect();
                assert_eq!(circles.len(), expected.len(), "{line}");
                for (circle, (colour, b)) in circles.iter().zip(&expected) {
                    assert_eq!(kv(&circle["metadata"], "blob").as_deref(), Some(*colour));
                    assert_eq!(
                        kv(&circle["metadata"], "partial"),
                        Some(b.partial.to_string())
                    );
                    assert_eq!(circle["position"]["x"].as_f64(), Some(b.u_px), "{line}");
                    assert_eq!(circle["position"]["y"].as_f64(), Some(b.v_px), "{line}");
                }
                let status = kv(&m["texts"][0]["metadata"], "status").expect("a status");
                if status == "none" {
                    // A detection before the first pixel state: annotated alone.
                    continue;
                }
                // The camera's part of the bus pixel states that include this frame: the
                // annotation shows one of them (the first the view saw; a later one can differ,
                // e.g. a held value that expired in between).
                let parts: Vec<_> = seen
                    .states
                    .iter()
                    .filter_map(|s| {
                        let i = s.cameras.iter().position(|c| *c == camera)?;
                        (s.pixels[i].frame_ns == stamp).then_some(s.pixels[i])
                    })
                    .collect();
                assert!(
                    !parts.is_empty(),
                    "no bus pixel state of {camera} at {stamp}"
                );
                let text_meta = &m["texts"][0]["metadata"];
                let number =
                    |k: &str| kv(text_meta, k).map(|v| v.parse::<f64>().expect("a number"));
                let shown = (status.clone(), number("du_px"), number("dv_px"));
                let on_bus: Vec<_> = parts
                    .iter()
                    .map(|p| {
                        let name = match p.status {
                            PixelStatus::Fresh => "fresh",
                            PixelStatus::Held => "held",
                            PixelStatus::Invalid => "invalid",
                        };
                        let [u, v] = p.displacement_px.map_or([None, None], |d| d.map(Some));
                        (name.to_owned(), u, v)
                    })
                    .collect();
                assert!(
                    on_bus.contains(&shown),
                    "{camera} at {stamp}: the annotation shows {shown:?}, the bus states of the \
                     frame say {on_bus:?}\n{line}"
                );
                fresh += usize::from(status == "fresh");
                matched += 1;
            }
            None => panic!("no topic: {line}"),
        }
    }
    assert!(images >= 40, "{images} cam1 images decoded");
    assert!(
        matched >= 60,
        "{matched} annotations matched the bus pixel state"
    );
    assert!(fresh > 0, "no fresh pixel state among {matched}");
    drop(subs);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn viewers_that_churn_or_read_nothing_harm_neither_the_run_nor_another_viewer() {
    let (mut lfd, _endpoint, _prefix, port) = start_run("view_churn", 3);
    assert!(
        lfd.wait_output("view is alive", Duration::from_secs(60)),
        "{}",
        lfd.log()
    );
    let spawn = |args: &[&str]| {
        client(port, args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("a Python client")
    };
    // A viewer that subscribes to the images and never reads, and one that connects,
    // subscribes to everything and leaves at once, over and over.
    let idle = spawn(&["idle", "--secs", "8"]);
    let churn = spawn(&["churn", "--cycles", "100"]);
    let (idle, churn, reader) = tokio::task::spawn_blocking(move || {
        // Meanwhile another viewer gets its frames.
        let reader = run_client(
            port,
            &[
                "subscribe",
                "--topics",
                "/camera/cam2/image,/tf",
                "--count",
                "30",
            ],
        );
        (
            idle.wait_with_output().unwrap(),
            churn.wait_with_output().unwrap(),
            reader,
        )
    })
    .await
    .unwrap();
    assert!(reader.status.success(), "{}", text(&reader));
    let n = json_lines(&reader)
        .iter()
        .filter(|l| l["event"] == "message")
        .count();
    assert_eq!(n, 60, "{}", text(&reader));
    assert!(churn.status.success(), "{}", text(&churn));
    assert!(idle.status.success(), "{}", text(&idle));
    // The run goes on to its end, every episode a success, the view never restarted.
    let status = lfd.wait_timeout(Duration::from_secs(120));
    let log = lfd.log();
    assert!(status.is_some_and(|s| s.success()), "{log}");
    let successes = log
        .lines()
        .filter(|l| l.starts_with("episode ") && l.contains("): Success"))
        .count();
    assert_eq!(successes, 3, "{log}");
    assert!(log.contains("view stopped (exit status: 0)"), "{log}");
    assert!(!log.contains("restart"), "{log}");
}

/// `lfd record` during a run, then `lfd export-foxglove`: Foxglove's own Python MCAP reader
/// (`mcap`) with `protobuf` decodes the output's images, annotations and transforms from the
/// schemas in the file, and finds every raw channel beside them with the recorded count; then
/// `lfd replay --view` serves the recording to a Foxglove client.
#[test]
fn a_recording_exports_for_foxglove_and_replays_into_the_view() {
    let endpoint = Endpoints::next();
    let prefix = unique_prefix("view_export");
    let dir = lfd_tests::temp_dir("view_export");
    let input = dir.join("run.mcap");
    let output = dir.join("run.foxglove.mcap");
    let strings = |a: &[&str]| a.iter().map(|s| (*s).to_owned()).collect::<Vec<_>>();
    let mut lfd = ChildProcess::spawn(
        "lfd",
        "lfd",
        &strings(&[
            "run",
            "peg-in-hole",
            "--policy",
            "expert",
            "--episodes",
            "2",
            "--listen",
            &endpoint,
            "--key-prefix",
            &prefix,
        ]),
    );
    assert!(
        lfd.wait_output("zenoh peer listening", Duration::from_secs(30)),
        "{}",
        lfd.log()
    );
    let mut recorder = ChildProcess::spawn(
        "record",
        "lfd",
        &strings(&[
            "record",
            "--out",
            input.to_str().unwrap(),
            "--connect",
            &endpoint,
            "--key-prefix",
            &prefix,
        ]),
    );
    let status = lfd.wait_timeout(Duration::from_secs(180));
    assert!(status.is_some_and(|s| s.success()), "{}", lfd.log());
    recorder.signal("INT");
    assert!(
        recorder.wait_timeout(Duration::from_secs(30)).is_some(),
        "{}",
        recorder.log()
    );
    let export = Command::new(lfd_tests::bin_path("lfd"))
        .args(["export-foxglove"])
        .arg(&input)
        .arg(&output)
        .output()
        .unwrap();
    assert!(export.status.success(), "{}", text(&export));
    let check = Command::new(python())
        .arg(repo().join("tests/python/foxglove_mcap_check.py"))
        .arg(&output)
        .output()
        .unwrap();
    assert!(check.status.success(), "{}", text(&check));
    let report: Value = json_lines(&check).pop().expect("a report line");
    let topics = &report["topics"];
    let raw_frames = &topics[format!("{prefix}/camera/cam1/frame")];
    assert_eq!(
        (&raw_frames["encoding"], &raw_frames["schema"]),
        (&Value::from("cbor"), &Value::from("Frame"))
    );
    let n_frames = raw_frames["messages"].as_u64().unwrap();
    assert!(n_frames > 50, "{raw_frames}");
    let image = &topics["/camera/cam1/image"];
    assert_eq!(image["schema"], "foxglove.RawImage", "{image}");
    assert_eq!(
        image["messages"].as_u64(),
        Some(n_frames),
        "every frame an image"
    );
    assert_eq!(image["first"]["encoding"], "rgb8");
    assert_eq!(image["first"]["data_len"].as_u64(), Some(320 * 240 * 3));
    let ann = &topics["/camera/cam1/annotations"];
    assert_eq!(ann["schema"], "foxglove.ImageAnnotations", "{ann}");
    assert!(ann["messages"].as_u64().unwrap() >= n_frames, "{ann}");
    let tf = &topics["/tf"]["first"]["children"];
    assert_eq!(tf.as_array().map(Vec::len), Some(10), "{tf}");
    assert_eq!(topics["/scene"]["schema"], "foxglove.SceneUpdate");
    for (topic, t) in topics.as_object().unwrap() {
        assert_eq!(t["log_times_ordered"], true, "{topic}");
    }
    // Every raw channel of the input is in the output, with its count (the project's reader).
    let scan = lfd_recorder::reader::scan(&input).expect("the recording scans");
    assert!(scan.counts.len() >= 10, "{:?}", scan.counts);
    for (key, n) in &scan.counts {
        assert_eq!(topics[key]["messages"].as_u64(), Some(*n), "{key}");
    }

    // The recording replayed into the view (no bus subscriber needed), at half speed.
    let port = lfd_tests::free_tcp_port();
    let mut replay = ChildProcess::spawn(
        "replay",
        "lfd",
        &strings(&[
            "replay",
            input.to_str().unwrap(),
            "--view",
            "--view-port",
            &port.to_string(),
            "--rate",
            "0.5",
            "--listen",
            &Endpoints::next(),
        ]),
    );
    assert!(
        replay.wait_output("Foxglove WebSocket server on", Duration::from_secs(60)),
        "{}",
        replay.log()
    );
    let got = run_client(
        port,
        &[
            "subscribe",
            "--topics",
            "/camera/cam2/image,/camera/cam2/annotations",
            "--count",
            "5",
        ],
    );
    let _ = replay.wait_timeout(Duration::from_secs(60));
    assert!(got.status.success(), "{}\n{}", text(&got), replay.log());
    let images = json_lines(&got)
        .into_iter()
        .filter(|l| l["topic"] == "/camera/cam2/image")
        .count();
    assert_eq!(images, 5, "{}", text(&got));
    let _ = std::fs::remove_dir_all(dir);
}
