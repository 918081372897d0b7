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
//!
//! ## Layout
//!
//! This file holds the common flags, the logs and [`run_main`]; `health.rs` the counters
//! behind the health messages ([`HealthCounters`]); `service.rs` the running service
//! ([`Service`]: session, liveliness, health task, signals); `endpoints.rs` the typed
//! publishers and subscribers; `freshness.rs` the replay and staleness check of every
//! subscriber ([`Freshness`]) and the decoding of one sample.

use anyhow::Result;
use lfd_bus::BusArgs;

mod endpoints;
mod freshness;
mod health;
mod service;

pub use endpoints::{
    CallbackSubscriber, Incoming, LATEST_DEPTH, Publisher, RELIABLE_DEPTH, Received, Subscriber,
    declare_publisher, qos_settings,
};
pub use freshness::{Freshness, MAX_TRACKED_SOURCES};
pub use health::HealthCounters;
pub use lfd_msg::health::matched_counter;
pub use service::Service;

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
