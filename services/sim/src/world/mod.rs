//! The arm scenes (obstacle, peg-in-hole, wiping): the tick loop on a thread of its own, fed by
//! the command subscriber and the episode-control queryable.
//!
//! Per tick `k`, in this order on one session and one priority (so a subscriber of the robot
//! state has everything else of the tick already): the ground-truth pixels and frames of each
//! camera (camera ticks only), the scene truth, the clock, then the robot state `k`. Then the
//! command for `k` (lockstep: the one naming tick `k`; real time: the latest valid one) is
//! applied for one control period.

use crate::Cli;
use anyhow::{Context, Result, anyhow};
use lfd_msg::camera::Frame;
use lfd_msg::robot::{ControlMode, RobotCommand, RobotState as WireState};
use lfd_msg::sim::{
    EpisodeAction, EpisodePhase, EpisodeReply, EpisodeRequest, EpisodeStatus, OutcomeClass,
    SceneTruth as WireTruth, SimClock,
};
use lfd_msg::topics::{self, Qos};
use lfd_msg::vision::GroundTruthPixels;
use lfd_msg::{ClockKind, Header, wall_clock_ns};
use lfd_service::{HealthCounters, Publisher, Service};
use lfd_sim::convert::{self, TickFlags};
use lfd_sim::episode::{Judge, Verdict, default_time_limit_secs};
use nalgebra::Point3;
use robot_sim::camera::CameraModel;
use robot_sim::panda::{
    Command, DQ_MAX_RAD_PER_SEC, N_JOINTS, PandaSim, sim::CARTESIAN_SPEED_MAX_METRES_PER_SEC,
    sim::FORCE_MAX_NEWTONS,
};
use robot_sim::render::{RenderThread, StateSnapshot};
use robot_sim::scenes::Scene;
use std::sync::mpsc;
use std::time::{Duration, Instant};
use tokio::sync::oneshot;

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

impl World {
    fn new(
        cfg: LoopConfig,
        pubs: Publishers,
        health: HealthCounters,
        rt: tokio::runtime::Handle,
    ) -> Result<Self> {
        let sim = PandaSim::new(cfg.scene, cfg.first_seed.unwrap_or(0))
            .with_context(|| format!("loading the {} scene", cfg.scene.name()))?;
        let names: Vec<&str> = cfg.cameras.iter().map(String::as_str).collect();
        let renderer = if names.is_empty() {
            None
        } else {
            Some(
                RenderThread::spawn(sim.model().clone(), &names, cfg.width, cfg.height)
                    .context("starting the offscreen renderer")?,
            )
        };
        let camera_models = names
            .iter()
            .map(|c| CameraModel::from_mujoco(sim.model(), sim.data(), c, cfg.width, cfg.height))
            .collect::<Result<Vec<_>, _>>()?;
        let command_key = pubs.state.key().replace("/robot/state", "/robot/command");
        Ok(World {
            cfg,
            pubs,
            health,
            rt,
            sim,
            renderer,
            camera_models,
            tick: 0,
            time_offset_ns: 0,
            episode: None,
            episodes_started: 0,
            command: Command::Hold,
            last_command_at: Instant::now(),
            flags: TickFlags::default(),
            command_key,
        })
    }

    /// The next header of `publisher`, stamped with the simulation clock.
    fn header<T: lfd_msg::Message>(&self, publisher: &Publisher<T>) -> Header {
        publisher.next_header(self.sim_time_ns(), ClockKind::Sim)
    }

