//! MCAP recordings through the processes: `lfd-recorder` and `lfd record` recording a running
//! `lfd-sim`, `lfd replay` publishing a recording again, the files read by Foxglove's Python
//! `mcap` reader, a `kill -9` of the recorder, and the errors of bad arguments and bad files.

use lfd_recorder::reader::{Ending, RecordedMessage, RecordingReader};
use lfd_tests::{ChildProcess, TIMEOUT, TestBus, run_lfd, temp_dir};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

mod common;
use common::drivers::python;

fn read_all(path: &Path) -> (Vec<RecordedMessage>, Ending) {
    let mut r = RecordingReader::open(path).unwrap_or_else(|e| panic!("{e}"));
    let mut v = Vec::new();
    while let Some(m) = r.next_message().unwrap_or_else(|e| panic!("{e}")) {
        v.push(m);
    }
    let ending = r.ending().cloned().expect("an ending");
    (v, ending)
}

/// Payloads per key below `prefix`, in file order.
fn by_key(messages: &[RecordedMessage], prefix: &str) -> BTreeMap<String, Vec<Vec<u8>>> {
    let mut out: BTreeMap<String, Vec<Vec<u8>>> = BTreeMap::new();
    for m in messages {
        let below = m
            .channel
            .key
            .strip_prefix(prefix)
            .and_then(|k| k.strip_prefix('/'))
            .unwrap_or_else(|| panic!("{} is not under {prefix}", m.channel.key));
        out.entry(below.to_owned())
            .or_default()
            .push(m.data.clone());
    }
    out
}

/// Runs a Python script with `args`; its stdout parsed as JSON.
fn run_python(script: &str, args: &[&str]) -> serde_json::Value {
    let out = Command::new(python())
        .arg("-c")
        .arg(script)
        .args(args)
        .output()
        .expect("running python");
    assert!(
        out.status.success(),
        "python failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "python printed no JSON ({e}):\n{}",
            String::from_utf8_lossy(&out.stdout)
        )
    })
}

/// Stops a service with SIGTERM and checks that it exits cleanly.
fn stop(child: &mut ChildProcess) {
    child.signal("TERM");
    let status = child
        .wait_timeout(TIMEOUT)
        .unwrap_or_else(|| panic!("{} did not stop on SIGTERM:\n{}", child.name, child.log()));
    assert!(
        status.success(),
        "{} exited with {status}:\n{}",
        child.name,
        child.log()
    );
}

