//! The services as separate OS processes over zenoh on loopback: a lockstep episode, lockstep
//! determinism, the real-time watchdog, invalid commands, and (once lfd-vision is merged) a
//! peg-in-hole episode through the camera pipeline.

use lfd_msg::health::Health;
use lfd_msg::robot::{ControlMode, RobotCommand, RobotState};
use lfd_msg::sim::{EpisodeAction, EpisodePhase, EpisodeRequest, EpisodeStatus, OutcomeClass};
use lfd_msg::topics;
use lfd_msg::{ClockKind, Header};
use lfd_tests::{ChildProcess, TIMEOUT, TestBus, decode_all, next_msg};
use serde_cbor::Value;
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

/// Runs one lockstep episode of `scene` from `seed` on fresh services; the end status and
/// every robot state of the episode.
async fn lockstep_episode(
    test: &str,
    services: &[(&str, &str, &[&str])],
    seed: u64,
    limit: Duration,
) -> (EpisodeStatus, Vec<RobotState>) {
    let bus = TestBus::open(test).await;
    let states = bus.subscribe(&bus.key(topics::ROBOT_STATE, &[])).await;
    let episodes = bus.subscribe(&bus.key(topics::SIM_EPISODE, &[])).await;
    let mut children: Vec<ChildProcess> = Vec::new();
    for (name, bin, args) in services {
        children.push(bus.start(name, bin, args).await);
    }
    // Start only once the controller knows the simulator's command subscriber (its command
    // publisher is matched): messages sent before a subscriber is known are lost.
    if services.iter().any(|(name, _, _)| *name == "expert") {
        assert!(
            bus.wait_matched("expert", "robot/command", TIMEOUT).await,
            "the expert never saw the simulator's command subscriber"
        );
    }
    let reply = bus.reset(seed);
    let reply = bus.episode(&reply).await.expect("a reset reply");
    let number = reply.status.episode;
    let deadline = Instant::now() + limit;
    let end = loop {
        let left = deadline.saturating_duration_since(Instant::now());
        let st = next_msg::<EpisodeStatus>(&episodes, left)
            .await
            .unwrap_or_else(|| panic!("episode {number} did not end within {limit:?}"));
        if st.episode == number && st.phase == EpisodePhase::Ended {
            break st;
        }
    };
    // The episode's last published state is tick `ticks - 1` (the end is decided in the step
    // after it): every state up to it, once it has arrived.
    let mut began = false;
    let all = lfd_tests::collect_until::<RobotState>(&states, TIMEOUT, |s| {
        began |= s.tick == 0;
        began && s.tick + 1 >= end.ticks
    })
    .await
    .unwrap_or_else(|got| {
        panic!(
            "the last state (tick {}) never came: {} states",
            end.ticks - 1,
            got.len()
        )
    });
    let start = all
        .iter()
        .rposition(|s| s.tick == 0)
        .expect("tick 0 of the episode");
    let of_episode: Vec<RobotState> = all[start..]
        .iter()
        .filter(|s| s.tick <= end.ticks)
        .cloned()
        .collect();
    drop(children);
    (end, of_episode)
}

const OBSTACLE: [(&str, &str, &[&str]); 2] = [
    ("expert", "lfd-expert", &["--task", "obstacle"]),
    ("sim", "lfd-sim", &["--scene", "obstacle", "--lockstep"]),
];

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn lockstep_obstacle_episode_succeeds() {
    let (end, states) =
        lockstep_episode("obstacle_success", &OBSTACLE, 1, Duration::from_secs(120)).await;
    assert_eq!(end.outcome, Some(OutcomeClass::Success), "{end:?}");
    assert!(end.ticks > 100, "{end:?}");
    // The episode ends in the step after the last published state: states 0..ticks-1.
    assert_eq!(
        states.len() as u64,
        end.ticks,
        "one state per tick 0..ticks"
    );
    assert!(states.iter().enumerate().all(|(i, s)| s.tick == i as u64));
}

