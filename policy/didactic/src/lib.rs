//! # lfd_didactic: the paper's 2-D didactic system and its Figs. 1-5
//!
//! Pignat & Calinon (RA-L 2019) illustrate the Bayesian GMM policy on "a simple 2D velocity
//! controlled system with state as position". This crate builds that system and every
//! didactic figure of the paper, as data and numbers first, as PNGs second:
//!
//! - [`system`]: the point mass `x_{t+1} = x_t + dt u_t` (a [`policy::LinearDynamics`]), step
//!   and rollout, and the dataset rows `[x, u]` of demonstrations;
//! - [`demos`]: seeded, documented generators of synthetic demonstrations (curved reaching,
//!   passing either side of an obstacle, a limit cycle, 1-D reaching);
//! - [`fig1`] .. [`fig5`]: one module per figure that computes its data and its numeric claim
//!   (a `FigNNumbers` struct, also printed as a [`table::Table`]); [`figures::Figures`] runs
//!   them all from one seed;
//! - [`plot`]: draws the figures with `plotters` into PNGs (text through `ab_glyph` from DejaVu
//!   Sans, Debian package `fonts-dejavu-core`; no fontconfig).
//!
//! | figure | paper label | claim (tested in `tests/claims.rs`) |
//! |---|---|---|
//! | 1 | `gmrvsbayesian` | the BGMM's entropy grows away from the demonstrations, GMR's does not |
//! | 2 | `mmvsmm` | sampling the multimodal conditional goes around an obstacle, the moment match goes into it |
//! | 3 | `gmmgmrdpcomp` | the Dirichlet-process / -distribution std grows far from the data, the GMM's does not |
//! | 4 | `lqrproducttime` | imitation x final-target LQT reaches the target; the LQT precision grows with `t` |
//! | 5 | `cyclic` | imitation x conservative policy returns to and follows a limit cycle; imitation alone does not |
//!
//! Everything is seeded (`rand_chacha`), there is no global state besides plotters' font
//! table, and every fallible call returns [`DidacticError`].
//!
//! ```
//! use lfd_didactic::fig2::{Fig2Config, compute};
//!
//! let fig = compute(&Fig2Config::with_seed(7))?;
//! // Sampled reproductions go around the obstacle, the moment-matched one runs into it.
//! assert!(fig.numbers.sampled_succeeded * 10 >= fig.numbers.sampled * 9);
//! assert!(fig.numbers.moment_matched_clearance < 0.0);
//! # Ok::<(), lfd_didactic::DidacticError>(())
//! ```

pub mod demos;
pub mod error;
pub mod field;
pub mod fig1;
pub mod fig2;
pub mod fig3;
pub mod fig4;
pub mod fig5;
pub mod figures;
pub mod models;
pub mod plot;
pub mod system;
pub mod table;

pub use error::{DidacticError, Result};
