//! `deploy/CONTRACT.md` agrees with the code: its key table lists exactly the registry's
//! patterns with their kind, message type, reply type and QoS name; each message type's table
//! lists exactly the field names the encoder writes (read back from a sample value's CBOR
//! map, nested maps included); its golden bytes are this build's. And the encoding rules the
//! document promises to writers in other languages hold for the decoder.

use lfd_msg::camera::Frame;
use lfd_msg::health::{Health, Rejection, ServiceState};
use lfd_msg::learner::{LearnerProgress, ModelUpdate};
use lfd_msg::policy::{PolicyOutput, PolicyReply, PolicyRequest};
use lfd_msg::robot::{ControlMode, RobotCommand, RobotState};
use lfd_msg::sim::{
    EpisodeAction, EpisodeReply, EpisodeRequest, EpisodeStatus, SceneTruth, SimClock,
};
use lfd_msg::topics::{self, Kind};
use lfd_msg::vision::{BlobObservation, CameraPixels, GroundTruthPixels, PixelState, PixelStatus};
use lfd_msg::{ClockKind, Message, decode, encode};
use serde_cbor::Value;

mod common;
use common::{
    blob, episode_status, h, learner_progress, model_update, policy_output, policy_reply,
    policy_request, robot_state, scene_truth,
};
use std::collections::{BTreeMap, BTreeSet};

fn contract() -> String {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../deploy/CONTRACT.md");
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("reading {path}: {e}"))
}

/// The cells of the first markdown table after the line `heading` (header and separator rows
/// skipped), each cell trimmed.
fn table_after(doc: &str, heading: &str) -> Vec<Vec<String>> {
    let mut lines = doc.lines().skip_while(|l| l.trim() != heading);
    assert!(
        lines.next().is_some(),
        "CONTRACT.md has no heading `{heading}`"
    );
    let rows: Vec<Vec<String>> = lines
        .skip_while(|l| !l.trim_start().starts_with('|'))
        .take_while(|l| l.trim_start().starts_with('|'))
        .map(|l| {
            let l = l.trim().trim_start_matches('|').trim_end_matches('|');
            l.split(" | ").map(|c| c.trim().to_owned()).collect()
        })
        .collect();
    assert!(rows.len() > 2, "no table after `{heading}`");
    rows.into_iter().skip(2).collect()
}

fn unquote(cell: &str) -> &str {
    cell.trim().trim_matches('`')
}

fn kind_name(kind: Kind) -> &'static str {
    match kind {
        Kind::PubSub => "pub/sub",
        Kind::Query => "query",
        Kind::Liveliness => "liveliness",
    }
}

#[test]
fn the_key_table_is_the_registry() {
    let doc = contract();
    let rows = table_after(&doc, "## 4. Keys");
    let mut documented = BTreeMap::new();
    for row in &rows {
        assert!(row.len() >= 9, "a key row has 9 columns: {row:?}");
        let pattern = unquote(&row[0]).to_owned();
        assert!(
            documented.insert(pattern.clone(), row.clone()).is_none(),
            "`{pattern}` is listed twice"
        );
    }
    let registry = topics::all();
    for t in &registry {
        let row = documented
            .get(t.pattern)
            .unwrap_or_else(|| panic!("the registry's `{}` is not in CONTRACT.md", t.pattern));
        assert_eq!(row[1], kind_name(t.kind), "kind of `{}`", t.pattern);
        assert_eq!(unquote(&row[2]), t.message, "message of `{}`", t.pattern);
        assert_eq!(
            unquote(&row[3]),
            t.reply.unwrap_or("-"),
            "reply of `{}`",
            t.pattern
        );
        assert_eq!(row[4], t.qos.name(), "QoS of `{}`", t.pattern);
        assert_eq!(row[5], t.publisher, "publisher of `{}`", t.pattern);
        assert_eq!(row[6], t.subscribers, "subscribers of `{}`", t.pattern);
        assert_eq!(row[7], t.rate, "rate of `{}`", t.pattern);
        assert_eq!(
            row[8],
            if t.sim_only { "yes" } else { "no" },
            "sim only of `{}`",
            t.pattern
        );
    }
    let known: BTreeSet<&str> = registry.iter().map(|t| t.pattern).collect();
    for pattern in documented.keys() {
        assert!(
            known.contains(pattern.as_str()),
            "CONTRACT.md lists `{pattern}`, which the registry does not have"
        );
    }
}

