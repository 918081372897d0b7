//! `lfd run --robot external` and `--cameras external` against drivers written from
//! `deploy/CONTRACT.md` alone (`deploy/drivers/`), the contract's driver tables checked
//! against the simulator, and a Python zenoh client decoding every topic of a running system
//! against the contract's message tables (`tests/python/contract_topics.py`).
//!
//! The Python tests need `deploy/python-env.sh` (eclipse-zenoh 1.10.2 and cbor2 in a venv).

use lfd_msg::health::Health;
use lfd_msg::robot::RobotState;
use lfd_msg::sim::{EpisodePhase, EpisodeStatus, OutcomeClass};
use lfd_msg::topics;
use lfd_tests::{
    ChildProcess, Endpoints, TIMEOUT, TestBus, decode_all, run_lfd, temp_dir, unique_prefix,
};
use std::process::Command;
use std::time::{Duration, Instant};

mod common;
use common::drivers::{contract, driver_path, obstacle_cache, python, repo};

/// The rows `| seed | q, q, ... |` of the contract's start-posture table.
fn contract_postures() -> Vec<(u64, Vec<f64>)> {
    let doc = contract();
    let start = doc
        .find("| seed | `q_rad` |")
        .expect("CONTRACT.md section 14 has the start-posture table");
    doc[start..]
        .lines()
        .skip(2)
        .take_while(|l| l.starts_with('|'))
        .map(|l| {
            let cells: Vec<&str> = l.split('|').map(str::trim).collect();
            let seed = cells[1].parse().expect("a seed");
            let q = cells[2]
                .split(',')
                .map(|v| v.trim().parse().expect("a number"))
                .collect();
            (seed, q)
        })
        .collect()
}

#[test]
fn the_contract_start_postures_are_the_simulator_s_and_the_driver_s() {
    let rows = contract_postures();
    assert_eq!(
        rows.iter().map(|r| r.0).collect::<Vec<_>>(),
        (1..=30).collect::<Vec<_>>()
    );
    for (seed, q) in &rows {
        let sim =
            robot_sim::episodes::start_posture(robot_sim::scenes::Scene::ObstacleNavigation, *seed)
                .expect("a start posture");
        // Exactly: the table's decimals parse back to the simulator's doubles.
        assert_eq!(q.as_slice(), sim.as_slice(), "seed {seed}");
    }
    // The driver's table is the contract's.
    let out = Command::new(python())
        .args(["-c", "import sys, json; sys.path.insert(0, sys.argv[1]); import kinematic_robot as k; print(json.dumps(k.START_POSTURES))"])
        .arg(repo().join("deploy/drivers"))
        .output()
        .expect("python");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let table: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    for (seed, q) in &rows {
        let row: Vec<f64> = table[seed.to_string()]
            .as_array()
            .unwrap_or_else(|| panic!("the driver has no posture for seed {seed}"))
            .iter()
            .map(|v| v.as_f64().expect("a number"))
            .collect();
        assert_eq!(
            &row, q,
            "seed {seed}: the driver's posture is not the contract's"
        );
    }
}

/// The contract's kinematics (section 14), as the driver implements them, give the simulator's
/// peg-tip pose, and the driver's goal orientation is the tip's at home.
#[test]
fn the_driver_kinematics_from_the_contract_are_the_simulator_s() {
    let mut postures: Vec<[f64; 7]> = contract_postures()
        .into_iter()
        .map(|(_, q)| q.try_into().expect("7 joints"))
        .collect();
    postures.push(robot_sim::panda::Q_HOME_RAD);
    let script = "import sys, json; sys.path.insert(0, sys.argv[1]); import kinematic_robot as k\n\
                  qs = json.loads(sys.argv[2])\n\
                  print(json.dumps([[k.tip_pose(q)[0], k.quat_wxyz(k.tip_pose(q)[1])] for q in qs] + [k.quat_wxyz(k.GOAL_ROT)]))";
    let out = Command::new(python())
        .args(["-c", script])
        .arg(repo().join("deploy/drivers"))
        .arg(serde_json::to_string(&postures).expect("JSON"))
        .output()
        .expect("python");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let poses: Vec<serde_json::Value> = serde_json::from_slice(&out.stdout).expect("JSON");
    let number = |v: &serde_json::Value| v.as_f64().expect("a number");
    for (q, pose) in postures.iter().zip(&poses) {
        let sim = robot_sim::panda::ee_pose(q);
        let p: Vec<f64> = pose[0]
            .as_array()
            .expect("a position")
            .iter()
            .map(number)
            .collect();
        let w: Vec<f64> = pose[1]
            .as_array()
            .expect("a quaternion")
            .iter()
            .map(number)
            .collect();
        let t = sim.translation.vector;
        for i in 0..3 {
            assert!(
                (p[i] - t[i]).abs() < 1e-9,
                "q {q:?}: driver tip {p:?}, simulator {t:?}"
            );
        }
        let r = sim.rotation;
        let dot = (w[0] * r.w + w[1] * r.i + w[2] * r.j + w[3] * r.k).abs();
        assert!(
            dot > 1.0 - 1e-9,
            "q {q:?}: driver orientation {w:?}, simulator {r:?}"
        );
    }
    let goal: Vec<f64> = poses
        .last()
        .and_then(|g| g.as_array())
        .expect("the goal orientation")
        .iter()
        .map(number)
        .collect();
    let r = robot_sim::postures::tip_down_rotation();
    let dot = (goal[0] * r.w + goal[1] * r.i + goal[2] * r.j + goal[3] * r.k).abs();
    assert!(dot > 1.0 - 1e-9, "driver goal {goal:?}, simulator {r:?}");
}

fn outcome_word(o: Option<OutcomeClass>) -> &'static str {
    match o {
        Some(OutcomeClass::Success) => "Success",
        Some(OutcomeClass::SuccessTouch) => "SuccessTouch",
        Some(OutcomeClass::Failure) => "Failure",
        Some(OutcomeClass::Timeout) => "Timeout",
        Some(OutcomeClass::Aborted) => "Aborted",
        None => "-",
    }
}