    fn run(
        &mut self,
        rx: mpsc::Receiver<Input>,
        shutdown: tokio::sync::watch::Receiver<bool>,
    ) -> Result<()> {
        if let Some(seed) = self.cfg.first_seed {
            let mut req = EpisodeRequest::new(self.reply_header(), EpisodeAction::Reset);
            req.seed = Some(seed);
            self.handle_request(&req).map_err(|e| anyhow!(e))?;
        }
        let period = Duration::from_secs_f64(self.cfg.control_period_secs);
        let mut next_tick = Instant::now();
        while !*shutdown.borrow() {
            if self.cfg.lockstep && !self.running() {
                // Idle in lockstep: nothing moves until a reset.
                match rx.recv_timeout(Duration::from_millis(50)) {
                    Ok(input) => {
                        // No episode: commands are refused (and counted), requests handled.
                        let _ = self.handle_input(input, None);
                    }
                    Err(mpsc::RecvTimeoutError::Timeout) => {}
                    Err(mpsc::RecvTimeoutError::Disconnected) => break,
                }
                continue;
            }
            self.publish_tick()?;
            if self.cfg.lockstep {
                let deadline = Instant::now() + self.cfg.lockstep_timeout;
                let waiting_in = self.episodes_started;
                let mut got = None;
                while got.is_none() && !*shutdown.borrow() {
                    let left = deadline.saturating_duration_since(Instant::now());
                    if left.is_zero() {
                        break;
                    }
                    match rx.recv_timeout(left.min(Duration::from_millis(100))) {
                        Ok(input) => {
                            let tick = self.tick;
                            if let Some(cmd) = self.handle_input(input, Some(tick)) {
                                got = Some(cmd);
                            }
                        }
                        Err(mpsc::RecvTimeoutError::Timeout) => {}
                        Err(mpsc::RecvTimeoutError::Disconnected) => return Ok(()),
                    }
                    // A reset or end request during the wait re-starts the tick: a new
                    // episode's tick 0 is published before its command is awaited.
                    if !self.running() || self.episodes_started != waiting_in {
                        break;
                    }
                }
                // Stopped while waiting: not a lockstep timeout (the loop ends).
                if !self.running() || self.episodes_started != waiting_in || *shutdown.borrow() {
                    continue;
                }
                match got {
                    Some(cmd) => {
                        self.flags.watchdog_hold = false;
                        self.apply(cmd);
                    }
                    None => {
                        self.health.add("lockstep_timeouts", 1.0);
                        self.flags.watchdog_hold = true;
                        self.apply(Command::Hold);
                    }
                }
            } else {
                // Real time: apply the newest valid command received until the tick's time.
                let episodes_before = self.episodes_started;
                while let Ok(input) = rx.try_recv() {
                    if let Some(cmd) = self.handle_input(input, None) {
                        self.apply(cmd);
                        self.last_command_at = Instant::now();
                        self.flags.watchdog_hold = false;
                    }
                }
                if self.episodes_started != episodes_before {
                    // A reset: publish the new episode's tick 0 before stepping.
                    next_tick = Instant::now();
                    continue;
                }
                if self.last_command_at.elapsed() > self.cfg.watchdog
                    && self.command != Command::Hold
                {
                    tracing::warn!(
                        after_ms = self.cfg.watchdog.as_millis() as u64,
                        "no valid command: holding (watchdog)"
                    );
                    self.health.add("watchdog_holds", 1.0);
                    self.flags.watchdog_hold = true;
                    self.apply(Command::Hold);
                }
            }
            self.step()?;
            if !self.cfg.lockstep {
                next_tick += period;
                let now = Instant::now();
                if next_tick > now {
                    std::thread::sleep(next_tick - now);
                } else if now - next_tick > 10 * period {
                    // Far behind (e.g. stopped in a debugger): do not try to catch up.
                    self.health.add("realtime_overruns", 1.0);
                    next_tick = now;
                }
            }
        }
        if let Some(ep) = &self.episode
            && ep.ended.is_none()
        {
            self.end_episode(Verdict {
                class: OutcomeClass::Aborted,
                reason: "the simulator was stopped".into(),
            })?;
        }
        Ok(())
    }

    /// The simulation clock of the stamps: MuJoCo's time plus the time of the episodes before
    /// (a reset sets MuJoCo's time back to 0; the published clock never goes back).
    fn sim_time_ns(&self) -> u64 {
        self.time_offset_ns + (self.sim.data().time() * 1e9).round() as u64
    }

