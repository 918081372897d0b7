//! # lfd_learner: the learner service
//!
//! `lfd-learner` runs one job and exits (0 on success, non-zero with the reason otherwise):
//!
//! - `calibrate --dir DIR [--seed S] [--duration-secs 10]`: with `lfd-sim --scene peg-in-hole
//!   --lockstep` and `lfd-vision` running, it resets an episode and is its controller: it
//!   answers every robot state with a `cartesian_velocity` command naming the state's tick,
//!   the random motion of [`motion`], after waiting for the pixel state of the state's stamp.
//!   It records `[x_ee, du1, dv1, du2, dv2]` where both cameras are fresh (the other samples
//!   are dropped and counted), fits the camera model ([`lfd_tasks::CalibrationModel`]) and
//!   writes `DIR/calibration.dataset` and `DIR/calibration.model`, then publishes the model
//!   on `learner/model/calibration`;
//! - `record --task T --dir DIR [--demos N] [--seed S]`: with `lfd-sim --lockstep` (and
//!   `lfd-vision` for peg-in-hole) and `lfd-expert` (`--wait-pixels` for peg-in-hole) running,
//!   it listens: for demonstration `i` it resets with a seed of the stream of `S` and
//!   `demonstration = i`, records the task state and the expert's command of every tick until
//!   the episode ends, and keeps it if it succeeded (a failed one is redone with the next seed,
//!   at most [`MAX_ATTEMPTS`] times); it writes `DIR/{task}.dataset`;
//! - `train --task T --dir DIR [--recipe FILE]`: fits `DIR/{task}.dataset` with
//!   [`lfd_tasks::train`] (the task's default recipe, or a TOML [`lfd_tasks::Recipe`]),
//!   writes `DIR/{task}.model` and publishes it on `learner/model/{task}`.
//!
//! Models carry a version: the learner reads the version of the file it replaces (0 when
//! there is none or it cannot be read) and writes the next one; the `ModelUpdate` carries it
//! with the file's bytes exactly as written. Every job publishes `LearnerProgress` on
//! `learner/progress` a few times per second and a last one with `finished` set (and `error`
//! on failure). Files are written atomically through `lfd_data` (a failed job leaves the old
//! files as they were).
//!
//! The service flags (`lfd_service::ServiceArgs`, default `--name learner`) follow the subcommand:
//!
//! ```text
//! lfd-learner train --task obstacle --dir data --connect tcp/127.0.0.1:7447
//! ```

pub mod calibrate;
pub mod motion;
pub mod record;
pub mod train;

use anyhow::{Context, Result, anyhow, bail};
use clap::{Parser, Subcommand};
use lfd_msg::learner::{LearnerJob, LearnerProgress, ModelUpdate};
use lfd_msg::sim::{EpisodeReply, EpisodeRequest};
use lfd_msg::{ClockKind, topics, wall_clock_ns};
use lfd_service::{Publisher, Service};
use lfd_tasks::Task;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Attempts per demonstration before `record` gives up (as robot_sim's demonstrators).
pub const MAX_ATTEMPTS: usize = 4;
/// Progress messages per second at most (the final one is always sent).
pub const PROGRESS_PER_SEC: f64 = 5.0;

/// The command line.
#[derive(Debug, Parser)]
#[command(
    name = "lfd-learner",
    version,
    about = "Calibrates the cameras, records demonstrations, trains and publishes the models"
)]
pub struct Cli {
    /// The job.
    #[command(subcommand)]
    pub job: Job,
}

/// One job of the learner.
#[derive(Debug, Subcommand)]
pub enum Job {
    /// Random motion through lfd-sim (peg-in-hole, lockstep) and lfd-vision; fits the camera
    /// model.
    Calibrate(calibrate::CalibrateArgs),
    /// Records the scripted expert's demonstrations (lfd-sim --lockstep and lfd-expert).
    Record(record::RecordArgs),
    /// Fits a task's models from its dataset.
    Train(train::TrainArgs),
}

