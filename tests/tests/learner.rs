//! lfd-learner against the services: lfd-sim resets to a demonstration's start; recording
//! the expert's obstacle and peg-in-hole demonstrations; calibrating the cameras (the learned
//! Jacobian against the true one, versions 1 then 2); training (versions, a corrupt dataset).
//!
//! Needs the binaries: `cargo build --release -p lfd_sim -p lfd_vision -p lfd_expert -p
//! lfd_learner`. Run: `cargo test --release -p lfd_tests --test learner -- --nocapture`.

use lfd_data::{Dataset, PixelSource};
use lfd_msg::learner::{LearnerProgress, ModelUpdate};
use lfd_msg::robot::RobotState;
use lfd_msg::sim::{EpisodePhase, EpisodeStatus};
use lfd_msg::topics;
use lfd_msg::vision::GroundTruthPixels;
use lfd_tasks::{CalibrationModel, TaskModel};
use lfd_tests::{TIMEOUT, TestBus, decode_all, next_msg, run_learner, temp_dir};
use nalgebra::{DMatrix, Point3};
use robot_sim::camera::CameraModel;
use robot_sim::episodes::demonstration_start_posture;
use robot_sim::panda::PandaSim;
use robot_sim::postures::PostureSampler;
use robot_sim::scenes::Scene;
use std::collections::BTreeMap;
use std::time::Duration;

/// Largest relative Frobenius error of the calibrated Jacobian at start-region points. Measured
/// (10 s of motion, seed 2): 0.02 at the run's own start, up to 0.26 at starts 15-17 cm away
/// from it (the model extrapolates the few centimetres the motion covers).
const JACOBIAN_REL_TOL: f64 = 0.35;

