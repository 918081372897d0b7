//! The tick loop of [`World`]: inputs handled (commands checked against the scene and the
//! limits, requests passed to [`super::control`]), the command applied, the physics stepped and
//! the episode judged, and every tick's messages published in order.

use anyhow::{Context, Result, anyhow};
use lfd_msg::camera::Frame;
use lfd_msg::robot::{ControlMode, RobotCommand};
use lfd_msg::sim::{EpisodeAction, EpisodeRequest, OutcomeClass, SimClock};
use lfd_msg::vision::GroundTruthPixels;
use lfd_msg::{ClockKind, Header, wall_clock_ns};
use lfd_service::{HealthCounters, Publisher};
use lfd_sim::episode::Verdict;
use nalgebra::Point3;
use robot_sim::camera::CameraModel;
use robot_sim::panda::{
    Command, DQ_MAX_RAD_PER_SEC, N_JOINTS, PandaSim, sim::CARTESIAN_SPEED_MAX_METRES_PER_SEC,
    sim::FORCE_MAX_NEWTONS,
};
use robot_sim::render::{RenderThread, StateSnapshot};
use robot_sim::wire::{self as convert, TickFlags};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use super::control::is_success;
use super::{Input, LoopConfig, Publishers, REJECT_BEYOND_LIMIT_FACTOR, World};

impl World {
    pub(super) fn new(
        cfg: LoopConfig,
        pubs: Publishers,
        health: HealthCounters,
        rt: tokio::runtime::Handle,
    ) -> Result<Self> {
        let sim = PandaSim::new(cfg.scene, cfg.first_seed.unwrap_or(0))
            .with_context(|| format!("loading the {} scene", cfg.scene.name()))?;
        let names: Vec<&str> = cfg.cameras.iter().map(String::as_str).collect();
        let renderer = if names.is_empty() {
            None
        } else {
            Some(
                RenderThread::spawn(sim.model().clone(), &names, cfg.width, cfg.height)
                    .context("starting the offscreen renderer")?,
            )
        };
        let camera_models = names
            .iter()
            .map(|c| CameraModel::from_mujoco(sim.model(), sim.data(), c, cfg.width, cfg.height))
            .collect::<Result<Vec<_>, _>>()?;
        let command_key = pubs.state.key().replace("/robot/state", "/robot/command");
        Ok(World {
            cfg,
            pubs,
            health,
            rt,
            sim,
            renderer,
            camera_models,
            tick: 0,
            time_offset_ns: 0,
            episode: None,
            episodes_started: 0,
            command: Command::Hold,
            last_command_at: Instant::now(),
            flags: TickFlags::default(),
            command_key,
        })
    }

    /// The next header of `publisher`, stamped with the simulation clock.
    pub(super) fn header<T: lfd_msg::Message>(&self, publisher: &Publisher<T>) -> Header {
        publisher.next_header(self.sim_time_ns(), ClockKind::Sim)
    }

