//! Step-wise scripted experts, for a controller that drives an episode one tick at a time.
//!
//! Each expert is planned once at the start of an episode from what a remote controller
//! receives, a [`RobotState`] and a [`SceneTruth`] (`plan(seed, &robot, &truth)`), then asked for
//! a [`Command`] at every control tick (`command(t_secs, &robot, &truth)`, `t_secs` from the
//! start of the episode, every [`SAMPLE_PERIOD_SECS`] = 50 Hz). They never touch a
//! [`crate::panda::PandaSim`]. The demonstrators ([`crate::demos`]) run these same experts; their
//! laws are documented there:
//!
//! - [`PegExpert`]: [`crate::demos::peg`], Cartesian velocity along a via-path into the tube;
//! - [`ObstacleExpert`]: [`crate::demos::obstacle`], joint velocity along an IK reference
//!   around the pillars (planned from the actual start: the detour past the pillars unless the
//!   tip starts in [`StartRegion::obstacle_local`]);
//! - [`WipingExpert`]: [`crate::demos::wiping`], Cartesian force, a recovery to the nearest point
//!   of the circle, then round it;
//! - [`TaskExpert`]: one of them by [`Scene`].
//!
//! Each expert owns a seeded `ChaCha8Rng`: its plan's random draws, then its command noise.
//! The `*_with_rng` constructors take a stream already in use (the demonstrators' order of
//! draws).

