//! `lfd eval EXPERIMENT --deploy FILE [--host EVALHOST]`: an evaluation spread over several
//! machines, and the worker hosts' part of it (`lfd run --deploy FILE --host WORKER`).
//!
//! An evaluation descriptor gives its worker hosts `workers = N`: each runs N pipelines (the
//! task's simulator, policy server and, for peg-in-hole, tracker), pipeline `k` of host `h`
//! under the key prefix `{key_prefix}/{h}-w{k}`. Its policy servers start without a model; the
//! evaluator host (`supervisor = true`) learns or reads the models in its own cache, publishes
//! them to every pipeline on `learner/model/{model}` (CONTRACT.md, "Models") until each policy
//! server's status reports their versions, then drives the trials on every pipeline over the
//! network, one [`Supervisor`] per pipeline watching its remote services (no children).
//!
//! The trials are those of `lfd eval --workers N` (one queue, each pipeline takes the next
//! trial when free, the results in the items' order). A pipeline lost mid-evaluation (its
//! services out of sight beyond `liveliness_grace_secs`, a query unanswered, its simulator
//! restarted) gives its unfinished trial back to the queue, where another pipeline takes it;
//! a trial is recorded only by the pipeline that finished it. `DIR/hosts.json` says which
//! pipeline ran each trial, which were lost and why, and which trials went back to the queue.

use super::{
    EvalArgs, Experiment, Feeds, Progress, Trial, conclude, pipeline_specs, run_trial,
    set_combination, stage_args,
};
use crate::pipeline;
use crate::run_args::RunArgs;
use crate::supervisor::{Customise, Spec, Stop, Supervisor, network};
use anyhow::{Context, Result, anyhow, bail};
pub(crate) use lfd_deploy::pipeline_prefix;
use lfd_deploy::{Controller, Deployment, Host, Task, ZenohMode};
use lfd_msg::learner::ModelUpdate;
use lfd_msg::policy::{PolicyAction, PolicyRequest};
use lfd_msg::{ClockKind, Header, topics};
use lfd_tasks::Combination;
use serde::Serialize;
use std::cell::RefCell;
use std::collections::VecDeque;
use std::process::ExitCode;
use std::time::{Duration, Instant};

/// The experiment of a descriptor's task.
fn experiment_of(task: Task) -> Result<Experiment> {
    Ok(match task {
        Task::Obstacle => Experiment::Obstacle,
        Task::PegInHole => Experiment::PegInHole,
        Task::Wiping => Experiment::Wiping,
        Task::Smoke => {
            bail!("the smoke task has no evaluation: give obstacle, peg-in-hole or wiping")
        }
    })
}

/// `lfd-policy` for `task` with `combination` and no model: it holds until the evaluator's
/// model updates arrive.
fn policy_without_model(task: Task, combination: &str) -> Spec {
    Spec {
        name: "policy",
        bin: "lfd-policy",
        args: vec![
            "--task".to_owned(),
            task.name().to_owned(),
            "--combination".to_owned(),
            combination.to_owned(),
        ],
    }
}

/// The services of one pipeline of `dep` as started on `host`.
fn specs(dep: &Deployment, host: &Host) -> Result<(Experiment, Vec<Spec>)> {
    let d = &dep.descriptor;
    let e = experiment_of(d.task)?;
    let Controller::Policy(combo) = &dep.controller else {
        bail!(
            "{}: an evaluation runs the learned policy",
            dep.path.display()
        );
    };
    let mut specs = pipeline_specs(e, policy_without_model(d.task, &combo.to_string()));
    for spec in &mut specs {
        dep.customise(host, spec);
    }
    Ok((e, specs))
}

/// What an error opening a session on `host` of `dep` suggests.
fn open_hint(dep: &Deployment, host_name: &str, host: &Host) -> String {
    match host.zenoh.mode {
        ZenohMode::Client => format!(
            "host `{host_name}` reaches the others through the router at {}: is it running \
             (`lfd run --deploy {} --host ROUTER-HOST`) and reachable from here?",
            host.zenoh.connect.join(", "),
            dep.path.display()
        ),
        ZenohMode::Peer => format!("host `{host_name}`'s zenoh session"),
    }
}

