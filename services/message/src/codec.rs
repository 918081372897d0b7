//! The single encode/decode pair. CBOR (RFC 8949) through `lfd_cbor`, the codec the data files
//! use too (`serde_cbor`, structs as maps with field names), so that adding an optional field
//! is a compatible change. Both directions check the message's invariants ([`Validate`]):
//! nothing invalid is sent, nothing invalid is accepted.

use serde::{Serialize, de::DeserializeOwned};

/// Largest payload [`decode`] accepts (bytes): a 4096 x 4096 RGB frame and its header fit.
pub const MAX_MESSAGE_BYTES: usize = 64 << 20;

/// Encoding or decoding failed.
#[derive(Debug, thiserror::Error)]
pub enum CodecError {
    /// The value could not be encoded.
    #[error("cannot encode {type_name}: {reason}")]
    Encode {
        /// The message type being encoded.
        type_name: &'static str,
        /// The codec's message.
        reason: String,
    },
    /// The bytes are not a valid encoding of the expected type.
    #[error("cannot decode {type_name} from {len} bytes: {reason}")]
    Decode {
        /// The message type expected.
        type_name: &'static str,
        /// Length of the payload.
        len: usize,
        /// The codec's message (malformed, truncated, wrong type, trailing bytes, too large).
        reason: String,
    },
    /// The header's schema version is not the one this build speaks.
    #[error(
        "{type_name} has schema version {found}, this build speaks version {supported}: \
         update the sender or this service so that both speak the same version"
    )]
    Version {
        /// The message type.
        type_name: &'static str,
        /// The version in the header.
        found: u32,
        /// [`crate::SCHEMA_VERSION`].
        supported: u32,
    },
    /// The bytes decoded, but the message violates an invariant of its type.
    #[error("invalid {type_name}: {reason}")]
    Invalid {
        /// The message type.
        type_name: &'static str,
        /// Which invariant.
        reason: String,
    },
}

/// A message type of the contract.
pub trait Message: Serialize + DeserializeOwned + Validate {
    /// The type's name in the contract document (e.g. `RobotState`).
    const NAME: &'static str;
    /// The message's header.
    fn header(&self) -> &crate::Header;
}

/// Invariants a message must satisfy (sizes, finiteness, names, schema version).
pub trait Validate {
    /// Returns an error naming the broken invariant.
    fn validate(&self) -> Result<(), CodecError>;
}

/// Checks then encodes a message.
pub fn encode<T: Serialize + Validate>(value: &T) -> Result<Vec<u8>, CodecError> {
    value.validate()?;
    lfd_cbor::to_vec(value).map_err(|e| CodecError::Encode {
        type_name: short_type_name::<T>(),
        reason: e.to_string(),
    })
}

/// Decodes and checks a message; the whole slice must be exactly one value (trailing bytes are
/// an error), at most [`MAX_MESSAGE_BYTES`] long.
pub fn decode<T: DeserializeOwned + Validate>(bytes: &[u8]) -> Result<T, CodecError> {
    let type_name = short_type_name::<T>();
    if bytes.len() > MAX_MESSAGE_BYTES {
        return Err(CodecError::Decode {
            type_name,
            len: bytes.len(),
            reason: format!("larger than the {MAX_MESSAGE_BYTES}-byte limit"),
        });
    }
    // The path of the field that failed (`q_rad: invalid length 6, expected an array of length
    // 7`); trailing bytes are an error.
    let value: T = lfd_cbor::from_slice_traced(bytes).map_err(|e| CodecError::Decode {
        type_name,
        len: bytes.len(),
        reason: e.to_string(),
    })?;
    value.validate()?;
    Ok(value)
}

fn short_type_name<T>() -> &'static str {
    let full = std::any::type_name::<T>();
    full.rsplit("::").next().unwrap_or(full)
}

/// `Err(Invalid)` unless every value is finite.
pub(crate) fn check_finite(
    type_name: &'static str,
    field: &str,
    values: &[f64],
) -> Result<(), CodecError> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(i) => Err(CodecError::Invalid {
            type_name,
            reason: format!("{field}[{i}] is {}, not a finite number", values[i]),
        }),
    }
}

/// `Err(Invalid)` unless `name` is a valid key name.
pub(crate) fn check_key_name(
    type_name: &'static str,
    field: &str,
    name: &str,
) -> Result<(), CodecError> {
    crate::header::check_name(field, name)
        .map_err(|reason| CodecError::Invalid { type_name, reason })
}

/// `Err(Invalid)` when a free-text field is longer than `max` bytes.
pub(crate) fn check_len(
    type_name: &'static str,
    field: &str,
    len: usize,
    max: usize,
) -> Result<(), CodecError> {
    if len > max {
        Err(CodecError::Invalid {
            type_name,
            reason: format!("{field} has {len} entries or bytes, at most {max} allowed"),
        })
    } else {
        Ok(())
    }
}

/// The JSON Schema of a CBOR byte string field (`serde_bytes`): a string with
/// `contentEncoding: base64`, which is how JSON tools show bytes; on the wire it is a CBOR byte
/// string (major type 2), not text.
pub fn byte_string_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
    schemars::json_schema!({
        "type": "string",
        "contentEncoding": "base64",
        "description": "bytes (a CBOR byte string on the wire)"
    })
}
