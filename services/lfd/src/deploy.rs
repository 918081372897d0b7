//! Launch descriptors: which services of a task run on which machine, with which arguments and
//! zenoh settings (`deploy/deployments/*.toml`, read by `lfd run --deploy FILE [--host NAME]`).
//!
//! A descriptor is TOML, read strictly: an unknown field, a missing one or a value of the wrong
//! type is an error naming the file, the line and the field; so are the checks that need the
//! whole file (a service that is not one of the task's, a service on two hosts or on none, no
//! supervising host, a client without a router to connect to, a zenoh file that does not
//! exist). `deploy/DEPLOY.md` documents the format; the files in `deploy/deployments/` are
//! examples, checked by the tests below.
//!
//! The descriptor says *what runs where*; how many episodes, from which seed, and the logs stay
//! flags of `lfd run` (the same deployment runs one episode or a thousand).

use crate::pipeline::StageFiles;
use crate::router::{Router, RouterArgs};
use crate::run::{
    CameraSource, Controller, DeployedNetwork, RobotSource, RunArgs, Spec, Stop, Supervisor, Task,
};
use anyhow::{Context, Result, anyhow, bail};
use lfd_bus::BusArgs;
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;
use toml::Spanned;

/// The clock of the simulator in a deployment.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Clock {
    /// A tick advances when its command arrives (the default).
    #[default]
    Lockstep,
    /// Wall-clock ticks, the watchdog holds the arm when commands stop.
    Realtime,
}

/// zenoh mode of a host's services.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ZenohMode {
    /// Peers talk directly (one machine, or a LAN without a router).
    #[default]
    Peer,
    /// Through a router (`connect` names it).
    Client,
}

/// A host's zenoh settings: those of its services and of the supervisor if it runs there.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ZenohSettings {
    /// `peer` (default) or `client`.
    #[serde(default)]
    pub mode: ZenohMode,
    /// Endpoints to listen on (peer mode; default: loopback, an ephemeral port).
    #[serde(default)]
    pub listen: Vec<String>,
    /// Endpoints to connect to: the router in client mode, other peers in peer mode.
    #[serde(default)]
    pub connect: Vec<String>,
    /// A zenoh JSON5 file (relative to the descriptor's directory), applied under the settings
    /// above.
    #[serde(default)]
    pub config: Option<Spanned<PathBuf>>,
}

/// A zenoh router run by a host (`lfd router`, in the host's `lfd run --deploy` process).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RouterSettings {
    /// Where it listens (at least one endpoint; give the addresses the other hosts reach).
    pub listen: Spanned<Vec<String>>,
    /// Other routers to connect to.
    #[serde(default)]
    pub connect: Vec<String>,
    /// A zenoh JSON5 file (relative to the descriptor's directory).
    #[serde(default)]
    pub config: Option<Spanned<PathBuf>>,
}

/// One machine's part.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Host {
    /// The task's services this host runs (`sim`, `vision`, `policy`, `expert`).
    #[serde(default)]
    pub services: Vec<Spanned<String>>,
    /// Whether the supervisor (episodes, outcomes, the other hosts' services watched through
    /// their liveliness and health) runs here. Exactly one host has it; with one host it is
    /// that one.
    #[serde(default)]
    pub supervisor: Option<Spanned<bool>>,
    /// The zenoh settings of this host's services and supervisor.
    #[serde(default)]
    pub zenoh: ZenohSettings,
    /// A zenoh router this host runs.
    #[serde(default)]
    pub router: Option<RouterSettings>,
    /// The stage files' directory on this host (the learned policy's models; default: the
    /// usual cache, see `lfd run --help`).
    #[serde(default)]
    pub cache: Option<PathBuf>,
    /// An evaluation's worker host (`lfd eval --deploy`): how many pipelines (every service
    /// of the task, under the key prefix `{key_prefix}/{host}-w{k}`) it runs for the
    /// evaluator host's trials. A descriptor with worker hosts places no `services`.
    #[serde(default)]
    pub workers: Option<Spanned<usize>>,
}

/// Per-service settings, whichever host runs the service.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServiceSettings {
    /// Arguments appended to the service's own (e.g. `["--camera-hz", "25"]` for `sim`).
    #[serde(default)]
    pub args: Vec<String>,
    /// The service's own zenoh JSON5 file (relative to the descriptor's directory), in place
    /// of its host's `zenoh.config`: e.g. its credentials in the secure profile
    /// (`deploy/make-credentials.sh`).
    #[serde(default)]
    pub zenoh_config: Option<Spanned<PathBuf>>,
}

/// A launch descriptor, as read.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Descriptor {
    /// A name for messages.
    #[serde(default)]
    pub name: Option<String>,
    /// The task: `smoke`, `obstacle`, `peg-in-hole`, `wiping`.
    pub task: Task,
    /// The controller, as `lfd run --policy` (default: the task's).
    #[serde(default)]
    pub policy: Option<Spanned<String>>,
    /// The key prefix of every topic.
    #[serde(default = "default_prefix")]
    pub key_prefix: String,
    /// The simulator's clock (default lockstep; not with `robot = "external"`, whose driver
    /// keeps its own).
    #[serde(default)]
    pub clock: Option<Spanned<Clock>>,
    /// The robot, as `lfd run --robot`: `sim` (lfd-sim on the host that lists it; the default)
    /// or `external` (a driver speaking deploy/CONTRACT.md, started by someone else; no host
    /// lists `sim`, the supervising host waits for the driver).
    #[serde(default)]
    pub robot: RobotSource,
    /// With `robot = "external"`: the driver's name (`lfd run --robot-name`; default `sim`).
    #[serde(default = "default_robot_name")]
    pub robot_name: String,
    /// Peg-in-hole: the cameras, as `lfd run --cameras`: `sim` (the default) or `external`
    /// (camera drivers, or `camera_sources`).
    #[serde(default)]
    pub cameras: CameraSource,
    /// With `cameras = "external"`: devices lfd-vision reads itself, as `lfd run
    /// --camera-source` (`cam1=v4l2:/dev/video0`, ...), on the host that runs `vision`.
    #[serde(default)]
    pub camera_sources: Vec<String>,
    /// How long a service may be out of sight (liveliness lost, e.g. while a router restarts)
    /// before the supervisor counts it as dead (seconds). A local service that exits is
    /// reported at once.
    #[serde(default = "default_grace")]
    pub liveliness_grace_secs: f64,
    /// The machines, by name.
    pub hosts: BTreeMap<String, Host>,
    /// Per-service settings.
    #[serde(default)]
    pub services: BTreeMap<String, ServiceSettings>,
}

