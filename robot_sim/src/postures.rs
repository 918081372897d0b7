//! Seeded random initial postures for evaluation episodes.
//!
//! A [`PostureSampler`] draws a peg-tip pose in a task's start region and solves the inverse
//! kinematics for it ([`crate::panda::ik`]), then keeps the joint configuration only if it is
//! valid ([`PostureSampler::check`]):
//!
//! - position: tip uniform in an axis-aligned box (world frame, metres);
//! - orientation: the home orientation (peg pointing down, [`tip_down_rotation`]) turned by a
//!   uniform yaw about the vertical in `[-yaw_max, yaw_max]` and tilted about a uniform horizontal
//!   axis by a uniform angle in `[0, tilt_max]`;
//! - redundancy: the IK starts from the home posture plus uniform joint noise, so the elbow
//!   varies between samples;
//! - validity: within the joint limits (less [`crate::panda::ik::IK_LIMIT_MARGIN_RAD`]), no arm
//!   contact in the scene (self, table, obstacles, receptacle), and for peg-in-hole the projected
//!   peg tip and tube rim centre at least `image_margin_px` inside both camera images.
//!
//! Everything comes from one `ChaCha8Rng` seeded at construction: the same seed gives the same
//! sequence of postures.

use crate::SimError;
use crate::camera::CameraModel;
use crate::panda::{self, N_JOINTS, PandaSim, Q_HOME_RAD, ik};
use crate::scenes::{self, GRASP_TARGET_METRES, Scene};
use nalgebra::{Isometry3, Point3, Translation3, Unit, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Attempts before [`PostureSampler::sample`] gives up.
pub const MAX_ATTEMPTS: usize = 500;
/// Default image size of the visibility check (pixels).
pub const IMAGE_SIZE_PX: (u32, u32) = (320, 240);

/// The peg tip's orientation at the home posture (peg pointing down), world frame.
pub fn tip_down_rotation() -> UnitQuaternion<f64> {
    panda::ee_pose(&Q_HOME_RAD).rotation
}

/// Where and how postures are drawn.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StartRegion {
    /// Centre of the tip's box (world, metres).
    pub centre_metres: [f64; 3],
    /// Half extents of the box (metres).
    pub half_extent_metres: [f64; 3],
    /// Largest yaw about the vertical from [`tip_down_rotation`] (radians).
    pub yaw_max_rad: f64,
    /// Largest tilt of the peg from the vertical (radians).
    pub tilt_max_rad: f64,
    /// Amplitude of the uniform noise on the IK's starting posture (radians).
    pub joint_noise_rad: f64,
}

impl StartRegion {
    /// Peg-in-hole: the tip 5-18 cm above the rim, within 10 cm of the hole's axis in x and y.
    pub fn peg_in_hole(rim_metres: [f64; 3]) -> Self {
        StartRegion {
            centre_metres: [rim_metres[0], rim_metres[1], rim_metres[2] + 0.115],
            half_extent_metres: [0.1, 0.1, 0.065],
            yaw_max_rad: 0.3,
            tilt_max_rad: 0.05,
            joint_noise_rad: 0.3,
        }
    }

    /// Obstacle navigation, far starts: the scene's `start_region` box (+y side of the pillars).
    pub fn obstacle_far() -> Self {
        StartRegion {
            centre_metres: [0.4, 0.3, 0.25],
            half_extent_metres: [0.1, 0.08, 0.1],
            yaw_max_rad: 0.4,
            tilt_max_rad: 0.15,
            joint_noise_rad: 0.3,
        }
    }

    /// Obstacle navigation, local starts: 4-16 cm above the grasp target, within 7 cm of it
    /// horizontally.
    pub fn obstacle_local() -> Self {
        let [gx, gy, gz] = GRASP_TARGET_METRES;
        StartRegion {
            centre_metres: [gx, gy + 0.02, gz + 0.1],
            half_extent_metres: [0.07, 0.05, 0.06],
            yaw_max_rad: 0.3,
            tilt_max_rad: 0.1,
            joint_noise_rad: 0.2,
        }
    }

    /// Whether a tip position lies in the box (with a tolerance in metres).
    pub fn contains(&self, tip_metres: &[f64; 3], tol_metres: f64) -> bool {
        (0..3).all(|i| {
            (tip_metres[i] - self.centre_metres[i]).abs() <= self.half_extent_metres[i] + tol_metres
        })
    }
}

/// A generated posture.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Posture {
    /// Joint angles (radians).
    pub q_rad: [f64; N_JOINTS],
    /// The peg tip's position (world, metres).
    pub tip_metres: [f64; 3],
}

/// Draws valid postures for one task (see the module docs).
#[derive(Debug)]
pub struct PostureSampler {
    task: &'static str,
    region: StartRegion,
    sim: PandaSim,
    cameras: Vec<CameraModel>,
    image_margin_px: f64,
    rim_metres: Option<[f64; 3]>,
    rng: ChaCha8Rng,
}

impl PostureSampler {
    /// Peg-in-hole postures, with the peg visible in `cam1` and `cam2` at [`IMAGE_SIZE_PX`].
    pub fn peg_in_hole(seed: u64) -> Result<Self, SimError> {
        let sim = PandaSim::new(Scene::PegInHole, seed)?;
        let model = sim.model().clone();
        let rim = sim.data().site_xpos()[scenes::site_id(&model, "hole_top")?];
        let (w, h) = IMAGE_SIZE_PX;
        let cameras = ["cam1", "cam2"]
            .iter()
            .map(|c| CameraModel::from_mujoco(&model, sim.data(), c, w, h))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(PostureSampler {
            task: "peg-in-hole",
            region: StartRegion::peg_in_hole(rim),
            sim,
            cameras,
            image_margin_px: 10.0,
            rim_metres: Some(rim),
            rng: ChaCha8Rng::seed_from_u64(seed),
        })
    }

