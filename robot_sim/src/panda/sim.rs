//! [`PandaSim`]: the Panda in one of the task scenes, driven by one of three control modes.
//!
//! This module has the lifecycle (construction, [`PandaSim::reset`], [`PandaSim::set_posture`],
//! [`PandaSim::command`], [`PandaSim::apply_wrench`], [`PandaSim::step`]); the control laws and
//! their maths are in [`super::control`], what the simulation reports in [`super::state`]
//! ([`super::RobotState`], what a real Panda's driver publishes, and [`super::SceneTruth`],
//! privileged scene state that only a simulation has).
//!
//! Every physics step (1 kHz) computes joint torques (newton metres, clamped to
//! [`TAU_MAX_NEWTON_METRES`]) for the motors from the current [`Command`].
//! Non-finite commands are rejected ([`SimError::InvalidCommand`]) and the robot then holds its
//! posture. `PandaSim` has no global state and is `Send`.

pub use super::control::{CARTESIAN_SPEED_MAX_METRES_PER_SEC, FORCE_MAX_NEWTONS, LIMIT_MARGIN_RAD};

use super::control::{self, Jac6, Mat7, Refs, Vec7};
use super::{DQ_MAX_RAD_PER_SEC, N_JOINTS, Q_MAX_RAD, Q_MIN_RAD, TAU_MAX_NEWTON_METRES};
use crate::SimError;
use crate::scenes::{self, CARRIER_START_METRES, CARRIER_TRAVEL_METRES, Scene};
use mujoco_rs::prelude::*;
use nalgebra::{Matrix3, UnitQuaternion, Vector2, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// Largest duration of one [`PandaSim::step`] call (seconds).
pub const STEP_MAX_SECS: f64 = 10.0;
/// Amplitude of the seeded uniform perturbation of the home posture at construction (radians).
pub const INITIAL_JITTER_RAD: f64 = 0.02;
/// Largest speed of the peg-in-hole receptacle carrier (metres per second).
pub const CARRIER_SPEED_MAX_METRES_PER_SEC: f64 = 0.2;
/// Largest force of an external push ([`PandaSim::apply_wrench`], newtons).
pub const PUSH_FORCE_MAX_NEWTONS: f64 = 200.0;
/// Largest duration of an external push (seconds).
pub const PUSH_MAX_SECS: f64 = 10.0;

/// Checks a push for [`PandaSim::apply_wrench`] without applying it (e.g. before scheduling
/// it): every value finite, a force of at most [`PUSH_FORCE_MAX_NEWTONS`], a duration in
/// `(0, PUSH_MAX_SECS]`.
pub fn check_push(
    force_newtons: [f64; 3],
    torque_newton_metres: [f64; 3],
    duration_secs: f64,
) -> Result<(), SimError> {
    let invalid = |reason: String| SimError::InvalidCommand {
        command: "push",
        reason,
    };
    if force_newtons
        .iter()
        .chain(&torque_newton_metres)
        .chain(std::iter::once(&duration_secs))
        .any(|v| !v.is_finite())
    {
        return Err(invalid(format!(
            "non-finite force {force_newtons:?}, torque {torque_newton_metres:?} or \
             duration {duration_secs}"
        )));
    }
    let f = Vector3::from(force_newtons).norm();
    if f > PUSH_FORCE_MAX_NEWTONS {
        return Err(invalid(format!(
            "force of {f} N above the largest push, {PUSH_FORCE_MAX_NEWTONS} N"
        )));
    }
    if duration_secs <= 0.0 || duration_secs > PUSH_MAX_SECS {
        return Err(invalid(format!(
            "duration {duration_secs} s outside (0, {PUSH_MAX_SECS}] s"
        )));
    }
    Ok(())
}

/// What the arm is asked to do until the next command.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Command {
    /// Hold the posture the arm had when the command was given.
    Hold,
    /// Joint velocities (radians per second).
    JointVelocity {
        /// Desired joint velocities.
        dq_rad_per_sec: [f64; N_JOINTS],
    },
    /// Peg-tip linear velocity in the world frame (metres per second), orientation held.
    CartesianVelocity {
        /// Desired linear velocity.
        v_metres_per_sec: [f64; 3],
    },
    /// Force applied by the peg tip, world frame (newtons), orientation held.
    CartesianForce {
        /// Desired force.
        force_newtons: [f64; 3],
    },
}

