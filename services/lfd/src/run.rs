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
//!
//! `--robot external` starts everything but the simulator and waits for a driver speaking the
//! topic contract (`deploy/CONTRACT.md`, section 14) before the episodes; `--cameras external`
//! (peg-in-hole) has lfd-vision take external frames (or `--camera-source` devices) and the
//! simulator render none. Flags that need the simulator are refused before anything starts.

use crate::watch::{StreamEvent, StreamWatch};
use anyhow::{Context, Result, anyhow, bail};
use lfd_bus::BusArgs;
use lfd_msg::health::{Health, ServiceState};
use lfd_msg::learner::LearnerProgress;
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

pub use lfd_deploy::{CameraSource, Controller, RobotSource, Task, controller};

/// The flags of every command that starts and supervises services (`run`, `calibrate`,
/// `demos record`, `train`).
#[derive(Debug, Clone, clap::Args)]
pub struct SuperviseArgs {
    /// Where the service binaries are (default: next to this executable).
    #[arg(long, value_name = "DIR")]
    pub bin_dir: Option<PathBuf>,
    /// Where the services' logs go (default: a new temporary directory, printed).
    #[arg(long, value_name = "DIR")]
    pub log_dir: Option<PathBuf>,
    /// How long each service may take to come alive (seconds).
    #[arg(long, default_value_t = 60)]
    pub start_timeout_secs: u64,
    /// After SIGTERM, how long a service may take to stop before SIGKILL (milliseconds).
    #[arg(long, default_value_t = 5000)]
    pub stop_timeout_ms: u64,
    #[command(flatten)]
    pub bus: BusArgs,
}

/// Arguments of `lfd run`.
#[derive(Debug, clap::Args)]
pub struct RunArgs {
    /// The task to run (not with `--deploy`: the descriptor names it).
    #[arg(value_enum, required_unless_present = "deploy")]
    pub task: Option<Task>,
    /// Run this machine's part of a launch descriptor (`deploy/deployments/*.toml`): its
    /// services, the router and the supervision if they are on this host. The descriptor gives
    /// the task, the controller, the clock, the key prefix and the zenoh settings; the episode
    /// flags (`--episodes`, `--seed`, timeouts, logs) stay flags.
    #[arg(long, value_name = "FILE", conflicts_with_all = [
        "task", "policy", "retrain", "cache", "demos", "recipe", "lockstep", "realtime",
        "listen", "connect", "mode", "zenoh_config", "prefix", "camera_hz", "robot",
        "robot_name", "cameras", "camera_sources",
    ])]
    pub deploy: Option<PathBuf>,
    /// With `--deploy`: the host whose part runs here (default: the only host, else the one
    /// named like this machine's host name).
    #[arg(long, value_name = "NAME", requires = "deploy")]
    pub host: Option<String>,
    /// The controller: `expert` (the scripted demonstrator lfd-expert; the default for smoke)
    /// or a combination of the learned policy's experts joined by `+` for lfd-policy: `im`
    /// imitation, `cs` conservative, `oc` optimal control (peg-in-hole), `gmr` (obstacle).
    /// Default: the task's default, `im+cs+oc` for peg-in-hole, `im+cs` otherwise.
    #[arg(long, value_name = "COMBO")]
    pub policy: Option<String>,
    /// Learned policy: calibrate (peg-in-hole), record and train again even when the cache
    /// has the files.
    #[arg(long)]
    pub retrain: bool,
    /// Learned policy: the stage files' directory (default: `$LFD_CACHE_DIR`, else
    /// `$XDG_CACHE_HOME/lfd/pipeline`, else `~/.cache/lfd/pipeline`).
    #[arg(long, value_name = "DIR")]
    pub cache: Option<PathBuf>,
    /// Learned policy, when demonstrations are recorded: how many (default: the learner's,
    /// obstacle 13, peg-in-hole 19, wiping 8).
    #[arg(long, value_name = "N")]
    pub demos: Option<u64>,
    /// Learned policy, when the model is trained: a recipe file (default: the task's recipe).
    #[arg(long, value_name = "FILE")]
    pub recipe: Option<PathBuf>,
    /// Learned policy: the seed of the learning stages (the calibration motion, the
    /// demonstrations' episode seeds and the model's fit). The cache keeps the files of one
    /// learn seed (and recipe) at a time: another one makes them again.
    #[arg(long, default_value_t = 1, value_name = "S")]
    pub learn_seed: u64,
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
    /// Smoke: frames per camera.
    #[arg(long, default_value_t = 20)]
    pub frames: u64,
    /// Peg-in-hole and smoke: the cameras' rate in the episodes (frames per second of
    /// simulated time, a divisor of the 50 Hz control rate; default: every tick). Between
    /// frames the policy server uses the newest pixel state up to its maximum age
    /// (`pixel_max_age_ms`, 100 ms). The recording stages keep the default rate.
    #[arg(long, value_name = "HZ")]
    pub camera_hz: Option<f64>,
    /// How long each episode may take (seconds of wall time; 0: no limit).
    #[arg(long, default_value_t = 600)]
    pub episode_timeout_secs: u64,
    /// The robot: `sim` (lfd-sim, started here) or `external` (a real robot's driver, or any
    /// process speaking the topic contract of deploy/CONTRACT.md: `lfd run` starts everything
    /// but the simulator, then waits for the driver's liveliness token `alive/NAME`, its
    /// `running` health on `health/NAME` reporting its `robot/state` publisher matched, and an
    /// answer of its episode-control queryable `sim/episode/control`). Not for smoke; the
    /// learned policy only (lfd-expert needs the simulator's scene truth); the driver keeps its
    /// own clock (no --lockstep, --realtime, --camera-hz). Peg-in-hole also needs `--cameras
    /// external`.
    #[arg(long, value_enum, default_value_t = RobotSource::Sim, value_name = "WHERE")]
    pub robot: RobotSource,
    /// With `--robot external`: the driver's service name (its liveliness token, health key and
    /// `header.source`).
    #[arg(long, default_value = "sim", value_name = "NAME")]
    pub robot_name: String,
    /// Peg-in-hole: the cameras, `sim` (rendered by lfd-sim) or `external` (lfd-vision takes
    /// `camera/cam1/frame` and `camera/cam2/frame` from camera drivers, or reads the devices of
    /// `--camera-source`; `lfd run` waits until it has tracked a frame of each camera). With a
    /// simulated robot, the external frames must be stamped on the `sim` clock of `sim/clock`
    /// (the policy pairs states and pixel states on one clock).
    #[arg(long, value_enum, default_value_t = CameraSource::Sim, value_name = "WHERE")]
    pub cameras: CameraSource,
    /// With `--cameras external`: a camera lfd-vision reads itself instead of subscribing to
    /// its frames, `CAMERA=SPEC` with CAMERA `cam1` or `cam2` and SPEC `v4l2:/dev/videoN`,
    /// `v4l2:N`, `video:PATH` or `images:DIR` (repeatable; passed to lfd-vision `--source`).
    #[arg(long = "camera-source", value_name = "CAMERA=SPEC")]
    pub camera_sources: Vec<String>,
    /// With `--robot external` or `--cameras external`: how long to wait for the external
    /// devices (seconds; what is still missing is printed every 5 s).
    #[arg(long, default_value_t = 300, value_name = "SECS")]
    pub external_timeout_secs: u64,
    /// With `--robot external`: how long the driver may be out of sight during the episodes
    /// (its liveliness token gone: frozen, or its link down) before the run ends with the
    /// episode `aborted`; back within it, the episode goes on (seconds).
    #[arg(long, default_value_t = 10.0, value_name = "SECS")]
    pub external_grace_secs: f64,
    /// While an episode runs, the robot's states (and, in peg-in-hole, each camera's tracked
    /// frames) count as stalled after this many of their periods without a message (at least
    /// 0.5 s): reported in the output, on the status line and in `health/lfd-run`.
    #[arg(long, default_value_t = 25.0, value_name = "N")]
    pub stall_periods: f64,
    /// How many times each service started here is restarted when it dies or freezes (loses
    /// its liveliness) during the episodes; 0: a dead service ends the run. The episode goes on
    /// after a controller or lfd-vision restart (the simulator holds the arm meanwhile); a
    /// restarted simulator cannot resume its episode, which ends as `aborted`, and the next
    /// one starts.
    #[arg(long, default_value_t = 3, value_name = "N")]
    pub restarts: u32,
    #[command(flatten)]
    pub sup: SuperviseArgs,
}

