//! The arm scenes (obstacle, peg-in-hole, wiping): the tick loop on a thread of its own, fed by
//! the command subscriber and the episode-control queryable.
//!
//! Per tick `k`, in this order on one session and one priority (so a subscriber of the robot
//! state has everything else of the tick already): the ground-truth pixels and frames of each
//! camera (camera ticks only), the scene truth, the clock, then the robot state `k`. Then the
//! command for `k` (lockstep: the one naming tick `k`; real time: the latest valid one) is
//! applied for one control period.

//!
//! This file holds the async side ([`run`]: the publishers, the command subscriber, the
//! episode-control queryable, the simulation thread) and the tick loop's state; `tick.rs` the
//! tick loop (commands checked and applied, the physics stepped, each tick published);
//! `control.rs` the episode control (reset, push, move, end, status) and the status replies.
use crate::Cli;
use anyhow::{Context, Result, anyhow};
use lfd_msg::camera::Frame;
use lfd_msg::robot::{RobotCommand, RobotState as WireState};
use lfd_msg::sim::{
    EpisodeReply, EpisodeRequest, EpisodeStatus, SceneTruth as WireTruth, SimClock,
};
use lfd_msg::topics::{self, Qos};
use lfd_msg::vision::GroundTruthPixels;
use lfd_service::{HealthCounters, Publisher, Service};
use lfd_sim::episode::{Judge, Verdict};
use robot_sim::camera::CameraModel;
use robot_sim::panda::{Command, PandaSim};
use robot_sim::render::RenderThread;
use robot_sim::scenes::Scene;
use robot_sim::wire::TickFlags;
use std::sync::mpsc;
use std::time::{Duration, Instant};
use tokio::sync::oneshot;

mod control;
mod tick;

/// Commands beyond this multiple of a limit are rejected; up to it they are clamped (and the
/// state says so).
pub const REJECT_BEYOND_LIMIT_FACTOR: f64 = 2.0;

/// What the async side hands the tick loop.
#[derive(Debug)]
enum Input {
    Command {
        key: String,
        cmd: RobotCommand,
    },
    Request {
        req: EpisodeRequest,
        reply: oneshot::Sender<Result<EpisodeReply, String>>,
    },
}

struct Publishers {
    state: Publisher<WireState>,
    truth: Publisher<WireTruth>,
    clock: Publisher<SimClock>,
    episode: Publisher<EpisodeStatus>,
    frames: Vec<Publisher<Frame>>,
    ground_truth: Vec<Publisher<GroundTruthPixels>>,
}

/// The cameras of a scene by default.
fn default_cameras(scene: Scene) -> &'static [&'static str] {
    match scene {
        Scene::PegInHole | Scene::Smoke => &["cam1", "cam2"],
        _ => &[],
    }
}

