//! `lfd-policy`: the fused policy of one task as a controller service (`deploy/CONTRACT.md`,
//! section 10b).
//!
//! For each `robot/state` it builds the controller's observation (time since the episode
//! started: from `sim/clock` when it joins an episode under way; peg-in-hole: the pixel state of the state's tick when a frame is due, else the
//! newest one not older than `--pixel-max-age-ms`: [`lfd_policy::pixels`]),
//! steps [`lfd_tasks::Controller`], and publishes one `robot/command` naming the state's tick
//! (the fused mean clamped to the mode's limit) and one `policy/output`. A state it cannot act
//! on gets `hold` with the reason. It serves `policy/control` (status, set_combination) and
//! takes newer models from `learner/model/{task}` (and `learner/model/calibration`).
//!
//! ```text
//! lfd-policy --task peg-in-hole --model peg_in_hole.model --calibration calibration.model \
//!     --connect tcp/127.0.0.1:7447
//! lfd-policy --spec policy.toml --combination im+oc
//! ```

use anyhow::{Context, Result, anyhow};
use clap::Parser;
use lfd_msg::learner::ModelUpdate;
use lfd_msg::policy::{PolicyAction, PolicyOutput, PolicyReply, PolicyRequest};
use lfd_msg::robot::{RobotCommand, RobotState};
use lfd_msg::sim::{EpisodePhase, SimClock};
use lfd_msg::topics;
use lfd_msg::vision::PixelState;
use lfd_msg::{ClockKind, wall_clock_ns};
use lfd_policy::{Decision, Offer, PolicyCore, PolicySpec, Settings, observation, pixels};
use lfd_service::{
    HealthCounters, Incoming, Publisher, Received, Service, ServiceArgs, Subscriber, run_main,
};
use lfd_tasks::{CalibrationModel, Combination, Task, TaskModel};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

#[derive(Debug, Parser)]
#[command(
    name = "lfd-policy",
    version,
    about = "The fused policy of one task as a controller service"
)]
struct Cli {
    #[command(flatten)]
    service: ServiceArgs,
    /// The task: obstacle, peg-in-hole or wiping (or `task` in the spec).
    #[arg(long, value_parser = parse_task)]
    task: Option<Task>,
    /// The experts fused, e.g. im+cs+oc (default: the task's).
    #[arg(long, value_parser = parse_combination)]
    combination: Option<Combination>,
    /// A task model file to start from (without one: `hold` until a model update arrives).
    #[arg(long)]
    model: Option<PathBuf>,
    /// Peg-in-hole: a calibration model file to start from.
    #[arg(long)]
    calibration: Option<PathBuf>,
    /// A TOML policy spec with the same fields (task, combination, model, calibration,
    /// input_timeout_ms); the flags override it.
    #[arg(long)]
    spec: Option<PathBuf>,
    /// How long a state waits for its pixel state when a frame is due (milliseconds;
    /// default 1000).
    #[arg(long)]
    input_timeout_ms: Option<u64>,
    /// Peg-in-hole, on a tick without a frame due (cameras slower than the control loop, or
    /// real devices): the oldest pixel state used, in milliseconds (default 100).
    #[arg(long)]
    pixel_max_age_ms: Option<u64>,
}

fn parse_task(s: &str) -> Result<Task, String> {
    s.parse().map_err(|e: lfd_tasks::TaskError| e.to_string())
}

fn parse_combination(s: &str) -> Result<Combination, String> {
    s.parse().map_err(|e: lfd_tasks::TaskError| e.to_string())
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    run_main("lfd-policy", || run(cli))
}

type Core = Arc<Mutex<PolicyCore>>;

fn lock(core: &Core) -> std::sync::MutexGuard<'_, PolicyCore> {
    core.lock().unwrap_or_else(|p| p.into_inner())
}

