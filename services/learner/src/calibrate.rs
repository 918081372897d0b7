//! `lfd-learner calibrate`: the peg-in-hole camera model from random motion.
//!
//! The learner is the episode's controller: for each robot state (stamp `T`, tick `k`) it
//! waits for the pixel state whose two cameras both have `frame_ns == T`, records
//! `[x_ee, du1, dv1, du2, dv2]` if both cameras are fresh (else drops the sample and counts
//! it), and answers tick `k` with the [`crate::motion::RandomMotion`] velocity. After
//! `--duration-secs` of simulated motion it ends the episode, fits
//! [`lfd_tasks::CalibrationModel`] with the peg-in-hole recipe's calibration fit, writes
//! `DIR/calibration.dataset` and `DIR/calibration.model` (version: the old file's + 1) and
//! publishes the model on `learner/model/calibration`.

use crate::motion::RandomMotion;
use crate::{Reporter, episode_request, existing_version, file_in, finish, publish_model};
use anyhow::{Context, Result, anyhow, bail};
use lfd_data::{Dataset, Demo, PixelSource};
use lfd_msg::learner::LearnerJob;
use lfd_msg::robot::{ControlMode, RobotCommand};
use lfd_msg::sim::{EpisodeAction, EpisodePhase, EpisodeRequest};
use lfd_msg::vision::{PixelState, PixelStatus};
use lfd_msg::{ClockKind, topics, wall_clock_ns};
use lfd_service::{Service, ServiceArgs, Subscriber};
use lfd_tasks::{CalibrationModel, Recipe, Task};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Duration;
use tokio::sync::mpsc;

/// The model's name on `learner/model/{model}` and its files' stem.
pub const MODEL_NAME: &str = "calibration";

/// `calibrate` flags.
#[derive(Debug, Clone, clap::Args)]
pub struct CalibrateArgs {
    /// The folder of `calibration.dataset` and `calibration.model`.
    #[arg(long)]
    pub dir: PathBuf,
    /// Seed of the episode's start and of the random motion.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Simulated time of random motion (seconds).
    #[arg(long, default_value_t = 10.0)]
    pub duration_secs: f64,
    /// How long to wait for a state's pixel state (milliseconds).
    #[arg(long, default_value_t = 2000)]
    pub input_timeout_ms: u64,
    /// Longest wait for a robot state before the job fails (milliseconds).
    #[arg(long, default_value_t = 20_000)]
    pub stall_timeout_ms: u64,
    /// Service flags.
    #[command(flatten)]
    pub service: ServiceArgs,
}

/// The calibration dataset's columns: tip position then the pixel state.
pub fn empty_dataset() -> Dataset {
    Dataset::new(
        MODEL_NAME,
        Some(PixelSource::Tracker),
        &[
            "x_metres",
            "y_metres",
            "z_metres",
            "cam1_du_px",
            "cam1_dv_px",
            "cam2_du_px",
            "cam2_dv_px",
        ],
        &[
            "vx_metres_per_sec",
            "vy_metres_per_sec",
            "vz_metres_per_sec",
        ],
    )
}

/// Runs the job.
pub async fn run(args: CalibrateArgs) -> Result<()> {
    if !(args.duration_secs.is_finite() && args.duration_secs > 0.0) {
        bail!(
            "--duration-secs {}: give a positive number of seconds",
            args.duration_secs
        );
    }
    let service = Service::start("learner", &args.service).await?;
    let mut reporter = Reporter::new(
        &service,
        LearnerJob::Calibrate,
        Task::PegInHole,
        "s",
        args.duration_secs,
    )
    .await?;
    service.set_state(lfd_msg::health::ServiceState::Running);
    let result = job(&service, &mut reporter, &args).await;
    finish(service, reporter, result).await
}

