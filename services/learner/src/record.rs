//! `lfd-learner record`: records the scripted expert's demonstrations through the services.
//!
//! The learner only listens (robot/state, robot/command, vision/pixel_state, sim/episode) and
//! resets episodes through the simulator's episode-control queryable; `lfd-expert` is the
//! controller. Every message is keyed by its stamp (the simulation clock, which never goes
//! back), so that messages of an earlier episode are never mixed in: the state of stamp `T`,
//! the command whose header is stamped `T` (naming the state's tick), and for peg-in-hole the
//! pixel state whose two cameras both have `frame_ns == T`.
//!
//! The task state x: obstacle `q` (7), peg-in-hole the pixel state `x_px` (4, tracker values,
//! held ones included, a camera tick without a valid pixel state dropped and counted), wiping
//! `[ee_pos; ee_vel]` (6); u: the expert's command values of that tick. Peg-in-hole is
//! sampled at the camera rate: with `lfd-sim --camera-hz` below the control rate only the
//! camera ticks are samples, and the dataset's sample period is the camera period (the
//! policy server holds the last pixel state in between, `lfd_policy::pixels`).

use crate::{MAX_ATTEMPTS, Reporter, episode_request, file_in, finish, parse_task};
use anyhow::{Result, bail};
use lfd_data::{Dataset, Demo, PixelSource};
use lfd_msg::learner::LearnerJob;
use lfd_msg::robot::{ControlMode, RobotCommand, RobotState};
use lfd_msg::sim::{EpisodeAction, EpisodePhase, EpisodeRequest, EpisodeStatus, OutcomeClass};
use lfd_msg::vision::{PixelState, PixelStatus};
use lfd_msg::{ClockKind, topics, wall_clock_ns};
use lfd_service::{Service, ServiceArgs, Subscriber};
use lfd_tasks::Task;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// `record` flags.
#[derive(Debug, Clone, clap::Args)]
pub struct RecordArgs {
    /// The task: obstacle, peg-in-hole or wiping.
    #[arg(long, value_parser = parse_task)]
    pub task: Task,
    /// The folder of the dataset (`DIR/{task}.dataset`).
    #[arg(long)]
    pub dir: PathBuf,
    /// Demonstrations to record (default: obstacle 13, peg-in-hole 19, wiping 8).
    #[arg(long)]
    pub demos: Option<usize>,
    /// Seed of the stream of episode seeds.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Longest silence of the simulator before the job fails (milliseconds).
    #[arg(long, default_value_t = 20_000)]
    pub stall_timeout_ms: u64,
    /// Service flags.
    #[command(flatten)]
    pub service: ServiceArgs,
}

/// The paper's number of demonstrations of `task`.
pub fn default_demos(task: Task) -> usize {
    match task {
        Task::Obstacle => 13,
        Task::PegInHole => 19,
        Task::Wiping => 8,
    }
}

/// The command mode of `task`'s expert.
pub fn command_mode(task: Task) -> ControlMode {
    match task {
        Task::Obstacle => ControlMode::JointVelocity,
        Task::PegInHole => ControlMode::CartesianVelocity,
        Task::Wiping => ControlMode::CartesianForce,
    }
}

/// An empty dataset of `task` with its column names ([`Task::empty_dataset`]; peg-in-hole's
/// pixels from the tracker).
pub fn empty_dataset(task: Task) -> Dataset {
    let source = (task == Task::PegInHole).then_some(PixelSource::Tracker);
    task.empty_dataset(source)
}

/// What one episode's messages gave.
#[derive(Debug, Default)]
pub struct Assembled {
    /// The demonstration.
    pub demo: Demo,
    /// Ticks without a command of the task's mode.
    pub missing_commands: usize,
    /// Peg-in-hole: camera ticks whose pixel state has no valid value (dropped).
    pub dropped_pixels: usize,
    /// Peg-in-hole: control ticks between camera frames (no sample: the state is measured
    /// at the camera rate).
    pub between_frames: usize,
    /// Peg-in-hole: kept ticks whose pixel state was held in at least one camera.
    pub held_pixels: usize,
    /// The sample period (seconds): the control period seen (the first two states), and
    /// for peg-in-hole the camera period (the smallest gap between two complete pixel
    /// states), which can be a multiple of it (`lfd-sim --camera-hz`).
    pub period_secs: Option<f64>,
}

