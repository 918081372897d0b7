//! What the supervisor shows: the status line of the episodes (on a terminal, redrawn in
//! place), and a learner job's progress bar or plain progress lines.
//!
//! Not what it decides (see [`super::pump`]).

use super::{Spec, Stop, Supervisor};
use lfd_msg::health::ServiceState;
use std::io::Write;
use std::time::{Duration, Instant};

/// A learner job being watched: its progress bar (a terminal) or its last plain line.
pub(super) struct JobView {
    pub(super) bar: Option<indicatif::ProgressBar>,
    pub(super) last_line: Instant,
    pub(super) last_stage: String,
}

/// A progress number: an integer when it is one.
pub(super) fn number(x: f64) -> String {
    if x.fract() == 0.0 && x.abs() < 1e15 {
        format!("{x:.0}")
    } else {
        format!("{x:.1}")
    }
}

impl Supervisor {
    pub(super) fn show_status(&mut self) {
        if self.job.is_some() {
            self.show_progress();
            return;
        }
        let every = if self.tty {
            Duration::from_millis(250)
        } else {
            Duration::from_secs(2)
        };
        if self.last_status.elapsed() < every {
            return;
        }
        self.last_status = Instant::now();
        let mut text = self.episode_label.clone();
        // Ticks within the episode: the simulator's clock, else the robot's own states (an
        // external robot publishes no clock).
        if let Some(total) = self.clock.as_ref().map(|c| c.tick).or(self.robot_tick) {
            let now = Instant::now();
            let rate = match self.rate {
                Some((t0, k0, r)) if now.duration_since(t0) > Duration::from_millis(900) => {
                    let r2 = if total >= k0 {
                        (total - k0) as f64 / now.duration_since(t0).as_secs_f64()
                    } else {
                        r
                    };
                    self.rate = Some((now, total, r2));
                    r2
                }
                Some((_, _, r)) => r,
                None => {
                    self.rate = Some((now, total, f64::NAN));
                    f64::NAN
                }
            };
            if rate.is_finite() {
                text.push_str(&format!("  tick {total}  {rate:.0} ticks/s"));
            } else {
                text.push_str(&format!("  tick {total}"));
            }
        }
        let now = Instant::now();
        for w in self.streams.iter().filter(|w| w.watch.is_stalled()) {
            let silent = w.watch.silence(now).unwrap_or_default().as_secs_f64();
            text.push_str(&format!("  | {}: STALLED {silent:.1} s", w.key));
        }
        for (name, h) in &self.health {
            let state = match h.state {
                ServiceState::Starting => "starting",
                ServiceState::Running => "ok",
                ServiceState::Stopping => "stopping",
            };
            text.push_str(&format!("  | {name}: {state}, rejected {}", h.rejected));
        }
        if self.tty {
            print!("\r\x1b[K{text}");
            let _ = std::io::stdout().flush();
            self.status_shown = true;
        } else {
            println!("{text}");
        }
    }

    /// Runs `lfd-learner` with `spec`'s subcommand to its end, showing its progress; an exit
    /// with failure is reported with its error and the end of its log.
    pub(crate) async fn job(&mut self, spec: &Spec, title: &str) -> Result<(), Stop> {
        self.progress = None;
        let bar = self.tty.then(|| {
            let bar = indicatif::ProgressBar::new(1000);
            bar.set_style(
                indicatif::ProgressStyle::with_template(
                    "{prefix} [{elapsed_precise}] [{wide_bar}] {percent:>3}% {msg}",
                )
                .expect("a valid template")
                .progress_chars("=> "),
            );
            bar.set_prefix(title.to_owned());
            bar.enable_steady_tick(Duration::from_millis(200));
            bar
        });
        self.start(spec, true, false).await?;
        self.job = Some(JobView {
            bar,
            last_line: Instant::now(),
            last_stage: String::new(),
        });
        let result = self
            .pump_until(None, "the learner", |s| {
                s.children
                    .0
                    .iter()
                    .any(|r| r.name == "learner" && r.exited.is_some())
            })
            .await;
        // The last progress messages (the finished one) may still be on their way.
        let deadline = Instant::now() + Duration::from_millis(500);
        while result.is_ok()
            && !self.progress.as_ref().is_some_and(|p| p.finished)
            && Instant::now() < deadline
        {
            let _ = self.pump();
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        if let Some(job) = self.job.take()
            && let Some(bar) = job.bar
        {
            if result.is_ok() {
                bar.finish();
            } else {
                bar.abandon();
            }
        }
        if result.is_ok() {
            self.children.0.retain(|r| r.name != "learner");
            if let Some(p) = &self.progress {
                let text = format!(
                    "{}: {title} finished ({} {}/{} {}){}",
                    self.who,
                    p.stage,
                    number(p.done),
                    number(p.total),
                    p.unit,
                    if p.message.is_empty() {
                        String::new()
                    } else {
                        format!(": {}", p.message)
                    }
                );
                self.line(&text);
            }
        }
        result
    }

    pub(super) fn show_progress(&mut self) {
        let Some(p) = self.progress.clone() else {
            return;
        };
        let fraction = if p.total > 0.0 {
            (p.done / p.total).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let text = format!(
            "{}: {}/{} {}{}",
            p.stage,
            number(p.done),
            number(p.total),
            p.unit,
            if p.message.is_empty() {
                String::new()
            } else {
                format!(" — {}", p.message)
            }
        );
        let who = self.who.clone();
        let Some(job) = self.job.as_mut() else {
            return;
        };
        match &job.bar {
            Some(bar) => {
                bar.set_position((fraction * 1000.0).round() as u64);
                bar.set_message(text);
            }
            None => {
                if job.last_stage != p.stage || job.last_line.elapsed() >= Duration::from_secs(2) {
                    job.last_stage = p.stage.clone();
                    job.last_line = Instant::now();
                    println!("{who}: [{:3.0}%] {text}", fraction * 100.0);
                }
            }
        }
    }
}
