//! The bus's messages onto Foxglove channels: [`Viewer::handle`] takes a message as it came
//! from the bus (its key and payload bytes), decodes it by the contract, converts it
//! ([`crate::convert`], [`crate::policy_view`]) and logs it on the channels of a foxglove
//! [`Context`]. The context's sinks decide where it goes: the WebSocket server of `lfd view`
//! ([`crate::live`]) or an MCAP file ([`crate::export`]). No zenoh here.
//!
//! The channels are listed in [`CHANNELS`] (and in the crate docs). A camera's channels are
//! created when its first frame or detection arrives; the JSON channels when their first
//! message does. Nothing is encoded for a channel that no sink subscribes to: a viewer that
//! watches nothing costs the decoding of the small messages only (frames are not even
//! decoded).

use crate::convert;
use crate::policy_view::PolicyView;
use foxglove::messages::{FrameTransforms, ImageAnnotations, RawImage, SceneUpdate};
use foxglove::{Channel, ChannelBuilder, Context, PartialMetadata, RawChannel, Schema};
use lfd_msg::camera::Frame;
use lfd_msg::health::Health;
use lfd_msg::policy::PolicyOutput;
use lfd_msg::robot::RobotState;
use lfd_msg::sim::{EpisodeStatus, SceneTruth};
use lfd_msg::vision::{BlobObservation, PixelState};
use lfd_msg::{CodecError, Message};
use std::collections::HashMap;
use std::sync::Arc;

/// The Foxglove topics served, with their schema: `(topic, schema name, what)`. `{camera}` and
/// `{service}` stand for a camera's and a service's name.
pub const CHANNELS: &[(&str, &str, &str)] = &[
    (
        "/camera/{camera}/image",
        "foxglove.RawImage",
        "the camera's frames (rgb8)",
    ),
    (
        "/camera/{camera}/annotations",
        "foxglove.ImageAnnotations",
        "the tracked blobs and the camera's pixel state, on its frames",
    ),
    (
        "/tf",
        "foxglove.FrameTransforms",
        "the arm's frames from its joint angles",
    ),
    (
        "/scene",
        "foxglove.SceneUpdate",
        "peg, receptacle, board from the scene truth",
    ),
    (
        "/policy",
        "lfd.view.PolicyView",
        "experts' and fused mean, std, log det and trace of the covariance, shares (JSON)",
    ),
    (
        "/pixel_state",
        "PixelState",
        "the peg-in-hole pixel state (JSON)",
    ),
    ("/robot/state", "RobotState", "the robot's state (JSON)"),
    (
        "/episode",
        "EpisodeStatus",
        "episode phase and outcome (JSON)",
    ),
    (
        "/health/{service}",
        "Health",
        "each service's health (JSON)",
    ),
];

/// Where a bus message goes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Route {
    /// A camera frame of the named camera.
    Frame(String),
    /// The named camera's tracked blobs.
    Blobs(String),
    /// The pixel state.
    PixelState,
    /// The robot's state.
    RobotState,
    /// The scene truth.
    Truth,
    /// The episode status.
    Episode,
    /// The policy's output.
    Policy,
    /// The named service's health.
    Health(String),
    /// A contract key the view does not show (commands, clock, learner, ...).
    Other,
}

/// The route of `key` under `prefix`; `None` when it is not a key of the contract.
pub fn route(prefix: &str, key: &str) -> Option<Route> {
    let info = lfd_recorder::messages::topic_of_key(prefix, key)?;
    let last_name = |i: usize| {
        key.strip_prefix(prefix)
            .and_then(|r| r.strip_prefix('/'))
            .and_then(|r| r.split('/').nth(i))
            .unwrap_or_default()
            .to_owned()
    };
    Some(match info.message {
        Frame::NAME => Route::Frame(last_name(1)),
        BlobObservation::NAME => Route::Blobs(last_name(1)),
        PixelState::NAME => Route::PixelState,
        RobotState::NAME => Route::RobotState,
        SceneTruth::NAME => Route::Truth,
        EpisodeStatus::NAME => Route::Episode,
        PolicyOutput::NAME => Route::Policy,
        Health::NAME => Route::Health(last_name(1)),
        _ => Route::Other,
    })
}

/// A message the view could not take.
#[derive(Debug, thiserror::Error)]
pub enum ViewError {
    /// Not a key of the contract under the prefix.
    #[error("`{key}` is not a key of the contract under the key prefix `{prefix}`")]
    UnknownKey {
        /// The key.
        key: String,
        /// The prefix.
        prefix: String,
    },
    /// The payload does not decode as the key's type.
    #[error("`{key}`: {source}")]
    Decode {
        /// The key.
        key: String,
        /// Why.
        #[source]
        source: CodecError,
    },
    /// The SDK refused a channel.
    #[error("creating the foxglove channel `{topic}`: {reason}")]
    Channel {
        /// The topic.
        topic: String,
        /// Why.
        reason: String,
    },
}