/// Parses a task name (`obstacle`, `peg-in-hole` or `peg_in_hole`, `wiping`).
pub fn parse_task(s: &str) -> Result<Task, String> {
    s.parse::<Task>().map_err(|e| e.to_string())
}

/// Runs the job of `cli`.
pub async fn run(cli: Cli) -> Result<()> {
    match cli.job {
        Job::Calibrate(a) => calibrate::run(a).await,
        Job::Record(a) => record::run(a).await,
        Job::Train(a) => train::run(a).await,
    }
}

/// Publishes a job's progress on `learner/progress` (at most [`PROGRESS_PER_SEC`] per second)
/// and logs it.
#[derive(Debug)]
pub struct Reporter {
    publisher: Publisher<LearnerProgress>,
    job: LearnerJob,
    task: String,
    unit: String,
    total: f64,
    last_sent: Option<Instant>,
    last_logged: Option<Instant>,
}

impl Reporter {
    /// A reporter for `job` on `task` measured in `unit`, `total` of them.
    pub async fn new(
        service: &Service,
        job: LearnerJob,
        task: Task,
        unit: &str,
        total: f64,
    ) -> Result<Self> {
        let publisher = service.publisher(topics::LEARNER_PROGRESS, &[]).await?;
        // Give subscribers (a supervisor's progress bar) a moment to be known: progress
        // published before is lost (not an error: nobody may be watching).
        publisher.wait_for_subscriber(Duration::from_secs(2)).await;
        Ok(Reporter {
            publisher,
            job,
            task: task.name().to_owned(),
            unit: unit.to_owned(),
            total,
            last_sent: None,
            last_logged: None,
        })
    }

    /// Changes the unit and total (a new phase of the job, e.g. fitting after recording).
    pub fn set_unit(&mut self, unit: &str, total: f64) {
        self.unit = unit.to_owned();
        self.total = total;
    }

    /// Reports progress, unless the last report was less than 1 / [`PROGRESS_PER_SEC`] ago.
    pub async fn update(&mut self, stage: &str, done: f64, message: &str) -> Result<()> {
        if self
            .last_sent
            .is_some_and(|t| t.elapsed().as_secs_f64() < 1.0 / PROGRESS_PER_SEC)
        {
            return Ok(());
        }
        self.send(stage, done, message, false, None).await
    }

    /// Reports progress now (stage changes).
    pub async fn force(&mut self, stage: &str, done: f64, message: &str) -> Result<()> {
        self.send(stage, done, message, false, None).await
    }

    /// The job's last report: `finished`, with `error` on failure.
    pub async fn finish(&mut self, result: &Result<String>) -> Result<()> {
        match result {
            Ok(message) => {
                let total = self.total;
                self.send("done", total, message, true, None).await
            }
            Err(e) => {
                let text = clip(&format!("{e:#}"));
                self.send("failed", 0.0, &text, true, Some(text.clone()))
                    .await
            }
        }
    }

    async fn send(
        &mut self,
        stage: &str,
        done: f64,
        message: &str,
        finished: bool,
        error: Option<String>,
    ) -> Result<()> {
        let log_now = finished || self.last_logged.is_none_or(|t| t.elapsed().as_secs() >= 1);
        if log_now {
            tracing::info!(job = ?self.job, task = %self.task, stage, done, total = self.total, unit = %self.unit, "{message}");
            self.last_logged = Some(Instant::now());
        }
        let msg = LearnerProgress {
            header: self.publisher.next_header(wall_clock_ns(), ClockKind::Wall),
            job: self.job,
            task: self.task.clone(),
            stage: clip(stage),
            done: if done.is_finite() { done.max(0.0) } else { 0.0 },
            total: if self.total.is_finite() {
                self.total.max(0.0)
            } else {
                0.0
            },
            unit: self.unit.chars().take(64).collect(),
            message: clip(message),
            finished,
            error,
        };
        self.publisher.put(&msg).await?;
        self.last_sent = Some(Instant::now());
        Ok(())
    }
}

