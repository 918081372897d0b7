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

use crate::pipeline;
use crate::run_args::RunArgs;
use crate::supervisor::launch;
use crate::supervisor::{Fifo, Stop, SuperviseArgs, Supervisor, outcome_name, required_edges};
use anyhow::{Context, Result, anyhow, bail};
use lfd_deploy::Task as RunTask;
use lfd_msg::policy::{PolicyAction, PolicyOutput, PolicyRequest};
use lfd_msg::robot::RobotState;
use lfd_msg::sim::{EpisodeAction, EpisodeRequest, OutcomeClass};
use lfd_msg::vision::PixelState;
use lfd_msg::{ClockKind, Header, topics};
use lfd_tasks::Combination;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

pub mod hosts;
pub mod wiping;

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

/// `lfd eval all`'s report: the wall times, then each experiment's report with its headings
/// one level down and its figures' paths into its sub-directory.
fn combined_report(
    out: &Path,
    walls: &[(Experiment, Duration)],
    total: Duration,
) -> Result<String> {
    let mut s = String::from(
        "# The paper's three experiments through the services

",
    );
    s += &format!(
        "`lfd eval all`: {:.0} s of wall time in all (with the stages and the services' \
         start-up).

| experiment | wall time (s) | report |\n|---|---|---|\n",
        total.as_secs_f64()
    );
    for (e, wall) in walls {
        s += &format!(
            "| {} | {:.0} | [{}/report.md]({}/report.md) |\n",
            e.name(),
            wall.as_secs_f64(),
            e.name(),
            e.name()
        );
    }
    s.push('\n');
    for (e, _) in walls {
        let path = out.join(e.name()).join("report.md");
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("reading {}", path.display()))?;
        for line in text.lines() {
            let line = if line.starts_with('#') {
                format!("#{line}")
            } else {
                line.replace("](", &format!("]({}/", e.name()))
            };
            s += &line;
            s.push('\n');
        }
        s.push('\n');
    }
    Ok(s)
}

/// The supervision flags of worker `k` of `n`: one worker keeps the run's key prefix; with
/// several, worker `k` runs under `{prefix}/w{k}` and listens on a port of its own.
fn worker_sup_args(sup: &SuperviseArgs, k: usize, n: usize) -> SuperviseArgs {
    let mut a = sup.clone();
    if n > 1 {
        a.bus.prefix = format!("{}/w{k}", sup.bus.prefix);
    }
    a
}

async fn run_async(
    args: EvalArgs,
    combos: Vec<Combination>,
    progress: &mut Progress,
) -> Result<std::process::ExitCode> {
    let cache = pipeline::cache_dir(args.cache.clone())?;
    let n = args.workers;
    if n > 1 && !args.sup.bus.listen.is_empty() {
        bail!(
            "--workers {n} with --listen: each worker's supervisor listens on a loopback port \
             of its own; leave --listen out"
        );
    }
    let mut sups = Vec::with_capacity(n);
    for k in 0..n {
        let mut sup =
            Supervisor::open(&worker_sup_args(&args.sup, k, n), "lfd eval", false).await?;
        if n > 1 {
            sup.log_tag = format!("w{k}-");
        }
        sups.push(sup);
    }
    let started = Instant::now();
    let result = async {
        let (task, run_task) = (args.experiment.task(), args.experiment.run_task());
        let run_args = stage_args(&args, &combos, &cache);
        let files = pipeline::ensure_stages(&mut sups[0], task, &cache, &run_args).await?;
        let specs = pipeline_specs(
            args.experiment,
            launch::policy_spec(run_task, &combos[0], &files),
        );
        let mut feeds = Vec::with_capacity(n);
        for sup in &mut sups {
            sup.check_bins(&specs)?;
            for spec in &specs {
                sup.start(spec, false, true).await?;
            }
            feeds.push(Feeds::open(sup, args.experiment).await?);
        }
        for sup in &mut sups {
            sup.wait_edges(&required_edges(run_task, "policy")).await?;
        }
        let trials_started = Instant::now();
        let trials = trials(&mut sups, &args, &combos, &feeds, progress).await?;
        let workers = format!("{n} worker{}", if n == 1 { "" } else { "s" });
        conclude(
            &mut sups[0],
            &args,
            &combos,
            &trials,
            (trials_started.elapsed(), started.elapsed()),
            &workers,
            &files,
        )
    }
    .await;
    let mut sups = sups.into_iter();
    let first = sups.next().expect("one worker at least");
    for sup in sups {
        sup.finish(Ok(())).await;
    }
    Ok(first.finish(result).await)
}

/// The `lfd run` flags of the learning stages of `args` (calibrate, record, train into
/// `cache` when the files are missing).
pub(crate) fn stage_args(args: &EvalArgs, combos: &[Combination], cache: &Path) -> RunArgs {
    RunArgs {
        task: Some(args.experiment.run_task()),
        deploy: None,
        host: None,
        policy: Some(combos[0].to_string()),
        retrain: args.retrain,
        learn_seed: args.learn_seed,
        cache: Some(cache.to_path_buf()),
        demos: None,
        recipe: args.recipe.clone(),
        seed: args.seed,
        episodes: args.trials,
        lockstep: true,
        realtime: false,
        frames: 0,
        camera_hz: None,
        episode_timeout_secs: args.episode_timeout_secs,
        robot: lfd_deploy::RobotSource::Sim,
        robot_name: "sim".into(),
        cameras: lfd_deploy::CameraSource::Sim,
        camera_sources: Vec::new(),
        external_timeout_secs: 0,
        external_grace_secs: 0.0,
        stall_periods: 25.0,
        restarts: 0,
        sup: args.sup.clone(),
    }
}

/// The services of one evaluation pipeline of `e` in start order, `policy` its policy server.
pub(crate) fn pipeline_specs(e: Experiment, policy: launch::Spec) -> Vec<launch::Spec> {
    match e {
        Experiment::PegInHole => vec![
            launch::peg_vision_spec(),
            policy,
            launch::sim_spec("peg-in-hole", false),
        ],
        Experiment::Obstacle => vec![policy, launch::sim_spec("obstacle", false)],
        Experiment::Wiping => vec![policy, launch::sim_spec("wiping", false)],
    }
}

