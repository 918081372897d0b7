//! Service health: what every service publishes about itself, once a second and when it stops.

use crate::codec::{CodecError, Message, Validate, check_finite, check_key_name, check_len};
use crate::header::Header;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Most recent rejections carried in one [`Health`] message.
pub const MAX_RECENT_REJECTIONS: usize = 16;
/// Longest rejection reason carried (bytes; longer ones are cut).
pub const MAX_REASON_BYTES: usize = 512;
/// Most entries in a counter map.
pub const MAX_COUNTERS: usize = 128;

/// The life cycle of a service.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum ServiceState {
    /// Declared its topics, waiting for its inputs (e.g. a model, the first state).
    Starting,
    /// Working.
    Running,
    /// Shutting down (the last message it publishes).
    Stopping,
}

/// One rejected input.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Rejection {
    /// Key expression of the rejected message (or of the query).
    pub key: String,
    /// Why, for a person (e.g. `invalid RobotCommand: values[2] is NaN, not a finite number`).
    pub reason: String,
    /// When it was rejected (wall clock, nanoseconds since the Unix epoch).
    pub wall_ns: u64,
}

/// A service's counters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Health {
    /// Common header (wall clock).
    pub header: Header,
    /// Service name (as in its key).
    pub service: String,
    /// Life-cycle state.
    pub state: ServiceState,
    /// Seconds since the service started (wall clock).
    pub uptime_secs: f64,
    /// Messages received and accepted, all topics.
    pub received: u64,
    /// Messages received and rejected (undecodable, invalid, not applicable), all topics.
    pub rejected: u64,
    /// Messages published, all topics.
    pub published: u64,
    /// Rejections per key expression.
    pub rejected_by_key: BTreeMap<String, u64>,
    /// The most recent rejections, oldest first (at most [`MAX_RECENT_REJECTIONS`]).
    pub recent_rejections: Vec<Rejection>,
    /// Service-specific counters and gauges by name (e.g. `ticks`, `watchdog_holds`,
    /// `lockstep_timeouts`, `frames_tracked`).
    pub counters: BTreeMap<String, f64>,
}

impl Validate for Health {
    fn validate(&self) -> Result<(), CodecError> {
        const T: &str = "Health";
        self.header.validate(T)?;
        check_key_name(T, "service", &self.service)?;
        check_finite(T, "uptime_secs", &[self.uptime_secs])?;
        check_len(
            T,
            "recent_rejections",
            self.recent_rejections.len(),
            MAX_RECENT_REJECTIONS,
        )?;
        check_len(
            T,
            "rejected_by_key",
            self.rejected_by_key.len(),
            MAX_COUNTERS,
        )?;
        check_len(T, "counters", self.counters.len(), MAX_COUNTERS)?;
        for r in &self.recent_rejections {
            check_len(
                T,
                "recent_rejections[].reason",
                r.reason.len(),
                MAX_REASON_BYTES,
            )?;
            check_len(T, "recent_rejections[].key", r.key.len(), MAX_REASON_BYTES)?;
        }
        for (k, v) in &self.counters {
            check_len(T, "counters key", k.len(), 64)?;
            check_finite(T, k, &[*v])?;
        }
        Ok(())
    }
}

impl Message for Health {
    const NAME: &'static str = "Health";
    fn header(&self) -> &Header {
        &self.header
    }
}

/// Name of the health counter that says whether a service's publisher on `key` (below the
/// prefix, e.g. `robot/state`) has a matching subscriber (1) or not (0):
/// `matched/robot/state`. Every service reports one per publisher it declared.
pub fn matched_counter(key: &str) -> String {
    format!("matched/{key}")
}

/// Cuts `reason` to at most [`MAX_REASON_BYTES`] on a character boundary.
pub fn clip_reason(reason: &str) -> String {
    if reason.len() <= MAX_REASON_BYTES {
        return reason.to_owned();
    }
    let mut end = MAX_REASON_BYTES - 3;
    while !reason.is_char_boundary(end) {
        end -= 1;
    }
    format!("{}...", &reason[..end])
}
