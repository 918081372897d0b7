//! The writer and the reader together, without zenoh.

use crate::reader::{Ending, RecordedMessage, RecordingReader, scan};
use crate::writer::{
    MESSAGE_ENCODING, META_PATTERN, META_PREFIX, META_QOS, Outcome, RecordingWriter, Skip,
};
use crate::{Compression, RecorderError, WriterOptions};
use lfd_msg::camera::Frame;
use lfd_msg::health::{Health, ServiceState};
use lfd_msg::sim::SimClock;
use lfd_msg::{ClockKind, Header, encode};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::{Duration, Instant};

fn temp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("lfd-recorder-unit-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join(name);
    let _ = std::fs::remove_file(&p);
    p
}

fn clock(seq: u64) -> Vec<u8> {
    encode(&SimClock {
        header: Header::new("sim", seq, 20_000_000 * (seq + 1), ClockKind::Sim),
        episode: 1,
        tick: seq,
        episode_time_ns: 20_000_000 * seq,
        lockstep: false,
        control_period_ns: 20_000_000,
        camera_period_ns: 0,
    })
    .unwrap()
}

fn frame(seq: u64, camera: &str) -> Vec<u8> {
    let data = (0..4 * 3 * 3)
        .map(|i| (i as u8).wrapping_mul(seq as u8 + 1))
        .collect();
    encode(
        &Frame::rgb8(
            Header::new("sim", seq, 1_000 + seq, ClockKind::Sim),
            camera,
            4,
            3,
            data,
        )
        .unwrap(),
    )
    .unwrap()
}

fn health(seq: u64) -> Vec<u8> {
    encode(&Health {
        header: Header::new("sim", seq, 1_700_000_000_000_000_000 + seq, ClockKind::Wall),
        service: "sim".into(),
        state: ServiceState::Running,
        uptime_secs: seq as f64,
        received: seq,
        rejected: 0,
        published: 2 * seq,
        rejected_by_key: BTreeMap::new(),
        recent_rejections: Vec::new(),
        counters: BTreeMap::from([("x".to_owned(), 1.5)]),
    })
    .unwrap()
}

fn read_all(path: &std::path::Path) -> (Vec<RecordedMessage>, Ending) {
    let mut r = RecordingReader::open(path).unwrap();
    let mut out = Vec::new();
    while let Some(m) = r.next_message().unwrap() {
        out.push(m);
    }
    (
        out,
        r.ending()
            .cloned()
            .expect("an ending after the last message"),
    )
}

/// Writes `n` rounds of a clock, two frames and (every 5th) a health message.
fn sample_stream(n: u64) -> Vec<(String, Vec<u8>, u64)> {
    let mut v = Vec::new();
    for i in 0..n {
        v.push(("lfd/sim/clock".to_owned(), clock(i), 100 + 3 * i));
        v.push((
            "lfd/camera/cam1/frame".to_owned(),
            frame(i, "cam1"),
            101 + 3 * i,
        ));
        v.push((
            "lfd/camera/cam2/frame".to_owned(),
            frame(i, "cam2"),
            102 + 3 * i,
        ));
        if i % 5 == 0 {
            v.push(("lfd/health/sim".to_owned(), health(i), 102 + 3 * i));
        }
    }
    v
}

fn round_trip(compression: Compression) {
    let path = temp(&format!("round-trip-{compression:?}.mcap"));
    let options = WriterOptions {
        compression,
        chunk_bytes: 2_000,
        ..WriterOptions::default()
    };
    let mut w = RecordingWriter::create(&path, "lfd", options).unwrap();
    let input = sample_stream(40);
    for (key, bytes, t) in &input {
        assert_eq!(w.write(key, bytes, *t).unwrap(), Outcome::Written);
    }
    let stats = w.finish().unwrap();
    assert_eq!(stats.messages, input.len() as u64);
    assert!(stats.chunks > 3, "{stats:?}");
    assert_eq!(stats.per_key["lfd/camera/cam1/frame"].messages, 40);
    assert_eq!(stats.per_key["lfd/health/sim"].messages, 8);
    assert_eq!(stats.per_key["lfd/health/sim"].message_type, "Health");

    let (messages, ending) = read_all(&path);
    assert_eq!(ending, Ending::Complete);
    assert_eq!(messages.len(), input.len());
    for (m, (key, bytes, t)) in messages.iter().zip(&input) {
        assert_eq!(&m.channel.key, key);
        assert_eq!(&m.data, bytes, "{key}: payload byte for byte");
        assert_eq!(m.publish_time, *t);
        assert_eq!(m.channel.message_encoding, MESSAGE_ENCODING);
        let expected_type = crate::messages::topic_of_key("lfd", key).unwrap().message;
        let header = crate::messages::message_type(expected_type)
            .unwrap()
            .check(&m.data)
            .unwrap();
        assert_eq!(m.log_time, header.stamp_ns);
        assert_eq!(u64::from(m.sequence), header.seq);
        assert_eq!(m.channel.schema_name.as_deref(), Some(expected_type));
        assert_eq!(m.channel.metadata[META_PREFIX], "lfd");
    }
    let frame_channel = messages
        .iter()
        .find(|m| m.channel.key == "lfd/camera/cam2/frame")
        .unwrap();
    assert_eq!(
        frame_channel.channel.metadata[META_PATTERN],
        "camera/{camera}/frame"
    );
    assert_eq!(frame_channel.channel.metadata[META_QOS], "latest");
    let s = scan(&path).unwrap();
    assert_eq!(s.channels.len(), 4);
    assert_eq!(s.counts["lfd/sim/clock"], 40);
    assert_eq!(s.ending, Ending::Complete);
}

