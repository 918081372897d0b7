//! The MJCF scenes, built in the binary so that services need no asset files.
//!
//! Every task scene shares the arm of [`crate::panda::mjcf`] with its base at the world origin on
//! a table whose top is the plane `z = 0`; distances in metres, angles in radians, timestep
//! [`TIMESTEP_SECS`] with the `implicitfast` integrator.

use crate::SimError;
use crate::panda::Command;
use crate::panda::{self, mjcf};
use mujoco_rs::prelude::*;
use std::borrow::Cow;
use std::f64::consts::PI;
use std::fmt::Write;
use std::sync::Arc;

/// Physics timestep of the task scenes (seconds): the Panda's 1 kHz control rate.
pub const TIMESTEP_SECS: f64 = 0.001;

/// Peg-in-hole: the receptacle's carrier plate starts here (world, metres); it floats 0.5 mm
/// above the table and slides in x and y only.
pub const CARRIER_START_METRES: [f64; 3] = [0.5, 0.0, 0.0055];
/// Peg-in-hole: the carrier's travel from its start in x and in y (metres).
pub const CARRIER_TRAVEL_METRES: f64 = 0.3;
/// Peg-in-hole: tube wall thickness (metres).
pub const TUBE_WALL_METRES: f64 = 0.006;
/// Peg-in-hole: height of the grey lower part of the tube (metres).
pub const TUBE_LOWER_HEIGHT_METRES: f64 = 0.06;
/// Peg-in-hole: height of the blue top part of the tube, the part the cameras track (metres).
pub const TUBE_TOP_HEIGHT_METRES: f64 = 0.02;
/// Peg-in-hole: thickness of the receptacle's base plate (metres).
pub const RECEPTACLE_BASE_METRES: f64 = 0.02;
/// Wiping: height of the whiteboard's surface (metres; [`lfd_tasks::outcome::BOARD_SURFACE_Z_METRES`]).
pub const BOARD_SURFACE_Z_METRES: f64 = lfd_tasks::outcome::BOARD_SURFACE_Z_METRES;
/// Wiping: centre of the whiteboard's surface in x and y (metres): the wiped circle's
/// ([`lfd_tasks::outcome::BOARD_CENTRE_XY_METRES`]).
pub const BOARD_CENTRE_XY_METRES: [f64; 2] = lfd_tasks::outcome::BOARD_CENTRE_XY_METRES;
/// Wiping: sliding friction coefficient of every contact with the board (the board's geom has
/// contact `priority`, so its friction, `solref` and `solimp` are used, not the arm's 0.8).
pub const BOARD_FRICTION: f64 = 0.3;
/// Wiping: `solref` of the board's contacts (time constant in seconds, damping ratio).
pub const BOARD_SOLREF: [f64; 2] = [0.01, 1.0];
/// Wiping: `solimp` of the board's contacts (`dmin`, `dmax`, width in metres): the constraint
/// impedance rises from 0 at first touch to 0.9 at 1 cm of penetration, so the contact is
/// compliant, like a felt eraser (about 1-1.5 mm of penetration at 5-10 N). With MuJoCo's default
/// (0.9 at first touch) every touchdown is a nearly rigid impact; in force mode the tip's inverse
/// inertia couples the board's normal and tangential directions (`J M^-1 J^T` at the wiping
/// posture has `zz` 0.24 and `xz` 0.33 1/kg), so the impacts and the friction's stick-slip while
/// sliding threw the tip off the board every few milliseconds and the force flickered between 0
/// and 2-4 times the command (`examples/wiping_contact.rs`; `tests/wiping_contact.rs`).
pub const BOARD_SOLIMP: [f64; 3] = [0.0, 0.9, 0.01];
/// Obstacle navigation: where the peg tip must end (world, metres), above the object to grasp.
pub const GRASP_TARGET_METRES: [f64; 3] = [0.45, -0.3, 0.12];

