//! `lfd run TASK`: the services of a task as separate OS processes, supervised, and its
//! episodes.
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
//!
//! This module is the command: its entry point, the learned policy's stages first, then the
//! episode loop and its summary. The arguments are [`crate::run_args`]; starting, watching and
//! stopping the services is [`crate::supervisor`]; `lfd run --deploy` is [`crate::deploy`].

use crate::run_args::{RunArgs, check_devices};
use crate::supervisor::{Spec, Stop, Supervisor, outcome_name, required_edges, specs};
use anyhow::{Result, bail};
use lfd_deploy::{CameraSource, Controller, RobotSource, Task, controller};
use lfd_msg::sim::EpisodeStatus;
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

/// Runs `lfd run`; the exit code.
pub fn run(args: RunArgs) -> Result<std::process::ExitCode> {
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
        let specs = specs(&args.launch(), &controller, files.as_ref());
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
        return sup.run_smoke(args.frames).await;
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
        let robot = external_robot.then_some(args.robot_name.as_str());
        let timeout = Duration::from_secs(args.external_timeout_secs);
        sup.wait_external(
            robot,
            external_cameras,
            !args.camera_sources.is_empty(),
            timeout,
        )
        .await?;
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
