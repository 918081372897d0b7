//! # lfd_service: the one shape of every lfd service
//!
//! Every service binary (`lfd-sim`, `lfd-vision`, `lfd-expert`, ...) flattens [`ServiceArgs`]
//! into its clap arguments and starts with [`Service::start`], which
//!
//! - sets up structured logs ([`init_logging`]: `text` or `json` lines on stderr, level from
//!   `--log-level` or `RUST_LOG`);
//! - opens the zenoh session from the common flags ([`lfd_bus::BusArgs`], including
//!   `--zenoh-config FILE`, a zenoh JSON5 file with the flags applied on top);
//! - declares the liveliness token `PREFIX/alive/NAME`, so that supervisors see the service
//!   appear and disappear (a killed process's token vanishes within milliseconds, a frozen
//!   one's after the transport lease);
//! - publishes a [`lfd_msg::health::Health`] message on `PREFIX/health/NAME` every
//!   `--health-period-ms` (messages received, rejected with the reason, published, and the
//!   service's own counters), and once more when it stops;
//! - reports, for each of its publishers, whether a subscriber matches (health counters
//!   `matched/KEY`, KEY below the prefix, e.g. `matched/robot/state`): a supervisor starts an
//!   episode only once the edges it needs are connected, since messages published before a
//!   subscriber is known are lost;
//! - turns SIGINT and SIGTERM into a shutdown request ([`Service::shutdown_requested`]);
//!   [`Service::stop`] publishes the last health message, withdraws the token and closes the
//!   session, so nothing is left half-sent.
//!
//! Typed endpoints ([`Service::publisher`], [`Service::subscriber`]) take a
//! [`lfd_msg::topics::Topic`]: the key comes from the contract, the QoS from the topic, every
//! outgoing message is validated and counted, and every incoming one is decoded and validated;
//! a message that fails is counted as rejected with its reason (and logged), never passed on.
//! Each subscriber also keeps the newest header of every source on every key ([`Freshness`]):
//! a replayed or duplicated message (its `seq` not above the last one's) and a stale one (its
//! stamp older on the same clock) are rejected the same way; a source whose liveliness token
//! goes away, or whose `seq` starts again from 0, starts over (a restarted publisher).
//! The maths and the simulation stay out of this crate: services wrap libraries.

use anyhow::{Context, Result, anyhow};
use lfd_bus::BusArgs;
use lfd_msg::health::{Health, Rejection, ServiceState, clip_reason};
use lfd_msg::topics::{self, Qos, Topic};
use lfd_msg::{ClockKind, Header, Message, wall_clock_ns};
use std::collections::{BTreeMap, VecDeque};
use std::marker::PhantomData;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::sync::watch;
use zenoh::handlers::{FifoChannelHandler, RingChannelHandler};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::Sample;

pub use lfd_bus;
pub use lfd_msg;
pub use tracing;
pub use zenoh;

/// Log line format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum LogFormat {
    /// Human-readable lines with `key=value` fields.
    Text,
    /// One JSON object per line (timestamp, level, target, message, fields).
    Json,
}

/// The flags every service accepts.
#[derive(Debug, Clone, clap::Args)]
pub struct ServiceArgs {
    /// zenoh session flags.
    #[command(flatten)]
    pub bus: BusArgs,
    /// Name of this service instance (its health and liveliness keys); default: the service's.
    #[arg(long = "name")]
    pub name: Option<String>,
    /// Log format on stderr.
    #[arg(long = "log-format", value_enum, default_value_t = LogFormat::Text)]
    pub log_format: LogFormat,
    /// Log level (`error`, `warn`, `info`, `debug`, `trace`); `RUST_LOG` overrides it.
    #[arg(long = "log-level", default_value = "info")]
    pub log_level: String,
    /// Period of the health messages (milliseconds).
    #[arg(long = "health-period-ms", default_value_t = 1000)]
    pub health_period_ms: u64,
}

impl ServiceArgs {
    /// Arguments for tests and embedded use: peer mode on loopback.
    pub fn loopback(listen: &[&str], connect: &[&str]) -> Self {
        ServiceArgs {
            bus: BusArgs::loopback(listen, connect),
            name: None,
            log_format: LogFormat::Text,
            log_level: "info".into(),
            health_period_ms: 1000,
        }
    }
}

/// Sets up the global logger once (later calls do nothing).
pub fn init_logging(format: LogFormat, level: &str) {
    use tracing_subscriber::EnvFilter;
    // zenoh logs a lot at info; keep its noise at warn unless asked for.
    let filter = EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| EnvFilter::new(format!("{level},zenoh=warn,zenoh_transport=warn")));
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false);
    let _ = match format {
        LogFormat::Text => builder.with_ansi(false).try_init(),
        LogFormat::Json => builder.json().flatten_event(true).try_init(),
    };
}

