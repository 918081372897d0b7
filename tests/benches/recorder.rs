//! The MCAP recorder's sustained rate beside what the simulator publishes, in one run:
//! `cargo bench -p lfd_tests --bench recorder` (needs `cargo build --release --workspace
//! --bins` first for `lfd-sim` and `lfd-recorder`).
//!
//! `lfd-sim --scene peg-in-hole --realtime` publishes, every 20 ms tick, the robot state, the
//! clock, the scene truth and, for each of its two cameras, a 320x240 RGB frame and its
//! ground-truth pixels. `lfd-recorder` records everything (`**`) for [`SHORT_SECS`] with
//! uncompressed chunks, then with zstd chunks, then for a minute with zstd (the default; the
//! size of a one-minute recording), with the CPU time the recorder and the simulator used
//! (`/proc/PID/stat`, in % of one core). Each row is measured from the file: the messages and payload bytes
//! recorded over the span of their receive times, and what the simulator published in the
//! same span, from the header sequence numbers (last - first + 1 on each key): a gap between
//! the two is a message lost on the way (frames are latest-only in real time) or dropped by a
//! recorder that could not keep up.
//!
//! Nothing is asserted (the figures depend on the machine and its load).

use lfd_recorder::reader::{Ending, RecordingReader};
use lfd_tests::{TIMEOUT, TestBus, temp_dir};
use std::collections::BTreeMap;
use std::path::Path;
use std::time::Duration;

/// Length of the two short runs (seconds).
const SHORT_SECS: f64 = 20.0;
/// Length of the long run (seconds).
const LONG_SECS: f64 = 60.0;

#[derive(Debug, Default)]
struct KeyFigures {
    messages: u64,
    bytes: u64,
    first_seq: u64,
    last_seq: u64,
}

struct Row {
    label: String,
    span_secs: f64,
    recorded: u64,
    recorded_bytes: u64,
    published: u64,
    published_frames: u64,
    recorded_frames: u64,
    file_bytes: u64,
    ending: Ending,
    /// CPU seconds of the recorder and of the simulator during the run.
    recorder_cpu: f64,
    sim_cpu: f64,
}

fn cpu_secs(pid: u32) -> f64 {
    lfd_tests::process_cpu_secs(pid)
}

fn measure(label: &str, path: &Path, recorder_cpu: f64, sim_cpu: f64) -> Row {
    let mut r = RecordingReader::open(path).expect("the recording");
    let mut keys: BTreeMap<String, KeyFigures> = BTreeMap::new();
    let (mut first, mut last) = (u64::MAX, 0u64);
    while let Some(m) = r.next_message().expect("reading") {
        let seq = decoded_seq(&m.data);
        let k = keys.entry(m.channel.key.clone()).or_insert(KeyFigures {
            first_seq: seq,
            ..KeyFigures::default()
        });
        k.messages += 1;
        k.bytes += m.data.len() as u64;
        k.last_seq = seq;
        first = first.min(m.publish_time);
        last = last.max(m.publish_time);
    }
    let sim_keys = keys.iter().filter(|(k, _)| !k.contains("/health/"));
    let (mut published, mut published_frames, mut recorded_frames) = (0, 0, 0);
    for (key, k) in sim_keys {
        let n = k.last_seq + 1 - k.first_seq;
        published += n;
        if key.ends_with("/frame") {
            published_frames += n;
            recorded_frames += k.messages;
        }
    }
    Row {
        label: label.to_owned(),
        span_secs: (last.saturating_sub(first)) as f64 / 1e9,
        recorded: keys
            .iter()
            .filter(|(k, _)| !k.contains("/health/"))
            .map(|(_, k)| k.messages)
            .sum(),
        recorded_bytes: keys
            .iter()
            .filter(|(k, _)| !k.contains("/health/"))
            .map(|(_, k)| k.bytes)
            .sum(),
        published,
        published_frames,
        recorded_frames,
        file_bytes: std::fs::metadata(path).map(|m| m.len()).unwrap_or(0),
        ending: r.ending().cloned().unwrap_or(Ending::Complete),
        recorder_cpu,
        sim_cpu,
    }
}