/// Records the real-time obstacle simulator with `lfd-recorder` until its health counts
/// `messages` written and a chunk on disk.
async fn record_sim(bus: &TestBus, out: &Path, messages: f64) -> ChildProcess {
    let out = out.to_str().unwrap();
    let mut recorder = bus.start("recorder", "lfd-recorder", &["--out", out]).await;
    let mut sim = bus
        .start(
            "sim",
            "lfd-sim",
            &["--scene", "obstacle", "--realtime", "--seed", "1"],
        )
        .await;
    let health = bus
        .subscribe(&bus.key(lfd_msg::topics::HEALTH, &["recorder"]))
        .await;
    // The recorder's health counts what it wrote.
    let h = lfd_tests::health_until(&health, Duration::from_secs(30), |h| {
        h.counters.get("messages").is_some_and(|n| *n >= messages)
            && h.counters.get("chunks").is_some_and(|n| *n > 0.0)
    })
    .await
    .unwrap_or_else(|| {
        panic!("the recorder's health never counted {messages} messages in a chunk")
    });
    for counter in ["messages", "bytes", "chunks"] {
        assert!(
            h.counters.get(counter).is_some_and(|v| *v > 0.0),
            "{counter}: {:?}",
            h.counters
        );
    }
    assert_eq!(h.counters.get("dropped"), Some(&0.0), "{:?}", h.counters);
    assert!(h.received > 0, "{h:?}");
    stop(&mut recorder);
    stop(&mut sim);
    recorder
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_replayed_recording_records_byte_for_byte_the_same() {
    let dir = temp_dir("record_replay");
    let bus = TestBus::open("record_replay").await;
    let first = dir.join("first.mcap");
    // About 3 s of the simulator (some 150 messages a second).
    let recorder = record_sim(&bus, &first, 400.0).await;
    let (recorded, ending) = read_all(&first);
    assert_eq!(ending, Ending::Complete, "{}", recorder.log());
    let original = by_key(&recorded, &bus.prefix);
    for key in ["robot/state", "sim/clock", "sim/truth", "health/sim"] {
        assert!(
            original.contains_key(key),
            "{key} not recorded: {:?}",
            original.keys()
        );
    }
    assert!(
        original["robot/state"].len() > 50,
        "{}",
        original["robot/state"].len()
    );
    assert!(
        !original.contains_key("health/recorder"),
        "the recorder records its own health"
    );

    // Replay under another prefix, into a second recorder.
    let replay_bus = TestBus {
        session: bus.session.clone(),
        prefix: format!("{}_replay", bus.prefix),
        endpoint: bus.endpoint.clone(),
    };
    let second = dir.join("second.mcap");
    let health2 = replay_bus
        .subscribe(&replay_bus.key(lfd_msg::topics::HEALTH, &["recorder"]))
        .await;
    let mut recorder2 = replay_bus
        .start(
            "recorder",
            "lfd-recorder",
            &["--out", second.to_str().unwrap()],
        )
        .await;
    let file = first.to_str().unwrap().to_owned();
    let args = [
        "replay",
        file.as_str(),
        "--rate",
        "4",
        "--key-prefix",
        replay_bus.prefix.as_str(),
        "--connect",
        bus.endpoint.as_str(),
    ]
    .map(String::from);
    let (status, out) = tokio::task::spawn_blocking(move || {
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        run_lfd(&args, TIMEOUT)
    })
    .await
    .unwrap();
    assert!(status.is_some_and(|s| s.success()), "{out}");
    assert!(
        out.contains(&format!("total: {} messages replayed", recorded.len())),
        "{out}"
    );
    // Stopped once it has received every replayed message.
    assert!(
        lfd_tests::health_until(&health2, TIMEOUT, |h| h.received >= recorded.len() as u64)
            .await
            .is_some(),
        "the second recorder did not receive the {} replayed messages:\n{}",
        recorded.len(),
        recorder2.log()
    );
    stop(&mut recorder2);
    let (again, ending) = read_all(&second);
    assert_eq!(ending, Ending::Complete);
    let replayed = by_key(&again, &replay_bus.prefix);
    assert_eq!(
        replayed.keys().collect::<Vec<_>>(),
        original.keys().collect::<Vec<_>>()
    );
    for (key, payloads) in &original {
        let r = &replayed[key];
        assert_eq!(r.len(), payloads.len(), "{key}: message count");
        for (i, (a, b)) in payloads.iter().zip(r).enumerate() {
            assert!(a == b, "{key}: message {i} differs after the replay");
        }
    }
}

const PY_CHECK: &str = r#"
import json, sys, cbor2
from mcap.reader import make_reader
counts, types, bad = {}, {}, []
with open(sys.argv[1], "rb") as f:
    reader = make_reader(f)
    summary = reader.get_summary()
    schemas = {}
    for sid, s in summary.schemas.items():
        doc = json.loads(s.data)
        schemas[sid] = {"name": s.name, "encoding": s.encoding, "title": doc.get("title"),
                        "has_header": "header" in doc.get("properties", {})}
    channels = {c.topic: {"encoding": c.message_encoding, "schema": schemas[c.schema_id]["name"]}
                for c in summary.channels.values()}
    stats = {summary.channels[cid].topic: n
             for cid, n in summary.statistics.channel_message_counts.items()}
    for schema, channel, message in reader.iter_messages():
        counts[channel.topic] = counts.get(channel.topic, 0) + 1
        try:
            doc = cbor2.loads(message.data)
        except Exception as e:
            bad.append(f"{channel.topic}: cbor2: {e}")
            continue
        h = doc["header"]
        if message.log_time != h["stamp_ns"]:
            bad.append(f"{channel.topic}: log_time {message.log_time} != stamp_ns {h['stamp_ns']}")
        if message.sequence != h["seq"] % 2**32:
            bad.append(f"{channel.topic}: sequence {message.sequence} != seq {h['seq']}")
        if schema.name != schemas[channel.schema_id]["name"]:
            bad.append(f"{channel.topic}: schema {schema.name}")
print(json.dumps({"schemas": list(schemas.values()), "channels": channels, "stats": stats,
                  "counts": counts, "bad": bad[:20]}))
"#;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn lfd_record_writes_a_file_the_python_mcap_reader_reads() {
    let dir = temp_dir("record_python");
    let bus = TestBus::open("record_python").await;
    let mut sim = bus
        .start(
            "sim",
            "lfd-sim",
            &["--scene", "obstacle", "--realtime", "--seed", "2"],
        )
        .await;
    let file = dir.join("run.mcap");
    let path = file.to_str().unwrap().to_owned();
    let (endpoint, prefix) = (bus.endpoint.clone(), bus.prefix.clone());
    let (status, out) = tokio::task::spawn_blocking(move || {
        run_lfd(
            &[
                "record",
                "--out",
                &path,
                "--duration",
                "2.5",
                "--connect",
                &endpoint,
                "--key-prefix",
                &prefix,
            ],
            TIMEOUT,
        )
    })
    .await
    .unwrap();
    stop(&mut sim);
    assert!(status.is_some_and(|s| s.success()), "{out}");
    // The printed per-topic counts.
    let mut printed: BTreeMap<String, u64> = BTreeMap::new();
    for line in out.lines() {
        let f: Vec<&str> = line.split_whitespace().collect();
        if f.len() == 4 && f[0].starts_with(&bus.prefix) {
            printed.insert(f[0].to_owned(), f[2].parse().unwrap());
        }
    }
    assert!(printed.len() >= 4, "{out}");
    assert!(out.contains("skipped 0, dropped 0"), "{out}");

    let v = run_python(PY_CHECK, &[file.to_str().unwrap()]);
    assert_eq!(v["bad"], serde_json::json!([]), "{v}");
    let channels = v["channels"].as_object().unwrap();
    let types: BTreeMap<&str, &str> = [
        ("robot/state", "RobotState"),
        ("sim/clock", "SimClock"),
        ("sim/truth", "SceneTruth"),
        ("health/sim", "Health"),
    ]
    .into();
    for (below, ty) in &types {
        let key = format!("{}/{below}", bus.prefix);
        let c = &channels[&key];
        assert_eq!(c["encoding"], "cbor", "{key}: {v}");
        assert_eq!(c["schema"], *ty, "{key}: {v}");
    }
    // A schema per type, named by the type, a JSON Schema of its fields.
    let schemas = v["schemas"].as_array().unwrap();
    let mut names: Vec<&str> = schemas
        .iter()
        .map(|s| s["name"].as_str().unwrap())
        .collect();
    names.sort();
    let mut distinct = names.clone();
    distinct.dedup();
    assert_eq!(names, distinct, "one schema per type: {v}");
    for s in schemas {
        assert_eq!(s["encoding"], "jsonschema", "{v}");
        assert_eq!(s["title"], s["name"], "{v}");
        assert_eq!(s["has_header"], true, "{v}");
    }
    // Counts: the summary's statistics, the messages read, what lfd record printed.
    for (key, n) in &printed {
        assert_eq!(v["stats"][key], *n, "{key}: {v}");
        assert_eq!(v["counts"][key], *n, "{key}: {v}");
    }
    assert_eq!(v["counts"].as_object().unwrap().len(), printed.len(), "{v}");

    // Uncompressed chunks (`--compression none`) read the same.
    let raw = dir.join("uncompressed.mcap");
    small_recording_with(&raw, lfd_recorder::Compression::None);
    let v = run_python(PY_CHECK, &[raw.to_str().unwrap()]);
    assert_eq!(v["bad"], serde_json::json!([]), "{v}");
    assert_eq!(v["counts"]["lfd/sim/clock"], 5, "{v}");
    assert_eq!(v["stats"]["lfd/sim/clock"], 5, "{v}");
}

