//! The vocabulary of `lfd run` and of the launch descriptors: the tasks, where the robot and
//! the cameras are, and the controller a `--policy` (or a descriptor's `policy`) names.
//!
//! This is what a run *is* (task, devices, controller), parsed and checked; it is not how the
//! services are started (the `lfd` binary's supervisor) and knows nothing of zenoh.

use anyhow::{Result, anyhow, bail};

/// The tasks `lfd run` knows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Task {
    /// The simulator's smoke scene and lfd-vision: tracking error against the ground truth.
    Smoke,
    /// Obstacle navigation: lfd-sim and the controller (lfd-policy, or lfd-expert with
    /// `--policy expert`).
    Obstacle,
    /// Peg-in-hole: lfd-sim, lfd-vision and the controller (lfd-policy, or lfd-expert
    /// --wait-pixels with `--policy expert`).
    PegInHole,
    /// Board wiping: lfd-sim and the controller (lfd-policy, or lfd-expert with
    /// `--policy expert`).
    Wiping,
}

impl Task {
    /// The name on the command line and of the scene.
    pub fn name(self) -> &'static str {
        match self {
            Task::Smoke => "smoke",
            Task::Obstacle => "obstacle",
            Task::PegInHole => "peg-in-hole",
            Task::Wiping => "wiping",
        }
    }
}

/// Where the robot of `lfd run` is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RobotSource {
    /// lfd-sim, started by `lfd run`.
    #[default]
    Sim,
    /// A driver started by someone else that speaks the topic contract (`deploy/CONTRACT.md`,
    /// section 14): `lfd run` starts no simulator and waits for it.
    External,
}

/// Where the peg-in-hole camera frames come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CameraSource {
    /// lfd-sim renders them.
    #[default]
    Sim,
    /// External camera drivers publishing `camera/{cam1,cam2}/frame`, or the devices given
    /// with `--camera-source`, read by lfd-vision itself; the simulator (if any) renders none.
    External,
}

/// Who drives the arm in `lfd run`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Controller {
    /// lfd-expert, the scripted demonstrator.
    Expert,
    /// lfd-policy with this combination of experts.
    Policy(lfd_tasks::Combination),
}

impl Task {
    /// The learned task of a run task (smoke has none).
    pub fn learned(self) -> Option<lfd_tasks::Task> {
        match self {
            Task::Smoke => None,
            Task::Obstacle => Some(lfd_tasks::Task::Obstacle),
            Task::PegInHole => Some(lfd_tasks::Task::PegInHole),
            Task::Wiping => Some(lfd_tasks::Task::Wiping),
        }
    }
}

/// The controller `--policy` names for `task`; the error says what is available.
pub fn controller(task: Task, policy: Option<&str>) -> Result<Controller> {
    let Some(learned) = task.learned() else {
        return match policy {
            None | Some("expert") => Ok(Controller::Expert),
            Some(other) => bail!(
                "--policy {other}: the smoke task has no controller to choose (it only tracks \
                 the cameras); leave --policy out"
            ),
        };
    };
    let combination = match policy {
        Some("expert") => return Ok(Controller::Expert),
        None => learned.default_combination(),
        Some(text) => text.parse::<lfd_tasks::Combination>().map_err(|e| {
            anyhow!("--policy {text}: {e}; or `expert` for the scripted demonstrator (lfd-expert)")
        })?,
    };
    combination.check_for(learned).map_err(|e| {
        anyhow!(
            "--policy {combination}: {e} (default {}), or `expert` for the scripted \
             demonstrator",
            learned.default_combination()
        )
    })?;
    Ok(Controller::Policy(combination))
}
