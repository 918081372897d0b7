//! The fused policy of one task and combination ([`Controller`]).

use nalgebra::{DMatrix, DVector, Matrix3, Matrix4, Matrix4x3, Vector4};
use policy::{
    ConditionalWorkspace, Conditioner, ConservativePolicy, Gaussian, GaussianMixture, GmrPolicy,
    ImitationPolicy, LinearDynamics, MixturePolicy, Policy, StateCost, fuse,
};

use crate::pixel::{Law, OC_CONTROL_COST_SCALE, PIXEL_CS_DISCOUNT, final_state_lqt};
use crate::{
    CalibrationModel, Combination, ExpertKind, Observation, Result, Step, Task, TaskError,
    TaskModel,
};

/// The conservative expert's control cost is this times the task model's `control_cost`
/// (the inverse covariance of the demonstrated commands), per task: obstacle, peg-in-hole,
/// wiping. Its precision is at least this `R`, so the scale sets how much say it has where
/// the imitation policy is unsure.
pub const CS_CONTROL_COST_SCALE: [f64; 3] = [1.0, 1.0, 1.0];

/// Wiping: the conservative policy's receding horizon (seconds; see
/// [`ConservativeOptions::default_for`]): about one component's stretch of the circle at the
/// demonstrated speed (the turn takes 6.5-7.5 s over 7-8 components).
pub const WIPING_CS_HORIZON_SECS: f64 = 1.0;

/// Wiping: the passes re-building the conservative policy's state cost along its plan
/// (`policy::ConservativePolicy::with_relinearisation`).
pub const WIPING_CS_RELINEARISATIONS: usize = 3;

/// The default precision scale of each expert of `task` (see
/// [`Controller::set_precision_scale`]): 1 except where the closed-loop evidence of the crate
/// docs chose otherwise.
pub fn default_precision_scale(task: Task, expert: ExpertKind) -> f64 {
    match (task, expert) {
        (Task::PegInHole, ExpertKind::Conservative) => PEG_CS_PRECISION_SCALE,
        (Task::Obstacle, ExpertKind::Conservative) => OBSTACLE_CS_PRECISION_SCALE,
        _ => 1.0,
    }
}

/// Obstacle: the conservative expert's precision scale (see [`default_precision_scale`] and
/// the crate docs' evidence: with the authors' conservative policy and the mixture fusion,
/// im+cs reached 51 of 60 tuning episodes over three demonstration sets at 2 and at 3, 44 at
/// 1, 27 at 4 and 0 at 10, where the conservative expert holds the arm at a component's
/// centre).
pub const OBSTACLE_CS_PRECISION_SCALE: f64 = 2.0;

/// The default fusion of `task` (see [`Controller::set_fusion`]): [`Fusion::MomentMatch`]
/// (the paper's) for peg-in-hole and wiping; [`Fusion::MixtureMode`] for obstacle, where the
/// moment match let unused components at a few percent of responsibility (broad commands)
/// cut the imitation's precision along its own motion six-fold, and a conservative pull back
/// then stopped the arm (see the crate docs).
pub fn default_fusion(task: Task) -> Fusion {
    match task {
        Task::Obstacle => Fusion::MixtureMode,
        Task::PegInHole | Task::Wiping => Fusion::MomentMatch,
    }
}

/// Peg-in-hole: the conservative expert's precision scale (see [`default_precision_scale`]).
pub const PEG_CS_PRECISION_SCALE: f64 = 0.1;

