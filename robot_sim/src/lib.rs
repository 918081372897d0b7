//! # robot_sim: the simulated robot and its cameras
//!
//! A MuJoCo simulation (through `mujoco-rs`, MuJoCo 3.17.0) of the paper's experiments, with no
//! middleware: services wrap it. This crate provides
//!
//! - [`panda`]: the Franka Panda: DH kinematics, its generated MJCF, and [`panda::PandaSim`]
//!   with the joint velocity, Cartesian velocity and Cartesian force control modes
//!   ([`panda::control`]), external pushes and episode resets; it reports a
//!   [`panda::RobotState`] (what a real Panda's driver publishes) and a [`panda::SceneTruth`]
//!   (privileged, simulation only);
//! - [`outcome`]: episode outcomes of the peg-in-hole (inserted, touched, receptacle
//!   displaced, timed out), obstacle (collided, reached the grasp pose) and wiping (force trace,
//!   wiped fraction of the circle) tasks;
//! - [`experts`]: step-wise scripted experts (peg-in-hole, obstacle, wiping) planned from a
//!   robot state and scene truth and asked for a command every tick, for a controller in another
//!   process;
//! - [`episodes`]: seeded episode start postures per scene;
//! - [`demos`]: scripted expert demonstrators (running the [`experts`]) (peg-in-hole, obstacle, wiping, pixel-Jacobian
//!   motion) producing [`demos::Dataset`]s shaped like the paper's, sampled at 50 Hz;
//! - [`postures`]: seeded random initial postures for evaluation;
//! - [`scenes`]: MJCF scenes (smoke, obstacle navigation, peg-in-hole, wiping), loaded into an `Arc<MjModel>` ([`scenes::Scene::load`]);
//! - [`camera`]: the pinhole model of a MuJoCo camera ([`camera::CameraModel`]), to project 3-D
//!   points to pixels for ground truth;
//! - [`render`]: headless offscreen rendering (EGL on the CPU) on a dedicated thread
//!   ([`render::RenderThread`]), because MuJoCo's renderer is not `Send`;
//! - [`wire`]: the conversions between these types and the contract's wire types (`lfd_msg`,
//!   serde and CBOR only), field for field, for the services that wrap the simulation.
//!
//! Pixel convention everywhere: `u` right, `v` down, `(0, 0)` at the centre of the top-left
//! pixel (OpenCV's convention for centroids).

pub mod camera;
pub mod demos;
pub mod episodes;
pub mod error;
pub mod experts;
pub mod outcome;
pub mod panda;
pub mod postures;
pub mod render;
pub mod scenes;
pub mod wire;

pub use error::SimError;

/// Re-export of the MuJoCo bindings this crate is built on.
pub use mujoco_rs;
