//! `lfd_tasks::CalibrationModel::from_bytes` (what `lfd-policy --calibration` and a
//! `learner/model/calibration` update load), then the pixel prediction and Jacobian the
//! peg-in-hole policy asks of it.
#![no_main]

use lfd_data::FileKind;
use lfd_fuzz::{NAME, assert_names, file_input};
use lfd_tasks::CalibrationModel;

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let bytes = file_input(FileKind::CalibrationModel, data);
    match CalibrationModel::from_bytes(&bytes, NAME) {
        Err(e) => assert_names(&e.to_string(), NAME),
        Ok(m) => {
            let encoded = m.to_bytes().expect("a decoded calibration encodes");
            let back = CalibrationModel::from_bytes(&encoded, NAME)
                .expect("a re-encoded calibration decodes");
            assert_eq!(back.to_bytes().expect("encodes"), encoded);
            let _ = m.predict_pixels(&[0.5, 0.0, 0.3]);
            let _ = m.jacobian(&[0.5, 0.0, 0.3]);
        }
    }
});
