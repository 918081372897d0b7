//! The closed-loop harness shared by the tests, the `closed_loop` example and the step bench:
//! demonstrations from `robot_sim`, trained models (cached under the target directory), and
//! episodes of a [`Controller`] driving `PandaSim` at 50 Hz.
#![allow(dead_code)]

use std::hash::{Hash, Hasher};
use std::path::PathBuf;

use lfd_data::Dataset;
use lfd_tasks::{CalibrationModel, Controller, Observation, Recipe, Task, TaskModel};
use nalgebra::Point3;
use robot_sim::camera::CameraModel;
use robot_sim::episodes::start_posture;
use robot_sim::outcome::{
    GraspPose, ObstacleCriteria, ObstacleMonitor, ObstacleState, ObstacleStatus, PegInHoleCriteria,
    PegInHoleMonitor, PegInHoleStatus, WipingCriteria, WipingMonitor,
};
use robot_sim::panda::{Command, PandaSim};
use robot_sim::scenes::Scene;

/// The control period (s).
pub const DT_SECS: f64 = 0.02;
/// Length of a wiping episode (s).
pub const WIPING_EPISODE_SECS: f64 = 20.0;
/// The window at the end of a wiping episode the force is averaged over (s).
pub const WIPING_WINDOW_SECS: f64 = 10.0;

pub fn scene(task: Task) -> Scene {
    match task {
        Task::Obstacle => Scene::ObstacleNavigation,
        Task::PegInHole => Scene::PegInHole,
        Task::Wiping => Scene::Wiping,
    }
}

/// Version of the demonstrators the cache was filled with: the cached datasets and models are
/// keyed by the data seed only, so bump this when `robot_sim`'s demonstrations change (2: the
/// via-paths no longer stop at their interior via-points; 3: the wiping approach joins the
/// circle moving along it; 4: the peg path follows the rim's horizontal shift).
pub const DEMOS_VERSION: u32 = 5;

fn cache_dir() -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join(format!("../../target/lfd_tasks_cache/v{DEMOS_VERSION}"));
    std::fs::create_dir_all(&dir).expect("cache directory");
    dir
}

fn cached_dataset(name: &str, make: impl FnOnce() -> Dataset) -> Dataset {
    let path = cache_dir().join(format!("{name}.lfd"));
    if let Ok(d) = Dataset::load(&path) {
        return d;
    }
    let d = make();
    d.save(&path).expect("cache the dataset");
    d
}

/// The demonstrations of `task` for `seed` (cached).
pub fn demonstrations(task: Task, seed: u64) -> Dataset {
    cached_dataset(&format!("demos-{}-{seed}", task.name()), || match task {
        Task::Obstacle => robot_sim::demos::obstacle::demonstrations(seed).unwrap().0,
        Task::PegInHole => robot_sim::demos::peg::demonstrations(seed).unwrap().0,
        Task::Wiping => robot_sim::demos::wiping::demonstrations(seed).unwrap().0,
    })
}

/// The pixel-Jacobian random motion for `seed` (cached).
pub fn jacobian_motion(seed: u64) -> Dataset {
    cached_dataset(&format!("jacobian-{seed}"), || {
        robot_sim::demos::peg::jacobian_motion(seed).unwrap()
    })
}

fn hash_of(recipe: &Recipe) -> u64 {
    let mut h = std::collections::hash_map::DefaultHasher::new();
    format!("{recipe:?}").hash(&mut h);
    // The training code's constants are part of the model too.
    format!(
        "{:?} {} {} {}",
        lfd_tasks::CS_CONTROL_COST_SCALE,
        lfd_tasks::OC_CONTROL_COST_SCALE,
        lfd_tasks::PIXEL_CS_DISCOUNT,
        lfd_tasks::MODEL_CODE_VERSION
    )
    .hash(&mut h);
    h.finish()
}

