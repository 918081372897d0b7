//! Wire-format tests: golden bytes pin the CBOR layout of every message type (a change that
//! breaks them is a protocol migration, made on purpose, with `SCHEMA_VERSION` bumped), round
//! trips hold for arbitrary values, and malformed input is rejected with an error, never a
//! panic.

use lfd_msg::camera::Frame;
use lfd_msg::health::{Health, Rejection, ServiceState};
use lfd_msg::robot::{ControlMode, RobotCommand, RobotState};
use lfd_msg::sim::{EpisodeAction, EpisodeReply, EpisodeRequest, EpisodeStatus, SimClock};
use lfd_msg::vision::{
    Blob, BlobObservation, CameraPixels, GroundTruthPixels, PixelState, PixelStatus,
};
use lfd_msg::{ClockKind, CodecError, Header, Message, decode, encode};
use proptest::prelude::*;

mod common;
use common::{blob, episode_status, h, robot_state, scene_truth};
use std::collections::BTreeMap;

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn unhex(s: &str) -> Vec<u8> {
    let s: String = s.split_whitespace().collect();
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
        .collect()
}

/// Encodes `msg`, checks its bytes against `golden`, decodes the golden bytes back to `msg`.
fn golden<T: Message + PartialEq + std::fmt::Debug>(msg: &T, golden: &str) {
    let bytes = encode(msg).unwrap();
    assert_eq!(
        hex(&bytes),
        golden.split_whitespace().collect::<String>(),
        "{} bytes changed: a wire-format migration",
        T::NAME
    );
    let back: T = decode(&unhex(golden)).unwrap();
    assert_eq!(&back, msg);
}

// The golden strings below were produced by this build's encoder and pinned on purpose.

#[test]
fn header_and_frame_golden_bytes() {
    let frame = Frame::rgb8(h(), "c", 1, 1, vec![255, 0, 7]).unwrap();
    golden(&frame, GOLDEN_FRAME);
}

#[test]
fn vision_golden_bytes() {
    let obs = BlobObservation {
        header: h(),
        camera: "c".into(),
        frame_seq: 3,
        red: Some(blob()),
        blue: None,
    };
    golden(&obs, GOLDEN_BLOBS);
    let state = PixelState {
        header: h(),
        cameras: ["a".into(), "b".into()],
        pixels: [
            CameraPixels {
                displacement_px: Some([1.0, -2.0]),
                status: PixelStatus::Fresh,
                measured_ns: 2,
                frame_ns: 2,
            },
            CameraPixels {
                displacement_px: Some([0.5, 0.0]),
                status: PixelStatus::Held,
                measured_ns: 1,
                frame_ns: 2,
            },
        ],
        x_px: Some([1.0, -2.0, 0.5, 0.0]),
    };
    golden(&state, GOLDEN_PIXEL_STATE);
    let truth = GroundTruthPixels {
        header: h(),
        camera: "c".into(),
        frame_seq: 3,
        red_px: Some([1.0, 2.0]),
        blue_px: None,
    };
    golden(&truth, GOLDEN_GROUND_TRUTH);
}

#[test]
fn robot_golden_bytes() {
    golden(&robot_state(), GOLDEN_ROBOT_STATE);
    let cmd = RobotCommand {
        header: h(),
        tick: 3,
        mode: ControlMode::CartesianVelocity,
        values: vec![0.0, 0.5, -1.0],
    };
    golden(&cmd, GOLDEN_COMMAND);
    golden(&RobotCommand::hold(h(), 4), GOLDEN_HOLD);
}

#[test]
fn sim_golden_bytes() {
    let clock = SimClock {
        header: h(),
        episode: 1,
        tick: 3,
        episode_time_ns: 60_000_000,
        lockstep: true,
        control_period_ns: 20_000_000,
        camera_period_ns: 20_000_000,
    };
    golden(&clock, GOLDEN_CLOCK);
    let truth = scene_truth();
    golden(&truth, GOLDEN_TRUTH);
    golden(&episode_status(), GOLDEN_EPISODE);
    let mut req = EpisodeRequest::new(h(), EpisodeAction::Push);
    req.force_newtons = Some([30.0, 0.0, 0.0]);
    req.duration_secs = Some(0.25);
    golden(&req, GOLDEN_REQUEST);
    assert_eq!(
        decode::<EpisodeRequest>(&unhex(GOLDEN_REQUEST_BEFORE_AT_SECS)).unwrap(),
        req,
        "a request without at_secs decodes as before"
    );
    let reply = EpisodeReply {
        header: h(),
        status: episode_status(),
    };
    golden(&reply, GOLDEN_REPLY);
}

