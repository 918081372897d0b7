//! # lfd_sim: the simulator service's library part
//!
//! The `lfd-sim` binary (src/main.rs) is the service; this library holds its episode judge
//! ([`episode`]). The conversions between robot_sim's types and the contract's wire types live
//! in the library `robot_sim::wire`, which the simulator, `lfd-expert` and the pipeline
//! benchmark use directly.

pub mod episode;