/// After the trials: the counts per combination, the summary line (`wall`: the trials' wall
/// time and the whole run's; `workers` says where they ran), then the results, report and
/// figures.
pub(crate) fn conclude(
    sup: &mut Supervisor,
    args: &EvalArgs,
    combos: &[Combination],
    trials: &[Trial],
    wall: (Duration, Duration),
    workers: &str,
    files: &pipeline::StageFiles,
) -> Result<(), Stop> {
    print_counts(sup, args, combos, trials);
    let (wall, total) = wall;
    let ticks: u64 = trials.iter().map(|t| t.ticks).sum();
    sup.line(&format!(
        "lfd eval: {} trials in {:.1} s, {:.0} ticks/s, {workers} ({:.0} s in all with the \
         stages)",
        trials.len(),
        wall.as_secs_f64(),
        ticks as f64 / wall.as_secs_f64().max(1e-9),
        total.as_secs_f64()
    ));
    let goal = lfd_tasks::TaskModel::load(&files.model)
        .ok()
        .filter(|_| args.experiment == Experiment::PegInHole)
        .and_then(|m| m.final_state)
        .map(|g| {
            let m = g.mean();
            [m[0], m[1], m[2], m[3]]
        });
    let demo_force = (args.experiment == Experiment::Wiping)
        .then(|| lfd_data::Dataset::load(&files.dataset).ok())
        .flatten()
        .and_then(|d| lfd_tasks::demonstrated_normal_force(&d));
    let written =
        write_outputs(args, combos, trials, wall, goal, demo_force).map_err(Stop::Error)?;
    for w in written {
        sup.line(&format!("lfd eval: wrote {}", w.display()));
    }
    Ok(())
}

/// One trial to run: the combination's index and the trial's index.
type Item = (usize, u64);

/// What the workers share: the next item to run, the finished trials in the items' order,
/// the progress.
struct Shared<'a> {
    next: usize,
    done: Vec<Option<Trial>>,
    progress: &'a mut Progress,
}

/// Runs every trial of every combination, spread over the workers (`sups`, one pipeline
/// each, fed by `feeds`): each takes the next trial in order (combination by combination,
/// trial by trial) when it is free, switching its policy server's combination when the trial
/// needs another. The trials come back in that order whatever ran where: in lockstep each
/// episode depends only on its seed, its combination and its scripted events.
async fn trials(
    sups: &mut [Supervisor],
    args: &EvalArgs,
    combos: &[Combination],
    feeds: &[Feeds],
    progress: &mut Progress,
) -> Result<Vec<Trial>, Stop> {
    let items: Vec<Item> = (0..combos.len())
        .flat_map(|c| (0..args.trials).map(move |i| (c, i)))
        .collect();
    let shared = std::cell::RefCell::new(Shared {
        next: 0,
        done: (0..items.len()).map(|_| None).collect(),
        progress,
    });
    let workers = sups
        .iter_mut()
        .zip(feeds)
        .enumerate()
        .map(|(k, (sup, feed))| worker(k, sup, feed, args, combos, &items, &shared));
    futures::future::try_join_all(workers).await?;
    let shared = shared.into_inner();
    Ok(shared.done.into_iter().flatten().collect())
}

/// One line per combination: its outcomes.
fn print_counts(sup: &mut Supervisor, args: &EvalArgs, combos: &[Combination], trials: &[Trial]) {
    for (combo, counts) in counts(combos, trials) {
        sup.line(&match args.experiment {
            Experiment::PegInHole => format!(
                "lfd eval: {combo}: {} clean, {} touch, {} failure of {}",
                counts.success_clean, counts.success_touch, counts.failure, counts.trials
            ),
            Experiment::Obstacle => format!(
                "lfd eval: {combo}: {} reached, {} failed of {}",
                counts.success_clean, counts.failure, counts.trials
            ),
            Experiment::Wiping => format!(
                "lfd eval: {combo}: {} pressing at the end, {} not, of {}",
                counts.success_clean, counts.failure, counts.trials
            ),
        });
    }
}

/// Sets the policy server of `sup` to `combo` and checks that it took.
pub(crate) async fn set_combination(sup: &mut Supervisor, combo: &Combination) -> Result<(), Stop> {
    let mut req = PolicyRequest {
        header: Header::new("lfd-eval", 0, lfd_msg::wall_clock_ns(), ClockKind::Wall),
        action: PolicyAction::SetCombination,
        combination: Some(combo.to_string()),
    };
    sup.policy_request(&req).await?;
    req.action = PolicyAction::Status;
    req.combination = None;
    let status = sup.policy_request(&req).await?;
    if status.combination != combo.to_string() {
        return Err(Stop::Error(anyhow!(
            "the policy server runs {} after set_combination {combo}",
            status.combination
        )));
    }
    Ok(())
}

/// Worker `k`: runs the next item until none is left.
async fn worker(
    k: usize,
    sup: &mut Supervisor,
    feed: &Feeds,
    args: &EvalArgs,
    combos: &[Combination],
    items: &[Item],
    shared: &std::cell::RefCell<Shared<'_>>,
) -> Result<(), Stop> {
    let worker_name = if args.workers > 1 {
        format!("worker {k}: ")
    } else {
        String::new()
    };
    let mut current: Option<usize> = None;
    loop {
        let index = {
            let mut s = shared.borrow_mut();
            if s.next >= items.len() {
                return Ok(());
            }
            s.next += 1;
            s.next - 1
        };
        let (c, i) = items[index];
        if current != Some(c) {
            set_combination(sup, &combos[c]).await?;
            current = Some(c);
        }
        let label = shared.borrow().progress.label();
        let trial_started = Instant::now();
        let trial = run_trial(sup, feed, args, &combos[c], i, &worker_name, &label).await?;
        let mut s = shared.borrow_mut();
        s.done[index] = Some(trial);
        s.progress.done(args.experiment, trial_started.elapsed());
    }
}

