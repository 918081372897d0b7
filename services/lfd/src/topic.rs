//! `lfd topic list|echo|hz`: the contract table, and what is on the wire now.
//!
//! Samples are decoded by the registry ([`lfd_msg::topics::all`]): the sample's key is matched
//! against the patterns (under `--key-prefix`, else by its last segments) to pick the message
//! type.

use anyhow::{Result, anyhow};
use lfd_bus::BusArgs;
use lfd_msg::camera::Frame;
use lfd_msg::topics::{self, Kind, TopicInfo};
use lfd_msg::types::{AnyMessage, MessageFn};
use std::collections::BTreeSet;
use std::time::{Duration, Instant};

/// `lfd topic` subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum TopicCommand {
    /// The contract table (every key of `lfd_msg::topics::all()`); with `--connect`, which keys
    /// are live now.
    List {
        /// How long to listen for live keys (seconds; only with `--connect` or `--listen`).
        #[arg(long, default_value_t = 2.0)]
        listen_secs: f64,
        #[command(flatten)]
        bus: BusArgs,
    },
    /// Print the messages on KEY_EXPR, decoded by the registry, one per line.
    Echo {
        /// A key expression, e.g. `lfd/robot/state` or `lfd/**`.
        key_expr: String,
        /// Stop after N messages (0: until Ctrl-C).
        #[arg(long, default_value_t = 0)]
        count: u64,
        /// Stop after this many seconds (0: no limit).
        #[arg(long, default_value_t = 0.0)]
        duration_secs: f64,
        /// Pretty-print (several lines per message).
        #[arg(long)]
        pretty: bool,
        #[command(flatten)]
        bus: BusArgs,
    },
    /// Rate, interval and bandwidth of the samples on KEY_EXPR.
    Hz {
        /// A key expression.
        key_expr: String,
        /// Window of each report (seconds).
        #[arg(long, default_value_t = 1.0)]
        window: f64,
        /// Stop after this many seconds (0: until Ctrl-C).
        #[arg(long, default_value_t = 0.0)]
        duration_secs: f64,
        #[command(flatten)]
        bus: BusArgs,
    },
}

/// Runs `lfd topic`.
pub fn run(cmd: TopicCommand) -> Result<()> {
    let runtime = crate::runtime()?;
    runtime.block_on(async move {
        match cmd {
            TopicCommand::List { listen_secs, bus } => list(&bus, listen_secs).await,
            TopicCommand::Echo {
                key_expr,
                count,
                duration_secs,
                pretty,
                bus,
            } => echo(&bus, &key_expr, count, duration_secs, pretty).await,
            TopicCommand::Hz {
                key_expr,
                window,
                duration_secs,
                bus,
            } => hz(&bus, &key_expr, window, duration_secs).await,
        }
    })
}

fn kind_name(k: Kind) -> &'static str {
    match k {
        Kind::PubSub => "pub/sub",
        Kind::Query => "query",
        Kind::Liveliness => "liveliness",
    }
}

/// Whether `key` is an instance of `pattern` (placeholders match one segment) under `prefix`.
fn matches_pattern(prefix: &str, pattern: &str, key: &str) -> bool {
    let Some(rest) = key.strip_prefix(prefix).and_then(|r| r.strip_prefix('/')) else {
        return false;
    };
    segments_match(pattern, rest)
}

fn segments_match(pattern: &str, rest: &str) -> bool {
    let p: Vec<&str> = pattern.split('/').collect();
    let k: Vec<&str> = rest.split('/').collect();
    p.len() == k.len()
        && p.iter()
            .zip(&k)
            .all(|(p, k)| (p.starts_with('{') && p.ends_with('}')) || p == k)
}

/// The registry row of a key: under `prefix` first, else by the key's last segments (longest
/// pattern first), for keys of another prefix.
pub fn topic_of(prefix: &str, key: &str) -> Option<TopicInfo> {
    let all = topics::all();
    if let Some(t) = all.iter().find(|t| matches_pattern(prefix, t.pattern, key)) {
        return Some(t.clone());
    }
    let mut by_len = all.clone();
    by_len.sort_by_key(|t| std::cmp::Reverse(t.pattern.split('/').count()));
    let segs: Vec<&str> = key.split('/').collect();
    by_len.into_iter().find(|t| {
        let n = t.pattern.split('/').count();
        segs.len() > n && segments_match(t.pattern, &segs[segs.len() - n..].join("/"))
    })
}

fn json<T: serde::Serialize>(v: &T, pretty: bool) -> String {
    let r = if pretty {
        serde_json::to_string_pretty(v)
    } else {
        serde_json::to_string(v)
    };
    r.unwrap_or_else(|e| format!("(cannot print: {e})"))
}

