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
//! - [`outcome`]: each task's verdict (success and failure criteria) on an episode's measured
//!   state, which the simulator's judge and the evaluation share;
//! - [`Controller`]: the fused policy of one task and combination, stepped once per robot
//!   state with an [`Observation`]; it keeps the episode's time and re-linearises the
//!   peg-in-hole dynamics at every step.
//!
//! The experts per task: obstacle `im` (BGMM conditional), `cs` (`ConservativePolicy` on the
//! marginal over `q`, `A = I`, `B = dt I`), `gmr` (EM GMM + GMR); peg-in-hole `im`, `cs` (in
//! pixel space with `B = dt J(x_ee)`, discounted, see `pixel`), `oc` (final-state LQT re-solved
//! over the remaining horizon at every step, closed form); wiping `im`, `cs` (on the
//! point-mass dynamics fitted by least squares, [`PointMassFit`], with the board holding the
//! tip while it is on it, its cost re-built along a 1 s plan).
//!
//! The recipes, the evidence behind them and the closed-loop results follow (the crate's
//! `README.md`, included here so that they are written once).
//!
#![doc = include_str!("../README.md")]

mod controller;
mod error;
mod model;
pub mod outcome;
mod pixel;
mod recipe;
mod wiping;

pub use controller::{
    CS_CONTROL_COST_SCALE, OBSTACLE_CS_PRECISION_SCALE, PEG_CS_PRECISION_SCALE,
    WIPING_CS_HORIZON_SECS, WIPING_CS_RELINEARISATIONS, default_fusion, default_precision_scale,
};
pub use controller::{ConservativeOptions, Controller, Fusion};
pub use error::{Result, TaskError};
pub use model::correlation_time_samples;
pub use pixel::{OC_CONTROL_COST_SCALE, PIXEL_CS_DISCOUNT};
pub use recipe::COMMAND_PRIOR_SCALE;
pub use wiping::{DEMONSTRATED_FORCE_AFTER_SECS, PointMassFit, demonstrated_normal_force};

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

    /// The names (with units) of the state x's components, as datasets name their columns:
    /// obstacle `q1_rad` ... `q7_rad`; peg-in-hole `cam1_du_px`, `cam1_dv_px`, `cam2_du_px`,
    /// `cam2_dv_px` (the peg's pixel position minus the hole's, per camera); wiping
    /// `x_metres`, `y_metres`, `z_metres`, `vx_metres_per_sec`, ... (tip position and
    /// velocity, world frame).
    pub fn state_columns(self) -> &'static [&'static str] {
        match self {
            Task::Obstacle => &[
                "q1_rad", "q2_rad", "q3_rad", "q4_rad", "q5_rad", "q6_rad", "q7_rad",
            ],
            Task::PegInHole => &["cam1_du_px", "cam1_dv_px", "cam2_du_px", "cam2_dv_px"],
            Task::Wiping => &[
                "x_metres",
                "y_metres",
                "z_metres",
                "vx_metres_per_sec",
                "vy_metres_per_sec",
                "vz_metres_per_sec",
            ],
        }
    }

    /// The names (with units) of the command u's components: obstacle joint velocities
    /// `dq1_rad_per_sec` ...; peg-in-hole the tip velocity `vx_metres_per_sec` ...; wiping
    /// the tip force `fx_newtons`, `fy_newtons`, `fz_newtons`.
    pub fn command_columns(self) -> &'static [&'static str] {
        match self {
            Task::Obstacle => &[
                "dq1_rad_per_sec",
                "dq2_rad_per_sec",
                "dq3_rad_per_sec",
                "dq4_rad_per_sec",
                "dq5_rad_per_sec",
                "dq6_rad_per_sec",
                "dq7_rad_per_sec",
            ],
            Task::PegInHole => &[
                "vx_metres_per_sec",
                "vy_metres_per_sec",
                "vz_metres_per_sec",
            ],
            Task::Wiping => &["fx_newtons", "fy_newtons", "fz_newtons"],
        }
    }

    /// The task state x of an observation, in the order of [`Task::state_columns`]
    /// (`None` for peg-in-hole without a pixel state). The one definition used by the
    /// controller, the learner's recording and the simulator's demonstrators.
    pub fn state_of(self, obs: &Observation) -> Option<Vec<f64>> {
        match self {
            Task::Obstacle => Some(obs.q_rad.to_vec()),
            Task::PegInHole => obs.pixels.map(|p| p.to_vec()),
            Task::Wiping => Some(
                obs.ee_pos_metres
                    .iter()
                    .chain(&obs.ee_vel_metres_per_sec)
                    .copied()
                    .collect(),
            ),
        }
    }

    /// An empty dataset of this task, named [`Task::name`], with its state and command
    /// columns; `pixel_source` says where a peg-in-hole dataset's pixels come from.
    pub fn empty_dataset(self, pixel_source: Option<lfd_data::PixelSource>) -> Dataset {
        Dataset::new(
            self.name(),
            pixel_source,
            self.state_columns(),
            self.command_columns(),
        )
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
    /// The covariance prior as a multiple of the data's covariance (of its state and command
    /// blocks apart with [`CovPriorForm::BlockDiagonal`]).
    pub cov_prior_scale: f64,
    /// Regularisation added to each scatter's diagonal.
    pub reg_covar: f64,
    /// Seed of the initialisation.
    pub seed: u64,
    /// The shape of the covariance prior `T0` (absent in older files: the data's covariance).
    #[serde(default)]
    pub cov_prior_form: CovPriorForm,
    /// With [`CovPriorForm::BlockDiagonal`], the command block of `T0` is further multiplied by
    /// this (1 in older files).
    #[serde(default = "one")]
    pub command_prior_scale: f64,
    /// How many observations each sample counts for (absent in older files: every sample).
    #[serde(default)]
    pub sample_weight: SampleWeight,
}

