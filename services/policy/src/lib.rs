//! # lfd_policy: the policy server
//!
//! `lfd-policy` runs the fused policy of one task ([`lfd_tasks::Controller`], Pignat &
//! Calinon, RA-L 2019) as a controller service: for each `robot/state` it publishes one
//! `robot/command` naming the state's tick and one `policy/output` with the fused and each
//! expert's command distribution (`deploy/CONTRACT.md`, section 10b). The maths is
//! lfd_tasks'; this crate only adapts messages:
//!
//! - [`PolicySpec`] / [`Settings`]: the launch descriptor (TOML) and the command line over it;
//! - [`PolicyCore`]: the models and their versions, the controller built from them, the
//!   combination, and the answer to one state ([`Decision`]): the fused mean clamped to the
//!   mode's documented limit ([`lfd_msg::robot::ControlMode::limit`]), or the safe command
//!   `hold` with the reason when the server cannot act (no model, a policy failure, a
//!   non-finite value).

pub mod pixels;
pub mod server;
pub mod spec;

pub use server::{Decision, Offer, PolicyCore, command_gaussian, mode_of, observation};
pub use spec::{PolicySpec, Settings, SpecError};