#[test]
fn policy_and_learner_golden_bytes() {
    golden(&common::policy_output(), GOLDEN_POLICY_OUTPUT);
    golden(&common::policy_request(), GOLDEN_POLICY_REQUEST);
    golden(&common::policy_reply(), GOLDEN_POLICY_REPLY);
    golden(&common::model_update(), GOLDEN_MODEL_UPDATE);
    golden(&common::learner_progress(), GOLDEN_LEARNER_PROGRESS);
}

#[test]
fn health_golden_bytes() {
    let health = Health {
        header: h(),
        service: "sim".into(),
        state: ServiceState::Running,
        uptime_secs: 1.5,
        received: 10,
        rejected: 1,
        published: 20,
        rejected_by_key: BTreeMap::from([("lfd/robot/command".to_owned(), 1)]),
        recent_rejections: vec![Rejection {
            key: "lfd/robot/command".into(),
            reason: "NaN".into(),
            wall_ns: 5,
        }],
        counters: BTreeMap::from([("ticks".to_owned(), 100.0)]),
    };
    golden(&health, GOLDEN_HEALTH);
}

#[test]
fn crafted_huge_frame_is_an_error_not_a_panic() {
    // A 74-byte frame claiming u32::MAX x u32::MAX pixels used to overflow `w * h * 3`.
    let mut frame = Frame::rgb8(h(), "c", 1, 1, vec![1, 2, 3]).unwrap();
    frame.width = u32::MAX;
    frame.height = u32::MAX;
    let bytes = serde_cbor::to_vec(&frame).unwrap();
    let err = decode::<Frame>(&bytes).unwrap_err();
    assert!(err.to_string().contains("outside 1..=4096"), "{err}");
    // and it cannot be sent either
    assert!(encode(&frame).is_err());
}

#[test]
fn another_schema_version_is_refused_by_name() {
    let mut state = robot_state();
    state.header.schema = 99;
    let bytes = serde_cbor::to_vec(&state).unwrap();
    let err = decode::<RobotState>(&bytes).unwrap_err();
    assert!(
        matches!(err, CodecError::Version { found: 99, .. }),
        "{err}"
    );
    assert!(err.to_string().contains("version 99"), "{err}");
}

#[test]
fn commands_of_the_wrong_length_or_not_finite_are_invalid() {
    let mut cmd = RobotCommand {
        header: h(),
        tick: 0,
        mode: ControlMode::JointVelocity,
        values: vec![0.0; 3],
    };
    let err = encode(&cmd).unwrap_err().to_string();
    assert!(err.contains("joint_velocity takes 7 values"), "{err}");
    cmd.values = vec![0.0, 0.0, 0.0, f64::NAN, 0.0, 0.0, 0.0];
    let bytes = serde_cbor::to_vec(&cmd).unwrap();
    let err = decode::<RobotCommand>(&bytes).unwrap_err().to_string();
    assert!(err.contains("values[3] is NaN"), "{err}");
    cmd.values = vec![f64::INFINITY; 7];
    assert!(encode(&cmd).is_err());
}

#[test]
fn non_finite_states_and_bad_names_are_invalid() {
    let mut state = robot_state();
    state.q_rad[2] = f64::NAN;
    assert!(encode(&state).unwrap_err().to_string().contains("q_rad[2]"));
    let mut state = robot_state();
    state.ee_quat_wxyz = [2.0, 0.0, 0.0, 0.0];
    assert!(encode(&state).is_err());
    let mut state = robot_state();
    state.header.source = "a/b".into();
    assert!(encode(&state).is_err());
    let obs = BlobObservation {
        header: h(),
        camera: "c*".into(),
        frame_seq: 0,
        red: None,
        blue: None,
    };
    assert!(encode(&obs).is_err());
}

#[test]
fn pixel_states_must_be_consistent() {
    let invalid = CameraPixels {
        displacement_px: None,
        status: PixelStatus::Invalid,
        measured_ns: 0,
        frame_ns: 0,
    };
    let mut state = PixelState {
        header: h(),
        cameras: ["a".into(), "b".into()],
        pixels: [invalid, invalid],
        x_px: None,
    };
    assert!(encode(&state).is_ok());
    state.x_px = Some([0.0; 4]);
    assert!(encode(&state).is_err(), "x without both cameras");
    state.x_px = None;
    state.pixels[0].status = PixelStatus::Fresh;
    assert!(encode(&state).is_err(), "fresh without a value");
}

