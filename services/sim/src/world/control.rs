//! Episode control of [`World`]: the requests of the episode-control queryable (reset,
//! move the receptacle, push, end, status), the end of an episode and its status messages.

use anyhow::Result;
use lfd_msg::ClockKind;
use lfd_msg::Header;
use lfd_msg::sim::{
    EpisodeAction, EpisodePhase, EpisodeReply, EpisodeRequest, EpisodeStatus, OutcomeClass,
};
use lfd_sim::episode::{Judge, Verdict, default_time_limit_secs};
use robot_sim::panda::Command;
use robot_sim::wire::TickFlags;
use std::time::Instant;

use super::{Episode, ScheduledPush, World};

impl World {
    fn status(&self, phase: EpisodePhase, header: Header) -> EpisodeStatus {
        let now = self.sim.data().time();
        match &self.episode {
            Some(ep) => EpisodeStatus {
                header,
                episode: ep.number,
                seed: ep.seed,
                scene: self.cfg.scene.name().to_owned(),
                phase,
                ticks: self.tick,
                time_secs: now - ep.start_time_secs,
                outcome: ep.ended.as_ref().map(|v| v.class),
                reason: ep
                    .ended
                    .as_ref()
                    .map(|v| v.reason.clone())
                    .unwrap_or_default(),
                metrics: ep
                    .judge
                    .as_ref()
                    .map(|j| j.metrics(&self.sim))
                    .unwrap_or_default(),
            },
            None => EpisodeStatus {
                header,
                episode: 0,
                seed: 0,
                scene: self.cfg.scene.name().to_owned(),
                phase: EpisodePhase::Started,
                ticks: self.tick,
                time_secs: 0.0,
                outcome: None,
                reason: "no episode yet".into(),
                metrics: Default::default(),
            },
        }
    }

    pub(super) fn end_episode(&mut self, verdict: Verdict) -> Result<()> {
        let Some(ep) = &mut self.episode else {
            return Ok(());
        };
        ep.settling = None;
        if ep.ended.is_some() {
            return Ok(());
        }
        tracing::info!(
            episode = ep.number,
            outcome = ?verdict.class,
            reason = %verdict.reason,
            ticks = self.tick,
            "episode ended"
        );
        ep.ended = Some(verdict);
        self.health.add("episodes_ended", 1.0);
        let status = self.status(EpisodePhase::Ended, self.header(&self.pubs.episode));
        self.rt.block_on(self.pubs.episode.put(&status))?;
        Ok(())
    }

