//! Obstacle-navigation demonstrations in joint space.
//!
//! Expert ([`ObstacleExpert`]): the peg tip follows a [`super::ViaPath`] from a random start to
//! the grasp pose
//! ([`GraspPose::default`]) while its orientation turns from the start's to the grasp's by slerp
//! with a minimum-jerk phase over the whole motion; the joint reference `q_ref(t)` is the inverse kinematics of
//! that pose at every sample, warm-started from the previous one ([`crate::panda::ik`]), by
//! steps of at most [`crate::experts::Q_REF_JUMP_MAX_RAD`].
//!
//! - 8 far demonstrations from [`StartRegion::obstacle_far`] (+y side of the pillars), 10-12.5 s:
//!   start, a via-point passing the pillars on the base's side (x 0.22-0.28 m, y -0.04-0.04 m,
//!   z 0.2-0.28 m), a pre-grasp 6-10 cm above the target, the target;
//! - 5 local demonstrations from [`StartRegion::obstacle_local`], 4-6 s: start, pre-grasp, target.
//!
//! The tip rests only at the start and the target: it moves through the via-point (along -y;
//! x turns there, so it stops in x only) and the pre-grasp (descending, unless the via-point is
//! lower) without stopping, with continuous velocity ([`super::ViaPath`]). The first segment
//! takes 40-50 % of the motion, the last 18-25 %, the middle one the rest; the motion ends 0.6 s
//! before the demonstration does. Command (joint velocity mode):
//! `dq = (q_ref(t + dt) - q_ref(t)) / dt + 2 (q_ref(t) - q) + n`, `n ~ N(0, (0.005 rad/s)^2)`.
//! Success: no arm contact at any sample and the grasp pose reached
//! ([`ObstacleCriteria::default`]) at the end.

use super::{Dataset, Demo, DemoSummary, SAMPLE_PERIOD_SECS, Task, task_state, with_retries};
use crate::SimError;
use crate::experts::ObstacleExpert;
use crate::outcome::{GraspPose, ObstacleCriteria, ObstacleMonitor, ObstacleState, ObstacleStatus};
use crate::panda::PandaSim;
use crate::postures::{PostureSampler, StartRegion};
use crate::scenes::Scene;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Far demonstrations (as in the paper).
pub const N_FAR: usize = 8;
/// Local demonstrations near the target (as in the paper).
pub const N_LOCAL: usize = 5;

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
    let mut dataset = Task::Obstacle.empty_dataset(None);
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
    // `set_posture` replaces the seeded jitter of `new`: the simulator's seed has no effect.
    let mut sim = PandaSim::new(Scene::ObstacleNavigation, 0)?;
    sim.set_posture(&start.q_rad)?;
    let mut expert =
        match ObstacleExpert::plan_with_rng(rng, far, &sim.robot_state(), &sim.scene_truth()) {
            Ok(expert) => expert,
            Err(SimError::NoPlan { reason, .. }) => return Ok(Err(reason)),
            Err(e) => return Err(e),
        };
    // The draw that seeded the simulator when it was made after the plan: kept, so that the
    // command noise (and the datasets) stay the same.
    let _: u64 = expert.rng_mut().random();
    let mut monitor =
        ObstacleMonitor::new(ObstacleCriteria::default(), goal, &ObstacleState::of(&sim));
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
            task_state(Task::Obstacle, &robot, None),
            command.values().to_vec(),
        );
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