/// The models of `task` trained with `recipe` on the demonstrations of `data_seed` (and the
/// calibration on the random motion of `data_seed`), cached.
pub fn trained(
    task: Task,
    data_seed: u64,
    recipe: &Recipe,
) -> (TaskModel, Option<CalibrationModel>) {
    let key = hash_of(recipe);
    let path = cache_dir().join(format!("model-{}-{data_seed}-{key:016x}.lfd", task.name()));
    let model = match TaskModel::load(&path) {
        Ok(m) => m,
        Err(_) => {
            let d = demonstrations(task, data_seed);
            let m = lfd_tasks::train(&[d], recipe, &mut |_| {}).expect("train");
            m.save(&path).expect("cache the model");
            m
        }
    };
    let calibration = recipe.calibration.as_ref().map(|r| {
        let path = cache_dir().join(format!("calibration-{data_seed}-{key:016x}.lfd"));
        match CalibrationModel::load(&path) {
            Ok(c) => c,
            Err(_) => {
                let c = CalibrationModel::fit(&jacobian_motion(data_seed), r, &mut |_| {})
                    .expect("fit the calibration");
                c.save(&path).expect("cache the calibration");
                c
            }
        }
    });
    (model, calibration)
}

/// `[du1, dv1, du2, dv2]`: the peg's projected pixels minus the hole's, in each camera, as
/// `robot_sim::demos::peg` computes the state (`None` if a point is behind a camera).
pub fn pixel_state(cameras: &[CameraModel], sim: &PandaSim) -> Option<[f64; 4]> {
    let (peg, hole) = sim.tracked_points_metres()?;
    let mut out = [0.0; 4];
    for (i, c) in cameras.iter().enumerate() {
        let p = c.project(&Point3::from(peg))?;
        let h = c.project(&Point3::from(hole))?;
        out[2 * i] = p[0] - h[0];
        out[2 * i + 1] = p[1] - h[1];
    }
    Some(out)
}

pub fn cameras(sim: &PandaSim) -> Vec<CameraModel> {
    ["cam1", "cam2"]
        .iter()
        .map(|c| CameraModel::from_mujoco(sim.model(), sim.data(), c, 320, 240).unwrap())
        .collect()
}

pub fn observation(sim: &PandaSim, cameras: &[CameraModel]) -> Observation {
    let r = sim.robot_state();
    Observation {
        t_secs: r.time_secs,
        q_rad: r.q_rad,
        ee_pos_metres: r.ee_pos_metres,
        ee_vel_metres_per_sec: r.ee_vel_metres_per_sec,
        pixels: if cameras.is_empty() {
            None
        } else {
            pixel_state(cameras, sim)
        },
    }
}

/// How one episode went.
#[derive(Debug, Clone, Default)]
pub struct Episode {
    pub seed: u64,
    /// The final status, e.g. `Inserted`, `Reached`, `TimedOut`.
    pub status: String,
    pub success: bool,
    /// Peg-in-hole: the peg touched the receptacle.
    pub touched: bool,
    pub secs: f64,
    /// Largest commanded component (rad/s, m/s or N).
    pub peak_command: f64,
    /// Largest measured joint speed (rad/s).
    pub peak_joint_speed: f64,
    /// Steps whose controller call failed (the harness then holds).
    pub step_errors: usize,
    /// Wiping: mean normal force over the last [`WIPING_WINDOW_SECS`] (N, zeros included).
    pub mean_normal_force: f64,
    /// Wiping: mean normal force over the episode's samples at or above the wiping threshold
    /// (3 N; `WipingMonitor::mean_pressing_force_newtons`), `None` if it never pressed.
    pub pressing_force: Option<f64>,
    /// Wiping: fraction of the circle wiped.
    pub wiped: f64,
    /// Wiping: pressing fraction over the last window.
    pub pressing: f64,
    /// Wiping: mean distance of the tip (x, y) to the circle over the last window (m).
    pub circle_distance: f64,
    /// Wiping: turns round the circle's centre over the last window (counter-clockwise > 0).
    pub turns: f64,
    /// Seconds spent in `Controller::step`, per step.
    pub step_secs: Vec<f64>,
}