/// Starts `lfd run obstacle --robot external` (the learned policy, `extra` flags) on a loopback
/// endpoint of its own and waits until it says it waits for the driver; the process, the
/// endpoint and the key prefix.
fn lfd_run_external(test: &str, extra: &[&str]) -> (ChildProcess, String, String) {
    let cache = obstacle_cache().display().to_string();
    let endpoint = Endpoints::next();
    let prefix = unique_prefix(test);
    let mut args: Vec<String> = [
        "run",
        "obstacle",
        "--robot",
        "external",
        "--cache",
        &cache,
        "--listen",
        &endpoint,
        "--key-prefix",
        &prefix,
        "--external-timeout-secs",
        "120",
    ]
    .iter()
    .map(|s| (*s).to_owned())
    .collect();
    args.extend(extra.iter().map(|s| (*s).to_owned()));
    let mut lfd = ChildProcess::spawn("lfd", "lfd", &args);
    assert!(
        lfd.wait_output(
            "waiting for the external robot driver `sim`",
            Duration::from_secs(60)
        ),
        "lfd run did not say it waits for the driver:\n{}",
        lfd.log()
    );
    (lfd, endpoint, prefix)
}

/// The kinematic driver's command line against `endpoint` under `prefix`, health every
/// 200 ms, then `extra`.
fn kinematic_driver_args(endpoint: &str, prefix: &str, extra: &[&str]) -> Vec<String> {
    let mut args = vec![
        driver_path(),
        "--connect".into(),
        endpoint.to_owned(),
        "--key-prefix".into(),
        prefix.to_owned(),
        "--health-period-ms".into(),
        "200".into(),
    ];
    args.extend(extra.iter().map(|s| (*s).to_owned()));
    args
}

