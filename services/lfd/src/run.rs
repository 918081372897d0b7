//! `lfd run TASK`: the services of a task as separate OS processes, supervised.
//!
//! This process opens a zenoh peer session listening on `--listen` (default: a free
//! `tcp/127.0.0.1` port) and starts each service binary with `--connect` to it and the key
//! prefix, each in a process group of its own with its output in a log file. It waits until
//! each one's liveliness token is seen and its health says `running`, then runs the episodes
//! (a reset request with seed `S + i` for episode `i`, then the episode's end on
//! `PREFIX/sim/episode`), printing each outcome. A child that exits or loses its liveliness is
//! reported with its exit status and the tail of its log; the rest are then stopped and `lfd
//! run` fails. Stopping (at the end, on Ctrl-C or SIGTERM, on an error) sends SIGTERM to each
//! child's process group, waits, then SIGKILLs what is left; a guard kills every child when
//! this process unwinds.

use anyhow::{Context, Result, anyhow, bail};
use lfd_bus::BusArgs;
use lfd_msg::health::{Health, ServiceState};
use lfd_msg::sim::{
    EpisodeAction, EpisodePhase, EpisodeReply, EpisodeRequest, EpisodeStatus, OutcomeClass,
    SimClock,
};
use lfd_msg::topics;
use lfd_msg::vision::{Blob, BlobObservation, GroundTruthPixels};
use lfd_msg::{ClockKind, Header};
use std::collections::{BTreeMap, HashMap};
use std::io::{IsTerminal, Write};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::Arc;
use std::time::{Duration, Instant};
use zenoh::handlers::FifoChannelHandler;
use zenoh::sample::{Sample, SampleKind};

/// The tasks `lfd run` knows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Task {
    /// The simulator's smoke scene and lfd-vision: tracking error against the ground truth.
    Smoke,
    /// Obstacle navigation: lfd-sim and lfd-expert.
    Obstacle,
    /// Peg-in-hole: lfd-sim, lfd-vision and lfd-expert --wait-pixels.
    PegInHole,
    /// Board wiping: lfd-sim and lfd-expert.
    Wiping,
}

impl Task {
    fn name(self) -> &'static str {
        match self {
            Task::Smoke => "smoke",
            Task::Obstacle => "obstacle",
            Task::PegInHole => "peg-in-hole",
            Task::Wiping => "wiping",
        }
    }
}

/// Arguments of `lfd run`.
#[derive(Debug, clap::Args)]
pub struct RunArgs {
    /// The task to run.
    #[arg(value_enum)]
    pub task: Task,
    /// Seed of the first episode (episode i uses seed S + i).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Number of episodes (0: run episodes until stopped).
    #[arg(long, default_value_t = 1)]
    pub episodes: u64,
    /// Lockstep clock (the default): a tick advances when its command arrives.
    #[arg(long, conflicts_with = "realtime")]
    pub lockstep: bool,
    /// Real-time clock.
    #[arg(long)]
    pub realtime: bool,
    /// Where the service binaries are (default: next to this executable).
    #[arg(long, value_name = "DIR")]
    pub bin_dir: Option<PathBuf>,
    /// Where the services' logs go (default: a new temporary directory, printed).
    #[arg(long, value_name = "DIR")]
    pub log_dir: Option<PathBuf>,
    /// Smoke: frames per camera.
    #[arg(long, default_value_t = 20)]
    pub frames: u64,
    /// How long each service may take to come alive (seconds).
    #[arg(long, default_value_t = 60)]
    pub start_timeout_secs: u64,
    /// How long each episode may take (seconds of wall time; 0: no limit).
    #[arg(long, default_value_t = 600)]
    pub episode_timeout_secs: u64,
    /// After SIGTERM, how long a service may take to stop before SIGKILL (milliseconds).
    #[arg(long, default_value_t = 5000)]
    pub stop_timeout_ms: u64,
    #[command(flatten)]
    pub bus: BusArgs,
}

const CAMERAS: &str = "cam1,cam2";

