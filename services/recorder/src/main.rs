//! `lfd-recorder`: records lfd topics into an MCAP file, as a service (health, liveliness,
//! SIGINT/SIGTERM end the file cleanly).
//!
//! ```text
//! lfd-recorder --out run.mcap --connect tcp/127.0.0.1:7447                # everything (**)
//! lfd-recorder --out states.mcap --topics robot/state --topics sim/clock --duration 60
//! ```
//!
//! Health counters: `messages`, `bytes` (payload bytes written), `chunks` (closed and
//! fsynced), `skipped` (not contract messages, with the reasons as rejections), `dropped`
//! (the writer could not keep up), `queued_bytes`, `file_bytes`. The recorder does not record
//! its own health.
//!
//! A write that fails (a full disk, an I/O error) ends the recording: the file is cut back to
//! its last complete chunk and closed there (data end and footer, when they fit), the error is
//! logged naming the file, what was kept and what was lost, the last health carries
//! `write_failures` 1 and `lost` (the open chunk's messages), and the recorder exits with
//! status 1. It does not wait for space to come back: a recording with a hole in it would look
//! complete.

use anyhow::{Result, bail};
use clap::Parser;
use lfd_msg::health::ServiceState;
use lfd_msg::topics;
use lfd_recorder::live::{LiveOptions, LiveRecorder};
use lfd_recorder::writer::{Outcome, RecordingWriter};
use lfd_recorder::{Compression, WriterOptions};
use lfd_service::{Service, ServiceArgs, run_main};
use std::path::PathBuf;
use std::time::Duration;

#[derive(Debug, Parser)]
#[command(
    name = "lfd-recorder",
    version,
    about = "Records lfd topics into an MCAP file"
)]
struct Cli {
    /// The MCAP file to write (refused if it exists, unless --force).
    #[arg(long, value_name = "FILE.mcap")]
    out: PathBuf,
    /// Key expressions below the key prefix to record (repeatable), e.g. `robot/state`,
    /// `camera/*/frame`; default everything (`**`).
    #[arg(long = "topics", value_name = "PATTERN")]
    topics: Vec<String>,
    /// Stop after this many seconds (default: until SIGINT or SIGTERM).
    #[arg(long, value_name = "S")]
    duration: Option<f64>,
    /// Chunk compression.
    #[arg(long, value_enum, default_value_t = Compression::Zstd)]
    compression: Compression,
    /// Close a chunk once it holds this many MiB (uncompressed).
    #[arg(long, default_value_t = 4.0)]
    chunk_mib: f64,
    /// Close a chunk at the latest this many seconds after its first message.
    #[arg(long, default_value_t = 1.0)]
    chunk_secs: f64,
    /// Overwrite FILE if it exists.
    #[arg(long)]
    force: bool,
    #[command(flatten)]
    service: ServiceArgs,
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    run_main("lfd-recorder", || run(cli))
}

/// The writer options of the flags, checked.
fn writer_options(cli: &Cli) -> Result<WriterOptions> {
    if !(cli.chunk_mib.is_finite() && cli.chunk_mib > 0.0) {
        bail!(
            "--chunk-mib must be a positive number, got {}",
            cli.chunk_mib
        );
    }
    if !(cli.chunk_secs.is_finite() && cli.chunk_secs > 0.0) {
        bail!(
            "--chunk-secs must be a positive number of seconds, got {}",
            cli.chunk_secs
        );
    }
    Ok(WriterOptions {
        compression: cli.compression,
        chunk_bytes: (cli.chunk_mib * 1024.0 * 1024.0) as u64,
        chunk_max_age: Duration::from_secs_f64(cli.chunk_secs),
        fsync: true,
        overwrite: cli.force,
    })
}

