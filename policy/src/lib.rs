//! # policy: Bayesian policy imitation
//!
//! Pure mathematics on `nalgebra` (no I/O runtime, no middleware), after Pignat & Calinon,
//! "Bayesian Gaussian Mixture Model for Robotic Policy Imitation", RA-L 2019.
//!
//! All randomness is seeded; every fallible call returns [`PolicyError`]; every model type is
//! `Send + Sync` so a service thread can own it.

pub mod bgmm;
pub mod error;
pub mod gaussian;
pub mod gmm;
pub mod kmeans;
pub mod lqt;
pub mod mixture;
mod numerics;
pub mod policies;
pub mod riccati;
pub mod serde_matrix;
pub mod student_t;

pub use bgmm::{
    BayesianGmm, BgmmParams, Conditional, ConditionalWorkspace, Conditioner, ValidBgmmParams,
    WeightPrior,
};
pub use error::{PolicyError, Result};
pub use gaussian::{Gaussian, product_of_gaussians};
pub use gmm::{Gmm, GmmParams, Gmr, ValidGmmParams};
pub use kmeans::{KMeans, kmeans, kmeans_plus_plus};
pub use lqt::{LinearDynamics, Lqr, Lqt, RiccatiIteration, Rollout, TrackingCost};
pub use mixture::GaussianMixture;
/// The linear algebra crate of every public signature, re-exported for binaries and tests.
pub use nalgebra;
pub use policies::{
    ConservativePolicy, GmrPolicy, ImitationPolicy, LqrPolicy, LqtPolicy, MixturePolicy, Policy,
    ProductPolicy, StateCost, fuse, fuse_mixtures, optimal_control_policy,
};
pub use student_t::{StudentT, StudentTMixture};
