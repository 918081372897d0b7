//! What each service is started with: its name, binary and own arguments ([`Spec`]), for the
//! services of `lfd run`'s episodes ([`specs`]), of the learning stages and of the evaluation,
//! and what the episodes need connected before they start ([`required_edges`]).
//!
//! Pure functions of the run's settings ([`Launch`]) and the controller: nothing here starts a
//! process ([`super::process`] does) or reads a command line.

use crate::cache::StageFiles;
use lfd_deploy::{CameraSource, Controller, Deployment, Host, RobotSource, Task};

const CAMERAS: &str = "cam1,cam2";

/// One service to start.
#[derive(Debug, Clone)]
pub(crate) struct Spec {
    /// Its health and liveliness name.
    pub name: &'static str,
    /// Its binary.
    pub bin: &'static str,
    /// Its own arguments (before the common ones: connection, prefix, health period).
    pub args: Vec<String>,
}

fn strings(args: &[&str]) -> Vec<String> {
    args.iter().map(|s| (*s).to_owned()).collect()
}

/// `lfd-vision` on both cameras.
pub(crate) fn vision_spec() -> Spec {
    Spec {
        name: "vision",
        bin: "lfd-vision",
        args: strings(&["--cameras", CAMERAS]),
    }
}

/// How long lfd-vision holds a lost camera value in peg-in-hole (milliseconds of the frames'
/// clock): the peg-in-hole episode's time limit. The tracker measures the peg down into the
/// tube (`vision::Occlusion::PegInTube`), so the final approach no longer needs a held value
/// (0-1 held states per trial on average, from 68-128 with the tracker that flagged every
/// overlap); the long hold bridges what remains (a blob touching the image border or not
/// solid for a few frames, mostly on runs that leave the demonstrated states), and every held
/// state is counted in `lfd eval`'s report rather than taken for a measurement silently.
pub(crate) const PEG_MAX_HOLD_MS: &str = "10000";

/// `lfd-vision` on both cameras for peg-in-hole (lost values held for [`PEG_MAX_HOLD_MS`]).
pub(crate) fn peg_vision_spec() -> Spec {
    let mut spec = vision_spec();
    spec.args
        .extend(strings(&["--max-hold-ms", PEG_MAX_HOLD_MS]));
    spec
}

/// `lfd-sim` with `scene`, lockstep unless `realtime`.
pub(crate) fn sim_spec(scene: &str, realtime: bool) -> Spec {
    let clock = if realtime { "--realtime" } else { "--lockstep" };
    Spec {
        name: "sim",
        bin: "lfd-sim",
        args: strings(&["--scene", scene, clock]),
    }
}

/// `lfd-expert` for `task` (peg-in-hole: waiting for the pixel state of each tick).
pub(crate) fn expert_spec(task: Task) -> Spec {
    let mut args = strings(&["--task", task.name()]);
    if task == Task::PegInHole {
        args.push("--wait-pixels".into());
    }
    Spec {
        name: "expert",
        bin: "lfd-expert",
        args,
    }
}

/// `lfd-policy` for `task` with `combination` and the cached model files.
pub(crate) fn policy_spec(
    task: Task,
    combination: &lfd_tasks::Combination,
    files: &StageFiles,
) -> Spec {
    let mut args = vec![
        "--task".to_owned(),
        task.name().to_owned(),
        "--combination".to_owned(),
        combination.to_string(),
        "--model".to_owned(),
        files.model.display().to_string(),
    ];
    if task == Task::PegInHole {
        args.push("--calibration".into());
        args.push(files.calibration.display().to_string());
    }
    Spec {
        name: "policy",
        bin: "lfd-policy",
        args,
    }
}