    /// Obstacle-navigation postures in a region (e.g. [`StartRegion::obstacle_far`]).
    pub fn obstacle(region: StartRegion, seed: u64) -> Result<Self, SimError> {
        Ok(PostureSampler {
            task: "obstacle",
            region,
            sim: PandaSim::new(Scene::ObstacleNavigation, seed)?,
            cameras: Vec::new(),
            image_margin_px: 0.0,
            rim_metres: None,
            rng: ChaCha8Rng::seed_from_u64(seed),
        })
    }

    /// Replaces the start region.
    pub fn with_region(mut self, region: StartRegion) -> Self {
        self.region = region;
        self
    }

    /// The start region.
    pub fn region(&self) -> &StartRegion {
        &self.region
    }

    /// The cameras of the visibility check (empty for obstacle navigation).
    pub fn cameras(&self) -> &[CameraModel] {
        &self.cameras
    }

    /// Peg-in-hole: the tube rim's centre (world, metres).
    pub fn rim_metres(&self) -> Option<[f64; 3]> {
        self.rim_metres
    }

    /// The next valid posture.
    pub fn sample(&mut self) -> Result<Posture, SimError> {
        let mut last_reason = String::new();
        for _ in 0..MAX_ATTEMPTS {
            let target = self.draw_pose();
            let mut q0 = Q_HOME_RAD;
            for q in &mut q0 {
                *q += self
                    .rng
                    .random_range(-self.region.joint_noise_rad..=self.region.joint_noise_rad);
            }
            let Some(q) = ik::solve(&target, &q0) else {
                last_reason = "no IK solution".into();
                continue;
            };
            match self.check(&q) {
                Ok(posture) => return Ok(posture),
                Err(reason) => last_reason = reason,
            }
        }
        Err(SimError::NoPosture {
            task: self.task,
            attempts: MAX_ATTEMPTS,
            last_reason,
        })
    }

    /// `n` postures.
    pub fn sample_n(&mut self, n: usize) -> Result<Vec<Posture>, SimError> {
        (0..n).map(|_| self.sample()).collect()
    }

    /// Whether `q_rad` is a valid start posture; the reason if it is not.
    pub fn check(&mut self, q_rad: &[f64; N_JOINTS]) -> Result<Posture, String> {
        let inside = (0..N_JOINTS).all(|j| {
            q_rad[j] >= panda::Q_MIN_RAD[j] + 0.5 * ik::IK_LIMIT_MARGIN_RAD
                && q_rad[j] <= panda::Q_MAX_RAD[j] - 0.5 * ik::IK_LIMIT_MARGIN_RAD
        });
        if !inside {
            return Err(format!("{q_rad:?} is at or beyond a joint limit"));
        }
        self.sim
            .set_posture(q_rad)
            .map_err(|e| format!("rejected by the simulator: {e}"))?;
        let tip = self.sim.robot_state().ee_pos_metres;
        if !self.region.contains(&tip, 1e-3) {
            return Err(format!("tip {tip:?} outside the start region"));
        }
        if let Some(c) = self.sim.arm_contacts().first() {
            return Err(format!("arm contact between geoms {:?}", c.geoms));
        }
        if let Some(rim) = self.rim_metres {
            for camera in &self.cameras {
                for (what, p) in [("peg tip", tip), ("tube top", rim)] {
                    let visible = camera
                        .project(&Point3::from(p))
                        .is_some_and(|px| in_image_with_margin(camera, px, self.image_margin_px));
                    if !visible {
                        return Err(format!("{what} not inside {}", camera.name));
                    }
                }
            }
        }
        Ok(Posture {
            q_rad: *q_rad,
            tip_metres: tip,
        })
    }

    fn draw_pose(&mut self) -> Isometry3<f64> {
        let r = self.region;
        let mut p = [0.0; 3];
        for (i, v) in p.iter_mut().enumerate() {
            *v = r.centre_metres[i]
                + self
                    .rng
                    .random_range(-r.half_extent_metres[i]..=r.half_extent_metres[i]);
        }
        let yaw = self.rng.random_range(-r.yaw_max_rad..=r.yaw_max_rad);
        let tilt_dir = self.rng.random_range(0.0..std::f64::consts::TAU);
        let tilt = self.rng.random_range(0.0..=r.tilt_max_rad);
        let axis = Unit::new_normalize(Vector3::new(tilt_dir.cos(), tilt_dir.sin(), 0.0));
        let rotation = UnitQuaternion::from_axis_angle(&axis, tilt)
            * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw)
            * tip_down_rotation();
        Isometry3::from_parts(Translation3::from(Vector3::from(p)), rotation)
    }
}

/// Whether a pixel lies at least `margin_px` inside the image.
pub fn in_image_with_margin(camera: &CameraModel, px: [f64; 2], margin_px: f64) -> bool {
    px[0] >= margin_px
        && px[1] >= margin_px
        && px[0] <= camera.width as f64 - 1.0 - margin_px
        && px[1] <= camera.height as f64 - 1.0 - margin_px
}
