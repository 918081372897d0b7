//! Recording from zenoh: subscribers on `PREFIX/PATTERN` feed a queue, one writer thread
//! writes the queue into a [`RecordingWriter`] and closes chunks on time. Shared by the
//! `lfd-recorder` service and `lfd record`.
//!
//! The subscriber callbacks never block zenoh's receive path: a sample is queued if the queue
//! holds less than `queue_bytes` of payload, otherwise it is dropped and counted (`dropped`),
//! so a recorder that cannot keep up shows it instead of slowing the publishers down.

use crate::RecorderError;
use crate::writer::{Outcome, RecordingWriter, Stats};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::key_expr::KeyExpr;

/// What to record.
#[derive(Debug, Clone)]
pub struct LiveOptions {
    /// Key expressions below the prefix (`**`, `robot/state`, `camera/*/frame`).
    pub patterns: Vec<String>,
    /// Keys never recorded (e.g. the recorder's own health).
    pub exclude: Vec<String>,
    /// Largest payload total waiting for the writer before samples are dropped (bytes).
    pub queue_bytes: usize,
}

impl Default for LiveOptions {
    fn default() -> Self {
        LiveOptions {
            patterns: vec!["**".into()],
            exclude: Vec::new(),
            queue_bytes: 512 << 20,
        }
    }
}

/// Called by the writer thread for each sample: `(key, payload bytes, outcome)`.
pub type OnSample = Box<dyn Fn(&str, usize, &Outcome) + Send>;

/// The key expressions `PREFIX/PATTERN` of `patterns`, checked, with those included in another
/// one removed (a sample must reach the writer once).
pub fn key_expressions(
    prefix: &str,
    patterns: &[String],
) -> Result<Vec<KeyExpr<'static>>, RecorderError> {
    lfd_msg::topics::check_prefix(prefix).map_err(|reason| RecorderError::Argument {
        what: "--key-prefix".into(),
        reason,
    })?;
    if patterns.is_empty() {
        return Err(RecorderError::Argument {
            what: "--topics".into(),
            reason: "no pattern given".into(),
        });
    }
    let mut exprs: Vec<KeyExpr<'static>> = Vec::new();
    for p in patterns {
        let bad = |reason: String| RecorderError::Argument {
            what: format!("--topics `{p}`"),
            reason,
        };
        if p.is_empty() || p.starts_with('/') || p.ends_with('/') {
            return Err(bad(
                "a key expression below the key prefix, e.g. `robot/state`, `camera/*/frame` or `**`"
                    .into(),
            ));
        }
        let ke = KeyExpr::try_from(format!("{prefix}/{p}"))
            .map_err(|e| bad(format!("not a zenoh key expression: {e}")))?;
        exprs.push(ke);
    }
    let mut kept: Vec<KeyExpr<'static>> = Vec::new();
    for (i, ke) in exprs.iter().enumerate() {
        let covered = exprs
            .iter()
            .enumerate()
            .any(|(j, other)| j != i && other.includes(ke) && (!ke.includes(other) || j < i));
        if !covered {
            kept.push(ke.clone());
        }
    }
    Ok(kept)
}

enum Item {
    Sample {
        key: String,
        payload: Vec<u8>,
        received_wall_ns: u64,
    },
    Stop,
}

/// Progress of a live recording, readable while it runs.
#[derive(Debug, Default)]
pub struct Progress {
    stats: Mutex<Stats>,
    dropped: AtomicU64,
    queued_bytes: AtomicUsize,
}

impl Progress {
    /// The writer's counters so far.
    pub fn stats(&self) -> Stats {
        self.stats.lock().unwrap_or_else(|p| p.into_inner()).clone()
    }

    /// Samples dropped because the queue was full.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    /// Payload bytes waiting for the writer.
    pub fn queued_bytes(&self) -> usize {
        self.queued_bytes.load(Ordering::Relaxed)
    }
}

/// The result of a live recording.
#[derive(Debug, Clone)]
pub struct LiveSummary {
    /// The writer's counters.
    pub stats: Stats,
    /// Samples dropped because the queue was full.
    pub dropped: u64,
    /// Size of the file at the end (bytes).
    pub file_bytes: u64,
}

/// A recording in progress.
pub struct LiveRecorder {
    subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
    tx: mpsc::Sender<Item>,
    thread: Option<std::thread::JoinHandle<Result<Stats, RecorderError>>>,
    progress: Arc<Progress>,
    path: std::path::PathBuf,
}

impl std::fmt::Debug for LiveRecorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LiveRecorder")
            .field("path", &self.path)
            .field("subscribers", &self.subscribers.len())
            .finish_non_exhaustive()
    }
}