/// The scenes this crate ships.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scene {
    /// A red ball and a blue disc on a table, two fixed cameras `cam1` and `cam2`.
    Smoke,
    /// The arm, two fixed pillars (`obstacle1`, `obstacle2`) between the start region
    /// (`start_region`, in front of the base, +y side) and an object to grasp (`grasp_object`,
    /// site `grasp_target` at the pose the peg tip must reach).
    ObstacleNavigation,
    /// The arm holding the red peg; a receptacle (free body `receptacle`: base plate and a tube
    /// whose top part `tube_top*` is blue) standing on a carrier plate (body
    /// `receptacle_carrier` on slide joints `carrier_x`, `carrier_y`, driven by the position
    /// actuators of the same names, setpoints relative to [`CARRIER_START_METRES`]) that moves it
    /// along a path; sites `hole_top` (centre of the rim)
    /// and `hole_bottom`; fixed cameras `cam1`, `cam2` on the side.
    PegInHole,
    /// The arm above a fixed whiteboard (geom `board`, surface at [`BOARD_SURFACE_Z_METRES`]) with
    /// friction [`BOARD_FRICTION`] and a compliant contact ([`BOARD_SOLIMP`]: the tip sinks about
    /// 1-1.5 mm at 5-10 N and its normal force is steady from one 1 ms step to the next); touch
    /// sensor `board_touch` (normal force, newtons) over its surface.
    Wiping,
}

impl Scene {
    /// All scenes.
    pub const ALL: [Scene; 4] = [
        Scene::Smoke,
        Scene::ObstacleNavigation,
        Scene::PegInHole,
        Scene::Wiping,
    ];

    /// The scene's name, as used on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Scene::Smoke => "smoke",
            Scene::ObstacleNavigation => "obstacle",
            Scene::PegInHole => "peg_in_hole",
            Scene::Wiping => "wiping",
        }
    }

    /// Whether the scene contains the Panda.
    pub fn has_arm(self) -> bool {
        self != Scene::Smoke
    }

    /// Whether the scene's task allows the control mode of `command`, as in the paper:
    ///
    /// | scene | allowed modes |
    /// | --- | --- |
    /// | obstacle | joint velocity |
    /// | peg-in-hole | Cartesian velocity, joint velocity |
    /// | wiping | Cartesian force, Cartesian velocity |
    /// | smoke (no arm) | none |
    ///
    /// [`Command::Hold`] is always allowed in a scene with the arm. The values of the command
    /// are not checked ([`crate::panda::PandaSim::command`] does that), and `PandaSim` itself
    /// does not enforce this: it is for the services that take commands from outside.
    pub fn allows(self, command: &Command) -> bool {
        match (self, command) {
            (Scene::Smoke, _) => false,
            (_, Command::Hold) => true,
            (Scene::ObstacleNavigation, Command::JointVelocity { .. }) => true,
            (
                Scene::PegInHole,
                Command::CartesianVelocity { .. } | Command::JointVelocity { .. },
            ) => true,
            (Scene::Wiping, Command::CartesianForce { .. } | Command::CartesianVelocity { .. }) => {
                true
            }
            _ => false,
        }
    }

    /// The scene's MJCF text, rendered with [`RenderQuality::DEFAULT`].
    pub fn mjcf(self) -> Cow<'static, str> {
        self.mjcf_with(RenderQuality::DEFAULT)
    }

    /// The scene's MJCF text with the offscreen renderer's `quality` (the images change, the
    /// physics does not).
    pub fn mjcf_with(self, quality: RenderQuality) -> Cow<'static, str> {
        let q = quality.mjcf();
        match self {
            Scene::Smoke => {
                let xml = include_str!("scenes/smoke.xml");
                if quality == RenderQuality::DEFAULT {
                    Cow::Borrowed(xml)
                } else {
                    Cow::Owned(xml.replace(&RenderQuality::DEFAULT.mjcf(), &q))
                }
            }
            Scene::ObstacleNavigation => Cow::Owned(obstacle_mjcf(&q)),
            Scene::PegInHole => Cow::Owned(peg_in_hole_mjcf(&q)),
            Scene::Wiping => Cow::Owned(wiping_mjcf(&q)),
        }
    }

    /// Compiles the scene.
    pub fn load(self) -> Result<Arc<MjModel>, SimError> {
        load_mjcf(self.name(), &self.mjcf())
    }

    /// Compiles the scene with the offscreen renderer's `quality` (e.g. for a
    /// [`crate::render::RenderThread`] beside a [`crate::panda::PandaSim`] of the default
    /// scene: the state layout is the same).
    pub fn load_with(self, quality: RenderQuality) -> Result<Arc<MjModel>, SimError> {
        load_mjcf(self.name(), &self.mjcf_with(quality))
    }
}