fn command(task: Task, u: &[f64]) -> Command {
    match task {
        Task::Obstacle => Command::JointVelocity {
            dq_rad_per_sec: std::array::from_fn(|i| u[i]),
        },
        Task::PegInHole => Command::CartesianVelocity {
            v_metres_per_sec: [u[0], u[1], u[2]],
        },
        Task::Wiping => Command::CartesianForce {
            force_newtons: [u[0], u[1], u[2]],
        },
    }
}

/// Runs one episode of `controller` from the start posture of `seed`.
pub fn run_episode(controller: &mut Controller, seed: u64) -> Episode {
    let q0 = start_posture(scene(controller.task()), seed).unwrap();
    run_episode_from(controller, seed, q0)
}

/// Runs one episode of `controller` from the posture `q0` (the simulator seeded with `seed`).
pub fn run_episode_from(controller: &mut Controller, seed: u64, q0: [f64; 7]) -> Episode {
    run_episode_traced(controller, seed, q0, &mut |_, _| {})
}

/// [`run_episode_from`], calling `trace` with every observation and successful step.
pub fn run_episode_traced(
    controller: &mut Controller,
    seed: u64,
    q0: [f64; 7],
    trace: &mut dyn FnMut(&Observation, &lfd_tasks::Step),
) -> Episode {
    let task = controller.task();
    let mut sim = PandaSim::new(scene(task), seed).unwrap();
    sim.reset(seed, Some(q0)).unwrap();
    let cams = if task == Task::PegInHole {
        cameras(&sim)
    } else {
        Vec::new()
    };
    controller.reset();
    let mut ep = Episode {
        seed,
        ..Episode::default()
    };
    let mut peg = (task == Task::PegInHole).then(|| {
        PegInHoleMonitor::new(
            PegInHoleCriteria::default(),
            &sim.peg_in_hole_state().unwrap(),
        )
    });
    let mut obstacle = (task == Task::Obstacle).then(|| {
        ObstacleMonitor::new(
            ObstacleCriteria::default(),
            GraspPose::default(),
            &ObstacleState::of(&sim),
        )
    });
    let mut wiping = (task == Task::Wiping).then(|| WipingMonitor::new(WipingCriteria::default()));
    // Wiping: per sample of the last window, the distance to the circle and the angle.
    let mut circle: Vec<(f64, f64, f64)> = Vec::new();
    loop {
        let obs = observation(&sim, &cams);
        let t0 = std::time::Instant::now();
        let step = controller.step(&obs);
        ep.step_secs.push(t0.elapsed().as_secs_f64());
        let cmd = match step {
            Ok(s) => {
                trace(&obs, &s);
                let u = s.fused.mean();
                ep.peak_command = u.iter().fold(ep.peak_command, |m, v| m.max(v.abs()));
                command(task, u.as_slice())
            }
            Err(_) => {
                ep.step_errors += 1;
                Command::Hold
            }
        };
        sim.command(cmd).unwrap();
        sim.step(DT_SECS).unwrap();
        let r = sim.robot_state();
        ep.peak_joint_speed = r
            .dq_rad_per_sec
            .iter()
            .fold(ep.peak_joint_speed, |m, v| m.max(v.abs()));
        ep.secs = r.time_secs;
        if let Some(m) = peg.as_mut() {
            let st = sim.peg_in_hole_state().unwrap();
            let s = m.update(&st);
            if s != PegInHoleStatus::InProgress {
                let p = st.tip_in_rim_frame_metres;
                ep.status = format!(
                    "{s:?} (tip at [{:.3}, {:.3}, {:.3}] m from the rim)",
                    p.x, p.y, p.z
                );
                ep.success = s == PegInHoleStatus::Inserted;
                ep.touched = m.touched();
                break;
            }
        }
        if let Some(m) = obstacle.as_mut() {
            let s = m.update(&ObstacleState::of(&sim));
            if s != ObstacleStatus::InProgress {
                let (ep_m, er) = m.errors(&ObstacleState::of(&sim));
                ep.status = match m.collision_geoms() {
                    Some([a, b]) => format!(
                        "{s:?} ({} / {}, tip {ep_m:.3} m from the goal)",
                        geom_name(&sim, a),
                        geom_name(&sim, b)
                    ),
                    None => format!("{s:?} (errors {ep_m:.3} m, {er:.3} rad)"),
                };
                ep.success = s == ObstacleStatus::Reached;
                break;
            }
        }
        if let Some(m) = wiping.as_mut() {
            let f = sim.scene_truth().board_normal_force_newtons.unwrap_or(0.0);
            m.update(r.time_secs, r.ee_pos_metres, f);
            let c = WipingCriteria::default();
            let (dx, dy) = (
                r.ee_pos_metres[0] - c.centre_xy_metres[0],
                r.ee_pos_metres[1] - c.centre_xy_metres[1],
            );
            circle.push((
                r.time_secs,
                ((dx * dx + dy * dy).sqrt() - c.radius_metres).abs(),
                dy.atan2(dx),
            ));
            if r.time_secs >= WIPING_EPISODE_SECS {
                let window: Vec<&(f64, f64, f64)> = circle
                    .iter()
                    .filter(|s| s.0 > r.time_secs - WIPING_WINDOW_SECS)
                    .collect();
                ep.circle_distance =
                    window.iter().map(|s| s.1).sum::<f64>() / window.len().max(1) as f64;
                ep.turns = window
                    .windows(2)
                    .map(|w| {
                        let d = w[1].2 - w[0].2;
                        (d + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
                            - std::f64::consts::PI
                    })
                    .sum::<f64>()
                    / std::f64::consts::TAU;
                let trace = m.force_trace();
                let recent: Vec<f64> = trace
                    .iter()
                    .filter(|s| s.time_secs > r.time_secs - WIPING_WINDOW_SECS)
                    .map(|s| s.normal_force_newtons)
                    .collect();
                ep.mean_normal_force = recent.iter().sum::<f64>() / recent.len().max(1) as f64;
                ep.wiped = m.wiped_fraction();
                ep.pressing_force = m.mean_pressing_force_newtons();
                ep.pressing = m.pressing_fraction(WIPING_WINDOW_SECS);
                ep.status = format!(
                    "force {:.1} N (while pressing {}), wiped {:.0} %, pressing {:.0} %, \
                     circle distance {:.1} cm, {:.2} turns",
                    ep.mean_normal_force,
                    ep.pressing_force
                        .map_or("-".to_string(), |f| format!("{f:.1} N")),
                    100.0 * ep.wiped,
                    100.0 * ep.pressing,
                    100.0 * ep.circle_distance,
                    ep.turns
                );
                ep.success = ep.wiped >= 0.9 && ep.pressing >= 0.9;
                break;
            }
        }
    }
    ep
}

fn geom_name(sim: &PandaSim, id: usize) -> String {
    use robot_sim::mujoco_rs::prelude::*;
    sim.model()
        .id_to_name(MjtObjBase::mjOBJ_GEOM, id)
        .map(str::to_owned)
        .unwrap_or_else(|| format!("geom {id}"))
}

/// The demonstrated normal force of wiping (N): [`lfd_tasks::demonstrated_normal_force`].
pub fn demonstrated_normal_force(d: &Dataset) -> f64 {
    lfd_tasks::demonstrated_normal_force(d).expect("a cyclic demonstration")
}

/// Percentile `p` (0-100) of `v` (sorted copy).
pub fn percentile(v: &[f64], p: f64) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(|a, b| a.total_cmp(b));
    if s.is_empty() {
        return f64::NAN;
    }
    let i = ((p / 100.0) * (s.len() - 1) as f64).round() as usize;
    s[i]
}
