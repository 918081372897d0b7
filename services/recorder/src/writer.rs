//! Writing lfd messages into an MCAP file: one channel per key, one schema per message type,
//! chunks closed by size or age and fsynced, summary and footer on [`RecordingWriter::finish`].

use crate::messages::{MessageType, message_type, qos_name, topic_of_key};
use crate::{Compression, RecorderError};
use lfd_msg::topics::Kind;
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// The MCAP `message_encoding` of every channel.
pub const MESSAGE_ENCODING: &str = "cbor";
/// The MCAP schema encoding of every schema.
pub const SCHEMA_ENCODING: &str = "jsonschema";
/// Channel metadata: the key prefix the message was recorded under.
pub const META_PREFIX: &str = "lfd.prefix";
/// Channel metadata: the contract pattern of the key (e.g. `camera/{camera}/frame`).
pub const META_PATTERN: &str = "lfd.pattern";
/// Channel metadata: the topic's QoS in the contract (`latest`, `reliable`, `command`).
pub const META_QOS: &str = "lfd.qos";
/// Name of the file-level metadata record.
pub const METADATA_NAME: &str = "lfd";

/// How the writer chunks and compresses.
#[derive(Debug, Clone)]
pub struct WriterOptions {
    /// Chunk compression.
    pub compression: Compression,
    /// A chunk is closed once this many uncompressed bytes are in it.
    pub chunk_bytes: u64,
    /// A chunk is closed at the latest this long after its first message (the bound on what a
    /// crash loses at low rates).
    pub chunk_max_age: Duration,
    /// `fsync` each finished chunk (`File::sync_data`). Off only for benchmarks of the cost.
    pub fsync: bool,
    /// Overwrite an existing file (otherwise refused).
    pub overwrite: bool,
}

impl Default for WriterOptions {
    fn default() -> Self {
        WriterOptions {
            compression: Compression::Zstd,
            chunk_bytes: 4 << 20,
            chunk_max_age: Duration::from_secs(1),
            fsync: true,
            overwrite: false,
        }
    }
}

/// Why a message was not written.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum Skip {
    /// The key is not under the recording's prefix.
    #[error("`{key}` is not under the key prefix `{prefix}`")]
    OutsidePrefix {
        /// The key.
        key: String,
        /// The recording's prefix.
        prefix: String,
    },
    /// The key is not a key of the contract.
    #[error("`{key}` is not a key of the contract (lfd_msg::topics)")]
    NotInContract {
        /// The key.
        key: String,
    },
    /// The payload is not a valid message of the key's type.
    #[error("`{key}` carries {message_type}, but its payload does not decode: {reason}")]
    Undecodable {
        /// The key.
        key: String,
        /// The type the registry gives the key.
        message_type: &'static str,
        /// The codec's message.
        reason: String,
    },
}

impl Skip {
    /// A short class name for counters (`outside_prefix`, `not_in_contract`, `undecodable`).
    pub fn class(&self) -> &'static str {
        match self {
            Skip::OutsidePrefix { .. } => "outside_prefix",
            Skip::NotInContract { .. } => "not_in_contract",
            Skip::Undecodable { .. } => "undecodable",
        }
    }
}

/// What happened to one message.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Outcome {
    /// Written to its channel.
    Written,
    /// Counted and not written.
    Skipped(Skip),
}

/// Messages and payload bytes of one key.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct KeyStats {
    /// The key's message type.
    pub message_type: String,
    /// Messages written.
    pub messages: u64,
    /// Payload bytes written.
    pub bytes: u64,
}

/// The counters of a recording.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Stats {
    /// Per key, in key order.
    pub per_key: BTreeMap<String, KeyStats>,
    /// Messages written.
    pub messages: u64,
    /// Payload bytes written.
    pub bytes: u64,
    /// Skipped messages by [`Skip::class`].
    pub skipped: BTreeMap<&'static str, u64>,
    /// Chunks closed (and fsynced).
    pub chunks: u64,
}

impl Stats {
    /// All skipped messages.
    pub fn skipped_total(&self) -> u64 {
        self.skipped.values().sum()
    }
}

type McapOut = mcap::Writer<mcap::write::NoSeek<BufWriter<File>>>;