impl RunArgs {
    /// The task (given, or set from the descriptor before anything runs).
    pub fn task(&self) -> Task {
        self.task
            .expect("the task is given, or read from the descriptor, before anything runs")
    }
}

const CAMERAS: &str = "cam1,cam2";

/// One service to start.
#[derive(Debug, Clone)]
pub(crate) struct Spec {
    /// Its health and liveliness name.
    pub name: &'static str,
    /// Its binary.
    pub bin: &'static str,
    /// Its own arguments (before the common ones: connection, prefix, health period).
    pub args: Vec<String>,
}

fn strings(args: &[&str]) -> Vec<String> {
    args.iter().map(|s| (*s).to_owned()).collect()
}

/// `lfd-vision` on both cameras.
pub(crate) fn vision_spec() -> Spec {
    Spec {
        name: "vision",
        bin: "lfd-vision",
        args: strings(&["--cameras", CAMERAS]),
    }
}

/// How long lfd-vision holds a lost camera value in peg-in-hole (milliseconds of the frames'
/// clock): the peg-in-hole episode's time limit. The tracker measures the peg down into the
/// tube (`vision::Occlusion::PegInTube`), so the final approach no longer needs a held value
/// (0-1 held states per trial on average, from 68-128 with the tracker that flagged every
/// overlap); the long hold bridges what remains (a blob touching the image border or not
/// solid for a few frames, mostly on runs that leave the demonstrated states), and every held
/// state is counted in `lfd eval`'s report rather than taken for a measurement silently.
pub(crate) const PEG_MAX_HOLD_MS: &str = "10000";

/// `lfd-vision` on both cameras for peg-in-hole (lost values held for [`PEG_MAX_HOLD_MS`]).
pub(crate) fn peg_vision_spec() -> Spec {
    let mut spec = vision_spec();
    spec.args
        .extend(strings(&["--max-hold-ms", PEG_MAX_HOLD_MS]));
    spec
}

/// `lfd-sim` with `scene`, lockstep unless `realtime`.
pub(crate) fn sim_spec(scene: &str, realtime: bool) -> Spec {
    let clock = if realtime { "--realtime" } else { "--lockstep" };
    Spec {
        name: "sim",
        bin: "lfd-sim",
        args: strings(&["--scene", scene, clock]),
    }
}

/// `lfd-expert` for `task` (peg-in-hole: waiting for the pixel state of each tick).
pub(crate) fn expert_spec(task: Task) -> Spec {
    let mut args = strings(&["--task", task.name()]);
    if task == Task::PegInHole {
        args.push("--wait-pixels".into());
    }
    Spec {
        name: "expert",
        bin: "lfd-expert",
        args,
    }
}

/// `lfd-policy` for `task` with `combination` and the cached model files.
pub(crate) fn policy_spec(
    task: Task,
    combination: &lfd_tasks::Combination,
    files: &crate::pipeline::StageFiles,
) -> Spec {
    let mut args = vec![
        "--task".to_owned(),
        task.name().to_owned(),
        "--combination".to_owned(),
        combination.to_string(),
        "--model".to_owned(),
        files.model.display().to_string(),
    ];
    if task == Task::PegInHole {
        args.push("--calibration".into());
        args.push(files.calibration.display().to_string());
    }
    Spec {
        name: "policy",
        bin: "lfd-policy",
        args,
    }
}

/// The services of `lfd run`'s episodes, in start order (the controller before the
/// simulator, so that it hears the first state).
pub(crate) fn specs(
    args: &RunArgs,
    controller: &Controller,
    files: Option<&crate::pipeline::StageFiles>,
) -> Vec<Spec> {
    let external_cameras = args.cameras == CameraSource::External;
    let control = match (controller, files) {
        (Controller::Policy(c), Some(files)) => policy_spec(args.task(), c, files),
        _ => {
            let mut s = expert_spec(args.task());
            // External frames are not the simulator's ticks: no pixel state to wait for.
            if external_cameras {
                s.args.retain(|a| a != "--wait-pixels");
            }
            s
        }
    };
    let sim = |scene: &str| {
        let mut s = sim_spec(scene, args.realtime);
        if external_cameras {
            s.args.extend(["--camera-hz".into(), "0".into()]);
        } else if let Some(hz) = args.camera_hz {
            s.args.extend(["--camera-hz".into(), hz.to_string()]);
        }
        s
    };
    let external_robot = args.robot == RobotSource::External;
    let mut specs = match args.task() {
        Task::Smoke => {
            let mut s = sim("smoke");
            s.args.extend(["--frames".into(), args.frames.to_string()]);
            vec![vision_spec(), s]
        }
        Task::Obstacle => vec![control, sim("obstacle")],
        Task::Wiping => vec![control, sim("wiping")],
        Task::PegInHole => {
            let mut vision = peg_vision_spec();
            for source in &args.camera_sources {
                vision.args.extend(["--source".into(), source.clone()]);
            }
            vec![vision, control, sim("peg-in-hole")]
        }
    };
    if external_robot {
        specs.retain(|s| s.bin != "lfd-sim");
    }
    specs
}

/// The service names of `lfd run`'s own services (a driver may not take one).
const OWN_NAMES: [&str; 5] = ["vision", "expert", "policy", "learner", "lfd-run"];

/// Checks the `--robot`, `--cameras` and `--camera-source` flags against the task and the
/// controller, before anything starts; the error says what is wrong and what to do.
pub fn check_devices(args: &RunArgs, controller: &Controller) -> Result<()> {
    let external_robot = args.robot == RobotSource::External;
    let external_cameras = args.cameras == CameraSource::External;
    if external_robot {
        if args.task() == Task::Smoke {
            bail!(
                "--robot external: the smoke task has no robot (the simulator's cameras film \
                 moving balls); use obstacle, peg-in-hole or wiping"
            );
        }
        if *controller == Controller::Expert {
            bail!(
                "--robot external --policy expert: lfd-expert, the scripted demonstrator, steers \
                 by the simulator's scene truth (`sim/truth`: obstacle positions, the hole, the \
                 board), which a real or external robot does not publish; use the learned \
                 policy (leave --policy out, or give a combination such as im+cs)"
            );
        }
        let sim_flags = [
            (args.lockstep, "--lockstep"),
            (args.realtime, "--realtime"),
            (args.camera_hz.is_some(), "--camera-hz"),
        ];
        if let Some((_, flag)) = sim_flags.iter().find(|(set, _)| *set) {
            bail!(
                "{flag} sets the simulator's clock, and --robot external starts no simulator: \
                 the external driver keeps its own clock (lockstep or real time); leave {flag} \
                 out"
            );
        }
        if args.task() == Task::PegInHole && !external_cameras {
            bail!(
                "--robot external with peg-in-hole needs --cameras external: the simulator's \
                 cameras film the simulated arm, not yours (give the cameras' drivers, or \
                 --camera-source cam1=v4l2:/dev/videoN --camera-source cam2=...)"
            );
        }
        lfd_msg::check_name("--robot-name", &args.robot_name).map_err(|e| anyhow!("{e}"))?;
        if OWN_NAMES.contains(&args.robot_name.as_str()) {
            bail!(
                "--robot-name {}: that is the name of one of lfd run's own services ({}); the \
                 driver needs a name of its own (default `sim`)",
                args.robot_name,
                OWN_NAMES.join(", ")
            );
        }
    } else if args.robot_name != "sim" {
        bail!(
            "--robot-name {} names an external robot driver: give --robot external too (the \
             simulator is always `sim`)",
            args.robot_name
        );
    }
    if !(args.external_grace_secs.is_finite() && args.external_grace_secs >= 0.0) {
        bail!(
            "--external-grace-secs {}: give a number of seconds >= 0",
            args.external_grace_secs
        );
    }
    if !(args.stall_periods.is_finite() && args.stall_periods >= 1.0) {
        bail!(
            "--stall-periods {}: give a number of periods >= 1",
            args.stall_periods
        );
    }
    if external_cameras && args.task() != Task::PegInHole {
        bail!(
            "--cameras external is for peg-in-hole, the only task whose controller uses cameras \
             (not {})",
            args.task().name()
        );
    }
    if !args.camera_sources.is_empty() && !external_cameras {
        bail!("--camera-source gives lfd-vision a camera device: it needs --cameras external");
    }
    let mut seen = Vec::new();
    for source in &args.camera_sources {
        let camera = source.split_once('=').map(|(c, _)| c);
        match camera {
            Some(c @ ("cam1" | "cam2")) if !seen.contains(&c) => seen.push(c),
            Some(c @ ("cam1" | "cam2")) => {
                bail!("--camera-source {source}: camera {c} is given twice")
            }
            _ => bail!(
                "--camera-source {source}: expected CAMERA=SPEC with CAMERA cam1 or cam2 (the \
                 pixel state's cameras), e.g. cam1=v4l2:/dev/video0"
            ),
        }
    }
    Ok(())
}