async fn run(cli: Cli) -> Result<()> {
    let duration = match cli.duration {
        None => None,
        Some(d) if d.is_finite() && d > 0.0 => Some(Duration::from_secs_f64(d)),
        Some(d) => bail!("--duration must be a positive number of seconds, got {d}"),
    };
    let options = writer_options(&cli)?;
    let prefix = cli.service.bus.prefix.clone();
    let patterns = if cli.topics.is_empty() {
        vec!["**".to_owned()]
    } else {
        cli.topics.clone()
    };
    // Check the patterns before anything is created.
    lfd_recorder::live::key_expressions(&prefix, &patterns)?;
    let writer = RecordingWriter::create(&cli.out, &prefix, options)?;
    let service = Service::start("recorder", &cli.service).await?;
    let own_health = topics::HEALTH.key(&prefix, &[service.name()])?;
    let health = service.health().clone();
    let live = LiveRecorder::start(
        service.session(),
        writer,
        &LiveOptions {
            patterns,
            exclude: vec![own_health],
            ..LiveOptions::default()
        },
        Box::new(move |key, _len, outcome| match outcome {
            Outcome::Written => health.received(),
            Outcome::Skipped(skip) => health.reject(key, &skip.to_string()),
        }),
    )
    .await?;
    tracing::info!(
        out = %cli.out.display(),
        keys = ?live.key_expressions(),
        "recording"
    );
    service.set_state(ServiceState::Running);
    let deadline = duration.map(|d| tokio::time::Instant::now() + d);
    let mut tick = tokio::time::interval(Duration::from_millis(200));
    let failed = loop {
        tokio::select! {
            _ = service.shutdown_requested() => break false,
            _ = async {
                match deadline {
                    Some(d) => tokio::time::sleep_until(d).await,
                    None => std::future::pending().await,
                }
            } => break false,
            _ = tick.tick() => {
                report(&service, &live, &cli.out);
                if live.failed() {
                    break true;
                }
            }
        }
    };
    if failed {
        tracing::error!("the writer stopped");
    }
    let result = live.finish().await;
    match &result {
        Ok(summary) => {
            let h = service.health();
            h.set("messages", summary.stats.messages as f64);
            h.set("bytes", summary.stats.bytes as f64);
            h.set("chunks", summary.stats.chunks as f64);
            h.set("skipped", summary.stats.skipped_total() as f64);
            h.set("dropped", summary.dropped as f64);
            h.set("file_bytes", summary.file_bytes as f64);
            tracing::info!(
                out = %cli.out.display(),
                messages = summary.stats.messages,
                bytes = summary.stats.bytes,
                chunks = summary.stats.chunks,
                skipped = summary.stats.skipped_total(),
                dropped = summary.dropped,
                file_bytes = summary.file_bytes,
                "recording closed"
            );
            for (key, s) in &summary.stats.per_key {
                println!(
                    "{key} {}: {} messages, {:.3} MB",
                    s.message_type,
                    s.messages,
                    s.bytes as f64 / 1e6
                );
            }
        }
        Err(e) => {
            if let lfd_recorder::RecorderError::WriteFailed {
                kept_messages,
                kept_chunks,
                lost,
                ..
            } = e
            {
                let h = service.health();
                h.set("messages", *kept_messages as f64);
                h.set("chunks", *kept_chunks as f64);
                h.set("lost", *lost as f64);
                h.set("write_failures", 1.0);
            }
            tracing::error!(error = %e, "the recording failed");
        }
    }
    service.stop().await?;
    result?;
    Ok(())
}

fn report(service: &Service, live: &LiveRecorder, out: &std::path::Path) {
    let h = service.health();
    let p = live.progress();
    let s = p.stats();
    h.set("messages", s.messages as f64);
    h.set("bytes", s.bytes as f64);
    h.set("chunks", s.chunks as f64);
    h.set("skipped", s.skipped_total() as f64);
    h.set("dropped", p.dropped() as f64);
    h.set("queued_bytes", p.queued_bytes() as f64);
    if let Ok(m) = std::fs::metadata(out) {
        h.set("file_bytes", m.len() as f64);
    }
}