#[test]
fn episode_requests_need_their_fields() {
    let req = EpisodeRequest::new(h(), EpisodeAction::Reset);
    assert!(encode(&req).unwrap_err().to_string().contains("seed"));
    let mut push = EpisodeRequest::new(h(), EpisodeAction::Push);
    push.force_newtons = Some([1.0, 0.0, 0.0]);
    push.duration_secs = Some(-1.0);
    assert!(encode(&push).is_err());
    push.duration_secs = Some(0.3);
    push.at_secs = Some(8.0);
    assert!(encode(&push).is_ok());
    for bad in [-1.0, f64::NAN, f64::INFINITY] {
        push.at_secs = Some(bad);
        let e = encode(&push).unwrap_err().to_string();
        assert!(e.contains("at_secs"), "{e}");
    }
    let mut reset = EpisodeRequest::new(h(), EpisodeAction::Reset);
    reset.seed = Some(3);
    assert!(encode(&reset).is_ok());
    let mut status = episode_status();
    status.outcome = None;
    assert!(encode(&status).is_err(), "ended without an outcome");
}

#[test]
fn an_invalid_status_in_a_reply_is_an_error_naming_the_reply() {
    // Found by the `message` fuzz target: the error named only the EpisodeStatus inside.
    let mut status = episode_status();
    status.outcome = None;
    let reply = EpisodeReply {
        header: h(),
        status,
    };
    let bytes = serde_cbor::to_vec(&reply).unwrap();
    let err = decode::<EpisodeReply>(&bytes).unwrap_err().to_string();
    assert!(
        err.contains("invalid EpisodeReply: status: invalid EpisodeStatus"),
        "{err}"
    );
    let mut reply = reply;
    reply.status.header.schema = 7;
    let bytes = serde_cbor::to_vec(&reply).unwrap();
    let err = decode::<EpisodeReply>(&bytes).unwrap_err();
    assert!(
        matches!(
            err,
            CodecError::Version {
                type_name: "EpisodeReply",
                found: 7,
                ..
            }
        ),
        "{err}"
    );
}

#[test]
fn rejects_malformed_truncated_trailing_and_wrong_type() {
    let frame = Frame::rgb8(h(), "cam1", 2, 2, vec![9; 12]).unwrap();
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
    // A message of another type.
    assert!(matches!(
        decode::<BlobObservation>(&bytes),
        Err(CodecError::Decode { .. })
    ));
    assert!(decode::<RobotCommand>(&encode(&robot_state()).unwrap()).is_err());
}

/// A decode error names the field that failed, with its path from the message's top.
#[test]
fn decode_errors_name_the_field() {
    use serde_cbor::Value;
    let text = |s: &str| Value::Text(s.to_owned());
    let state = serde_cbor::value::to_value(robot_state()).unwrap();
    let Value::Map(fields) = state else {
        panic!("a message is a map")
    };
    let with = |key: &str, value: Value| {
        let mut m = fields.clone();
        m.insert(text(key), value);
        serde_cbor::to_vec(&Value::Map(m)).unwrap()
    };
    let six = Value::Array(vec![Value::Float(0.0); 6]);
    let err = decode::<RobotState>(&with("q_rad", six))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("q_rad: invalid length 6, expected an array of length 7"),
        "{err}"
    );
    let Value::Map(mut header) = fields[&text("header")].clone() else {
        panic!("the header is a map")
    };
    header.insert(text("stamp_ns"), text("soon"));
    let err = decode::<RobotState>(&with("header", Value::Map(header)))
        .unwrap_err()
        .to_string();
    assert!(err.contains("header.stamp_ns: invalid type"), "{err}");
    // Still the whole payload: trailing bytes are an error.
    let mut bytes = encode(&robot_state()).unwrap();
    bytes.push(0);
    assert!(decode::<RobotState>(&bytes).is_err());
}

/// A state that does not decode still gives its header and tick when those are readable, so a
/// controller can answer it with `hold`; unreadable ones give nothing.
#[test]
fn an_invalid_state_s_tick_is_answerable() {
    use lfd_msg::robot::answerable_state;
    let mut state = robot_state();
    state.tick = 41;
    state.q_rad[3] = f64::NAN;
    let nan = serde_cbor::to_vec(&state).unwrap();
    assert!(decode::<RobotState>(&nan).is_err());
    let (header, tick) = answerable_state(&nan).expect("header and tick readable");
    assert_eq!((tick, header.seq), (41, state.header.seq));
    assert!(answerable_state(&[0xff, 0x00]).is_none());
    assert!(
        answerable_state(&serde_cbor::to_vec(&h()).unwrap()).is_none(),
        "no tick"
    );
    state.header.schema = 9;
    assert!(answerable_state(&serde_cbor::to_vec(&state).unwrap()).is_none());
}

