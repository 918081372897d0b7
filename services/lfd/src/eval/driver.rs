//! The trial driver of `lfd eval`: the learned pipeline's stages and services, the workers
//! (one pipeline each) taking the trials from a shared queue, one trial (reset, the
//! receptacle's move, the policy's and the robot's streams sampled until the episode ends),
//! and the conclusion (counts, then the written results).
//!
//! Not what is written ([`super::report`]) nor drawn ([`super::plots`]).

use super::*;

use crate::pipeline;
use crate::run_args::RunArgs;
use crate::supervisor::launch;
use crate::supervisor::{Fifo, Stop, SuperviseArgs, Supervisor, outcome_name, required_edges};
use anyhow::{Result, anyhow, bail};
use lfd_msg::policy::{PolicyAction, PolicyOutput, PolicyRequest};
use lfd_msg::robot::RobotState;
use lfd_msg::sim::{EpisodeAction, EpisodeRequest};
use lfd_msg::vision::PixelState;
use lfd_msg::{ClockKind, Header, topics};
use lfd_tasks::Combination;
use std::collections::BTreeMap;
use std::path::Path;
use std::time::{Duration, Instant};

/// The supervision flags of worker `k` of `n`: one worker keeps the run's key prefix; with
/// several, worker `k` runs under `{prefix}/w{k}` and listens on a port of its own.
pub(super) fn worker_sup_args(sup: &SuperviseArgs, k: usize, n: usize) -> SuperviseArgs {
    let mut a = sup.clone();
    if n > 1 {
        a.bus.prefix = format!("{}/w{k}", sup.bus.prefix);
    }
    a
}

pub(super) async fn run_async(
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
        view: false,
        view_port: lfd_view::live::DEFAULT_PORT,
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
pub(super) type Item = (usize, u64);

/// What the workers share: the next item to run, the finished trials in the items' order,
/// the progress.
pub(super) struct Shared<'a> {
    next: usize,
    done: Vec<Option<Trial>>,
    progress: &'a mut Progress,
}

/// Runs every trial of every combination, spread over the workers (`sups`, one pipeline
/// each, fed by `feeds`): each takes the next trial in order (combination by combination,
/// trial by trial) when it is free, switching its policy server's combination when the trial
/// needs another. The trials come back in that order whatever ran where: in lockstep each
/// episode depends only on its seed, its combination and its scripted events.
pub(super) async fn trials(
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
pub(super) fn print_counts(
    sup: &mut Supervisor,
    args: &EvalArgs,
    combos: &[Combination],
    trials: &[Trial],
) {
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
pub(super) async fn worker(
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
pub(super) struct Samples {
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