const PY_STREAM: &str = r#"
import json, sys, cbor2
from mcap.stream_reader import StreamReader
from mcap.records import Channel, Message, Footer
channels, seqs, error, footer = {}, {}, None, False
with open(sys.argv[1], "rb") as f:
    try:
        for r in StreamReader(f).records:
            if isinstance(r, Channel):
                channels[r.id] = r.topic
            elif isinstance(r, Message):
                seqs.setdefault(channels[r.channel_id], []).append(cbor2.loads(r.data)["header"]["seq"])
            elif isinstance(r, Footer):
                footer = True
    except Exception as e:
        error = type(e).__name__
print(json.dumps({"seqs": seqs, "error": error, "footer": footer}))
"#;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn kill_9_leaves_a_file_read_up_to_its_last_complete_chunk() {
    let dir = temp_dir("record_kill");
    let bus = TestBus::open("record_kill").await;
    let file = dir.join("killed.mcap");
    let mut sim = bus
        .start(
            "sim",
            "lfd-sim",
            &["--scene", "obstacle", "--realtime", "--seed", "3"],
        )
        .await;
    let health = bus
        .subscribe(&bus.key(lfd_msg::topics::HEALTH, &["recorder"]))
        .await;
    let mut recorder = bus
        .start(
            "recorder",
            "lfd-recorder",
            &["--out", file.to_str().unwrap()],
        )
        .await;
    // A few seconds at ~150 small messages a second: far below the 4 MiB chunk size, so only
    // the 1 s age rule puts chunks on disk. Killed once its health counts 3 chunks written.
    assert!(
        lfd_tests::health_until(&health, Duration::from_secs(30), |h| {
            h.counters.get("chunks").is_some_and(|n| *n >= 3.0)
        })
        .await
        .is_some(),
        "the recorder never wrote 3 chunks:\n{}",
        recorder.log()
    );
    recorder.kill();
    stop(&mut sim);

    let v = run_python(PY_STREAM, &[file.to_str().unwrap()]);
    assert_eq!(v["footer"], false, "{v}");
    let seqs = v["seqs"].as_object().unwrap();
    let total: usize = seqs.values().map(|s| s.as_array().unwrap().len()).sum();
    assert!(
        total >= 150,
        "at least the chunks of the first seconds: {total} messages"
    );
    // Every message up to the cut: on each key, consecutive sequence numbers.
    for (key, s) in seqs {
        let s: Vec<u64> = s
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_u64().unwrap())
            .collect();
        assert!(
            s.windows(2).all(|w| w[1] == w[0] + 1),
            "{key}: a gap in {s:?}"
        );
    }
    // The Rust reader reads the same messages and says the file was not closed.
    let (messages, ending) = read_all(&file);
    assert_eq!(messages.len(), total);
    let Ending::Truncated { reason, .. } = ending else {
        panic!("{ending:?}")
    };
    assert!(
        reason.contains("not closed") || reason.contains("was cut"),
        "{reason}"
    );
}

