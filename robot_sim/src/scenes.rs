//! The MJCF scenes, embedded in the binary so that services need no asset files.

use crate::SimError;
use mujoco_rs::prelude::*;
use std::sync::Arc;

/// The scenes this crate ships.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scene {
    /// A red ball and a blue disc on a table, two fixed cameras `cam1` and `cam2`.
    Smoke,
}

impl Scene {
    /// The scene's name, as used on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Scene::Smoke => "smoke",
        }
    }

    /// The scene's MJCF text.
    pub fn mjcf(self) -> &'static str {
        match self {
            Scene::Smoke => include_str!("scenes/smoke.xml"),
        }
    }

    /// Compiles the scene.
    pub fn load(self) -> Result<Arc<MjModel>, SimError> {
        load_mjcf(self.name(), self.mjcf())
    }
}

impl std::str::FromStr for Scene {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "smoke" => Ok(Scene::Smoke),
            other => Err(format!("unknown scene `{other}` (known: smoke)")),
        }
    }
}

/// Compiles an MJCF document.
pub fn load_mjcf(name: &str, mjcf: &str) -> Result<Arc<MjModel>, SimError> {
    MjModel::from_xml_string(mjcf)
        .map(Arc::new)
        .map_err(|e| SimError::Model {
            name: name.to_owned(),
            reason: format!("{e}"),
        })
}

/// The name ids of a body, or an error listing the model's bodies.
pub fn body_id(model: &MjModel, name: &str) -> Result<usize, SimError> {
    model
        .name_to_id(MjtObjBase::mjOBJ_BODY, name)
        .ok_or_else(|| SimError::UnknownName {
            kind: "body",
            name: name.to_owned(),
            available: crate::camera::names(
                model,
                MjtObjBase::mjOBJ_BODY,
                model.ffi().nbody as usize,
            ),
        })
}
