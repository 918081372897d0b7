//! Unit tests of the supervisor's logic that needs no zenoh session: what each service is
//! started with, the restart decisions, a restarted service's detection, the children's
//! stopping, and the formatting of what is reported.

use super::launch::{
    Customise, Launch, Spec, expert_spec, policy_spec, required_edges, sim_spec, specs,
};
use super::outcome_name;
use super::process::{Children, Running, restart_attempt, restart_summary, stop_report, tail};
use super::pump::uptime_went_back;
use super::smoke::{describe, err_px};
use super::status::number;
use crate::cache::StageFiles;
use lfd_deploy::{CameraSource, Controller, Deployment, RobotSource, Task};
use lfd_msg::sim::OutcomeClass;
use lfd_msg::vision::Blob;
use std::collections::BTreeMap;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn launch(task: Task) -> Launch {
    Launch {
        view_port: None,
        task,
        realtime: false,
        camera_hz: None,
        frames: 20,
        robot: RobotSource::Sim,
        cameras: CameraSource::Sim,
        camera_sources: Vec::new(),
    }
}

fn names(specs: &[Spec]) -> Vec<&'static str> {
    specs.iter().map(|s| s.name).collect()
}

fn spec<'a>(specs: &'a [Spec], name: &str) -> &'a Spec {
    specs
        .iter()
        .find(|s| s.name == name)
        .unwrap_or_else(|| panic!("no {name} in {:?}", names(specs)))
}

/// `flag`'s value in `args` (the argument after it).
fn value<'a>(args: &'a [String], flag: &str) -> Option<&'a str> {
    args.iter()
        .position(|a| a == flag)
        .and_then(|i| args.get(i + 1))
        .map(String::as_str)
}

fn files() -> StageFiles {
    StageFiles::new(Path::new("/cache"), lfd_tasks::Task::PegInHole)
}

#[test]
fn smoke_starts_vision_then_the_simulator_with_its_frames() {
    let mut l = launch(Task::Smoke);
    l.frames = 7;
    let s = specs(&l, &Controller::Expert, None);
    assert_eq!(names(&s), ["vision", "sim"]);
    let sim = spec(&s, "sim");
    assert_eq!(sim.bin, "lfd-sim");
    assert_eq!(value(&sim.args, "--scene"), Some("smoke"));
    assert_eq!(value(&sim.args, "--frames"), Some("7"));
    assert!(sim.args.contains(&"--lockstep".to_owned()));
    assert_eq!(
        value(&spec(&s, "vision").args, "--cameras"),
        Some("cam1,cam2")
    );
}

#[test]
fn the_view_starts_first_with_its_port_only_when_asked() {
    let mut l = launch(Task::PegInHole);
    l.view_port = Some(9001);
    let s = specs(&l, &Controller::Expert, None);
    assert_eq!(names(&s), ["view", "vision", "expert", "sim"]);
    let view = spec(&s, "view");
    assert_eq!(view.bin, "lfd-view");
    assert_eq!(value(&view.args, "--port"), Some("9001"));
    let s = specs(&launch(Task::PegInHole), &Controller::Expert, None);
    assert!(!names(&s).contains(&"view"));
}

#[test]
fn the_controller_starts_before_the_simulator_and_vision_first_in_peg_in_hole() {
    let s = specs(&launch(Task::PegInHole), &Controller::Expert, None);
    assert_eq!(names(&s), ["vision", "expert", "sim"]);
    let vision = spec(&s, "vision");
    assert_eq!(value(&vision.args, "--max-hold-ms"), Some("10000"));
    let expert = spec(&s, "expert");
    assert_eq!(value(&expert.args, "--task"), Some("peg-in-hole"));
    assert!(expert.args.contains(&"--wait-pixels".to_owned()));
    for (task, scene) in [(Task::Obstacle, "obstacle"), (Task::Wiping, "wiping")] {
        let s = specs(&launch(task), &Controller::Expert, None);
        assert_eq!(names(&s), ["expert", "sim"], "{scene}");
        assert_eq!(value(&spec(&s, "sim").args, "--scene"), Some(scene));
        assert!(
            !spec(&s, "expert")
                .args
                .contains(&"--wait-pixels".to_owned())
        );
    }
}