/// Trial `i` of `combo` on `sup`'s pipeline (its policy server already runs `combo`), read
/// from `feed`; `worker_name` (`worker 1: `, or empty) and the progress `label` go into its
/// lines.
pub(crate) async fn run_trial(
    sup: &mut Supervisor,
    feed: &Feeds,
    args: &EvalArgs,
    combo: &Combination,
    i: u64,
    worker_name: &str,
    label: &str,
) -> Result<Trial, Stop> {
    let timeout =
        (args.episode_timeout_secs > 0).then(|| Duration::from_secs(args.episode_timeout_secs));
    let seed = args.seed + i;
    let every = args.moving_every.unwrap_or(0);
    let moving = every > 0 && (i + 1).is_multiple_of(every);
    let target = moving.then(|| receptacle_target(seed));
    let pushes = args.push_every.unwrap_or(0);
    let push = (pushes > 0 && (i + 1).is_multiple_of(pushes)).then(|| wiping::push_force(seed));
    let header = Header::new("lfd-eval", 0, lfd_msg::wall_clock_ns(), ClockKind::Wall);
    let after_reset = if let Some(t) = target {
        let mut r = EpisodeRequest::new(header, EpisodeAction::MoveReceptacle);
        r.target_xy_metres = Some(t);
        Some(r)
    } else if let Some(f) = push {
        // Scheduled in episode time: the same tick in every run.
        let mut r = EpisodeRequest::new(header, EpisodeAction::Push);
        r.force_newtons = Some(f);
        r.duration_secs = Some(wiping::PUSH_SECS);
        r.at_secs = Some(wiping::PUSH_AT_SECS);
        Some(r)
    } else {
        None
    };
    let what = match (moving, push.is_some()) {
        (true, _) => ", receptacle moving",
        (_, true) => ", pushed",
        _ => "",
    };
    sup.episode_label = format!(
        "{label} {worker_name}{} {combo} trial {}/{} (seed {seed}{what})",
        args.experiment.name(),
        i + 1,
        args.trials,
    );
    // Every sample received while the episode runs, by stamp; those stamped before its
    // start (an earlier episode's, still in flight) are dropped below.
    let mut got = Samples::default();
    let run = sup
        .episode(seed, timeout, after_reset.as_ref(), || got.take(feed))
        .await?;
    got.take(feed);
    let start_ns = run.reset.status.header.stamp_ns;
    let (pixels, robot) = got.since(start_ns);
    let (held_pixel_states, policy_holds) = got.holds_since(start_ns);
    let (end, moved) = (run.end, run.after_reset);
    sup.line(&format!(
        "lfd eval: {worker_name}{combo} trial {}/{} (seed {seed}{what}): {} — {}",
        i + 1,
        args.trials,
        outcome_name(end.outcome),
        end.reason
    ));
    Ok(Trial {
        combination: combo.to_string(),
        trial: i,
        seed,
        moved_to_metres: target,
        moved_at_tick: moved.filter(|_| moving).map(|m| m.status.ticks),
        pushed_newtons: push,
        outcome: outcome_name(end.outcome).to_owned(),
        reason: end.reason.clone(),
        ticks: end.ticks,
        time_secs: end.time_secs,
        metrics: end.metrics.clone(),
        held_pixel_states,
        policy_holds,
        pixels,
        robot,
    })
}

/// The subscribers an evaluation reads while an episode runs.
pub(crate) struct Feeds {
    /// `vision/pixel_state` (peg-in-hole).
    pixels: Option<Fifo>,
    /// `robot/state` (obstacle).
    robot: Option<Fifo>,
    /// `policy/output` (obstacle: whether the command was clamped to its limit).
    outputs: Option<Fifo>,
    /// `sim/truth` (wiping: the board's normal force).
    truth: Option<Fifo>,
}

impl Feeds {
    /// The subscribers of experiment `e` on `sup`'s pipeline.
    pub(crate) async fn open(sup: &Supervisor, e: Experiment) -> Result<Feeds> {
        Ok(match e {
            Experiment::PegInHole => Feeds {
                pixels: Some(sup.subscriber(topics::VISION_PIXEL_STATE, &[]).await?),
                robot: None,
                outputs: Some(sup.subscriber(topics::POLICY_OUTPUT, &[]).await?),
                truth: None,
            },
            Experiment::Obstacle | Experiment::Wiping => Feeds {
                pixels: None,
                robot: Some(sup.subscriber(topics::ROBOT_STATE, &[]).await?),
                outputs: Some(sup.subscriber(topics::POLICY_OUTPUT, &[]).await?),
                truth: if e == Experiment::Wiping {
                    Some(sup.subscriber(topics::SIM_TRUTH, &[]).await?)
                } else {
                    None
                },
            },
        })
    }
}

/// The samples of one episode, by stamp.
#[derive(Default)]
struct Samples {
    pixels: BTreeMap<u64, [f64; 4]>,
    robot: BTreeMap<u64, RobotState>,
    /// Stamps whose command lfd-policy clamped (the fused mean beyond the mode's limit).
    clamped: std::collections::BTreeSet<u64>,
    /// The board's normal force by stamp (wiping; newtons).
    board_force: BTreeMap<u64, f64>,
    /// Stamps of pixel states with a held camera value.
    held_pixels: std::collections::BTreeSet<u64>,
    /// Stamps of the policy's `hold` answers.
    holds: std::collections::BTreeSet<u64>,
}

impl Samples {
    /// Takes in what the feeds received.
    fn take(&mut self, feeds: &Feeds) {
        if let Some(sub) = &feeds.pixels {
            while let Ok(Some(s)) = sub.try_recv() {
                if let Ok(p) = lfd_msg::decode::<PixelState>(&s.payload().to_bytes())
                    && let Some(x) = p.x_px
                {
                    if p.pixels
                        .iter()
                        .any(|c| c.status == lfd_msg::vision::PixelStatus::Held)
                    {
                        self.held_pixels.insert(p.header.stamp_ns);
                    }
                    self.pixels.insert(p.header.stamp_ns, x);
                }
            }
        }
        if let Some(sub) = &feeds.robot {
            while let Ok(Some(s)) = sub.try_recv() {
                if let Ok(r) = lfd_msg::decode::<RobotState>(&s.payload().to_bytes()) {
                    self.robot.insert(r.header.stamp_ns, r);
                }
            }
        }
        if let Some(sub) = &feeds.truth {
            while let Ok(Some(s)) = sub.try_recv() {
                if let Ok(t) = lfd_msg::decode::<lfd_msg::sim::SceneTruth>(&s.payload().to_bytes())
                    && let Some(f) = t.board_normal_force_newtons
                {
                    self.board_force.insert(t.header.stamp_ns, f);
                }
            }
        }
        if let Some(sub) = &feeds.outputs {
            while let Ok(Some(s)) = sub.try_recv() {
                let Ok(o) = lfd_msg::decode::<PolicyOutput>(&s.payload().to_bytes()) else {
                    continue;
                };
                if o.safe_reason.is_some() {
                    self.holds.insert(o.header.stamp_ns);
                }
                if let Some(f) = &o.fused
                    && f.mean.len() == o.command.len()
                    && f.mean
                        .iter()
                        .zip(&o.command)
                        .any(|(m, c)| (m - c).abs() > 1e-9)
                {
                    self.clamped.insert(o.header.stamp_ns);
                }
            }
        }
    }

