//! The lfd message types as a recording sees them: for each contract type, its JSON Schema
//! (derived with `schemars` from the `lfd_msg` type itself, so it cannot drift from the code)
//! and a check that decodes and validates a payload, returning its header; and the registry
//! row of a key.

use lfd_msg::topics::{self, Kind, TopicInfo};
use lfd_msg::types::{self, AnyMessage, MessageFn};
use lfd_msg::{CodecError, Header, Message};
use std::sync::LazyLock;

/// One message type of the contract.
#[derive(Debug, Clone, Copy)]
pub struct MessageType {
    /// The contract's name (e.g. `RobotState`): the MCAP schema name.
    pub name: &'static str,
    schema: fn() -> serde_json::Value,
    check: fn(&[u8]) -> Result<Header, CodecError>,
}

impl MessageType {
    /// The JSON Schema (draft 2020-12) of the type's fields, as `schemars` derives it from the
    /// Rust type and its serde attributes (field names, optional fields, enums as snake_case
    /// strings; doc comments as descriptions).
    pub fn json_schema(&self) -> serde_json::Value {
        (self.schema)()
    }

    /// Decodes and validates `bytes` as this type (the one codec, `lfd_msg::decode`); its header.
    pub fn check(&self, bytes: &[u8]) -> Result<Header, CodecError> {
        (self.check)(bytes)
    }
}

fn schema_of<T: schemars::JsonSchema>() -> serde_json::Value {
    serde_json::to_value(schemars::schema_for!(T)).unwrap_or(serde_json::Value::Null)
}

fn check_as<T: Message>(bytes: &[u8]) -> Result<Header, CodecError> {
    lfd_msg::decode::<T>(bytes).map(|m| m.header().clone())
}

const fn ty<T: Message + schemars::JsonSchema>() -> MessageType {
    MessageType {
        name: T::NAME,
        schema: schema_of::<T>,
        check: check_as::<T>,
    }
}

struct Describe;
impl MessageFn for Describe {
    type Output = MessageType;
    fn call<T: AnyMessage>(&mut self) -> MessageType {
        ty::<T>()
    }
}

/// Every message type of the contract (the published ones and the queryables' requests and
/// replies), in the order of `lfd_msg::types::NAMES`.
pub static MESSAGE_TYPES: LazyLock<Vec<MessageType>> =
    LazyLock::new(|| types::map_all(&mut Describe));

/// The message type named `name` in the contract.
pub fn message_type(name: &str) -> Option<&'static MessageType> {
    MESSAGE_TYPES.iter().find(|t| t.name == name)
}

/// The registry row of `key` under `prefix` (placeholders match one segment), for the
/// published topics (publish/subscribe and the queryables' request types; liveliness tokens
/// carry no message).
pub fn topic_of_key(prefix: &str, key: &str) -> Option<TopicInfo> {
    let rest = key.strip_prefix(prefix)?.strip_prefix('/')?;
    let segs: Vec<&str> = rest.split('/').collect();
    topics::all().into_iter().find(|t| {
        let p: Vec<&str> = t.pattern.split('/').collect();
        t.kind != Kind::Liveliness
            && p.len() == segs.len()
            && p.iter()
                .zip(&segs)
                .all(|(p, s)| (p.starts_with('{') && p.ends_with('}') && !s.is_empty()) || p == s)
    })
}

/// The short name of a QoS, as written in the channel metadata (`lfd.qos`).
pub fn qos_name(qos: topics::Qos) -> &'static str {
    match qos {
        topics::Qos::Latest => "latest",
        topics::Qos::Reliable => "reliable",
        topics::Qos::Command => "command",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_published_type_of_the_registry_has_a_schema() {
        for t in topics::all() {
            if t.kind == Kind::Liveliness {
                continue;
            }
            let ty = message_type(t.message)
                .unwrap_or_else(|| panic!("{} ({}) has no message type", t.message, t.pattern));
            let schema = ty.json_schema();
            assert_eq!(schema["title"], t.message, "{schema}");
            assert_eq!(schema["type"], "object", "{schema}");
            assert!(schema["properties"]["header"].is_object(), "{schema}");
            if let Some(reply) = t.reply {
                assert!(message_type(reply).is_some(), "{reply}");
            }
        }
    }

    #[test]
    fn a_frame_schema_shows_its_pixels_as_bytes_and_enums_as_strings() {
        let s = message_type("Frame").unwrap().json_schema();
        assert_eq!(s["properties"]["data"]["contentEncoding"], "base64", "{s}");
        let text = s.to_string();
        assert!(text.contains("\"rgb8\""), "{text}");
        assert!(text.contains("\"stamp_ns\""), "{text}");
    }

    #[test]
    fn keys_find_their_rows_under_the_prefix_only() {
        let m = |k: &str| topic_of_key("lfd", k).map(|t| t.message);
        assert_eq!(m("lfd/robot/state"), Some("RobotState"));
        assert_eq!(m("lfd/camera/cam1/frame"), Some("Frame"));
        assert_eq!(m("lfd/health/sim"), Some("Health"));
        assert_eq!(m("lfd/sim/episode/control"), Some("EpisodeRequest"));
        assert_eq!(m("lfd/alive/sim"), None);
        assert_eq!(m("other/robot/state"), None);
        assert_eq!(m("lfd/robot/state/x"), None);
        assert_eq!(m("lfdx/robot/state"), None);
        assert_eq!(
            topic_of_key("a/b", "a/b/sim/clock").unwrap().message,
            "SimClock"
        );
    }
}