/// The settings and the core with the model files loaded (before joining the bus: a bad
/// spec or model file stops the start with the reason).
fn prepare(cli: &Cli) -> Result<(Settings, PolicyCore)> {
    let spec = match &cli.spec {
        Some(path) => PolicySpec::load(path)?,
        None => PolicySpec::default(),
    };
    let flags = PolicySpec {
        task: cli.task,
        combination: cli.combination.clone(),
        model: cli.model.clone(),
        calibration: cli.calibration.clone(),
        input_timeout_ms: cli.input_timeout_ms,
        pixel_max_age_ms: cli.pixel_max_age_ms,
    };
    let settings = Settings::resolve(spec, flags)?;
    let mut core =
        PolicyCore::new(settings.task, settings.combination.clone()).map_err(|e| anyhow!(e))?;
    if let Some(path) = &settings.calibration {
        let cal = CalibrationModel::load(path)
            .with_context(|| format!("loading the calibration model {}", path.display()))?;
        let v = cal.version;
        core.offer_calibration(cal, v)
            .map_err(|e| anyhow!("{}: {e}", path.display()))?;
    }
    if let Some(path) = &settings.model {
        let model = TaskModel::load(path)
            .with_context(|| format!("loading the task model {}", path.display()))?;
        let v = model.version;
        core.offer_model(model, v)
            .map_err(|e| anyhow!("{}: {e}", path.display()))?;
    }
    Ok((settings, core))
}

