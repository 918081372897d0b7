//! # lfd_cbor: the one CBOR codec of lfd
//!
//! Both the files (`lfd_data`: datasets and models, inside their envelope) and the messages on
//! the wire (`lfd_msg`) are CBOR (RFC 8949) written and read here, so that they are the same
//! CBOR: `serde_cbor` with its defaults, structs as maps with their field names (not packed),
//! no self-describe tag, enums as their serde names. Decoding reads exactly one value: trailing
//! bytes are an error.
//!
//! The crate depends only on serde and `serde_cbor` (no middleware, no maths), so both the data
//! library and the wire library can use it.
//!
//! ```
//! #[derive(Debug, PartialEq, serde::Serialize, serde::Deserialize)]
//! struct Joint {
//!     q_rad: [f64; 2],
//! }
//! #[derive(serde::Serialize)]
//! struct Short {
//!     q_rad: [f64; 1],
//! }
//! let bytes = lfd_cbor::to_vec(&Joint { q_rad: [0.5, 1.0] }).unwrap();
//! assert_eq!(lfd_cbor::from_slice::<Joint>(&bytes).unwrap(), Joint { q_rad: [0.5, 1.0] });
//! assert!(lfd_cbor::from_slice::<Joint>(&[bytes.as_slice(), &[0]].concat()).is_err());
//!
//! // Which field failed, for the messages of a protocol.
//! let short = lfd_cbor::to_vec(&Short { q_rad: [0.5] }).unwrap();
//! let e = lfd_cbor::from_slice_traced::<Joint>(&short).unwrap_err();
//! assert_eq!(e.to_string(), "q_rad: invalid length 1, expected an array of length 2");
//! ```

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

/// Encoding or decoding failed: the codec's message, and for [`from_slice_traced`] the path of
/// the field that failed.
#[derive(Debug)]
pub struct Error {
    path: Option<String>,
    inner: serde_cbor::Error,
}

impl Error {
    fn plain(inner: serde_cbor::Error) -> Self {
        Error { path: None, inner }
    }

    /// Whether the bytes ended before the value did (a truncated input).
    pub fn is_eof(&self) -> bool {
        self.inner.is_eof()
    }

    /// The path of the field that failed (`q_rad`, `blobs[2].u_px`), when known and not the
    /// value itself.
    pub fn path(&self) -> Option<&str> {
        self.path.as_deref()
    }
}

/// `path: message`, or only the codec's message when there is no path.
impl std::fmt::Display for Error {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match &self.path {
            Some(path) => write!(f, "{path}: {}", self.inner),
            None => self.inner.fmt(f),
        }
    }
}

impl std::error::Error for Error {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        Some(&self.inner)
    }
}

/// Encodes `value`.
pub fn to_vec<T: Serialize>(value: &T) -> Result<Vec<u8>, Error> {
    serde_cbor::to_vec(value).map_err(Error::plain)
}

/// Decodes `bytes` as exactly one `T` (trailing bytes are an error). The value may borrow from
/// `bytes` (e.g. `#[serde(borrow)]` byte strings).
pub fn from_slice<'de, T: Deserialize<'de>>(bytes: &'de [u8]) -> Result<T, Error> {
    serde_cbor::from_slice(bytes).map_err(Error::plain)
}

/// [`from_slice`], and an error names the path of the field that failed
/// (`q_rad: invalid length 6, expected an array of length 7`; [`Error::path`]).
pub fn from_slice_traced<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, Error> {
    let mut de = serde_cbor::Deserializer::from_slice(bytes);
    let value: T = serde_path_to_error::deserialize(&mut de).map_err(|e| {
        let path = e.path().to_string();
        let inner = e.into_inner();
        Error {
            path: (!path.is_empty() && path != ".").then_some(path),
            inner,
        }
    })?;
    // The same trailing-bytes check as `serde_cbor::from_slice`.
    de.end().map_err(Error::plain)?;
    Ok(value)
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::{Deserialize, Serialize};

    #[derive(Debug, PartialEq, Serialize, Deserialize)]
    struct Inner {
        q_rad: [f64; 2],
    }

    #[derive(Debug, PartialEq, Serialize, Deserialize)]
    struct Outer {
        tick: u64,
        inner: Vec<Inner>,
    }

    #[test]
    fn structs_are_maps_with_field_names() {
        let bytes = to_vec(&Inner { q_rad: [1.0, 2.0] }).unwrap();
        // map(1), text(5) "q_rad", array(2), two doubles.
        assert_eq!(
            &bytes[..8],
            &[0xa1, 0x65, b'q', b'_', b'r', b'a', b'd', 0x82]
        );
        assert_eq!(
            bytes,
            serde_cbor::to_vec(&Inner { q_rad: [1.0, 2.0] }).unwrap()
        );
    }

    #[test]
    fn traced_errors_name_the_field_and_plain_ones_do_not() {
        let bad = serde_cbor::to_vec(&serde_cbor::Value::Map(
            [
                (
                    serde_cbor::Value::Text("tick".into()),
                    serde_cbor::Value::Integer(1),
                ),
                (
                    serde_cbor::Value::Text("inner".into()),
                    serde_cbor::Value::Array(vec![serde_cbor::Value::Map(
                        [(
                            serde_cbor::Value::Text("q_rad".into()),
                            serde_cbor::Value::Array(vec![serde_cbor::Value::Float(1.0)]),
                        )]
                        .into(),
                    )]),
                ),
            ]
            .into(),
        ))
        .unwrap();
        let plain = from_slice::<Outer>(&bad).unwrap_err();
        let traced = from_slice_traced::<Outer>(&bad).unwrap_err();
        assert_eq!(plain.path(), None);
        assert_eq!(traced.path(), Some("inner[0].q_rad"));
        assert_eq!(traced.to_string(), format!("inner[0].q_rad: {plain}"));
        assert_eq!(
            plain.to_string(),
            serde_cbor::from_slice::<Outer>(&bad)
                .unwrap_err()
                .to_string()
        );
    }

    #[test]
    fn trailing_and_truncated_bytes_are_errors() {
        let mut bytes = to_vec(&Outer {
            tick: 3,
            inner: vec![],
        })
        .unwrap();
        let whole = bytes.clone();
        bytes.push(0);
        for e in [
            from_slice::<Outer>(&bytes).unwrap_err(),
            from_slice_traced::<Outer>(&bytes).unwrap_err(),
        ] {
            assert_eq!(e.path(), None);
            assert!(e.to_string().contains("trailing"), "{e}");
        }
        let cut = &whole[..whole.len() - 1];
        assert!(from_slice::<Outer>(cut).unwrap_err().is_eof());
        assert!(from_slice_traced::<Outer>(cut).unwrap_err().is_eof());
    }
}