fn one() -> f64 {
    1.0
}

impl FitRecipe {
    /// The checked BGMM parameters this recipe fits the rows of `data` with: the covariance
    /// prior built from `data` as [`FitRecipe::cov_prior_form`] says (the first `split`
    /// columns are the state), each row counting for `sample_weight` observations (what
    /// [`SampleWeight`] resolves to for a dataset). [`train`] fits with exactly these.
    pub fn bgmm_params(
        &self,
        data: &DMatrix<f64>,
        split: usize,
        sample_weight: f64,
    ) -> Result<policy::bgmm::ValidBgmmParams> {
        recipe::bgmm_params(data, self, split, sample_weight)
    }
}

/// The shape of a recipe's covariance prior `T0` (the Wishart matrix added to every
/// component's scatter; paper Sec. III-A, `T`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CovPriorForm {
    /// `cov_prior_scale` times the covariance of the rows `[x, u]`, state-command coupling
    /// included: the prior component's conditional then carries the data's global linear
    /// regression of `u` on `x`.
    #[default]
    DataCovariance,
    /// `cov_prior_scale` times `blockdiag(cov x, command_prior_scale cov u)`: no state-command
    /// coupling in the prior (the authors' notebooks set that block to 0), so a component
    /// with few observations, and the Dirichlet process's prior component, predict the
    /// command without regressing it on the state: far from the data the conditional is the
    /// broad prior over commands and the imitation policy's precision collapses.
    BlockDiagonal,
}

/// How many observations each sample of a demonstration counts for in the fit
/// (`policy::BgmmParams::sample_weight`).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SampleWeight {
    /// Every sample is an independent observation (weight 1).
    #[default]
    All,
    /// One over the demonstrations' correlation time in samples
    /// ([`correlation_time_samples`]): consecutive samples of a trajectory hold about one
    /// observation per correlation time, so the soft counts are the effective sample sizes
    /// and the posterior's certainty does not grow with the sampling rate.
    CorrelationTime,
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

/// Version of the code that turns a dataset and a recipe into a [`TaskModel`] (training, the
/// fits' parameters), recorded in every model ([`TaskModel::code_version`]) and bumped when
/// that code changes what a model is, so that a cached model made by older code is not taken
/// for a current one ([`TaskModel::made_with`]). 3: the wiping tip dynamics are fitted in free
/// space, the masses along the board from the immediate response ([`PointMassFit`]); 4: the
/// tip dynamics record the board's surface (`PointMassFit::surface_z_metres`).
pub const MODEL_CODE_VERSION: u32 = 4;

impl Recipe {
    /// The recipe of `task` (the values and the evidence are in the docs of each task).
    pub fn default_for(task: Task) -> Self {
        recipe::default_for(task)
    }

    /// Sets the fit seed of every BGMM of the recipe.
    pub fn with_seed(mut self, seed: u64) -> Self {
        self.imitation.seed = seed;
        if let Some(c) = self.calibration.as_mut() {
            c.seed = seed;
        }
        self
    }

    /// A short text that changes whenever the recipe or [`MODEL_CODE_VERSION`] does
    /// (`v{version}-{64-bit FNV-1a of the recipe, hex}`): names a recipe in messages, e.g.
    /// [`TaskModel::made_with`]'s.
    pub fn fingerprint(&self) -> String {
        let text = format!("{self:?}");
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        for b in text.bytes() {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
        format!("v{MODEL_CODE_VERSION}-{h:016x}")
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
    #[serde(deserialize_with = "policy::serde_matrix::deserialize")]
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
    /// The [`MODEL_CODE_VERSION`] of the code that trained it (0 in files made before it was
    /// recorded).
    #[serde(default)]
    pub code_version: u32,
}

impl TaskModel {
    /// Whether this model is what [`train`] would make with `recipe` today: the same recipe
    /// (seeds included) and [`MODEL_CODE_VERSION`]. `Err` says what differs.
    pub fn made_with(&self, recipe: &Recipe) -> std::result::Result<(), String> {
        if self.code_version != MODEL_CODE_VERSION {
            return Err(format!(
                "trained by model code version {} (now {MODEL_CODE_VERSION})",
                self.code_version
            ));
        }
        if &self.recipe != recipe {
            return Err(format!(
                "trained with another recipe ({}; now {})",
                self.recipe.fingerprint(),
                recipe.fingerprint()
            ));
        }
        Ok(())
    }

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