#[test]
fn rejects_frames_whose_size_does_not_match() {
    let mut frame = Frame::rgb8(h(), "cam1", 2, 2, vec![9; 12]).unwrap();
    frame.data.pop();
    let bytes = serde_cbor::to_vec(&frame).unwrap();
    let err = decode::<Frame>(&bytes).unwrap_err();
    assert!(err.to_string().contains("needs 12 bytes, got 11"), "{err}");
    assert!(Frame::rgb8(h(), "c", 0, 4, vec![]).is_err());
}

proptest! {
    #[test]
    fn frame_round_trip(camera in "[a-z0-9_]{1,12}", seq: u64, stamp: u64,
                        w in 1u32..8, h in 1u32..8, fill: u8) {
        let header = Header::new("cam", seq, stamp, ClockKind::Wall);
        let frame = Frame::rgb8(header, camera, w, h, vec![fill; (w * h * 3) as usize]).unwrap();
        let back: Frame = decode(&encode(&frame).unwrap()).unwrap();
        prop_assert_eq!(back, frame);
    }

    #[test]
    fn command_round_trip(tick: u64, v in proptest::collection::vec(-1e3f64..1e3, 3)) {
        let cmd = RobotCommand { header: h(), tick, mode: ControlMode::CartesianForce, values: v };
        let back: RobotCommand = decode(&encode(&cmd).unwrap()).unwrap();
        prop_assert_eq!(back, cmd);
    }

    #[test]
    fn state_round_trip(q in proptest::array::uniform7(-3f64..3.0), tick: u64) {
        let mut s = robot_state();
        s.q_rad = q;
        s.tick = tick;
        let back: RobotState = decode(&encode(&s).unwrap()).unwrap();
        prop_assert_eq!(back, s);
    }

    #[test]
    fn observation_round_trip(u in -1e4f64..1e4, v in -1e4f64..1e4, a in 0f64..1e5,
                              c in 0f64..=1.0, seen: bool) {
        let blob = Blob { u_px: u, v_px: v, area_px: a, confidence: c, partial: !seen };
        let obs = BlobObservation { header: h(), camera: "cam2".into(), frame_seq: 1,
                                    red: seen.then_some(blob), blue: Some(blob) };
        let back: BlobObservation = decode(&encode(&obs).unwrap()).unwrap();
        prop_assert_eq!(back, obs);
    }

    #[test]
    fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..256)) {
        let _ = decode::<Frame>(&bytes);
        let _ = decode::<BlobObservation>(&bytes);
        let _ = decode::<RobotState>(&bytes);
        let _ = decode::<RobotCommand>(&bytes);
        let _ = decode::<EpisodeRequest>(&bytes);
        let _ = decode::<Health>(&bytes);
    }

    #[test]
    fn mutated_messages_never_panic(i in 0usize..400, b: u8) {
        let mut bytes = encode(&robot_state()).unwrap();
        let i = i % bytes.len();
        bytes[i] = b;
        let _ = decode::<RobotState>(&bytes);
        let mut bytes = encode(&episode_status()).unwrap();
        let i = i % bytes.len();
        bytes[i] = b;
        let _ = decode::<EpisodeStatus>(&bytes);
    }
}

const GOLDEN_FRAME: &str = "
    a666686561646572a566736368656d610166736f7572636561746373657101687374616d705f6e730265636c
    6f636b6373696d6663616d657261616365776964746801666865696768740168656e636f64696e6764726762
    38646461746143ff0007";
const GOLDEN_BLOBS: &str = "
    a566686561646572a566736368656d610166736f7572636561746373657101687374616d705f6e730265636c
    6f636b6373696d6663616d6572616163696672616d655f7365710363726564a564755f7078f93e0064765f70
    78f9400067617265615f7078f949006a636f6e666964656e6365f93c00677061727469616cf464626c7565f6";