/// Pairs each state with the command (and pixel state) of its stamp, in stamp order.
pub fn assemble(
    task: Task,
    states: &BTreeMap<u64, RobotState>,
    commands: &BTreeMap<u64, RobotCommand>,
    pixels: &BTreeMap<u64, PixelState>,
) -> Assembled {
    let mut out = Assembled::default();
    let first = states.keys().next().copied().unwrap_or(0);
    let mut stamps = states.keys();
    if let (Some(a), Some(b)) = (stamps.next(), stamps.next()) {
        out.period_secs = Some((b - a) as f64 * 1e-9);
    }
    if task == Task::PegInHole {
        let frames: Vec<u64> = pixels.keys().copied().filter(|s| *s > 0).collect();
        if let Some(gap) = frames.windows(2).map(|w| w[1] - w[0]).min() {
            out.period_secs = Some(gap as f64 * 1e-9);
        }
    }
    let mode = command_mode(task);
    for (stamp, state) in states {
        let frame = pixels.get(stamp);
        if task == Task::PegInHole && frame.is_none() {
            out.between_frames += 1;
            continue;
        }
        let Some(cmd) = commands
            .get(stamp)
            .filter(|c| c.tick == state.tick && c.mode == mode && c.values.len() == mode.len())
        else {
            out.missing_commands += 1;
            continue;
        };
        let pixels = frame.and_then(|p| p.x_px);
        let obs = lfd_tasks::Observation {
            t_secs: (stamp - first) as f64 * 1e-9,
            q_rad: state.q_rad,
            ee_pos_metres: state.ee_pos_metres,
            ee_vel_metres_per_sec: state.ee_vel_metres_per_sec,
            pixels,
        };
        let Some(x) = task.state_of(&obs) else {
            out.dropped_pixels += 1;
            continue;
        };
        if frame.is_some_and(|p| p.pixels.iter().any(|c| c.status == PixelStatus::Held)) {
            out.held_pixels += 1;
        }
        out.demo.push(obs.t_secs, x, cmd.values.clone());
    }
    out
}

/// The learner's inputs while recording, keyed by stamp.
struct Inbox {
    states: Subscriber<RobotState>,
    commands: Subscriber<RobotCommand>,
    pixels: Option<Subscriber<PixelState>>,
    episodes: Subscriber<EpisodeStatus>,
    state_at: BTreeMap<u64, RobotState>,
    command_at: BTreeMap<u64, RobotCommand>,
    pixels_at: BTreeMap<u64, PixelState>,
    since_ns: u64,
}

impl Inbox {
    /// Forgets what is older than `since_ns` (an earlier episode's), keeping what of the new
    /// episode already arrived (its first state may come before the reset's reply).
    fn start_at(&mut self, since_ns: u64) {
        self.state_at.retain(|s, _| *s >= since_ns);
        self.command_at.retain(|s, _| *s >= since_ns);
        self.pixels_at.retain(|s, _| *s >= since_ns);
        self.since_ns = since_ns;
    }

    /// Takes in the next message; an episode status is returned, the others stored. `None`
    /// when nothing came within `timeout`.
    async fn next(&mut self, timeout: Duration) -> Option<Option<EpisodeStatus>> {
        let pixels = async {
            match &self.pixels {
                Some(p) => p.recv().await,
                None => std::future::pending().await,
            }
        };
        let got = tokio::time::timeout(timeout, async {
            tokio::select! {
                r = self.states.recv() => r.map(|r| Event::State(r.msg)),
                r = self.commands.recv() => r.map(|r| Event::Command(r.msg)),
                r = pixels => r.map(|r| Event::Pixels(r.msg)),
                r = self.episodes.recv() => r.map(|r| Event::Episode(r.msg)),
            }
        })
        .await
        .ok()
        .flatten()?;
        let since = self.since_ns;
        Some(match got {
            Event::State(s) if s.header.stamp_ns >= since => {
                self.state_at.insert(s.header.stamp_ns, s);
                None
            }
            Event::Command(c) if c.header.stamp_ns >= since => {
                self.command_at.insert(c.header.stamp_ns, c);
                None
            }
            Event::Pixels(p) if p.complete_stamp() >= since.max(1) => {
                self.pixels_at.insert(p.complete_stamp(), p);
                None
            }
            Event::Episode(e) => Some(e),
            _ => None,
        })
    }
}

enum Event {
    State(RobotState),
    Command(RobotCommand),
    Pixels(PixelState),
    Episode(EpisodeStatus),
}