use crate::SimError;
use crate::demos::{SAMPLE_PERIOD_SECS, ViaPath, min_jerk};
use crate::outcome::{GraspPose, WipingCriteria};
use crate::panda::{Command, N_JOINTS, RobotState, SceneTruth, ee_pose, ik};
use crate::postures::StartRegion;
use crate::scenes::{BOARD_SURFACE_Z_METRES, Scene};
use nalgebra::{Isometry3, Translation3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use std::f64::consts::TAU;

/// Largest joint change of the obstacle expert's reference between two ticks (radians).
pub const Q_REF_JUMP_MAX_RAD: f64 = 0.05;

fn no_plan(task: &'static str, reason: impl Into<String>) -> SimError {
    SimError::NoPlan {
        task,
        reason: reason.into(),
    }
}

/// Peg-in-hole ([`crate::demos::peg`]): `v = v_ref(t) + 3 (p_ref(t) - p) + n`. The path is
/// planned from the rim at the start; when the receptacle moves, the path follows the rim's
/// horizontal shift, blended in smoothly up to the via-point (as a person watching the hole
/// would), so the demonstration still ends in the hole.
#[derive(Debug, Clone)]
pub struct PegExpert {
    rng: ChaCha8Rng,
    path: ViaPath,
    noise: Normal<f64>,
    duration_secs: f64,
    rim_planned: Vector3<f64>,
    t_via_secs: f64,
}

impl PegExpert {
    /// Plans from the tip's position and the rim's (`truth.rim_pos_metres`) at the start.
    pub fn plan(seed: u64, robot: &RobotState, truth: &SceneTruth) -> Result<Self, SimError> {
        Self::plan_with_rng(ChaCha8Rng::seed_from_u64(seed), robot, truth)
    }

    /// [`PegExpert::plan`] drawing from `rng`.
    pub fn plan_with_rng(
        mut rng: ChaCha8Rng,
        robot: &RobotState,
        truth: &SceneTruth,
    ) -> Result<Self, SimError> {
        let rim = Vector3::from(
            truth
                .rim_pos_metres
                .ok_or_else(|| no_plan("peg-in-hole", "the scene truth has no rim"))?,
        );
        let total = rng.random_range(3.2..3.8);
        let via = rim
            + Vector3::new(
                rng.random_range(-0.0015..0.0015),
                rng.random_range(-0.0015..0.0015),
                rng.random_range(0.02..0.035),
            );
        let t_via = total * rng.random_range(0.5..0.62);
        let path = ViaPath::new(
            vec![
                Vector3::from(robot.ee_pos_metres),
                via,
                rim - Vector3::new(0.0, 0.0, 0.03),
            ],
            vec![t_via, total - t_via - 0.25],
        );
        Ok(PegExpert {
            rng,
            path,
            noise: Normal::new(0.0, 0.003).expect("valid sigma"),
            duration_secs: total,
            rim_planned: rim,
            t_via_secs: t_via,
        })
    }

    /// The planned duration of the demonstration (seconds; it rests in the tube afterwards).
    pub fn duration_secs(&self) -> f64 {
        self.duration_secs
    }

    /// The command at `t_secs` from the start (Cartesian velocity).
    pub fn command(&mut self, t_secs: f64, robot: &RobotState, truth: &SceneTruth) -> Command {
        let tip = Vector3::from(robot.ee_pos_metres);
        let (mut p_ref, mut v_ref) = self.path.eval(t_secs);
        if let Some(rim) = truth.rim_pos_metres {
            let mut shift = Vector3::from(rim) - self.rim_planned;
            shift.z = 0.0;
            // Smoothstep weight from 0 at the start to 1 at the via-point, and its rate.
            let s = (t_secs / self.t_via_secs).clamp(0.0, 1.0);
            let w = s * s * (3.0 - 2.0 * s);
            let dw = if s < 1.0 {
                6.0 * s * (1.0 - s) / self.t_via_secs
            } else {
                0.0
            };
            p_ref += w * shift;
            v_ref += dw * shift;
        }
        let v =
            v_ref + (p_ref - tip) * 3.0 + Vector3::from_fn(|_, _| self.noise.sample(&mut self.rng));
        Command::CartesianVelocity {
            v_metres_per_sec: v.into(),
        }
    }
}

/// Obstacle navigation ([`crate::demos::obstacle`]):
/// `dq = (q_ref(t + dt) - q_ref(t)) / dt + 2 (q_ref(t) - q) + n`.
#[derive(Debug, Clone)]
pub struct ObstacleExpert {
    rng: ChaCha8Rng,
    /// The joint reference at every tick, one more than the ticks of the motion.
    q_ref: Vec<[f64; N_JOINTS]>,
    noise: Normal<f64>,
    duration_secs: f64,
}

impl ObstacleExpert {
    /// Plans from the start posture `robot.q_rad`: the detour past the pillars unless the tip
    /// starts in [`StartRegion::obstacle_local`] (1 cm tolerance).
    pub fn plan(seed: u64, robot: &RobotState, truth: &SceneTruth) -> Result<Self, SimError> {
        let detour = !StartRegion::obstacle_local().contains(&robot.ee_pos_metres, 0.01);
        Self::plan_with_rng(ChaCha8Rng::seed_from_u64(seed), detour, robot, truth)
    }

    /// [`ObstacleExpert::plan`] drawing from `rng`, with or without the detour (the
    /// demonstrator's far and local demonstrations).
    pub fn plan_with_rng(
        mut rng: ChaCha8Rng,
        detour: bool,
        robot: &RobotState,
        _truth: &SceneTruth,
    ) -> Result<Self, SimError> {
        let goal = GraspPose::default();
        let start_pose = ee_pose(&robot.q_rad);
        let total = if detour {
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
        let path = if detour {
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
        let mut q_ref = vec![robot.q_rad];
        for k in 1..=n {
            let t = k as f64 * SAMPLE_PERIOD_SECS;
            let (p, _) = path.eval(t);
            let (s, _) = min_jerk(t / motion);
            let rot = start_pose.rotation.slerp(&goal.rotation, s);
            let target = Isometry3::from_parts(Translation3::from(p), rot);
            let prev = q_ref[k - 1];
            let Some(q) = ik::solve(&target, &prev) else {
                return Err(no_plan(
                    "obstacle",
                    format!("no IK solution at t = {t:.2} s"),
                ));
            };
            if (0..N_JOINTS).any(|j| (q[j] - prev[j]).abs() > Q_REF_JUMP_MAX_RAD) {
                return Err(no_plan(
                    "obstacle",
                    format!("IK branch jump at t = {t:.2} s"),
                ));
            }
            q_ref.push(q);
        }
        Ok(ObstacleExpert {
            rng,
            q_ref,
            noise: Normal::new(0.0, 0.005).expect("valid sigma"),
            duration_secs: total,
        })
    }

    /// The planned duration (seconds; the motion ends 0.6 s before, then it holds the goal).
    pub fn duration_secs(&self) -> f64 {
        self.duration_secs
    }

    /// The expert's random stream: the plan's draws are behind it, the command noise ahead.
    pub fn rng_mut(&mut self) -> &mut ChaCha8Rng {
        &mut self.rng
    }

    /// The command at `t_secs` from the start (joint velocity), for the tick nearest `t_secs`;
    /// after the planned duration, it holds the last reference.
    pub fn command(&mut self, t_secs: f64, robot: &RobotState, _truth: &SceneTruth) -> Command {
        let last = self.q_ref.len() - 1;
        let k = ((t_secs / SAMPLE_PERIOD_SECS).round().max(0.0) as usize).min(last);
        let next = (k + 1).min(last);
        let q = robot.q_rad;
        let mut dq = [0.0; N_JOINTS];
        for (j, v) in dq.iter_mut().enumerate() {
            *v = (self.q_ref[next][j] - self.q_ref[k][j]) / SAMPLE_PERIOD_SECS
                + 2.0 * (self.q_ref[k][j] - q[j])
                + self.noise.sample(&mut self.rng);
        }
        Command::JointVelocity { dq_rad_per_sec: dq }
    }
}

/// The timing of a wiping episode ([`WipingExpert::with_plan`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WipingPlan {
    /// Angle of the circle's point the approach goes to (radians, about the board's centre from
    /// world +x).
    pub start_angle_rad: f64,
    /// Duration of the approach (seconds).
    pub approach_secs: f64,
    /// Period of one turn (seconds).
    pub period_secs: f64,
    /// Time along the circle after the approach (seconds; the expert continues after it).
    pub follow_secs: f64,
}

/// Board wiping in force mode ([`crate::demos::wiping`]).
#[derive(Debug, Clone)]
pub struct WipingExpert {
    rng: ChaCha8Rng,
    plan: WipingPlan,
    criteria: WipingCriteria,
    f_press_newtons: f64,
    noise: Normal<f64>,
    start_metres: Vector3<f64>,
}

impl WipingExpert {
    /// A recovery from the start posture: 2 s to the nearest point of the circle, then round it
    /// (period uniform in 6.5-7.5 s; 4.5 s planned, it goes on afterwards).
    pub fn plan(seed: u64, robot: &RobotState, truth: &SceneTruth) -> Result<Self, SimError> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let [cx, cy] = WipingCriteria::default().centre_xy_metres;
        let tip = robot.ee_pos_metres;
        let plan = WipingPlan {
            start_angle_rad: (tip[1] - cy).atan2(tip[0] - cx),
            approach_secs: 2.0,
            period_secs: rng.random_range(6.5..7.5),
            follow_secs: 4.5,
        };
        Self::with_plan(rng, plan, robot, truth)
    }

    /// The expert for `plan` from the start posture `robot.q_rad`, drawing the pressing force
    /// (uniform in 8-12 N) and then the noise from `rng`.
    pub fn with_plan(
        mut rng: ChaCha8Rng,
        plan: WipingPlan,
        robot: &RobotState,
        truth: &SceneTruth,
    ) -> Result<Self, SimError> {
        if truth.board_normal_force_newtons.is_none() {
            return Err(no_plan("wiping", "the scene truth has no board"));
        }
        let f_press_newtons = rng.random_range(8.0..12.0);
        Ok(WipingExpert {
            rng,
            plan,
            criteria: WipingCriteria::default(),
            f_press_newtons,
            noise: Normal::new(0.0, 0.3).expect("valid sigma"),
            start_metres: ee_pose(&robot.q_rad).translation.vector,
        })
    }

    /// The planned duration, approach and follow (seconds).
    pub fn duration_secs(&self) -> f64 {
        self.plan.approach_secs + self.plan.follow_secs
    }

    /// The pressing force (newtons).
    pub fn pressing_force_newtons(&self) -> f64 {
        self.f_press_newtons
    }

    /// The command at `t_secs` from the start (Cartesian force).
    pub fn command(&mut self, t_secs: f64, robot: &RobotState, _truth: &SceneTruth) -> Command {
        let [cx, cy] = self.criteria.centre_xy_metres;
        let r = self.criteria.radius_metres;
        let surface = BOARD_SURFACE_Z_METRES;
        let on_circle =
            |angle: f64| Vector3::new(cx + r * angle.cos(), cy + r * angle.sin(), surface);
        let WipingPlan {
            start_angle_rad: angle0,
            approach_secs,
            period_secs,
            ..
        } = self.plan;
        let omega = TAU / period_secs;
        let z_low = surface - 0.02;
        let start = self.start_metres;
        let f_press = self.f_press_newtons;
        let t = t_secs;
        let p = Vector3::from(robot.ee_pos_metres);
        let v = Vector3::from(robot.ee_vel_metres_per_sec);
        let (p_ref, v_ref, z_ref) = if t < approach_secs {
            // The reference on the circle already runs, its angular speed ramping up from 0 to
            // omega (smoothstep) so that it reaches the start angle at the end of the
            // approach; the tip blends into it: it joins the circle moving along it, as a
            // person recovering onto the wiping motion does, instead of stopping on the board.
            let tau = t / approach_secs;
            let (s, ds) = min_jerk(tau);
            let g = tau * tau * tau - 0.5 * tau * tau * tau * tau;
            let dg = 3.0 * tau * tau - 2.0 * tau * tau * tau;
            let a = angle0 - 0.5 * omega * approach_secs + omega * approach_secs * g;
            let da = omega * dg;
            let target = on_circle(a);
            let d_target = Vector3::new(-a.sin(), a.cos(), 0.0) * (r * da);
            let delta = target - start;
            (
                start + delta * s,
                delta * (ds / approach_secs) + d_target * s,
                start.z + (z_low - start.z) * s,
            )
        } else {
            let a = angle0 + omega * (t - approach_secs);
            let v = Vector3::new(-a.sin(), a.cos(), 0.0) * (r * omega);
            (on_circle(a), v, z_low)
        };
        let mut f = Vector3::zeros();
        for i in 0..2 {
            f[i] = 400.0 * (p_ref[i] - p[i])
                + 40.0 * (v_ref[i] - v[i])
                + self.noise.sample(&mut self.rng);
        }
        // The normal push, and the friction it causes compensated along the motion.
        let push = (600.0 * (z_ref - p.z)).clamp(-f_press, 15.0);
        let speed = v_ref.xy().norm();
        if speed > 1e-6 && push < 0.0 {
            f[0] += 0.3 * (-push) * v_ref.x / speed;
            f[1] += 0.3 * (-push) * v_ref.y / speed;
        }
        f[2] = push - 20.0 * v.z;
        Command::CartesianForce {
            force_newtons: f.into(),
        }
    }
}

/// One of the experts, by scene.
#[derive(Debug, Clone)]
pub enum TaskExpert {
    /// Peg-in-hole.
    Peg(PegExpert),
    /// Obstacle navigation.
    Obstacle(ObstacleExpert),
    /// Board wiping.
    Wiping(WipingExpert),
}

impl TaskExpert {
    /// The expert of `scene`, planned (see the experts' `plan`).
    pub fn plan(
        scene: Scene,
        seed: u64,
        robot: &RobotState,
        truth: &SceneTruth,
    ) -> Result<Self, SimError> {
        Ok(match scene {
            Scene::PegInHole => TaskExpert::Peg(PegExpert::plan(seed, robot, truth)?),
            Scene::ObstacleNavigation => {
                TaskExpert::Obstacle(ObstacleExpert::plan(seed, robot, truth)?)
            }
            Scene::Wiping => TaskExpert::Wiping(WipingExpert::plan(seed, robot, truth)?),
            other => return Err(SimError::NoArm(other.name())),
        })
    }

    /// The planned duration (seconds).
    pub fn duration_secs(&self) -> f64 {
        match self {
            TaskExpert::Peg(e) => e.duration_secs(),
            TaskExpert::Obstacle(e) => e.duration_secs(),
            TaskExpert::Wiping(e) => e.duration_secs(),
        }
    }

    /// The command at `t_secs` from the start of the episode.
    pub fn command(&mut self, t_secs: f64, robot: &RobotState, truth: &SceneTruth) -> Command {
        match self {
            TaskExpert::Peg(e) => e.command(t_secs, robot, truth),
            TaskExpert::Obstacle(e) => e.command(t_secs, robot, truth),
            TaskExpert::Wiping(e) => e.command(t_secs, robot, truth),
        }
    }
}