/// A small valid recording written with the library (no services needed).
fn small_recording(path: &Path) {
    small_recording_with(path, lfd_recorder::Compression::Zstd);
}

fn small_recording_with(path: &Path, compression: lfd_recorder::Compression) {
    recording_of(
        path,
        5,
        lfd_recorder::WriterOptions {
            compression,
            ..lfd_recorder::WriterOptions::default()
        },
    );
}

/// `n` clock messages on `lfd/sim/clock`.
fn recording_of(path: &Path, n: u64, options: lfd_recorder::WriterOptions) {
    use lfd_msg::sim::SimClock;
    use lfd_msg::{ClockKind, Header, encode};
    let mut w = lfd_recorder::writer::RecordingWriter::create(path, "lfd", options).unwrap();
    for i in 0..n {
        let clock = SimClock {
            header: Header::new("sim", i, 20_000_000 * i, ClockKind::Sim),
            episode: 1,
            tick: i,
            episode_time_ns: 20_000_000 * i,
            lockstep: false,
            control_period_ns: 20_000_000,
            camera_period_ns: 0,
        };
        w.write("lfd/sim/clock", &encode(&clock).unwrap(), i)
            .unwrap();
    }
    w.finish().unwrap();
}

fn fails_with(args: &[&str], bin: &str, expected: &[&str]) {
    let args: Vec<String> = args.iter().map(|s| (*s).to_owned()).collect();
    let mut child = ChildProcess::spawn(bin, bin, &args);
    let status = child.wait_timeout(TIMEOUT).expect("it ends");
    let out = child.log();
    assert!(!status.success(), "{bin} {args:?} succeeded:\n{out}");
    for e in expected {
        assert!(out.contains(e), "{bin} {args:?}: `{e}` not in:\n{out}");
    }
}

