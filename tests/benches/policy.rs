//! lfd-policy's state -> command latency per task: this process plays the robot (and, for
//! peg-in-hole, the vision: a complete pixel state before each robot state) for an lfd-policy
//! process on loopback, and measures the robot/state -> robot/command hop, beside the policy's
//! own `PolicyOutput.compute_ns` (receipt of the state to the command's publication; peg:
//! re-linearisation and the OC re-solve included) and the raw zenoh round trip of a small
//! message. Models trained here from robot_sim's demonstrations (data seed 0).
//!
//! `cargo build --release -p lfd_policy && cargo bench -p lfd_tests --bench policy`

use lfd_msg::policy::PolicyOutput;
use lfd_msg::robot::{ControlMode, RobotCommand, RobotState};
use lfd_msg::topics;
use lfd_msg::vision::{CameraPixels, PixelState, PixelStatus};
use lfd_msg::{ClockKind, Header};
use lfd_tasks::{CalibrationModel, Recipe, Task};
use lfd_tests::{TIMEOUT, TestBus, next_msg};
use std::time::Instant;

const N: usize = 300;

fn main() {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("a runtime");
    rt.block_on(run());
}

fn pct(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[((v.len() - 1) as f64 * p).round() as usize]
}

fn state(tick: u64, stamp: u64, q: [f64; 7]) -> RobotState {
    RobotState::at_rest(
        Header::new("bench", tick, stamp, ClockKind::Sim),
        tick,
        ControlMode::Hold,
        q,
        [0.5, 0.0, 0.4],
    )
}

async fn run() {
    println!("| path | p50 (us) | p99 (us) |\n| --- | --- | --- |");
    let dir = std::env::temp_dir().join(format!("lfd-policy-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("a folder");
    for task in [Task::Obstacle, Task::PegInHole] {
        let recipe = Recipe::default_for(task);
        let data = match task {
            Task::Obstacle => {
                robot_sim::demos::obstacle::demonstrations(0)
                    .expect("demos")
                    .0
            }
            _ => robot_sim::demos::peg::demonstrations(0).expect("demos").0,
        };
        let x0 = data.demos[0].x[0].clone();
        let model = lfd_tasks::train(&[data], &recipe, &mut |_| {}).expect("train");
        let mp = dir.join(format!("{}.model", task.name()));
        model.save(&mp).expect("save");
        let mut args = vec![
            "--task".to_owned(),
            task.name().to_owned(),
            "--model".into(),
        ];
        args.push(mp.display().to_string());
        if let Some(r) = &recipe.calibration {
            let m = robot_sim::demos::peg::jacobian_motion(0).expect("motion");
            let c = CalibrationModel::fit(&m, r, &mut |_| {}).expect("calibration");
            let cp = dir.join("calibration.model");
            c.save(&cp).expect("save");
            args.extend(["--calibration".into(), cp.display().to_string()]);
        }
        let bus = TestBus::open(&format!("bench_policy_{}", task.name())).await;
        let outputs = bus.subscribe(&bus.key(topics::POLICY_OUTPUT, &[])).await;
        let commands = bus.subscribe(&bus.key(topics::ROBOT_COMMAND, &[])).await;
        let a: Vec<&str> = args.iter().map(String::as_str).collect();
        let _policy = bus.start("policy", "lfd-policy", &a).await;
        let states = bus
            .matched_publisher(&bus.key(topics::ROBOT_STATE, &[]), TIMEOUT)
            .await;
        let pixels = if task == Task::PegInHole {
            Some(
                bus.matched_publisher(&bus.key(topics::VISION_PIXEL_STATE, &[]), TIMEOUT)
                    .await,
            )
        } else {
            None
        };
        assert!(bus.wait_matched("policy", "robot/command", TIMEOUT).await);
        let q = if task == Task::Obstacle {
            x0[..7].try_into().expect("7 joints")
        } else {
            [0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8]
        };
        let (mut hop, mut compute) = (Vec::new(), Vec::new());
        for k in 0..N as u64 {
            let stamp = 1_000_000_000 + k * 20_000_000;
            if let Some(pixels) = &pixels {
                let x: [f64; 4] = x0[..4].try_into().expect("4 pixels");
                let cam = |i: usize| CameraPixels {
                    displacement_px: Some([x[2 * i], x[2 * i + 1]]),
                    status: PixelStatus::Fresh,
                    measured_ns: stamp,
                    frame_ns: stamp,
                };
                let p = PixelState {
                    header: Header::new("bench", k, stamp, ClockKind::Sim),
                    cameras: ["cam1".into(), "cam2".into()],
                    pixels: [cam(0), cam(1)],
                    x_px: Some(x),
                };
                pixels
                    .put(lfd_msg::encode(&p).expect("enc"))
                    .await
                    .expect("put");
            }
            let s = state(k, stamp, q);
            let t0 = Instant::now();
            states
                .put(lfd_msg::encode(&s).expect("enc"))
                .await
                .expect("put");
            let c = next_msg::<RobotCommand>(&commands, TIMEOUT)
                .await
                .expect("cmd");
            hop.push(t0.elapsed().as_secs_f64() * 1e6);
            let o = next_msg::<PolicyOutput>(&outputs, TIMEOUT)
                .await
                .expect("out");
            assert!(
                o.safe_reason.is_none() && c.mode != ControlMode::Hold,
                "{o:?}"
            );
            compute.push(o.compute_ns as f64 * 1e-3);
        }
        let name = task.name();
        println!(
            "| {name}: state -> command hop | {:.0} | {:.0} |",
            pct(&mut hop, 0.5),
            pct(&mut hop, 0.99)
        );
        println!(
            "| {name}: compute_ns inside lfd-policy | {:.0} | {:.0} |",
            pct(&mut compute, 0.5),
            pct(&mut compute, 0.99)
        );
    }
}
