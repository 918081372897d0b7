//! Stall detection for the streams an episode lives on: the robot's states and, in
//! peg-in-hole, each camera's frames as lfd-vision tracks them.
//!
//! A driver whose state publisher stalls while its process, liveliness token and health go on
//! (a hung device thread, a full queue) is invisible to liveliness: only the stream's silence
//! tells. A [`StreamWatch`] learns the stream's period from its arrivals (the median of the
//! last [`WINDOW`] intervals, [`DEFAULT_PERIOD`] until [`MIN_INTERVALS`] are known) and says
//! once that the stream stalled when nothing arrived for `periods` periods (at least
//! [`MIN_STALL`]), and once that it resumed. It is watched only while an episode runs (a
//! lockstep robot publishes nothing between episodes). No zenoh here: the supervisor feeds it
//! arrivals and the time.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

/// How many recent intervals the period is the median of.
pub const WINDOW: usize = 64;
/// Intervals needed before the measured period replaces [`DEFAULT_PERIOD`].
pub const MIN_INTERVALS: usize = 8;
/// The period assumed before enough arrivals were seen: the contract's 50 Hz control rate.
pub const DEFAULT_PERIOD: Duration = Duration::from_millis(20);
/// The shortest silence reported as a stall, whatever the period (a fast lockstep loop's
/// hiccups are not stalls).
pub const MIN_STALL: Duration = Duration::from_millis(500);

/// What a [`StreamWatch`] noticed.
#[derive(Debug, Clone, PartialEq)]
pub enum StreamEvent {
    /// Nothing arrived for `silent` (more than `threshold`, `periods` periods of `period`).
    Stalled {
        /// Time since the last arrival (or since the episode started).
        silent: Duration,
        /// The stall threshold in force.
        threshold: Duration,
        /// The stream's period.
        period: Duration,
    },
    /// A message arrived after a reported stall of `after`.
    Resumed {
        /// The stall's length.
        after: Duration,
    },
}

/// One watched stream.
#[derive(Debug, Clone)]
pub struct StreamWatch {
    /// What the stream is, for messages (`robot/state from \`sim\``).
    pub what: String,
    periods: f64,
    intervals: VecDeque<f64>,
    last: Option<Instant>,
    /// The next arrival's interval is not a period (the first after a start or a stall).
    skip_next: bool,
    active: bool,
    stalled: bool,
    /// Stalls reported so far.
    pub stalls: u64,
    /// The longest stall so far (seconds; a running one counts up to now).
    pub longest_secs: f64,
}

impl StreamWatch {
    /// A watch of `what` that reports a silence of `periods` periods (at least [`MIN_STALL`]).
    pub fn new(what: impl Into<String>, periods: f64) -> Self {
        StreamWatch {
            what: what.into(),
            periods,
            intervals: VecDeque::with_capacity(WINDOW),
            last: None,
            skip_next: true,
            active: false,
            stalled: false,
            stalls: 0,
            longest_secs: 0.0,
        }
    }

    /// The stream's period: the median of the recent intervals.
    pub fn period(&self) -> Duration {
        if self.intervals.len() < MIN_INTERVALS {
            return DEFAULT_PERIOD;
        }
        let mut v: Vec<f64> = self.intervals.iter().copied().collect();
        v.sort_by(f64::total_cmp);
        Duration::from_secs_f64(v[v.len() / 2])
    }

    /// The silence reported as a stall.
    pub fn threshold(&self) -> Duration {
        self.period().mul_f64(self.periods).max(MIN_STALL)
    }

    /// An episode started at `now`: watched from here (a stream that never starts is a stall
    /// too).
    pub fn start(&mut self, now: Instant) {
        self.active = true;
        self.last = Some(now);
        self.skip_next = true;
        self.stalled = false;
    }

    /// The episode ended: no longer watched (the learned period stays).
    pub fn stop(&mut self) {
        self.active = false;
        self.stalled = false;
    }

    /// Whether a stall is going on.
    pub fn is_stalled(&self) -> bool {
        self.stalled
    }

    /// Time since the last arrival (or the start), while watched.
    pub fn silence(&self, now: Instant) -> Option<Duration> {
        self.active
            .then_some(self.last)
            .flatten()
            .map(|t| now.saturating_duration_since(t))
    }