/// One service to start.
#[derive(Debug, Clone)]
struct Spec {
    /// Its health and liveliness name.
    name: &'static str,
    /// Its binary.
    bin: &'static str,
    args: Vec<String>,
}

fn specs(args: &RunArgs) -> Vec<Spec> {
    let clock = if args.realtime {
        "--realtime"
    } else {
        "--lockstep"
    };
    let vision = Spec {
        name: "vision",
        bin: "lfd-vision",
        args: vec!["--cameras".into(), CAMERAS.into()],
    };
    let expert = |task: &str, extra: &[&str]| Spec {
        name: "expert",
        bin: "lfd-expert",
        args: ["--task", task]
            .iter()
            .chain(extra)
            .map(|s| (*s).to_owned())
            .collect(),
    };
    let sim = |scene: &str| Spec {
        name: "sim",
        bin: "lfd-sim",
        args: vec!["--scene".into(), scene.into(), clock.into()],
    };
    match args.task {
        Task::Smoke => {
            let mut s = sim("smoke");
            s.args.extend(["--frames".into(), args.frames.to_string()]);
            vec![vision, s]
        }
        Task::Obstacle => vec![expert("obstacle", &[]), sim("obstacle")],
        Task::Wiping => vec![expert("wiping", &[]), sim("wiping")],
        Task::PegInHole => vec![
            vision,
            expert("peg-in-hole", &["--wait-pixels"]),
            sim("peg-in-hole"),
        ],
    }
}

/// A started service.
#[derive(Debug)]
struct Running {
    name: &'static str,
    child: Child,
    log: PathBuf,
    /// An exit with success is the normal end (the smoke simulator after its frames).
    may_finish: bool,
    exited: Option<ExitStatus>,
}

/// The (service, key below the prefix) publishers that must have a subscriber before an
/// episode starts.
fn required_edges(task: Task) -> Vec<(&'static str, &'static str)> {
    let mut edges = vec![("sim", "robot/state"), ("expert", "robot/command")];
    if task == Task::PegInHole {
        edges.extend([
            ("sim", "camera/cam1/frame"),
            ("sim", "camera/cam2/frame"),
            ("vision", "vision/pixel_state"),
        ]);
    }
    edges
}

/// The children; every one still running is SIGKILLed (its process group) on drop.
#[derive(Debug, Default)]
struct Children(Vec<Running>);

fn kill_group(pid: u32, signal: &str) {
    // Each child leads its own process group (pgid = pid): signal the group.
    let _ = Command::new("kill")
        .args(["-s", signal, "--", &format!("-{pid}")])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status();
}

impl Children {
    /// SIGTERM to each, wait up to `timeout`, then SIGKILL; returns once all are reaped.
    fn stop(&mut self, timeout: Duration, quiet: bool) {
        for r in self.0.iter_mut().rev() {
            if r.exited.is_none() && matches!(r.child.try_wait(), Ok(None)) {
                kill_group(r.child.id(), "TERM");
            }
        }
        let deadline = Instant::now() + timeout;
        for r in self.0.iter_mut().rev() {
            if r.exited.is_some() {
                continue;
            }
            loop {
                if let Ok(Some(status)) = r.child.try_wait() {
                    r.exited = Some(status);
                    if !quiet {
                        println!("lfd run: {} stopped ({status})", r.name);
                    }
                    break;
                }
                if Instant::now() >= deadline {
                    eprintln!(
                        "lfd run: {} did not stop within {timeout:?} of SIGTERM: SIGKILL",
                        r.name
                    );
                    kill_group(r.child.id(), "KILL");
                    let _ = r.child.kill();
                    r.exited = r.child.wait().ok();
                    break;
                }
                std::thread::sleep(Duration::from_millis(20));
            }
        }
    }
}

impl Drop for Children {
    fn drop(&mut self) {
        for r in &mut self.0 {
            if matches!(r.child.try_wait(), Ok(None)) {
                kill_group(r.child.id(), "KILL");
                let _ = r.child.kill();
                let _ = r.child.wait();
            }
        }
    }
}