#[test]
fn bad_arguments_and_bad_files_are_errors_that_say_what_is_wrong() {
    let dir = temp_dir("record_errors");
    let d = |name: &str| dir.join(name).to_str().unwrap().to_owned();
    fails_with(
        &["replay", &d("nope.mcap")],
        "lfd",
        &["nope.mcap does not exist"],
    );
    std::fs::write(dir.join("text.mcap"), "just some text").unwrap();
    fails_with(
        &["replay", &d("text.mcap")],
        "lfd",
        &[
            "text.mcap is not an MCAP recording",
            "instead of the MCAP magic",
        ],
    );
    small_recording(&dir.join("ok.mcap"));
    fails_with(&["replay", &d("ok.mcap"), "--rate=-1"], "lfd", &["--rate"]);
    fails_with(
        &["replay", &d("ok.mcap"), "--key-prefix", "a b"],
        "lfd",
        &["--key-prefix"],
    );
    fails_with(
        &["replay", &d("ok.mcap"), "--topics", "robot/state"],
        "lfd",
        &["no channel", "lfd/sim/clock"],
    );
    fails_with(
        &["replay", &d("ok.mcap"), "--wait-secs", "0.5"],
        "lfd",
        &["no subscriber for any of the 1 keys", "lfd/sim/clock"],
    );
    // A truncated copy: what is complete is read, the cut is named.
    let bytes = std::fs::read(dir.join("ok.mcap")).unwrap();
    std::fs::write(dir.join("cut.mcap"), &bytes[..bytes.len() - 40]).unwrap();
    let (m, ending) = read_all(&dir.join("cut.mcap"));
    assert_eq!(m.len(), 5, "the data section is complete");
    assert!(matches!(ending, Ending::Truncated { .. }), "{ending:?}");
    std::fs::write(dir.join("cut-early.mcap"), &bytes[..60]).unwrap();
    fails_with(
        &["replay", &d("cut-early.mcap")],
        "lfd",
        &["cut-early.mcap has no messages", "was cut"],
    );

    fails_with(
        &["record", "--out", &d("ok.mcap"), "--duration", "1"],
        "lfd",
        &["ok.mcap", "exists already"],
    );
    fails_with(
        &["record", "--out", &d("x.mcap"), "--topics", "/robot"],
        "lfd",
        &["--topics `/robot`", "below the key prefix"],
    );
    fails_with(
        &["record", "--out", &d("x.mcap"), "--duration=-2"],
        "lfd",
        &["--duration"],
    );
    fails_with(
        &["--out", &d("no/such/dir/x.mcap")],
        "lfd-recorder",
        &["no/such/dir", "does not exist"],
    );
    fails_with(
        &["--out", &d("y.mcap"), "--duration", "0"],
        "lfd-recorder",
        &["--duration must be a positive number"],
    );
    fails_with(
        &["--out", &d("y.mcap"), "--topics", "a//b"],
        "lfd-recorder",
        &["--topics `a//b`"],
    );
    assert!(!dir.join("x.mcap").exists() && !dir.join("y.mcap").exists());
}

/// A tmpfs of a given size mounted on a new directory, unmounted (and removed) when dropped.
struct Tmpfs {
    dir: PathBuf,
}

