//! `lfd demo` (an alias of `lfd run smoke`) end to end: it starts `lfd-sim` and `lfd-vision`
//! (built next to `lfd`), and prints each detection next to its ground truth; and `lfd doctor`.

use std::path::PathBuf;
use std::process::Command;

fn bin_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_lfd"))
        .parent()
        .expect("target/release")
        .to_path_buf()
}

#[test]
fn demo_tracks_every_frame_and_prints_errors_against_ground_truth() {
    assert!(
        bin_dir().join("lfd-vision").exists(),
        "build the services first: cargo build --release --workspace --bins"
    );
    let out = Command::new(env!("CARGO_BIN_EXE_lfd"))
        .args(["demo", "--frames", "3", "--key-prefix", "demotest"])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "stdout:\n{stdout}\nstderr:\n{stderr}");
    for cam in ["cam1", "cam2"] {
        for seq in 0..3 {
            let line = stdout
                .lines()
                .find(|l| l.starts_with(&format!("{cam} #{seq:03}")))
                .unwrap_or_else(|| panic!("no line for {cam} #{seq}:\n{stdout}"));
            assert!(!line.contains("not seen"), "{line}");
            assert_eq!(line.matches("truth").count(), 2, "{line}");
        }
    }
    let summary = stdout
        .lines()
        .find(|l| l.contains("centroid error"))
        .unwrap_or_else(|| panic!("no summary:\n{stdout}"));
    assert!(summary.contains("6 of 6 detections"), "{summary}");
    let max: f64 = summary
        .split("max ")
        .nth(1)
        .and_then(|s| s.split(' ').next())
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("no max error in: {summary}"));
    assert!(max < 2.0, "{summary}");
}

#[test]
fn run_with_missing_binaries_says_how_to_build_them() {
    let out = Command::new(env!("CARGO_BIN_EXE_lfd"))
        .args(["run", "obstacle", "--bin-dir", "/nonexistent"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("/nonexistent/lfd-"), "{stderr}");
    assert!(
        stderr.contains("cargo build --release --workspace --bins"),
        "{stderr}"
    );
}

#[test]
fn doctor_reports_every_check() {
    let out = Command::new(env!("CARGO_BIN_EXE_lfd"))
        .arg("doctor")
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    for name in [
        "MuJoCo library",
        "EGL offscreen",
        "OpenCV",
        "zenoh loopback",
    ] {
        let line = stdout
            .lines()
            .find(|l| l.contains(name))
            .unwrap_or_else(|| panic!("{stdout}"));
        assert!(line.starts_with("ok "), "{line}");
    }
    assert!(out.status.success(), "{stdout}");
}
