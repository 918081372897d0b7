//! Bad input on the subscribed topics of lfd-sim, lfd-vision, lfd-expert and lfd-recorder
//! (lfd-policy's are in `policy.rs`, next to its trained models): for each topic the classes of
//! [`lfd_tests::bad_input::Cases::generic`] (random bytes, malformed, truncated, trailing
//! bytes, deep nesting, a length bomb, more than 64 MiB, another type, a missing field, a wrong
//! type, an unknown schema version, a bad source name, NaN and infinities, wrong lengths, a
//! replayed sequence number, a stale stamp) and the topic's own (commands out of range or in
//! the wrong mode, absurd frame sizes, ...). Each is rejected once, on its key, with a reason
//! on the health topic; the service stays alive and still does its job afterwards; the
//! simulator applies none of the bad commands. Run with `--nocapture` for the table of
//! reasons.

use lfd_msg::camera::Frame;
use lfd_msg::robot::{ControlMode, RobotCommand, RobotState};
use lfd_msg::sim::{
    EpisodeAction, EpisodePhase, EpisodeReply, EpisodeRequest, EpisodeStatus, SceneTruth,
};
use lfd_msg::topics;
use lfd_msg::{ClockKind, Header};
use lfd_tests::bad_input::{Cases, at, flood, flood_poked, flood_query, print_rows};
use lfd_tests::{TIMEOUT, TestBus, decode_all, next_msg};
use serde_cbor::Value;
use std::collections::BTreeMap;
use std::time::Instant;

fn max_abs(v: &[f64]) -> f64 {
    v.iter().fold(0.0, |m, x| m.max(x.abs()))
}