/// How the offscreen renderer samples and tessellates a scene (its MJCF `<quality>`; shadows
/// are always off). On the CPU renderer (Mesa llvmpipe) multisampling is most of a render's
/// time; the tracker does not need it (`cargo bench -p lfd_tests --bench pipeline` measures
/// both the time and the tracker's error against the projected truth).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RenderQuality {
    /// Samples per pixel of the offscreen buffer (`offsamples`; 0: no multisampling).
    pub multisamples: u32,
    /// Slices of the tessellated round geoms (`numslices`; MuJoCo's default is 28).
    pub slices: u32,
}

impl RenderQuality {
    /// The scenes' default: no multisampling, round geoms in 12 slices. Against
    /// [`RenderQuality::MUJOCO`], on the same 720 peg-in-hole ticks: the two cameras at
    /// 320x240 in 2.4 ms instead of 7.2 ms per tick (1.3 ms of the saving is the slices), the
    /// tracker's mean error against the projected truth 0.67 px instead of 0.74 (peg) and 0.66
    /// instead of 0.65 (tube top).
    pub const DEFAULT: RenderQuality = RenderQuality {
        multisamples: 0,
        slices: 12,
    };
    /// MuJoCo's defaults (4 samples per pixel), which the scenes used until 2026-12-24.
    pub const MUJOCO: RenderQuality = RenderQuality {
        multisamples: 4,
        slices: 28,
    };

    fn mjcf(self) -> String {
        format!(
            r#"<quality shadowsize="0" offsamples="{}" numslices="{}"/>"#,
            self.multisamples, self.slices
        )
    }
}

impl std::str::FromStr for Scene {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Scene::ALL
            .into_iter()
            .find(|scene| scene.name() == s)
            .ok_or_else(|| {
                let known: Vec<&str> = Scene::ALL.iter().map(|s| s.name()).collect();
                format!("unknown scene `{s}` (known: {})", known.join(", "))
            })
    }
}

/// Parts of a task scene besides the arm.
struct SceneParts<'a> {
    name: &'a str,
    world: String,
    contact: String,
    sensor: String,
    /// Extra `qpos` after the arm's, in the `home` keyframe.
    key_qpos_rest: Vec<f64>,
    /// Actuators after the arm's.
    actuator: String,
}

fn task_scene(parts: SceneParts<'_>, quality: &str) -> String {
    format!(
        r#"<mujoco model="{name}">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{TIMESTEP_SECS}" integrator="implicitfast"/>
  <visual>
    <global offwidth="640" offheight="480"/>
    {quality}
    <headlight ambient="0.4 0.4 0.4" diffuse="0.5 0.5 0.5" specular="0 0 0"/>
  </visual>
  <default>
    {defaults}
  </default>
  <worldbody>
    <light name="top" pos="0.4 0 2" dir="0 0 -1" castshadow="false" diffuse="0.5 0.5 0.5"/>
    <geom name="table" type="box" pos="0.4 0 -0.02" size="0.8 0.8 0.02" rgba="0.75 0.75 0.72 1" friction="0.8 0.01 0.001"/>
    {arm}
    {world}
  </worldbody>
  <contact>
    {arm_contact}
    {contact}
  </contact>
  <actuator>
    {actuators}
    {actuator}
  </actuator>
  <sensor>
    {sensor}
  </sensor>
  <keyframe>
    <key name="home" qpos="{qpos}"/>
  </keyframe>
</mujoco>
"#,
        name = parts.name,
        quality = quality,
        defaults = mjcf::defaults_xml(),
        arm = mjcf::arm_xml([0.0, 0.0, 0.0]),
        world = parts.world,
        arm_contact = mjcf::contact_xml(),
        contact = parts.contact,
        actuators = mjcf::actuator_xml(),
        sensor = parts.sensor,
        actuator = parts.actuator,
        qpos = mjcf::key_qpos(&panda::Q_HOME_RAD, &parts.key_qpos_rest),
    )
}

