//! # lfd_msg: the wire format of the lfd services
//!
//! Every message that crosses zenoh is defined here, one module per channel, together with the
//! key expressions it is published on ([`keys`]) and the one codec ([`encode`] / [`decode`]).
//! Call sites never name the codec (CBOR through `serde_cbor`), so it stays swappable from this
//! file; [`decode`] rejects malformed, truncated and trailing bytes with a [`CodecError`].
//!
//! ```
//! use lfd_msg::{camera::Frame, decode, encode};
//! let frame = Frame::rgb8("cam1", 7, 1_000, 2, 1, vec![255, 0, 0, 0, 0, 255]).unwrap();
//! let bytes = encode(&frame).unwrap();
//! let back: Frame = decode(&bytes).unwrap();
//! assert_eq!(back, frame);
//! assert!(decode::<Frame>(&bytes[..bytes.len() - 1]).is_err());
//! ```

pub mod camera;
pub mod codec;
pub mod keys;
pub mod vision;

pub use codec::{CodecError, decode, encode};
