//! Reading a recording back, front to back (what replay needs), as a streaming reader does: it
//! needs no summary, so the file of a killed recorder reads up to its last complete chunk, and
//! [`RecordingReader::ending`] says what was cut.
//!
//! Records are framed here (opcode, 64-bit length, body) so that the position of a cut is
//! exact; each record is parsed, and each chunk decompressed, by the `mcap` crate. A chunk is
//! taken whole or not at all: the messages of a chunk that does not parse are not returned.

use crate::RecorderError;
use mcap::records::{Record, op};
use std::collections::{BTreeMap, HashMap, VecDeque};
use std::fs::File;
use std::io::{BufReader, Read};
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// The chunk's records uncompressed, and a header saying so: at most its claimed size
/// (already bounded by [`MAX_CHUNK_BYTES`]), which the content must fill exactly.
fn plain_chunk(
    header: mcap::records::ChunkHeader,
    data: Vec<u8>,
) -> Result<(mcap::records::ChunkHeader, Vec<u8>), String> {
    let claimed = header.uncompressed_size;
    let plain = match header.compression.as_str() {
        "" => data,
        "zstd" => zstd::bulk::decompress(&data, claimed as usize)
            .map_err(|e| format!("the zstd chunk does not decompress: {e}"))?,
        other => {
            return Err(format!(
                "chunks compressed with `{other}` are not supported"
            ));
        }
    };
    if plain.len() as u64 != claimed {
        return Err(format!(
            "the chunk claims {claimed} bytes uncompressed but holds {}",
            plain.len()
        ));
    }
    let header = mcap::records::ChunkHeader {
        compression: String::new(),
        compressed_size: plain.len() as u64,
        ..header
    };
    Ok((header, plain))
}

/// A chunk holds schema, channel and message records only (MCAP specification); the mcap
/// crate would also open a chunk record nested in one, reserving the size it claims.
fn check_chunk_records(data: &[u8]) -> Result<(), String> {
    let mut at = 0usize;
    while at < data.len() {
        let Some(head) = data.get(at..at + 9) else {
            return Err(format!("the chunk's record at byte {at} is cut"));
        };
        let opcode = head[0];
        if !matches!(opcode, op::SCHEMA | op::CHANNEL | op::MESSAGE) {
            return Err(format!(
                "the chunk holds a record of opcode {opcode:#04x} at byte {at}: a chunk holds \
                 schemas, channels and messages only"
            ));
        }
        let len = u64::from_le_bytes(head[1..9].try_into().expect("8 bytes"));
        let end = usize::try_from(len)
            .ok()
            .and_then(|len| at.checked_add(9)?.checked_add(len))
            .filter(|end| *end <= data.len())
            .ok_or_else(|| {
                format!("the chunk's record at byte {at} claims {len} bytes, past its end")
            })?;
        check_layout(opcode, &data[at + 9..end])
            .map_err(|e| format!("the chunk's record at byte {at}: {e}"))?;
        at = end;
    }
    Ok(())
}

/// Walks the length-prefixed fields of a record body, checking each claimed length against
/// what is left: the `mcap` crate reserves a string's or a map's claimed length before reading
/// it, so a forged `u32` length (up to 4 GiB) would be an allocation, not an error.
struct Fields<'a> {
    body: &'a [u8],
    at: usize,
    record: &'static str,
}

impl<'a> Fields<'a> {
    fn new(record: &'static str, body: &'a [u8]) -> Self {
        Fields {
            body,
            at: 0,
            record,
        }
    }