async fn run(cli: Cli) -> Result<()> {
    let (settings, core) = prepare(&cli)?;
    let task = settings.task;
    let service = Service::start("policy", &cli.service).await?;
    tracing::info!(
        task = %task,
        combination = %settings.combination,
        model_version = core.model_version(),
        calibration_version = core.calibration_version(),
        ready = core.is_ready(),
        "policy loaded"
    );
    let core: Core = Arc::new(Mutex::new(core));
    publish_gauges(service.health(), &lock(&core));
    let states = service.subscriber(topics::ROBOT_STATE, Some(&[])).await?;
    let episodes = service.subscriber(topics::SIM_EPISODE, Some(&[])).await?;
    let pixels = if task == Task::PegInHole {
        Some(
            service
                .subscriber(topics::VISION_PIXEL_STATE, Some(&[]))
                .await?,
        )
    } else {
        None
    };
    // The simulator's clock: when frames are due (peg-in-hole), and where the episode started
    // when this server joins one under way (restarted mid-episode).
    let clocks = service.subscriber(topics::SIM_CLOCK, Some(&[])).await?;
    let mut last_clock: Option<SimClock> = None;
    let mut model_tasks = Vec::new();
    let models = service
        .subscriber(topics::LEARNER_MODEL, Some(&[task.name()]))
        .await?;
    model_tasks.push(tokio::spawn(take_models(
        models,
        core.clone(),
        service.health().clone(),
        ModelKind::Task,
    )));
    if task == Task::PegInHole {
        let cals = service
            .subscriber(topics::LEARNER_MODEL, Some(&["calibration"]))
            .await?;
        model_tasks.push(tokio::spawn(take_models(
            cals,
            core.clone(),
            service.health().clone(),
            ModelKind::Calibration,
        )));
    }
    let query_task = serve_control(&service, core.clone()).await?;
    let commands = service.publisher(topics::ROBOT_COMMAND, &[]).await?;
    let outputs = service.publisher(topics::POLICY_OUTPUT, &[]).await?;
    service.set_state(lfd_msg::health::ServiceState::Running);

    let out = Outputs {
        commands,
        outputs,
        health: service.health().clone(),
    };
    let timeout = settings.input_timeout;
    let max_age_ns = settings.pixel_max_age.as_nanos() as u64;
    let mut pixels_at: BTreeMap<u64, PixelState> = BTreeMap::new();
    let mut last_answered: Option<u64> = None;
    let mut episode_start_ns: Option<u64> = None;
    let mut start_pending = false;
    loop {
        let incoming = tokio::select! {
            r = states.recv_or_invalid() => match r { Some(r) => r, None => break },
            _ = service.shutdown_requested() => break,
        };
        let received_at = Instant::now();
        let Received {
            msg: state,
            first_from_source,
            ..
        } = match incoming {
            Incoming::Valid(r) => r,
            Incoming::Invalid {
                payload, reason, ..
            } => {
                // Every state whose tick can be read is answered, so that a lockstep robot
                // never waits for its timeout (CONTRACT.md, section 10b); the rejection is
                // counted already.
                if let Some((header, tick)) = lfd_msg::robot::answerable_state(&payload) {
                    let reason =
                        format!("robot state tick {tick} rejected ({reason}): answered with hold");
                    let d = lock(&core).safe(reason);
                    let to = Answering {
                        tick,
                        stamp_ns: header.stamp_ns,
                        clock: header.clock,
                    };
                    out.send(&core, to, d, received_at).await;
                }
                continue;
            }
            Incoming::Stale => continue,
        };
        while let Some(r) = episodes.try_recv() {
            if r.msg.phase == EpisodePhase::Started {
                start_pending = true;
                tracing::info!(
                    episode = r.msg.episode,
                    seed = r.msg.seed,
                    "episode started"
                );
            }
        }
        let stamp = state.header.stamp_ns;
        if first_from_source {
            // A new or restarted robot (its clock may have started again): nothing answered yet.
            last_answered = None;
        }
        if let Some(last) = last_answered.filter(|last| stamp <= *last) {
            let reason = format!(
                "robot state tick {} stamped {stamp} ns is not newer than the last one answered \
                 ({last} ns): stale or replayed",
                state.tick
            );
            out.health.reject(states.key(), &reason);
            let d = lock(&core).safe(reason);
            out.send(&core, Answering::of(&state), d, received_at).await;
            continue;
        }
        last_answered = Some(stamp);
        while let Some(r) = clocks.try_recv() {
            last_clock = Some(r.msg);
        }
        if state.tick == 0 || start_pending || episode_start_ns.is_none() {
            let mut start = stamp;
            let mut joined = false;
            if state.tick > 0 && !start_pending && state.header.clock == ClockKind::Sim {
                // Joined an episode under way: its start from the simulator's clock of this
                // tick (published just before the state), so time-dependent experts go on
                // where they were instead of starting again.
                let clock = clock_of(&clocks, &mut last_clock, &state, timeout).await;
                match clock {
                    Some(c) => {
                        start = stamp.saturating_sub(c.episode_time_ns);
                        joined = true;
                        tracing::info!(
                            episode = c.episode,
                            tick = state.tick,
                            episode_time_secs = c.episode_time_ns as f64 * 1e-9,
                            "joined an episode under way"
                        );
                    }
                    None => tracing::warn!(
                        tick = state.tick,
                        "joined an episode under way but no simulator clock names its tick: \
                         episode time counted from this state"
                    ),
                }
            }
            episode_start_ns = Some(start);
            start_pending = false;
            if joined {
                lock(&core).join_episode();
            } else {
                lock(&core).reset_episode();
            }
        }
        let t_secs = stamp.saturating_sub(episode_start_ns.unwrap_or(stamp)) as f64 * 1e-9;
        let mut x_px = None;
        if let Some(px) = &pixels {
            drain(px, &mut pixels_at);
            let got = if pixels::frame_due(last_clock.as_ref(), &state) {
                wait_for(px, &mut pixels_at, stamp, timeout)
                    .await
                    .ok_or_else(|| {
                        format!(
                            "no complete pixel state (both cameras' frame_ns == {stamp}) within \
                             {timeout:?}"
                        )
                    })
                    .and_then(|p| {
                        p.x_px.ok_or_else(|| {
                            format!(
                                "the pixel state stamped {stamp} ns has no x_px (cameras {:?} \
                                 {:?})",
                                p.pixels[0].status, p.pixels[1].status
                            )
                        })
                    })
            } else {
                pixels::newest_usable(&pixels_at, &state, max_age_ns).map(|p| {
                    p.x_px
                        .expect("newest_usable returns pixel states with x_px")
                })
            };
            pixels::prune(&mut pixels_at, stamp);
            match got {
                Ok(x) => x_px = Some(x),
                Err(reason) => {
                    let reason = format!("{reason}: state tick {} answered with hold", state.tick);
                    out.health.reject(px.key(), &reason);
                    let d = lock(&core).safe(reason);
                    out.send(&core, Answering::of(&state), d, received_at).await;
                    continue;
                }
            }
        }
        let obs = observation(&state, t_secs, x_px);
        let d = lock(&core).act(&obs);
        out.send(&core, Answering::of(&state), d, received_at).await;
    }
    query_task.abort();
    for t in model_tasks {
        t.abort();
    }
    service.stop().await
}

/// The two publishers of the answers, and the health they count on.
struct Outputs {
    commands: Publisher<RobotCommand>,
    outputs: Publisher<PolicyOutput>,
    health: HealthCounters,
}

/// The robot state a command answers: its tick, stamp and clock.
#[derive(Debug, Clone, Copy)]
struct Answering {
    tick: u64,
    stamp_ns: u64,
    clock: ClockKind,
}

impl Answering {
    fn of(state: &RobotState) -> Self {
        Answering {
            tick: state.tick,
            stamp_ns: state.header.stamp_ns,
            clock: state.header.clock,
        }
    }
}

