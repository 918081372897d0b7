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
use foxglove::{ChannelBuilder, Context, Encode, PartialMetadata, RawChannel, Schema};
use lfd_msg::camera::Frame;
use lfd_msg::health::Health;
use lfd_msg::policy::PolicyOutput;
use lfd_msg::robot::RobotState;
use lfd_msg::sim::{EpisodeStatus, SceneTruth};
use lfd_msg::vision::{BlobObservation, PixelState};
use lfd_msg::{CodecError, Message};
use std::collections::HashMap;
use std::sync::{Arc, Mutex};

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
    image: Arc<RawChannel>,
    annotations: Arc<RawChannel>,
    /// The newest detection, kept until the pixel state of its frame arrives.
    blobs: Option<BlobObservation>,
    /// The stamp of the newest frame annotated.
    annotated_ns: Option<u64>,
}

/// What the view takes from the bus, by what its channels need.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Source {
    /// The camera frames (`camera/{camera}/frame`): the images.
    Frames,
    /// The tracked blobs and the pixel state (`vision/{camera}/blobs`, `vision/pixel_state`):
    /// the annotations and `/pixel_state`.
    Detections,
    /// The robot's state (`robot/state`): `/tf` and `/robot/state`.
    RobotState,
    /// The scene truth (`sim/truth`): `/scene`.
    Truth,
    /// The policy's output (`policy/output`): `/policy`.
    Policy,
}

impl Source {
    /// Every source.
    pub const ALL: [Source; 5] = [
        Source::Frames,
        Source::Detections,
        Source::RobotState,
        Source::Truth,
        Source::Policy,
    ];

    /// Its name in the view's health counters (`subscribed/NAME`).
    pub fn name(self) -> &'static str {
        match self {
            Source::Frames => "frames",
            Source::Detections => "detections",
            Source::RobotState => "robot_state",
            Source::Truth => "truth",
            Source::Policy => "policy",
        }
    }
}

/// Whether any sink (a client of the server, an MCAP writer) subscribes to a channel made from
/// a [`Source`]: what the live view asks before it subscribes to that source on the bus, so that
/// what nobody watches is not even transported to the view (the episode status and the health
/// messages, small and rare, are always taken).
#[derive(Debug, Clone, Default)]
pub struct SinkWatch {
    channels: Arc<Mutex<Vec<Watched>>>,
}

/// A channel and the source it is made from.
type Watched = (Source, Arc<RawChannel>);

impl SinkWatch {
    /// Whether a sink subscribes to a channel made from `source`.
    pub fn watched(&self, source: Source) -> bool {
        self.channels
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .iter()
            .any(|(s, c)| *s == source && c.has_sinks())
    }

    fn add(&self, source: Source, channel: &Arc<RawChannel>) {
        self.channels
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .push((source, channel.clone()));
    }
}

/// The conversion state and the channels of one foxglove context.
pub struct Viewer {
    ctx: Arc<Context>,
    watch: SinkWatch,
    cameras: HashMap<String, CameraChannels>,
    tf: Arc<RawChannel>,
    scene: Arc<RawChannel>,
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

/// A channel of a well-known foxglove message type, made raw (so that a [`SinkWatch`] can hold
/// it) with the type's schema and encoding.
fn raw_channel<T: Encode>(ctx: &Arc<Context>, topic: &str) -> Result<Arc<RawChannel>, ViewError> {
    ChannelBuilder::new(topic)
        .message_encoding(T::get_message_encoding())
        .schema(T::get_schema())
        .context(ctx)
        .build_raw()
        .map_err(|e| ViewError::Channel {
            topic: topic.to_owned(),
            reason: e.to_string(),
        })
}

/// Encodes `msg` and logs it on `channel` (when a sink subscribes to it): 1 if logged.
fn log_encoded<T: Encode>(
    channel: &RawChannel,
    msg: &T,
    meta: PartialMetadata,
) -> Result<usize, ViewError> {
    if !channel.has_sinks() {
        return Ok(0);
    }
    let mut buf = Vec::with_capacity(msg.encoded_len().unwrap_or(0));
    msg.encode(&mut buf).map_err(|e| ViewError::Channel {
        topic: channel.topic().to_owned(),
        reason: format!("encoding a message: {e}"),
    })?;
    channel.log_with_meta(&buf, meta);
    Ok(1)
}

fn json_schema<T: schemars::JsonSchema>() -> Vec<u8> {
    serde_json::to_vec(&schemars::schema_for!(T)).unwrap_or_default()
}

impl Viewer {
    /// A viewer logging on `ctx`, for the bus keys under `prefix`.
    pub fn new(ctx: &Arc<Context>, prefix: &str) -> Result<Viewer, ViewError> {
        let watch = SinkWatch::default();
        let tf = raw_channel::<FrameTransforms>(ctx, "/tf")?;
        watch.add(Source::RobotState, &tf);
        let scene = raw_channel::<SceneUpdate>(ctx, "/scene")?;
        watch.add(Source::Truth, &scene);
        Ok(Viewer {
            ctx: ctx.clone(),
            cameras: HashMap::new(),
            watch,
            tf,
            scene,
            json: HashMap::new(),
            pixel_state: None,
            state_cameras: Vec::new(),
            prefix: prefix.to_owned(),
        })
    }

