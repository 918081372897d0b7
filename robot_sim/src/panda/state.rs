//! What the simulation reports, split along the seam of a real robot:
//!
//! - [`RobotState`]: what a real Panda's driver publishes (joint state, the last commanded
//!   torques, the tip's pose and twist, the external wrench at the tip);
//! - [`SceneTruth`]: privileged scene state that only a simulation has (the board's normal
//!   force, the receptacle, carrier and rim poses, the tracked points, contact flags).
//!
//! ## The external wrench
//!
//! [`RobotState::ee_force_newtons`] and [`RobotState::ee_torque_newton_metres`] play the part
//! of libfranka's `O_F_ext_hat_K` (world frame, torque about the peg tip), computed from the
//! contacts between the arm's bodies (`link0` to `hand`, which holds the peg) and anything else:
//! for contact `i`, `mj_contactForce` gives the force and torque in the contact frame `C_i`
//! (rows: normal from geom 1 to geom 2, then the two tangents), the force geom 1 exerts on geom 2
//! is `f_i = C_i^T f_local`, and
//!
//! ```text
//! F = sum_i s_i f_i,   T = sum_i s_i (C_i^T t_local + (p_i - p_tip) x f_i)
//! ```
//!
//! with `s_i = +1` when the arm is geom 2 and `-1` when it is geom 1, `p_i` the contact point.
//! **Sign: the wrench the environment exerts on the robot** (pressing down on the board gives
//! `F_z > 0`). libfranka reports the opposite sign (the wrench the robot exerts on the
//! environment): negate to compare. Contacts of the arm with itself are internal and left out;
//! external pushes ([`PandaSim::apply_wrench`]) are not contacts and are not included (a real
//! robot's estimate would see them).

use super::control::rotation;
use super::{N_JOINTS, PandaSim};
use crate::outcome::PegInHoleState;
use crate::scenes;
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

/// What a real Panda's driver can publish, at one instant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RobotState {
    /// Simulation time (seconds).
    pub time_secs: f64,
    /// Joint positions (radians).
    pub q_rad: [f64; N_JOINTS],
    /// Joint velocities (radians per second).
    pub dq_rad_per_sec: [f64; N_JOINTS],
    /// Motor torques commanded at the last physics step (newton metres).
    pub tau_newton_metres: [f64; N_JOINTS],
    /// Peg-tip (`ee` site) position, world frame (metres).
    pub ee_pos_metres: [f64; 3],
    /// Peg-tip orientation, world from `ee` site, quaternion `w, x, y, z`.
    pub ee_quat_wxyz: [f64; 4],
    /// Peg-tip linear velocity, world frame (metres per second).
    pub ee_vel_metres_per_sec: [f64; 3],
    /// Peg-tip angular velocity, world frame (radians per second).
    pub ee_angvel_rad_per_sec: [f64; 3],
    /// External force on the robot from its contacts, world frame (newtons; the environment on
    /// the robot, the opposite of libfranka's sign, see the module docs).
    pub ee_force_newtons: [f64; 3],
    /// External torque on the robot from its contacts about the peg tip, world frame (newton
    /// metres, same sign as [`RobotState::ee_force_newtons`]).
    pub ee_torque_newton_metres: [f64; 3],
}

/// Privileged scene state, only available in simulation. Scene-specific fields are `None` in
/// the other scenes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneTruth {
    /// Simulation time (seconds).
    pub time_secs: f64,
    /// Wiping: sum of the normal forces of the arm's contacts with the board (newtons).
    pub board_normal_force_newtons: Option<f64>,
    /// Peg-in-hole: the receptacle's position, world frame (metres).
    pub receptacle_pos_metres: Option<[f64; 3]>,
    /// Peg-in-hole: the receptacle's orientation, world from body, quaternion `w, x, y, z`.
    pub receptacle_quat_wxyz: Option<[f64; 4]>,
    /// Peg-in-hole: the carrier plate's position, world frame (metres).
    pub carrier_pos_metres: Option<[f64; 3]>,
    /// Peg-in-hole: the centre of the tube's rim (`hole_top` site), world frame (metres).
    pub rim_pos_metres: Option<[f64; 3]>,
    /// Peg-in-hole: the tube's axis (the rim site's z axis, up), world frame (unit vector).
    pub rim_axis: Option<[f64; 3]>,
    /// Peg-in-hole: the centre of the peg's red part, world frame (metres; the first of
    /// [`PandaSim::tracked_points_metres`]).
    pub peg_marker_metres: Option<[f64; 3]>,
    /// Peg-in-hole: the centre of the tube's blue top, world frame (metres; the second of
    /// [`PandaSim::tracked_points_metres`]).
    pub tube_top_metres: Option<[f64; 3]>,
    /// Peg-in-hole: whether the peg touches any geom of the receptacle.
    pub peg_touches_receptacle: Option<bool>,
    /// The geoms of the first arm contact that is a collision: any contact of an arm body
    /// (itself or the scene, as [`crate::outcome::ObstacleState`] defines it) except the peg's
    /// with the receptacle (peg-in-hole) and with the board (wiping), which are the tasks'.
    pub arm_collision_geoms: Option<[usize; 2]>,
}