/// What [`Viewer::handle`] did with a message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Handled {
    /// Converted and logged on this many channels (0: no sink subscribes to them).
    Logged(usize),
    /// A key the view does not show.
    Skipped,
}

struct CameraChannels {
    image: Channel<RawImage>,
    annotations: Channel<ImageAnnotations>,
    /// The newest detection, kept until the pixel state of its frame arrives.
    blobs: Option<BlobObservation>,
    /// The stamp of the newest frame annotated.
    annotated_ns: Option<u64>,
}

/// The conversion state and the channels of one foxglove context.
pub struct Viewer {
    ctx: Arc<Context>,
    cameras: HashMap<String, CameraChannels>,
    tf: Channel<FrameTransforms>,
    scene: Channel<SceneUpdate>,
    json: HashMap<String, Arc<RawChannel>>,
    pixel_state: Option<PixelState>,
    /// The cameras a pixel state named: their detections wait for the state of their frame;
    /// the others' (a tracker without a pixel state) are annotated alone.
    state_cameras: Vec<String>,
    prefix: String,
}

impl std::fmt::Debug for Viewer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Viewer")
            .field("prefix", &self.prefix)
            .field("topics", &self.topics())
            .finish()
    }
}

fn json_schema<T: schemars::JsonSchema>() -> Vec<u8> {
    serde_json::to_vec(&schemars::schema_for!(T)).unwrap_or_default()
}

impl Viewer {
    /// A viewer logging on `ctx`, for the bus keys under `prefix`.
    pub fn new(ctx: &Arc<Context>, prefix: &str) -> Viewer {
        Viewer {
            ctx: ctx.clone(),
            cameras: HashMap::new(),
            tf: ChannelBuilder::new("/tf").context(ctx).build(),
            scene: ChannelBuilder::new("/scene").context(ctx).build(),
            json: HashMap::new(),
            pixel_state: None,
            state_cameras: Vec::new(),
            prefix: prefix.to_owned(),
        }
    }

    /// The foxglove topics of the channels created so far, sorted.
    pub fn topics(&self) -> Vec<String> {
        let mut topics: Vec<String> = ["/tf", "/scene"].map(String::from).to_vec();
        for name in self.cameras.keys() {
            topics.push(format!("/camera/{name}/image"));
            topics.push(format!("/camera/{name}/annotations"));
        }
        topics.extend(self.json.keys().cloned());
        topics.sort();
        topics
    }

    /// The foxglove context it logs on.
    pub fn context(&self) -> &Arc<Context> {
        &self.ctx
    }

    fn camera(&mut self, name: &str) -> &mut CameraChannels {
        let ctx = &self.ctx;
        self.cameras
            .entry(name.to_owned())
            .or_insert_with(|| CameraChannels {
                image: ChannelBuilder::new(format!("/camera/{name}/image"))
                    .context(ctx)
                    .build(),
                annotations: ChannelBuilder::new(format!("/camera/{name}/annotations"))
                    .context(ctx)
                    .build(),
                blobs: None,
                annotated_ns: None,
            })
    }

    fn json_channel(
        &mut self,
        topic: &str,
        schema_name: &str,
        schema: impl FnOnce() -> Vec<u8>,
    ) -> Result<Arc<RawChannel>, ViewError> {
        if let Some(c) = self.json.get(topic) {
            return Ok(c.clone());
        }
        let channel = ChannelBuilder::new(topic)
            .message_encoding("json")
            .schema(Schema::new(schema_name, "jsonschema", schema()))
            .context(&self.ctx)
            .build_raw()
            .map_err(|e| ViewError::Channel {
                topic: topic.to_owned(),
                reason: e.to_string(),
            })?;
        self.json.insert(topic.to_owned(), channel.clone());
        Ok(channel)
    }

    fn log_json<T: serde::Serialize>(
        &mut self,
        topic: &str,
        schema_name: &str,
        schema: impl FnOnce() -> Vec<u8>,
        value: &T,
        meta: PartialMetadata,
    ) -> Result<usize, ViewError> {
        let channel = self.json_channel(topic, schema_name, schema)?;
        if !channel.has_sinks() {
            return Ok(0);
        }
        let bytes = serde_json::to_vec(value).unwrap_or_default();
        channel.log_with_meta(&bytes, meta);
        Ok(1)
    }

