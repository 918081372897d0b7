//! The learning stages: `lfd calibrate`, `lfd demos record TASK`, `lfd train TASK`, and the
//! stages `lfd run TASK --policy COMBO` runs first when the cache lacks their files.
//!
//! Each stage starts the services it needs (as `lfd run` does: process groups, logs,
//! readiness), then `lfd-learner` with the stage's subcommand as the job, shows the job's
//! progress from `learner/progress` (a progress bar on a terminal, plain lines otherwise),
//! and stops the services when the learner exits. The files live in the cache directory
//! (`--cache`, else `$LFD_CACHE_DIR`, else `$XDG_CACHE_HOME/lfd/pipeline`, else
//! `~/.cache/lfd/pipeline`):
//!
//! | stage | services | writes |
//! | --- | --- | --- |
//! | calibrate | lfd-sim (peg-in-hole, lockstep), lfd-vision | `calibration.model` (and `calibration.dataset`) |
//! | record | lfd-sim (lockstep), lfd-vision (peg-in-hole), lfd-expert | `{task}.dataset` |
//! | train | - | `{task}.model` |
//!
//! `{task}` is `obstacle`, `peg_in_hole` or `wiping`.

pub use crate::cache::{StageFiles, cache_dir};
use crate::run_args::RunArgs;
use crate::supervisor::launch::{self, Spec};
use crate::supervisor::{Stop, SuperviseArgs, Supervisor, required_edges};
use anyhow::{Context, Result, anyhow};
use lfd_deploy::Task;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// A learned task on the command line (`obstacle`, `peg-in-hole`, `wiping`).
fn parse_task(s: &str) -> Result<lfd_tasks::Task, String> {
    s.parse().map_err(|e: lfd_tasks::TaskError| e.to_string())
}

/// The run task (scene and service names) of a learned task.
fn run_task(task: lfd_tasks::Task) -> Task {
    match task {
        lfd_tasks::Task::Obstacle => Task::Obstacle,
        lfd_tasks::Task::PegInHole => Task::PegInHole,
        lfd_tasks::Task::Wiping => Task::Wiping,
    }
}

/// The cache directory flag.
#[derive(Debug, Clone, clap::Args)]
pub struct CacheArg {
    /// The stage files' directory (default: `$LFD_CACHE_DIR`, else
    /// `$XDG_CACHE_HOME/lfd/pipeline`, else `~/.cache/lfd/pipeline`).
    #[arg(long, value_name = "DIR")]
    pub cache: Option<PathBuf>,
}

/// Arguments of `lfd calibrate`.
#[derive(Debug, clap::Args)]
pub struct CalibrateArgs {
    /// Seed of the random motion.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Length of the random motion (seconds of simulated time; default: the learner's, 10).
    #[arg(long, value_name = "SECS")]
    pub duration_secs: Option<f64>,
    #[command(flatten)]
    pub cache: CacheArg,
    #[command(flatten)]
    pub sup: SuperviseArgs,
}

/// `lfd demos` subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum DemosCommand {
    /// Record demonstrations of the scripted expert into the cache (`{task}.dataset`).
    Record(RecordArgs),
}

/// Arguments of `lfd demos record`.
#[derive(Debug, clap::Args)]
pub struct RecordArgs {
    /// The task: obstacle, peg-in-hole or wiping.
    #[arg(value_parser = parse_task)]
    pub task: lfd_tasks::Task,
    /// How many demonstrations (default: the learner's, obstacle 13, peg-in-hole 19, wiping 8).
    #[arg(long, value_name = "N")]
    pub demos: Option<u64>,
    /// Seed of the first demonstration.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    #[command(flatten)]
    pub cache: CacheArg,
    #[command(flatten)]
    pub sup: SuperviseArgs,
}

/// Arguments of `lfd train`.
#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    /// The task: obstacle, peg-in-hole or wiping.
    #[arg(value_parser = parse_task)]
    pub task: lfd_tasks::Task,
    /// A recipe file (TOML; default: the task's recipe).
    #[arg(long, value_name = "FILE")]
    pub recipe: Option<PathBuf>,
    #[command(flatten)]
    pub cache: CacheArg,
    #[command(flatten)]
    pub sup: SuperviseArgs,
}