impl Command {
    /// A short name of the mode, for messages.
    pub fn kind(&self) -> &'static str {
        match self {
            Command::Hold => "hold",
            Command::JointVelocity { .. } => "joint velocity",
            Command::CartesianVelocity { .. } => "Cartesian velocity",
            Command::CartesianForce { .. } => "Cartesian force",
        }
    }

    /// The command's values in the units of its mode (empty for [`Command::Hold`]).
    pub fn values(&self) -> &[f64] {
        match self {
            Command::Hold => &[],
            Command::JointVelocity { dq_rad_per_sec } => dq_rad_per_sec,
            Command::CartesianVelocity { v_metres_per_sec } => v_metres_per_sec,
            Command::CartesianForce { force_newtons } => force_newtons,
        }
    }

    fn same_mode(&self, other: &Command) -> bool {
        std::mem::discriminant(self) == std::mem::discriminant(other)
    }
}

/// What happened during one [`PandaSim::step`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StepInfo {
    /// Simulation time after the step (seconds).
    pub time_secs: f64,
    /// Physics steps taken.
    pub substeps: usize,
    /// Some commanded velocity or force was clamped to its limit.
    pub command_clamped: bool,
    /// Some motor torque was clamped to its limit.
    pub torque_saturated: bool,
    /// Some joint was held at its position limit.
    pub at_position_limit: bool,
}

#[derive(Debug, Clone)]
pub(super) struct Ids {
    pub(super) ee_site: usize,
    pub(super) arm_bodies: std::ops::RangeInclusive<usize>,
    pub(super) board_geom: Option<usize>,
    pub(super) receptacle_body: Option<usize>,
    pub(super) hole_top_site: Option<usize>,
    pub(super) peg_geom: usize,
    /// Peg-in-hole: the carrier's body and its x and y actuators.
    pub(super) carrier: Option<(usize, [usize; 2])>,
}

/// An external push on the hand ([`PandaSim::apply_wrench`]).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Push {
    /// Force then torque, world frame (newtons, newton metres).
    wrench: [f64; 6],
    /// Physics steps it still acts for.
    substeps_left: usize,
}

/// A Panda in a task scene (see the module docs and [`super::control`] for the control laws).
#[derive(Debug)]
pub struct PandaSim {
    pub(super) scene: Scene,
    pub(super) model: Arc<MjModel>,
    pub(super) data: MjData<Arc<MjModel>>,
    pub(super) ids: Ids,
    command: Command,
    refs: Refs,
    /// Peg-in-hole: the carrier's target and its current (rate-limited) setpoint, world x, y.
    carrier_target_metres: Option<Vector2<f64>>,
    carrier_setpoint_metres: Vector2<f64>,
    pub(super) last_tau: Vec7,
    hand_body: usize,
    push: Option<Push>,
}

