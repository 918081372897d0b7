//! # lfd_sim: the simulator service's library part
//!
//! The `lfd-sim` binary (src/main.rs) is the service; this library holds its episode judge
//! ([`episode`]). The conversions between robot_sim's types and the contract's wire types live
//! in the library `robot_sim::wire`, which other services use directly; [`convert`] is that
//! module under the name the simulator's code and the pipeline benchmark use.

pub use robot_sim::wire as convert;
pub mod episode;
