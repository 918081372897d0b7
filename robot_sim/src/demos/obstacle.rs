//! Obstacle-navigation demonstrations in joint space.
//!
//! Expert: the peg tip follows a [`ViaPath`] from a random start to the grasp pose
//! ([`GraspPose::default`]) while its orientation turns from the start's to the grasp's by slerp
//! with the same minimum-jerk phase; the joint reference `q_ref(t)` is the inverse kinematics of
//! that pose at every sample, warm-started from the previous one ([`crate::panda::ik`]).
//!
//! - 8 far demonstrations from [`StartRegion::obstacle_far`] (+y side of the pillars), 10-12.5 s:
//!   start, a via-point passing the pillars on the base's side (x 0.22-0.28 m, y -0.04-0.04 m,
//!   z 0.2-0.28 m), a pre-grasp 6-10 cm above the target, the target;
//! - 5 local demonstrations from [`StartRegion::obstacle_local`], 4-6 s: start, pre-grasp, target.
//!
//! The segments take 40-50 %, 30-35 % and the rest of the motion, which ends 0.6 s before the
//! demonstration does. Command (joint velocity mode):
//! `dq = (q_ref(t + dt) - q_ref(t)) / dt + 2 (q_ref(t) - q) + n`, `n ~ N(0, (0.005 rad/s)^2)`.
//! Success: no arm contact at any sample and the grasp pose reached
//! ([`ObstacleCriteria::default`]) at the end.