use crate::runtime;

fn create_dir(dir: &Path) -> Result<(), Stop> {
    std::fs::create_dir_all(dir)
        .with_context(|| format!("creating the cache directory {}", dir.display()))
        .map_err(Stop::Error)
}

/// Errors unless the learner wrote `path`.
fn written(path: &Path) -> Result<(), Stop> {
    if path.exists() {
        Ok(())
    } else {
        Err(Stop::Error(anyhow!(
            "lfd-learner exited with success but {} does not exist",
            path.display()
        )))
    }
}

/// The learner with `args` (its subcommand and flags).
fn learner_spec(args: Vec<String>) -> Spec {
    Spec {
        name: "learner",
        bin: "lfd-learner",
        args,
    }
}

/// Calibration: lfd-sim (peg-in-hole, lockstep), lfd-vision, `lfd-learner calibrate`.
async fn calibrate_stage(
    sup: &mut Supervisor,
    dir: &Path,
    seed: u64,
    duration_secs: Option<f64>,
) -> Result<(), Stop> {
    create_dir(dir)?;
    let mut args = vec![
        "calibrate".to_owned(),
        "--dir".to_owned(),
        dir.display().to_string(),
        "--seed".to_owned(),
        seed.to_string(),
    ];
    if let Some(d) = duration_secs {
        args.extend(["--duration-secs".to_owned(), d.to_string()]);
    }
    let learner = learner_spec(args);
    let services = [
        launch::vision_spec(),
        launch::sim_spec("peg-in-hole", false),
    ];
    sup.check_bins(&services)?;
    sup.check_bins(std::slice::from_ref(&learner))?;
    for s in &services {
        sup.start(s, false, true).await?;
    }
    sup.wait_edges(&[("sim", "camera/cam1/frame"), ("sim", "camera/cam2/frame")])
        .await?;
    sup.job(&learner, "calibrate").await?;
    sup.end_stage().await;
    let path = StageFiles::new(dir, lfd_tasks::Task::PegInHole).calibration;
    written(&path)?;
    let text = format!(
        "{}: calibration model written to {}",
        sup.who,
        path.display()
    );
    sup.line(&text);
    Ok(())
}

/// Recording: lfd-sim (lockstep), lfd-vision (peg-in-hole), lfd-expert, `lfd-learner record`.
async fn record_stage(
    sup: &mut Supervisor,
    task: lfd_tasks::Task,
    dir: &Path,
    demos: Option<u64>,
    seed: Option<u64>,
) -> Result<(), Stop> {
    create_dir(dir)?;
    let rt = run_task(task);
    let mut args = vec![
        "record".to_owned(),
        "--task".to_owned(),
        rt.name().to_owned(),
        "--dir".to_owned(),
        dir.display().to_string(),
    ];
    if let Some(n) = demos {
        args.extend(["--demos".to_owned(), n.to_string()]);
    }
    if let Some(s) = seed {
        args.extend(["--seed".to_owned(), s.to_string()]);
    }
    let learner = learner_spec(args);
    let mut services = Vec::new();
    if rt == Task::PegInHole {
        services.push(launch::peg_vision_spec());
    }
    services.extend([launch::expert_spec(rt), launch::sim_spec(rt.name(), false)]);
    sup.check_bins(&services)?;
    sup.check_bins(std::slice::from_ref(&learner))?;
    for s in &services {
        sup.start(s, false, true).await?;
    }
    sup.wait_edges(&required_edges(rt, "expert")).await?;
    sup.job(&learner, "record").await?;
    sup.end_stage().await;
    let path = StageFiles::new(dir, task).dataset;
    written(&path)?;
    let text = format!("{}: demonstrations written to {}", sup.who, path.display());
    sup.line(&text);
    Ok(())
}

/// Errors naming the dataset and the command that records it when it is missing.
fn check_dataset(task: lfd_tasks::Task, dir: &Path) -> Result<()> {
    let path = StageFiles::new(dir, task).dataset;
    if path.exists() {
        return Ok(());
    }
    Err(anyhow!(
        "no demonstrations to train on: {} does not exist; record them first with `lfd demos \
         record {}{}`",
        path.display(),
        run_task(task).name(),
        if dir == cache_dir(None).unwrap_or_default() {
            String::new()
        } else {
            format!(" --cache {}", dir.display())
        }
    ))
}

