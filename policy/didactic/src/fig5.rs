//! Fig. 5 (`cyclic`): a limit cycle encoded without any change to the method.
//!
//! - (a) the Bayesian GMM imitation policy alone: from perturbed starts it has no reason to
//!   come back, drifts off the cycle and into regions where the policy is unknown;
//! - (b) the conservative policy (an LQR on a local quadratic model of `-log p(x | X)`) returns
//!   to the demonstrated states but does not follow the cycle;
//! - (c) their product follows the cycle where the imitation is certain and converges back
//!   to it from outside.

use policy::PolicyError;
use policy::nalgebra::DVector;
use policy::policies::{ConservativePolicy, ImitationPolicy, Policy, ProductPolicy};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::demos::LimitCycle;
use crate::error::Result;
use crate::field::{FlowField, Grid};
use crate::models::BgmmSettings;
use crate::system::{PointMass, Trajectory, command_covariance, dataset};
use crate::table::{Row, Table};

/// The setup of Fig. 5.
#[derive(Debug, Clone, PartialEq)]
pub struct Fig5Config {
    /// Seed of the demonstrations and of the fit.
    pub seed: u64,
    /// Time step of the point mass (s).
    pub dt_secs: f64,
    /// The demonstrations.
    pub demos: LimitCycle,
    /// The Bayesian GMM.
    pub bgmm: BgmmSettings,
    /// Steps per rollout.
    pub steps: usize,
    /// Radii of the perturbed starts (the cycle has radius `demos.radius`).
    pub start_radii: Vec<f64>,
    /// Start angles per radius (evenly spread).
    pub starts_per_radius: usize,
    /// The grid of the flow fields.
    pub grid: Grid,
    /// A rollout "is on the cycle" when its final state is this close to it.
    pub tolerance: f64,
}

impl Fig5Config {
    /// The default setup with another seed.
    pub fn with_seed(seed: u64) -> Self {
        Self {
            seed,
            dt_secs: 0.05,
            demos: LimitCycle::default(),
            bgmm: BgmmSettings::dirichlet_process(10),
            steps: 300,
            start_radii: vec![0.3, 1.8],
            starts_per_radius: 4,
            grid: Grid {
                x: (-2.2, 2.2),
                y: (-2.2, 2.2),
                nx: 19,
                ny: 19,
            },
            tolerance: 0.25,
        }
    }
}

/// How one policy's rollouts ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CycleOutcome {
    /// Rollouts whose final state is within the tolerance of the cycle.
    pub on_cycle: usize,
    /// Largest final distance to the cycle.
    pub distance_max: f64,
    /// Median final distance to the cycle.
    pub distance_median: f64,
    /// Mean number of turns around the centre over the rollout.
    pub turns_mean: f64,
}

/// The numbers of Fig. 5.
#[derive(Debug, Clone, PartialEq)]
pub struct Fig5Numbers {
    /// Number of perturbed starts.
    pub n_starts: usize,
    /// (a) imitation only.
    pub imitation: CycleOutcome,
    /// (b) conservative only.
    pub conservative: CycleOutcome,
    /// (c) the product.
    pub product: CycleOutcome,
    /// Turns the demonstrated speed gives over the same duration.
    pub demonstrated_turns: f64,
}

/// Fig. 5: fields, rollouts and numbers for the three policies.
#[derive(Debug, Clone)]
pub struct Fig5 {
    /// The setup.
    pub config: Fig5Config,
    /// The demonstrations.
    pub demos: Vec<Trajectory>,
    /// Fields of imitation, conservative and product policies.
    pub fields: [FlowField; 3],
    /// Their rollouts from the perturbed starts.
    pub rollouts: [Vec<Trajectory>; 3],
    /// The numbers.
    pub numbers: Fig5Numbers,
}

fn outcome(cycle: &LimitCycle, rollouts: &[Trajectory], tolerance: f64) -> CycleOutcome {
    let d: Vec<f64> = rollouts
        .iter()
        .map(|r| cycle.distance(r.last_state()))
        .collect();
    let turns: f64 = rollouts
        .iter()
        .map(|r| {
            r.states
                .windows(2)
                .map(|w| {
                    let mut a = cycle.phase(&w[1]) - cycle.phase(&w[0]);
                    if a > std::f64::consts::PI {
                        a -= std::f64::consts::TAU;
                    } else if a < -std::f64::consts::PI {
                        a += std::f64::consts::TAU;
                    }
                    a
                })
                .sum::<f64>()
                / std::f64::consts::TAU
        })
        .sum::<f64>()
        / rollouts.len().max(1) as f64;
    CycleOutcome {
        on_cycle: d.iter().filter(|&&v| v <= tolerance).count(),
        distance_max: d.iter().copied().fold(0.0, f64::max),
        distance_median: crate::field::median(&d),
        turns_mean: turns,
    }
}