impl Tmpfs {
    /// Mounts it; `Err(why)` when this machine does not allow it (not root, no `mount`).
    fn mount(test: &str, size: &str) -> Result<Tmpfs, String> {
        let uid = Command::new("id")
            .arg("-u")
            .output()
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_owned())
            .unwrap_or_default();
        if uid != "0" {
            return Err(format!(
                "mounting a tmpfs needs root (running as uid {uid}); run the tests as root"
            ));
        }
        let dir = temp_dir(test);
        let out = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(&dir)
            .output()
            .map_err(|e| format!("running mount: {e}"))?;
        if !out.status.success() {
            return Err(format!(
                "mount -t tmpfs failed: {}",
                String::from_utf8_lossy(&out.stderr).trim()
            ));
        }
        Ok(Tmpfs { dir })
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.dir).status();
        let _ = std::fs::remove_dir(&self.dir);
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn needs_root_a_full_disk_ends_the_recording_keeping_every_complete_chunk() {
    let fs = match Tmpfs::mount("record_full", "2m") {
        Ok(fs) => fs,
        Err(why) => {
            lfd_tests::netns::skip_without_root(
                "record_full",
                &format!("needs root to mount a 2 MB tmpfs: {why}"),
            );
            return;
        }
    };
    let file = fs.dir.join("full.mcap");
    let bus = TestBus::open("record_full").await;
    let health = bus
        .subscribe(&bus.key(lfd_msg::topics::HEALTH, &["recorder"]))
        .await;
    // Uncompressed peg-in-hole frames (two 230 kB images a tick) in 256 KiB chunks: a few
    // chunks fill the 2 MB at once.
    let mut recorder = bus
        .start(
            "recorder",
            "lfd-recorder",
            &[
                "--out",
                file.to_str().unwrap(),
                "--compression",
                "none",
                "--chunk-mib",
                "0.25",
            ],
        )
        .await;
    let mut sim = bus
        .start(
            "sim",
            "lfd-sim",
            &["--scene", "peg-in-hole", "--realtime", "--seed", "1"],
        )
        .await;
    // The recorder stops by itself, with an error.
    let status = recorder
        .wait_timeout(Duration::from_secs(180))
        .unwrap_or_else(|| panic!("the recorder did not stop:\n{}", recorder.log()));
    stop(&mut sim);
    let log = recorder.log();
    assert!(!status.success(), "{log}");
    for expected in [
        "full.mcap",
        "No space left on device",
        "ends after its last complete chunk",
        "messages of the open chunk were lost",
    ] {
        assert!(log.contains(expected), "`{expected}` not in:\n{log}");
    }
    // Its last health says so.
    let last = lfd_tests::decode_all::<lfd_msg::health::Health>(&health)
        .pop()
        .expect("a health message of the recorder");
    assert_eq!(
        last.counters.get("write_failures"),
        Some(&1.0),
        "{:?}",
        last.counters
    );
    let kept = last.counters["messages"];

    // The file holds every message up to its end, consecutive on each key.
    let (messages, ending) = read_all(&file);
    assert!(!messages.is_empty(), "{ending:?}\n{log}");
    assert_eq!(messages.len() as f64, kept, "{ending:?}");
    let mut seqs: BTreeMap<String, Vec<u32>> = BTreeMap::new();
    for m in &messages {
        seqs.entry(m.channel.key.clone())
            .or_default()
            .push(m.sequence);
    }
    for (key, s) in &seqs {
        assert!(
            s.windows(2).all(|w| w[1] == w[0] + 1),
            "{key}: a gap in {s:?}"
        );
    }
    assert!(
        seqs.keys().any(|k| k.ends_with("/frame")),
        "frames were recorded: {:?}",
        seqs.keys()
    );
    // Closed where its last chunk ends (the truncation freed the room for the footer), and
    // Foxglove's reader reads the same messages and the footer without an error.
    assert_eq!(ending, Ending::Complete, "{log}");
    let v = run_python(PY_STREAM, &[file.to_str().unwrap()]);
    assert_eq!(v["error"], serde_json::Value::Null, "{v}");
    assert_eq!(v["footer"], true, "{v}");
    let total: usize = v["seqs"]
        .as_object()
        .unwrap()
        .values()
        .map(|s| s.as_array().unwrap().len())
        .sum();
    assert_eq!(total, messages.len(), "{v}");
}

/// MCAP opcodes (spec, "Records").
const OP_FOOTER: u8 = 0x02;
const OP_CHUNK: u8 = 0x06;

/// The top-level records of an MCAP file: (opcode, start, end), after the 8-byte magic.
fn records(bytes: &[u8]) -> Vec<(u8, usize, usize)> {
    let mut out = Vec::new();
    let mut pos = 8;
    while pos + 9 <= bytes.len() {
        let len = u64::from_le_bytes(bytes[pos + 1..pos + 9].try_into().unwrap()) as usize;
        out.push((bytes[pos], pos, pos + 9 + len));
        pos += 9 + len;
        if bytes[out.last().unwrap().1] == OP_FOOTER {
            break;
        }
    }
    out
}