impl PandaSim {
    /// Loads `scene` and starts at its `home` keyframe with the arm's posture perturbed by a
    /// seeded uniform jitter of [`INITIAL_JITTER_RAD`] per joint.
    pub fn new(scene: Scene, seed: u64) -> Result<Self, SimError> {
        if !scene.has_arm() {
            return Err(SimError::NoArm(scene.name()));
        }
        let model = scene.load()?;
        for j in 0..N_JOINTS {
            let name = format!("joint{}", j + 1);
            let id = model
                .name_to_id(MjtObjBase::mjOBJ_JOINT, &name)
                .ok_or_else(|| SimError::ArmLayout {
                    joint: name.clone(),
                    expected: j,
                })?;
            if id != j
                || model.jnt_qposadr()[id] as usize != j
                || model.jnt_dofadr()[id] as usize != j
                || model.actuator_trnid()[j][0] as usize != j
            {
                return Err(SimError::ArmLayout {
                    joint: name,
                    expected: j,
                });
            }
        }
        let ids = Ids {
            ee_site: scenes::site_id(&model, "ee")?,
            arm_bodies: scenes::body_id(&model, "link0")?..=scenes::body_id(&model, "hand")?,
            board_geom: (scene == Scene::Wiping)
                .then(|| scenes::geom_id(&model, "board"))
                .transpose()?,
            receptacle_body: (scene == Scene::PegInHole)
                .then(|| scenes::body_id(&model, "receptacle"))
                .transpose()?,
            hole_top_site: (scene == Scene::PegInHole)
                .then(|| scenes::site_id(&model, "hole_top"))
                .transpose()?,
            peg_geom: scenes::geom_id(&model, "peg")?,
            carrier: (scene == Scene::PegInHole)
                .then(|| carrier_ids(&model))
                .transpose()?,
        };
        let hand_body = scenes::body_id(&model, "hand")?;
        let mut data = MjData::new(model.clone());
        data.reset_keyframe(0).map_err(|e| SimError::Model {
            name: scene.name().to_owned(),
            reason: format!("no home keyframe: {e}"),
        })?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        {
            let qpos = data.qpos_mut();
            for j in 0..N_JOINTS {
                let q = qpos[j] + rng.random_range(-INITIAL_JITTER_RAD..=INITIAL_JITTER_RAD);
                qpos[j] = q.clamp(
                    Q_MIN_RAD[j] + LIMIT_MARGIN_RAD,
                    Q_MAX_RAD[j] - LIMIT_MARGIN_RAD,
                );
            }
        }
        data.forward();
        let mut sim = PandaSim {
            scene,
            model,
            data,
            ids,
            command: Command::Hold,
            refs: Refs {
                q_ref: Vec7::zeros(),
                dq_d_prev: Vec7::zeros(),
                x_ref: Vector3::zeros(),
                rot_ref: UnitQuaternion::identity(),
                q_posture: Vec7::zeros(),
            },
            carrier_target_metres: None,
            carrier_setpoint_metres: Vector2::new(CARRIER_START_METRES[0], CARRIER_START_METRES[1]),
            last_tau: Vec7::zeros(),
            hand_body,
            push: None,
        };
        sim.reset_refs();
        Ok(sim)
    }

    /// Starts a new episode: restores the scene to its `home` keyframe (the receptacle and its
    /// carrier too, time 0), clears the command (to [`Command::Hold`]), the carrier target and
    /// any push, and places the arm at rest at `posture_rad`, or, if `None`, at
    /// [`crate::episodes::start_posture`]`(scene, seed)`. The state after a reset depends only on
    /// the scene, `seed` and `posture_rad`, not on what the simulation did before.
    pub fn reset(
        &mut self,
        seed: u64,
        posture_rad: Option<[f64; N_JOINTS]>,
    ) -> Result<(), SimError> {
        let q = match posture_rad {
            Some(q) => q,
            None => crate::episodes::start_posture(self.scene, seed)?,
        };
        self.reset_to_keyframe()?;
        self.carrier_target_metres = None;
        self.carrier_setpoint_metres =
            Vector2::new(CARRIER_START_METRES[0], CARRIER_START_METRES[1]);
        self.last_tau = Vec7::zeros();
        self.push = None;
        self.set_posture(&q)
    }

    /// `mj_resetDataKeyframe` on the `home` keyframe (which also zeroes `ctrl` and
    /// `xfrc_applied`), then `mj_forward`.
    fn reset_to_keyframe(&mut self) -> Result<(), SimError> {
        self.data.reset_keyframe(0).map_err(|e| SimError::Model {
            name: self.scene.name().to_owned(),
            reason: format!("no home keyframe: {e}"),
        })?;
        self.data.forward();
        Ok(())
    }

    /// The scene.
    pub fn scene(&self) -> Scene {
        self.scene
    }

    /// The name of geom `id` in the scene's model (`geom {id}` for an unnamed one), and of
    /// the body it belongs to: `name (body)`, for messages about contacts.
    pub fn geom_label(&self, id: usize) -> String {
        use mujoco_rs::prelude::*;
        let model = self.model();
        let geom = model
            .id_to_name(MjtObjBase::mjOBJ_GEOM, id)
            .map_or_else(|| format!("geom {id}"), str::to_owned);
        let body = model
            .geom_bodyid()
            .get(id)
            .and_then(|&b| model.id_to_name(MjtObjBase::mjOBJ_BODY, b as usize));
        match body {
            Some(b) if b != geom => format!("{geom} ({b})"),
            _ => geom,
        }
    }

