//! Datasets: rows, durations, JSON, save/load, and validation errors that name the place.

mod common;

use common::{sample, tiny, tmp};
use lfd_data::{DEFAULT_SAMPLE_PERIOD_SECS, DataError, Dataset, Demo, PixelSource};

fn invalid(d: &Dataset) -> String {
    let e = d.validate("d.lfd").unwrap_err();
    assert!(matches!(e, DataError::InvalidDataset { .. }), "{e:?}");
    // Saving refuses the same dataset with the same message, naming the path.
    let dir = tmp("invalid");
    let path = dir.join("d.lfd");
    let saved = d.save(&path).unwrap_err().to_string();
    assert!(!path.exists(), "an invalid dataset was written");
    assert_eq!(
        saved,
        e.to_string().replace("d.lfd", &path.display().to_string())
    );
    e.to_string()
}

#[test]
fn rows_durations_and_json() {
    let d = tiny();
    assert_eq!(d.to_rows(), vec![vec![1.0, -2.0], vec![1.5, 0.25]]);
    // Two samples at the dataset's 0.5 s period.
    assert_eq!(d.total_duration_secs(), 1.0);
    assert_eq!(d.demos[0].len(), 2);
    assert!((d.demos[0].duration_secs() - 2.0 * DEFAULT_SAMPLE_PERIOD_SECS).abs() < 1e-15);
    assert_eq!(Dataset::from_json(&d.to_json()).unwrap(), d);
    assert!(matches!(
        Dataset::from_json("{"),
        Err(DataError::Corrupt { .. })
    ));
    let fresh = Dataset::new("n", None, &["a", "b"], &[]);
    assert_eq!(fresh.sample_period_secs, DEFAULT_SAMPLE_PERIOD_SECS);
    assert_eq!(fresh.state_names, vec!["a", "b"]);
    assert!(fresh.command_names.is_empty() && fresh.demos.is_empty());
    assert!(Demo::default().is_empty());
}

#[test]
fn save_load_round_trip_keeps_every_bit() {
    let dir = tmp("round-trip");
    let mut d = sample(4);
    d.pixel_source = Some(PixelSource::ProjectedGroundTruth);
    d.demos[0].x[0][0] = f64::MIN_POSITIVE;
    d.demos[0].u[1][1] = -0.1 - 0.2;
    d.demos.push(Demo::default()); // an empty demo is allowed
    let path = dir.join("demos.lfd");
    d.save(&path).unwrap();
    let back = Dataset::load(&path).unwrap();
    assert_eq!(back, d);
    assert_eq!(back.demos[0].u[1][1].to_bits(), (-0.1f64 - 0.2).to_bits());
    assert_eq!(Dataset::from_bytes(&d.to_bytes().unwrap(), "b").unwrap(), d);
    for source in [PixelSource::Tracker, PixelSource::ProjectedGroundTruth] {
        let mut t = tiny();
        t.pixel_source = Some(source);
        assert_eq!(Dataset::from_bytes(&t.to_bytes().unwrap(), "b").unwrap(), t);
    }
}

#[test]
fn sample_period_must_be_positive_and_finite() {
    for p in [0.0, -0.02, f64::NAN, f64::INFINITY] {
        let mut d = tiny();
        d.sample_period_secs = p;
        let e = invalid(&d);
        assert!(e.contains("sample period") && e.contains("positive"), "{e}");
    }
}

#[test]
fn lengths_must_agree_within_a_demo() {
    let mut d = sample(3);
    d.demos[2].u.pop();
    let e = invalid(&d);
    assert!(e.contains("d.lfd: invalid dataset: demo 2: "), "{e}");
    assert!(e.contains("11 times, 11 states and 10 commands"), "{e}");
}

#[test]
fn rows_must_have_the_declared_widths() {
    let mut d = sample(2);
    d.demos[1].x[4].push(0.0);
    let e = invalid(&d);
    assert!(
        e.contains("demo 1, sample 4: the state has 4 components"),
        "{e}"
    );
    assert!(e.contains("declares 3"), "{e}");
    let mut d = sample(2);
    d.demos[0].u[2].clear();
    let e = invalid(&d);
    assert!(
        e.contains("demo 0, sample 2: the command has 0 components"),
        "{e}"
    );
}

#[test]
fn every_value_must_be_finite() {
    let mut d = sample(3);
    d.demos[2].u[6][1] = f64::INFINITY;
    let e = invalid(&d);
    assert!(
        e.contains("demo 2, sample 6: command component 1 (dq1_rad_per_sec) is inf"),
        "{e}"
    );
    let mut d = sample(3);
    d.demos[1].x[0][2] = f64::NAN;
    let e = invalid(&d);
    assert!(
        e.contains("demo 1, sample 0: state component 2 (q2_rad) is NaN"),
        "{e}"
    );
    let mut d = sample(3);
    d.demos[0].t_secs[3] = f64::NAN;
    let e = invalid(&d);
    assert!(e.contains("demo 0, sample 3: the time is NaN"), "{e}");
}

#[test]
fn loading_validates_too() {
    // A file whose envelope and payload are intact but whose dataset is not valid (written by
    // another program, say): load refuses it and names the demo and sample.
    let mut d = sample(2);
    d.demos[1].x[2][0] = f64::NAN;
    let bytes = lfd_data::encode_file(lfd_data::FileKind::Dataset, &d);
    let dir = tmp("load-validates");
    let path = dir.join("nan.lfd");
    lfd_data::write_atomic(&path, &bytes).unwrap();
    let e = Dataset::load(&path).unwrap_err().to_string();
    assert!(
        e.contains("nan.lfd: invalid dataset: demo 1, sample 2"),
        "{e}"
    );
}
