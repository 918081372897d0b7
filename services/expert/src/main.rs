//! `lfd-expert`: the task's scripted demonstrator (robot_sim's experts) as a controller
//! service, driving the robot through `PREFIX/robot/command` like any controller.
//!
//! It subscribes to the robot state, the scene truth and the episode status. When an episode
//! starts it plans the expert from the episode's seed and its first state; then it answers
//! every robot state of the episode with one command naming the state's tick (what the
//! simulator's lockstep clock waits for). With `--wait-pixels` (peg-in-hole) it first waits
//! for the pixel state stamped like the robot state, so that a recorder sees states and
//! commands as the camera pipeline measured them.
//!
//! Simulation only: the expert uses privileged scene truth (where the hole is).
//!
//! ```text
//! lfd-expert --task obstacle --connect tcp/127.0.0.1:7447
//! ```

use anyhow::Result;
use clap::Parser;
use lfd_msg::ClockKind;
use lfd_msg::robot::RobotCommand;
use lfd_msg::sim::{
    EpisodeAction, EpisodePhase, EpisodeReply, EpisodeRequest, EpisodeStatus, SceneTruth,
};
use lfd_msg::topics;
use lfd_msg::vision::PixelState;
use lfd_service::{Received, Service, ServiceArgs, Subscriber, run_main};
use robot_sim::experts::TaskExpert;
use robot_sim::scenes::Scene;
use robot_sim::wire as convert;
use std::collections::BTreeMap;
use std::time::Duration;

/// The tasks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Task {
    /// Obstacle navigation (joint velocities).
    Obstacle,
    /// Peg-in-hole (peg-tip velocity).
    PegInHole,
    /// Board wiping (tip force).
    Wiping,
}

impl Task {
    fn scene(self) -> Scene {
        match self {
            Task::Obstacle => Scene::ObstacleNavigation,
            Task::PegInHole => Scene::PegInHole,
            Task::Wiping => Scene::Wiping,
        }
    }
}

#[derive(Debug, Parser)]
#[command(
    name = "lfd-expert",
    version,
    about = "The scripted expert as a controller service"
)]
struct Cli {
    #[command(flatten)]
    service: ServiceArgs,
    /// The task.
    #[arg(long, value_enum)]
    task: Task,
    /// Wait for the pixel state stamped like each robot state before answering it.
    #[arg(long)]
    wait_pixels: bool,
    /// How long to wait for the scene truth or the pixel state of a state (milliseconds).
    #[arg(long, default_value_t = 1000)]
    input_timeout_ms: u64,
}

struct Plan {
    episode: u64,
    start_ns: u64,
    expert: TaskExpert,
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    run_main("lfd-expert", || run(cli))
}

async fn run(cli: Cli) -> Result<()> {
    let service = Service::start("expert", &cli.service).await?;
    let states = service.subscriber(topics::ROBOT_STATE, Some(&[])).await?;
    let truths = service.subscriber(topics::SIM_TRUTH, Some(&[])).await?;
    let episodes = service.subscriber(topics::SIM_EPISODE, Some(&[])).await?;
    let pixels = if cli.wait_pixels {
        Some(
            service
                .subscriber(topics::VISION_PIXEL_STATE, Some(&[]))
                .await?,
        )
    } else {
        None
    };
    let commands = service.publisher(topics::ROBOT_COMMAND, &[]).await?;
    service.set_state(lfd_msg::health::ServiceState::Running);
    let timeout = Duration::from_millis(cli.input_timeout_ms);
    let scene = cli.task.scene();
    // Scene truths and pixel states by stamp, newest few only.
    let mut truth_at: BTreeMap<u64, SceneTruth> = BTreeMap::new();
    let mut pixels_at: BTreeMap<u64, PixelState> = BTreeMap::new();
    // The episode that started last (number, seed), and the expert planned for it.
    let mut started: Option<(u64, u64)> = None;
    let mut plan: Option<Plan> = None;
    let mut ended: u64 = 0;
    let mut failed_episode: Option<u64> = None;
    loop {
        let state = tokio::select! {
            r = states.recv() => match r { Some(r) => r, None => break },
            _ = service.shutdown_requested() => break,
        };
        let Received { msg: state, .. } = state;
        // What was published before the state has arrived before it: take it in.
        drain_episodes(&episodes, &mut started, &mut ended);
        drain(&truths, &mut truth_at, |t| t.header.stamp_ns);
        let stamp = state.header.stamp_ns;
        let Some(truth) = wait_for(&truths, &mut truth_at, stamp, timeout, |t| {
            t.header.stamp_ns
        })
        .await
        else {
            service.health().reject(
                states.key(),
                &format!(
                    "no scene truth stamped {stamp} ns within {timeout:?}: state tick {} skipped",
                    state.tick
                ),
            );
            continue;
        };
        if truth.episode != 0 && started.is_none_or(|(e, _)| e < truth.episode) {
            // An episode that started before this service joined: ask the simulator for it.
            match query_status(&service).await {
                Ok(s) if s.episode == truth.episode => {
                    started = Some((s.episode, s.seed));
                    if s.phase == EpisodePhase::Ended {
                        ended = ended.max(s.episode);
                    }
                }
                Ok(_) => continue,
                Err(e) => {
                    service.health().add("status_query_failures", 1.0);
                    tracing::warn!(error = %e, "cannot ask the simulator for the episode");
                    continue;
                }
            }
        }
        let Some((episode, seed)) = started else {
            continue;
        };
        if truth.episode != episode || ended >= episode {
            continue; // between episodes
        }
        if let Some(px) = &pixels {
            // A pixel state counts for stamp T once both cameras' frames of T are in it.
            drain(px, &mut pixels_at, PixelState::complete_stamp);
            if wait_for(
                px,
                &mut pixels_at,
                stamp,
                timeout,
                PixelState::complete_stamp,
            )
            .await
            .is_none()
            {
                service.health().add("pixel_state_timeouts", 1.0);
            }
        }
        let rs = convert::robot_state_of(&state);
        let st = convert::scene_truth_of(&truth);
        if failed_episode == Some(episode) {
            let hold = RobotCommand::hold(commands.next_header(stamp, ClockKind::Sim), state.tick);
            commands.put(&hold).await?;
            continue;
        }
        if plan.as_ref().is_none_or(|p| p.episode != episode) {
            match plan_with_retries(scene, seed, &rs, &st) {
                Ok((expert, attempts)) => {
                    tracing::info!(
                        episode,
                        seed,
                        attempts,
                        duration_secs = expert.duration_secs(),
                        "planned"
                    );
                    plan = Some(Plan {
                        episode,
                        start_ns: stamp,
                        expert,
                    });
                    service.health().add("plans", 1.0);
                }
                Err(e) => {
                    tracing::error!(episode, error = %e, "cannot plan this episode: answering hold until it ends");
                    service.health().add("plan_failures", 1.0);
                    failed_episode = Some(episode);
                    let hold =
                        RobotCommand::hold(commands.next_header(stamp, ClockKind::Sim), state.tick);
                    commands.put(&hold).await?;
                    continue;
                }
            }
        }
        let p = plan.as_mut().expect("planned above");
        let t_secs = stamp.saturating_sub(p.start_ns) as f64 * 1e-9;
        let command = p.expert.command(t_secs, &rs, &st);
        let mode = convert::mode_of(&command);
        let msg = RobotCommand {
            header: commands.next_header(stamp, ClockKind::Sim),
            tick: state.tick,
            mode,
            values: command.values().to_vec(),
        };
        commands.put(&msg).await?;
        service.health().add("commands", 1.0);
        // Keep the buffers small.
        truth_at.retain(|s, _| *s >= stamp);
        pixels_at.retain(|s, _| *s >= stamp);
    }
    service.stop().await
}