fn progress_of(sub_msgs: &[LearnerProgress]) -> &LearnerProgress {
    sub_msgs
        .iter()
        .rev()
        .find(|p| p.finished)
        .expect("a final progress message")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sim_resets_to_a_demonstration_start() {
    let bus = TestBus::open("demo_reset").await;
    let states = bus.subscribe(&bus.key(topics::ROBOT_STATE, &[])).await;
    let _sim = bus
        .start("sim", "lfd-sim", &["--scene", "obstacle", "--lockstep"])
        .await;
    for index in [0u32, 9] {
        let mut req = bus.reset(42);
        req.demonstration = Some(index);
        bus.episode(&req).await.expect("a reset reply");
        let s = loop {
            let s = next_msg::<RobotState>(&states, TIMEOUT)
                .await
                .expect("a robot state");
            if s.tick == 0 {
                break s;
            }
        };
        let want = demonstration_start_posture(Scene::ObstacleNavigation, 42, index).unwrap();
        let err = (0..7)
            .map(|j| (s.q_rad[j] - want[j]).abs())
            .fold(0.0, f64::max);
        assert!(
            err < 1e-6,
            "demonstration {index}: {:?} vs {want:?}",
            s.q_rad
        );
    }
    let mut both = bus.reset(42);
    both.demonstration = Some(1);
    both.posture_rad = Some([0.0; 7]);
    let err = bus.episode(&both).await.expect_err("refused");
    assert!(err.contains("demonstration"), "{err}");
}

/// Starts lfd-sim (lockstep, `scene`) and lfd-expert (`task`), records two demonstrations with
/// `lfd-learner record` and reads the dataset back.
async fn record_two(bus: &TestBus, scene: &str, task: &str) -> Dataset {
    let _sim = bus
        .start("sim", "lfd-sim", &["--scene", scene, "--lockstep"])
        .await;
    let _expert = bus.start("expert", "lfd-expert", &["--task", task]).await;
    assert!(bus.wait_matched("expert", "robot/command", TIMEOUT).await);
    let dir = temp_dir(&format!("record_{task}"));
    let d = dir.to_str().unwrap();
    let (status, log) = run_learner(
        bus,
        &["record", "--task", task, "--dir", d, "--demos", "2"],
        Duration::from_secs(900),
    )
    .await;
    assert!(status.is_some_and(|s| s.success()), "{log}");
    Dataset::load(&dir.join(format!("{task}.dataset"))).expect("the dataset reads back")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn wiping_demonstrations_last_what_the_papers_did() {
    let bus = TestBus::open("record_wiping").await;
    let ds = record_two(&bus, "wiping", "wiping").await;
    assert_eq!(ds.state_names, lfd_tasks::Task::Wiping.state_columns());
    // The cyclic demonstration (about three turns) then a recovery, not 20 s each.
    let secs: Vec<f64> = ds
        .demos
        .iter()
        .map(|d| d.t_secs.last().copied().unwrap_or(0.0) + ds.sample_period_secs)
        .collect();
    let want = [
        lfd_sim::episode::WIPING_CYCLIC_DEMONSTRATION_SECS,
        lfd_sim::episode::WIPING_RECOVERY_DEMONSTRATION_SECS,
    ];
    for (got, want) in secs.iter().zip(want) {
        assert!((got - want).abs() < 0.1, "{secs:?} s, want {want} s");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn records_two_obstacle_demonstrations() {
    let bus = TestBus::open("record_obstacle").await;
    let progress = bus.subscribe(&bus.key(topics::LEARNER_PROGRESS, &[])).await;
    let ds = record_two(&bus, "obstacle", "obstacle").await;
    assert_eq!(ds.demos.len(), 2);
    assert_eq!((ds.state_names.len(), ds.command_names.len()), (7, 7));
    assert_eq!(ds.pixel_source, None);
    for demo in &ds.demos {
        assert!(demo.len() > 100, "{} samples", demo.len());
        assert!(demo.x.iter().all(|x| x.len() == 7));
        assert!(demo.u.iter().all(|u| u.len() == 7));
        // The demonstration goes on 0.6 s after its success (the simulator's settling time
        // for demonstration episodes): it ends at rest at the grasp pose.
        let settle = lfd_sim::episode::demonstration_settle_secs(Scene::ObstacleNavigation);
        let last = demo.t_secs.last().copied().unwrap_or(0.0);
        let tail: Vec<f64> = demo
            .t_secs
            .iter()
            .zip(&demo.u)
            .filter(|(t, _)| **t >= last - 0.5 * settle)
            .flat_map(|(_, u)| u.iter().map(|v| v.abs()))
            .collect();
        assert!(
            tail.len() >= 7 * 10,
            "{} values in the last {settle} s",
            tail.len()
        );
        let peak = tail.iter().copied().fold(0.0, f64::max);
        assert!(peak < 0.1, "still moving at the end: {peak} rad/s");
    }
    println!(
        "obstacle: {} and {} samples",
        ds.demos[0].len(),
        ds.demos[1].len()
    );
    let p = decode_all::<LearnerProgress>(&progress);
    let last = progress_of(&p);
    assert_eq!(last.error, None);
    assert!(p.len() >= 3, "{} progress messages", p.len());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn records_peg_in_hole_demonstrations_through_the_tracker() {
    let bus = TestBus::open("record_peg").await;
    let gt = bus
        .subscribe(&topics::SIM_GROUND_TRUTH.wildcard(&bus.prefix).unwrap())
        .await;
    let episodes = bus.subscribe(&bus.key(topics::SIM_EPISODE, &[])).await;
    // As `lfd demos record peg-in-hole`: the peg's last value is held while it is in the tube.
    let _vision = bus
        .start(
            "vision",
            "lfd-vision",
            &["--cameras", "cam1,cam2", "--max-hold-ms", "10000"],
        )
        .await;
    let _expert = bus
        .start(
            "expert",
            "lfd-expert",
            &["--task", "peg-in-hole", "--wait-pixels"],
        )
        .await;
    let _sim = bus
        .start("sim", "lfd-sim", &["--scene", "peg-in-hole", "--lockstep"])
        .await;
    assert!(bus.wait_matched("expert", "robot/command", TIMEOUT).await);
    let dir = temp_dir("record_peg");
    let d = dir.to_str().unwrap();
    let (status, log) = run_learner(
        &bus,
        &[
            "record",
            "--task",
            "peg-in-hole",
            "--dir",
            d,
            "--demos",
            "2",
        ],
        Duration::from_secs(1200),
    )
    .await;
    assert!(status.is_some_and(|s| s.success()), "{log}");
    let ds = Dataset::load(&dir.join("peg_in_hole.dataset")).expect("the dataset reads back");
    assert_eq!(ds.demos.len(), 2);
    assert_eq!(ds.pixel_source, Some(PixelSource::Tracker));
    assert_eq!((ds.state_names.len(), ds.command_names.len()), (4, 3));
    // The tracker's values against the projected ground truth of the same frames.
    // Per camera, the projected displacement (peg - hole) by frame stamp.
    let mut truth: BTreeMap<String, BTreeMap<u64, [f64; 2]>> = BTreeMap::new();
    for g in decode_all::<GroundTruthPixels>(&gt) {
        if let (Some(r), Some(b)) = (g.red_px, g.blue_px) {
            truth
                .entry(g.camera.clone())
                .or_default()
                .insert(g.header.stamp_ns, [r[0] - b[0], r[1] - b[1]]);
        }
    }
    let near = |cam: &str, stamp: u64| -> Option<[f64; 2]> {
        truth
            .get(cam)?
            .range(stamp.saturating_sub(1_000_000)..=stamp + 1_000_000)
            .next()
            .map(|(_, v)| *v)
    };
    let started: Vec<EpisodeStatus> = decode_all::<EpisodeStatus>(&episodes)
        .into_iter()
        .filter(|e| e.phase == EpisodePhase::Ended)
        .filter(|e| {
            matches!(
                e.outcome,
                Some(
                    lfd_msg::sim::OutcomeClass::Success | lfd_msg::sim::OutcomeClass::SuccessTouch
                )
            )
        })
        .collect();
    assert_eq!(started.len(), 2, "two successful episodes");
    for (demo, end) in ds.demos.iter().zip(&started) {
        // The episode's first stamp: its end stamp minus its duration.
        let end_ns = end.header.stamp_ns;
        let first_ns = end_ns - (end.time_secs * 1e9).round() as u64;
        let mut errs = Vec::new();
        for (t, x) in demo.t_secs.iter().zip(&demo.x) {
            let stamp = first_ns + (t * 1e9).round() as u64;
            let gt_x = near("cam1", stamp)
                .zip(near("cam2", stamp))
                .map(|(a, b)| [a[0], a[1], b[0], b[1]]);
            if let Some(g) = gt_x {
                let e = (0..4).map(|i| (x[i] - g[i]).powi(2)).sum::<f64>().sqrt();
                errs.push(e);
            }
        }
        assert!(!errs.is_empty(), "no ground truth matched the samples");
        let mut sorted = errs.clone();
        sorted.sort_by(f64::total_cmp);
        let last = demo.x.last().unwrap();
        println!(
            "peg demo: {} samples, {} matched to ground truth; tracker - truth: median {:.2} px, \
             90 % {:.2} px, max {:.2} px; last 10 samples' error {:.2?}; final state {last:.1?}",
            demo.len(),
            errs.len(),
            sorted[sorted.len() / 2],
            sorted[sorted.len() * 9 / 10],
            sorted[sorted.len() - 1],
            &errs[errs.len().saturating_sub(10)..]
        );
        assert!(sorted[sorted.len() / 2] < 3.0, "median tracker error");
    }
    println!(
        "learner log:\n{}",
        log.lines()
            .filter(|l| l.contains("recorded") || l.contains("written"))
            .collect::<Vec<_>>()
            .join("\n")
    );
}

/// The true pixel Jacobian (4x3, px/m) at the sim's posture: the peg's tracked point moves
/// one to one with the tip (orientation held).
fn true_jacobian(sim: &PandaSim, cams: &[CameraModel]) -> DMatrix<f64> {
    let peg = sim.tracked_points_metres().unwrap().0;
    let h = 1e-5;
    DMatrix::from_fn(4, 3, |r, c| {
        let cam = &cams[r / 2];
        let (mut plus, mut minus) = (peg, peg);
        plus[c] += h;
        minus[c] -= h;
        let p = cam.project(&Point3::from(plus)).unwrap()[r % 2];
        let m = cam.project(&Point3::from(minus)).unwrap()[r % 2];
        (p - m) / (2.0 * h)
    })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn calibrates_the_cameras_and_publishes_versions() {
    let bus = TestBus::open("calibrate").await;
    let models = bus
        .subscribe(&bus.key(topics::LEARNER_MODEL, &["calibration"]))
        .await;
    let progress = bus.subscribe(&bus.key(topics::LEARNER_PROGRESS, &[])).await;
    let _vision = bus
        .start("vision", "lfd-vision", &["--cameras", "cam1,cam2"])
        .await;
    let _sim = bus
        .start("sim", "lfd-sim", &["--scene", "peg-in-hole", "--lockstep"])
        .await;
    let dir = temp_dir("calibrate");
    let d = dir.to_str().unwrap();
    for (run, seed) in [(1u64, "1"), (2, "2")] {
        let started = std::time::Instant::now();
        let (status, log) = run_learner(
            &bus,
            &["calibrate", "--dir", d, "--seed", seed],
            Duration::from_secs(900),
        )
        .await;
        assert!(status.is_some_and(|s| s.success()), "{log}");
        println!(
            "calibration run {run}: {:.1} s wall; {}",
            started.elapsed().as_secs_f64(),
            log.lines()
                .find(|l| l.contains("random motion:"))
                .unwrap_or("")
        );
        let update = next_msg::<ModelUpdate>(&models, TIMEOUT)
            .await
            .expect("a model update");
        assert_eq!(
            (update.model.as_str(), update.version),
            ("calibration", run)
        );
        let file = std::fs::read(dir.join("calibration.model")).unwrap();
        assert_eq!(update.file, file, "the update carries the file as written");
        let p = decode_all::<LearnerProgress>(&progress);
        assert_eq!(progress_of(&p).error, None);
    }
    assert!(Dataset::load(&dir.join("calibration.dataset")).is_ok());
    let cal = CalibrationModel::load(&dir.join("calibration.model")).unwrap();
    assert_eq!(cal.version, 2);
    // The Jacobian against the true one at start-region points.
    let mut sim = PandaSim::new(Scene::PegInHole, 0).unwrap();
    let cams: Vec<CameraModel> = ["cam1", "cam2"]
        .iter()
        .map(|c| CameraModel::from_mujoco(sim.model(), sim.data(), c, 320, 240).unwrap())
        .collect();
    let mut sampler = PostureSampler::peg_in_hole(2).unwrap();
    let mut errs = Vec::new();
    // The calibration run's own start first (lfd-sim's start for seed 2), then others.
    let mut postures = vec![robot_sim::episodes::start_posture(Scene::PegInHole, 2).unwrap()];
    postures.extend(sampler.sample_n(8).unwrap().iter().map(|p| p.q_rad));
    for q in &postures {
        sim.set_posture(q).unwrap();
        let tip = sim.robot_state().ee_pos_metres;
        let want = true_jacobian(&sim, &cams);
        let got = cal.jacobian(&tip).unwrap();
        let err = (&got - &want).norm() / want.norm();
        println!("tip {tip:.3?}: relative Frobenius error {err:.3}");
        errs.push(err);
    }
    let worst = errs.iter().copied().fold(0.0, f64::max);
    println!(
        "Jacobian: at the run's start {:.3}, mean {:.3}, worst {worst:.3}",
        errs[0],
        errs.iter().sum::<f64>() / errs.len() as f64
    );
    assert!(worst < JACOBIAN_REL_TOL, "worst relative error {worst}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn trains_versions_and_refuses_a_corrupt_dataset() {
    let bus = TestBus::open("train").await;
    let models = bus
        .subscribe(&bus.key(topics::LEARNER_MODEL, &["obstacle"]))
        .await;
    let progress = bus.subscribe(&bus.key(topics::LEARNER_PROGRESS, &[])).await;
    let dir = temp_dir("train");
    let d = dir.to_str().unwrap();
    let (ds, _) = robot_sim::demos::obstacle::demonstrations_n(1, 2, 1).unwrap();
    let dataset_path = dir.join("obstacle.dataset");
    ds.save(&dataset_path).unwrap();
    let model_path = dir.join("obstacle.model");
    for version in [1u64, 2] {
        let started = std::time::Instant::now();
        let (status, log) = run_learner(
            &bus,
            &["train", "--task", "obstacle", "--dir", d],
            Duration::from_secs(900),
        )
        .await;
        assert!(status.is_some_and(|s| s.success()), "{log}");
        println!(
            "train obstacle ({} demos): {:.1} s wall",
            ds.demos.len(),
            started.elapsed().as_secs_f64()
        );
        let m = TaskModel::load(&model_path).unwrap();
        assert_eq!(m.version, version);
        let update = next_msg::<ModelUpdate>(&models, TIMEOUT)
            .await
            .expect("a model update");
        assert_eq!(update.version, version);
        assert_eq!(update.file, std::fs::read(&model_path).unwrap());
    }
    let _ = decode_all::<LearnerProgress>(&progress);
    // A truncated dataset: the job fails naming the file, the model stays as it was.
    let before = std::fs::read(&model_path).unwrap();
    let bytes = std::fs::read(&dataset_path).unwrap();
    std::fs::write(&dataset_path, &bytes[..bytes.len() / 2]).unwrap();
    let (status, log) = run_learner(
        &bus,
        &["train", "--task", "obstacle", "--dir", d],
        Duration::from_secs(300),
    )
    .await;
    assert!(status.is_some_and(|s| !s.success()), "{log}");
    let name = dataset_path.display().to_string();
    assert!(log.contains(&name) && log.contains("truncated"), "{log}");
    assert_eq!(std::fs::read(&model_path).unwrap(), before);
    let p = decode_all::<LearnerProgress>(&progress);
    let err = progress_of(&p).error.clone().expect("an error");
    assert!(err.contains(&name), "{err}");
    // A flipped payload byte: a checksum error naming the file.
    let mut flipped = bytes.clone();
    let at = flipped.len() - 10;
    flipped[at] ^= 0x55;
    std::fs::write(&dataset_path, &flipped).unwrap();
    let (status, log) = run_learner(
        &bus,
        &["train", "--task", "obstacle", "--dir", d],
        Duration::from_secs(300),
    )
    .await;
    assert!(status.is_some_and(|s| !s.success()), "{log}");
    assert!(
        log.contains(&name) && log.contains("checksum mismatch"),
        "{log}"
    );
    assert_eq!(std::fs::read(&model_path).unwrap(), before);
    // A dataset of a newer format version (the envelope's `version` 1 made 2): refused as such.
    let at = bytes
        .windows(9)
        .position(|w| w == b"\x67version\x01")
        .expect("the envelope's version field");
    let mut v2 = bytes.clone();
    v2[at + 8] = 0x02;
    std::fs::write(&dataset_path, &v2).unwrap();
    let (status, log) = run_learner(
        &bus,
        &["train", "--task", "obstacle", "--dir", d],
        Duration::from_secs(300),
    )
    .await;
    assert!(status.is_some_and(|s| !s.success()), "{log}");
    assert!(
        log.contains(&name) && log.contains("version 2 is not supported"),
        "{log}"
    );
    assert_eq!(std::fs::read(&model_path).unwrap(), before);
    // No temporary file was left behind by any of the failed jobs.
    let left: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains(".tmp."))
        .collect();
    assert!(left.is_empty(), "temporary files left: {left:?}");
}