async fn job(service: &Service, reporter: &mut Reporter, args: &CalibrateArgs) -> Result<String> {
    let dataset_path = file_in(&args.dir, &format!("{MODEL_NAME}.dataset"))?;
    let model_path = file_in(&args.dir, &format!("{MODEL_NAME}.model"))?;
    let recipe = Recipe::default_for(Task::PegInHole)
        .calibration
        .ok_or_else(|| anyhow!("the peg-in-hole recipe has no calibration fit"))?;
    let states = service.subscriber(topics::ROBOT_STATE, Some(&[])).await?;
    let pixels = service
        .subscriber(topics::VISION_PIXEL_STATE, Some(&[]))
        .await?;
    let episodes = service.subscriber(topics::SIM_EPISODE, Some(&[])).await?;
    let commands = service.publisher(topics::ROBOT_COMMAND, &[]).await?;
    reporter
        .force("connecting", 0.0, "waiting for the simulator")
        .await?;
    if !commands.wait_for_subscriber(Duration::from_secs(30)).await {
        bail!(
            "nobody subscribes to {} after 30 s: is lfd-sim --scene peg-in-hole --lockstep \
             running (with the same --key-prefix)?",
            commands.key()
        );
    }
    let mut req = EpisodeRequest::new(
        service.header(wall_clock_ns(), ClockKind::Wall),
        EpisodeAction::Reset,
    );
    req.seed = Some(args.seed);
    req.time_limit_secs = Some(args.duration_secs + 5.0);
    let reply = episode_request(service, &req).await?;
    if reply.status.scene != Task::PegInHole.name() {
        bail!(
            "the simulator runs the {} scene: calibration needs lfd-sim --scene peg-in-hole",
            reply.status.scene
        );
    }
    let episode = reply.status.episode;
    let since = reply.status.header.stamp_ns;
    let stall = Duration::from_millis(args.stall_timeout_ms);
    let input_timeout = Duration::from_millis(args.input_timeout_ms);
    let mut pixels_at: BTreeMap<u64, PixelState> = BTreeMap::new();
    let mut motion: Option<(u64, RandomMotion)> = None;
    let mut demo = Demo::default();
    let (mut kept, mut dropped, mut timeouts) = (0usize, 0usize, 0usize);
    loop {
        let state = match tokio::time::timeout(stall, states.recv()).await {
            Ok(Some(s)) => s.msg,
            Ok(None) => bail!("the session closed"),
            Err(_) => bail!(
                "no robot state for {stall:?} in episode {episode}: is lfd-sim --lockstep \
                 running?"
            ),
        };
        while let Some(e) = episodes.try_recv() {
            if e.msg.episode == episode && e.msg.phase == EpisodePhase::Ended {
                bail!(
                    "episode {episode} ended after {:.2} s of motion ({:?}: {}): the random \
                     motion needs {} s",
                    e.msg.time_secs,
                    e.msg.outcome,
                    e.msg.reason,
                    args.duration_secs
                );
            }
        }
        let stamp = state.header.stamp_ns;
        if stamp < since {
            continue; // an earlier episode's
        }
        let (start_ns, m) = motion
            .get_or_insert_with(|| (stamp, RandomMotion::new(args.seed, state.ee_pos_metres)));
        let t_secs = (stamp - *start_ns) as f64 * 1e-9;
        if t_secs >= args.duration_secs - 1e-9 {
            break;
        }
        match wait_pixels(&pixels, &mut pixels_at, stamp, input_timeout).await {
            Some(p) => {
                let fresh = p.pixels.iter().all(|c| c.status == PixelStatus::Fresh);
                match (fresh, p.x_px) {
                    (true, Some(px)) => {
                        let mut x = state.ee_pos_metres.to_vec();
                        x.extend(px);
                        kept += 1;
                        let v = m.velocity(t_secs, &state.ee_pos_metres);
                        demo.push(t_secs, x, v.to_vec());
                    }
                    _ => dropped += 1,
                }
            }
            None => {
                timeouts += 1;
                dropped += 1;
            }
        }
        let v = m.velocity(t_secs, &state.ee_pos_metres);
        let cmd = RobotCommand {
            header: commands.next_header(stamp, ClockKind::Sim),
            tick: state.tick,
            mode: ControlMode::CartesianVelocity,
            values: v.to_vec(),
        };
        commands.put(&cmd).await?;
        pixels_at.retain(|s, _| *s > stamp);
        reporter
            .update(
                "random motion",
                t_secs,
                &format!(
                    "{kept} samples, {dropped} dropped (a camera not fresh{})",
                    if timeouts > 0 {
                        format!(", {timeouts} with no pixel state in time")
                    } else {
                        String::new()
                    }
                ),
            )
            .await?;
    }
    let mut end = EpisodeRequest::new(
        service.header(wall_clock_ns(), ClockKind::Wall),
        EpisodeAction::End,
    );
    end.seed = None;
    episode_request(service, &end).await?;
    let motion_message = format!(
        "{} s of random motion: {kept} samples kept, {dropped} dropped where a camera was not \
         fresh ({timeouts} without a pixel state in time)",
        args.duration_secs
    );
    tracing::info!("{motion_message}");
    if kept < 50 {
        bail!(
            "{motion_message}: too few to fit the camera model (is lfd-vision tracking cam1 and cam2?)"
        );
    }
    let mut dataset = empty_dataset();
    dataset.demos.push(demo);
    reporter.set_unit("iterations", 1.0);
    reporter.force("fitting", 0.0, &motion_message).await?;
    let (tx, mut rx) = mpsc::unbounded_channel();
    let fit = {
        let dataset = dataset.clone();
        tokio::task::spawn_blocking(move || {
            CalibrationModel::fit(&dataset, &recipe, &mut |p| {
                let _ = tx.send(p.clone());
            })
        })
    };
    while let Some(p) = rx.recv().await {
        reporter.set_unit("iterations", p.total.max(1) as f64);
        reporter.update(&p.stage, p.done as f64, &p.message).await?;
    }
    let mut model = fit
        .await
        .context("the fitting thread panicked")?
        .context("fitting the camera model")?;
    let version = existing_version(&model_path, |p| {
        CalibrationModel::load(p)
            .map(|m| m.version)
            .map_err(|e| e.to_string())
    }) + 1;
    model.version = version;
    dataset.save(&dataset_path)?;
    model.save(&model_path)?;
    let summary = format!("{kept} samples of random motion (tracker), {dropped} dropped");
    publish_model(service, MODEL_NAME, version, &model_path, &summary).await?;
    Ok(format!(
        "{} version {version} written; {motion_message}",
        model_path.display()
    ))
}

/// Waits up to `timeout` for the pixel state complete at `stamp`; `None` if it does not come
/// (or a newer one came first).
async fn wait_pixels(
    sub: &Subscriber<PixelState>,
    into: &mut BTreeMap<u64, PixelState>,
    stamp: u64,
    timeout: Duration,
) -> Option<PixelState> {
    let deadline = tokio::time::Instant::now() + timeout;
    loop {
        while let Some(r) = sub.try_recv() {
            let s = r.msg.complete_stamp();
            if s != 0 {
                into.insert(s, r.msg);
            }
        }
        if let Some(p) = into.get(&stamp) {
            return Some(p.clone());
        }
        if into.keys().next_back().is_some_and(|s| *s > stamp) {
            return None;
        }
        match tokio::time::timeout_at(deadline, sub.recv()).await {
            Ok(Some(r)) => {
                let s = r.msg.complete_stamp();
                if s != 0 {
                    into.insert(s, r.msg);
                }
            }
            _ => return None,
        }
    }
}