impl LiveRecorder {
    /// Subscribes on `session` to each pattern under the writer's prefix and starts writing.
    pub async fn start(
        session: &zenoh::Session,
        writer: RecordingWriter,
        options: &LiveOptions,
        on_sample: OnSample,
    ) -> Result<LiveRecorder, RecorderError> {
        let exprs = key_expressions(writer.prefix(), &options.patterns)?;
        let progress = Arc::new(Progress::default());
        let (tx, rx) = mpsc::channel::<Item>();
        let path = writer.path().to_path_buf();
        let thread = {
            let progress = progress.clone();
            std::thread::Builder::new()
                .name("mcap-writer".into())
                .spawn(move || write_loop(writer, rx, progress, on_sample))
                .map_err(|e| RecorderError::Io {
                    path: path.clone(),
                    what: "starting the writer thread".into(),
                    source: e,
                })?
        };
        let exclude: Arc<Vec<String>> = Arc::new(options.exclude.clone());
        let mut subscribers = Vec::new();
        for (i, ke) in exprs.iter().enumerate() {
            // Keys also matched by an earlier expression are that one's (no duplicates).
            let earlier: Vec<KeyExpr<'static>> = exprs[..i].to_vec();
            let tx = tx.clone();
            let progress = progress.clone();
            let exclude = exclude.clone();
            let limit = options.queue_bytes;
            let sub = session
                .declare_subscriber(ke.clone())
                .callback(move |sample: zenoh::sample::Sample| {
                    let key = sample.key_expr();
                    if earlier.iter().any(|e| e.includes(key))
                        || exclude.iter().any(|x| x == key.as_str())
                    {
                        return;
                    }
                    let payload = sample.payload().to_bytes().into_owned();
                    let len = payload.len();
                    let queued = progress.queued_bytes.fetch_add(len, Ordering::Relaxed);
                    if queued + len > limit {
                        progress.queued_bytes.fetch_sub(len, Ordering::Relaxed);
                        progress.dropped.fetch_add(1, Ordering::Relaxed);
                        return;
                    }
                    let item = Item::Sample {
                        key: key.as_str().to_owned(),
                        payload,
                        received_wall_ns: lfd_msg::wall_clock_ns(),
                    };
                    if tx.send(item).is_err() {
                        progress.queued_bytes.fetch_sub(len, Ordering::Relaxed);
                    }
                })
                .await
                .map_err(|e| RecorderError::Argument {
                    what: format!("subscribing to {ke}"),
                    reason: e.to_string(),
                })?;
            subscribers.push(sub);
        }
        Ok(LiveRecorder {
            subscribers,
            tx,
            thread: Some(thread),
            progress,
            path,
        })
    }

    /// The progress counters.
    pub fn progress(&self) -> &Progress {
        &self.progress
    }

    /// The key expressions subscribed to.
    pub fn key_expressions(&self) -> Vec<String> {
        self.subscribers
            .iter()
            .map(|s| s.key_expr().as_str().to_owned())
            .collect()
    }

    /// Whether the writer thread stopped on its own (an I/O error: [`LiveRecorder::finish`]
    /// returns it).
    pub fn failed(&self) -> bool {
        self.thread.as_ref().is_none_or(|t| t.is_finished())
    }

    /// Stops subscribing, writes what is queued, closes the file (summary, footer, fsync).
    pub async fn finish(mut self) -> Result<LiveSummary, RecorderError> {
        for s in self.subscribers.drain(..) {
            let _ = s.undeclare().await;
        }
        let _ = self.tx.send(Item::Stop);
        let thread = self.thread.take().expect("finish runs once");
        let stats = tokio::task::spawn_blocking(move || thread.join())
            .await
            .map_err(|e| RecorderError::Argument {
                what: "the writer thread".into(),
                reason: e.to_string(),
            })?
            .map_err(|_| RecorderError::Argument {
                what: "the writer thread".into(),
                reason: "it panicked".into(),
            })??;
        let file_bytes = std::fs::metadata(&self.path).map(|m| m.len()).unwrap_or(0);
        Ok(LiveSummary {
            stats,
            dropped: self.progress.dropped(),
            file_bytes,
        })
    }
}

fn write_loop(
    mut writer: RecordingWriter,
    rx: mpsc::Receiver<Item>,
    progress: Arc<Progress>,
    on_sample: OnSample,
) -> Result<Stats, RecorderError> {
    let mut published = Instant::now();
    loop {
        let wait = writer
            .chunk_deadline()
            .map(|d| d.saturating_duration_since(Instant::now()))
            .unwrap_or(Duration::from_millis(200));
        match rx.recv_timeout(wait) {
            Ok(Item::Sample {
                key,
                payload,
                received_wall_ns,
            }) => {
                progress
                    .queued_bytes
                    .fetch_sub(payload.len(), Ordering::Relaxed);
                let outcome = writer.write(&key, &payload, received_wall_ns)?;
                on_sample(&key, payload.len(), &outcome);
            }
            Ok(Item::Stop) | Err(mpsc::RecvTimeoutError::Disconnected) => break,
            Err(mpsc::RecvTimeoutError::Timeout) => {}
        }
        writer.close_chunk_if_due(Instant::now())?;
        if published.elapsed() >= Duration::from_millis(50) {
            *progress.stats.lock().unwrap_or_else(|p| p.into_inner()) = writer.stats().clone();
            published = Instant::now();
        }
    }
    let stats = writer.finish()?;
    *progress.stats.lock().unwrap_or_else(|p| p.into_inner()) = stats.clone();
    Ok(stats)
}
