//! `lfd export-foxglove IN.mcap OUT.mcap`: a recording of the bus (`lfd record`: CBOR
//! messages with JSON Schemas, one channel per key) rewritten as a file the Foxglove app shows:
//! every raw channel as it was (same topic, `cbor`, same schema and metadata), and beside them
//! the live view's channels ([`crate::viewer::CHANNELS`]: the cameras as `foxglove.RawImage`,
//! the detections as `foxglove.ImageAnnotations`, the arm as `foxglove.FrameTransforms`, the
//! scene, the policy's uncertainty), converted by the same [`Viewer`] as `lfd view`'s.
//!
//! Log times: the output's are the input's publish times (the wall clock when the recorder
//! received each message), which only go forward, even where the messages' own stamps (in the
//! input's log times) start again at each episode. The stamps stay in the messages.

use crate::viewer::{Handled, Viewer};
use foxglove::{ChannelBuilder, Context, PartialMetadata, RawChannel, Schema};
use lfd_recorder::reader::{Ending, RecordingReader};
use std::collections::{BTreeMap, HashMap};
use std::path::Path;
use std::sync::Arc;

/// What an export wrote.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ExportSummary {
    /// Messages read from the input.
    pub read: u64,
    /// Raw messages copied (every message read).
    pub raw: u64,
    /// Messages written on the view's channels.
    pub view: u64,
    /// Messages the view could not convert (undecodable), by key, with the first reason.
    pub rejected: BTreeMap<String, (u64, String)>,
    /// How the input ended (a truncated recording is exported up to its last whole record).
    pub truncated: Option<String>,
    /// The view channels of the output, by topic.
    pub view_topics: Vec<String>,
}

/// Errors of an export, naming the file.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// The input could not be read.
    #[error("{0}")]
    Input(#[from] lfd_recorder::RecorderError),
    /// The output exists.
    #[error("{0} exists: give another name, or remove it first")]
    Exists(String),
    /// The output could not be written.
    #[error("writing {path}: {reason}")]
    Output {
        /// The output file.
        path: String,
        /// Why.
        reason: String,
    },
}

/// Exports `input` to `output` (which must not exist). `prefix`: the key prefix of the
/// recording (read from its metadata when `None`).
pub fn export(
    input: &Path,
    output: &Path,
    prefix: Option<&str>,
) -> Result<ExportSummary, ExportError> {
    let mut reader = RecordingReader::open(input)?;
    if output.exists() {
        return Err(ExportError::Exists(output.display().to_string()));
    }
    let out_err = |reason: String| ExportError::Output {
        path: output.display().to_string(),
        reason,
    };
    let ctx = Context::new();
    let writer = ctx
        .mcap_writer()
        .create_new_buffered_file(output)
        .map_err(|e| out_err(e.to_string()))?;
    // Made at the first message, under the given prefix or the one its channel names.
    let mut viewer: Option<Viewer> = None;
    let view_err = |e: crate::viewer::ViewError| out_err(e.to_string());
    let mut raw: HashMap<u16, Arc<RawChannel>> = HashMap::new();
    let mut summary = ExportSummary::default();
    while let Some(msg) = reader.next_message()? {
        summary.read += 1;
        let channel = match raw.get(&msg.channel.id) {
            Some(c) => c.clone(),
            None => {
                let info = &msg.channel;
                let schema = info.schema_name.as_deref().map(|name| {
                    let data = lfd_recorder::messages::message_type(name)
                        .map(|t| serde_json::to_vec(&t.json_schema()).unwrap_or_default())
                        .unwrap_or_default();
                    Schema::new(name, lfd_recorder::writer::SCHEMA_ENCODING, data)
                });
                let c = ChannelBuilder::new(info.key.clone())
                    .message_encoding(info.message_encoding.clone())
                    .schema(schema)
                    .metadata(info.metadata.clone())
                    .context(&ctx)
                    .build_raw()
                    .map_err(|e| out_err(format!("channel {}: {e}", info.key)))?;
                raw.insert(info.id, c.clone());
                c
            }
        };
        channel.log_with_meta(
            &msg.data,
            PartialMetadata {
                log_time: Some(msg.publish_time),
            },
        );
        summary.raw += 1;
        let viewer = match &mut viewer {
            Some(v) => v,
            None => {
                let recorded = msg.channel.metadata.get(lfd_recorder::writer::META_PREFIX);
                let p = prefix
                    .or(recorded.map(String::as_str))
                    .unwrap_or(lfd_msg::topics::DEFAULT_PREFIX);
                viewer.insert(Viewer::new(&ctx, p).map_err(view_err)?)
            }
        };
        match viewer.handle(&msg.channel.key, &msg.data, Some(msg.publish_time)) {
            Ok(Handled::Logged(n)) => summary.view += n as u64,
            Ok(Handled::Skipped) => {}
            Err(e) => {
                let entry = summary
                    .rejected
                    .entry(msg.channel.key.clone())
                    .or_insert((0, e.to_string()));
                entry.0 += 1;
            }
        }
    }
    if let Some(Ending::Truncated { reason, .. }) = reader.ending() {
        summary.truncated = Some(reason.clone());
    }
    summary.view_topics = viewer.map(|v| v.topics()).unwrap_or_default();
    writer.close().map_err(|e| out_err(e.to_string()))?;
    Ok(summary)
}
