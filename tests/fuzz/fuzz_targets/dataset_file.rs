//! `lfd_data::Dataset::from_bytes` (what `Dataset::load` runs on a file's bytes): the
//! envelope, the payload and `Dataset::validate`.
#![no_main]

use lfd_data::{Dataset, FileKind};
use lfd_fuzz::{NAME, assert_names, file_input};

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let bytes = file_input(FileKind::Dataset, data);
    match Dataset::from_bytes(&bytes, NAME) {
        Err(e) => assert_names(&e.to_string(), NAME),
        Ok(d) => {
            let encoded = d.to_bytes().expect("a decoded dataset encodes");
            let back = Dataset::from_bytes(&encoded, NAME).expect("a re-encoded dataset decodes");
            assert_eq!(back, d);
            let _ = d.total_duration_secs();
            let _ = d.to_rows();
        }
    }
});
