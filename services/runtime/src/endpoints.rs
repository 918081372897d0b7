//! The typed endpoints: [`Publisher`] (validates, encodes, counts, numbers its headers),
//! [`Subscriber`] and [`CallbackSubscriber`] (decode, validate, check freshness, count what they
//! reject), and the zenoh QoS settings of the contract's topics.

use anyhow::{Context, Result, anyhow};
use lfd_msg::topics::{Qos, Topic};
use lfd_msg::{ClockKind, Header, Message};
use std::marker::PhantomData;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::handlers::{FifoChannelHandler, RingChannelHandler};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::Sample;

use crate::freshness::{Freshness, Trackers, accept_sample, check_sample};
use crate::health::HealthCounters;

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
pub(crate) struct PublisherInner {
    pub(crate) publisher: zenoh::pubsub::Publisher<'static>,
    pub(crate) key: String,
    source: String,
    seq: AtomicU64,
    health: HealthCounters,
}

impl<T: Message> Publisher<T> {
    pub(crate) async fn declare(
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

    pub(crate) fn clone_inner(&self) -> Publisher<T> {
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

    pub(crate) async fn put_quiet(&self, msg: &T) -> Result<()> {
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
    pub(crate) async fn declare(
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
    pub(crate) _subscriber: zenoh::pubsub::Subscriber<()>,
    pub(crate) key: String,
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