    fn take(&mut self, n: u64, field: &str) -> Result<&'a [u8], String> {
        let left = (self.body.len() - self.at) as u64;
        if n > left {
            return Err(format!(
                "the {} record's {field} claims {n} bytes at byte {} of its body, only {left} \
                 remain",
                self.record, self.at
            ));
        }
        let bytes = &self.body[self.at..self.at + n as usize];
        self.at += n as usize;
        Ok(bytes)
    }

    fn fixed(&mut self, n: u64, field: &str) -> Result<(), String> {
        self.take(n, field).map(|_| ())
    }

    fn len32(&mut self, field: &str) -> Result<u64, String> {
        let b = self.take(4, field)?;
        Ok(u64::from(u32::from_le_bytes(
            b.try_into().expect("4 bytes"),
        )))
    }

    /// A string or byte array with a `u32` length.
    fn bytes32(&mut self, field: &str) -> Result<(), String> {
        let n = self.len32(field)?;
        self.fixed(n, field)
    }

    /// A byte array with a `u64` length.
    fn bytes64(&mut self, field: &str) -> Result<(), String> {
        let b = self.take(8, field)?;
        let n = u64::from_le_bytes(b.try_into().expect("8 bytes"));
        self.fixed(n, field)
    }

    /// A map of strings to strings: a `u32` byte length, then key and value strings that
    /// fill it exactly.
    fn string_map(&mut self, field: &str) -> Result<(), String> {
        let n = self.len32(field)?;
        let map = self.take(n, field)?;
        let mut inner = Fields {
            body: map,
            at: 0,
            record: self.record,
        };
        while inner.at < map.len() {
            inner.bytes32(field)?;
            inner.bytes32(field)?;
        }
        Ok(())
    }
}

/// Checks the lengths claimed inside a record of one of the opcodes this reader hands to the
/// `mcap` crate (see [`PARSED`]).
fn check_layout(opcode: u8, body: &[u8]) -> Result<(), String> {
    match opcode {
        op::HEADER => {
            let mut f = Fields::new("header", body);
            f.bytes32("profile")?;
            f.bytes32("library")
        }
        op::SCHEMA => {
            let mut f = Fields::new("schema", body);
            f.fixed(2, "id")?;
            f.bytes32("name")?;
            f.bytes32("encoding")?;
            f.bytes32("data")
        }
        op::CHANNEL => {
            let mut f = Fields::new("channel", body);
            f.fixed(4, "ids")?;
            f.bytes32("topic")?;
            f.bytes32("message encoding")?;
            f.string_map("metadata")
        }
        op::MESSAGE => Fields::new("message", body).fixed(22, "header"),
        op::CHUNK => {
            let mut f = Fields::new("chunk", body);
            f.fixed(28, "header")?;
            f.bytes32("compression")?;
            f.bytes64("records")
        }
        op::METADATA => {
            let mut f = Fields::new("metadata", body);
            f.bytes32("name")?;
            f.string_map("metadata")
        }
        _ => Ok(()),
    }
}

/// The data-section records this reader parses (with the `mcap` crate, after
/// [`check_layout`]); the others (indexes, attachments, statistics) are skipped unparsed.
const PARSED: [u8; 6] = [
    op::HEADER,
    op::SCHEMA,
    op::CHANNEL,
    op::MESSAGE,
    op::CHUNK,
    op::METADATA,
];

/// Largest uncompressed chunk the reader takes (bytes): two of the largest messages
/// (`lfd_msg::codec::MAX_MESSAGE_BYTES`); the recorder closes its chunks at 4 MiB or after one
/// larger message.
pub const MAX_CHUNK_BYTES: u64 = 2 * lfd_msg::codec::MAX_MESSAGE_BYTES as u64;

/// A channel of the file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelInfo {
    /// The channel id.
    pub id: u16,
    /// The topic: the full key the messages were received on.
    pub key: String,
    /// The message encoding (`cbor` for lfd recordings).
    pub message_encoding: String,
    /// The schema's name (the contract's type name), if the channel has a schema.
    pub schema_name: Option<String>,
    /// The channel's metadata (`lfd.prefix`, `lfd.pattern`, `lfd.qos`).
    pub metadata: BTreeMap<String, String>,
}

/// A message of the file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RecordedMessage {
    /// Its channel.
    pub channel: Arc<ChannelInfo>,
    /// The MCAP sequence (the header's `seq` modulo 2^32).
    pub sequence: u32,
    /// The MCAP log time (the header's `stamp_ns`).
    pub log_time: u64,
    /// The MCAP publish time (wall clock when the recorder received it, ns since the epoch).
    pub publish_time: u64,
    /// The payload, byte for byte as received.
    pub data: Vec<u8>,
}