    /// Creates, before any message arrives, the channels of `cameras` and the JSON channels
    /// (all but the health ones, which are per service): a server advertises them to each
    /// client as it connects rather than while it is connected. (The Foxglove SDK 0.30 sends a
    /// channel's advertisement before it registers the channel for the client's
    /// subscriptions, so a client that subscribes at once to a channel advertised while it is
    /// connected can be refused `Unknown channel ID`; channels that exist before the client
    /// connects are registered before it can subscribe.)
    pub fn create_channels(&mut self, cameras: &[&str]) -> Result<(), ViewError> {
        for camera in cameras {
            self.camera(camera)?;
        }
        self.json_channel("/policy", "lfd.view.PolicyView", json_schema::<PolicyView>)?;
        self.json_channel("/pixel_state", PixelState::NAME, json_schema::<PixelState>)?;
        self.json_channel("/robot/state", RobotState::NAME, json_schema::<RobotState>)?;
        self.json_channel(
            "/episode",
            EpisodeStatus::NAME,
            json_schema::<EpisodeStatus>,
        )?;
        Ok(())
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

    /// What tells whether anyone watches the channels made from each source ([`SinkWatch`]).
    pub fn sink_watch(&self) -> SinkWatch {
        self.watch.clone()
    }

    fn camera(&mut self, name: &str) -> Result<&mut CameraChannels, ViewError> {
        if !self.cameras.contains_key(name) {
            let image = raw_channel::<RawImage>(&self.ctx, &format!("/camera/{name}/image"))?;
            self.watch.add(Source::Frames, &image);
            let annotations =
                raw_channel::<ImageAnnotations>(&self.ctx, &format!("/camera/{name}/annotations"))?;
            self.watch.add(Source::Detections, &annotations);
            self.cameras.insert(
                name.to_owned(),
                CameraChannels {
                    image,
                    annotations,
                    blobs: None,
                    annotated_ns: None,
                },
            );
        }
        Ok(self
            .cameras
            .get_mut(name)
            .expect("the camera's channels, just made"))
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
        let source = match topic {
            "/pixel_state" => Some(Source::Detections),
            "/robot/state" => Some(Source::RobotState),
            "/policy" => Some(Source::Policy),
            _ => None,
        };
        if let Some(source) = source {
            self.watch.add(source, &channel);
        }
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
                let cam = self.camera(&camera)?;
                if !cam.image.has_sinks() {
                    // Not even decoded: nobody watches this camera.
                    return Ok(Handled::Logged(0));
                }
                let frame: Frame = lfd_msg::decode(bytes).map_err(decode_err)?;
                log_encoded(&cam.image, &convert::raw_image(frame), meta)?
            }
            Route::Blobs(camera) => {
                let obs: BlobObservation = lfd_msg::decode(bytes).map_err(decode_err)?;
                let named = self.state_cameras.contains(&camera);
                let state = self.pixel_state.clone();
                let cam = self.camera(&camera)?;
                cam.blobs = Some(obs);
                match state {
                    Some(s) if named => annotate(cam, &camera, &s, meta)?,
                    _ => annotate_alone(cam, meta)?,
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
                    let cam = self.camera(&camera)?;
                    n += annotate(cam, &camera, &state, meta)?;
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
                let n = if self.tf.has_sinks() {
                    log_encoded(&self.tf, &convert::arm_transforms(&state), meta)?
                } else {
                    0
                };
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
                    log_encoded(&self.scene, &convert::scene_update(&truth), meta)?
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
) -> Result<usize, ViewError> {
    let Some(i) = state.cameras.iter().position(|c| c == camera) else {
        return Ok(0);
    };
    let pixels = &state.pixels[i];
    let Some(obs) = &cam.blobs else { return Ok(0) };
    let stamp = obs.header.stamp_ns;
    if pixels.frame_ns != stamp || cam.annotated_ns == Some(stamp) {
        return Ok(0);
    }
    cam.annotated_ns = Some(stamp);
    if !cam.annotations.has_sinks() {
        return Ok(0);
    }
    log_encoded(
        &cam.annotations,
        &convert::annotations(obs, Some(pixels)),
        meta,
    )
}

/// Annotates a detection of a camera no pixel state named so far (a tracker that publishes
/// none, or the first frames before the first state): status `none`. It does not count as the
/// frame's annotation: the state of the frame, if it comes, annotates it again with its status.
fn annotate_alone(cam: &mut CameraChannels, meta: PartialMetadata) -> Result<usize, ViewError> {
    let Some(obs) = &cam.blobs else { return Ok(0) };
    if !cam.annotations.has_sinks() {
        return Ok(0);
    }
    log_encoded(&cam.annotations, &convert::annotations(obs, None), meta)
}
