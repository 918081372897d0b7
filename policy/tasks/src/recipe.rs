//! The recipes: from a [`FitRecipe`] to `policy`'s checked BGMM parameters, and each task's
//! default (the evidence behind the values is in the crate docs and `README.md`).

use nalgebra::DMatrix;
use policy::bgmm::{CovPrior, ValidBgmmParams};
use policy::{BayesianGmm, BgmmParams, WeightPrior};

use crate::{CovPriorForm, FitRecipe, Recipe, Result, Task, TaskError};

/// VI iterations at most per fit (the fits here converge in well under this).
pub(crate) const MAX_ITER: usize = 300;

/// The recipes' fit: the Dirichlet process, `alpha0 = 1`, the small priors (`kappa0 = 0.01`,
/// the covariance prior 0.01 times the data's covariance, `nu0 = d + 2`), `reg_covar = 1e-6`,
/// seed 1, with `n_components` at most.
fn small_priors(n_components: usize) -> FitRecipe {
    FitRecipe {
        n_components,
        weight_prior: "dirichlet_process".into(),
        alpha0: 1.0,
        kappa0: 0.01,
        nu0_offset: 2.0,
        cov_prior_scale: 0.01,
        reg_covar: 1e-6,
        seed: 1,
        cov_prior_form: CovPriorForm::DataCovariance,
        command_prior_scale: 1.0,
        sample_weight: crate::SampleWeight::All,
    }
}

/// Obstacle and peg-in-hole: the command block of the block-diagonal covariance prior is this
/// times `cov_prior_scale` times the commands' covariance (see the crate docs' evidence).
pub const COMMAND_PRIOR_SCALE: f64 = 100.0;

/// The imitation fit of obstacle and peg-in-hole with `n_components` at most: the small
/// priors, the block-diagonal covariance prior with the command block x
/// [`COMMAND_PRIOR_SCALE`], each sample counting for one over the correlation time.
fn decorrelated_block_prior(n_components: usize) -> FitRecipe {
    FitRecipe {
        cov_prior_form: CovPriorForm::BlockDiagonal,
        command_prior_scale: COMMAND_PRIOR_SCALE,
        sample_weight: crate::SampleWeight::CorrelationTime,
        ..small_priors(n_components)
    }
}

pub(crate) fn default_for(task: Task) -> Recipe {
    match task {
        Task::Obstacle => Recipe {
            task,
            imitation: decorrelated_block_prior(15),
            calibration: None,
        },
        Task::PegInHole => Recipe {
            task,
            imitation: decorrelated_block_prior(8),
            calibration: Some(small_priors(1)),
        },
        Task::Wiping => Recipe {
            task,
            imitation: small_priors(10),
            calibration: None,
        },
    }
}

/// The weight prior named by a recipe.
pub(crate) fn weight_prior(name: &str) -> Result<WeightPrior> {
    match name {
        "dirichlet_process" => Ok(WeightPrior::DirichletProcess),
        "dirichlet_distribution" => Ok(WeightPrior::DirichletDistribution),
        other => Err(TaskError::Parse(format!(
            "unknown weight prior `{other}`: expected dirichlet_process or \
             dirichlet_distribution"
        ))),
    }
}

/// The empirical covariance of the rows of `data` (`ddof = 1`).
pub(crate) fn covariance(data: &DMatrix<f64>) -> DMatrix<f64> {
    let n = data.nrows();
    let mean = data.row_mean();
    let mut centred = data.clone();
    for mut row in centred.row_iter_mut() {
        row -= &mean;
    }
    centred.tr_mul(&centred) / (n.max(2) - 1) as f64
}

/// Fits a BGMM to the rows of `data` with `recipe`: the covariance prior is
/// `cov_prior_scale` times the data's covariance (with [`CovPriorForm::BlockDiagonal`], of
/// its first `split` columns and of the others apart, the latter times
/// `command_prior_scale`), `nu0 = d + nu0_offset`, the mean prior the data's mean, each row
/// counting for `sample_weight` observations.
pub(crate) fn fit_bgmm(
    data: &DMatrix<f64>,
    recipe: &FitRecipe,
    split: usize,
    sample_weight: f64,
) -> Result<BayesianGmm> {
    Ok(bgmm_params(data, recipe, split, sample_weight)?.fit(data)?)
}

/// The checked BGMM parameters [`fit_bgmm`] fits with.
pub(crate) fn bgmm_params(
    data: &DMatrix<f64>,
    recipe: &FitRecipe,
    split: usize,
    sample_weight: f64,
) -> Result<ValidBgmmParams> {
    let d = data.ncols();
    if data.nrows() < 2 * d {
        return Err(TaskError::Data(format!(
            "{} samples of dimension {d}: too few to fit a model (need at least {})",
            data.nrows(),
            2 * d
        )));
    }
    if !(recipe.cov_prior_scale > 0.0 && recipe.cov_prior_scale.is_finite()) {
        return Err(TaskError::Parse(format!(
            "cov_prior_scale = {}: must be positive and finite (1 is the data's covariance)",
            recipe.cov_prior_scale
        )));
    }
    if !(recipe.command_prior_scale > 0.0 && recipe.command_prior_scale.is_finite()) {
        return Err(TaskError::Parse(format!(
            "command_prior_scale = {}: must be positive and finite (1: the commands' covariance)",
            recipe.command_prior_scale
        )));
    }
    if !(recipe.nu0_offset > -1.0 && recipe.nu0_offset.is_finite()) {
        return Err(TaskError::Parse(format!(
            "nu0_offset = {}: must be > -1 (nu0 = d + offset > d - 1)",
            recipe.nu0_offset
        )));
    }
    let full = covariance(data);
    let mut cov = match recipe.cov_prior_form {
        CovPriorForm::DataCovariance => full * recipe.cov_prior_scale,
        CovPriorForm::BlockDiagonal => {
            DMatrix::from_fn(d, d, |i, j| match (i < split, j < split) {
                (true, true) => full[(i, j)],
                (false, false) => full[(i, j)] * recipe.command_prior_scale,
                _ => 0.0,
            }) * recipe.cov_prior_scale
        }
    };
    // A constant column would make the prior singular: give it a tiny spread.
    for i in 0..d {
        cov[(i, i)] = cov[(i, i)].max(1e-12);
    }
    Ok(BgmmParams::new(recipe.n_components)
        .weight_prior(weight_prior(&recipe.weight_prior)?)
        .alpha0(recipe.alpha0)
        .kappa0(recipe.kappa0)
        .nu0(d as f64 + recipe.nu0_offset)
        .cov_prior(CovPrior::Matrix(cov))
        .reg_covar(recipe.reg_covar)
        .sample_weight(sample_weight)
        .max_iter(MAX_ITER)
        .seed(recipe.seed)
        .check()?)
}