/// How the conservative expert is built (see [`ConservativeOptions::default_for`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConservativeOptions {
    /// The state cost from the state density (`policy::StateCost`).
    pub state_cost: StateCost,
    /// `None`: the infinite-horizon LQR; `Some(secs)`: the finite-horizon LQT over that many
    /// seconds of the model's control period (a receding horizon re-solved at every step).
    pub horizon_secs: Option<f64>,
    /// With a finite horizon: the passes re-building the state cost along the planned rollout
    /// (`policy::ConservativePolicy::with_relinearisation`); 0: the cost at the current state.
    pub relinearisations: usize,
    /// Multiplies the model's `control_cost` (on top of [`CS_CONTROL_COST_SCALE`]).
    pub control_cost_scale: f64,
    /// `true`: the control cost is the inverse of the commands' variances alone,
    /// `diag(1 / var u_i)` (the authors' `inv(diag(cov u))`), not the inverse of their
    /// covariance: the latter is large along the directions in which the demonstrated
    /// commands hardly vary (correlated joints), which makes the expert sure there.
    pub diagonal_control_cost: bool,
    /// `true`: the state density keeps the Dirichlet process's prior component
    /// ([`ConservativePolicy::from_bgmm_with_prior`]); `false`: the fitted components only
    /// ([`ConservativePolicy::from_bgmm`], whose docs say why).
    pub prior_component: bool,
    /// Wiping: the control cost along the board's normal (`z`) is further scaled by this
    /// (`R <- D R D`, `D = diag(1, 1, sqrt(s))`); ignored by the other tasks.
    pub normal_cost_scale: f64,
    /// Wiping: while the tip is on the board the conservative policy plans with the board
    /// holding the tip's height (`PointMassFit::contact_dynamics`); ignored by the other
    /// tasks.
    pub contact_dynamics: bool,
}

impl ConservativeOptions {
    /// The defaults of `task`. Obstacle: the authors' conservative policy (pbdlib-python's
    /// `pop/` notebooks): the responsible components' weighted mean and covariance as the
    /// state cost ([`StateCost::Responsible`], weights >= 0.01), a 0.5 s receding horizon
    /// (their 10 steps at 20 Hz) and `R = inv(8 diag(var u))`. Peg-in-hole: the
    /// infinite-horizon LQR on the majoriser of `-log p(x)` with `R = (cov u)⁻¹`. Wiping: the
    /// responsible components' cost with the responsibilities on the tip's position (the
    /// velocity target is that of the components owning the position), re-built along the
    /// plan of a [`WIPING_CS_HORIZON_SECS`] receding horizon
    /// ([`WIPING_CS_RELINEARISATIONS`] passes, so the plan follows the components round the
    /// circle), `R = inv(diag(var u))`, and on the board the board holding the tip
    /// ([`ConservativeOptions::contact_dynamics`]): the crate docs give the evidence.
    pub fn default_for(task: Task) -> Self {
        match task {
            Task::Obstacle => ConservativeOptions {
                state_cost: StateCost::Responsible {
                    min_weight: 0.01,
                    marginal_dims: None,
                },
                horizon_secs: Some(0.5),
                relinearisations: 0,
                control_cost_scale: 1.0 / 8.0,
                diagonal_control_cost: true,
                prior_component: false,
                normal_cost_scale: 1.0,
                contact_dynamics: false,
            },
            Task::PegInHole => ConservativeOptions {
                state_cost: StateCost::Majoriser,
                horizon_secs: None,
                relinearisations: 0,
                control_cost_scale: 1.0,
                diagonal_control_cost: false,
                prior_component: false,
                normal_cost_scale: 1.0,
                contact_dynamics: false,
            },
            Task::Wiping => ConservativeOptions {
                state_cost: StateCost::Responsible {
                    min_weight: 0.01,
                    marginal_dims: Some(3),
                },
                horizon_secs: Some(WIPING_CS_HORIZON_SECS),
                relinearisations: WIPING_CS_RELINEARISATIONS,
                control_cost_scale: 1.0,
                diagonal_control_cost: true,
                prior_component: false,
                normal_cost_scale: 1.0,
                contact_dynamics: true,
            },
        }
    }

    /// The conservative policy on the state density of `model` (with or without the prior
    /// component, [`ConservativeOptions::prior_component`]), before [`Self::apply`].
    fn policy(
        &self,
        model: &policy::BayesianGmm,
        state_dims: &[usize],
        dynamics: LinearDynamics,
        r: DMatrix<f64>,
    ) -> Result<ConservativePolicy> {
        Ok(if self.prior_component {
            ConservativePolicy::from_bgmm_with_prior(model, state_dims, dynamics, r)?
        } else {
            ConservativePolicy::from_bgmm(model, state_dims, dynamics, r)?
        })
    }