/// A started service.
#[derive(Debug)]
struct Running {
    name: &'static str,
    /// What it was started with (to restart it).
    spec: Spec,
    child: Child,
    log: PathBuf,
    /// An exit with success is the normal end (the smoke simulator after its frames).
    may_finish: bool,
    exited: Option<ExitStatus>,
    /// Whether its liveliness token has been seen since it was started: until then a token
    /// of its name that goes away is a previous incarnation's (a killed child's token is
    /// reported gone when its session is dropped, which can come after the restart).
    seen_alive: bool,
}

/// The (service, key below the prefix) publishers that must have a subscriber before an
/// episode starts; `controller` is the name of the service that publishes the commands.
pub(crate) fn required_edges(
    task: Task,
    controller: &'static str,
) -> Vec<(&'static str, &'static str)> {
    let mut edges = vec![("sim", "robot/state"), (controller, "robot/command")];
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
    fn stop(&mut self, timeout: Duration, quiet: bool, who: &str) {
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
                        println!("{who}: {} stopped ({status})", r.name);
                    }
                    break;
                }
                if Instant::now() >= deadline {
                    eprintln!(
                        "{who}: {} did not stop within {timeout:?} of SIGTERM: SIGKILL",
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
pub(crate) enum Stop {
    /// Ctrl-C or SIGTERM.
    Interrupted(&'static str),
    /// A child died; the report is printed.
    ChildDied(String),
    /// An external device (`--robot external`) was out of sight for longer than its grace.
    DeviceLost(String),
    /// Anything else.
    Error(anyhow::Error),
}

impl From<anyhow::Error> for Stop {
    fn from(e: anyhow::Error) -> Self {
        Stop::Error(e)
    }
}

pub(crate) type Fifo = zenoh::pubsub::Subscriber<FifoChannelHandler<Sample>>;

/// The supervisor: children, subscriptions and the status line (or a learner job's progress
/// bar).
pub(crate) struct Supervisor {
    /// The command, for messages (`lfd run`, `lfd calibrate`, ...).
    pub who: String,
    session: zenoh::Session,
    prefix: String,
    /// The zenoh flags of every child (where to connect, the mode).
    child_bus: Vec<String>,
    /// Services of the deployment that run on other hosts: watched through their liveliness.
    pub(crate) remote: Vec<String>,
    /// How long a service may be out of sight before it counts as dead.
    grace: Duration,
    /// Services whose liveliness token went away, and when.
    lost_since: HashMap<String, Instant>,
    log_dir: PathBuf,
    bin_dir: PathBuf,
    /// Prepended to the log files' names (a stage of `lfd run`).
    pub log_tag: String,
    pub(crate) start_timeout: Duration,
    stop_timeout: Duration,
    progress_sub: Fifo,
    /// The learner's last progress message.
    progress: Option<LearnerProgress>,
    job: Option<JobView>,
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
    pub(crate) episode_label: String,
    smoke: Smoke,
    /// External devices (not children) whose liveliness loss ends the run (`--robot external`).
    pub(crate) external_devices: Vec<String>,
    /// How long an external device may be out of sight before the run ends
    /// (`--external-grace-secs`).
    pub(crate) external_grace: Duration,
    /// The streams watched for stalls while an episode runs ([`Supervisor::watch_streams`]).
    streams: Vec<Watched>,
    /// The robot's newest tick in the running episode, from its states (the status line's
    /// tick for an external robot, which publishes no `sim/clock`).
    robot_tick: Option<u64>,
    /// The counters of this supervisor's own health (`health/lfd-run`), once it publishes one.
    own_counters: Option<Arc<std::sync::Mutex<BTreeMap<String, f64>>>>,
    own_health_task: Option<tokio::task::JoinHandle<()>>,
    /// Why the episode being waited for cannot go on (its robot was restarted).
    restart_reason: String,
    /// How many restarts each child may have (0 during the learning stages: a dead child ends
    /// the stage), and how many each had.
    pub(crate) max_restarts: u32,
    restarts: BTreeMap<&'static str, u32>,
    /// Children that died and are to be started again.
    to_restart: Vec<Spec>,
    /// The (publisher, key) edges the episodes need (checked again after a restart).
    pub(crate) edges: Vec<(&'static str, &'static str)>,
    /// The simulator was restarted during the episode being waited for.
    sim_restarted: bool,
}

/// A stream watched for stalls: its subscriber, and its key below the prefix (the health
/// counters' suffix).
struct Watched {
    watch: StreamWatch,
    sub: Fifo,
    key: String,
    robot: bool,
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
    pub(crate) fn line(&mut self, text: &str) {
        if let Some(bar) = self.job.as_ref().and_then(|j| j.bar.as_ref()) {
            bar.println(text);
            return;
        }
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
        while let Ok(Some(s)) = self.progress_sub.try_recv() {
            match lfd_msg::decode::<LearnerProgress>(&s.payload().to_bytes()) {
                Ok(p) => self.progress = Some(p),
                Err(e) => self.line(&format!(
                    "{}: an undecodable learner progress: {e}",
                    self.who
                )),
            }
        }
        while let Ok(Some(s)) = self.clock_sub.try_recv() {
            if let Ok(c) = lfd_msg::decode::<SimClock>(&s.payload().to_bytes()) {
                self.clock = Some(c);
            }
        }
        while let Ok(Some(s)) = self.health_sub.try_recv() {
            if let Ok(h) = lfd_msg::decode::<Health>(&s.payload().to_bytes()) {
                if h.service == "lfd-run" {
                    continue; // this supervisor's own
                }
                // A simulator whose uptime went back was restarted (on another host: its own
                // `lfd run --deploy` restarts it): the episode it ran is lost.
                let restarted = self
                    .health
                    .get(&h.service)
                    .is_some_and(|old| h.uptime_secs + 0.5 < old.uptime_secs);
                if restarted && h.service == "sim" && self.remote.iter().any(|r| r == "sim") {
                    let who = self.who.clone();
                    self.line(&format!(
                        "{who}: sim (on another host) was restarted: {}",
                        "the episode it was running cannot be resumed"
                    ));
                    self.sim_restarted = true;
                    self.restart_reason = "the simulator died during the episode and was \
                                           restarted; a new simulator cannot resume it"
                        .into();
                } else if restarted && self.external_devices.contains(&h.service) {
                    let who = self.who.clone();
                    self.line(&format!(
                        "{who}: the external device `{}` restarted (its uptime went back to \
                         {:.1} s): the episode it was running cannot be resumed",
                        h.service, h.uptime_secs
                    ));
                    self.sim_restarted = true;
                    self.restart_reason = format!(
                        "the external robot driver `{}` restarted during the episode; it \
                         cannot resume it",
                        h.service
                    );
                }
                self.health.insert(h.service.clone(), h);
            }
        }
        while let Ok(Some(s)) = self.alive_sub.try_recv() {
            let Some(name) = s.key_expr().as_str().rsplit('/').next() else {
                continue;
            };
            let live_child = self
                .children
                .0
                .iter_mut()
                .find(|r| r.name == name && r.exited.is_none());
            if s.kind() == SampleKind::Delete {
                // A restarted child whose own token has not appeared yet: the token that went
                // away is its predecessor's.
                if live_child.is_some_and(|r| !r.seen_alive) {
                    continue;
                }
                self.lost_since
                    .entry(name.to_owned())
                    .or_insert_with(Instant::now);
                continue;
            }
            if let Some(r) = live_child {
                r.seen_alive = true;
            }
            if let Some(since) = self.lost_since.remove(name)
                && self.watched(name)
            {
                let external = self.external_devices.iter().any(|d| d == name);
                let text = format!(
                    "{}: {name} is back (out of sight for {:.2} s){}",
                    self.who,
                    since.elapsed().as_secs_f64(),
                    if external {
                        format!(
                            ", within the grace of {:.0} s: the run goes on",
                            self.external_grace.as_secs_f64()
                        )
                    } else {
                        String::new()
                    }
                );
                self.line(&text);
            }
        }
        // A local child whose token went away is reported at once if it exited, else after
        // the grace period (a router restart hides every token for a moment).
        let grace = self.grace;
        let external_grace = self.external_grace;
        let lost: Vec<String> =
            self.lost_since
                .iter()
                .filter(|(name, since)| {
                    let exited = self.children.0.iter_mut().any(|r| {
                        r.name == name.as_str() && matches!(r.child.try_wait(), Ok(Some(_)))
                    });
                    let limit = if self.external_devices.contains(name) {
                        external_grace
                    } else {
                        grace
                    };
                    exited || since.elapsed() >= limit
                })
                .map(|(name, _)| name.clone())
                .collect();
        for name in &lost {
            if self.remote.iter().any(|r| r == name) {
                let since = self.lost_since[name];
                let report = format!(
                    "{name} (on another host) lost its liveliness {:.1} s ago and did not come \
                     back: see that host's `lfd run --deploy` output and logs",
                    since.elapsed().as_secs_f64()
                );
                return Err(Stop::ChildDied(report));
            }
        }
        self.pump_smoke();
        self.pump_streams();
        // Children that exited.
        for i in 0..self.children.0.len() {
            let r = &mut self.children.0[i];
            if r.exited.is_some() {
                continue;
            }
            if let Ok(Some(status)) = r.child.try_wait() {
                r.exited = Some(status);
                if !(r.may_finish && status.success()) {
                    let why = match self.progress.as_ref().and_then(|p| p.error.as_ref()) {
                        Some(e) if r.name == "learner" => format!(" ({e})"),
                        _ => String::new(),
                    };
                    let report = format!(
                        "{} (pid {}) exited with {status}{why}; last lines of {}:\n{}",
                        r.name,
                        r.child.id(),
                        r.log.display(),
                        tail(&r.log, 15)
                    );
                    let spec = r.spec.clone();
                    self.died(spec, report)?;
                }
            }
        }
        if let Some(name) = lost.iter().find(|n| self.external_devices.contains(n)) {
            let since = self.lost_since[name];
            return Err(Stop::DeviceLost(format!(
                "the external device `{name}` lost its liveliness ({}/alive/{name}) {:.1} s ago \
                 and did not come back within the grace of {:.1} s (--external-grace-secs): it \
                 stopped, or its link dropped (the token goes after the zenoh lease, 1 s with \
                 the contract's settings)",
                self.prefix,
                since.elapsed().as_secs_f64(),
                self.external_grace.as_secs_f64()
            )));
        }
        for name in lost {
            if let Some(r) = self.children.0.iter_mut().find(|r| r.name == name) {
                if r.exited.is_some() {
                    continue;
                }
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
                if r.exited.is_none() && self.max_restarts > 0 {
                    // Frozen or cut off: it is replaced, so it must not come back as well.
                    kill_group(r.child.id(), "KILL");
                    let _ = r.child.kill();
                    r.exited = r.child.wait().ok();
                }
                let spec = r.spec.clone();
                self.lost_since.remove(&name);
                self.died(spec, report)?;
            }
        }
        self.show_status();
        Ok(())
    }

    /// A child died (`report` says how): queued for a restart while it has restarts left,
    /// else the run stops with the report.
    fn died(&mut self, spec: Spec, report: String) -> Result<(), Stop> {
        let done = self.restarts.get(spec.name).copied().unwrap_or(0);
        if done >= self.max_restarts {
            if self.max_restarts > 0 {
                return Err(Stop::ChildDied(format!(
                    "{report}\n(restarted {done} time(s) already, --restarts {})",
                    self.max_restarts
                )));
            }
            return Err(Stop::ChildDied(report));
        }
        let who = self.who.clone();
        self.line(&format!(
            "{who}: a service died: {report}\n{who}: restarting {} (restart {} of {})",
            spec.name,
            done + 1,
            self.max_restarts
        ));
        self.restarts.insert(spec.name, done + 1);
        self.lost_since.remove(spec.name);
        if !self.to_restart.iter().any(|s| s.name == spec.name) {
            self.to_restart.push(spec);
        }
        Ok(())
    }

    /// Starts again the children that died, waits until each is running and the episodes'
    /// edges are connected again.
    async fn restart_pending(&mut self) -> Result<(), Stop> {
        while let Some(spec) = self.to_restart.pop() {
            let started = Instant::now();
            self.children.0.retain(|r| r.name != spec.name);
            // The old process's token must be gone (a frozen one's after the lease) before the
            // new one starts, or its disappearance would be taken for the new one's.
            let gone_by = Instant::now() + Duration::from_secs(5);
            while self.is_alive(spec.name).await && Instant::now() < gone_by {
                tokio::time::sleep(Duration::from_millis(50)).await;
            }
            self.pump()?;
            self.lost_since.remove(spec.name);
            // Its old health (`running`, matched publishers) and the health of those that
            // publish to it no longer tell anything: wait for new ones.
            self.health.remove(spec.name);
            for (publisher, _) in self.edges.clone() {
                self.health.remove(publisher);
            }
            self.start(&spec, false, true).await?;
            let deadline = Instant::now() + self.start_timeout;
            let edges = self.edges.clone();
            loop {
                self.pump()?;
                let connected = edges.iter().all(|(service, key)| {
                    self.health.get(*service).is_some_and(|h| {
                        h.counters.get(&lfd_msg::health::matched_counter(key)) == Some(&1.0)
                    })
                });
                if connected {
                    break;
                }
                if Instant::now() >= deadline {
                    return Err(Stop::Error(anyhow!(
                        "{} was restarted but the services did not connect to it again within \
                         {:?}",
                        spec.name,
                        self.start_timeout
                    )));
                }
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
            let who = self.who.clone();
            let what = if spec.name == "sim" {
                self.sim_restarted = true;
                self.restart_reason = "the simulator died during the episode and was restarted; \
                                       a new simulator cannot resume it"
                    .into();
                "the simulator cannot resume the episode it was running: it ends as aborted and \
                 the next one starts"
            } else {
                "the episode goes on"
            };
            self.line(&format!(
                "{who}: {} is running again ({:.1} s after the restart began); {what}",
                spec.name,
                started.elapsed().as_secs_f64()
            ));
        }
        Ok(())
    }

    /// The restarts so far, for the summary (`policy 1, sim 1`; empty if none).
    pub(crate) fn restart_summary(&self) -> String {
        self.restarts
            .iter()
            .map(|(name, n)| format!("{name} {n}"))
            .collect::<Vec<_>>()
            .join(", ")
    }

    /// Watches the streams an episode lives on for stalls (deploy/CONTRACT.md, section 11):
    /// the robot's states (`robot_name`: whose) and, for peg-in-hole, each camera's frames as
    /// lfd-vision tracks them; silent for `periods` of their own period (at least 0.5 s) while
    /// an episode runs, they are reported on the status line, in the output and in this
    /// supervisor's health.
    pub(crate) async fn watch_streams(
        &mut self,
        task: Task,
        robot_name: &str,
        periods: f64,
    ) -> Result<()> {
        let state_key = topics::ROBOT_STATE.key(&self.prefix, &[])?;
        self.streams.push(Watched {
            watch: StreamWatch::new(format!("robot/state from `{robot_name}`"), periods),
            sub: subscribe(&self.session, state_key).await?,
            key: "robot/state".into(),
            robot: true,
        });
        if task == Task::PegInHole {
            for cam in ["cam1", "cam2"] {
                let key = topics::VISION_BLOBS.key(&self.prefix, &[cam])?;
                self.streams.push(Watched {
                    watch: StreamWatch::new(
                        format!("the frames of {cam} (as lfd-vision tracks them)"),
                        periods,
                    ),
                    sub: subscribe(&self.session, key).await?,
                    key: format!("vision/{cam}/blobs"),
                    robot: false,
                });
            }
        }
        Ok(())
    }

    /// Publishes this supervisor's health on `health/lfd-run` once a second: its state, and
    /// per watched stream `stalled/KEY` (1 while stalled), `stalls/KEY`, `silence_secs/KEY`
    /// and `longest_stall_secs/KEY`, KEY the stream's key below the prefix.
    pub(crate) async fn publish_own_health(&mut self) -> Result<()> {
        let key = topics::HEALTH.key(&self.prefix, &["lfd-run"])?;
        let publisher = self
            .session
            .declare_publisher(key.clone())
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .priority(zenoh::qos::Priority::Data)
            .await
            .map_err(|e| anyhow!("declaring the publisher {key}: {e}"))?;
        let counters = Arc::new(std::sync::Mutex::new(BTreeMap::new()));
        self.own_counters = Some(counters.clone());
        self.update_own_health();
        let started = Instant::now();
        self.own_health_task = Some(tokio::spawn(async move {
            let mut seq = 0;
            loop {
                let counters = counters.lock().unwrap_or_else(|p| p.into_inner()).clone();
                let health = Health {
                    header: Header::new("lfd-run", seq, lfd_msg::wall_clock_ns(), ClockKind::Wall),
                    service: "lfd-run".into(),
                    state: ServiceState::Running,
                    uptime_secs: started.elapsed().as_secs_f64(),
                    received: 0,
                    rejected: 0,
                    published: seq,
                    rejected_by_key: BTreeMap::new(),
                    recent_rejections: Vec::new(),
                    counters,
                };
                if let Ok(bytes) = lfd_msg::encode(&health) {
                    let _ = publisher.put(bytes).await;
                }
                seq += 1;
                tokio::time::sleep(Duration::from_secs(1)).await;
            }
        }));
        Ok(())
    }

    fn update_own_health(&self) {
        let Some(counters) = &self.own_counters else {
            return;
        };
        let now = Instant::now();
        let mut c = counters.lock().unwrap_or_else(|p| p.into_inner());
        for w in &self.streams {
            let k = &w.key;
            c.insert(
                format!("stalled/{k}"),
                if w.watch.is_stalled() { 1.0 } else { 0.0 },
            );
            c.insert(format!("stalls/{k}"), w.watch.stalls as f64);
            c.insert(
                format!("silence_secs/{k}"),
                w.watch.silence(now).map_or(0.0, |d| d.as_secs_f64()),
            );
            c.insert(format!("longest_stall_secs/{k}"), w.watch.longest_secs);
        }
        c.insert(
            "external_out_of_sight".into(),
            self.external_devices
                .iter()
                .filter(|d| self.lost_since.contains_key(*d))
                .count() as f64,
        );
    }

    /// Takes in the watched streams' messages and reports their stalls and resumptions.
    fn pump_streams(&mut self) {
        let now = Instant::now();
        let mut said = Vec::new();
        for w in &mut self.streams {
            while let Ok(Some(s)) = w.sub.try_recv() {
                if w.robot
                    && let Some((_, tick)) =
                        lfd_msg::robot::answerable_state(&s.payload().to_bytes())
                {
                    self.robot_tick = Some(tick);
                }
                if let Some(StreamEvent::Resumed { after }) = w.watch.arrived(now) {
                    said.push(format!(
                        "{} resumed after a stall of {:.2} s",
                        w.watch.what,
                        after.as_secs_f64()
                    ));
                }
            }
            if let Some(StreamEvent::Stalled {
                silent,
                threshold,
                period,
            }) = w.watch.check(now)
            {
                said.push(format!(
                    "{} stalled: nothing for {:.2} s (the stall threshold: {:.2} s, {:.0} periods \
                     of {:.1} ms, at least 0.5 s); liveliness and health can go on while a \
                     stream is stuck",
                    w.watch.what,
                    silent.as_secs_f64(),
                    threshold.as_secs_f64(),
                    threshold.as_secs_f64() / period.as_secs_f64().max(1e-9),
                    period.as_secs_f64() * 1e3
                ));
            }
        }
        for text in said {
            let who = self.who.clone();
            self.line(&format!("{who}: {text}"));
        }
        self.update_own_health();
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
        if self.job.is_some() {
            self.show_progress();
            return;
        }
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
        // Ticks within the episode: the simulator's clock, else the robot's own states (an
        // external robot publishes no clock).
        if let Some(total) = self.clock.as_ref().map(|c| c.tick).or(self.robot_tick) {
            let now = Instant::now();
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
                    self.rate = Some((now, total, f64::NAN));
                    f64::NAN
                }
            };
            if rate.is_finite() {
                text.push_str(&format!("  tick {total}  {rate:.0} ticks/s"));
            } else {
                text.push_str(&format!("  tick {total}"));
            }
        }
        let now = Instant::now();
        for w in self.streams.iter().filter(|w| w.watch.is_stalled()) {
            let silent = w.watch.silence(now).unwrap_or_default().as_secs_f64();
            text.push_str(&format!("  | {}: STALLED {silent:.1} s", w.key));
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
    pub(crate) async fn pump_until(
        &mut self,
        timeout: Option<Duration>,
        what: &str,
        mut done: impl FnMut(&mut Self) -> bool,
    ) -> Result<(), Stop> {
        let deadline = timeout.map(|t| Instant::now() + t);
        loop {
            self.pump()?;
            if !self.to_restart.is_empty() {
                self.restart_pending().await?;
            }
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

    /// Whether `name` is one of the services this supervisor watches (its children and, in a
    /// deployment, the other hosts' services).
    fn watched(&self, name: &str) -> bool {
        self.remote.iter().any(|r| r == name)
            || self.external_devices.iter().any(|r| r == name)
            || self.children.0.iter().any(|r| r.name == name)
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
    pub(crate) async fn wait_ready(&mut self, name: &str, timeout: Duration) -> Result<(), Stop> {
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
        let mut req = EpisodeRequest::new(
            Header::new("lfd-run", 0, lfd_msg::wall_clock_ns(), ClockKind::Wall),
            EpisodeAction::Reset,
        );
        req.seed = Some(seed);
        self.episode_request(&req).await
    }

    /// Sends `req` to the simulator's episode control and returns its reply; a refusal is an
    /// error with the simulator's reason.
    pub(crate) async fn episode_request(
        &mut self,
        req: &EpisodeRequest,
    ) -> Result<EpisodeReply, Stop> {
        let key = topics::SIM_EPISODE_CONTROL
            .key(&self.prefix, &[])
            .map_err(anyhow::Error::from)?;
        self.query(
            key,
            lfd_msg::encode(req).map_err(anyhow::Error::from)?,
            "the simulator",
        )
        .await
    }

    /// Sends `req` to the policy server's control queryable and returns its reply.
    pub(crate) async fn policy_request(
        &mut self,
        req: &lfd_msg::policy::PolicyRequest,
    ) -> Result<lfd_msg::policy::PolicyReply, Stop> {
        let key = topics::POLICY_CONTROL
            .key(&self.prefix, &[])
            .map_err(anyhow::Error::from)?;
        self.query(
            key,
            lfd_msg::encode(req).map_err(anyhow::Error::from)?,
            "the policy server",
        )
        .await
    }

    /// One query on `key` with `payload`; the first reply decoded as `R`. `who` names the
    /// service in errors.
    async fn query<R: lfd_msg::Message>(
        &mut self,
        key: String,
        payload: Vec<u8>,
        who: &str,
    ) -> Result<R, Stop> {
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
            .map_err(|_| anyhow!("no reply from {key} (is {who} running?)"))?;
        match reply.result() {
            Ok(sample) => Ok(lfd_msg::decode::<R>(&sample.payload().to_bytes())
                .map_err(|e| anyhow!("the reply of {key}: {e}"))?),
            Err(e) => Err(Stop::Error(anyhow!(
                "{who} refused the request on {key}: {}",
                String::from_utf8_lossy(&e.payload().to_bytes())
            ))),
        }
    }

    /// A subscriber of `topic` (with `params`) under the run's key prefix.
    pub(crate) async fn subscriber<T>(
        &self,
        topic: lfd_msg::topics::Topic<T>,
        params: &[&str],
    ) -> Result<Fifo> {
        subscribe(&self.session, topic.key(&self.prefix, params)?).await
    }

    /// Runs one episode from `seed` to its end (`reset`, then the simulator's `ended`).
    /// `after_reset` is sent as soon as the reset is acknowledged (e.g. `move_receptacle`),
    /// and its reply returned; `each_pump` runs at every look at the bus while waiting.
    pub(crate) async fn episode(
        &mut self,
        seed: u64,
        timeout: Option<Duration>,
        after_reset: Option<&EpisodeRequest>,
        mut each_pump: impl FnMut(),
    ) -> Result<EpisodeRun, Stop> {
        self.clock = None;
        // The tick count restarts with the episode; the rate so far stays shown.
        self.rate = self.rate.map(|(_, _, r)| (Instant::now(), 0, r));
        let reply = self.reset(seed).await?;
        let number = reply.status.episode;
        let after = match after_reset {
            Some(req) => Some(self.episode_request(req).await?),
            None => None,
        };
        self.sim_restarted = false;
        self.robot_tick = None;
        let started = Instant::now();
        for w in &mut self.streams {
            w.watch.start(started);
        }
        let waited = self
            .pump_until(timeout, &format!("the end of episode {number}"), |s| {
                each_pump();
                s.sim_restarted
                    || s.statuses
                        .iter()
                        .any(|st| st.episode == number && st.phase == EpisodePhase::Ended)
            })
            .await;
        for w in &mut self.streams {
            w.watch.stop();
        }
        waited?;
        if std::mem::take(&mut self.sim_restarted) {
            // The new simulator (or driver) numbers its episodes from 1 again: the old
            // statuses go.
            self.statuses.clear();
            let mut end = reply.status.clone();
            end.phase = EpisodePhase::Ended;
            end.outcome = Some(OutcomeClass::Aborted);
            end.reason = std::mem::take(&mut self.restart_reason);
            return Ok(EpisodeRun {
                reset: reply,
                end,
                after_reset: after,
            });
        }
        let end = self
            .statuses
            .iter()
            .find(|st| st.episode == number && st.phase == EpisodePhase::Ended)
            .cloned()
            .expect("found above");
        Ok(EpisodeRun {
            reset: reply,
            end,
            after_reset: after,
        })
    }
}

/// One episode run by [`Supervisor::episode`].
#[derive(Debug)]
pub(crate) struct EpisodeRun {
    /// The reset's reply (its status is stamped with the episode's start).
    pub reset: EpisodeReply,
    /// The `ended` status.
    pub end: EpisodeStatus,
    /// The reply to the request sent after the reset, if any.
    pub after_reset: Option<EpisodeReply>,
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

pub(crate) fn outcome_name(o: Option<OutcomeClass>) -> &'static str {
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

/// The network of a deployment's host, for [`Supervisor::open_with`].
#[derive(Debug, Clone)]
pub(crate) struct DeployedNetwork {
    /// The supervisor's session.
    pub bus: BusArgs,
    /// The zenoh flags of the children.
    pub child_bus: Vec<String>,
    /// How long a service may be out of sight before it counts as dead.
    pub grace: Duration,
    /// The deployment's services on other hosts.
    pub remote: Vec<String>,
}

/// A learner job being watched: its progress bar (a terminal) or its last plain line.
struct JobView {
    bar: Option<indicatif::ProgressBar>,
    last_line: Instant,
    last_stage: String,
}

impl Supervisor {
    /// Opens the zenoh peer session (listening on `--listen`, default a free loopback port),
    /// the subscriptions and the signal handlers; `who` names the command in messages.
    pub(crate) async fn open(args: &SuperviseArgs, who: &str, smoke: bool) -> Result<Supervisor> {
        Self::open_with(args, who, smoke, None).await
    }

    /// As [`Supervisor::open`], or on a deployment's network (`deployed`): the session and the
    /// children's flags come from the descriptor's host.
    pub(crate) async fn open_with(
        args: &SuperviseArgs,
        who: &str,
        smoke: bool,
        deployed: Option<DeployedNetwork>,
    ) -> Result<Supervisor> {
        let bin_dir = bin_dir(args.bin_dir.clone())?;
        let log_dir = match &args.log_dir {
            Some(d) => d.clone(),
            None => std::env::temp_dir().join(format!(
                "{}-{}",
                who.replace(' ', "-"),
                std::process::id()
            )),
        };
        std::fs::create_dir_all(&log_dir)
            .with_context(|| format!("creating the log directory {}", log_dir.display()))?;
        let (bus, child_bus, grace, remote) = match deployed {
            None => {
                let mut bus = args.bus.clone();
                if bus.listen.is_empty() {
                    bus.listen.push(lfd_bus::free_loopback_endpoint()?);
                }
                let child_bus = vec!["--connect".to_owned(), bus.listen[0].clone()];
                (bus, child_bus, Duration::ZERO, Vec::new())
            }
            Some(d) => (d.bus, d.child_bus, d.grace, d.remote),
        };
        // The children share memory as the supervisor was told (`auto` decides in each).
        let mut child_bus = child_bus;
        child_bus.extend([
            "--shared-memory".to_owned(),
            args.bus.shared_memory.as_str().to_owned(),
        ]);
        let prefix = bus.prefix.clone();
        topics::check_prefix(&prefix).map_err(|e| anyhow!("--key-prefix: {e}"))?;
        let session = lfd_bus::open_async(&bus).await?;
        let config = bus.config()?;
        let mode = bus.effective_mode(&config).as_str();
        let place = match (bus.listen.as_slice(), bus.connect.as_slice()) {
            ([], []) => String::new(),
            ([], connect) => format!(" connected to {}", connect.join(", ")),
            (listen, []) => format!(" listening on {}", listen.join(", ")),
            (listen, connect) => format!(
                " listening on {}, connected to {}",
                listen.join(", "),
                connect.join(", ")
            ),
        };
        println!(
            "{who}: zenoh {mode}{place}, key prefix `{prefix}`, logs in {}",
            log_dir.display()
        );

        // Signals: Ctrl-C and SIGTERM stop the run cleanly.
        let interrupted = Arc::new(std::sync::Mutex::new(None));
        {
            use tokio::signal::unix::{SignalKind, signal};
            let flag = interrupted.clone();
            let mut int =
                signal(SignalKind::interrupt()).context("installing the SIGINT handler")?;
            let mut term =
                signal(SignalKind::terminate()).context("installing the SIGTERM handler")?;
            tokio::spawn(async move {
                let which = tokio::select! {
                    _ = int.recv() => "SIGINT",
                    _ = term.recv() => "SIGTERM",
                };
                *flag.lock().expect("signal flag") = Some(which);
            });
        }

        let key = |t: &str| format!("{prefix}/{t}");
        Ok(Supervisor {
            who: who.to_owned(),
            episodes_sub: subscribe(&session, key(topics::SIM_EPISODE.pattern)).await?,
            clock_sub: subscribe(&session, key(topics::SIM_CLOCK.pattern)).await?,
            progress_sub: subscribe(&session, key(topics::LEARNER_PROGRESS.pattern)).await?,
            health_sub: subscribe(&session, topics::HEALTH.wildcard(&prefix)?).await?,
            alive_sub: session
                .liveliness()
                .declare_subscriber(topics::ALIVE.wildcard(&prefix)?)
                // The tokens that exist already too: a token this subscriber never saw
                // appear is not reliably reported when it goes away (a service on another
                // host started before this supervisor).
                .history(true)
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
            prefix,
            child_bus,
            remote,
            grace,
            lost_since: HashMap::new(),
            max_restarts: 0,
            restarts: BTreeMap::new(),
            to_restart: Vec::new(),
            edges: Vec::new(),
            sim_restarted: false,
            log_dir,
            bin_dir,
            log_tag: String::new(),
            start_timeout: Duration::from_secs(args.start_timeout_secs),
            stop_timeout: Duration::from_millis(args.stop_timeout_ms),
            progress: None,
            job: None,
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
            external_devices: Vec::new(),
            external_grace: Duration::ZERO,
            streams: Vec::new(),
            robot_tick: None,
            own_counters: None,
            own_health_task: None,
            restart_reason: String::new(),
        })
    }

    /// Errors naming the first binary of `specs` that is not built.
    pub(crate) fn check_bins(&self, specs: &[Spec]) -> Result<()> {
        for s in specs {
            let path = self.bin_dir.join(s.bin);
            if !path.exists() {
                bail!(
                    "{} does not exist: build the services with `cargo build --release \
                     --workspace --bins`, or pass --bin-dir",
                    path.display()
                );
            }
        }
        Ok(())
    }

    /// Starts `spec` (its own arguments first, so that a subcommand comes before the common
    /// flags: connection, prefix, health period);
    /// with `wait`, until it is alive and running. `may_finish`: exiting with success is its
    /// normal end.
    pub(crate) async fn start(
        &mut self,
        spec: &Spec,
        may_finish: bool,
        wait: bool,
    ) -> Result<(), Stop> {
        let path = self.bin_dir.join(spec.bin);
        let log = self
            .log_dir
            .join(format!("{}{}.log", self.log_tag, spec.bin));
        let out =
            std::fs::File::create(&log).with_context(|| format!("creating {}", log.display()))?;
        let err = out.try_clone().context("cloning a log file handle")?;
        let child = Command::new(&path)
            .args(&spec.args)
            .args(&self.child_bus)
            .args(["--key-prefix", &self.prefix])
            .args(["--health-period-ms", "500"])
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err)
            .process_group(0)
            .spawn()
            .with_context(|| format!("starting {}", path.display()))?;
        let text = format!(
            "{}: started {} as `{}` pid {} (log {})",
            self.who,
            spec.name,
            spec.bin,
            child.id(),
            log.display()
        );
        self.line(&text);
        self.children.0.push(Running {
            name: spec.name,
            spec: spec.clone(),
            child,
            log,
            may_finish,
            exited: None,
            seen_alive: false,
        });
        if wait {
            self.wait_ready(spec.name, self.start_timeout).await?;
            let text = format!("{}: {} is alive", self.who, spec.name);
            self.line(&text);
        }
        Ok(())
    }

    /// Waits until every (service, key) publisher reports a matched subscriber (messages
    /// published before a subscriber is known are lost).
    pub(crate) async fn wait_edges(
        &mut self,
        edges: &[(&'static str, &'static str)],
    ) -> Result<(), Stop> {
        let timeout = self.start_timeout;
        self.pump_until(
            Some(timeout),
            "the services to connect to each other",
            |sup| {
                edges.iter().all(|(service, key)| {
                    sup.health.get(*service).is_some_and(|h| {
                        h.counters.get(&lfd_msg::health::matched_counter(key)) == Some(&1.0)
                    })
                })
            },
        )
        .await
    }

    /// Runs `lfd-learner` with `spec`'s subcommand to its end, showing its progress; an exit
    /// with failure is reported with its error and the end of its log.
    pub(crate) async fn job(&mut self, spec: &Spec, title: &str) -> Result<(), Stop> {
        self.progress = None;
        let bar = self.tty.then(|| {
            let bar = indicatif::ProgressBar::new(1000);
            bar.set_style(
                indicatif::ProgressStyle::with_template(
                    "{prefix} [{elapsed_precise}] [{wide_bar}] {percent:>3}% {msg}",
                )
                .expect("a valid template")
                .progress_chars("=> "),
            );
            bar.set_prefix(title.to_owned());
            bar.enable_steady_tick(Duration::from_millis(200));
            bar
        });
        self.start(spec, true, false).await?;
        self.job = Some(JobView {
            bar,
            last_line: Instant::now(),
            last_stage: String::new(),
        });
        let result = self
            .pump_until(None, "the learner", |s| {
                s.children
                    .0
                    .iter()
                    .any(|r| r.name == "learner" && r.exited.is_some())
            })
            .await;
        // The last progress messages (the finished one) may still be on their way.
        let deadline = Instant::now() + Duration::from_millis(500);
        while result.is_ok()
            && !self.progress.as_ref().is_some_and(|p| p.finished)
            && Instant::now() < deadline
        {
            let _ = self.pump();
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        if let Some(job) = self.job.take()
            && let Some(bar) = job.bar
        {
            if result.is_ok() {
                bar.finish();
            } else {
                bar.abandon();
            }
        }
        if result.is_ok() {
            self.children.0.retain(|r| r.name != "learner");
            if let Some(p) = &self.progress {
                let text = format!(
                    "{}: {title} finished ({} {}/{} {}){}",
                    self.who,
                    p.stage,
                    number(p.done),
                    number(p.total),
                    p.unit,
                    if p.message.is_empty() {
                        String::new()
                    } else {
                        format!(": {}", p.message)
                    }
                );
                self.line(&text);
            }
        }
        result
    }

    fn show_progress(&mut self) {
        let Some(p) = self.progress.clone() else {
            return;
        };
        let fraction = if p.total > 0.0 {
            (p.done / p.total).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let text = format!(
            "{}: {}/{} {}{}",
            p.stage,
            number(p.done),
            number(p.total),
            p.unit,
            if p.message.is_empty() {
                String::new()
            } else {
                format!(" — {}", p.message)
            }
        );
        let who = self.who.clone();
        let Some(job) = self.job.as_mut() else {
            return;
        };
        match &job.bar {
            Some(bar) => {
                bar.set_position((fraction * 1000.0).round() as u64);
                bar.set_message(text);
            }
            None => {
                if job.last_stage != p.stage || job.last_line.elapsed() >= Duration::from_secs(2) {
                    job.last_stage = p.stage.clone();
                    job.last_line = Instant::now();
                    println!("{who}: [{:3.0}%] {text}", fraction * 100.0);
                }
            }
        }
    }

    /// Stops every service of the current stage and forgets their health, so that the next
    /// stage's readiness is judged on its own services.
    pub(crate) async fn end_stage(&mut self) {
        let who = self.who.clone();
        self.children.stop(self.stop_timeout, false, &who);
        // The stopped services' last health and liveliness messages.
        tokio::time::sleep(Duration::from_millis(300)).await;
        while let Ok(Some(_)) = self.health_sub.try_recv() {}
        while let Ok(Some(_)) = self.alive_sub.try_recv() {}
        while let Ok(Some(_)) = self.episodes_sub.try_recv() {}
        while let Ok(Some(_)) = self.clock_sub.try_recv() {}
        while let Ok(Some(_)) = self.progress_sub.try_recv() {}
        self.children.0.clear();
        self.lost_since.clear();
        self.health.clear();
        self.statuses.clear();
        self.clock = None;
        self.progress = None;
        self.log_tag.clear();
    }

    /// Reports how the supervision ended, stops everything, closes the session; the exit code.
    pub(crate) async fn finish(mut self, result: Result<(), Stop>) -> std::process::ExitCode {
        if self.tty && self.status_shown {
            println!();
        }
        if let Some(job) = self.job.take()
            && let Some(bar) = job.bar
        {
            bar.abandon();
        }
        let who = self.who.clone();
        let code = match result {
            Ok(()) => std::process::ExitCode::SUCCESS,
            Err(Stop::Interrupted(sig)) => {
                println!("{who}: {sig}: stopping the services");
                std::process::ExitCode::from(130)
            }
            Err(Stop::ChildDied(report)) => {
                eprintln!("{who}: a service died: {report}");
                eprintln!("{who}: stopping the other services");
                std::process::ExitCode::FAILURE
            }
            Err(Stop::DeviceLost(report)) => {
                eprintln!("{who}: error: {report}");
                std::process::ExitCode::FAILURE
            }
            Err(Stop::Error(e)) => {
                eprintln!("{who}: error: {e:#}");
                std::process::ExitCode::FAILURE
            }
        };
        if let Some(task) = self.own_health_task.take() {
            task.abort();
        }
        self.children.stop(self.stop_timeout, false, &who);
        let _ = self.session.close().await;
        code
    }
}

/// A progress number: an integer when it is one.
fn number(x: f64) -> String {
    if x.fract() == 0.0 && x.abs() < 1e15 {
        format!("{x:.0}")
    } else {
        format!("{x:.1}")
    }
}

/// Runs `lfd run`; the exit code.
pub fn run(args: RunArgs) -> Result<std::process::ExitCode> {
    if args.deploy.is_some() {
        return crate::deploy::run(args);
    }
    // Argument errors before anything starts.
    let controller = controller(args.task(), args.policy.as_deref())?;
    check_devices(&args, &controller)?;
    if let Some(hz) = args.camera_hz {
        if !matches!(args.task(), Task::PegInHole | Task::Smoke) {
            bail!(
                "--camera-hz is for peg-in-hole and smoke (the only scenes with cameras), not {}",
                args.task().name()
            );
        }
        if !(hz.is_finite() && hz > 0.0) {
            bail!("--camera-hz {hz}: give a positive rate that divides 50 Hz (e.g. 25 or 10)");
        }
    }
    let runtime = crate::runtime()?;
    runtime.block_on(run_async(args, controller))
}

async fn run_async(args: RunArgs, controller: Controller) -> Result<std::process::ExitCode> {
    let cache = match controller {
        Controller::Expert => None,
        Controller::Policy(_) => Some(crate::pipeline::cache_dir(args.cache.clone())?),
    };
    let mut sup = Supervisor::open(&args.sup, "lfd run", args.task() == Task::Smoke).await?;
    let result = async {
        let files = match (&controller, &cache, args.task().learned()) {
            (Controller::Policy(_), Some(dir), Some(task)) => {
                Some(crate::pipeline::ensure_stages(&mut sup, task, dir, &args).await?)
            }
            _ => None,
        };
        let specs = specs(&args, &controller, files.as_ref());
        sup.check_bins(&specs)?;
        if let (Controller::Policy(c), Some(_)) = (&controller, &files) {
            sup.line(&format!(
                "lfd run: the controller is lfd-policy with {c} (the learned policy)"
            ));
        }
        supervise(&mut sup, &args, &controller, &specs).await
    }
    .await;
    Ok(sup.finish(result).await)
}

pub(crate) async fn supervise(
    sup: &mut Supervisor,
    args: &RunArgs,
    controller: &Controller,
    specs: &[Spec],
) -> Result<(), Stop> {
    for spec in specs {
        let smoke_sim = args.task() == Task::Smoke && spec.name == "sim";
        sup.start(spec, smoke_sim, !smoke_sim).await?;
    }
    // A deployment's services on the other hosts: alive and running before anything else.
    for name in sup.remote.clone() {
        let who = sup.who.clone();
        sup.line(&format!("{who}: waiting for {name} (on another host)"));
        let timeout = sup.start_timeout;
        sup.wait_ready(&name, timeout).await?;
        sup.line(&format!("{who}: {name} is alive (on another host)"));
    }
    if args.task() == Task::Smoke {
        return run_smoke(sup, args).await;
    }
    // Messages published before a subscriber is known are lost: start the first episode only
    // once every edge of the pipeline reports a matching subscriber.
    let control = match controller {
        Controller::Expert => "expert",
        Controller::Policy(_) => "policy",
    };
    let external_robot = args.robot == RobotSource::External;
    let external_cameras = args.cameras == CameraSource::External;
    if external_robot || external_cameras {
        wait_external(sup, args).await?;
    }
    if external_robot {
        sup.external_devices.push(args.robot_name.clone());
    }
    // The external devices' edges were checked by `wait_external`. lfd-expert with external
    // cameras steers by the scene truth and does not wait for pixel states (no subscriber of
    // `vision/pixel_state` to wait for).
    let edges: Vec<_> = required_edges(args.task(), control)
        .into_iter()
        .filter(|(service, key)| {
            !(external_robot && *key == "robot/state"
                || external_cameras && *service == "sim" && key.starts_with("camera/")
                || external_cameras && control == "expert" && *key == "vision/pixel_state")
        })
        .collect();
    sup.wait_edges(&edges).await?;
    sup.edges = edges;
    sup.max_restarts = args.restarts;
    sup.external_grace = Duration::from_secs_f64(args.external_grace_secs);
    let robot_name = if external_robot {
        args.robot_name.as_str()
    } else {
        "sim"
    };
    sup.watch_streams(args.task(), robot_name, args.stall_periods)
        .await?;
    sup.publish_own_health().await?;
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
        let wall = Instant::now();
        let status = match sup.episode(seed, timeout, None, || {}).await {
            Ok(run) => run.end,
            Err(Stop::DeviceLost(report)) => {
                sup.line(&format!(
                    "episode {} (seed {seed}): Aborted — {report}",
                    i + 1
                ));
                return Err(Stop::DeviceLost(report));
            }
            Err(e) => return Err(e),
        };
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
    let restarts = sup.restart_summary();
    let restarts = if restarts.is_empty() {
        String::new()
    } else {
        format!("; services restarted: {restarts}")
    };
    sup.line(&format!(
        "lfd run {}: {} episode(s): {summary}{restarts}",
        args.task().name(),
        results.len()
    ));
    Ok(())
}

/// Waits, up to `--external-timeout-secs`, for the external devices of `args`: the robot
/// driver (liveliness token, `running` health reporting `matched/robot/state`, an answer of
/// the episode-control queryable to a `status` request) and the cameras (lfd-vision has tracked
/// a frame of each). Says what is still missing every 5 s; the timeout's error lists it.
async fn wait_external(sup: &mut Supervisor, args: &RunArgs) -> Result<(), Stop> {
    let timeout = Duration::from_secs(args.external_timeout_secs);
    let deadline = Instant::now() + timeout;
    let robot = (args.robot == RobotSource::External).then_some(args.robot_name.as_str());
    let cameras = args.cameras == CameraSource::External;
    let prefix = sup.prefix.clone();
    let mut what = Vec::new();
    if let Some(name) = robot {
        what.push(format!("the external robot driver `{name}`"));
    }
    if cameras {
        what.push(if args.camera_sources.is_empty() {
            format!("external frames on {prefix}/camera/cam1/frame and {prefix}/camera/cam2/frame")
        } else {
            "lfd-vision's frames from --camera-source".to_owned()
        });
    }
    let what = what.join(" and ");
    sup.line(&format!(
        "{}: waiting for {what} (deploy/CONTRACT.md, section 14; at most {} s)",
        sup.who,
        timeout.as_secs()
    ));
    let mut last_said = Instant::now();
    let mut queryable_ok = false;
    loop {
        sup.pump()?;
        let mut missing: Vec<String> = Vec::new();
        if let Some(name) = robot {
            if !sup.is_alive(name).await {
                missing.push(format!("its liveliness token {prefix}/alive/{name}"));
            }
            match sup.health.get(name) {
                None => missing.push(format!("a health message on {prefix}/health/{name}")),
                Some(h) if h.state != ServiceState::Running => missing.push(format!(
                    "health state `running` on {prefix}/health/{name} (it says `{}`)",
                    match h.state {
                        ServiceState::Starting => "starting",
                        ServiceState::Stopping => "stopping",
                        ServiceState::Running => "running",
                    }
                )),
                Some(h) => {
                    let counter = lfd_msg::health::matched_counter("robot/state");
                    if h.counters.get(&counter) != Some(&1.0) {
                        missing.push(format!(
                            "its {prefix}/robot/state publisher matched by the controller's \
                             subscriber (health counter `{counter}` = 1)"
                        ));
                    }
                }
            }
            if !queryable_ok {
                queryable_ok = status_answered(sup).await;
                if !queryable_ok {
                    missing.push(format!(
                        "an answer of its episode-control queryable {prefix}/sim/episode/control \
                         to a `status` request"
                    ));
                }
            }
        }
        if cameras {
            let vision = sup.health.get("vision");
            for cam in ["cam1", "cam2"] {
                let tracked = vision
                    .and_then(|h| h.counters.get(&format!("frames_tracked.{cam}")))
                    .copied()
                    .unwrap_or(0.0);
                if tracked < 1.0 {
                    missing.push(format!("a frame of {cam} tracked by lfd-vision"));
                }
            }
        }
        if missing.is_empty() {
            sup.line(&format!("{}: {what}: connected", sup.who));
            return Ok(());
        }
        if Instant::now() >= deadline {
            return Err(Stop::Error(anyhow!(
                "{what} did not connect within {timeout:?} (--external-timeout-secs): missing {} \
                 (deploy/CONTRACT.md, section 14, says what a driver must do)",
                missing.join("; ")
            )));
        }
        if last_said.elapsed() >= Duration::from_secs(5) {
            last_said = Instant::now();
            sup.line(&format!(
                "{}: waiting for {what} ({} s left): missing {}",
                sup.who,
                deadline.saturating_duration_since(Instant::now()).as_secs(),
                missing.join("; ")
            ));
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

/// Whether the episode-control queryable answers a `status` request (with a reply that
/// decodes as an `EpisodeReply`) within 2 s.
async fn status_answered(sup: &Supervisor) -> bool {
    let Ok(key) = topics::SIM_EPISODE_CONTROL.key(&sup.prefix, &[]) else {
        return false;
    };
    let req = EpisodeRequest::new(
        Header::new("lfd-run", 0, lfd_msg::wall_clock_ns(), ClockKind::Wall),
        EpisodeAction::Status,
    );
    let Ok(payload) = lfd_msg::encode(&req) else {
        return false;
    };
    let Ok(replies) = sup
        .session
        .get(key)
        .payload(payload)
        .timeout(Duration::from_secs(2))
        .await
    else {
        return false;
    };
    match tokio::time::timeout(Duration::from_secs(3), replies.recv_async()).await {
        Ok(Ok(reply)) => reply
            .result()
            .ok()
            .is_some_and(|s| lfd_msg::decode::<EpisodeReply>(&s.payload().to_bytes()).is_ok()),
        _ => false,
    }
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
