//! Every message type of the contract, as Rust types: the one list for code that handles any
//! message by its name (a recorder's schemas and checks, `lfd topic echo`, the fuzzers). It is
//! the registry's order ([`crate::topics::all`]: each topic's message, then a queryable's
//! reply), and a test checks that the two agree.
//!
//! ```
//! use lfd_msg::types::{self, MessageFn};
//! struct Name;
//! impl MessageFn for Name {
//!     type Output = &'static str;
//!     fn call<T: types::AnyMessage>(&mut self) -> &'static str {
//!         std::any::type_name::<T>()
//!     }
//! }
//! assert_eq!(types::NAMES[0], "RobotState");
//! assert_eq!(types::with_name("RobotState", &mut Name), Some("lfd_msg::robot::RobotState"));
//! assert_eq!(types::with_name("Nope", &mut Name), None);
//! ```

use crate::camera::Frame;
use crate::codec::Message;
use crate::health::Health;
use crate::learner::{LearnerProgress, ModelUpdate};
use crate::policy::{PolicyOutput, PolicyReply, PolicyRequest};
use crate::robot::{RobotCommand, RobotState};
use crate::sim::{EpisodeReply, EpisodeRequest, EpisodeStatus, SceneTruth, SimClock};
use crate::vision::{BlobObservation, GroundTruthPixels, PixelState};

/// What every message type of the contract is.
pub trait AnyMessage:
    Message + schemars::JsonSchema + Clone + PartialEq + std::fmt::Debug + 'static
{
}
impl<T: Message + schemars::JsonSchema + Clone + PartialEq + std::fmt::Debug + 'static> AnyMessage
    for T
{
}

/// Something to do with one message type, chosen at run time ([`with_name`], [`with_index`],
/// [`map_all`]).
pub trait MessageFn {
    /// What it gives.
    type Output;
    /// Does it with the type `T`.
    fn call<T: AnyMessage>(&mut self) -> Self::Output;
}

macro_rules! message_types {
    ($($ty:ty),+ $(,)?) => {
        /// The [`Message::NAME`] of every message type, in the registry's order.
        pub const NAMES: &[&str] = &[$(<$ty as Message>::NAME),+];

        /// Calls `f` with the message type `NAMES[index]`; `None` past the end.
        pub fn with_index<F: MessageFn>(index: usize, f: &mut F) -> Option<F::Output> {
            let calls: &[fn(&mut F) -> F::Output] = &[$(|f| f.call::<$ty>()),+];
            calls.get(index).map(|call| call(f))
        }
    };
}

message_types![
    RobotState,
    RobotCommand,
    Frame,
    BlobObservation,
    PixelState,
    SimClock,
    SceneTruth,
    GroundTruthPixels,
    EpisodeStatus,
    EpisodeRequest,
    EpisodeReply,
    PolicyOutput,
    PolicyRequest,
    PolicyReply,
    ModelUpdate,
    LearnerProgress,
    Health,
];

/// Calls `f` with the message type named `name` (`RobotState`, ...); `None` for a name that is
/// not a message type of the contract.
pub fn with_name<F: MessageFn>(name: &str, f: &mut F) -> Option<F::Output> {
    NAMES
        .iter()
        .position(|n| *n == name)
        .and_then(|i| with_index(i, f))
}

/// Calls `f` with every message type, in the order of [`NAMES`].
pub fn map_all<F: MessageFn>(f: &mut F) -> Vec<F::Output> {
    (0..NAMES.len()).filter_map(|i| with_index(i, f)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::topics::{self, Kind};

    struct Name;
    impl MessageFn for Name {
        type Output = &'static str;
        fn call<T: AnyMessage>(&mut self) -> &'static str {
            T::NAME
        }
    }

    #[test]
    fn the_types_are_the_registrys_in_its_order() {
        let registry: Vec<&str> = topics::all()
            .into_iter()
            .filter(|t| t.kind != Kind::Liveliness)
            .flat_map(|t| [Some(t.message), t.reply])
            .flatten()
            .collect();
        assert_eq!(NAMES, registry.as_slice());
    }

    #[test]
    fn each_name_calls_its_own_type() {
        assert_eq!(map_all(&mut Name), NAMES);
        for (i, name) in NAMES.iter().enumerate() {
            assert_eq!(with_index(i, &mut Name), Some(*name));
            assert_eq!(with_name(name, &mut Name), Some(*name));
        }
        assert_eq!(with_index(NAMES.len(), &mut Name), None);
        assert_eq!(with_name("-", &mut Name), None);
    }
}