    pub(super) fn run(
        &mut self,
        rx: mpsc::Receiver<Input>,
        shutdown: tokio::sync::watch::Receiver<bool>,
    ) -> Result<()> {
        if let Some(seed) = self.cfg.first_seed {
            let mut req = EpisodeRequest::new(self.reply_header(), EpisodeAction::Reset);
            req.seed = Some(seed);
            self.handle_request(&req).map_err(|e| anyhow!(e))?;
        }
        let period = Duration::from_secs_f64(self.cfg.control_period_secs);
        let mut next_tick = Instant::now();
        while !*shutdown.borrow() {
            if self.cfg.lockstep && !self.running() {
                // Idle in lockstep: nothing moves until a reset.
                match rx.recv_timeout(Duration::from_millis(50)) {
                    Ok(input) => {
                        // No episode: commands are refused (and counted), requests handled.
                        let _ = self.handle_input(input, None);
                    }
                    Err(mpsc::RecvTimeoutError::Timeout) => {}
                    Err(mpsc::RecvTimeoutError::Disconnected) => break,
                }
                continue;
            }
            self.publish_tick()?;
            if self.cfg.lockstep {
                let deadline = Instant::now() + self.cfg.lockstep_timeout;
                let waiting_in = self.episodes_started;
                let mut got = None;
                while got.is_none() && !*shutdown.borrow() {
                    let left = deadline.saturating_duration_since(Instant::now());
                    if left.is_zero() {
                        break;
                    }
                    match rx.recv_timeout(left.min(Duration::from_millis(100))) {
                        Ok(input) => {
                            let tick = self.tick;
                            if let Some(cmd) = self.handle_input(input, Some(tick)) {
                                got = Some(cmd);
                            }
                        }
                        Err(mpsc::RecvTimeoutError::Timeout) => {}
                        Err(mpsc::RecvTimeoutError::Disconnected) => return Ok(()),
                    }
                    // A reset or end request during the wait re-starts the tick: a new
                    // episode's tick 0 is published before its command is awaited.
                    if !self.running() || self.episodes_started != waiting_in {
                        break;
                    }
                }
                // Stopped while waiting: not a lockstep timeout (the loop ends).
                if !self.running() || self.episodes_started != waiting_in || *shutdown.borrow() {
                    continue;
                }
                match got {
                    Some(cmd) => {
                        self.flags.watchdog_hold = false;
                        self.apply(cmd);
                    }
                    None => {
                        self.health.add("lockstep_timeouts", 1.0);
                        self.flags.watchdog_hold = true;
                        self.apply(Command::Hold);
                    }
                }
            } else {
                // Real time: apply the newest valid command received until the tick's time.
                let episodes_before = self.episodes_started;
                while let Ok(input) = rx.try_recv() {
                    if let Some(cmd) = self.handle_input(input, None) {
                        self.apply(cmd);
                        self.last_command_at = Instant::now();
                        self.flags.watchdog_hold = false;
                    }
                }
                if self.episodes_started != episodes_before {
                    // A reset: publish the new episode's tick 0 before stepping.
                    next_tick = Instant::now();
                    continue;
                }
                if self.last_command_at.elapsed() > self.cfg.watchdog
                    && self.command != Command::Hold
                {
                    tracing::warn!(
                        after_ms = self.cfg.watchdog.as_millis() as u64,
                        "no valid command: holding (watchdog)"
                    );
                    self.health.add("watchdog_holds", 1.0);
                    self.flags.watchdog_hold = true;
                    self.apply(Command::Hold);
                }
            }
            self.step()?;
            if !self.cfg.lockstep {
                next_tick += period;
                let now = Instant::now();
                if next_tick > now {
                    std::thread::sleep(next_tick - now);
                } else if now - next_tick > 10 * period {
                    // Far behind (e.g. stopped in a debugger): do not try to catch up.
                    self.health.add("realtime_overruns", 1.0);
                    next_tick = now;
                }
            }
        }
        if let Some(ep) = &self.episode
            && ep.ended.is_none()
        {
            self.end_episode(Verdict {
                class: OutcomeClass::Aborted,
                reason: "the simulator was stopped".into(),
            })?;
        }
        Ok(())
    }

    /// The simulation clock of the stamps: MuJoCo's time plus the time of the episodes before
    /// (a reset sets MuJoCo's time back to 0; the published clock never goes back).
    pub(super) fn sim_time_ns(&self) -> u64 {
        self.time_offset_ns + (self.sim.data().time() * 1e9).round() as u64
    }

    /// An episode is running (started and not ended).
    pub(super) fn running(&self) -> bool {
        self.episode.as_ref().is_some_and(|e| e.ended.is_none())
    }

    pub(super) fn reply_header(&self) -> Header {
        Header::new(self.cfg.source.clone(), 0, wall_clock_ns(), ClockKind::Wall)
    }

