//! # lfd_tasks: the paper's three tasks as recipes
//!
//! What turns demonstrations into a running policy for each task of Pignat & Calinon (RA-L
//! 2019, Sec. V), on top of the `policy` crate's maths: no MuJoCo, no zenoh, no files other
//! than through `lfd_data`'s codec. The services (`lfd-learner`, `lfd-policy`) are thin
//! wrappers over this crate.
//!
//! - [`Task`]: obstacle (x = q, u = dq), peg-in-hole (x = pixel displacements in two cameras,
//!   u = tip velocity), wiping (x = [tip position; tip velocity], u = tip force);
//! - [`Recipe`]: how a task's models are fitted (components, priors, seed), with the defaults
//!   chosen from measured evidence (see each task's docs);
//! - [`CalibrationModel`]: the BGMM of `p(x_ee, p1, p2)` from random motion, whose conditional
//!   mean's Jacobian is the pixel Jacobian of the peg-in-hole dynamics;
//! - [`TaskModel`]: everything the policy of one task needs, fitted by [`train`];
//! - [`Combination`]: which experts are fused (`im`, `im+cs`, `im+cs+oc`, `oc`, `gmr`, ...);
//! - [`Controller`]: the fused policy of one task and combination, stepped once per robot
//!   state with an [`Observation`]; it keeps the episode's time and re-linearises the
//!   peg-in-hole dynamics at every step.
//!
//! The experts per task: obstacle `im` (BGMM conditional), `cs` (`ConservativePolicy` on the
//! marginal over `q`, `A = I`, `B = dt I`), `gmr` (EM GMM + GMR); peg-in-hole `im`, `cs` (in
//! pixel space with `B = dt J(x_ee)`, discounted, see `pixel`), `oc` (final-state LQT re-solved
//! over the remaining horizon at every step, closed form); wiping `im`, `cs` (on the
//! point-mass dynamics fitted by least squares, [`PointMassFit`]).
//!
//! ## Recipes and evidence
//!
//! Defaults ([`Recipe::default_for`]), all with the Dirichlet-process weight prior, `alpha0 = 1`,
//! `nu0 = d + 2`, `reg_covar = 1e-6`, seed 1, the covariance prior `T0 = cov_prior_scale` times the
//! data's covariance and the mean prior the data's mean:
//!
//! | task | K | kappa0 | cov prior scale | calibration |
//! |---|---|---|---|---|
//! | obstacle | 15 | 0.01 | 0.01 | - |
//! | peg-in-hole | 8 | 0.01 | 0.01 | K = 1, kappa0 0.01, scale 0.01 |
//! | wiping | 10 | 0.01 | 0.01 | - |
//!
//! Controller constants: the conservative expert's `R` is [`CS_CONTROL_COST_SCALE`] times the
//! model's `control_cost` (the inverse covariance of the demonstrated commands, i.e. the
//! commands' negative log-likelihood as in paper Sec. V-B), the OC expert's
//! [`OC_CONTROL_COST_SCALE`] times it; the pixel-space conservative policy has the discount
//! [`PIXEL_CS_DISCOUNT`] = 0.99 and its precision is scaled by [`PEG_CS_PRECISION_SCALE`] = 0.1
//! before the fusion ([`Controller::set_precision_scale`]); the obstacle conservative expert's
//! precision scale is [`OBSTACLE_CS_PRECISION_SCALE`] = 1.0 and the fusion the moment match
//! ([`default_fusion`]); the wiping conservative expert's `R` along the board's normal is
//! further scaled by [`WIPING_CS_NORMAL_COST_SCALE`] = 0.01 (see the wiping evidence below).
//!
//! Held-out evidence (example `recipe_eval`, obstacle demonstrations of data seed 7, 3 folds of
//! leave-some-demonstrations-out, mean log-density per held-out sample):
//!
//! | K | kappa0 | cov prior scale | log p(u given x) | log p(x, u) |
//! |---|---|---|---|---|
//! | 5 | 1 | 1 (defaults) | 11.61 | 14.53 |
//! | 10 | 1 | 1 | 11.47 | 13.71 |
//! | 10 | 0.01 | 0.01 | 11.21 | 11.97 |
//! | 20 | 1 | 1 | 11.44 | 13.41 |
//! | 20 | 0.01 | 0.01 | 11.89 | 12.52 |
//! | 20 | 0.001 | 0.001 | 11.91 | 11.79 |
//!
//! The small priors help the conditional (the policy) only with enough components; the joint
//! density prefers the defaults. The differences are small, and the closed-loop obstacle results
//! did not depend on them (below).
//!
//! Closed-loop choices (example `closed_loop`, models trained on data seed 0, chosen on episode
//! seeds 100-105): the peg conservative expert at full precision holds the peg above the hole at
//! the via-point, where the demonstrations slow down and the state density peaks (im+cs 0/5, all
//! timed out 2-7 cm above the rim, on the axis); with precision scale 0.1: 4/6, im+cs+oc 6/6;
//! 0.01: 5/6 and 5/6. 0.1 was kept.
//!
//! Results on the report seeds 1000-1009 (peg, obstacle) and 1000-1004 (wiping), data seed 0, with
//! the rest-free demonstrations (`robot_sim::demos::ViaPath` no longer stops at interior
//! via-points; before: the previous numbers in brackets, on the old demonstrations):
//!
//! | task | combination | success (tuning 100-109) | success (report 1000-1009) | notes |
//! |---|---|---|---|---|
//! | peg-in-hole | im | 10/10 | 9/10 (was 7/10) | 9 without touching |
//! | peg-in-hole | im+oc | 8/10 | 9/10 (was 8/10) | 7 without touching |
//! | peg-in-hole | im+cs | 10/10 | 9/10 (was 8/10) | 9 without touching |
//! | peg-in-hole | **im+cs+oc** | 9/10 | **9/10** (was 8/10) | 8 without touching; target >= 9/10: met |
//! | peg-in-hole | oc | 1/10 | 2/10 (was 2/10) | straight line, hits the receptacle |
//! | obstacle | **im+cs** | 9/10 (was 4/10) | **6/10** (was 2/10) | cs precision 1.0, moment match; target >= 9/10: **not met** on the report seeds |
//! | obstacle | im | 0/10 | 0/10 (was 0/10) | peak 0.81 rad/s |
//! | obstacle | cs | 0/10 | 0/10 (was 0/10) | peak 0.92 rad/s |
//! | obstacle | gmr | 0/10 | 0/10 (was 1/10) | peak 2.46 rad/s, collides |
//!
//! Wiping (5 episodes; none wipes 90 % of the circle, so 0/5 success throughout; force = mean
//! normal force over the last 10 s with zeros / over the samples pressing >= 3 N; demonstrated
//! 9.94 N):
//!
//! | combination | tuning 100-104 | report 1000-1004 | before (report) |
//! |---|---|---|---|
//! | im | 5.39 / 25.85 N | 5.36 / 10.17 N | 5.36 N; flails (peak command 119-190 N) |
//! | cs | 0.00 N, never presses | 0.00 N, never presses | 0.00 N (as in the paper) |
//! | **im+cs** | **6.90 / 8.02 N** | **4.77 / 8.72 N** | 1.40 / 4.77 N |
//!
//! The im+cs normal force while pressing is now close to the demonstrated one (8.0-8.7 N vs 9.9 N,
//! was 4.3-4.8 N) and steadier than im's; it still presses only part of the time on some seeds
//! (seed 1000: 0 % of the last 10 s) and does not wipe the circle (0-28 %): **the wiping target
//! (wiping the board) is not met**.
//!
//! Rest-free demonstrations (hypothesis (a) of the previous diagnosis, confirmed): with the old
//! min-jerk chain the tip stopped at the obstacle via-point and pre-grasp (and the peg's point
//! above the rim), fixed points of the learned time-independent policy. With velocity-continuous
//! via-paths (quintic Hermite segments, Steffen's monotone knot velocities; all demonstrations of
//! data seed 1 still succeed, 1 of 13 obstacle ones at the second attempt) the obstacle tuning
//! result rose from 4/10 to 9/10 after re-tuning cs's precision scale (tuning seeds, moment match /
//! mixture: 0.2: 1/2, 0.3: 2/2, 0.5: 5/5, 0.7: 7/8, 0.85: 8/8, 1.0: 9/9, 1.2: 7/7, 1.5: 3/2); the
//! two fusions tie at 1.0, so the paper's moment match is the default again. The report seeds
//! give 6/10: 2 collisions with `obstacle1` within 2-5 s (as before, cs pulling straight to its
//! target), 1 collision of the peg with the grasp object 6 cm from the goal, 1 time-out 3.5 cm
//! from the goal; the sharp optimum in the scale (8/10 at 0.85, 3/10 at 1.5) suggests the result
//! is fragile. The failures on the tuning seeds before the re-tune (scale 0.5) were time-outs
//! 1.3-1.6 cm from the goal: cs too weak to close the last centimetre. The bullets below are the
//! diagnosis on the old demonstrations.
//!
//! Obstacle diagnosis on the old demonstrations (example `obstacle_diag`, data seed 0; tuning seeds 100-109):
//!
//! - Multimodality (hypothesis 1) is **not** the cause: every far demonstration passes the pillars
//!   on the base's side (the demonstrator's via-point), the imitation conditional's largest
//!   responsibility is 1.00 at the 10 evaluation starts and 0.67-1.00 along the demonstrations
//!   (spread of the component means at most 0.09 rad/s). Restricting the conservative target `x*`
//!   to the dominant component changed `x*` by 0.000 rad at every start (one component has all
//!   the responsibility): not kept. The product over mixtures ([`Fusion::MixtureMode`]) is the
//!   same as the moment match at cs scale 1 (0/10) and at 0.3 (2/10), better at 0.5 on the tuning
//!   seeds (4/10 vs 1/10) but not on the report seeds (2/10 vs 3/10): noise-level, kept as the
//!   obstacle default (chosen on the tuning seeds).
//! - The conservative target is the dominant component's mean, 0.77-1.63 rad from the start
//!   (the nearest demonstrated state is 0.26-0.45 rad away): at full precision cs pulls along a
//!   joint-space line that puts the hand into `obstacle1` within 2-3 s. Its precision scale is
//!   the main lever (0.5 then, 1.0 now; tuning seeds, moment / mixture:
//!   1: 0/0, 0.7: -/0, 0.5: 1/4, 0.4: -/2, 0.3: 2/2, 0.2: 1/3, 0.1: 1/0, 0.05: 0/0).
//! - Stalling at rest (hypothesis 2) is confirmed, at the via-points rather than the start: the
//!   demonstrator's min-jerk segments stop at the via-point and at the pre-grasp (14-20 % of the
//!   far demonstrations' samples are below 0.05 rad/s). The imitation mean at the starts is
//!   0.08-0.10 rad/s (so it does leave), but below cs scale 0.5 the episodes time out at the
//!   pre-grasp (tip 6-9 cm above the target, the rest point of all 13 demonstrations), and with
//!   im+cs at scale 1 from a demonstration's own start (demo 2) the arm stops 0.39 m from the goal
//!   at the via-point where im (0.18 rad/s, precision trace 3.8e4) and cs (1.45 rad/s, 1.1e4)
//!   cancel.
//! - Coverage (hypothesis 3) is not the only cause: from the 8 far demonstrations' **own** start
//!   postures im+cs (scale 1) succeeds 2/8, im 2/8, cs 0/8; the imitation policy is also
//!   overconfident off the data (its precision trace 3.8e4 at 0.15 rad from the nearest
//!   demonstrated state vs 9e4 on it: the Student-t dof are large, so its scale hardly grows).
//!
//! Wiping diagnosis (hypothesis 4, confirmed; example `obstacle_diag` with `DIAG_WIPE=1`, seed
//! 100): on the board the imitation expert's precision along z is 0.020-0.034 N⁻² (σ ≈ 6 N) and
//! cs's 0.10 (R_zz = 0.088, the demonstrated commands' σ ≈ 3.4 N): cs dominates the normal
//! force 3-5x and its mean is +1.1 to +1.5 N (up), so the product presses 0.6-2.8 N. The imitation
//! means flip between modes of the cyclic and recovery demonstrations (Fx, Fy between -10 and
//! +11 N). The mixture fusion does not help (3 tuning episodes: 1.56 N vs 2.14 N moment matched).
//! Addressed (the force, not the wiping) by [`WIPING_CS_NORMAL_COST_SCALE`] = 0.01: cs's control cost along the board's normal only
//! (`R <- D R D`, `D = diag(1, 1, 0.1)`), so its precision floor along `F_z` (0.0009 N⁻²) is far
//! below im's and im sets the normal force while cs keeps x-y (the paper: "the imitation policy
//! (is) used perpendicularly to the board while using the conservative policy along the other
//! directions"). Its dynamics model is fitted off the board along `z` and does not know that the
//! board holds the tip, so its opinion on `F_z` in contact is uninformed. Tuning seeds 100-104,
//! im+cs mean force over the last 10 s: z scale 1: 2.00 N, 0.3: 3.95 N, 0.1: 5.59 N, 0.03: 6.56 N,
//! 0.01: 6.90 N (saturating). Scaling all of R instead (`LFD_R_SCALE`, 3 episodes) is erratic:
//! 0.1 gives 0.2 / 10.2 / 0.0 N (cs loses x-y too and the tip leaves the board), 0.03 0.8 N.
//!
//! The obstacle failures are collisions with the pillars (`obstacle1`) within 2-3 s when cs pulls
//! straight to the nearest demonstrated joint states, or self-collisions / time-outs after im
//! drifts; the evaluation starts are 0.26-0.45 rad (nearest demonstrated sample) from the 8 far
//! demonstrations. Tried: K in {5, 20, 30}, kappa0 and cov prior scale in {1, 0.01, 0.001}, the cs
//! control cost scale in {0.01, 0.1, 1, 10}: at most 1/4 on the tuning seeds.
//!
//! Pixel Jacobian: relative Frobenius error of `CalibrationModel::jacobian` against the cameras'
//! projection Jacobian (central differences of `CameraModel::project` of the peg's point) at 10
//! start-region postures: mean 0.108, worst 0.143 (test tolerance 0.15). The calibration motion
//! covers a few centimetres; the start region 20 x 20 x 13 cm, so most of the error is
//! extrapolation of the single linear component (perspective).
//!
//! Step time (bench `step`, in closed-loop episodes, this 2-core shared machine): obstacle im+cs
//! p50 12 us, p99 57 us; peg im+cs+oc (re-linearisation, the discounted cs with `set_dynamics`,
//! the OC re-solve) p50 29 us, p99 197 us; wiping im+cs p50 47 us, p99 4.2 ms (the 6-D doubling
//! with the fitted dynamics; the max of every task is about 12 ms, scheduling on the loaded
//! machine).
//!
//! Wiping dynamics fit (data seed 0, [`PointMassFit`]): mass 6.9 / 4.9 / 5.0 kg, damping 42.8 /
//! 40.5 / 12.1 N s/m (x / y / z; the board's friction is absorbed into the x-y damping), RMS
//! residual 0.21 / 0.10 / 0.10 m/s² against accelerations of RMS 0.26 / 0.16 / 0.15 m/s² (3371,
//! 3371 and 513 samples: z only off the board): a crude model, especially along x.

