//! The topic contract: every key expression with its message type, quality of service,
//! publisher and rate, declared together in one place. `deploy/CONTRACT.md` documents the same
//! table for people (and a test checks that the two agree).
//!
//! Every key starts with a configurable prefix (default [`DEFAULT_PREFIX`]) so that several
//! systems can share one zenoh network. Placeholders in a pattern (`{camera}`, `{service}`)
//! are filled with names checked by [`crate::check_name`].

use crate::camera::Frame;
use crate::codec::Message;
use crate::health::Health;
use crate::learner::{LearnerProgress, ModelUpdate};
use crate::policy::{PolicyOutput, PolicyReply, PolicyRequest};
use crate::robot::{RobotCommand, RobotState};
use crate::sim::{EpisodeReply, EpisodeRequest, EpisodeStatus, SceneTruth, SimClock};
use crate::vision::{BlobObservation, GroundTruthPixels, PixelState};
use std::marker::PhantomData;

/// The default root of every key.
pub const DEFAULT_PREFIX: &str = "lfd";

/// How a topic is published.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Qos {
    /// Latest value matters: when the link is congested older samples are dropped
    /// (zenoh `CongestionControl::Drop`, priority `DataLow`). Real-time camera frames.
    Latest,
    /// Every message matters: the publisher blocks rather than drop (`Block`, priority `Data`,
    /// express: sent at once, not batched).
    Reliable,
    /// Commands: never dropped, sent ahead of data (`Block`, priority `InteractiveHigh`,
    /// express: no batching delay).
    Command,
}

impl Qos {
    /// The contract document's name.
    pub fn name(self) -> &'static str {
        match self {
            Qos::Latest => "latest (drop when congested, low priority)",
            Qos::Reliable => "reliable (block, data priority, express)",
            Qos::Command => "command (block, interactive-high priority, express)",
        }
    }
}

/// How a topic is used.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// Publish/subscribe.
    PubSub,
    /// A queryable: the payload of the query is the request type, the reply the answer type.
    Query,
    /// A liveliness token (no payload).
    Liveliness,
}

/// A typed topic: a key pattern and its message type.
#[derive(Debug)]
pub struct Topic<T> {
    /// Pattern below the prefix, e.g. `camera/{camera}/frame`.
    pub pattern: &'static str,
    /// Quality of service.
    pub qos: Qos,
    _message: PhantomData<fn() -> T>,
}

impl<T> Clone for Topic<T> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<T> Copy for Topic<T> {}

/// A key could not be built.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("cannot build the key of `{pattern}`: {reason}")]
pub struct KeyError {
    /// The pattern.
    pub pattern: &'static str,
    /// What was wrong.
    pub reason: String,
}

impl<T> Topic<T> {
    const fn new(pattern: &'static str, qos: Qos) -> Self {
        Topic {
            pattern,
            qos,
            _message: PhantomData,
        }
    }

    /// The same topic with another QoS (e.g. frames published reliably in lockstep).
    pub const fn with_qos(self, qos: Qos) -> Self {
        Topic::new(self.pattern, qos)
    }

    /// The placeholders of the pattern, in order (`["camera"]`).
    pub fn placeholders(&self) -> Vec<&'static str> {
        placeholders(self.pattern)
    }

    /// The key for `prefix` with the placeholders filled by `names`, in order. The prefix may
    /// have several `/`-separated parts, each a checked name.
    pub fn key(&self, prefix: &str, names: &[&str]) -> Result<String, KeyError> {
        fill(self.pattern, prefix, Some(names))
    }

    /// The key expression matching every instance (placeholders as `*`).
    pub fn wildcard(&self, prefix: &str) -> Result<String, KeyError> {
        fill(self.pattern, prefix, None)
    }
}