struct OpenChunk {
    since: Instant,
    bytes: u64,
}

/// An MCAP file being written. Dropped without [`RecordingWriter::finish`], the `mcap` writer
/// still writes the summary and footer, but errors are lost: call `finish`.
pub struct RecordingWriter {
    mcap: Option<McapOut>,
    sync: File,
    path: PathBuf,
    prefix: String,
    options: WriterOptions,
    schemas: HashMap<&'static str, u16>,
    channels: HashMap<String, (u16, &'static MessageType)>,
    chunk: Option<OpenChunk>,
    stats: Stats,
    /// The counters as of the last chunk on disk.
    committed: Stats,
    /// The file's length after the last chunk on disk (or the header).
    committed_len: u64,
}

impl std::fmt::Debug for RecordingWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RecordingWriter")
            .field("path", &self.path)
            .field("prefix", &self.prefix)
            .field("stats", &self.stats)
            .finish_non_exhaustive()
    }
}

fn io_err(path: &Path, what: &str) -> impl FnOnce(std::io::Error) -> RecorderError {
    let path = path.to_path_buf();
    let what = what.to_owned();
    move |source| RecorderError::Io { path, what, source }
}

fn mcap_err(path: &Path, what: &str) -> impl FnOnce(mcap::McapError) -> RecorderError {
    let path = path.to_path_buf();
    let what = what.to_owned();
    move |e| RecorderError::Mcap {
        path,
        what,
        reason: e.to_string(),
    }
}