fn obstacle_mjcf(quality: &str) -> String {
    let [gx, gy, gz] = GRASP_TARGET_METRES;
    let world = format!(
        r#"<site name="start_region" type="box" pos="0.4 0.3 0.25" size="0.1 0.08 0.1" rgba="0.2 0.8 0.2 0.15"/>
    <body name="obstacle1" pos="0.42 0.02 0">
      <geom name="obstacle1" type="cylinder" fromto="0 0 0 0 0 0.35" size="0.035" rgba="0.4 0.4 0.45 1"/>
    </body>
    <body name="obstacle2" pos="0.62 -0.1 0">
      <geom name="obstacle2" type="cylinder" fromto="0 0 0 0 0 0.35" size="0.035" rgba="0.4 0.4 0.45 1"/>
    </body>
    <body name="grasp_object" pos="{gx} {gy} 0.03">
      <geom name="grasp_object" type="box" size="0.025 0.025 0.03" rgba="0.9 0.6 0.1 1"/>
      <site name="grasp_target" pos="0 0 {dz:.4}" size="0.006" rgba="0 1 0 1"/>
    </body>"#,
        dz = gz - 0.03,
    );
    task_scene(
        SceneParts {
            name: "obstacle",
            world,
            contact: String::new(),
            sensor: String::new(),
            key_qpos_rest: Vec::new(),
            actuator: String::new(),
        },
        quality,
    )
}

/// The tube: `n` wall boxes around a circle of radius [`mjcf::HOLE_RADIUS_METRES`], a grey lower
/// part and a blue top part, standing on the receptacle's base plate.
fn tube_geoms() -> String {
    const N_WALLS: usize = 12;
    let r_in = mjcf::HOLE_RADIUS_METRES;
    let r_mid = r_in + 0.5 * TUBE_WALL_METRES;
    // Tangential half-width covering the outer polygon so the walls leave no gap.
    let half_width = (r_in + TUBE_WALL_METRES) * (PI / N_WALLS as f64).tan() + 0.001;
    let z0 = 0.5 * RECEPTACLE_BASE_METRES;
    let mut xml = String::new();
    for k in 0..N_WALLS {
        let theta = 2.0 * PI * k as f64 / N_WALLS as f64;
        let (s, c) = theta.sin_cos();
        let (hs, hc) = (0.5 * theta).sin_cos();
        for (part, height, z_bottom, rgba) in [
            (
                "tube_lower",
                TUBE_LOWER_HEIGHT_METRES,
                z0,
                "0.55 0.55 0.6 1",
            ),
            (
                "tube_top",
                TUBE_TOP_HEIGHT_METRES,
                z0 + TUBE_LOWER_HEIGHT_METRES,
                "0.05 0.1 0.9 1",
            ),
        ] {
            let _ = writeln!(
                xml,
                r#"<geom name="{part}{k}" type="box" pos="{:.5} {:.5} {:.5}" quat="{hc:.9} 0 0 {hs:.9}" size="{:.4} {half_width:.5} {:.4}" rgba="{rgba}" mass="0.02"/>"#,
                r_mid * c,
                r_mid * s,
                z_bottom + 0.5 * height,
                0.5 * TUBE_WALL_METRES,
                0.5 * height,
            );
        }
    }
    xml
}

/// Height of the receptacle's centre above the carrier's centre (metres).
fn receptacle_above_carrier_metres() -> f64 {
    0.005 + 0.5 * RECEPTACLE_BASE_METRES
}

fn peg_in_hole_mjcf(quality: &str) -> String {
    let [cx, cy, cz] = CARRIER_START_METRES;
    let rz = cz + receptacle_above_carrier_metres();
    let rim = 0.5 * RECEPTACLE_BASE_METRES + TUBE_LOWER_HEIGHT_METRES + TUBE_TOP_HEIGHT_METRES;
    let world = format!(
        r#"<body name="receptacle_carrier" pos="{cx} {cy} {cz}">
      <joint name="carrier_x" type="slide" axis="1 0 0" range="-{travel} {travel}" damping="2"/>
      <joint name="carrier_y" type="slide" axis="0 1 0" range="-{travel} {travel}" damping="2"/>
      <geom name="carrier" type="box" size="0.08 0.08 0.005" mass="2" rgba="0.3 0.3 0.3 1" friction="1.0 0.01 0.001"/>
    </body>
    <body name="receptacle" pos="{cx} {cy} {rz}">
      <freejoint name="receptacle_free"/>
      <geom name="receptacle_base" type="box" size="0.05 0.05 {hb}" rgba="0.55 0.55 0.6 1" mass="0.3" friction="1.0 0.01 0.001"/>
      {tube}
      <site name="hole_top" pos="0 0 {rim:.4}" size="0.004" rgba="0 1 0 0.5"/>
      <site name="hole_bottom" pos="0 0 {hb}" size="0.004" rgba="0 1 0 0.5"/>
    </body>
    <!-- Both cameras aim at (0.4, 0, 0.22), between the peg's home and the hole: cam1 from the
         -y side, cam2 from the front diagonal (+x, +y), 0.76 m away. -->
    <camera name="cam1" pos="0.4 -0.75 0.35" xyaxes="1 0 0 0 0.17 1" fovy="45"/>
    <camera name="cam2" pos="0.93 0.53 0.35" xyaxes="-0.707107 0.707107 0 -0.121 -0.121 0.986" fovy="45"/>
    <light name="side" pos="0.5 -1 1" dir="0 1 -1" castshadow="false" diffuse="0.3 0.3 0.3"/>"#,
        hb = 0.5 * RECEPTACLE_BASE_METRES,
        tube = tube_geoms(),
        travel = CARRIER_TRAVEL_METRES,
    );
    task_scene(
        SceneParts {
            name: "peg_in_hole",
            world,
            contact: String::new(),
            sensor: String::new(),
            key_qpos_rest: vec![0.0, 0.0, cx, cy, rz, 1.0, 0.0, 0.0, 0.0],
            actuator: format!(
                r#"<position name="carrier_x" joint="carrier_x" kp="3000" kv="170" ctrlrange="-{t} {t}"/>
    <position name="carrier_y" joint="carrier_y" kp="3000" kv="170" ctrlrange="-{t} {t}"/>"#,
                t = CARRIER_TRAVEL_METRES
            ),
        },
        quality,
    )
}

