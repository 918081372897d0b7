//! # lfd_recorder: MCAP recordings of the lfd topics
//!
//! A recording is an [MCAP](https://mcap.dev/spec) file that Foxglove's readers (Rust, Python,
//! Foxglove Studio) open as is:
//!
//! - one **channel per key** (the topic is the full key, e.g. `lfd/camera/cam1/frame`), message
//!   encoding `cbor`, channel metadata `lfd.prefix`, `lfd.pattern` (the contract pattern) and
//!   `lfd.qos`;
//! - one **schema per message type** (name: the contract's type name, e.g. `RobotState`;
//!   encoding `jsonschema`: the JSON Schema `schemars` derives from the `lfd_msg` type), the
//!   key's type taken from the topic registry (`lfd_msg::topics`);
//! - per message: `log_time` = the header's `stamp_ns` (on the header's clock: simulation time
//!   for the simulator's messages, wall time for health), `publish_time` = the wall time the
//!   recorder received it, `sequence` = the header's `seq` (modulo 2^32); the payload byte for
//!   byte as received;
//! - only valid messages of the contract: a sample on a key outside the contract or whose
//!   payload does not decode and validate as its type is counted and skipped with the reason
//!   ([`writer::Skip`]), never written (a reader can decode every message of a recording);
//! - **crash-safe**: messages go into chunks that are written whole (never a chunk with
//!   placeholder lengths), flushed and fsynced when they reach [`WriterOptions::chunk_bytes`]
//!   or are [`WriterOptions::chunk_max_age`] old (1 s by default, so even at low rates a
//!   `kill -9` loses at most the last second); [`writer::RecordingWriter::finish`] (a clean
//!   stop) writes the summary (schemas, channels, statistics, chunk indexes) and the footer.
//!
//! Modules: [`messages`] (the types' schemas and checks, the key's registry row), [`writer`]
//! and [`reader`] (MCAP only, no zenoh: testable alone), [`live`] (the zenoh subscribers and
//! the writer thread, shared by the `lfd-recorder` service and `lfd record`; feature `live`, on
//! by default: without it the crate builds without zenoh and tokio).
//!
//! ```
//! use lfd_msg::{encode, sim::SimClock, ClockKind, Header};
//! use lfd_recorder::{reader::RecordingReader, writer::RecordingWriter, WriterOptions};
//! let dir = std::env::temp_dir().join(format!("lfd-recorder-doc-{}", std::process::id()));
//! std::fs::create_dir_all(&dir).unwrap();
//! let path = dir.join("one.mcap");
//! let _ = std::fs::remove_file(&path);
//! let mut w = RecordingWriter::create(&path, "lfd", WriterOptions::default()).unwrap();
//! let clock = SimClock {
//!     header: Header::new("sim", 0, 20_000_000, ClockKind::Sim),
//!     episode: 1, tick: 1, episode_time_ns: 20_000_000, lockstep: false,
//!     control_period_ns: 20_000_000, camera_period_ns: 0,
//! };
//! w.write("lfd/sim/clock", &encode(&clock).unwrap(), 1).unwrap();
//! let stats = w.finish().unwrap();
//! assert_eq!(stats.messages, 1);
//! let mut r = RecordingReader::open(&path).unwrap();
//! let m = r.next_message().unwrap().unwrap();
//! assert_eq!((m.channel.key.as_str(), m.log_time), ("lfd/sim/clock", 20_000_000));
//! ```

#[cfg(feature = "live")]
pub mod live;
pub mod messages;
pub mod reader;
pub mod writer;

pub use writer::WriterOptions;

use std::path::PathBuf;

/// Chunk compression.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "live", derive(clap::ValueEnum))]
pub enum Compression {
    /// Uncompressed chunks.
    None,
    /// zstd chunks (the `mcap` crate's default level), the default: on the peg-in-hole scene
    /// with both 320x240 cameras it wrote 14.6 MB a minute instead of 1.2 GB, with less CPU
    /// than writing the raw bytes (`cargo bench -p lfd_tests --bench recorder`).
    Zstd,
}

/// Errors of the recorder and the reader, each naming the file or argument.
#[derive(Debug, thiserror::Error)]
pub enum RecorderError {
    /// A bad argument.
    #[error("{what}: {reason}")]
    Argument {
        /// Which argument.
        what: String,
        /// What is wrong with it.
        reason: String,
    },
    /// An I/O error.
    #[error("{what} ({}): {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// What was being done.
        what: String,
        /// The error.
        source: std::io::Error,
    },
    /// The `mcap` crate refused.
    #[error("{what} ({}): {reason}", path.display())]
    Mcap {
        /// The file.
        path: PathBuf,
        /// What was being done.
        what: String,
        /// The crate's message.
        reason: String,
    },
    /// Writing the recording failed (a full disk, an I/O error): the file was ended where its
    /// last complete chunk ends, and the recording stopped.
    #[error(
        "recording {}: {what} failed: {reason}; the recording was stopped and the file ends after \
         its last complete chunk ({kept_chunks} chunks, {kept_messages} messages, {kept_bytes} \
         bytes{}); the {lost} messages of the open chunk were lost",
        path.display(),
        if *closed { ", closed with a data end and footer" } else { ", without a footer: no room left for it" }
    )]
    WriteFailed {
        /// The file.
        path: PathBuf,
        /// What was being done.
        what: String,
        /// The error (e.g. `No space left on device`).
        reason: String,
        /// Messages in the file.
        kept_messages: u64,
        /// Complete chunks in the file.
        kept_chunks: u64,
        /// The file's length.
        kept_bytes: u64,
        /// Messages accepted for the open chunk that could not be written.
        lost: u64,
        /// Whether the data end, footer and end magic could be appended.
        closed: bool,
    },
    /// The recording does not exist.
    #[error("the recording {} does not exist", path.display())]
    NotFound {
        /// The file.
        path: PathBuf,
    },
    /// The file is not MCAP.
    #[error("{} is not an MCAP recording: {reason}", path.display())]
    NotMcap {
        /// The file.
        path: PathBuf,
        /// What was found instead.
        reason: String,
    },
}

#[cfg(test)]
mod tests;
