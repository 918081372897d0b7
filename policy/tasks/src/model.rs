//! Training: datasets to a [`TaskModel`], random motion to a [`CalibrationModel`], and the
//! checks of loaded models.

use lfd_data::{Dataset, Demo};
use nalgebra::{DMatrix, DVector};
use policy::{BayesianGmm, Gaussian, GmmParams};

use crate::recipe::{covariance, fit_bgmm};
use crate::wiping::PointMassFit;
use crate::{
    CalibrationModel, FitRecipe, Progress, Recipe, Result, SampleWeight, Task, TaskError, TaskModel,
};

/// Commands' covariance floor on the diagonal, relative to its largest diagonal entry, before
/// it is inverted into the control cost.
const COMMAND_COV_FLOOR: f64 = 1e-6;
/// The final-state Gaussian's covariance floor (px², a half pixel's standard deviation).
const FINAL_STATE_VAR_FLOOR_PX2: f64 = 0.25;

fn report(progress: &mut dyn FnMut(&Progress), stage: &str, done: u64, total: u64, msg: String) {
    progress(&Progress {
        stage: stage.into(),
        done,
        total,
        message: msg,
    });
}

/// The rows `[x, u]` of every finite sample of `demos`, as a matrix.
fn rows(demos: &[&Demo], dx: usize, du: usize) -> DMatrix<f64> {
    let mut data = Vec::new();
    let mut n = 0;
    for d in demos {
        for (x, u) in d.x.iter().zip(&d.u) {
            if x.iter().chain(u).all(|v| v.is_finite()) {
                data.extend(x.iter().chain(u).copied());
                n += 1;
            }
        }
    }
    DMatrix::from_row_slice(n, dx + du, &data)
}

fn check_datasets(datasets: &[Dataset], task: Task) -> Result<f64> {
    let first = datasets.first().ok_or_else(|| {
        TaskError::Data(format!("no dataset to train {task} on: give at least one"))
    })?;
    let dt = first.sample_period_secs;
    for d in datasets {
        d.validate(&d.name)?;
        if d.state_names.len() != task.state_dim() || d.command_names.len() != task.command_dim() {
            return Err(TaskError::Data(format!(
                "dataset `{}` has {} state and {} command columns; {task} needs {} and {}",
                d.name,
                d.state_names.len(),
                d.command_names.len(),
                task.state_dim(),
                task.command_dim()
            )));
        }
        if (d.sample_period_secs - dt).abs() > 1e-9 {
            return Err(TaskError::Data(format!(
                "dataset `{}` is sampled every {} s and `{}` every {dt} s: train on datasets \
                 of one period",
                d.name, d.sample_period_secs, first.name
            )));
        }
    }
    Ok(dt)
}

/// Lags at which a correlation time is looked for, at most (samples).
const MAX_CORRELATION_LAG: usize = 1000;

/// The demonstrations' correlation time, in samples: for every demonstration and command
/// column (the imitation policy's output), the first lag at which the autocorrelation of the
/// column (its own mean removed) falls below `1/e`; the median over all of them. A column
/// that does not vary in a demonstration is left out; with none left, 1.
///
/// Samples closer together than this are far from independent observations of the policy:
/// `1 / correlation_time_samples` is the weight [`SampleWeight::CorrelationTime`] gives each.
pub fn correlation_time_samples(demos: &[&Demo]) -> f64 {
    let mut times = Vec::new();
    for demo in demos {
        let n = demo.u.len();
        let du = demo.u.first().map_or(0, Vec::len);
        for c in 0..du {
            let col: Vec<f64> = demo.u.iter().map(|u| u[c]).collect();
            if col.iter().any(|v| !v.is_finite()) || n < 4 {
                continue;
            }
            let mean = col.iter().sum::<f64>() / n as f64;
            let dev: Vec<f64> = col.iter().map(|v| v - mean).collect();
            let var: f64 = dev.iter().map(|v| v * v).sum();
            if var <= 1e-12 * (1.0 + mean * mean) * n as f64 {
                continue;
            }
            let lag = (1..n.min(MAX_CORRELATION_LAG))
                .find(|&lag| {
                    let c: f64 = dev.iter().zip(&dev[lag..]).map(|(a, b)| a * b).sum();
                    c / var < (-1f64).exp()
                })
                .unwrap_or(n.min(MAX_CORRELATION_LAG));
            times.push(lag as f64);
        }
    }
    if times.is_empty() {
        return 1.0;
    }
    times.sort_by(f64::total_cmp);
    let m = times.len();
    if m % 2 == 1 {
        times[m / 2]
    } else {
        0.5 * (times[m / 2 - 1] + times[m / 2])
    }
}