use super::{Dataset, Demo, DemoSummary, SAMPLE_PERIOD_SECS, ViaPath, min_jerk, with_retries};
use crate::SimError;
use crate::outcome::{GraspPose, ObstacleCriteria, ObstacleMonitor, ObstacleState, ObstacleStatus};
use crate::panda::{Command, N_JOINTS, PandaSim, ee_pose, ik};
use crate::postures::{PostureSampler, StartRegion};
use crate::scenes::Scene;
use nalgebra::{Isometry3, Translation3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// Far demonstrations (as in the paper).
pub const N_FAR: usize = 8;
/// Local demonstrations near the target (as in the paper).
pub const N_LOCAL: usize = 5;
/// Largest joint change of the reference between two samples (radians).
const Q_REF_JUMP_MAX_RAD: f64 = 0.05;

/// The 13 demonstrations, far ones first (see the module docs).
pub fn demonstrations(seed: u64) -> Result<(Dataset, Vec<DemoSummary>), SimError> {
    demonstrations_n(seed, N_FAR, N_LOCAL)
}

/// `n_far` far then `n_local` local demonstrations, the same as the first ones of
/// [`demonstrations`] for the same seed.
pub fn demonstrations_n(
    seed: u64,
    n_far: usize,
    n_local: usize,
) -> Result<(Dataset, Vec<DemoSummary>), SimError> {
    let names_q: Vec<String> = (1..=N_JOINTS).map(|j| format!("q{j}_rad")).collect();
    let names_dq: Vec<String> = (1..=N_JOINTS)
        .map(|j| format!("dq{j}_rad_per_sec"))
        .collect();
    let mut dataset = Dataset::new(
        "obstacle",
        None,
        &names_q.iter().map(String::as_str).collect::<Vec<_>>(),
        &names_dq.iter().map(String::as_str).collect::<Vec<_>>(),
    );
    let mut far_seeds = ChaCha8Rng::seed_from_u64(seed);
    let mut local_seeds = ChaCha8Rng::seed_from_u64(seed ^ 0x10ca1);
    let mut summaries = Vec::new();
    for index in 0..n_far + n_local {
        let far = index < n_far;
        let seeds = if far {
            &mut far_seeds
        } else {
            &mut local_seeds
        };
        let (demo, summary) = with_retries("obstacle", index, &mut || seeds.random(), |s| {
            one_demo(s, far).map_err(|e| e.to_string())?
        })?;
        dataset.demos.push(demo);
        summaries.push(summary);
    }
    Ok((dataset, summaries))
}

fn one_demo(seed: u64, far: bool) -> Result<Result<(Demo, String), String>, SimError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let region = if far {
        StartRegion::obstacle_far()
    } else {
        StartRegion::obstacle_local()
    };
    let start = PostureSampler::obstacle(region, rng.random())?.sample()?;
    let goal = GraspPose::default();
    let start_pose = ee_pose(&start.q_rad);
    let total = if far {
        rng.random_range(10.0..12.5)
    } else {
        rng.random_range(4.0..6.0)
    };
    let motion = total - 0.6;
    let pre = goal.position_metres
        + Vector3::new(
            rng.random_range(-0.01..0.01),
            rng.random_range(-0.01..0.01),
            rng.random_range(0.06..0.1),
        );
    let t_last = motion * rng.random_range(0.18..0.25);
    let path = if far {
        let via = Vector3::new(
            rng.random_range(0.22..0.28),
            rng.random_range(-0.04..0.04),
            rng.random_range(0.2..0.28),
        );
        let t1 = motion * rng.random_range(0.4..0.5);
        ViaPath::new(
            vec![
                start_pose.translation.vector,
                via,
                pre,
                goal.position_metres,
            ],
            vec![t1, motion - t1 - t_last, t_last],
        )
    } else {
        ViaPath::new(
            vec![start_pose.translation.vector, pre, goal.position_metres],
            vec![motion - t_last, t_last],
        )
    };
    // Joint reference by IK continuation.
    let n = (total / SAMPLE_PERIOD_SECS).round() as usize;
    let mut q_ref = vec![start.q_rad];
    for k in 1..=n {
        let t = k as f64 * SAMPLE_PERIOD_SECS;
        let (p, _) = path.eval(t);
        let (s, _) = min_jerk(t / motion);
        let rot = start_pose.rotation.slerp(&goal.rotation, s);
        let target = Isometry3::from_parts(Translation3::from(p), rot);
        let prev = q_ref[k - 1];
        let Some(q) = ik::solve(&target, &prev) else {
            return Ok(Err(format!("no IK solution at t = {t:.2} s")));
        };
        if (0..N_JOINTS).any(|j| (q[j] - prev[j]).abs() > Q_REF_JUMP_MAX_RAD) {
            return Ok(Err(format!("IK branch jump at t = {t:.2} s")));
        }
        q_ref.push(q);
    }
    let mut sim = PandaSim::new(Scene::ObstacleNavigation, rng.random())?;
    sim.set_posture(&start.q_rad)?;
    let noise = Normal::new(0.0, 0.005).expect("valid sigma");
    let mut monitor =
        ObstacleMonitor::new(ObstacleCriteria::default(), goal, &ObstacleState::of(&sim));
    let mut demo = Demo {
        t_secs: Vec::new(),
        x: Vec::new(),
        u: Vec::new(),
    };
    for k in 0..n {
        let q = sim.observe().q_rad;
        let dq: Vec<f64> = (0..N_JOINTS)
            .map(|j| {
                (q_ref[k + 1][j] - q_ref[k][j]) / SAMPLE_PERIOD_SECS
                    + 2.0 * (q_ref[k][j] - q[j])
                    + noise.sample(&mut rng)
            })
            .collect();
        let mut dq_cmd = [0.0; N_JOINTS];
        dq_cmd.copy_from_slice(&dq);
        sim.command(Command::JointVelocity {
            dq_rad_per_sec: dq_cmd,
        })?;
        demo.push(k as f64 * SAMPLE_PERIOD_SECS, q.to_vec(), dq);
        sim.step(SAMPLE_PERIOD_SECS)?;
        let state = ObstacleState::of(&sim);
        if let Some(geoms) = state.collision_geoms {
            return Ok(Err(format!(
                "collision between geoms {geoms:?} at t = {:.2} s",
                state.time_secs
            )));
        }
        monitor.update(&state);
    }
    let (ep, er) = monitor.errors(&ObstacleState::of(&sim));
    Ok(if monitor.status() == ObstacleStatus::Reached {
        Ok((
            demo,
            format!("reached, final errors {ep:.4} m, {er:.4} rad"),
        ))
    } else {
        Err(format!(
            "ended {:?}, final errors {ep:.4} m, {er:.4} rad",
            monitor.status()
        ))
    })
}