fn golden_command() -> RobotCommand {
    RobotCommand {
        header: h(),
        tick: 3,
        mode: ControlMode::CartesianVelocity,
        values: vec![0.0, 0.5, -1.0],
    }
}

fn to_value<T: Message>(msg: &T) -> Value {
    serde_cbor::from_slice(&encode(msg).expect("a valid sample")).expect("CBOR")
}

/// One sample of every message type of the registry, as its CBOR value.
fn samples() -> Vec<(&'static str, Value)> {
    let fresh = CameraPixels {
        displacement_px: Some([1.0, -2.0]),
        status: PixelStatus::Fresh,
        measured_ns: 2,
        frame_ns: 2,
    };
    let mut request = EpisodeRequest::new(h(), EpisodeAction::Push);
    request.force_newtons = Some([30.0, 0.0, 0.0]);
    request.duration_secs = Some(0.25);
    vec![
        (PolicyOutput::NAME, to_value(&policy_output())),
        (PolicyRequest::NAME, to_value(&policy_request())),
        (PolicyReply::NAME, to_value(&policy_reply())),
        (ModelUpdate::NAME, to_value(&model_update())),
        (LearnerProgress::NAME, to_value(&learner_progress())),
        (RobotState::NAME, to_value(&robot_state())),
        (RobotCommand::NAME, to_value(&golden_command())),
        (
            Frame::NAME,
            to_value(&Frame::rgb8(h(), "c", 1, 1, vec![1, 2, 3]).unwrap()),
        ),
        (
            BlobObservation::NAME,
            to_value(&BlobObservation {
                header: h(),
                camera: "c".into(),
                frame_seq: 3,
                red: Some(blob()),
                blue: Some(blob()),
            }),
        ),
        (
            PixelState::NAME,
            to_value(&PixelState {
                header: h(),
                cameras: ["a".into(), "b".into()],
                pixels: [fresh, fresh],
                x_px: Some([1.0, -2.0, 1.0, -2.0]),
            }),
        ),
        (
            SimClock::NAME,
            to_value(&SimClock {
                header: h(),
                episode: 1,
                tick: 3,
                episode_time_ns: 60_000_000,
                lockstep: true,
                control_period_ns: 20_000_000,
                camera_period_ns: 20_000_000,
            }),
        ),
        (SceneTruth::NAME, to_value(&scene_truth())),
        (
            GroundTruthPixels::NAME,
            to_value(&GroundTruthPixels {
                header: h(),
                camera: "c".into(),
                frame_seq: 3,
                red_px: Some([1.0, 2.0]),
                blue_px: None,
            }),
        ),
        (EpisodeStatus::NAME, to_value(&episode_status())),
        (EpisodeRequest::NAME, to_value(&request)),
        (
            EpisodeReply::NAME,
            to_value(&EpisodeReply {
                header: h(),
                status: episode_status(),
            }),
        ),
        (
            Health::NAME,
            to_value(&Health {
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
            }),
        ),
    ]
}

/// The table of a nested structure, by the type and the field that holds it.
fn nested_type(parent: &str, field: &str) -> Option<&'static str> {
    match (parent, field) {
        (_, "header") => Some("Header"),
        ("BlobObservation", "red" | "blue") => Some("Blob"),
        ("PixelState", "pixels") => Some("CameraPixels"),
        ("Health", "recent_rejections") => Some("Rejection"),
        ("EpisodeReply", "status") => Some("EpisodeStatus"),
        ("PolicyOutput", "fused") | ("ExpertOutput", "gaussian") => Some("CommandGaussian"),
        ("PolicyOutput", "experts") => Some("ExpertOutput"),
        _ => None,
    }
}