    /// The held pixel states and the policy's holds stamped at or after `start_ns`.
    fn holds_since(&self, start_ns: u64) -> (u64, u64) {
        (
            self.held_pixels.range(start_ns..).count() as u64,
            self.holds.range(start_ns..).count() as u64,
        )
    }

    /// The samples stamped at or after `start_ns`, in order.
    fn since(&self, start_ns: u64) -> (Vec<[f64; 4]>, Vec<RobotSample>) {
        let pixels = self.pixels.range(start_ns..).map(|(_, x)| *x).collect();
        let robot = self
            .robot
            .range(start_ns..)
            .map(|(stamp, r)| RobotSample {
                t_secs: (stamp - start_ns) as f64 * 1e-9,
                q_rad: r.q_rad,
                peak_joint_speed: r.dq_rad_per_sec.iter().fold(0.0, |m, v| m.max(v.abs())),
                tip_metres: r.ee_pos_metres,
                command_clamped: r.command_clamped || self.clamped.contains(stamp),
                // The simulator publishes its truth and the state of a tick with one stamp.
                normal_force_newtons: self
                    .board_force
                    .range(..=stamp)
                    .next_back()
                    .map_or(0.0, |(_, f)| *f),
            })
            .collect();
        (pixels, robot)
    }
}

/// Counts per combination, in `combos` order.
pub fn counts(combos: &[Combination], trials: &[Trial]) -> Vec<(String, Counts)> {
    combos
        .iter()
        .map(|c| {
            let name = c.to_string();
            let mut k = Counts::default();
            for t in trials.iter().filter(|t| t.combination == name) {
                k.add(match t.outcome.as_str() {
                    "Success" => Some(OutcomeClass::Success),
                    "SuccessTouch" => Some(OutcomeClass::SuccessTouch),
                    _ => Some(OutcomeClass::Failure),
                });
            }
            (name, k)
        })
        .collect()
}

fn write_outputs(
    args: &EvalArgs,
    combos: &[Combination],
    trials: &[Trial],
    wall: Duration,
    goal: Option<[f64; 4]>,
    demo_force: Option<f64>,
) -> Result<Vec<PathBuf>> {
    match args.experiment {
        Experiment::Obstacle => return write_obstacle(args, combos, trials, wall),
        Experiment::Wiping => return wiping::write(args, combos, trials, wall, demo_force),
        Experiment::PegInHole => {}
    }
    let counts = counts(combos, trials);
    let (mut written, pngs) = write_common(args, &counts, trials, "pixels", |path, name, of| {
        plot_pixels(path, name, of, goal)
    })?;
    let path = args.out.join("report.md");
    write_atomic(&path, report(args, &counts, &pngs, wall, trials).as_bytes())?;
    written.push(path);
    Ok(written)
}

/// `bytes` to `path` atomically (lfd_data's temporary file, fsync and rename).
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    Ok(lfd_data::codec::write_atomic(path, bytes)?)
}

/// The report's figures: (combination, PNG file name) pairs.
pub(crate) type Figures = Vec<(String, String)>;

/// The files both experiments write: `results.json` (`summaries` by combination),
/// `trials.json`, and one PNG per combination (`{stem}_<combo>.png`, drawn by `plot` from the
/// combination's trials). Returns the paths written and the (combination, PNG file) pairs.
pub(crate) fn write_common<S: Serialize>(
    args: &EvalArgs,
    summaries: &[(String, S)],
    trials: &[Trial],
    stem: &str,
    plot: impl Fn(&Path, &str, &[&Trial]) -> Result<()>,
) -> Result<(Vec<PathBuf>, Figures)> {
    let mut written = Vec::new();
    let results: BTreeMap<&str, &S> = summaries.iter().map(|(n, c)| (n.as_str(), c)).collect();
    let path = args.out.join("results.json");
    write_atomic(&path, &serde_json::to_vec_pretty(&results)?)?;
    written.push(path);
    let path = args.out.join("trials.json");
    write_atomic(&path, &serde_json::to_vec_pretty(trials)?)?;
    written.push(path);
    let mut pngs = Vec::new();
    for (name, _) in summaries {
        let file = format!("{stem}_{}.png", name.replace('+', "_"));
        let path = args.out.join(&file);
        let of: Vec<&Trial> = trials.iter().filter(|t| &t.combination == name).collect();
        plot(&path, name, &of)?;
        pngs.push((name.clone(), file));
        written.push(path);
    }
    Ok((written, pngs))
}

