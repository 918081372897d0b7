//! `lfd eval peg-in-hole` (the paper's Table I, Pignat & Calinon, RA-L 2019, Sec. V-B),
//! `lfd eval obstacle` (Sec. V-A) and `lfd eval wiping` (Sec. V-C, Fig. 8: see [`wiping`])
//! through the services.
//!
//! **Obstacle**: lfd-policy and lfd-sim (lockstep); every combination (default im+cs, im,
//! gmr) from the same far starts (seed `S + i`); per combination the successes (grasp pose
//! reached without a collision), collisions, time-outs, the mean time to the goal, the peak
//! joint speed and the fraction of ticks whose command was clamped to a limit, in
//! `results.json`, `trials.json`, `report.md` and one PNG per combination (the tip from
//! above with the pillars, the joint angles, the speed profile: `joints_<combo>.png`).
//!
//! **Peg-in-hole**:
//! The learned pipeline's stages come from the cache as for `lfd run` (calibrate, record and
//! train when missing). Then lfd-vision, lfd-policy and lfd-sim (lockstep) run once, and every
//! combination of `--policies` runs the same trials: trial `i` (from 0) starts from the
//! evaluation start posture of seed `S + i`, and every `K`-th trial (`--moving-every K`: trials
//! K, 2K, ... counted from 1) moves the receptacle: as soon as the reset is acknowledged a
//! `move_receptacle` request sends the carrier 3-6 cm from its start in a direction drawn from
//! the trial's seed (it moves at up to 0.2 m/s, so during the approach). The combination is
//! switched between blocks with the policy server's `set_combination` query.
//!
//! Outcome classes (the simulator's, Table I): `success_clean` (inserted without touching the
//! receptacle), `success_touch` (inserted after a touch, before insertion, that displaced or
//! tilted nothing beyond the criteria), `failure` (receptacle displaced or tilted, stuck, or
//! the time limit).
//!
//! Writes `DIR/results.json` (`{"<combo>": {"trials", "success_clean", "success_touch",
//! "failure"}}`), `DIR/trials.json` (every trial: seed, moving, outcome, reason),
//! `DIR/report.md` (the table with Wilson 95 % intervals and the paper's row beside each) and
//! one PNG per combination of the pixel-space trajectories in both cameras
//! (`DIR/pixels_<combo>.png`).
//!
//! This module is the command's arguments, the experiments' shared types and the entry points;
//! the trials are run by [`driver`], written up by [`report`] and drawn by [`plots`];
//! [`hosts`] spreads them over machines and [`wiping`] is the wiping experiment's verdicts.

use crate::supervisor::SuperviseArgs;
use anyhow::{Context, Result, anyhow, bail};
use lfd_deploy::Task as RunTask;
use lfd_msg::sim::OutcomeClass;
use lfd_tasks::Combination;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::{Duration, Instant};

mod driver;
pub mod hosts;
mod plots;
mod report;
#[cfg(test)]
mod tests;
pub mod wiping;

use driver::*;
use plots::*;
use report::*;

/// What `lfd eval` is asked to run: one experiment or all three.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Target {
    /// Vision-based peg-in-hole, the paper's Table I.
    PegInHole,
    /// Obstacle navigation in joint space from far starts (paper Sec. V-A).
    Obstacle,
    /// Force-based board wiping, with pushes (paper Sec. V-C, Fig. 8).
    Wiping,
    /// The three, one after the other, each with its defaults, into `DIR/<experiment>/`, and
    /// one combined `DIR/report.md`.
    All,
}

/// One experiment of `lfd eval`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Experiment {
    /// Vision-based peg-in-hole, the paper's Table I.
    PegInHole,
    /// Obstacle navigation in joint space from far starts (paper Sec. V-A).
    Obstacle,
    /// Force-based board wiping, with pushes (paper Sec. V-C, Fig. 8).
    Wiping,
}

impl Experiment {
    fn task(self) -> lfd_tasks::Task {
        match self {
            Experiment::PegInHole => lfd_tasks::Task::PegInHole,
            Experiment::Obstacle => lfd_tasks::Task::Obstacle,
            Experiment::Wiping => lfd_tasks::Task::Wiping,
        }
    }

    fn run_task(self) -> RunTask {
        match self {
            Experiment::PegInHole => RunTask::PegInHole,
            Experiment::Obstacle => RunTask::Obstacle,
            Experiment::Wiping => RunTask::Wiping,
        }
    }

