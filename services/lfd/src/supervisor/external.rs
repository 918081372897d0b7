//! Waiting for external devices (deploy/CONTRACT.md, section 14): a robot driver (its
//! liveliness, its `running` health with its states matched, an answer of its episode control)
//! and external cameras (lfd-vision has tracked a frame of each).
//!
//! Not the checks of the flags that ask for them (`lfd run`'s arguments).

use super::{Stop, Supervisor};
use anyhow::anyhow;
use lfd_msg::health::ServiceState;
use lfd_msg::sim::{EpisodeAction, EpisodeReply, EpisodeRequest};
use lfd_msg::topics;
use lfd_msg::{ClockKind, Header};
use std::time::{Duration, Instant};

impl Supervisor {
    /// Waits, up to `--external-timeout-secs`, for the external devices (`robot`: the
    /// driver's name; `camera_sources`: lfd-vision reads devices of its own): the robot
    /// driver (liveliness token, `running` health reporting `matched/robot/state`, an answer of
    /// the episode-control queryable to a `status` request) and the cameras (lfd-vision has tracked
    /// a frame of each). Says what is still missing every 5 s; the timeout's error lists it.
    pub(crate) async fn wait_external(
        &mut self,
        robot: Option<&str>,
        cameras: bool,
        camera_sources: bool,
        timeout: Duration,
    ) -> Result<(), Stop> {
        let deadline = Instant::now() + timeout;
        let prefix = self.prefix.clone();
        let mut what = Vec::new();
        if let Some(name) = robot {
            what.push(format!("the external robot driver `{name}`"));
        }
        if cameras {
            what.push(if !camera_sources {
                format!(
                    "external frames on {prefix}/camera/cam1/frame and {prefix}/camera/cam2/frame"
                )
            } else {
                "lfd-vision's frames from --camera-source".to_owned()
            });
        }
        let what = what.join(" and ");
        self.line(&format!(
            "{}: waiting for {what} (deploy/CONTRACT.md, section 14; at most {} s)",
            self.who,
            timeout.as_secs()
        ));
        let mut last_said = Instant::now();
        let mut queryable_ok = false;
        loop {
            self.pump()?;
            let mut missing: Vec<String> = Vec::new();
            if let Some(name) = robot {
                if !self.is_alive(name).await {
                    missing.push(format!("its liveliness token {prefix}/alive/{name}"));
                }
                match self.health.get(name) {
                    None => missing.push(format!("a health message on {prefix}/health/{name}")),
                    Some(h) if h.state != ServiceState::Running => missing.push(format!(
                        "health state `running` on {prefix}/health/{name} (it says `{}`)",
                        match h.state {
                            ServiceState::Starting => "starting",
                            ServiceState::Stopping => "stopping",
                            ServiceState::Running => "running",
                        }
                    )),
                    Some(h) => {
                        let counter = lfd_msg::health::matched_counter("robot/state");
                        if h.counters.get(&counter) != Some(&1.0) {
                            missing.push(format!(
                                "its {prefix}/robot/state publisher matched by the controller's \
                                 subscriber (health counter `{counter}` = 1)"
                            ));
                        }
                    }
                }
                if !queryable_ok {
                    queryable_ok = self.status_answered().await;
                    if !queryable_ok {
                        missing.push(format!(
                            "an answer of its episode-control queryable {prefix}/sim/episode/control \
                             to a `status` request"
                        ));
                    }
                }
            }
            if cameras {
                let vision = self.health.get("vision");
                for cam in ["cam1", "cam2"] {
                    let tracked = vision
                        .and_then(|h| h.counters.get(&format!("frames_tracked.{cam}")))
                        .copied()
                        .unwrap_or(0.0);
                    if tracked < 1.0 {
                        missing.push(format!("a frame of {cam} tracked by lfd-vision"));
                    }
                }
            }
            if missing.is_empty() {
                self.line(&format!("{}: {what}: connected", self.who));
                return Ok(());
            }
            if Instant::now() >= deadline {
                return Err(Stop::Error(anyhow!(
                    "{what} did not connect within {timeout:?} (--external-timeout-secs): missing {} \
                     (deploy/CONTRACT.md, section 14, says what a driver must do)",
                    missing.join("; ")
                )));
            }
            if last_said.elapsed() >= Duration::from_secs(5) {
                last_said = Instant::now();
                self.line(&format!(
                    "{}: waiting for {what} ({} s left): missing {}",
                    self.who,
                    deadline.saturating_duration_since(Instant::now()).as_secs(),
                    missing.join("; ")
                ));
            }
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
    }

    /// Whether the episode-control queryable answers a `status` request (with a reply that
    /// decodes as an `EpisodeReply`) within 2 s.
    pub(super) async fn status_answered(&self) -> bool {
        let Ok(key) = topics::SIM_EPISODE_CONTROL.key(&self.prefix, &[]) else {
            return false;
        };
        let req = EpisodeRequest::new(
            Header::new("lfd-run", 0, lfd_msg::wall_clock_ns(), ClockKind::Wall),
            EpisodeAction::Status,
        );
        let Ok(payload) = lfd_msg::encode(&req) else {
            return false;
        };
        let Ok(replies) = self
            .session
            .get(key)
            .payload(payload)
            .timeout(Duration::from_secs(2))
            .await
        else {
            return false;
        };
        match tokio::time::timeout(Duration::from_secs(3), replies.recv_async()).await {
            Ok(Ok(reply)) => reply
                .result()
                .ok()
                .is_some_and(|s| lfd_msg::decode::<EpisodeReply>(&s.payload().to_bytes()).is_ok()),
            _ => false,
        }
    }
}
