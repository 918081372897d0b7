//! The live view: a service on the bus (`lfd-view`, or `lfd view` in the command line) that
//! subscribes to every key under the prefix and serves the [`Viewer`]'s channels on a Foxglove
//! WebSocket server (the Foxglove SDK's, on loopback by default, port 8765).
//!
//! A slow viewer never slows the loop. The zenoh callback only queues the payload and returns:
//! camera frames latest-only (a frame not yet converted is replaced by the next one of its
//! camera, counted `frames_replaced`), the other messages in a bounded queue (the oldest
//! dropped when full, counted `dropped`). One thread converts and logs them. The server keeps
//! at most `--backlog` messages per client and drops the oldest for a client that reads too
//! slowly (or not at all); a channel no client subscribes to is not encoded (a frame not even
//! decoded). Health counters: `clients`, `logged`, `frames_replaced`, `dropped`; rejected
//! payloads are counted by key with their reason, like every service's.

use crate::viewer::{Handled, Route, Viewer, route};
use anyhow::{Context as _, Result};
use foxglove::{Context, WebSocketServer, WebSocketServerHandle};
use lfd_msg::health::ServiceState;
use lfd_service::{HealthCounters, Service, ServiceArgs};
use std::collections::{HashMap, VecDeque};
use std::sync::{Arc, Condvar, Mutex};
use std::time::Duration;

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
    /// The common service flags (zenoh session, key prefix, name, logs, health).
    #[command(flatten)]
    pub service: ServiceArgs,
}

#[derive(Default)]
struct Queues {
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
}

impl Inbox {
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

    let inbox = Arc::new(Inbox::default());
    let health = service.health().clone();
    let worker = {
        let inbox = inbox.clone();
        let health = health.clone();
        let mut viewer = Viewer::new(&ctx, &prefix);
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
    let sub = {
        let inbox = inbox.clone();
        let health = health.clone();
        let prefix = prefix.clone();
        let all = format!("{prefix}/**");
        service
            .session()
            .declare_subscriber(all.clone())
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
                inbox.push(
                    key,
                    sample.payload().to_bytes().into_owned(),
                    is_frame,
                    &health,
                );
            })
            .await
            .map_err(|e| anyhow::anyhow!("subscribing to {all}: {e}"))?
    };
    service.set_state(ServiceState::Running);
    let mut tick = tokio::time::interval(Duration::from_millis(500));
    loop {
        tokio::select! {
            _ = tick.tick() => health.set("clients", server.client_count() as f64),
            _ = service.shutdown_requested() => break,
        }
    }
    drop(sub);
    inbox.close();
    let _ = tokio::task::spawn_blocking(move || worker.join()).await;
    server.stop().wait().await;
    service.stop().await
}