    /// The combinations evaluated by default.
    pub fn default_policies(self) -> &'static str {
        match self {
            Experiment::PegInHole => "im,im+oc,im+cs,im+cs+oc,oc",
            Experiment::Obstacle => "im+cs,im,gmr",
            Experiment::Wiping => "im,cs,im+cs",
        }
    }

    /// The name on the command line and of `eval all`'s sub-directory.
    pub fn name(self) -> &'static str {
        match self {
            Experiment::PegInHole => "peg-in-hole",
            Experiment::Obstacle => "obstacle",
            Experiment::Wiping => "wiping",
        }
    }

    /// Wall time of one trial before any was measured (seconds), for the first time-left
    /// estimate: measured on this 2-core machine, idle (peg-in-hole renders and tracks two
    /// cameras every tick).
    fn prior_trial_secs(self) -> f64 {
        match self {
            Experiment::PegInHole => 6.0,
            Experiment::Obstacle => 0.6,
            Experiment::Wiping => 0.9,
        }
    }
}

/// The trials left and done of a run of one or more experiments, for the progress line's
/// estimate of the time left: each experiment's remaining trials times its mean wall time per
/// trial so far (before its first trial, [`Experiment::prior_trial_secs`]).
#[derive(Debug, Clone)]
pub struct Progress {
    /// Per experiment: trials in all, trials done, wall time of the done ones.
    parts: Vec<(Experiment, u64, u64, Duration)>,
}

impl Progress {
    /// `parts`: each experiment with its number of trials (all combinations).
    pub fn new(parts: &[(Experiment, u64)]) -> Self {
        Progress {
            parts: parts
                .iter()
                .map(|(e, n)| (*e, *n, 0, Duration::ZERO))
                .collect(),
        }
    }

    /// One trial of `e` took `wall`.
    pub fn done(&mut self, e: Experiment, wall: Duration) {
        if let Some(p) = self.parts.iter_mut().find(|p| p.0 == e) {
            p.2 += 1;
            p.3 += wall;
        }
    }

    /// Trials done and in all.
    pub fn counts(&self) -> (u64, u64) {
        self.parts
            .iter()
            .fold((0, 0), |(d, n), p| (d + p.2, n + p.1))
    }

    /// The estimated wall time left (seconds).
    pub fn secs_left(&self) -> f64 {
        self.parts
            .iter()
            .map(|(e, n, done, wall)| {
                let per = if *done > 0 {
                    wall.as_secs_f64() / *done as f64
                } else {
                    e.prior_trial_secs()
                };
                n.saturating_sub(*done) as f64 * per
            })
            .sum()
    }

    /// `[#####---------------] 37/150 trials, about 9 min left`.
    pub fn label(&self) -> String {
        let (done, total) = self.counts();
        let filled = (20 * done).checked_div(total).unwrap_or(0) as usize;
        let bar = format!("[{}{}]", "#".repeat(filled), "-".repeat(20 - filled));
        let left = self.secs_left();
        let left = if left >= 90.0 {
            format!("{:.0} min", left / 60.0)
        } else {
            format!("{left:.0} s")
        };
        format!("{bar} {done}/{total} trials, about {left} left")
    }
}

