//! The envelope: round trips, the pinned bytes, every corruption class and its error, atomic
//! writes.

mod common;

use std::collections::BTreeMap;

use common::{sample, tiny, tmp};
use lfd_data::{
    DataError, Dataset, FileKind, crc32, decode_file, encode_file, load_file, read_file, save_file,
    write_atomic,
};
use serde::{Deserialize, Serialize};
use serde_cbor::Value;

/// A stand-in for a model: any serde value goes through the codec.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Model {
    weights: Vec<f64>,
    means: Vec<Vec<f64>>,
    name: String,
}

fn model() -> Model {
    Model {
        weights: vec![0.25, 0.75],
        means: vec![vec![1.0, -2.0], vec![f64::MAX, 1e-300]],
        name: "m".into(),
    }
}

/// The envelope as a CBOR map, to tamper with one field.
fn envelope(bytes: &[u8]) -> BTreeMap<Value, Value> {
    match serde_cbor::from_slice(bytes).unwrap() {
        Value::Map(m) => m,
        other => panic!("not a map: {other:?}"),
    }
}

fn key(k: &str) -> Value {
    Value::Text(k.into())
}

fn reencode(m: BTreeMap<Value, Value>) -> Vec<u8> {
    serde_cbor::to_vec(&Value::Map(m)).unwrap()
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

#[test]
fn crc32_is_the_ieee_one() {
    // The standard check value of CRC-32/ISO-HDLC (zlib, PNG).
    assert_eq!(crc32(b"123456789"), 0xcbf4_3926);
}

#[test]
fn any_serde_value_round_trips_for_each_kind() {
    for kind in FileKind::ALL {
        let bytes = encode_file(kind, &model());
        assert_eq!(decode_file::<Model>(kind, &bytes, "m").unwrap(), model());
    }
    let d = sample(3);
    let bytes = encode_file(FileKind::Dataset, &d);
    assert_eq!(
        decode_file::<Dataset>(FileKind::Dataset, &bytes, "d").unwrap(),
        d
    );
}

#[test]
fn envelope_fields_in_the_file() {
    let bytes = encode_file(FileKind::BgmmModel, &model());
    let m = envelope(&bytes);
    assert_eq!(m.len(), 4);
    assert_eq!(m[&key("format")], key("lfd-model-bgmm"));
    assert_eq!(m[&key("version")], Value::Integer(1));
    let Value::Bytes(payload) = &m[&key("payload")] else {
        panic!("payload is not a byte string")
    };
    assert_eq!(m[&key("crc32")], Value::Integer(crc32(payload).into()));
    assert_eq!(serde_cbor::from_slice::<Model>(payload).unwrap(), model());
}

/// The bytes of the tiny dataset's file, pinned: a change here is a format migration (bump
/// the version and keep reading the old one), not a refactoring.
///
/// `a4` map of 4: `"format"` `"lfd-dataset"`, `"version"` 1, `"crc32"` `0x5bf5883e`,
/// `"payload"` 127 bytes: `a6` map of 6 (`name`, `sample_period_secs` as the half float
/// `f9 3800` = 0.5, `pixel_source` `"Tracker"`, `state_names`, `command_names`, `demos`: one
/// map of `t_secs`, `x`, `u`, numbers as the shortest exact floats).
const TINY_GOLDEN: &str = concat!(
    "a466666f726d61746b6c66642d646174617365746776657273696f6e016563726333321a5bf5883e677061796c6f6164587f",
    "a6646e616d6561747273616d706c655f706572696f645f73656373f938006c706978656c5f736f75",
    "72636567547261636b65726b73746174655f6e616d65738161616d636f6d6d616e645f6e616d6573",
    "8161626564656d6f7381a366745f7365637382f90000f9380061788281f93c0081f93e0061758281",
    "f9c00081f93400",
);

#[test]
fn golden_bytes_of_a_tiny_dataset() {
    let bytes = tiny().to_bytes().unwrap();
    assert_eq!(hex(&bytes), TINY_GOLDEN, "the dataset encoding changed");
    // And the pinned bytes decode to the dataset.
    let golden: Vec<u8> = (0..TINY_GOLDEN.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&TINY_GOLDEN[i..i + 2], 16).unwrap())
        .collect();
    assert_eq!(Dataset::from_bytes(&golden, "golden").unwrap(), tiny());
}

