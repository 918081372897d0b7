//! Fig. 3 (`gmmgmrdpcomp`): the 1-D conditional `p(u | x)`, moment matched (mean ± one
//! standard deviation), of a Bayesian GMM with a Dirichlet-process prior, of one with a
//! Dirichlet-distribution prior, and of the EM GMM (GMR), fitted to the same 1-D reaching
//! demonstrations.
//!
//! The claim: both Bayesian models grow their uncertainty away from the data (the Student-t
//! conditional scale grows with the distance, eq. mtd_condition_scale; with the Dirichlet
//! process the prior predictive component takes over and the mean reverts to the prior
//! mean), while the GMM's standard deviation stays that of its nearest component.

use policy::WeightPrior;
use policy::nalgebra::DVector;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::demos::Reaching1d;
use crate::error::{Result, invalid};
use crate::field::median;
use crate::models::{BgmmSettings, fit_gmr};
use crate::system::{PointMass, Trajectory, dataset};
use crate::table::{Row, Table};

/// A model's `x -> (E[u | x], std(u | x))`.
type MeanStd<'a> = dyn Fn(f64) -> Result<(f64, f64)> + 'a;

/// The setup of Fig. 3.
#[derive(Debug, Clone, PartialEq)]
pub struct Fig3Config {
    /// Seed of the demonstrations and of the fits.
    pub seed: u64,
    /// Time step of the 1-D point mass (s).
    pub dt_secs: f64,
    /// The demonstrations.
    pub demos: Reaching1d,
    /// Truncation level of the Dirichlet process.
    pub dp_components: usize,
    /// The fixed number of clusters of the Dirichlet distribution and of the GMM (the
    /// demonstrations have three: the two approaches and the rest at 0).
    pub components: usize,
    /// Isotropic Wishart matrix `T0 = s I` of both Bayesian models (an uncorrelated prior, so
    /// that the Dirichlet process reverts to a flat prior mean far away, as GPR does).
    pub cov_prior: f64,
    /// The query range of `x`.
    pub x_range: (f64, f64),
    /// Number of query points.
    pub n_queries: usize,
    /// The "far" query: this far beyond the largest demonstrated `|x|`.
    pub far_offset: f64,
}

impl Fig3Config {
    /// The default setup with another seed.
    pub fn with_seed(seed: u64) -> Self {
        Self {
            seed,
            dt_secs: 0.08,
            demos: Reaching1d::default(),
            dp_components: 6,
            components: 3,
            cov_prior: 0.1,
            x_range: (-6.0, 6.0),
            n_queries: 241,
            far_offset: 3.0,
        }
    }
}

/// A moment-matched 1-D conditional along the query points.
#[derive(Debug, Clone, PartialEq)]
pub struct Curve {
    /// Which model.
    pub label: &'static str,
    /// `E[u | x]` per query.
    pub mean: Vec<f64>,
    /// The standard deviation of `p(u | x)` per query.
    pub std: Vec<f64>,
}

/// The numbers of Fig. 3 for one model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StdGrowth {
    /// Median standard deviation over the demonstrated states.
    pub std_data: f64,
    /// Standard deviation at the far query.
    pub std_far: f64,
}

impl StdGrowth {
    /// `std_far / std_data`.
    pub fn ratio(&self) -> f64 {
        self.std_far / self.std_data
    }
}

/// The numbers of Fig. 3.
#[derive(Debug, Clone, PartialEq)]
pub struct Fig3Numbers {
    /// The far query `x`.
    pub x_far: f64,
    /// Dirichlet process prior.
    pub dirichlet_process: StdGrowth,
    /// Dirichlet distribution prior.
    pub dirichlet_distribution: StdGrowth,
    /// EM GMM.
    pub gmm: StdGrowth,
    /// The Dirichlet-process mean at the far query.
    pub dp_mean_far: f64,
    /// The prior mean of `u` (the data mean).
    pub prior_mean_u: f64,
}

/// Fig. 3: data, the three curves and the numbers.
#[derive(Debug, Clone)]
pub struct Fig3 {
    /// The setup.
    pub config: Fig3Config,
    /// The 1-D demonstrations.
    pub demos: Vec<Trajectory>,
    /// The query points.
    pub xs: Vec<f64>,
    /// Dirichlet process, Dirichlet distribution, GMM.
    pub curves: [Curve; 3],
    /// The numbers.
    pub numbers: Fig3Numbers,
}