/// Arguments of `lfd eval`.
#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    /// The experiment, or all three.
    #[arg(value_enum, value_name = "EXPERIMENT")]
    pub target: Target,
    /// The experiment being run (set from `target`).
    #[arg(skip = Experiment::PegInHole)]
    pub experiment: Experiment,
    /// Trials per combination.
    #[arg(long, default_value_t = 30)]
    pub trials: u64,
    /// Seed of the first trial's start posture (trial i uses seed S + i, for every
    /// combination).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// The combinations, comma-separated (default: peg-in-hole im,im+oc,im+cs,im+cs+oc,oc;
    /// obstacle im+cs,im,gmr; wiping im,cs,im+cs).
    #[arg(long, value_name = "COMBOS", value_delimiter = ',')]
    pub policies: Option<Vec<String>>,
    /// Peg-in-hole: every K-th trial moves the receptacle during the episode (0: never;
    /// default 2).
    #[arg(long, value_name = "K")]
    pub moving_every: Option<u64>,
    /// Wiping: every K-th trial is pushed mid-episode (0: never; default 2).
    #[arg(long, value_name = "K")]
    pub push_every: Option<u64>,
    /// The output directory (created).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Calibrate, record and train again even when the cache has the files.
    #[arg(long)]
    pub retrain: bool,
    /// The seed of the learning stages (calibration motion, demonstrations, fit); see
    /// `lfd run --learn-seed`.
    #[arg(long, default_value_t = 1, value_name = "S")]
    pub learn_seed: u64,
    /// The stage files' directory (as `lfd run`).
    #[arg(long, value_name = "DIR")]
    pub cache: Option<PathBuf>,
    /// A recipe file (TOML, the fields of `lfd_tasks::Recipe`) to train the model with
    /// instead of the task's default (as `lfd run --recipe`; a cached model trained otherwise
    /// is trained again). Not with `all`.
    #[arg(long, value_name = "FILE")]
    pub recipe: Option<PathBuf>,
    /// Independent pipelines (simulator, policy server and, for peg-in-hole, tracker) to
    /// spread the trials over, each under its own key prefix (`{prefix}/w{k}`); the results
    /// are the same as with one.
    #[arg(long, value_name = "N", default_value_t = 1)]
    pub workers: usize,
    /// Spread the trials over the worker hosts of an evaluation descriptor (hosts with
    /// `workers = N`, e.g. `deploy/deployments/eval-two-workers.toml`), this machine being
    /// its evaluator (`supervisor = true`); each worker host runs `lfd run --deploy FILE
    /// --host NAME`. The results are those of one local worker.
    #[arg(long, value_name = "FILE", conflicts_with_all = [
        "workers", "listen", "connect", "mode", "zenoh_config", "prefix",
    ])]
    pub deploy: Option<PathBuf>,
    /// With `--deploy`: the evaluator host (default: the descriptor's supervising host).
    #[arg(long, value_name = "NAME", requires = "deploy")]
    pub host: Option<String>,
    /// How long each episode may take (seconds of wall time; 0: no limit).
    #[arg(long, default_value_t = 600)]
    pub episode_timeout_secs: u64,
    #[command(flatten)]
    pub sup: SuperviseArgs,
}

/// The paper's Table I (real Panda, 10 trials each): no touch, touch, failure.
pub const PAPER_TABLE_I: [(&str, [f64; 3]); 5] = [
    ("im", [0.3, 0.1, 0.6]),
    ("im+oc", [0.4, 0.4, 0.2]),
    ("im+cs", [0.7, 0.1, 0.2]),
    ("im+cs+oc", [0.8, 0.1, 0.1]),
    ("oc", [0.0, 0.1, 0.9]),
];

/// One combination's counts (the `results.json` entry).
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct Counts {
    /// Trials run.
    pub trials: u64,
    /// Inserted without touching the receptacle.
    pub success_clean: u64,
    /// Inserted after a touch that displaced nothing.
    pub success_touch: u64,
    /// Everything else.
    pub failure: u64,
}

impl Counts {
    fn add(&mut self, outcome: Option<OutcomeClass>) {
        self.trials += 1;
        match outcome {
            Some(OutcomeClass::Success) => self.success_clean += 1,
            Some(OutcomeClass::SuccessTouch) => self.success_touch += 1,
            _ => self.failure += 1,
        }
    }
}

/// One trial (a `trials.json` entry).
#[derive(Debug, Clone, Serialize)]
pub struct Trial {
    /// The combination.
    pub combination: String,
    /// Trial index from 0.
    pub trial: u64,
    /// Start posture seed.
    pub seed: u64,
    /// The carrier target when the receptacle moved (world x, y, metres).
    pub moved_to_metres: Option<[f64; 2]>,
    /// The tick at which the move was applied.
    pub moved_at_tick: Option<u64>,
    /// Wiping: the push's force (world, newtons) when the trial was pushed.
    pub pushed_newtons: Option<[f64; 3]>,
    /// The simulator's outcome (`Success`, `SuccessTouch`, `Failure`, `Timeout`, ...).
    pub outcome: String,
    /// The simulator's reason.
    pub reason: String,
    /// Ticks of the episode.
    pub ticks: u64,
    /// Simulated duration (seconds).
    pub time_secs: f64,
    /// The simulator's task metrics at the end (contract: `EpisodeStatus.metrics`).
    pub metrics: BTreeMap<String, f64>,
    /// Peg-in-hole: pixel states of the episode in which a camera's value was held (the
    /// tracker's last good value, not a measurement of that frame).
    pub held_pixel_states: u64,
    /// The policy server's `hold` answers (the safe command instead of the policy's) in the
    /// episode.
    pub policy_holds: u64,
    /// Peg-in-hole: the pixel states `[du1, dv1, du2, dv2]` of the episode (tracker values),
    /// in order.
    #[serde(skip)]
    pub pixels: Vec<[f64; 4]>,
    /// Obstacle: the robot states of the episode, in order.
    #[serde(skip)]
    pub robot: Vec<RobotSample>,
}

