//! The live view: a service on the bus (`lfd-view`, or `lfd view` in the command line) that
//! subscribes to the keys it shows and serves the [`Viewer`]'s channels on a Foxglove
//! WebSocket server (the Foxglove SDK's, on loopback by default, port 8765). Each source on the
//! bus (the frames, 460 kB a tick with both cameras; the detections; the robot's state; the
//! scene truth; the policy's output) is subscribed to only while a client subscribes to a
//! channel made from it ([`crate::viewer::SinkWatch`], looked at every 100 ms; health counters
//! `subscribed/frames`, ...): without one it is not even transported to the view. The episode
//! status and the health messages are always taken.
//!
//! A slow viewer never slows the loop. The zenoh callback only queues the payload and returns:
//! camera frames latest-only (a frame not yet converted is replaced by the next one of its
//! camera, counted `frames_replaced`), the other messages in a bounded queue (the oldest
//! dropped when full, counted `dropped`). One thread converts and logs them. The server keeps
//! at most `--backlog` messages per client and drops the oldest for a client that reads too
//! slowly (or not at all); a channel no client subscribes to is not encoded (a frame not even
//! decoded). At most `--max-image-hz` (60) images per second and camera are sent: every frame
//! in real time (the cameras run at 50 Hz at most), a lockstep run faster than that thinned
//! (`frames_thinned`), before the frame is copied. Health counters: `clients`, `logged`,
//! `frames_replaced`, `frames_thinned`, `dropped`; rejected
//! payloads are counted by key with their reason, like every service's.

use crate::viewer::{Handled, Route, Source, Viewer, route};
use anyhow::{Context as _, Result};
use foxglove::{Context, WebSocketServer, WebSocketServerHandle};
use lfd_msg::health::ServiceState;
use lfd_msg::topics;
use lfd_service::{HealthCounters, Service, ServiceArgs};
use std::collections::{BTreeMap, HashMap, VecDeque};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

/// Default port of the Foxglove WebSocket server (the Foxglove app's default).
pub const DEFAULT_PORT: u16 = 8765;
/// Most messages other than frames waiting for the converting thread.
pub const QUEUE_DEPTH: usize = 4096;

/// `lfd view` / `lfd-view` flags.
#[derive(Debug, Clone, clap::Args)]
pub struct ViewArgs {
    /// Address the Foxglove WebSocket server listens on. Loopback by default: the server has no
    /// authentication, so give another address only on purpose (or reach it through an SSH
    /// tunnel).
    #[arg(long = "view-address", default_value = "127.0.0.1")]
    pub address: String,
    /// Port of the Foxglove WebSocket server (0: a free port, printed).
    #[arg(long = "port", default_value_t = DEFAULT_PORT)]
    pub port: u16,
    /// Messages the server buffers per client before dropping the oldest (a client that reads
    /// slowly or not at all costs at most this many).
    #[arg(long, default_value_t = 64)]
    pub backlog: usize,
    /// Cameras whose channels exist from the start (others appear with their first frame).
    #[arg(long, value_delimiter = ',', default_value = "cam1,cam2")]
    pub cameras: Vec<String>,
    /// Most images per second and camera sent to the viewers (0: every frame). The default is
    /// above the cameras' rate in real time (50 Hz at most), so that every frame is shown
    /// there; a lockstep run faster than real time is thinned to it (a display shows no more).
    #[arg(long, default_value_t = 60.0)]
    pub max_image_hz: f64,
    /// The common service flags (zenoh session, key prefix, name, logs, health).
    #[command(flatten)]
    pub service: ServiceArgs,
}

#[derive(Default)]
struct Queues {
    /// Each camera key's token bucket for `--max-image-hz`.
    frame_buckets: HashMap<String, FrameBucket>,
    /// The newest unconverted frame of each camera key.
    frames: HashMap<String, Vec<u8>>,
    /// Frame keys in arrival order (each once).
    frame_order: VecDeque<String>,
    /// The other messages, oldest first.
    others: VecDeque<(String, Vec<u8>)>,
    closed: bool,
}

/// The hand-off between the zenoh callback and the converting thread.
#[derive(Default)]
struct Inbox {
    queues: Mutex<Queues>,
    ready: Condvar,
    /// Most frames per second and camera taken (0: every frame).
    max_frame_hz: f64,
}

/// Frames of a camera that may come in a burst under `--max-image-hz` (the transport's
/// jitter bunches frames of a steady 50 Hz camera: a bucket this deep passes all of them, the
/// average rate is still capped).
const FRAME_BURST: f64 = 4.0;

/// A token bucket: filled at a rate, [`FRAME_BURST`] deep; a frame takes a token.
#[derive(Debug, Clone, Copy)]
struct FrameBucket {
    tokens: f64,
    filled: Instant,
}

impl FrameBucket {
    fn new(now: Instant) -> Self {
        FrameBucket {
            tokens: FRAME_BURST,
            filled: now,
        }
    }