/// The report's first paragraph: the trials, how the services ran, the wall time and rate.
pub(crate) fn report_intro(
    args: &EvalArgs,
    setting: &str,
    services: &str,
    trials: &[Trial],
    wall: Duration,
) -> String {
    let ticks: u64 = trials.iter().map(|t| t.ticks).sum();
    format!(
        "{} per combination from the {setting}{} (the same for every combination){}. \
         {services}, each its own process. The trials took {:.0} s of wall time for {ticks} \
         ticks ({:.0} ticks/s).\n\n",
        if args.trials == 1 {
            "1 trial".to_owned()
        } else {
            format!("{} trials", args.trials)
        },
        if args.trials == 1 {
            format!("start posture of seed {}", args.seed)
        } else {
            format!(
                "start postures of seeds {}-{}",
                args.seed,
                args.seed + args.trials - 1
            )
        },
        match (args.experiment, args.moving_every.unwrap_or(0)) {
            (Experiment::Obstacle | Experiment::Wiping, _) => String::new(),
            (_, 0) => "; the receptacle never moves".to_owned(),
            (_, 1) => "; every trial moves the receptacle 3-6 cm during the approach".to_owned(),
            (_, 2) => {
                "; every second trial moves the receptacle 3-6 cm during the approach".to_owned()
            }
            (_, k) =>
                format!("; every {k}th trial moves the receptacle 3-6 cm during the approach"),
        },
        wall.as_secs_f64(),
        ticks as f64 / wall.as_secs_f64().max(1e-9),
    )
}

/// The report's figure section.
pub(crate) fn report_figures(title: &str, pngs: &[(String, String)]) -> String {
    let mut s = format!("## {title}\n\n");
    for (name, file) in pngs {
        s += &format!("### {name}\n\n![{name}]({file})\n\n");
    }
    s
}

pub(crate) fn fraction(k: u64, n: u64) -> String {
    let (lo, hi) = wilson(k, n);
    format!(
        "{:.2} [{:.2}, {:.2}]",
        if n == 0 { 0.0 } else { k as f64 / n as f64 },
        lo,
        hi
    )
}

/// The markdown report: the settings, the table shaped like Table I with Wilson 95 %
/// intervals and the paper's row beside each, and the PNGs.
pub fn report(
    args: &EvalArgs,
    counts: &[(String, Counts)],
    pngs: &[(String, String)],
    wall: Duration,
    trials: &[Trial],
) -> String {
    let mut s = String::new();
    s += "# Peg-in-hole: the paper's Table I through the services\n\n";
    s += &report_intro(
        args,
        "",
        "Lockstep simulation (lfd-sim), tracking (lfd-vision) and the fused policy (lfd-policy)",
        trials,
        wall,
    );
    s += "Fractions with 95 % Wilson intervals; the paper's values (real Panda, 10 trials \
          each) beside them.\n\n";
    s += "| combination | no touch | touch | failure | success (either) | paper: no touch / touch / failure |\n";
    s += "|---|---|---|---|---|---|\n";
    for (name, c) in counts {
        let paper = PAPER_TABLE_I
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, v)| format!("{:.1} / {:.1} / {:.1}", v[0], v[1], v[2]))
            .unwrap_or_else(|| "-".into());
        s += &format!(
            "| {name} | {} | {} | {} | {} | {paper} |\n",
            fraction(c.success_clean, c.trials),
            fraction(c.success_touch, c.trials),
            fraction(c.failure, c.trials),
            fraction(c.success_clean + c.success_touch, c.trials),
        );
    }
    s += "\nThe failures by what ended them, and the peg tip's distance from the hole's axis \
          when they ended (the simulator's `tip_radial_metres`; median, millimetres): a peg \
          that reached the rim beside the hole pushed the receptacle.\n\n";
    s += "| combination | displaced or tilted | stuck | time limit | tip off the axis (mm) |\n";
    s += "|---|---|---|---|---|\n";
    for (name, _) in counts {
        let failed: Vec<&Trial> = trials
            .iter()
            .filter(|t| &t.combination == name)
            .filter(|t| t.outcome != "Success" && t.outcome != "SuccessTouch")
            .collect();
        let with = |needle: &str| failed.iter().filter(|t| t.reason.contains(needle)).count();
        let timeouts = failed.iter().filter(|t| t.outcome == "Timeout").count();
        let mut radial: Vec<f64> = failed
            .iter()
            .filter_map(|t| t.metrics.get("tip_radial_metres").copied())
            .collect();
        radial.sort_by(|a, b| a.total_cmp(b));
        let median = match radial.len() {
            0 => "-".to_owned(),
            n if n % 2 == 1 => format!("{:.1}", 1e3 * radial[n / 2]),
            n => format!("{:.1}", 0.5e3 * (radial[n / 2 - 1] + radial[n / 2])),
        };
        s += &format!(
            "| {name} | {} | {} | {timeouts} | {median} |\n",
            with("displaced"),
            with("stuck"),
        );
    }
    s += "\nSuccess (either class) with the receptacle standing and moving, and how often the \
          policy acted on a held pixel state (a camera's last good value, not a measurement) or \
          answered `hold` (the safe command), per trial: mean (largest).\n\n";
    s += "| combination | static | moving | held pixel states | policy holds |\n";
    s += "|---|---|---|---|---|\n";
    for (name, _) in counts {
        let of: Vec<&Trial> = trials.iter().filter(|t| &t.combination == name).collect();
        let part = |moving: bool| {
            let p: Vec<&&Trial> = of
                .iter()
                .filter(|t| t.moved_to_metres.is_some() == moving)
                .collect();
            let ok = p
                .iter()
                .filter(|t| t.outcome == "Success" || t.outcome == "SuccessTouch")
                .count();
            fraction(ok as u64, p.len() as u64)
        };
        let per = |f: fn(&Trial) -> u64| {
            let n = of.len().max(1) as f64;
            let max = of.iter().map(|t| f(t)).max().unwrap_or(0);
            format!(
                "{:.1} ({max})",
                of.iter().map(|t| f(t) as f64).sum::<f64>() / n
            )
        };
        s += &format!(
            "| {name} | {} | {} | {} | {} |\n",
            part(false),
            part(true),
            per(|t| t.held_pixel_states),
            per(|t| t.policy_holds),
        );
    }
    s += "\nPer-trial outcomes, reasons and the simulator's metrics: `trials.json`; counts: \
          `results.json`.\n\n";
    s += &report_figures("Trajectories in pixel space", pngs);
    s
}