mod controller;
mod error;
mod model;
mod pixel;
mod recipe;
mod wiping;

pub use controller::{
    CS_CONTROL_COST_SCALE, OBSTACLE_CS_PRECISION_SCALE, PEG_CS_PRECISION_SCALE,
    WIPING_CS_NORMAL_COST_SCALE, default_fusion, default_precision_scale,
};
pub use controller::{Controller, Fusion};
pub use error::{Result, TaskError};
pub use pixel::{OC_CONTROL_COST_SCALE, PIXEL_CS_DISCOUNT};
pub use wiping::PointMassFit;

use std::fmt;
use std::path::Path;
use std::str::FromStr;

use lfd_data::{Dataset, FileKind};
use nalgebra::DMatrix;
use policy::{BayesianGmm, Gaussian, Gmm};
use serde::{Deserialize, Serialize};

/// The paper's three experiments.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Task {
    /// Obstacle navigation in joint space (paper Sec. V-A): x = q (7, rad), u = dq (7, rad/s).
    Obstacle,
    /// Vision-based peg-in-hole (Sec. V-B): x = `[du1, dv1, du2, dv2]` (px), u = tip velocity
    /// (3, m/s), orientation held.
    PegInHole,
    /// Force-based board wiping (Sec. V-C): x = `[x_ee; v_ee]` (6, m and m/s), u = tip force
    /// (3, N).
    Wiping,
}