/// Training: `lfd-learner train` on the cached dataset.
async fn train_stage(
    sup: &mut Supervisor,
    task: lfd_tasks::Task,
    dir: &Path,
    recipe: Option<&Path>,
    fit_seed: Option<u64>,
) -> Result<(), Stop> {
    check_dataset(task, dir)?;
    let mut args = vec![
        "train".to_owned(),
        "--task".to_owned(),
        run_task(task).name().to_owned(),
        "--dir".to_owned(),
        dir.display().to_string(),
    ];
    if let Some(r) = recipe {
        args.extend(["--recipe".to_owned(), r.display().to_string()]);
    }
    if let Some(s) = fit_seed {
        args.extend(["--fit-seed".to_owned(), s.to_string()]);
    }
    let learner = learner_spec(args);
    sup.check_bins(std::slice::from_ref(&learner))?;
    sup.job(&learner, "train").await?;
    sup.end_stage().await;
    let path = StageFiles::new(dir, task).model;
    written(&path)?;
    let text = format!("{}: model written to {}", sup.who, path.display());
    sup.line(&text);
    Ok(())
}

/// `lfd calibrate`.
pub fn calibrate(args: CalibrateArgs) -> Result<ExitCode> {
    let dir = cache_dir(args.cache.cache)?;
    runtime()?.block_on(async {
        let mut sup = Supervisor::open(&args.sup, "lfd calibrate", false).await?;
        let result = calibrate_stage(&mut sup, &dir, args.seed, args.duration_secs).await;
        Ok(sup.finish(result).await)
    })
}

/// `lfd demos record`.
pub fn record(args: RecordArgs) -> Result<ExitCode> {
    let dir = cache_dir(args.cache.cache)?;
    runtime()?.block_on(async {
        let mut sup = Supervisor::open(&args.sup, "lfd demos record", false).await?;
        let result = record_stage(&mut sup, args.task, &dir, args.demos, Some(args.seed)).await;
        Ok(sup.finish(result).await)
    })
}

/// `lfd train`.
pub fn train(args: TrainArgs) -> Result<ExitCode> {
    let dir = cache_dir(args.cache.cache)?;
    // Before anything starts: the dataset must be there.
    check_dataset(args.task, &dir)?;
    runtime()?.block_on(async {
        let mut sup = Supervisor::open(&args.sup, "lfd train", false).await?;
        let result = train_stage(&mut sup, args.task, &dir, args.recipe.as_deref(), None).await;
        Ok(sup.finish(result).await)
    })
}

fn modified(path: &Path) -> Option<std::time::SystemTime> {
    std::fs::metadata(path).and_then(|m| m.modified()).ok()
}

/// Reads every file of the cache that `lfd run` would use as it is (envelope, format, version,
/// checksum, payload): a damaged one is an error naming it and what is wrong, before anything
/// starts and without touching the cache (it is never rebuilt behind the user's back, nor used).
fn check_cached(task: lfd_tasks::Task, files: &StageFiles) -> Result<()> {
    let unusable = |what: &str, path: &Path, e: &dyn std::fmt::Display| {
        anyhow!(
            "the cached {what} {} is unusable: {e}; the cache was left as it is: run again with \
             --retrain to rebuild it (or delete the file)",
            path.display()
        )
    };
    if task == lfd_tasks::Task::PegInHole && files.calibration.exists() {
        lfd_tasks::CalibrationModel::load(&files.calibration)
            .map_err(|e| unusable("calibration model", &files.calibration, &e))?;
    }
    if files.dataset.exists() {
        lfd_data::Dataset::load(&files.dataset)
            .map_err(|e| unusable("demonstrations", &files.dataset, &e))?;
    }
    if files.model.exists() {
        lfd_tasks::TaskModel::load(&files.model)
            .map_err(|e| unusable("model", &files.model, &e))?;
    }
    Ok(())
}