/// One PNG: the trials' pixel-state trajectories in camera 1 (`du1, dv1`) and camera 2
/// (`du2, dv2`), coloured by outcome, each from a dot; a cross at the demonstrations' mean
/// final state (`goal`, the optimal-control expert's target).
fn plot_pixels(
    path: &Path,
    combination: &str,
    trials: &[&Trial],
    goal: Option<[f64; 4]>,
) -> Result<()> {
    use plotters::prelude::*;
    lfd_didactic::plot::register_font(Path::new(lfd_didactic::plot::DEFAULT_FONT))
        .map_err(|e| anyhow!("{e}"))?;
    let root = BitMapBackend::new(path, (1400, 700)).into_drawing_area();
    root.fill(&WHITE)
        .map_err(|e| anyhow!("drawing {}: {e}", path.display()))?;
    let (title, body) = root.split_vertically(60);
    let (clean, touch, fail) = trials
        .iter()
        .fold((0, 0, 0), |a, t| match t.outcome.as_str() {
            "Success" => (a.0 + 1, a.1, a.2),
            "SuccessTouch" => (a.0, a.1 + 1, a.2),
            _ => (a.0, a.1, a.2 + 1),
        });
    title
        .draw_text(
            &format!(
                "peg-in-hole, {combination}: {} trials, {clean} clean (green), {touch} touch \
                 (orange), {fail} failure (red); x: demonstrations' mean final state",
                trials.len()
            ),
            &("sans-serif", 22).into_font().color(&BLACK),
            (20, 20),
        )
        .map_err(|e| anyhow!("drawing {}: {e}", path.display()))?;
    let panels = body.split_evenly((1, 2));
    for (cam, panel) in panels.iter().enumerate() {
        let mut pts: Vec<(f64, f64)> = trials
            .iter()
            .flat_map(|t| t.pixels.iter().map(|x| (x[2 * cam], x[2 * cam + 1])))
            .collect();
        if let Some(g) = goal {
            pts.push((g[2 * cam], g[2 * cam + 1]));
        }
        let span = |f: fn(&(f64, f64)) -> f64| {
            let (lo, hi) = pts
                .iter()
                .map(f)
                .fold((0.0f64, 0.0f64), |(lo, hi), v| (lo.min(v), hi.max(v)));
            let pad = ((hi - lo) * 0.05).max(1.0);
            (lo - pad)..(hi + pad)
        };
        let mut chart = ChartBuilder::on(panel)
            .margin(20)
            .caption(
                format!("camera {}", cam + 1),
                ("sans-serif", 20).into_font(),
            )
            .x_label_area_size(45)
            .y_label_area_size(60)
            .build_cartesian_2d(span(|p| p.0), span(|p| p.1))
            .map_err(|e| anyhow!("drawing {}: {e}", path.display()))?;
        chart
            .configure_mesh()
            .x_desc(format!("du{} (px, peg - hole)", cam + 1))
            .y_desc(format!("dv{} (px)", cam + 1))
            .label_style(("sans-serif", 15))
            .draw()
            .map_err(|e| anyhow!("drawing {}: {e}", path.display()))?;
        for t in trials {
            let colour = outcome_colour(&t.outcome);
            let line: Vec<(f64, f64)> = t
                .pixels
                .iter()
                .map(|x| (x[2 * cam], x[2 * cam + 1]))
                .collect();
            chart
                .draw_series(LineSeries::new(
                    line.iter().copied(),
                    colour.stroke_width(2),
                ))
                .map_err(|e| anyhow!("drawing {}: {e}", path.display()))?;
            if let Some(first) = line.first() {
                chart
                    .draw_series(std::iter::once(Circle::new(*first, 4, colour.filled())))
                    .map_err(|e| anyhow!("drawing {}: {e}", path.display()))?;
            }
        }
        if let Some(g) = goal {
            chart
                .draw_series(std::iter::once(Cross::new(
                    (g[2 * cam], g[2 * cam + 1]),
                    8,
                    BLACK.stroke_width(2),
                )))
                .map_err(|e| anyhow!("drawing {}: {e}", path.display()))?;
        }
    }
    root.present()
        .map_err(|e| anyhow!("writing {}: {e}", path.display()))
}

/// One combination's obstacle summary (the `results.json` entry of `lfd eval obstacle`).
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct ObstacleSummary {
    /// Trials run.
    pub trials: u64,
    /// The grasp pose reached without a collision.
    pub success: u64,
    /// A collision of the arm (with a pillar, the object, the table or itself).
    pub collision: u64,
    /// The time limit without either.
    pub timeout: u64,
    /// Mean time to the goal over the successes (seconds; null without one).
    pub mean_time_to_goal_secs: Option<f64>,
    /// The largest joint speed of any trial (rad/s).
    pub peak_joint_speed_rad_per_sec: f64,
    /// The median over trials of each trial's largest joint speed (rad/s).
    pub median_peak_joint_speed_rad_per_sec: f64,
    /// The fraction of ticks whose command was clamped to its limit.
    pub command_limited_fraction: f64,
}

/// The obstacle summaries per combination, in `combos` order.
pub fn obstacle_summaries(
    combos: &[Combination],
    trials: &[Trial],
) -> Vec<(String, ObstacleSummary)> {
    combos
        .iter()
        .map(|c| {
            let name = c.to_string();
            let of: Vec<&Trial> = trials.iter().filter(|t| t.combination == name).collect();
            let mut s = ObstacleSummary {
                trials: of.len() as u64,
                ..Default::default()
            };
            let mut times = Vec::new();
            let mut peaks = Vec::new();
            let (mut clamped, mut ticks) = (0usize, 0usize);
            for t in &of {
                match t.outcome.as_str() {
                    "Success" => {
                        s.success += 1;
                        times.push(t.time_secs);
                    }
                    "Failure" => s.collision += 1,
                    _ => s.timeout += 1,
                }
                let peak = t
                    .robot
                    .iter()
                    .fold(0.0, |m: f64, r| m.max(r.peak_joint_speed));
                peaks.push(peak);
                clamped += t.robot.iter().filter(|r| r.command_clamped).count();
                ticks += t.robot.len();
            }
            s.mean_time_to_goal_secs =
                (!times.is_empty()).then(|| times.iter().sum::<f64>() / times.len() as f64);
            s.peak_joint_speed_rad_per_sec = peaks.iter().fold(0.0, |m, v| m.max(*v));
            peaks.sort_by(|a, b| a.total_cmp(b));
            s.median_peak_joint_speed_rad_per_sec = match peaks.len() {
                0 => 0.0,
                n if n % 2 == 1 => peaks[n / 2],
                n => 0.5 * (peaks[n / 2 - 1] + peaks[n / 2]),
            };
            s.command_limited_fraction = if ticks == 0 {
                0.0
            } else {
                clamped as f64 / ticks as f64
            };
            (name, s)
        })
        .collect()
}

