//! Stall watching while an episode runs (deploy/CONTRACT.md, section 11): the robot's states
//! and each camera's tracked frames, reported on the status line, in the output and in this
//! supervisor's own health (`health/lfd-run`).
//!
//! Not the stall arithmetic itself ([`crate::watch`]).

use super::subscribe;
use super::{Fifo, Supervisor};
use crate::watch::{StreamEvent, StreamWatch};
use anyhow::{Result, anyhow};
use lfd_deploy::Task;
use lfd_msg::health::{Health, ServiceState};
use lfd_msg::topics;
use lfd_msg::{ClockKind, Header};
use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// A stream watched for stalls: its subscriber, and its key below the prefix (the health
/// counters' suffix).
pub(super) struct Watched {
    pub(super) watch: StreamWatch,
    pub(super) sub: Fifo,
    pub(super) key: String,
    pub(super) robot: bool,
}

impl Supervisor {
    /// Watches the streams an episode lives on for stalls (deploy/CONTRACT.md, section 11):
    /// the robot's states (`robot_name`: whose) and, for peg-in-hole, each camera's frames as
    /// lfd-vision tracks them; silent for `periods` of their own period (at least 0.5 s) while
    /// an episode runs, they are reported on the status line, in the output and in this
    /// supervisor's health.
    pub(crate) async fn watch_streams(
        &mut self,
        task: Task,
        robot_name: &str,
        periods: f64,
    ) -> Result<()> {
        let state_key = topics::ROBOT_STATE.key(&self.prefix, &[])?;
        self.streams.push(Watched {
            watch: StreamWatch::new(format!("robot/state from `{robot_name}`"), periods),
            sub: subscribe(&self.session, state_key).await?,
            key: "robot/state".into(),
            robot: true,
        });
        if task == Task::PegInHole {
            for cam in ["cam1", "cam2"] {
                let key = topics::VISION_BLOBS.key(&self.prefix, &[cam])?;
                self.streams.push(Watched {
                    watch: StreamWatch::new(
                        format!("the frames of {cam} (as lfd-vision tracks them)"),
                        periods,
                    ),
                    sub: subscribe(&self.session, key).await?,
                    key: format!("vision/{cam}/blobs"),
                    robot: false,
                });
            }
        }
        Ok(())
    }

    /// Publishes this supervisor's health on `health/lfd-run` once a second: its state, and
    /// per watched stream `stalled/KEY` (1 while stalled), `stalls/KEY`, `silence_secs/KEY`
    /// and `longest_stall_secs/KEY`, KEY the stream's key below the prefix.
    pub(crate) async fn publish_own_health(&mut self) -> Result<()> {
        let key = topics::HEALTH.key(&self.prefix, &["lfd-run"])?;
        let publisher = self
            .session
            .declare_publisher(key.clone())
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .priority(zenoh::qos::Priority::Data)
            .await
            .map_err(|e| anyhow!("declaring the publisher {key}: {e}"))?;
        let counters = Arc::new(std::sync::Mutex::new(BTreeMap::new()));
        self.own_counters = Some(counters.clone());
        self.update_own_health();
        let started = Instant::now();
        self.own_health_task = Some(tokio::spawn(async move {
            let mut seq = 0;
            loop {
                let counters = counters.lock().unwrap_or_else(|p| p.into_inner()).clone();
                let health = Health {
                    header: Header::new("lfd-run", seq, lfd_msg::wall_clock_ns(), ClockKind::Wall),
                    service: "lfd-run".into(),
                    state: ServiceState::Running,
                    uptime_secs: started.elapsed().as_secs_f64(),
                    received: 0,
                    rejected: 0,
                    published: seq,
                    rejected_by_key: BTreeMap::new(),
                    recent_rejections: Vec::new(),
                    counters,
                };
                if let Ok(bytes) = lfd_msg::encode(&health) {
                    let _ = publisher.put(bytes).await;
                }
                seq += 1;
                tokio::time::sleep(Duration::from_secs(1)).await;
            }
        }));
        Ok(())
    }

    pub(super) fn update_own_health(&self) {
        let Some(counters) = &self.own_counters else {
            return;
        };
        let now = Instant::now();
        let mut c = counters.lock().unwrap_or_else(|p| p.into_inner());
        for w in &self.streams {
            let k = &w.key;
            c.insert(
                format!("stalled/{k}"),
                if w.watch.is_stalled() { 1.0 } else { 0.0 },
            );
            c.insert(format!("stalls/{k}"), w.watch.stalls as f64);
            c.insert(
                format!("silence_secs/{k}"),
                w.watch.silence(now).map_or(0.0, |d| d.as_secs_f64()),
            );
            c.insert(format!("longest_stall_secs/{k}"), w.watch.longest_secs);
        }
        c.insert(
            "external_out_of_sight".into(),
            self.external_devices
                .iter()
                .filter(|d| self.lost_since.contains_key(*d))
                .count() as f64,
        );
    }

    /// Takes in the watched streams' messages and reports their stalls and resumptions.
    pub(super) fn pump_streams(&mut self) {
        let now = Instant::now();
        let mut said = Vec::new();
        for w in &mut self.streams {
            while let Ok(Some(s)) = w.sub.try_recv() {
                if w.robot
                    && let Some((_, tick)) =
                        lfd_msg::robot::answerable_state(&s.payload().to_bytes())
                {
                    self.robot_tick = Some(tick);
                }
                if let Some(StreamEvent::Resumed { after }) = w.watch.arrived(now) {
                    said.push(format!(
                        "{} resumed after a stall of {:.2} s",
                        w.watch.what,
                        after.as_secs_f64()
                    ));
                }
            }
            if let Some(StreamEvent::Stalled {
                silent,
                threshold,
                period,
            }) = w.watch.check(now)
            {
                said.push(format!(
                    "{} stalled: nothing for {:.2} s (the stall threshold: {:.2} s, {:.0} periods \
                     of {:.1} ms, at least 0.5 s); liveliness and health can go on while a \
                     stream is stuck",
                    w.watch.what,
                    silent.as_secs_f64(),
                    threshold.as_secs_f64(),
                    threshold.as_secs_f64() / period.as_secs_f64().max(1e-9),
                    period.as_secs_f64() * 1e3
                ));
            }
        }
        for text in said {
            let who = self.who.clone();
            self.line(&format!("{who}: {text}"));
        }
        self.update_own_health();
    }
}
