//! `lfd-sim`: the simulator service.
//!
//! It steps a MuJoCo scene (robot_sim's `PandaSim`) at the control rate and publishes what a
//! real Panda driver and real cameras would (robot state, camera frames), plus, on keys of
//! their own marked simulation-only, the clock, the scene truth, the ground-truth pixels and
//! the episode status. It takes commands on `PREFIX/robot/command` in the three control modes
//! and serves episode control (reset, move the receptacle, push the arm, end) on the
//! queryable `PREFIX/sim/episode/control`. `deploy/CONTRACT.md` is the contract.
//!
//! Two clocks:
//! - **real time** (`--realtime`, the default): one control tick per control period of wall
//!   time; the latest valid command is applied; with no valid command for `--watchdog-ms` the
//!   arm holds still;
//! - **lockstep** (`--lockstep`): tick `k` is simulated when the command answering state `k`
//!   arrives, or after `--lockstep-timeout-ms` with the safe command (hold). Runs with the same
//!   seed and the same controller give bit-identical state streams.

mod smoke;
mod world;

use anyhow::{Result, bail};
use clap::Parser;
use lfd_service::{ServiceArgs, run_main};
use robot_sim::scenes::Scene;

/// The scenes, as named on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SceneArg {
    /// A red ball and a blue disc moving on a table, two cameras; no arm (frames only).
    Smoke,
    /// Obstacle navigation in joint space (joint velocity control).
    Obstacle,
    /// Vision-based peg-in-hole with two cameras (Cartesian velocity control).
    PegInHole,
    /// Force-based board wiping (Cartesian force control).
    Wiping,
}

impl SceneArg {
    /// The robot_sim scene.
    pub fn scene(self) -> Scene {
        match self {
            SceneArg::Smoke => Scene::Smoke,
            SceneArg::Obstacle => Scene::ObstacleNavigation,
            SceneArg::PegInHole => Scene::PegInHole,
            SceneArg::Wiping => Scene::Wiping,
        }
    }
}

/// `lfd-sim` arguments.
#[derive(Debug, Parser)]
#[command(name = "lfd-sim", version, about = "The MuJoCo simulator service")]
pub struct Cli {
    #[command(flatten)]
    pub service: ServiceArgs,
    /// Scene to simulate.
    #[arg(long, value_enum)]
    pub scene: SceneArg,
    /// Lockstep clock: a tick advances when its command arrives (or after the timeout).
    #[arg(long, conflicts_with = "realtime")]
    pub lockstep: bool,
    /// Real-time clock (the default).
    #[arg(long)]
    pub realtime: bool,
    /// Control rate (ticks per second of simulated time).
    #[arg(long, default_value_t = 50.0)]
    pub control_hz: f64,
    /// Camera rate (frames per second of simulated time; a divisor of the control rate).
    /// Default: the control rate in peg-in-hole and smoke, no cameras elsewhere.
    #[arg(long)]
    pub camera_hz: Option<f64>,
    /// Image width (pixels).
    #[arg(long, default_value_t = 320)]
    pub width: u32,
    /// Image height (pixels).
    #[arg(long, default_value_t = 240)]
    pub height: u32,
    /// Real time: hold the arm when no valid command arrived for this long (milliseconds).
    #[arg(long, default_value_t = 200)]
    pub watchdog_ms: u64,
    /// Lockstep: apply the safe command when a tick's command has not arrived after this long
    /// (milliseconds of wall time).
    #[arg(long, default_value_t = 2000)]
    pub lockstep_timeout_ms: u64,
    /// Start a first episode with this seed at start-up (otherwise wait for a reset request).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Smoke scene only: stop after this many frames per camera (0: run until stopped).
    #[arg(long, default_value_t = 0)]
    pub frames: u64,
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    run_main("lfd-sim", || async move {
        check(&cli)?;
        if cli.scene == SceneArg::Smoke {
            smoke::run(&cli).await
        } else {
            world::run(&cli).await
        }
    })
}

fn check(cli: &Cli) -> Result<()> {
    if !(cli.control_hz.is_finite() && cli.control_hz > 0.0 && cli.control_hz <= 1000.0) {
        bail!(
            "--control-hz must be in (0, 1000] (the physics runs at 1 kHz), got {}",
            cli.control_hz
        );
    }
    if let Some(hz) = cli.camera_hz
        && !(hz.is_finite() && hz >= 0.0 && hz <= cli.control_hz)
    {
        bail!(
            "--camera-hz must be between 0 and the control rate {}, got {hz}",
            cli.control_hz
        );
    }
    Ok(())
}