/// Plans attempts per episode: like a human demonstrator, the expert draws another plan (via
/// points, durations) from the episode's seed when one is not feasible (an IK failure along a
/// random via path), as robot_sim's demonstrators redo a failed demonstration.
const PLAN_ATTEMPTS: u64 = 8;

fn plan_with_retries(
    scene: Scene,
    seed: u64,
    rs: &robot_sim::panda::RobotState,
    st: &robot_sim::panda::SceneTruth,
) -> Result<(TaskExpert, u64), robot_sim::SimError> {
    let mut last = None;
    for attempt in 0..PLAN_ATTEMPTS {
        let s = seed.wrapping_add(attempt.wrapping_mul(0x9E37_79B9_7F4A_7C15));
        match TaskExpert::plan(scene, s, rs, st) {
            Ok(e) => return Ok((e, attempt + 1)),
            Err(e) => last = Some(e),
        }
    }
    Err(last.expect("at least one attempt"))
}

/// The simulator's current episode status, through its episode-control queryable.
async fn query_status(service: &Service) -> Result<EpisodeStatus> {
    let key = service.key(topics::SIM_EPISODE_CONTROL, &[])?;
    let req = EpisodeRequest::new(
        service.header(lfd_msg::wall_clock_ns(), ClockKind::Wall),
        EpisodeAction::Status,
    );
    let replies = service
        .session()
        .get(key.clone())
        .payload(lfd_msg::encode(&req)?)
        .timeout(Duration::from_secs(2))
        .await
        .map_err(|e| anyhow::anyhow!("querying {key}: {e}"))?;
    if let Ok(reply) = replies.recv_async().await {
        match reply.result() {
            Ok(sample) => {
                let r: EpisodeReply = lfd_msg::decode(&sample.payload().to_bytes())?;
                return Ok(r.status);
            }
            Err(e) => anyhow::bail!(
                "{key} refused: {}",
                String::from_utf8_lossy(&e.payload().to_bytes())
            ),
        }
    }
    anyhow::bail!("no reply from {key} (is lfd-sim running?)")
}

fn drain_episodes(
    sub: &Subscriber<EpisodeStatus>,
    started: &mut Option<(u64, u64)>,
    ended: &mut u64,
) {
    while let Some(r) = sub.try_recv() {
        match r.msg.phase {
            EpisodePhase::Started => *started = Some((r.msg.episode, r.msg.seed)),
            EpisodePhase::Ended => *ended = (*ended).max(r.msg.episode),
        }
    }
}

fn drain<T: lfd_msg::Message>(
    sub: &Subscriber<T>,
    into: &mut BTreeMap<u64, T>,
    stamp: impl Fn(&T) -> u64,
) {
    while let Some(r) = sub.try_recv() {
        into.insert(stamp(&r.msg), r.msg);
    }
    while into.len() > 64 {
        into.pop_first();
    }
}

async fn wait_for<T: lfd_msg::Message + Clone>(
    sub: &Subscriber<T>,
    into: &mut BTreeMap<u64, T>,
    stamp: u64,
    timeout: Duration,
    key: impl Fn(&T) -> u64,
) -> Option<T> {
    let deadline = tokio::time::Instant::now() + timeout;
    loop {
        if let Some(v) = into.get(&stamp) {
            return Some(v.clone());
        }
        if into.keys().next_back().is_some_and(|s| *s > stamp) {
            return None; // newer ones arrived: this stamp will not come
        }
        match tokio::time::timeout_at(deadline, sub.recv()).await {
            Ok(Some(r)) => {
                into.insert(key(&r.msg), r.msg);
            }
            _ => return None,
        }
    }
}
