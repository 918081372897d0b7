//! [`DataError`]: every way reading or writing a file can fail, each naming the file, what is
//! wrong and what to do.

use std::path::PathBuf;

use crate::codec::FileKind;

/// An error reading, writing, decoding or validating an lfd file.
///
/// `name` is the file's path (or the name the caller gave [`crate::decode_file`]).
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    /// The file does not exist.
    #[error("{}: no such file; check the path (or write it first)", path.display())]
    Missing {
        /// The path that was asked for.
        path: PathBuf,
    },
    /// Another I/O error (permissions, full disk, ...).
    #[error("{}: {action}: {cause}", path.display())]
    Io {
        /// The file (or its directory).
        path: PathBuf,
        /// What was being done, e.g. "writing the temporary file".
        action: &'static str,
        /// The operating system's error.
        #[source]
        cause: std::io::Error,
    },
    /// The bytes end before the envelope does (an interrupted copy or download).
    #[error(
        "{name}: truncated: {detail}; the file was cut short (an interrupted copy?): copy or \
         write it again"
    )]
    Truncated {
        /// The file.
        name: String,
        /// What the decoder found.
        detail: String,
    },
    /// The bytes are not an lfd file envelope.
    #[error(
        "{name}: corrupt: {detail}; this is not an lfd file (or it was damaged): write it again \
         with the program that made it"
    )]
    Corrupt {
        /// The file.
        name: String,
        /// What the decoder found.
        detail: String,
    },
    /// The payload's checksum does not match the one stored in the envelope.
    #[error(
        "{name}: checksum mismatch: the envelope stores crc32 {stored:#010x} but the payload \
         has {computed:#010x}; the file was damaged after it was written: restore or write it \
         again"
    )]
    ChecksumMismatch {
        /// The file.
        name: String,
        /// The checksum stored in the envelope.
        stored: u32,
        /// The checksum of the payload read.
        computed: u32,
    },
    /// A valid lfd file of another kind (a dataset given where a model is expected, ...).
    #[error(
        "{name}: wrong kind of file: expected {} (format {:?}) but this file holds format \
         {found:?}{}; give {}",
        expected.description(),
        expected.format(),
        FileKind::from_format(found).map_or(String::new(), |k| format!(" ({})", k.description())),
        expected.description()
    )]
    WrongFormat {
        /// The file.
        name: String,
        /// The kind the caller asked for.
        expected: FileKind,
        /// The `format` field found in the envelope.
        found: String,
    },
    /// The right kind of file, in a version this build does not read.
    #[error(
        "{name}: {format:?} version {found} is not supported: this build reads version(s) \
         {supported:?}; {}",
        if found > supported.iter().max().unwrap_or(&0) {
            "the file was written by a newer lfd: update this program"
        } else {
            "the file is too old: write it again with this lfd"
        }
    )]
    UnsupportedVersion {
        /// The file.
        name: String,
        /// The format name.
        format: &'static str,
        /// The version in the file.
        found: u32,
        /// The versions this build reads.
        supported: &'static [u32],
    },
    /// A file of the format that came before the envelope (`lfd bgmm fit` wrote `.json` and
    /// `.cbor` model files that carried `format` and `format_version` around the model).
    #[error(
        "{name}: this looks like an lfd model file of the old format ({detail}), which is \
         superseded and no longer read: fit the model again with `lfd bgmm fit ... --out FILE` \
         to write the current format"
    )]
    LegacyFormat {
        /// The file.
        name: String,
        /// What was recognised.
        detail: String,
    },
    /// The envelope is intact but its payload is not a valid value of the expected type.
    #[error(
        "{name}: the checksum matches but the payload is not a valid {}: {detail}; the file was \
         written by an incompatible program: write it again",
        kind.description()
    )]
    InvalidPayload {
        /// The file.
        name: String,
        /// The kind of file.
        kind: FileKind,
        /// What the decoder or validator found.
        detail: String,
    },
    /// A dataset that decodes but breaks an invariant (ragged rows, NaN, ...).
    #[error("{name}: invalid dataset: {location}{reason}")]
    InvalidDataset {
        /// The file (or `"dataset"` when validating in memory).
        name: String,
        /// `"demo 3, sample 17: "`, `"demo 3: "` or empty.
        location: String,
        /// What is wrong and what to do.
        reason: String,
    },
}
