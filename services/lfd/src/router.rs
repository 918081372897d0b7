//! `lfd router`: a zenoh router for deployments over several machines.
//!
//! The services of each machine run in client mode and connect to it (see `deploy/DEPLOY.md`).
//! It listens on loopback only (`tcp/127.0.0.1:7447`) unless given the addresses to listen on,
//! with multicast scouting off like every lfd process. It routes; it stores nothing. Stopped by
//! Ctrl-C or SIGTERM. It prints a line whenever a service's liveliness token appears or
//! disappears, so a restart of the router and the services' reconnections can be followed.

use anyhow::{Context, Result, anyhow};
use lfd_bus::{BusArgs, Mode};
use std::collections::BTreeSet;
use std::path::PathBuf;
use std::time::Instant;

/// The router's default endpoint: loopback, zenoh's usual port.
pub const DEFAULT_ROUTER_LISTEN: &str = "tcp/127.0.0.1:7447";

/// Arguments of `lfd router`.
#[derive(Debug, Clone, clap::Args)]
pub struct RouterArgs {
    /// Endpoints to listen on (repeatable), e.g. `tcp/10.0.0.1:7447`: the addresses the other
    /// machines reach. Default: `tcp/127.0.0.1:7447` (this machine only).
    #[arg(long = "listen", value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Other routers to connect to (repeatable).
    #[arg(long = "connect", value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// A zenoh JSON5 configuration file; the flags are applied on top of it (multicast
    /// scouting stays off).
    #[arg(long = "zenoh-config", value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
}

impl RouterArgs {
    /// The bus arguments of the router's session.
    pub fn bus(&self) -> BusArgs {
        let listen = if self.listen.is_empty() && self.zenoh_config.is_none() {
            vec![DEFAULT_ROUTER_LISTEN.to_owned()]
        } else {
            self.listen.clone()
        };
        BusArgs {
            mode: Some(Mode::Router),
            zenoh_config: self.zenoh_config.clone(),
            listen,
            connect: self.connect.clone(),
            ..BusArgs::default()
        }
    }
}

/// Whether an endpoint listens on every interface (`0.0.0.0`, `[::]`).
pub fn is_wildcard(endpoint: &str) -> bool {
    let addr = endpoint.split_once('/').map_or(endpoint, |(_, a)| a);
    addr.starts_with("0.0.0.0:") || addr.starts_with("[::]:")
}

/// A running router session.
pub struct Router {
    session: zenoh::Session,
    /// The endpoints it listens on.
    pub listen: Vec<String>,
}

impl std::fmt::Debug for Router {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Router")
            .field("zid", &self.session.zid())
            .field("listen", &self.listen)
            .finish()
    }
}

impl Router {
    /// Opens the router; `who` prefixes its messages.
    pub async fn open(args: &RouterArgs, who: &str) -> Result<Router> {
        let bus = args.bus();
        for e in &bus.listen {
            if is_wildcard(e) {
                println!("{who}: warning: {e} listens on every network interface of this machine");
            }
        }
        let session = lfd_bus::open_async(&bus)
            .await
            .context("starting the zenoh router")?;
        println!(
            "{who}: zenoh router {} listening on {}",
            session.zid(),
            if bus.listen.is_empty() {
                "the configuration file's endpoints".to_owned()
            } else {
                bus.listen.join(", ")
            }
        );
        Ok(Router {
            session,
            listen: bus.listen,
        })
    }

    /// Prints each lfd service's liveliness token as it appears and disappears (any key
    /// prefix: `**/alive/*`) until `stop` resolves, so that a restart and the services'
    /// reconnections can be followed.
    pub async fn watch(&self, who: &str, stop: impl std::future::Future) -> Result<()> {
        let started = Instant::now();
        let tokens = self
            .session
            .liveliness()
            .declare_subscriber("**/alive/*")
            .history(true)
            .await
            .map_err(|e| anyhow!("subscribing to the services' liveliness: {e}"))?;
        let mut alive = BTreeSet::new();
        tokio::pin!(stop);
        loop {
            tokio::select! {
                _ = &mut stop => return Ok(()),
                sample = tokens.recv_async() => {
                    let Ok(sample) = sample else { return Ok(()) };
                    let key = sample.key_expr().as_str().to_owned();
                    let t = started.elapsed().as_secs_f64();
                    if sample.kind() == zenoh::sample::SampleKind::Put {
                        alive.insert(key.clone());
                        println!("{who}: {t:.2} s: {key} is alive ({} services)", alive.len());
                    } else {
                        alive.remove(&key);
                        println!("{who}: {t:.2} s: {key} is gone ({} services)", alive.len());
                    }
                }
            }
        }
    }

    /// Prints the services as they come and go until Ctrl-C or SIGTERM, then closes.
    pub async fn serve(self, who: &str) -> Result<()> {
        let (tx, rx) = tokio::sync::oneshot::channel();
        let signals = tokio::spawn(async move {
            let sig = stop_signal().await;
            let _ = tx.send(());
            sig
        });
        self.watch(who, rx).await?;
        let sig = signals
            .await
            .map_err(|e| anyhow!("the signal task: {e}"))??;
        println!("{who}: {sig}: stopping the router");
        self.close().await;
        Ok(())
    }

    /// Closes the session.
    pub async fn close(self) {
        let _ = self.session.close().await;
    }
}

/// Ctrl-C or SIGTERM.
async fn stop_signal() -> Result<&'static str> {
    use tokio::signal::unix::{SignalKind, signal};
    let mut int = signal(SignalKind::interrupt()).context("installing the SIGINT handler")?;
    let mut term = signal(SignalKind::terminate()).context("installing the SIGTERM handler")?;
    Ok(tokio::select! {
        _ = int.recv() => "SIGINT",
        _ = term.recv() => "SIGTERM",
    })
}

/// Runs `lfd router` until Ctrl-C or SIGTERM.
pub fn run(args: RouterArgs) -> Result<()> {
    let runtime = crate::runtime()?;
    runtime.block_on(async {
        Router::open(&args, "lfd router")
            .await?
            .serve("lfd router")
            .await
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_router_listens_on_loopback_unless_told_otherwise() {
        let bus = RouterArgs {
            listen: vec![],
            connect: vec![],
            zenoh_config: None,
        }
        .bus();
        assert_eq!(bus.listen, [DEFAULT_ROUTER_LISTEN]);
        let config = bus.config().unwrap();
        assert_eq!(config.get_json("mode").unwrap(), "\"router\"");
        assert_eq!(
            config.get_json("scouting/multicast/enabled").unwrap(),
            "false"
        );
        assert!(is_wildcard("tcp/0.0.0.0:7447") && is_wildcard("tcp/[::]:7447"));
        assert!(!is_wildcard(DEFAULT_ROUTER_LISTEN) && !is_wildcard("tcp/10.0.0.1:7447"));
    }
}