#[test]
fn missing_file_names_it() {
    let dir = tmp("missing");
    let path = dir.join("nope.lfd");
    let e = read_file(&path).unwrap_err();
    assert!(matches!(e, DataError::Missing { .. }), "{e:?}");
    let s = e.to_string();
    assert!(s.contains("nope.lfd") && s.contains("no such file"), "{s}");
    let e = Dataset::load(&path).unwrap_err();
    assert!(matches!(e, DataError::Missing { .. }), "{e:?}");
}

#[test]
fn truncated_bytes_are_truncated_at_every_cut() {
    let bytes = encode_file(FileKind::Dataset, &sample(2));
    for cut in 0..bytes.len() {
        let e = decode_file::<Dataset>(FileKind::Dataset, &bytes[..cut], "cut.lfd").unwrap_err();
        assert!(
            matches!(e, DataError::Truncated { .. }),
            "cut at {cut}: {e:?}"
        );
        let s = e.to_string();
        assert!(s.starts_with("cut.lfd: truncated"), "{s}");
    }
}

#[test]
fn corrupt_bytes_are_corrupt() {
    let cases: Vec<Vec<u8>> = vec![
        b"hello, world".to_vec(),
        // A CBOR integer, not a map.
        vec![0x18, 0x2a],
        // A valid file followed by a stray byte.
        {
            let mut b = encode_file(FileKind::Dataset, &tiny());
            b.push(0);
            b
        },
        // A map with an unknown field.
        {
            let mut m = envelope(&encode_file(FileKind::Dataset, &tiny()));
            m.insert(key("extra"), Value::Null);
            reencode(m)
        },
        // A map without its payload.
        {
            let mut m = envelope(&encode_file(FileKind::Dataset, &tiny()));
            m.remove(&key("payload"));
            reencode(m)
        },
    ];
    for (i, b) in cases.iter().enumerate() {
        let e = decode_file::<Dataset>(FileKind::Dataset, b, "bad.lfd").unwrap_err();
        assert!(matches!(e, DataError::Corrupt { .. }), "case {i}: {e:?}");
        assert!(e.to_string().starts_with("bad.lfd: corrupt"), "{e}");
    }
}

#[test]
fn a_flipped_payload_bit_is_a_checksum_mismatch() {
    let bytes = encode_file(FileKind::Dataset, &sample(2));
    // The payload is the tail of the file (the last field); flip a bit near its end.
    let mut bad = bytes.clone();
    let i = bad.len() - 3;
    bad[i] ^= 0x10;
    let e = decode_file::<Dataset>(FileKind::Dataset, &bad, "flip.lfd").unwrap_err();
    let DataError::ChecksumMismatch {
        stored, computed, ..
    } = e
    else {
        panic!("{e:?}")
    };
    assert_ne!(stored, computed);
    let s = e.to_string();
    assert!(
        s.starts_with("flip.lfd: checksum mismatch") && s.contains("damaged"),
        "{s}"
    );
    // A tampered stored checksum too.
    let mut m = envelope(&bytes);
    m.insert(key("crc32"), Value::Integer(12345));
    let e = decode_file::<Dataset>(FileKind::Dataset, &reencode(m), "x").unwrap_err();
    assert!(
        matches!(e, DataError::ChecksumMismatch { stored: 12345, .. }),
        "{e:?}"
    );
}

