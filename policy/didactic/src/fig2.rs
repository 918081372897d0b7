//! Fig. 2 (`mmvsmm`): demonstrations pass either above or below a disc obstacle, so that
//! before the obstacle `p(u | x)` is bimodal (go up-right or down-right).
//!
//! - (a) reproductions that sample the multimodal conditional (eq. posterior_cond_pred) at
//!   every step (a component by `p(k | x)`, then a Student-t draw) commit to one side and go
//!   around the obstacle;
//! - (b) the moment-matched unimodal policy averages the two modes, goes straight and runs
//!   into it.

use policy::WeightPrior;
use policy::nalgebra::DVector;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use crate::demos::{AroundObstacle, Obstacle};
use crate::error::{DidacticError, Result};
use crate::models::BgmmSettings;
use crate::system::{PointMass, Trajectory};
use crate::table::{Row, Table};

/// The setup of Fig. 2.
#[derive(Debug, Clone, PartialEq)]
pub struct Fig2Config {
    /// Seed of the demonstrations, the fit and the sampled reproductions.
    pub seed: u64,
    /// Time step of the point mass (s).
    pub dt_secs: f64,
    /// The demonstrations and the obstacle.
    pub demos: AroundObstacle,
    /// The Bayesian GMM.
    pub bgmm: BgmmSettings,
    /// Number of sampled reproductions.
    pub reproductions: usize,
    /// Steps per reproduction.
    pub steps: usize,
    /// A reproduction "reaches the goal" when it ends this close to it.
    pub goal_tolerance: f64,
}

impl Fig2Config {
    /// The default setup with another seed.
    pub fn with_seed(seed: u64) -> Self {
        let demos = AroundObstacle::default();
        let steps = demos.steps + 20;
        Self {
            seed,
            dt_secs: 0.05,
            demos,
            bgmm: BgmmSettings {
                prior: WeightPrior::DirichletDistribution,
                ..BgmmSettings::dirichlet_process(12)
            },
            reproductions: 20,
            steps,
            goal_tolerance: 0.3,
        }
    }
}

/// How a reproduction did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Outcome {
    /// The smallest clearance to the obstacle along the path (negative: collision).
    pub clearance: f64,
    /// Distance of the final state to the goal.
    pub goal_distance: f64,
    /// Whether it passed above the obstacle (its ordinate at the obstacle's abscissa).
    pub above: bool,
}

impl Outcome {
    fn of(traj: &Trajectory, obstacle: &Obstacle, goal: [f64; 2]) -> Self {
        let last = traj.last_state();
        // The ordinate where the path crosses the obstacle's abscissa (the closest state).
        let at = traj
            .states
            .iter()
            .min_by(|a, b| {
                (a[0] - obstacle.centre[0])
                    .abs()
                    .total_cmp(&(b[0] - obstacle.centre[0]).abs())
            })
            .expect("a trajectory has states");
        Self {
            clearance: obstacle.clearance(traj),
            goal_distance: (last[0] - goal[0]).hypot(last[1] - goal[1]),
            above: at[1] > obstacle.centre[1],
        }
    }

    /// No collision and the goal reached within `tolerance`.
    pub fn succeeded(&self, tolerance: f64) -> bool {
        self.clearance > 0.0 && self.goal_distance <= tolerance
    }
}

/// The numbers of Fig. 2.
#[derive(Debug, Clone, PartialEq)]
pub struct Fig2Numbers {
    /// Sampled reproductions.
    pub sampled: usize,
    /// Sampled reproductions without collision that reached the goal.
    pub sampled_succeeded: usize,
    /// Sampled reproductions that collided.
    pub sampled_collided: usize,
    /// Sampled reproductions that passed above.
    pub sampled_above: usize,
    /// Smallest clearance over the successful sampled reproductions.
    pub sampled_min_clearance: f64,
    /// The moment-matched reproduction's smallest clearance (negative: it collides).
    pub moment_matched_clearance: f64,
    /// Depth of the moment-matched reproduction's deepest point inside the disc (0 if none).
    pub moment_matched_penetration: f64,
}