#[test]
fn the_learned_policy_gets_its_model_and_peg_in_hole_its_calibration() {
    let combo: lfd_tasks::Combination = "im+cs".parse().unwrap();
    let f = files();
    let s = specs(
        &launch(Task::Obstacle),
        &Controller::Policy(combo.clone()),
        Some(&f),
    );
    assert_eq!(names(&s), ["policy", "sim"]);
    let p = spec(&s, "policy");
    assert_eq!(
        (p.bin, value(&p.args, "--combination")),
        ("lfd-policy", Some("im+cs"))
    );
    assert_eq!(value(&p.args, "--model"), Some("/cache/peg_in_hole.model"));
    assert_eq!(value(&p.args, "--calibration"), None);
    let p = policy_spec(Task::PegInHole, &combo, &f);
    assert_eq!(
        value(&p.args, "--calibration"),
        Some("/cache/calibration.model")
    );
    // A policy controller without the stage files falls back to the expert's spec.
    let s = specs(&launch(Task::Obstacle), &Controller::Policy(combo), None);
    assert_eq!(names(&s), ["expert", "sim"]);
}

#[test]
fn an_external_robot_starts_no_simulator() {
    let mut l = launch(Task::Obstacle);
    l.robot = RobotSource::External;
    let combo = Controller::Policy("im+cs".parse().unwrap());
    let s = specs(&l, &combo, Some(&files()));
    assert_eq!(names(&s), ["policy"]);
}

#[test]
fn external_cameras_render_no_frames_and_the_expert_waits_for_no_pixels() {
    let mut l = launch(Task::PegInHole);
    l.cameras = CameraSource::External;
    l.camera_hz = Some(25.0);
    l.camera_sources = vec!["cam1=v4l2:/dev/video0".into(), "cam2=images:/x".into()];
    let s = specs(&l, &Controller::Expert, None);
    // External frames win over --camera-hz: the simulator renders none.
    assert_eq!(value(&spec(&s, "sim").args, "--camera-hz"), Some("0"));
    assert!(
        !spec(&s, "expert")
            .args
            .contains(&"--wait-pixels".to_owned())
    );
    let vision = &spec(&s, "vision").args;
    let sources: Vec<&str> = vision
        .iter()
        .enumerate()
        .filter(|(_, a)| *a == "--source")
        .map(|(i, _)| vision[i + 1].as_str())
        .collect();
    assert_eq!(sources, ["cam1=v4l2:/dev/video0", "cam2=images:/x"]);
}

#[test]
fn the_camera_rate_and_the_real_time_clock_reach_the_simulator() {
    let mut l = launch(Task::PegInHole);
    l.camera_hz = Some(10.0);
    l.realtime = true;
    let s = specs(&l, &Controller::Expert, None);
    let sim = &spec(&s, "sim").args;
    assert_eq!(value(sim, "--camera-hz"), Some("10"));
    assert!(sim.contains(&"--realtime".to_owned()) && !sim.contains(&"--lockstep".to_owned()));
    assert_eq!(
        sim_spec("wiping", false).args,
        ["--scene", "wiping", "--lockstep"]
    );
    assert_eq!(expert_spec(Task::Smoke).args, ["--task", "smoke"]);
}

#[test]
fn the_episodes_need_the_state_and_command_edges_and_in_peg_in_hole_the_cameras() {
    assert_eq!(
        required_edges(Task::Wiping, "policy"),
        [("sim", "robot/state"), ("policy", "robot/command")]
    );
    let peg = required_edges(Task::PegInHole, "expert");
    assert_eq!(peg.len(), 5);
    assert!(peg.contains(&("expert", "robot/command")));
    assert!(peg.contains(&("sim", "camera/cam2/frame")));
    assert!(peg.contains(&("vision", "vision/pixel_state")));
}

#[test]
fn a_deployment_adds_its_service_args_to_the_services_it_starts() {
    let text = r#"
task = "obstacle"
policy = "expert"

[hosts.a]
services = ["sim", "expert"]

[services.sim]
args = ["--camera-hz", "25"]
"#;
    let dep = Deployment::parse(Path::new("deploy/deployments/t.toml"), text).unwrap();
    let (_, host) = dep.host(Some("a")).unwrap();
    let mut sim = sim_spec("obstacle", false);
    dep.customise(host, &mut sim);
    assert_eq!(
        sim.args,
        ["--scene", "obstacle", "--lockstep", "--camera-hz", "25"]
    );
    let mut expert = expert_spec(Task::Obstacle);
    dep.customise(host, &mut expert);
    assert_eq!(expert.args, ["--task", "obstacle"]);
}

#[test]
fn a_dead_service_is_restarted_until_its_restarts_are_used_up() {
    // No restarts (the learning stages): the first death ends the run, with the bare report.
    assert_eq!(restart_attempt(0, 0), None);
    assert_eq!(stop_report("sim exited".into(), 0, 0), "sim exited");
    // --restarts 3: attempts 1, 2, 3, then the run ends and says how many there were.
    assert_eq!(restart_attempt(0, 3), Some(1));
    assert_eq!(restart_attempt(2, 3), Some(3));
    assert_eq!(restart_attempt(3, 3), None);
    assert_eq!(
        stop_report("sim exited".into(), 3, 3),
        "sim exited\n(restarted 3 time(s) already, --restarts 3)"
    );
}

