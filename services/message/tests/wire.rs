//! Wire-format tests: golden bytes pin the CBOR layout (a change that breaks them is a protocol
//! migration, made on purpose), round trips hold for arbitrary values, and malformed input is
//! rejected with an error, never a panic.

use lfd_msg::camera::Frame;
use lfd_msg::vision::{Blob, BlobObservation};
use lfd_msg::{CodecError, decode, encode};
use proptest::prelude::*;

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

#[test]
fn frame_golden_bytes() {
    let frame = Frame::rgb8("c", 1, 2, 1, 1, vec![255, 0, 7]).unwrap();
    let bytes = encode(&frame).unwrap();
    // {"camera": "c", "seq": 1, "stamp_ns": 2, "width": 1, "height": 1,
    //  "encoding": "rgb8", "data": h'ff0007'}
    assert_eq!(
        hex(&bytes),
        "a76663616d657261616363736571016873746\
         16d705f6e7302657769647468016668656967687401\
         68656e636f64696e67647267623864646174614\
         3ff0007"
            .replace(char::is_whitespace, "")
    );
}

#[test]
fn observation_golden_bytes() {
    let obs = BlobObservation {
        camera: "c".into(),
        frame_seq: 3,
        stamp_ns: 4,
        red: Some(Blob {
            u_px: 1.5,
            v_px: 2.0,
            area_px: 10.0,
            confidence: 1.0,
            partial: false,
        }),
        blue: None,
    };
    let bytes = encode(&obs).unwrap();
    let back: BlobObservation = decode(&bytes).unwrap();
    assert_eq!(back, obs);
    assert_eq!(
        hex(&bytes),
        "a566636\
         16d6572616163696672616d655f73657103687374616d705f6e730463726564a5647\
         55f7078f93e0064765f7078f940006761726561\
         5f7078f949006a636f6e666964656e6365f93c00677061727469616cf464626c7565f6"
            .replace(char::is_whitespace, "")
    );
}

#[test]
fn observations_without_the_partial_field_still_decode() {
    // Bytes of the first wire version, before `Blob::partial` existed.
    let old = "a56663616d6572616163696672616d655f73657103687374616d705f6e730463726564a4647\
               55f7078f93e0064765f7078f940006761726561\
               5f7078f949006a636f6e666964656e6365f93c0064626c7565f6"
        .replace(char::is_whitespace, "");
    let bytes: Vec<u8> = (0..old.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&old[i..i + 2], 16).unwrap())
        .collect();
    let obs: BlobObservation = decode(&bytes).unwrap();
    let red = obs.red.unwrap();
    assert_eq!((red.u_px, red.partial), (1.5, false));
}

#[test]
fn rejects_malformed_truncated_trailing_and_wrong_type() {
    let frame = Frame::rgb8("cam1", 1, 2, 2, 2, vec![9; 12]).unwrap();
    let bytes = encode(&frame).unwrap();
    for bad in [&bytes[..bytes.len() - 3], &[][..], &[0xff, 0x00, 0x13][..]] {
        assert!(matches!(
            decode::<Frame>(bad),
            Err(CodecError::Decode { .. })
        ));
    }
    let mut trailing = bytes.clone();
    trailing.push(0);
    assert!(matches!(
        decode::<Frame>(&trailing),
        Err(CodecError::Decode { .. })
    ));
    assert!(matches!(
        decode::<BlobObservation>(&bytes),
        Err(CodecError::Decode { .. })
    ));
}

#[test]
fn rejects_frames_whose_size_does_not_match() {
    let mut frame = Frame::rgb8("cam1", 1, 2, 2, 2, vec![9; 12]).unwrap();
    frame.data.pop();
    let bytes = encode(&frame).unwrap();
    let err = decode::<Frame>(&bytes).unwrap_err();
    assert!(err.to_string().contains("needs 12 bytes, got 11"), "{err}");
    assert!(Frame::rgb8("c", 0, 0, 0, 4, vec![]).is_err());
}

#[test]
fn rejects_non_finite_blobs() {
    let obs = BlobObservation {
        camera: "c".into(),
        frame_seq: 0,
        stamp_ns: 0,
        red: Some(Blob {
            u_px: f64::NAN,
            v_px: 0.0,
            area_px: 1.0,
            confidence: 0.5,
            partial: false,
        }),
        blue: None,
    };
    let err = decode::<BlobObservation>(&encode(&obs).unwrap()).unwrap_err();
    assert!(err.to_string().contains("red blob"), "{err}");
}

proptest! {
    #[test]
    fn frame_round_trip(camera in "[a-z0-9_]{1,12}", seq: u64, stamp: u64,
                        w in 1u32..8, h in 1u32..8, fill: u8) {
        let frame = Frame::rgb8(camera, seq, stamp, w, h, vec![fill; (w * h * 3) as usize]).unwrap();
        let back: Frame = decode(&encode(&frame).unwrap()).unwrap();
        prop_assert_eq!(back, frame);
    }

    #[test]
    fn observation_round_trip(u in -1e4f64..1e4, v in -1e4f64..1e4, a in 0f64..1e5,
                              c in 0f64..=1.0, seen: bool) {
        let blob = Blob { u_px: u, v_px: v, area_px: a, confidence: c, partial: !seen };
        let obs = BlobObservation { camera: "cam2".into(), frame_seq: 1, stamp_ns: 2,
                                    red: seen.then_some(blob), blue: Some(blob) };
        let back: BlobObservation = decode(&encode(&obs).unwrap()).unwrap();
        prop_assert_eq!(back, obs);
    }

    #[test]
    fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..64)) {
        let _ = decode::<Frame>(&bytes);
        let _ = decode::<BlobObservation>(&bytes);
    }
}
