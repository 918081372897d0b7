//! `lfd run`'s command line: [`RunArgs`] and the checks of its device flags against the task
//! and the controller ([`check_devices`]), made before anything starts.
//!
//! Only the arguments: running them is [`crate::run`] (and [`crate::deploy`] with
//! `--deploy`); the learning stages and the evaluation read the learning flags of it too.

use crate::supervisor::{Launch, SuperviseArgs};
use anyhow::{Result, anyhow, bail};
use lfd_deploy::{CameraSource, Controller, RobotSource, Task};
use std::path::PathBuf;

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
    /// Show the run in Foxglove: start `lfd-view` too, a Foxglove WebSocket server on
    /// loopback (`--view-port`) with the cameras, the tracked blobs, the arm, the scene and
    /// the policy's uncertainty (layout: deploy/foxglove/lfd.json).
    #[arg(long)]
    pub view: bool,
    /// Port of `--view`'s Foxglove WebSocket server.
    #[arg(long, default_value_t = lfd_view::live::DEFAULT_PORT, requires = "view")]
    pub view_port: u16,
    #[command(flatten)]
    pub sup: SuperviseArgs,
}

impl RunArgs {
    /// The task (given, or set from the descriptor before anything runs).
    pub fn task(&self) -> Task {
        self.task
            .expect("the task is given, or read from the descriptor, before anything runs")
    }

    /// The settings that decide the services' arguments.
    pub(crate) fn launch(&self) -> Launch {
        Launch {
            task: self.task(),
            realtime: self.realtime,
            camera_hz: self.camera_hz,
            frames: self.frames,
            robot: self.robot,
            cameras: self.cameras,
            camera_sources: self.camera_sources.clone(),
            view_port: self.view.then_some(self.view_port),
        }
    }
}

/// The service names of `lfd run`'s own services (a driver may not take one).
const OWN_NAMES: [&str; 6] = ["vision", "expert", "policy", "learner", "lfd-run", "view"];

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