fn write_obstacle(
    args: &EvalArgs,
    combos: &[Combination],
    trials: &[Trial],
    wall: Duration,
) -> Result<Vec<PathBuf>> {
    let summaries = obstacle_summaries(combos, trials);
    let (mut written, pngs) = write_common(args, &summaries, trials, "joints", plot_obstacle)?;
    let mut s = String::new();
    s += "# Obstacle navigation from far starts through the services\n\n";
    s += &report_intro(
        args,
        "far ",
        "Lockstep simulation (lfd-sim) and the fused policy (lfd-policy)",
        trials,
        wall,
    );
    s += "Fractions with 95 % Wilson intervals. Peak joint speed: the largest over all trials \
          (the median of the trials' largest in brackets). Limited: the fraction of ticks \
          whose command was clamped to the mode's limit (the fused mean beyond it).\n\n";
    s += "| combination | success | collision | time-out | time to goal (s) | peak joint speed (rad/s) | limited |\n";
    s += "|---|---|---|---|---|---|---|\n";
    for (name, c) in &summaries {
        s += &format!(
            "| {name} | {} | {} | {} | {} | {:.2} ({:.2}) | {:.3} |\n",
            fraction(c.success, c.trials),
            fraction(c.collision, c.trials),
            fraction(c.timeout, c.trials),
            c.mean_time_to_goal_secs
                .map(|t| format!("{t:.1}"))
                .unwrap_or_else(|| "-".into()),
            c.peak_joint_speed_rad_per_sec,
            c.median_peak_joint_speed_rad_per_sec,
            c.command_limited_fraction,
        );
    }
    s += "\nPer-trial outcomes and reasons: `trials.json`; summaries: `results.json`.\n\n";
    s += &report_figures("Tip paths, joint trajectories and speed profiles", &pngs);
    let path = args.out.join("report.md");
    write_atomic(&path, s.as_bytes())?;
    written.push(path);
    Ok(written)
}

/// The end of a plot's time axis for `trials`: their last robot state's time, at least 1 s.
pub(crate) fn time_axis_end(trials: &[&Trial]) -> f64 {
    trials
        .iter()
        .flat_map(|t| t.robot.last().map(|r| r.t_secs))
        .fold(1.0, f64::max)
}

/// The obstacle scene's pillars (world x, y and radius, metres) and the grasp target (x, y):
/// robot_sim's obstacle scene (`robot_sim::scenes`), which this binary does not link.
const PILLARS: [(f64, f64, f64); 2] = [(0.42, 0.02, 0.035), (0.62, -0.1, 0.035)];
const GRASP_XY: (f64, f64) = (0.45, -0.3);

fn outcome_colour(outcome: &str) -> plotters::style::RGBColor {
    match outcome {
        "Success" => plotters::style::RGBColor(44, 160, 44),
        "SuccessTouch" => plotters::style::RGBColor(230, 150, 20),
        _ => plotters::style::RGBColor(214, 39, 40),
    }
}