/// `lfd run obstacle --robot external` with the learned policy against the Python driver
/// (`clock`: `--lockstep` or `--realtime`): the run waits for the driver, the episode runs to
/// the driver's own outcome, the commands move the arm, and the driver rejected nothing.
async fn external_obstacle_episode(test: &str, clock: &str, extra: &[&str]) {
    let (mut lfd, endpoint, prefix) = lfd_run_external(test, &[]);
    // The test's own view of the bus, then the driver.
    let bus = TestBus::connect(&endpoint, &prefix).await;
    let states = bus.subscribe(&bus.key(topics::ROBOT_STATE, &[])).await;
    let episodes = bus.subscribe(&bus.key(topics::SIM_EPISODE, &[])).await;
    let health = bus.subscribe(&bus.key(topics::HEALTH, &["sim"])).await;
    let mut extra = extra.to_vec();
    extra.insert(0, clock);
    let driver_args = kinematic_driver_args(&endpoint, &prefix, &extra);
    let mut driver = ChildProcess::spawn("kinematic_robot", &python(), &driver_args);
    let status = lfd.wait_timeout(Duration::from_secs(300));
    let out = lfd.log();
    assert!(
        status.is_some_and(|s| s.success()),
        "lfd run failed ({status:?}):\n{out}\n---- driver ----\n{}",
        driver.log()
    );
    assert!(
        out.contains("the external robot driver `sim`: connected"),
        "{out}"
    );
    assert!(
        !out.contains("started sim"),
        "lfd run started a simulator:\n{out}"
    );
    // The driver's own outcome is the one lfd run reports.
    let statuses: Vec<EpisodeStatus> =
        lfd_tests::collect_until(&episodes, TIMEOUT, |s: &EpisodeStatus| {
            s.episode == 1 && s.phase == EpisodePhase::Ended
        })
        .await
        .unwrap_or_else(|got| got);
    let ended = statuses
        .iter()
        .find(|s| s.episode == 1 && s.phase == EpisodePhase::Ended)
        .unwrap_or_else(|| panic!("no end of episode 1 on sim/episode: {statuses:?}"));
    assert!(
        statuses
            .iter()
            .any(|s| s.episode == 1 && s.phase == EpisodePhase::Started)
    );
    assert_eq!(ended.header.source, "sim");
    assert_ne!(ended.outcome, Some(OutcomeClass::Aborted), "{ended:?}");
    let line = format!(
        "episode 1 (seed 1): {} — {}",
        outcome_word(ended.outcome),
        ended.reason
    );
    assert!(
        out.contains(&line),
        "lfd run's output lacks `{line}`:\n{out}"
    );
    assert!(
        ended.metrics.contains_key("position_error_metres"),
        "{ended:?}"
    );
    // The commands moved the arm: the episode's states start at seed 1's posture and end
    // elsewhere.
    let states: Vec<RobotState> = decode_all(&states);
    // (In real time the driver ticks before the episode too: its tick restarts at 0 with it.)
    let first = states
        .iter()
        .rposition(|s| s.tick == 0)
        .expect("the episode's tick 0");
    let q0 = states[first].q_rad;
    let seed1 = &contract_postures()[0].1;
    for (a, b) in q0.iter().zip(seed1) {
        assert!(
            (a - b).abs() < 1e-9,
            "tick 0 at {q0:?}, not seed 1's {seed1:?}"
        );
    }
    let last = states.last().expect("states");
    let moved = q0
        .iter()
        .zip(last.q_rad.iter())
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(
        moved > 0.05,
        "the arm moved by at most {moved} rad: commands were not applied"
    );
    assert!(
        states[first..]
            .iter()
            .any(|s| s.mode == lfd_msg::robot::ControlMode::JointVelocity),
        "no state reports a joint-velocity command applied"
    );
    // Stop the driver; its last health: commands applied, nothing rejected.
    driver.signal("TERM");
    let exit = driver.wait_timeout(Duration::from_secs(10));
    assert!(
        exit.is_some_and(|s| s.success()),
        "driver exit {exit:?}:\n{}",
        driver.log()
    );
    let h = lfd_tests::health_until(&health, TIMEOUT, |h| {
        h.state == lfd_msg::health::ServiceState::Stopping
    })
    .await
    .expect("the driver's last health, stopping");
    assert_eq!(
        h.rejected, 0,
        "the driver rejected: {:?}",
        h.recent_rejections
    );
    assert!(h.counters["commands_applied"] > 0.0, "{h:?}");
    assert_eq!(h.counters["episodes_ended"], 1.0, "{h:?}");
    if clock == "--lockstep" {
        assert_eq!(h.counters["lockstep_timeouts"], 0.0, "{h:?}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn lfd_run_obstacle_against_the_python_driver_in_lockstep() {
    external_obstacle_episode("external_lockstep", "--lockstep", &[]).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn lfd_run_obstacle_against_the_python_driver_in_real_time() {
    external_obstacle_episode(
        "external_realtime",
        "--realtime",
        &["--time-limit-secs", "4"],
    )
    .await;
}

/// Without a driver, `lfd run --robot external` says what it waits for, periodically, and
/// fails at its timeout naming what is missing.
#[test]
fn lfd_run_without_the_driver_says_what_is_missing_and_times_out() {
    let cache = obstacle_cache().display().to_string();
    let endpoint = Endpoints::next();
    let prefix = unique_prefix("external_missing");
    let started = Instant::now();
    let (status, out) = run_lfd(
        &[
            "run",
            "obstacle",
            "--robot",
            "external",
            "--robot-name",
            "panda",
            "--cache",
            &cache,
            "--listen",
            &endpoint,
            "--key-prefix",
            &prefix,
            "--external-timeout-secs",
            "11",
        ],
        Duration::from_secs(120),
    );
    assert!(status.is_some_and(|s| !s.success()), "{status:?}\n{out}");
    assert!(started.elapsed() >= Duration::from_secs(11), "{out}");
    let waiting = out
        .matches("waiting for the external robot driver `panda`")
        .count();
    assert!(
        waiting >= 3,
        "expected the first and two periodic waiting lines:\n{out}"
    );
    for missing in [
        format!("its liveliness token {prefix}/alive/panda"),
        format!("a health message on {prefix}/health/panda"),
        format!("{prefix}/sim/episode/control"),
        "did not connect within 11s (--external-timeout-secs)".to_owned(),
    ] {
        assert!(out.contains(&missing), "no `{missing}` in:\n{out}");
    }
    assert!(!out.contains("started sim"), "{out}");
}

/// The device flags are checked before anything starts, and the errors say why.
#[test]
fn external_device_errors_name_what_is_wrong_and_start_nothing() {
    let cases: [(&[&str], &[&str]); 8] = [
        (
            &[
                "run", "obstacle", "--robot", "external", "--policy", "expert",
            ],
            &[
                "--robot external --policy expert",
                "scene truth",
                "`sim/truth`",
            ],
        ),
        (
            &["run", "peg-in-hole", "--robot", "external"],
            &["needs --cameras external", "film the simulated arm"],
        ),
        (
            &["run", "obstacle", "--robot", "external", "--lockstep"],
            &[
                "--lockstep sets the simulator's clock",
                "keeps its own clock",
            ],
        ),
        (
            &["run", "smoke", "--robot", "external"],
            &["the smoke task has no robot"],
        ),
        (
            &["run", "obstacle", "--cameras", "external"],
            &["--cameras external is for peg-in-hole", "not obstacle"],
        ),
        (
            &[
                "run",
                "peg-in-hole",
                "--camera-source",
                "cam1=v4l2:/dev/video0",
            ],
            &["--camera-source", "needs --cameras external"],
        ),
        (
            &[
                "run",
                "peg-in-hole",
                "--cameras",
                "external",
                "--camera-source",
                "cam3=v4l2:0",
            ],
            &["expected CAMERA=SPEC with CAMERA cam1 or cam2"],
        ),
        (
            &[
                "run",
                "obstacle",
                "--robot",
                "external",
                "--robot-name",
                "policy",
            ],
            &["--robot-name policy", "lfd run's own services"],
        ),
    ];
    for (args, expected) in cases {
        let (status, out) = run_lfd(args, Duration::from_secs(30));
        assert!(
            status.is_some_and(|s| !s.success()),
            "{args:?}: {status:?}\n{out}"
        );
        for e in expected {
            assert!(out.contains(e), "{args:?}: no `{e}` in:\n{out}");
        }
        assert!(
            !out.contains("zenoh peer listening") && !out.contains("started"),
            "{args:?} started something:\n{out}"
        );
    }
}

/// `--cameras external`: the simulator renders no frame, lfd-vision tracks a Python camera
/// driver's synthetic frames (stamped on the simulator's clock, as section 14 asks), and the
/// episode runs once both cameras are tracked.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn lfd_run_peg_in_hole_with_external_cameras_tracks_the_camera_driver() {
    external_cameras_episode("external_cameras", &[]).await;
}

/// A camera driver whose frames stop (`--stall`) during the episode: `lfd run` reports that
/// the tracked frames of each camera stalled, and the episode (lfd-expert steers by the
/// scene truth) still ends.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stalled_camera_is_reported() {
    let (out, camera) =
        external_cameras_episode("external_cam_stall", &["--stall", "0.8=30"]).await;
    assert!(camera.contains("frames stalled for 30 s"), "{camera}");
    for cam in ["cam1", "cam2"] {
        let line = format!("the frames of {cam} (as lfd-vision tracks them) stalled: nothing for ");
        let silent = number_after(&out, &line).unwrap_or_else(|| panic!("no `{line}`:\n{out}"));
        println!("{cam}: stall reported after {silent:.2} s of silence");
        assert!(silent < 3.0, "{silent} s");
    }
}

/// `lfd run peg-in-hole --policy expert --realtime --cameras external` against the synthetic
/// cameras with `camera_extra`: the run succeeds, every frame is the driver's and the tracker
/// saw both discs; lfd run's output and the driver's.
async fn external_cameras_episode(test: &str, camera_extra: &[&str]) -> (String, String) {
    let endpoint = Endpoints::next();
    let prefix = unique_prefix(test);
    let args: Vec<String> = [
        "run",
        "peg-in-hole",
        "--policy",
        "expert",
        "--cameras",
        "external",
        "--realtime",
        "--listen",
        &endpoint,
        "--key-prefix",
        &prefix,
        "--external-timeout-secs",
        "120",
        "--episode-timeout-secs",
        "120",
    ]
    .iter()
    .map(|s| (*s).to_owned())
    .collect();
    let mut lfd = ChildProcess::spawn("lfd", "lfd", &args);
    assert!(
        lfd.wait_output("waiting for external frames", Duration::from_secs(60)),
        "lfd run did not say it waits for the cameras:\n{}",
        lfd.log()
    );
    let bus = TestBus::connect(&endpoint, &prefix).await;
    // The tracker's blobs, not the pixel state: a subscriber of `vision/pixel_state` here
    // would stand in for the one lfd-expert does not have, and hide a run waiting for it.
    let blobs = bus
        .subscribe(&topics::VISION_BLOBS.wildcard(&prefix).expect("a key"))
        .await;
    let frames = bus
        .subscribe(&topics::CAMERA_FRAME.wildcard(&prefix).expect("a key"))
        .await;
    let mut camera_args = vec![
        repo()
            .join("deploy/drivers/synthetic_cameras.py")
            .display()
            .to_string(),
        "--connect".into(),
        endpoint.clone(),
        "--key-prefix".into(),
        prefix.clone(),
        "--clock".into(),
        "sim".into(),
    ];
    camera_args.extend(camera_extra.iter().map(|s| (*s).to_owned()));
    let camera = ChildProcess::spawn("camera", &python(), &camera_args);
    let status = lfd.wait_timeout(Duration::from_secs(240));
    let out = lfd.log();
    assert!(
        status.is_some_and(|s| s.success()),
        "lfd run failed ({status:?}):\n{out}\n---- camera ----\n{}",
        camera.log()
    );
    assert!(out.contains("connected"), "{out}");
    assert!(out.contains("episode 1 (seed 1): "), "{out}");
    let frames: Vec<lfd_msg::camera::Frame> = decode_all(&frames);
    assert!(!frames.is_empty(), "no frame seen");
    assert!(
        frames
            .iter()
            .all(|f| f.header.source == "synthetic-cameras"),
        "a frame not from the camera driver (the simulator rendered some?)"
    );
    let blobs: Vec<lfd_msg::vision::BlobObservation> = decode_all(&blobs);
    let tracked = blobs
        .iter()
        .filter(|b| b.red.is_some() && b.blue.is_some())
        .count();
    assert!(
        tracked > 10,
        "{tracked} observations with both discs of {}",
        blobs.len()
    );
    (out, camera.log())
}

/// A Python `eclipse-zenoh` 1.10.2 client with the generic `cbor2` decoder subscribes to a
/// running `lfd run peg-in-hole --policy expert` and decodes every topic's messages into
/// exactly the fields of CONTRACT.md's section 5 tables (parsed from the document by the
/// script), and sees every message type the system publishes.
#[test]
fn a_python_zenoh_client_decodes_every_topic_into_the_contract_s_fields() {
    let endpoint = Endpoints::next();
    let prefix = unique_prefix("interop");
    let args: Vec<String> = [
        "run",
        "peg-in-hole",
        "--policy",
        "expert",
        "--episodes",
        "0",
        "--listen",
        &endpoint,
        "--key-prefix",
        &prefix,
    ]
    .iter()
    .map(|s| (*s).to_owned())
    .collect();
    let mut lfd = ChildProcess::spawn("lfd", "lfd", &args);
    assert!(
        lfd.wait_output("zenoh peer listening", Duration::from_secs(30)),
        "{}",
        lfd.log()
    );
    let script = repo().join("tests/python/contract_topics.py");
    let out = Command::new(python())
        .arg(&script)
        .args([
            "--connect",
            &endpoint,
            "--key-prefix",
            &prefix,
            "--timeout-secs",
            "150",
        ])
        .arg("--contract")
        .arg(repo().join("deploy/CONTRACT.md"))
        .output()
        .expect("running the Python client");
    lfd.signal("TERM");
    let lfd_exit = lfd.wait_timeout(Duration::from_secs(30));
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        out.status.success(),
        "the Python client failed:\n{text}\n---- lfd run ----\n{}",
        lfd.log()
    );
    for t in [
        "Frame",
        "GroundTruthPixels",
        "BlobObservation",
        "PixelState",
        "SceneTruth",
        "SimClock",
        "RobotState",
        "RobotCommand",
        "EpisodeStatus",
        "EpisodeReply",
        "Health",
        "liveliness",
    ] {
        assert!(text.contains(&format!("ok {t}")), "no `ok {t}` in:\n{text}");
    }
    assert!(lfd_exit.is_some(), "lfd run did not stop on SIGTERM");
}

