//! `lfd record` and `lfd replay`: MCAP recordings of the wire.
//!
//! `lfd record` records in this process with the `lfd_recorder` library (the same writer loop
//! as the `lfd-recorder` service, without a service's health and liveliness): one process to
//! start and stop, the counts printed from the writer's own counters, Ctrl-C ends the file
//! cleanly. Run `lfd-recorder` instead where a supervisor should see the recorder's health.
//!
//! `lfd replay` publishes a recording again: each message on its recorded key (or re-prefixed
//! with `--key-prefix`), with the QoS the registry gives the key's topic, spaced as the
//! recorder received them (publish times) divided by `--rate`.

use anyhow::{Result, anyhow, bail};
use lfd_bus::{BusArgs, Mode};
use lfd_recorder::live::{LiveOptions, LiveRecorder};
use lfd_recorder::reader::{Ending, RecordingReader, scan};
use lfd_recorder::writer::{MESSAGE_ENCODING, META_PREFIX, Outcome, RecordingWriter};
use lfd_recorder::{Compression, WriterOptions};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use zenoh::key_expr::KeyExpr;

/// `lfd record` flags.
#[derive(Debug, clap::Args)]
pub struct RecordArgs {
    /// The MCAP file to write (refused if it exists, unless --force).
    #[arg(long, value_name = "FILE.mcap")]
    out: PathBuf,
    /// Key expressions below the key prefix to record (repeatable), e.g. `robot/state`,
    /// `camera/*/frame`; default everything (`**`).
    #[arg(long = "topics", value_name = "PATTERN")]
    topics: Vec<String>,
    /// Stop after this many seconds (default: until Ctrl-C or SIGTERM).
    #[arg(long, value_name = "S")]
    duration: Option<f64>,
    /// Chunk compression.
    #[arg(long, value_enum, default_value_t = Compression::Zstd)]
    compression: Compression,
    /// Overwrite FILE if it exists.
    #[arg(long)]
    force: bool,
    #[command(flatten)]
    bus: BusArgs,
}

/// `lfd replay` flags.
#[derive(Debug, clap::Args)]
pub struct ReplayArgs {
    /// The MCAP recording.
    file: PathBuf,
    /// Speed: 1 replays in the recorded timing, 2 twice as fast, 0.5 at half speed; 0 sends
    /// every message at once, as fast as the bus takes them (so does a very large rate).
    #[arg(long, default_value_t = 1.0)]
    rate: f64,
    /// Replay only keys matching these key expressions below the recorded key prefix
    /// (repeatable), e.g. `robot/state`, `camera/*/frame`; default every key.
    #[arg(long = "topics", value_name = "PATTERN")]
    topics: Vec<String>,
    /// Publish under this key prefix instead of the recorded one (`lfd/robot/state` recorded,
    /// `--key-prefix replay` publishes `replay/robot/state`).
    #[arg(long = "key-prefix", value_name = "P")]
    key_prefix: Option<String>,
    /// How long to wait for a first subscriber before giving up (seconds).
    #[arg(long, default_value_t = 30.0)]
    wait_secs: f64,
    /// zenoh mode (default: the config file's, else peer).
    #[arg(long = "zenoh-mode", value_enum)]
    mode: Option<Mode>,
    /// A zenoh JSON5 configuration file; the other flags are applied on top of it.
    #[arg(long = "zenoh-config", value_name = "FILE")]
    zenoh_config: Option<PathBuf>,
    /// Endpoints to listen on (repeatable). Default: loopback with an ephemeral port.
    #[arg(long = "listen", value_name = "ENDPOINT")]
    listen: Vec<String>,
    /// Endpoints of peers or of a router to connect to (repeatable).
    #[arg(long = "connect", value_name = "ENDPOINT")]
    connect: Vec<String>,
    /// Show the replay in Foxglove as it goes: a Foxglove WebSocket server (loopback,
    /// `--view-port`) with the live view's channels (`lfd view`); the replay then starts
    /// without waiting for a bus subscriber.
    #[arg(long)]
    view: bool,
    /// Port of `--view`'s server.
    #[arg(long, default_value_t = lfd_view::live::DEFAULT_PORT, requires = "view")]
    view_port: u16,
}