    /// The compiled model.
    pub fn model(&self) -> &Arc<MjModel> {
        &self.model
    }

    /// The MuJoCo state (e.g. for [`crate::render::StateSnapshot::of`]).
    pub fn data(&self) -> &MjData<Arc<MjModel>> {
        &self.data
    }

    /// The active command.
    pub fn current_command(&self) -> Command {
        self.command
    }

    /// Places the arm at `q_rad` at rest (radians, within the limits) and holds it there.
    pub fn set_posture(&mut self, q_rad: &[f64; N_JOINTS]) -> Result<(), SimError> {
        for (j, q) in q_rad.iter().enumerate() {
            if !q.is_finite() || *q < Q_MIN_RAD[j] || *q > Q_MAX_RAD[j] {
                return Err(SimError::InvalidCommand {
                    command: "set posture",
                    reason: format!(
                        "joint {} at {q} rad is outside [{}, {}]",
                        j + 1,
                        Q_MIN_RAD[j],
                        Q_MAX_RAD[j]
                    ),
                });
            }
        }
        self.data.qpos_mut()[..N_JOINTS].copy_from_slice(q_rad);
        self.data.qvel_mut()[..N_JOINTS].fill(0.0);
        self.data.forward();
        self.command = Command::Hold;
        self.reset_refs();
        Ok(())
    }

    /// Peg-in-hole: moves the receptacle's carrier plate towards `target_xy_metres` (world x, y,
    /// within [`CARRIER_TRAVEL_METRES`] of the start) at [`CARRIER_SPEED_MAX_METRES_PER_SEC`]
    /// under position control; the free-standing receptacle rides on it by friction.
    pub fn set_carrier_target(&mut self, target_xy_metres: [f64; 2]) -> Result<(), SimError> {
        if self.ids.carrier.is_none() {
            return Err(SimError::InvalidCommand {
                command: "carrier target",
                reason: format!("scene `{}` has no receptacle carrier", self.scene.name()),
            });
        }
        let out_of_travel = (0..2)
            .any(|i| (target_xy_metres[i] - CARRIER_START_METRES[i]).abs() > CARRIER_TRAVEL_METRES);
        if target_xy_metres.iter().any(|v| !v.is_finite()) || out_of_travel {
            return Err(SimError::InvalidCommand {
                command: "carrier target",
                reason: format!(
                    "target {target_xy_metres:?} is not finite or farther than \
                     {CARRIER_TRAVEL_METRES} m from the start {CARRIER_START_METRES:?}"
                ),
            });
        }
        self.carrier_target_metres = Some(Vector2::from(target_xy_metres));
        Ok(())
    }

    /// Sets the command used from the next physics step on. A command with a non-finite value
    /// is rejected and the arm switches to [`Command::Hold`].
    pub fn command(&mut self, command: Command) -> Result<(), SimError> {
        if let Some(bad) = command.values().iter().find(|v| !v.is_finite()) {
            let kind = command.kind();
            self.command = Command::Hold;
            self.reset_refs();
            return Err(SimError::InvalidCommand {
                command: kind,
                reason: format!("non-finite value {bad}"),
            });
        }
        if !command.same_mode(&self.command) || command == Command::Hold {
            self.reset_refs();
        }
        self.command = command;
        Ok(())
    }

    /// Pushes the hand with `force_newtons` and `torque_newton_metres` (world frame, at the hand
    /// body's centre of mass, through MuJoCo's `xfrc_applied`) for `duration_secs` of simulated
    /// time (rounded to whole physics steps, at least one), from the next [`PandaSim::step`] on;
    /// the push is then cleared automatically. A new push replaces the active one. The control
    /// laws do not know about it: it is an external disturbance.
    pub fn apply_wrench(
        &mut self,
        force_newtons: [f64; 3],
        torque_newton_metres: [f64; 3],
        duration_secs: f64,
    ) -> Result<(), SimError> {
        check_push(force_newtons, torque_newton_metres, duration_secs)?;
        let timestep = self.model().ffi().opt.timestep;
        let mut wrench = [0.0; 6];
        wrench[..3].copy_from_slice(&force_newtons);
        wrench[3..].copy_from_slice(&torque_newton_metres);
        self.push = Some(Push {
            wrench,
            substeps_left: ((duration_secs / timestep).round() as usize).max(1),
        });
        Ok(())
    }