fn placeholders(pattern: &'static str) -> Vec<&'static str> {
    pattern
        .split('/')
        .filter_map(|p| p.strip_prefix('{').and_then(|p| p.strip_suffix('}')))
        .collect()
}

/// Checks a key prefix: one or more `/`-separated names.
pub fn check_prefix(prefix: &str) -> Result<(), String> {
    if prefix.is_empty() {
        return Err("the key prefix is empty".into());
    }
    for part in prefix.split('/') {
        crate::header::check_name("key prefix part", part)?;
    }
    Ok(())
}

fn fill(pattern: &'static str, prefix: &str, names: Option<&[&str]>) -> Result<String, KeyError> {
    let err = |reason: String| KeyError { pattern, reason };
    check_prefix(prefix).map_err(err)?;
    let wanted = placeholders(pattern);
    if let Some(names) = names
        && names.len() != wanted.len()
    {
        return Err(err(format!(
            "{} names given for the placeholders {wanted:?}",
            names.len()
        )));
    }
    let mut out = String::from(prefix);
    let mut i = 0;
    for part in pattern.split('/') {
        out.push('/');
        if let Some(ph) = part.strip_prefix('{').and_then(|p| p.strip_suffix('}')) {
            match names {
                Some(names) => {
                    crate::header::check_name(ph, names[i]).map_err(err)?;
                    out.push_str(names[i]);
                }
                None => out.push('*'),
            }
            i += 1;
        } else {
            out.push_str(part);
        }
    }
    Ok(out)
}

/// Robot state, every control tick: [`RobotState`].
pub const ROBOT_STATE: Topic<RobotState> = Topic::new("robot/state", Qos::Reliable);
/// Commands to the robot: [`RobotCommand`].
pub const ROBOT_COMMAND: Topic<RobotCommand> = Topic::new("robot/command", Qos::Command);
/// Camera frames: [`Frame`]. Real time: latest-only; lockstep: the simulator publishes
/// reliably (see the contract).
pub const CAMERA_FRAME: Topic<Frame> = Topic::new("camera/{camera}/frame", Qos::Latest);
/// Blob detections per frame: [`BlobObservation`].
pub const VISION_BLOBS: Topic<BlobObservation> = Topic::new("vision/{camera}/blobs", Qos::Reliable);
/// The two-camera pixel state: [`PixelState`].
pub const VISION_PIXEL_STATE: Topic<PixelState> = Topic::new("vision/pixel_state", Qos::Reliable);
/// Simulation clock, every control tick: [`SimClock`].
pub const SIM_CLOCK: Topic<SimClock> = Topic::new("sim/clock", Qos::Reliable);
/// Scene truth, every control tick (simulation only): [`SceneTruth`].
pub const SIM_TRUTH: Topic<SceneTruth> = Topic::new("sim/truth", Qos::Reliable);
/// Projected ground-truth pixels per frame (simulation only): [`GroundTruthPixels`].
pub const SIM_GROUND_TRUTH: Topic<GroundTruthPixels> =
    Topic::new("sim/{camera}/ground_truth", Qos::Reliable);
/// Episode start and end: [`EpisodeStatus`].
pub const SIM_EPISODE: Topic<EpisodeStatus> = Topic::new("sim/episode", Qos::Reliable);
/// Episode control queryable: [`EpisodeRequest`] in, [`EpisodeReply`] out.
pub const SIM_EPISODE_CONTROL: Topic<EpisodeRequest> =
    Topic::new("sim/episode/control", Qos::Command);
/// The policy server's fused and per-expert distributions, one per robot state:
/// [`PolicyOutput`].
pub const POLICY_OUTPUT: Topic<PolicyOutput> = Topic::new("policy/output", Qos::Reliable);
/// The policy server's control queryable: [`PolicyRequest`] in, [`PolicyReply`] out.
pub const POLICY_CONTROL: Topic<PolicyRequest> = Topic::new("policy/control", Qos::Command);
/// A new version of a model (`{model}`: a task name or `calibration`): [`ModelUpdate`].
pub const LEARNER_MODEL: Topic<ModelUpdate> = Topic::new("learner/model/{model}", Qos::Reliable);
/// Progress of the learner's jobs: [`LearnerProgress`].
pub const LEARNER_PROGRESS: Topic<LearnerProgress> = Topic::new("learner/progress", Qos::Reliable);
/// Service health, once a second: [`Health`].
pub const HEALTH: Topic<Health> = Topic::new("health/{service}", Qos::Reliable);
/// Liveliness token of each service (no payload).
pub const ALIVE: Topic<()> = Topic::new("alive/{service}", Qos::Reliable);

/// One row of the contract table.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TopicInfo {
    /// Pattern below the prefix.
    pub pattern: &'static str,
    /// Message type name (`-` for liveliness).
    pub message: &'static str,
    /// Reply type of a queryable.
    pub reply: Option<&'static str>,
    /// Publish/subscribe, query or liveliness.
    pub kind: Kind,
    /// Quality of service.
    pub qos: Qos,
    /// Who publishes it (or serves the query).
    pub publisher: &'static str,
    /// Who uses it.
    pub subscribers: &'static str,
    /// When it is published.
    pub rate: &'static str,
    /// Simulation only (a real set-up does not have it).
    pub sim_only: bool,
}

fn info<T: Message>(
    topic: Topic<T>,
    publisher: &'static str,
    subscribers: &'static str,
    rate: &'static str,
    sim_only: bool,
) -> TopicInfo {
    TopicInfo {
        pattern: topic.pattern,
        message: T::NAME,
        reply: None,
        kind: Kind::PubSub,
        qos: topic.qos,
        publisher,
        subscribers,
        rate,
        sim_only,
    }
}