    /// An episode is running (started and not ended).
    fn running(&self) -> bool {
        self.episode.as_ref().is_some_and(|e| e.ended.is_none())
    }

    fn reply_header(&self) -> Header {
        Header::new(self.cfg.source.clone(), 0, wall_clock_ns(), ClockKind::Wall)
    }

    /// Handles one input; returns a command to apply (`expected_tick`: lockstep's tick).
    fn handle_input(&mut self, input: Input, expected_tick: Option<u64>) -> Option<Command> {
        match input {
            Input::Request { req, reply } => {
                let answer = self.handle_request(&req);
                let _ = reply.send(answer);
                None
            }
            Input::Command { key, cmd } => match self.check_command(&cmd, expected_tick) {
                Ok(c) => {
                    self.health.add("commands_applied", 1.0);
                    Some(c)
                }
                Err(reason) => {
                    self.health.reject(&key, &reason);
                    None
                }
            },
        }
    }

    /// Checks a decoded command against the scene and the limits.
    fn check_command(
        &self,
        cmd: &RobotCommand,
        expected_tick: Option<u64>,
    ) -> Result<Command, String> {
        if let Some(tick) = expected_tick
            && cmd.tick != tick
        {
            return Err(format!(
                "command for tick {} while waiting for tick {tick} (stale or from the future)",
                cmd.tick
            ));
        }
        if !self.running() && self.cfg.lockstep {
            return Err("no episode is running".into());
        }
        let command = convert::command_of(cmd.mode, &cmd.values);
        if !self.cfg.scene.allows(&command) {
            return Err(format!(
                "mode {} is not used in the {} scene",
                cmd.mode.name(),
                self.cfg.scene.name()
            ));
        }
        let limit = |i: usize| -> f64 {
            match cmd.mode {
                ControlMode::JointVelocity => DQ_MAX_RAD_PER_SEC[i.min(N_JOINTS - 1)],
                ControlMode::CartesianVelocity => CARTESIAN_SPEED_MAX_METRES_PER_SEC,
                ControlMode::CartesianForce => FORCE_MAX_NEWTONS,
                ControlMode::Hold => f64::INFINITY,
            }
        };
        if let Some((i, v)) = cmd
            .values
            .iter()
            .enumerate()
            .find(|(i, v)| v.abs() > REJECT_BEYOND_LIMIT_FACTOR * limit(*i))
        {
            return Err(format!(
                "values[{i}] = {v} {} is beyond {REJECT_BEYOND_LIMIT_FACTOR} x the limit {}",
                cmd.mode.unit(),
                limit(i)
            ));
        }
        Ok(command)
    }

    fn apply(&mut self, command: Command) {
        if let Err(e) = self.sim.command(command) {
            // Cannot happen for a checked command; the sim holds and says why.
            self.health.reject(&self.command_key, &e.to_string());
        }
        self.command = self.sim.current_command();
    }

    fn step(&mut self) -> Result<()> {
        self.start_due_push();
        let info = match self.sim.step(self.cfg.control_period_secs) {
            Ok(info) => info,
            Err(e) => {
                tracing::error!(error = %e, "the physics diverged: the scene was reset to home");
                self.health.add("diverged", 1.0);
                if self.running() {
                    self.end_episode(Verdict {
                        class: OutcomeClass::Failure,
                        reason: format!("the simulation diverged: {e}"),
                    })?;
                }
                return Ok(());
            }
        };
        self.flags.command_clamped = info.command_clamped;
        self.flags.torque_saturated = info.torque_saturated;
        self.flags.at_position_limit = info.at_position_limit;
        self.tick += 1;
        self.health.add("ticks", 1.0);
        if let Some(ep) = &mut self.episode
            && ep.ended.is_none()
        {
            let episode_secs = self.sim.data().time() - ep.start_time_secs;
            let limit = ep.time_limit_secs;
            let verdict = ep
                .judge
                .as_mut()
                .and_then(|j| j.update(&self.sim, episode_secs, limit));
            let verdict = match (verdict, ep.settling.take()) {
                // A failure while settling ends the demonstration as a failure.
                (Some(v), _) if !is_success(&v) => Some(v),
                (_, Some((v, until))) if episode_secs + 1e-9 >= until => Some(v),
                (_, Some(pending)) => {
                    ep.settling = Some(pending);
                    None
                }
                (Some(v), None) if ep.settle_secs > 0.0 => {
                    ep.settling = Some((v, episode_secs + ep.settle_secs));
                    None
                }
                (v, None) => v,
            };
            if let Some(v) = verdict {
                self.end_episode(v)?;
            }
        }
        Ok(())
    }

