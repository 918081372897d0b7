//! # lfd_data: demonstration datasets and the one file codec
//!
//! The data types every part of the project exchanges through files, without MuJoCo, OpenCV
//! or middleware: reading demonstrations or a fitted model links only serde (and `nalgebra`,
//! for [`matrix`]).
//!
//! - [`Dataset`], [`Demo`], [`PixelSource`]: demonstrations of one task, states `x` and
//!   commands `u` sampled together (the simulator's demonstrators in `robot_sim::demos` build
//!   them; `robot_sim` re-exports these types);
//! - [`codec`]: the one way files are written and read. [`encode_file`] wraps any serde value
//!   in a self-describing envelope, [`decode_file`] checks it and names what is wrong,
//!   [`write_atomic`] replaces a file without ever leaving a half-written one, [`read_file`]
//!   reads one. Which format a file holds is recorded inside it ([`FileKind`]), never guessed
//!   from its extension.
//! - [`matrix`]: the plain data matrices of `lfd bgmm fit` and `predict` (CSV or `.npy`,
//!   read by extension; not lfd files, so no envelope) and the CSV `predict` writes.
//!
//! ## File layout
//!
//! Every lfd file, whatever its extension, is one CBOR map:
//!
//! ```text
//! { "format": "lfd-dataset" | "lfd-model-bgmm"     // FileKind::format
//!           | "lfd-model-task" | "lfd-model-calibration",
//!   "version": 1,                                  // FileKind::version
//!   "crc32": <u32>,                                // CRC-32 (IEEE) of the payload bytes
//!   "payload": <bytes> }                           // the value, serialised as CBOR
//! ```
//!
//! A dataset's payload is the CBOR of [`Dataset`] (a map of `name`, `sample_period_secs`,
//! `pixel_source`, `state_names`, `command_names` and `demos`, each demo a map of `t_secs`,
//! `x`, `u`); a model's is the CBOR of `policy::BayesianGmm`, a task model's of
//! `lfd_tasks::TaskModel`, a calibration's of `lfd_tasks::CalibrationModel`. Changing any
//! encoding is a format migration: bump the version (the golden-bytes test in `tests/codec.rs` pins it).
//!
//! ## Which files are written this way
//!
//! Every model and dataset: `lfd bgmm fit`'s model, the learner's `{task}.dataset`,
//! `{task}.model`, `calibration.dataset` and `calibration.model` (the `lfd run --policy` cache),
//! through [`save_file`] / [`Dataset::save`] / `lfd_tasks` `save`, so with the envelope's
//! checksum and [`write_atomic`]; readers go through [`decode_file`], so a truncated, damaged,
//! wrong-kind or wrong-version file is an error naming it and nothing is used. `lfd eval`'s
//! reports and JSON results and `lfd bgmm predict --out` are written with [`write_atomic`] too
//! (no envelope: they are text for people and tools). Not through here: the PNG figures
//! (written in place by `plotters`; a failed run may leave a partial one, run it again), the
//! services' logs, and MCAP recordings (written in place chunk by chunk, each chunk with a
//! CRC-32 and `fsync`ed: `deploy/CONTRACT.md` section 15).
//!
//! ## Example
//!
//! ```
//! use lfd_data::{DataError, Dataset, Demo, FileKind, decode_file};
//!
//! let mut d = Dataset::new("reach", None, &["x_metres"], &["vx_metres_per_sec"]);
//! let mut demo = Demo::default();
//! demo.push(0.0, vec![0.0], vec![0.5]);
//! demo.push(0.02, vec![0.01], vec![0.5]);
//! d.demos.push(demo);
//!
//! let dir = std::env::temp_dir().join(format!("lfd-data-doctest-{}", std::process::id()));
//! std::fs::create_dir_all(&dir)?;
//! let path = dir.join("reach.lfd");
//! d.save(&path)?;
//! assert_eq!(Dataset::load(&path)?, d);
//!
//! // A dataset is not a model: the error says so and names the file.
//! let bytes = lfd_data::read_file(&path)?;
//! let e = decode_file::<serde_cbor::Value>(FileKind::BgmmModel, &bytes, "reach.lfd")
//!     .unwrap_err();
//! assert!(matches!(e, DataError::WrongFormat { .. }));
//! assert!(e.to_string().contains("reach.lfd: wrong kind of file"));
//! # std::fs::remove_dir_all(&dir)?;
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod codec;
pub mod dataset;
pub mod error;
pub mod matrix;

pub use codec::{
    FileKind, crc32, decode_file, encode_file, load_file, read_file, save_file, write_atomic,
};
pub use dataset::{DEFAULT_SAMPLE_PERIOD_SECS, Dataset, Demo, PixelSource};
pub use error::DataError;
pub use matrix::MatrixError;