#[test]
fn the_restart_summary_names_each_restarted_service() {
    let mut r: BTreeMap<&'static str, u32> = BTreeMap::new();
    assert_eq!(restart_summary(&r), "");
    r.insert("sim", 1);
    r.insert("policy", 2);
    assert_eq!(restart_summary(&r), "policy 2, sim 1");
}

#[test]
fn an_uptime_that_went_back_is_a_restart_but_jitter_is_not() {
    assert!(uptime_went_back(120.0, 0.4));
    assert!(!uptime_went_back(120.0, 119.8));
    assert!(!uptime_went_back(1.0, 2.0));
}

#[test]
fn tail_gives_the_last_lines_of_a_log_and_nothing_for_a_missing_one() {
    let dir = std::env::temp_dir().join(format!("lfd-sup-tail-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let log = dir.join("x.log");
    std::fs::write(&log, "a\nb\nc\nd\n").unwrap();
    assert_eq!(tail(&log, 2), "c\nd");
    assert_eq!(tail(&log, 10), "a\nb\nc\nd");
    assert_eq!(tail(&dir.join("missing.log"), 3), "");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A `sh -c SCRIPT` child in a process group of its own, as the supervisor starts services.
fn running(script: &str) -> Running {
    let child = Command::new("sh")
        .args(["-c", script])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .process_group(0)
        .spawn()
        .unwrap();
    Running {
        name: "sleeper",
        spec: sim_spec("smoke", false),
        child,
        log: PathBuf::from("/dev/null"),
        may_finish: false,
        exited: None,
        seen_alive: false,
    }
}

#[test]
fn stopping_terminates_each_child_and_kills_one_that_ignores_sigterm() {
    // The second child says when its trap is set: a SIGTERM sent before would end it as any
    // other.
    let ready = std::env::temp_dir().join(format!("lfd-sup-trap-{}", std::process::id()));
    let _ = std::fs::remove_file(&ready);
    let mut children = Children(vec![
        running("exec sleep 30"),
        running(&format!(
            "trap '' TERM; touch '{}'; sleep 30; sleep 30",
            ready.display()
        )),
    ]);
    let deadline = Instant::now() + Duration::from_secs(10);
    while !ready.exists() {
        assert!(
            Instant::now() < deadline,
            "the trapping child never started"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    let _ = std::fs::remove_file(&ready);
    let t = Instant::now();
    children.stop(Duration::from_millis(300), true, "test");
    assert!(t.elapsed() < Duration::from_secs(10), "{:?}", t.elapsed());
    use std::os::unix::process::ExitStatusExt;
    let signals: Vec<Option<i32>> = children
        .0
        .iter()
        .map(|r| r.exited.expect("reaped").signal())
        .collect();
    // SIGTERM (15) for the first; SIGKILL (9) for the one that ignored it.
    assert_eq!(signals, [Some(15), Some(9)]);
}

#[test]
fn dropping_the_children_kills_those_still_running() {
    let children = Children(vec![running("exec sleep 30")]);
    let pid = children.0[0].child.id();
    drop(children);
    // Reaped by the drop: the pid is no longer a child of this process.
    let alive = Path::new(&format!("/proc/{pid}")).exists()
        && std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|s| !s.contains(") Z "));
    assert!(!alive, "pid {pid} survived the drop");
}

#[test]
fn a_partial_blob_is_no_measurement() {
    let blob = |partial| {
        Some(Blob {
            u_px: 13.0,
            v_px: 14.0,
            area_px: 50.0,
            confidence: 1.0,
            partial,
        })
    };
    let truth = Some([10.0, 10.0]);
    assert_eq!(err_px(&blob(false), truth), Some(5.0));
    assert_eq!(err_px(&blob(true), truth), None);
    assert_eq!(err_px(&blob(false), None), None);
    assert!(describe(&blob(false), truth).ends_with("err 5.00 px"));
    assert!(describe(&blob(true), truth).contains("not a measurement"));
    assert_eq!(describe(&None, truth), "not seen");
}

#[test]
fn outcomes_and_progress_numbers_are_printed_as_named() {
    assert_eq!(
        outcome_name(Some(OutcomeClass::SuccessTouch)),
        "SuccessTouch"
    );
    assert_eq!(outcome_name(Some(OutcomeClass::Aborted)), "Aborted");
    assert_eq!(outcome_name(None), "-");
    assert_eq!(number(13.0), "13");
    assert_eq!(number(2.75), "2.8");
    assert_eq!(number(0.5), "0.5");
}
