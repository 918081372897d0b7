//! Peg-in-hole demonstrations and the pixel-Jacobian motion.
//!
//! Expert ([`PegExpert`]): from a random start ([`PostureSampler::peg_in_hole`], tilt at most 0.02 rad; every
//! fifth demonstration is partial and starts 4.5-7.5 cm above the rim), the tip follows a
//! [`super::ViaPath`] through a via-point 2-3.5 cm above the rim (within 1.5 mm of the axis),
//! without stopping there (it keeps descending; the lateral motion has ended, as the via-path's
//! monotone knot velocities stop an axis that turns or has nearly no motion left), then 3 cm
//! down into the tube, and rests there; the duration is uniform in 3.2-3.8 s and the via-point
//! is reached after 50-62 % of it. Command (Cartesian velocity mode):
//! `v = v_ref(t) + 3 (p_ref(t) - p) + n`, `n ~ N(0, (3 mm/s)^2)` per axis.
//! Success: [`PegInHoleStatus::Inserted`] by the end, receptacle not displaced.
//!
//! State: `[du1, dv1, du2, dv2]`, the pixel displacement of the peg from the hole in `cam1` and
//! `cam2` at 320x240: the projected centre of the peg's red part minus the projected centre of
//! the tube's blue top ([`PandaSim::tracked_points_metres`], what the blob tracker measures;
//! [`PixelSource::ProjectedGroundTruth`]).

use super::{
    Dataset, Demo, DemoSummary, PixelSource, SAMPLE_PERIOD_SECS, Task, task_state, with_retries,
};
use crate::SimError;
use crate::camera::CameraModel;
use crate::experts::PegExpert;
use crate::outcome::{PegInHoleCriteria, PegInHoleMonitor, PegInHoleStatus};
use crate::panda::{Command, PandaSim};
use crate::postures::{PostureSampler, StartRegion};
use crate::scenes::Scene;
use nalgebra::{Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Number of peg-in-hole demonstrations (as in the paper).
pub const N_DEMOS: usize = 19;
/// Duration of the pixel-Jacobian motion (seconds).
pub const JACOBIAN_MOTION_SECS: f64 = 10.0;

/// Projected pixels `[u_peg, v_peg, u_hole, v_hole]` of the tracked points in each camera.
fn pixels(cameras: &[CameraModel], sim: &PandaSim) -> Vec<[f64; 4]> {
    let (peg, hole) = sim.tracked_points_metres().expect("the peg-in-hole scene");
    cameras
        .iter()
        .map(|c| {
            let p = c.project(&Point3::from(peg)).unwrap_or([f64::NAN; 2]);
            let h = c.project(&Point3::from(hole)).unwrap_or([f64::NAN; 2]);
            [p[0], p[1], h[0], h[1]]
        })
        .collect()
}

struct PegScene {
    sim: PandaSim,
    cameras: Vec<CameraModel>,
}

impl PegScene {
    fn new(seed: u64) -> Result<Self, SimError> {
        let sim = PandaSim::new(Scene::PegInHole, seed)?;
        let cameras = ["cam1", "cam2"]
            .iter()
            .map(|c| CameraModel::from_mujoco(sim.model(), sim.data(), c, 320, 240))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(PegScene { sim, cameras })
    }

    fn tip(&self) -> Vector3<f64> {
        Vector3::from(self.sim.robot_state().ee_pos_metres)
    }
}

/// The 19 peg-in-hole demonstrations (see the module docs).
pub fn demonstrations(seed: u64) -> Result<(Dataset, Vec<DemoSummary>), SimError> {
    demonstrations_n(seed, N_DEMOS)
}

/// The first `n` of the demonstrations [`demonstrations`] generates for `seed`.
pub fn demonstrations_n(seed: u64, n: usize) -> Result<(Dataset, Vec<DemoSummary>), SimError> {
    let mut dataset = Task::PegInHole.empty_dataset(Some(PixelSource::ProjectedGroundTruth));
    let mut master = ChaCha8Rng::seed_from_u64(seed);
    let mut summaries = Vec::with_capacity(n);
    for index in 0..n {
        let partial = index % 5 == 4;
        let (demo, summary) = with_retries("peg-in-hole", index, &mut || master.random(), |s| {
            one_demo(s, partial).map_err(|e| e.to_string())?
        })?;
        dataset.demos.push(demo);
        summaries.push(summary);
    }
    Ok((dataset, summaries))
}

fn one_demo(seed: u64, partial: bool) -> Result<Result<(Demo, String), String>, SimError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let sampler = PostureSampler::peg_in_hole(rng.random())?;
    let rim0 = sampler.rim_metres().expect("peg-in-hole sampler has a rim");
    let mut region = StartRegion::peg_in_hole(rim0);
    region.tilt_max_rad = 0.02;
    if partial {
        region.centre_metres[2] = rim0[2] + 0.06;
        region.half_extent_metres = [0.03, 0.03, 0.015];
    }
    let start = sampler.with_region(region).sample()?;
    let mut scene = PegScene::new(rng.random())?;
    scene.sim.set_posture(&start.q_rad)?;
    let mut expert =
        PegExpert::plan_with_rng(rng, &scene.sim.robot_state(), &scene.sim.scene_truth())?;
    let total = expert.duration_secs();
    let state = scene
        .sim
        .peg_in_hole_state()
        .expect("peg-in-hole scene has a state");
    let mut monitor = PegInHoleMonitor::new(PegInHoleCriteria::default(), &state);
    let mut demo = Demo {
        t_secs: Vec::new(),
        x: Vec::new(),
        u: Vec::new(),
    };
    let n = (total / SAMPLE_PERIOD_SECS).round() as usize;
    for k in 0..n {
        let t = k as f64 * SAMPLE_PERIOD_SECS;
        let px = pixels(&scene.cameras, &scene.sim);
        // The pixel state: the peg's pixel position minus the hole's, per camera.
        let displacement = [
            px[0][0] - px[0][2],
            px[0][1] - px[0][3],
            px[1][0] - px[1][2],
            px[1][1] - px[1][3],
        ];
        let robot = scene.sim.robot_state();
        let x = task_state(Task::PegInHole, &robot, Some(displacement));
        let command = expert.command(t, &robot, &scene.sim.scene_truth());
        scene.sim.command(command)?;
        demo.push(t, x, command.values().to_vec());
        scene.sim.step(SAMPLE_PERIOD_SECS)?;
        monitor.update(&scene.sim.peg_in_hole_state().expect("peg-in-hole state"));
    }
    Ok(if monitor.status() == PegInHoleStatus::Inserted {
        Ok((
            demo,
            format!(
                "inserted, touched: {}, tip depth {:.3} m",
                monitor.touched(),
                -scene
                    .sim
                    .peg_in_hole_state()
                    .expect("peg-in-hole state")
                    .tip_in_rim_frame_metres
                    .z
            ),
        ))
    } else {
        Err(format!("ended {:?}", monitor.status()))
    })
}

