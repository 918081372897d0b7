//! # lfd_didactic: the paper's 2-D didactic system and Figs. 1-5
//!
//! placeholder docs
#![doc = ""]

pub mod demos;
pub mod error;
pub mod field;
pub mod fig1;
pub mod fig2;
pub mod fig3;
pub mod models;
pub mod system;
pub mod table;

pub use error::{DidacticError, Result};