/// At most 1000 bytes of `s`, cut at a character boundary.
fn clip(s: &str) -> String {
    let mut end = s.len().min(1000);
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    s[..end].to_owned()
}

/// Ends a job: sends its final report (`result`: the summary, or the error), stops the
/// service after a short linger (so that the last messages leave before the session closes),
/// and returns the job's result.
pub async fn finish(
    service: Service,
    mut reporter: Reporter,
    result: Result<String>,
) -> Result<()> {
    if let Err(e) = reporter.finish(&result).await {
        tracing::warn!(error = %e, "cannot publish the final progress");
    }
    tokio::time::sleep(Duration::from_millis(300)).await;
    service.stop().await?;
    result.map(|_| ())
}

/// How long [`episode_request`] retries a query nobody answers (the simulator's queryable may
/// not be known yet right after the learner's session opened).
pub const EPISODE_QUERY_PATIENCE: Duration = Duration::from_secs(15);

/// Sends an episode-control request to the simulator; its reply, or its refusal as an error.
/// A query with no reply is retried for [`EPISODE_QUERY_PATIENCE`].
pub async fn episode_request(service: &Service, req: &EpisodeRequest) -> Result<EpisodeReply> {
    let key = service.key(topics::SIM_EPISODE_CONTROL, &[])?;
    let payload = lfd_msg::encode(req)?;
    let deadline = Instant::now() + EPISODE_QUERY_PATIENCE;
    loop {
        let replies = service
            .session()
            .get(key.clone())
            .payload(payload.clone())
            .timeout(Duration::from_secs(20))
            .await
            .map_err(|e| anyhow!("querying {key}: {e}"))?;
        if let Ok(reply) = replies.recv_async().await {
            return match reply.result() {
                Ok(sample) => Ok(lfd_msg::decode(&sample.payload().to_bytes())?),
                Err(e) => bail!(
                    "{key} refused {:?}: {}",
                    req.action,
                    String::from_utf8_lossy(&e.payload().to_bytes())
                ),
            };
        }
        if Instant::now() >= deadline {
            bail!(
                "no reply from {key} within {EPISODE_QUERY_PATIENCE:?}: is lfd-sim running (with \
                 the same --key-prefix)?"
            );
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

/// The version of the model file at `path` (0 when there is none); `read_version` decodes it.
/// A file that exists but cannot be read is reported and counts as 0.
pub fn existing_version(
    path: &Path,
    read_version: impl FnOnce(&Path) -> std::result::Result<u64, String>,
) -> u64 {
    if !path.exists() {
        return 0;
    }
    match read_version(path) {
        Ok(v) => v,
        Err(e) => {
            tracing::warn!(file = %path.display(), error = %e, "cannot read the old model's version: writing version 1");
            0
        }
    }
}

/// Publishes a model file on `learner/model/{model}` (waiting up to 2 s for a subscriber to
/// be known; a model nobody listens to is still written to disk).
pub async fn publish_model(
    service: &Service,
    model: &str,
    version: u64,
    path: &Path,
    summary: &str,
) -> Result<()> {
    let file = lfd_data::read_file(path)?;
    let publisher = service.publisher(topics::LEARNER_MODEL, &[model]).await?;
    if !publisher.wait_for_subscriber(Duration::from_secs(2)).await {
        tracing::info!(
            model,
            "no subscriber for the model update (published anyway)"
        );
    }
    let msg = ModelUpdate {
        header: publisher.next_header(wall_clock_ns(), ClockKind::Wall),
        model: model.to_owned(),
        version,
        file,
        summary: clip(summary),
    };
    publisher
        .put(&msg)
        .await
        .with_context(|| format!("publishing {}", path.display()))?;
    tracing::info!(model, version, file = %path.display(), "model published");
    Ok(())
}

/// `DIR/NAME`, creating `DIR` if needed.
pub fn file_in(dir: &Path, name: &str) -> Result<PathBuf> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    Ok(dir.join(name))
}