impl Task {
    /// Every task.
    pub const ALL: [Task; 3] = [Task::Obstacle, Task::PegInHole, Task::Wiping];

    /// The name used in files, keys and on the command line: `obstacle`, `peg_in_hole`,
    /// `wiping` ([`FromStr`] also accepts `peg-in-hole`).
    pub fn name(self) -> &'static str {
        match self {
            Task::Obstacle => "obstacle",
            Task::PegInHole => "peg_in_hole",
            Task::Wiping => "wiping",
        }
    }

    /// Length of the state x.
    pub fn state_dim(self) -> usize {
        match self {
            Task::Obstacle => 7,
            Task::PegInHole => 4,
            Task::Wiping => 6,
        }
    }

    /// Length of the command u.
    pub fn command_dim(self) -> usize {
        match self {
            Task::Obstacle => 7,
            Task::PegInHole | Task::Wiping => 3,
        }
    }

    /// The experts this task can fuse.
    pub fn experts(self) -> &'static [ExpertKind] {
        match self {
            Task::Obstacle => &[
                ExpertKind::Imitation,
                ExpertKind::Conservative,
                ExpertKind::Gmr,
            ],
            Task::PegInHole => &[
                ExpertKind::Imitation,
                ExpertKind::Conservative,
                ExpertKind::OptimalControl,
            ],
            Task::Wiping => &[ExpertKind::Imitation, ExpertKind::Conservative],
        }
    }

    /// The combination a task runs by default (`im+cs` for obstacle and wiping, `im+cs+oc`
    /// for peg-in-hole).
    pub fn default_combination(self) -> Combination {
        match self {
            Task::PegInHole => Combination(vec![
                ExpertKind::Imitation,
                ExpertKind::Conservative,
                ExpertKind::OptimalControl,
            ]),
            _ => Combination(vec![ExpertKind::Imitation, ExpertKind::Conservative]),
        }
    }
}

