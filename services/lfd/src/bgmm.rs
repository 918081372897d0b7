//! `lfd bgmm`: fit a Bayesian GMM to demonstrations and query its conditional `p(y | x)`.
//!
//! ```text
//! lfd bgmm fit --data FILE --k K [--prior dp|dd] [--alpha0 A] [--kappa0 K0] [--nu0 NU0]
//!              [--cov-prior S] [--max-iter N] [--tol T] [--seed S] --out MODEL
//! lfd bgmm predict --model MODEL --inputs COLS --query FILE [--out FILE]
//! ```
//!
//! FILE is CSV (optional header row) or `.npy` (2-D float64). MODEL is an lfd file written
//! and read through `lfd_data`'s codec ([`FileKind::BgmmModel`]: a CBOR envelope with format,
//! version and checksum, written atomically), whatever its extension; the `.json`/`.cbor`
//! model files of earlier versions are superseded and refused with a message saying so.
//! `predict` writes CSV: `mean_0..mean_{m-1}`, `cov_i_j` (row-major, the moment-matched
//! conditional), `log_px`. The maths is in `policy::bgmm`; this module parses and adapts.

use std::io::Write;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand, ValueEnum};
use lfd_data::matrix::{read_matrix, to_csv};
use lfd_data::{FileKind, load_file, save_file};
use policy::bgmm::BayesianGmm;
use policy::bgmm::{BgmmParams, CovPrior, DEFAULT_SEED, WeightPrior};
use policy::nalgebra::DMatrix;

/// Fit and query Bayesian GMMs.
#[derive(Debug, Args)]
pub struct BgmmArgs {
    #[command(subcommand)]
    command: BgmmCommand,
}