    /// Whether a frame arriving at `now` is taken, with the bucket filled at `hz`.
    fn take(&mut self, now: Instant, hz: f64) -> bool {
        let elapsed = now.saturating_duration_since(self.filled).as_secs_f64();
        self.tokens = (self.tokens + elapsed * hz).min(FRAME_BURST);
        self.filled = now;
        if self.tokens >= 1.0 {
            self.tokens -= 1.0;
            true
        } else {
            false
        }
    }
}

impl Inbox {
    /// Whether a frame of `key` arriving now is to be taken: a token bucket per camera,
    /// filled at `--max-image-hz`, [`FRAME_BURST`] deep; counts the frames left
    /// (`frames_thinned`).
    fn take_frame(&self, key: &str, health: &HealthCounters) -> bool {
        if self.max_frame_hz <= 0.0 {
            return true;
        }
        let now = Instant::now();
        let mut q = self.queues.lock().unwrap_or_else(|e| e.into_inner());
        let taken = q
            .frame_buckets
            .entry(key.to_owned())
            .or_insert_with(|| FrameBucket::new(now))
            .take(now, self.max_frame_hz);
        if !taken {
            health.add("frames_thinned", 1.0);
        }
        taken
    }

    fn push(&self, key: String, bytes: Vec<u8>, is_frame: bool, health: &HealthCounters) {
        let mut q = self.queues.lock().unwrap_or_else(|e| e.into_inner());
        if is_frame {
            if q.frames.insert(key.clone(), bytes).is_some() {
                health.add("frames_replaced", 1.0);
            } else {
                q.frame_order.push_back(key);
            }
        } else {
            if q.others.len() >= QUEUE_DEPTH {
                q.others.pop_front();
                health.add("dropped", 1.0);
            }
            q.others.push_back((key, bytes));
        }
        drop(q);
        self.ready.notify_one();
    }

    /// The next message to convert (the small ones first), or `None` once closed and empty.
    fn pop(&self) -> Option<(String, Vec<u8>)> {
        let mut q = self.queues.lock().unwrap_or_else(|e| e.into_inner());
        loop {
            if let Some(m) = q.others.pop_front() {
                return Some(m);
            }
            if let Some(key) = q.frame_order.pop_front()
                && let Some(bytes) = q.frames.remove(&key)
            {
                return Some((key, bytes));
            }
            if q.closed {
                return None;
            }
            q = self.ready.wait(q).unwrap_or_else(|e| e.into_inner());
        }
    }

    fn close(&self) {
        self.queues.lock().unwrap_or_else(|e| e.into_inner()).closed = true;
        self.ready.notify_all();
    }
}

/// Starts a Foxglove WebSocket server on `address:port` (port 0: a free one) serving the
/// channels of a new context, with at most `backlog` messages buffered per client; prints
/// where it listens.
pub async fn start_server(
    address: &str,
    port: u16,
    backlog: usize,
    name: &str,
) -> Result<(Arc<Context>, WebSocketServerHandle)> {
    let ctx = Context::new();
    let server = WebSocketServer::new()
        .name(name)
        .bind(address, port)
        .message_backlog_size(backlog.max(1))
        .context(&ctx)
        .start()
        .await
        .with_context(|| {
            format!(
                "starting the Foxglove WebSocket server on {address}:{port} (is the port in \
                 use? give another --port)"
            )
        })?;
    println!(
        "lfd view: Foxglove WebSocket server on ws://{address}:{} (Foxglove app: Open \
         connection, Foxglove WebSocket; layout deploy/foxglove/lfd.json)",
        server.port()
    );
    Ok((ctx, server))
}

/// The bus keys of a source, under `prefix`.
fn source_keys(source: Source, prefix: &str) -> Result<Vec<String>> {
    let keys = match source {
        Source::Frames => vec![topics::CAMERA_FRAME.wildcard(prefix)?],
        Source::Detections => vec![
            topics::VISION_BLOBS.wildcard(prefix)?,
            topics::VISION_PIXEL_STATE.wildcard(prefix)?,
        ],
        Source::RobotState => vec![topics::ROBOT_STATE.wildcard(prefix)?],
        Source::Truth => vec![topics::SIM_TRUTH.wildcard(prefix)?],
        Source::Policy => vec![topics::POLICY_OUTPUT.wildcard(prefix)?],
    };
    Ok(keys)
}

/// A subscriber on `key` whose callback only queues the sample ([`Inbox::push`]).
async fn subscribe(
    service: &Service,
    key: &str,
    inbox: &Arc<Inbox>,
    prefix: &str,
) -> Result<zenoh::pubsub::Subscriber<()>> {
    let inbox = inbox.clone();
    let health = service.health().clone();
    let prefix = prefix.to_owned();
    service
        .session()
        .declare_subscriber(key.to_owned())
        .callback(move |sample| {
            let key = sample.key_expr().as_str().to_owned();
            let Some(r) = route(&prefix, &key) else {
                return;
            };
            if r == Route::Other {
                return;
            }
            health.received();
            let is_frame = matches!(r, Route::Frame(_));
            if is_frame && !inbox.take_frame(&key, &health) {
                // Not copied: thinned to --max-image-hz.
                return;
            }
            inbox.push(
                key,
                sample.payload().to_bytes().into_owned(),
                is_frame,
                &health,
            );
        })
        .await
        .map_err(|e| anyhow::anyhow!("subscribing to {key}: {e}"))
}

