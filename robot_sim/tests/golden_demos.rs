//! Golden test of the demonstrators: the datasets (and their summaries) for a fixed seed must
//! stay bit-identical across refactorings. The JSON of each (floats printed in their shortest
//! round-trip form, so equal JSON means bit-equal values) is hashed with 64-bit FNV-1a; the
//! expected hashes were measured on the code before the step-wise experts were introduced;
//! the peg and obstacle ones were re-measured when [`demos::ViaPath`] stopped resting at its
//! interior via-points (an intended change of those demonstrations), the wiping one when its
//! approach began to join the circle moving along it instead of landing at rest (and
//! `wiping_7_2`, the first with a recovery from the board, when those were introduced), the peg one
//! again when its path began to follow the rim's horizontal shift (the receptacle settles by
//! a little at the start, so the commands changed in their last digits).
//! Set `ROBOT_SIM_GOLDEN_DIR` to a folder to also write the JSON files there.

use robot_sim::demos::{self, Dataset, DemoSummary};

fn fnv1a64(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(*b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

fn json(dataset: &Dataset, summaries: &[DemoSummary]) -> String {
    format!(
        "{{\"dataset\":{},\"summaries\":{}}}",
        dataset.to_json(),
        serde_json::to_string(summaries).unwrap()
    )
}

fn check(name: &str, text: &str, expected: u64) {
    if let Ok(dir) = std::env::var("ROBOT_SIM_GOLDEN_DIR") {
        std::fs::write(format!("{dir}/{name}.json"), text).unwrap();
    }
    let hash = fnv1a64(text.as_bytes());
    println!("{name}: {hash:#018x} ({} bytes)", text.len());
    assert_eq!(hash, expected, "{name}: the dataset changed");
}

#[test]
fn fnv1a64_matches_the_reference_values() {
    assert_eq!(fnv1a64(b""), 0xcbf2_9ce4_8422_2325);
    assert_eq!(fnv1a64(b"a"), 0xaf63_dc4c_8601_ec8c);
}

#[test]
fn peg_demonstrations_are_unchanged() {
    let (d, s) = demos::peg::demonstrations_n(7, 3).unwrap();
    check("peg_7_3", &json(&d, &s), 0xddd3_e674_67b1_e462);
}

#[test]
fn jacobian_motion_is_unchanged() {
    let d = demos::peg::jacobian_motion(7).unwrap();
    check("jacobian_7", &json(&d, &[]), 0xec03_4af8_8206_cb5f);
}

#[test]
fn obstacle_demonstrations_are_unchanged() {
    let (d, s) = demos::obstacle::demonstrations_n(7, 2, 1).unwrap();
    check("obstacle_7_2_1", &json(&d, &s), 0x2fd8_3420_49e1_7b25);
}

#[test]
fn wiping_demonstrations_are_unchanged() {
    let (d, s) = demos::wiping::demonstrations_n(7, 1).unwrap();
    check("wiping_7_1", &json(&d, &s), 0xf195_db23_061c_8247);
}

#[test]
fn wiping_demonstrations_from_the_board_are_unchanged() {
    // The second recovery starts just above the board, off the circle (measured when the
    // recoveries from the board were introduced).
    let (d, s) = demos::wiping::demonstrations_n(7, 2).unwrap();
    assert!(
        d.demos[2].x[0][2] - robot_sim::scenes::BOARD_SURFACE_Z_METRES < 0.01,
        "the second recovery starts on the board"
    );
    check("wiping_7_2", &json(&d, &s), 0x8e0f_16ec_fb1f_429c);
}