#[test]
fn a_dataset_given_for_a_model_is_the_wrong_format() {
    let bytes = tiny().to_bytes().unwrap();
    let e = decode_file::<Model>(FileKind::BgmmModel, &bytes, "demos.lfd").unwrap_err();
    assert!(
        matches!(
            &e,
            DataError::WrongFormat { expected: FileKind::BgmmModel, found, .. }
                if found == "lfd-dataset"
        ),
        "{e:?}"
    );
    let s = e.to_string();
    assert!(
        s.contains("demos.lfd: wrong kind of file")
            && s.contains("expected a Bayesian GMM model")
            && s.contains("(a demonstration dataset)"),
        "{s}"
    );
    // And the other way round, through the file functions.
    let dir = tmp("wrong");
    let path = dir.join("model.lfd");
    save_file(&path, FileKind::BgmmModel, &model()).unwrap();
    let e = Dataset::load(&path).unwrap_err();
    assert!(matches!(e, DataError::WrongFormat { .. }), "{e:?}");
    assert!(e.to_string().contains("model.lfd"), "{e}");
    // An unknown format name.
    let mut m = envelope(&bytes);
    m.insert(key("format"), key("something-else"));
    let e = decode_file::<Dataset>(FileKind::Dataset, &reencode(m), "x").unwrap_err();
    assert!(
        matches!(&e, DataError::WrongFormat { found, .. } if found == "something-else"),
        "{e:?}"
    );
}

#[test]
fn unsupported_versions_say_which_are_supported() {
    let bytes = encode_file(FileKind::BgmmModel, &model());
    for (v, hint) in [(2, "newer lfd"), (0, "too old")] {
        let mut m = envelope(&bytes);
        m.insert(key("version"), Value::Integer(v));
        let e = decode_file::<Model>(FileKind::BgmmModel, &reencode(m), "m.lfd").unwrap_err();
        assert!(
            matches!(e, DataError::UnsupportedVersion { found, .. } if i128::from(found) == v),
            "{e:?}"
        );
        let s = e.to_string();
        assert!(
            s.contains("m.lfd: \"lfd-model-bgmm\" version")
                && s.contains("not supported")
                && s.contains("reads version(s) [1]")
                && s.contains(hint),
            "{s}"
        );
    }
}

#[test]
fn a_payload_of_another_type_is_invalid() {
    // The right envelope around a payload that is not a dataset.
    let bytes = encode_file(FileKind::Dataset, &model());
    let e = decode_file::<Dataset>(FileKind::Dataset, &bytes, "odd.lfd").unwrap_err();
    assert!(
        matches!(
            e,
            DataError::InvalidPayload {
                kind: FileKind::Dataset,
                ..
            }
        ),
        "{e:?}"
    );
    assert!(
        e.to_string()
            .contains("odd.lfd: the checksum matches but the payload is not a valid"),
        "{e}"
    );
}

#[test]
fn old_model_files_are_recognised() {
    // What `lfd bgmm fit` wrote before the envelope, as JSON and as CBOR.
    #[derive(Serialize)]
    struct Old<'a> {
        format: &'a str,
        format_version: u32,
        model: Model,
    }
    let old = Old {
        format: "lfd-policy-bgmm",
        format_version: 1,
        model: model(),
    };
    for (bytes, enc) in [
        (serde_json::to_vec_pretty(&old).unwrap(), "JSON"),
        (serde_cbor::to_vec(&old).unwrap(), "CBOR"),
    ] {
        let e = decode_file::<Model>(FileKind::BgmmModel, &bytes, "m.json").unwrap_err();
        assert!(matches!(e, DataError::LegacyFormat { .. }), "{e:?}");
        let s = e.to_string();
        assert!(
            s.contains("m.json: this looks like an lfd model file of the old format")
                && s.contains(enc)
                && s.contains("lfd bgmm fit"),
            "{s}"
        );
    }
}

#[test]
fn save_then_load_through_files() {
    let dir = tmp("files");
    let path = dir.join("m.lfd");
    save_file(&path, FileKind::BgmmModel, &model()).unwrap();
    assert_eq!(
        load_file::<Model>(&path, FileKind::BgmmModel).unwrap(),
        model()
    );
    assert_eq!(
        read_file(&path).unwrap(),
        encode_file(FileKind::BgmmModel, &model())
    );
    // Overwriting replaces the content and leaves no temporary file behind.
    let mut other = model();
    other.name = "second".into();
    save_file(&path, FileKind::BgmmModel, &other).unwrap();
    assert_eq!(
        load_file::<Model>(&path, FileKind::BgmmModel).unwrap(),
        other
    );
    let names: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names, vec![std::ffi::OsString::from("m.lfd")]);
}

