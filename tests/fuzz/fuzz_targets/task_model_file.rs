//! `lfd_tasks::TaskModel::from_bytes` (what `lfd-policy --model` and a `learner/model/{task}`
//! update load), then what the policy server does with a model it accepted: build the task's
//! default controller and run one control step.
#![no_main]

use lfd_data::FileKind;
use lfd_fuzz::{NAME, assert_names, file_input};
use lfd_tasks::{CalibrationModel, Controller, Observation, Task, TaskModel};
use std::sync::OnceLock;

/// A valid peg-in-hole calibration (the committed seed, raw mode), for peg-in-hole models.
fn calibration() -> &'static CalibrationModel {
    static CAL: OnceLock<CalibrationModel> = OnceLock::new();
    CAL.get_or_init(|| {
        let seed = include_bytes!("../corpus/calibration_model_file/valid-peg-raw");
        CalibrationModel::from_bytes(&seed[1..], "seed").expect("the calibration seed is valid")
    })
}

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let bytes = file_input(FileKind::TaskModel, data);
    match TaskModel::from_bytes(&bytes, NAME) {
        Err(e) => assert_names(&e.to_string(), NAME),
        Ok(m) => {
            let encoded = m.to_bytes().expect("a decoded model encodes");
            let back = TaskModel::from_bytes(&encoded, NAME).expect("a re-encoded model decodes");
            assert_eq!(back.to_bytes().expect("encodes"), encoded);
            let cal = (m.task == Task::PegInHole).then(calibration);
            if let Ok(mut c) = Controller::new(&m, cal, &m.task.default_combination()) {
                let obs = Observation {
                    t_secs: 0.5,
                    q_rad: [0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8],
                    ee_pos_metres: [0.5, 0.0, 0.3],
                    ee_vel_metres_per_sec: [0.0; 3],
                    pixels: Some([12.0, -8.0, 5.0, 3.0]),
                };
                let _ = c.step(&obs);
            }
        }
    }
});
