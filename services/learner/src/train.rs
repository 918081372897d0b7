//! `lfd-learner train`: fits `DIR/{task}.dataset` with [`lfd_tasks::train`], writes
//! `DIR/{task}.model` (version: the old file's + 1) and publishes it on
//! `learner/model/{task}`.

use crate::{Reporter, existing_version, file_in, finish, parse_task, publish_model};
use anyhow::{Context, Result, bail};
use lfd_data::Dataset;
use lfd_msg::learner::LearnerJob;
use lfd_service::{Service, ServiceArgs};
use lfd_tasks::{Recipe, Task, TaskModel};
use std::path::{Path, PathBuf};
use tokio::sync::mpsc;

/// `train` flags.
#[derive(Debug, Clone, clap::Args)]
pub struct TrainArgs {
    /// The task: obstacle, peg-in-hole or wiping.
    #[arg(long, value_parser = parse_task)]
    pub task: Task,
    /// The folder of the dataset and the model.
    #[arg(long)]
    pub dir: PathBuf,
    /// A recipe (TOML, the fields of `lfd_tasks::Recipe`) instead of the task's default.
    #[arg(long)]
    pub recipe: Option<PathBuf>,
    /// The fit seed of the recipe's BGMMs (default: the recipe's own).
    #[arg(long)]
    pub fit_seed: Option<u64>,
    /// Service flags.
    #[command(flatten)]
    pub service: ServiceArgs,
}

/// Reads a TOML recipe for `task`; errors name the file (and the line and field).
pub fn load_recipe(path: &Path, task: Task) -> Result<Recipe> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let recipe: Recipe =
        toml::from_str(&text).with_context(|| format!("{}: not a valid recipe", path.display()))?;
    if recipe.task != task {
        bail!(
            "{}: the recipe is for {}, not {task}",
            path.display(),
            recipe.task
        );
    }
    Ok(recipe)
}

/// Runs the job.
pub async fn run(args: TrainArgs) -> Result<()> {
    let service = Service::start("learner", &args.service).await?;
    let reporter = Reporter::new(&service, LearnerJob::Train, args.task, "steps", 1.0).await?;
    service.set_state(lfd_msg::health::ServiceState::Running);
    let mut reporter = reporter;
    let result = job(&service, &mut reporter, &args).await;
    finish(service, reporter, result).await
}

async fn job(service: &Service, reporter: &mut Reporter, args: &TrainArgs) -> Result<String> {
    let task = args.task;
    let dataset_path = args.dir.join(format!("{}.dataset", task.name()));
    let model_path = file_in(&args.dir, &format!("{}.model", task.name()))?;
    let recipe = match &args.recipe {
        Some(p) => load_recipe(p, task)?,
        None => Recipe::default_for(task),
    };
    let recipe = match args.fit_seed {
        Some(s) => recipe.with_seed(s),
        None => recipe,
    };
    reporter
        .force(
            "loading",
            0.0,
            &format!("reading {}", dataset_path.display()),
        )
        .await?;
    let dataset = Dataset::load(&dataset_path)?;
    check_dataset(&dataset, task, &dataset_path)?;
    let started = std::time::Instant::now();
    let (tx, mut rx) = mpsc::unbounded_channel();
    let fit = {
        let recipe = recipe.clone();
        let dataset = dataset.clone();
        tokio::task::spawn_blocking(move || {
            lfd_tasks::train(std::slice::from_ref(&dataset), &recipe, &mut |p| {
                let _ = tx.send(p.clone());
            })
        })
    };
    while let Some(p) = rx.recv().await {
        reporter.set_unit("steps", p.total.max(1) as f64);
        reporter.update(&p.stage, p.done as f64, &p.message).await?;
    }
    let mut model = fit
        .await
        .context("the training thread panicked")?
        .with_context(|| format!("training {task} on {}", dataset_path.display()))?;
    let fit_secs = started.elapsed().as_secs_f64();
    let version = existing_version(&model_path, |p| {
        TaskModel::load(p)
            .map(|m| m.version)
            .map_err(|e| e.to_string())
    }) + 1;
    model.version = version;
    model.save(&model_path)?;
    let summary = summary_of(&dataset);
    publish_model(service, task.name(), version, &model_path, &summary).await?;
    Ok(format!(
        "{} version {version} written in {fit_secs:.1} s of fitting, from {summary}",
        model_path.display()
    ))
}

/// `N demonstrations (source), T s`.
pub fn summary_of(dataset: &Dataset) -> String {
    let source = match dataset.pixel_source {
        Some(lfd_data::PixelSource::Tracker) => " (tracker)",
        Some(lfd_data::PixelSource::ProjectedGroundTruth) => " (projected ground truth)",
        None => "",
    };
    format!(
        "{} demonstrations{source}, {:.1} s",
        dataset.demos.len(),
        dataset.total_duration_secs()
    )
}

/// The dataset's shape must be the task's.
pub fn check_dataset(dataset: &Dataset, task: Task, path: &Path) -> Result<()> {
    let (nx, nu) = (dataset.state_names.len(), dataset.command_names.len());
    if nx != task.state_dim() || nu != task.command_dim() {
        bail!(
            "{}: {nx} state and {nu} command columns, but {task} has {} and {}: is it another \
             task's dataset?",
            path.display(),
            task.state_dim(),
            task.command_dim()
        );
    }
    if dataset.demos.is_empty() {
        bail!(
            "{}: no demonstrations: record some first (lfd-learner record)",
            path.display()
        );
    }
    Ok(())
}