impl SceneTruth {
    /// Whether the arm collides ([`SceneTruth::arm_collision_geoms`] is set).
    pub fn arm_collides(&self) -> bool {
        self.arm_collision_geoms.is_some()
    }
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

impl PandaSim {
    /// What a real Panda reports now (see the module docs for the external wrench).
    pub fn robot_state(&self) -> RobotState {
        let q = self.q();
        let dq = self.dq();
        let (pos, rot) = self.ee_pose();
        let jac = self.jacobian();
        let v = jac.fixed_rows::<3>(0) * dq;
        let w = jac.fixed_rows::<3>(3) * dq;
        let quat = rotation(&rot);
        let (force, torque) = self.external_wrench(&pos);
        RobotState {
            time_secs: self.data.time(),
            q_rad: q.into(),
            dq_rad_per_sec: dq.into(),
            tau_newton_metres: self.last_tau.into(),
            ee_pos_metres: pos.into(),
            ee_quat_wxyz: [quat.w, quat.i, quat.j, quat.k],
            ee_vel_metres_per_sec: v.into(),
            ee_angvel_rad_per_sec: w.into(),
            ee_force_newtons: force.into(),
            ee_torque_newton_metres: torque.into(),
        }
    }

    /// The privileged scene state now.
    pub fn scene_truth(&self) -> SceneTruth {
        let contacts = self.contacts();
        let is_arm = |b: &usize| self.ids.arm_bodies.contains(b);
        let peg_touches = |c: &ContactInfo, body: Option<usize>, geom: Option<usize>| {
            (0..2).any(|k| {
                c.geoms[k] == self.ids.peg_geom
                    && (Some(c.bodies[1 - k]) == body || Some(c.geoms[1 - k]) == geom)
            })
        };
        let receptacle = self.ids.receptacle_body;
        let arm_collision_geoms = contacts
            .iter()
            .find(|c| {
                c.bodies.iter().any(is_arm)
                    && !peg_touches(c, receptacle, None)
                    && !peg_touches(c, None, self.ids.board_geom)
            })
            .map(|c| c.geoms);
        let rim = self.ids.hole_top_site.map(|s| {
            let rot = Matrix3::from_row_slice(&self.data.site_xmat()[s]);
            (
                self.data.site_xpos()[s],
                <[f64; 3]>::from(rot.column(2).into_owned()),
            )
        });
        let tracked = self.tracked_points_metres();
        SceneTruth {
            time_secs: self.data.time(),
            board_normal_force_newtons: self.ids.board_geom.map(|g| self.normal_force_on_geom(g)),
            receptacle_pos_metres: receptacle.map(|b| self.data.xpos()[b]),
            receptacle_quat_wxyz: receptacle.map(|b| self.data.xquat()[b]),
            carrier_pos_metres: self.ids.carrier.map(|(b, _)| self.data.xpos()[b]),
            rim_pos_metres: rim.map(|r| r.0),
            rim_axis: rim.map(|r| r.1),
            peg_marker_metres: tracked.map(|t| t.0.into()),
            tube_top_metres: tracked.map(|t| t.1.into()),
            peg_touches_receptacle: receptacle
                .map(|_| contacts.iter().any(|c| peg_touches(c, receptacle, None))),
            arm_collision_geoms,
        }
    }

    /// The wrench of the arm's external contacts on the arm, world frame, torque about
    /// `tip_metres` (module docs).
    fn external_wrench(&self, tip_metres: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
        let model = self.model();
        let mut force = Vector3::zeros();
        let mut torque = Vector3::zeros();
        let n = (self.data.ncon().max(0) as usize).min(self.data.contact().len());
        for i in 0..n {
            let c = &self.data.contact()[i];
            let body = |k: usize| model.geom_bodyid()[c.geom[k].max(0) as usize] as usize;
            let arm = [0, 1].map(|k| self.ids.arm_bodies.contains(&body(k)));
            let sign = match arm {
                [false, true] => 1.0,
                [true, false] => -1.0,
                _ => continue,
            };
            // The contact frame's rows are its axes: world = C^T local.
            let frame_t = Matrix3::from_row_slice(&c.frame).transpose();
            let local = self.data.contact_force(i);
            let f = frame_t * Vector3::new(local[0], local[1], local[2]) * sign;
            let t = frame_t * Vector3::new(local[3], local[4], local[5]) * sign;
            force += f;
            torque += t + (Vector3::from(c.pos) - tip_metres).cross(&f);
        }
        (force, torque)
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

    pub(super) fn normal_force_on_geom(&self, geom: usize) -> f64 {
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
}