impl RecordingWriter {
    /// Creates `path` (refused if it exists, unless `options.overwrite`) for messages under
    /// `prefix`, and writes the MCAP header and a metadata record (`lfd`: prefix, schema
    /// version, writer, start time).
    pub fn create(
        path: &Path,
        prefix: &str,
        options: WriterOptions,
    ) -> Result<RecordingWriter, RecorderError> {
        lfd_msg::topics::check_prefix(prefix).map_err(|reason| RecorderError::Argument {
            what: "key prefix".into(),
            reason,
        })?;
        if options.chunk_bytes == 0 || options.chunk_max_age.is_zero() {
            return Err(RecorderError::Argument {
                what: "chunk size and age".into(),
                reason: "must be positive".into(),
            });
        }
        if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty())
            && !parent.is_dir()
        {
            return Err(RecorderError::Argument {
                what: format!("output file {}", path.display()),
                reason: format!("the directory {} does not exist", parent.display()),
            });
        }
        let mut open = std::fs::OpenOptions::new();
        open.write(true);
        if options.overwrite {
            open.create(true).truncate(true);
        } else {
            open.create_new(true);
        }
        let file = open.open(path).map_err(|e| {
            if e.kind() == std::io::ErrorKind::AlreadyExists {
                RecorderError::Argument {
                    what: format!("output file {}", path.display()),
                    reason: "it exists already (choose another name, or overwrite on purpose)"
                        .into(),
                }
            } else {
                io_err(path, "creating the recording")(e)
            }
        })?;
        let sync = file
            .try_clone()
            .map_err(io_err(path, "opening the recording"))?;
        let compression = match options.compression {
            Compression::None => None,
            Compression::Zstd => Some(mcap::Compression::Zstd),
        };
        let mcap = mcap::WriteOptions::new()
            .compression(compression)
            .profile("")
            .library(format!(
                "lfd_recorder/{} ({})",
                env!("CARGO_PKG_VERSION"),
                mcap::LIBRARY_IDENTIFIER
            ))
            // The writer closes chunks itself (size or age), then fsyncs.
            .chunk_size(None)
            // Buffer each chunk in memory and write it whole when it is closed: a crash never
            // leaves a chunk header with placeholder lengths in the file.
            .disable_seeking(true)
            .create(mcap::write::NoSeek::new(BufWriter::with_capacity(
                1 << 20,
                file,
            )))
            .map_err(mcap_err(path, "writing the MCAP header"))?;
        let mut w = RecordingWriter {
            mcap: Some(mcap),
            sync,
            path: path.to_path_buf(),
            prefix: prefix.to_owned(),
            options,
            schemas: HashMap::new(),
            channels: HashMap::new(),
            chunk: None,
            stats: Stats::default(),
            committed: Stats::default(),
            committed_len: 0,
        };
        let metadata = mcap::records::Metadata {
            name: METADATA_NAME.into(),
            metadata: BTreeMap::from([
                ("prefix".to_owned(), prefix.to_owned()),
                (
                    "schema_version".to_owned(),
                    lfd_msg::SCHEMA_VERSION.to_string(),
                ),
                (
                    "writer".to_owned(),
                    format!("lfd_recorder {}", env!("CARGO_PKG_VERSION")),
                ),
                (
                    "started_wall_ns".to_owned(),
                    lfd_msg::wall_clock_ns().to_string(),
                ),
            ]),
        };
        let path = w.path.clone();
        w.out()?
            .write_metadata(&metadata)
            .map_err(mcap_err(&path, "writing the metadata record"))?;
        // The magic, header and metadata on disk at once: even a recorder killed before its
        // first chunk leaves a file that readers recognise as MCAP.
        w.out()?
            .flush()
            .map_err(mcap_err(&path, "writing the MCAP header"))?;
        if w.options.fsync {
            w.sync
                .sync_data()
                .map_err(io_err(&path, "fsyncing the MCAP header"))?;
        }
        w.committed_len = w
            .sync
            .metadata()
            .map_err(io_err(&path, "reading the recording's length"))?
            .len();
        Ok(w)
    }

    fn out(&mut self) -> Result<&mut McapOut, RecorderError> {
        self.mcap.as_mut().ok_or_else(|| RecorderError::Mcap {
            path: self.path.clone(),
            what: "writing".into(),
            reason: "the recording was finished already".into(),
        })
    }

    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The key prefix.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// The counters so far.
    pub fn stats(&self) -> &Stats {
        &self.stats
    }

    /// Writes one sample received on `key` at `received_wall_ns` (ns since the Unix epoch):
    /// decoded and validated as the key's contract type first; what is not a valid message of
    /// the contract is counted and skipped ([`Outcome::Skipped`]), never written. `Err` only for
    /// I/O and MCAP errors (the recording cannot go on).
    pub fn write(
        &mut self,
        key: &str,
        payload: &[u8],
        received_wall_ns: u64,
    ) -> Result<Outcome, RecorderError> {
        let outcome = self.write_inner(key, payload, received_wall_ns)?;
        if let Outcome::Skipped(skip) = &outcome {
            *self.stats.skipped.entry(skip.class()).or_insert(0) += 1;
        }
        self.close_chunk_if_due(Instant::now())?;
        Ok(outcome)
    }

    fn write_inner(
        &mut self,
        key: &str,
        payload: &[u8],
        received_wall_ns: u64,
    ) -> Result<Outcome, RecorderError> {
        let (channel, ty) = match self.channels.get(key) {
            Some(c) => *c,
            None => {
                if !key
                    .strip_prefix(self.prefix.as_str())
                    .is_some_and(|r| r.starts_with('/'))
                {
                    return Ok(Outcome::Skipped(Skip::OutsidePrefix {
                        key: key.to_owned(),
                        prefix: self.prefix.clone(),
                    }));
                }
                let Some(topic) =
                    topic_of_key(&self.prefix, key).filter(|t| t.kind != Kind::Liveliness)
                else {
                    return Ok(Outcome::Skipped(Skip::NotInContract {
                        key: key.to_owned(),
                    }));
                };
                let Some(ty) = message_type(topic.message) else {
                    return Ok(Outcome::Skipped(Skip::NotInContract {
                        key: key.to_owned(),
                    }));
                };
                // Check the first message before declaring anything for the key.
                if let Err(e) = ty.check(payload) {
                    return Ok(Outcome::Skipped(Skip::Undecodable {
                        key: key.to_owned(),
                        message_type: ty.name,
                        reason: e.to_string(),
                    }));
                }
                let id = self.add_channel(key, topic.pattern, topic.qos, ty)?;
                (id, ty)
            }
        };
        let header = match ty.check(payload) {
            Ok(h) => h,
            Err(e) => {
                return Ok(Outcome::Skipped(Skip::Undecodable {
                    key: key.to_owned(),
                    message_type: ty.name,
                    reason: e.to_string(),
                }));
            }
        };
        let path = self.path.clone();
        self.out()?
            .write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id: channel,
                    // MCAP sequences are 32-bit: the header's seq modulo 2^32.
                    sequence: header.seq as u32,
                    log_time: header.stamp_ns,
                    publish_time: received_wall_ns,
                },
                payload,
            )
            .map_err(mcap_err(&path, &format!("writing a message of {key}")))?;
        let chunk = self.chunk.get_or_insert(OpenChunk {
            since: Instant::now(),
            bytes: 0,
        });
        // A message record: opcode, length, channel, sequence, two times, the payload.
        chunk.bytes += 31 + payload.len() as u64;
        let s = self.stats.per_key.entry(key.to_owned()).or_default();
        if s.message_type.is_empty() {
            s.message_type = ty.name.to_owned();
        }
        s.messages += 1;
        s.bytes += payload.len() as u64;
        self.stats.messages += 1;
        self.stats.bytes += payload.len() as u64;
        Ok(Outcome::Written)
    }

    fn add_channel(
        &mut self,
        key: &str,
        pattern: &str,
        qos: lfd_msg::topics::Qos,
        ty: &'static MessageType,
    ) -> Result<u16, RecorderError> {
        let path = self.path.clone();
        let schema = match self.schemas.get(ty.name) {
            Some(id) => *id,
            None => {
                let data =
                    serde_json::to_vec(&ty.json_schema()).map_err(|e| RecorderError::Mcap {
                        path: path.clone(),
                        what: format!("the schema of {}", ty.name),
                        reason: e.to_string(),
                    })?;
                let id = self
                    .out()?
                    .add_schema(ty.name, SCHEMA_ENCODING, &data)
                    .map_err(mcap_err(&path, &format!("adding the schema {}", ty.name)))?;
                self.schemas.insert(ty.name, id);
                id
            }
        };
        let metadata = BTreeMap::from([
            (META_PREFIX.to_owned(), self.prefix.clone()),
            (META_PATTERN.to_owned(), pattern.to_owned()),
            (META_QOS.to_owned(), qos_name(qos).to_owned()),
        ]);
        let id = self
            .out()?
            .add_channel(schema, key, MESSAGE_ENCODING, &metadata)
            .map_err(mcap_err(&path, &format!("adding the channel {key}")))?;
        self.channels.insert(key.to_owned(), (id, ty));
        Ok(id)
    }

    /// When the open chunk must be closed at the latest (`None`: no chunk is open).
    pub fn chunk_deadline(&self) -> Option<Instant> {
        self.chunk
            .as_ref()
            .map(|c| c.since + self.options.chunk_max_age)
    }

    /// Closes the open chunk if it is full or old enough (call it when a timer fires).
    pub fn close_chunk_if_due(&mut self, now: Instant) -> Result<(), RecorderError> {
        let due = self.chunk.as_ref().is_some_and(|c| {
            c.bytes >= self.options.chunk_bytes
                || now.duration_since(c.since) >= self.options.chunk_max_age
        });
        if due { self.close_chunk() } else { Ok(()) }
    }

    /// Closes the open chunk now: written whole with its message indexes, flushed, fsynced.
    ///
    /// If that fails (a full disk, an I/O error), the recording is ended where its last
    /// complete chunk ends: see [`RecorderError::WriteFailed`]; the writer takes nothing more.
    pub fn close_chunk(&mut self) -> Result<(), RecorderError> {
        if self.chunk.take().is_none() {
            return Ok(());
        }
        if let Err(e) = self.out()?.flush() {
            return Err(self.fail("writing a chunk", with_causes(&e)));
        }
        if self.options.fsync
            && let Err(e) = self.sync.sync_data()
        {
            return Err(self.fail("fsyncing a chunk", e.to_string()));
        }
        match self.sync.metadata() {
            Ok(m) => self.committed_len = m.len(),
            Err(e) => return Err(self.fail("reading the recording's length", e.to_string())),
        }
        self.stats.chunks += 1;
        self.committed = self.stats.clone();
        Ok(())
    }

    /// Ends a recording that cannot be written any more: the `mcap` writer is abandoned (its
    /// `Drop` would append the summary after a partly written chunk), the file is cut back to
    /// the end of its last complete chunk, and a data end record (data section CRC 0, "not
    /// computed"), a footer without summary and the end magic are appended when they fit, so
    /// that the file is a complete MCAP file of the chunks on disk. Without room for those 50
    /// bytes it ends after the last chunk, as a killed recorder's file does.
    fn fail(&mut self, what: &str, reason: String) -> RecorderError {
        if let Some(mcap) = self.mcap.take() {
            std::mem::forget(mcap);
        }
        self.chunk = None;
        let lost = self.stats.messages - self.committed.messages;
        let skipped = std::mem::take(&mut self.stats.skipped);
        self.stats = self.committed.clone();
        self.stats.skipped = skipped;
        let closed = self.end_at_committed().is_ok();
        RecorderError::WriteFailed {
            path: self.path.clone(),
            what: what.to_owned(),
            reason,
            kept_messages: self.stats.messages,
            kept_chunks: self.stats.chunks,
            kept_bytes: self.committed_len + if closed { END_BYTES } else { 0 },
            lost,
            closed,
        }
    }

    fn end_at_committed(&mut self) -> std::io::Result<()> {
        use std::io::{Seek, SeekFrom, Write};
        self.sync.set_len(self.committed_len)?;
        self.sync.seek(SeekFrom::Start(self.committed_len))?;
        let mut tail = Vec::with_capacity(END_BYTES as usize);
        tail.push(mcap::records::op::DATA_END);
        tail.extend(4u64.to_le_bytes());
        tail.extend(0u32.to_le_bytes()); // data_section_crc: 0, not computed
        tail.push(mcap::records::op::FOOTER);
        tail.extend(20u64.to_le_bytes());
        tail.extend([0u8; 20]); // summary_start, summary_offset_start, summary_crc: no summary
        tail.extend(mcap::MAGIC);
        let written = self
            .sync
            .write_all(&tail)
            .and_then(|()| self.sync.sync_all());
        if written.is_err() {
            let _ = self.sync.set_len(self.committed_len);
            let _ = self.sync.sync_all();
        }
        written
    }

    /// Closes the last chunk, writes the summary (schemas, channels, statistics, chunk
    /// indexes) and the footer, and fsyncs the file. The counters of the whole recording.
    /// If writing fails, the file is ended at its last complete chunk
    /// ([`RecorderError::WriteFailed`]).
    pub fn finish(mut self) -> Result<Stats, RecorderError> {
        self.close_chunk()?;
        let path = self.path.clone();
        let mut mcap = self.mcap.take().ok_or_else(|| RecorderError::Mcap {
            path: path.clone(),
            what: "finishing".into(),
            reason: "the recording was finished already".into(),
        })?;
        if let Err(e) = mcap.finish() {
            std::mem::forget(mcap);
            return Err(self.fail("writing the summary and footer", with_causes(&e)));
        }
        let out = mcap.into_inner().into_inner();
        let file = match out.into_inner() {
            Ok(f) => f,
            Err(e) => {
                let (e, buffered) = e.into_parts();
                // Its `Drop` would try the write again, after the cut.
                std::mem::forget(buffered);
                return Err(self.fail("writing the footer", e.to_string()));
            }
        };
        if let Err(e) = file.sync_all() {
            return Err(self.fail("fsyncing the recording", e.to_string()));
        }
        Ok(std::mem::take(&mut self.stats))
    }
}

/// An error's message followed by its causes' (the `mcap` crate's I/O error says only "I/O
/// error from writing"; its source says "No space left on device").
fn with_causes(e: &dyn std::error::Error) -> String {
    let mut text = e.to_string();
    let mut cause = e.source();
    while let Some(c) = cause {
        let more = c.to_string();
        if !text.contains(&more) {
            text = format!("{text}: {more}");
        }
        cause = c.source();
    }
    text
}

/// Bytes of the data end record, the footer and the end magic that [`RecordingWriter`] appends
/// to a recording it has to end early.
const END_BYTES: u64 = 13 + 29 + 8;