    /// Applies the state cost and the horizon to a policy built with the control period
    /// `dt_secs`.
    fn apply(&self, cs: ConservativePolicy, dt_secs: f64) -> Result<ConservativePolicy> {
        let cs = cs.with_state_cost(self.state_cost)?;
        Ok(match self.horizon_secs {
            Some(h) => cs.with_horizon(((h / dt_secs).round() as usize).max(1))?,
            None => cs,
        }
        .with_relinearisation(self.relinearisations)?)
    }
}

fn cs_scale(task: Task) -> f64 {
    match task {
        Task::Obstacle => CS_CONTROL_COST_SCALE[0],
        Task::PegInHole => CS_CONTROL_COST_SCALE[1],
        Task::Wiping => CS_CONTROL_COST_SCALE[2],
    }
}

/// How [`Controller::step`] fuses the experts' command distributions (paper Sec. IV, "Product
/// of policy distributions").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Fusion {
    /// Every expert as one Gaussian (the imitation conditional moment matched), fused by the
    /// product of eq. `pog`: the paper's experiments.
    #[default]
    MomentMatch,
    /// The imitation conditional as a mixture of Gaussians (one per cluster, moment matched
    /// each), its product with the other experts' Gaussian product a mixture again (Gales &
    /// Airey 2006); the command distribution is the product's most probable component. The
    /// other experts and the tasks without a mixture imitation expert are unchanged.
    MixtureMode,
}

/// The experts of each task, all built once (a combination picks among them).
#[derive(Debug)]
enum Experts {
    Obstacle {
        im: ImitationPolicy,
        cs: ConservativePolicy,
        gmr: GmrPolicy,
    },
    Peg(Box<PegExperts>),
    Wiping {
        im: ImitationPolicy,
        /// The conservative policy planning with the tip in free space.
        cs: ConservativePolicy,
        /// With [`ConservativeOptions::contact_dynamics`]: the same planning with the tip on
        /// the board (`PointMassFit::contact_dynamics`), used while the tip is on it.
        cs_contact: Option<Box<ConservativePolicy>>,
        fit: crate::PointMassFit,
    },
}

/// Peg-in-hole's experts and the calibration they re-linearise with.
#[derive(Debug)]
struct PegExperts {
    im: ImitationPolicy,
    /// The discounted conservative policy; its dynamics are replaced at every step.
    cs: ConservativePolicy,
    calibration: Conditioner,
    workspace: ConditionalWorkspace,
    r_oc: Matrix3<f64>,
    r_oc_inv: Matrix3<f64>,
    final_mean: Vector4<f64>,
    final_cov: Matrix4<f64>,
    horizon_steps: usize,
}

/// The fused policy of one task and combination. Not `Clone`: one per control loop.
///
/// At each [`Controller::step`] every expert of the combination gives a Gaussian over the
/// command and they are fused by the product of experts (paper eq. `pog`). The episode's time
/// step, which only the peg-in-hole OC expert uses, is `t = round((t_secs - t_0) / dt)` with
/// `t_0` the `t_secs` of the first step after [`Controller::new`] or [`Controller::reset`]
/// (an episode whose clock starts at 0 gives `t = t_secs / dt`).
#[derive(Debug)]
pub struct Controller {
    task: Task,
    combination: Combination,
    dt_secs: f64,
    experts: Experts,
    episode_start_secs: Option<f64>,
    /// Precision scale per expert, in [`ExpertKind`] order (im, cs, oc, gmr).
    precision_scale: [f64; 4],
    fusion: Fusion,
}

fn expert_index(e: ExpertKind) -> usize {
    match e {
        ExpertKind::Imitation => 0,
        ExpertKind::Conservative => 1,
        ExpertKind::OptimalControl => 2,
        ExpertKind::Gmr => 3,
    }
}