impl Outputs {
    /// Publishes the command answering `state`, then the policy output.
    async fn send(&self, core: &Core, state: Answering, d: Decision, received_at: Instant) {
        let stamp = state.stamp_ns;
        let clock = state.clock;
        let command = RobotCommand {
            header: self.commands.next_header(stamp, clock),
            tick: state.tick,
            mode: d.mode,
            values: d.command.clone(),
        };
        if let Err(e) = self.commands.put(&command).await {
            // Cannot happen with a finite command of the mode's length; never leave a tick
            // unanswered because of it.
            tracing::error!(error = %format!("{e:#}"), "command not sent: sending hold");
            self.health.add("publish_failures", 1.0);
            let hold = RobotCommand::hold(self.commands.next_header(stamp, clock), state.tick);
            let _ = self.commands.put(&hold).await;
        }
        let compute_ns = received_at.elapsed().as_nanos() as u64;
        let (task, combination, model_version, calibration_version) = {
            let c = lock(core);
            publish_gauges(&self.health, &c);
            (
                c.task().name().to_owned(),
                c.combination().to_string(),
                c.model_version(),
                c.calibration_version(),
            )
        };
        if let Some(r) = &d.safe_reason {
            tracing::debug!(tick = state.tick, reason = %r, "safe command");
        }
        let output = PolicyOutput {
            header: self.outputs.next_header(stamp, clock),
            tick: state.tick,
            task,
            combination,
            model_version,
            calibration_version,
            mode: d.mode,
            command: d.command,
            safe_reason: d.safe_reason.map(|r| lfd_msg::health::clip_reason(&r)),
            fused: d.fused,
            experts: d.experts,
            compute_ns,
        };
        if let Err(e) = self.outputs.put(&output).await {
            tracing::warn!(error = %format!("{e:#}"), "policy output not sent");
            self.health.add("publish_failures", 1.0);
        }
    }
}