fn default_prefix() -> String {
    lfd_msg::topics::DEFAULT_PREFIX.to_owned()
}

fn default_robot_name() -> String {
    "sim".to_owned()
}

fn default_grace() -> f64 {
    15.0
}

/// A descriptor read and checked, with the file it came from.
#[derive(Debug, Clone)]
pub struct Deployment {
    /// The file.
    pub path: PathBuf,
    /// Its content.
    pub descriptor: Descriptor,
    /// The controller its `policy` gives.
    pub controller: Controller,
    /// The host of each service.
    pub host_of: BTreeMap<String, String>,
    /// The supervising host (an evaluation's evaluator host).
    pub supervisor: String,
    /// An evaluation's worker hosts and how many pipelines each runs, in name order (empty:
    /// an `lfd run` deployment).
    pub workers: Vec<(String, usize)>,
}

/// A 1-based line number of a byte offset in `text`.
fn line_of(text: &str, offset: usize) -> usize {
    text[..offset.min(text.len())].matches('\n').count() + 1
}

/// The service names of `task` with `controller`, in start order (without `sim` for an
/// external robot).
pub fn task_services(task: Task, controller: &Controller, robot: RobotSource) -> Vec<&'static str> {
    let control = match controller {
        Controller::Expert => "expert",
        Controller::Policy(_) => "policy",
    };
    let mut services = match task {
        Task::Smoke => vec!["vision", "sim"],
        Task::Obstacle | Task::Wiping => vec![control, "sim"],
        Task::PegInHole => vec!["vision", control, "sim"],
    };
    if robot == RobotSource::External {
        services.retain(|s| *s != "sim");
    }
    services
}

/// The worker hosts of an evaluation descriptor (hosts with `workers`), checked: at least one
/// pipeline each, no `services` anywhere, the learned policy in lockstep, host names that make
/// valid key prefixes, no shared `listen` endpoint between several sessions of one host.
fn check_workers(
    d: &Descriptor,
    controller: &Controller,
    file: &str,
    at: &dyn Fn(usize) -> String,
) -> Result<Vec<(String, usize)>> {
    let workers: Vec<(String, usize, usize)> = d
        .hosts
        .iter()
        .filter_map(|(name, h)| {
            h.workers
                .as_ref()
                .map(|w| (name.clone(), *w.get_ref(), w.span().start))
        })
        .collect();
    if workers.is_empty() {
        return Ok(Vec::new());
    }
    let (first, ..) = &workers[0];
    for (name, h) in &d.hosts {
        if let Some(s) = h.services.first() {
            bail!(
                "{}: hosts.{name}.services: this is an evaluation descriptor (host `{first}` has \
                 `workers`): each worker pipeline runs every service of the task on its worker \
                 host, so no host lists `services`",
                at(s.span().start)
            );
        }
    }
    if !matches!(controller, Controller::Policy(_)) {
        bail!(
            "{file}: an evaluation descriptor (host `{first}` has `workers`) evaluates the \
             learned policy: \
             give `policy` a combination such as \"im+cs\" (`lfd eval --policies` chooses the \
             ones evaluated), not \"expert\""
        );
    }
    if d.clock
        .as_ref()
        .is_some_and(|c| *c.get_ref() != Clock::Lockstep)
    {
        bail!(
            "{file}: an evaluation descriptor (host `{first}` has `workers`) runs in lockstep \
             (each trial \
             then depends only on its seed): remove `clock = \"realtime\"`"
        );
    }
    let total: usize = workers.iter().map(|w| w.1).sum();
    for (name, n, offset) in &workers {
        if *n == 0 {
            bail!(
                "{}: hosts.{name}.workers: 0 pipelines: give at least 1, or remove `workers` \
                 from a host that runs none",
                at(*offset)
            );
        }
        let prefix = crate::eval::hosts::pipeline_prefix(&d.key_prefix, name, n - 1);
        lfd_msg::topics::check_prefix(&prefix).map_err(|e| {
            anyhow!(
                "{}: hosts.{name}: the host's pipelines run under `{prefix}`, not a valid key \
                 prefix ({e}): rename the host",
                at(*offset)
            )
        })?;
    }
    if d.robot == RobotSource::External || d.cameras == CameraSource::External {
        bail!(
            "{file}: an evaluation descriptor (host `{first}` has `workers`) runs simulated \
             pipelines: remove `robot` and `cameras` (an external robot runs with `lfd run \
             --deploy`)"
        );
    }
    for (name, h) in &d.hosts {
        let sessions = match h.workers.as_ref() {
            Some(w) => *w.get_ref(),
            None if h.supervisor.as_ref().is_some_and(|s| *s.get_ref()) => total,
            None => 0,
        };
        if sessions > 1 && h.zenoh.mode == ZenohMode::Peer && !h.zenoh.listen.is_empty() {
            bail!(
                "{}: hosts.{name}.zenoh.listen: this host opens {sessions} zenoh sessions (one \
                 per pipeline) that cannot all listen on one endpoint: leave `listen` out (each \
                 listens on a loopback port of its own) or use a router (mode \"client\")",
                file
            );
        }
    }
    Ok(workers.into_iter().map(|(h, n, _)| (h, n)).collect())
}