/// Checks that the table of `type_name` lists exactly the keys of the CBOR map `value`, then
/// does the same for the nested maps.
fn check_fields(doc: &str, type_name: &str, value: &Value, checked: &mut BTreeSet<String>) {
    let Value::Map(map) = value else {
        panic!("{type_name} is not encoded as a CBOR map: {value:?}");
    };
    let encoded: BTreeSet<String> = map
        .keys()
        .map(|k| match k {
            Value::Text(s) => s.clone(),
            other => panic!("{type_name} has a key that is not text: {other:?}"),
        })
        .collect();
    let documented: BTreeSet<String> = table_after(doc, &format!("### `{type_name}`"))
        .iter()
        .map(|row| unquote(&row[0]).to_owned())
        .collect();
    assert_eq!(
        documented, encoded,
        "the fields of `{type_name}` in CONTRACT.md (left) are not the encoded ones (right)"
    );
    checked.insert(type_name.to_owned());
    for (k, v) in map {
        let Value::Text(field) = k else { continue };
        let Some(nested) = nested_type(type_name, field) else {
            continue;
        };
        match v {
            Value::Array(items) => {
                for item in items {
                    check_fields(doc, nested, item, checked);
                }
            }
            Value::Null => panic!("the sample of {type_name} has no `{field}` to check"),
            other => check_fields(doc, nested, other, checked),
        }
    }
}

#[test]
fn every_message_table_lists_the_encoded_fields() {
    let doc = contract();
    let mut checked = BTreeSet::new();
    let samples = samples();
    for (name, value) in &samples {
        check_fields(&doc, name, value, &mut checked);
    }
    // Every message type of the registry has a sample (and so a checked table).
    for t in topics::all() {
        for name in [Some(t.message), t.reply].into_iter().flatten() {
            assert!(
                name == "-" || samples.iter().any(|(n, _)| *n == name),
                "no sample of {name}"
            );
        }
    }
    for nested in ["Header", "Blob", "CameraPixels", "Rejection"] {
        assert!(checked.contains(nested), "{nested} was not checked");
    }
}

#[test]
fn the_golden_command_bytes_are_this_builds() {
    let doc = contract();
    let start = doc.find("```hex\n").expect("a ```hex block") + "```hex\n".len();
    let end = start + doc[start..].find("```").expect("the end of the hex block");
    let hex: String = doc[start..end].split_whitespace().collect();
    let bytes = encode(&golden_command()).unwrap();
    let ours: String = bytes.iter().map(|b| format!("{b:02x}")).collect();
    assert_eq!(hex, ours, "the golden RobotCommand in CONTRACT.md");
    assert!(
        doc.contains(&format!("{} bytes:", bytes.len())),
        "CONTRACT.md gives the golden command's length as {} bytes",
        bytes.len()
    );
}

/// A map with text keys, in the order given.
fn map(entries: Vec<(&str, Value)>) -> Value {
    Value::Map(
        entries
            .into_iter()
            .map(|(k, v)| (Value::Text(k.into()), v))
            .collect(),
    )
}

fn header_value() -> Value {
    map(vec![
        ("schema", Value::Integer(1)),
        ("source", Value::Text("py".into())),
        ("seq", Value::Integer(0)),
        ("stamp_ns", Value::Integer(1_700_000_000_000_000_000)),
        ("clock", Value::Text("wall".into())),
    ])
}