    /// Applies the running episode's scheduled push once its time has come.
    fn start_due_push(&mut self) {
        let now = self.sim.data().time();
        let Some(ep) = self.episode.as_mut().filter(|e| e.ended.is_none()) else {
            return;
        };
        if ep
            .push
            .as_ref()
            .is_some_and(|p| now - ep.start_time_secs + 1e-9 >= p.at_secs)
        {
            let p = ep.push.take().expect("checked above");
            match self
                .sim
                .apply_wrench(p.force_newtons, p.torque_newton_metres, p.duration_secs)
            {
                Ok(()) => {
                    tracing::info!(at_secs = p.at_secs, force = ?p.force_newtons, "push started");
                    self.health.add("pushes", 1.0);
                }
                // Checked when scheduled: cannot happen.
                Err(e) => tracing::error!(error = %e, "the scheduled push was refused"),
            }
        }
    }

    fn publish_tick(&mut self) -> Result<()> {
        let (episode, ep_start) = self
            .episode
            .as_ref()
            .map_or((0, 0.0), |e| (e.number, e.start_time_secs));
        if self.cfg.camera_every > 0 && self.tick.is_multiple_of(self.cfg.camera_every) {
            self.publish_frames()?;
        }
        let truth = self.sim.scene_truth();
        let msg = convert::scene_truth(
            self.header(&self.pubs.truth),
            self.cfg.scene.name(),
            episode,
            self.tick,
            &truth,
        );
        self.rt.block_on(self.pubs.truth.put(&msg))?;
        let now = self.sim.data().time();
        let clock = SimClock {
            header: self.header(&self.pubs.clock),
            episode,
            tick: self.tick,
            episode_time_ns: ((now - ep_start).max(0.0) * 1e9).round() as u64,
            lockstep: self.cfg.lockstep,
            control_period_ns: (self.cfg.control_period_secs * 1e9).round() as u64,
            camera_period_ns: (self.cfg.camera_every as f64 * self.cfg.control_period_secs * 1e9)
                .round() as u64,
        };
        self.rt.block_on(self.pubs.clock.put(&clock))?;
        let state = convert::robot_state(
            self.header(&self.pubs.state),
            self.tick,
            &self.command,
            &self.sim.robot_state(),
            self.flags,
        );
        self.rt.block_on(self.pubs.state.put(&state))?;
        Ok(())
    }

    fn publish_frames(&mut self) -> Result<()> {
        let Some(renderer) = &self.renderer else {
            return Ok(());
        };
        let images = renderer.render(StateSnapshot::of(self.sim.data()))?;
        let truth = self.sim.scene_truth();
        for (i, image) in images.into_iter().enumerate() {
            let cam = &self.camera_models[i];
            // The frame's header first: the ground truth names its sequence number.
            let frame_header = self.header(&self.pubs.frames[i]);
            let frame_seq = frame_header.seq;
            let project =
                |p: Option<[f64; 3]>| p.and_then(|p| cam.project(&Point3::new(p[0], p[1], p[2])));
            let gt = GroundTruthPixels {
                header: self.header(&self.pubs.ground_truth[i]),
                camera: image.camera.clone(),
                frame_seq,
                red_px: project(truth.peg_marker_metres),
                blue_px: project(truth.tube_top_metres),
            };
            self.rt.block_on(self.pubs.ground_truth[i].put(&gt))?;
            let frame = Frame::rgb8(
                frame_header,
                image.camera,
                image.width,
                image.height,
                image.rgb,
            )?;
            self.rt.block_on(self.pubs.frames[i].put(&frame))?;
            self.health.add("frames", 1.0);
        }
        Ok(())
    }