/// The header's `seq` of a CBOR message (every lfd message has one).
fn decoded_seq(bytes: &[u8]) -> u64 {
    use serde_cbor::Value;
    let v: Value = serde_cbor::from_slice(bytes).expect("CBOR");
    let Value::Map(m) = v else {
        panic!("not a map")
    };
    let Some(Value::Map(h)) = m.get(&Value::Text("header".into())) else {
        panic!("no header")
    };
    match h.get(&Value::Text("seq".into())) {
        Some(Value::Integer(i)) => *i as u64,
        other => panic!("seq is {other:?}"),
    }
}

fn main() {
    if std::env::args().any(|a| a == "--list") {
        return;
    }
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("a runtime");
    let rows = runtime.block_on(async {
        let dir = temp_dir("bench_recorder");
        let bus = TestBus::open("bench_recorder").await;
        let mut sim = bus
            .start(
                "sim",
                "lfd-sim",
                &[
                    "--scene",
                    "peg-in-hole",
                    "--realtime",
                    "--seed",
                    "1",
                    "--width",
                    "320",
                    "--height",
                    "240",
                ],
            )
            .await;
        // Let the renderer warm up.
        tokio::time::sleep(Duration::from_secs(2)).await;
        let mut rows = Vec::new();
        for (i, (label, compression, secs)) in [
            ("none, 20 s", "none", SHORT_SECS),
            ("zstd, 20 s", "zstd", SHORT_SECS),
            ("zstd, 60 s", "zstd", LONG_SECS),
        ]
        .into_iter()
        .enumerate()
        {
            let name = format!("recorder{i}");
            let path = dir.join(format!("{name}.mcap"));
            let mut rec = bus
                .start(
                    &name,
                    "lfd-recorder",
                    &[
                        "--name",
                        &name,
                        "--out",
                        path.to_str().unwrap(),
                        "--compression",
                        compression,
                    ],
                )
                .await;
            let (rec0, sim0) = (cpu_secs(rec.pid()), cpu_secs(sim.pid()));
            tokio::time::sleep(Duration::from_secs_f64(secs)).await;
            let (rec_cpu, sim_cpu) = (cpu_secs(rec.pid()) - rec0, cpu_secs(sim.pid()) - sim0);
            rec.signal("TERM");
            let status = rec.wait_timeout(TIMEOUT);
            assert!(
                status.is_some_and(|s| s.success()),
                "the recorder did not stop cleanly:\n{}",
                rec.log()
            );
            let dropped = rec
                .log()
                .lines()
                .find(|l| l.contains("recording closed"))
                .unwrap_or_default()
                .to_owned();
            eprintln!("{label}: {dropped}");
            rows.push(measure(label, &path, rec_cpu, sim_cpu));
            let _ = std::fs::remove_file(&path);
        }
        sim.kill();
        rows
    });
    println!();
    println!(
        "| run | span s | recorded msg/s | recorded MB/s | sim published msg/s | missing msgs | frames recorded/published | file MB | file MB per minute | recorder CPU | sim CPU | ending |"
    );
    println!("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |");
    for r in &rows {
        let s = r.span_secs.max(1e-9);
        println!(
            "| {} | {:.1} | {:.1} | {:.2} | {:.1} | {} | {}/{} | {:.1} | {:.1} | {:.0} % | {:.0} % | {} |",
            r.label,
            r.span_secs,
            r.recorded as f64 / s,
            r.recorded_bytes as f64 / 1e6 / s,
            r.published as f64 / s,
            r.published - r.recorded,
            r.recorded_frames,
            r.published_frames,
            r.file_bytes as f64 / 1e6,
            r.file_bytes as f64 / 1e6 / s * 60.0,
            100.0 * r.recorder_cpu / s,
            100.0 * r.sim_cpu / s,
            match &r.ending {
                Ending::Complete => "complete".to_owned(),
                Ending::Truncated { .. } => "truncated".to_owned(),
            }
        );
    }
    println!(
        "(health messages are left out of the counts; a frame is 230,400 bytes of pixels plus its header)"
    );
}