/// A worker host's part (`lfd run --deploy FILE --host HOST` on a host with `workers = n`):
/// its pipelines, each supervised under its own key prefix until Ctrl-C. A pipeline whose
/// service dies stops (no restart: a policy server started again would have no model); the
/// evaluator then gives its trial to another pipeline.
pub(crate) async fn serve(
    dep: &Deployment,
    host_name: &str,
    host: &Host,
    n: usize,
    args: &RunArgs,
) -> Result<ExitCode> {
    let (e, specs) = specs(dep, host)?;
    let names: Vec<&str> = specs.iter().map(|s| s.name).collect();
    let mut sups = Vec::with_capacity(n);
    for k in 0..n {
        let mut bus = args.sup.bus.clone();
        bus.prefix = pipeline_prefix(&dep.descriptor.key_prefix, host_name, k);
        let net = network(dep, host, &bus, false, &[])?;
        let who = format!("lfd run [{host_name}-w{k}]");
        let mut sup = Supervisor::open_with(&args.sup, &who, false, Some(net))
            .await
            .with_context(|| open_hint(dep, host_name, host))?;
        sup.log_tag = format!("w{k}-");
        sup.check_bins(&specs)?;
        sups.push((bus.prefix, sup));
    }
    let evaluator = &dep.supervisor;
    let file = dep.path.display().to_string();
    let parts = sups.into_iter().map(|(prefix, mut sup)| {
        let (specs, names, file) = (&specs, &names, &file);
        async move {
            let result = async {
                for spec in specs {
                    sup.start(spec, false, true).await?;
                }
                let who = sup.who.clone();
                sup.line(&format!(
                    "{who}: {} pipeline ready ({}) under the key prefix `{prefix}`; the \
                     evaluator host `{evaluator}` runs the trials (`lfd eval {} --deploy {file} \
                     --host {evaluator}`); stop with Ctrl-C",
                    e.name(),
                    names.join(", "),
                    e.name(),
                ));
                sup.max_restarts = 0;
                sup.episode_label = format!("{who}: serving the evaluator host `{evaluator}`");
                match sup.pump_until(None, "Ctrl-C", |_| false).await {
                    Err(Stop::Interrupted(sig)) => {
                        sup.line(&format!("{who}: {sig}: stopping this pipeline"));
                        Ok(())
                    }
                    other => other,
                }
            }
            .await;
            sup.finish(result).await
        }
    });
    let codes = futures::future::join_all(parts).await;
    Ok(codes
        .into_iter()
        .find(|c| *c != ExitCode::SUCCESS)
        .unwrap_or(ExitCode::SUCCESS))
}

/// One pipeline of the evaluation, as the evaluator sees it.
#[derive(Debug, Clone, Serialize)]
struct Pipeline {
    /// `{host}-w{k}`.
    name: String,
    /// Its worker host.
    host: String,
    /// Its key prefix.
    key_prefix: String,
    /// Trials it finished.
    trials_run: u64,
    /// Why it was lost, if it was.
    lost: Option<String>,
}

/// The learned models the evaluator sends to every pipeline's policy server.
struct Models {
    /// The session that publishes them.
    session: zenoh::Session,
    /// `(key name, file, version)`: the task model, then peg-in-hole's calibration.
    files: Vec<(&'static str, Vec<u8>, u64)>,
    /// The updates' header sequence.
    seq: u64,
}

impl Models {
    fn load(
        files: &pipeline::StageFiles,
        task: lfd_tasks::Task,
    ) -> Result<Vec<(&'static str, Vec<u8>, u64)>> {
        let read = |p: &std::path::Path| {
            std::fs::read(p).with_context(|| format!("reading the model {}", p.display()))
        };
        let model = lfd_tasks::TaskModel::load(&files.model)
            .with_context(|| format!("loading {}", files.model.display()))?;
        // A policy server takes versions from 1 (an unversioned file is sent as version 1).
        let mut out = vec![(task.name(), read(&files.model)?, model.version.max(1))];
        if task == lfd_tasks::Task::PegInHole {
            let cal = lfd_tasks::CalibrationModel::load(&files.calibration)
                .with_context(|| format!("loading {}", files.calibration.display()))?;
            out.push(("calibration", read(&files.calibration)?, cal.version.max(1)));
        }
        Ok(out)
    }

