//! The supervisor's look at the bus: taking in what arrived (episode statuses, the clock,
//! health, liveliness, the learner's progress), deciding which service is lost or dead (now,
//! or after its grace), and waiting on a condition while doing so.
//!
//! Not what is done about a dead child ([`super::process`]) nor the episodes
//! ([`super::episode`]).

use super::process::{kill_group, tail};
use super::{Stop, Supervisor};
use anyhow::anyhow;
use lfd_msg::health::Health;
use lfd_msg::health::ServiceState;
use lfd_msg::learner::LearnerProgress;
use lfd_msg::sim::{EpisodeStatus, SimClock};
use lfd_msg::topics;
use std::time::{Duration, Instant};
use zenoh::sample::SampleKind;

impl Supervisor {
    /// Takes in everything received, checks the children and the signals, shows the status.
    pub(super) fn pump(&mut self) -> Result<(), Stop> {
        if let Some(sig) = *self.interrupted.lock().expect("signal flag") {
            return Err(Stop::Interrupted(sig));
        }
        while let Ok(Some(s)) = self.episodes_sub.try_recv() {
            match lfd_msg::decode::<EpisodeStatus>(&s.payload().to_bytes()) {
                Ok(st) => self.statuses.push(st),
                Err(e) => self.line(&format!("lfd run: an undecodable episode status: {e}")),
            }
        }
        while let Ok(Some(s)) = self.progress_sub.try_recv() {
            match lfd_msg::decode::<LearnerProgress>(&s.payload().to_bytes()) {
                Ok(p) => self.progress = Some(p),
                Err(e) => self.line(&format!(
                    "{}: an undecodable learner progress: {e}",
                    self.who
                )),
            }
        }
        while let Ok(Some(s)) = self.clock_sub.try_recv() {
            if let Ok(c) = lfd_msg::decode::<SimClock>(&s.payload().to_bytes()) {
                self.clock = Some(c);
            }
        }
        while let Ok(Some(s)) = self.health_sub.try_recv() {
            if let Ok(h) = lfd_msg::decode::<Health>(&s.payload().to_bytes()) {
                if h.service == "lfd-run" {
                    continue; // this supervisor's own
                }
                // A simulator whose uptime went back was restarted (on another host: its own
                // `lfd run --deploy` restarts it): the episode it ran is lost.
                let restarted = self
                    .health
                    .get(&h.service)
                    .is_some_and(|old| uptime_went_back(old.uptime_secs, h.uptime_secs));
                if restarted && h.service == "sim" && self.remote.iter().any(|r| r == "sim") {
                    let who = self.who.clone();
                    self.line(&format!(
                        "{who}: sim (on another host) was restarted: {}",
                        "the episode it was running cannot be resumed"
                    ));
                    self.sim_restarted = true;
                    self.restart_reason = "the simulator died during the episode and was \
                                           restarted; a new simulator cannot resume it"
                        .into();
                } else if restarted && self.external_devices.contains(&h.service) {
                    let who = self.who.clone();
                    self.line(&format!(
                        "{who}: the external device `{}` restarted (its uptime went back to \
                         {:.1} s): the episode it was running cannot be resumed",
                        h.service, h.uptime_secs
                    ));
                    self.sim_restarted = true;
                    self.restart_reason = format!(
                        "the external robot driver `{}` restarted during the episode; it \
                         cannot resume it",
                        h.service
                    );
                }
                self.health.insert(h.service.clone(), h);
            }
        }
        while let Ok(Some(s)) = self.alive_sub.try_recv() {
            let Some(name) = s.key_expr().as_str().rsplit('/').next() else {
                continue;
            };
            let live_child = self
                .children
                .0
                .iter_mut()
                .find(|r| r.name == name && r.exited.is_none());
            if s.kind() == SampleKind::Delete {
                // A restarted child whose own token has not appeared yet: the token that went
                // away is its predecessor's.
                if live_child.is_some_and(|r| !r.seen_alive) {
                    continue;
                }
                self.lost_since
                    .entry(name.to_owned())
                    .or_insert_with(Instant::now);
                continue;
            }
            if let Some(r) = live_child {
                r.seen_alive = true;
            }
            if let Some(since) = self.lost_since.remove(name)
                && self.watched(name)
            {
                let external = self.external_devices.iter().any(|d| d == name);
                let text = format!(
                    "{}: {name} is back (out of sight for {:.2} s){}",
                    self.who,
                    since.elapsed().as_secs_f64(),
                    if external {
                        format!(
                            ", within the grace of {:.0} s: the run goes on",
                            self.external_grace.as_secs_f64()
                        )
                    } else {
                        String::new()
                    }
                );
                self.line(&text);
            }
        }
        // A local child whose token went away is reported at once if it exited, else after
        // the grace period (a router restart hides every token for a moment).
        let grace = self.grace;
        let external_grace = self.external_grace;
        let lost: Vec<String> =
            self.lost_since
                .iter()
                .filter(|(name, since)| {
                    let exited = self.children.0.iter_mut().any(|r| {
                        r.name == name.as_str() && matches!(r.child.try_wait(), Ok(Some(_)))
                    });
                    let limit = if self.external_devices.contains(name) {
                        external_grace
                    } else {
                        grace
                    };
                    exited || since.elapsed() >= limit
                })
                .map(|(name, _)| name.clone())
                .collect();
        for name in &lost {
            if self.remote.iter().any(|r| r == name) {
                let since = self.lost_since[name];
                let report = format!(
                    "{name} (on another host) lost its liveliness {:.1} s ago and did not come \
                     back: see that host's `lfd run --deploy` output and logs",
                    since.elapsed().as_secs_f64()
                );
                return Err(Stop::ChildDied(report));
            }
        }
        self.pump_smoke();
        self.pump_streams();
        // Children that exited.
        for i in 0..self.children.0.len() {
            let r = &mut self.children.0[i];
            if r.exited.is_some() {
                continue;
            }
            if let Ok(Some(status)) = r.child.try_wait() {
                r.exited = Some(status);
                if !(r.may_finish && status.success()) {
                    let why = match self.progress.as_ref().and_then(|p| p.error.as_ref()) {
                        Some(e) if r.name == "learner" => format!(" ({e})"),
                        _ => String::new(),
                    };
                    let report = format!(
                        "{} (pid {}) exited with {status}{why}; last lines of {}:\n{}",
                        r.name,
                        r.child.id(),
                        r.log.display(),
                        tail(&r.log, 15)
                    );
                    let spec = r.spec.clone();
                    self.died(spec, report)?;
                }
            }
        }
        if let Some(name) = lost.iter().find(|n| self.external_devices.contains(n)) {
            let since = self.lost_since[name];
            return Err(Stop::DeviceLost(format!(
                "the external device `{name}` lost its liveliness ({}/alive/{name}) {:.1} s ago \
                 and did not come back within the grace of {:.1} s (--external-grace-secs): it \
                 stopped, or its link dropped (the token goes after the zenoh lease, 1 s with \
                 the contract's settings)",
                self.prefix,
                since.elapsed().as_secs_f64(),
                self.external_grace.as_secs_f64()
            )));
        }
        for name in lost {
            if let Some(r) = self.children.0.iter_mut().find(|r| r.name == name) {
                if r.exited.is_some() {
                    continue;
                }
                if r.may_finish {
                    continue;
                }
                // Give the exit status a moment to show.
                std::thread::sleep(Duration::from_millis(100));
                let status = match r.child.try_wait() {
                    Ok(Some(s)) => {
                        r.exited = Some(s);
                        s.to_string()
                    }
                    _ => "still running (frozen or disconnected)".into(),
                };
                let report = format!(
                    "{} (pid {}) lost its liveliness; process: {status}; last lines of {}:\n{}",
                    r.name,
                    r.child.id(),
                    r.log.display(),
                    tail(&r.log, 15)
                );
                if r.exited.is_none() && self.max_restarts > 0 {
                    // Frozen or cut off: it is replaced, so it must not come back as well.
                    kill_group(r.child.id(), "KILL");
                    let _ = r.child.kill();
                    r.exited = r.child.wait().ok();
                }
                let spec = r.spec.clone();
                self.lost_since.remove(&name);
                self.died(spec, report)?;
            }
        }
        self.show_status();
        Ok(())
    }