fn wiping_mjcf(quality: &str) -> String {
    let [bx, by] = BOARD_CENTRE_XY_METRES;
    let [hx, hy] = lfd_tasks::outcome::BOARD_HALF_SIZE_XY_METRES;
    let world = format!(
        r#"<body name="board" pos="{bx} {by} {zc}">
      <geom name="board" type="box" size="{hx} {hy} 0.01" rgba="0.97 0.97 0.97 1" priority="1" friction="{BOARD_FRICTION} 0.005 0.0001" solref="{sr0} {sr1}" solimp="{si0} {si1} {si2}"/>
      <geom name="board_stand" type="box" pos="0 0 -{stand_c}" size="0.15 0.25 {stand_h}" rgba="0.5 0.5 0.5 1"/>
      <site name="board_touch_zone" type="box" pos="0 0 0.01" size="{hx} {hy} 0.004" rgba="0 0 0 0"/>
      <site name="board_centre" pos="0 0 0.01" size="0.004" rgba="0 0 1 1"/>
    </body>"#,
        zc = BOARD_SURFACE_Z_METRES - 0.01,
        sr0 = BOARD_SOLREF[0],
        sr1 = BOARD_SOLREF[1],
        si0 = BOARD_SOLIMP[0],
        si1 = BOARD_SOLIMP[1],
        si2 = BOARD_SOLIMP[2],
        stand_h = 0.5 * (BOARD_SURFACE_Z_METRES - 0.02),
        stand_c = 0.01 + 0.5 * (BOARD_SURFACE_Z_METRES - 0.02),
    );
    task_scene(
        SceneParts {
            name: "wiping",
            world,
            contact: String::new(),
            sensor: r#"<touch name="board_touch" site="board_touch_zone"/>"#.to_owned(),
            key_qpos_rest: Vec::new(),
            actuator: String::new(),
        },
        quality,
    )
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

/// The id of a body, or an error listing the model's bodies.
pub fn body_id(model: &MjModel, name: &str) -> Result<usize, SimError> {
    named_id(
        model,
        MjtObjBase::mjOBJ_BODY,
        "body",
        model.ffi().nbody as usize,
        name,
    )
}

/// The id of a site, or an error listing the model's sites.
pub fn site_id(model: &MjModel, name: &str) -> Result<usize, SimError> {
    named_id(
        model,
        MjtObjBase::mjOBJ_SITE,
        "site",
        model.ffi().nsite as usize,
        name,
    )
}

/// The id of a geom, or an error listing the model's geoms.
pub fn geom_id(model: &MjModel, name: &str) -> Result<usize, SimError> {
    named_id(
        model,
        MjtObjBase::mjOBJ_GEOM,
        "geom",
        model.ffi().ngeom as usize,
        name,
    )
}

fn named_id(
    model: &MjModel,
    kind_obj: MjtObjBase,
    kind: &'static str,
    count: usize,
    name: &str,
) -> Result<usize, SimError> {
    model
        .name_to_id(kind_obj, name)
        .ok_or_else(|| SimError::UnknownName {
            kind,
            name: name.to_owned(),
            available: crate::camera::names(model, kind_obj, count),
        })
}