/// The newest health of `service` whose counter `name` is at least `at_least`.
async fn counter_reaches(bus: &TestBus, service: &str, name: &str, at_least: f64) -> f64 {
    let sub = bus.subscribe(&bus.key(topics::HEALTH, &[service])).await;
    let deadline = Instant::now() + TIMEOUT;
    loop {
        let h = next_msg::<lfd_msg::health::Health>(
            &sub,
            deadline.saturating_duration_since(Instant::now()),
        )
        .await
        .unwrap_or_else(|| panic!("{service}: `{name}` never reached {at_least}"));
        let v = h.counters.get(name).copied().unwrap_or(0.0);
        if v >= at_least {
            return v;
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_simulator_rejects_every_bad_command_and_request_and_applies_none() {
    let bus = TestBus::open("bad_sim").await;
    let states = bus.subscribe(&bus.key(topics::ROBOT_STATE, &[])).await;
    let _sim = bus
        .start(
            "sim",
            "lfd-sim",
            &["--scene", "obstacle", "--realtime", "--watchdog-ms", "200"],
        )
        .await;
    bus.episode(&bus.reset(1)).await.expect("reset");
    // The valid commands of the cases: zero joint velocities (the arm stays still).
    let valid = RobotCommand {
        header: Header::new("flood", 1, 1_000, ClockKind::Sim),
        tick: 0,
        mode: ControlMode::JointVelocity,
        values: vec![0.0; 7],
    };
    let mut cases = Cases::new(&valid);
    cases.generic(Some("values/3"), Some("values"));
    cases
        .edited(
            "joint velocity beyond 2 x its limit",
            |v| *at(v, "values/0") = Value::Float(10.0),
            &["beyond"],
        )
        .edited(
            "a mode the scene does not allow (cartesian_force)",
            |v| {
                *at(v, "mode") = Value::Text("cartesian_force".into());
                *at(v, "values") = Value::Array(vec![Value::Float(0.0); 3]);
            },
            &["not used in the obstacle scene"],
        )
        .edited(
            "an unknown mode",
            |v| *at(v, "mode") = Value::Text("teleport".into()),
            &["cannot decode"],
        )
        .edited(
            "a negative tick",
            |v| *at(v, "tick") = Value::Integer(-1),
            &["cannot decode"],
        );
    let cases = cases.build();
    let valid_sent: u64 = cases.iter().map(|c| c.prelude.len() as u64).sum();
    let mut rows = flood(&bus, "sim", "robot/command", &cases).await;

    // Episode control: undecodable and invalid requests are refused with the reason.
    let mut req = EpisodeRequest::new(
        Header::new("flood", 0, 1, ClockKind::Wall),
        EpisodeAction::Reset,
    );
    req.seed = Some(2);
    req.time_limit_secs = Some(5.0);
    let mut q = Cases::new(&req);
    q.generic(Some("time_limit_secs"), None)
        .without_sequence_cases();
    q.edited(
        "reset without seed or posture",
        |v| *at(v, "seed") = Value::Null,
        &["needs `seed` or `posture_rad`"],
    )
    .edited(
        "a negative time limit",
        |v| *at(v, "time_limit_secs") = Value::Float(-1.0),
        &["time_limit_secs"],
    )
    .edited(
        "a push of 1e6 N",
        |v| {
            *at(v, "action") = Value::Text("push".into());
            *at(v, "force_newtons") = Value::Array(vec![Value::Float(1e6); 3]);
            *at(v, "duration_secs") = Value::Float(0.1);
        },
        &["push"],
    )
    .edited(
        "move_receptacle in the obstacle scene",
        |v| {
            *at(v, "action") = Value::Text("move_receptacle".into());
            *at(v, "target_xy_metres") = Value::Array(vec![Value::Float(0.5), Value::Float(0.0)]);
        },
        &["receptacle"],
    );
    rows.extend(flood_query::<EpisodeReply>(&bus, "sim", "sim/episode/control", &q.build()).await);
    print_rows(&rows);

    // Only the valid commands were applied, and the arm never moved.
    let applied = counter_reaches(&bus, "sim", "commands_applied", valid_sent as f64).await;
    assert_eq!(applied, valid_sent as f64, "commands applied");
    let seen: Vec<RobotState> = decode_all(&states);
    assert!(seen.len() > 10, "{} states", seen.len());
    for s in &seen {
        assert!(
            max_abs(&s.dq_rad_per_sec) < 0.05,
            "tick {}: the arm moved, {:?}",
            s.tick,
            s.dq_rad_per_sec
        );
    }
    // Still serving: a valid request is answered.
    let reply = bus
        .episode(&bus.reset(3))
        .await
        .expect("a reset after the flood");
    assert_eq!(reply.status.phase, EpisodePhase::Started);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn lfd_vision_rejects_every_bad_frame_and_still_tracks() {
    let bus = TestBus::open("bad_vision").await;
    let _vision = bus
        .start("vision", "lfd-vision", &["--cameras", "cam1,cam2"])
        .await;
    let (w, h) = (8u32, 6u32);
    let valid = Frame::rgb8(
        Header::new("flood", 1, 1_000_000, ClockKind::Sim),
        "cam1",
        w,
        h,
        vec![0; (w * h * 3) as usize],
    )
    .expect("a valid frame");
    let mut cases = Cases::new(&valid);
    cases.generic(None, None);
    cases
        .edited(
            "absurd size (4e9 x 4e9 px, 3 bytes)",
            |v| {
                *at(v, "width") = Value::Integer(4_000_000_000);
                *at(v, "height") = Value::Integer(4_000_000_000);
                *at(v, "data") = Value::Bytes(vec![0; 3]);
            },
            &["outside 1..=4096"],
        )
        .edited(
            "width of 2^32 (beyond u32)",
            |v| *at(v, "width") = Value::Integer(1 << 32),
            &["cannot decode"],
        )
        .edited(
            "data of the wrong length",
            |v| *at(v, "data") = Value::Bytes(vec![0; 10]),
            &["needs 144 bytes, got 10"],
        )
        .edited(
            "pixels as an array with a value above 255",
            |v| *at(v, "data") = Value::Array(vec![Value::Integer(256); 144]),
            &["cannot decode"],
        )
        .edited(
            "an unknown pixel encoding",
            |v| *at(v, "encoding") = Value::Text("bgr16".into()),
            &["cannot decode"],
        )
        .edited(
            "a frame naming another camera",
            |v| *at(v, "camera") = Value::Text("cam2".into()),
            &["names camera `cam2`"],
        );
    let cases = cases.build();
    let valid_sent: u64 = cases.iter().map(|c| c.prelude.len() as u64).sum();
    let rows = flood(&bus, "vision", "camera/cam1/frame", &cases).await;
    print_rows(&rows);
    // Every valid frame was tracked, and it still tracks.
    counter_reaches(&bus, "vision", "frames_tracked", valid_sent as f64).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn lfd_expert_rejects_bad_states_truths_and_episodes() {
    let bus = TestBus::open("bad_expert").await;
    let _expert = bus
        .start("expert", "lfd-expert", &["--task", "obstacle"])
        .await;
    let state = RobotState::at_rest(
        Header::new("flood", 1, 1_000, ClockKind::Sim),
        0,
        ControlMode::Hold,
        [0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8],
        [0.3, 0.0, 0.5],
    );
    // A valid state alone waits for its scene truth and is then skipped (counted as a
    // rejection too): the state's cases are the ones without a valid message first.
    let mut s = Cases::new(&state);
    s.generic(Some("q_rad/2"), Some("q_rad"))
        .without_sequence_cases();
    s.edited(
        "a quaternion of norm 2",
        |v| *at(v, "ee_quat_wxyz/0") = Value::Float(2.0),
        &["not a unit quaternion"],
    );
    let mut rows = flood(&bus, "expert", "robot/state", &s.build()).await;
    let truth = SceneTruth {
        header: Header::new("flood", 1, 1_000, ClockKind::Sim),
        scene: "obstacle".into(),
        episode: 1,
        tick: 0,
        arm_collision: false,
        rim_pos_metres: None,
        rim_axis: None,
        receptacle_pos_metres: None,
        receptacle_quat_wxyz: None,
        carrier_pos_metres: None,
        peg_marker_metres: None,
        tube_top_metres: None,
        peg_touches_receptacle: None,
        board_normal_force_newtons: Some(0.0),
    };
    let mut t = Cases::new(&truth);
    t.generic(Some("board_normal_force_newtons"), None);
    t.edited(
        "a scene name with key characters",
        |v| *at(v, "scene") = Value::Text("obs*".into()),
        &["scene"],
    );
    // lfd-expert takes in truths and episode statuses when a state comes: each case is followed
    // by a valid truth and state of another source (episode 0: nothing to plan).
    let truths = bus
        .matched_publisher(&bus.key(topics::SIM_TRUTH, &[]), TIMEOUT)
        .await;
    let states = bus
        .matched_publisher(&bus.key(topics::ROBOT_STATE, &[]), TIMEOUT)
        .await;
    let n = std::cell::Cell::new(0u64);
    let mut poke = || {
        let i = n.get();
        n.set(i + 1);
        let stamp = 5_000_000_000_000 + i * 20_000_000;
        let mut tr = truth.clone();
        tr.header = Header::new("poker", i, stamp, ClockKind::Sim);
        tr.episode = 0;
        let mut st = state.clone();
        st.header = Header::new("poker", i, stamp, ClockKind::Sim);
        let (tr, st) = (
            lfd_msg::encode(&tr).expect("encode"),
            lfd_msg::encode(&st).expect("encode"),
        );
        let (truths, states) = (&truths, &states);
        async move {
            truths.put(tr).await.expect("put");
            states.put(st).await.expect("put");
        }
    };
    rows.extend(flood_poked(&bus, "expert", "sim/truth", &t.build(), &mut poke).await);
    let status = EpisodeStatus {
        header: Header::new("flood", 1, 1_000, ClockKind::Sim),
        episode: 1,
        seed: 1,
        scene: "obstacle".into(),
        phase: EpisodePhase::Ended,
        ticks: 10,
        time_secs: 0.2,
        outcome: Some(lfd_msg::sim::OutcomeClass::Aborted),
        reason: "flood".into(),
        metrics: BTreeMap::new(),
    };
    let mut e = Cases::new(&status);
    e.generic(Some("time_secs"), None);
    e.edited(
        "ended without an outcome",
        |v| *at(v, "outcome") = Value::Null,
        &["outcome"],
    )
    .edited(
        "an unknown outcome",
        |v| *at(v, "outcome") = Value::Text("won".into()),
        &["cannot decode"],
    );
    rows.extend(flood_poked(&bus, "expert", "sim/episode", &e.build(), &mut poke).await);
    print_rows(&rows);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn lfd_recorder_skips_and_counts_bad_messages_and_records_the_good_ones() {
    let bus = TestBus::open("bad_recorder").await;
    let dir = lfd_tests::temp_dir("bad_recorder");
    let file = dir.join("flood.mcap");
    let file_arg = file.display().to_string();
    let mut recorder = bus
        .start("recorder", "lfd-recorder", &["--out", &file_arg])
        .await;
    let valid = RobotCommand {
        header: Header::new("flood", 1, 1_000, ClockKind::Sim),
        tick: 0,
        mode: ControlMode::Hold,
        values: vec![],
    };
    let mut cases = Cases::new(&valid);
    cases.generic(None, None).without_sequence_cases();
    let cases = cases.build();
    let rows = flood(&bus, "recorder", "robot/command", &cases).await;
    print_rows(&rows);
    // The valid messages made by the cases (none was sent whole) plus one sent now, once the
    // recorder's health has counted it as received (it writes every received message before
    // it exits on SIGINT).
    let health = bus.subscribe(&bus.key(topics::HEALTH, &["recorder"])).await;
    let before = lfd_tests::health_until(&health, TIMEOUT, |_| true)
        .await
        .expect("a health message of the recorder")
        .received;
    let key = bus.key(topics::ROBOT_COMMAND, &[]);
    bus.put_bytes(&key, lfd_msg::encode(&valid).expect("encode"))
        .await;
    assert!(
        lfd_tests::health_until(&health, TIMEOUT, |h| h.received > before)
            .await
            .is_some(),
        "the recorder never counted the valid command"
    );
    recorder.signal("INT");
    recorder
        .wait_timeout(TIMEOUT)
        .unwrap_or_else(|| panic!("the recorder did not stop:\n{}", recorder.log()));
    let mut reader =
        lfd_recorder::reader::RecordingReader::open(&file).expect("the recording reads");
    let mut commands = 0;
    while let Some(m) = reader.next_message().expect("a message") {
        if m.channel.key == key {
            commands += 1;
        }
    }
    assert_eq!(commands, 1, "only the valid command is recorded");
}