impl fmt::Display for Task {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Task {
    type Err = TaskError;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "obstacle" => Ok(Task::Obstacle),
            "peg_in_hole" | "peg-in-hole" => Ok(Task::PegInHole),
            "wiping" => Ok(Task::Wiping),
            other => Err(TaskError::Parse(format!(
                "unknown task `{other}`: expected obstacle, peg-in-hole or wiping"
            ))),
        }
    }
}

/// One expert of a fused policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ExpertKind {
    /// `im`: the BGMM conditional p(u | x) (moment matched).
    Imitation,
    /// `cs`: the conservative policy (LQR on a local quadratic of -log p(x)).
    Conservative,
    /// `oc`: the optimal-control policy (LQT to the demonstrations' final-state Gaussian).
    OptimalControl,
    /// `gmr`: the non-Bayesian GMM + GMR policy (the paper's comparison).
    Gmr,
}

impl ExpertKind {
    /// The short name: `im`, `cs`, `oc`, `gmr`.
    pub fn short(self) -> &'static str {
        match self {
            ExpertKind::Imitation => "im",
            ExpertKind::Conservative => "cs",
            ExpertKind::OptimalControl => "oc",
            ExpertKind::Gmr => "gmr",
        }
    }
}

/// Which experts are fused, in the order they are named (`im+cs+oc`): at least one, none twice.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct Combination(Vec<ExpertKind>);