    /// Publishes the models to the policy server of `p` (on `sup`) until its status reports
    /// their versions, at most the start timeout.
    async fn send(&mut self, sup: &mut Supervisor, p: &Pipeline) -> Result<(), Stop> {
        let deadline = Instant::now() + sup.start_timeout;
        let status_req = PolicyRequest {
            header: Header::new("lfd-eval", 0, lfd_msg::wall_clock_ns(), ClockKind::Wall),
            action: PolicyAction::Status,
            combination: None,
        };
        loop {
            let status = sup.policy_request(&status_req).await?;
            let in_use = [status.model_version, status.calibration_version];
            let mut taken = true;
            for (i, (name, _, version)) in self.files.iter().enumerate() {
                if in_use[i] > *version {
                    return Err(Stop::Error(anyhow!(
                        "the policy server of pipeline {} (host `{}`) runs {name} model version \
                         {}, newer than this evaluation's {version}, and keeps it: restart that \
                         host's part (`lfd run --deploy ... --host {}`)",
                        p.name,
                        p.host,
                        in_use[i],
                        p.host
                    )));
                }
                taken &= in_use[i] == *version;
            }
            if taken {
                return Ok(());
            }
            if Instant::now() >= deadline {
                return Err(Stop::Error(anyhow!(
                    "the policy server of pipeline {} (host `{}`) did not take the models \
                     within {:?} (it runs versions {in_use:?}): see its log on that host (its \
                     health's `rejected_model_updates`)",
                    p.name,
                    p.host,
                    sup.start_timeout
                )));
            }
            // Sent again until taken: an update published before the server's subscriber is
            // known does not reach it.
            for (name, file, version) in &self.files {
                let msg = ModelUpdate {
                    header: Header::new(
                        "lfd-eval",
                        self.seq,
                        lfd_msg::wall_clock_ns(),
                        ClockKind::Wall,
                    ),
                    model: (*name).to_owned(),
                    version: *version,
                    file: file.clone(),
                    summary: "sent by lfd eval's evaluator host".to_owned(),
                };
                self.seq += 1;
                let key = topics::LEARNER_MODEL
                    .key(&p.key_prefix, &[name])
                    .map_err(anyhow::Error::from)?;
                let bytes = lfd_msg::encode(&msg).map_err(anyhow::Error::from)?;
                self.session
                    .put(key.clone(), bytes)
                    .await
                    .map_err(|e| anyhow!("publishing the model on {key}: {e}"))?;
            }
            tokio::time::sleep(Duration::from_millis(250)).await;
        }
    }
}

/// What a supervision stop says, on one line.
fn describe(stop: &Stop) -> String {
    match stop {
        Stop::Interrupted(sig) => (*sig).to_owned(),
        Stop::ChildDied(report) | Stop::DeviceLost(report) => report.clone(),
        Stop::Error(e) => format!("{e:#}"),
    }
}

/// `lfd eval EXPERIMENT --deploy FILE [--host EVALHOST]` (see the module's documentation).
pub(crate) async fn evaluate(
    args: EvalArgs,
    combos: Vec<Combination>,
    progress: &mut Progress,
) -> Result<ExitCode> {
    let path = args.deploy.clone().expect("called with --deploy");
    let dep = Deployment::load(&path)?;
    let file = path.display().to_string();
    if dep.workers.is_empty() {
        bail!(
            "{file} has no worker host: an evaluation descriptor gives each worker host \
             `workers = N` (its pipelines) and the evaluator host `supervisor = true` (see \
             deploy/deployments/eval-two-workers.toml)"
        );
    }
    let (host_name, host) = dep.host(Some(args.host.as_deref().unwrap_or(&dep.supervisor)))?;
    if host_name != dep.supervisor {
        bail!(
            "--host {host_name}: in {file} the evaluator host is `{}` (`supervisor = true`); \
             `{host_name}` runs its part with `lfd run --deploy {file} --host {host_name}`",
            dep.supervisor
        );
    }
    if dep.descriptor.task != args.experiment.run_task() {
        bail!(
            "{file} describes an evaluation of {}, not {}: run `lfd eval {} --deploy {file}`",
            dep.descriptor.task.name(),
            args.experiment.name(),
            dep.descriptor.task.name()
        );
    }
    let (e, specs) = specs(&dep, host)?;
    let cache = pipeline::cache_dir(args.cache.clone().or_else(|| host.cache.clone()))?;
    // Every pipeline's session first: an unreachable router is said before any stage runs.
    let mut pipes = Vec::new();
    let mut sups = Vec::new();
    for (worker, n) in &dep.workers {
        for k in 0..*n {
            let mut bus = args.sup.bus.clone();
            bus.prefix = pipeline_prefix(&dep.descriptor.key_prefix, worker, k);
            let net = network(&dep, host, &bus, true, &specs)?;
            let mut sup = Supervisor::open_with(&args.sup, "lfd eval", false, Some(net))
                .await
                .with_context(|| open_hint(&dep, host_name, host))?;
            sup.log_tag = format!("{worker}-w{k}-");
            pipes.push(Pipeline {
                name: format!("{worker}-w{k}"),
                host: worker.clone(),
                key_prefix: bus.prefix,
                trials_run: 0,
                lost: None,
            });
            sups.push(sup);
        }
    }
    let started = Instant::now();
    // The learning stages (when the cache lacks the files) run here, on loopback, under a
    // prefix of their own.
    let mut stage_sup_args = args.sup.clone();
    stage_sup_args.bus.prefix = format!("{}/{host_name}-stages", dep.descriptor.key_prefix);
    let mut stage_sup = Supervisor::open(&stage_sup_args, "lfd eval", false).await?;
    let stage_args = stage_args(&args, &combos, &cache);
    let files = match pipeline::ensure_stages(&mut stage_sup, e.task(), &cache, &stage_args).await {
        Ok(files) => {
            stage_sup.finish(Ok(())).await;
            files
        }
        Err(stop) => return Ok(stage_sup.finish(Err(stop)).await),
    };
    let models = Models::load(&files, e.task())?;
    let mut bus = args.sup.bus.clone();
    bus.prefix = dep.descriptor.key_prefix.clone();
    let session = lfd_bus::open_async(&network(&dep, host, &bus, true, &[])?.bus).await?;
    let mut models = Models {
        session,
        files: models,
        seq: 0,
    };
    let result = async {
        let edges = crate::supervisor::required_edges(dep.descriptor.task, "policy");
        let mut feeds = Vec::with_capacity(sups.len());
        for (p, sup) in pipes.iter().zip(&mut sups) {
            sup.line(&format!(
                "lfd eval: waiting for pipeline {} of worker host `{}` (key prefix `{}`)",
                p.name, p.host, p.key_prefix
            ));
            // The evaluator's own subscribers first: known to the router well before the
            // first trial's first state.
            feeds.push(Feeds::open(sup, e).await?);
            let ready = async {
                for name in sup.remote.clone() {
                    let timeout = sup.start_timeout;
                    sup.wait_ready(&name, timeout).await?;
                }
                models.send(sup, p).await?;
                sup.wait_edges(&edges).await
            }
            .await;
            ready.map_err(|stop| match stop {
                Stop::Interrupted(sig) => Stop::Interrupted(sig),
                stop => Stop::Error(anyhow!(
                    "worker host `{}`, pipeline {} (key prefix `{}`): {}; is its part running \
                     there (`lfd run --deploy {file} --host {}`) and connected to the router?",
                    p.host,
                    p.name,
                    p.key_prefix,
                    describe(&stop),
                    p.host
                )),
            })?;
            sup.edges = edges.clone();
            sup.line(&format!(
                "lfd eval: pipeline {} of `{}` has the models and is connected",
                p.name, p.host
            ));
        }
        let trials_started = Instant::now();
        let (trials, record) =
            trials(&mut sups, &mut pipes, &args, &combos, &feeds, progress).await?;
        let lost: Vec<&str> = {
            let mut h: Vec<&str> = pipes
                .iter()
                .filter(|p| p.lost.is_some())
                .map(|p| p.host.as_str())
                .collect();
            h.dedup();
            h
        };
        let hosts = dep.workers.len();
        let mut workers = format!(
            "{} pipeline{} on {hosts} worker host{}",
            pipes.len(),
            if pipes.len() == 1 { "" } else { "s" },
            if hosts == 1 { "" } else { "s" }
        );
        if !lost.is_empty() {
            workers += &format!(", worker host(s) lost: {}", lost.join(", "));
        }
        conclude(
            &mut sups[0],
            &args,
            &combos,
            &trials,
            (trials_started.elapsed(), started.elapsed()),
            &workers,
            &files,
        )?;
        let out = args.out.join("hosts.json");
        let json = serde_json::json!({
            "descriptor": file,
            "evaluator": host_name,
            "pipelines": pipes,
            "lost_hosts": lost,
            "ran_on": record.ran_on,
            "requeued": record.requeued,
        });
        let text = serde_json::to_string_pretty(&json).map_err(anyhow::Error::from)?;
        super::write_atomic(&out, text.as_bytes())?;
        sups[0].line(&format!("lfd eval: wrote {}", out.display()));
        Ok(())
    }
    .await;
    let _ = models.session.close().await;
    let mut sups = sups.into_iter();
    let first = sups.next().expect("one pipeline at least");
    for sup in sups {
        sup.finish(Ok(())).await;
    }
    Ok(first.finish(result).await)
}

/// One trial to run: the combination's index and the trial's index.
type Item = (usize, u64);

/// Where each trial ran, for `hosts.json`.
#[derive(Debug, Default)]
struct Record {
    /// `(combination, trial from 0, pipeline)` in the items' order.
    ran_on: Vec<(String, u64, String)>,
    /// `(combination, trial from 0, the pipeline that lost it)`.
    requeued: Vec<(String, u64, String)>,
}

/// The queue the pipelines share.
struct Queue<'a> {
    /// Items not started, or given back by a lost pipeline (first).
    pending: VecDeque<usize>,
    /// Items being run.
    in_flight: usize,
    /// Finished trials and the pipeline that ran each, by item.
    done: Vec<Option<(Trial, usize)>>,
    /// `(item, pipeline)` given back to the queue.
    requeued: Vec<(usize, usize)>,
    progress: &'a mut Progress,
}