impl Deployment {
    /// Reads and checks the descriptor at `path`.
    pub fn load(path: &Path) -> Result<Deployment> {
        let text = std::fs::read_to_string(path).with_context(|| {
            format!(
                "reading the launch descriptor {} (see deploy/deployments/ for examples)",
                path.display()
            )
        })?;
        Self::parse(path, &text)
    }

    /// Parses and checks `text`, read from `path` (for messages and relative paths).
    pub fn parse(path: &Path, text: &str) -> Result<Deployment> {
        let file = path.display();
        let descriptor: Descriptor =
            toml::from_str(text).map_err(|e| anyhow!("{file}: {}", e.to_string().trim_end()))?;
        let at = |offset: usize| format!("{file}:{}", line_of(text, offset));
        let task = descriptor.task;
        let policy = descriptor.policy.as_ref().map(|p| p.get_ref().as_str());
        let controller =
            crate::run::controller(task, policy).map_err(|e| match &descriptor.policy {
                Some(p) => anyhow!("{}: policy: {e:#}", at(p.span().start)),
                None => anyhow!("{file}: policy: {e:#}"),
            })?;
        if descriptor.hosts.is_empty() {
            bail!("{file}: no [hosts.NAME] table: a deployment runs on at least one host");
        }
        lfd_msg::topics::check_prefix(&descriptor.key_prefix)
            .map_err(|e| anyhow!("{file}: key_prefix: {e}"))?;
        if !(descriptor.liveliness_grace_secs.is_finite()
            && descriptor.liveliness_grace_secs >= 0.0)
        {
            bail!(
                "{file}: liveliness_grace_secs = {}: give a number of seconds >= 0",
                descriptor.liveliness_grace_secs
            );
        }
        if let (RobotSource::External, Some(clock)) = (descriptor.robot, &descriptor.clock) {
            bail!(
                "{}: clock: with robot = \"external\" the driver keeps its own clock (lockstep \
                 or real time, deploy/CONTRACT.md section 14): leave clock out",
                at(clock.span().start)
            );
        }
        let needed = task_services(task, &controller, descriptor.robot);
        let workers = check_workers(&descriptor, &controller, &file.to_string(), &at)?;
        let mut host_of: BTreeMap<String, String> = BTreeMap::new();
        for (host_name, host) in &descriptor.hosts {
            for s in &host.services {
                let name = s.get_ref();
                if !needed.contains(&name.as_str()) {
                    if name == "sim" && descriptor.robot == RobotSource::External {
                        bail!(
                            "{}: hosts.{host_name}.services: `sim` with robot = \"external\": \
                             the external driver is the robot, no host runs the simulator",
                            at(s.span().start)
                        );
                    }
                    bail!(
                        "{}: hosts.{host_name}.services: `{name}` is not a service of {} with \
                         this policy: its services are {}",
                        at(s.span().start),
                        task.name(),
                        needed.join(", ")
                    );
                }
                if let Some(other) = host_of.insert(name.clone(), host_name.clone()) {
                    bail!(
                        "{}: hosts.{host_name}.services: `{name}` is already on host \
                         `{other}`: a service runs on one host",
                        at(s.span().start)
                    );
                }
            }
            if host.zenoh.mode == ZenohMode::Client
                && host.zenoh.connect.is_empty()
                && host.zenoh.config.is_none()
            {
                bail!(
                    "{file}: hosts.{host_name}.zenoh: mode \"client\" needs `connect` (the \
                     router's endpoint, e.g. [\"tcp/10.0.0.1:7447\"]) or a `config` file"
                );
            }
            if host.zenoh.mode == ZenohMode::Client && !host.zenoh.listen.is_empty() {
                bail!(
                    "{file}: hosts.{host_name}.zenoh: a client does not listen: remove \
                     `listen` or use mode \"peer\""
                );
            }
            if let Some(r) = &host.router
                && r.listen.get_ref().is_empty()
            {
                bail!(
                    "{}: hosts.{host_name}.router.listen: give at least one endpoint the \
                     other hosts can reach (e.g. [\"tcp/10.0.0.1:7447\"])",
                    at(r.listen.span().start)
                );
            }
            let configs = [
                host.zenoh.config.as_ref().map(|c| ("zenoh.config", c)),
                host.router
                    .as_ref()
                    .and_then(|r| r.config.as_ref())
                    .map(|c| ("router.config", c)),
            ];
            for (field, c) in configs.into_iter().flatten() {
                let resolved = resolve(path, c.get_ref());
                if !resolved.is_file() {
                    bail!(
                        "{}: hosts.{host_name}.{field}: {} does not exist",
                        at(c.span().start),
                        resolved.display()
                    );
                }
            }
        }
        for name in needed.iter().filter(|_| workers.is_empty()) {
            if !host_of.contains_key(*name) {
                bail!(
                    "{file}: service `{name}` of {} is on no host: add it to one host's \
                     `services`",
                    task.name()
                );
            }
        }
        for (name, settings) in &descriptor.services {
            if !needed.contains(&name.as_str()) {
                bail!(
                    "{file}: [services.{name}]: `{name}` is not a service of {} with this \
                     policy: its services are {}",
                    task.name(),
                    needed.join(", ")
                );
            }
            if let Some(c) = &settings.zenoh_config {
                let resolved = resolve(path, c.get_ref());
                if !resolved.is_file() {
                    bail!(
                        "{}: services.{name}.zenoh_config: {} does not exist",
                        at(c.span().start),
                        resolved.display()
                    );
                }
            }
        }
        let supervisors: Vec<(&String, &Spanned<bool>)> = descriptor
            .hosts
            .iter()
            .filter_map(|(n, h)| {
                h.supervisor
                    .as_ref()
                    .filter(|s| *s.get_ref())
                    .map(|s| (n, s))
            })
            .collect();
        let supervisor = match supervisors.as_slice() {
            [(name, _)] => (*name).clone(),
            [] if descriptor.hosts.len() == 1 => {
                descriptor.hosts.keys().next().expect("one host").clone()
            }
            [] => bail!(
                "{file}: no host has `supervisor = true`: choose the host that runs the \
                 episodes (one of {})",
                descriptor
                    .hosts
                    .keys()
                    .cloned()
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
            [(first, _), (second, s), ..] => bail!(
                "{}: hosts.{second}.supervisor: host `{first}` supervises already: exactly one \
                 host has `supervisor = true`",
                at(s.span().start)
            ),
        };
        if let Some((_, n)) = workers.iter().find(|(h, _)| *h == supervisor) {
            bail!(
                "{file}: hosts.{supervisor}: the evaluator host (`supervisor = true`, or the only \
                 host) drives the trials and runs no pipeline (`workers = {n}`): give the \
                 pipelines to a worker host of their own (it may be the same machine under \
                 another host name) and `supervisor = true` to the evaluator"
            );
        }
        Ok(Deployment {
            path: path.to_path_buf(),
            controller,
            host_of,
            supervisor,
            descriptor,
            workers,
        })
    }

    /// The host `--host` names, else the only one, else the one named like this machine; the
    /// error lists the hosts.
    pub fn host(&self, name: Option<&str>) -> Result<(&str, &Host)> {
        let hosts = &self.descriptor.hosts;
        let names = || hosts.keys().cloned().collect::<Vec<_>>().join(", ");
        match name {
            Some(n) => hosts
                .get_key_value(n)
                .map(|(k, h)| (k.as_str(), h))
                .ok_or_else(|| {
                    anyhow!(
                        "--host {n}: {} has no host `{n}` (its hosts: {})",
                        self.path.display(),
                        names()
                    )
                }),
            None if hosts.len() == 1 => {
                let (k, h) = hosts.iter().next().expect("one host");
                Ok((k.as_str(), h))
            }
            None => {
                let here = this_hostname();
                match here.as_deref().and_then(|n| hosts.get_key_value(n)) {
                    Some((k, h)) => Ok((k.as_str(), h)),
                    None => bail!(
                        "{} describes several hosts ({}) and none is named like this machine \
                         ({}): say which part runs here with --host NAME",
                        self.path.display(),
                        names(),
                        here.as_deref().unwrap_or("hostname unknown")
                    ),
                }
            }
        }
    }

    /// The zenoh file of the service `name` on `host`: its `[services.NAME] zenoh_config`,
    /// else the host's `zenoh.config`, else none.
    pub fn zenoh_config_of(&self, host: &Host, name: &str) -> Option<PathBuf> {
        self.descriptor
            .services
            .get(name)
            .and_then(|s| s.zenoh_config.as_ref())
            .or(host.zenoh.config.as_ref())
            .map(|c| self.resolve(c.get_ref()))
    }

    /// Adds to `spec` (a service started on `host`) its `[services.NAME] args` and zenoh file.
    pub(crate) fn customise(&self, host: &Host, spec: &mut Spec) {
        if let Some(extra) = self.descriptor.services.get(spec.name) {
            spec.args.extend(extra.args.iter().cloned());
        }
        if let Some(config) = self.zenoh_config_of(host, spec.name) {
            spec.args
                .extend(["--zenoh-config".to_owned(), config.display().to_string()]);
        }
    }

    /// A path of the descriptor, relative to its directory.
    pub fn resolve(&self, p: &Path) -> PathBuf {
        resolve(&self.path, p)
    }
}

/// This machine's host name (`/proc/sys/kernel/hostname`).
fn this_hostname() -> Option<String> {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .map(|s| s.trim().to_owned())
        .filter(|s| !s.is_empty())
}

fn resolve(descriptor: &Path, p: &Path) -> PathBuf {
    if p.is_absolute() {
        p.to_path_buf()
    } else {
        descriptor
            .parent()
            .unwrap_or_else(|| Path::new("."))
            .join(p)
    }
}

/// Runs this machine's part of the deployment `args.deploy` (`lfd run --deploy FILE
/// [--host NAME]`): the router if the host has one, its services, and the supervision of the
/// episodes if it is the supervising host; the exit code.
pub fn run(mut args: RunArgs) -> Result<ExitCode> {
    let path = args.deploy.clone().expect("called with --deploy");
    let dep = Deployment::load(&path)?;
    let (host_name, host) = dep.host(args.host.as_deref())?;
    let (host_name, host) = (host_name.to_owned(), host.clone());
    let d = dep.descriptor.clone();
    if !dep.workers.is_empty() && dep.supervisor == host_name {
        bail!(
            "host `{host_name}` is the evaluator of the evaluation descriptor {}: run `lfd eval \
             {} --deploy {} --host {host_name}` there (`lfd run --deploy` runs the parts of the \
             worker hosts, {}, and of a router host)",
            path.display(),
            d.task.name(),
            path.display(),
            dep.workers
                .iter()
                .map(|(h, _)| h.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    args.task = Some(d.task);
    args.robot = d.robot;
    args.robot_name = d.robot_name.clone();
    args.cameras = d.cameras;
    args.camera_sources = d.camera_sources.clone();
    if d.robot == RobotSource::External {
        // The driver keeps its own clock.
        (args.realtime, args.lockstep) = (false, false);
    } else {
        args.realtime = d.clock.as_ref().map(|c| *c.get_ref()) == Some(Clock::Realtime);
        args.lockstep = !args.realtime;
    }
    args.sup.bus.prefix = d.key_prefix.clone();
    let controller = dep.controller.clone();
    crate::run::check_devices(&args, &controller)
        .map_err(|e| anyhow!("{}: {e:#}", path.display()))?;
    let files = match (&controller, d.task.learned()) {
        (Controller::Policy(_), Some(task)) => Some(StageFiles::new(
            &crate::pipeline::cache_dir(host.cache.clone())?,
            task,
        )),
        _ => None,
    };
    let mut all = crate::run::specs(&args, &controller, files.as_ref());
    for spec in &mut all {
        dep.customise(&host, spec);
    }
    let (local, remote): (Vec<Spec>, Vec<Spec>) = all
        .into_iter()
        .partition(|s| dep.host_of.get(s.name) == Some(&host_name));
    if let (Some(files), true) = (&files, local.iter().any(|s| s.name == "policy")) {
        let mut needed = vec![&files.model];
        if d.task == Task::PegInHole {
            needed.push(&files.calibration);
        }
        for f in needed {
            if !f.is_file() {
                bail!(
                    "host `{host_name}` runs the policy but {} does not exist: run `lfd run {}` \
                     once on a machine with the simulator (it calibrates, records and trains \
                     into its cache) and copy the files here, or set `cache` of \
                     [hosts.{host_name}] in {}",
                    f.display(),
                    d.task.name(),
                    path.display()
                );
            }
        }
    }
    let supervising = dep.supervisor == host_name;
    let runtime = crate::runtime()?;
    runtime.block_on(async move {
        let who = format!("lfd run [{host_name}]");
        let router = match &host.router {
            Some(r) => Some(
                Router::open(
                    &RouterArgs {
                        listen: r.listen.get_ref().clone(),
                        connect: r.connect.clone(),
                        zenoh_config: r.config.as_ref().map(|c| dep.resolve(c.get_ref())),
                    },
                    &who,
                )
                .await?,
            ),
            None => None,
        };
        if let Some(n) = host.workers.as_ref().map(|w| *w.get_ref()) {
            let code = crate::eval::hosts::serve(&dep, &host_name, &host, n, &args).await;
            if let Some(router) = router {
                router.close().await;
            }
            return code;
        }
        if local.is_empty() && !supervising {
            let router = router.expect("a host with nothing to run is rejected by the checks");
            println!("{who}: this host runs the router only; stop it with Ctrl-C");
            router.serve(&who).await?;
            return Ok(ExitCode::SUCCESS);
        }
        let network = network(&dep, &host, &args.sup.bus, supervising, &remote)?;
        let connect = network.bus.connect.clone();
        let mut sup = Supervisor::open_with(&args.sup, &who, d.task == Task::Smoke, Some(network))
            .await
            .with_context(|| match host.zenoh.mode {
                ZenohMode::Client => format!(
                    "host `{host_name}` reaches the others through the router at {}: is \
                         it running (`lfd run --deploy {} --host ROUTER-HOST`, or `lfd \
                         router --listen ...`) and reachable from here?",
                    connect.join(", "),
                    path.display()
                ),
                ZenohMode::Peer => format!("host `{host_name}`'s zenoh session"),
            })?;
        let result = async {
            sup.check_bins(&local)?;
            let names: Vec<&str> = local.iter().map(|s| s.name).collect();
            sup.line(&format!(
                "{who}: {} of {}: this host runs {}{}",
                d.name.as_deref().unwrap_or("the deployment"),
                path.display(),
                if names.is_empty() {
                    "no service".to_owned()
                } else {
                    names.join(", ")
                },
                if supervising {
                    " and supervises the episodes"
                } else {
                    ""
                }
            ));
            if supervising {
                crate::run::supervise(&mut sup, &args, &controller, &local).await
            } else {
                for spec in &local {
                    let smoke_sim = d.task == Task::Smoke && spec.name == "sim";
                    sup.start(spec, smoke_sim, !smoke_sim).await?;
                }
                sup.line(&format!(
                    "{who}: {} running; the supervising host `{}` runs the episodes; stop \
                     this part with Ctrl-C",
                    names.join(", "),
                    dep.supervisor
                ));
                // This host restarts its own services; the supervising host sees them out of
                // sight for less than its grace.
                sup.max_restarts = args.restarts;
                match sup.pump_until(None, "Ctrl-C", |_| false).await {
                    Err(Stop::Interrupted(sig)) => {
                        sup.line(&format!("{who}: {sig}: stopping this host's services"));
                        Ok(())
                    }
                    other => other,
                }
            }
        }
        .await;
        let code = sup.finish(result).await;
        if let Some(router) = router {
            router.close().await;
        }
        Ok(code)
    })
}

/// The supervisor's session and the children's flags on `host` (the key prefix and the shared
/// memory from `sup_bus`, the supervisor's flags).
pub(crate) fn network(
    dep: &Deployment,
    host: &Host,
    sup_bus: &BusArgs,
    supervising: bool,
    remote: &[Spec],
) -> Result<DeployedNetwork> {
    let z = &host.zenoh;
    let config = z.config.as_ref().map(|c| dep.resolve(c.get_ref()));
    let mut bus = BusArgs {
        mode: Some(match z.mode {
            ZenohMode::Peer => lfd_bus::Mode::Peer,
            ZenohMode::Client => lfd_bus::Mode::Client,
        }),
        zenoh_config: config,
        listen: z.listen.clone(),
        connect: z.connect.clone(),
        prefix: sup_bus.prefix.clone(),
        shared_memory: sup_bus.shared_memory,
    };
    let mut child_bus = vec![
        "--zenoh-mode".to_owned(),
        bus.mode.expect("set above").as_str().to_owned(),
    ];
    // The children's `--zenoh-config` (the host's, or a service's own) is in their arguments
    // (`Deployment::zenoh_config_of`).
    match z.mode {
        ZenohMode::Client => {
            for c in &z.connect {
                child_bus.extend(["--connect".to_owned(), c.clone()]);
            }
        }
        ZenohMode::Peer => {
            // The children connect to this host's supervisor session (which listens on
            // loopback unless told where), and through it to the other peers.
            if bus.listen.is_empty() {
                bus.listen.push(lfd_bus::free_loopback_endpoint()?);
            }
            child_bus.extend(["--connect".to_owned(), bus.listen[0].clone()]);
        }
    }
    Ok(DeployedNetwork {
        bus,
        child_bus,
        grace: Duration::from_secs_f64(dep.descriptor.liveliness_grace_secs),
        remote: if supervising {
            remote.iter().map(|s| s.name.to_owned()).collect()
        } else {
            Vec::new()
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Deployment> {
        Deployment::parse(Path::new("deploy/deployments/test.toml"), text)
    }

    fn err(text: &str) -> String {
        format!("{:#}", parse(text).unwrap_err())
    }

    const THREE_HOSTS: &str = r#"
task = "peg-in-hole"
policy = "expert"

[hosts.router]
router = { listen = ["tcp/10.0.0.1:7447"] }

[hosts.camera-pc]
services = ["sim", "vision"]
zenoh = { mode = "client", connect = ["tcp/10.0.0.1:7447"] }

[hosts.brain]
services = ["expert"]
supervisor = true
zenoh = { mode = "client", connect = ["tcp/10.0.0.1:7447"] }

[services.sim]
args = ["--camera-hz", "25"]
"#;

    #[test]
    fn a_three_host_descriptor_places_each_service_and_the_supervisor() {
        let d = parse(THREE_HOSTS).unwrap();
        assert_eq!(d.controller, Controller::Expert);
        assert_eq!(d.supervisor, "brain");
        assert_eq!(d.host_of["sim"], "camera-pc");
        assert_eq!(d.host_of["vision"], "camera-pc");
        assert_eq!(d.host_of["expert"], "brain");
        assert_eq!(d.descriptor.services["sim"].args, ["--camera-hz", "25"]);
        // No clock given: lockstep, the default.
        assert!(d.descriptor.clock.is_none());
        assert_eq!(d.descriptor.key_prefix, "lfd");
        let (name, host) = d.host(Some("router")).unwrap();
        assert_eq!(name, "router");
        assert!(host.services.is_empty() && host.router.is_some());
        let e = format!("{:#}", d.host(None).unwrap_err());
        assert!(
            e.contains("--host NAME") && e.contains("brain, camera-pc, router"),
            "{e}"
        );
        let e = format!("{:#}", d.host(Some("nope")).unwrap_err());
        assert!(e.contains("no host `nope`"), "{e}");
    }

    #[test]
    fn an_unknown_field_is_an_error_naming_its_line_and_the_field() {
        let text = THREE_HOSTS.replace("supervisor = true", "supervisor = true\nservise = 1");
        let e = err(&text);
        assert!(e.contains("test.toml"), "{e}");
        assert!(e.contains("line 15"), "{e}");
        assert!(e.contains("unknown field `servise`"), "{e}");
    }

    #[test]
    fn a_wrong_type_or_an_unknown_task_is_an_error_naming_the_line() {
        let e = err(&THREE_HOSTS.replace("supervisor = true", "supervisor = \"yes\""));
        assert!(e.contains("line 14") && e.contains("bool"), "{e}");
        let e = err(&THREE_HOSTS.replace("peg-in-hole", "peg-in-a-hole"));
        assert!(e.contains("line 2") && e.contains("peg-in-a-hole"), "{e}");
    }

    #[test]
    fn the_whole_file_checks_name_the_line_and_the_fix() {
        let e = err(&THREE_HOSTS.replace("[\"expert\"]", "[\"expert\", \"sim\"]"));
        assert!(
            // Hosts are read in name order: brain's `sim` first, camera-pc's (line 9) second.
            e.contains("test.toml:9") && e.contains("`sim` is already on host `brain`"),
            "{e}"
        );
        let e = err(&THREE_HOSTS.replace("[\"sim\", \"vision\"]", "[\"sim\", \"camera\"]"));
        assert!(
            e.contains("test.toml:9") && e.contains("`camera` is not a service"),
            "{e}"
        );
        assert!(e.contains("vision, expert, sim"), "{e}");
        let e = err(&THREE_HOSTS.replace("[\"sim\", \"vision\"]", "[\"sim\"]"));
        assert!(e.contains("`vision` of peg-in-hole is on no host"), "{e}");
        let e = err(&THREE_HOSTS.replace("supervisor = true", ""));
        assert!(e.contains("no host has `supervisor = true`"), "{e}");
        let e = err(&THREE_HOSTS.replace("[hosts.router]", "[hosts.router]\nsupervisor = true"));
        assert!(e.contains("exactly one"), "{e}");
        let e = err(&THREE_HOSTS.replace(
            "zenoh = { mode = \"client\", connect = [\"tcp/10.0.0.1:7447\"] }\n\n[services",
            "zenoh = { mode = \"client\" }\n\n[services",
        ));
        assert!(
            e.contains("hosts.brain.zenoh") && e.contains("needs `connect`"),
            "{e}"
        );
        let e = err(&THREE_HOSTS.replace("listen = [\"tcp/10.0.0.1:7447\"]", "listen = []"));
        assert!(
            e.contains("test.toml:6") && e.contains("router.listen"),
            "{e}"
        );
        let e = err(&THREE_HOSTS.replace("policy = \"expert\"", "policy = \"im+gmr\""));
        assert!(e.contains("test.toml:3: policy"), "{e}");
        let e = err(&THREE_HOSTS.replace("[services.sim]", "[services.simulator]"));
        assert!(e.contains("[services.simulator]"), "{e}");
        let e = err(&THREE_HOSTS.replace(
            "router = { listen",
            "router = { config = \"zenoh/none.json5\", listen",
        ));
        assert!(
            e.contains("router.config") && e.contains("does not exist"),
            "{e}"
        );
    }

    const EVAL: &str = r#"
task = "obstacle"
policy = "im+cs"

[hosts.router]
router = { listen = ["tcp/10.0.0.1:7447"] }

[hosts.w1]
workers = 2
zenoh = { mode = "client", connect = ["tcp/10.0.0.1:7447"] }

[hosts.w2]
workers = 1
zenoh = { mode = "client", connect = ["tcp/10.0.0.1:7447"] }

[hosts.ev]
supervisor = true
zenoh = { mode = "client", connect = ["tcp/10.0.0.1:7447"] }
"#;

    #[test]
    fn an_evaluation_descriptor_names_its_worker_hosts_and_their_pipelines() {
        let d = parse(EVAL).unwrap();
        assert_eq!(d.supervisor, "ev");
        assert_eq!(d.workers, [("w1".to_owned(), 2), ("w2".to_owned(), 1)]);
        assert!(d.host_of.is_empty());
        assert!(parse(THREE_HOSTS).unwrap().workers.is_empty());
        assert_eq!(
            crate::eval::hosts::pipeline_prefix("lfd", "w1", 1),
            "lfd/w1-w1"
        );
    }

    #[test]
    fn the_evaluation_descriptor_checks_name_the_line_and_the_fix() {
        let e = err(&EVAL.replace("workers = 1", "workers = 1\nservices = [\"sim\"]"));
        assert!(
            e.contains("test.toml:14") && e.contains("no host lists `services`"),
            "{e}"
        );
        let e = err(&EVAL.replace("workers = 1", "workers = 0"));
        assert!(
            e.contains("test.toml:13") && e.contains("hosts.w2.workers: 0"),
            "{e}"
        );
        let e = err(&EVAL.replace("supervisor = true", "supervisor = true\nworkers = 1"));
        assert!(
            e.contains("hosts.ev") && e.contains("runs no pipeline"),
            "{e}"
        );
        let e = err(&EVAL.replace("policy = \"im+cs\"", "policy = \"expert\""));
        assert!(e.contains("evaluates the learned policy"), "{e}");
        let e = err(&EVAL.replace(
            "policy = \"im+cs\"",
            "policy = \"im+cs\"\nclock = \"realtime\"",
        ));
        assert!(e.contains("runs in lockstep"), "{e}");
        let e = err(&EVAL.replace("[hosts.w2]", "[hosts.\"w*2\"]"));
        assert!(e.contains("not a valid key prefix"), "{e}");
        let peer = EVAL.replace(
            "workers = 2\nzenoh = { mode = \"client\", connect = [\"tcp/10.0.0.1:7447\"] }",
            "workers = 2\nzenoh = { listen = [\"tcp/10.0.0.2:7447\"] }",
        );
        let e = err(&peer);
        assert!(
            e.contains("hosts.w1.zenoh.listen") && e.contains("2 zenoh sessions"),
            "{e}"
        );
    }

    #[test]
    fn one_host_supervises_by_default() {
        let d =
            parse("task = \"obstacle\"\n[hosts.here]\nservices = [\"policy\", \"sim\"]\n").unwrap();
        assert_eq!(d.supervisor, "here");
        assert!(matches!(d.controller, Controller::Policy(_)));
        assert_eq!(d.host(None).unwrap().0, "here");
    }

    #[test]
    fn an_external_robot_is_on_no_host_and_keeps_its_own_clock() {
        let text = "task = \"obstacle\"\nrobot = \"external\"\nrobot_name = \"panda\"\n\
                    [hosts.brain]\nservices = [\"policy\"]\n";
        let d = parse(text).unwrap();
        assert_eq!(d.descriptor.robot, RobotSource::External);
        assert_eq!(d.descriptor.robot_name, "panda");
        assert!(!d.host_of.contains_key("sim"));
        // `sim` on a host, or a clock, is an error naming the line and why.
        let e = err(&text.replace("[\"policy\"]", "[\"policy\", \"sim\"]"));
        assert!(
            e.contains("test.toml:5") && e.contains("no host runs the simulator"),
            "{e}"
        );
        let e = err(&text.replace("robot_name", "clock = \"realtime\"\nrobot_name"));
        assert!(
            e.contains("test.toml:3") && e.contains("keeps its own clock"),
            "{e}"
        );
        // Cameras are external only with peg-in-hole's services.
        let d = parse(
            "task = \"peg-in-hole\"\nrobot = \"external\"\ncameras = \"external\"\n\
             camera_sources = [\"cam1=v4l2:/dev/video0\"]\n[hosts.brain]\n\
             services = [\"vision\", \"policy\"]\n",
        )
        .unwrap();
        assert_eq!(d.descriptor.cameras, CameraSource::External);
        assert_eq!(d.descriptor.camera_sources, ["cam1=v4l2:/dev/video0"]);
    }

    #[test]
    fn the_committed_descriptors_are_valid() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../deploy/deployments");
        let mut n = 0;
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            let secure = path
                .file_name()
                .is_some_and(|n| n.to_string_lossy().starts_with("secure-"));
            // The secure descriptors name credentials made by deploy/make-credentials.sh:
            // checked below with freshly made ones.
            if path.extension().is_some_and(|e| e == "toml") && !secure {
                Deployment::load(&path).unwrap_or_else(|e| panic!("{e:#}"));
                n += 1;
            }
        }
        assert!(n >= 2, "{n} descriptors in {}", dir.display());
    }

    #[test]
    fn the_secure_descriptor_gives_each_service_its_credentials() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
        let tmp =
            std::env::temp_dir().join(format!("lfd-secure-descriptor-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&tmp);
        std::fs::create_dir_all(tmp.join("deployments")).unwrap();
        let made = std::process::Command::new(root.join("deploy/make-credentials.sh"))
            .arg(tmp.join("secrets"))
            .output()
            .unwrap();
        assert!(made.status.success(), "{made:?}");
        let name = "secure-one-machine.toml";
        let text = std::fs::read_to_string(root.join("deploy/deployments").join(name)).unwrap();
        let file = tmp.join("deployments").join(name);
        std::fs::write(&file, &text).unwrap();
        let d = Deployment::load(&file).unwrap_or_else(|e| panic!("{e:#}"));
        let (_, host) = d.host(None).unwrap();
        let secrets = tmp.join("deployments/../secrets");
        assert_eq!(
            d.zenoh_config_of(host, "sim"),
            Some(secrets.join("robot.json5"))
        );
        assert_eq!(
            d.zenoh_config_of(host, "expert"),
            Some(secrets.join("controller.json5"))
        );
        assert_eq!(host.zenoh.mode, ZenohMode::Client);
        let supervisor = host.zenoh.config.as_ref().map(|c| d.resolve(c.get_ref()));
        assert_eq!(supervisor, Some(secrets.join("supervisor.json5")));
        let router = host.router.as_ref().and_then(|r| r.config.as_ref());
        assert_eq!(
            router.map(|c| d.resolve(c.get_ref())),
            Some(secrets.join("router.json5"))
        );
        // Over three machines, on TLS: each service its role's file, each host the
        // supervisor's, the router its own.
        let name = "secure-three-machines.toml";
        let text = std::fs::read_to_string(root.join("deploy/deployments").join(name)).unwrap();
        assert!(text.contains("tls/10.0.0.1:7447") && !text.contains("tcp/"));
        let file = tmp.join("deployments").join(name);
        std::fs::write(&file, &text).unwrap();
        let d = Deployment::load(&file).unwrap_or_else(|e| panic!("{e:#}"));
        for (host, services) in [
            ("rig", &[("sim", "robot"), ("vision", "vision")][..]),
            ("brain", &[("policy", "controller")][..]),
        ] {
            let (_, h) = d.host(Some(host)).unwrap();
            assert_eq!(h.zenoh.mode, ZenohMode::Client);
            for (service, role) in services {
                assert_eq!(
                    d.zenoh_config_of(h, service),
                    Some(secrets.join(format!("{role}.json5"))),
                    "{host}: {service}"
                );
            }
            let supervisor = h.zenoh.config.as_ref().map(|c| d.resolve(c.get_ref()));
            assert_eq!(supervisor, Some(secrets.join("supervisor.json5")));
        }
        let (_, h) = d.host(Some("router")).unwrap();
        let router = h.router.as_ref().and_then(|r| r.config.as_ref());
        assert_eq!(
            router.map(|c| d.resolve(c.get_ref())),
            Some(secrets.join("router.json5"))
        );
        std::fs::remove_dir_all(&tmp).unwrap();
    }

    #[test]
    fn a_service_zenoh_config_replaces_the_host_one_and_must_exist() {
        let dir = std::env::temp_dir().join(format!("lfd-service-config-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("host.json5"), "{}").unwrap();
        std::fs::write(dir.join("sim.json5"), "{}").unwrap();
        let text = "task = \"obstacle\"\npolicy = \"expert\"\n[hosts.here]\nservices =                     [\"expert\", \"sim\"]\nzenoh = { config = \"host.json5\" }\n\
                    [services.sim]\nzenoh_config = \"sim.json5\"\n";
        let d = Deployment::parse(&dir.join("d.toml"), text).unwrap();
        let (_, host) = d.host(None).unwrap();
        assert_eq!(d.zenoh_config_of(host, "sim"), Some(dir.join("sim.json5")));
        assert_eq!(
            d.zenoh_config_of(host, "expert"),
            Some(dir.join("host.json5"))
        );
        let e = format!(
            "{:#}",
            Deployment::parse(
                &dir.join("d.toml"),
                &text.replace("sim.json5", "none.json5")
            )
            .unwrap_err()
        );
        assert!(
            e.contains("d.toml:7") && e.contains("services.sim.zenoh_config"),
            "{e}"
        );
        assert!(e.contains("none.json5 does not exist"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