/// Fig. 2: demonstrations, obstacle, reproductions and numbers.
#[derive(Debug, Clone)]
pub struct Fig2 {
    /// The setup.
    pub config: Fig2Config,
    /// The demonstrations.
    pub demos: Vec<Trajectory>,
    /// Reproductions sampling the multimodal conditional.
    pub sampled: Vec<Trajectory>,
    /// Their outcomes.
    pub sampled_outcomes: Vec<Outcome>,
    /// The reproduction of the moment-matched policy from the nominal start.
    pub moment_matched: Trajectory,
    /// The numbers.
    pub numbers: Fig2Numbers,
}

/// Computes Fig. 2.
pub fn compute(config: &Fig2Config) -> Result<Fig2> {
    let pm = PointMass::new(config.dt_secs)?;
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let demos = config.demos.generate(&pm, &mut rng)?;
    // Mirror-symmetric demonstrations and a mirror-symmetric initialisation (time bins per
    // side) with an exchangeable weight prior give a mirror-symmetric model.
    let sides: Vec<usize> = (0..demos.len()).map(|i| i % 2).collect();
    let model = config.bgmm.fit_kbins(&demos, &sides)?;
    let cond = model.conditioner(&[0, 1])?;
    let obstacle = config.demos.obstacle;
    let goal = config.demos.goal;
    let start = DVector::from_column_slice(&config.demos.start);

    let jitter = Normal::new(0.0, config.demos.start_jitter).map_err(|e| {
        DidacticError::InvalidParameter {
            name: "start_jitter",
            reason: e.to_string(),
        }
    })?;
    let mut sampled = Vec::with_capacity(config.reproductions);
    for _ in 0..config.reproductions {
        let x0 = start.map(|v| v + jitter.sample(&mut rng));
        let traj = pm.rollout(&x0, config.steps, |_, x| {
            Ok(cond.condition(x.as_slice())?.sample(&mut rng))
        })?;
        sampled.push(traj);
    }
    let moment_matched = pm.rollout(&start, config.steps, |_, x| {
        Ok(DVector::from_column_slice(
            cond.condition(x.as_slice())?.mean(),
        ))
    })?;

    let outcomes: Vec<Outcome> = sampled
        .iter()
        .map(|t| Outcome::of(t, &obstacle, goal))
        .collect();
    let ok: Vec<&Outcome> = outcomes
        .iter()
        .filter(|o| o.succeeded(config.goal_tolerance))
        .collect();
    let mm_clearance = obstacle.clearance(&moment_matched);
    let numbers = Fig2Numbers {
        sampled: outcomes.len(),
        sampled_succeeded: ok.len(),
        sampled_collided: outcomes.iter().filter(|o| o.clearance <= 0.0).count(),
        sampled_above: outcomes.iter().filter(|o| o.above).count(),
        sampled_min_clearance: ok.iter().map(|o| o.clearance).fold(f64::INFINITY, f64::min),
        moment_matched_clearance: mm_clearance,
        moment_matched_penetration: (-mm_clearance).max(0.0),
    };
    Ok(Fig2 {
        config: config.clone(),
        demos,
        sampled,
        sampled_outcomes: outcomes,
        moment_matched,
        numbers,
    })
}

impl Fig2 {
    /// The numbers as a table.
    pub fn table(&self) -> Table {
        let n = &self.numbers;
        Table {
            title: "Fig. 2: multimodal (sampled) vs moment-matched policy around an obstacle"
                .into(),
            rows: vec![
                Row::new("sampled reproductions", n.sampled as f64, ""),
                Row::new(
                    format!(
                        "  without collision, goal within {}",
                        self.config.goal_tolerance
                    ),
                    n.sampled_succeeded as f64,
                    "",
                ),
                Row::new("  collided", n.sampled_collided as f64, ""),
                Row::new("  passed above (rest below)", n.sampled_above as f64, ""),
                Row::new(
                    "  smallest clearance (successful)",
                    n.sampled_min_clearance,
                    "",
                ),
                Row::new(
                    "moment-matched: smallest clearance",
                    n.moment_matched_clearance,
                    "",
                ),
                Row::new(
                    "moment-matched: depth inside the obstacle",
                    n.moment_matched_penetration,
                    "",
                ),
            ],
        }
    }
}