    pub(super) fn handle_request(&mut self, req: &EpisodeRequest) -> Result<EpisodeReply, String> {
        let running = self.running();
        match req.action {
            EpisodeAction::Reset => {
                // The start first: a refused reset leaves the running episode alone.
                let seed = req.seed.unwrap_or(0);
                let posture = match (req.posture_rad, req.demonstration) {
                    (Some(_), Some(_)) => {
                        return Err(
                            "reset with both `posture_rad` and `demonstration`: give one".into(),
                        );
                    }
                    (Some(q), None) => Some(q),
                    (None, Some(index)) => Some(
                        robot_sim::episodes::demonstration_start_posture(
                            self.cfg.scene,
                            seed,
                            index,
                        )
                        .map_err(|e| {
                            format!("no start for demonstration {index} (seed {seed}): {e}")
                        })?,
                    ),
                    (None, None) => None,
                };
                if running {
                    self.end_episode(Verdict {
                        class: OutcomeClass::Aborted,
                        reason: "reset before an outcome".into(),
                    })
                    .map_err(|e| e.to_string())?;
                }
                let resume_ns =
                    self.sim_time_ns() + (self.cfg.control_period_secs * 1e9).round() as u64;
                self.sim
                    .reset(seed, posture)
                    .map_err(|e| format!("reset failed: {e}"))?;
                if let Some(target) = req.demonstration.and_then(|i| {
                    robot_sim::episodes::demonstration_receptacle_target(self.cfg.scene, seed, i)
                }) {
                    // Demonstrations cover the hole positions of the evaluation's moving trials.
                    self.sim
                        .set_carrier_target(target)
                        .map_err(|e| format!("demonstration receptacle target: {e}"))?;
                }
                let mujoco_ns = (self.sim.data().time() * 1e9).round() as u64;
                self.time_offset_ns = resume_ns.saturating_sub(mujoco_ns);
                self.command = Command::Hold;
                self.flags = TickFlags::default();
                self.tick = 0;
                self.last_command_at = Instant::now();
                let time_limit_secs = req
                    .time_limit_secs
                    .or_else(|| {
                        req.demonstration.and_then(|i| {
                            lfd_sim::episode::demonstration_time_limit_secs(self.cfg.scene, i)
                        })
                    })
                    .unwrap_or_else(|| default_time_limit_secs(self.cfg.scene));
                self.episodes_started += 1;
                self.episode = Some(Episode {
                    number: self.episodes_started,
                    seed,
                    start_time_secs: self.sim.data().time(),
                    time_limit_secs,
                    judge: Judge::new(&self.sim, time_limit_secs),
                    ended: None,
                    settling: None,
                    settle_secs: if req.demonstration.is_some() {
                        lfd_sim::episode::demonstration_settle_secs(self.cfg.scene)
                    } else {
                        0.0
                    },
                    push: None,
                });
                tracing::info!(episode = self.episodes_started, seed, "episode started");
                let status = self.status(EpisodePhase::Started, self.header(&self.pubs.episode));
                self.rt
                    .block_on(self.pubs.episode.put(&status))
                    .map_err(|e| e.to_string())?;
                Ok(self.reply(status))
            }
            EpisodeAction::MoveReceptacle => {
                let target = req.target_xy_metres.unwrap_or_default();
                self.sim
                    .set_carrier_target(target)
                    .map_err(|e| e.to_string())?;
                Ok(self.reply_now())
            }
            EpisodeAction::Push => {
                let push = ScheduledPush {
                    at_secs: req.at_secs.unwrap_or(0.0),
                    force_newtons: req.force_newtons.unwrap_or_default(),
                    torque_newton_metres: req.torque_newton_metres.unwrap_or_default(),
                    duration_secs: req.duration_secs.unwrap_or_default(),
                };
                match req.at_secs {
                    None => {
                        self.sim
                            .apply_wrench(
                                push.force_newtons,
                                push.torque_newton_metres,
                                push.duration_secs,
                            )
                            .map_err(|e| e.to_string())?;
                        self.health.add("pushes", 1.0);
                    }
                    Some(at) if !(at.is_finite() && at >= 0.0) => {
                        return Err(format!(
                            "push at_secs = {at}: must be a finite time >= 0 (seconds of the \
                             episode)"
                        ));
                    }
                    Some(_) => match self.episode.as_mut().filter(|e| e.ended.is_none()) {
                        Some(ep) => {
                            // Checked now: a push refused later would only be logged.
                            robot_sim::panda::check_push(
                                push.force_newtons,
                                push.torque_newton_metres,
                                push.duration_secs,
                            )
                            .map_err(|e| e.to_string())?;
                            ep.push = Some(push);
                        }
                        None => {
                            return Err("a push with at_secs needs a running episode: reset \
                                        first"
                                .into());
                        }
                    },
                }
                Ok(self.reply_now())
            }
            EpisodeAction::End => {
                if running {
                    self.end_episode(Verdict {
                        class: OutcomeClass::Aborted,
                        reason: "ended on request".into(),
                    })
                    .map_err(|e| e.to_string())?;
                }
                Ok(self.reply_now())
            }
            EpisodeAction::Status => Ok(self.reply_now()),
        }
    }

    fn reply_now(&self) -> EpisodeReply {
        let phase = if self.episode.as_ref().is_some_and(|e| e.ended.is_some()) {
            EpisodePhase::Ended
        } else {
            EpisodePhase::Started
        };
        let header = Header::new(
            self.cfg.source.clone(),
            0,
            self.sim_time_ns(),
            ClockKind::Sim,
        );
        self.reply(self.status(phase, header))
    }

    fn reply(&self, status: EpisodeStatus) -> EpisodeReply {
        EpisodeReply {
            header: self.reply_header(),
            status,
        }
    }
}

/// Whether a verdict is one of the success classes.
pub(super) fn is_success(v: &Verdict) -> bool {
    matches!(v.class, OutcomeClass::Success | OutcomeClass::SuccessTouch)
}
