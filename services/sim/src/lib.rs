//! # lfd_sim: the simulator service's library part
//!
//! The `lfd-sim` binary (src/main.rs) is the service; this library holds what other
//! simulation-side services share with it: the conversions between robot_sim's types and the
//! contract's wire types ([`convert`]) and the episode judge ([`episode`]).

pub mod convert;
pub mod episode;
