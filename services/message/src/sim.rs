//! Simulation only: the simulation clock, privileged scene truth, episode status and episode
//! control. A real robot set-up has none of these; nothing that must also run on a real robot
//! may depend on them (the scripted experts and the evaluation do).

use crate::codec::{CodecError, Message, Validate, check_finite, check_key_name, check_len};
use crate::header::Header;
use crate::robot::N_JOINTS;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Longest free-text field (bytes).
pub const MAX_TEXT_BYTES: usize = 1024;
/// Most entries in a metrics map.
pub const MAX_METRICS: usize = 64;

/// The simulation clock, published at every control tick before the robot state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct SimClock {
    /// Common header (clock: sim; stamp: the simulation time).
    pub header: Header,
    /// Episode number, from 1 (0 before the first episode).
    pub episode: u64,
    /// Control tick within the episode (the robot state's tick).
    pub tick: u64,
    /// Simulation time since the episode started (nanoseconds).
    pub episode_time_ns: u64,
    /// Lockstep (a tick advances when its command arrives) or real time.
    pub lockstep: bool,
    /// Control period (nanoseconds of simulation time per tick).
    pub control_period_ns: u64,
    /// Camera period (nanoseconds of simulation time between frames; 0: no cameras).
    pub camera_period_ns: u64,
}

/// Privileged state of the scene (simulation only), at every control tick.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct SceneTruth {
    /// Common header (stamp: the simulation time, as the robot state of the same tick).
    pub header: Header,
    /// Scene name (`obstacle`, `peg_in_hole`, `wiping`).
    pub scene: String,
    /// Episode number.
    pub episode: u64,
    /// Control tick within the episode.
    pub tick: u64,
    /// Any contact between the arm (links, hand, peg) and the scene or itself, other than the
    /// peg with the receptacle or the board (obstacle: a collision).
    pub arm_collision: bool,
    /// Peg-in-hole: centre of the hole's rim (world, metres).
    #[serde(default)]
    pub rim_pos_metres: Option<[f64; 3]>,
    /// Peg-in-hole: the hole's axis, unit vector pointing out of the hole (world).
    #[serde(default)]
    pub rim_axis: Option<[f64; 3]>,
    /// Peg-in-hole: receptacle position (world, metres).
    #[serde(default)]
    pub receptacle_pos_metres: Option<[f64; 3]>,
    /// Peg-in-hole: receptacle orientation, quaternion `w, x, y, z`.
    #[serde(default)]
    pub receptacle_quat_wxyz: Option<[f64; 4]>,
    /// Peg-in-hole: carrier plate position (world, metres).
    #[serde(default)]
    pub carrier_pos_metres: Option<[f64; 3]>,
    /// Peg-in-hole: the points the cameras track, centre of the peg's red part (world, metres).
    #[serde(default)]
    pub peg_marker_metres: Option<[f64; 3]>,
    /// Peg-in-hole: centre of the tube's blue top (world, metres).
    #[serde(default)]
    pub tube_top_metres: Option<[f64; 3]>,
    /// Peg-in-hole: the peg touches the receptacle now.
    #[serde(default)]
    pub peg_touches_receptacle: Option<bool>,
    /// Wiping: normal force of the arm on the board (newtons).
    #[serde(default)]
    pub board_normal_force_newtons: Option<f64>,
}

/// Where an episode is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum EpisodePhase {
    /// Reset done; the first state of the episode follows.
    Started,
    /// Ended (see `outcome`).
    Ended,
}

/// The outcome classes of an ended episode (Table I of the paper for the peg-in-hole).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum OutcomeClass {
    /// Task done without touching what must not be touched.
    Success,
    /// Task done after a touch that displaced nothing (peg-in-hole).
    SuccessTouch,
    /// Failed (collision, receptacle displaced, stuck, ...: see `reason`).
    Failure,
    /// Time limit reached without success or failure.
    Timeout,
    /// Ended on request before an outcome (e.g. the run was stopped).
    Aborted,
}

/// Start and end of an episode, with its outcome.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct EpisodeStatus {
    /// Common header.
    pub header: Header,
    /// Episode number, from 1.
    pub episode: u64,
    /// Seed of the episode's start.
    pub seed: u64,
    /// Scene name.
    pub scene: String,
    /// Started or ended.
    pub phase: EpisodePhase,
    /// Ticks run so far.
    pub ticks: u64,
    /// Simulated time since the start (seconds).
    pub time_secs: f64,
    /// The outcome (ended episodes only).
    #[serde(default)]
    pub outcome: Option<OutcomeClass>,
    /// What decided the outcome, for a person.
    #[serde(default)]
    pub reason: String,
    /// Task metrics by name with units in the name (e.g. `final_position_error_metres`).
    #[serde(default)]
    pub metrics: BTreeMap<String, f64>,
}