const GOLDEN_PIXEL_STATE: &str = "
    a466686561646572a566736368656d610166736f7572636561746373657101687374616d705f6e730265636c
    6f636b6373696d6763616d65726173826161616266706978656c7382a46f646973706c6163656d656e745f70
    7882f93c00f9c000667374617475736566726573686b6d656173757265645f6e7302686672616d655f6e7302
    a46f646973706c6163656d656e745f707882f93800f90000667374617475736468656c646b6d656173757265
    645f6e7301686672616d655f6e730264785f707884f93c00f9c000f93800f90000";
const GOLDEN_GROUND_TRUTH: &str = "
    a566686561646572a566736368656d610166736f7572636561746373657101687374616d705f6e730265636c
    6f636b6373696d6663616d6572616163696672616d655f73657103667265645f707882f93c00f9400067626c
    75655f7078f6";
const GOLDEN_ROBOT_STATE: &str = "
    b066686561646572a566736368656d610166736f7572636561746373657101687374616d705f6e730265636c
    6f636b6373696d647469636b03646d6f64656e6a6f696e745f76656c6f6369747965715f72616487f93800f9
    3800f93800f93800f93800f93800f938006e64715f7261645f7065725f73656387f90000f90000f90000f900
    00f90000f90000f90000717461755f6e6577746f6e5f6d657472657387f93c00f93c00f93c00f93c00f93c00
    f93c00f93c006d65655f706f735f6d657472657383f93800f90000f934006c65655f717561745f7778797a84
    f93c00f90000f90000f900007565655f76656c5f6d65747265735f7065725f73656383f90000f90000f90000
    7565655f616e6776656c5f7261645f7065725f73656383f90000f90000f900007065655f666f7263655f6e65
    77746f6e7383f90000f90000f945007765655f746f727175655f6e6577746f6e5f6d657472657383f90000f9
    0000f900006f636f6d6d616e645f636c616d706564f470746f727175655f736174757261746564f47161745f
    706f736974696f6e5f6c696d6974f46d7761746368646f675f686f6c64f5";
const GOLDEN_COMMAND: &str = "
    a466686561646572a566736368656d610166736f7572636561746373657101687374616d705f6e730265636c
    6f636b6373696d647469636b03646d6f64657263617274657369616e5f76656c6f636974796676616c756573
    83f90000f93800f9bc00";
const GOLDEN_HOLD: &str = "
    a466686561646572a566736368656d610166736f7572636561746373657101687374616d705f6e730265636c
    6f636b6373696d647469636b04646d6f646564686f6c646676616c75657380";
const GOLDEN_CLOCK: &str = "
    a766686561646572a566736368656d610166736f7572636561746373657101687374616d705f6e730265636c
    6f636b6373696d67657069736f646501647469636b036f657069736f64655f74696d655f6e731a0393870068
    6c6f636b73746570f571636f6e74726f6c5f706572696f645f6e731a01312d007063616d6572615f70657269
    6f645f6e731a01312d00";
const GOLDEN_TRUTH: &str = "
    ae66686561646572a566736368656d610166736f7572636561746373657101687374616d705f6e730265636c
    6f636b6373696d657363656e6566776970696e6767657069736f646501647469636b036d61726d5f636f6c6c
    6973696f6ef46e72696d5f706f735f6d6574726573f66872696d5f61786973f67572656365707461636c655f
    706f735f6d6574726573f67472656365707461636c655f717561745f7778797af672636172726965725f706f
    735f6d6574726573f6717065675f6d61726b65725f6d6574726573f66f747562655f746f705f6d6574726573
    f6767065675f746f75636865735f72656365707461636c65f6781a626f6172645f6e6f726d616c5f666f7263
    655f6e6577746f6e73f94500";
const GOLDEN_EPISODE: &str = "
    aa66686561646572a566736368656d610166736f7572636561746373657101687374616d705f6e730265636c
    6f636b6373696d67657069736f646501647365656407657363656e656b7065675f696e5f686f6c6565706861
    736565656e646564657469636b7318646974696d655f73656373f94000676f7574636f6d656d737563636573
    735f746f75636866726561736f6e68696e736572746564676d657472696373a16c64657074685f6d65747265
    73f93400";
const GOLDEN_REQUEST: &str = "
    ab66686561646572a566736368656d610166736f7572636561746373657101687374616d705f6e730265636c
    6f636b6373696d66616374696f6e64707573686473656564f66b706f73747572655f726164f66f74696d655f
    6c696d69745f73656373f66d64656d6f6e7374726174696f6ef6707461726765745f78795f6d6574726573f6
    6d666f7263655f6e6577746f6e7383f94f80f90000f9000074746f727175655f6e6577746f6e5f6d65747265
    73f66d6475726174696f6e5f73656373f934006761745f73656373f6";