/// Computes Fig. 3.
pub fn compute(config: &Fig3Config) -> Result<Fig3> {
    let (a, b) = config.x_range;
    if config.n_queries < 2 || !(a < b && a.is_finite() && b.is_finite()) {
        return invalid(
            "x_range/n_queries",
            "need two queries over an increasing range",
        );
    }
    let pm = PointMass::with_dim(config.dt_secs, 1)?;
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let demos = config.demos.generate(&pm, &mut rng)?;
    let data = dataset(&demos);
    let settings = |prior, components| BgmmSettings {
        prior,
        cov_prior: Some(config.cov_prior),
        ..BgmmSettings::dirichlet_process(components)
    };
    let dp =
        settings(WeightPrior::DirichletProcess, config.dp_components).fit(&data, config.seed)?;
    let dd =
        settings(WeightPrior::DirichletDistribution, config.components).fit(&data, config.seed)?;
    let dp_cond = dp.conditioner(&[0])?;
    let dd_cond = dd.conditioner(&[0])?;
    let gmr = fit_gmr(&data, config.components, &[0], config.seed)?;

    let bayes = |c: &policy::Conditioner, x: f64| -> Result<(f64, f64)> {
        let q = c.condition(&[x])?;
        Ok((q.mean()[0], q.covariance()[(0, 0)].sqrt()))
    };
    let non_bayes = |x: f64| -> Result<(f64, f64)> {
        let g = gmr.condition_moment_matched(&DVector::from_element(1, x))?;
        Ok((g.mean()[0], g.cov()[(0, 0)].sqrt()))
    };
    let models: [(&'static str, &MeanStd); 3] = [
        ("Dirichlet process", &|x| bayes(&dp_cond, x)),
        ("Dirichlet distribution", &|x| bayes(&dd_cond, x)),
        ("GMM (no prior)", &non_bayes),
    ];

    let (a, b) = config.x_range;
    let step = (b - a) / (config.n_queries - 1) as f64;
    let xs: Vec<f64> = (0..config.n_queries).map(|i| a + step * i as f64).collect();
    let states: Vec<f64> = demos
        .iter()
        .flat_map(|d| d.states.iter().map(|s| s[0]))
        .collect();
    let x_far = states.iter().fold(0.0_f64, |m, x| m.max(x.abs())) + config.far_offset;

    let mut curves = Vec::with_capacity(3);
    let mut growth = Vec::with_capacity(3);
    for (label, f) in models {
        let (mut mean, mut std) = (Vec::with_capacity(xs.len()), Vec::with_capacity(xs.len()));
        for &x in &xs {
            let (m, s) = f(x)?;
            mean.push(m);
            std.push(s);
        }
        curves.push(Curve { label, mean, std });
        let at_data = states
            .iter()
            .map(|&x| f(x).map(|v| v.1))
            .collect::<Result<Vec<_>>>()?;
        growth.push(StdGrowth {
            std_data: median(&at_data),
            std_far: f(x_far)?.1,
        });
    }
    let numbers = Fig3Numbers {
        x_far,
        dirichlet_process: growth[0],
        dirichlet_distribution: growth[1],
        gmm: growth[2],
        dp_mean_far: bayes(&dp_cond, x_far)?.0,
        prior_mean_u: dp.mean_prior()[1],
    };
    let curves: [Curve; 3] =
        curves
            .try_into()
            .map_err(|_| crate::error::DidacticError::InvalidParameter {
                name: "curves",
                reason: "three models give three curves".into(),
            })?;
    Ok(Fig3 {
        config: config.clone(),
        demos,
        xs,
        curves,
        numbers,
    })
}

impl Fig3 {
    /// The numbers as a table.
    pub fn table(&self) -> Table {
        let n = &self.numbers;
        let mut rows = vec![Row::new("far query x", n.x_far, "")];
        for (name, g) in [
            ("Dirichlet process", n.dirichlet_process),
            ("Dirichlet distribution", n.dirichlet_distribution),
            ("GMM", n.gmm),
        ] {
            rows.push(Row::new(
                format!("{name}: std at the data (median)"),
                g.std_data,
                "/s",
            ));
            rows.push(Row::new(
                format!("{name}: std at the far query"),
                g.std_far,
                "/s",
            ));
            rows.push(Row::new(format!("{name}: far / data"), g.ratio(), ""));
        }
        rows.push(Row::new(
            "Dirichlet process: mean at the far query",
            n.dp_mean_far,
            "/s",
        ));
        rows.push(Row::new("prior mean of u", n.prior_mean_u, "/s"));
        Table {
            title: "Fig. 3: 1-D conditional std, Dirichlet process / distribution / GMM".into(),
            rows,
        }
    }
}
