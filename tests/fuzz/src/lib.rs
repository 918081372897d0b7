//! What the fuzz targets share: the file-input convention (raw file or payload in a fresh
//! envelope), the message-type table and the checks on a decoded value.
//!
//! The properties every target asserts (a failed assertion is a crash, as a panic is):
//! decoding never panics; an error's message names the input (the file name given, or the
//! message type); what decodes encodes again, and decodes to the same value.

use lfd_data::FileKind;
use lfd_msg::Message;
use serde::Serialize;

/// The name the file decoders are given; every error must contain it.
pub const NAME: &str = "fuzz-input.lfd";

/// The bytes a file decoder of `kind` is given for the fuzz input `data`. The first byte is
/// the mode: even, the rest is the file as is; odd, the rest is the payload, put in a valid
/// envelope of `kind` (right format, version and CRC-32), so that the fuzzer reaches the
/// payload decoder without having to forge a checksum.
pub fn file_input(kind: FileKind, data: &[u8]) -> Vec<u8> {
    match data.split_first() {
        None => Vec::new(),
        Some((mode, rest)) if mode & 1 == 0 => rest.to_vec(),
        Some((_, payload)) => envelope(kind, payload),
    }
}

/// An lfd file envelope of `kind` around `payload` (the layout of `lfd_data::encode_file`).
pub fn envelope(kind: FileKind, payload: &[u8]) -> Vec<u8> {
    #[derive(Serialize)]
    struct Envelope<'a> {
        format: &'a str,
        version: u32,
        crc32: u32,
        #[serde(with = "serde_bytes")]
        payload: &'a [u8],
    }
    serde_cbor::to_vec(&Envelope {
        format: kind.format(),
        version: kind.version(),
        crc32: lfd_data::crc32(payload),
        payload,
    })
    .expect("an envelope encodes")
}

/// Panics unless `message` is non-empty and contains `what`.
pub fn assert_names(message: &str, what: &str) {
    assert!(
        !message.is_empty() && message.contains(what),
        "the error does not name {what}: {message:?}"
    );
}

/// The message types, in the registry's order (`lfd_msg::types::NAMES`): the first byte of a
/// `message` input, modulo their number, picks the type.
pub use lfd_msg::types::NAMES as MESSAGE_TYPES;

/// [`check_message`] as a [`lfd_msg::types::MessageFn`], for the type picked at run time.
struct Check<'a>(&'a [u8]);

impl lfd_msg::types::MessageFn for Check<'_> {
    type Output = ();
    fn call<T: lfd_msg::types::AnyMessage>(&mut self) {
        check_message::<T>(self.0)
    }
}

/// Decodes `data[1..]` as the message type `data[0]` picks, with the checks of
/// [`check_message`].
pub fn message(data: &[u8]) {
    let Some((&selector, bytes)) = data.split_first() else {
        return;
    };
    lfd_msg::types::with_index(selector as usize % MESSAGE_TYPES.len(), &mut Check(bytes));
}

/// `lfd_msg::decode::<T>`: an error names `T`; a value encodes, and its encoding decodes to
/// an equal value with the same bytes.
pub fn check_message<T: Message + PartialEq + std::fmt::Debug>(bytes: &[u8]) {
    match lfd_msg::decode::<T>(bytes) {
        Err(e) => assert_names(&e.to_string(), T::NAME),
        Ok(value) => {
            let encoded = lfd_msg::encode(&value)
                .unwrap_or_else(|e| panic!("a decoded {} does not encode: {e}", T::NAME));
            let back: T = lfd_msg::decode(&encoded)
                .unwrap_or_else(|e| panic!("a re-encoded {} does not decode: {e}", T::NAME));
            assert_eq!(back, value, "{} changed in a round trip", T::NAME);
            assert_eq!(
                lfd_msg::encode(&back).expect("encodes"),
                encoded,
                "{} bytes changed in a round trip",
                T::NAME
            );
        }
    }
}