impl Combination {
    /// The experts, in order.
    pub fn experts(&self) -> &[ExpertKind] {
        &self.0
    }

    /// Errors unless every expert is one `task` can fuse ([`Task::experts`]).
    pub fn check_for(&self, task: Task) -> Result<()> {
        match self.0.iter().find(|e| !task.experts().contains(e)) {
            None => Ok(()),
            Some(e) => Err(TaskError::Parse(format!(
                "expert `{}` is not available for {task}: it has {}",
                e.short(),
                task.experts()
                    .iter()
                    .map(|e| e.short())
                    .collect::<Vec<_>>()
                    .join(", ")
            ))),
        }
    }
}

impl fmt::Display for Combination {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let names: Vec<&str> = self.0.iter().map(|e| e.short()).collect();
        f.write_str(&names.join("+"))
    }
}

impl FromStr for Combination {
    type Err = TaskError;
    fn from_str(s: &str) -> Result<Self> {
        let mut out = Vec::new();
        for part in s.split('+') {
            let e = match part.trim() {
                "im" => ExpertKind::Imitation,
                "cs" => ExpertKind::Conservative,
                "oc" => ExpertKind::OptimalControl,
                "gmr" => ExpertKind::Gmr,
                other => {
                    return Err(TaskError::Parse(format!(
                        "unknown expert `{other}` in combination `{s}`: expected im, cs, oc or \
                         gmr joined by `+` (e.g. im+cs+oc)"
                    )));
                }
            };
            if out.contains(&e) {
                return Err(TaskError::Parse(format!(
                    "expert `{}` named twice in combination `{s}`",
                    e.short()
                )));
            }
            out.push(e);
        }
        Ok(Combination(out))
    }
}