/// Bytes as another-language writer (cbor2) produces them: doubles, integers where floats
/// are expected, single precision, keys in another order, an unknown key.
#[test]
fn the_decoder_accepts_what_the_document_allows() {
    let command = map(vec![
        ("values", Value::Array(vec![Value::Float(0.1); 7])),
        ("mode", Value::Text("joint_velocity".into())),
        ("tick", Value::Integer(9)),
        ("header", header_value()),
        ("extra_field_from_a_newer_sender", Value::Bool(true)),
    ]);
    let cmd: RobotCommand = decode(&serde_cbor::to_vec(&command).unwrap()).unwrap();
    assert_eq!(cmd.values, vec![0.1; 7]);
    assert_eq!(cmd.tick, 9);
    assert_eq!(cmd.header.clock, ClockKind::Wall);

    // Integers where floats are expected; half, single and double widths.
    let mut bytes = serde_cbor::to_vec(&map(vec![
        ("header", header_value()),
        ("tick", Value::Integer(0)),
        ("mode", Value::Text("cartesian_force".into())),
        ("values", Value::Array(vec![Value::Integer(1); 3])),
    ]))
    .unwrap();
    let cmd: RobotCommand = decode(&bytes).unwrap();
    assert_eq!(cmd.values, vec![1.0; 3]);
    let n = bytes.len();
    // Replace the three 0x01 integers by f16 1.0, f32 1.0, f64 1.0.
    bytes.truncate(n - 3);
    bytes.extend([0xf9, 0x3c, 0x00]);
    bytes.extend([0xfa, 0x3f, 0x80, 0x00, 0x00]);
    bytes.extend([0xfb, 0x3f, 0xf0, 0, 0, 0, 0, 0, 0]);
    let cmd: RobotCommand = decode(&bytes).unwrap();
    assert_eq!(cmd.values, vec![1.0; 3]);

    // Options left out entirely.
    let obs = map(vec![
        ("header", header_value()),
        ("camera", Value::Text("cam1".into())),
        ("frame_seq", Value::Integer(4)),
    ]);
    let obs: BlobObservation = decode(&serde_cbor::to_vec(&obs).unwrap()).unwrap();
    assert_eq!((obs.red, obs.blue), (None, None));
    let req = map(vec![
        ("header", header_value()),
        ("action", Value::Text("reset".into())),
        ("seed", Value::Integer(3)),
    ]);
    let req: EpisodeRequest = decode(&serde_cbor::to_vec(&req).unwrap()).unwrap();
    assert_eq!((req.action, req.seed), (EpisodeAction::Reset, Some(3)));

    // Pixels as a byte string.
    let frame = map(vec![
        ("header", header_value()),
        ("camera", Value::Text("cam1".into())),
        ("width", Value::Integer(1)),
        ("height", Value::Integer(1)),
        ("encoding", Value::Text("rgb8".into())),
        ("data", Value::Bytes(vec![255, 0, 0])),
    ]);
    let frame: Frame = decode(&serde_cbor::to_vec(&frame).unwrap()).unwrap();
    assert_eq!(frame.data, vec![255, 0, 0]);
}

#[test]
fn the_decoder_rejects_what_the_document_forbids() {
    let with = |field: &str, value: Value| {
        let mut v = to_value(&robot_state());
        if let Value::Map(m) = &mut v {
            m.insert(Value::Text(field.into()), value);
        }
        serde_cbor::to_vec(&v).unwrap()
    };
    // A fixed-length array of another length.
    assert!(
        decode::<RobotState>(&with("q_rad", Value::Array(vec![Value::Float(0.0); 6]))).is_err()
    );
    assert!(
        decode::<RobotState>(&with("q_rad", Value::Array(vec![Value::Float(0.0); 8]))).is_err()
    );
    // A float where an integer is expected.
    assert!(decode::<RobotState>(&with("tick", Value::Float(1.0))).is_err());
    // An enum by an unknown text.
    assert!(decode::<RobotState>(&with("mode", Value::Text("JointVelocity".into()))).is_err());
    // An enum by its variant's index is accepted (an open point of the contract): 1 is the
    // second variant.
    let state: RobotState = decode(&with("mode", Value::Integer(1))).unwrap();
    assert_eq!(state.mode, ControlMode::JointVelocity);
    // A missing required field.
    let mut v = to_value(&robot_state());
    if let Value::Map(m) = &mut v {
        m.remove(&Value::Text("watchdog_hold".into()));
    }
    assert!(decode::<RobotState>(&serde_cbor::to_vec(&v).unwrap()).is_err());
    // Trailing bytes.
    let mut bytes = encode(&golden_command()).unwrap();
    bytes.push(0xf6);
    assert!(decode::<RobotCommand>(&bytes).is_err());
}