/// The inverse covariance of the commands: the negative log-likelihood's quadratic form of
/// the demonstrated commands (paper Sec. V-B, "the cost on u").
fn command_precision(data: &DMatrix<f64>, dx: usize) -> Result<DMatrix<f64>> {
    let du = data.ncols() - dx;
    let u = data.columns(dx, du).into_owned();
    let mut cov = covariance(&u);
    let floor = COMMAND_COV_FLOOR * cov.diagonal().max();
    for i in 0..du {
        cov[(i, i)] += floor;
    }
    let chol = cov.cholesky().ok_or_else(|| {
        TaskError::Data("the demonstrated commands have a singular covariance".into())
    })?;
    let p = chol.inverse();
    Ok((&p + p.transpose()) * 0.5)
}

/// The Gaussian of the demonstrations' final states.
fn final_state(demos: &[&Demo], dx: usize) -> Result<Gaussian> {
    let finals: Vec<&Vec<f64>> = demos
        .iter()
        .filter_map(|d| d.x.last())
        .filter(|x| x.iter().all(|v| v.is_finite()))
        .collect();
    if finals.len() < 2 {
        return Err(TaskError::Data(format!(
            "{} demonstrations with a finite final state: need at least 2 for the OC target",
            finals.len()
        )));
    }
    let m = DMatrix::from_row_slice(
        finals.len(),
        dx,
        &finals
            .iter()
            .flat_map(|x| x.iter().copied())
            .collect::<Vec<_>>(),
    );
    let mut cov = covariance(&m);
    for i in 0..dx {
        cov[(i, i)] += FINAL_STATE_VAR_FLOOR_PX2;
    }
    let mean = DVector::from_iterator(dx, m.row_mean().iter().copied());
    Ok(Gaussian::new(mean, cov)?)
}

pub(crate) fn train(
    datasets: &[Dataset],
    recipe: &Recipe,
    progress: &mut dyn FnMut(&Progress),
) -> Result<TaskModel> {
    let task = recipe.task;
    let dt = check_datasets(datasets, task)?;
    let (dx, du) = (task.state_dim(), task.command_dim());
    let demos: Vec<&Demo> = datasets.iter().flat_map(|d| &d.demos).collect();
    let data = rows(&demos, dx, du);
    let gmr_needed = task == Task::Obstacle;
    let total_stages = 1 + u64::from(gmr_needed);
    report(
        progress,
        "imitation bgmm",
        0,
        1,
        format!("{} samples of dimension {}", data.nrows(), dx + du),
    );
    let weight = match recipe.imitation.sample_weight {
        SampleWeight::All => 1.0,
        SampleWeight::CorrelationTime => 1.0 / correlation_time_samples(&demos).max(1.0),
    };
    let imitation = fit_bgmm(&data, &recipe.imitation, dx, weight)?;
    report(
        progress,
        "imitation bgmm",
        1,
        1,
        format!(
            "lower bound {:.1}, {} iterations, converged: {}",
            imitation.lower_bound(),
            imitation.n_iter(),
            imitation.converged()
        ),
    );
    let gmr = if gmr_needed {
        report(progress, "gmr", 0, 1, String::new());
        let g = GmmParams::new(recipe.imitation.n_components)
            .seed(recipe.imitation.seed)
            .max_iter(300)
            .check()?
            .fit(&data)?;
        report(
            progress,
            "gmr",
            1,
            1,
            format!("log-likelihood bound {:.1}", g.lower_bound()),
        );
        Some(g)
    } else {
        None
    };
    let _ = total_stages;
    let (final_state, horizon_steps) = if task == Task::PegInHole {
        report(progress, "final state", 0, 1, String::new());
        let g = final_state(&demos, dx)?;
        report(
            progress,
            "final state",
            1,
            1,
            format!("mean {:?}", g.mean().as_slice()),
        );
        (Some(g), demos.iter().map(|d| d.len()).max().unwrap_or(0))
    } else {
        (None, 0)
    };
    let wiping_dynamics = if task == Task::Wiping {
        report(progress, "wiping dynamics", 0, 1, String::new());
        let fit = PointMassFit::fit(&demos, dt)?;
        report(
            progress,
            "wiping dynamics",
            1,
            1,
            format!(
                "mass {:?} kg, damping {:?} N s/m, residual {:?} m/s²",
                fit.mass_kg, fit.damping_newton_secs_per_metre, fit.residual_rms_metres_per_sec2
            ),
        );
        Some(fit)
    } else {
        None
    };
    let control_cost = command_precision(&data, dx)?;
    Ok(TaskModel {
        task,
        recipe: recipe.clone(),
        imitation,
        gmr,
        final_state,
        dt_secs: dt,
        horizon_steps,
        control_cost,
        trained_on: datasets
            .iter()
            .map(|d| {
                format!(
                    "{} ({} demonstrations, {:.1} s{})",
                    d.name,
                    d.demos.len(),
                    d.total_duration_secs(),
                    d.pixel_source
                        .map(|p| format!(", pixels: {p:?}"))
                        .unwrap_or_default()
                )
            })
            .collect(),
        wiping_dynamics,
        version: 0,
        code_version: crate::MODEL_CODE_VERSION,
    })
}