/// `lfd export-foxglove` flags.
#[derive(Debug, clap::Args)]
pub struct ExportArgs {
    /// The `lfd record` MCAP file.
    input: PathBuf,
    /// The MCAP file to write (refused if it exists).
    output: PathBuf,
    /// The recording's key prefix (default: the one its channels' metadata name).
    #[arg(long = "key-prefix", value_name = "P")]
    key_prefix: Option<String>,
}

/// Runs `lfd export-foxglove`: prints what it wrote.
pub fn export_foxglove(args: ExportArgs) -> Result<()> {
    let s = lfd_view::export::export(&args.input, &args.output, args.key_prefix.as_deref())?;
    println!(
        "lfd export-foxglove: {} messages read from {}, {} raw messages and {} view messages \
         written to {}",
        s.read,
        args.input.display(),
        s.raw,
        s.view,
        args.output.display()
    );
    println!("view channels: {}", s.view_topics.join(" "));
    for (key, (n, reason)) in &s.rejected {
        println!("not shown: {n} messages of {key} ({reason})");
    }
    if let Some(reason) = &s.truncated {
        println!("note: the recording is truncated: {reason}");
    }
    Ok(())
}

use crate::runtime;

async fn stop_signal() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        match signal(SignalKind::terminate()) {
            Ok(mut term) => {
                tokio::select! {
                    _ = term.recv() => {}
                    _ = tokio::signal::ctrl_c() => {}
                }
            }
            Err(_) => {
                let _ = tokio::signal::ctrl_c().await;
            }
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
    }
}

fn mb(bytes: u64) -> f64 {
    bytes as f64 / 1e6
}

/// Runs `lfd record`.
pub fn record(args: RecordArgs) -> Result<()> {
    let duration = match args.duration {
        None => None,
        Some(d) if d.is_finite() && d > 0.0 => Some(Duration::from_secs_f64(d)),
        Some(d) => bail!("--duration must be a positive number of seconds, got {d}"),
    };
    let prefix = args.bus.prefix.clone();
    let patterns = if args.topics.is_empty() {
        vec!["**".to_owned()]
    } else {
        args.topics.clone()
    };
    lfd_recorder::live::key_expressions(&prefix, &patterns)?;
    let options = WriterOptions {
        compression: args.compression,
        overwrite: args.force,
        ..WriterOptions::default()
    };
    let writer = RecordingWriter::create(&args.out, &prefix, options)?;
    runtime()?.block_on(async move {
        let session = lfd_bus::open_async(&args.bus).await?;
        let skips: Arc<Mutex<BTreeMap<String, (u64, String)>>> = Arc::default();
        let on_skip = skips.clone();
        let live = LiveRecorder::start(
            &session,
            writer,
            &LiveOptions {
                patterns,
                ..LiveOptions::default()
            },
            Box::new(move |key, _len, outcome| {
                if let Outcome::Skipped(skip) = outcome {
                    let mut s = on_skip.lock().unwrap_or_else(|p| p.into_inner());
                    let e = s.entry(key.to_owned()).or_insert((0, skip.to_string()));
                    e.0 += 1;
                }
            }),
        )
        .await?;
        eprintln!(
            "lfd record: recording {} into {} ({})",
            live.key_expressions().join(", "),
            args.out.display(),
            match duration {
                Some(d) => format!("for {:.1} s", d.as_secs_f64()),
                None => "until Ctrl-C".into(),
            }
        );
        let mut check = tokio::time::interval(Duration::from_millis(200));
        let deadline = duration.map(|d| tokio::time::Instant::now() + d);
        loop {
            tokio::select! {
                _ = stop_signal() => break,
                _ = async {
                    match deadline {
                        Some(d) => tokio::time::sleep_until(d).await,
                        None => std::future::pending().await,
                    }
                } => break,
                _ = check.tick() => if live.failed() { break },
            }
        }
        let summary = live.finish().await;
        let _ = session.close().await;
        let summary = summary?;
        println!("{:<44} {:<18} {:>10} {:>10}", "key", "message", "messages", "MB");
        for (key, s) in &summary.stats.per_key {
            println!(
                "{key:<44} {:<18} {:>10} {:>10.3}",
                s.message_type,
                s.messages,
                mb(s.bytes)
            );
        }
        println!(
            "total: {} messages, {:.3} MB of payload; {} ({:.3} MB, {} chunks); skipped {}, dropped {}",
            summary.stats.messages,
            mb(summary.stats.bytes),
            args.out.display(),
            mb(summary.file_bytes),
            summary.stats.chunks,
            summary.stats.skipped_total(),
            summary.dropped
        );
        for (key, (n, reason)) in skips.lock().unwrap_or_else(|p| p.into_inner()).iter() {
            println!("skipped {n} on {key}: {reason}");
        }
        Ok(())
    })
}