impl TryFrom<String> for Combination {
    type Error = TaskError;
    fn try_from(s: String) -> Result<Self> {
        s.parse()
    }
}

impl From<Combination> for String {
    fn from(c: Combination) -> String {
        c.to_string()
    }
}

/// How one BGMM is fitted: components, priors, seed (the `policy::BgmmParams` a recipe sets).
/// Unknown fields are rejected when read from a file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FitRecipe {
    /// Number of components (an upper bound with the Dirichlet process).
    pub n_components: usize,
    /// `dirichlet_process` or `dirichlet_distribution`.
    pub weight_prior: String,
    /// Weight concentration alpha0.
    pub alpha0: f64,
    /// Mean precision prior kappa0.
    pub kappa0: f64,
    /// Wishart degrees of freedom nu0, as an offset above the dimension (nu0 = d + offset).
    pub nu0_offset: f64,
    /// The covariance prior as a multiple of the data's covariance.
    pub cov_prior_scale: f64,
    /// Regularisation added to each scatter's diagonal.
    pub reg_covar: f64,
    /// Seed of the initialisation.
    pub seed: u64,
}

/// How a task's models are fitted (see [`Recipe::default_for`] for the chosen values and the
/// evidence behind them). Unknown fields are rejected when read from a file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Recipe {
    /// The task.
    pub task: Task,
    /// The imitation BGMM on `[x, u]`.
    pub imitation: FitRecipe,
    /// Peg-in-hole: the calibration BGMM on `[x_ee, p1, p2]`.
    pub calibration: Option<FitRecipe>,
}