fn to_matrix3(m: &DMatrix<f64>) -> Matrix3<f64> {
    Matrix3::from_fn(|i, j| m[(i, j)])
}

fn inverse3(m: &Matrix3<f64>, what: &str) -> Result<Matrix3<f64>> {
    m.cholesky()
        .map(|c| c.inverse())
        .ok_or_else(|| TaskError::Model(format!("{what} is not positive definite")))
}

impl Controller {
    /// Builds the experts of `combination` from `model` (and, for peg-in-hole, `calibration`,
    /// which is required). Errors: an expert the task cannot fuse, a missing calibration, a
    /// degenerate model.
    pub fn new(
        model: &TaskModel,
        calibration: Option<&CalibrationModel>,
        combination: &Combination,
    ) -> Result<Self> {
        Self::with_options(
            model,
            calibration,
            combination,
            &ConservativeOptions::default_for(model.task),
        )
    }

    /// [`Controller::new`] with the conservative expert built as `cs` says.
    pub fn with_options(
        model: &TaskModel,
        calibration: Option<&CalibrationModel>,
        combination: &Combination,
        cs_options: &ConservativeOptions,
    ) -> Result<Self> {
        let task = model.task;
        combination.check_for(task)?;
        crate::model::check_task_model(model, "the task model")?;
        let (dx, du) = (task.state_dim(), task.command_dim());
        let dt = model.dt_secs;
        let state_dims: Vec<usize> = (0..dx).collect();
        let im = ImitationPolicy::new(&model.imitation, &state_dims)?;
        let r_model = if cs_options.diagonal_control_cost {
            let cov = model
                .control_cost
                .clone()
                .cholesky()
                .ok_or_else(|| {
                    TaskError::Model("the control cost is not positive definite".into())
                })?
                .inverse();
            DMatrix::from_diagonal(&cov.diagonal().map(|v| 1.0 / v))
        } else {
            model.control_cost.clone()
        };
        let mut r_cs = r_model * (cs_scale(task) * cs_options.control_cost_scale);
        if task == Task::Wiping {
            let d = DMatrix::from_diagonal(&DVector::from_vec(vec![
                1.0,
                1.0,
                cs_options.normal_cost_scale.sqrt(),
            ]));
            r_cs = &d * &r_cs * &d;
        }
        let experts = match task {
            Task::Obstacle => {
                let dynamics = LinearDynamics::new(
                    DMatrix::identity(dx, dx),
                    DMatrix::identity(dx, du) * dt,
                    None,
                )?;
                let cs = cs_options.apply(
                    cs_options.policy(&model.imitation, &state_dims, dynamics, r_cs)?,
                    dt,
                )?;
                let gmm = model.gmr.as_ref().ok_or_else(|| {
                    TaskError::Model("the obstacle model has no GMR model".into())
                })?;
                Experts::Obstacle {
                    im,
                    cs,
                    gmr: GmrPolicy::new(gmm, &state_dims)?,
                }
            }
            Task::Wiping => {
                let fit = model.wiping_dynamics.as_ref().ok_or_else(|| {
                    TaskError::Model("the wiping model has no tip dynamics".into())
                })?;
                let cs = cs_options.policy(
                    &model.imitation,
                    &state_dims,
                    fit.dynamics(dt)?,
                    r_cs.clone(),
                )?;
                let cs = cs_options.apply(cs, dt)?;
                let cs_contact = if cs_options.contact_dynamics {
                    let c = cs_options.policy(
                        &model.imitation,
                        &state_dims,
                        fit.contact_dynamics(dt)?,
                        r_cs,
                    )?;
                    Some(Box::new(cs_options.apply(c, dt)?))
                } else {
                    None
                };
                Experts::Wiping {
                    im,
                    cs,
                    cs_contact,
                    fit: fit.clone(),
                }
            }
            Task::PegInHole => {
                let calibration = calibration.ok_or_else(|| {
                    TaskError::Model(
                        "peg-in-hole needs the camera calibration model (the pixel Jacobian); \
                         fit one with CalibrationModel::fit"
                            .into(),
                    )
                })?;
                crate::model::check_calibration(calibration, "the calibration model")?;
                let final_state = model.final_state.as_ref().ok_or_else(|| {
                    TaskError::Model("the peg-in-hole model has no final-state Gaussian".into())
                })?;
                // The initial B only sizes the policy: every step sets B = dt J(x_ee).
                let initial_dynamics = LinearDynamics::new(
                    DMatrix::identity(4, 4),
                    DMatrix::identity(4, 3) * dt,
                    None,
                )?;
                let cs = cs_options
                    .policy(&model.imitation, &state_dims, initial_dynamics, r_cs)?
                    .with_discount(PIXEL_CS_DISCOUNT)?;
                let cs = cs_options.apply(cs, dt)?;
                let r_oc = to_matrix3(&model.control_cost) * OC_CONTROL_COST_SCALE;
                let cov = final_state.cov();
                Experts::Peg(Box::new(PegExperts {
                    im,
                    cs,
                    calibration: calibration.bgmm.conditioner(&[0, 1, 2])?,
                    workspace: ConditionalWorkspace::default(),
                    r_oc_inv: inverse3(&r_oc, "the OC control cost")?,
                    r_oc,
                    final_mean: Vector4::from_fn(|i, _| final_state.mean()[i]),
                    final_cov: Matrix4::from_fn(|i, j| cov[(i, j)]),
                    horizon_steps: model.horizon_steps,
                }))
            }
        };
        Ok(Controller {
            task,
            combination: combination.clone(),
            dt_secs: dt,
            experts,
            episode_start_secs: None,
            precision_scale: [
                ExpertKind::Imitation,
                ExpertKind::Conservative,
                ExpertKind::OptimalControl,
                ExpertKind::Gmr,
            ]
            .map(|e| default_precision_scale(task, e)),
            fusion: default_fusion(task),
        })
    }

