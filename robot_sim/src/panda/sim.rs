//! [`PandaSim`]: the Panda in one of the task scenes, driven by one of three control modes.
//!
//! Every physics step (1 kHz) computes joint torques `tau` (newton metres, clamped to
//! [`TAU_MAX_NEWTON_METRES`]) for the motors from the current [`Command`]:
//!
//! - **Joint velocity** (`x = q`, `u = dq`): `dq_d` is clamped to [`DQ_MAX_RAD_PER_SEC`], its rate
//!   of change to [`DDQ_MAX_RAD_PER_SEC2`], and to a braking envelope
//!   `|dq_d| <= sqrt(2 ddq_max d)` with `d` the distance to the position limit (less
//!   [`LIMIT_MARGIN_RAD`]), so that every joint stops at its limits. A joint reference `q_r`
//!   integrates `dq_d`. Computed torque:
//!   `tau = M (ddq_d + Kp (q_r - q) + Kd (dq_d - dq)) + b(q, dq) + D dq`, with `M` the joint-space
//!   inertia, `b` MuJoCo's `qfrc_bias` (Coriolis, centrifugal, gravity) and `D` the joint damping.
//! - **Cartesian linear velocity** of the peg tip with the orientation held at the one it had when
//!   the mode was entered: damped least squares differential IK
//!   `dq = J^T (J J^T + lambda^2 I)^-1 [v_d + Kx (x_r - x); Kr log(R_r R^T)]` with the 6x7 site
//!   Jacobian `J`, `x_r` integrating `v_d`; joints at a position limit that `dq` would push further
//!   are removed from `J` and the solve repeated; `dq` is then scaled down uniformly to the velocity
//!   limits (keeping its direction) and tracked by the joint velocity law.
//! - **Cartesian force** `F` at the peg tip: `tau = J_p^T F + b(q, dq) + D dq + J_r^T (Kr
//!   log(R_r R^T) - Dr w) - Dx J_p^T v + N (Kn (q_0 - q) - Dn dq)`: the commanded force with
//!   gravity, Coriolis and joint damping compensation (as in the joint velocity law), plus an
//!   orientation hold, a light translational damping (zero at rest, so the static force is
//!   exactly `F`) and a posture term in the null space of `J`, with the exact orthogonal projector
//!   `N = I - J^+ J` (`J^+ = J^T (J J^T)^-1` by Cholesky away from singularities, the SVD near
//!   them): `(J^T)^+ N = 0`, so the posture term adds no static force at the tip however far
//!   the arm drifts from `q_0` (a damped least squares projector
//!   `I - J^T (J J^T + lambda^2 I)^-1 J` leaks; with it and the joint damping uncompensated,
//!   sliding 2 cm/s along +x on the wiping board lost 0.43 N of the pushed force).
//!
//! Non-finite commands are rejected ([`SimError::InvalidCommand`]) and the robot then holds its
//! posture. `PandaSim` has no global state and is `Send`.

