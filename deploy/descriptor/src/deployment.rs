//! A launch descriptor read and checked: [`Deployment::parse`] (serde, then the checks that
//! need the whole file, each error naming the file, the line and the fix), and what the
//! running side asks of it (which host runs here, a service's zenoh file, a relative path).
//!
//! It is not the running of a deployment (`lfd run --deploy`, in the `lfd` binary): nothing
//! here starts a process or opens a session.

use crate::descriptor::{Clock, Descriptor, Host, ZenohMode};
use crate::task::{CameraSource, Controller, RobotSource, Task, controller};
use anyhow::{Context, Result, anyhow, bail};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use toml::Spanned;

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

/// The key prefix of pipeline `k` of the worker host `host` (an evaluation descriptor's
/// pipelines run under `KEY_PREFIX/HOST-wK`).
pub fn pipeline_prefix(prefix: &str, host: &str, k: usize) -> String {
    format!("{prefix}/{host}-w{k}")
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
        let prefix = pipeline_prefix(&d.key_prefix, name, n - 1);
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
        let controller = controller(task, policy).map_err(|e| match &descriptor.policy {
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
