//! Board-wiping demonstrations in force mode.
//!
//! Expert ([`WipingExpert`]): a reference `p_ref(t)` on the board's circle ([`WipingCriteria::default`]: centre
//! [`crate::scenes::BOARD_CENTRE_XY_METRES`], radius 8 cm), counter-clockwise, and a tip force
//!
//! ```text
//! F_xy = Kp (p_ref - p)_xy + Kd (v_ref - v)_xy + mu N v_ref / |v_ref| + n
//! F_z  = N - Dz v_z,    N = clamp(Kz (z_ref - z), -F_press, 15 N)
//! ```
//!
//! with `Kp = 400 N/m`, `Kd = 40 N s/m`, `mu = 0.3` (the board's friction, compensated for the
//! push `-N` while pushing down), `Kz = 600 N/m`, `Dz = 20 N s/m`, `F_press` uniform in 8-12 N,
//! `n ~ N(0, (0.3 N)^2)` per axis; `z_ref` descends by minimum jerk to 2 cm below the surface,
//! so that on the board `F_z = -F_press`. During the approach the reference on the circle
//! already runs (its angular speed ramping up to the turn's), and the tip's reference blends
//! from the start into it by minimum jerk: the tip joins the circle at the start angle moving
//! along it, as a person recovering onto the wiping motion does, rather than landing at rest.
//!
//! - one cyclic demonstration: from 3-5 cm above the circle's point at angle 0, 1.5 s of descent,
//!   then three turns of period 6.5-7.5 s;
//! - seven recoveries ([`crate::episodes::wiping_recovery_tip`]): the first, third, fifth and
//!   seventh from off-board starts (the tip 5-12 cm above the board, not touching it, anywhere
//!   within 15 cm of the centre), the others from just above the board off the wiping circle
//!   (3-8 mm above it, at least 2 cm from the circle: the paper's recoveries "when not in
//!   contact with the board or outside of the wiping area"): 2 s onto the circle near its
//!   nearest point while descending, then 4.5 s along it.
//!
//! State: tip position (metres) and velocity (metres per second); command: `F` (newtons).
//! The force trace is the normal force on the board at each sample (the board's compliant
//! contact keeps it steady between 1 ms physics steps, `tests/wiping_contact.rs`). Success: that
//! force above 3 N in at least [`MIN_PRESSING_FRACTION`] of the samples of the last 2 s, and for
//! the cyclic demonstration at least 90 % of the circle wiped.