/// Runs every trial over the pipelines (`sups`, `pipes`), as the local workers do, a lost
/// pipeline's unfinished trial going back to the queue. The trials in the items' order and
/// where they ran.
async fn trials(
    sups: &mut [Supervisor],
    pipes: &mut [Pipeline],
    args: &EvalArgs,
    combos: &[Combination],
    feeds: &[Feeds],
    progress: &mut Progress,
) -> Result<(Vec<Trial>, Record), Stop> {
    let items: Vec<Item> = (0..combos.len())
        .flat_map(|c| (0..args.trials).map(move |i| (c, i)))
        .collect();
    let queue = RefCell::new(Queue {
        pending: (0..items.len()).collect(),
        in_flight: 0,
        done: (0..items.len()).map(|_| None).collect(),
        requeued: Vec::new(),
        progress,
    });
    let names: Vec<String> = pipes.iter().map(|p| p.name.clone()).collect();
    let runs = sups
        .iter_mut()
        .zip(feeds)
        .enumerate()
        .map(|(k, (sup, feed))| {
            run_pipeline(k, &names[k], sup, feed, args, combos, &items, &queue)
        });
    let ends = futures::future::join_all(runs).await;
    let mut interrupted = None;
    for (p, end) in pipes.iter_mut().zip(ends) {
        match end {
            Ok(()) => {}
            Err(Stop::Interrupted(sig)) => interrupted = Some(sig),
            Err(stop) => p.lost = Some(describe(&stop)),
        }
    }
    if let Some(sig) = interrupted {
        return Err(Stop::Interrupted(sig));
    }
    let q = queue.into_inner();
    let name_of = |c: usize| combos[c].to_string();
    let missing = q.done.iter().filter(|d| d.is_none()).count();
    if missing > 0 {
        let why: Vec<String> = pipes
            .iter()
            .filter_map(|p| p.lost.as_ref().map(|l| format!("{}: {l}", p.name)))
            .collect();
        return Err(Stop::Error(anyhow!(
            "every pipeline was lost, {missing} of {} trials not run: {}",
            items.len(),
            why.join("; ")
        )));
    }
    let mut record = Record::default();
    for (index, k) in q.requeued {
        let (c, i) = items[index];
        record.requeued.push((name_of(c), i, pipes[k].name.clone()));
    }
    let mut out = Vec::with_capacity(items.len());
    for (index, done) in q.done.into_iter().enumerate() {
        let (trial, k) = done.expect("checked above");
        let (c, i) = items[index];
        pipes[k].trials_run += 1;
        record.ran_on.push((name_of(c), i, pipes[k].name.clone()));
        out.push(trial);
    }
    Ok((out, record))
}

