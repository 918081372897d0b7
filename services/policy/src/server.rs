//! The policy server's state, apart from the bus: the models and their versions, the
//! controller built from them, the combination, and what one robot state is answered with.
//! No maths here: the fused policy is [`lfd_tasks::Controller`]'s.

use lfd_msg::policy::{CommandGaussian, ExpertOutput};
use lfd_msg::robot::{ControlMode, RobotState};
use lfd_tasks::{CalibrationModel, Combination, Controller, Observation, Task, TaskModel};
use policy::Gaussian;

/// The control mode a task's command is sent in: obstacle `joint_velocity`, peg-in-hole
/// `cartesian_velocity`, wiping `cartesian_force`.
pub fn mode_of(task: Task) -> ControlMode {
    match task {
        Task::Obstacle => ControlMode::JointVelocity,
        Task::PegInHole => ControlMode::CartesianVelocity,
        Task::Wiping => ControlMode::CartesianForce,
    }
}

/// The controller's view of a robot state `t_secs` into its episode, with the peg-in-hole
/// pixel state `x_px` when there is one.
pub fn observation(state: &RobotState, t_secs: f64, pixels: Option<[f64; 4]>) -> Observation {
    Observation {
        t_secs,
        q_rad: state.q_rad,
        ee_pos_metres: state.ee_pos_metres,
        ee_vel_metres_per_sec: state.ee_vel_metres_per_sec,
        pixels,
    }
}

/// A Gaussian on the wire: its mean and its precision, row-major; `None` if a value is not
/// finite.
pub fn command_gaussian(g: &Gaussian) -> Option<CommandGaussian> {
    let p = g.precision_ref();
    let n = g.dim();
    let mut precision = Vec::with_capacity(n * n);
    for i in 0..n {
        for j in 0..n {
            precision.push(p[(i, j)]);
        }
    }
    let mean: Vec<f64> = g.mean().iter().copied().collect();
    let finite = mean.iter().chain(&precision).all(|v| v.is_finite());
    finite.then_some(CommandGaussian { mean, precision })
}

/// What one robot state is answered with.
#[derive(Debug, Clone, PartialEq)]
pub struct Decision {
    /// The command's mode (`hold` for the safe command).
    pub mode: ControlMode,
    /// The command's values: the fused mean clamped to the mode's limit (empty for `hold`).
    pub command: Vec<f64>,
    /// Why the safe command was sent (`None` when the policy's was).
    pub safe_reason: Option<String>,
    /// The fused distribution (`None` with the safe command).
    pub fused: Option<CommandGaussian>,
    /// Each expert's distribution, in the combination's order.
    pub experts: Vec<ExpertOutput>,
}

impl Decision {
    fn hold(reason: String) -> Self {
        Decision {
            mode: ControlMode::Hold,
            command: Vec::new(),
            safe_reason: Some(reason),
            fused: None,
            experts: Vec::new(),
        }
    }
}

/// What became of a model offered to the server.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Offer {
    /// Taken: it is the model in use from the next state on.
    Taken {
        /// The version replaced (0: none).
        previous: u64,
    },
    /// Not newer than the model in use: ignored.
    Stale {
        /// The version in use.
        current: u64,
    },
}

/// The models, their versions, the controller and the counters of one policy server.
#[derive(Debug)]
pub struct PolicyCore {
    task: Task,
    combination: Combination,
    model: Option<TaskModel>,
    model_version: u64,
    calibration: Option<CalibrationModel>,
    calibration_version: u64,
    controller: Option<Controller>,
    /// States answered with the policy's command.
    pub commands: u64,
    /// States answered with the safe command.
    pub safe_commands: u64,
}

impl PolicyCore {
    /// A server for `task` fusing `combination` (checked), with no model yet.
    pub fn new(task: Task, combination: Combination) -> Result<Self, String> {
        combination.check_for(task).map_err(|e| e.to_string())?;
        Ok(PolicyCore {
            task,
            combination,
            model: None,
            model_version: 0,
            calibration: None,
            calibration_version: 0,
            controller: None,
            commands: 0,
            safe_commands: 0,
        })
    }

    /// The task.
    pub fn task(&self) -> Task {
        self.task
    }

    /// The combination in use.
    pub fn combination(&self) -> &Combination {
        &self.combination
    }

    /// Version of the task model in use (0: none, or a file without a version).
    pub fn model_version(&self) -> u64 {
        self.model_version
    }

    /// Version of the calibration model in use (0: none, or a file without a version).
    pub fn calibration_version(&self) -> u64 {
        self.calibration_version
    }

    /// Whether a controller is ready (the models it needs are loaded).
    pub fn is_ready(&self) -> bool {
        self.controller.is_some()
    }

