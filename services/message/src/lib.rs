//! # lfd_msg: the wire format of the lfd services
//!
//! Every message that crosses zenoh is defined here, one module per channel, together with the
//! typed topics it is published on ([`topics`]) and the one codec ([`encode`] / [`decode`]).
//! Call sites never name the codec (CBOR through `lfd_cbor`, the one CBOR codec of the
//! workspace, shared with the data files: structs as maps with field names), so it stays
//! swappable from this file. Every message starts with a [`Header`]
//! (schema version, source, sequence number, stamp and which clock); [`encode`] and
//! [`decode`] both check the message's invariants, and [`decode`] rejects malformed,
//! truncated, oversized and trailing bytes with a [`CodecError`], never a panic.
//!
//! `deploy/CONTRACT.md` documents every key, message, field, unit, rate and QoS for writers of
//! drivers in other languages.
//!
//! ```
//! use lfd_msg::{camera::Frame, decode, encode, ClockKind, Header};
//! let frame = Frame::rgb8(Header::new("cam", 7, 1_000, ClockKind::Wall), "cam1", 2, 1,
//!                         vec![255, 0, 0, 0, 0, 255]).unwrap();
//! let bytes = encode(&frame).unwrap();
//! let back: Frame = decode(&bytes).unwrap();
//! assert_eq!(back, frame);
//! assert!(decode::<Frame>(&bytes[..bytes.len() - 1]).is_err());
//! ```

pub mod camera;
pub mod codec;
pub mod header;
pub mod health;
pub mod learner;
pub mod policy;
pub mod robot;
pub mod sim;
pub mod topics;
pub mod types;
pub mod vision;

pub use codec::{CodecError, Message, Validate, decode, encode};
pub use header::{ClockKind, Header, SCHEMA_VERSION, check_name, wall_clock_ns};
