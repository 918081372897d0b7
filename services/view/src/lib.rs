//! # lfd_view: the live view in Foxglove
//!
//! What the system does, watched as it runs: the two cameras with the tracker's detections,
//! the arm, the scene, and the imitation policy's uncertainty next to the other experts', in
//! the Foxglove app (or any client of the Foxglove WebSocket protocol), live or from a
//! recording. Built on the Foxglove SDK for Rust (crate `foxglove`: its WebSocket server, its
//! well-known schemas, its MCAP writer).
//!
//! | Foxglove topic | schema | from the bus |
//! |---|---|---|
//! | `/camera/{camera}/image` | `foxglove.RawImage` (`rgb8`) | `camera/{camera}/frame` |
//! | `/camera/{camera}/annotations` | `foxglove.ImageAnnotations` | `vision/{camera}/blobs` + `vision/pixel_state` |
//! | `/tf` | `foxglove.FrameTransforms` (`world`, `panda_link0..7`, `panda_flange`, `panda_ee`) | `robot/state` (joint angles) |
//! | `/scene` | `foxglove.SceneUpdate` (peg, receptacle, board) | `sim/truth` |
//! | `/policy` | JSON `lfd.view.PolicyView` | `policy/output` |
//! | `/pixel_state`, `/robot/state`, `/episode`, `/health/{service}` | JSON, the contract's JSON Schemas | the same keys |
//!
//! The annotations of a frame carry the frame's stamp, so the Image panel draws them on the
//! frame they were measured in: a circle per blob (red the peg's marker, blue the hole's;
//! filled when whole, outlined when partial), the line from the hole to the peg, and the
//! camera's pixel-state status as text (`fresh` green, `held` orange, `invalid` grey).
//! `/policy` carries, per expert and for the fused product, the mean, the standard deviation
//! per command dimension, `logdet_cov`, `trace_cov` and the expert's `share` of the fused
//! command ([`policy_view`]): where the imitation is sure its `logdet_cov` is low and its
//! share high; away from the demonstrations the conservative policy takes over.
//!
//! ## Layout
//!
//! - [`convert`]: bus messages to Foxglove messages, pure functions;
//! - [`policy_view`]: the experts' uncertainty as numbers (the only maths here);
//! - [`viewer`]: [`viewer::Viewer`], one message from the bus onto the channels of a foxglove
//!   context (no zenoh);
//! - [`export`]: an `lfd record` MCAP file to a Foxglove-openable one (`lfd export-foxglove`);
//! - [`live`]: the service (zenoh subscriber, latest-only hand-off, WebSocket server): the
//!   `lfd-view` binary and `lfd view`.
//!
//! The layout file of the Foxglove app is `deploy/foxglove/lfd.json`.

pub mod convert;
pub mod export;
pub mod live;
pub mod policy_view;
pub mod viewer;

#[cfg(test)]
mod tests;
