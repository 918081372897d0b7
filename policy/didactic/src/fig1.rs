//! Fig. 1 (`gmrvsbayesian`): the flow field `E[u | x]` and the entropy `H(p(u | x))` of the
//! Bayesian GMM (Student-t conditional, eq. posterior_cond_pred) and of the non-Bayesian EM
//! GMM + GMR, fitted to the same curved reaching demonstrations.
//!
//! The claim: the Bayesian model's certainty is localised near the demonstrations (its
//! entropy grows away from them, because the Student-t conditional scale grows with the
//! Mahalanobis distance, eq. mtd_condition_scale), while GMR's entropy only reflects the
//! variation of the demonstrated commands and does not grow away from the data.

use policy::nalgebra::DVector;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::demos::Reaching;
use crate::error::Result;
use crate::field::{FlowField, Grid, distance_to_demos, median};
use crate::models::{BgmmSettings, fit_gmr};
use crate::system::{PointMass, Trajectory, dataset};
use crate::table::{Row, Table};

/// The setup of Fig. 1.
#[derive(Debug, Clone, PartialEq)]
pub struct Fig1Config {
    /// Seed of the demonstrations and of the fits.
    pub seed: u64,
    /// Time step of the point mass (s).
    pub dt_secs: f64,
    /// The demonstrations.
    pub demos: Reaching,
    /// The Bayesian GMM.
    pub bgmm: BgmmSettings,
    /// Components of the EM GMM.
    pub gmm_components: usize,
    /// The grid of the flow fields.
    pub grid: Grid,
    /// Grid points at least this far from every demonstrated state are "far".
    pub far_distance: f64,
}

impl Fig1Config {
    /// The default setup with another seed.
    pub fn with_seed(seed: u64) -> Self {
        Self {
            seed,
            dt_secs: 0.05,
            demos: Reaching::default(),
            bgmm: BgmmSettings::dirichlet_process(8),
            gmm_components: 8,
            grid: Grid {
                x: (-2.5, 2.5),
                y: (-2.5, 2.5),
                nx: 25,
                ny: 25,
            },
            far_distance: 1.0,
        }
    }
}

/// The numbers of Fig. 1 (entropies in nats, of the moment-matched 2-D `p(u | x)`).
#[derive(Debug, Clone, PartialEq)]
pub struct Fig1Numbers {
    /// Median Bayesian entropy over the demonstrated states.
    pub bgmm_entropy_data: f64,
    /// Median Bayesian entropy over the far grid points.
    pub bgmm_entropy_far: f64,
    /// Median GMR entropy over the demonstrated states.
    pub gmr_entropy_data: f64,
    /// Largest GMR entropy over the demonstrated states.
    pub gmr_entropy_data_max: f64,
    /// Median GMR entropy over the far grid points.
    pub gmr_entropy_far: f64,
    /// Number of far grid points.
    pub n_far: usize,
    /// Median `|E[u | x]|` of the Bayesian model over the far points.
    pub bgmm_speed_far: f64,
    /// Median `|E[u | x]|` of GMR over the far points.
    pub gmr_speed_far: f64,
}

/// Fig. 1: demonstrations, both flow fields and the numbers.
#[derive(Debug, Clone)]
pub struct Fig1 {
    /// The setup.
    pub config: Fig1Config,
    /// The demonstrations.
    pub demos: Vec<Trajectory>,
    /// The Bayesian GMM's field.
    pub bayesian: FlowField,
    /// GMR's field.
    pub gmr: FlowField,
    /// The numbers.
    pub numbers: Fig1Numbers,
}

/// Computes Fig. 1.
pub fn compute(config: &Fig1Config) -> Result<Fig1> {
    let pm = PointMass::new(config.dt_secs)?;
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let demos = config.demos.generate(&pm, &mut rng)?;
    let data = dataset(&demos);
    let bgmm = config.bgmm.fit(&data, config.seed)?;
    let cond = bgmm.conditioner(&[0, 1])?;
    let gmr = fit_gmr(&data, config.gmm_components, &[0, 1], config.seed)?;

    let bgmm_at = |x: &DVector<f64>| -> Result<([f64; 2], f64)> {
        let g = cond.condition(x.as_slice())?.moment_match()?;
        Ok(([g.mean()[0], g.mean()[1]], g.entropy()))
    };
    let gmr_at = |x: &DVector<f64>| -> Result<([f64; 2], f64)> {
        let g = gmr.condition_moment_matched(x)?;
        Ok(([g.mean()[0], g.mean()[1]], g.entropy()))
    };
    let bayesian = FlowField::evaluate(config.grid, bgmm_at)?;
    let gmr_field = FlowField::evaluate(config.grid, gmr_at)?;

    let states: Vec<&DVector<f64>> = demos.iter().flat_map(|d| d.states.iter()).collect();
    let mut bgmm_data = Vec::with_capacity(states.len());
    let mut gmr_data = Vec::with_capacity(states.len());
    for x in states {
        bgmm_data.push(bgmm_at(x)?.1);
        gmr_data.push(gmr_at(x)?.1);
    }
    let far: Vec<usize> = (0..bayesian.points.len())
        .filter(|&i| distance_to_demos(&bayesian.points[i], &demos) >= config.far_distance)
        .collect();
    let pick = |f: &FlowField, speed: bool| -> Vec<f64> {
        far.iter()
            .map(|&i| {
                if speed {
                    f.mean[i][0].hypot(f.mean[i][1])
                } else {
                    f.entropy[i]
                }
            })
            .collect()
    };
    let numbers = Fig1Numbers {
        bgmm_entropy_data: median(&bgmm_data),
        bgmm_entropy_far: median(&pick(&bayesian, false)),
        gmr_entropy_data: median(&gmr_data),
        gmr_entropy_data_max: gmr_data.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        gmr_entropy_far: median(&pick(&gmr_field, false)),
        n_far: far.len(),
        bgmm_speed_far: median(&pick(&bayesian, true)),
        gmr_speed_far: median(&pick(&gmr_field, true)),
    };
    Ok(Fig1 {
        config: config.clone(),
        demos,
        bayesian,
        gmr: gmr_field,
        numbers,
    })
}

impl Fig1 {
    /// The numbers as a table.
    pub fn table(&self) -> Table {
        let n = &self.numbers;
        let far = self.config.far_distance;
        Table {
            title: "Fig. 1: Bayesian GMM vs EM GMM + GMR, entropy of p(u|x)".into(),
            rows: vec![
                Row::new(
                    "BGMM entropy, median at the data",
                    n.bgmm_entropy_data,
                    "nat",
                ),
                Row::new(
                    format!("BGMM entropy, median at points >= {far} from the data"),
                    n.bgmm_entropy_far,
                    "nat",
                ),
                Row::new("GMR entropy, median at the data", n.gmr_entropy_data, "nat"),
                Row::new(
                    "GMR entropy, max at the data",
                    n.gmr_entropy_data_max,
                    "nat",
                ),
                Row::new(
                    format!("GMR entropy, median at points >= {far} from the data"),
                    n.gmr_entropy_far,
                    "nat",
                ),
                Row::new("far grid points", n.n_far as f64, ""),
                Row::new("BGMM |E[u|x]|, median far", n.bgmm_speed_far, "/s"),
                Row::new("GMR |E[u|x]|, median far", n.gmr_speed_far, "/s"),
            ],
        }
    }
}