#[test]
fn messages_read_back_byte_for_byte_with_their_channels_times_and_schemas() {
    round_trip(Compression::None);
}

#[test]
fn zstd_chunks_read_back_the_same() {
    round_trip(Compression::Zstd);
}

#[test]
fn what_is_not_a_contract_message_is_counted_and_skipped() {
    let path = temp("skips.mcap");
    let mut w = RecordingWriter::create(&path, "lfd", WriterOptions::default()).unwrap();
    let skip = |o: Outcome| match o {
        Outcome::Skipped(s) => s,
        Outcome::Written => panic!("written"),
    };
    let s = skip(w.write("other/sim/clock", &clock(0), 1).unwrap());
    assert!(matches!(s, Skip::OutsidePrefix { .. }), "{s}");
    let s = skip(w.write("lfd/no/such/key", &clock(0), 1).unwrap());
    assert!(matches!(s, Skip::NotInContract { .. }), "{s}");
    // Garbage, then a valid message of another type, on a clock key.
    let s = skip(w.write("lfd/sim/clock", b"\xff\x00garbage", 1).unwrap());
    assert!(
        matches!(
            &s,
            Skip::Undecodable {
                message_type: "SimClock",
                ..
            }
        ),
        "{s}"
    );
    assert!(s.to_string().contains("lfd/sim/clock"), "{s}");
    let s = skip(w.write("lfd/sim/clock", &health(0), 1).unwrap());
    assert!(matches!(s, Skip::Undecodable { .. }), "{s}");
    assert_eq!(
        w.write("lfd/sim/clock", &clock(0), 1).unwrap(),
        Outcome::Written
    );
    // Once the channel exists, a bad payload is still refused.
    let s = skip(w.write("lfd/sim/clock", &clock(1)[..10], 1).unwrap());
    assert!(matches!(s, Skip::Undecodable { .. }), "{s}");
    let stats = w.finish().unwrap();
    assert_eq!(stats.messages, 1);
    assert_eq!(stats.skipped["undecodable"], 3);
    assert_eq!(stats.skipped["outside_prefix"], 1);
    assert_eq!(stats.skipped["not_in_contract"], 1);
    let (messages, _) = read_all(&path);
    assert_eq!(messages.len(), 1);
    assert_eq!(messages[0].data, clock(0));
}

#[test]
fn a_crash_loses_only_the_open_chunk_and_the_file_reads_up_to_it() {
    let path = temp("crash.mcap");
    let mut w = RecordingWriter::create(&path, "lfd", WriterOptions::default()).unwrap();
    // Killed before any message: the file is already MCAP (magic, header), with no messages.
    let (none, ending) = read_all(&path);
    assert!(none.is_empty());
    assert!(matches!(ending, Ending::Truncated { .. }), "{ending:?}");
    for i in 0..10 {
        w.write("lfd/sim/clock", &clock(i), i).unwrap();
    }
    w.close_chunk().unwrap();
    for i in 10..15 {
        w.write("lfd/sim/clock", &clock(i), i).unwrap();
    }
    // What `kill -9` now would leave: the file as it is on disk.
    let crashed = temp("crash-copy.mcap");
    std::fs::copy(&path, &crashed).unwrap();
    drop(w);
    let (messages, ending) = read_all(&crashed);
    assert_eq!(messages.len(), 10, "the closed chunk, not the open one");
    for (i, m) in messages.iter().enumerate() {
        assert_eq!(m.data, clock(i as u64));
    }
    let Ending::Truncated {
        reason,
        offset,
        file_len,
    } = ending
    else {
        panic!("{ending:?}")
    };
    assert_eq!(offset, file_len, "the cut is at a record boundary");
    assert!(reason.contains("not closed"), "{reason}");
    assert!(
        reason.contains("1 complete chunks with 10 messages"),
        "{reason}"
    );
}

