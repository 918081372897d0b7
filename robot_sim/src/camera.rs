//! Pinhole model of a MuJoCo perspective camera, for projecting 3-D points to pixels.
//!
//! MuJoCo cameras look along their local `-z` axis with `+y` up and `+x` right; `fovy` is the
//! vertical field of view. For an image of `width x height` pixels the focal length in pixels
//! is `f = (height / 2) / tan(fovy / 2)` (square pixels), and a point `p_cam` in the camera
//! frame projects to (pixel centres at integer coordinates, `v` down)
//!
//! ```text
//! u = width / 2  + f * x / (-z) - 1/2
//! v = height / 2 - f * y / (-z) - 1/2
//! ```

use crate::SimError;
use mujoco_rs::prelude::*;
use mujoco_rs::wrappers::mj_model::traits::ModelType;
use nalgebra::{Matrix3, Point3, Vector3};

/// Intrinsics and extrinsics of one camera at one instant.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraModel {
    /// Camera name in the MJCF.
    pub name: String,
    /// Camera index in the model.
    pub id: usize,
    /// Image width (pixels).
    pub width: u32,
    /// Image height (pixels).
    pub height: u32,
    /// Vertical field of view (degrees).
    pub fovy_deg: f64,
    /// Camera position in the world frame (metres).
    pub world_from_camera_translation: Vector3<f64>,
    /// Camera orientation: columns are the camera's x, y, z axes in the world frame.
    pub world_from_camera_rotation: Matrix3<f64>,
}

impl CameraModel {
    /// Reads camera `name` from a model and its data (after `forward()`), for an image of
    /// `width x height`.
    pub fn from_mujoco<M: ModelType>(
        model: &MjModel,
        data: &MjData<M>,
        name: &str,
        width: u32,
        height: u32,
    ) -> Result<Self, SimError> {
        let id = camera_id(model, name)?;
        let p = data.cam_xpos()[id];
        let m = data.cam_xmat()[id];
        Ok(CameraModel {
            name: name.to_owned(),
            id,
            width,
            height,
            fovy_deg: model.cam_fovy()[id],
            world_from_camera_translation: Vector3::new(p[0], p[1], p[2]),
            // cam_xmat is row-major.
            world_from_camera_rotation: Matrix3::from_row_slice(&m),
        })
    }

    /// Focal length in pixels (the same horizontally and vertically).
    pub fn focal_px(&self) -> f64 {
        0.5 * self.height as f64 / (0.5 * self.fovy_deg.to_radians()).tan()
    }

    /// Principal point `(c_u, c_v)` in pixel coordinates.
    pub fn principal_point_px(&self) -> (f64, f64) {
        (
            0.5 * self.width as f64 - 0.5,
            0.5 * self.height as f64 - 0.5,
        )
    }

    /// The point in the camera frame (x right, y up, z backwards).
    pub fn camera_from_world(&self, point_in_world: &Point3<f64>) -> Vector3<f64> {
        self.world_from_camera_rotation.transpose()
            * (point_in_world.coords - self.world_from_camera_translation)
    }

    /// Projects a world point to `[u, v]` pixels; `None` if it is behind the camera.
    pub fn project(&self, point_in_world: &Point3<f64>) -> Option<[f64; 2]> {
        let p = self.camera_from_world(point_in_world);
        let depth = -p.z;
        if depth <= 1e-9 {
            return None;
        }
        let f = self.focal_px();
        let (cu, cv) = self.principal_point_px();
        Some([cu + f * p.x / depth, cv - f * p.y / depth])
    }

    /// Whether a projected pixel lies inside the image.
    pub fn in_image(&self, px: [f64; 2]) -> bool {
        px[0] >= -0.5
            && px[1] >= -0.5
            && px[0] <= self.width as f64 - 0.5
            && px[1] <= self.height as f64 - 0.5
    }
}

/// The index of camera `name`, or an error listing the cameras the model has.
pub fn camera_id(model: &MjModel, name: &str) -> Result<usize, SimError> {
    model
        .name_to_id(MjtObjBase::mjOBJ_CAMERA, name)
        .ok_or_else(|| SimError::UnknownName {
            kind: "camera",
            name: name.to_owned(),
            available: names(model, MjtObjBase::mjOBJ_CAMERA, model.ffi().ncam as usize),
        })
}

/// Comma-separated names of all objects of a kind, for error messages.
pub(crate) fn names(model: &MjModel, kind: MjtObjBase, count: usize) -> String {
    let all: Vec<String> = (0..count)
        .filter_map(|i| model.id_to_name(kind, i).map(str::to_owned))
        .collect();
    if all.is_empty() {
        "none".to_owned()
    } else {
        all.join(", ")
    }
}