/// What a cached dataset or calibration was made from: the `.key` file beside it holds one
/// line (the learn seed, the number of demonstrations, [`DEMONSTRATIONS_VERSION`]), and a
/// file whose key differs is made again. A file without a key file (placed by hand, or made
/// by an older version) is used as it is. The model is checked against the recipe it holds
/// ([`lfd_tasks::TaskModel::made_with`]): a changed recipe, fit seed or model code retrains.
/// This is the key file's path: `{file}.key`.
fn key_path(file: &Path) -> PathBuf {
    let mut name = file.file_name().unwrap_or_default().to_os_string();
    name.push(".key");
    file.with_file_name(name)
}

/// Version of how demonstrations are recorded (the simulator's demonstration episodes, the
/// experts), part of the dataset's cache key: 2, obstacle demonstrations settle 0.6 s at the
/// goal after their success; 3, wiping demonstrations last 23 s (the cyclic one) and 6.5 s
/// (the recoveries) instead of 20 s each, and their approach joins the circle moving along it;
/// 4, peg-in-hole's pixel states are measured down into the hole (the tracker's
/// `Occlusion::PegInTube`), not held from above the rim; 5, every second wiping recovery
/// starts just above the board off the circle (`robot_sim::episodes::wiping_recovery_on_board`);
/// 6, the cameras render without multisampling and with 12-slice round geoms
/// (`robot_sim::scenes::RenderQuality::DEFAULT`), so the tracked pixels differ slightly.
const DEMONSTRATIONS_VERSION: u32 = 6;

/// Version of how the camera calibration is recorded and tracked, part of its cache key: 2,
/// the tracker's `Occlusion::PegInTube`; 3, the cameras' `RenderQuality::DEFAULT` (as
/// [`DEMONSTRATIONS_VERSION`] 6).
const CALIBRATION_VERSION: u32 = 3;

/// `Some(why)` when `file` is missing or its key is not `key`.
fn stale_key(file: &Path, key: &str, what: &str) -> Option<String> {
    if !file.exists() {
        return Some("not in the cache".into());
    }
    match std::fs::read_to_string(key_path(file)) {
        Ok(k) if k.trim() == key => None,
        Ok(k) => Some(format!(
            "the cached {what} was made from `{}`, now `{key}`",
            k.trim()
        )),
        // Made by hand or by an older version: used as it is (`--retrain` remakes it).
        Err(_) => None,
    }
}

fn write_key(file: &Path, key: &str) -> Result<(), Stop> {
    let path = key_path(file);
    std::fs::write(&path, format!("{key}\n"))
        .map_err(|e| Stop::Error(anyhow!("writing {}: {e}", path.display())))
}

/// The keys of the stage files for `args` (calibration, dataset) and the recipe the model
/// must have been trained with.
fn stage_keys(
    task: lfd_tasks::Task,
    args: &RunArgs,
) -> Result<(String, String, lfd_tasks::Recipe), Stop> {
    let seed = args.learn_seed;
    let recipe = match &args.recipe {
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .map_err(|e| Stop::Error(anyhow!("reading {}: {e}", p.display())))?;
            toml::from_str::<lfd_tasks::Recipe>(&text)
                .map_err(|e| Stop::Error(anyhow!("{}: not a valid recipe: {e}", p.display())))?
        }
        None => lfd_tasks::Recipe::default_for(task),
    }
    .with_seed(seed);
    let demos = args
        .demos
        .map_or_else(|| "default".to_owned(), |n| n.to_string());
    Ok((
        format!("calibration v{CALIBRATION_VERSION} learn-seed {seed}"),
        format!("demonstrations v{DEMONSTRATIONS_VERSION} learn-seed {seed} demos {demos}"),
        recipe,
    ))
}

/// `Some(why)` when the cached model is missing or was not trained with `recipe` by the
/// current model code.
fn stale_model(path: &Path, recipe: &lfd_tasks::Recipe) -> Option<String> {
    if !path.exists() {
        return Some("not in the cache".into());
    }
    match lfd_tasks::TaskModel::load(path) {
        Ok(m) => m
            .made_with(recipe)
            .err()
            .map(|e| format!("the cached model was {e}")),
        Err(e) => Some(format!("the cached model is unusable: {e}")),
    }
}