    /// The task.
    pub fn task(&self) -> Task {
        self.task
    }

    /// The combination in use.
    pub fn combination(&self) -> &Combination {
        &self.combination
    }

    /// Switches to another combination of the same models (takes effect at the next step).
    pub fn set_combination(&mut self, combination: &Combination) -> Result<()> {
        combination.check_for(self.task)?;
        self.combination = combination.clone();
        Ok(())
    }

    /// Scales an expert's precision by `scale` before the fusion (its mean unchanged): the
    /// maximum-entropy policy of the expert's cost divided by `scale`, i.e. how much say it
    /// has against the others. Defaults: [`default_precision_scale`].
    ///
    /// Errors: `scale` not positive and finite.
    pub fn set_precision_scale(&mut self, expert: ExpertKind, scale: f64) -> Result<()> {
        if !(scale > 0.0 && scale.is_finite()) {
            return Err(TaskError::Parse(format!(
                "precision scale {scale} for {}: must be positive and finite",
                expert.short()
            )));
        }
        self.precision_scale[expert_index(expert)] = scale;
        Ok(())
    }

    /// Chooses how the experts are fused (takes effect at the next step; default
    /// [`default_fusion`]).
    pub fn set_fusion(&mut self, fusion: Fusion) {
        self.fusion = fusion;
    }

    /// The fusion in use.
    pub fn fusion(&self) -> Fusion {
        self.fusion
    }

    /// Starts a new episode (the OC policy's time restarts at 0).
    pub fn reset(&mut self) {
        self.episode_start_secs = None;
    }

    /// Joins an episode under way: the observations' `t_secs` are the time since the episode
    /// started (the OC policy goes on from there), not restarted at the next step as after
    /// [`Controller::reset`].
    pub fn join_episode(&mut self) {
        self.episode_start_secs = Some(0.0);
    }