    /// Whether a push is still acting.
    pub fn push_active(&self) -> bool {
        self.push.is_some()
    }

    /// Advances the simulation by `dt_secs`, a positive multiple of the timestep.
    pub fn step(&mut self, dt_secs: f64) -> Result<StepInfo, SimError> {
        let timestep = self.model().ffi().opt.timestep;
        let n = (dt_secs / timestep).round();
        if !dt_secs.is_finite()
            || dt_secs > STEP_MAX_SECS
            || n < 1.0
            || (n * timestep - dt_secs).abs() > 1e-6 * timestep.max(dt_secs)
        {
            return Err(SimError::InvalidStep {
                dt_secs,
                timestep_secs: timestep,
                max_secs: STEP_MAX_SECS,
            });
        }
        let n = n as usize;
        let mut info = StepInfo {
            time_secs: 0.0,
            substeps: n,
            command_clamped: false,
            torque_saturated: false,
            at_position_limit: false,
        };
        for _ in 0..n {
            self.data.step1();
            self.move_carrier(timestep);
            let tau = self.control(timestep, &mut info);
            let ctrl = self.data.ctrl_mut();
            for j in 0..N_JOINTS {
                let limit = TAU_MAX_NEWTON_METRES[j];
                info.torque_saturated |= tau[j].abs() > limit;
                ctrl[j] = tau[j].clamp(-limit, limit);
                self.last_tau[j] = ctrl[j];
            }
            self.apply_push();
            self.data.step2();
            self.expire_push();
            if !self.state_is_finite() {
                let time_secs = self.data.time();
                self.reset_to_keyframe()?;
                self.push = None;
                self.command = Command::Hold;
                self.reset_refs();
                return Err(SimError::Diverged { time_secs });
            }
        }
        self.data.forward();
        info.time_secs = self.data.time();
        Ok(info)
    }

    fn state_is_finite(&self) -> bool {
        self.data.qpos().iter().all(|v| v.is_finite())
            && self.data.qvel().iter().all(|v| v.is_finite())
    }

    pub(super) fn q(&self) -> Vec7 {
        Vec7::from_column_slice(&self.data.qpos()[..N_JOINTS])
    }

    pub(super) fn dq(&self) -> Vec7 {
        Vec7::from_column_slice(&self.data.qvel()[..N_JOINTS])
    }

    pub(super) fn ee_pose(&self) -> (Vector3<f64>, Matrix3<f64>) {
        let p = self.data.site_xpos()[self.ids.ee_site];
        let m = self.data.site_xmat()[self.ids.ee_site];
        (Vector3::from(p), Matrix3::from_row_slice(&m))
    }

    /// The 6x7 site Jacobian of the peg tip (linear rows first), world frame.
    pub(super) fn jacobian(&self) -> Jac6 {
        let nv = self.model().ffi().nv as usize;
        let (jp, jr) = self.data.jac_site(true, true, self.ids.ee_site);
        Jac6::from_fn(|r, c| {
            if r < 3 {
                jp[r * nv + c]
            } else {
                jr[(r - 3) * nv + c]
            }
        })
    }

    fn mass_matrix(&self) -> Mat7 {
        let nv = self.model().ffi().nv as usize;
        let mut full = vec![0.0; nv * nv];
        self.data
            .full_m(&mut full)
            .expect("buffer sized nv * nv for mj_fullM");
        Mat7::from_fn(|r, c| full[r * nv + c])
    }

    fn bias(&self) -> Vec7 {
        Vec7::from_column_slice(&self.data.qfrc_bias()[..N_JOINTS])
    }

    fn reset_refs(&mut self) {
        let (x, rot) = self.ee_pose();
        self.refs = Refs::hold(self.q(), self.dq(), x, &rot);
    }

    /// Sets `xfrc_applied` of the hand for this physics step from the active push, if any.
    fn apply_push(&mut self) {
        if let Some(push) = &mut self.push {
            push.substeps_left -= 1;
            self.data.xfrc_applied_mut()[self.hand_body] = push.wrench;
        }
    }