/// A request to the simulator's episode-control queryable.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum EpisodeAction {
    /// End the current episode (if any) and start a new one from `seed`'s start posture or
    /// from `posture_rad`.
    Reset,
    /// Peg-in-hole: move the receptacle's carrier towards `target_xy_metres` (world x, y).
    MoveReceptacle,
    /// Push the hand with `force_newtons` and `torque_newton_metres` (world) for
    /// `duration_secs` of simulated time.
    Push,
    /// End the current episode now (outcome `aborted` unless one was decided).
    End,
    /// Report the current episode status without changing anything.
    Status,
}

/// Episode control request (the payload of a query on the control key).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct EpisodeRequest {
    /// Common header (wall clock).
    pub header: Header,
    /// What to do.
    pub action: EpisodeAction,
    /// Reset: seed of the start posture and of the scene's randomness.
    #[serde(default)]
    pub seed: Option<u64>,
    /// Reset: explicit start posture (radians), instead of the seed's.
    #[serde(default)]
    pub posture_rad: Option<[f64; N_JOINTS]>,
    /// Reset: time limit of the episode (seconds of simulated time; default per scene).
    #[serde(default)]
    pub time_limit_secs: Option<f64>,
    /// Reset: start where the scripted demonstrator's demonstration number `demonstration`
    /// (from 0) of a dataset starts, drawn from `seed` (peg-in-hole: every fifth from above
    /// the rim; obstacle: 0-7 far from the goal, then near it; wiping: 0 the cyclic start,
    /// the others recoveries). Null: an evaluation start.
    #[serde(default)]
    pub demonstration: Option<u32>,
    /// MoveReceptacle: target (world x, y, metres).
    #[serde(default)]
    pub target_xy_metres: Option<[f64; 2]>,
    /// Push: force (world, newtons).
    #[serde(default)]
    pub force_newtons: Option<[f64; 3]>,
    /// Push: torque (world, newton metres).
    #[serde(default)]
    pub torque_newton_metres: Option<[f64; 3]>,
    /// Push: duration (seconds of simulated time).
    #[serde(default)]
    pub duration_secs: Option<f64>,
    /// Push: when to apply it, in seconds of the running episode's simulated time (the
    /// clock's `episode_time_ns / 1e9`): the push starts with the first tick at or after it,
    /// so that a lockstep run pushes at the same tick every time. Null: at once. A scheduled
    /// push is dropped when its episode ends; a new one replaces it.
    #[serde(default)]
    pub at_secs: Option<f64>,
}

impl EpisodeRequest {
    /// A request with no parameters.
    pub fn new(header: Header, action: EpisodeAction) -> Self {
        EpisodeRequest {
            header,
            action,
            seed: None,
            posture_rad: None,
            time_limit_secs: None,
            demonstration: None,
            target_xy_metres: None,
            force_newtons: None,
            torque_newton_metres: None,
            duration_secs: None,
            at_secs: None,
        }
    }
}

/// The simulator's answer to an [`EpisodeRequest`] (a refused request is a query error whose
/// text says why).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct EpisodeReply {
    /// Common header.
    pub header: Header,
    /// The episode status after the request.
    pub status: EpisodeStatus,
}

impl Validate for SimClock {
    fn validate(&self) -> Result<(), CodecError> {
        self.header.validate("SimClock")?;
        if self.control_period_ns == 0 {
            return Err(CodecError::Invalid {
                type_name: "SimClock",
                reason: "control_period_ns is 0".into(),
            });
        }
        Ok(())
    }
}

impl Validate for SceneTruth {
    fn validate(&self) -> Result<(), CodecError> {
        const T: &str = "SceneTruth";
        self.header.validate(T)?;
        check_key_name(T, "scene", &self.scene)?;
        for (name, v) in [
            ("rim_pos_metres", &self.rim_pos_metres),
            ("rim_axis", &self.rim_axis),
            ("receptacle_pos_metres", &self.receptacle_pos_metres),
            ("carrier_pos_metres", &self.carrier_pos_metres),
            ("peg_marker_metres", &self.peg_marker_metres),
            ("tube_top_metres", &self.tube_top_metres),
        ] {
            if let Some(v) = v {
                check_finite(T, name, v)?;
            }
        }
        if let Some(q) = &self.receptacle_quat_wxyz {
            check_finite(T, "receptacle_quat_wxyz", q)?;
        }
        if let Some(f) = self.board_normal_force_newtons {
            check_finite(T, "board_normal_force_newtons", &[f])?;
        }
        Ok(())
    }
}