impl Recipe {
    /// The recipe of `task` (the values and the evidence are in the docs of each task).
    pub fn default_for(task: Task) -> Self {
        recipe::default_for(task)
    }
}

/// What [`train`] and [`CalibrationModel::fit`] report while they run.
#[derive(Debug, Clone, PartialEq)]
pub struct Progress {
    /// The stage, e.g. `imitation bgmm`, `gmr`, `final state`.
    pub stage: String,
    /// Work done so far in this stage (e.g. VI iterations or fits).
    pub done: u64,
    /// Work of the stage in total (an upper bound when it may stop early).
    pub total: u64,
    /// Free text (e.g. the lower bound).
    pub message: String,
}

/// The peg-in-hole camera model: a BGMM of `p(x_ee, p1, p2)` (7-D: tip position in metres,
/// then the peg's absolute pixel position `[u1, v1, u2, v2]` in the two cameras), fitted on
/// random motion (`robot_sim::demos::peg::jacobian_motion`), whose conditional mean
/// `E[p | x_ee]` gives the pixel Jacobian `J(x_ee) = dE[p | x_ee]/dx_ee` (4x3, px per metre).
///
/// While the hole stands still, the Jacobian of the peg's absolute pixels is also that of the
/// task state, the displacement `[du1, dv1, du2, dv2]` = peg minus hole: the hole's pixels do
/// not depend on `x_ee`. With the orientation held, the peg's tracked point moves one to one
/// with the tip, so `J` is the cameras' projection Jacobian at the peg's point.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CalibrationModel {
    /// The fitted BGMM over `[x, y, z, u1, v1, u2, v2]`.
    pub bgmm: BayesianGmm,
    /// The recipe it was fitted with.
    pub recipe: FitRecipe,
    /// Samples it was fitted on.
    pub n_samples: usize,
    /// Version, from 1, set by the learner when it writes the model; 0: not versioned.
    #[serde(default)]
    pub version: u64,
}

impl CalibrationModel {
    /// Fits the model on a dataset whose states are `[x, y, z, u1, v1, u2, v2]` (commands
    /// ignored); samples with a non-finite value are skipped.
    pub fn fit(
        dataset: &Dataset,
        recipe: &FitRecipe,
        progress: &mut dyn FnMut(&Progress),
    ) -> Result<Self> {
        model::fit_calibration(dataset, recipe, progress)
    }

    /// `E[p | x_ee]` (4, px).
    pub fn predict_pixels(&self, x_ee: &[f64; 3]) -> Result<[f64; 4]> {
        let (p, _) = model::calibration_at(&self.bgmm, x_ee)?;
        Ok(p)
    }

    /// The pixel Jacobian `dE[p | x_ee]/dx_ee` at `x_ee` (4x3, px/m).
    pub fn jacobian(&self, x_ee: &[f64; 3]) -> Result<DMatrix<f64>> {
        let (_, j) = model::calibration_at(&self.bgmm, x_ee)?;
        Ok(j)
    }

    /// Writes the model through `lfd_data`'s codec, atomically.
    pub fn save(&self, path: &Path) -> Result<()> {
        Ok(lfd_data::write_atomic(path, &self.to_bytes()?)?)
    }

    /// Reads a model written by [`CalibrationModel::save`]; errors name the file.
    pub fn load(path: &Path) -> Result<Self> {
        Self::from_bytes(&lfd_data::read_file(path)?, &path.display().to_string())
    }

    /// The file bytes [`CalibrationModel::save`] writes (for publishing on the bus).
    pub fn to_bytes(&self) -> Result<Vec<u8>> {
        Ok(lfd_data::encode_file(FileKind::CalibrationModel, self))
    }

    /// Decodes [`CalibrationModel::to_bytes`]; `name` goes into errors.
    pub fn from_bytes(bytes: &[u8], name: &str) -> Result<Self> {
        let m: Self = lfd_data::decode_file(FileKind::CalibrationModel, bytes, name)?;
        model::check_calibration(&m, name)?;
        Ok(m)
    }
}

