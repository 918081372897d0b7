//! `lfd demo` end to end: it starts `lfd-sim` (built next to `lfd` by `cargo test --workspace`),
//! tracks every frame, and prints each detection next to its ground truth.

use std::path::PathBuf;
use std::process::Command;

fn sim_bin() -> PathBuf {
    let sim = PathBuf::from(env!("CARGO_BIN_EXE_lfd")).with_file_name("lfd-sim");
    assert!(
        sim.exists(),
        "{} is missing: run the tests with `cargo test --release --workspace`",
        sim.display()
    );
    sim
}

#[test]
fn demo_tracks_every_frame_and_prints_errors_against_ground_truth() {
    let out = Command::new(env!("CARGO_BIN_EXE_lfd"))
        .args([
            "demo",
            "--frames",
            "3",
            "--rate-hz",
            "20",
            "--key-prefix",
            "demotest",
        ])
        .arg("--sim-bin")
        .arg(sim_bin())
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
    let summary = stdout.lines().last().unwrap();
    assert!(summary.contains("tracked 6 of 6 frames"), "{summary}");
    let max: f64 = summary
        .split("max ")
        .nth(1)
        .and_then(|s| s.split(' ').next())
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("no max error in: {summary}"));
    assert!(max < 2.0, "{summary}");
}

#[test]
fn demo_with_a_missing_simulator_says_how_to_build_it() {
    let out = Command::new(env!("CARGO_BIN_EXE_lfd"))
        .args(["demo", "--frames", "1", "--sim-bin", "/nonexistent/lfd-sim"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("/nonexistent/lfd-sim"), "{stderr}");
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
