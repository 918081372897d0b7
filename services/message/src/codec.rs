//! The single encode/decode pair. CBOR (RFC 8949) through `serde_cbor`, structs as maps with
//! field names, so that adding an optional field is a compatible change.

use serde::{Serialize, de::DeserializeOwned};

/// Encoding or decoding failed.
#[derive(Debug, thiserror::Error)]
pub enum CodecError {
    /// The value could not be encoded.
    #[error("cannot encode {type_name}: {reason}")]
    Encode {
        /// The Rust type being encoded.
        type_name: &'static str,
        /// The codec's message.
        reason: String,
    },
    /// The bytes are not a valid encoding of the expected type.
    #[error("cannot decode {type_name} from {len} bytes: {reason}")]
    Decode {
        /// The Rust type expected.
        type_name: &'static str,
        /// Length of the payload.
        len: usize,
        /// The codec's message (malformed, truncated, wrong type, trailing bytes).
        reason: String,
    },
    /// The bytes decoded, but the message violates an invariant of its type.
    #[error("invalid {type_name}: {reason}")]
    Invalid {
        /// The Rust type.
        type_name: &'static str,
        /// Which invariant.
        reason: String,
    },
}

/// Encodes a message.
pub fn encode<T: Serialize>(value: &T) -> Result<Vec<u8>, CodecError> {
    serde_cbor::to_vec(value).map_err(|e| CodecError::Encode {
        type_name: std::any::type_name::<T>(),
        reason: e.to_string(),
    })
}

/// Decodes a message; the whole slice must be exactly one value (trailing bytes are an error).
pub fn decode<T: DeserializeOwned + Validate>(bytes: &[u8]) -> Result<T, CodecError> {
    let value: T = serde_cbor::from_slice(bytes).map_err(|e| CodecError::Decode {
        type_name: std::any::type_name::<T>(),
        len: bytes.len(),
        reason: e.to_string(),
    })?;
    value.validate()?;
    Ok(value)
}

/// Invariants a message must satisfy after decoding (sizes, finiteness).
pub trait Validate {
    /// Returns an [`CodecError::Invalid`] naming the broken invariant.
    fn validate(&self) -> Result<(), CodecError>;
}