/// Pipeline `k` (`name`): takes the next item until none is left and none is in flight on
/// another pipeline (a lost pipeline's trial comes back to the queue). A lost pipeline gives
/// its item back and returns why.
#[allow(clippy::too_many_arguments)]
async fn run_pipeline(
    k: usize,
    name: &str,
    sup: &mut Supervisor,
    feed: &Feeds,
    args: &EvalArgs,
    combos: &[Combination],
    items: &[Item],
    queue: &RefCell<Queue<'_>>,
) -> Result<(), Stop> {
    let worker_name = format!("{name}: ");
    let mut current: Option<usize> = None;
    loop {
        let next = {
            let mut q = queue.borrow_mut();
            match q.pending.pop_front() {
                Some(index) => {
                    q.in_flight += 1;
                    Some(index)
                }
                None if q.in_flight == 0 => return Ok(()),
                None => None,
            }
        };
        let Some(index) = next else {
            sup.pump_until(None, "a trial given back to the queue", |_| {
                let q = queue.borrow();
                !q.pending.is_empty() || q.in_flight == 0
            })
            .await
            .inspect_err(|stop| lost(sup, name, stop, None))?;
            continue;
        };
        let (c, i) = items[index];
        let label = queue.borrow().progress.label();
        sup.line(&format!(
            "lfd eval: {name} runs {} {} trial {}/{} (seed {})",
            args.experiment.name(),
            combos[c],
            i + 1,
            args.trials,
            args.seed + i
        ));
        let t0 = Instant::now();
        let result = async {
            if current != Some(c) {
                current = None;
                set_combination(sup, &combos[c]).await?;
                current = Some(c);
            }
            let trial = run_trial(sup, feed, args, &combos[c], i, &worker_name, &label).await?;
            if trial.outcome == "Aborted" {
                // Only a simulator started again mid-trial aborts a trial of the evaluation:
                // the pipeline's services were restarted (its policy server without the
                // models).
                return Err(Stop::Error(anyhow!(
                    "its simulator was started again during the trial ({})",
                    trial.reason
                )));
            }
            Ok(trial)
        }
        .await;
        let mut q = queue.borrow_mut();
        q.in_flight -= 1;
        match result {
            Ok(trial) => {
                q.done[index] = Some((trial, k));
                q.progress.done(args.experiment, t0.elapsed());
            }
            Err(stop) => {
                q.pending.push_front(index);
                q.requeued.push((index, k));
                drop(q);
                let what = format!("{} trial {}/{}", combos[c], i + 1, args.trials);
                lost(sup, name, &stop, Some(&what));
                return Err(stop);
            }
        }
    }
}

/// Says that pipeline `name` is lost (and `trial`, if any, goes back to the queue).
fn lost(sup: &mut Supervisor, name: &str, stop: &Stop, trial: Option<&str>) {
    if matches!(stop, Stop::Interrupted(_)) {
        return;
    }
    let host = name.rsplit_once("-w").map_or(name, |(h, _)| h);
    sup.line(&format!(
        "lfd eval: worker host `{host}` lost (pipeline {name}): {}{}",
        describe(stop),
        match trial {
            Some(t) => format!("; {t} goes back to the queue for the other pipelines"),
            None => String::new(),
        }
    ));
}