/// The request as encoded before `at_secs` existed: still decodes (to `at_secs` null).
const GOLDEN_REQUEST_BEFORE_AT_SECS: &str = "
    aa66686561646572a566736368656d610166736f7572636561746373657101687374616d705f6e730265636c
    6f636b6373696d66616374696f6e64707573686473656564f66b706f73747572655f726164f66f74696d655f
    6c696d69745f73656373f66d64656d6f6e7374726174696f6ef6707461726765745f78795f6d6574726573f6
    6d666f7263655f6e6577746f6e7383f94f80f90000f9000074746f727175655f6e6577746f6e5f6d65747265
    73f66d6475726174696f6e5f73656373f93400";
const GOLDEN_REPLY: &str = "
    a266686561646572a566736368656d610166736f7572636561746373657101687374616d705f6e730265636c
    6f636b6373696d66737461747573aa66686561646572a566736368656d610166736f75726365617463736571
    01687374616d705f6e730265636c6f636b6373696d67657069736f646501647365656407657363656e656b70
    65675f696e5f686f6c6565706861736565656e646564657469636b7318646974696d655f73656373f9400067
    6f7574636f6d656d737563636573735f746f75636866726561736f6e68696e736572746564676d6574726963
    73a16c64657074685f6d6574726573f93400";
const GOLDEN_HEALTH: &str = "
    aa66686561646572a566736368656d610166736f7572636561746373657101687374616d705f6e730265636c
    6f636b6373696d67736572766963656373696d6573746174656772756e6e696e676b757074696d655f736563
    73f93e006872656365697665640a6872656a656374656401697075626c6973686564146f72656a6563746564
    5f62795f6b6579a1716c66642f726f626f742f636f6d6d616e640171726563656e745f72656a656374696f6e
    7381a3636b6579716c66642f726f626f742f636f6d6d616e6466726561736f6e634e614e6777616c6c5f6e73
    0568636f756e74657273a1657469636b73f95640";
const GOLDEN_POLICY_OUTPUT: &str = "
    ac66686561646572a566736368656d610166736f7572636561746373657101687374616d705f6e730265636c
    6f636b6373696d647469636b03647461736b66776970696e676b636f6d62696e6174696f6e65696d2b63736d
    6d6f64656c5f76657273696f6e027363616c6962726174696f6e5f76657273696f6e00646d6f64656f636172
    74657369616e5f666f72636567636f6d6d616e6483f93800f9bc00f900006b736166655f726561736f6ef665
    6675736564a2646d65616e82f93800f9bc0069707265636973696f6e84f94400f90000f90000f94000676578
    706572747381a2646e616d6562696d68676175737369616ea2646d65616e82f93800f9bc0069707265636973
    696f6e84f94400f90000f90000f940006a636f6d707574655f6e731a000249f0";
const GOLDEN_POLICY_REQUEST: &str = "
    a366686561646572a566736368656d610166736f7572636561746373657101687374616d705f6e730265636c
    6f636b6373696d66616374696f6e6f7365745f636f6d62696e6174696f6e6b636f6d62696e6174696f6e6569
    6d2b6f63";
const GOLDEN_POLICY_REPLY: &str = "
    a866686561646572a566736368656d610166736f7572636561746373657101687374616d705f6e730265636c
    6f636b6373696d647461736b6b7065675f696e5f686f6c656b636f6d62696e6174696f6e65696d2b6f636765
    7870657274738362696d626373626f636d6d6f64656c5f76657273696f6e027363616c6962726174696f6e5f
    76657273696f6e0168636f6d6d616e6473188c6d736166655f636f6d6d616e647301";
const GOLDEN_MODEL_UPDATE: &str = "
    a566686561646572a566736368656d610166736f7572636561746373657101687374616d705f6e730265636c
    6f636b6373696d656d6f64656c6b63616c6962726174696f6e6776657273696f6e016466696c6542a4016773
    756d6d617279781f31302073206f662072616e646f6d206d6f74696f6e2028747261636b657229";
const GOLDEN_LEARNER_PROGRESS: &str = "
    aa66686561646572a566736368656d610166736f7572636561746373657101687374616d705f6e730265636c
    6f636b6373696d636a6f62667265636f7264647461736b686f62737461636c656573746167657264656d6f6e
    7374726174696f6e20332f313364646f6e65f9400065746f74616cf94a8064756e69746e64656d6f6e737472
    6174696f6e73676d657373616765606866696e6973686564f4656572726f72f6";