#[derive(Debug, Subcommand)]
enum BgmmCommand {
    /// Fit a Bayesian GMM (variational inference) to the rows of a data file.
    Fit(FitArgs),
    /// Condition a fitted model on input columns, one query per row.
    Predict(PredictArgs),
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum PriorKind {
    /// Truncated Dirichlet process (far from the data, predictions revert to the prior).
    Dp,
    /// Symmetric Dirichlet distribution (a fixed number of clusters).
    Dd,
}

#[derive(Debug, Args)]
struct FitArgs {
    /// Training data: CSV (optional header row) or .npy, one point per row.
    #[arg(long)]
    data: PathBuf,
    /// Number of components (the truncation level with the Dirichlet process).
    #[arg(long)]
    k: usize,
    /// Weight prior.
    #[arg(long, value_enum, default_value = "dp")]
    prior: PriorKind,
    /// Weight concentration (scikit-learn's weight_concentration_prior); default 1/K.
    #[arg(long)]
    alpha0: Option<f64>,
    /// Mean precision (scikit-learn's mean_precision_prior); default 1.
    #[arg(long)]
    kappa0: Option<f64>,
    /// Wishart degrees of freedom (> d - 1); default d + 2.
    #[arg(long)]
    nu0: Option<f64>,
    /// Wishart matrix T0 = S * identity (scikit-learn's covariance_prior); default: the
    /// empirical covariance of the data.
    #[arg(long = "cov-prior")]
    cov_prior: Option<f64>,
    /// Maximum number of iterations; default 100.
    #[arg(long = "max-iter")]
    max_iter: Option<usize>,
    /// Convergence threshold on the change of the lower bound per data point; default 1e-3.
    #[arg(long)]
    tol: Option<f64>,
    /// Seed of the k-means++ initialisation.
    #[arg(long, default_value_t = DEFAULT_SEED)]
    seed: u64,
    /// Output model file (an lfd model file, e.g. model.lfd; written atomically).
    #[arg(long)]
    out: PathBuf,
}

#[derive(Debug, Args)]
struct PredictArgs {
    /// A model written by `lfd bgmm fit`.
    #[arg(long)]
    model: PathBuf,
    /// Input columns of the training data, as `0..4` (end excluded) or `0,1,2,3`.
    #[arg(long)]
    inputs: String,
    /// Queries: CSV or .npy holding only the input columns, in the order of --inputs.
    #[arg(long)]
    query: PathBuf,
    /// Output CSV (default: standard output).
    #[arg(long)]
    out: Option<PathBuf>,
}

/// Runs `lfd bgmm ...`.
pub fn run(args: BgmmArgs) -> Result<()> {
    match args.command {
        BgmmCommand::Fit(a) => fit(a),
        BgmmCommand::Predict(a) => predict(a),
    }
}

/// Parses `0..4`, `0..=3` or `0,1,2,3` into column indices.
fn parse_cols(s: &str) -> Result<Vec<usize>> {
    let bad = |part: &str| {
        anyhow::anyhow!(
            "--inputs {s:?}: cannot read {part:?} as a column index; write columns as `0..4` \
             (end excluded) or `0,1,2,3`"
        )
    };
    let mut cols = Vec::new();
    for part in s.split(',').map(str::trim) {
        if let Some((a, b)) = part.split_once("..") {
            let a: usize = a.trim().parse().map_err(|_| bad(part))?;
            let (b, inclusive) = match b.strip_prefix('=') {
                Some(b) => (b, true),
                None => (b, false),
            };
            let b: usize = b.trim().parse().map_err(|_| bad(part))?;
            let end = if inclusive { b + 1 } else { b };
            if end <= a {
                bail!("--inputs {s:?}: the range {part:?} is empty");
            }
            cols.extend(a..end);
        } else {
            cols.push(part.parse().map_err(|_| bad(part))?);
        }
    }
    Ok(cols)
}

fn fit(a: FitArgs) -> Result<()> {
    let data =
        read_matrix(&a.data).with_context(|| format!("reading --data {}", a.data.display()))?;
    let mut p = BgmmParams::new(a.k)
        .seed(a.seed)
        .weight_prior(match a.prior {
            PriorKind::Dp => WeightPrior::DirichletProcess,
            PriorKind::Dd => WeightPrior::DirichletDistribution,
        });
    if let Some(v) = a.alpha0 {
        p = p.alpha0(v);
    }
    if let Some(v) = a.kappa0 {
        p = p.kappa0(v);
    }
    if let Some(v) = a.nu0 {
        p = p.nu0(v);
    }
    if let Some(v) = a.cov_prior {
        p = p.cov_prior(CovPrior::Isotropic(v));
    }
    if let Some(v) = a.max_iter {
        p = p.max_iter(v);
    }
    if let Some(v) = a.tol {
        p = p.tol(v);
    }
    let model = p.check()?.fit(&data).with_context(|| {
        format!(
            "fitting {} ({} rows x {} columns)",
            a.data.display(),
            data.nrows(),
            data.ncols()
        )
    })?;
    save_file(&a.out, FileKind::BgmmModel, &model)
        .with_context(|| format!("writing --out {}", a.out.display()))?;
    let used = model.weights().iter().filter(|w| **w > 0.01).count();
    eprintln!(
        "fitted {} points x {} columns: {} of {} components above 1% weight, {} iterations{}, \
         lower bound {:.6}; wrote {}",
        data.nrows(),
        data.ncols(),
        used,
        model.n_components(),
        model.n_iter(),
        if model.converged() {
            ""
        } else {
            " (not converged: raise --max-iter)"
        },
        model.lower_bound(),
        a.out.display()
    );
    Ok(())
}

/// Reads and checks a model file written by `lfd bgmm fit`.
fn load_model(path: &std::path::Path) -> Result<BayesianGmm> {
    let context = || format!("reading --model {}", path.display());
    let model: BayesianGmm = load_file(path, FileKind::BgmmModel).with_context(context)?;
    model
        .validate()
        .with_context(|| {
            format!(
                "{}: the model is inconsistent; fit it again",
                path.display()
            )
        })
        .with_context(context)?;
    Ok(model)
}

fn predict(a: PredictArgs) -> Result<()> {
    let model = load_model(&a.model)?;
    let cols = parse_cols(&a.inputs)?;
    let cond = model.conditioner(&cols).with_context(|| {
        format!(
            "--inputs {:?} for a model of {} columns",
            a.inputs,
            model.dim()
        )
    })?;
    let q =
        read_matrix(&a.query).with_context(|| format!("reading --query {}", a.query.display()))?;
    if q.ncols() != cols.len() {
        bail!(
            "--query {}: wrong column count: it has {} columns, but --inputs {:?} lists {} input \
             columns (the query holds only the input columns, in that order)",
            a.query.display(),
            q.ncols(),
            a.inputs,
            cols.len()
        );
    }
    if q.nrows() == 0 {
        bail!("--query {}: no query rows", a.query.display());
    }
    let m = model.dim() - cols.len();
    let mut header: Vec<String> = (0..m).map(|i| format!("mean_{i}")).collect();
    for i in 0..m {
        for j in 0..m {
            header.push(format!("cov_{i}_{j}"));
        }
    }
    header.push("log_px".into());
    let mut out = DMatrix::zeros(q.nrows(), m + m * m + 1);
    let mut cov = vec![0.0; m * m];
    let first: Vec<f64> = q.row(0).iter().copied().collect();
    let mut c = cond.condition(&first)?;
    for r in 0..q.nrows() {
        let x: Vec<f64> = q.row(r).iter().copied().collect();
        c.update(&x).with_context(|| format!("query row {r}"))?;
        c.covariance_into(&mut cov);
        for i in 0..m {
            out[(r, i)] = c.mean()[i];
        }
        for (i, v) in cov.iter().enumerate() {
            out[(r, m + i)] = *v;
        }
        out[(r, m + m * m)] = c.log_px();
    }
    let text = to_csv(&header, &out);
    match &a.out {
        Some(path) => lfd_data::write_atomic(path, text.as_bytes())
            .with_context(|| format!("writing --out {}", path.display()))?,
        None => std::io::stdout()
            .lock()
            .write_all(text.as_bytes())
            .context("writing to standard output")?,
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::parse_cols;

    #[test]
    fn columns_parse() {
        assert_eq!(parse_cols("0..4").unwrap(), vec![0, 1, 2, 3]);
        assert_eq!(parse_cols("0,1,2,3").unwrap(), vec![0, 1, 2, 3]);
        assert_eq!(parse_cols("0..=1,5").unwrap(), vec![0, 1, 5]);
        assert!(parse_cols("a..3").is_err());
        assert!(parse_cols("3..3").is_err());
    }
}