use super::mjcf::JOINT_DAMPING;
use super::{
    DDQ_MAX_RAD_PER_SEC2, DQ_MAX_RAD_PER_SEC, N_JOINTS, Q_MAX_RAD, Q_MIN_RAD, TAU_MAX_NEWTON_METRES,
};
use crate::SimError;
use crate::outcome::PegInHoleState;
use crate::scenes::{self, CARRIER_START_METRES, CARRIER_TRAVEL_METRES, Scene};
use mujoco_rs::prelude::*;
use nalgebra::{Matrix3, Rotation3, SMatrix, SVector, UnitQuaternion, Vector2, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::sync::Arc;

type Vec7 = SVector<f64, N_JOINTS>;
type Jac6 = SMatrix<f64, 6, N_JOINTS>;

/// Joint reference kept this far inside the position limits (radians).
pub const LIMIT_MARGIN_RAD: f64 = 0.01;
/// Largest peg-tip speed accepted in the Cartesian velocity mode (metres per second; Franka's
/// published Cartesian velocity limit).
pub const CARTESIAN_SPEED_MAX_METRES_PER_SEC: f64 = 1.7;
/// Largest end-effector force accepted in the force mode (newtons).
pub const FORCE_MAX_NEWTONS: f64 = 60.0;
/// Largest duration of one [`PandaSim::step`] call (seconds).
pub const STEP_MAX_SECS: f64 = 10.0;
/// Amplitude of the seeded uniform perturbation of the home posture at construction (radians).
pub const INITIAL_JITTER_RAD: f64 = 0.02;
/// Largest speed of the peg-in-hole receptacle carrier (metres per second).
pub const CARRIER_SPEED_MAX_METRES_PER_SEC: f64 = 0.2;

/// Joint velocity law: proportional gain (1/s^2) and derivative gain (1/s), critically damped.
const KP_JOINT: f64 = 900.0;
const KD_JOINT: f64 = 60.0;
/// The joint reference never leads the measured position by more than this (radians).
const MAX_TRACKING_ERROR_RAD: f64 = 0.2;
/// Differential IK: damping (metres), position and orientation feedback gains (1/s).
const DLS_LAMBDA: f64 = 0.05;
const KX_CART: f64 = 20.0;
const KR_CART: f64 = 20.0;
/// Force mode: orientation stiffness (N m/rad) and damping (N m s/rad), translational damping
/// (N s/m), null-space posture stiffness (N m/rad) and damping (N m s/rad).
const KR_FORCE: f64 = 30.0;
const DR_FORCE: f64 = 2.0;
const DX_FORCE: f64 = 10.0;
const KN_FORCE: f64 = 5.0;
const DN_FORCE: f64 = 1.0;
/// Singular values of the site Jacobian below this count as zero in the null-space projector.
const NULL_SPACE_SV_MIN: f64 = 1e-6;
/// Force mode: the null-space projector is solved through the Cholesky factor of `J J^T` while
/// every diagonal entry of the factor exceeds this fraction of the largest (condition number of
/// `J J^T` below about 1e6); otherwise through the SVD.
const CHOLESKY_RATIO_MIN: f64 = 1e-3;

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
    fn kind(&self) -> &'static str {
        match self {
            Command::Hold => "hold",
            Command::JointVelocity { .. } => "joint velocity",
            Command::CartesianVelocity { .. } => "Cartesian velocity",
            Command::CartesianForce { .. } => "Cartesian force",
        }
    }

    fn values(&self) -> &[f64] {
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

/// The robot's state as a real Panda reports it, plus privileged scene state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Observation {
    /// Simulation time (seconds).
    pub time_secs: f64,
    /// Joint positions (radians).
    pub q_rad: [f64; N_JOINTS],
    /// Joint velocities (radians per second).
    pub dq_rad_per_sec: [f64; N_JOINTS],
    /// Motor torques of the last physics step (newton metres).
    pub tau_newton_metres: [f64; N_JOINTS],
    /// Peg-tip (`ee` site) position, world frame (metres).
    pub ee_pos_metres: [f64; 3],
    /// Peg-tip orientation, world from `ee` site, quaternion `w, x, y, z`.
    pub ee_quat_wxyz: [f64; 4],
    /// Peg-tip linear velocity, world frame (metres per second).
    pub ee_vel_metres_per_sec: [f64; 3],
    /// Wiping scene: sum of the normal forces of the arm's contacts with the board (newtons).
    pub board_normal_force_newtons: Option<f64>,
    /// Peg-in-hole scene: the receptacle's position, world frame (metres).
    pub receptacle_pos_metres: Option<[f64; 3]>,
    /// Peg-in-hole scene: the carrier plate's position, world frame (metres).
    pub carrier_pos_metres: Option<[f64; 3]>,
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

/// One contact of the current state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContactInfo {
    /// The two geom ids.
    pub geoms: [usize; 2],
    /// The two geoms' body ids.
    pub bodies: [usize; 2],
    /// Normal force (newtons, positive when pushing apart).
    pub normal_force_newtons: f64,
}