impl Validate for EpisodeStatus {
    fn validate(&self) -> Result<(), CodecError> {
        const T: &str = "EpisodeStatus";
        self.header.validate(T)?;
        check_key_name(T, "scene", &self.scene)?;
        check_finite(T, "time_secs", &[self.time_secs])?;
        check_len(T, "reason", self.reason.len(), MAX_TEXT_BYTES)?;
        check_len(T, "metrics", self.metrics.len(), MAX_METRICS)?;
        for (k, v) in &self.metrics {
            check_key_name(T, "metrics key", k)?;
            check_finite(T, k, &[*v])?;
        }
        if (self.phase == EpisodePhase::Ended) != self.outcome.is_some() {
            return Err(CodecError::Invalid {
                type_name: T,
                reason: format!(
                    "phase {:?} with outcome {:?}: an ended episode has an outcome, a started one none",
                    self.phase, self.outcome
                ),
            });
        }
        Ok(())
    }
}

impl Validate for EpisodeRequest {
    fn validate(&self) -> Result<(), CodecError> {
        const T: &str = "EpisodeRequest";
        self.header.validate(T)?;
        let missing = |field: &str| CodecError::Invalid {
            type_name: T,
            reason: format!("action {:?} needs `{field}`", self.action),
        };
        if let Some(p) = &self.posture_rad {
            check_finite(T, "posture_rad", p)?;
        }
        if let Some(t) = self.time_limit_secs
            && !(t.is_finite() && t > 0.0)
        {
            return Err(CodecError::Invalid {
                type_name: T,
                reason: format!("time_limit_secs is {t}, not a positive number"),
            });
        }
        match self.action {
            EpisodeAction::Reset => {
                if self.seed.is_none() && self.posture_rad.is_none() {
                    return Err(missing("seed` or `posture_rad"));
                }
                if self.demonstration.is_some() && self.seed.is_none() {
                    return Err(missing("seed` (with `demonstration`"));
                }
            }
            EpisodeAction::MoveReceptacle => {
                check_finite(
                    T,
                    "target_xy_metres",
                    &self
                        .target_xy_metres
                        .ok_or_else(|| missing("target_xy_metres"))?,
                )?;
            }
            EpisodeAction::Push => {
                let f = self.force_newtons.ok_or_else(|| missing("force_newtons"))?;
                check_finite(T, "force_newtons", &f)?;
                check_finite(
                    T,
                    "torque_newton_metres",
                    &self.torque_newton_metres.unwrap_or_default(),
                )?;
                let d = self.duration_secs.ok_or_else(|| missing("duration_secs"))?;
                if !(d.is_finite() && d > 0.0) {
                    return Err(CodecError::Invalid {
                        type_name: T,
                        reason: format!("duration_secs is {d}, not a positive number"),
                    });
                }
                if let Some(at) = self.at_secs
                    && !(at.is_finite() && at >= 0.0)
                {
                    return Err(CodecError::Invalid {
                        type_name: T,
                        reason: format!("at_secs is {at}, not a finite time >= 0"),
                    });
                }
            }
            EpisodeAction::End | EpisodeAction::Status => {}
        }
        Ok(())
    }
}

impl Validate for EpisodeReply {
    fn validate(&self) -> Result<(), CodecError> {
        const T: &str = "EpisodeReply";
        self.header.validate(T)?;
        // The error names the reply, not only the status inside it.
        self.status.validate().map_err(|e| match e {
            CodecError::Version {
                found, supported, ..
            } => CodecError::Version {
                type_name: T,
                found,
                supported,
            },
            e => CodecError::Invalid {
                type_name: T,
                reason: format!("status: {e}"),
            },
        })
    }
}

macro_rules! message {
    ($($t:ident),*) => {$(
        impl Message for $t {
            const NAME: &'static str = stringify!($t);
            fn header(&self) -> &Header {
                &self.header
            }
        }
    )*};
}
message!(
    SimClock,
    SceneTruth,
    EpisodeStatus,
    EpisodeRequest,
    EpisodeReply
);