/// One key to replay.
struct Target {
    publisher: zenoh::pubsub::Publisher<'static>,
    key: String,
    sent: u64,
}

/// Runs `lfd replay`.
pub fn replay(args: ReplayArgs) -> Result<()> {
    if !(args.rate.is_finite() && args.rate >= 0.0) {
        bail!(
            "--rate must be 0 (as fast as possible) or a positive speed factor, got {}",
            args.rate
        );
    }
    if !(args.wait_secs.is_finite() && args.wait_secs > 0.0) {
        bail!(
            "--wait-secs must be a positive number of seconds, got {}",
            args.wait_secs
        );
    }
    if let Some(p) = &args.key_prefix {
        lfd_msg::topics::check_prefix(p).map_err(|e| anyhow!("--key-prefix: {e}"))?;
    }
    let found = scan(&args.file)?;
    if found.counts.is_empty() {
        bail!(
            "{} has no messages{}",
            args.file.display(),
            match &found.ending {
                Ending::Truncated { reason, .. } => format!(" ({reason})"),
                Ending::Complete => String::new(),
            }
        );
    }
    // Which channels, on which keys, with which QoS.
    let mut plan: BTreeMap<u16, (String, lfd_msg::topics::Qos)> = BTreeMap::new();
    let mut left_out: Vec<String> = Vec::new();
    for c in &found.channels {
        if c.message_encoding != MESSAGE_ENCODING {
            left_out.push(format!(
                "{} (message encoding `{}`)",
                c.key, c.message_encoding
            ));
            continue;
        }
        let Some(old) = c.metadata.get(META_PREFIX) else {
            left_out.push(format!(
                "{} (no `{META_PREFIX}` metadata: not an lfd recording)",
                c.key
            ));
            continue;
        };
        let Some(topic) = lfd_recorder::messages::topic_of_key(old, &c.key) else {
            left_out.push(format!(
                "{} (not a key of the contract under `{old}`)",
                c.key
            ));
            continue;
        };
        if !args.topics.is_empty() {
            let exprs = lfd_recorder::live::key_expressions(old, &args.topics)?;
            let key = KeyExpr::try_from(c.key.as_str())
                .map_err(|e| anyhow!("the recorded key {}: {e}", c.key))?;
            if !exprs.iter().any(|e| e.includes(&key)) {
                continue;
            }
        }
        let key = match &args.key_prefix {
            Some(p) => format!("{p}{}", &c.key[old.len()..]),
            None => c.key.clone(),
        };
        plan.insert(c.id, (key, topic.qos));
    }
    for l in &left_out {
        eprintln!("lfd replay: not replaying {l}");
    }
    if plan.is_empty() {
        bail!(
            "no channel of {} to replay{}: its keys are {}",
            args.file.display(),
            if args.topics.is_empty() {
                String::new()
            } else {
                format!(" matches --topics {}", args.topics.join(" "))
            },
            found.counts.keys().cloned().collect::<Vec<_>>().join(", ")
        );
    }
    let bus = BusArgs {
        mode: args.mode,
        zenoh_config: args.zenoh_config.clone(),
        listen: args.listen.clone(),
        connect: args.connect.clone(),
        ..BusArgs::default()
    };
    runtime()?.block_on(async move {
        let session = lfd_bus::open_async(&bus).await?;
        let mut view = match args.view {
            true => {
                let (ctx, server) =
                    lfd_view::live::start_server("127.0.0.1", args.view_port, 64, "lfd replay")
                        .await?;
                let prefix = found
                    .channels
                    .iter()
                    .find_map(|c| c.metadata.get(META_PREFIX).cloned())
                    .unwrap_or_else(|| lfd_msg::topics::DEFAULT_PREFIX.to_owned());
                let mut viewer = lfd_view::viewer::Viewer::new(&ctx, &prefix)?;
                // The recording's cameras, before the first client connects.
                let cameras: Vec<String> = found
                    .channels
                    .iter()
                    .filter_map(|c| {
                        let rest = c.key.strip_prefix(&prefix)?.strip_prefix("/camera/")?;
                        rest.strip_suffix("/frame").map(str::to_owned)
                    })
                    .collect();
                let cameras: Vec<&str> = cameras.iter().map(String::as_str).collect();
                viewer.create_channels(&cameras)?;
                Some((viewer, server))
            }
            false => None,
        };
        let result = publish(&session, &args, &plan, view.as_mut().map(|v| &mut v.0)).await;
        if let Some((_, server)) = view {
            server.stop().wait().await;
        }
        // Let the last messages leave before the transport closes.
        tokio::time::sleep(Duration::from_millis(300)).await;
        let _ = session.close().await;
        let (targets, ending) = result?;
        println!("{:<44} {:>10}", "key", "messages");
        let mut total = 0;
        for t in targets.values() {
            println!("{:<44} {:>10}", t.key, t.sent);
            total += t.sent;
        }
        println!(
            "total: {total} messages replayed from {}",
            args.file.display()
        );
        if let Ending::Truncated { reason, .. } = ending {
            println!("note: the recording is truncated: {reason}");
        }
        Ok(())
    })
}