/// The fields of a state that the simulation determines (not the header's source and seq).
fn physics(s: &RobotState) -> impl PartialEq + std::fmt::Debug {
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<u64>>();
    (
        s.tick,
        s.mode,
        [
            bits(&s.q_rad),
            bits(&s.dq_rad_per_sec),
            bits(&s.tau_newton_metres),
            bits(&s.ee_pos_metres),
            bits(&s.ee_quat_wxyz),
            bits(&s.ee_vel_metres_per_sec),
            bits(&s.ee_angvel_rad_per_sec),
            bits(&s.ee_force_newtons),
            bits(&s.ee_torque_newton_metres),
        ],
        (
            s.command_clamped,
            s.torque_saturated,
            s.at_position_limit,
            s.watchdog_hold,
        ),
        s.header.stamp_ns,
    )
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_lockstep_runs_with_one_seed_give_bit_identical_states() {
    let limit = Duration::from_secs(120);
    let (end_a, a) = lockstep_episode("determinism_a", &OBSTACLE, 3, limit).await;
    let (end_b, b) = lockstep_episode("determinism_b", &OBSTACLE, 3, limit).await;
    assert_eq!(end_a.ticks, end_b.ticks);
    assert_eq!(end_a.outcome, end_b.outcome);
    assert_eq!(a.len(), b.len());
    assert!(a.len() > 100);
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(physics(x), physics(y), "tick {}", x.tick);
    }
}

