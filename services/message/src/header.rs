//! The header every message starts with, the schema version, and the checks on names that go
//! into key expressions.

use crate::codec::CodecError;
use serde::{Deserialize, Serialize};

/// Version of the wire schema. A message whose header carries another version is rejected with
/// [`CodecError::Version`]; a change that breaks the golden-byte tests bumps it, on purpose.
pub const SCHEMA_VERSION: u32 = 1;

/// Longest name (service, camera, scene, source) accepted (bytes).
pub const MAX_NAME_BYTES: usize = 64;

/// Which clock a stamp was read from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum ClockKind {
    /// Simulation time since the simulator started (nanoseconds); it does not jump back within
    /// a run and advances only as the physics does.
    Sim,
    /// Wall clock: nanoseconds since the Unix epoch (UTC).
    Wall,
}

/// Common header of every message.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Header {
    /// Wire schema version ([`SCHEMA_VERSION`]).
    pub schema: u32,
    /// Name of the publishing process (e.g. `sim`, `vision`): a [`check_name`] name.
    pub source: String,
    /// Sequence number of this publisher on this key, from 0, +1 per message.
    pub seq: u64,
    /// When the content was measured or computed (nanoseconds on `clock`).
    pub stamp_ns: u64,
    /// Which clock `stamp_ns` is on.
    pub clock: ClockKind,
}

impl Header {
    /// A header of the current schema.
    pub fn new(source: impl Into<String>, seq: u64, stamp_ns: u64, clock: ClockKind) -> Self {
        Header {
            schema: SCHEMA_VERSION,
            source: source.into(),
            seq,
            stamp_ns,
            clock,
        }
    }

    /// Checks the schema version and the source name.
    pub fn validate(&self, type_name: &'static str) -> Result<(), CodecError> {
        if self.schema != SCHEMA_VERSION {
            return Err(CodecError::Version {
                type_name,
                found: self.schema,
                supported: SCHEMA_VERSION,
            });
        }
        check_name("header.source", &self.source)
            .map_err(|reason| CodecError::Invalid { type_name, reason })
    }
}

/// Checks a name that may go into a key expression (service, camera, scene) or a header:
/// 1 to [`MAX_NAME_BYTES`] bytes of ASCII letters, digits, `_`, `-` and `.`; no `*`, `/`, `$`,
/// `?`, `#`, spaces or other characters with a meaning in zenoh key expressions.
pub fn check_name(what: &str, name: &str) -> Result<(), String> {
    if name.is_empty() || name.len() > MAX_NAME_BYTES {
        return Err(format!(
            "{what} must have 1 to {MAX_NAME_BYTES} bytes, got {}",
            name.len()
        ));
    }
    if let Some(c) = name
        .chars()
        .find(|c| !(c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.')))
    {
        return Err(format!(
            "{what} `{}` contains {c:?}: use letters, digits, `_`, `-` and `.` only",
            name.escape_default()
        ));
    }
    Ok(())
}

/// Nanoseconds since the Unix epoch, for [`ClockKind::Wall`] stamps.
pub fn wall_clock_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos().min(u64::MAX as u128) as u64)
        .unwrap_or(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_with_key_expression_characters_are_refused() {
        for bad in ["", "a/b", "*", "cam$", "a b", "x?", "é", &"a".repeat(65)] {
            assert!(check_name("camera", bad).is_err(), "{bad:?}");
        }
        for good in ["cam1", "sim", "peg-in-hole", "lfd_vision.2"] {
            assert!(check_name("camera", good).is_ok(), "{good:?}");
        }
    }

    #[test]
    fn another_schema_version_is_a_version_error() {
        let mut h = Header::new("sim", 0, 0, ClockKind::Sim);
        assert!(h.validate("T").is_ok());
        h.schema = 2;
        let err = h.validate("T").unwrap_err();
        assert!(matches!(err, CodecError::Version { found: 2, .. }), "{err}");
    }
}