/// Replays `file` into `bus`; its exit status, its output and the clock messages received.
async fn replay_into(bus: &TestBus, file: &Path) -> (bool, String, usize) {
    let sub = bus
        .subscribe(&bus.key(lfd_msg::topics::SIM_CLOCK, &[]))
        .await;
    let args = [
        "replay".to_owned(),
        file.to_str().unwrap().to_owned(),
        "--rate".to_owned(),
        "0".to_owned(),
        "--key-prefix".to_owned(),
        bus.prefix.clone(),
        "--connect".to_owned(),
        bus.endpoint.clone(),
    ];
    let (status, out) = tokio::task::spawn_blocking(move || {
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        run_lfd(&args, TIMEOUT)
    })
    .await
    .unwrap();
    // Every message replay says it sent, then any more already there.
    let sent: usize = out
        .split("total: ")
        .nth(1)
        .and_then(|rest| rest.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or(0);
    let mut n = 0;
    let mut got = 0;
    if sent > 0 {
        got = lfd_tests::collect_until::<lfd_msg::sim::SimClock>(&sub, TIMEOUT, |_| {
            n += 1;
            n == sent
        })
        .await
        .unwrap_or_else(|v| v)
        .len();
    }
    got += lfd_tests::decode_all::<lfd_msg::sim::SimClock>(&sub).len();
    (status.is_some_and(|s| s.success()), out, got)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn replay_of_a_cut_or_corrupt_recording_sends_the_chunks_before_and_names_the_damage() {
    let dir = temp_dir("record_damaged");
    let bus = TestBus::open("record_damaged").await;
    // Six messages, one chunk each, uncompressed (a flipped byte is then a CRC mismatch, not
    // a zstd error).
    let good = dir.join("good.mcap");
    recording_of(
        &good,
        6,
        lfd_recorder::WriterOptions {
            compression: lfd_recorder::Compression::None,
            chunk_bytes: 1,
            ..lfd_recorder::WriterOptions::default()
        },
    );
    let bytes = std::fs::read(&good).unwrap();
    let chunks: Vec<(usize, usize)> = records(&bytes)
        .into_iter()
        .filter(|r| r.0 == OP_CHUNK)
        .map(|r| (r.1, r.2))
        .collect();
    assert_eq!(chunks.len(), 6, "one chunk a message");

    // Cut in the middle of the fourth chunk: the three before are replayed, the cut is named,
    // and the exit status is success (a killed recorder's file is still worth replaying).
    let cut = dir.join("cut.mcap");
    let (start, end) = chunks[3];
    std::fs::write(&cut, &bytes[..(start + end) / 2]).unwrap();
    let before = std::fs::read(&cut).unwrap();
    let (ok, out, got) = replay_into(&bus, &cut).await;
    assert!(ok, "{out}");
    assert!(out.contains("total: 3 messages replayed"), "{out}");
    assert!(
        out.contains("the recording is truncated") && out.contains("was cut"),
        "{out}"
    );
    assert_eq!(got, 3, "{out}");
    assert_eq!(
        std::fs::read(&cut).unwrap(),
        before,
        "replay changed the file"
    );

    // One flipped bit in the third chunk's message: its CRC does not match; the two chunks
    // before are replayed, none after (the reader stops at the first damaged record).
    let flipped = dir.join("flipped.mcap");
    let mut bad = bytes.clone();
    let (_, end) = chunks[2];
    bad[end - 3] ^= 0x04;
    std::fs::write(&flipped, &bad).unwrap();
    let (ok, out, got) = replay_into(&bus, &flipped).await;
    assert!(ok, "{out}");
    assert!(out.contains("total: 2 messages replayed"), "{out}");
    assert!(
        out.contains(&format!("the chunk at byte {} is corrupt", chunks[2].0))
            && out.to_lowercase().contains("crc"),
        "{out}"
    );
    assert_eq!(got, 2, "{out}");
    assert_eq!(
        std::fs::read(&flipped).unwrap(),
        bad,
        "replay changed the file"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