    /// The task state x of an observation (`None` when it has none: peg-in-hole without
    /// pixels).
    pub fn task_state(&self, obs: &Observation) -> Option<DVector<f64>> {
        self.task.state_of(obs).map(DVector::from_vec)
    }

    /// One control step: the fused command distribution and each expert's. Errors: no task
    /// state (peg-in-hole without pixels), a non-finite value, a numerical failure; the caller
    /// then sends the safe command.
    pub fn step(&mut self, obs: &Observation) -> Result<Step> {
        let x = self.task_state(obs).ok_or_else(|| {
            TaskError::Data("no pixel state (the tracker has no value): cannot act".into())
        })?;
        if let Some(i) = x.iter().position(|v| !v.is_finite()) {
            return Err(TaskError::Data(format!(
                "the {} state has a non-finite entry {i} ({})",
                self.task, x[i]
            )));
        }
        if !obs.t_secs.is_finite() {
            return Err(TaskError::Data(format!("the time is {}", obs.t_secs)));
        }
        let t0 = *self.episode_start_secs.get_or_insert(obs.t_secs);
        let t = ((obs.t_secs - t0) / self.dt_secs).round().max(0.0) as usize;
        let mut experts = Vec::with_capacity(self.combination.experts().len());
        let kinds = self.combination.experts().to_vec();
        let mixture = self.fusion == Fusion::MixtureMode;
        let mut im_mixture: Option<GaussianMixture> = None;
        match &mut self.experts {
            Experts::Obstacle { im, cs, gmr } => {
                for kind in kinds {
                    if mixture && kind == ExpertKind::Imitation {
                        im_mixture = Some(im.act_mixture(t, &x)?);
                    }
                    let g = match kind {
                        ExpertKind::Imitation => im.act(t, &x)?,
                        ExpertKind::Conservative => cs.act(t, &x)?,
                        ExpertKind::Gmr => gmr.act(t, &x)?,
                        ExpertKind::OptimalControl => unreachable!("checked by check_for"),
                    };
                    experts.push((kind, g));
                }
            }
            Experts::Wiping {
                im,
                cs,
                cs_contact,
                fit,
            } => {
                for kind in kinds {
                    if mixture && kind == ExpertKind::Imitation {
                        im_mixture = Some(im.act_mixture(t, &x)?);
                    }
                    let g = match kind {
                        ExpertKind::Imitation => im.act(t, &x)?,
                        ExpertKind::Conservative => match cs_contact {
                            Some(c) if fit.on_board(x[2]) => c.act(t, &x)?,
                            _ => cs.act(t, &x)?,
                        },
                        _ => unreachable!("checked by check_for"),
                    };
                    experts.push((kind, g));
                }
            }
            Experts::Peg(peg) => {
                if let Some(v) = obs.ee_pos_metres.iter().find(|v| !v.is_finite()) {
                    return Err(TaskError::Data(format!(
                        "the tip position has a non-finite entry ({v})"
                    )));
                }
                let needs_b = kinds.iter().any(|k| *k != ExpertKind::Imitation);
                let b = if needs_b {
                    Some(peg.input_matrix(&obs.ee_pos_metres, self.dt_secs)?)
                } else {
                    None
                };
                for kind in kinds {
                    let g = match (kind, &b) {
                        (ExpertKind::Imitation, _) => peg.im.act(t, &x)?,
                        (ExpertKind::Conservative, Some(b)) => peg.conservative(t, &x, b)?,
                        (ExpertKind::OptimalControl, Some(b)) => peg.optimal_control(t, &x, b)?,
                        _ => unreachable!("checked by check_for; B computed for cs and oc"),
                    };
                    experts.push((kind, g));
                }
            }
        }
        for (kind, g) in &mut experts {
            let s = self.precision_scale[expert_index(*kind)];
            if s != 1.0 {
                *g = Gaussian::from_precision(g.mean().clone(), g.precision_ref() * s)?;
            }
        }
        let fused = if let Some(mix) = im_mixture {
            let s = self.precision_scale[expert_index(ExpertKind::Imitation)];
            let others: Vec<Gaussian> = experts
                .iter()
                .filter(|(k, _)| *k != ExpertKind::Imitation)
                .map(|(_, g)| g.clone())
                .collect();
            most_probable_of_product(&mix, s, &others)?
        } else if experts.len() == 1 {
            experts[0].1.clone()
        } else {
            let gs: Vec<Gaussian> = experts.iter().map(|(_, g)| g.clone()).collect();
            fuse(&gs)?
        };
        let finite = |g: &Gaussian| {
            g.mean().iter().all(|v| v.is_finite())
                && g.precision_ref().iter().all(|v| v.is_finite())
        };
        if let Some((kind, _)) = experts.iter().find(|(_, g)| !finite(g)) {
            return Err(TaskError::Data(format!(
                "the {} expert gave a non-finite command distribution",
                kind.short()
            )));
        }
        if !finite(&fused) {
            return Err(TaskError::Data(
                "the fused command distribution is not finite".into(),
            ));
        }
        Ok(Step { fused, experts })
    }
}