    /// Takes one message from the bus: `key` (with the prefix), its payload, and the log time
    /// to give it (`None`: now). Bad payloads are errors naming the key; nothing is logged for
    /// them.
    pub fn handle(
        &mut self,
        key: &str,
        bytes: &[u8],
        log_time: Option<u64>,
    ) -> Result<Handled, ViewError> {
        let route = route(&self.prefix, key).ok_or_else(|| ViewError::UnknownKey {
            key: key.into(),
            prefix: self.prefix.clone(),
        })?;
        let meta = PartialMetadata { log_time };
        let decode_err = |source| ViewError::Decode {
            key: key.to_owned(),
            source,
        };
        let n = match route {
            Route::Frame(camera) => {
                let cam = self.camera(&camera);
                if !cam.image.has_sinks() {
                    // Not even decoded: nobody watches this camera.
                    return Ok(Handled::Logged(0));
                }
                let frame: Frame = lfd_msg::decode(bytes).map_err(decode_err)?;
                cam.image
                    .log_with_meta(&convert::raw_image(&frame), meta);
                1
            }
            Route::Blobs(camera) => {
                let obs: BlobObservation = lfd_msg::decode(bytes).map_err(decode_err)?;
                let named = self.state_cameras.contains(&camera);
                let state = self.pixel_state.clone();
                let cam = self.camera(&camera);
                cam.blobs = Some(obs);
                match state {
                    Some(s) if named => annotate(cam, &camera, &s, meta),
                    _ => annotate_alone(cam, meta),
                }
            }
            Route::PixelState => {
                let state: PixelState = lfd_msg::decode(bytes).map_err(decode_err)?;
                for c in &state.cameras {
                    if !self.state_cameras.contains(c) {
                        self.state_cameras.push(c.clone());
                    }
                }
                let mut n = 0;
                for camera in state.cameras.clone() {
                    let cam = self.camera(&camera);
                    n += annotate(cam, &camera, &state, meta);
                }
                n += self.log_json(
                    "/pixel_state",
                    PixelState::NAME,
                    json_schema::<PixelState>,
                    &state,
                    meta,
                )?;
                self.pixel_state = Some(state);
                n
            }
            Route::RobotState => {
                let state: RobotState = lfd_msg::decode(bytes).map_err(decode_err)?;
                let mut n = 0;
                if self.tf.has_sinks() {
                    self.tf
                        .log_with_meta(&convert::arm_transforms(&state), meta);
                    n += 1;
                }
                n + self.log_json(
                    "/robot/state",
                    RobotState::NAME,
                    json_schema::<RobotState>,
                    &state,
                    meta,
                )?
            }
            Route::Truth => {
                let truth: SceneTruth = lfd_msg::decode(bytes).map_err(decode_err)?;
                if self.scene.has_sinks() {
                    self.scene
                        .log_with_meta(&convert::scene_update(&truth), meta);
                    1
                } else {
                    0
                }
            }
            Route::Episode => {
                let status: EpisodeStatus = lfd_msg::decode(bytes).map_err(decode_err)?;
                self.log_json(
                    "/episode",
                    EpisodeStatus::NAME,
                    json_schema::<EpisodeStatus>,
                    &status,
                    meta,
                )?
            }
            Route::Policy => {
                let out: PolicyOutput = lfd_msg::decode(bytes).map_err(decode_err)?;
                let view = PolicyView::of(&out);
                self.log_json(
                    "/policy",
                    "lfd.view.PolicyView",
                    json_schema::<PolicyView>,
                    &view,
                    meta,
                )?
            }
            Route::Health(service) => {
                let health: Health = lfd_msg::decode(bytes).map_err(decode_err)?;
                self.log_json(
                    &format!("/health/{service}"),
                    Health::NAME,
                    json_schema::<Health>,
                    &health,
                    meta,
                )?
            }
            Route::Other => return Ok(Handled::Skipped),
        };
        Ok(Handled::Logged(n))
    }
}

/// Annotates the camera's newest detection with its part of `state`, once per frame, when the
/// state includes that detection's frame.
fn annotate(
    cam: &mut CameraChannels,
    camera: &str,
    state: &PixelState,
    meta: PartialMetadata,
) -> usize {
    let Some(i) = state.cameras.iter().position(|c| c == camera) else {
        return 0;
    };
    let pixels = &state.pixels[i];
    let Some(obs) = &cam.blobs else { return 0 };
    let stamp = obs.header.stamp_ns;
    if pixels.frame_ns != stamp || cam.annotated_ns == Some(stamp) {
        return 0;
    }
    cam.annotated_ns = Some(stamp);
    if !cam.annotations.has_sinks() {
        return 0;
    }
    cam.annotations
        .log_with_meta(&convert::annotations(obs, Some(pixels)), meta);
    1
}

/// Annotates a detection of a camera no pixel state named so far (a tracker that publishes
/// none, or the first frames before the first state): status `none`. It does not count as the
/// frame's annotation: the state of the frame, if it comes, annotates it again with its status.
fn annotate_alone(cam: &mut CameraChannels, meta: PartialMetadata) -> usize {
    let Some(obs) = &cam.blobs else { return 0 };
    if !cam.annotations.has_sinks() {
        return 0;
    }
    cam.annotations
        .log_with_meta(&convert::annotations(obs, None), meta);
    1
}