/// Every topic of the contract, in the contract document's order.
pub fn all() -> Vec<TopicInfo> {
    vec![
        info(
            ROBOT_STATE,
            "lfd-sim (or a real robot driver)",
            "controllers (lfd-expert, lfd-policy), lfd-learner, recorders",
            "every control tick (50 Hz of simulated time by default)",
            false,
        ),
        info(
            ROBOT_COMMAND,
            "one controller (lfd-expert, lfd-policy)",
            "lfd-sim (or a real robot driver)",
            "one per robot state; in lockstep exactly one per tick",
            false,
        ),
        info(
            CAMERA_FRAME,
            "lfd-sim (or a real camera driver)",
            "lfd-vision, recorders",
            "every camera period (every control tick in peg-in-hole)",
            false,
        ),
        info(
            VISION_BLOBS,
            "lfd-vision",
            "tools, recorders",
            "one per frame",
            false,
        ),
        info(
            VISION_PIXEL_STATE,
            "lfd-vision",
            "peg-in-hole controllers, lfd-learner",
            "one per frame",
            false,
        ),
        info(
            SIM_CLOCK,
            "lfd-sim",
            "tools",
            "every control tick, before the robot state",
            true,
        ),
        info(
            SIM_TRUTH,
            "lfd-sim",
            "lfd-expert, evaluation",
            "every control tick, before the robot state",
            true,
        ),
        info(
            SIM_GROUND_TRUTH,
            "lfd-sim",
            "evaluation of the tracker",
            "one per frame, before the frame",
            true,
        ),
        info(
            SIM_EPISODE,
            "lfd-sim (or a robot driver that runs episodes)",
            "lfd run, controllers (reset on a new episode)",
            "at the start and at the end of each episode",
            false,
        ),
        TopicInfo {
            pattern: SIM_EPISODE_CONTROL.pattern,
            message: EpisodeRequest::NAME,
            reply: Some(EpisodeReply::NAME),
            kind: Kind::Query,
            qos: SIM_EPISODE_CONTROL.qos,
            publisher: "lfd-sim (or a robot driver that runs episodes; queryable)",
            subscribers: "lfd run, evaluation, tools",
            rate: "on request",
            sim_only: false,
        },
        info(
            POLICY_OUTPUT,
            "lfd-policy",
            "plots, debugging, evaluation, recorders",
            "one per robot state answered (with the command)",
            false,
        ),
        TopicInfo {
            pattern: POLICY_CONTROL.pattern,
            message: PolicyRequest::NAME,
            reply: Some(PolicyReply::NAME),
            kind: Kind::Query,
            qos: POLICY_CONTROL.qos,
            publisher: "lfd-policy (queryable)",
            subscribers: "lfd run, evaluation, tools",
            rate: "on request",
            sim_only: false,
        },
        info(
            LEARNER_MODEL,
            "lfd-learner",
            "lfd-policy",
            "when a model is written (calibration, training)",
            false,
        ),
        info(
            LEARNER_PROGRESS,
            "lfd-learner",
            "lfd (progress bars), tools",
            "a few per second while a job runs, one at its end",
            false,
        ),
        info(
            HEALTH,
            "every service",
            "lfd run, tools",
            "once a second, and once when stopping",
            false,
        ),
        TopicInfo {
            pattern: ALIVE.pattern,
            message: "-",
            reply: None,
            kind: Kind::Liveliness,
            qos: Qos::Reliable,
            publisher: "every service (liveliness token)",
            subscribers: "lfd run (liveliness subscriber)",
            rate: "while the service runs",
            sim_only: false,
        },
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_are_stable_and_names_are_checked() {
        assert_eq!(
            CAMERA_FRAME.key("lfd", &["cam1"]).unwrap(),
            "lfd/camera/cam1/frame"
        );
        assert_eq!(
            VISION_BLOBS.key("w/1", &["cam2"]).unwrap(),
            "w/1/vision/cam2/blobs"
        );
        assert_eq!(ROBOT_STATE.key("lfd", &[]).unwrap(), "lfd/robot/state");
        assert_eq!(CAMERA_FRAME.wildcard("lfd").unwrap(), "lfd/camera/*/frame");
        assert!(CAMERA_FRAME.key("lfd", &["a/b"]).is_err());
        assert!(CAMERA_FRAME.key("lfd", &["**"]).is_err());
        assert!(CAMERA_FRAME.key("lfd", &[]).is_err());
        assert!(ROBOT_STATE.key("l$d", &[]).is_err());
        assert!(ROBOT_STATE.key("", &[]).is_err());
    }

    #[test]
    fn every_pattern_is_listed_once() {
        let all = all();
        let mut patterns: Vec<_> = all.iter().map(|t| t.pattern).collect();
        patterns.sort();
        patterns.dedup();
        assert_eq!(patterns.len(), all.len());
    }
}
