//! The one file codec: a self-describing CBOR envelope around a CBOR payload, and atomic
//! writes.
//!
//! An lfd file is one CBOR map (definite length, text keys, in this order):
//!
//! | key | CBOR type | meaning |
//! | --- | --- | --- |
//! | `format` | text | what the file holds: [`FileKind::format`], e.g. `"lfd-dataset"` |
//! | `version` | unsigned | the version of that format, [`FileKind::version`] |
//! | `crc32` | unsigned | CRC-32 (IEEE 802.3, as zlib and PNG) of the payload bytes |
//! | `payload` | bytes | the value itself, serialised as CBOR by `lfd_cbor` (as the messages) |
//!
//! Nothing may follow the map. Reading checks, in order: that the bytes are such a map
//! ([`DataError::Truncated`], [`DataError::Corrupt`], or [`DataError::LegacyFormat`] for the
//! model files written before the envelope), the format ([`DataError::WrongFormat`]), the
//! version ([`DataError::UnsupportedVersion`]), the checksum ([`DataError::ChecksumMismatch`]),
//! and that the payload decodes as the expected type ([`DataError::InvalidPayload`]).

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::error::DataError;

/// What an lfd file holds; each kind has its own format name and version.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FileKind {
    /// A [`crate::Dataset`] of demonstrations.
    Dataset,
    /// A fitted `policy::BayesianGmm`, as written by `lfd bgmm fit`.
    BgmmModel,
    /// A task's fitted policy models (`lfd_tasks::TaskModel`), as written by the learner.
    TaskModel,
    /// The peg-in-hole camera calibration (`lfd_tasks::CalibrationModel`): the BGMM of the
    /// tip position and the peg's pixels, fitted on random motion.
    CalibrationModel,
}

impl FileKind {
    /// Every kind.
    pub const ALL: [FileKind; 4] = [
        FileKind::Dataset,
        FileKind::BgmmModel,
        FileKind::TaskModel,
        FileKind::CalibrationModel,
    ];

    /// The envelope's `format` field.
    pub fn format(self) -> &'static str {
        match self {
            FileKind::Dataset => "lfd-dataset",
            FileKind::BgmmModel => "lfd-model-bgmm",
            FileKind::TaskModel => "lfd-model-task",
            FileKind::CalibrationModel => "lfd-model-calibration",
        }
    }

    /// The version this build writes.
    pub fn version(self) -> u32 {
        1
    }

    /// The versions this build reads.
    pub fn supported_versions(self) -> &'static [u32] {
        &[1]
    }

    /// Words for error messages, e.g. "a demonstration dataset".
    pub fn description(self) -> &'static str {
        match self {
            FileKind::Dataset => "a demonstration dataset",
            FileKind::BgmmModel => "a Bayesian GMM model (from `lfd bgmm fit`)",
            FileKind::TaskModel => "a task model (a task's fitted policy models)",
            FileKind::CalibrationModel => "a peg-in-hole camera calibration model",
        }
    }

    /// The kind whose [`FileKind::format`] is `format`.
    pub fn from_format(format: &str) -> Option<FileKind> {
        FileKind::ALL.into_iter().find(|k| k.format() == format)
    }
}

/// The envelope as written (borrowing the payload).
#[derive(Serialize)]
struct EnvelopeRef<'a> {
    format: &'a str,
    version: u32,
    crc32: u32,
    #[serde(with = "serde_bytes")]
    payload: &'a [u8],
}

/// The envelope as read.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Envelope<'a> {
    format: String,
    version: u32,
    crc32: u32,
    #[serde(borrow, with = "serde_bytes")]
    payload: &'a [u8],
}

/// CRC-32 (IEEE) of `bytes`, the envelope's checksum.
pub fn crc32(bytes: &[u8]) -> u32 {
    crc32fast::hash(bytes)
}

/// Encodes `value` as an lfd file of `kind` (the current version).
///
/// # Panics
///
/// If `value`'s `Serialize` implementation fails, which the serde derives of this workspace
/// never do (CBOR has no unrepresentable values: NaN and infinities are encoded as such).
pub fn encode_file<T: Serialize>(kind: FileKind, value: &T) -> Vec<u8> {
    let payload = lfd_cbor::to_vec(value).expect("a serde-derived value serialises to CBOR");
    let envelope = EnvelopeRef {
        format: kind.format(),
        version: kind.version(),
        crc32: crc32(&payload),
        payload: &payload,
    };
    lfd_cbor::to_vec(&envelope).expect("the envelope serialises to CBOR")
}