/// How the file ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Ending {
    /// Data end, summary and footer: the recording was closed cleanly.
    Complete,
    /// The file stops (or breaks) before its footer; what came before `offset` was read.
    Truncated {
        /// Bytes of the file read (up to the last complete record).
        offset: u64,
        /// The file's length.
        file_len: u64,
        /// What was cut, for people.
        reason: String,
    },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Section {
    Data,
    Summary,
}

/// A recording read front to back.
#[derive(Debug)]
pub struct RecordingReader {
    file: BufReader<File>,
    path: PathBuf,
    len: u64,
    pos: u64,
    section: Section,
    schemas: HashMap<u16, String>,
    channels: HashMap<u16, Arc<ChannelInfo>>,
    pending: VecDeque<RecordedMessage>,
    ending: Option<Ending>,
    chunks: u64,
    messages: u64,
    metadata: BTreeMap<String, BTreeMap<String, String>>,
}

fn describe_start(bytes: &[u8]) -> String {
    let text: String = bytes
        .iter()
        .map(|&b| {
            if b.is_ascii_graphic() || b == b' ' {
                b as char
            } else {
                '.'
            }
        })
        .collect();
    let hex: Vec<String> = bytes.iter().map(|b| format!("{b:02x}")).collect();
    format!("{} (\"{text}\")", hex.join(" "))
}

fn op_name(opcode: u8) -> String {
    match opcode {
        op::HEADER => "header".into(),
        op::FOOTER => "footer".into(),
        op::SCHEMA => "schema".into(),
        op::CHANNEL => "channel".into(),
        op::MESSAGE => "message".into(),
        op::CHUNK => "chunk".into(),
        op::MESSAGE_INDEX => "message index".into(),
        op::CHUNK_INDEX => "chunk index".into(),
        op::METADATA => "metadata".into(),
        op::DATA_END => "data end".into(),
        other => format!("opcode {other:#04x}"),
    }
}

