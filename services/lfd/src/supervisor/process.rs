//! The children: starting a service binary in a process group of its own with its output in a
//! log file, stopping them (SIGTERM to each group, then SIGKILL), the guard that kills them on
//! unwinding, and a dead child's restart or report.
//!
//! Not the watching of them on the bus ([`super::pump`] decides that a child is lost).

use super::{Spec, Stop, Supervisor};
use anyhow::anyhow;
use anyhow::{Context, Result, bail};
use std::collections::BTreeMap;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// A started service.
#[derive(Debug)]
pub(super) struct Running {
    pub(super) name: &'static str,
    /// What it was started with (to restart it).
    pub(super) spec: Spec,
    pub(super) child: Child,
    pub(super) log: PathBuf,
    /// An exit with success is the normal end (the smoke simulator after its frames).
    pub(super) may_finish: bool,
    pub(super) exited: Option<ExitStatus>,
    /// Whether its liveliness token has been seen since it was started: until then a token
    /// of its name that goes away is a previous incarnation's (a killed child's token is
    /// reported gone when its session is dropped, which can come after the restart).
    pub(super) seen_alive: bool,
}

/// The children; every one still running is SIGKILLed (its process group) on drop.
#[derive(Debug, Default)]
pub(super) struct Children(pub(super) Vec<Running>);

pub(super) fn kill_group(pid: u32, signal: &str) {
    // Each child leads its own process group (pgid = pid): signal the group.
    let _ = Command::new("kill")
        .args(["-s", signal, "--", &format!("-{pid}")])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status();
}

impl Children {
    /// SIGTERM to each, wait up to `timeout`, then SIGKILL; returns once all are reaped.
    pub(super) fn stop(&mut self, timeout: Duration, quiet: bool, who: &str) {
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
pub(super) fn tail(path: &Path, lines: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let all: Vec<&str> = text.lines().collect();
    all[all.len().saturating_sub(lines)..].join("\n")
}

impl Supervisor {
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

    /// A child died (`report` says how): queued for a restart while it has restarts left,
    /// else the run stops with the report.
    pub(super) fn died(&mut self, spec: Spec, report: String) -> Result<(), Stop> {
        let done = self.restarts.get(spec.name).copied().unwrap_or(0);
        let Some(attempt) = restart_attempt(done, self.max_restarts) else {
            return Err(Stop::ChildDied(stop_report(
                report,
                done,
                self.max_restarts,
            )));
        };
        let who = self.who.clone();
        self.line(&format!(
            "{who}: a service died: {report}\n{who}: restarting {} (restart {attempt} of {})",
            spec.name, self.max_restarts
        ));
        self.restarts.insert(spec.name, attempt);
        self.lost_since.remove(spec.name);
        if !self.to_restart.iter().any(|s| s.name == spec.name) {
            self.to_restart.push(spec);
        }
        Ok(())
    }

    /// Starts again the children that died, waits until each is running and the episodes'
    /// edges are connected again.
    pub(super) async fn restart_pending(&mut self) -> Result<(), Stop> {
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
        restart_summary(&self.restarts)
    }
}

/// The restart of a child that died after `done` restarts, `max` allowed: its number (from
/// 1), or `None` when the run is to stop.
pub(super) fn restart_attempt(done: u32, max: u32) -> Option<u32> {
    (done < max).then_some(done + 1)
}

/// What the run stops with when a child that died is not restarted: its `report`, and how
/// many restarts it had if it had any allowed.
pub(super) fn stop_report(report: String, done: u32, max: u32) -> String {
    if max > 0 {
        format!("{report}\n(restarted {done} time(s) already, --restarts {max})")
    } else {
        report
    }
}

/// The restarts per service, `policy 1, sim 1` (empty if none).
pub(super) fn restart_summary(restarts: &BTreeMap<&'static str, u32>) -> String {
    restarts
        .iter()
        .map(|(name, n)| format!("{name} {n}"))
        .collect::<Vec<_>>()
        .join(", ")
}