    /// Handles one input; returns a command to apply (`expected_tick`: lockstep's tick).
    fn handle_input(&mut self, input: Input, expected_tick: Option<u64>) -> Option<Command> {
        match input {
            Input::Request { req, reply } => {
                let answer = self.handle_request(&req);
                let _ = reply.send(answer);
                None
            }
            Input::Command { key, cmd } => match self.check_command(&cmd, expected_tick) {
                Ok(c) => {
                    self.health.add("commands_applied", 1.0);
                    Some(c)
                }
                Err(reason) => {
                    self.health.reject(&key, &reason);
                    None
                }
            },
        }
    }

    /// Checks a decoded command against the scene and the limits.
    fn check_command(
        &self,
        cmd: &RobotCommand,
        expected_tick: Option<u64>,
    ) -> Result<Command, String> {
        if let Some(tick) = expected_tick
            && cmd.tick != tick
        {
            return Err(format!(
                "command for tick {} while waiting for tick {tick} (stale or from the future)",
                cmd.tick
            ));
        }
        if !self.running() && self.cfg.lockstep {
            return Err("no episode is running".into());
        }
        let command = convert::command_of(cmd.mode, &cmd.values);
        if !self.cfg.scene.allows(&command) {
            return Err(format!(
                "mode {} is not used in the {} scene",
                cmd.mode.name(),
                self.cfg.scene.name()
            ));
        }
        let limit = |i: usize| -> f64 {
            match cmd.mode {
                ControlMode::JointVelocity => DQ_MAX_RAD_PER_SEC[i.min(N_JOINTS - 1)],
                ControlMode::CartesianVelocity => CARTESIAN_SPEED_MAX_METRES_PER_SEC,
                ControlMode::CartesianForce => FORCE_MAX_NEWTONS,
                ControlMode::Hold => f64::INFINITY,
            }
        };
        if let Some((i, v)) = cmd
            .values
            .iter()
            .enumerate()
            .find(|(i, v)| v.abs() > REJECT_BEYOND_LIMIT_FACTOR * limit(*i))
        {
            return Err(format!(
                "values[{i}] = {v} {} is beyond {REJECT_BEYOND_LIMIT_FACTOR} x the limit {}",
                cmd.mode.unit(),
                limit(i)
            ));
        }
        Ok(command)
    }

    fn apply(&mut self, command: Command) {
        if let Err(e) = self.sim.command(command) {
            // Cannot happen for a checked command; the sim holds and says why.
            self.health.reject(&self.command_key, &e.to_string());
        }
        self.command = self.sim.current_command();
    }

    fn step(&mut self) -> Result<()> {
        self.start_due_push();
        let info = match self.sim.step(self.cfg.control_period_secs) {
            Ok(info) => info,
            Err(e) => {
                tracing::error!(error = %e, "the physics diverged: the scene was reset to home");
                self.health.add("diverged", 1.0);
                if self.running() {
                    self.end_episode(Verdict {
                        class: OutcomeClass::Failure,
                        reason: format!("the simulation diverged: {e}"),
                    })?;
                }
                return Ok(());
            }
        };
        self.flags.command_clamped = info.command_clamped;
        self.flags.torque_saturated = info.torque_saturated;
        self.flags.at_position_limit = info.at_position_limit;
        self.tick += 1;
        self.health.add("ticks", 1.0);
        if let Some(ep) = &mut self.episode
            && ep.ended.is_none()
        {
            let episode_secs = self.sim.data().time() - ep.start_time_secs;
            let limit = ep.time_limit_secs;
            let verdict = ep
                .judge
                .as_mut()
                .and_then(|j| j.update(&self.sim, episode_secs, limit));
            let verdict = match (verdict, ep.settling.take()) {
                // A failure while settling ends the demonstration as a failure.
                (Some(v), _) if !is_success(&v) => Some(v),
                (_, Some((v, until))) if episode_secs + 1e-9 >= until => Some(v),
                (_, Some(pending)) => {
                    ep.settling = Some(pending);
                    None
                }
                (Some(v), None) if ep.settle_secs > 0.0 => {
                    ep.settling = Some((v, episode_secs + ep.settle_secs));
                    None
                }
                (v, None) => v,
            };
            if let Some(v) = verdict {
                self.end_episode(v)?;
            }
        }
        Ok(())
    }