/// What the obstacle evaluation keeps of one robot state.
#[derive(Debug, Clone, Copy)]
pub struct RobotSample {
    /// Seconds since the episode's first state.
    pub t_secs: f64,
    /// Joint positions (rad).
    pub q_rad: [f64; 7],
    /// The largest joint speed (rad/s).
    pub peak_joint_speed: f64,
    /// The tip's position (world, metres).
    pub tip_metres: [f64; 3],
    /// The command of this state was clamped to its limit (by lfd-policy, the fused mean
    /// beyond the mode's limit; or by the simulator).
    pub command_clamped: bool,
    /// Wiping: the board's normal force (newtons; the simulator's `sim/truth`
    /// `board_normal_force_newtons` of the same tick; 0 elsewhere).
    pub normal_force_newtons: f64,
}

/// The 95 % Wilson score interval of `k` successes in `n` trials.
pub fn wilson(k: u64, n: u64) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let z = 1.959_963_984_540_054_f64;
    let (k, n) = (k as f64, n as f64);
    let p = k / n;
    let denom = 1.0 + z * z / n;
    let centre = (p + z * z / (2.0 * n)) / denom;
    let half = z * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt() / denom;
    ((centre - half).max(0.0), (centre + half).min(1.0))
}

/// A deterministic 64-bit mix of `x` (splitmix64), for the trial's receptacle motion.
pub(crate) fn mix(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// The carrier's start (world x, y; metres): robot_sim's `CARRIER_START_METRES`, as in the
/// contract's `move_receptacle`.
const CARRIER_START_METRES: [f64; 2] = [0.5, 0.0];

/// Where the receptacle of the trial with `seed` moves: 3-6 cm from the carrier's start in a
/// direction drawn from the seed.
pub fn receptacle_target(seed: u64) -> [f64; 2] {
    let a = mix(seed ^ 0x7ec3_a11e) as f64 / u64::MAX as f64;
    let b = mix(seed ^ 0x005e_ed0f_d157) as f64 / u64::MAX as f64;
    let angle = a * std::f64::consts::TAU;
    let dist = 0.03 + 0.03 * b;
    [
        CARRIER_START_METRES[0] + dist * angle.cos(),
        CARRIER_START_METRES[1] + dist * angle.sin(),
    ]
}

/// Checks and parses the combinations (`task`'s experts only, no repeats).
pub fn parse_policies(policies: &[String], task: lfd_tasks::Task) -> Result<Vec<Combination>> {
    if policies.is_empty() {
        bail!("--policies is empty: give e.g. im,im+cs+oc");
    }
    let mut out: Vec<Combination> = Vec::new();
    for p in policies {
        let c: Combination = p
            .trim()
            .parse()
            .map_err(|e| anyhow!("--policies: `{p}`: {e}"))?;
        c.check_for(task)
            .map_err(|e| anyhow!("--policies: `{p}`: {e}"))?;
        if out.iter().any(|o| o.to_string() == c.to_string()) {
            bail!("--policies: `{p}` is given twice");
        }
        out.push(c);
    }
    Ok(out)
}

/// `lfd eval`.
pub fn run(mut args: EvalArgs) -> Result<std::process::ExitCode> {
    args.experiment = match args.target {
        Target::PegInHole => Experiment::PegInHole,
        Target::Obstacle => Experiment::Obstacle,
        Target::Wiping => Experiment::Wiping,
        Target::All if args.deploy.is_some() => bail!(
            "`eval all --deploy`: an evaluation descriptor is for one task (its `task`); run \
             `lfd eval TASK --deploy FILE` for it"
        ),
        Target::All => return run_all(args),
    };
    let policies = args
        .policies
        .clone()
        .unwrap_or_else(|| default_policy_list(args.experiment));
    let combos = parse_policies(&policies, args.experiment.task())?;
    match (args.experiment, args.moving_every) {
        (Experiment::PegInHole, None) => args.moving_every = Some(DEFAULT_EVERY),
        (Experiment::Obstacle | Experiment::Wiping, Some(_)) => {
            bail!("--moving-every is for peg-in-hole (only its scene has a receptacle)")
        }
        _ => {}
    }
    match (args.experiment, args.push_every) {
        (Experiment::Wiping, None) => args.push_every = Some(DEFAULT_EVERY),
        (Experiment::PegInHole | Experiment::Obstacle, Some(_)) => {
            bail!("--push-every is for wiping")
        }
        _ => {}
    }
    let runtime = prepare(&args)?;
    let mut progress = Progress::new(&[(args.experiment, args.trials * combos.len() as u64)]);
    if args.deploy.is_some() {
        return runtime.block_on(hosts::evaluate(args, combos, &mut progress));
    }
    runtime.block_on(run_async(args, combos, &mut progress))
}

/// Peg-in-hole's `--moving-every` and wiping's `--push-every` by default: every second trial.
const DEFAULT_EVERY: u64 = 2;

/// The default combinations of `e`, one string each.
fn default_policy_list(e: Experiment) -> Vec<String> {
    e.default_policies().split(',').map(str::to_owned).collect()
}

/// Checks the counts of `args`, creates the output directory, and starts the async runtime.
fn prepare(args: &EvalArgs) -> Result<tokio::runtime::Runtime> {
    if args.trials == 0 {
        bail!("--trials 0: give at least one trial");
    }
    if args.workers == 0 {
        bail!("--workers 0: give at least one worker");
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating the output directory {}", args.out.display()))?;
    crate::runtime()
}

/// The experiments of `lfd eval all`, in order.
pub const ALL: [Experiment; 3] = [
    Experiment::PegInHole,
    Experiment::Obstacle,
    Experiment::Wiping,
];

/// `lfd eval all`: the three experiments with their default combinations (and `--trials`,
/// `--seed`), each into `DIR/<name>/`, then `DIR/report.md` combining their reports.
fn run_all(args: EvalArgs) -> Result<std::process::ExitCode> {
    if args.policies.is_some()
        || args.moving_every.is_some()
        || args.push_every.is_some()
        || args.recipe.is_some()
    {
        bail!(
            "`eval all` runs every experiment with its default combinations and settings: \
             --policies, --moving-every, --push-every and --recipe are for one experiment"
        );
    }
    let runtime = prepare(&args)?;
    let mut plan = Vec::new();
    for e in ALL {
        plan.push((e, parse_policies(&default_policy_list(e), e.task())?));
    }
    let mut progress = Progress::new(
        &plan
            .iter()
            .map(|(e, c)| (*e, args.trials * c.len() as u64))
            .collect::<Vec<_>>(),
    );
    let started = Instant::now();
    let mut walls = Vec::new();
    for (e, combos) in plan {
        let one = EvalArgs {
            target: args.target,
            experiment: e,
            trials: args.trials,
            seed: args.seed,
            policies: None,
            moving_every: (e == Experiment::PegInHole).then_some(DEFAULT_EVERY),
            push_every: (e == Experiment::Wiping).then_some(DEFAULT_EVERY),
            out: args.out.join(e.name()),
            retrain: args.retrain,
            learn_seed: args.learn_seed,
            cache: args.cache.clone(),
            recipe: None,
            workers: args.workers,
            deploy: None,
            host: None,
            episode_timeout_secs: args.episode_timeout_secs,
            sup: args.sup.clone(),
        };
        std::fs::create_dir_all(&one.out)
            .with_context(|| format!("creating {}", one.out.display()))?;
        let t0 = Instant::now();
        let code = runtime.block_on(run_async(one, combos, &mut progress))?;
        walls.push((e, t0.elapsed()));
        if code != std::process::ExitCode::SUCCESS {
            eprintln!(
                "lfd eval all: {} failed; the next experiments are not run",
                e.name()
            );
            return Ok(code);
        }
    }
    let path = args.out.join("report.md");
    write_atomic(
        &path,
        combined_report(&args.out, &walls, started.elapsed())?.as_bytes(),
    )?;
    println!("lfd eval all: wrote {}", path.display());
    Ok(std::process::ExitCode::SUCCESS)
}