/// One PNG: (a) the tip's path seen from above with the pillars and the grasp target,
/// (b) the seven joint angles over time, (c) the largest joint speed over time; every trial
/// coloured by outcome (green reached, red collided or timed out).
fn plot_obstacle(path: &Path, combination: &str, trials: &[&Trial]) -> Result<()> {
    use plotters::prelude::*;
    let e = |e: &dyn std::fmt::Display| anyhow!("drawing {}: {e}", path.display());
    lfd_didactic::plot::register_font(Path::new(lfd_didactic::plot::DEFAULT_FONT))
        .map_err(|x| anyhow!("{x}"))?;
    let root = BitMapBackend::new(path, (1800, 640)).into_drawing_area();
    root.fill(&WHITE).map_err(|x| e(&x))?;
    let (title, body) = root.split_vertically(60);
    let ok = trials.iter().filter(|t| t.outcome == "Success").count();
    title
        .draw_text(
            &format!(
                "obstacle, {combination}: {} trials, {ok} reached (green), {} failed (red)",
                trials.len(),
                trials.len() - ok
            ),
            &("sans-serif", 22).into_font().color(&BLACK),
            (20, 20),
        )
        .map_err(|x| e(&x))?;
    let panels = body.split_evenly((1, 3));
    let t_max = time_axis_end(trials);
    // (a) tip from above: the tips, the pillars and the target in view.
    let bounds = {
        let mut xs: Vec<f64> = vec![GRASP_XY.0];
        let mut ys: Vec<f64> = vec![GRASP_XY.1];
        for (x, y, r) in PILLARS {
            xs.extend([x - r, x + r]);
            ys.extend([y - r, y + r]);
        }
        for t in trials {
            xs.extend(t.robot.iter().map(|r| r.tip_metres[0]));
            ys.extend(t.robot.iter().map(|r| r.tip_metres[1]));
        }
        let range = |v: &[f64]| {
            let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            (lo - 0.05)..(hi + 0.05)
        };
        (range(&xs), range(&ys))
    };
    let mut a = ChartBuilder::on(&panels[0])
        .margin(20)
        .caption("(a) tip from above", ("sans-serif", 20).into_font())
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(bounds.0, bounds.1)
        .map_err(|x| e(&x))?;
    a.configure_mesh()
        .x_desc("x (m)")
        .y_desc("y (m)")
        .label_style(("sans-serif", 15))
        .draw()
        .map_err(|x| e(&x))?;
    for (x, y, r) in PILLARS {
        let ring: Vec<(f64, f64)> = (0..=40)
            .map(|i| {
                let a = i as f64 / 40.0 * std::f64::consts::TAU;
                (x + r * a.cos(), y + r * a.sin())
            })
            .collect();
        a.draw_series(std::iter::once(Polygon::new(
            ring,
            RGBColor(120, 120, 120).filled(),
        )))
        .map_err(|x| e(&x))?;
    }
    a.draw_series(std::iter::once(Cross::new(
        GRASP_XY,
        8,
        BLACK.stroke_width(2),
    )))
    .map_err(|x| e(&x))?;
    // (b) joints, (c) speed.
    let q_range = trials
        .iter()
        .flat_map(|t| t.robot.iter().flat_map(|r| r.q_rad))
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    let q_range = if q_range.0.is_finite() {
        (q_range.0 - 0.1)..(q_range.1 + 0.1)
    } else {
        -3.0..3.0
    };
    let mut b = ChartBuilder::on(&panels[1])
        .margin(20)
        .caption("(b) joint angles", ("sans-serif", 20).into_font())
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..t_max, q_range)
        .map_err(|x| e(&x))?;
    b.configure_mesh()
        .x_desc("t (s)")
        .y_desc("q (rad)")
        .label_style(("sans-serif", 15))
        .draw()
        .map_err(|x| e(&x))?;
    let v_max = trials
        .iter()
        .flat_map(|t| t.robot.iter().map(|r| r.peak_joint_speed))
        .fold(0.1, f64::max)
        * 1.1;
    let mut c = ChartBuilder::on(&panels[2])
        .margin(20)
        .caption("(c) largest joint speed", ("sans-serif", 20).into_font())
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..t_max, 0.0..v_max)
        .map_err(|x| e(&x))?;
    c.configure_mesh()
        .x_desc("t (s)")
        .y_desc("max |dq| (rad/s)")
        .label_style(("sans-serif", 15))
        .draw()
        .map_err(|x| e(&x))?;
    for t in trials {
        let colour = outcome_colour(&t.outcome);
        let tip: Vec<(f64, f64)> = t
            .robot
            .iter()
            .map(|r| (r.tip_metres[0], r.tip_metres[1]))
            .collect();
        a.draw_series(LineSeries::new(tip.iter().copied(), colour.stroke_width(2)))
            .map_err(|x| e(&x))?;
        if let Some(first) = tip.first() {
            a.draw_series(std::iter::once(Circle::new(*first, 4, colour.filled())))
                .map_err(|x| e(&x))?;
        }
        for j in 0..7 {
            b.draw_series(LineSeries::new(
                t.robot.iter().map(|r| (r.t_secs, r.q_rad[j])),
                colour.mix(0.6).stroke_width(1),
            ))
            .map_err(|x| e(&x))?;
        }
        c.draw_series(LineSeries::new(
            t.robot.iter().map(|r| (r.t_secs, r.peak_joint_speed)),
            colour.stroke_width(1),
        ))
        .map_err(|x| e(&x))?;
    }
    root.present()
        .map_err(|x| anyhow!("writing {}: {x}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wilson_matches_reference_values() {
        // Reference: Wilson (1927) score interval, z = 1.96 (e.g. statsmodels
        // proportion_confint(method="wilson")).
        let (lo, hi) = wilson(8, 10);
        assert!(
            (lo - 0.4902).abs() < 1e-3 && (hi - 0.9433).abs() < 1e-3,
            "{lo} {hi}"
        );
        let (lo, hi) = wilson(0, 10);
        assert!(lo.abs() < 1e-12 && (hi - 0.2775).abs() < 1e-3, "{lo} {hi}");
        let (lo, hi) = wilson(30, 30);
        assert!(
            (lo - 0.8865).abs() < 1e-3 && (hi - 1.0).abs() < 1e-12,
            "{lo} {hi}"
        );
        assert_eq!(wilson(0, 0), (0.0, 1.0));
    }

    #[test]
    fn progress_estimates_the_time_left_per_experiment() {
        let mut p = Progress::new(&[(Experiment::PegInHole, 4), (Experiment::Obstacle, 10)]);
        // Before any trial: the priors.
        let prior = 4.0 * Experiment::PegInHole.prior_trial_secs()
            + 10.0 * Experiment::Obstacle.prior_trial_secs();
        assert!((p.secs_left() - prior).abs() < 1e-9);
        assert!(
            p.label().starts_with("[--------------------] 0/14 trials"),
            "{}",
            p.label()
        );
        p.done(Experiment::PegInHole, Duration::from_secs(10));
        p.done(Experiment::PegInHole, Duration::from_secs(20));
        // Peg-in-hole at its measured 15 s per trial, obstacle still at its prior.
        let left = 2.0 * 15.0 + 10.0 * Experiment::Obstacle.prior_trial_secs();
        assert!((p.secs_left() - left).abs() < 1e-9, "{}", p.secs_left());
        assert_eq!(p.counts(), (2, 14));
        assert!(
            p.label()
                .starts_with("[##------------------] 2/14 trials, about "),
            "{}",
            p.label()
        );
    }

    #[test]
    fn receptacle_targets_are_3_to_6_cm_away_and_seeded() {
        for seed in 0..200 {
            let t = receptacle_target(seed);
            let d = ((t[0] - CARRIER_START_METRES[0]).powi(2)
                + (t[1] - CARRIER_START_METRES[1]).powi(2))
            .sqrt();
            assert!(
                (0.03 - 1e-12..=0.06 + 1e-12).contains(&d),
                "seed {seed}: {d}"
            );
            assert_eq!(t, receptacle_target(seed));
        }
        assert_ne!(receptacle_target(1), receptacle_target(2));
    }

    #[test]
    fn policies_are_checked_for_the_task() {
        let peg = lfd_tasks::Task::PegInHole;
        let ok = parse_policies(&["im".into(), "im+cs+oc".into()], peg).unwrap();
        assert_eq!(ok.len(), 2);
        let e = parse_policies(&["im+gmr".into()], peg)
            .unwrap_err()
            .to_string();
        assert!(e.contains("im+gmr"), "{e}");
        let obstacle = lfd_tasks::Task::Obstacle;
        assert!(parse_policies(&["gmr".into(), "im+cs".into()], obstacle).is_ok());
        let e = parse_policies(&["im+oc".into()], obstacle)
            .unwrap_err()
            .to_string();
        assert!(e.contains("im+oc"), "{e}");
        let e = parse_policies(&["im".into(), "im".into()], peg)
            .unwrap_err()
            .to_string();
        assert!(e.contains("twice"), "{e}");
    }
}