    fn status(&self, phase: EpisodePhase, header: Header) -> EpisodeStatus {
        let now = self.sim.data().time();
        match &self.episode {
            Some(ep) => EpisodeStatus {
                header,
                episode: ep.number,
                seed: ep.seed,
                scene: self.cfg.scene.name().to_owned(),
                phase,
                ticks: self.tick,
                time_secs: now - ep.start_time_secs,
                outcome: ep.ended.as_ref().map(|v| v.class),
                reason: ep
                    .ended
                    .as_ref()
                    .map(|v| v.reason.clone())
                    .unwrap_or_default(),
                metrics: ep
                    .judge
                    .as_ref()
                    .map(|j| j.metrics(&self.sim))
                    .unwrap_or_default(),
            },
            None => EpisodeStatus {
                header,
                episode: 0,
                seed: 0,
                scene: self.cfg.scene.name().to_owned(),
                phase: EpisodePhase::Started,
                ticks: self.tick,
                time_secs: 0.0,
                outcome: None,
                reason: "no episode yet".into(),
                metrics: Default::default(),
            },
        }
    }

    fn end_episode(&mut self, verdict: Verdict) -> Result<()> {
        let Some(ep) = &mut self.episode else {
            return Ok(());
        };
        ep.settling = None;
        if ep.ended.is_some() {
            return Ok(());
        }
        tracing::info!(
            episode = ep.number,
            outcome = ?verdict.class,
            reason = %verdict.reason,
            ticks = self.tick,
            "episode ended"
        );
        ep.ended = Some(verdict);
        self.health.add("episodes_ended", 1.0);
        let status = self.status(EpisodePhase::Ended, self.header(&self.pubs.episode));
        self.rt.block_on(self.pubs.episode.put(&status))?;
        Ok(())
    }