/// Computes Fig. 5.
pub fn compute(config: &Fig5Config) -> Result<Fig5> {
    let pm = PointMass::new(config.dt_secs)?;
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let demos = config.demos.generate(&pm, &mut rng)?;
    let model = config.bgmm.fit(&dataset(&demos), config.seed)?;
    let r = command_covariance(&demos)?.try_inverse().ok_or_else(|| {
        PolicyError::NotPositiveDefinite {
            context: "covariance of the demonstrated commands".into(),
            advice: "the demonstrations need commands that vary in both directions".into(),
        }
    })?;
    let r = (&r + r.transpose()) * 0.5;
    let dynamics = pm.dynamics()?;
    let conservative =
        || ConservativePolicy::from_bgmm(&model, &[0, 1], dynamics.clone(), r.clone());
    let mut policies: [Box<dyn Policy>; 3] = [
        Box::new(ImitationPolicy::new(&model, &[0, 1])?),
        Box::new(conservative()?),
        Box::new(ProductPolicy::new(vec![
            Box::new(ImitationPolicy::new(&model, &[0, 1])?),
            Box::new(conservative()?),
        ])?),
    ];
    let c = &config.demos;
    let starts: Vec<DVector<f64>> = config
        .start_radii
        .iter()
        .enumerate()
        .flat_map(|(j, &rad)| {
            (0..config.starts_per_radius).map(move |i| {
                // Offset the angles of successive radii so that the starts interleave.
                let a = std::f64::consts::TAU * (i as f64 + 0.5 * j as f64)
                    / config.starts_per_radius as f64;
                DVector::from_vec(vec![
                    c.centre[0] + rad * a.cos(),
                    c.centre[1] + rad * a.sin(),
                ])
            })
        })
        .collect();
    let mut fields = Vec::with_capacity(3);
    let mut rollouts = Vec::with_capacity(3);
    let mut outcomes = Vec::with_capacity(3);
    for p in policies.iter_mut() {
        fields.push(FlowField::evaluate(config.grid, |x| {
            let g = p.act(0, x)?;
            Ok(([g.mean()[0], g.mean()[1]], g.entropy()))
        })?);
        let rs = starts
            .iter()
            .map(|x0| pm.rollout_policy(p.as_mut(), x0, config.steps))
            .collect::<Result<Vec<_>>>()?;
        outcomes.push(outcome(c, &rs, config.tolerance));
        rollouts.push(rs);
    }
    let [imitation, conservative, product] = [outcomes[0], outcomes[1], outcomes[2]];
    let numbers = Fig5Numbers {
        n_starts: starts.len(),
        imitation,
        conservative,
        product,
        demonstrated_turns: config.steps as f64 * config.dt_secs / c.period_secs,
    };
    let fields: [FlowField; 3] = fields.try_into().map_err(|_| bad_count())?;
    let rollouts: [Vec<Trajectory>; 3] = rollouts.try_into().map_err(|_| bad_count())?;
    Ok(Fig5 {
        config: config.clone(),
        demos,
        fields,
        rollouts,
        numbers,
    })
}

fn bad_count() -> crate::error::DidacticError {
    crate::error::DidacticError::InvalidParameter {
        name: "policies",
        reason: "three policies give three fields and three sets of rollouts".into(),
    }
}

impl Fig5 {
    /// The numbers as a table.
    pub fn table(&self) -> Table {
        let n = &self.numbers;
        let tol = self.config.tolerance;
        let mut rows = vec![
            Row::new("perturbed starts", n.n_starts as f64, ""),
            Row::new("turns at the demonstrated speed", n.demonstrated_turns, ""),
        ];
        for (name, o) in [
            ("(a) imitation", n.imitation),
            ("(b) conservative", n.conservative),
            ("(c) product", n.product),
        ] {
            rows.push(Row::new(
                format!("{name}: end within {tol} of the cycle"),
                o.on_cycle as f64,
                "",
            ));
            rows.push(Row::new(
                format!("{name}: median end distance"),
                o.distance_median,
                "",
            ));
            rows.push(Row::new(
                format!("{name}: largest end distance"),
                o.distance_max,
                "",
            ));
            rows.push(Row::new(format!("{name}: mean turns"), o.turns_mean, ""));
        }
        Table {
            title: "Fig. 5: limit cycle, imitation / conservative / product".into(),
            rows,
        }
    }
}