/// The last `lines` lines of a log file.
fn tail(path: &Path, lines: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let all: Vec<&str> = text.lines().collect();
    all[all.len().saturating_sub(lines)..].join("\n")
}

/// Why the supervision stopped early.
#[derive(Debug)]
enum Stop {
    /// Ctrl-C or SIGTERM.
    Interrupted(&'static str),
    /// A child died; the report is printed.
    ChildDied(String),
    /// Anything else.
    Error(anyhow::Error),
}

impl From<anyhow::Error> for Stop {
    fn from(e: anyhow::Error) -> Self {
        Stop::Error(e)
    }
}

type Fifo = zenoh::pubsub::Subscriber<FifoChannelHandler<Sample>>;

/// The supervisor: children, subscriptions and the status line.
struct Supervisor {
    session: zenoh::Session,
    prefix: String,
    children: Children,
    episodes_sub: Fifo,
    clock_sub: Fifo,
    health_sub: Fifo,
    alive_sub: Fifo,
    blobs_sub: Option<Fifo>,
    truth_sub: Option<Fifo>,
    interrupted: Arc<std::sync::Mutex<Option<&'static str>>>,
    statuses: Vec<EpisodeStatus>,
    clock: Option<SimClock>,
    health: BTreeMap<String, Health>,
    rate: Option<(Instant, u64, f64)>,
    tty: bool,
    status_shown: bool,
    last_status: Instant,
    episode_label: String,
    smoke: Smoke,
}

#[derive(Default)]
struct Smoke {
    truth_of: HashMap<(String, u64), GroundTruthPixels>,
    pending: Vec<BlobObservation>,
    printed: u64,
    partial: u64,
    errors: Vec<f64>,
}

impl Supervisor {
    fn line(&mut self, text: &str) {
        if self.tty && self.status_shown {
            print!("\r\x1b[K");
            self.status_shown = false;
        }
        println!("{text}");
    }

    /// Takes in everything received, checks the children and the signals, shows the status.
    fn pump(&mut self) -> Result<(), Stop> {
        if let Some(sig) = *self.interrupted.lock().expect("signal flag") {
            return Err(Stop::Interrupted(sig));
        }
        while let Ok(Some(s)) = self.episodes_sub.try_recv() {
            match lfd_msg::decode::<EpisodeStatus>(&s.payload().to_bytes()) {
                Ok(st) => self.statuses.push(st),
                Err(e) => self.line(&format!("lfd run: an undecodable episode status: {e}")),
            }
        }
        while let Ok(Some(s)) = self.clock_sub.try_recv() {
            if let Ok(c) = lfd_msg::decode::<SimClock>(&s.payload().to_bytes()) {
                self.clock = Some(c);
            }
        }
        while let Ok(Some(s)) = self.health_sub.try_recv() {
            if let Ok(h) = lfd_msg::decode::<Health>(&s.payload().to_bytes()) {
                self.health.insert(h.service.clone(), h);
            }
        }
        let mut lost = Vec::new();
        while let Ok(Some(s)) = self.alive_sub.try_recv() {
            if s.kind() == SampleKind::Delete
                && let Some(name) = s.key_expr().as_str().rsplit('/').next()
            {
                lost.push(name.to_owned());
            }
        }
        self.pump_smoke();
        // Children that exited.
        for i in 0..self.children.0.len() {
            let r = &mut self.children.0[i];
            if r.exited.is_some() {
                continue;
            }
            if let Ok(Some(status)) = r.child.try_wait() {
                r.exited = Some(status);
                if !(r.may_finish && status.success()) {
                    let report = format!(
                        "{} (pid {}) exited with {status}; last lines of {}:\n{}",
                        r.name,
                        r.child.id(),
                        r.log.display(),
                        tail(&r.log, 15)
                    );
                    return Err(Stop::ChildDied(report));
                }
            }
        }
        for name in lost {
            if let Some(r) = self.children.0.iter_mut().find(|r| r.name == name) {
                if r.may_finish {
                    continue;
                }
                // Give the exit status a moment to show.
                std::thread::sleep(Duration::from_millis(100));
                let status = match r.child.try_wait() {
                    Ok(Some(s)) => {
                        r.exited = Some(s);
                        s.to_string()
                    }
                    _ => "still running (frozen or disconnected)".into(),
                };
                let report = format!(
                    "{} (pid {}) lost its liveliness; process: {status}; last lines of {}:\n{}",
                    r.name,
                    r.child.id(),
                    r.log.display(),
                    tail(&r.log, 15)
                );
                return Err(Stop::ChildDied(report));
            }
        }
        self.show_status();
        Ok(())
    }