/// The most probable component of `mix` (its precisions scaled by `scale`) times the product
/// of `others` (see [`Fusion::MixtureMode`]).
fn most_probable_of_product(
    mix: &GaussianMixture,
    scale: f64,
    others: &[Gaussian],
) -> Result<Gaussian> {
    let mix = if scale != 1.0 {
        let comps = mix
            .components()
            .iter()
            .map(|g| Gaussian::from_precision(g.mean().clone(), g.precision_ref() * scale))
            .collect::<std::result::Result<Vec<_>, _>>()?;
        GaussianMixture::new(mix.weights().to_vec(), comps)?
    } else {
        mix.clone()
    };
    let product = if others.is_empty() {
        mix
    } else {
        mix.product_with_gaussian(&fuse(others)?)?
    };
    let k = product
        .weights()
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(b.1))
        .map(|(k, _)| k)
        .ok_or_else(|| TaskError::Model("the imitation mixture has no component".into()))?;
    Ok(product.components()[k].clone())
}

fn law_gaussian(law: &Law, x: &DVector<f64>, x_ref: &Vector4<f64>) -> Result<Gaussian> {
    let e = Vector4::from_fn(|i, _| x[i] - x_ref[i]);
    let u = -(law.gain * e);
    Ok(Gaussian::from_precision(
        DVector::from_column_slice(u.as_slice()),
        DMatrix::from_column_slice(3, 3, law.precision.as_slice()),
    )?)
}

impl PegExperts {
    /// `B = dt J(x_ee)` from the calibration model.
    fn input_matrix(&mut self, x_ee: &[f64; 3], dt: f64) -> Result<Matrix4x3<f64>> {
        let ws = std::mem::take(&mut self.workspace);
        let cond = self.calibration.condition_with(x_ee, ws)?;
        let j = cond.jacobian();
        self.workspace = cond.into_workspace();
        if j.iter().any(|v| !v.is_finite()) {
            return Err(TaskError::Data(
                "the pixel Jacobian is not finite at this tip position".into(),
            ));
        }
        Ok(Matrix4x3::from_fn(|i, k| j[(i, k)] * dt))
    }

    fn conservative(&mut self, t: usize, x: &DVector<f64>, b: &Matrix4x3<f64>) -> Result<Gaussian> {
        let dynamics = LinearDynamics::new(
            DMatrix::identity(4, 4),
            DMatrix::from_column_slice(4, 3, b.as_slice()),
            None,
        )?;
        self.cs.set_dynamics(dynamics)?;
        Ok(self.cs.act(t, x)?)
    }