impl RecordingReader {
    /// Opens `path`: a missing file, a directory, an empty file and a file that does not start
    /// with the MCAP magic are errors naming the file and what was found.
    pub fn open(path: &Path) -> Result<RecordingReader, RecorderError> {
        let meta = std::fs::metadata(path).map_err(|e| {
            if e.kind() == std::io::ErrorKind::NotFound {
                RecorderError::NotFound {
                    path: path.to_path_buf(),
                }
            } else {
                RecorderError::Io {
                    path: path.to_path_buf(),
                    what: "reading the recording".into(),
                    source: e,
                }
            }
        })?;
        let not_mcap = |reason: String| RecorderError::NotMcap {
            path: path.to_path_buf(),
            reason,
        };
        if meta.is_dir() {
            return Err(not_mcap("it is a directory".into()));
        }
        let len = meta.len();
        let io = |what: &str| {
            let path = path.to_path_buf();
            let what = what.to_owned();
            move |source| RecorderError::Io { path, what, source }
        };
        let mut file = BufReader::with_capacity(
            1 << 20,
            File::open(path).map_err(io("opening the recording"))?,
        );
        if len == 0 {
            return Err(not_mcap("the file is empty".into()));
        }
        let mut magic = vec![0u8; mcap::MAGIC.len().min(len as usize)];
        file.read_exact(&mut magic)
            .map_err(io("reading the recording"))?;
        if magic != mcap::MAGIC {
            return Err(not_mcap(format!(
                "it starts with {} instead of the MCAP magic {}",
                describe_start(&magic),
                describe_start(mcap::MAGIC)
            )));
        }
        Ok(RecordingReader {
            file,
            path: path.to_path_buf(),
            len,
            pos: mcap::MAGIC.len() as u64,
            section: Section::Data,
            schemas: HashMap::new(),
            channels: HashMap::new(),
            pending: VecDeque::new(),
            ending: None,
            chunks: 0,
            messages: 0,
            metadata: BTreeMap::new(),
        })
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The channels seen so far.
    pub fn channels(&self) -> Vec<Arc<ChannelInfo>> {
        let mut v: Vec<_> = self.channels.values().cloned().collect();
        v.sort_by_key(|c| c.id);
        v
    }

    /// The metadata records seen so far (the recorder writes one named `lfd`).
    pub fn metadata(&self) -> &BTreeMap<String, BTreeMap<String, String>> {
        &self.metadata
    }

    /// How the file ended; `None` until [`RecordingReader::next_message`] returned `None`.
    pub fn ending(&self) -> Option<&Ending> {
        self.ending.as_ref()
    }

    /// Complete chunks read so far.
    pub fn chunks_read(&self) -> u64 {
        self.chunks
    }

    /// The next message in file order; `None` at the end of what is readable (then see
    /// [`RecordingReader::ending`]). `Err` only for I/O errors.
    pub fn next_message(&mut self) -> Result<Option<RecordedMessage>, RecorderError> {
        loop {
            if let Some(m) = self.pending.pop_front() {
                self.messages += 1;
                return Ok(Some(m));
            }
            if self.ending.is_some() {
                return Ok(None);
            }
            self.step()?;
        }
    }

    fn truncated(&mut self, offset: u64, reason: String) {
        self.ending = Some(Ending::Truncated {
            offset,
            file_len: self.len,
            reason: format!(
                "{reason}; read {} complete chunks with {} messages, bytes {}..{} were not used",
                self.chunks,
                self.messages + self.pending.len() as u64,
                offset,
                self.len
            ),
        });
    }

    fn read_exact(&mut self, buf: &mut [u8]) -> Result<(), RecorderError> {
        self.file
            .read_exact(buf)
            .map_err(|source| RecorderError::Io {
                path: self.path.clone(),
                what: "reading the recording".into(),
                source,
            })
    }

    /// Reads and handles one top-level record.
    fn step(&mut self) -> Result<(), RecorderError> {
        let start = self.pos;
        let left = self.len - self.pos;
        if left == 0 {
            self.truncated(
                start,
                "the file ends without its data end, summary and footer: the recording was not \
                 closed (the recorder was killed, crashed, or is still writing)"
                    .into(),
            );
            return Ok(());
        }
        if left < 9 {
            self.truncated(
                start,
                format!("the file ends {left} bytes into a record header"),
            );
            return Ok(());
        }
        let mut head = [0u8; 9];
        self.read_exact(&mut head)?;
        let opcode = head[0];
        let body_len = u64::from_le_bytes(head[1..9].try_into().expect("8 bytes"));
        if body_len > left - 9 {
            self.truncated(
                start,
                format!(
                    "the {} record at byte {start} needs {body_len} bytes, only {} remain: it \
                     was cut",
                    op_name(opcode),
                    left - 9
                ),
            );
            return Ok(());
        }
        let mut body = vec![0u8; body_len as usize];
        self.read_exact(&mut body)?;
        self.pos += 9 + body_len;
        if opcode == op::FOOTER {
            let mut magic = [0u8; 8];
            if self.len - self.pos < 8 || {
                self.read_exact(&mut magic)?;
                magic != mcap::MAGIC
            } {
                self.truncated(
                    start,
                    "the footer is not followed by the MCAP end magic".into(),
                );
            } else {
                self.ending = Some(Ending::Complete);
            }
            return Ok(());
        }
        if opcode == op::DATA_END {
            self.section = Section::Summary;
            return Ok(());
        }
        if self.section == Section::Summary {
            // Summary records repeat the schemas and channels and index the data: a front to
            // back reader has them already.
            return Ok(());
        }
        if !PARSED.contains(&opcode) {
            return Ok(());
        }
        if let Err(e) = check_layout(opcode, &body) {
            self.truncated(start, format!("the record at byte {start} is damaged: {e}"));
            return Ok(());
        }
        let record = match mcap::parse_record(opcode, &body) {
            Ok(r) => r,
            Err(e) => {
                self.truncated(
                    start,
                    format!(
                        "the {} record at byte {start} does not parse: {e}",
                        op_name(opcode)
                    ),
                );
                return Ok(());
            }
        };
        match record {
            Record::Chunk { header, data } => {
                let mut messages = Vec::new();
                let result: Result<(), String> = (|| {
                    // The mcap crate allocates the claimed uncompressed size before
                    // decompressing: a damaged or forged size would be an allocation bomb.
                    if header.uncompressed_size > MAX_CHUNK_BYTES {
                        return Err(format!(
                            "the chunk claims {} bytes uncompressed, more than the {} a \
                             recording's chunk may hold",
                            header.uncompressed_size, MAX_CHUNK_BYTES
                        ));
                    }
                    // Decompressed here, into at most the claimed (bounded) size, and checked
                    // before the mcap crate reads the records.
                    let (header, data) = plain_chunk(header, data.into_owned())?;
                    check_chunk_records(&data)?;
                    for r in
                        mcap::read::ChunkReader::new(header, &data).map_err(|e| e.to_string())?
                    {
                        if let Some(m) = self.take(r.map_err(|e| e.to_string())?)? {
                            messages.push(m);
                        }
                    }
                    Ok(())
                })();
                match result {
                    Ok(()) => {
                        self.chunks += 1;
                        self.pending.extend(messages);
                    }
                    Err(e) => {
                        self.truncated(start, format!("the chunk at byte {start} is corrupt: {e}"))
                    }
                }
            }
            other => {
                if let Err(e) = self
                    .take(other)
                    .map(|m| m.map(|m| self.pending.push_back(m)))
                {
                    self.truncated(start, format!("the record at byte {start}: {e}"));
                }
            }
        }
        Ok(())
    }

    /// Handles a record of the data section; a message, if it is one.
    fn take(&mut self, record: Record<'_>) -> Result<Option<RecordedMessage>, String> {
        match record {
            Record::Schema { header, .. } => {
                self.schemas.insert(header.id, header.name);
                Ok(None)
            }
            Record::Channel(c) => {
                let schema_name = if c.schema_id == 0 {
                    None
                } else {
                    Some(self.schemas.get(&c.schema_id).cloned().ok_or_else(|| {
                        format!(
                            "channel {} refers to the unknown schema {}",
                            c.topic, c.schema_id
                        )
                    })?)
                };
                self.channels.insert(
                    c.id,
                    Arc::new(ChannelInfo {
                        id: c.id,
                        key: c.topic,
                        message_encoding: c.message_encoding,
                        schema_name,
                        metadata: c.metadata,
                    }),
                );
                Ok(None)
            }
            Record::Message { header, data } => {
                let channel = self
                    .channels
                    .get(&header.channel_id)
                    .cloned()
                    .ok_or_else(|| {
                        format!(
                            "a message refers to the unknown channel {}",
                            header.channel_id
                        )
                    })?;
                Ok(Some(RecordedMessage {
                    channel,
                    sequence: header.sequence,
                    log_time: header.log_time,
                    publish_time: header.publish_time,
                    data: data.into_owned(),
                }))
            }
            Record::Metadata(m) => {
                self.metadata.insert(m.name, m.metadata);
                Ok(None)
            }
            _ => Ok(None),
        }
    }
}

/// What a whole pass over a recording found (replay reads it first, to declare its
/// publishers and say what it will send).
#[derive(Debug, Clone)]
pub struct Scan {
    /// Every channel, by id.
    pub channels: Vec<Arc<ChannelInfo>>,
    /// Messages per key.
    pub counts: BTreeMap<String, u64>,
    /// Publish time of the first and last message.
    pub publish_span: Option<(u64, u64)>,
    /// How the file ended.
    pub ending: Ending,
}

/// Reads the whole of `path` once.
pub fn scan(path: &Path) -> Result<Scan, RecorderError> {
    let mut r = RecordingReader::open(path)?;
    let mut counts = BTreeMap::new();
    let mut span: Option<(u64, u64)> = None;
    while let Some(m) = r.next_message()? {
        *counts.entry(m.channel.key.clone()).or_insert(0) += 1;
        span = Some(match span {
            None => (m.publish_time, m.publish_time),
            Some((a, b)) => (a.min(m.publish_time), b.max(m.publish_time)),
        });
    }
    Ok(Scan {
        channels: r.channels(),
        counts,
        publish_span: span,
        ending: r.ending().cloned().unwrap_or(Ending::Complete),
    })
}
