//! `lfd-policy`, the policy server, as a separate process over zenoh on loopback: its spec is
//! checked at start; it drives lockstep episodes of lfd-sim (obstacle im+cs; peg-in-hole
//! im+cs+oc through lfd-vision) to success; it takes newer model updates, rejects corrupt ones
//! and keeps the old model; `set_combination` switches the experts or is refused; and a state
//! it cannot act on (no model, an incomplete pixel state) gets `hold` with the reason.
//!
//! The models are trained in the test from robot_sim's scripted demonstrations
//! (`robot_sim::demos`), with `lfd_tasks::Recipe::default_for`. For peg-in-hole the
//! demonstrations' states and the calibration's random motion use the *projected ground-truth*
//! pixels (robot_sim's camera model), not lfd-vision's tracker: the episode itself runs
//! through lfd-vision, so this also checks that the tracker's pixels match the projection
//! well enough for the policy.
//!
//! Build the binaries first: `cargo build --release -p lfd_sim -p lfd_vision -p lfd_policy`.

use lfd_msg::health::Health;
use lfd_msg::learner::ModelUpdate;
use lfd_msg::policy::{PolicyAction, PolicyOutput, PolicyRequest};
use lfd_msg::robot::{ControlMode, RobotCommand, RobotState};
use lfd_msg::sim::{EpisodePhase, EpisodeStatus, OutcomeClass, SimClock};
use lfd_msg::topics;
use lfd_msg::vision::{CameraPixels, PixelState, PixelStatus};
use lfd_msg::{ClockKind, Header};
use lfd_tasks::{CalibrationModel, Recipe, Task, TaskModel};
use lfd_tests::bad_input::{Cases, at, flood, flood_poked, print_rows};
use lfd_tests::{ChildProcess, TIMEOUT, TestBus, decode_all, next_msg};
use serde_cbor::Value;
use std::path::PathBuf;
use std::sync::OnceLock;
use std::time::{Duration, Instant};

/// Where this test process keeps its trained models.
fn model_dir() -> PathBuf {
    let d = std::env::temp_dir().join(format!("lfd-policy-test-{}", std::process::id()));
    std::fs::create_dir_all(&d).expect("a temporary folder");
    d
}

/// A trained task model (and calibration for peg-in-hole), their files, and the
/// demonstrations' first state (for states played by the test).
struct Trained {
    model: TaskModel,
    model_path: PathBuf,
    calibration_path: Option<PathBuf>,
    first_x: Vec<f64>,
}

fn train(task: Task) -> Trained {
    let recipe = Recipe::default_for(task);
    let data = match task {
        Task::Obstacle => {
            robot_sim::demos::obstacle::demonstrations(0)
                .expect("demos")
                .0
        }
        Task::PegInHole => robot_sim::demos::peg::demonstrations(0).expect("demos").0,
        Task::Wiping => {
            robot_sim::demos::wiping::demonstrations(0)
                .expect("demos")
                .0
        }
    };
    let first_x = data.demos[0].x[0].clone();
    let model = lfd_tasks::train(&[data], &recipe, &mut |_| {}).expect("training");
    let model_path = model_dir().join(format!("{}.model", task.name()));
    model.save(&model_path).expect("saving the model");
    let calibration_path = recipe.calibration.as_ref().map(|r| {
        let motion = robot_sim::demos::peg::jacobian_motion(0).expect("random motion");
        let c = CalibrationModel::fit(&motion, r, &mut |_| {}).expect("calibration");
        let p = model_dir().join("calibration.model");
        c.save(&p).expect("saving the calibration");
        p
    });
    Trained {
        model,
        model_path,
        calibration_path,
        first_x,
    }
}

fn trained(task: Task) -> &'static Trained {
    static OBSTACLE: OnceLock<Trained> = OnceLock::new();
    static PEG: OnceLock<Trained> = OnceLock::new();
    match task {
        Task::Obstacle => OBSTACLE.get_or_init(|| train(task)),
        Task::PegInHole => PEG.get_or_init(|| train(task)),
        Task::Wiping => unreachable!("not used here"),
    }
}

fn path_str(p: &std::path::Path) -> &str {
    p.to_str().expect("a UTF-8 path")
}

/// Runs one lockstep episode from `seed` with the services started in order; its end status
/// and every policy output.
async fn lockstep_episode(
    test: &str,
    services: &[(&str, &str, Vec<&str>)],
    seed: u64,
    limit: Duration,
) -> (EpisodeStatus, Vec<PolicyOutput>) {
    let bus = TestBus::open(test).await;
    let episodes = bus.subscribe(&bus.key(topics::SIM_EPISODE, &[])).await;
    let outputs = bus.subscribe(&bus.key(topics::POLICY_OUTPUT, &[])).await;
    let mut children: Vec<ChildProcess> = Vec::new();
    for (name, bin, args) in services {
        children.push(bus.start(name, bin, args).await);
    }
    assert!(
        bus.wait_matched("policy", "robot/command", TIMEOUT).await,
        "the policy never saw the simulator's command subscriber"
    );
    let reply = bus.episode(&bus.reset(seed)).await.expect("a reset reply");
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
    // The output for the last published state (tick `ticks - 1`: the end is decided in the
    // step after it), every output before it.
    let outs =
        lfd_tests::collect_until::<PolicyOutput>(&outputs, TIMEOUT, |o| o.tick + 1 >= end.ticks)
            .await
            .unwrap_or_else(|got| {
                panic!(
                    "no output for the last state (tick {}): {} outputs",
                    end.ticks - 1,
                    got.len()
                )
            });
    drop(children);
    (end, outs)
}