#[test]
fn a_file_cut_inside_a_chunk_reads_the_chunks_before_it() {
    let path = temp("cut.mcap");
    let options = WriterOptions {
        chunk_bytes: 500,
        ..WriterOptions::default()
    };
    let mut w = RecordingWriter::create(&path, "lfd", options).unwrap();
    for i in 0..60 {
        w.write("lfd/sim/clock", &clock(i), i).unwrap();
    }
    w.finish().unwrap();
    let full = read_all(&path).0.len();
    assert_eq!(full, 60);
    let bytes = std::fs::read(&path).unwrap();
    // Cut in the middle of the file: inside some chunk.
    let cut = temp("cut-half.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let (messages, ending) = read_all(&cut);
    assert!(
        !messages.is_empty() && messages.len() < 60,
        "{}",
        messages.len()
    );
    for (i, m) in messages.iter().enumerate() {
        assert_eq!(
            m.data,
            clock(i as u64),
            "messages in order, none from the cut chunk"
        );
    }
    let Ending::Truncated { reason, offset, .. } = ending else {
        panic!("{ending:?}")
    };
    assert!(
        reason.contains("was cut") || reason.contains("into a record header"),
        "{reason}"
    );
    assert!(offset < (bytes.len() / 2) as u64);
}

#[test]
fn a_chunk_is_closed_on_age_even_at_a_low_rate() {
    let path = temp("age.mcap");
    let options = WriterOptions {
        chunk_max_age: Duration::from_millis(50),
        ..WriterOptions::default()
    };
    let mut w = RecordingWriter::create(&path, "lfd", options).unwrap();
    w.write("lfd/sim/clock", &clock(0), 0).unwrap();
    let deadline = w.chunk_deadline().expect("a chunk is open");
    assert!(deadline <= Instant::now() + Duration::from_millis(50));
    std::thread::sleep(Duration::from_millis(60));
    w.close_chunk_if_due(Instant::now()).unwrap();
    assert!(w.chunk_deadline().is_none());
    assert_eq!(w.stats().chunks, 1);
    let copy = temp("age-copy.mcap");
    std::fs::copy(&path, &copy).unwrap();
    assert_eq!(read_all(&copy).0.len(), 1);
    w.finish().unwrap();
}

#[test]
fn bad_files_are_errors_naming_the_file_and_the_problem() {
    let missing = temp("missing.mcap");
    let e = RecordingReader::open(&missing).unwrap_err();
    assert!(matches!(e, RecorderError::NotFound { .. }), "{e}");
    assert!(e.to_string().contains("missing.mcap") && e.to_string().contains("does not exist"));

    let text = temp("text.mcap");
    std::fs::write(&text, "hello, this is not a recording").unwrap();
    let e = RecordingReader::open(&text).unwrap_err().to_string();
    assert!(e.contains("text.mcap is not an MCAP recording"), "{e}");
    assert!(e.contains("\"hello, t\""), "{e}");

    let empty = temp("empty.mcap");
    std::fs::write(&empty, "").unwrap();
    let e = RecordingReader::open(&empty).unwrap_err().to_string();
    assert!(e.contains("empty"), "{e}");

    let e = RecordingReader::open(&std::env::temp_dir())
        .unwrap_err()
        .to_string();
    assert!(e.contains("directory"), "{e}");

    // The magic alone: no records at all.
    let magic = temp("magic.mcap");
    std::fs::write(&magic, mcap::MAGIC).unwrap();
    let (m, ending) = read_all(&magic);
    assert!(m.is_empty());
    assert!(matches!(ending, Ending::Truncated { .. }), "{ending:?}");
}

#[test]
fn an_existing_file_is_not_overwritten_unless_asked() {
    let path = temp("exists.mcap");
    std::fs::write(&path, "precious").unwrap();
    let e = RecordingWriter::create(&path, "lfd", WriterOptions::default()).unwrap_err();
    assert!(e.to_string().contains("exists already"), "{e}");
    assert_eq!(std::fs::read_to_string(&path).unwrap(), "precious");
    let w = RecordingWriter::create(
        &path,
        "lfd",
        WriterOptions {
            overwrite: true,
            ..WriterOptions::default()
        },
    )
    .unwrap();
    w.finish().unwrap();
    assert_eq!(read_all(&path).1, Ending::Complete);
    let e = RecordingWriter::create(&temp("no-such-dir/x.mcap"), "lfd", WriterOptions::default())
        .unwrap_err();
    assert!(e.to_string().contains("does not exist"), "{e}");
    let e = RecordingWriter::create(&temp("p.mcap"), "l$d", WriterOptions::default()).unwrap_err();
    assert!(e.to_string().contains("key prefix"), "{e}");
}

#[cfg(feature = "live")]
#[test]
fn topic_patterns_are_checked_and_included_ones_dropped() {
    use crate::live::key_expressions;
    let k = |p: &[&str]| {
        key_expressions("lfd", &p.iter().map(|s| s.to_string()).collect::<Vec<_>>())
            .map(|v| v.iter().map(|k| k.as_str().to_owned()).collect::<Vec<_>>())
    };
    assert_eq!(k(&["**"]).unwrap(), ["lfd/**"]);
    assert_eq!(k(&["robot/state", "**"]).unwrap(), ["lfd/**"]);
    assert_eq!(
        k(&["robot/state", "camera/*/frame", "robot/state"]).unwrap(),
        ["lfd/robot/state", "lfd/camera/*/frame"]
    );
    let e = k(&["robot//state"]).unwrap_err().to_string();
    assert!(e.contains("--topics `robot//state`"), "{e}");
    let e = k(&["/robot"]).unwrap_err().to_string();
    assert!(e.contains("below the key prefix"), "{e}");
    assert!(k(&[]).is_err());
}

/// The byte offsets of the chunk records of an MCAP file (after the magic, record by record).
fn chunk_offsets(bytes: &[u8]) -> Vec<usize> {
    let mut at = 8;
    let mut chunks = Vec::new();
    while at + 9 <= bytes.len() {
        let len = u64::from_le_bytes(bytes[at + 1..at + 9].try_into().unwrap()) as usize;
        if bytes[at] == 0x06 {
            chunks.push(at);
        }
        at += 9 + len;
    }
    chunks
}

#[test]
fn a_chunk_claiming_a_huge_uncompressed_size_is_refused_not_allocated() {
    for (name, compression) in [("zstd", Compression::Zstd), ("none", Compression::None)] {
        let path = temp(&format!("bomb-{name}.mcap"));
        let options = WriterOptions {
            compression,
            chunk_bytes: 500,
            ..WriterOptions::default()
        };
        let mut w = RecordingWriter::create(&path, "lfd", options).unwrap();
        for i in 0..60 {
            w.write("lfd/sim/clock", &clock(i), i).unwrap();
        }
        w.finish().unwrap();
        let mut bytes = std::fs::read(&path).unwrap();
        let chunks = chunk_offsets(&bytes);
        assert!(chunks.len() > 2, "{chunks:?}");
        // The third chunk's uncompressed_size (after the start and end times) claims 2^62 bytes.
        let size_at = chunks[2] + 9 + 16;
        bytes[size_at..size_at + 8].copy_from_slice(&(1u64 << 62).to_le_bytes());
        let bomb = temp(&format!("bomb-{name}-forged.mcap"));
        std::fs::write(&bomb, &bytes).unwrap();
        let (messages, ending) = read_all(&bomb);
        assert!(!messages.is_empty(), "the chunks before it are read");
        for (i, m) in messages.iter().enumerate() {
            assert_eq!(
                m.data,
                clock(i as u64),
                "{name}: in order, none from the forged chunk"
            );
        }
        let Ending::Truncated { reason, .. } = ending else {
            panic!("{name}: {ending:?}")
        };
        assert!(
            reason.contains("claims 4611686018427387904 bytes uncompressed"),
            "{name}: {reason}"
        );
    }
}

/// The offsets (in `bytes`) of the records of the chunk at `chunk`, with their opcodes.
fn records_in_chunk(bytes: &[u8], chunk: usize) -> Vec<(u8, usize)> {
    let body = chunk + 9;
    let compression_len = u32::from_le_bytes(bytes[body + 28..body + 32].try_into().unwrap());
    assert_eq!(compression_len, 0, "an uncompressed chunk");
    let records_len = u64::from_le_bytes(bytes[body + 32..body + 40].try_into().unwrap()) as usize;
    let (mut at, end) = (body + 40, body + 40 + records_len);
    let mut out = Vec::new();
    while at < end {
        out.push((bytes[at], at));
        at += 9 + u64::from_le_bytes(bytes[at + 1..at + 9].try_into().unwrap()) as usize;
    }
    out
}

#[test]
fn strings_and_maps_claiming_more_than_their_record_are_refused_not_allocated() {
    let path = temp("strings.mcap");
    let options = WriterOptions {
        compression: Compression::None,
        chunk_bytes: 500,
        ..WriterOptions::default()
    };
    let mut w = RecordingWriter::create(&path, "lfd", options).unwrap();
    for i in 0..60 {
        w.write("lfd/sim/clock", &clock(i), i).unwrap();
    }
    w.finish().unwrap();
    let good = std::fs::read(&path).unwrap();
    let huge = u32::MAX.to_le_bytes();
    let check = |name: &str, bytes: &[u8], expected: &[&str], some_messages: bool| {
        let forged = temp(&format!("strings-{name}.mcap"));
        std::fs::write(&forged, bytes).unwrap();
        let (messages, ending) = read_all(&forged);
        assert_eq!(!messages.is_empty(), some_messages, "{name}");
        for (i, m) in messages.iter().enumerate() {
            assert_eq!(m.data, clock(i as u64), "{name}: in order");
        }
        let Ending::Truncated { reason, .. } = ending else {
            panic!("{name}: {ending:?}")
        };
        for e in expected {
            assert!(reason.contains(e), "{name}: `{e}` not in: {reason}");
        }
    };

    // The header record (right after the magic): its profile string claims 4 GiB.
    let mut bytes = good.clone();
    assert_eq!(bytes[8], mcap::records::op::HEADER);
    bytes[17..21].copy_from_slice(&huge);
    check(
        "header",
        &bytes,
        &[
            "header record's profile claims 4294967295 bytes",
            "at byte 8",
        ],
        false,
    );

    // In the first chunk: the channel's topic, then its metadata map.
    let chunks = chunk_offsets(&good);
    let records = records_in_chunk(&good, chunks[0]);
    let (_, channel) = *records
        .iter()
        .find(|(op, _)| *op == mcap::records::op::CHANNEL)
        .expect("the first chunk declares the channel");
    let mut bytes = good.clone();
    bytes[channel + 13..channel + 17].copy_from_slice(&huge);
    check(
        "topic",
        &bytes,
        &["channel record's topic claims 4294967295 bytes", "corrupt"],
        false,
    );
    let topic_len =
        u32::from_le_bytes(good[channel + 13..channel + 17].try_into().unwrap()) as usize;
    let encoding_at = channel + 17 + topic_len;
    let encoding_len =
        u32::from_le_bytes(good[encoding_at..encoding_at + 4].try_into().unwrap()) as usize;
    let map_at = encoding_at + 4 + encoding_len;
    let mut bytes = good.clone();
    bytes[map_at..map_at + 4].copy_from_slice(&huge);
    check(
        "metadata",
        &bytes,
        &["channel record's metadata claims 4294967295 bytes"],
        false,
    );
    // A key inside the map claiming more than the map.
    let mut bytes = good.clone();
    bytes[map_at + 4..map_at + 8].copy_from_slice(&huge);
    check(
        "metadata key",
        &bytes,
        &["channel record's metadata claims 4294967295 bytes"],
        false,
    );

    // A message of a later chunk: the chunks before it are read.
    let records = records_in_chunk(&good, chunks[2]);
    let (_, message) = *records
        .iter()
        .find(|(op, _)| *op == mcap::records::op::MESSAGE)
        .unwrap();
    let mut bytes = good.clone();
    bytes[message + 1..message + 9].copy_from_slice(&10u64.to_le_bytes());
    check("message", &bytes, &["the chunk at byte"], true);
}

/// The allocation found by the fuzzer (tests/fuzz/README.md): a 1.5 kB file whose metadata
/// map claims 2.3 GB.
#[test]
fn the_fuzzers_string_map_bomb_is_a_damaged_record() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/fuzz/corpus/recording/invalid-string-map-claims-2e9");
    let (messages, ending) = read_all(&path);
    assert!(messages.is_empty());
    let Ending::Truncated { reason, .. } = ending else {
        panic!("{ending:?}")
    };
    assert!(reason.contains("is damaged"), "{reason}");
    assert!(reason.contains("only"), "{reason}");
}
