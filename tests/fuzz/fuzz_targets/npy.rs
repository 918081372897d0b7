//! `lfd_data::matrix::parse_npy`, the `.npy` data files of `lfd bgmm fit --data` and
//! `predict --query`.
#![no_main]

use lfd_data::matrix::{parse_npy, write_npy};
use lfd_fuzz::{NAME, assert_names};

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    match parse_npy(data, NAME) {
        Err(e) => assert_names(&e.to_string(), NAME),
        Ok(m) => {
            assert!(m.iter().all(|v| v.is_finite()));
            for fortran in [false, true] {
                let back = parse_npy(&write_npy(&m, fortran), NAME).expect("write_npy parses");
                assert_eq!(back, m);
            }
        }
    }
});