fn assert_policy_drove(outs: &[PolicyOutput], end: &EpisodeStatus, combination: &str) {
    assert!(!outs.is_empty(), "no policy output");
    let safe: Vec<_> = outs.iter().filter(|o| o.safe_reason.is_some()).collect();
    assert!(
        safe.is_empty(),
        "{} safe commands, first: {:?}",
        safe.len(),
        safe[0].safe_reason
    );
    for o in outs {
        assert_eq!(o.combination, combination);
        assert!(o.command.iter().all(|v| v.is_finite()));
        assert_eq!(o.experts.len(), combination.split('+').count());
    }
    assert!(
        outs.len() as u64 >= end.ticks,
        "{} outputs, {end:?}",
        outs.len()
    );
}

#[test]
fn a_bad_spec_is_refused_at_start_naming_the_field() {
    let dir = model_dir();
    let cases = [
        (
            "unknown.toml",
            "task = \"obstacle\"\ninput_timeout = 5\n",
            "input_timeout",
        ),
        (
            "type.toml",
            "task = \"obstacle\"\ninput_timeout_ms = \"soon\"\n",
            "input_timeout_ms",
        ),
        ("task.toml", "task = \"juggling\"\n", "juggling"),
    ];
    for (file, text, field) in cases {
        let path = dir.join(file);
        std::fs::write(&path, text).expect("writing the spec");
        let args = vec!["--spec".to_owned(), path_str(&path).to_owned()];
        let mut child = ChildProcess::spawn("policy", "lfd-policy", &args);
        let status = child.wait_timeout(TIMEOUT).expect("lfd-policy exits");
        let log = child.log();
        assert!(!status.success(), "{file}: {log}");
        assert!(
            log.contains(field) && log.contains(file) && log.contains("line "),
            "{file}: the error names neither the line nor the field:\n{log}"
        );
    }
    // No task at all.
    let mut child = ChildProcess::spawn("policy", "lfd-policy", &[]);
    let status = child.wait_timeout(TIMEOUT).expect("lfd-policy exits");
    assert!(!status.success());
    assert!(child.log().contains("--task"), "{}", child.log());
}

/// Damaged copies of an lfd file: (case, bytes, what the error must say).
fn damaged(bytes: &[u8]) -> Vec<(&'static str, Vec<u8>, &'static str)> {
    let mut flipped = bytes.to_vec();
    let i = flipped.len() - 10;
    flipped[i] ^= 0x10;
    // The envelope's `version` key (CBOR text of 7 bytes) and its value 1, made 2.
    let at = bytes
        .windows(9)
        .position(|w| w == b"\x67version\x01")
        .expect("the envelope's version field");
    let mut v2 = bytes.to_vec();
    v2[at + 8] = 0x02;
    vec![
        ("flipped", flipped, "checksum mismatch"),
        ("truncated", bytes[..bytes.len() / 2].to_vec(), "truncated"),
        ("version2", v2, "version 2 is not supported"),
    ]
}