#[derive(Debug)]
struct HealthState {
    state: ServiceState,
    received: u64,
    rejected: u64,
    published: u64,
    rejected_by_key: BTreeMap<String, u64>,
    recent: VecDeque<Rejection>,
    counters: BTreeMap<String, f64>,
}

/// The counters behind a service's health messages, shared by its endpoints.
#[derive(Debug, Clone)]
pub struct HealthCounters {
    inner: Arc<Mutex<HealthState>>,
    started: Instant,
    /// The service's publishers, whose matching status the health messages report.
    publishers: Arc<Mutex<Vec<std::sync::Weak<PublisherInner>>>>,
    prefix_len: usize,
}

pub use lfd_msg::health::matched_counter;

impl HealthCounters {
    fn new(prefix: &str) -> Self {
        HealthCounters {
            publishers: Arc::new(Mutex::new(Vec::new())),
            prefix_len: prefix.len() + 1,
            inner: Arc::new(Mutex::new(HealthState {
                state: ServiceState::Starting,
                received: 0,
                rejected: 0,
                published: 0,
                rejected_by_key: BTreeMap::new(),
                recent: VecDeque::new(),
                counters: BTreeMap::new(),
            })),
            started: Instant::now(),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, HealthState> {
        // A panicking holder cannot leave the counters inconsistent: keep using them.
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// One accepted message.
    pub fn received(&self) {
        self.lock().received += 1;
    }

    /// One published message.
    pub fn published(&self) {
        self.lock().published += 1;
    }

    /// One rejected input on `key`, with the reason (also logged as a warning).
    pub fn reject(&self, key: &str, reason: &str) {
        tracing::warn!(key, reason, "rejected");
        let mut h = self.lock();
        h.rejected += 1;
        let n = h.rejected_by_key.len();
        // Bound the map: a flood of distinct keys is folded into one entry.
        let slot = if n < lfd_msg::health::MAX_COUNTERS - 1 || h.rejected_by_key.contains_key(key) {
            key.to_owned()
        } else {
            "(other keys)".to_owned()
        };
        *h.rejected_by_key.entry(slot).or_insert(0) += 1;
        if h.recent.len() == lfd_msg::health::MAX_RECENT_REJECTIONS {
            h.recent.pop_front();
        }
        h.recent.push_back(Rejection {
            key: clip_reason(key),
            reason: clip_reason(reason),
            wall_ns: wall_clock_ns(),
        });
    }

    /// Sets a service-specific counter or gauge.
    pub fn set(&self, name: &str, value: f64) {
        let mut h = self.lock();
        if h.counters.len() < lfd_msg::health::MAX_COUNTERS || h.counters.contains_key(name) {
            h.counters
                .insert(name.to_owned(), if value.is_finite() { value } else { 0.0 });
        }
    }

    /// Adds `by` to a service-specific counter.
    pub fn add(&self, name: &str, by: f64) {
        let mut h = self.lock();
        if h.counters.len() < lfd_msg::health::MAX_COUNTERS || h.counters.contains_key(name) {
            *h.counters.entry(name.to_owned()).or_insert(0.0) += by;
        }
    }

    /// Refreshes the `matched/KEY` counters from the publishers' matching status.
    async fn update_matching(&self) {
        let publishers: Vec<Arc<PublisherInner>> = {
            let mut list = self.publishers.lock().unwrap_or_else(|p| p.into_inner());
            list.retain(|w| w.strong_count() > 0);
            list.iter().filter_map(|w| w.upgrade()).collect()
        };
        for p in publishers {
            let matched = p
                .publisher
                .matching_status()
                .await
                .map(|s| s.matching())
                .unwrap_or(false);
            let below = p.key.get(self.prefix_len..).unwrap_or(&p.key);
            if !below.starts_with("health/") {
                self.set(&matched_counter(below), f64::from(u8::from(matched)));
            }
        }
    }

    /// Sets the life-cycle state.
    pub fn set_state(&self, state: ServiceState) {
        self.lock().state = state;
    }

    /// Messages rejected so far.
    pub fn rejected_count(&self) -> u64 {
        self.lock().rejected
    }

    /// The health message for `service` now.
    pub fn snapshot(&self, header: Header, service: &str) -> Health {
        let h = self.lock();
        Health {
            header,
            service: service.to_owned(),
            state: h.state,
            uptime_secs: self.started.elapsed().as_secs_f64(),
            received: h.received,
            rejected: h.rejected,
            published: h.published,
            rejected_by_key: h.rejected_by_key.clone(),
            recent_rejections: h.recent.iter().cloned().collect(),
            counters: h.counters.clone(),
        }
    }
}

/// A running service: its session, health, liveliness token and shutdown signal.
#[derive(Debug)]
pub struct Service {
    name: String,
    prefix: String,
    session: zenoh::Session,
    health: HealthCounters,
    health_pub: Publisher<Health>,
    health_task: tokio::task::JoinHandle<()>,
    token: Option<zenoh::liveliness::LivelinessToken>,
    shutdown: watch::Receiver<bool>,
    trackers: Trackers,
    _alive_sub: zenoh::pubsub::Subscriber<()>,
}

impl Service {
    /// Starts the service `default_name` (or `--name`): logs, session, liveliness, health,
    /// signal handling. Must be called inside a tokio runtime.
    pub async fn start(default_name: &str, args: &ServiceArgs) -> Result<Service> {
        init_logging(args.log_format, &args.log_level);
        let name = args.name.clone().unwrap_or_else(|| default_name.to_owned());
        lfd_msg::check_name("--name", &name).map_err(|e| anyhow!(e))?;
        let prefix = args.bus.prefix.clone();
        topics::check_prefix(&prefix).map_err(|e| anyhow!("--key-prefix: {e}"))?;
        let session = lfd_bus::open_async(&args.bus).await?;
        let health = HealthCounters::new(&prefix);
        let token_key = topics::ALIVE.key(&prefix, &[&name])?;
        let token = session
            .liveliness()
            .declare_token(token_key.clone())
            .await
            .map_err(|e| anyhow!("declaring the liveliness token {token_key}: {e}"))?;
        let health_pub =
            Publisher::declare(&session, &name, &health, topics::HEALTH, &prefix, &[&name]).await?;
        // A source whose token goes away (stopped, killed, frozen past the lease) starts over
        // in every subscriber's freshness check: a restarted publisher numbers from 0 again.
        let trackers = Trackers::default();
        let alive_key = topics::ALIVE.wildcard(&prefix)?;
        let alive_sub = {
            let trackers = trackers.clone();
            session
                .liveliness()
                .declare_subscriber(alive_key.clone())
                .callback(move |sample: Sample| {
                    if sample.kind() == zenoh::sample::SampleKind::Delete
                        && let Some(source) = sample.key_expr().as_str().rsplit('/').next()
                    {
                        trackers.forget_source(source);
                    }
                })
                .await
                .map_err(|e| anyhow!("declaring a liveliness subscriber on {alive_key}: {e}"))?
        };
        let (tx, shutdown) = watch::channel(false);
        spawn_signal_handler(tx, name.clone());
        let period = Duration::from_millis(args.health_period_ms.max(10));
        let health_task = {
            let health = health.clone();
            let publisher = health_pub.clone_inner();
            let name = name.clone();
            tokio::spawn(async move {
                let mut interval = tokio::time::interval(period);
                interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
                loop {
                    interval.tick().await;
                    health.update_matching().await;
                    let header = publisher.next_header(wall_clock_ns(), ClockKind::Wall);
                    let msg = health.snapshot(header, &name);
                    if let Err(e) = publisher.put_quiet(&msg).await {
                        tracing::debug!(error = %e, "health publish failed");
                    }
                }
            })
        };
        tracing::info!(service = %name, prefix = %prefix, zid = %session.zid(), "started");
        Ok(Service {
            name,
            prefix,
            session,
            health,
            health_pub,
            health_task,
            token: Some(token),
            shutdown,
            trackers,
            _alive_sub: alive_sub,
        })
    }

    /// The service's instance name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The key prefix.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// The zenoh session (for queryables and liveliness queries).
    pub fn session(&self) -> &zenoh::Session {
        &self.session
    }

    /// The health counters.
    pub fn health(&self) -> &HealthCounters {
        &self.health
    }

    /// Sets the life-cycle state reported in the health messages.
    pub fn set_state(&self, state: ServiceState) {
        self.health.set_state(state);
    }

    /// A header from this service with no sequence (for replies and one-off messages).
    pub fn header(&self, stamp_ns: u64, clock: ClockKind) -> Header {
        Header::new(self.name.clone(), 0, stamp_ns, clock)
    }

    /// The full key of `topic` with `names` for its placeholders.
    pub fn key<T>(&self, topic: Topic<T>, names: &[&str]) -> Result<String> {
        Ok(topic.key(&self.prefix, names)?)
    }

    /// A typed publisher on `topic` (QoS from the topic).
    pub async fn publisher<T: Message>(
        &self,
        topic: Topic<T>,
        names: &[&str],
    ) -> Result<Publisher<T>> {
        Publisher::declare(
            &self.session,
            &self.name,
            &self.health,
            topic,
            &self.prefix,
            names,
        )
        .await
    }

    /// A typed publisher on `topic` with another QoS than the topic's default (e.g. frames
    /// published reliably in lockstep).
    pub async fn publisher_with_qos<T: Message>(
        &self,
        topic: Topic<T>,
        names: &[&str],
        qos: Qos,
    ) -> Result<Publisher<T>> {
        self.publisher(topic.with_qos(qos), names).await
    }

    /// A typed subscriber on `topic`: `Some(names)` for one instance, `None` for all of them
    /// (placeholders as `*`). Topics of [`Qos::Latest`] keep only the newest `depth` samples.
    pub async fn subscriber<T: Message>(
        &self,
        topic: Topic<T>,
        names: Option<&[&str]>,
    ) -> Result<Subscriber<T>> {
        let key = match names {
            Some(n) => topic.key(&self.prefix, n)?,
            None => topic.wildcard(&self.prefix)?,
        };
        Subscriber::declare(&self.session, &self.health, &self.trackers, key, topic.qos).await
    }

    /// A typed subscriber that calls `on_message` on zenoh's receiving thread for each valid
    /// message (invalid ones are rejected and counted), with no hop through the async runtime:
    /// for a control loop waiting on a thread of its own. Keep the returned handle alive.
    pub async fn subscribe_callback<T, F>(
        &self,
        topic: Topic<T>,
        names: Option<&[&str]>,
        on_message: F,
    ) -> Result<CallbackSubscriber>
    where
        T: Message,
        F: Fn(Received<T>) + Send + Sync + 'static,
    {
        let key = match names {
            Some(n) => topic.key(&self.prefix, n)?,
            None => topic.wildcard(&self.prefix)?,
        };
        let health = self.health.clone();
        let freshness = self.trackers.add();
        let subscriber = self
            .session
            .declare_subscriber(key.clone())
            .callback(move |sample: Sample| {
                if let Some(r) = accept_sample::<T>(&sample, &health, &freshness) {
                    on_message(r);
                }
            })
            .await
            .map_err(|e| anyhow!("declaring a subscriber on {key}: {e}"))?;
        Ok(CallbackSubscriber {
            _subscriber: subscriber,
            key,
        })
    }

    /// A receiver that turns true when SIGINT or SIGTERM arrives (or [`Service::request_stop`]).
    pub fn shutdown_signal(&self) -> watch::Receiver<bool> {
        self.shutdown.clone()
    }

    /// Resolves when a shutdown was requested.
    pub async fn shutdown_requested(&self) {
        let mut rx = self.shutdown.clone();
        let _ = rx.wait_for(|stop| *stop).await;
    }

    /// Whether a shutdown was requested.
    pub fn is_shutting_down(&self) -> bool {
        *self.shutdown.borrow()
    }

    /// Publishes the last health message (state `stopping`), withdraws the liveliness token and
    /// closes the session.
    pub async fn stop(mut self) -> Result<()> {
        self.health.set_state(ServiceState::Stopping);
        self.health_task.abort();
        let header = self
            .health_pub
            .next_header(wall_clock_ns(), ClockKind::Wall);
        let last = self.health.snapshot(header, &self.name);
        let _ = self.health_pub.put(&last).await;
        if let Some(token) = self.token.take() {
            let _ = token.undeclare().await;
        }
        // Let the last messages leave before the transport closes.
        tokio::time::sleep(Duration::from_millis(50)).await;
        self.session
            .close()
            .await
            .map_err(|e| anyhow!("closing the zenoh session: {e}"))?;
        tracing::info!(service = %self.name, "stopped");
        Ok(())
    }
}

fn spawn_signal_handler(tx: watch::Sender<bool>, name: String) {
    tokio::spawn(async move {
        #[cfg(unix)]
        {
            use tokio::signal::unix::{SignalKind, signal};
            let (Ok(mut term), Ok(mut int)) = (
                signal(SignalKind::terminate()),
                signal(SignalKind::interrupt()),
            ) else {
                tracing::error!("cannot install the SIGINT/SIGTERM handlers");
                return;
            };
            let which = tokio::select! {
                _ = term.recv() => "SIGTERM",
                _ = int.recv() => "SIGINT",
            };
            tracing::info!(service = %name, signal = which, "shutdown requested");
        }
        #[cfg(not(unix))]
        {
            let _ = tokio::signal::ctrl_c().await;
            tracing::info!(service = %name, "shutdown requested");
        }
        let _ = tx.send(true);
    });
}

/// The zenoh publisher settings of a contract QoS: congestion control, priority, express (what
/// every typed publisher uses; replay tools publish with the same).
pub fn qos_settings(qos: Qos) -> (CongestionControl, Priority, bool) {
    match qos {
        Qos::Latest => (CongestionControl::Drop, Priority::DataLow, false),
        // Express (no batching delay): these are the control loop's messages; throughput-heavy
        // streams (real-time frames) are `Latest`.
        Qos::Reliable => (CongestionControl::Block, Priority::Data, true),
        Qos::Command => (CongestionControl::Block, Priority::InteractiveHigh, true),
    }
}

/// A raw publisher on `key` with the settings of `qos` ([`qos_settings`]): what the typed
/// publishers declare, and what replay tools publish recorded bytes with.
pub async fn declare_publisher(
    session: &zenoh::Session,
    key: String,
    qos: Qos,
) -> Result<zenoh::pubsub::Publisher<'static>> {
    let (cc, priority, express) = qos_settings(qos);
    session
        .declare_publisher(key.clone())
        .congestion_control(cc)
        .priority(priority)
        .express(express)
        .await
        .map_err(|e| anyhow!("declaring a publisher on {key}: {e}"))
}

/// A typed publisher: validates, encodes, counts; numbers its headers.
#[derive(Debug)]
pub struct Publisher<T> {
    inner: Arc<PublisherInner>,
    _message: PhantomData<fn(T)>,
}

#[derive(Debug)]
struct PublisherInner {
    publisher: zenoh::pubsub::Publisher<'static>,
    key: String,
    source: String,
    seq: AtomicU64,
    health: HealthCounters,
}

impl<T: Message> Publisher<T> {
    async fn declare(
        session: &zenoh::Session,
        source: &str,
        health: &HealthCounters,
        topic: Topic<T>,
        prefix: &str,
        names: &[&str],
    ) -> Result<Self> {
        let key = topic.key(prefix, names)?;
        let publisher = declare_publisher(session, key.clone(), topic.qos).await?;
        let inner = Arc::new(PublisherInner {
            publisher,
            key,
            source: source.to_owned(),
            seq: AtomicU64::new(0),
            health: health.clone(),
        });
        health
            .publishers
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .push(Arc::downgrade(&inner));
        Ok(Publisher {
            inner,
            _message: PhantomData,
        })
    }

    fn clone_inner(&self) -> Publisher<T> {
        Publisher {
            inner: self.inner.clone(),
            _message: PhantomData,
        }
    }

    /// The key it publishes on.
    pub fn key(&self) -> &str {
        &self.inner.key
    }

    /// The next header of this publisher: its source, the next sequence number, `stamp_ns` on
    /// `clock`.
    pub fn next_header(&self, stamp_ns: u64, clock: ClockKind) -> Header {
        let seq = self.inner.seq.fetch_add(1, Ordering::Relaxed);
        Header::new(self.inner.source.clone(), seq, stamp_ns, clock)
    }

    /// Validates, encodes and publishes `msg`; counted as published.
    pub async fn put(&self, msg: &T) -> Result<()> {
        self.put_quiet(msg).await?;
        self.inner.health.published();
        Ok(())
    }

    async fn put_quiet(&self, msg: &T) -> Result<()> {
        let bytes =
            lfd_msg::encode(msg).with_context(|| format!("publishing on {}", self.key()))?;
        self.inner
            .publisher
            .put(bytes)
            .await
            .map_err(|e| anyhow!("publishing on {}: {e}", self.key()))
    }

    /// Waits up to `timeout` until a subscriber matches; returns whether one did.
    pub async fn wait_for_subscriber(&self, timeout: Duration) -> bool {
        let deadline = Instant::now() + timeout;
        loop {
            if self
                .inner
                .publisher
                .matching_status()
                .await
                .map(|s| s.matching())
                .unwrap_or(false)
            {
                return true;
            }
            if Instant::now() >= deadline {
                return false;
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    }
}

#[derive(Debug)]
enum SubscriberHandle {
    Fifo(zenoh::pubsub::Subscriber<FifoChannelHandler<Sample>>),
    Ring(zenoh::pubsub::Subscriber<RingChannelHandler<Sample>>),
}

/// A typed subscriber: decodes and validates; rejects (counts, logs) what fails.
#[derive(Debug)]
pub struct Subscriber<T> {
    handle: SubscriberHandle,
    key: String,
    health: HealthCounters,
    freshness: Arc<Mutex<Freshness>>,
    _message: PhantomData<fn() -> T>,
}

/// Depth of the subscriber queue of [`Qos::Latest`] topics.
pub const LATEST_DEPTH: usize = 2;
/// Depth of the subscriber queue of reliable topics (then the sender is slowed down).
pub const RELIABLE_DEPTH: usize = 1024;

impl<T: Message> Subscriber<T> {
    async fn declare(
        session: &zenoh::Session,
        health: &HealthCounters,
        trackers: &Trackers,
        key: String,
        qos: Qos,
    ) -> Result<Self> {
        let err = |e| anyhow!("declaring a subscriber on {key}: {e}");
        let handle = match qos {
            Qos::Latest => SubscriberHandle::Ring(
                session
                    .declare_subscriber(key.clone())
                    .with(zenoh::handlers::RingChannel::new(LATEST_DEPTH))
                    .await
                    .map_err(err)?,
            ),
            Qos::Reliable | Qos::Command => SubscriberHandle::Fifo(
                session
                    .declare_subscriber(key.clone())
                    .with(zenoh::handlers::FifoChannel::new(RELIABLE_DEPTH))
                    .await
                    .map_err(err)?,
            ),
        };
        Ok(Subscriber {
            handle,
            key,
            health: health.clone(),
            freshness: trackers.add(),
            _message: PhantomData,
        })
    }

    /// The key expression it subscribes to.
    pub fn key(&self) -> &str {
        &self.key
    }

    fn accept(&self, sample: Sample) -> Option<Received<T>> {
        accept_sample(&sample, &self.health, &self.freshness)
    }

    /// The next valid message; invalid ones are rejected and skipped. `None` when the session
    /// closed.
    pub async fn recv(&self) -> Option<Received<T>> {
        loop {
            let sample = match &self.handle {
                SubscriberHandle::Fifo(s) => s.recv_async().await.ok()?,
                SubscriberHandle::Ring(s) => s.recv_async().await.ok()?,
            };
            if let Some(r) = self.accept(sample) {
                return Some(r);
            }
        }
    }

    /// The next sample that is valid or does not decode or validate (counted as rejected
    /// either way, with the payload and the reason), for a service that answers every input
    /// (a controller answers an invalid robot state with `hold`). Replays and stale messages,
    /// which decode, are still skipped. `None` when the session closed.
    pub async fn recv_or_invalid(&self) -> Option<Incoming<T>> {
        loop {
            let sample = match &self.handle {
                SubscriberHandle::Fifo(s) => s.recv_async().await.ok()?,
                SubscriberHandle::Ring(s) => s.recv_async().await.ok()?,
            };
            match check_sample(&sample, &self.health, &self.freshness) {
                Incoming::Stale => continue,
                other => return Some(other),
            }
        }
    }

    /// A valid message already received, if any (invalid ones are rejected and skipped).
    pub fn try_recv(&self) -> Option<Received<T>> {
        loop {
            let sample = match &self.handle {
                SubscriberHandle::Fifo(s) => s.try_recv().ok().flatten()?,
                SubscriberHandle::Ring(s) => s.try_recv().ok().flatten()?,
            };
            if let Some(r) = self.accept(sample) {
                return Some(r);
            }
        }
    }
}

/// A sample taken by [`Subscriber::recv_or_invalid`].
#[derive(Debug)]
pub enum Incoming<T> {
    /// A valid, fresh message.
    Valid(Received<T>),
    /// A sample that does not decode or validate as `T` (already counted as rejected).
    Invalid {
        /// Its key.
        key: String,
        /// Its payload.
        payload: Vec<u8>,
        /// Why it was rejected.
        reason: String,
    },
    /// A valid message refused as a replay, a duplicate or stale (already counted).
    Stale,
}

/// A subscriber declared with [`Service::subscribe_callback`]; undeclared when dropped.
#[derive(Debug)]
pub struct CallbackSubscriber {
    _subscriber: zenoh::pubsub::Subscriber<()>,
    key: String,
}

impl CallbackSubscriber {
    /// The key expression it subscribes to.
    pub fn key(&self) -> &str {
        &self.key
    }
}

/// A received, valid message and the key it came on.
#[derive(Debug, Clone, PartialEq)]
pub struct Received<T> {
    /// The sample's key.
    pub key: String,
    /// The message.
    pub msg: T,
    /// The first message this subscriber accepted from the message's source on this key, or
    /// the first since that source restarted (its liveliness token went away, or its `seq`
    /// started again from 0): state kept about the source (e.g. its latest stamp) is stale.
    pub first_from_source: bool,
}

// ---------------------------------------------------------------------------------------------
// Replayed and stale messages
// ---------------------------------------------------------------------------------------------

/// Most (key, source) pairs a subscriber keeps the newest header of (a flood of made-up
/// sources cannot grow it further; the oldest entries are forgotten).
pub const MAX_TRACKED_SOURCES: usize = 1024;

#[derive(Debug, Clone, Copy)]
struct LastAccepted {
    seq: u64,
    stamp_ns: u64,
    clock: ClockKind,
    order: u64,
}

/// The newest header a subscriber accepted from each source on each key: what tells a
/// replayed, duplicated or stale message from a new one (contract section 9).
///
/// A message from `source` on `key` is accepted when its `seq` is above the last accepted
/// one's and its stamp is not older on the same clock. Two cases start the source over: its
/// liveliness token `alive/{source}` went away (the process stopped or was killed; every
/// service's subscribers forget it), or its `seq` is 0 after a higher one (a restarted
/// publisher that was not seen going).
#[derive(Debug, Default)]
pub struct Freshness {
    last: std::collections::HashMap<(String, String), LastAccepted>,
    next_order: u64,
}

impl Freshness {
    /// Checks `header` received on `key`; `Ok(true)` for the first message of its source (or
    /// of a restarted source), `Ok(false)` for a newer one, `Err(reason)` for a replayed,
    /// duplicated or stale one. Accepted headers become the newest.
    pub fn check(&mut self, key: &str, header: &Header) -> Result<bool, String> {
        let id = (key.to_owned(), header.source.clone());
        let order = self.next_order;
        self.next_order += 1;
        let new = LastAccepted {
            seq: header.seq,
            stamp_ns: header.stamp_ns,
            clock: header.clock,
            order,
        };
        let Some(last) = self.last.get(&id).copied() else {
            if self.last.len() >= MAX_TRACKED_SOURCES
                && let Some(oldest) = self
                    .last
                    .iter()
                    .min_by_key(|(_, l)| l.order)
                    .map(|(k, _)| k.clone())
            {
                self.last.remove(&oldest);
            }
            self.last.insert(id, new);
            return Ok(true);
        };
        if header.seq == 0 && last.seq > 0 {
            self.last.insert(id, new);
            return Ok(true);
        }
        if header.seq <= last.seq {
            return Err(format!(
                "replayed or duplicated: seq {} from `{}` is not above the last accepted seq {} \
                 (a publisher numbers its messages on a key +1 from 0)",
                header.seq, header.source, last.seq
            ));
        }
        if header.clock != last.clock {
            return Err(format!(
                "clock changed: `{}` sent seq {} on the {} clock after messages on the {} clock",
                header.source,
                header.seq,
                clock_name(header.clock),
                clock_name(last.clock)
            ));
        }
        if header.stamp_ns < last.stamp_ns {
            return Err(format!(
                "stale: stamped {} ns ({} clock), older than the last accepted from `{}` \
                 ({} ns, seq {})",
                header.stamp_ns,
                clock_name(header.clock),
                header.source,
                last.stamp_ns,
                last.seq
            ));
        }
        self.last.insert(id, new);
        Ok(false)
    }

    /// Forgets every message of `source` (its liveliness token went away).
    pub fn forget_source(&mut self, source: &str) {
        self.last.retain(|(_, s), _| s != source);
    }
}

fn clock_name(clock: ClockKind) -> &'static str {
    match clock {
        ClockKind::Sim => "sim",
        ClockKind::Wall => "wall",
    }
}

/// The freshness trackers of a service's subscribers, told when a source's liveliness token
/// goes away.
#[derive(Debug, Clone, Default)]
struct Trackers(Arc<Mutex<Vec<std::sync::Weak<Mutex<Freshness>>>>>);

impl Trackers {
    fn add(&self) -> Arc<Mutex<Freshness>> {
        let t = Arc::new(Mutex::new(Freshness::default()));
        let mut list = self.0.lock().unwrap_or_else(|p| p.into_inner());
        list.retain(|w| w.strong_count() > 0);
        list.push(Arc::downgrade(&t));
        t
    }

    fn forget_source(&self, source: &str) {
        let list = self.0.lock().unwrap_or_else(|p| p.into_inner());
        for t in list.iter().filter_map(|w| w.upgrade()) {
            t.lock()
                .unwrap_or_else(|p| p.into_inner())
                .forget_source(source);
        }
    }
}

/// Decodes, validates and checks the freshness of one sample: the message, or the rejection
/// counted on `health` (with its reason, logged).
fn accept_sample<T: Message>(
    sample: &Sample,
    health: &HealthCounters,
    freshness: &Mutex<Freshness>,
) -> Option<Received<T>> {
    match check_sample(sample, health, freshness) {
        Incoming::Valid(r) => Some(r),
        Incoming::Invalid { .. } | Incoming::Stale => None,
    }
}

/// As [`accept_sample`], with the payload and the reason of a sample that does not decode or
/// validate.
fn check_sample<T: Message>(
    sample: &Sample,
    health: &HealthCounters,
    freshness: &Mutex<Freshness>,
) -> Incoming<T> {
    let key = sample.key_expr().as_str().to_owned();
    let payload = sample.payload().to_bytes();
    match lfd_msg::decode::<T>(&payload) {
        Ok(msg) => match fresh(key, msg, health, freshness) {
            Some(r) => Incoming::Valid(r),
            None => Incoming::Stale,
        },
        Err(e) => {
            let reason = e.to_string();
            health.reject(&key, &reason);
            Incoming::Invalid {
                key,
                payload: payload.into_owned(),
                reason,
            }
        }
    }
}

/// The freshness check of a decoded message (replays, stale stamps, clock changes).
fn fresh<T: Message>(
    key: String,
    msg: T,
    health: &HealthCounters,
    freshness: &Mutex<Freshness>,
) -> Option<Received<T>> {
    let checked = freshness
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .check(&key, msg.header());
    match checked {
        Ok(first) => {
            health.received();
            Some(Received {
                key,
                msg,
                first_from_source: first,
            })
        }
        Err(reason) => {
            health.reject(&key, &reason);
            None
        }
    }
}

/// Runs `body` on a multi-threaded tokio runtime with 2 worker threads, printing an error chain
/// and returning exit code 1 when it fails (the `main` of every service).
pub fn run_main<F, Fut>(service: &str, body: F) -> std::process::ExitCode
where
    F: FnOnce() -> Fut,
    Fut: std::future::Future<Output = Result<()>>,
{
    let runtime = match tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
    {
        Ok(r) => r,
        Err(e) => {
            eprintln!("{service}: error: cannot start the async runtime: {e}");
            return std::process::ExitCode::FAILURE;
        }
    };
    match runtime.block_on(body()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!(error = %format!("{e:#}"), "exiting");
            eprintln!("{service}: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn h(source: &str, seq: u64, stamp_ns: u64) -> Header {
        Header::new(source, seq, stamp_ns, ClockKind::Sim)
    }

    #[test]
    fn newer_messages_pass_and_replayed_or_stale_ones_are_refused_with_the_reason() {
        let mut f = Freshness::default();
        assert_eq!(
            f.check("k", &h("sim", 5, 100)),
            Ok(true),
            "first of its source"
        );
        assert_eq!(
            f.check("k", &h("sim", 6, 100)),
            Ok(false),
            "same stamp, newer seq"
        );
        assert_eq!(f.check("k", &h("sim", 9, 200)), Ok(false), "a gap is fine");
        let e = f.check("k", &h("sim", 9, 200)).unwrap_err();
        assert!(e.contains("replayed") && e.contains("seq 9"), "{e}");
        let e = f.check("k", &h("sim", 7, 300)).unwrap_err();
        assert!(
            e.contains("replayed") && e.contains("last accepted seq 9"),
            "{e}"
        );
        let e = f.check("k", &h("sim", 10, 150)).unwrap_err();
        assert!(e.contains("stale") && e.contains("150"), "{e}");
        let e = f
            .check("k", &Header::new("sim", 11, 400, ClockKind::Wall))
            .unwrap_err();
        assert!(e.contains("clock changed"), "{e}");
        // Refused messages changed nothing: seq 10 stamped 200 is still new.
        assert_eq!(f.check("k", &h("sim", 10, 200)), Ok(false));
        // Other keys and other sources are tracked apart.
        assert_eq!(f.check("other", &h("sim", 0, 0)), Ok(true));
        assert_eq!(f.check("k", &h("policy", 0, 0)), Ok(true));
    }

    #[test]
    fn a_restarted_source_starts_over_by_seq_0_or_by_its_liveliness() {
        let mut f = Freshness::default();
        assert_eq!(f.check("k", &h("sim", 40, 1_000)), Ok(true));
        // A restarted simulator: seq and clock from 0 again.
        assert_eq!(f.check("k", &h("sim", 0, 0)), Ok(true));
        assert_eq!(f.check("k", &h("sim", 1, 20)), Ok(false));
        // Seq 0 twice is a duplicate, not a restart.
        let mut g = Freshness::default();
        assert_eq!(g.check("k", &h("x", 0, 5)), Ok(true));
        assert!(g.check("k", &h("x", 0, 5)).is_err());
        // Its token went away: anything from it is new again.
        f.forget_source("sim");
        assert_eq!(f.check("k", &h("sim", 1, 20)), Ok(true));
        assert_eq!(f.check("k", &h("other", 3, 1)), Ok(true));
        f.forget_source("sim");
        assert!(f.check("k", &h("other", 3, 1)).is_err(), "others are kept");
    }

    #[test]
    fn a_flood_of_sources_is_bounded() {
        let mut f = Freshness::default();
        for i in 0..(MAX_TRACKED_SOURCES as u64 + 50) {
            assert_eq!(f.check("k", &h(&format!("s{i}"), 1, 1)), Ok(true));
        }
        assert_eq!(f.last.len(), MAX_TRACKED_SOURCES);
        // The oldest were forgotten, the newest kept.
        assert_eq!(f.check("k", &h("s0", 1, 1)), Ok(true));
        let newest = format!("s{}", MAX_TRACKED_SOURCES as u64 + 49);
        assert!(f.check("k", &h(&newest, 1, 1)).is_err());
    }
}