    /// Pumps until `done` says so, at most `timeout` (`None`: no limit).
    pub(crate) async fn pump_until(
        &mut self,
        timeout: Option<Duration>,
        what: &str,
        mut done: impl FnMut(&mut Self) -> bool,
    ) -> Result<(), Stop> {
        let deadline = timeout.map(|t| Instant::now() + t);
        loop {
            self.pump()?;
            if !self.to_restart.is_empty() {
                self.restart_pending().await?;
            }
            if done(self) {
                return Ok(());
            }
            if deadline.is_some_and(|d| Instant::now() >= d) {
                return Err(Stop::Error(anyhow!(
                    "timed out after {:?} waiting for {what}",
                    timeout.unwrap_or_default()
                )));
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }

    /// Whether `name` is one of the services this supervisor watches (its children and, in a
    /// deployment, the other hosts' services).
    pub(super) fn watched(&self, name: &str) -> bool {
        self.remote.iter().any(|r| r == name)
            || self.external_devices.iter().any(|r| r == name)
            || self.children.0.iter().any(|r| r.name == name)
    }

    pub(super) async fn is_alive(&self, name: &str) -> bool {
        let Ok(key) = topics::ALIVE.key(&self.prefix, &[name]) else {
            return false;
        };
        let Ok(replies) = self.session.liveliness().get(key).await else {
            return false;
        };
        let mut alive = false;
        while let Ok(reply) = replies.recv_async().await {
            alive |= reply.result().is_ok();
        }
        alive
    }

    /// Waits until `name` is alive and its health says it is running.
    pub(crate) async fn wait_ready(&mut self, name: &str, timeout: Duration) -> Result<(), Stop> {
        let deadline = Instant::now() + timeout;
        loop {
            self.pump()?;
            let running = self
                .health
                .get(name)
                .is_some_and(|h| h.state == ServiceState::Running);
            if running && self.is_alive(name).await {
                return Ok(());
            }
            if Instant::now() >= deadline {
                return Err(Stop::Error(anyhow!(
                    "{name} did not come alive (liveliness and a `running` health) within \
                     {timeout:?}: see its log"
                )));
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    /// Waits until every (service, key) publisher reports a matched subscriber (messages
    /// published before a subscriber is known are lost).
    pub(crate) async fn wait_edges(
        &mut self,
        edges: &[(&'static str, &'static str)],
    ) -> Result<(), Stop> {
        let timeout = self.start_timeout;
        self.pump_until(
            Some(timeout),
            "the services to connect to each other",
            |sup| {
                edges.iter().all(|(service, key)| {
                    sup.health.get(*service).is_some_and(|h| {
                        h.counters.get(&lfd_msg::health::matched_counter(key)) == Some(&1.0)
                    })
                })
            },
        )
        .await
    }
}

/// Whether a service whose health said `old` seconds of uptime and now says `new` was
/// restarted (its uptime went back by more than half a second, more than the jitter of two
/// health messages).
pub(super) fn uptime_went_back(old: f64, new: f64) -> bool {
    new + 0.5 < old
}