pub(crate) fn fit_calibration(
    dataset: &Dataset,
    recipe: &FitRecipe,
    progress: &mut dyn FnMut(&Progress),
) -> Result<CalibrationModel> {
    if dataset.state_names.len() != 7 {
        return Err(TaskError::Data(format!(
            "calibration dataset `{}` has {} state columns; it needs 7: [x, y, z, u1, v1, u2, \
             v2] (tip position in metres, then the peg's pixels in both cameras)",
            dataset.name,
            dataset.state_names.len()
        )));
    }
    let xs: Vec<f64> = dataset
        .demos
        .iter()
        .flat_map(|d| &d.x)
        .filter(|x| x.len() == 7 && x.iter().all(|v| v.is_finite()))
        .flat_map(|x| x.iter().copied())
        .collect();
    let n = xs.len() / 7;
    let data = DMatrix::from_row_slice(n, 7, &xs);
    report(progress, "calibration bgmm", 0, 1, format!("{n} samples"));
    let bgmm = fit_bgmm(&data, recipe, 3, 1.0)?;
    report(
        progress,
        "calibration bgmm",
        1,
        1,
        format!("lower bound {:.1}", bgmm.lower_bound()),
    );
    Ok(CalibrationModel {
        bgmm,
        recipe: recipe.clone(),
        n_samples: n,
        version: 0,
    })
}

/// `E[p | x_ee]` and its Jacobian.
pub(crate) fn calibration_at(
    bgmm: &BayesianGmm,
    x_ee: &[f64; 3],
) -> Result<([f64; 4], DMatrix<f64>)> {
    if let Some(v) = x_ee.iter().find(|v| !v.is_finite()) {
        return Err(TaskError::Data(format!(
            "tip position has a non-finite entry {v}"
        )));
    }
    let cond = bgmm.conditioner(&[0, 1, 2])?;
    let c = cond.condition(x_ee)?;
    let m = c.mean();
    Ok(([m[0], m[1], m[2], m[3]], c.jacobian()))
}

pub(crate) fn check_calibration(m: &CalibrationModel, name: &str) -> Result<()> {
    m.bgmm
        .validate()
        .map_err(|e| TaskError::Model(format!("{name}: invalid calibration BGMM: {e}")))?;
    if m.bgmm.dim() != 7 {
        return Err(TaskError::Model(format!(
            "{name}: the calibration BGMM has dimension {}; it must be 7 ([x_ee, p1, p2])",
            m.bgmm.dim()
        )));
    }
    Ok(())
}

pub(crate) fn check_task_model(m: &TaskModel, name: &str) -> Result<()> {
    let task = m.task;
    let d = task.state_dim() + task.command_dim();
    m.imitation
        .validate()
        .map_err(|e| TaskError::Model(format!("{name}: invalid imitation BGMM: {e}")))?;
    if m.imitation.dim() != d {
        return Err(TaskError::Model(format!(
            "{name}: the imitation BGMM has dimension {}; {task} needs {d}",
            m.imitation.dim()
        )));
    }
    let du = task.command_dim();
    if m.control_cost.shape() != (du, du) || m.control_cost.iter().any(|v| !v.is_finite()) {
        return Err(TaskError::Model(format!(
            "{name}: the control cost is {}x{} (or not finite); {task} needs {du}x{du}",
            m.control_cost.nrows(),
            m.control_cost.ncols()
        )));
    }
    if !(m.dt_secs > 0.0 && m.dt_secs.is_finite()) {
        return Err(TaskError::Model(format!(
            "{name}: the control period is {} s",
            m.dt_secs
        )));
    }
    let missing = match task {
        Task::Obstacle if m.gmr.is_none() => Some("the GMR comparison model"),
        Task::PegInHole if m.final_state.is_none() => Some("the final-state Gaussian"),
        Task::PegInHole if m.horizon_steps == 0 => Some("the OC horizon"),
        Task::Wiping if m.wiping_dynamics.is_none() => Some("the tip dynamics"),
        _ => None,
    };
    if let Some(what) = missing {
        return Err(TaskError::Model(format!(
            "{name}: the {task} model lacks {what}; train it again"
        )));
    }
    Ok(())
}