fn show<T: lfd_msg::Message>(bytes: &[u8], pretty: bool) -> Result<String, String> {
    lfd_msg::decode::<T>(bytes)
        .map(|m| json(&m, pretty))
        .map_err(|e| e.to_string())
}

/// Decodes `bytes` as the message type named `message` and prints it (a frame: its header and
/// size, not its pixels).
pub fn decode_readable(message: &str, bytes: &[u8], pretty: bool) -> Result<String, String> {
    match message {
        "Frame" => lfd_msg::decode::<Frame>(bytes)
            .map(|f| {
                format!(
                    "{{\"header\":{},\"camera\":{:?},\"width\":{},\"height\":{},\"encoding\":{},\"data\":\"<{} bytes>\"}}",
                    json(&f.header, false),
                    f.camera,
                    f.width,
                    f.height,
                    json(&f.encoding, false),
                    f.data.len()
                )
            })
            .map_err(|e| e.to_string()),
        "ModelUpdate" => lfd_msg::decode::<lfd_msg::learner::ModelUpdate>(bytes)
            .map(|m| {
                format!(
                    "ModelUpdate {{ model: {:?}, version: {}, file: {} bytes, summary: {:?} }}",
                    m.model,
                    m.version,
                    m.file.len(),
                    m.summary
                )
            })
            .map_err(|e| e.to_string()),
        other => lfd_msg::types::with_name(other, &mut Show { bytes, pretty })
            .unwrap_or_else(|| Err(format!("no decoder for message type `{other}`"))),
    }
}

/// [`show`] for a message type chosen by name (`lfd_msg::types`).
struct Show<'a> {
    bytes: &'a [u8],
    pretty: bool,
}
impl MessageFn for Show<'_> {
    type Output = Result<String, String>;
    fn call<T: AnyMessage>(&mut self) -> Self::Output {
        show::<T>(self.bytes, self.pretty)
    }
}

fn wants_session(bus: &BusArgs) -> bool {
    !bus.connect.is_empty() || !bus.listen.is_empty() || bus.zenoh_config.is_some()
}

async fn list(bus: &BusArgs, listen_secs: f64) -> Result<()> {
    let prefix = &bus.prefix;
    topics::check_prefix(prefix).map_err(|e| anyhow!("--key-prefix: {e}"))?;
    // Live keys: every sample under the prefix for a while, and the liveliness tokens.
    let mut live: BTreeSet<String> = BTreeSet::new();
    let check_live = wants_session(bus);
    if check_live {
        let session = lfd_bus::open_async(bus).await?;
        let sub = session
            .declare_subscriber(format!("{prefix}/**"))
            .with(zenoh::handlers::FifoChannel::new(100_000))
            .await
            .map_err(|e| anyhow!("subscribing to {prefix}/**: {e}"))?;
        let deadline = Instant::now() + Duration::from_secs_f64(listen_secs.max(0.1));
        while let Ok(Ok(s)) = tokio::time::timeout(
            deadline.saturating_duration_since(Instant::now()),
            sub.recv_async(),
        )
        .await
        {
            live.insert(s.key_expr().as_str().to_owned());
        }
        if let Ok(replies) = session
            .liveliness()
            .get(topics::ALIVE.wildcard(prefix)?)
            .await
        {
            while let Ok(r) = replies.recv_async().await {
                if let Ok(s) = r.result() {
                    live.insert(s.key_expr().as_str().to_owned());
                }
            }
        }
        let _ = session.close().await;
    }
    println!(
        "{:<34} {:<30} {:<10} {:<52} {:<22} {:<8} rate{}",
        "key",
        "message",
        "kind",
        "qos",
        "publisher",
        "sim-only",
        if check_live { "  | live now" } else { "" }
    );
    for t in topics::all() {
        let key = format!("{prefix}/{}", t.pattern);
        let message = match t.reply {
            Some(r) => format!("{} -> {r}", t.message),
            None => t.message.to_owned(),
        };
        let mut line = format!(
            "{key:<34} {message:<30} {:<10} {:<52} {:<22} {:<8} {}",
            kind_name(t.kind),
            t.qos.name(),
            t.publisher,
            if t.sim_only { "yes" } else { "no" },
            t.rate
        );
        if check_live {
            let keys: Vec<&str> = live
                .iter()
                .filter(|k| matches_pattern(prefix, t.pattern, k))
                .map(String::as_str)
                .collect();
            line.push_str("  | ");
            line.push_str(&if keys.is_empty() {
                if t.kind == Kind::Query {
                    "(queryable: not listed)".to_owned()
                } else {
                    "-".to_owned()
                }
            } else {
                keys.join(", ")
            });
        }
        println!("{line}");
    }
    Ok(())
}