    /// After a physics step: ends a push whose time is up (zeroing `xfrc_applied`).
    fn expire_push(&mut self) {
        if self.push.is_some_and(|p| p.substeps_left == 0) {
            self.push = None;
            self.data.xfrc_applied_mut()[self.hand_body] = [0.0; 6];
        }
    }

    fn move_carrier(&mut self, dt_secs: f64) {
        let Some((_, actuators)) = self.ids.carrier else {
            return;
        };
        if let Some(target) = self.carrier_target_metres {
            let delta = target - self.carrier_setpoint_metres;
            let max_step = CARRIER_SPEED_MAX_METRES_PER_SEC * dt_secs;
            let step = if delta.norm() > max_step {
                delta * (max_step / delta.norm())
            } else {
                delta
            };
            self.carrier_setpoint_metres += step;
        }
        let ctrl = self.data.ctrl_mut();
        for (i, &a) in actuators.iter().enumerate() {
            ctrl[a] = self.carrier_setpoint_metres[i] - CARRIER_START_METRES[i];
        }
    }

    /// Motor torques for the current command (before clamping), from [`super::control`].
    fn control(&mut self, dt_secs: f64, info: &mut StepInfo) -> Vec7 {
        let (q, dq) = (self.q(), self.dq());
        match self.command {
            Command::Hold => self.joint_velocity_torque(Vec7::zeros(), &q, &dq, dt_secs, info),
            Command::JointVelocity { dq_rad_per_sec } => {
                let mut dq_d = Vec7::from(dq_rad_per_sec);
                for j in 0..N_JOINTS {
                    let limit = DQ_MAX_RAD_PER_SEC[j];
                    info.command_clamped |= dq_d[j].abs() > limit;
                    dq_d[j] = dq_d[j].clamp(-limit, limit);
                }
                self.joint_velocity_torque(dq_d, &q, &dq, dt_secs, info)
            }
            Command::CartesianVelocity { v_metres_per_sec } => {
                let mut v = Vector3::from(v_metres_per_sec);
                if v.norm() > CARTESIAN_SPEED_MAX_METRES_PER_SEC {
                    info.command_clamped = true;
                    v *= CARTESIAN_SPEED_MAX_METRES_PER_SEC / v.norm();
                }
                let (x, rot) = self.ee_pose();
                let jac = self.jacobian();
                let dq_d =
                    control::differential_ik(&mut self.refs, v, &x, &rot, &jac, &q, dt_secs, info);
                self.joint_velocity_torque(dq_d, &q, &dq, dt_secs, info)
            }
            Command::CartesianForce { force_newtons } => {
                let mut f = Vector3::from(force_newtons);
                if f.norm() > FORCE_MAX_NEWTONS {
                    info.command_clamped = true;
                    f *= FORCE_MAX_NEWTONS / f.norm();
                }
                let (_, rot) = self.ee_pose();
                control::force_torque(&self.refs, f, &self.jacobian(), &rot, &q, &dq, &self.bias())
            }
        }
    }

    fn joint_velocity_torque(
        &mut self,
        dq_d: Vec7,
        q: &Vec7,
        dq: &Vec7,
        dt_secs: f64,
        info: &mut StepInfo,
    ) -> Vec7 {
        let (mass, bias) = (self.mass_matrix(), self.bias());
        control::joint_velocity_torque(&mut self.refs, dq_d, q, dq, &mass, &bias, dt_secs, info)
    }
}

fn carrier_ids(model: &MjModel) -> Result<(usize, [usize; 2]), SimError> {
    let body = scenes::body_id(model, "receptacle_carrier")?;
    let mut actuators = [0; 2];
    for (slot, name) in actuators.iter_mut().zip(["carrier_x", "carrier_y"]) {
        *slot = model
            .name_to_id(MjtObjBase::mjOBJ_ACTUATOR, name)
            .ok_or_else(|| SimError::UnknownName {
                kind: "actuator",
                name: name.to_owned(),
                available: crate::camera::names(
                    model,
                    MjtObjBase::mjOBJ_ACTUATOR,
                    model.ffi().nu as usize,
                ),
            })?;
    }
    Ok((body, actuators))
}