/// Runs the job.
pub async fn run(args: RecordArgs) -> Result<()> {
    let service = Service::start("learner", &args.service).await?;
    let n = args.demos.unwrap_or_else(|| default_demos(args.task));
    let mut reporter = Reporter::new(
        &service,
        LearnerJob::Record,
        args.task,
        "demonstrations",
        n as f64,
    )
    .await?;
    let inbox = Inbox {
        states: service.subscriber(topics::ROBOT_STATE, Some(&[])).await?,
        commands: service.subscriber(topics::ROBOT_COMMAND, Some(&[])).await?,
        pixels: if args.task == Task::PegInHole {
            Some(
                service
                    .subscriber(topics::VISION_PIXEL_STATE, Some(&[]))
                    .await?,
            )
        } else {
            None
        },
        episodes: service.subscriber(topics::SIM_EPISODE, Some(&[])).await?,
        state_at: BTreeMap::new(),
        command_at: BTreeMap::new(),
        pixels_at: BTreeMap::new(),
        since_ns: 0,
    };
    service.set_state(lfd_msg::health::ServiceState::Running);
    let result = job(&service, &mut reporter, &args, n, inbox).await;
    finish(service, reporter, result).await
}

async fn job(
    service: &Service,
    reporter: &mut Reporter,
    args: &RecordArgs,
    n: usize,
    mut inbox: Inbox,
) -> Result<String> {
    let task = args.task;
    let path = file_in(&args.dir, &format!("{}.dataset", task.name()))?;
    let stall = Duration::from_millis(args.stall_timeout_ms);
    let mut dataset = empty_dataset(task);
    let mut seeds = ChaCha8Rng::seed_from_u64(args.seed);
    let (mut dropped, mut held, mut attempts_total) = (0usize, 0usize, 0usize);
    let started = Instant::now();
    for index in 0..n {
        let stage = format!("demonstration {}/{n}", index + 1);
        let mut last_reason = String::new();
        let mut kept = false;
        for attempt in 1..=MAX_ATTEMPTS {
            attempts_total += 1;
            let seed: u64 = seeds.random();
            let mut req = EpisodeRequest::new(
                service.header(wall_clock_ns(), ClockKind::Wall),
                EpisodeAction::Reset,
            );
            req.seed = Some(seed);
            req.demonstration = Some(index as u32);
            let reply = episode_request(service, &req).await?;
            if reply.status.scene != task.name() {
                bail!(
                    "the simulator runs the {} scene, not {task}: start lfd-sim --scene {}",
                    reply.status.scene,
                    task.name().replace('_', "-")
                );
            }
            let episode = reply.status.episode;
            inbox.start_at(reply.status.header.stamp_ns);
            reporter
                .force(
                    &stage,
                    index as f64,
                    &format!("attempt {attempt}, seed {seed}"),
                )
                .await?;
            let end = loop {
                match inbox.next(stall).await {
                    None => bail!(
                        "nothing from the simulator for {stall:?} in episode {episode}: is \
                         lfd-sim --lockstep running (and lfd-expert, and lfd-vision for \
                         peg-in-hole)?"
                    ),
                    Some(Some(st)) if st.episode == episode && st.phase == EpisodePhase::Ended => {
                        break st;
                    }
                    Some(_) => {}
                }
                let ticks = inbox.state_at.len();
                if ticks >= 50 && inbox.command_at.is_empty() {
                    bail!(
                        "{ticks} robot states of episode {episode} and no command: is lfd-expert \
                         --task {} running?",
                        task.name().replace('_', "-")
                    );
                }
                let t = match (
                    inbox.state_at.keys().next(),
                    inbox.state_at.keys().next_back(),
                ) {
                    (Some(a), Some(b)) => (b - a) as f64 * 1e-9,
                    _ => 0.0,
                };
                reporter
                    .update(
                        &stage,
                        index as f64,
                        &format!("attempt {attempt}, seed {seed}, {t:.1} s recorded"),
                    )
                    .await?;
            };
            // The last messages of the episode may arrive after its end: take them in.
            while inbox.next(Duration::from_millis(300)).await.is_some() {}
            let a = assemble(task, &inbox.state_at, &inbox.command_at, &inbox.pixels_at);
            let success = matches!(
                end.outcome,
                Some(OutcomeClass::Success | OutcomeClass::SuccessTouch)
            );
            tracing::info!(
                index,
                attempt,
                seed,
                outcome = ?end.outcome,
                reason = %end.reason,
                samples = a.demo.len(),
                missing_commands = a.missing_commands,
                dropped_pixels = a.dropped_pixels,
                held_pixels = a.held_pixels,
                "episode recorded"
            );
            if success && !a.demo.is_empty() {
                if let Some(p) = a.period_secs
                    && (p - dataset.sample_period_secs).abs() > 1e-6
                {
                    dataset.sample_period_secs = p;
                }
                dropped += a.dropped_pixels;
                held += a.held_pixels;
                dataset.demos.push(a.demo);
                kept = true;
                break;
            }
            last_reason = format!(
                "attempt {attempt} (seed {seed}) ended {:?}: {}",
                end.outcome, end.reason
            );
            tracing::warn!(index, "{last_reason}: redoing it with the next seed");
        }
        if !kept {
            bail!("demonstration {index} failed {MAX_ATTEMPTS} times; last: {last_reason}");
        }
    }
    dataset.save(&path)?;
    let pixels = if task == Task::PegInHole {
        format!(", {held} samples with a held pixel value, {dropped} dropped without one")
    } else {
        String::new()
    };
    Ok(format!(
        "{} written: {n} demonstrations, {:.1} s, in {attempts_total} attempts and {:.1} s{pixels}",
        path.display(),
        dataset.total_duration_secs(),
        started.elapsed().as_secs_f64()
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use lfd_msg::Header;
    use lfd_msg::vision::CameraPixels;

    const PERIOD_NS: u64 = 20_000_000;

    fn state(tick: u64) -> RobotState {
        let stamp = 1_000_000_000 + tick * PERIOD_NS;
        RobotState::at_rest(
            Header::new("sim", tick, stamp, ClockKind::Sim),
            tick,
            ControlMode::CartesianVelocity,
            [0.0; 7],
            [0.4, 0.0, 0.3],
        )
    }

    fn command(s: &RobotState) -> RobotCommand {
        RobotCommand {
            header: Header::new("expert", s.tick, s.header.stamp_ns, ClockKind::Sim),
            tick: s.tick,
            mode: ControlMode::CartesianVelocity,
            values: vec![s.tick as f64, 0.0, -0.01],
        }
    }

    fn pixel_state(s: &RobotState, valid: bool) -> PixelState {
        let stamp = s.header.stamp_ns;
        let cam = CameraPixels {
            displacement_px: valid.then_some([s.tick as f64, 1.0]),
            status: if valid {
                PixelStatus::Fresh
            } else {
                PixelStatus::Invalid
            },
            measured_ns: if valid { stamp } else { 0 },
            frame_ns: stamp,
        };
        PixelState {
            header: Header::new("vision", s.tick, stamp, ClockKind::Sim),
            cameras: ["cam1".into(), "cam2".into()],
            pixels: [cam, cam],
            x_px: valid.then_some([s.tick as f64, 1.0, s.tick as f64, 1.0]),
        }
    }

    /// 12 ticks of states and commands, a pixel state every `every` ticks (invalid at
    /// `invalid`).
    fn episode(
        every: u64,
        invalid: Option<u64>,
    ) -> (
        BTreeMap<u64, RobotState>,
        BTreeMap<u64, RobotCommand>,
        BTreeMap<u64, PixelState>,
    ) {
        let (mut states, mut commands, mut pixels) =
            (BTreeMap::new(), BTreeMap::new(), BTreeMap::new());
        for tick in 0..12 {
            let s = state(tick);
            let stamp = s.header.stamp_ns;
            commands.insert(stamp, command(&s));
            if tick % every == 0 {
                pixels.insert(stamp, pixel_state(&s, Some(tick) != invalid));
            }
            states.insert(stamp, s);
        }
        (states, commands, pixels)
    }

    #[test]
    fn peg_samples_are_the_camera_ticks_at_the_camera_period() {
        let (states, commands, pixels) = episode(1, None);
        let a = assemble(Task::PegInHole, &states, &commands, &pixels);
        assert_eq!(a.demo.len(), 12);
        assert_eq!((a.between_frames, a.dropped_pixels), (0, 0));
        assert!((a.period_secs.unwrap() - 0.02).abs() < 1e-12);

        let (states, commands, pixels) = episode(2, Some(4));
        let a = assemble(Task::PegInHole, &states, &commands, &pixels);
        // Ticks 0, 2, ..., 10 have frames; tick 4's is invalid.
        assert_eq!(a.demo.len(), 5);
        assert_eq!((a.between_frames, a.dropped_pixels), (6, 1));
        assert!((a.period_secs.unwrap() - 0.04).abs() < 1e-12);
        let ticks: Vec<f64> = a.demo.x.iter().map(|x| x[0]).collect();
        assert_eq!(ticks, vec![0.0, 2.0, 6.0, 8.0, 10.0]);
        // Each sample pairs the frame with the command of the same tick, at its time.
        for ((t, x), u) in a.demo.t_secs.iter().zip(&a.demo.x).zip(&a.demo.u) {
            assert_eq!(u[0], x[0]);
            assert!((t - x[0] * 0.02).abs() < 1e-9);
        }
    }

    #[test]
    fn other_tasks_sample_every_control_tick() {
        let (states, commands, pixels) = episode(2, None);
        let a = assemble(Task::Wiping, &states, &commands, &pixels);
        // Wiping commands are forces: the velocity commands of this episode are missing.
        assert_eq!(a.missing_commands, 12);
        assert!((a.period_secs.unwrap() - 0.02).abs() < 1e-12);
        assert_eq!(a.between_frames, 0);
    }
}