async fn echo(
    bus: &BusArgs,
    key_expr: &str,
    count: u64,
    duration_secs: f64,
    pretty: bool,
) -> Result<()> {
    let session = lfd_bus::open_async(bus).await?;
    let sub = session
        .declare_subscriber(key_expr.to_owned())
        .with(zenoh::handlers::FifoChannel::new(10_000))
        .await
        .map_err(|e| anyhow!("subscribing to {key_expr}: {e}"))?;
    let deadline =
        (duration_secs > 0.0).then(|| Instant::now() + Duration::from_secs_f64(duration_secs));
    let mut n = 0u64;
    while count == 0 || n < count {
        let wait = deadline.map_or(Duration::from_secs(3600), |d| {
            d.saturating_duration_since(Instant::now())
        });
        let sample = tokio::select! {
            r = tokio::time::timeout(wait, sub.recv_async()) => match r {
                Ok(Ok(s)) => s,
                Ok(Err(_)) => break,
                Err(_) if deadline.is_some() => break,
                Err(_) => continue,
            },
            _ = tokio::signal::ctrl_c() => break,
        };
        let key = sample.key_expr().as_str().to_owned();
        let bytes = sample.payload().to_bytes();
        let text = match topic_of(&bus.prefix, &key) {
            Some(t) => match decode_readable(t.message, &bytes, pretty) {
                Ok(s) => format!("{key} {}: {s}", t.message),
                Err(e) => format!(
                    "{key} {} ({} bytes): UNDECODABLE: {e}",
                    t.message,
                    bytes.len()
                ),
            },
            None => format!(
                "{key} ({} bytes): not a key of the contract, not decoded",
                bytes.len()
            ),
        };
        println!("{text}");
        n += 1;
    }
    let _ = session.close().await;
    Ok(())
}

async fn hz(bus: &BusArgs, key_expr: &str, window: f64, duration_secs: f64) -> Result<()> {
    let window = Duration::from_secs_f64(window.max(0.05));
    let session = lfd_bus::open_async(bus).await?;
    let sub = session
        .declare_subscriber(key_expr.to_owned())
        .with(zenoh::handlers::FifoChannel::new(100_000))
        .await
        .map_err(|e| anyhow!("subscribing to {key_expr}: {e}"))?;
    let end =
        (duration_secs > 0.0).then(|| Instant::now() + Duration::from_secs_f64(duration_secs));
    let mut window_start = Instant::now();
    let mut arrivals: Vec<(Instant, usize)> = Vec::new();
    let mut last: Option<Instant> = None;
    let mut intervals: Vec<f64> = Vec::new();
    loop {
        let next_report = window_start + window;
        let wait = next_report.saturating_duration_since(Instant::now());
        tokio::select! {
            r = tokio::time::timeout(wait, sub.recv_async()) => {
                if let Ok(Ok(s)) = r {
                    let now = Instant::now();
                    if let Some(l) = last {
                        intervals.push(now.duration_since(l).as_secs_f64());
                    }
                    last = Some(now);
                    arrivals.push((now, s.payload().len()));
                }
            }
            _ = tokio::signal::ctrl_c() => break,
        }
        if Instant::now() >= next_report {
            let secs = window_start.elapsed().as_secs_f64();
            let bytes: usize = arrivals.iter().map(|a| a.1).sum();
            if arrivals.is_empty() {
                println!("{key_expr}: no samples in {secs:.2} s");
            } else {
                let min = intervals.iter().cloned().fold(f64::INFINITY, f64::min);
                let max = intervals.iter().cloned().fold(0.0, f64::max);
                println!(
                    "{key_expr}: {:.2} Hz ({} samples in {secs:.2} s), interval min {} max {}, {:.1} kB/s",
                    arrivals.len() as f64 / secs,
                    arrivals.len(),
                    if intervals.is_empty() {
                        "-".into()
                    } else {
                        format!("{:.2} ms", min * 1e3)
                    },
                    if intervals.is_empty() {
                        "-".into()
                    } else {
                        format!("{:.2} ms", max * 1e3)
                    },
                    bytes as f64 / secs / 1e3
                );
            }
            arrivals.clear();
            intervals.clear();
            window_start = Instant::now();
        }
        if end.is_some_and(|e| Instant::now() >= e) {
            break;
        }
    }
    let _ = session.close().await;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_find_their_registry_rows() {
        let t = |k: &str| topic_of("lfd", k).map(|t| t.message);
        assert_eq!(t("lfd/robot/state"), Some("RobotState"));
        assert_eq!(t("lfd/camera/cam1/frame"), Some("Frame"));
        assert_eq!(t("lfd/sim/cam2/ground_truth"), Some("GroundTruthPixels"));
        assert_eq!(t("lfd/sim/episode"), Some("EpisodeStatus"));
        assert_eq!(t("lfd/sim/episode/control"), Some("EpisodeRequest"));
        assert_eq!(t("lfd/health/sim"), Some("Health"));
        assert_eq!(t("other/x/health/sim"), Some("Health"));
        assert_eq!(t("lfd/nothing"), None);
    }
}