use super::{Dataset, Demo, DemoSummary, SAMPLE_PERIOD_SECS, Task, task_state, with_retries};
use crate::SimError;
use crate::experts::{WipingExpert, WipingPlan};
use crate::outcome::{WipingCriteria, WipingMonitor};
use crate::panda::{PandaSim, ik};
use crate::postures::tip_down_rotation;
use crate::scenes::{BOARD_SURFACE_Z_METRES, Scene};
use nalgebra::{Isometry3, Translation3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Fraction of the last 2 s of samples whose normal force must exceed the wiping threshold: 99 %,
/// at most one sample of 100 (pressing means pressing throughout).
pub const MIN_PRESSING_FRACTION: f64 = 0.99;
/// Recovery demonstrations (as in the paper, with one cyclic one).
pub const N_RECOVERIES: usize = 7;

/// The cyclic demonstration then the seven recoveries (see the module docs).
pub fn demonstrations(seed: u64) -> Result<(Dataset, Vec<DemoSummary>), SimError> {
    demonstrations_n(seed, N_RECOVERIES)
}

/// The cyclic demonstration then `n_recoveries` recoveries, the same as the first ones of
/// [`demonstrations`] for the same seed.
pub fn demonstrations_n(
    seed: u64,
    n_recoveries: usize,
) -> Result<(Dataset, Vec<DemoSummary>), SimError> {
    let mut dataset = Task::Wiping.empty_dataset(None);
    let mut master = ChaCha8Rng::seed_from_u64(seed);
    let mut summaries = Vec::new();
    for index in 0..=n_recoveries {
        let (demo, summary) = with_retries("wiping", index, &mut || master.random(), |s| {
            one_demo(s, index as u32).map_err(|e| e.to_string())?
        })?;
        dataset.demos.push(demo);
        summaries.push(summary);
    }
    Ok((dataset, summaries))
}

/// Demonstration number `index` (0: the cyclic one) from `seed`.
fn one_demo(seed: u64, index: u32) -> Result<Result<(Demo, String), String>, SimError> {
    let cyclic = index == 0;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let criteria = WipingCriteria::default();
    let [cx, cy] = criteria.centre_xy_metres;
    let r = criteria.radius_metres;
    let surface = BOARD_SURFACE_Z_METRES;
    let (start, approach_secs, period_secs, follow_secs) = if cyclic {
        let period = rng.random_range(6.5..7.5);
        let start = Vector3::new(cx + r, cy, surface + rng.random_range(0.03..0.05));
        (start, 1.5, period, 3.0 * period)
    } else {
        let start = crate::episodes::wiping_recovery_tip(
            &mut rng,
            crate::episodes::wiping_recovery_on_board(index),
        );
        (start, 2.0, rng.random_range(6.5..7.5), 4.5)
    };
    let Some(q0) = ik::solve(
        &Isometry3::from_parts(Translation3::from(start), tip_down_rotation()),
        &crate::panda::Q_HOME_RAD,
    ) else {
        return Ok(Err("no IK solution for the start".into()));
    };
    let mut sim = PandaSim::new(Scene::Wiping, rng.random())?;
    sim.set_posture(&q0)?;
    if !sim.arm_contacts().is_empty() {
        return Ok(Err("the start touches the scene".into()));
    }
    let plan = WipingPlan {
        start_angle_rad: (start.y - cy).atan2(start.x - cx),
        approach_secs,
        period_secs,
        follow_secs,
    };
    let mut expert = WipingExpert::with_plan(rng, plan, &sim.robot_state(), &sim.scene_truth())?;
    let f_press = expert.pressing_force_newtons();
    let mut monitor = WipingMonitor::new(criteria);
    let mut demo = Demo {
        t_secs: Vec::new(),
        x: Vec::new(),
        u: Vec::new(),
    };
    let n = (expert.duration_secs() / SAMPLE_PERIOD_SECS).round() as usize;
    for k in 0..n {
        let t = k as f64 * SAMPLE_PERIOD_SECS;
        let robot = sim.robot_state();
        let command = expert.command(t, &robot, &sim.scene_truth());
        sim.command(command)?;
        demo.push(
            t,
            task_state(Task::Wiping, &robot, None),
            command.values().to_vec(),
        );
        sim.step(SAMPLE_PERIOD_SECS)?;
        monitor.update(
            t + SAMPLE_PERIOD_SECS,
            sim.robot_state().ee_pos_metres,
            sim.scene_truth().board_normal_force_newtons.unwrap_or(0.0),
        );
    }
    let last = (2.0 / SAMPLE_PERIOD_SECS) as usize;
    let trace = monitor.force_trace();
    let pressing = trace[trace.len() - last..]
        .iter()
        .filter(|s| s.normal_force_newtons > criteria.force_threshold_newtons)
        .count() as f64
        / last as f64;
    let wiped = monitor.wiped_fraction();
    let detail = format!(
        "pressing {:.0} % of the last 2 s, mean force {:.1} N (commanded {f_press:.1} N), \
         wiped {:.0} %",
        100.0 * pressing,
        monitor.mean_pressing_force_newtons().unwrap_or(0.0),
        100.0 * wiped
    );
    Ok(
        if pressing >= MIN_PRESSING_FRACTION && (!cyclic || wiped >= 0.9) {
            Ok((demo, detail))
        } else {
            Err(detail)
        },
    )
}