/// Runs an arm scene until SIGINT/SIGTERM.
pub async fn run(cli: &Cli) -> Result<()> {
    let scene = cli.scene.scene();
    let service = Service::start("sim", &cli.service).await?;
    let lockstep = cli.lockstep;
    let cameras: Vec<&str> = if cli.camera_hz == Some(0.0) {
        Vec::new()
    } else {
        default_cameras(scene).to_vec()
    };
    let frame_qos = if lockstep { Qos::Reliable } else { Qos::Latest };
    let mut frames = Vec::new();
    let mut ground_truth = Vec::new();
    for cam in &cameras {
        frames.push(
            service
                .publisher_with_qos(topics::CAMERA_FRAME, &[cam], frame_qos)
                .await?,
        );
        ground_truth.push(service.publisher(topics::SIM_GROUND_TRUTH, &[cam]).await?);
    }
    let pubs = Publishers {
        state: service.publisher(topics::ROBOT_STATE, &[]).await?,
        truth: service.publisher(topics::SIM_TRUTH, &[]).await?,
        clock: service.publisher(topics::SIM_CLOCK, &[]).await?,
        episode: service.publisher(topics::SIM_EPISODE, &[]).await?,
        frames,
        ground_truth,
    };

    let (tx, rx) = mpsc::channel::<Input>();
    // Commands go straight from zenoh's receiving thread to the tick loop (no async hop: the
    // lockstep loop waits on them).
    let cmd_tx = std::sync::Mutex::new(tx.clone());
    let _commands = service
        .subscribe_callback(topics::ROBOT_COMMAND, Some(&[]), move |r| {
            let tx = cmd_tx.lock().unwrap_or_else(|p| p.into_inner());
            let _ = tx.send(Input::Command {
                key: r.key,
                cmd: r.msg,
            });
        })
        .await?;
    // Episode control.
    let control_key = service.key(topics::SIM_EPISODE_CONTROL, &[])?;
    let queryable = service
        .session()
        .declare_queryable(control_key.clone())
        .await
        .map_err(|e| anyhow!("declaring the queryable {control_key}: {e}"))?;
    let health = service.health().clone();
    let req_tx = tx.clone();
    let query_task = tokio::spawn(async move {
        while let Ok(query) = queryable.recv_async().await {
            let key = query.key_expr().as_str().to_owned();
            let bytes = query
                .payload()
                .map(|p| p.to_bytes().to_vec())
                .unwrap_or_default();
            let req = match lfd_msg::decode::<EpisodeRequest>(&bytes) {
                Ok(req) => req,
                Err(e) => {
                    let reason = e.to_string();
                    health.reject(&key, &reason);
                    let _ = query.reply_err(reason).await;
                    continue;
                }
            };
            health.received();
            let (reply_tx, reply_rx) = oneshot::channel();
            if req_tx
                .send(Input::Request {
                    req,
                    reply: reply_tx,
                })
                .is_err()
            {
                let _ = query.reply_err("the simulator is stopping").await;
                break;
            }
            match reply_rx.await {
                Ok(Ok(reply)) => match lfd_msg::encode(&reply) {
                    Ok(bytes) => {
                        let _ = query.reply(key.clone(), bytes).await;
                    }
                    Err(e) => {
                        let _ = query.reply_err(e.to_string()).await;
                    }
                },
                Ok(Err(reason)) => {
                    health.reject(&key, &reason);
                    let _ = query.reply_err(reason).await;
                }
                Err(_) => {
                    let _ = query.reply_err("the simulator stopped").await;
                }
            }
        }
    });
    drop(tx);

    let config = LoopConfig {
        scene,
        lockstep,
        control_period_secs: 1.0 / cli.control_hz,
        camera_every: camera_every(cli, scene, &cameras)?,
        cameras: cameras.iter().map(|c| (*c).to_owned()).collect(),
        width: cli.width,
        height: cli.height,
        watchdog: Duration::from_millis(cli.watchdog_ms),
        lockstep_timeout: Duration::from_millis(cli.lockstep_timeout_ms),
        first_seed: cli.seed,
        source: service.name().to_owned(),
    };
    tracing::info!(
        scene = scene.name(),
        lockstep,
        control_hz = cli.control_hz,
        camera_hz = if config.camera_every > 0 {
            cli.control_hz / config.camera_every as f64
        } else {
            0.0
        },
        cameras = ?config.cameras,
        "simulator configured"
    );
    let handle = tokio::runtime::Handle::current();
    let shutdown = service.shutdown_signal();
    let health = service.health().clone();
    let sim_thread = std::thread::Builder::new()
        .name("sim".into())
        .spawn(move || {
            let mut world = World::new(config, pubs, health, handle)?;
            world.run(rx, shutdown)
        })
        .context("starting the simulation thread")?;
    service.set_state(lfd_msg::health::ServiceState::Running);
    let result = tokio::task::spawn_blocking(move || sim_thread.join())
        .await
        .map_err(|e| anyhow!("the simulation thread: {e}"))?
        .map_err(|_| anyhow!("the simulation thread panicked"))?;
    query_task.abort();
    service.stop().await?;
    result
}

fn camera_every(cli: &Cli, scene: Scene, cameras: &[&str]) -> Result<u64> {
    if cameras.is_empty() {
        return Ok(0);
    }
    let hz = cli.camera_hz.unwrap_or(match scene {
        Scene::PegInHole | Scene::Smoke => cli.control_hz,
        _ => 0.0,
    });
    if hz == 0.0 {
        return Ok(0);
    }
    let ratio = cli.control_hz / hz;
    if (ratio - ratio.round()).abs() > 1e-9 || ratio < 1.0 {
        anyhow::bail!(
            "--camera-hz {hz} must divide the control rate {} (e.g. {} or {})",
            cli.control_hz,
            cli.control_hz,
            cli.control_hz / 2.0
        );
    }
    Ok(ratio.round() as u64)
}

struct LoopConfig {
    scene: Scene,
    lockstep: bool,
    control_period_secs: f64,
    camera_every: u64,
    cameras: Vec<String>,
    width: u32,
    height: u32,
    watchdog: Duration,
    lockstep_timeout: Duration,
    first_seed: Option<u64>,
    source: String,
}

struct Episode {
    number: u64,
    seed: u64,
    start_time_secs: f64,
    time_limit_secs: f64,
    judge: Option<Judge>,
    ended: Option<Verdict>,
    /// A demonstration's success waiting for the end of its settling time (episode seconds).
    settling: Option<(Verdict, f64)>,
    /// How long a demonstration goes on after its success
    /// ([`lfd_sim::episode::demonstration_settle_secs`]); 0 for other episodes.
    settle_secs: f64,
    /// A push scheduled for a time of this episode (`EpisodeRequest::at_secs`).
    push: Option<ScheduledPush>,
}

/// A push waiting for its time.
struct ScheduledPush {
    at_secs: f64,
    force_newtons: [f64; 3],
    torque_newton_metres: [f64; 3],
    duration_secs: f64,
}

struct World {
    cfg: LoopConfig,
    pubs: Publishers,
    health: HealthCounters,
    rt: tokio::runtime::Handle,
    sim: PandaSim,
    renderer: Option<RenderThread>,
    camera_models: Vec<CameraModel>,
    tick: u64,
    time_offset_ns: u64,
    episode: Option<Episode>,
    episodes_started: u64,
    command: Command,
    last_command_at: Instant,
    flags: TickFlags,
    command_key: String,
}