async fn publish(
    session: &zenoh::Session,
    args: &ReplayArgs,
    plan: &BTreeMap<u16, (String, lfd_msg::topics::Qos)>,
    mut view: Option<&mut lfd_view::viewer::Viewer>,
) -> Result<(BTreeMap<u16, Target>, Ending)> {
    let mut targets: BTreeMap<u16, Target> = BTreeMap::new();
    for (id, (key, qos)) in plan {
        let publisher = lfd_service::declare_publisher(session, key.clone(), *qos).await?;
        targets.insert(
            *id,
            Target {
                publisher,
                key: key.clone(),
                sent: 0,
            },
        );
    }
    // Messages put before a subscriber is known are lost: wait for a first one, then a moment
    // for the others to be known too.
    let deadline = tokio::time::Instant::now() + Duration::from_secs_f64(args.wait_secs);
    while view.is_none() && matched(&targets).await == 0 {
        if tokio::time::Instant::now() >= deadline {
            bail!(
                "no subscriber for any of the {} keys to replay ({}) within {} s: start the \
                 subscribers first, or check --connect",
                targets.len(),
                targets
                    .values()
                    .map(|t| t.key.as_str())
                    .collect::<Vec<_>>()
                    .join(", "),
                args.wait_secs
            );
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let grace = tokio::time::Instant::now() + Duration::from_secs(1);
    while matched(&targets).await < targets.len() && tokio::time::Instant::now() < grace {
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    for t in targets.values() {
        if !t
            .publisher
            .matching_status()
            .await
            .map(|s| s.matching())
            .unwrap_or(false)
        {
            eprintln!(
                "lfd replay: no subscriber on {} (its messages are sent anyway)",
                t.key
            );
        }
    }
    let mut reader = RecordingReader::open(&args.file)?;
    let start = tokio::time::Instant::now();
    let mut first: Option<u64> = None;
    while let Some(m) = reader.next_message()? {
        let Some(t) = targets.get_mut(&m.channel.id) else {
            continue;
        };
        if args.rate > 0.0 {
            let t0 = *first.get_or_insert(m.publish_time);
            let offset = m.publish_time.saturating_sub(t0) as f64 / 1e9 / args.rate;
            if offset.is_finite() && offset < 1e9 {
                tokio::time::sleep_until(start + Duration::from_secs_f64(offset)).await;
            }
        }
        if let Some(v) = view.as_deref_mut() {
            // The recorded key (the viewer reads it under the recorded prefix); a message the
            // view cannot show is still replayed.
            if let Err(e) = v.handle(&m.channel.key, &m.data, None) {
                eprintln!("lfd replay: not shown: {e}");
            }
        }
        t.publisher
            .put(m.data)
            .await
            .map_err(|e| anyhow!("publishing on {}: {e}", t.key))?;
        t.sent += 1;
    }
    let ending = reader.ending().cloned().unwrap_or(Ending::Complete);
    Ok((targets, ending))
}

/// How many of the publishers have a subscriber now.
async fn matched(targets: &BTreeMap<u16, Target>) -> usize {
    let mut n = 0;
    for t in targets.values() {
        n += usize::from(
            t.publisher
                .matching_status()
                .await
                .map(|s| s.matching())
                .unwrap_or(false),
        );
    }
    n
}