#[derive(Debug, Clone)]
struct Ids {
    ee_site: usize,
    arm_bodies: std::ops::RangeInclusive<usize>,
    board_geom: Option<usize>,
    receptacle_body: Option<usize>,
    hole_top_site: Option<usize>,
    peg_geom: usize,
    /// Peg-in-hole: the carrier's body and its x and y actuators.
    carrier: Option<(usize, [usize; 2])>,
}

/// The internal references of the active control mode.
#[derive(Debug, Clone, Copy)]
struct Refs {
    q_ref: Vec7,
    dq_d_prev: Vec7,
    x_ref: Vector3<f64>,
    rot_ref: UnitQuaternion<f64>,
    q_posture: Vec7,
}

/// A Panda in a task scene (see the module docs for the control laws).
#[derive(Debug)]
pub struct PandaSim {
    scene: Scene,
    model: Arc<MjModel>,
    data: MjData<Arc<MjModel>>,
    ids: Ids,
    command: Command,
    refs: Refs,
    /// Peg-in-hole: the carrier's target and its current (rate-limited) setpoint, world x, y.
    carrier_target_metres: Option<Vector2<f64>>,
    carrier_setpoint_metres: Vector2<f64>,
    last_tau: Vec7,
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
        };
        sim.reset_refs();
        Ok(sim)
    }

    /// The scene.
    pub fn scene(&self) -> Scene {
        self.scene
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
            self.data.step2();
            if !self.state_is_finite() {
                let time_secs = self.data.time();
                self.data.reset_keyframe(0).map_err(|e| SimError::Model {
                    name: self.scene.name().to_owned(),
                    reason: format!("no home keyframe: {e}"),
                })?;
                self.data.forward();
                self.command = Command::Hold;
                self.reset_refs();
                return Err(SimError::Diverged { time_secs });
            }
        }
        self.data.forward();
        info.time_secs = self.data.time();
        Ok(info)
    }

    /// The current observation.
    pub fn observe(&self) -> Observation {
        let qpos = self.data.qpos();
        let qvel = self.data.qvel();
        let mut q_rad = [0.0; N_JOINTS];
        let mut dq = [0.0; N_JOINTS];
        q_rad.copy_from_slice(&qpos[..N_JOINTS]);
        dq.copy_from_slice(&qvel[..N_JOINTS]);
        let (pos, rot) = self.ee_pose();
        let jac = self.jacobian();
        let v = jac.fixed_rows::<3>(0) * Vec7::from(dq);
        let quat = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(rot));
        Observation {
            time_secs: self.data.time(),
            q_rad,
            dq_rad_per_sec: dq,
            tau_newton_metres: self.last_tau.into(),
            ee_pos_metres: pos.into(),
            ee_quat_wxyz: [quat.w, quat.i, quat.j, quat.k],
            ee_vel_metres_per_sec: v.into(),
            board_normal_force_newtons: self.ids.board_geom.map(|g| self.normal_force_on_geom(g)),
            receptacle_pos_metres: self.ids.receptacle_body.map(|b| self.data.xpos()[b]),
            carrier_pos_metres: self.ids.carrier.map(|(b, _)| self.data.xpos()[b]),
        }
    }

    /// Peg-in-hole: the privileged state the episode outcome is decided on
    /// (see [`crate::outcome`]); `None` in the other scenes.
    pub fn peg_in_hole_state(&self) -> Option<PegInHoleState> {
        let receptacle = self.ids.receptacle_body?;
        let rim = self.ids.hole_top_site?;
        let (carrier, _) = self.ids.carrier?;
        let rim_pos = Vector3::from(self.data.site_xpos()[rim]);
        let rim_rot = Matrix3::from_row_slice(&self.data.site_xmat()[rim]);
        let (tip, _) = self.ee_pose();
        let axis = rim_rot.column(2).into_owned();
        let peg_touches_receptacle = self.contacts().iter().any(|c| {
            (c.geoms[0] == self.ids.peg_geom && c.bodies[1] == receptacle)
                || (c.geoms[1] == self.ids.peg_geom && c.bodies[0] == receptacle)
        });
        Some(PegInHoleState {
            time_secs: self.data.time(),
            tip_in_rim_frame_metres: rim_rot.transpose() * (tip - rim_pos),
            receptacle_from_carrier_metres: Vector3::from(self.data.xpos()[receptacle])
                - Vector3::from(self.data.xpos()[carrier]),
            receptacle_tilt_rad: axis.z.clamp(-1.0, 1.0).acos(),
            peg_touches_receptacle,
        })
    }

    /// Peg-in-hole: the world positions (metres) of what the cameras track, the centre of the
    /// peg's red part and the centre of the tube's blue top; `None` in the other scenes. Their
    /// projections are the ground truth of the blob tracker's centroids.
    pub fn tracked_points_metres(&self) -> Option<(Vector3<f64>, Vector3<f64>)> {
        let rim = self.ids.hole_top_site?;
        let rim_pos = Vector3::from(self.data.site_xpos()[rim]);
        let rim_rot = Matrix3::from_row_slice(&self.data.site_xmat()[rim]);
        let (tip, rot) = self.ee_pose();
        let peg = tip - rot.column(2) * super::mjcf::PEG_MARKER_CENTRE_FROM_TIP_METRES;
        let top = rim_pos - rim_rot.column(2) * (0.5 * scenes::TUBE_TOP_HEIGHT_METRES);
        Some((peg, top))
    }

    /// All contacts of the current state with their normal forces.
    pub fn contacts(&self) -> Vec<ContactInfo> {
        let model = self.model();
        let n = (self.data.ncon().max(0) as usize).min(self.data.contact().len());
        (0..n)
            .map(|i| {
                let c = &self.data.contact()[i];
                let geoms = [c.geom[0].max(0) as usize, c.geom[1].max(0) as usize];
                ContactInfo {
                    geoms,
                    bodies: [
                        model.geom_bodyid()[geoms[0]] as usize,
                        model.geom_bodyid()[geoms[1]] as usize,
                    ],
                    normal_force_newtons: self.data.contact_force(i)[0],
                }
            })
            .collect()
    }

    /// Contacts involving at least one arm body (the arm touching itself or the scene).
    pub fn arm_contacts(&self) -> Vec<ContactInfo> {
        self.contacts()
            .into_iter()
            .filter(|c| c.bodies.iter().any(|b| self.ids.arm_bodies.contains(b)))
            .collect()
    }

    /// Contacts between two arm bodies (self-collisions).
    pub fn self_contacts(&self) -> Vec<ContactInfo> {
        self.contacts()
            .into_iter()
            .filter(|c| c.bodies.iter().all(|b| self.ids.arm_bodies.contains(b)))
            .collect()
    }

    fn normal_force_on_geom(&self, geom: usize) -> f64 {
        self.contacts()
            .iter()
            .filter(|c| {
                let other = if c.geoms[0] == geom {
                    c.bodies[1]
                } else if c.geoms[1] == geom {
                    c.bodies[0]
                } else {
                    return false;
                };
                self.ids.arm_bodies.contains(&other)
            })
            .map(|c| c.normal_force_newtons)
            .sum()
    }

    fn state_is_finite(&self) -> bool {
        self.data.qpos().iter().all(|v| v.is_finite())
            && self.data.qvel().iter().all(|v| v.is_finite())
    }

    fn q(&self) -> Vec7 {
        Vec7::from_column_slice(&self.data.qpos()[..N_JOINTS])
    }

    fn dq(&self) -> Vec7 {
        Vec7::from_column_slice(&self.data.qvel()[..N_JOINTS])
    }

    fn ee_pose(&self) -> (Vector3<f64>, Matrix3<f64>) {
        let p = self.data.site_xpos()[self.ids.ee_site];
        let m = self.data.site_xmat()[self.ids.ee_site];
        (Vector3::from(p), Matrix3::from_row_slice(&m))
    }

    /// The 6x7 site Jacobian of the peg tip (linear rows first), world frame.
    fn jacobian(&self) -> Jac6 {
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

    fn mass_matrix(&self) -> SMatrix<f64, N_JOINTS, N_JOINTS> {
        let nv = self.model().ffi().nv as usize;
        let mut full = vec![0.0; nv * nv];
        self.data
            .full_m(&mut full)
            .expect("buffer sized nv * nv for mj_fullM");
        SMatrix::from_fn(|r, c| full[r * nv + c])
    }

    fn bias(&self) -> Vec7 {
        Vec7::from_column_slice(&self.data.qfrc_bias()[..N_JOINTS])
    }

    fn reset_refs(&mut self) {
        let q = self.q();
        let (x, rot) = self.ee_pose();
        self.refs = Refs {
            q_ref: q,
            dq_d_prev: self.dq(),
            x_ref: x,
            rot_ref: UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(rot)),
            q_posture: q,
        };
    }

    fn orientation_error(&self) -> Vector3<f64> {
        let (_, rot) = self.ee_pose();
        let current = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(rot));
        (self.refs.rot_ref * current.inverse()).scaled_axis()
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

    /// Motor torques for the current command (before clamping).
    fn control(&mut self, dt_secs: f64, info: &mut StepInfo) -> Vec7 {
        match self.command {
            Command::Hold => self.joint_velocity_torque(Vec7::zeros(), dt_secs, info),
            Command::JointVelocity { dq_rad_per_sec } => {
                let mut dq_d = Vec7::from(dq_rad_per_sec);
                for j in 0..N_JOINTS {
                    let limit = DQ_MAX_RAD_PER_SEC[j];
                    info.command_clamped |= dq_d[j].abs() > limit;
                    dq_d[j] = dq_d[j].clamp(-limit, limit);
                }
                self.joint_velocity_torque(dq_d, dt_secs, info)
            }
            Command::CartesianVelocity { v_metres_per_sec } => {
                let mut v = Vector3::from(v_metres_per_sec);
                if v.norm() > CARTESIAN_SPEED_MAX_METRES_PER_SEC {
                    info.command_clamped = true;
                    v *= CARTESIAN_SPEED_MAX_METRES_PER_SEC / v.norm();
                }
                let dq_d = self.differential_ik(v, dt_secs, info);
                self.joint_velocity_torque(dq_d, dt_secs, info)
            }
            Command::CartesianForce { force_newtons } => {
                let mut f = Vector3::from(force_newtons);
                if f.norm() > FORCE_MAX_NEWTONS {
                    info.command_clamped = true;
                    f *= FORCE_MAX_NEWTONS / f.norm();
                }
                self.force_torque(f)
            }
        }
    }

    fn joint_velocity_torque(&mut self, mut dq_d: Vec7, dt_secs: f64, info: &mut StepInfo) -> Vec7 {
        let q = self.q();
        let dq = self.dq();
        let prev = self.refs.dq_d_prev;
        for j in 0..N_JOINTS {
            let lo = Q_MIN_RAD[j] + LIMIT_MARGIN_RAD;
            let hi = Q_MAX_RAD[j] - LIMIT_MARGIN_RAD;
            let acc = DDQ_MAX_RAD_PER_SEC2[j];
            let dv = acc * dt_secs;
            dq_d[j] = dq_d[j].clamp(prev[j] - dv, prev[j] + dv);
            // Braking envelope: the joint can always stop before its limit at `acc`.
            let r = self.refs.q_ref[j];
            let up = (2.0 * acc * (hi - r).max(0.0)).sqrt();
            let down = -(2.0 * acc * (r - lo).max(0.0)).sqrt();
            if dq_d[j] > up || dq_d[j] < down {
                info.at_position_limit = true;
                dq_d[j] = dq_d[j].clamp(down, up);
            }
            let r = (r + dq_d[j] * dt_secs).clamp(lo, hi);
            self.refs.q_ref[j] =
                r.clamp(q[j] - MAX_TRACKING_ERROR_RAD, q[j] + MAX_TRACKING_ERROR_RAD);
        }
        let ddq_ff = (dq_d - prev) / dt_secs;
        self.refs.dq_d_prev = dq_d;
        let acc = ddq_ff + (self.refs.q_ref - q) * KP_JOINT + (dq_d - dq) * KD_JOINT;
        self.mass_matrix() * acc + self.bias() + Vec7::from(JOINT_DAMPING).component_mul(&dq)
    }

    fn differential_ik(&mut self, v: Vector3<f64>, dt_secs: f64, info: &mut StepInfo) -> Vec7 {
        let (x, _) = self.ee_pose();
        self.refs.x_ref += v * dt_secs;
        // Keep the position reference within reach of the tip (e.g. when blocked by a contact).
        let lead = self.refs.x_ref - x;
        if lead.norm() > 0.02 {
            self.refs.x_ref = x + lead * (0.02 / lead.norm());
        }
        let mut task = SVector::<f64, 6>::zeros();
        task.fixed_rows_mut::<3>(0)
            .copy_from(&(v + (self.refs.x_ref - x) * KX_CART));
        task.fixed_rows_mut::<3>(3)
            .copy_from(&(self.orientation_error() * KR_CART));
        let jac = self.jacobian();
        let q = self.q();
        let mut active = [true; N_JOINTS];
        let mut dq = Vec7::zeros();
        for _ in 0..N_JOINTS {
            let mut j_active = jac;
            for (c, on) in active.iter().enumerate() {
                if !on {
                    j_active.column_mut(c).fill(0.0);
                }
            }
            dq = dls_solve(&j_active, &task);
            let mut changed = false;
            for c in 0..N_JOINTS {
                let at_lo = q[c] <= Q_MIN_RAD[c] + 2.0 * LIMIT_MARGIN_RAD && dq[c] < 0.0;
                let at_hi = q[c] >= Q_MAX_RAD[c] - 2.0 * LIMIT_MARGIN_RAD && dq[c] > 0.0;
                if active[c] && (at_lo || at_hi) {
                    active[c] = false;
                    changed = true;
                }
            }
            if !changed {
                break;
            }
            info.at_position_limit = true;
        }
        // Uniform scaling to the velocity limits keeps the direction of the tip's motion.
        let ratio = (0..N_JOINTS)
            .map(|c| dq[c].abs() / DQ_MAX_RAD_PER_SEC[c])
            .fold(0.0, f64::max);
        if ratio > 1.0 {
            info.command_clamped = true;
            dq /= ratio;
        }
        dq
    }

    fn force_torque(&mut self, f: Vector3<f64>) -> Vec7 {
        let jac = self.jacobian();
        let dq = self.dq();
        let jp = jac.fixed_rows::<3>(0);
        let jr = jac.fixed_rows::<3>(3);
        let v = jp * dq;
        let w = jr * dq;
        let torque_rot = self.orientation_error() * KR_FORCE - w * DR_FORCE;
        let posture = (self.refs.q_posture - self.q()) * KN_FORCE - dq * DN_FORCE;
        jp.transpose() * (f - v * DX_FORCE)
            + jr.transpose() * torque_rot
            + self.bias()
            + Vec7::from(JOINT_DAMPING).component_mul(&dq)
            + null_space_projector(&jac) * posture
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

/// The orthogonal projector `I - J^+ J` onto the null space of `J`. A torque `N tau` has
/// `(J^T)^+ N tau = 0`: no static wrench at the tip.
///
/// This runs at every physics step in force mode. Away from singularities, `J` has full row
/// rank and `J^+ = J^T (J J^T)^-1`, solved with the Cholesky factor `L` of the (undamped)
/// `J J^T`; when a diagonal entry of `L` falls below [`CHOLESKY_RATIO_MIN`] times the largest,
/// `J J^T` is too ill-conditioned for that, and the projector comes from the SVD, whose
/// singular values below [`NULL_SPACE_SV_MIN`] count as zero, so it stays exact there too.
fn null_space_projector(jac: &Jac6) -> SMatrix<f64, N_JOINTS, N_JOINTS> {
    let identity = SMatrix::<f64, N_JOINTS, N_JOINTS>::identity();
    if let Some(ch) = (jac * jac.transpose()).cholesky() {
        let l_diag = ch.l_dirty().diagonal();
        if l_diag.min() > CHOLESKY_RATIO_MIN * l_diag.max() {
            return identity - jac.transpose() * ch.solve(jac);
        }
    }
    let svd = jac.transpose().svd(true, false);
    let u = svd.u.expect("SVD computed with U");
    let mut null = identity;
    for (i, sv) in svd.singular_values.iter().enumerate() {
        if *sv > NULL_SPACE_SV_MIN {
            let col = u.column(i);
            null -= col * col.transpose();
        }
    }
    null
}

/// Damped least squares: `J^T (J J^T + lambda^2 I)^-1 e` (zero if the system cannot be solved).
fn dls_solve(jac: &Jac6, task: &SVector<f64, 6>) -> Vec7 {
    let jjt = jac * jac.transpose() + SMatrix::<f64, 6, 6>::identity() * DLS_LAMBDA.powi(2);
    match jjt.cholesky() {
        Some(ch) => jac.transpose() * ch.solve(task),
        None => Vec7::zeros(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `I - U U^T` over the SVD's left singular vectors of `J^T` above the cut-off: the
    /// reference projector.
    fn svd_projector(jac: &Jac6) -> SMatrix<f64, N_JOINTS, N_JOINTS> {
        let svd = jac.transpose().svd(true, false);
        let u = svd.u.unwrap();
        let mut null = SMatrix::<f64, N_JOINTS, N_JOINTS>::identity();
        for (i, sv) in svd.singular_values.iter().enumerate() {
            if *sv > NULL_SPACE_SV_MIN {
                null -= u.column(i) * u.column(i).transpose();
            }
        }
        null
    }

    fn check_projector(jac: &Jac6, what: &str) {
        let n = null_space_projector(jac);
        let reference = svd_projector(jac);
        assert!(
            (n - reference).amax() < 1e-9,
            "{what}: differs from the SVD projector"
        );
        assert!((n * n - n).amax() < 1e-9, "{what}: not idempotent");
        assert!((n - n.transpose()).amax() < 1e-12, "{what}: not symmetric");
        assert!((jac * n).amax() < 1e-9, "{what}: J N != 0");
    }

    #[test]
    fn null_space_projector_is_exact_at_full_rank_and_at_a_singularity() {
        // A full-rank Jacobian (the Cholesky path).
        let full =
            Jac6::from_fn(|i, j| ((i * 7 + j) as f64 * 0.7).sin() + if i == j { 1.0 } else { 0.0 });
        check_projector(&full, "full rank");
        // Two equal rows: rank 5, J J^T singular (the SVD path).
        let mut singular = full;
        let row = singular.row(0).into_owned();
        singular.set_row(1, &row);
        check_projector(&singular, "rank 5");
        let n = null_space_projector(&singular);
        assert!(
            (n.trace() - 2.0).abs() < 1e-9,
            "rank 5 leaves a 2-D null space"
        );
    }
}