/// The first Python block after `heading` in CONTRACT.md.
fn contract_example(heading: &str) -> String {
    let doc = contract();
    let at = doc
        .find(heading)
        .unwrap_or_else(|| panic!("no `{heading}` in CONTRACT.md"));
    let start = at + doc[at..].find("```python\n").expect("a Python block") + "```python\n".len();
    let end = start + doc[start..].find("```").expect("the block's end");
    doc[start..end].to_owned()
}

/// Section 12's minimal robot driver, as written (endpoint and prefix replaced), against
/// lfd-policy: the policy answers its states with joint-velocity commands, the driver applies
/// them (the arm leaves home), and neither rejects anything.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_contract_s_minimal_robot_driver_runs_against_lfd_policy() {
    let bus = TestBus::open("contract_example").await;
    let example = contract_example("### A minimal kinematic robot driver (real time)");
    assert!(
        example.contains(r#"'["tcp/127.0.0.1:7447"]'"#) && example.contains(r#""lfd", "robot""#)
    );
    let script = example
        .replace(
            r#"'["tcp/127.0.0.1:7447"]'"#,
            &format!(r#"'["{}"]'"#, bus.endpoint),
        )
        .replace(
            r#""lfd", "robot""#,
            &format!(r#""{}", "robot""#, bus.prefix),
        );
    let path = temp_dir("contract_example").join("minimal_driver.py");
    std::fs::write(&path, script).expect("writing the example");
    let model = obstacle_cache()
        .join("obstacle.model")
        .display()
        .to_string();
    let _policy = bus
        .start(
            "policy",
            "lfd-policy",
            &[
                "--task",
                "obstacle",
                "--combination",
                "im+cs",
                "--model",
                &model,
            ],
        )
        .await;
    let states = bus.subscribe(&bus.key(topics::ROBOT_STATE, &[])).await;
    let commands = bus.subscribe(&bus.key(topics::ROBOT_COMMAND, &[])).await;
    let driver_health = bus.subscribe(&bus.key(topics::HEALTH, &["robot"])).await;
    let policy_health = bus.subscribe(&bus.key(topics::HEALTH, &["policy"])).await;
    let mut driver =
        ChildProcess::spawn("minimal_driver", &python(), &[path.display().to_string()]);
    assert!(
        bus.wait_alive("robot", Duration::from_secs(30)).await,
        "{}",
        driver.log()
    );
    // More than 100 states (2 s at 50 Hz), the last one away from home.
    let home = robot_sim::panda::Q_HOME_RAD;
    let moved_from_home = |s: &RobotState| {
        home.iter()
            .zip(s.q_rad.iter())
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max)
    };
    let mut n = 0;
    let states = lfd_tests::collect_until(&states, Duration::from_secs(30), |s: &RobotState| {
        n += 1;
        n > 100 && moved_from_home(s) > 0.01
    })
    .await;
    assert!(driver.is_running(), "the example exited:\n{}", driver.log());
    let states = states.unwrap_or_else(|got| {
        panic!(
            "{} states in 30 s at 50 Hz, the arm moved by {} rad",
            got.len(),
            got.last().map(moved_from_home).unwrap_or(0.0)
        )
    });
    let commands: Vec<lfd_msg::robot::RobotCommand> = decode_all(&commands);
    assert!(
        commands
            .iter()
            .any(|c| c.mode == lfd_msg::robot::ControlMode::JointVelocity),
        "lfd-policy sent no joint-velocity command ({} commands)",
        commands.len()
    );
    assert!(states.len() > 100);
    let d = lfd_tests::health_until(&driver_health, TIMEOUT, |h| {
        h.counters.get("matched/robot/state") == Some(&1.0)
    })
    .await
    .expect("the example's health, its state publisher matched");
    assert_eq!(d.rejected, 0, "{:?}", d.recent_rejections);
    let p = lfd_tests::health_until(&policy_health, TIMEOUT, |h| h.received > 100)
        .await
        .expect("the policy's health counting more than 100 states");
    assert_eq!(
        p.rejected, 0,
        "lfd-policy rejected: {:?}",
        p.recent_rejections
    );
}

/// A `RobotCommand` as raw CBOR (so that invalid ones can be sent too).
fn raw_command(tick: u64, mode: &str, values: &[f64]) -> Vec<u8> {
    use serde_cbor::Value;
    let text = |s: &str| Value::Text(s.to_owned());
    let header = Value::Map(
        [
            (text("schema"), Value::Integer(1)),
            (text("source"), text("test")),
            (text("seq"), Value::Integer(0)),
            (text("stamp_ns"), Value::Integer(1)),
            (text("clock"), text("wall")),
        ]
        .into_iter()
        .collect(),
    );
    let msg = Value::Map(
        [
            (text("header"), header),
            (text("tick"), Value::Integer(i128::from(tick))),
            (text("mode"), text(mode)),
            (
                text("values"),
                Value::Array(values.iter().map(|v| Value::Float(*v)).collect()),
            ),
        ]
        .into_iter()
        .collect(),
    );
    serde_cbor::to_vec(&msg).expect("CBOR")
}

/// The Python driver in lockstep rejects what section 9 says (counted, with the reason on its
/// health), keeps waiting, applies the valid command of the awaited tick, refuses a push and a
/// seed without a start posture with an error reply, and ends an episode on `end`.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_python_driver_rejects_invalid_commands_and_requests_as_the_contract_says() {
    let bus = TestBus::open("driver_rejects").await;
    let states = bus.subscribe(&bus.key(topics::ROBOT_STATE, &[])).await;
    let episodes = bus.subscribe(&bus.key(topics::SIM_EPISODE, &[])).await;
    let health = bus.subscribe(&bus.key(topics::HEALTH, &["arm"])).await;
    let _driver = ChildProcess::spawn(
        "kinematic_robot",
        &python(),
        &[
            driver_path(),
            "--connect".into(),
            bus.endpoint.clone(),
            "--key-prefix".into(),
            bus.prefix.clone(),
            "--name".into(),
            "arm".into(),
            "--lockstep".into(),
            "--health-period-ms".into(),
            "100".into(),
            "--lockstep-timeout-ms".into(),
            "60000".into(),
        ],
    );
    assert!(bus.wait_running("arm", Duration::from_secs(30)).await);
    let control = bus.key(topics::SIM_EPISODE_CONTROL, &[]);
    let command_key = bus.key(topics::ROBOT_COMMAND, &[]);
    let commands = bus
        .matched_publisher(&command_key, Duration::from_secs(30))
        .await;
    // Idle: commands are rejected.
    commands
        .put(raw_command(0, "hold", &[]))
        .await
        .expect("put");
    // Requests it cannot serve.
    let mut push =
        lfd_msg::sim::EpisodeRequest::new(bus.header(), lfd_msg::sim::EpisodeAction::Push);
    push.force_newtons = Some([1.0, 0.0, 0.0]);
    push.duration_secs = Some(0.5);
    let err = bus
        .query::<lfd_msg::sim::EpisodeReply>(&control, lfd_msg::encode(&push).expect("encode"))
        .await
        .expect_err("a push is refused");
    assert!(err.contains("rejected push"), "{err}");
    let err = bus
        .query::<lfd_msg::sim::EpisodeReply>(
            &control,
            lfd_msg::encode(&bus.reset(99)).expect("encode"),
        )
        .await
        .expect_err("seed 99 has no start posture");
    assert!(err.contains("seed 99 has no start posture"), "{err}");
    // A reset: started, the reply, then tick 0 at seed 2's posture.
    let reply = bus
        .query::<lfd_msg::sim::EpisodeReply>(
            &control,
            lfd_msg::encode(&bus.reset(2)).expect("encode"),
        )
        .await
        .expect("a reset");
    assert_eq!(
        (reply.status.episode, reply.status.phase),
        (1, EpisodePhase::Started)
    );
    // The reply's status is the `started` status as published, header included (CONTRACT.md,
    // section 5, `EpisodeReply`).
    let started: EpisodeStatus = lfd_tests::next_msg(&episodes, Duration::from_secs(10))
        .await
        .expect("the started status on sim/episode");
    assert_eq!(started, reply.status);
    assert_eq!(reply.header.seq, 0);
    let s0: RobotState = lfd_tests::next_msg(&states, Duration::from_secs(10))
        .await
        .expect("tick 0");
    assert_eq!(s0.tick, 0);
    assert_eq!(s0.q_rad.to_vec(), contract_postures()[1].1);
    // Invalid commands: each rejected, none applied.
    let bad: [(Vec<u8>, &str); 6] = [
        (
            raw_command(5, "hold", &[]),
            "command for tick 5 while waiting for tick 0",
        ),
        (
            raw_command(0, "joint_velocity", &[0.1; 3]),
            "takes 7 values",
        ),
        (
            raw_command(
                0,
                "joint_velocity",
                &[f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            ),
            "not a finite number",
        ),
        (
            raw_command(0, "joint_velocity", &[5.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
            "beyond 2 x the limit",
        ),
        (
            raw_command(0, "cartesian_force", &[0.0; 3]),
            "not used in the obstacle scene",
        ),
        (vec![0xff, 0x00], "cannot decode RobotCommand"),
    ];
    for (payload, _) in &bad {
        commands.put(payload.clone()).await.expect("put");
    }
    // Once the driver has counted the 6 rejections (after the idle command and the 2 refused
    // requests), no state has followed.
    assert!(
        lfd_tests::health_until(&health, TIMEOUT, |h| h.rejected >= 9)
            .await
            .is_some(),
        "the driver did not count the invalid commands as rejected"
    );
    assert!(
        decode_all::<RobotState>(&states).is_empty(),
        "a state followed an invalid command"
    );
    // The valid one for tick 0: tick 1 follows, moved.
    commands
        .put(raw_command(
            0,
            "joint_velocity",
            &[0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        ))
        .await
        .expect("put");
    let s1: RobotState = lfd_tests::next_msg(&states, Duration::from_secs(10))
        .await
        .expect("tick 1");
    assert_eq!(
        (s1.tick, s1.mode),
        (1, lfd_msg::robot::ControlMode::JointVelocity)
    );
    assert!(
        s1.q_rad[0] > s0.q_rad[0],
        "joint 1 did not move: {:?}",
        s1.q_rad
    );
    // 0.5 rad/s from rest in 20 ms is above joint 1's acceleration limit (15 rad/s^2): the
    // velocity is rate-limited to 0.3 rad/s, which is not flagged (section 6: only the
    // velocity limit sets `command_clamped`).
    assert!(
        (s1.dq_rad_per_sec[0] - 0.3).abs() < 1e-9,
        "{:?}",
        s1.dq_rad_per_sec
    );
    assert!(!s1.command_clamped, "{s1:?}");
    // End: aborted, and idle.
    let mut end = lfd_msg::sim::EpisodeRequest::new(bus.header(), lfd_msg::sim::EpisodeAction::End);
    end.seed = None;
    let reply = bus
        .query::<lfd_msg::sim::EpisodeReply>(&control, lfd_msg::encode(&end).expect("encode"))
        .await
        .expect("an end");
    assert_eq!(reply.status.outcome, Some(OutcomeClass::Aborted));
    let ended = lfd_tests::collect_until(&episodes, TIMEOUT, |s: &EpisodeStatus| {
        s.phase == EpisodePhase::Ended && s.reason == "ended on request"
    })
    .await;
    assert!(ended.is_ok(), "{ended:?}");
    let h = lfd_tests::health_until(&health, TIMEOUT, |h| {
        h.counters.get("commands_applied") == Some(&1.0)
    })
    .await
    .expect("the driver's health counting the applied command");
    // 1 idle command + 2 refused requests + 6 invalid commands.
    assert_eq!(h.rejected, 9, "{:?}", h.recent_rejections);
    assert_eq!(
        h.rejected_by_key.get(&command_key),
        Some(&7),
        "{:?}",
        h.rejected_by_key
    );
    let reasons: Vec<&str> = h
        .recent_rejections
        .iter()
        .map(|r| r.reason.as_str())
        .collect();
    assert!(
        reasons.iter().any(|r| r.contains("no episode is running")),
        "{reasons:?}"
    );
    for (_, why) in &bad {
        assert!(
            reasons.iter().any(|r| r.contains(why)),
            "no rejection `{why}` in {reasons:?}"
        );
    }
    assert_eq!(h.counters["commands_applied"], 1.0, "{h:?}");
}

/// `--camera-source` reaches lfd-vision's `--source`: a folder that does not exist makes
/// lfd-vision fail at its start, and `lfd run` reports it by name with its log.
#[test]
fn camera_sources_are_passed_to_lfd_vision() {
    let missing = temp_dir("camera_source").join("no-such-folder");
    let source = format!("cam1=images:{}", missing.display());
    let (status, out) = run_lfd(
        &[
            "run",
            "peg-in-hole",
            "--policy",
            "expert",
            "--cameras",
            "external",
            "--camera-source",
            &source,
            "--key-prefix",
            &unique_prefix("camera_source"),
        ],
        Duration::from_secs(120),
    );
    assert!(status.is_some_and(|s| !s.success()), "{status:?}\n{out}");
    assert!(out.contains("vision (pid"), "{out}");
    assert!(out.contains(&missing.display().to_string()), "{out}");
}

/// A driver that dies during an episode ends `lfd run` at once, naming it (not at the
/// episode's wall-time limit).
#[test]
fn a_driver_that_dies_mid_episode_is_reported_by_name() {
    let cache = obstacle_cache().display().to_string();
    let endpoint = Endpoints::next();
    let prefix = unique_prefix("external_dies");
    let args: Vec<String> = [
        "run",
        "obstacle",
        "--robot",
        "external",
        "--cache",
        &cache,
        "--listen",
        &endpoint,
        "--key-prefix",
        &prefix,
        "--external-grace-secs",
        "2",
    ]
    .iter()
    .map(|s| (*s).to_owned())
    .collect();
    let mut lfd = ChildProcess::spawn("lfd", "lfd", &args);
    assert!(
        lfd.wait_output(
            "waiting for the external robot driver",
            Duration::from_secs(60)
        ),
        "{}",
        lfd.log()
    );
    let mut driver = ChildProcess::spawn(
        "kinematic_robot",
        &python(),
        &[
            driver_path(),
            "--connect".into(),
            endpoint.clone(),
            "--key-prefix".into(),
            prefix.clone(),
            "--realtime".into(),
            "--time-limit-secs".into(),
            "120".into(),
        ],
    );
    assert!(
        lfd.wait_output("`sim`: connected", Duration::from_secs(60)),
        "{}",
        lfd.log()
    );
    // Killed mid-episode: once the driver has started episode 1.
    assert!(
        driver.wait_output(
            "kinematic_robot: episode 1 started",
            Duration::from_secs(60)
        ),
        "{}",
        driver.log()
    );
    driver.kill();
    let killed = Instant::now();
    let status = lfd.wait_timeout(Duration::from_secs(30));
    let out = lfd.log();
    assert!(status.is_some_and(|s| !s.success()), "{status:?}\n{out}");
    assert!(killed.elapsed() < Duration::from_secs(10), "{out}");
    assert!(
        out.contains(&format!(
            "the external device `sim` lost its liveliness ({prefix}/alive/sim)"
        )),
        "{out}"
    );
    // After the grace: the episode is aborted, saying why.
    assert!(
        out.contains("did not come back within the grace of 2.0 s"),
        "{out}"
    );
    assert!(out.contains("episode 1 (seed 1): Aborted — "), "{out}");
}

/// The same Python client against `lfd run obstacle --robot external` with the learned policy
/// and the Python driver in real time: the driver's states and episode messages and the policy
/// server's commands and outputs all have exactly the contract's fields.
#[test]
fn a_python_zenoh_client_decodes_the_external_obstacle_run_into_the_contract_s_fields() {
    let cache = obstacle_cache().display().to_string();
    let endpoint = Endpoints::next();
    let prefix = unique_prefix("interop_external");
    let args: Vec<String> = [
        "run",
        "obstacle",
        "--robot",
        "external",
        "--cache",
        &cache,
        "--listen",
        &endpoint,
        "--key-prefix",
        &prefix,
        "--episodes",
        "2",
    ]
    .iter()
    .map(|s| (*s).to_owned())
    .collect();
    let mut lfd = ChildProcess::spawn("lfd", "lfd", &args);
    assert!(
        lfd.wait_output(
            "waiting for the external robot driver",
            Duration::from_secs(60)
        ),
        "{}",
        lfd.log()
    );
    let mut client = Command::new(python())
        .arg(repo().join("tests/python/contract_topics.py"))
        .args([
            "--connect",
            &endpoint,
            "--key-prefix",
            &prefix,
            "--timeout-secs",
            "90",
        ])
        .args([
            "--require",
            "RobotState,RobotCommand,PolicyOutput,EpisodeStatus,Health,EpisodeReply",
        ])
        .args(["--alive", "sim,policy", "--min-count", "4"])
        .arg("--contract")
        .arg(repo().join("deploy/CONTRACT.md"))
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("the Python client");
    // The driver starts once the client is connected (it prints `ready` on seeing the policy
    // server's liveliness), so the client sees the episodes from their start.
    let (lines_tx, lines) = std::sync::mpsc::channel::<String>();
    let stdout = client.stdout.take().expect("the client's stdout");
    let reader = std::thread::spawn(move || {
        use std::io::BufRead;
        for line in std::io::BufReader::new(stdout)
            .lines()
            .map_while(Result::ok)
        {
            let _ = lines_tx.send(line);
        }
    });
    let mut client_out = String::new();
    let deadline = Instant::now() + Duration::from_secs(60);
    while !client_out.contains("ready: connected") {
        let left = deadline.saturating_duration_since(Instant::now());
        match lines.recv_timeout(left) {
            Ok(line) => client_out.push_str(&format!("{line}\n")),
            Err(_) => panic!(
                "the Python client never connected:\n{client_out}\n{}",
                lfd.log()
            ),
        }
    }
    let mut driver = ChildProcess::spawn(
        "kinematic_robot",
        &python(),
        &[
            driver_path(),
            "--connect".into(),
            endpoint.clone(),
            "--key-prefix".into(),
            prefix.clone(),
            "--realtime".into(),
            "--time-limit-secs".into(),
            "2".into(),
        ],
    );
    let out = client
        .wait_with_output()
        .expect("the Python client's output");
    reader.join().expect("the client's stdout reader");
    client_out.extend(lines.try_iter().map(|l| format!("{l}\n")));
    let status = lfd.wait_timeout(Duration::from_secs(60));
    driver.signal("TERM");
    let _ = driver.wait_timeout(Duration::from_secs(10));
    let text = format!("{client_out}{}", String::from_utf8_lossy(&out.stderr));
    assert!(
        out.status.success(),
        "the Python client failed:\n{text}\n---- lfd run ----\n{}",
        lfd.log()
    );
    for t in [
        "RobotState",
        "RobotCommand",
        "PolicyOutput",
        "EpisodeStatus",
        "EpisodeReply",
        "Health",
    ] {
        assert!(text.contains(&format!("ok {t}")), "no `ok {t}` in:\n{text}");
    }
    assert!(
        status.is_some_and(|s| s.success()),
        "{status:?}\n{}",
        lfd.log()
    );
}

/// Without camera drivers, `lfd run --cameras external` fails at its timeout naming the
/// cameras lfd-vision has no frame of.
#[test]
fn lfd_run_without_the_cameras_names_the_missing_cameras() {
    let (status, out) = run_lfd(
        &[
            "run",
            "peg-in-hole",
            "--policy",
            "expert",
            "--cameras",
            "external",
            "--key-prefix",
            &unique_prefix("external_no_cameras"),
            "--external-timeout-secs",
            "6",
        ],
        Duration::from_secs(120),
    );
    assert!(status.is_some_and(|s| !s.success()), "{status:?}\n{out}");
    for text in [
        "waiting for external frames on",
        "a frame of cam1 tracked by lfd-vision",
        "a frame of cam2 tracked by lfd-vision",
        "did not connect within 6s",
    ] {
        assert!(out.contains(text), "no `{text}` in:\n{out}");
    }
}

/// `lfd run obstacle --robot external` (one episode, `lfd_extra` flags) against the Python
/// driver with `driver_extra`; `during` runs once the driver's episode has started. Returns
/// lfd run's exit status and output, the driver's output, and what the test's session saw of
/// the policy outputs and the supervisor's health.
async fn faulty_driver_episode(
    test: &str,
    lfd_extra: &[&str],
    driver_extra: &[&str],
    during: impl FnOnce(&ChildProcess),
) -> (
    Option<std::process::ExitStatus>,
    String,
    String,
    Vec<lfd_msg::policy::PolicyOutput>,
    Vec<Health>,
) {
    let (mut lfd, endpoint, prefix) = lfd_run_external(test, lfd_extra);
    let bus = TestBus::connect(&endpoint, &prefix).await;
    let outputs = bus.subscribe(&bus.key(topics::POLICY_OUTPUT, &[])).await;
    let own = bus.subscribe(&bus.key(topics::HEALTH, &["lfd-run"])).await;
    let driver_args = kinematic_driver_args(&endpoint, &prefix, driver_extra);
    let mut driver = ChildProcess::spawn("kinematic_robot", &python(), &driver_args);
    assert!(
        driver.wait_output("episode 1 started", Duration::from_secs(120)),
        "the driver's episode did not start:\n{}\n---- lfd ----\n{}",
        driver.log(),
        lfd.log()
    );
    during(&driver);
    let status = lfd.wait_timeout(Duration::from_secs(300));
    // The supervisor's last health (once a second) before it stopped.
    let healths: Vec<Health> = decode_all(&own);
    let outs = decode_all(&outputs);
    driver.signal("TERM");
    driver.wait_timeout(Duration::from_secs(10));
    (status, lfd.log(), driver.log(), outs, healths)
}

/// The number after `prefix` in `text` (e.g. `in 3.2 ms`).
fn number_after(text: &str, prefix: &str) -> Option<f64> {
    let at = text.find(prefix)? + prefix.len();
    let rest = &text[at..];
    let end = rest
        .find(|c: char| !(c.is_ascii_digit() || c == '.'))
        .unwrap_or(rest.len());
    rest[..end].parse().ok()
}

/// A lockstep driver that sends a state with a NaN joint angle and one with a 6-element
/// `q_rad` gets each answered with `hold` for its tick, with the reason in the policy output,
/// at once: no lockstep timeout (2 s each before lfd-policy answered invalid states).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn invalid_states_of_a_lockstep_driver_are_answered_with_hold_and_the_reason() {
    let (status, out, driver, outputs, _) = faulty_driver_episode(
        "external_invalid",
        &[],
        &[
            "--lockstep",
            "--invalid-state",
            "5=nan",
            "--invalid-state",
            "9=short",
        ],
        |_| {},
    )
    .await;
    assert!(
        status.is_some_and(|s| s.success()),
        "{status:?}\n{out}\n---- driver ----\n{driver}"
    );
    for (tick, kind, reason) in [
        (5, "nan", "q_rad[3] is NaN"),
        (
            9,
            "short",
            "q_rad: invalid length 6, expected an array of length 7",
        ),
    ] {
        let line = format!("the invalid state of tick {tick} ({kind}) was answered with hold in ");
        let ms = number_after(&driver, &line)
            .unwrap_or_else(|| panic!("the driver did not report `{line}`:\n{driver}"));
        println!("tick {tick} ({kind}): answered with hold in {ms:.1} ms");
        assert!(
            ms < 1000.0,
            "answered after {ms} ms, not before the 2 s lockstep timeout"
        );
        let o = outputs
            .iter()
            .find(|o| o.tick == tick && o.safe_reason.is_some())
            .unwrap_or_else(|| panic!("no safe policy output for tick {tick}"));
        assert_eq!(o.mode, lfd_msg::robot::ControlMode::Hold, "{o:?}");
        let r = o.safe_reason.as_deref().unwrap_or_default();
        assert!(r.contains(reason), "tick {tick}: {r}");
    }
    assert!(
        !driver.contains("lockstep timeout") && !out.contains("lockstep_timeouts"),
        "{driver}"
    );
    // The episode went on to the driver's own outcome.
    assert!(out.contains("episode 1 (seed 1): "), "{out}");
    assert!(!out.contains("episode 1 (seed 1): Aborted"), "{out}");
}

/// A real-time driver whose states stop for 5 s while its process, token and health go on:
/// `lfd run` reports the stall within its threshold (25 periods of 20 ms, 0.5 s), shows it in
/// its health (`health/lfd-run`), reports the resumption, and the episode goes on.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stalled_state_stream_is_reported_and_its_resumption_too() {
    let (status, out, driver, _, healths) = faulty_driver_episode(
        "external_stall",
        &[],
        &[
            "--realtime",
            "--time-limit-secs",
            "15",
            "--stall-states",
            "1=5",
        ],
        |_| {},
    )
    .await;
    assert!(
        status.is_some_and(|s| s.success()),
        "{status:?}\n{out}\n---- driver ----\n{driver}"
    );
    assert!(driver.contains("states stalled for 5 s"), "{driver}");
    let silent = number_after(&out, "robot/state from `sim` stalled: nothing for ")
        .unwrap_or_else(|| panic!("no stall reported:\n{out}"));
    println!("stall reported after {silent:.2} s of silence");
    assert!(
        (0.5..1.5).contains(&silent),
        "reported after {silent} s, threshold 0.5 s"
    );
    let after = number_after(&out, "robot/state from `sim` resumed after a stall of ")
        .unwrap_or_else(|| panic!("no resumption reported:\n{out}"));
    assert!(
        (4.5..7.0).contains(&after),
        "a stall of {after} s, not ~5 s"
    );
    let stalls = healths
        .iter()
        .filter_map(|h| h.counters.get("stalls/robot/state").copied())
        .fold(0.0, f64::max);
    let longest = healths
        .iter()
        .filter_map(|h| h.counters.get("longest_stall_secs/robot/state").copied())
        .fold(0.0, f64::max);
    assert_eq!(stalls, 1.0, "health/lfd-run: {:?}", healths.last());
    assert!(longest > 4.0, "longest stall in health: {longest}");
    assert!(
        healths
            .iter()
            .any(|h| h.counters.get("stalled/robot/state") == Some(&1.0)),
        "no health said stalled"
    );
    assert!(!out.contains("Aborted"), "{out}");
}

/// A driver frozen for 5 s (SIGSTOP: its liveliness token goes after the 1 s lease) comes
/// back within the grace (`--external-grace-secs 10`): the run goes on and the episode ends
/// with the driver's own outcome.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_driver_frozen_for_5_s_is_survived_within_the_grace() {
    let (status, out, driver, _, _) = faulty_driver_episode(
        "external_freeze",
        &["--external-grace-secs", "10"],
        &["--realtime", "--time-limit-secs", "15"],
        |d| {
            std::thread::sleep(Duration::from_millis(500));
            d.signal("STOP");
            std::thread::sleep(Duration::from_secs(5));
            d.signal("CONT");
        },
    )
    .await;
    assert!(
        status.is_some_and(|s| s.success()),
        "{status:?}\n{out}\n---- driver ----\n{driver}"
    );
    let away = number_after(&out, "sim is back (out of sight for ")
        .unwrap_or_else(|| panic!("the driver's return was not reported:\n{out}"));
    assert!((3.0..10.0).contains(&away), "out of sight {away} s");
    assert!(
        out.contains("within the grace of 10 s: the run goes on"),
        "{out}"
    );
    assert!(out.contains("episode 1 (seed 1): "), "{out}");
    assert!(!out.contains("Aborted"), "{out}");
}