    fn build(
        &self,
        model: Option<&TaskModel>,
        calibration: Option<&CalibrationModel>,
    ) -> Result<Option<Controller>, String> {
        let Some(model) = model else {
            return Ok(None);
        };
        if self.task == Task::PegInHole && calibration.is_none() {
            return Ok(None); // waits for the calibration
        }
        // The observations' `t_secs` count from the episode's start (the service's clock): a
        // controller built during an episode (a model update) goes on at the episode's time;
        // `reset_episode` restarts it at the next episode's first state.
        let mut c = Controller::new(model, calibration, &self.combination)
            .map_err(|e| format!("cannot build the {} policy: {e}", self.combination))?;
        c.join_episode();
        Ok(Some(c))
    }

    /// Offers a task model of `version`: taken if newer than the one in use, for this task,
    /// and a controller can be built from it (else `Err`, and the old model stays).
    pub fn offer_model(&mut self, model: TaskModel, version: u64) -> Result<Offer, String> {
        if self.model.is_some() && version <= self.model_version {
            return Ok(Offer::Stale {
                current: self.model_version,
            });
        }
        if model.task != self.task {
            return Err(format!(
                "the model is for {}, this server runs {}",
                model.task, self.task
            ));
        }
        let controller = self.build(Some(&model), self.calibration.as_ref())?;
        let previous = self.model_version;
        self.controller = controller;
        self.model = Some(model);
        self.model_version = version;
        Ok(Offer::Taken { previous })
    }

    /// Offers a calibration model of `version` (peg-in-hole only), as [`Self::offer_model`].
    pub fn offer_calibration(
        &mut self,
        calibration: CalibrationModel,
        version: u64,
    ) -> Result<Offer, String> {
        if self.task != Task::PegInHole {
            return Err(format!("{} uses no calibration model", self.task));
        }
        if self.calibration.is_some() && version <= self.calibration_version {
            return Ok(Offer::Stale {
                current: self.calibration_version,
            });
        }
        let controller = self.build(self.model.as_ref(), Some(&calibration))?;
        let previous = self.calibration_version;
        self.controller = controller;
        self.calibration = Some(calibration);
        self.calibration_version = version;
        Ok(Offer::Taken { previous })
    }

    /// Switches the combination from the next state on; refused (with the reason) for an
    /// expert the task does not have or the models cannot provide.
    pub fn set_combination(&mut self, combination: Combination) -> Result<(), String> {
        combination
            .check_for(self.task)
            .map_err(|e| e.to_string())?;
        if let Some(c) = &mut self.controller {
            c.set_combination(&combination)
                .map_err(|e| format!("cannot switch to {combination}: {e}"))?;
        }
        self.combination = combination;
        Ok(())
    }

    /// A new episode starts (the time-dependent experts restart).
    pub fn reset_episode(&mut self) {
        if let Some(c) = &mut self.controller {
            c.reset();
        }
    }

    /// Joins an episode under way: the observations' `t_secs` count from its start (a server
    /// restarted mid-episode goes on with the time-dependent experts where they were).
    pub fn join_episode(&mut self) {
        if let Some(c) = &mut self.controller {
            c.join_episode();
        }
    }

    /// The safe command for a state the server cannot act on, and why (counted).
    pub fn safe(&mut self, reason: String) -> Decision {
        self.safe_commands += 1;
        Decision::hold(reason)
    }

    /// Why no policy can run now (`None` when a controller is ready).
    fn not_ready_reason(&self) -> Option<String> {
        if self.controller.is_some() {
            return None;
        }
        let key = self.task.name();
        Some(if self.model.is_none() {
            format!("no task model loaded (give --model, or wait for a learner/model/{key} update)")
        } else {
            "no calibration model loaded (give --calibration, or wait for a \
             learner/model/calibration update)"
                .to_owned()
        })
    }

    /// One control step: the policy's command for `obs` (the fused mean, clamped to the mode's
    /// limit), or the safe command with the reason. Never a non-finite value.
    pub fn act(&mut self, obs: &Observation) -> Decision {
        if let Some(reason) = self.not_ready_reason() {
            return self.safe(reason);
        }
        let controller = self.controller.as_mut().expect("ready");
        let step = match controller.step(obs) {
            Ok(s) => s,
            Err(e) => return self.safe(format!("the policy failed: {e}")),
        };
        let Some(fused) = command_gaussian(&step.fused) else {
            return self.safe("the fused distribution is not finite".into());
        };
        let mut experts = Vec::with_capacity(step.experts.len());
        for (kind, g) in &step.experts {
            match command_gaussian(g) {
                Some(gaussian) => experts.push(ExpertOutput {
                    name: kind.short().to_owned(),
                    gaussian,
                }),
                None => {
                    return self.safe(format!(
                        "expert {} gave a non-finite distribution",
                        kind.short()
                    ));
                }
            }
        }
        let mode = mode_of(self.task);
        if fused.mean.len() != mode.len() {
            return self.safe(format!(
                "the policy gave {} values, mode {} takes {}",
                fused.mean.len(),
                mode.name(),
                mode.len()
            ));
        }
        let mut command = fused.mean.clone();
        mode.limit().clamp(&mut command);
        self.commands += 1;
        Decision {
            mode,
            command,
            safe_reason: None,
            fused: Some(fused),
            experts,
        }
    }
}
