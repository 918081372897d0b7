//! Episodes and queries: a reset from a seed, the wait for the simulator's `ended` status,
//! the episode-control and policy-control queries, and subscribers under the run's prefix.
//!
//! Not the episode loop of `lfd run` nor the evaluation's trials, which call it.

use super::subscribe;
use super::{Fifo, Stop, Supervisor};
use anyhow::{Result, anyhow};
use lfd_msg::sim::{
    EpisodeAction, EpisodePhase, EpisodeReply, EpisodeRequest, EpisodeStatus, OutcomeClass,
};
use lfd_msg::topics;
use lfd_msg::{ClockKind, Header};
use std::time::{Duration, Instant};

/// One episode run by [`Supervisor::episode`].
#[derive(Debug)]
pub(crate) struct EpisodeRun {
    /// The reset's reply (its status is stamped with the episode's start).
    pub reset: EpisodeReply,
    /// The `ended` status.
    pub end: EpisodeStatus,
    /// The reply to the request sent after the reset, if any.
    pub after_reset: Option<EpisodeReply>,
}

pub(crate) fn outcome_name(o: Option<OutcomeClass>) -> &'static str {
    match o {
        Some(OutcomeClass::Success) => "Success",
        Some(OutcomeClass::SuccessTouch) => "SuccessTouch",
        Some(OutcomeClass::Failure) => "Failure",
        Some(OutcomeClass::Timeout) => "Timeout",
        Some(OutcomeClass::Aborted) => "Aborted",
        None => "-",
    }
}

impl Supervisor {
    pub(super) async fn reset(&mut self, seed: u64) -> Result<EpisodeReply, Stop> {
        let mut req = EpisodeRequest::new(
            Header::new("lfd-run", 0, lfd_msg::wall_clock_ns(), ClockKind::Wall),
            EpisodeAction::Reset,
        );
        req.seed = Some(seed);
        self.episode_request(&req).await
    }

    /// Sends `req` to the simulator's episode control and returns its reply; a refusal is an
    /// error with the simulator's reason.
    pub(crate) async fn episode_request(
        &mut self,
        req: &EpisodeRequest,
    ) -> Result<EpisodeReply, Stop> {
        let key = topics::SIM_EPISODE_CONTROL
            .key(&self.prefix, &[])
            .map_err(anyhow::Error::from)?;
        self.query(
            key,
            lfd_msg::encode(req).map_err(anyhow::Error::from)?,
            "the simulator",
        )
        .await
    }

    /// Sends `req` to the policy server's control queryable and returns its reply.
    pub(crate) async fn policy_request(
        &mut self,
        req: &lfd_msg::policy::PolicyRequest,
    ) -> Result<lfd_msg::policy::PolicyReply, Stop> {
        let key = topics::POLICY_CONTROL
            .key(&self.prefix, &[])
            .map_err(anyhow::Error::from)?;
        self.query(
            key,
            lfd_msg::encode(req).map_err(anyhow::Error::from)?,
            "the policy server",
        )
        .await
    }

    /// One query on `key` with `payload`; the first reply decoded as `R`. `who` names the
    /// service in errors.
    pub(super) async fn query<R: lfd_msg::Message>(
        &mut self,
        key: String,
        payload: Vec<u8>,
        who: &str,
    ) -> Result<R, Stop> {
        let replies = self
            .session
            .get(key.clone())
            .payload(payload)
            .timeout(Duration::from_secs(20))
            .await
            .map_err(|e| anyhow!("querying {key}: {e}"))?;
        let reply = tokio::time::timeout(Duration::from_secs(25), replies.recv_async())
            .await
            .map_err(|_| anyhow!("no reply from {key} within 25 s"))?
            .map_err(|_| anyhow!("no reply from {key} (is {who} running?)"))?;
        match reply.result() {
            Ok(sample) => Ok(lfd_msg::decode::<R>(&sample.payload().to_bytes())
                .map_err(|e| anyhow!("the reply of {key}: {e}"))?),
            Err(e) => Err(Stop::Error(anyhow!(
                "{who} refused the request on {key}: {}",
                String::from_utf8_lossy(&e.payload().to_bytes())
            ))),
        }
    }

    /// A subscriber of `topic` (with `params`) under the run's key prefix.
    pub(crate) async fn subscriber<T>(
        &self,
        topic: lfd_msg::topics::Topic<T>,
        params: &[&str],
    ) -> Result<Fifo> {
        subscribe(&self.session, topic.key(&self.prefix, params)?).await
    }

    /// Runs one episode from `seed` to its end (`reset`, then the simulator's `ended`).
    /// `after_reset` is sent as soon as the reset is acknowledged (e.g. `move_receptacle`),
    /// and its reply returned; `each_pump` runs at every look at the bus while waiting.
    pub(crate) async fn episode(
        &mut self,
        seed: u64,
        timeout: Option<Duration>,
        after_reset: Option<&EpisodeRequest>,
        mut each_pump: impl FnMut(),
    ) -> Result<EpisodeRun, Stop> {
        self.clock = None;
        // The tick count restarts with the episode; the rate so far stays shown.
        self.rate = self.rate.map(|(_, _, r)| (Instant::now(), 0, r));
        let reply = self.reset(seed).await?;
        let number = reply.status.episode;
        let after = match after_reset {
            Some(req) => Some(self.episode_request(req).await?),
            None => None,
        };
        self.sim_restarted = false;
        self.robot_tick = None;
        let started = Instant::now();
        for w in &mut self.streams {
            w.watch.start(started);
        }
        let waited = self
            .pump_until(timeout, &format!("the end of episode {number}"), |s| {
                each_pump();
                s.sim_restarted
                    || s.statuses
                        .iter()
                        .any(|st| st.episode == number && st.phase == EpisodePhase::Ended)
            })
            .await;
        for w in &mut self.streams {
            w.watch.stop();
        }
        waited?;
        if std::mem::take(&mut self.sim_restarted) {
            // The new simulator (or driver) numbers its episodes from 1 again: the old
            // statuses go.
            self.statuses.clear();
            let mut end = reply.status.clone();
            end.phase = EpisodePhase::Ended;
            end.outcome = Some(OutcomeClass::Aborted);
            end.reason = std::mem::take(&mut self.restart_reason);
            return Ok(EpisodeRun {
                reset: reply,
                end,
                after_reset: after,
            });
        }
        let end = self
            .statuses
            .iter()
            .find(|st| st.episode == number && st.phase == EpisodePhase::Ended)
            .cloned()
            .expect("found above");
        Ok(EpisodeRun {
            reset: reply,
            end,
            after_reset: after,
        })
    }
}
