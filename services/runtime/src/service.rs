//! [`Service`]: the running service (session, liveliness token, health task, signal handling)
//! and the typed endpoints declared on it.

use anyhow::{Result, anyhow};
use lfd_msg::health::{Health, ServiceState};
use lfd_msg::topics::{self, Qos, Topic};
use lfd_msg::{ClockKind, Header, Message, wall_clock_ns};
use std::time::Duration;
use tokio::sync::watch;
use zenoh::sample::Sample;

use crate::endpoints::{CallbackSubscriber, Publisher, Received, Subscriber};
use crate::freshness::{Trackers, accept_sample};
use crate::health::HealthCounters;
use crate::{ServiceArgs, init_logging};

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