    fn pump_smoke(&mut self) {
        let (Some(blobs), Some(truths)) = (&self.blobs_sub, &self.truth_sub) else {
            return;
        };
        while let Ok(Some(s)) = truths.try_recv() {
            if let Ok(t) = lfd_msg::decode::<GroundTruthPixels>(&s.payload().to_bytes()) {
                self.smoke
                    .truth_of
                    .insert((t.camera.clone(), t.frame_seq), t);
            }
        }
        while let Ok(Some(s)) = blobs.try_recv() {
            if let Ok(o) = lfd_msg::decode::<BlobObservation>(&s.payload().to_bytes()) {
                self.smoke.pending.push(o);
            }
        }
        let pending = std::mem::take(&mut self.smoke.pending);
        for obs in pending {
            let truth = self
                .smoke
                .truth_of
                .remove(&(obs.camera.clone(), obs.frame_seq));
            if let Some(t) = &truth {
                self.smoke.errors.extend(err_px(&obs.red, t.red_px));
                self.smoke.errors.extend(err_px(&obs.blue, t.blue_px));
            }
            self.smoke.partial += [obs.red, obs.blue]
                .iter()
                .flatten()
                .filter(|b| b.partial)
                .count() as u64;
            self.smoke.printed += 1;
            let text = format!(
                "{} #{:03} t={:5.2}s  red {}  blue {}",
                obs.camera,
                obs.frame_seq,
                obs.header.stamp_ns as f64 * 1e-9,
                describe(&obs.red, truth.as_ref().and_then(|t| t.red_px)),
                describe(&obs.blue, truth.as_ref().and_then(|t| t.blue_px)),
            );
            self.line(&text);
        }
    }

    fn show_status(&mut self) {
        let every = if self.tty {
            Duration::from_millis(250)
        } else {
            Duration::from_secs(2)
        };
        if self.last_status.elapsed() < every {
            return;
        }
        self.last_status = Instant::now();
        let mut text = self.episode_label.clone();
        if let Some(c) = &self.clock {
            let now = Instant::now();
            let total = c.tick; // ticks within the episode
            let rate = match self.rate {
                Some((t0, k0, r)) if now.duration_since(t0) > Duration::from_millis(900) => {
                    let r2 = if total >= k0 {
                        (total - k0) as f64 / now.duration_since(t0).as_secs_f64()
                    } else {
                        r
                    };
                    self.rate = Some((now, total, r2));
                    r2
                }
                Some((_, _, r)) => r,
                None => {
                    self.rate = Some((now, total, 0.0));
                    0.0
                }
            };
            text.push_str(&format!("  tick {total}  {rate:.0} ticks/s"));
        }
        for (name, h) in &self.health {
            let state = match h.state {
                ServiceState::Starting => "starting",
                ServiceState::Running => "ok",
                ServiceState::Stopping => "stopping",
            };
            text.push_str(&format!("  | {name}: {state}, rejected {}", h.rejected));
        }
        if self.tty {
            print!("\r\x1b[K{text}");
            let _ = std::io::stdout().flush();
            self.status_shown = true;
        } else {
            println!("{text}");
        }
    }