/// Runs the live view until SIGINT or SIGTERM.
pub async fn run(args: ViewArgs) -> Result<()> {
    let service = Service::start("view", &args.service).await?;
    let prefix = service.prefix().to_owned();
    let (ctx, server) = start_server(
        &args.address,
        args.port,
        args.backlog,
        &format!("lfd view ({prefix})"),
    )
    .await?;
    tracing::info!(address = %args.address, port = server.port(), "foxglove websocket server started");

    if !(args.max_image_hz.is_finite() && args.max_image_hz >= 0.0) {
        anyhow::bail!(
            "--max-image-hz {}: give a rate >= 0 (0: every frame)",
            args.max_image_hz
        );
    }
    let inbox = Arc::new(Inbox {
        max_frame_hz: args.max_image_hz,
        ..Inbox::default()
    });
    let watch;
    let health = service.health().clone();
    let worker = {
        let inbox = inbox.clone();
        let health = health.clone();
        let mut viewer = Viewer::new(&ctx, &prefix)?;
        let cameras: Vec<&str> = args.cameras.iter().map(String::as_str).collect();
        viewer.create_channels(&cameras)?;
        watch = viewer.sink_watch();
        std::thread::Builder::new()
            .name("lfd-view-convert".into())
            .spawn(move || {
                while let Some((key, bytes)) = inbox.pop() {
                    match viewer.handle(&key, &bytes, None) {
                        Ok(Handled::Logged(n)) => health.add("logged", n as f64),
                        Ok(Handled::Skipped) => {}
                        Err(e) => health.reject(&key, &e.to_string()),
                    }
                }
            })
            .context("starting the converting thread")?
    };
    // The episode status and the health, always; each source only while a client watches a
    // channel made from it.
    let mut always = Vec::new();
    for key in [
        topics::SIM_EPISODE.wildcard(&prefix)?,
        topics::HEALTH.wildcard(&prefix)?,
    ] {
        always.push(subscribe(&service, &key, &inbox, &prefix).await?);
    }
    let mut taken: BTreeMap<Source, Vec<zenoh::pubsub::Subscriber<()>>> = BTreeMap::new();
    service.set_state(ServiceState::Running);
    let mut tick = tokio::time::interval(Duration::from_millis(100));
    loop {
        tokio::select! {
            _ = tick.tick() => {
                health.set("clients", server.client_count() as f64);
                for source in Source::ALL {
                    let watched = watch.watched(source);
                    if watched && !taken.contains_key(&source) {
                        let mut subs = Vec::new();
                        for key in source_keys(source, &prefix)? {
                            subs.push(subscribe(&service, &key, &inbox, &prefix).await?);
                        }
                        tracing::info!(source = source.name(), "a client watches it: subscribed");
                        taken.insert(source, subs);
                    } else if !watched && taken.remove(&source).is_some() {
                        tracing::info!(source = source.name(), "nobody watches it: unsubscribed");
                    }
                    health.set(
                        &format!("subscribed/{}", source.name()),
                        f64::from(u8::from(taken.contains_key(&source))),
                    );
                }
            }
            _ = service.shutdown_requested() => break,
        }
    }
    drop(taken);
    drop(always);
    inbox.close();
    let _ = tokio::task::spawn_blocking(move || worker.join()).await;
    server.stop().wait().await;
    service.stop().await
}

#[cfg(test)]
mod tests {
    use super::FrameBucket;
    use std::time::{Duration, Instant};

    fn taken(bucket: &mut FrameBucket, start: Instant, times_ms: &[u64], hz: f64) -> usize {
        times_ms
            .iter()
            .filter(|t| bucket.take(start + Duration::from_millis(**t), hz))
            .count()
    }

    #[test]
    fn a_jittery_camera_below_the_cap_loses_no_frame() {
        // 50 Hz for 10 s, every frame 0-15 ms late, late ones bunched with the next.
        let start = Instant::now();
        let times: Vec<u64> = (0..500u64).map(|i| i * 20 + (i * 7919 % 16)).collect();
        let mut b = FrameBucket::new(start);
        assert_eq!(taken(&mut b, start, &times, 60.0), 500);
    }

    #[test]
    fn a_faster_stream_is_thinned_to_the_cap_on_average() {
        // 200 Hz for 10 s (a lockstep run): about 60 a second taken, plus the first burst.
        let start = Instant::now();
        let times: Vec<u64> = (0..2000u64).map(|i| i * 5).collect();
        let mut b = FrameBucket::new(start);
        let n = taken(&mut b, start, &times, 60.0);
        assert!(
            (599..=605).contains(&n),
            "{n} frames taken in 10 s at a 60 Hz cap"
        );
    }
}