    /// Applies the running episode's scheduled push once its time has come.
    fn start_due_push(&mut self) {
        let now = self.sim.data().time();
        let Some(ep) = self.episode.as_mut().filter(|e| e.ended.is_none()) else {
            return;
        };
        if ep
            .push
            .as_ref()
            .is_some_and(|p| now - ep.start_time_secs + 1e-9 >= p.at_secs)
        {
            let p = ep.push.take().expect("checked above");
            match self
                .sim
                .apply_wrench(p.force_newtons, p.torque_newton_metres, p.duration_secs)
            {
                Ok(()) => {
                    tracing::info!(at_secs = p.at_secs, force = ?p.force_newtons, "push started");
                    self.health.add("pushes", 1.0);
                }
                // Checked when scheduled: cannot happen.
                Err(e) => tracing::error!(error = %e, "the scheduled push was refused"),
            }
        }
    }

    fn publish_tick(&mut self) -> Result<()> {
        let (episode, ep_start) = self
            .episode
            .as_ref()
            .map_or((0, 0.0), |e| (e.number, e.start_time_secs));
        if self.cfg.camera_every > 0 && self.tick.is_multiple_of(self.cfg.camera_every) {
            self.publish_frames()?;
        }
        let truth = self.sim.scene_truth();
        let msg = convert::scene_truth(
            self.header(&self.pubs.truth),
            self.cfg.scene.name(),
            episode,
            self.tick,
            &truth,
        );
        self.rt.block_on(self.pubs.truth.put(&msg))?;
        let now = self.sim.data().time();
        let clock = SimClock {
            header: self.header(&self.pubs.clock),
            episode,
            tick: self.tick,
            episode_time_ns: ((now - ep_start).max(0.0) * 1e9).round() as u64,
            lockstep: self.cfg.lockstep,
            control_period_ns: (self.cfg.control_period_secs * 1e9).round() as u64,
            camera_period_ns: (self.cfg.camera_every as f64 * self.cfg.control_period_secs * 1e9)
                .round() as u64,
        };
        self.rt.block_on(self.pubs.clock.put(&clock))?;
        let state = convert::robot_state(
            self.header(&self.pubs.state),
            self.tick,
            &self.command,
            &self.sim.robot_state(),
            self.flags,
        );
        self.rt.block_on(self.pubs.state.put(&state))?;
        Ok(())
    }

    fn publish_frames(&mut self) -> Result<()> {
        let Some(renderer) = &self.renderer else {
            return Ok(());
        };
        let images = renderer.render(StateSnapshot::of(self.sim.data()))?;
        let truth = self.sim.scene_truth();
        for (i, image) in images.into_iter().enumerate() {
            let cam = &self.camera_models[i];
            // The frame's header first: the ground truth names its sequence number.
            let frame_header = self.header(&self.pubs.frames[i]);
            let frame_seq = frame_header.seq;
            let project =
                |p: Option<[f64; 3]>| p.and_then(|p| cam.project(&Point3::new(p[0], p[1], p[2])));
            let gt = GroundTruthPixels {
                header: self.header(&self.pubs.ground_truth[i]),
                camera: image.camera.clone(),
                frame_seq,
                red_px: project(truth.peg_marker_metres),
                blue_px: project(truth.tube_top_metres),
            };
            self.rt.block_on(self.pubs.ground_truth[i].put(&gt))?;
            let frame = Frame::rgb8(
                frame_header,
                image.camera,
                image.width,
                image.height,
                image.rgb,
            )?;
            self.rt.block_on(self.pubs.frames[i].put(&frame))?;
            self.health.add("frames", 1.0);
        }
        Ok(())
    }
}