/// Everything the policy of one task needs, fitted by [`train`].
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TaskModel {
    /// The task.
    pub task: Task,
    /// The recipe it was trained with.
    pub recipe: Recipe,
    /// The imitation BGMM over `[x, u]` (state columns first).
    pub imitation: BayesianGmm,
    /// Obstacle: the EM GMM over `[x, u]` of the GMR comparison.
    pub gmr: Option<Gmm>,
    /// Peg-in-hole: the Gaussian of the demonstrations' final states (the OC target).
    pub final_state: Option<Gaussian>,
    /// The control period the model was trained for (seconds; the datasets' sample period).
    pub dt_secs: f64,
    /// Peg-in-hole: the OC horizon, the longest demonstration (steps).
    pub horizon_steps: usize,
    /// The control cost R of the OC and conservative policies (`command_dim` square).
    pub control_cost: DMatrix<f64>,
    /// Names of the datasets it was trained on, with their demonstration counts and pixel
    /// sources (provenance).
    pub trained_on: Vec<String>,
    /// Wiping: the point-mass dynamics of the tip fitted on the demonstrations (the
    /// conservative policy's model). Absent in files of the other tasks.
    #[serde(default)]
    pub wiping_dynamics: Option<PointMassFit>,
    /// Version, from 1, set by the learner when it writes the model; 0: not versioned.
    #[serde(default)]
    pub version: u64,
}

impl TaskModel {
    /// Writes the model through `lfd_data`'s codec, atomically.
    pub fn save(&self, path: &Path) -> Result<()> {
        Ok(lfd_data::write_atomic(path, &self.to_bytes()?)?)
    }

    /// Reads a model written by [`TaskModel::save`]; errors name the file.
    pub fn load(path: &Path) -> Result<Self> {
        Self::from_bytes(&lfd_data::read_file(path)?, &path.display().to_string())
    }

    /// The file bytes [`TaskModel::save`] writes (for publishing on the bus).
    pub fn to_bytes(&self) -> Result<Vec<u8>> {
        Ok(lfd_data::encode_file(FileKind::TaskModel, self))
    }

    /// Decodes [`TaskModel::to_bytes`]; `name` goes into errors.
    pub fn from_bytes(bytes: &[u8], name: &str) -> Result<Self> {
        let m: Self = lfd_data::decode_file(FileKind::TaskModel, bytes, name)?;
        model::check_task_model(&m, name)?;
        Ok(m)
    }
}

/// Fits `recipe.task`'s models from its demonstration datasets (states and commands as the
/// task defines them, [`Task::state_dim`] and [`Task::command_dim`] columns).
pub fn train(
    datasets: &[Dataset],
    recipe: &Recipe,
    progress: &mut dyn FnMut(&Progress),
) -> Result<TaskModel> {
    model::train(datasets, recipe, progress)
}

/// What the controller sees at one control step: the robot's state as a driver reports it,
/// plus the pixel state for peg-in-hole. Each task takes what it needs.
#[derive(Debug, Clone, PartialEq)]
pub struct Observation {
    /// Time since the episode started (seconds, the simulation or robot clock).
    pub t_secs: f64,
    /// Joint positions (rad).
    pub q_rad: [f64; 7],
    /// Tip position, world frame (m).
    pub ee_pos_metres: [f64; 3],
    /// Tip linear velocity, world frame (m/s).
    pub ee_vel_metres_per_sec: [f64; 3],
    /// Peg-in-hole: `[du1, dv1, du2, dv2]` (px), `None` when the tracker has no value.
    pub pixels: Option<[f64; 4]>,
}

/// One control step's answer: the fused command distribution and each expert's.
#[derive(Debug, Clone)]
pub struct Step {
    /// The product of the experts (its mean is the command).
    pub fused: Gaussian,
    /// Each expert's Gaussian, in the combination's order.
    pub experts: Vec<(ExpertKind, Gaussian)>,
}
