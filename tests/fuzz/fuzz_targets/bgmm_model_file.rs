//! A `lfd bgmm fit` model file as `lfd bgmm predict --model` reads it: `lfd_data::decode_file`
//! of a `policy::BayesianGmm`, `BayesianGmm::validate`, then one conditional `p(y | x0)`.
#![no_main]

use lfd_data::{FileKind, decode_file, encode_file};
use lfd_fuzz::{NAME, assert_names, file_input};
use policy::BayesianGmm;

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let bytes = file_input(FileKind::BgmmModel, data);
    match decode_file::<BayesianGmm>(FileKind::BgmmModel, &bytes, NAME) {
        Err(e) => assert_names(&e.to_string(), NAME),
        Ok(m) => {
            let encoded = encode_file(FileKind::BgmmModel, &m);
            let back: BayesianGmm =
                decode_file(FileKind::BgmmModel, &encoded, NAME).expect("re-decodes");
            assert_eq!(encode_file(FileKind::BgmmModel, &back), encoded);
            match m.validate() {
                Err(e) => assert!(!e.to_string().is_empty()),
                Ok(()) if m.dim() >= 2 => {
                    if let Ok(cond) = m.conditioner(&[0]) {
                        if let Ok(mut c) = cond.condition(&[0.0]) {
                            let _ = c.update(&[1.0]);
                            let _ = c.covariance();
                        }
                    }
                }
                Ok(()) => {}
            }
        }
    }
});