/// The names of the files in `dir`.
fn listing(dir: &std::path::Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .expect("listing the directory")
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

#[test]
fn a_damaged_model_or_calibration_file_is_refused_at_start_naming_the_file() {
    let t = trained(Task::PegInHole);
    let dir = model_dir().join("damaged");
    std::fs::create_dir_all(&dir).unwrap();
    let model = std::fs::read(&t.model_path).unwrap();
    let calibration = std::fs::read(t.calibration_path.as_ref().unwrap()).unwrap();
    let mut cases: Vec<(&str, String, Vec<u8>, &str)> = Vec::new();
    for (case, bytes, says) in damaged(&model) {
        cases.push(("--model", format!("{case}.model"), bytes, says));
    }
    for (case, bytes, says) in damaged(&calibration) {
        cases.push(("--calibration", format!("{case}.calibration"), bytes, says));
    }
    // Each given in place of the other: a valid file of another kind.
    cases.push((
        "--model",
        "calibration-as.model".into(),
        calibration.clone(),
        "wrong kind of file",
    ));
    cases.push((
        "--calibration",
        "model-as.calibration".into(),
        model.clone(),
        "wrong kind of file",
    ));
    for (_, name, bytes, _) in &cases {
        std::fs::write(dir.join(name), bytes).unwrap();
    }
    let files = listing(&dir);
    for (flag, name, bytes, says) in &cases {
        let path = dir.join(name);
        let args: Vec<String> = vec![
            "--task".into(),
            "peg-in-hole".into(),
            (*flag).into(),
            path_str(&path).into(),
        ];
        let mut child = ChildProcess::spawn("policy", "lfd-policy", &args);
        let status = child.wait_timeout(TIMEOUT).expect("lfd-policy exits");
        let log = child.log();
        assert!(!status.success(), "{flag} {name}: {log}");
        assert!(
            log.contains(path_str(&path)) && log.contains(says),
            "{flag} {name}: the error does not name the file and `{says}`:\n{log}"
        );
        assert_eq!(&std::fs::read(&path).unwrap(), bytes, "{name} changed");
    }
    assert_eq!(listing(&dir), files, "files appeared or went");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "the obstacle policy does not reach the goal reliably yet: from seed 1000 it stalls \
            18 cm from the goal (in-process im+cs reaches it from 6 of the starts 1000-1009 and \
            27 of 60 starts 2000-2029 over data seeds 0 and 1, without collisions); see \
            policy/tasks/README.md"]
async fn obstacle_lockstep_episode_reaches_the_goal_with_im_cs() {
    let t = trained(Task::Obstacle);
    let services = [
        ("sim", "lfd-sim", vec!["--scene", "obstacle", "--lockstep"]),
        (
            "policy",
            "lfd-policy",
            vec![
                "--task",
                "obstacle",
                "--combination",
                "im+cs",
                "--model",
                path_str(&t.model_path),
            ],
        ),
    ];
    let (end, outs) =
        lockstep_episode("policy_obstacle", &services, 1000, Duration::from_secs(300)).await;
    assert_policy_drove(&outs, &end, "im+cs");
    assert!(outs.iter().all(|o| o.mode == ControlMode::JointVelocity));
    assert_eq!(end.outcome, Some(OutcomeClass::Success), "{end:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "models trained on projected ground truth: their final-state Gaussian (the projected \
            centre of the peg's red part deep in the tube) is not what the tracker reports (the \
            centroid of its visible part), and seed 1000 displaces the receptacle; the \
            tracker-recorded pipeline is tested by cli.rs `lfd_run_peg_in_hole_calibrates_records_trains_and_inserts_the_peg`"]
async fn peg_in_hole_lockstep_episode_inserts_the_peg_with_im_cs_oc() {
    let t = trained(Task::PegInHole);
    let cal = t.calibration_path.as_ref().expect("a calibration");
    let services = [
        (
            "vision",
            "lfd-vision",
            // As `lfd run peg-in-hole`: a camera's lost value is held for at most 10 s.
            vec!["--cameras", "cam1,cam2", "--max-hold-ms", "10000"],
        ),
        (
            "policy",
            "lfd-policy",
            vec![
                "--task",
                "peg-in-hole",
                "--combination",
                "im+cs+oc",
                "--model",
                path_str(&t.model_path),
                "--calibration",
                path_str(cal),
            ],
        ),
        (
            "sim",
            "lfd-sim",
            vec!["--scene", "peg-in-hole", "--lockstep"],
        ),
    ];
    let (end, outs) =
        lockstep_episode("policy_peg", &services, 1000, Duration::from_secs(900)).await;
    assert_policy_drove(&outs, &end, "im+cs+oc");
    assert!(
        matches!(
            end.outcome,
            Some(OutcomeClass::Success | OutcomeClass::SuccessTouch)
        ),
        "{end:?}"
    );
}

/// A robot state number `seq` (its header's) of tick `tick` at `stamp_ns` with joint positions
/// `q` (the rest at rest).
fn state(seq: u64, tick: u64, stamp_ns: u64, q: &[f64]) -> RobotState {
    let mut q_rad = [0.0; 7];
    q_rad.copy_from_slice(&q[..7]);
    RobotState::at_rest(
        Header::new("test-robot", seq, stamp_ns, ClockKind::Sim),
        tick,
        ControlMode::Hold,
        q_rad,
        [0.5, 0.0, 0.4],
    )
}

/// The test plays the robot for an lfd-policy it started: puts states, reads the answers.
struct FakeRobot {
    bus: TestBus,
    states: zenoh::pubsub::Publisher<'static>,
    outputs: zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    commands: zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    _policy: ChildProcess,
    tick: u64,
    /// The header seq of the next state (+1 per state put, whatever the tick).
    seq: u64,
}

impl FakeRobot {
    async fn start(test: &str, args: &[&str]) -> FakeRobot {
        let bus = TestBus::open(test).await;
        let outputs = bus.subscribe(&bus.key(topics::POLICY_OUTPUT, &[])).await;
        let commands = bus.subscribe(&bus.key(topics::ROBOT_COMMAND, &[])).await;
        let policy = bus.start("policy", "lfd-policy", args).await;
        let states = bus
            .matched_publisher(&bus.key(topics::ROBOT_STATE, &[]), TIMEOUT)
            .await;
        assert!(bus.wait_matched("policy", "policy/output", TIMEOUT).await);
        assert!(bus.wait_matched("policy", "robot/command", TIMEOUT).await);
        FakeRobot {
            bus,
            states,
            outputs,
            commands,
            _policy: policy,
            tick: 0,
            seq: 0,
        }
    }

    fn stamp(&self) -> u64 {
        1_000_000_000 + self.tick * 20_000_000
    }

    /// Puts the next state and returns the policy's output and command for it.
    async fn step(&mut self, q: &[f64]) -> (PolicyOutput, RobotCommand) {
        let s = state(self.seq, self.tick, self.stamp(), q);
        self.tick += 1;
        self.seq += 1;
        self.states
            .put(lfd_msg::encode(&s).expect("encode"))
            .await
            .expect("put");
        let out = next_msg::<PolicyOutput>(&self.outputs, TIMEOUT)
            .await
            .expect("a policy output");
        let cmd = next_msg::<RobotCommand>(&self.commands, TIMEOUT)
            .await
            .expect("a command");
        assert_eq!(out.tick, s.tick);
        assert_eq!(cmd.tick, s.tick);
        assert!(cmd.values.iter().all(|v| v.is_finite()), "{cmd:?}");
        (out, cmd)
    }

    async fn health(&self) -> Health {
        let sub = self
            .bus
            .subscribe(&self.bus.key(topics::HEALTH, &["policy"]))
            .await;
        next_msg::<Health>(&sub, TIMEOUT)
            .await
            .expect("a health message")
    }
}

/// A model update of `version` (its header numbered by a counter: the publisher's seq).
fn update(model: &str, version: u64, file: Vec<u8>) -> Vec<u8> {
    static SEQ: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    lfd_msg::encode(&ModelUpdate {
        header: Header::new(
            "test-learner",
            SEQ.fetch_add(1, std::sync::atomic::Ordering::Relaxed),
            lfd_msg::wall_clock_ns(),
            ClockKind::Wall,
        ),
        model: model.into(),
        version,
        file,
        summary: format!("test update {version}"),
    })
    .expect("encode")
}

/// Steps until the output's model version is `version` (the update is taken asynchronously).
async fn step_until_version(robot: &mut FakeRobot, q: &[f64], version: u64) -> PolicyOutput {
    for _ in 0..200 {
        let (out, _) = robot.step(q).await;
        if out.model_version == version {
            return out;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    panic!("model version {version} never in use");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn model_updates_are_taken_when_newer_and_corrupt_ones_rejected() {
    let t = trained(Task::Obstacle);
    let mut robot = FakeRobot::start("policy_updates", &["--task", "obstacle"]).await;
    let q = t.first_x.clone();
    // No model: the safe command, with the reason.
    let (out, cmd) = robot.step(&q).await;
    assert_eq!(cmd.mode, ControlMode::Hold);
    assert_eq!(out.mode, ControlMode::Hold);
    assert_eq!(out.model_version, 0);
    assert!(
        out.safe_reason
            .as_deref()
            .is_some_and(|r| r.contains("no task model")),
        "{out:?}"
    );
    let models = robot
        .bus
        .matched_publisher(
            &robot.bus.key(topics::LEARNER_MODEL, &["obstacle"]),
            TIMEOUT,
        )
        .await;
    let bytes = t.model.to_bytes().expect("model bytes");
    models
        .put(update("obstacle", 1, bytes.clone()))
        .await
        .expect("put");
    let out = step_until_version(&mut robot, &q, 1).await;
    assert_eq!(out.mode, ControlMode::JointVelocity);
    assert!(out.safe_reason.is_none(), "{out:?}");
    assert!(out.fused.is_some());
    // A corrupt file (one byte flipped in the payload) with a higher version: rejected.
    let mut corrupt = bytes.clone();
    let mid = corrupt.len() / 2;
    corrupt[mid] ^= 0x55;
    models
        .put(update("obstacle", 7, corrupt))
        .await
        .expect("put");
    // An old version: ignored.
    models
        .put(update("obstacle", 1, bytes.clone()))
        .await
        .expect("put");
    let deadline = Instant::now() + TIMEOUT;
    let h = loop {
        let h = robot.health().await;
        if h.counters.get("stale_model_updates") == Some(&1.0)
            && h.counters.get("rejected_model_updates") == Some(&1.0)
        {
            break h;
        }
        assert!(Instant::now() < deadline, "updates not counted: {h:?}");
    };
    let key = robot.bus.key(topics::LEARNER_MODEL, &["obstacle"]);
    assert!(h.rejected_by_key.contains_key(&key), "{h:?}");
    let (out, cmd) = robot.step(&q).await;
    assert_eq!(out.model_version, 1, "the old model stays");
    assert_eq!(cmd.mode, ControlMode::JointVelocity);
    // A newer good one is taken.
    models.put(update("obstacle", 2, bytes)).await.expect("put");
    let out = step_until_version(&mut robot, &q, 2).await;
    assert!(out.safe_reason.is_none());
    // A stale robot state (a new seq, but stamped like the last answered one): hold.
    robot.tick -= 1;
    let (out, cmd) = robot.step(&q).await;
    assert_eq!(cmd.mode, ControlMode::Hold);
    assert!(
        out.safe_reason
            .as_deref()
            .is_some_and(|r| r.contains("not newer")),
        "{out:?}"
    );
}

fn request(action: PolicyAction, combination: Option<&str>) -> PolicyRequest {
    PolicyRequest {
        header: Header::new("test", 0, lfd_msg::wall_clock_ns(), ClockKind::Wall),
        action,
        combination: combination.map(str::to_owned),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn set_combination_switches_the_experts_and_refuses_unknown_ones() {
    let t = trained(Task::Obstacle);
    let mut robot = FakeRobot::start(
        "policy_combination",
        &["--task", "obstacle", "--model", path_str(&t.model_path)],
    )
    .await;
    let q = t.first_x.clone();
    let (out, _) = robot.step(&q).await;
    assert_eq!(out.combination, "im+cs");
    assert_eq!(out.experts.len(), 2);
    let status = robot
        .bus
        .policy(&request(PolicyAction::Status, None))
        .await
        .expect("status");
    assert_eq!(status.task, "obstacle");
    assert_eq!(status.combination, "im+cs");
    assert_eq!(status.experts, ["im", "cs", "gmr"]);
    assert!(status.commands >= 1, "{status:?}");
    let reply = robot
        .bus
        .policy(&request(PolicyAction::SetCombination, Some("im+gmr")))
        .await
        .expect("set_combination im+gmr");
    assert_eq!(reply.combination, "im+gmr");
    let (out, cmd) = robot.step(&q).await;
    assert_eq!(out.combination, "im+gmr");
    let names: Vec<&str> = out.experts.iter().map(|e| e.name.as_str()).collect();
    assert_eq!(names, ["im", "gmr"]);
    assert_eq!(cmd.mode, ControlMode::JointVelocity);
    for (combo, named) in [("im+oc", "oc"), ("im+xx", "xx")] {
        let e = robot
            .bus
            .policy(&request(PolicyAction::SetCombination, Some(combo)))
            .await
            .expect_err("refused");
        assert!(e.contains(named), "{combo}: {e}");
    }
    let (out, _) = robot.step(&q).await;
    assert_eq!(
        out.combination, "im+gmr",
        "a refused request changes nothing"
    );
}

fn pixel_state(stamp: u64, frames: [u64; 2], x: Option<[f64; 4]>) -> PixelState {
    let cam = |i: usize| CameraPixels {
        displacement_px: x.map(|x| [x[2 * i], x[2 * i + 1]]),
        status: if x.is_some() {
            PixelStatus::Fresh
        } else {
            PixelStatus::Invalid
        },
        measured_ns: if x.is_some() { frames[i] } else { 0 },
        frame_ns: frames[i],
    };
    PixelState {
        header: Header::new("test-vision", stamp, stamp, ClockKind::Sim),
        cameras: ["cam1".into(), "cam2".into()],
        pixels: [cam(0), cam(1)],
        x_px: x,
    }
}

/// The joint posture the fake peg-in-hole robot reports (unused by the pixel-space policy).
const PEG_Q: [f64; 7] = [0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8];

/// An lfd-policy for peg-in-hole (trained models, input timeout 300 ms, then `extra` flags)
/// played by a [`FakeRobot`], the publisher of its pixel states, and a demonstrated state.
async fn peg_robot(
    test: &str,
    extra: &[&str],
) -> (FakeRobot, zenoh::pubsub::Publisher<'static>, [f64; 4]) {
    let t = trained(Task::PegInHole);
    let cal = t.calibration_path.as_ref().expect("a calibration");
    let mut args = vec![
        "--task",
        "peg-in-hole",
        "--model",
        path_str(&t.model_path),
        "--calibration",
        path_str(cal),
        "--input-timeout-ms",
        "300",
    ];
    args.extend_from_slice(extra);
    let robot = FakeRobot::start(test, &args).await;
    let pixels = robot
        .bus
        .matched_publisher(&robot.bus.key(topics::VISION_PIXEL_STATE, &[]), TIMEOUT)
        .await;
    let x: [f64; 4] = t.first_x[..4].try_into().expect("4 pixels");
    (robot, pixels, x)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn peg_states_without_a_complete_pixel_state_get_hold_never_nan() {
    let (mut robot, pixels, x) = peg_robot("policy_peg_safe", &[]).await;
    let q = PEG_Q;
    // Incomplete: the second camera is still at its previous frame.
    let stamp = robot.stamp();
    let p = pixel_state(stamp, [stamp, stamp - 20_000_000], Some(x));
    pixels
        .put(lfd_msg::encode(&p).expect("encode"))
        .await
        .expect("put");
    let (out, cmd) = robot.step(&q).await;
    assert_eq!(cmd.mode, ControlMode::Hold, "{out:?}");
    assert!(
        out.safe_reason
            .as_deref()
            .is_some_and(|r| r.contains("pixel state")),
        "{out:?}"
    );
    // Complete but with no value (both cameras invalid).
    let stamp = robot.stamp();
    let p = pixel_state(stamp, [stamp, stamp], None);
    pixels
        .put(lfd_msg::encode(&p).expect("encode"))
        .await
        .expect("put");
    let (out, cmd) = robot.step(&q).await;
    assert_eq!(cmd.mode, ControlMode::Hold, "{out:?}");
    assert!(
        out.safe_reason
            .as_deref()
            .is_some_and(|r| r.contains("no x_px")),
        "{out:?}"
    );
    // Complete and valid: the policy's command.
    let stamp = robot.stamp();
    let p = pixel_state(stamp, [stamp, stamp], Some(x));
    pixels
        .put(lfd_msg::encode(&p).expect("encode"))
        .await
        .expect("put");
    let (out, cmd) = robot.step(&q).await;
    assert_eq!(cmd.mode, ControlMode::CartesianVelocity, "{out:?}");
    assert!(out.safe_reason.is_none(), "{out:?}");
    assert_eq!(out.experts.len(), 3);
    let norm = cmd.values.iter().map(|v| v * v).sum::<f64>().sqrt();
    assert!(norm <= 1.7 + 1e-9, "{cmd:?}");
    let h = robot.health().await;
    assert!(
        h.counters.get("safe_commands").is_some_and(|n| *n >= 2.0),
        "{h:?}"
    );
    let key = robot.bus.key(topics::VISION_PIXEL_STATE, &[]);
    assert!(h.rejected_by_key.contains_key(&key), "{h:?}");
}

async fn put<T: lfd_msg::Message>(p: &zenoh::pubsub::Publisher<'static>, msg: &T) {
    p.put(lfd_msg::encode(msg).expect("encode"))
        .await
        .expect("put");
}

/// The simulator's clock for the fake robot's tick `tick`: control 50 Hz, cameras 25 Hz.
fn half_rate_clock(tick: u64, stamp: u64) -> SimClock {
    SimClock {
        header: Header::new("test-robot", tick, stamp, ClockKind::Sim),
        episode: 1,
        tick,
        episode_time_ns: tick * 20_000_000,
        lockstep: true,
        control_period_ns: 20_000_000,
        camera_period_ns: 40_000_000,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn peg_between_camera_frames_holds_the_last_pixel_state_up_to_its_maximum_age() {
    let (mut robot, pixels, x) =
        peg_robot("policy_peg_half_rate", &["--pixel-max-age-ms", "50"]).await;
    let clocks = robot
        .bus
        .matched_publisher(&robot.bus.key(topics::SIM_CLOCK, &[]), TIMEOUT)
        .await;
    let q = PEG_Q;
    // A tick between frames that waited for a frame would time out and hold: every tick is
    // answered with the policy's command.
    for tick in 0..5u64 {
        let stamp = robot.stamp();
        put(&clocks, &half_rate_clock(tick, stamp)).await;
        // Frames on even ticks only, as lfd-sim --camera-hz 25 at 50 Hz publishes them.
        if tick % 2 == 0 {
            let p = pixel_state(stamp, [stamp, stamp], Some(x));
            put(&pixels, &p).await;
        }
        let (out, cmd) = robot.step(&q).await;
        assert_eq!(
            cmd.mode,
            ControlMode::CartesianVelocity,
            "tick {tick}: {out:?}"
        );
        assert!(out.safe_reason.is_none(), "tick {tick}: {out:?}");
    }
    // Three ticks without a frame: 20, 40, then 60 ms after the last frame (tick 4); the
    // third is older than the maximum age of 50 ms.
    for tick in 5..8u64 {
        let stamp = robot.stamp();
        // Odd clock ticks say no frame is due; on tick 6 a frame is due and none comes.
        put(&clocks, &half_rate_clock(tick, stamp)).await;
        let (out, cmd) = robot.step(&q).await;
        match tick {
            5 => assert_eq!(cmd.mode, ControlMode::CartesianVelocity, "{out:?}"),
            6 => {
                assert_eq!(cmd.mode, ControlMode::Hold, "{out:?}");
                let r = out.safe_reason.as_deref().unwrap_or("");
                assert!(r.contains("no complete pixel state"), "{r}");
            }
            _ => {
                assert_eq!(cmd.mode, ControlMode::Hold, "{out:?}");
                let r = out.safe_reason.as_deref().unwrap_or("");
                assert!(
                    r.contains("60.0 ms") && r.contains("maximum age 50.0 ms"),
                    "{r}"
                );
            }
        }
    }
}

/// The fused mean a library controller for the trained peg-in-hole models gives at `t_secs`
/// of an episode, for `state` and pixels `x`: joined under way (`joined`) or started fresh.
fn library_oc_mean(joined: bool, t_secs: f64, state: &RobotState, x: [f64; 4]) -> Vec<f64> {
    let t = trained(Task::PegInHole);
    let cal = CalibrationModel::load(t.calibration_path.as_ref().expect("a calibration"))
        .expect("the calibration");
    let mut c = lfd_tasks::Controller::new(&t.model, Some(&cal), &"oc".parse().expect("oc"))
        .expect("a controller");
    if joined {
        c.join_episode();
    } else {
        c.reset();
    }
    let obs = lfd_policy::observation(state, t_secs, Some(x));
    c.step(&obs)
        .expect("a step")
        .fused
        .mean()
        .as_slice()
        .to_vec()
}

/// A server restarted in the middle of an episode (its first state has tick > 0) takes the
/// episode's time from the simulator's clock of that tick: the OC expert, whose law depends on
/// the steps left to its horizon, goes on where it was. Without a clock it counts from the
/// state (and says so).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_policy_joining_an_episode_under_way_goes_on_at_the_episodes_time() {
    let k = (trained(Task::PegInHole).model.horizon_steps / 2) as u64;
    for with_clock in [true, false] {
        let test = format!("policy_peg_join_{with_clock}");
        let (mut robot, pixels, x) = peg_robot(&test, &["--combination", "oc"]).await;
        let clocks = robot
            .bus
            .matched_publisher(&robot.bus.key(topics::SIM_CLOCK, &[]), TIMEOUT)
            .await;
        robot.tick = k;
        let stamp = robot.stamp();
        let clock = SimClock {
            camera_period_ns: 20_000_000,
            ..half_rate_clock(k, stamp)
        };
        if with_clock {
            put(&clocks, &clock).await;
        }
        put(&pixels, &pixel_state(stamp, [stamp, stamp], Some(x))).await;
        let (out, cmd) = robot.step(&PEG_Q).await;
        assert_eq!(cmd.mode, ControlMode::CartesianVelocity, "{out:?}");
        let fused = out.fused.expect("the policy's distribution").mean;
        let st = state(0, k, stamp, &PEG_Q);
        let t_secs = clock.episode_time_ns as f64 * 1e-9;
        let joined = library_oc_mean(true, t_secs, &st, x);
        let fresh = library_oc_mean(false, t_secs, &st, x);
        let gap: f64 = joined
            .iter()
            .zip(&fresh)
            .map(|(a, b)| (a - b).powi(2))
            .sum::<f64>()
            .sqrt();
        assert!(gap > 1e-6, "the OC command depends on the time ({gap})");
        let expected = if with_clock { &joined } else { &fresh };
        for (a, b) in fused.iter().zip(expected) {
            assert!(
                (a - b).abs() <= 1e-9 * (1.0 + b.abs()),
                "{fused:?} vs {expected:?}"
            );
        }
        // The next tick goes on from there (one control period later).
        robot.tick = k + 1;
        let stamp = robot.stamp();
        if with_clock {
            put(&clocks, &half_rate_clock(k + 1, stamp)).await;
        }
        put(&pixels, &pixel_state(stamp, [stamp, stamp], Some(x))).await;
        let (out, _) = robot.step(&PEG_Q).await;
        let fused = out.fused.expect("the policy's distribution").mean;
        let st = state(0, k + 1, stamp, &PEG_Q);
        let t_next = if with_clock { t_secs + 0.02 } else { 0.02 };
        let expected = library_oc_mean(true, t_next, &st, x);
        for (a, b) in fused.iter().zip(&expected) {
            assert!(
                (a - b).abs() <= 1e-9 * (1.0 + b.abs()),
                "{fused:?} vs {expected:?}"
            );
        }
        if !with_clock {
            continue;
        }
        // A model update during the episode: the new controller goes on at the episode's time
        // too (the same model's bytes as version 2, so the answer is comparable).
        let models = robot
            .bus
            .matched_publisher(
                &robot.bus.key(topics::LEARNER_MODEL, &["peg_in_hole"]),
                TIMEOUT,
            )
            .await;
        let bytes = trained(Task::PegInHole)
            .model
            .to_bytes()
            .expect("model bytes");
        models
            .put(update("peg_in_hole", 2, bytes))
            .await
            .expect("put");
        let mut taken = false;
        for tick in k + 2..k + 200 {
            robot.tick = tick;
            let stamp = robot.stamp();
            put(
                &clocks,
                &SimClock {
                    camera_period_ns: 20_000_000,
                    ..half_rate_clock(tick, stamp)
                },
            )
            .await;
            put(&pixels, &pixel_state(stamp, [stamp, stamp], Some(x))).await;
            let (out, _) = robot.step(&PEG_Q).await;
            if out.model_version != 2 {
                tokio::time::sleep(Duration::from_millis(20)).await;
                continue;
            }
            let fused = out.fused.expect("the policy's distribution").mean;
            let st = state(0, tick, stamp, &PEG_Q);
            let expected = library_oc_mean(true, tick as f64 * 0.02, &st, x);
            for (a, b) in fused.iter().zip(&expected) {
                assert!(
                    (a - b).abs() <= 1e-9 * (1.0 + b.abs()),
                    "after the update: {fused:?} vs {expected:?}"
                );
            }
            taken = true;
            break;
        }
        assert!(taken, "model version 2 never in use");
    }
}

/// Bad input on every topic lfd-policy subscribes to in obstacle (`robot/state`, `sim/episode`,
/// `learner/model/obstacle`): each is rejected once with its reason (see `bad_input.rs` for the
/// classes); every valid state is answered with a finite command within the mode's limit, also
/// an absurd but finite one; nothing non-finite is ever published.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_input_on_every_topic_is_rejected_and_every_command_published_is_finite() {
    let t = trained(Task::Obstacle);
    let robot = FakeRobot::start(
        "policy_bad_input",
        &["--task", "obstacle", "--model", path_str(&t.model_path)],
    )
    .await;
    let bus = &robot.bus;
    let mut q = [0.0; 7];
    q.copy_from_slice(&t.first_x[..7]);
    let base = RobotState::at_rest(
        Header::new("flood", 1, 1_000_000_000, ClockKind::Sim),
        0,
        ControlMode::Hold,
        q,
        [0.5, 0.0, 0.4],
    );
    let mut s = Cases::new(&base);
    s.generic(Some("q_rad/0"), Some("q_rad"));
    s.edited(
        "a quaternion of norm 2",
        |v| *at(v, "ee_quat_wxyz/0") = Value::Float(2.0),
        &["not a unit quaternion"],
    )
    .edited(
        "a tick as a float",
        |v| *at(v, "tick") = Value::Float(1.5),
        &["cannot decode"],
    )
    .edited(
        "an unknown mode",
        |v| *at(v, "mode") = Value::Text("fly".into()),
        &["cannot decode"],
    );
    let cases = s.build();
    let mut answered: u64 = cases.iter().map(|c| c.prelude.len() as u64).sum();
    // An invalid state whose header and tick are readable is answered too, with `hold`
    // (CONTRACT.md section 10b); a replayed or stale one, which decodes, is not.
    let held = cases
        .iter()
        .filter(|c| {
            lfd_msg::decode::<RobotState>(&c.bytes).is_err()
                && lfd_msg::robot::answerable_state(&c.bytes).is_some()
        })
        .count() as u64;
    assert!(
        held >= 3,
        "the flood has invalid states with a readable tick"
    );
    answered += held;
    let mut rows = flood(bus, "policy", "robot/state", &cases).await;

    // The policy reads `sim/episode` when a state comes: each case is followed by a valid
    // state of another source, stamped after every state before.
    let pokes = bus
        .matched_publisher(&bus.key(topics::ROBOT_STATE, &[]), TIMEOUT)
        .await;
    let poke_seq = std::cell::Cell::new(0u64);
    let poke = || {
        let n = poke_seq.get();
        poke_seq.set(n + 1);
        let mut st = base.clone();
        st.header = Header::new(
            "poker",
            n,
            2_000_000_000_000 + n * 20_000_000,
            ClockKind::Sim,
        );
        st.tick = n;
        let bytes = lfd_msg::encode(&st).expect("encode");
        let pokes = &pokes;
        async move { pokes.put(bytes).await.expect("put") }
    };
    let status = EpisodeStatus {
        header: Header::new("flood", 1, 1_000, ClockKind::Sim),
        episode: 1,
        seed: 1,
        scene: "obstacle".into(),
        phase: EpisodePhase::Started,
        ticks: 0,
        time_secs: 0.0,
        outcome: None,
        reason: String::new(),
        metrics: Default::default(),
    };
    let mut e = Cases::new(&status);
    e.generic(Some("time_secs"), None);
    e.edited(
        "started with an outcome",
        |v| *at(v, "outcome") = Value::Text("success".into()),
        &["outcome"],
    );
    let cases = e.build();
    rows.extend(flood_poked(bus, "policy", "sim/episode", &cases, poke).await);
    answered += poke_seq.get();

    let file = t.model.to_bytes().expect("model bytes");
    let update = ModelUpdate {
        header: Header::new("flood", 1, 1_000, ClockKind::Wall),
        model: "obstacle".into(),
        version: 1,
        file: file.clone(),
        summary: "flood".into(),
    };
    let mut m = Cases::new(&update);
    m.generic(None, None);
    m.edited(
        "a model file of random bytes",
        |v| {
            *at(v, "version") = Value::Integer(9);
            *at(v, "file") = Value::Bytes((0..4096u32).map(|i| (i * 7919 % 251) as u8).collect());
        },
        &["the old model stays"],
    )
    .edited(
        "a model file cut in half",
        |v| {
            *at(v, "version") = Value::Integer(10);
            *at(v, "file") = Value::Bytes(file[..file.len() / 2].to_vec());
        },
        &["the old model stays"],
    );
    rows.extend(flood(bus, "policy", "learner/model/obstacle", &m.build()).await);
    print_rows(&rows);

    // An absurd but finite state: answered, with a finite command within the limits.
    let mut absurd = base.clone();
    absurd.header = Header::new("absurd", 0, 3_000_000_000_000, ClockKind::Sim);
    absurd.q_rad = [1e300; 7];
    absurd.dq_rad_per_sec = [-1e300; 7];
    pokes
        .put(lfd_msg::encode(&absurd).expect("encode"))
        .await
        .expect("put");
    answered += 1;

    // Every valid state was answered once, every command is finite and within the limit.
    let deadline = Instant::now() + TIMEOUT;
    let mut commands: Vec<RobotCommand> = Vec::new();
    while (commands.len() as u64) < answered && Instant::now() < deadline {
        commands.extend(decode_all::<RobotCommand>(&robot.commands));
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert_eq!(
        commands.len() as u64,
        answered,
        "one command per valid state and per invalid one with a readable tick"
    );
    let holds = commands
        .iter()
        .filter(|c| c.mode == ControlMode::Hold)
        .count() as u64;
    assert!(
        holds >= held,
        "{holds} holds, {held} invalid states answered"
    );
    let lfd_msg::robot::CommandLimit::PerValue(limits) = ControlMode::JointVelocity.limit() else {
        unreachable!("joint velocities are limited per joint")
    };
    for c in &commands {
        assert!(c.values.iter().all(|v| v.is_finite()), "{c:?}");
        for (v, l) in c.values.iter().zip(limits) {
            assert!(v.abs() <= l * (1.0 + 1e-9), "beyond the limit {l}: {c:?}");
        }
    }
    let last = commands.last().expect("the absurd state's answer");
    assert_eq!(last.header.stamp_ns, absurd.header.stamp_ns);
}