/// Random motion for learning the pixel Jacobian: [`JACOBIAN_MOTION_SECS`] of peg-tip velocity
/// `v = sum_k a_k sin(2 pi f_k t + phi_k) + 0.5 (p_0 - p)` per axis (three sinusoids of random
/// amplitude up to 4 cm/s, frequency 0.15-0.8 Hz and phase, pulled back towards the start) from
/// a random peg-in-hole start. State: `[x, y, z]` of the tip (metres) then the projected tip
/// pixels `[u1, v1, u2, v2]` ([`PixelSource::ProjectedGroundTruth`]); command: `v`.
pub fn jacobian_motion(seed: u64) -> Result<Dataset, SimError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut dataset = Dataset::new(
        "pixel_jacobian",
        Some(PixelSource::ProjectedGroundTruth),
        &[
            "x_metres",
            "y_metres",
            "z_metres",
            "cam1_u_px",
            "cam1_v_px",
            "cam2_u_px",
            "cam2_v_px",
        ],
        &[
            "vx_metres_per_sec",
            "vy_metres_per_sec",
            "vz_metres_per_sec",
        ],
    );
    let start = PostureSampler::peg_in_hole(rng.random())?.sample()?;
    let mut scene = PegScene::new(rng.random())?;
    scene.sim.set_posture(&start.q_rad)?;
    let p0 = scene.tip();
    let waves: Vec<[(f64, f64, f64); 3]> = (0..3)
        .map(|_| {
            std::array::from_fn(|_| {
                (
                    rng.random_range(0.0..0.04),
                    rng.random_range(0.15..0.8),
                    rng.random_range(0.0..std::f64::consts::TAU),
                )
            })
        })
        .collect();
    let mut demo = Demo {
        t_secs: Vec::new(),
        x: Vec::new(),
        u: Vec::new(),
    };
    let n = (JACOBIAN_MOTION_SECS / SAMPLE_PERIOD_SECS).round() as usize;
    for k in 0..n {
        let t = k as f64 * SAMPLE_PERIOD_SECS;
        let tip = scene.tip();
        let px = pixels(&scene.cameras, &scene.sim);
        let mut x: Vec<f64> = tip.iter().copied().collect();
        x.extend(px.iter().flat_map(|p| [p[0], p[1]]));
        let v = Vector3::from_fn(|axis, _| {
            waves[axis]
                .iter()
                .map(|(a, f, phi)| a * (std::f64::consts::TAU * f * t + phi).sin())
                .sum::<f64>()
                + 0.5 * (p0[axis] - tip[axis])
        });
        scene.sim.command(Command::CartesianVelocity {
            v_metres_per_sec: v.into(),
        })?;
        demo.push(t, x, v.iter().copied().collect());
        scene.sim.step(SAMPLE_PERIOD_SECS)?;
    }
    dataset.demos.push(demo);
    Ok(dataset)
}
