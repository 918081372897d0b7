//! The state builder's bookkeeping: fresh values, a bounded hold of the last valid value,
//! invalid afterwards, partial blobs treated as lost, stale frames ignored.

use vision::{BlobDetection, CameraStatus, Detections, StateBuilder};

fn blob(u: f64, v: f64, partial: bool) -> Option<BlobDetection> {
    Some(BlobDetection {
        u_px: u,
        v_px: v,
        area_px: 100.0,
        solidity: if partial { 0.6 } else { 0.97 },
        touches_border: false,
        touches_other: false,
        confidence: 0.9,
        partial,
    })
}

fn seen(red: (f64, f64), blue: (f64, f64)) -> Detections {
    Detections {
        red: blob(red.0, red.1, false),
        blue: blob(blue.0, blue.1, false),
    }
}

const MS: u64 = 1_000_000;

#[test]
fn fresh_state_is_the_two_displacements() {
    let mut s = StateBuilder::new(100 * MS);
    assert!(!s.state(0).is_valid(), "nothing seen yet");
    s.update(0, 10 * MS, &seen((110.0, 50.0), (100.0, 60.0)));
    assert!(!s.state(10 * MS).is_valid(), "camera 2 not seen yet");
    s.update(1, 12 * MS, &seen((30.0, 40.0), (35.0, 38.5)));
    let st = s.state(12 * MS);
    assert!(st.is_valid());
    assert_eq!(st.x, [10.0, -10.0, -5.0, 1.5]);
    assert_eq!(st.cameras[0].measured_ns, 10 * MS);
    assert_eq!(st.cameras[1].status, CameraStatus::Fresh);
}

#[test]
fn lost_or_partial_blobs_hold_then_invalidate() {
    let mut s = StateBuilder::new(100 * MS);
    s.update(0, 0, &seen((110.0, 50.0), (100.0, 60.0)));
    s.update(1, 0, &seen((30.0, 40.0), (35.0, 38.5)));
    // Camera 1 loses the red blob, camera 2 sees the blue top only partly.
    s.update(
        0,
        50 * MS,
        &Detections {
            red: None,
            blue: blob(100.0, 60.0, false),
        },
    );
    s.update(
        1,
        50 * MS,
        &Detections {
            red: blob(1.0, 2.0, false),
            blue: blob(3.0, 4.0, true),
        },
    );
    let st = s.state(50 * MS);
    assert!(st.is_valid());
    assert_eq!(
        st.x,
        [10.0, -10.0, -5.0, 1.5],
        "held values, not the partial ones"
    );
    assert_eq!(st.cameras[0].status, CameraStatus::Held { age_ns: 50 * MS });
    let late = s.state(101 * MS);
    assert!(!late.is_valid());
    assert!(late.x.iter().all(|x| x.is_nan()));
    assert_eq!(late.cameras[0].status, CameraStatus::Invalid);
    // A fresh pair makes it valid again.
    s.update(0, 120 * MS, &seen((1.0, 1.0), (0.0, 0.0)));
    s.update(1, 120 * MS, &seen((2.0, 2.0), (0.0, 0.0)));
    assert_eq!(s.state(120 * MS).x, [1.0, 1.0, 2.0, 2.0]);
}

#[test]
fn stale_frames_and_unknown_cameras_are_ignored() {
    let mut s = StateBuilder::new(100 * MS);
    assert!(s.update(0, 50 * MS, &seen((1.0, 0.0), (0.0, 0.0))));
    assert!(
        !s.update(0, 40 * MS, &seen((9.0, 9.0), (0.0, 0.0))),
        "older than the latest"
    );
    assert!(
        !s.update(2, 60 * MS, &seen((9.0, 9.0), (0.0, 0.0))),
        "there are two cameras"
    );
    s.update(1, 50 * MS, &seen((0.0, 1.0), (0.0, 0.0)));
    assert_eq!(s.state(50 * MS).x, [1.0, 0.0, 0.0, 1.0]);
}