    /// A message arrived at `now`.
    pub fn arrived(&mut self, now: Instant) -> Option<StreamEvent> {
        let gap = self.last.map(|t| now.saturating_duration_since(t));
        self.last = Some(now);
        if std::mem::take(&mut self.stalled) {
            let after = gap.unwrap_or_default();
            self.longest_secs = self.longest_secs.max(after.as_secs_f64());
            self.skip_next = false;
            return self.active.then_some(StreamEvent::Resumed { after });
        }
        match gap {
            Some(g) if !std::mem::take(&mut self.skip_next) => {
                if self.intervals.len() == WINDOW {
                    self.intervals.pop_front();
                }
                self.intervals.push_back(g.as_secs_f64());
            }
            _ => self.skip_next = false,
        }
        None
    }

    /// Checks the silence at `now`: a stall is reported once, when it passes the threshold.
    pub fn check(&mut self, now: Instant) -> Option<StreamEvent> {
        let silent = self.silence(now)?;
        if self.stalled {
            self.longest_secs = self.longest_secs.max(silent.as_secs_f64());
            return None;
        }
        let threshold = self.threshold();
        if silent < threshold {
            return None;
        }
        self.stalled = true;
        self.stalls += 1;
        self.longest_secs = self.longest_secs.max(silent.as_secs_f64());
        Some(StreamEvent::Stalled {
            silent,
            threshold,
            period: self.period(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ms(n: u64) -> Duration {
        Duration::from_millis(n)
    }

    /// A stream at `period` from `t0`, `n` arrivals; returns the time of the last.
    fn feed(w: &mut StreamWatch, t0: Instant, period: Duration, n: u32) -> Instant {
        let mut t = t0;
        for _ in 0..n {
            t += period;
            assert_eq!(w.arrived(t), None);
            assert_eq!(w.check(t), None);
        }
        t
    }

    #[test]
    fn the_period_is_learned_and_a_silence_of_k_periods_is_one_stall_then_one_resume() {
        let t0 = Instant::now();
        let mut w = StreamWatch::new("robot/state", 25.0);
        w.start(t0);
        assert_eq!(w.period(), DEFAULT_PERIOD);
        let t = feed(&mut w, t0, ms(40), 30);
        assert_eq!(w.period(), ms(40));
        assert_eq!(w.threshold(), ms(1000));
        assert_eq!(w.check(t + ms(999)), None);
        match w.check(t + ms(1000)) {
            Some(StreamEvent::Stalled {
                silent,
                threshold,
                period,
            }) => {
                assert_eq!((silent, threshold, period), (ms(1000), ms(1000), ms(40)));
            }
            other => panic!("{other:?}"),
        }
        assert!(w.is_stalled());
        // Reported once.
        assert_eq!(w.check(t + ms(3000)), None);
        assert_eq!(
            w.arrived(t + ms(5000)),
            Some(StreamEvent::Resumed { after: ms(5000) })
        );
        assert_eq!((w.stalls, w.longest_secs), (1, 5.0));
        // The stall's gap is not a period.
        assert_eq!(w.period(), ms(40));
    }

    #[test]
    fn a_fast_stream_is_not_stalled_before_the_floor_and_a_silent_start_is_a_stall() {
        let t0 = Instant::now();
        let mut w = StreamWatch::new("frames of cam1", 25.0);
        w.start(t0);
        let t = feed(&mut w, t0, ms(4), 20);
        assert_eq!(w.threshold(), MIN_STALL);
        assert_eq!(w.check(t + ms(400)), None);
        assert!(matches!(
            w.check(t + ms(500)),
            Some(StreamEvent::Stalled { .. })
        ));
        // A new episode whose stream never starts.
        w.stop();
        assert_eq!(w.check(t + ms(9000)), None, "not watched between episodes");
        let t1 = t + ms(10_000);
        w.start(t1);
        assert!(matches!(
            w.check(t1 + ms(600)),
            Some(StreamEvent::Stalled { .. })
        ));
    }

    #[test]
    fn the_gap_across_a_start_is_not_a_period() {
        let t0 = Instant::now();
        let mut w = StreamWatch::new("robot/state", 25.0);
        w.start(t0);
        let t = feed(&mut w, t0, ms(20), 10);
        w.stop();
        // Ten seconds between episodes, then the same rate again.
        let t1 = t + ms(10_000);
        w.start(t1);
        feed(&mut w, t1 + ms(300), ms(20), 10);
        assert_eq!(w.period(), ms(20));
    }
}
