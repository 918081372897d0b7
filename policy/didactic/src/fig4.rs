//! Fig. 4 (`lqrproducttime`): imitation fused with an LQT that knows only the final target.
//!
//! - (a) the Bayesian GMM policy (time-independent), from curved reaching demonstrations;
//! - (b) the LQT policy with a cost on the final state only (horizon `T = 150`): its gains and
//!   its precision `R + B' P_{t+1} B` grow along time (shown at `t = 0` and `t = T - 1`);
//! - (c) their product (eq. pog), a time-dependent policy: at the beginning it follows the
//!   imitation where that is certain and converges lightly elsewhere; at the end it converges
//!   strongly everywhere.

use policy::nalgebra::{DMatrix, DVector};
use policy::policies::{ImitationPolicy, Policy, ProductPolicy, optimal_control_policy};
use policy::{Gaussian, PolicyError};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::demos::Reaching;
use crate::error::Result;
use crate::field::{FlowField, Grid, distance_to_demos, median};
use crate::models::BgmmSettings;
use crate::system::{PointMass, Trajectory, command_covariance, dataset};
use crate::table::{Row, Table};

/// The setup of Fig. 4.
#[derive(Debug, Clone, PartialEq)]
pub struct Fig4Config {
    /// Seed of the demonstrations and of the fit.
    pub seed: u64,
    /// Time step of the point mass (s).
    pub dt_secs: f64,
    /// The demonstrations.
    pub demos: Reaching,
    /// The Bayesian GMM.
    pub bgmm: BgmmSettings,
    /// The LQT horizon `T`.
    pub horizon: usize,
    /// Standard deviation of the final-state target `N(g, s² I)`, `g` the demonstrations'
    /// mean final state.
    pub target_std: f64,
    /// The grid of the flow fields.
    pub grid: Grid,
    /// Starts of the product's rollouts: on a circle of this radius around the target ...
    pub start_radius: f64,
    /// ... at this many evenly spread angles (most of them far from the demonstrations).
    pub n_starts: usize,
}

impl Fig4Config {
    /// The default setup with another seed.
    pub fn with_seed(seed: u64) -> Self {
        Self {
            seed,
            dt_secs: 0.05,
            demos: Reaching::default(),
            bgmm: BgmmSettings::dirichlet_process(8),
            horizon: 150,
            target_std: 0.02,
            grid: Grid {
                x: (-2.5, 2.5),
                y: (-2.5, 2.5),
                nx: 17,
                ny: 17,
            },
            start_radius: 2.2,
            n_starts: 8,
        }
    }
}

/// The numbers of Fig. 4.
#[derive(Debug, Clone, PartialEq)]
pub struct Fig4Numbers {
    /// Trace of the LQT policy precision at `t = 0`.
    pub lqt_precision_first: f64,
    /// Trace of the LQT policy precision at `t = T - 1`.
    pub lqt_precision_last: f64,
    /// Whether the trace never decreases along `t`.
    pub lqt_precision_monotone: bool,
    /// Largest distance of the product's final states to the target.
    pub product_end_distance_max: f64,
    /// Largest distance of the imitation-only final states to the target (same starts).
    pub imitation_end_distance_max: f64,
    /// Number of starts.
    pub n_starts: usize,
    /// The imitation's share of the fused precision, `tr Λ_imitation / tr Λ_product`, median
    /// over the demonstrated states, at `t = 0`: how much the product follows the imitation
    /// where it is certain.
    pub imitation_share_data_first: f64,
    /// The same share, median over the grid points at least [`FAR_FROM_DATA`] from every
    /// demonstration, at `t = 0`.
    pub imitation_share_far_first: f64,
    /// The share over the demonstrated states at `t = T - 1`.
    pub imitation_share_data_last: f64,
    /// The share over the far grid points at `t = T - 1`.
    pub imitation_share_far_last: f64,
    /// Number of far grid points.
    pub n_far: usize,
}

/// Distance (position units) from every demonstration beyond which a grid point is "far".
pub const FAR_FROM_DATA: f64 = 1.0;

/// Median over `points` of the imitation's share `tr Λ_0 / tr Λ_fused` of the product's
/// precision at step `t` (the product's first expert is the imitation).
fn imitation_share(product: &mut ProductPolicy, points: &[DVector<f64>], t: usize) -> Result<f64> {
    let mut shares = Vec::with_capacity(points.len());
    for x in points {
        let (fused, experts) = product.act_experts(t, x)?;
        shares.push(experts[0].precision_ref().trace() / fused.precision_ref().trace());
    }
    Ok(median(&shares))
}

/// Fig. 4: fields at the first and last steps, rollouts and numbers.
#[derive(Debug, Clone)]
pub struct Fig4 {
    /// The setup.
    pub config: Fig4Config,
    /// The demonstrations.
    pub demos: Vec<Trajectory>,
    /// The final-state target mean.
    pub target: [f64; 2],
    /// (a) the imitation field.
    pub imitation: FlowField,
    /// (b) the LQT field at `t = 0` and `t = T - 1`.
    pub lqt: [FlowField; 2],
    /// (c) the product's field at `t = 0` and `t = T - 1`.
    pub product: [FlowField; 2],
    /// The product's rollouts over the horizon.
    pub product_rollouts: Vec<Trajectory>,
    /// The imitation-only rollouts from the same starts.
    pub imitation_rollouts: Vec<Trajectory>,
    /// The numbers.
    pub numbers: Fig4Numbers,
}

fn field_of(policy: &mut dyn Policy, grid: Grid, t: usize) -> Result<FlowField> {
    FlowField::evaluate(grid, |x| {
        let g = policy.act(t, x)?;
        Ok(([g.mean()[0], g.mean()[1]], g.entropy()))
    })
}