/// The settings of a run that decide its services' arguments (`lfd run`'s flags, or a
/// deployment's descriptor through them).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Launch {
    /// The task.
    pub task: Task,
    /// The simulator's real-time clock (else lockstep).
    pub realtime: bool,
    /// The cameras' rate in the episodes (`--camera-hz`).
    pub camera_hz: Option<f64>,
    /// Smoke: frames per camera.
    pub frames: u64,
    /// Where the robot is.
    pub robot: RobotSource,
    /// Where the peg-in-hole frames come from.
    pub cameras: CameraSource,
    /// Devices lfd-vision reads itself (`--camera-source`).
    pub camera_sources: Vec<String>,
    /// `--view`: the port of lfd-view's Foxglove server.
    pub view_port: Option<u16>,
}

/// The services of `lfd run`'s episodes, in start order (the controller before the
/// simulator, so that it hears the first state).
pub(crate) fn specs(
    launch: &Launch,
    controller: &Controller,
    files: Option<&StageFiles>,
) -> Vec<Spec> {
    let external_cameras = launch.cameras == CameraSource::External;
    let control = match (controller, files) {
        (Controller::Policy(c), Some(files)) => policy_spec(launch.task, c, files),
        _ => {
            let mut s = expert_spec(launch.task);
            // External frames are not the simulator's ticks: no pixel state to wait for.
            if external_cameras {
                s.args.retain(|a| a != "--wait-pixels");
            }
            s
        }
    };
    let sim = |scene: &str| {
        let mut s = sim_spec(scene, launch.realtime);
        if external_cameras {
            s.args.extend(["--camera-hz".into(), "0".into()]);
        } else if let Some(hz) = launch.camera_hz {
            s.args.extend(["--camera-hz".into(), hz.to_string()]);
        }
        s
    };
    let external_robot = launch.robot == RobotSource::External;
    let mut specs = match launch.task {
        Task::Smoke => {
            let mut s = sim("smoke");
            s.args
                .extend(["--frames".into(), launch.frames.to_string()]);
            vec![vision_spec(), s]
        }
        Task::Obstacle => vec![control, sim("obstacle")],
        Task::Wiping => vec![control, sim("wiping")],
        Task::PegInHole => {
            let mut vision = peg_vision_spec();
            for source in &launch.camera_sources {
                vision.args.extend(["--source".into(), source.clone()]);
            }
            vec![vision, control, sim("peg-in-hole")]
        }
    };
    if external_robot {
        specs.retain(|s| s.bin != "lfd-sim");
    }
    if let Some(port) = launch.view_port {
        // First, so that it sees the first episode from its start.
        specs.insert(0, view_spec(port));
    }
    specs
}

/// `lfd-view` with its Foxglove WebSocket server on `port` (loopback).
pub(crate) fn view_spec(port: u16) -> Spec {
    Spec {
        name: "view",
        bin: "lfd-view",
        args: vec!["--port".into(), port.to_string()],
    }
}

/// The (service, key below the prefix) publishers that must have a subscriber before an
/// episode starts; `controller` is the name of the service that publishes the commands.
pub(crate) fn required_edges(
    task: Task,
    controller: &'static str,
) -> Vec<(&'static str, &'static str)> {
    let mut edges = vec![("sim", "robot/state"), (controller, "robot/command")];
    if task == Task::PegInHole {
        edges.extend([
            ("sim", "camera/cam1/frame"),
            ("sim", "camera/cam2/frame"),
            ("vision", "vision/pixel_state"),
        ]);
    }
    edges
}

/// What a deployment adds to the services it starts.
pub(crate) trait Customise {
    /// Adds to `spec` (a service started on `host`) its `[services.NAME] args` and zenoh file.
    fn customise(&self, host: &Host, spec: &mut Spec);
}

impl Customise for Deployment {
    fn customise(&self, host: &Host, spec: &mut Spec) {
        if let Some(extra) = self.descriptor.services.get(spec.name) {
            spec.args.extend(extra.args.iter().cloned());
        }
        if let Some(config) = self.zenoh_config_of(host, spec.name) {
            spec.args
                .extend(["--zenoh-config".to_owned(), config.display().to_string()]);
        }
    }
}