fn max_abs(v: &[f64]) -> f64 {
    v.iter().fold(0.0, |m, x| m.max(x.abs()))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn realtime_watchdog_holds_the_arm_when_commands_stop() {
    let bus = TestBus::open("watchdog").await;
    let states = bus.subscribe(&bus.key(topics::ROBOT_STATE, &[])).await;
    let _sim = bus
        .start(
            "sim",
            "lfd-sim",
            &["--scene", "obstacle", "--realtime", "--watchdog-ms", "200"],
        )
        .await;
    bus.episode(&bus.reset(1)).await.expect("reset");
    let key = bus.key(topics::ROBOT_COMMAND, &[]);
    // Drive joint 1 for about a second of states.
    let mut last_cmd_tick = 0;
    let mut moving = false;
    for _ in 0..50 {
        let s = next_msg::<RobotState>(&states, Duration::from_secs(5))
            .await
            .expect("a state");
        let cmd = RobotCommand {
            header: Header::new("test", 0, s.header.stamp_ns, ClockKind::Sim),
            tick: s.tick,
            mode: ControlMode::JointVelocity,
            values: vec![0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        };
        bus.put_bytes(&key, lfd_msg::encode(&cmd).unwrap()).await;
        last_cmd_tick = s.tick;
        moving |= s.dq_rad_per_sec[0] > 0.1 && s.mode == ControlMode::JointVelocity;
    }
    assert!(moving, "the arm never moved under the commands");
    // Stop sending: the watchdog holds within 200 ms (10 ticks at 50 Hz) plus a margin.
    let margin_ticks = 10 + 15;
    let mut hold_tick = None;
    let mut after_hold = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(20);
    while Instant::now() < deadline {
        let s = next_msg::<RobotState>(&states, Duration::from_secs(5))
            .await
            .expect("a state");
        if s.tick <= last_cmd_tick {
            continue;
        }
        if hold_tick.is_none() && s.watchdog_hold {
            hold_tick = Some(s.tick);
        }
        if let Some(h) = hold_tick {
            after_hold.push(s.clone());
            if s.tick > h + 50 {
                break;
            }
        } else {
            assert!(
                s.tick <= last_cmd_tick + margin_ticks,
                "no watchdog hold {} ticks after the last command (tick {last_cmd_tick})",
                s.tick - last_cmd_tick
            );
        }
    }
    let h = hold_tick.expect("a watchdog hold");
    assert!(
        h <= last_cmd_tick + margin_ticks,
        "hold at {h}, last command at {last_cmd_tick}"
    );
    let settled: Vec<&RobotState> = after_hold.iter().filter(|s| s.tick >= h + 25).collect();
    assert!(!settled.is_empty());
    for s in settled {
        assert!(s.watchdog_hold, "tick {}: no longer holding", s.tick);
        assert_eq!(s.mode, ControlMode::Hold, "tick {}", s.tick);
        assert!(
            max_abs(&s.dq_rad_per_sec) < 0.02,
            "tick {}: joint velocities {:?} after the watchdog hold at {h}",
            s.tick,
            s.dq_rad_per_sec
        );
    }
}

/// A command's CBOR bytes built by hand (so that NaN and wrong lengths can be sent; `encode`
/// refuses them).
/// Each gets the next sequence number: the simulator rejects a repeated one as replayed.
fn raw_command(tick: u64, mode: &str, values: &[f64]) -> Vec<u8> {
    static SEQ: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(1);
    let seq = SEQ.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let header =
        serde_cbor::value::to_value(Header::new("test", seq, 0, ClockKind::Sim)).expect("header");
    let mut map = BTreeMap::new();
    map.insert(Value::Text("header".into()), header);
    map.insert(Value::Text("tick".into()), Value::Integer(tick as i128));
    map.insert(Value::Text("mode".into()), Value::Text(mode.into()));
    map.insert(
        Value::Text("values".into()),
        Value::Array(values.iter().map(|v| Value::Float(*v)).collect()),
    );
    serde_cbor::to_vec(&Value::Map(map)).expect("cbor")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn invalid_commands_are_rejected_counted_and_do_not_move_the_arm() {
    let bus = TestBus::open("invalid_commands").await;
    let states = bus.subscribe(&bus.key(topics::ROBOT_STATE, &[])).await;
    let health = bus.subscribe(&bus.key(topics::HEALTH, &["sim"])).await;
    let _sim = bus
        .start(
            "sim",
            "lfd-sim",
            &[
                "--scene",
                "obstacle",
                "--lockstep",
                "--lockstep-timeout-ms",
                "30000",
            ],
        )
        .await;
    bus.episode(&bus.reset(1)).await.expect("reset");
    let s0 = next_msg::<RobotState>(&states, TIMEOUT)
        .await
        .expect("state 0");
    assert_eq!(s0.tick, 0);
    let key = bus.key(topics::ROBOT_COMMAND, &[]);
    let nan = [f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    let sent: Vec<(&str, Vec<u8>)> = vec![
        (
            "not a finite number",
            raw_command(0, "joint_velocity", &nan),
        ),
        (
            "takes 7 values",
            raw_command(0, "joint_velocity", &[0.1, 0.1]),
        ),
        (
            "not used in the obstacle scene",
            raw_command(0, "cartesian_force", &[0.0, 0.0, 1.0]),
        ),
        (
            "beyond",
            raw_command(0, "joint_velocity", &[50.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
        ),
        ("cannot decode", vec![0xff, 0x00, 0x13, 0x37]),
        (
            "while waiting for tick 0",
            raw_command(5, "joint_velocity", &[0.5; 7]),
        ),
    ];
    for (_, bytes) in &sent {
        bus.put_bytes(&key, bytes.clone()).await;
    }
    // The health of the simulator counts and explains every one.
    let deadline = Instant::now() + Duration::from_secs(20);
    let h = loop {
        let h = next_msg::<Health>(&health, deadline.saturating_duration_since(Instant::now()))
            .await
            .expect("the simulator's health with every rejection");
        if h.rejected >= sent.len() as u64 {
            break h;
        }
    };
    assert_eq!(h.rejected, sent.len() as u64, "{h:?}");
    assert_eq!(
        h.rejected_by_key.get(&key),
        Some(&(sent.len() as u64)),
        "{h:?}"
    );
    for (why, _) in &sent {
        assert!(
            h.recent_rejections.iter().any(|r| r.reason.contains(why)),
            "no rejection saying `{why}`: {:?}",
            h.recent_rejections
        );
    }
    // None of them advanced the lockstep clock.
    assert!(
        decode_all::<RobotState>(&states).is_empty(),
        "a tick advanced"
    );
    // The sim still runs: a valid hold for tick 0 gives state 1, with the arm where it was.
    let hold = RobotCommand::hold(Header::new("test", 0, 0, ClockKind::Sim), 0);
    bus.put_bytes(&key, lfd_msg::encode(&hold).unwrap()).await;
    let s1 = next_msg::<RobotState>(&states, TIMEOUT)
        .await
        .expect("state 1");
    assert_eq!(s1.tick, 1);
    assert!(!s1.watchdog_hold);
    for j in 0..7 {
        assert!(
            (s1.q_rad[j] - s0.q_rad[j]).abs() < 1e-3,
            "joint {j} moved from {} to {}",
            s0.q_rad[j],
            s1.q_rad[j]
        );
    }
    assert!(
        max_abs(&s1.dq_rad_per_sec) < 0.05,
        "{:?}",
        s1.dq_rad_per_sec
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn lockstep_peg_in_hole_episode_through_lfd_vision() {
    let services: [(&str, &str, &[&str]); 3] = [
        ("vision", "lfd-vision", &["--cameras", "cam1,cam2"]),
        (
            "expert",
            "lfd-expert",
            &["--task", "peg-in-hole", "--wait-pixels"],
        ),
        ("sim", "lfd-sim", &["--scene", "peg-in-hole", "--lockstep"]),
    ];
    let (end, _) = lockstep_episode("peg_in_hole", &services, 1, Duration::from_secs(600)).await;
    assert!(
        matches!(
            end.outcome,
            Some(OutcomeClass::Success | OutcomeClass::SuccessTouch)
        ),
        "{end:?}"
    );
}

/// The fastest tip speed of `states` (m/s).
fn peak_tip_speed<'a>(states: impl Iterator<Item = &'a RobotState>) -> f64 {
    states
        .map(|s| max_abs(&s.ee_vel_metres_per_sec))
        .fold(0.0, f64::max)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_scheduled_push_starts_at_its_episode_time_in_lockstep() {
    let bus = TestBus::open("scheduled_push").await;
    let states = bus.subscribe(&bus.key(topics::ROBOT_STATE, &[])).await;
    let _sim = bus
        .start("sim", "lfd-sim", &["--scene", "obstacle", "--lockstep"])
        .await;
    let mut push = EpisodeRequest::new(bus.header(), EpisodeAction::Push);
    push.force_newtons = Some([0.0, 60.0, 0.0]);
    push.duration_secs = Some(0.1);
    push.at_secs = Some(0.2);
    let refused = bus.episode(&push).await.unwrap_err();
    assert!(refused.contains("running episode"), "{refused}");
    bus.episode(&bus.reset(3)).await.expect("reset");
    let mut too_strong = push.clone();
    too_strong.force_newtons = Some([0.0, 500.0, 0.0]);
    let refused = bus.episode(&too_strong).await.unwrap_err();
    assert!(refused.contains("largest push"), "{refused}");
    bus.episode(&push).await.expect("the push is scheduled");
    // Hold the arm tick by tick (lockstep): the push starts with the step from tick 10
    // (0.2 s at 50 Hz), so the states up to tick 10 are still and tick 11 moves.
    let key = bus.key(topics::ROBOT_COMMAND, &[]);
    let mut seen: Vec<RobotState> = Vec::new();
    while seen.last().is_none_or(|s| s.tick < 20) {
        let s = next_msg::<RobotState>(&states, Duration::from_secs(10))
            .await
            .expect("a state");
        let cmd = RobotCommand {
            header: Header::new("test", 0, s.header.stamp_ns, ClockKind::Sim),
            tick: s.tick,
            mode: ControlMode::Hold,
            values: vec![],
        };
        bus.put_bytes(&key, lfd_msg::encode(&cmd).unwrap()).await;
        seen.push(s);
    }
    let before = peak_tip_speed(seen.iter().filter(|s| s.tick <= 10));
    let after = peak_tip_speed(seen.iter().filter(|s| s.tick == 11));
    assert!(before < 2e-3, "the tip moved before the push: {before} m/s");
    assert!(
        after > 1e-2,
        "the push did not move the tip at tick 11: {after} m/s"
    );
}
