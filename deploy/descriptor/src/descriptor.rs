//! The launch descriptor as read: the TOML tables of `deploy/deployments/*.toml`, strictly
//! (`deny_unknown_fields`, spans kept for the messages).
//!
//! These are the types serde reads into; the checks that need the whole file, and the
//! [`Deployment`](crate::Deployment) they make, are in [`crate::deployment`].

use crate::task::{CameraSource, RobotSource, Task};
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::PathBuf;
use toml::Spanned;

/// The clock of the simulator in a deployment.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Clock {
    /// A tick advances when its command arrives (the default).
    #[default]
    Lockstep,
    /// Wall-clock ticks, the watchdog holds the arm when commands stop.
    Realtime,
}

/// zenoh mode of a host's services.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ZenohMode {
    /// Peers talk directly (one machine, or a LAN without a router).
    #[default]
    Peer,
    /// Through a router (`connect` names it).
    Client,
}

/// A host's zenoh settings: those of its services and of the supervisor if it runs there.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ZenohSettings {
    /// `peer` (default) or `client`.
    #[serde(default)]
    pub mode: ZenohMode,
    /// Endpoints to listen on (peer mode; default: loopback, an ephemeral port).
    #[serde(default)]
    pub listen: Vec<String>,
    /// Endpoints to connect to: the router in client mode, other peers in peer mode.
    #[serde(default)]
    pub connect: Vec<String>,
    /// A zenoh JSON5 file (relative to the descriptor's directory), applied under the settings
    /// above.
    #[serde(default)]
    pub config: Option<Spanned<PathBuf>>,
}

/// A zenoh router run by a host (`lfd router`, in the host's `lfd run --deploy` process).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RouterSettings {
    /// Where it listens (at least one endpoint; give the addresses the other hosts reach).
    pub listen: Spanned<Vec<String>>,
    /// Other routers to connect to.
    #[serde(default)]
    pub connect: Vec<String>,
    /// A zenoh JSON5 file (relative to the descriptor's directory).
    #[serde(default)]
    pub config: Option<Spanned<PathBuf>>,
}

/// One machine's part.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Host {
    /// The task's services this host runs (`sim`, `vision`, `policy`, `expert`).
    #[serde(default)]
    pub services: Vec<Spanned<String>>,
    /// Whether the supervisor (episodes, outcomes, the other hosts' services watched through
    /// their liveliness and health) runs here. Exactly one host has it; with one host it is
    /// that one.
    #[serde(default)]
    pub supervisor: Option<Spanned<bool>>,
    /// The zenoh settings of this host's services and supervisor.
    #[serde(default)]
    pub zenoh: ZenohSettings,
    /// A zenoh router this host runs.
    #[serde(default)]
    pub router: Option<RouterSettings>,
    /// The stage files' directory on this host (the learned policy's models; default: the
    /// usual cache, see `lfd run --help`).
    #[serde(default)]
    pub cache: Option<PathBuf>,
    /// An evaluation's worker host (`lfd eval --deploy`): how many pipelines (every service
    /// of the task, under the key prefix `{key_prefix}/{host}-w{k}`) it runs for the
    /// evaluator host's trials. A descriptor with worker hosts places no `services`.
    #[serde(default)]
    pub workers: Option<Spanned<usize>>,
}

/// Per-service settings, whichever host runs the service.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServiceSettings {
    /// Arguments appended to the service's own (e.g. `["--camera-hz", "25"]` for `sim`).
    #[serde(default)]
    pub args: Vec<String>,
    /// The service's own zenoh JSON5 file (relative to the descriptor's directory), in place
    /// of its host's `zenoh.config`: e.g. its credentials in the secure profile
    /// (`deploy/make-credentials.sh`).
    #[serde(default)]
    pub zenoh_config: Option<Spanned<PathBuf>>,
}

/// A launch descriptor, as read.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Descriptor {
    /// A name for messages.
    #[serde(default)]
    pub name: Option<String>,
    /// The task: `smoke`, `obstacle`, `peg-in-hole`, `wiping`.
    pub task: Task,
    /// The controller, as `lfd run --policy` (default: the task's).
    #[serde(default)]
    pub policy: Option<Spanned<String>>,
    /// The key prefix of every topic.
    #[serde(default = "default_prefix")]
    pub key_prefix: String,
    /// The simulator's clock (default lockstep; not with `robot = "external"`, whose driver
    /// keeps its own).
    #[serde(default)]
    pub clock: Option<Spanned<Clock>>,
    /// The robot, as `lfd run --robot`: `sim` (lfd-sim on the host that lists it; the default)
    /// or `external` (a driver speaking deploy/CONTRACT.md, started by someone else; no host
    /// lists `sim`, the supervising host waits for the driver).
    #[serde(default)]
    pub robot: RobotSource,
    /// With `robot = "external"`: the driver's name (`lfd run --robot-name`; default `sim`).
    #[serde(default = "default_robot_name")]
    pub robot_name: String,
    /// Peg-in-hole: the cameras, as `lfd run --cameras`: `sim` (the default) or `external`
    /// (camera drivers, or `camera_sources`).
    #[serde(default)]
    pub cameras: CameraSource,
    /// With `cameras = "external"`: devices lfd-vision reads itself, as `lfd run
    /// --camera-source` (`cam1=v4l2:/dev/video0`, ...), on the host that runs `vision`.
    #[serde(default)]
    pub camera_sources: Vec<String>,
    /// How long a service may be out of sight (liveliness lost, e.g. while a router restarts)
    /// before the supervisor counts it as dead (seconds). A local service that exits is
    /// reported at once.
    #[serde(default = "default_grace")]
    pub liveliness_grace_secs: f64,
    /// The machines, by name.
    pub hosts: BTreeMap<String, Host>,
    /// Per-service settings.
    #[serde(default)]
    pub services: BTreeMap<String, ServiceSettings>,
}

fn default_prefix() -> String {
    lfd_msg::topics::DEFAULT_PREFIX.to_owned()
}

fn default_robot_name() -> String {
    "sim".to_owned()
}

fn default_grace() -> f64 {
    15.0
}
