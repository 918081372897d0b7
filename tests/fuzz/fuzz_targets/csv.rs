//! `lfd_data::matrix::parse_csv`, the CSV data files of `lfd bgmm fit --data` and `predict --query`
//! (`read_matrix` refuses what is not UTF-8 before parsing).
#![no_main]

use lfd_data::matrix::{parse_csv, to_csv};
use lfd_fuzz::{NAME, assert_names};

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    match parse_csv(text, NAME) {
        Err(e) => assert_names(&e.to_string(), NAME),
        Ok(m) => {
            assert!(m.nrows() > 0 && m.ncols() > 0);
            assert!(m.iter().all(|v| v.is_finite()));
            let header: Vec<String> = (0..m.ncols()).map(|j| format!("c{j}")).collect();
            let back = parse_csv(&to_csv(&header, &m), NAME).expect("to_csv output parses");
            assert_eq!(back, m);
        }
    }
});