    /// Pumps until `done` says so, at most `timeout` (`None`: no limit).
    async fn pump_until(
        &mut self,
        timeout: Option<Duration>,
        what: &str,
        mut done: impl FnMut(&mut Self) -> bool,
    ) -> Result<(), Stop> {
        let deadline = timeout.map(|t| Instant::now() + t);
        loop {
            self.pump()?;
            if done(self) {
                return Ok(());
            }
            if deadline.is_some_and(|d| Instant::now() >= d) {
                return Err(Stop::Error(anyhow!(
                    "timed out after {:?} waiting for {what}",
                    timeout.unwrap_or_default()
                )));
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }

    async fn is_alive(&self, name: &str) -> bool {
        let Ok(key) = topics::ALIVE.key(&self.prefix, &[name]) else {
            return false;
        };
        let Ok(replies) = self.session.liveliness().get(key).await else {
            return false;
        };
        let mut alive = false;
        while let Ok(reply) = replies.recv_async().await {
            alive |= reply.result().is_ok();
        }
        alive
    }

    /// Waits until `name` is alive and its health says it is running.
    async fn wait_ready(&mut self, name: &str, timeout: Duration) -> Result<(), Stop> {
        let deadline = Instant::now() + timeout;
        loop {
            self.pump()?;
            let running = self
                .health
                .get(name)
                .is_some_and(|h| h.state == ServiceState::Running);
            if running && self.is_alive(name).await {
                return Ok(());
            }
            if Instant::now() >= deadline {
                return Err(Stop::Error(anyhow!(
                    "{name} did not come alive (liveliness and a `running` health) within \
                     {timeout:?}: see its log"
                )));
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    async fn reset(&mut self, seed: u64) -> Result<EpisodeReply, Stop> {
        let key = topics::SIM_EPISODE_CONTROL
            .key(&self.prefix, &[])
            .map_err(anyhow::Error::from)?;
        let mut req = EpisodeRequest::new(
            Header::new("lfd-run", 0, lfd_msg::wall_clock_ns(), ClockKind::Wall),
            EpisodeAction::Reset,
        );
        req.seed = Some(seed);
        let payload = lfd_msg::encode(&req).map_err(anyhow::Error::from)?;
        let replies = self
            .session
            .get(key.clone())
            .payload(payload)
            .timeout(Duration::from_secs(20))
            .await
            .map_err(|e| anyhow!("querying {key}: {e}"))?;
        let reply = tokio::time::timeout(Duration::from_secs(25), replies.recv_async())
            .await
            .map_err(|_| anyhow!("no reply from {key} within 25 s"))?
            .map_err(|_| anyhow!("no reply from {key} (is lfd-sim running?)"))?;
        match reply.result() {
            Ok(sample) => Ok(
                lfd_msg::decode::<EpisodeReply>(&sample.payload().to_bytes())
                    .map_err(|e| anyhow!("the reply of {key}: {e}"))?,
            ),
            Err(e) => Err(Stop::Error(anyhow!(
                "the simulator refused the reset: {}",
                String::from_utf8_lossy(&e.payload().to_bytes())
            ))),
        }
    }
}

/// The centroid's distance to the truth, for whole blobs only (a partial blob's centroid is
/// not the object's, and the tracker says so).
fn err_px(blob: &Option<Blob>, truth: Option<[f64; 2]>) -> Option<f64> {
    let t = truth?;
    blob.filter(|b| !b.partial)
        .map(|b| ((b.u_px - t[0]).powi(2) + (b.v_px - t[1]).powi(2)).sqrt())
}

fn describe(blob: &Option<Blob>, truth: Option<[f64; 2]>) -> String {
    match (blob, truth) {
        (Some(b), Some(t)) if b.partial => format!(
            "({:6.1},{:6.1}) truth ({:6.1},{:6.1}) partial (occluded or cut), not a measurement",
            b.u_px, b.v_px, t[0], t[1],
        ),
        (Some(b), Some(t)) => format!(
            "({:6.1},{:6.1}) truth ({:6.1},{:6.1}) err {:4.2} px",
            b.u_px,
            b.v_px,
            t[0],
            t[1],
            err_px(blob, truth).unwrap_or(f64::NAN)
        ),
        (Some(b), None) => format!("({:6.1},{:6.1})", b.u_px, b.v_px),
        (None, _) => "not seen".to_owned(),
    }
}

fn outcome_name(o: Option<OutcomeClass>) -> &'static str {
    match o {
        Some(OutcomeClass::Success) => "Success",
        Some(OutcomeClass::SuccessTouch) => "SuccessTouch",
        Some(OutcomeClass::Failure) => "Failure",
        Some(OutcomeClass::Timeout) => "Timeout",
        Some(OutcomeClass::Aborted) => "Aborted",
        None => "-",
    }
}

fn bin_dir(explicit: Option<PathBuf>) -> Result<PathBuf> {
    match explicit {
        Some(d) => Ok(d),
        None => Ok(std::env::current_exe()
            .context("locating this executable")?
            .parent()
            .ok_or_else(|| anyhow!("this executable has no directory"))?
            .to_path_buf()),
    }
}

async fn subscribe(session: &zenoh::Session, key: String) -> Result<Fifo> {
    session
        .declare_subscriber(key.clone())
        .with(zenoh::handlers::FifoChannel::new(100_000))
        .await
        .map_err(|e| anyhow!("subscribing to {key}: {e}"))
}

/// Runs `lfd run`; the exit code.
pub fn run(args: RunArgs) -> Result<std::process::ExitCode> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    runtime.block_on(run_async(args))
}

async fn run_async(args: RunArgs) -> Result<std::process::ExitCode> {
    let dir = bin_dir(args.bin_dir.clone())?;
    let specs = specs(&args);
    for s in &specs {
        let path = dir.join(s.bin);
        if !path.exists() {
            bail!(
                "{} does not exist: build the services with `cargo build --release --workspace \
                 --bins`, or pass --bin-dir",
                path.display()
            );
        }
    }
    let log_dir = match &args.log_dir {
        Some(d) => d.clone(),
        None => std::env::temp_dir().join(format!("lfd-run-{}", std::process::id())),
    };
    std::fs::create_dir_all(&log_dir)
        .with_context(|| format!("creating the log directory {}", log_dir.display()))?;
    let mut bus = args.bus.clone();
    if bus.listen.is_empty() {
        bus.listen.push(lfd_bus::free_loopback_endpoint()?);
    }
    let endpoint = bus.listen[0].clone();
    let prefix = bus.prefix.clone();
    topics::check_prefix(&prefix).map_err(|e| anyhow!("--key-prefix: {e}"))?;
    let session = lfd_bus::open_async(&bus).await?;
    println!(
        "lfd run {}: zenoh peer listening on {endpoint}, key prefix `{prefix}`, logs in {}",
        args.task.name(),
        log_dir.display()
    );

    // Signals: Ctrl-C and SIGTERM stop the run cleanly.
    let interrupted = Arc::new(std::sync::Mutex::new(None));
    {
        use tokio::signal::unix::{SignalKind, signal};
        let flag = interrupted.clone();
        let mut int = signal(SignalKind::interrupt()).context("installing the SIGINT handler")?;
        let mut term = signal(SignalKind::terminate()).context("installing the SIGTERM handler")?;
        tokio::spawn(async move {
            let which = tokio::select! {
                _ = int.recv() => "SIGINT",
                _ = term.recv() => "SIGTERM",
            };
            *flag.lock().expect("signal flag") = Some(which);
        });
    }

    let key = |t: &str| format!("{prefix}/{t}");
    let smoke = args.task == Task::Smoke;
    let mut sup = Supervisor {
        episodes_sub: subscribe(&session, key(topics::SIM_EPISODE.pattern)).await?,
        clock_sub: subscribe(&session, key(topics::SIM_CLOCK.pattern)).await?,
        health_sub: subscribe(&session, topics::HEALTH.wildcard(&prefix)?).await?,
        alive_sub: session
            .liveliness()
            .declare_subscriber(topics::ALIVE.wildcard(&prefix)?)
            .with(zenoh::handlers::FifoChannel::new(1024))
            .await
            .map_err(|e| anyhow!("subscribing to liveliness: {e}"))?,
        blobs_sub: if smoke {
            Some(subscribe(&session, topics::VISION_BLOBS.wildcard(&prefix)?).await?)
        } else {
            None
        },
        truth_sub: if smoke {
            Some(subscribe(&session, topics::SIM_GROUND_TRUTH.wildcard(&prefix)?).await?)
        } else {
            None
        },
        session,
        prefix: prefix.clone(),
        children: Children::default(),
        interrupted,
        statuses: Vec::new(),
        clock: None,
        health: BTreeMap::new(),
        rate: None,
        tty: std::io::stdout().is_terminal(),
        status_shown: false,
        last_status: Instant::now(),
        episode_label: "starting".into(),
        smoke: Smoke::default(),
    };
    let stop_timeout = Duration::from_millis(args.stop_timeout_ms);
    let result = supervise(&mut sup, &args, &specs, &dir, &log_dir, &endpoint).await;
    if sup.tty && sup.status_shown {
        println!();
    }
    let code = match result {
        Ok(()) => {
            sup.children.stop(stop_timeout, false);
            std::process::ExitCode::SUCCESS
        }
        Err(Stop::Interrupted(sig)) => {
            println!("lfd run: {sig}: stopping the services");
            sup.children.stop(stop_timeout, false);
            std::process::ExitCode::from(130)
        }
        Err(Stop::ChildDied(report)) => {
            eprintln!("lfd run: a service died: {report}");
            eprintln!("lfd run: stopping the other services");
            sup.children.stop(stop_timeout, false);
            std::process::ExitCode::FAILURE
        }
        Err(Stop::Error(e)) => {
            eprintln!("lfd run: error: {e:#}");
            sup.children.stop(stop_timeout, false);
            std::process::ExitCode::FAILURE
        }
    };
    let _ = sup.session.close().await;
    Ok(code)
}

async fn supervise(
    sup: &mut Supervisor,
    args: &RunArgs,
    specs: &[Spec],
    dir: &Path,
    log_dir: &Path,
    endpoint: &str,
) -> Result<(), Stop> {
    let start_timeout = Duration::from_secs(args.start_timeout_secs);
    for spec in specs {
        let path = dir.join(spec.bin);
        let log = log_dir.join(format!("{}.log", spec.bin));
        let out =
            std::fs::File::create(&log).with_context(|| format!("creating {}", log.display()))?;
        let err = out.try_clone().context("cloning a log file handle")?;
        let child = Command::new(&path)
            .args(&spec.args)
            .args(["--connect", endpoint, "--key-prefix", &sup.prefix])
            .args(["--health-period-ms", "500"])
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err)
            .process_group(0)
            .spawn()
            .with_context(|| format!("starting {}", path.display()))?;
        sup.line(&format!(
            "lfd run: started {} as `{}` pid {} (log {})",
            spec.name,
            spec.bin,
            child.id(),
            log.display()
        ));
        sup.children.0.push(Running {
            name: spec.name,
            child,
            log,
            may_finish: args.task == Task::Smoke && spec.name == "sim",
            exited: None,
        });
        if !(args.task == Task::Smoke && spec.name == "sim") {
            sup.wait_ready(spec.name, start_timeout).await?;
            sup.line(&format!("lfd run: {} is alive", spec.name));
        }
    }
    if args.task == Task::Smoke {
        return run_smoke(sup, args).await;
    }
    // Messages published before a subscriber is known are lost: start the first episode only
    // once every edge of the pipeline reports a matching subscriber.
    let edges = required_edges(args.task);
    sup.pump_until(
        Some(start_timeout),
        "the services to connect to each other",
        |sup| {
            edges.iter().all(|(service, key)| {
                sup.health.get(*service).is_some_and(|h| {
                    h.counters.get(&lfd_msg::health::matched_counter(key)) == Some(&1.0)
                })
            })
        },
    )
    .await?;
    let mut results: Vec<EpisodeStatus> = Vec::new();
    let mut i = 0u64;
    let timeout =
        (args.episode_timeout_secs > 0).then(|| Duration::from_secs(args.episode_timeout_secs));
    while args.episodes == 0 || i < args.episodes {
        let seed = args.seed + i;
        let of = if args.episodes == 0 {
            String::new()
        } else {
            format!("/{}", args.episodes)
        };
        sup.episode_label = format!("episode {}{of} (seed {seed})", i + 1);
        sup.clock = None;
        sup.rate = None;
        let wall = Instant::now();
        let reply = sup.reset(seed).await?;
        let number = reply.status.episode;
        sup.pump_until(timeout, &format!("the end of episode {number}"), |s| {
            s.statuses
                .iter()
                .any(|st| st.episode == number && st.phase == EpisodePhase::Ended)
        })
        .await?;
        let status = sup
            .statuses
            .iter()
            .find(|st| st.episode == number && st.phase == EpisodePhase::Ended)
            .cloned()
            .expect("found above");
        let metrics = status
            .metrics
            .iter()
            .map(|(k, v)| format!("{k}={v:.4}"))
            .collect::<Vec<_>>()
            .join(" ");
        sup.line(&format!(
            "episode {} (seed {seed}): {} — {}; ticks {}, sim time {:.2} s, wall time {:.2} s; metrics: {}",
            i + 1,
            outcome_name(status.outcome),
            status.reason,
            status.ticks,
            status.time_secs,
            wall.elapsed().as_secs_f64(),
            if metrics.is_empty() { "-".into() } else { metrics },
        ));
        results.push(status);
        i += 1;
    }
    let mut counts: BTreeMap<&str, u64> = BTreeMap::new();
    for r in &results {
        *counts.entry(outcome_name(r.outcome)).or_default() += 1;
    }
    let summary = counts
        .iter()
        .map(|(k, v)| format!("{v} {k}"))
        .collect::<Vec<_>>()
        .join(", ");
    sup.line(&format!(
        "lfd run {}: {} episode(s): {summary}",
        args.task.name(),
        results.len()
    ));
    Ok(())
}

async fn run_smoke(sup: &mut Supervisor, args: &RunArgs) -> Result<(), Stop> {
    sup.episode_label = format!("smoke ({} frames per camera)", args.frames);
    let expected = args.frames * 2;
    let frames_time = Duration::from_secs_f64(60.0 + args.frames as f64 / 10.0);
    // Until every detection arrived, or the simulator finished and the stragglers had 2 s.
    let mut finished_at: Option<Instant> = None;
    sup.pump_until(Some(frames_time), "the smoke detections", |s| {
        let sim_done = s
            .children
            .0
            .iter()
            .any(|r| r.name == "sim" && r.exited.is_some());
        if sim_done && finished_at.is_none() {
            finished_at = Some(Instant::now());
        }
        s.smoke.printed >= expected
            || finished_at.is_some_and(|t| t.elapsed() > Duration::from_secs(2))
    })
    .await?;
    let e = &sup.smoke.errors;
    let max = e.iter().cloned().fold(0.0, f64::max);
    let mean = e.iter().sum::<f64>() / e.len().max(1) as f64;
    let text = format!(
        "lfd run smoke: {} of {expected} detections; centroid error vs projected ground truth: \
         mean {mean:.2} px, max {max:.2} px over {} whole blobs ({} partial blobs flagged and \
         left out)",
        sup.smoke.printed,
        e.len(),
        sup.smoke.partial
    );
    sup.line(&text);
    if sup.smoke.printed < expected {
        return Err(Stop::Error(anyhow!(
            "only {} of {expected} detections arrived",
            sup.smoke.printed
        )));
    }
    Ok(())
}