/// The stages `lfd run TASK --policy COMBO` needs first: each whose file the cache lacks or
/// that was made otherwise (another learn seed, number of demonstrations or recording version
/// by its key file; a model by its recipe and code version), every one with `--retrain`, and
/// training also when the dataset is newer than the model; the files for the policy server.
/// Without `--retrain`, a cached file that does not read back (truncated, corrupt, another
/// format or version) is an error naming it ([`check_cached`]).
pub(crate) async fn ensure_stages(
    sup: &mut Supervisor,
    task: lfd_tasks::Task,
    dir: &Path,
    args: &RunArgs,
) -> Result<StageFiles, Stop> {
    let files = StageFiles::new(dir, task);
    let who = sup.who.clone();
    if !args.retrain {
        check_cached(task, &files).map_err(Stop::Error)?;
    }
    let (calibration_key, dataset_key, recipe) = stage_keys(task, args)?;
    let seed = args.learn_seed;
    let mut calibrated = false;
    if task == lfd_tasks::Task::PegInHole {
        let why = if args.retrain {
            Some("--retrain".to_owned())
        } else {
            stale_key(&files.calibration, &calibration_key, "calibration model")
        };
        if let Some(why) = why {
            sup.line(&format!(
                "{who}: stage calibrate ({}): {why}",
                files.calibration.display(),
            ));
            sup.log_tag = "calibrate-".into();
            calibrate_stage(sup, dir, seed, None).await?;
            write_key(&files.calibration, &calibration_key)?;
            calibrated = true;
        } else {
            sup.line(&format!(
                "{who}: using the cached calibration model {} (--retrain to redo it)",
                files.calibration.display()
            ));
        }
    }
    let why = if args.retrain {
        Some("--retrain".to_owned())
    } else {
        stale_key(&files.dataset, &dataset_key, "demonstrations")
    };
    let recorded = if let Some(why) = why {
        sup.line(&format!(
            "{who}: stage record ({}): {why}",
            files.dataset.display()
        ));
        sup.log_tag = "record-".into();
        record_stage(sup, task, dir, args.demos, Some(seed)).await?;
        write_key(&files.dataset, &dataset_key)?;
        true
    } else {
        sup.line(&format!(
            "{who}: using the cached demonstrations {} (--retrain to record them again)",
            files.dataset.display()
        ));
        false
    };
    let stale = matches!(
        (modified(&files.dataset), modified(&files.model)),
        (Some(d), Some(m)) if d > m
    );
    let why = if args.retrain {
        Some("--retrain".to_owned())
    } else if recorded {
        Some("new demonstrations".to_owned())
    } else if calibrated {
        Some("a new calibration".to_owned())
    } else if stale {
        Some("the demonstrations are newer than the model".to_owned())
    } else {
        stale_model(&files.model, &recipe)
    };
    if let Some(why) = why {
        sup.line(&format!(
            "{who}: stage train ({}): {why}",
            files.model.display()
        ));
        sup.log_tag = "train-".into();
        train_stage(sup, task, dir, args.recipe.as_deref(), Some(seed)).await?;
    } else {
        sup.line(&format!(
            "{who}: using the cached model {} (--retrain to train again)",
            files.model.display()
        ));
    }
    Ok(files)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stage_file_is_stale_when_missing_or_its_key_differs_not_without_a_key() {
        let dir = std::env::temp_dir().join(format!("lfd-stage-keys-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("obstacle.dataset");
        let _ = std::fs::remove_file(&file);
        let _ = std::fs::remove_file(key_path(&file));
        let key = "demonstrations v3 learn-seed 1 demos default";
        assert_eq!(
            stale_key(&file, key, "demonstrations").as_deref(),
            Some("not in the cache")
        );
        std::fs::write(&file, b"data").unwrap();
        // Placed by hand (no key file): used as it is.
        assert_eq!(stale_key(&file, key, "demonstrations"), None);
        write_key(&file, key).unwrap();
        assert_eq!(key_path(&file), dir.join("obstacle.dataset.key"));
        assert_eq!(stale_key(&file, key, "demonstrations"), None);
        let other = "demonstrations v3 learn-seed 2 demos default";
        let why = stale_key(&file, other, "demonstrations").unwrap();
        assert!(
            why.contains("learn-seed 1") && why.contains("learn-seed 2"),
            "{why}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