#[test]
fn an_invalid_dataset_is_not_written_and_the_old_file_stays() {
    let dir = tmp("invalid-save");
    let path = dir.join("d.lfd");
    let good = sample(2);
    good.save(&path).unwrap();
    let before = std::fs::read(&path).unwrap();
    let mut bad = good.clone();
    bad.demos[1].x[3][1] = f64::NAN;
    let e = bad.save(&path).unwrap_err();
    assert!(matches!(e, DataError::InvalidDataset { .. }), "{e:?}");
    assert!(e.to_string().contains("demo 1, sample 3"), "{e}");
    assert_eq!(std::fs::read(&path).unwrap(), before);
    assert_eq!(Dataset::load(&path).unwrap(), good);
}

#[test]
fn a_failed_rename_leaves_the_target_and_no_temporary_file() {
    // The target is a non-empty directory: the temporary file is written and flushed, then the
    // rename fails (for root too).
    let dir = tmp("rename-fails");
    let target = dir.join("d.lfd");
    std::fs::create_dir(&target).unwrap();
    std::fs::write(target.join("keep"), b"old").unwrap();
    let e = write_atomic(&target, b"new bytes").unwrap_err();
    assert!(
        matches!(&e, DataError::Io { action, .. } if action.contains("renaming")),
        "{e:?}"
    );
    assert!(e.to_string().contains("d.lfd"), "{e}");
    assert_eq!(std::fs::read(target.join("keep")).unwrap(), b"old");
    let mut names: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    names.sort();
    assert_eq!(names, vec![std::ffi::OsString::from("d.lfd")]);
}

#[cfg(unix)]
#[test]
fn a_write_into_a_read_only_directory_fails_and_the_old_file_stays() {
    use std::os::unix::fs::PermissionsExt;
    let dir = tmp("read-only");
    let path = dir.join("d.lfd");
    let good = sample(1);
    good.save(&path).unwrap();
    let before = std::fs::read(&path).unwrap();
    std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o555)).unwrap();
    // Root ignores directory permissions: then there is no failure to observe here (the
    // rename test above covers the failure path).
    let enforced = std::fs::File::create(dir.join("probe")).is_err();
    if enforced {
        let e = sample(3).save(&path).unwrap_err();
        assert!(
            matches!(&e, DataError::Io { action, .. } if action.contains("creating")),
            "{e:?}"
        );
        assert_eq!(std::fs::read(&path).unwrap(), before);
    } else {
        eprintln!("running as root: directory permissions are not enforced");
    }
    std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o755)).unwrap();
    assert_eq!(Dataset::load(&path).unwrap(), good);
}

#[test]
fn a_path_without_a_file_name_is_refused() {
    let e = write_atomic(std::path::Path::new("/"), b"x").unwrap_err();
    assert!(matches!(e, DataError::Io { .. }), "{e:?}");
}

#[test]
fn task_and_calibration_kinds_have_their_own_formats() {
    assert_eq!(FileKind::TaskModel.format(), "lfd-model-task");
    assert_eq!(FileKind::CalibrationModel.format(), "lfd-model-calibration");
    for kind in FileKind::ALL {
        assert_eq!(FileKind::from_format(kind.format()), Some(kind));
    }
    // A calibration is not a task model: the error names both and the file.
    let bytes = encode_file(FileKind::CalibrationModel, &model());
    let e = decode_file::<Model>(FileKind::TaskModel, &bytes, "cal.lfd").unwrap_err();
    assert!(matches!(e, DataError::WrongFormat { .. }), "{e:?}");
    assert!(e.to_string().contains("cal.lfd"), "{e}");
}
