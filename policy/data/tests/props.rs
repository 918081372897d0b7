//! Decoding never panics: on random bytes, and on random mutations of valid files.

mod common;

use common::{sample, tiny};
use lfd_data::{DataError, Dataset, FileKind, decode_file, encode_file};
use proptest::prelude::*;

fn decode_all(bytes: &[u8]) {
    // Every kind and a few target types: errors are fine, panics are not.
    let _ = Dataset::from_bytes(bytes, "p");
    let _ = decode_file::<serde_cbor::Value>(FileKind::BgmmModel, bytes, "p");
    let _ = decode_file::<Vec<f64>>(FileKind::Dataset, bytes, "p");
}

#[derive(Debug, Clone)]
enum Mutation {
    Flip(usize, u8),
    Truncate(usize),
    Insert(usize, u8),
    Remove(usize),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        (any::<usize>(), 1u8..).prop_map(|(i, m)| Mutation::Flip(i, m)),
        any::<usize>().prop_map(Mutation::Truncate),
        (any::<usize>(), any::<u8>()).prop_map(|(i, b)| Mutation::Insert(i, b)),
        any::<usize>().prop_map(Mutation::Remove),
    ]
}

fn apply(bytes: &mut Vec<u8>, m: &Mutation) {
    let n = bytes.len().max(1);
    match *m {
        Mutation::Flip(i, x) if !bytes.is_empty() => bytes[i % n] ^= x,
        Mutation::Truncate(i) => bytes.truncate(i % n),
        Mutation::Insert(i, b) => bytes.insert(i % (bytes.len() + 1), b),
        Mutation::Remove(i) if !bytes.is_empty() => {
            bytes.remove(i % n);
        }
        _ => {}
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    #[test]
    fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..512)) {
        decode_all(&bytes);
        // Random bytes are (overwhelmingly) an error, never a dataset.
        prop_assert!(Dataset::from_bytes(&bytes, "p").is_err());
    }

    #[test]
    fn mutated_files_never_panic(
        big in any::<bool>(),
        muts in proptest::collection::vec(mutation(), 1..6),
    ) {
        let d = if big { sample(3) } else { tiny() };
        let mut bytes = d.to_bytes().unwrap();
        for m in &muts {
            apply(&mut bytes, m);
        }
        decode_all(&bytes);
        // A mutated file is an error, or (when the mutations cancelled out) the original:
        // the checksum covers the payload, and any change to the envelope breaks it.
        match Dataset::from_bytes(&bytes, "p") {
            Ok(back) => prop_assert_eq!(back, d),
            Err(e) => {
                let from_io = matches!(e, DataError::Missing { .. } | DataError::Io { .. });
                prop_assert!(!from_io, "{:?}", e);
            }
        }
    }

    #[test]
    fn payload_bit_flips_are_caught_by_the_checksum(i in any::<usize>(), bit in 0u8..8) {
        let d = sample(2);
        let bytes = encode_file(FileKind::Dataset, &d);
        let payload = serde_cbor::to_vec(&d).unwrap();
        // The payload is the last field of the envelope.
        let start = bytes.len() - payload.len();
        let mut bad = bytes.clone();
        bad[start + i % payload.len()] ^= 1 << bit;
        let e = Dataset::from_bytes(&bad, "p").unwrap_err();
        prop_assert!(matches!(e, DataError::ChecksumMismatch { .. }), "{:?}", e);
    }
}
