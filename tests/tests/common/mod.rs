//! Helpers shared by several test crates.

pub mod drivers;