/// Computes Fig. 4.
pub fn compute(config: &Fig4Config) -> Result<Fig4> {
    let pm = PointMass::new(config.dt_secs)?;
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let demos = config.demos.generate(&pm, &mut rng)?;
    let model = config.bgmm.fit(&dataset(&demos), config.seed)?;
    let n = demos.len() as f64;
    let goal = demos
        .iter()
        .fold(DVector::zeros(2), |a, d| a + d.last_state())
        / n;
    let target = Gaussian::new(
        goal.clone(),
        DMatrix::identity(2, 2) * config.target_std.powi(2),
    )?;
    let r = command_covariance(&demos)?.try_inverse().ok_or_else(|| {
        PolicyError::NotPositiveDefinite {
            context: "covariance of the demonstrated commands".into(),
            advice: "the demonstrations need commands that vary in both directions".into(),
        }
    })?;
    let r = (&r + r.transpose()) * 0.5;
    let lqt = optimal_control_policy(&pm.dynamics()?, &target, config.horizon, r)?;
    let precisions: Vec<f64> = lqt.lqt().precisions().iter().map(|h| h.trace()).collect();

    let imitation = || ImitationPolicy::new(&model, &[0, 1]);
    let mut imit = imitation()?;
    let mut lqt_only = lqt.clone();
    let mut product = ProductPolicy::new(vec![Box::new(imitation()?), Box::new(lqt)])?;
    let last = config.horizon - 1;
    let imitation_field = field_of(&mut imit, config.grid, 0)?;
    let lqt_fields = [
        field_of(&mut lqt_only, config.grid, 0)?,
        field_of(&mut lqt_only, config.grid, last)?,
    ];
    let product_fields = [
        field_of(&mut product, config.grid, 0)?,
        field_of(&mut product, config.grid, last)?,
    ];

    let starts: Vec<DVector<f64>> = (0..config.n_starts)
        .map(|i| {
            let a = std::f64::consts::TAU * i as f64 / config.n_starts as f64;
            DVector::from_vec(vec![
                goal[0] + config.start_radius * a.cos(),
                goal[1] + config.start_radius * a.sin(),
            ])
        })
        .collect();
    let mut product_rollouts = Vec::with_capacity(starts.len());
    let mut imitation_rollouts = Vec::with_capacity(starts.len());
    for x0 in &starts {
        product_rollouts.push(pm.rollout_policy(&mut product, x0, config.horizon)?);
        imitation_rollouts.push(pm.rollout_policy(&mut imit, x0, config.horizon)?);
    }
    let data_points: Vec<DVector<f64>> = demos
        .iter()
        .flat_map(|d| d.states.iter().step_by(5).cloned())
        .collect();
    let far_points: Vec<DVector<f64>> = config
        .grid
        .points()
        .into_iter()
        .filter(|p| distance_to_demos(p, &demos) >= FAR_FROM_DATA)
        .map(|p| DVector::from_column_slice(&p))
        .collect();
    let end_max = |rs: &[Trajectory]| {
        rs.iter()
            .map(|r| (r.last_state() - &goal).norm())
            .fold(0.0, f64::max)
    };
    let numbers = Fig4Numbers {
        lqt_precision_first: precisions[0],
        lqt_precision_last: precisions[last],
        lqt_precision_monotone: precisions.windows(2).all(|w| w[1] >= w[0]),
        product_end_distance_max: end_max(&product_rollouts),
        imitation_end_distance_max: end_max(&imitation_rollouts),
        n_starts: starts.len(),
        imitation_share_data_first: imitation_share(&mut product, &data_points, 0)?,
        imitation_share_far_first: imitation_share(&mut product, &far_points, 0)?,
        imitation_share_data_last: imitation_share(&mut product, &data_points, last)?,
        imitation_share_far_last: imitation_share(&mut product, &far_points, last)?,
        n_far: far_points.len(),
    };
    Ok(Fig4 {
        config: config.clone(),
        demos,
        target: [goal[0], goal[1]],
        imitation: imitation_field,
        lqt: lqt_fields,
        product: product_fields,
        product_rollouts,
        imitation_rollouts,
        numbers,
    })
}

impl Fig4 {
    /// The numbers as a table.
    pub fn table(&self) -> Table {
        let n = &self.numbers;
        let t = self.config.horizon - 1;
        Table {
            title: format!(
                "Fig. 4: imitation x LQT (final target only, horizon {})",
                self.config.horizon
            ),
            rows: vec![
                Row::new("LQT precision trace at t = 0", n.lqt_precision_first, "s²"),
                Row::new(
                    format!("LQT precision trace at t = {t}"),
                    n.lqt_precision_last,
                    "s²",
                ),
                Row::new(
                    "LQT precision never decreases (1 = yes)",
                    f64::from(u8::from(n.lqt_precision_monotone)),
                    "",
                ),
                Row::new("rollout starts", n.n_starts as f64, ""),
                Row::new(
                    "product: largest final distance to the target",
                    n.product_end_distance_max,
                    "",
                ),
                Row::new(
                    "imitation only: largest final distance to the target",
                    n.imitation_end_distance_max,
                    "",
                ),
                Row::new(
                    "imitation share of the precision, data, t = 0",
                    n.imitation_share_data_first,
                    "",
                ),
                Row::new(
                    format!("imitation share of the precision, data, t = {t}"),
                    n.imitation_share_data_last,
                    "",
                ),
                Row::new(
                    format!("imitation share, {} far points, t = 0", n.n_far),
                    n.imitation_share_far_first,
                    "",
                ),
                Row::new(
                    format!("imitation share, {} far points, t = {t}", n.n_far),
                    n.imitation_share_far_last,
                    "",
                ),
            ],
        }
    }
}