    fn optimal_control(&self, t: usize, x: &DVector<f64>, b: &Matrix4x3<f64>) -> Result<Gaussian> {
        let remaining = self.horizon_steps.saturating_sub(t);
        let law = final_state_lqt(b, &self.r_oc, &self.r_oc_inv, &self.final_cov, remaining)
            .ok_or_else(|| TaskError::Data("the OC law is singular at this state".into()))?;
        law_gaussian(&law, x, &self.final_mean)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gauss(mean: [f64; 2], cov: [[f64; 2]; 2]) -> Gaussian {
        Gaussian::new(
            DVector::from_column_slice(&mean),
            DMatrix::from_fn(2, 2, |i, j| cov[i][j]),
        )
        .unwrap()
    }

    /// `N(a) N(b)` by hand: precision `P_a + P_b`, mean `P^-1 (P_a mu_a + P_b mu_b)`.
    fn product_by_hand(a: &Gaussian, b: &Gaussian) -> (DVector<f64>, DMatrix<f64>) {
        let (pa, pb) = (a.precision(), b.precision());
        let p = &pa + &pb;
        let mean = p.clone().try_inverse().unwrap() * (&pa * a.mean() + &pb * b.mean());
        (mean, p)
    }

    /// The weight of a product component: `w_k N(mu_k; m, Sigma_k + S)` (unnormalised).
    fn product_weight(w: f64, c: &Gaussian, g: &Gaussian) -> f64 {
        let s = Gaussian::new(g.mean().clone(), c.cov() + g.cov()).unwrap();
        w * s.log_pdf(c.mean()).exp()
    }

    #[test]
    fn most_probable_of_product_is_the_dominant_component_of_the_product() {
        // Bimodal: the heavier mode (0.7) at -1 (narrow, correlated), the lighter at +2; the
        // other expert agrees with the lighter one, so the product reweights the modes.
        let modes = [
            gauss([-1.0, 0.5], [[0.04, 0.01], [0.01, 0.09]]),
            gauss([2.0, 1.0], [[0.25, -0.05], [-0.05, 0.16]]),
        ];
        let weights = [0.7, 0.3];
        let mix = GaussianMixture::new(weights.to_vec(), modes.to_vec()).unwrap();
        let other = gauss([1.8, 0.8], [[0.09, 0.0], [0.0, 0.04]]);
        let w: Vec<f64> = (0..2)
            .map(|k| product_weight(weights[k], &modes[k], &other))
            .collect();
        assert!(
            w[1] > 100.0 * w[0],
            "the product favours the lighter mode: {w:?}"
        );
        let got = most_probable_of_product(&mix, 1.0, std::slice::from_ref(&other)).unwrap();
        let (mean, precision) = product_by_hand(&modes[1], &other);
        assert!(
            (got.mean() - &mean).norm() < 1e-9,
            "{} vs {mean}",
            got.mean()
        );
        assert!((got.precision_ref() - &precision).norm() < 1e-6);
        // Not the moment-matched mixture times the expert (the paper's fusion): that one lies
        // between the modes.
        let moment = fuse(&[mix.moment_match(), other.clone()]).unwrap();
        assert!((moment.mean() - &mean).norm() > 0.1);

        // Alone (no other expert): the heavier mode itself.
        let alone = most_probable_of_product(&mix, 1.0, &[]).unwrap();
        assert!((alone.mean() - modes[0].mean()).norm() < 1e-12);

        // The mixture's precision scale applies to every component before the product.
        let scale = 0.25;
        let scaled = |g: &Gaussian| {
            Gaussian::from_precision(g.mean().clone(), g.precision() * scale).unwrap()
        };
        let got = most_probable_of_product(&mix, scale, std::slice::from_ref(&other)).unwrap();
        let (mean, _) = product_by_hand(&scaled(&modes[1]), &other);
        assert!(
            (got.mean() - &mean).norm() < 1e-9,
            "{} vs {mean}",
            got.mean()
        );

        // Two other experts are fused first: the product with both.
        let third = gauss([2.2, 1.1], [[1.0, 0.0], [0.0, 1.0]]);
        let got = most_probable_of_product(&mix, 1.0, &[other.clone(), third.clone()]).unwrap();
        let both = fuse(&[other, third]).unwrap();
        let (mean, _) = product_by_hand(&modes[1], &both);
        assert!((got.mean() - &mean).norm() < 1e-9);
    }
}