fn publish_gauges(health: &HealthCounters, core: &PolicyCore) {
    health.set("commands", core.commands as f64);
    health.set("safe_commands", core.safe_commands as f64);
    health.set("model_version", core.model_version() as f64);
    health.set("calibration_version", core.calibration_version() as f64);
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum ModelKind {
    Task,
    Calibration,
}

/// Takes the model updates of one subscriber: decodes the file, offers it to the core, logs
/// every change; a bad update is rejected (counted) and the old model stays.
async fn take_models(
    sub: Subscriber<ModelUpdate>,
    core: Core,
    health: HealthCounters,
    kind: ModelKind,
) {
    while let Some(Received { key, msg, .. }) = sub.recv().await {
        let name = format!("{key} version {}", msg.version);
        let offered = match kind {
            ModelKind::Task => TaskModel::from_bytes(&msg.file, &name)
                .map_err(|e| e.to_string())
                .and_then(|m| lock(&core).offer_model(m, msg.version)),
            ModelKind::Calibration => CalibrationModel::from_bytes(&msg.file, &name)
                .map_err(|e| e.to_string())
                .and_then(|m| lock(&core).offer_calibration(m, msg.version)),
        };
        match offered {
            Ok(Offer::Taken { previous }) => {
                health.add("model_updates", 1.0);
                let c = lock(&core);
                publish_gauges(&health, &c);
                tracing::info!(
                    key = %key,
                    from = previous,
                    to = msg.version,
                    summary = %msg.summary,
                    ready = c.is_ready(),
                    "model changed"
                );
            }
            Ok(Offer::Stale { current }) => {
                health.add("stale_model_updates", 1.0);
                tracing::info!(
                    key = %key,
                    offered = msg.version,
                    current,
                    "model update not newer than the model in use: ignored"
                );
            }
            Err(reason) => {
                health.add("rejected_model_updates", 1.0);
                health.reject(&key, &format!("{name}: {reason}; the old model stays"));
            }
        }
    }
}

/// Serves `policy/control`: `status`, and `set_combination` (refused with the reason).
async fn serve_control(service: &Service, core: Core) -> Result<tokio::task::JoinHandle<()>> {
    let key = service.key(topics::POLICY_CONTROL, &[])?;
    let queryable = service
        .session()
        .declare_queryable(key.clone())
        .await
        .map_err(|e| anyhow!("declaring the queryable {key}: {e}"))?;
    let health = service.health().clone();
    let source = service.name().to_owned();
    Ok(tokio::spawn(async move {
        while let Ok(query) = queryable.recv_async().await {
            let qkey = query.key_expr().as_str().to_owned();
            let bytes = query
                .payload()
                .map(|p| p.to_bytes().to_vec())
                .unwrap_or_default();
            let answer = match lfd_msg::decode::<PolicyRequest>(&bytes) {
                Ok(req) => {
                    health.received();
                    control(&core, &health, &source, &req)
                }
                Err(e) => Err(e.to_string()),
            };
            let sent = match answer.and_then(|r| lfd_msg::encode(&r).map_err(|e| e.to_string())) {
                Ok(bytes) => query.reply(qkey.clone(), bytes).await,
                Err(reason) => {
                    health.reject(&qkey, &reason);
                    query.reply_err(reason).await
                }
            };
            if let Err(e) = sent {
                tracing::warn!(error = %e, "cannot answer a policy/control query");
            }
        }
    }))
}

fn control(
    core: &Core,
    health: &HealthCounters,
    source: &str,
    req: &PolicyRequest,
) -> Result<PolicyReply, String> {
    let mut c = lock(core);
    if req.action == PolicyAction::SetCombination {
        let text = req.combination.as_deref().unwrap_or_default();
        let combination: Combination = text
            .parse()
            .map_err(|e: lfd_tasks::TaskError| format!("set_combination `{text}` refused: {e}"))?;
        let before = c.combination().to_string();
        c.set_combination(combination)
            .map_err(|e| format!("set_combination `{text}` refused: {e}"))?;
        tracing::info!(from = %before, to = %c.combination(), "combination changed");
        health.add("combination_changes", 1.0);
    }
    Ok(PolicyReply {
        header: lfd_msg::Header::new(source, 0, wall_clock_ns(), ClockKind::Wall),
        task: c.task().name().to_owned(),
        combination: c.combination().to_string(),
        experts: c
            .task()
            .experts()
            .iter()
            .map(|e| e.short().to_owned())
            .collect(),
        model_version: c.model_version(),
        calibration_version: c.calibration_version(),
        commands: c.commands,
        safe_commands: c.safe_commands,
    })
}

/// Takes in the pixel states already received, by their header stamp.
fn drain(sub: &Subscriber<PixelState>, into: &mut BTreeMap<u64, PixelState>) {
    while let Some(r) = sub.try_recv() {
        into.insert(r.msg.header.stamp_ns, r.msg);
    }
    while into.len() > 64 {
        into.pop_first();
    }
}

/// The pixel state complete at `stamp` (both cameras' frames at it), waiting up to
/// `timeout`; `None` when it does not come (or a newer one came first).
/// The simulator clock of `state`'s tick (same tick and stamp): the last one received, or the
/// next ones within `timeout` (the clock and the state travel on different keys).
async fn clock_of(
    clocks: &Subscriber<SimClock>,
    last: &mut Option<SimClock>,
    state: &RobotState,
    timeout: Duration,
) -> Option<SimClock> {
    let matches = |c: &SimClock| c.tick == state.tick && c.header.stamp_ns == state.header.stamp_ns;
    let deadline = tokio::time::Instant::now() + timeout;
    loop {
        if let Some(c) = last.as_ref().filter(|c| matches(c)) {
            return Some(c.clone());
        }
        if last
            .as_ref()
            .is_some_and(|c| c.header.stamp_ns > state.header.stamp_ns)
        {
            return None;
        }
        match tokio::time::timeout_at(deadline, clocks.recv()).await {
            Ok(Some(r)) => *last = Some(r.msg),
            _ => return None,
        }
    }
}

async fn wait_for(
    sub: &Subscriber<PixelState>,
    into: &mut BTreeMap<u64, PixelState>,
    stamp: u64,
    timeout: Duration,
) -> Option<PixelState> {
    let deadline = tokio::time::Instant::now() + timeout;
    loop {
        if let Some(v) = into.get(&stamp).filter(|p| p.complete_at(stamp)) {
            return Some(v.clone());
        }
        if into.keys().next_back().is_some_and(|s| *s > stamp) {
            return None;
        }
        match tokio::time::timeout_at(deadline, sub.recv()).await {
            Ok(Some(r)) => {
                into.insert(r.msg.header.stamp_ns, r.msg);
            }
            _ => return None,
        }
    }
}