/// Decodes an lfd file of `kind`; `name` (usually the path) is used in the errors.
///
/// Never panics, whatever the bytes. The payload is only decoded, not validated: callers
/// check their own invariants ([`crate::Dataset::validate`], `BayesianGmm::validate`).
pub fn decode_file<T: DeserializeOwned>(
    kind: FileKind,
    bytes: &[u8],
    name: &str,
) -> Result<T, DataError> {
    let name = name.to_owned();
    if bytes.is_empty() {
        return Err(DataError::Truncated {
            name,
            detail: "the file is empty".into(),
        });
    }
    let envelope: Envelope<'_> = match lfd_cbor::from_slice(bytes) {
        Ok(e) => e,
        Err(e) => {
            if let Some(detail) = legacy_model(bytes) {
                return Err(DataError::LegacyFormat { name, detail });
            }
            return Err(if e.is_eof() {
                DataError::Truncated {
                    name,
                    detail: format!("{} bytes, and the envelope needs more ({e})", bytes.len()),
                }
            } else {
                DataError::Corrupt {
                    name,
                    detail: format!("not an lfd envelope: {e}"),
                }
            });
        }
    };
    if envelope.format != kind.format() {
        return Err(DataError::WrongFormat {
            name,
            expected: kind,
            found: envelope.format,
        });
    }
    if !kind.supported_versions().contains(&envelope.version) {
        return Err(DataError::UnsupportedVersion {
            name,
            format: kind.format(),
            found: envelope.version,
            supported: kind.supported_versions(),
        });
    }
    let computed = crc32(envelope.payload);
    if computed != envelope.crc32 {
        return Err(DataError::ChecksumMismatch {
            name,
            stored: envelope.crc32,
            computed,
        });
    }
    lfd_cbor::from_slice(envelope.payload).map_err(|e| DataError::InvalidPayload {
        name,
        kind,
        detail: e.to_string(),
    })
}

/// The format name and version of the model files `lfd bgmm fit` wrote before the envelope.
const LEGACY_MODEL_FORMAT: &str = "lfd-policy-bgmm";

/// Recognises the pre-envelope model files: a JSON or CBOR map with `format` =
/// `"lfd-policy-bgmm"` and a `format_version`.
fn legacy_model(bytes: &[u8]) -> Option<String> {
    #[derive(Deserialize)]
    struct Legacy {
        format: String,
        format_version: u32,
    }
    let (legacy, encoding): (Legacy, _) = if bytes.first() == Some(&b'{') {
        (serde_json::from_slice(bytes).ok()?, "JSON")
    } else {
        (lfd_cbor::from_slice(bytes).ok()?, "CBOR")
    };
    (legacy.format == LEGACY_MODEL_FORMAT).then(|| {
        format!(
            "{encoding}, format {:?} version {}",
            legacy.format, legacy.format_version
        )
    })
}

/// Reads a whole file; a missing file is [`DataError::Missing`].
pub fn read_file(path: &Path) -> Result<Vec<u8>, DataError> {
    std::fs::read(path).map_err(|cause| {
        if cause.kind() == std::io::ErrorKind::NotFound {
            DataError::Missing {
                path: path.to_owned(),
            }
        } else {
            DataError::Io {
                path: path.to_owned(),
                action: "reading",
                cause,
            }
        }
    })
}

static TEMP_COUNTER: AtomicU64 = AtomicU64::new(0);

/// Writes `bytes` to `path` atomically: into a temporary file in the same directory, flushed
/// to disk (`fsync`), renamed over `path`, then the directory flushed so that the rename is
/// durable. Readers see either the old file or the new one, never a mix; a failed write leaves
/// any previous file unchanged and removes its temporary file.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), DataError> {
    let io = |action: &'static str, p: &Path| {
        let p = p.to_owned();
        move |cause| DataError::Io {
            path: p,
            action,
            cause,
        }
    };
    let file_name = path.file_name().ok_or_else(|| DataError::Io {
        path: path.to_owned(),
        action: "writing",
        cause: std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            "the path has no file name",
        ),
    })?;
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_owned(),
        _ => PathBuf::from("."),
    };
    let mut tmp_name = std::ffi::OsString::from(".");
    tmp_name.push(file_name);
    tmp_name.push(format!(
        ".tmp.{}.{}",
        std::process::id(),
        TEMP_COUNTER.fetch_add(1, Ordering::Relaxed)
    ));
    let tmp = dir.join(tmp_name);
    let result = (|| {
        let mut f = File::options()
            .write(true)
            .create_new(true)
            .open(&tmp)
            .map_err(io("creating the temporary file", &tmp))?;
        f.write_all(bytes)
            .map_err(io("writing the temporary file", &tmp))?;
        f.sync_all()
            .map_err(io("flushing the temporary file to disk", &tmp))?;
        drop(f);
        std::fs::rename(&tmp, path).map_err(io("renaming the temporary file over", path))
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
        return result;
    }
    sync_dir(&dir).map_err(io("flushing the directory to disk", &dir))
}

#[cfg(unix)]
fn sync_dir(dir: &Path) -> std::io::Result<()> {
    File::open(dir)?.sync_all()
}

#[cfg(not(unix))]
fn sync_dir(_dir: &Path) -> std::io::Result<()> {
    Ok(()) // Directories cannot be opened for syncing there; the rename is still atomic.
}

/// [`encode_file`] then [`write_atomic`].
pub fn save_file<T: Serialize>(path: &Path, kind: FileKind, value: &T) -> Result<(), DataError> {
    write_atomic(path, &encode_file(kind, value))
}

/// [`read_file`] then [`decode_file`], naming `path` in the errors.
pub fn load_file<T: DeserializeOwned>(path: &Path, kind: FileKind) -> Result<T, DataError> {
    let bytes = read_file(path)?;
    decode_file(kind, &bytes, &path.display().to_string())
}