    fn handle_request(&mut self, req: &EpisodeRequest) -> Result<EpisodeReply, String> {
        let running = self.running();
        match req.action {
            EpisodeAction::Reset => {
                // The start first: a refused reset leaves the running episode alone.
                let seed = req.seed.unwrap_or(0);
                let posture = match (req.posture_rad, req.demonstration) {
                    (Some(_), Some(_)) => {
                        return Err(
                            "reset with both `posture_rad` and `demonstration`: give one".into(),
                        );
                    }
                    (Some(q), None) => Some(q),
                    (None, Some(index)) => Some(
                        robot_sim::episodes::demonstration_start_posture(
                            self.cfg.scene,
                            seed,
                            index,
                        )
                        .map_err(|e| {
                            format!("no start for demonstration {index} (seed {seed}): {e}")
                        })?,
                    ),
                    (None, None) => None,
                };
                if running {
                    self.end_episode(Verdict {
                        class: OutcomeClass::Aborted,
                        reason: "reset before an outcome".into(),
                    })
                    .map_err(|e| e.to_string())?;
                }
                let resume_ns =
                    self.sim_time_ns() + (self.cfg.control_period_secs * 1e9).round() as u64;
                self.sim
                    .reset(seed, posture)
                    .map_err(|e| format!("reset failed: {e}"))?;
                if let Some(target) = req.demonstration.and_then(|i| {
                    robot_sim::episodes::demonstration_receptacle_target(self.cfg.scene, seed, i)
                }) {
                    // Demonstrations cover the hole positions of the evaluation's moving trials.
                    self.sim
                        .set_carrier_target(target)
                        .map_err(|e| format!("demonstration receptacle target: {e}"))?;
                }
                let mujoco_ns = (self.sim.data().time() * 1e9).round() as u64;
                self.time_offset_ns = resume_ns.saturating_sub(mujoco_ns);
                self.command = Command::Hold;
                self.flags = TickFlags::default();
                self.tick = 0;
                self.last_command_at = Instant::now();
                let time_limit_secs = req
                    .time_limit_secs
                    .or_else(|| {
                        req.demonstration.and_then(|i| {
                            lfd_sim::episode::demonstration_time_limit_secs(self.cfg.scene, i)
                        })
                    })
                    .unwrap_or_else(|| default_time_limit_secs(self.cfg.scene));
                self.episodes_started += 1;
                self.episode = Some(Episode {
                    number: self.episodes_started,
                    seed,
                    start_time_secs: self.sim.data().time(),
                    time_limit_secs,
                    judge: Judge::new(&self.sim, time_limit_secs),
                    ended: None,
                    settling: None,
                    settle_secs: if req.demonstration.is_some() {
                        lfd_sim::episode::demonstration_settle_secs(self.cfg.scene)
                    } else {
                        0.0
                    },
                    push: None,
                });
                tracing::info!(episode = self.episodes_started, seed, "episode started");
                let status = self.status(EpisodePhase::Started, self.header(&self.pubs.episode));
                self.rt
                    .block_on(self.pubs.episode.put(&status))
                    .map_err(|e| e.to_string())?;
                Ok(self.reply(status))
            }
            EpisodeAction::MoveReceptacle => {
                let target = req.target_xy_metres.unwrap_or_default();
                self.sim
                    .set_carrier_target(target)
                    .map_err(|e| e.to_string())?;
                Ok(self.reply_now())
            }
            EpisodeAction::Push => {
                let push = ScheduledPush {
                    at_secs: req.at_secs.unwrap_or(0.0),
                    force_newtons: req.force_newtons.unwrap_or_default(),
                    torque_newton_metres: req.torque_newton_metres.unwrap_or_default(),
                    duration_secs: req.duration_secs.unwrap_or_default(),
                };
                match req.at_secs {
                    None => {
                        self.sim
                            .apply_wrench(
                                push.force_newtons,
                                push.torque_newton_metres,
                                push.duration_secs,
                            )
                            .map_err(|e| e.to_string())?;
                        self.health.add("pushes", 1.0);
                    }
                    Some(at) if !(at.is_finite() && at >= 0.0) => {
                        return Err(format!(
                            "push at_secs = {at}: must be a finite time >= 0 (seconds of the \
                             episode)"
                        ));
                    }
                    Some(_) => match self.episode.as_mut().filter(|e| e.ended.is_none()) {
                        Some(ep) => {
                            // Checked now: a push refused later would only be logged.
                            robot_sim::panda::check_push(
                                push.force_newtons,
                                push.torque_newton_metres,
                                push.duration_secs,
                            )
                            .map_err(|e| e.to_string())?;
                            ep.push = Some(push);
                        }
                        None => {
                            return Err("a push with at_secs needs a running episode: reset \
                                        first"
                                .into());
                        }
                    },
                }
                Ok(self.reply_now())
            }
            EpisodeAction::End => {
                if running {
                    self.end_episode(Verdict {
                        class: OutcomeClass::Aborted,
                        reason: "ended on request".into(),
                    })
                    .map_err(|e| e.to_string())?;
                }
                Ok(self.reply_now())
            }
            EpisodeAction::Status => Ok(self.reply_now()),
        }
    }

    fn reply_now(&self) -> EpisodeReply {
        let phase = if self.episode.as_ref().is_some_and(|e| e.ended.is_some()) {
            EpisodePhase::Ended
        } else {
            EpisodePhase::Started
        };
        let header = Header::new(
            self.cfg.source.clone(),
            0,
            self.sim_time_ns(),
            ClockKind::Sim,
        );
        self.reply(self.status(phase, header))
    }

    fn reply(&self, status: EpisodeStatus) -> EpisodeReply {
        EpisodeReply {
            header: self.reply_header(),
            status,
        }
    }
}

/// Whether a verdict is one of the success classes.
fn is_success(v: &Verdict) -> bool {
    matches!(v.class, OutcomeClass::Success | OutcomeClass::SuccessTouch)
}
