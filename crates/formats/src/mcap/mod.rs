//! The full-rate episode log: `DATASET/episodes/<id>.mcap`, ROS 2 profile, `ros2msg` schemas,
//! CDR messages of standard types, so Foxglove, Rerun (`rerun file.mcap`) and ROS 2 tools open
//! it as it is.
//!
//! It holds every raw sample at its native rate next to the resampled episode streams:
//!
//! | topic | type | one message per |
//! |---|---|---|
//! | `/camera/left/image/compressed`, `/camera/right/image/compressed` | `sensor_msgs/msg/CompressedImage` | camera frame |
//! | `/camera/<eye>/gaze_overlay` | `foxglove_msgs/msg/ImageAnnotations` | frame of the eye the gaze is on |
//! | `/robot/joint_states` | `sensor_msgs/msg/JointState` | robot row |
//! | `/robot/tcp_pose` | `geometry_msgs/msg/PoseStamped` | robot row |
//! | `/robot/gripper_raw` | `std_msgs/msg/Float64MultiArray` | gripper row (own file only) |
//! | `/gaze/raw` | `geometry_msgs/msg/PointStamped` | eye-tracker sample (lost = NaN) |
//! | `/gaze/raw_right` | `geometry_msgs/msg/PointStamped` | sample of a per-eye tracker: the right eye in the right image |
//! | `/episode/state`, `/episode/action` | `sensor_msgs/msg/JointState` | episode frame |
//! | `/episode/gaze` | `geometry_msgs/msg/PointStamped` | episode frame |
//! | `/episode/subtask` | `std_msgs/msg/String` | episode frame |
//! | `/episode/staleness` | `std_msgs/msg/Float64MultiArray` | episode frame: camera_frame_age_s, camera_stale, state_age_s, state_stale (flags 0/1) |
//!
//! Clocks: every message has `log_time = publish_time = header.stamp` =
//! `t_session - t_origin_s`, where `t_origin_s` (written into the `episode` metadata) is 0
//! unless some sample is before session time 0, then the floor of the earliest one. Messages
//! are written in log-time order; ties go by topic (image before its overlay), then by sample.
//!
//! The file is byte-for-byte reproducible: single-threaded zstd, no wall-clock times, sorted maps.

pub mod check;
pub mod records;

use std::collections::BTreeMap;
use std::io::Cursor;
use std::path::{Path, PathBuf};

use mcap::records::{MessageHeader, Metadata};
use mcap::{Attachment, Compression, WriteOptions};
use serde::Serialize;
use tracing::warn;

use crate::mcap::records::{for_each_record, Visit};
use crate::ros2::msgs::{
    CircleAnnotation, Color, CompressedImage, Float64MultiArray, Header, ImageAnnotations,
    JointState, Point, Point2, PointStamped, Pose, PoseStamped, Quaternion, StringMsg, Time,
};
use crate::ros2::{RosMessage, MESSAGE_ENCODING, SCHEMA_ENCODING};
use gazeline_base::error::{Error, IoContext, Result};
use gazeline_base::fsutil::write_atomic;
use gazeline_base::geometry::Quat;
use gazeline_session::config::DisplayedImage;
use gazeline_session::episode::{Episode, STATE_NAMES};
use gazeline_session::{ImageEncoding, Session};

pub const TOPIC_IMAGE_LEFT: &str = "/camera/left/image/compressed";
pub const TOPIC_IMAGE_RIGHT: &str = "/camera/right/image/compressed";
pub const TOPIC_OVERLAY_LEFT: &str = "/camera/left/gaze_overlay";
pub const TOPIC_OVERLAY_RIGHT: &str = "/camera/right/gaze_overlay";
pub const TOPIC_JOINT_STATES: &str = "/robot/joint_states";
pub const TOPIC_TCP_POSE: &str = "/robot/tcp_pose";
pub const TOPIC_GRIPPER_RAW: &str = "/robot/gripper_raw";
pub const TOPIC_GAZE_RAW: &str = "/gaze/raw";
/// A per-eye tracker's right eye in the right image (Tobii Pro HMD, SRanipal).
pub const TOPIC_GAZE_RAW_RIGHT: &str = "/gaze/raw_right";
pub const TOPIC_STATE: &str = "/episode/state";
pub const TOPIC_ACTION: &str = "/episode/action";
pub const TOPIC_EPISODE_GAZE: &str = "/episode/gaze";
pub const TOPIC_SUBTASK: &str = "/episode/subtask";
pub const TOPIC_STALENESS: &str = "/episode/staleness";
/// The labels (`layout.dim[0].label`) of a [`TOPIC_STALENESS`] message.
pub const STALENESS_LABELS: &str = "camera_frame_age_s,camera_stale,state_age_s,state_stale";

pub use gazeline_session::robot::{GRIPPER_JOINT_NAME, UR_JOINT_NAMES};

/// Frame ids in `header.frame_id`.
pub const FRAME_BASE: &str = "base";
pub const FRAME_CAMERA_LEFT: &str = "camera_left";
pub const FRAME_CAMERA_RIGHT: &str = "camera_right";

/// The overlay draws the raw gaze sample nearest to an image only if it is at most this far
/// from the image's stamp (a blink leaves the image without a circle).
pub const OVERLAY_MAX_GAP_S: f64 = 0.1;

/// `offered_qos_profiles` of every channel, in the form rosbag2 (Humble) records from a
/// discovered publisher: reliable, volatile, history unknown, infinite durations.
pub const OFFERED_QOS_PROFILES: &str = "- history: 3
  depth: 0
  reliability: 1
  durability: 2
  deadline:
    sec: 2147483647
    nsec: 4294967295
  lifespan:
    sec: 2147483647
    nsec: 4294967295
  liveliness: 1
  liveliness_lease_duration:
    sec: 2147483647
    nsec: 4294967295
  avoid_ros_namespace_conventions: false";

pub use gazeline_session::SourceFile;

/// What the MCAP records about an episode beyond its samples.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeMeta {
    /// The side at ingest time (`None` in a sharded run, until `gazeline split`).
    pub split: Option<gazeline_session::Split>,
    pub source_files: Vec<SourceFile>,
    /// The session's `session.toml`, verbatim (becomes an attachment).
    pub session_toml: String,
    /// The session's `annotations.toml`, verbatim, when it has one (a second attachment).
    pub annotations_toml: Option<String>,
    pub gazeline_version: String,
}

impl EpisodeMeta {
    pub fn new(
        split: Option<gazeline_session::Split>,
        source_files: Vec<SourceFile>,
        session_toml: impl Into<String>,
    ) -> EpisodeMeta {
        EpisodeMeta {
            split,
            source_files,
            session_toml: session_toml.into(),
            annotations_toml: None,
            gazeline_version: env!("CARGO_PKG_VERSION").to_string(),
        }
    }

    /// The same, with the session's `annotations.toml` text attached for provenance.
    pub fn with_annotations(mut self, annotations_toml: Option<String>) -> EpisodeMeta {
        self.annotations_toml = annotations_toml;
        self
    }
}

/// Attachment names and media type of the session's text files.
pub const ATTACHMENT_SESSION_TOML: &str = "session.toml";
pub const ATTACHMENT_ANNOTATIONS_TOML: &str = "annotations.toml";
pub const MEDIA_TYPE_TOML: &str = "application/toml";
/// The metadata record with the episode's ids, labels and clocks.
pub const METADATA_EPISODE: &str = "episode";

/// What [`write_episode`] wrote, so ingest can report that every raw sample made it.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct McapWriteStats {
    /// Messages per topic (every topic of the file, zero counts included).
    pub messages_per_topic: BTreeMap<String, u64>,
    pub messages: u64,
    /// Session time of log time 0.
    pub t_origin_s: f64,
    /// First and last log time (ns), `None` for an empty file.
    pub log_time_range_ns: Option<(u64, u64)>,
    pub file_bytes: u64,
}

/// The message streams, in the order that breaks log-time ties.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Kind {
    ImageLeft,
    ImageRight,
    /// Right after the image it belongs to (same stamp).
    Overlay,
    JointStates,
    TcpPose,
    GripperRaw,
    GazeRaw,
    GazeRawRight,
    State,
    Action,
    EpisodeGaze,
    Subtask,
    Staleness,
}

/// One message to write, before its payload exists: sorting these is cheap even for hours of
/// 500 Hz robot rows, and image files are read only when their turn comes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
struct Item {
    log_time_ns: u64,
    kind: Kind,
    /// Index into the kind's stream (camera frames, robot rows, gaze samples, episode frames).
    idx: u32,
}

struct Channels {
    ids: BTreeMap<Kind, u16>,
    seq: BTreeMap<Kind, u32>,
}

/// Write `episode` and the raw streams of `session` to `path` (atomically).
pub fn write_episode(
    path: &Path,
    session: &Session,
    episode: &Episode,
    meta: &EpisodeMeta,
) -> Result<McapWriteStats> {
    let plan = Plan::new(session, episode)?;
    let mut stats = McapWriteStats {
        t_origin_s: plan.t_origin_s,
        ..Default::default()
    };
    write_atomic(path, |out| {
        let mcap_err = |e: mcap::McapError| Error::invalid(path, format!("writing MCAP: {e}"));
        let mut w = write_options("ros2", &format!("gazeline {}", env!("CARGO_PKG_VERSION")))
            .create(out)
            .map_err(mcap_err)?;

        for record in metadata_records(episode, meta, &plan) {
            w.write_metadata(&record).map_err(mcap_err)?;
        }
        let attachments = std::iter::once((ATTACHMENT_SESSION_TOML, &meta.session_toml)).chain(
            meta.annotations_toml
                .as_ref()
                .map(|text| (ATTACHMENT_ANNOTATIONS_TOML, text)),
        );
        for (name, text) in attachments {
            w.attach(&Attachment {
                log_time: 0,
                create_time: 0,
                name: name.into(),
                media_type: MEDIA_TYPE_TOML.into(),
                data: std::borrow::Cow::Borrowed(text.as_bytes()),
            })
            .map_err(mcap_err)?;
        }

        let mut channels = register_channels(&mut w, &plan).map_err(mcap_err)?;
        for (kind, _) in channels.ids.iter() {
            stats
                .messages_per_topic
                .insert(plan.topic(*kind).to_string(), 0);
        }
        let mut overlay_dims: Option<(u32, [u32; 2])> = None;
        for item in &plan.items {
            let payload = plan.payload(item, &mut overlay_dims)?;
            let (Some(&channel_id), Some(seq)) = (
                channels.ids.get(&item.kind),
                channels.seq.get_mut(&item.kind),
            ) else {
                unreachable!("every planned kind has a channel");
            };
            w.write_to_known_channel(
                &MessageHeader {
                    channel_id,
                    sequence: *seq,
                    log_time: item.log_time_ns,
                    publish_time: item.log_time_ns,
                },
                &payload,
            )
            .map_err(mcap_err)?;
            *seq += 1;
            *stats
                .messages_per_topic
                .entry(plan.topic(item.kind).to_string())
                .or_insert(0) += 1;
        }
        w.finish().map_err(mcap_err)?;
        Ok(())
    })?;
    stats.messages = plan.items.len() as u64;
    stats.log_time_range_ns = plan
        .items
        .first()
        .zip(plan.items.last())
        .map(|(a, b)| (a.log_time_ns, b.log_time_ns));
    stats.file_bytes = std::fs::metadata(path).at(path)?.len();
    Ok(stats)
}

/// The writer settings of every episode MCAP (shared by [`write_episode`] and [`relabel`], so
/// the two give the same bytes).
fn write_options(profile: &str, library: &str) -> WriteOptions {
    WriteOptions::new()
        .profile(profile)
        .library(library)
        .compression(Some(Compression::Zstd))
        // Multithreaded zstd output depends on the worker count, which defaults to the
        // machine's cores; 0 workers makes the bytes the same on every machine.
        .compression_threads(0)
        .chunk_size(Some(WriteOptions::DEFAULT_CHUNK_SIZE))
}

fn register_channels<W: std::io::Write + std::io::Seek>(
    w: &mut mcap::Writer<W>,
    plan: &Plan<'_>,
) -> mcap::McapResult<Channels> {
    let mut kinds: Vec<Kind> = plan.items.iter().map(|i| i.kind).collect();
    kinds.sort();
    kinds.dedup();
    // Streams that exist in the session get a channel even when they are empty (a stereo
    // camera with zero frames is worth seeing as such).
    for k in plan.always_present_kinds() {
        if !kinds.contains(&k) {
            kinds.push(k);
        }
    }
    kinds.sort();
    let mut schema_ids: BTreeMap<&'static str, u16> = BTreeMap::new();
    let mut ids = BTreeMap::new();
    let mut qos = BTreeMap::new();
    qos.insert(
        "offered_qos_profiles".to_string(),
        OFFERED_QOS_PROFILES.to_string(),
    );
    for kind in kinds {
        let (type_name, text) = schema_of(kind);
        let schema_id = match schema_ids.get(type_name) {
            Some(id) => *id,
            None => {
                let id = w.add_schema(type_name, SCHEMA_ENCODING, text.as_bytes())?;
                schema_ids.insert(type_name, id);
                id
            }
        };
        let channel_id = w.add_channel(schema_id, plan.topic(kind), MESSAGE_ENCODING, &qos)?;
        ids.insert(kind, channel_id);
    }
    let seq = ids.keys().map(|k| (*k, 0u32)).collect();
    Ok(Channels { ids, seq })
}

fn schema_of(kind: Kind) -> (&'static str, String) {
    fn s<T: RosMessage>() -> (&'static str, String) {
        (T::TYPE_NAME, T::schema_text())
    }
    match kind {
        Kind::ImageLeft | Kind::ImageRight => s::<CompressedImage>(),
        Kind::Overlay => s::<ImageAnnotations>(),
        Kind::JointStates | Kind::State | Kind::Action => s::<JointState>(),
        Kind::TcpPose => s::<PoseStamped>(),
        Kind::GripperRaw | Kind::Staleness => s::<Float64MultiArray>(),
        Kind::GazeRaw | Kind::GazeRawRight | Kind::EpisodeGaze => s::<PointStamped>(),
        Kind::Subtask => s::<StringMsg>(),
    }
}

/// Everything decided before the first byte is written.
struct Plan<'a> {
    session: &'a Session,
    episode: &'a Episode,
    t_origin_s: f64,
    /// Which eye's image the normalized gaze refers to.
    gaze_eye: DisplayedImage,
    /// The gripper stream comes from its own file (else it is the robot file's column).
    gripper_own_file: bool,
    items: Vec<Item>,
}

impl<'a> Plan<'a> {
    fn new(session: &'a Session, episode: &'a Episode) -> Result<Plan<'a>> {
        let camera_clock = session.config.camera.clock;
        let t_right = |f: &gazeline_session::CameraFrame| {
            camera_clock.session_from_device(f.t_right_device_s)
        };
        let mut times: Vec<(f64, &'static str)> = Vec::new();
        for f in &session.camera.frames {
            times.push((f.t_session_s, "camera frame"));
            times.push((t_right(f), "camera frame (right)"));
        }
        times.extend(
            session
                .gaze
                .samples
                .iter()
                .map(|s| (s.t_session_s, "gaze sample")),
        );
        times.extend(
            session
                .robot
                .samples
                .iter()
                .map(|s| (s.t_session_s, "robot row")),
        );
        times.extend(
            session
                .gripper
                .samples
                .iter()
                .map(|s| (s.t_session_s, "gripper row")),
        );
        times.extend(
            episode
                .frames
                .iter()
                .map(|f| (f.t_session_s, "episode frame")),
        );
        if let Some((t, what)) = times.iter().find(|(t, _)| !t.is_finite()) {
            return Err(Error::invalid(
                &session.dir,
                format!("a {what} has session time {t}; MCAP log times must be finite"),
            ));
        }
        let earliest = times.iter().map(|(t, _)| *t).fold(f64::INFINITY, f64::min);
        let t_origin_s = if earliest < 0.0 {
            earliest.floor()
        } else {
            0.0
        };
        let ns = |t: f64| ns_since(t, t_origin_s);

        let mut items = Vec::with_capacity(times.len() + 4 * episode.frames.len());
        let idx = |i: usize| u32::try_from(i).unwrap_or(u32::MAX);
        let gaze_eye = session.config.gaze.displayed_image;
        for (i, f) in session.camera.frames.iter().enumerate() {
            let (t_l, t_r) = (ns(f.t_session_s), ns(t_right(f)));
            items.push(Item {
                log_time_ns: t_l,
                kind: Kind::ImageLeft,
                idx: idx(i),
            });
            items.push(Item {
                log_time_ns: t_r,
                kind: Kind::ImageRight,
                idx: idx(i),
            });
            let t_overlay = match gaze_eye {
                DisplayedImage::Left => t_l,
                DisplayedImage::Right => t_r,
            };
            items.push(Item {
                log_time_ns: t_overlay,
                kind: Kind::Overlay,
                idx: idx(i),
            });
        }
        for (i, s) in session.robot.samples.iter().enumerate() {
            let t = ns(s.t_session_s);
            items.push(Item {
                log_time_ns: t,
                kind: Kind::JointStates,
                idx: idx(i),
            });
            items.push(Item {
                log_time_ns: t,
                kind: Kind::TcpPose,
                idx: idx(i),
            });
        }
        let gripper_own_file = session.config.robot.gripper.file.is_some();
        if gripper_own_file {
            for (i, s) in session.gripper.samples.iter().enumerate() {
                items.push(Item {
                    log_time_ns: ns(s.t_session_s),
                    kind: Kind::GripperRaw,
                    idx: idx(i),
                });
            }
        }
        for (i, s) in session.gaze.samples.iter().enumerate() {
            items.push(Item {
                log_time_ns: ns(s.t_session_s),
                kind: Kind::GazeRaw,
                idx: idx(i),
            });
            if session.gaze.per_eye {
                items.push(Item {
                    log_time_ns: ns(s.t_session_s),
                    kind: Kind::GazeRawRight,
                    idx: idx(i),
                });
            }
        }
        for (i, f) in episode.frames.iter().enumerate() {
            let t = ns(f.t_session_s);
            for kind in [
                Kind::State,
                Kind::Action,
                Kind::EpisodeGaze,
                Kind::Subtask,
                Kind::Staleness,
            ] {
                items.push(Item {
                    log_time_ns: t,
                    kind,
                    idx: idx(i),
                });
            }
        }
        items.sort_unstable();
        Ok(Plan {
            session,
            episode,
            t_origin_s,
            gaze_eye,
            gripper_own_file,
            items,
        })
    }

    fn always_present_kinds(&self) -> Vec<Kind> {
        let mut kinds = vec![
            Kind::ImageLeft,
            Kind::ImageRight,
            Kind::Overlay,
            Kind::JointStates,
            Kind::TcpPose,
            Kind::GazeRaw,
            Kind::State,
            Kind::Action,
            Kind::EpisodeGaze,
            Kind::Subtask,
            Kind::Staleness,
        ];
        if self.gripper_own_file {
            kinds.push(Kind::GripperRaw);
        }
        if self.session.gaze.per_eye {
            kinds.push(Kind::GazeRawRight);
        }
        kinds
    }

    fn topic(&self, kind: Kind) -> &'static str {
        match kind {
            Kind::ImageLeft => TOPIC_IMAGE_LEFT,
            Kind::ImageRight => TOPIC_IMAGE_RIGHT,
            Kind::Overlay => match self.gaze_eye {
                DisplayedImage::Left => TOPIC_OVERLAY_LEFT,
                DisplayedImage::Right => TOPIC_OVERLAY_RIGHT,
            },
            Kind::JointStates => TOPIC_JOINT_STATES,
            Kind::TcpPose => TOPIC_TCP_POSE,
            Kind::GripperRaw => TOPIC_GRIPPER_RAW,
            Kind::GazeRaw => TOPIC_GAZE_RAW,
            Kind::GazeRawRight => TOPIC_GAZE_RAW_RIGHT,
            Kind::State => TOPIC_STATE,
            Kind::Action => TOPIC_ACTION,
            Kind::EpisodeGaze => TOPIC_EPISODE_GAZE,
            Kind::Subtask => TOPIC_SUBTASK,
            Kind::Staleness => TOPIC_STALENESS,
        }
    }

    fn gaze_frame_id(&self) -> &'static str {
        match self.gaze_eye {
            DisplayedImage::Left => FRAME_CAMERA_LEFT,
            DisplayedImage::Right => FRAME_CAMERA_RIGHT,
        }
    }

    fn header(&self, item: &Item, frame_id: &str) -> Header {
        Header::new(Time::from_ns(item.log_time_ns), frame_id)
    }

    /// The CDR payload of one planned message. `overlay_dims` carries the pixel size of the
    /// last image of the gaze's eye to its overlay, which sorts right after it.
    fn payload(&self, item: &Item, overlay_dims: &mut Option<(u32, [u32; 2])>) -> Result<Vec<u8>> {
        let i = item.idx as usize;
        let s = self.session;
        let e = self.episode;
        Ok(match item.kind {
            Kind::ImageLeft | Kind::ImageRight => self.image(item, overlay_dims)?.encode(),
            Kind::Overlay => {
                let dims = match overlay_dims {
                    Some((idx, dims)) if *idx == item.idx => *dims,
                    _ => [e.width_px, e.height_px],
                };
                self.overlay(item, dims).encode()
            }
            Kind::JointStates => self.joint_states(item).encode(),
            Kind::TcpPose => self.tcp_pose(item).encode(),
            Kind::GripperRaw => {
                let g = planned(&s.gripper.samples, i);
                let closure = s.config.robot.gripper.closure(g.raw);
                Float64MultiArray::vector("gripper_raw,gripper_closure", vec![g.raw, closure])
                    .encode()
            }
            Kind::GazeRaw => self.gaze_raw(item).encode(),
            Kind::GazeRawRight => self.gaze_raw_right(item).encode(),
            Kind::State | Kind::Action => self.state_or_action(item).encode(),
            Kind::EpisodeGaze => {
                let f = planned(&e.frames, i);
                let [x, y] = f
                    .gaze_left_px
                    .map(|p| [p[0] as f64, p[1] as f64])
                    .unwrap_or([f64::NAN, f64::NAN]);
                PointStamped {
                    header: self.header(item, FRAME_CAMERA_LEFT),
                    point: Point { x, y, z: 0.0 },
                }
                .encode()
            }
            Kind::Subtask => {
                let f = planned(&e.frames, i);
                StringMsg {
                    data: subtask_name(e, f.subtask_index),
                }
                .encode()
            }
            Kind::Staleness => {
                let f = planned(&e.frames, i);
                let flag = |b: bool| if b { 1.0 } else { 0.0 };
                Float64MultiArray::vector(
                    STALENESS_LABELS,
                    vec![
                        f.camera_frame_age_s,
                        flag(f.camera_stale),
                        f.state_age_s,
                        flag(f.state_stale),
                    ],
                )
                .encode()
            }
        })
    }

    /// A camera image as recorded; for the gaze's eye its pixel size goes to the overlay.
    fn image(
        &self,
        item: &Item,
        overlay_dims: &mut Option<(u32, [u32; 2])>,
    ) -> Result<CompressedImage> {
        let f = planned(&self.session.camera.frames, item.idx as usize);
        let (path, frame_id, eye) = if item.kind == Kind::ImageLeft {
            (&f.left_path, FRAME_CAMERA_LEFT, DisplayedImage::Left)
        } else {
            (&f.right_path, FRAME_CAMERA_RIGHT, DisplayedImage::Right)
        };
        let data = std::fs::read(path).at(path)?;
        // The raw log keeps the bytes as recorded, even a frame that is not an image
        // (the grid takes the next nearest frame instead; the sync report names it).
        let format = ImageEncoding::sniff(&data).map_or("unknown", |f| f.as_str());
        if eye == self.gaze_eye {
            *overlay_dims = Some((item.idx, image_dims(path, &data, self.episode)));
        }
        Ok(CompressedImage {
            header: self.header(item, frame_id),
            format: format.to_string(),
            data,
        })
    }

    /// A robot row's joints (when the file has them) and gripper closure (when known).
    fn joint_states(&self, item: &Item) -> JointState {
        let r = planned(&self.session.robot.samples, item.idx as usize);
        let mut name: Vec<String> = Vec::new();
        let mut position = Vec::new();
        if let Some(q) = r.joints_rad {
            name.extend(UR_JOINT_NAMES.iter().map(|n| n.to_string()));
            position.extend_from_slice(&q);
        }
        if let Some(closure) = self.gripper_closure_at(r.gripper_raw, r.t_session_s) {
            name.push(GRIPPER_JOINT_NAME.to_string());
            position.push(closure);
        }
        JointState {
            header: self.header(item, FRAME_BASE),
            name,
            position,
            velocity: vec![],
            effort: vec![],
        }
    }

    /// A robot row's TCP pose in the base frame, rotation as a quaternion.
    fn tcp_pose(&self, item: &Item) -> PoseStamped {
        let r = planned(&self.session.robot.samples, item.idx as usize);
        let [x, y, z] = r.tcp_in_base_m;
        let [qx, qy, qz, qw] = Quat::from_rotvec(r.tcp_rotvec_rad).0;
        PoseStamped {
            header: self.header(item, FRAME_BASE),
            pose: Pose {
                position: Point { x, y, z },
                orientation: Quaternion {
                    x: qx,
                    y: qy,
                    z: qz,
                    w: qw,
                },
            },
        }
    }

    /// An eye-tracker sample in pixels of the stored image (NaN for a lost sample).
    fn gaze_raw(&self, item: &Item) -> PointStamped {
        let e = self.episode;
        let g = planned(&self.session.gaze.samples, item.idx as usize);
        let [x, y] = match g.point {
            Some(p) => [
                p.in_norm[0] * e.width_px as f64,
                p.in_norm[1] * e.height_px as f64,
            ],
            None => [f64::NAN, f64::NAN],
        };
        PointStamped {
            header: self.header(item, self.gaze_frame_id()),
            point: Point { x, y, z: 0.0 },
        }
    }

    /// A per-eye tracker's right eye, in pixels of the right image (NaN when it was lost).
    fn gaze_raw_right(&self, item: &Item) -> PointStamped {
        let e = self.episode;
        let g = planned(&self.session.gaze.samples, item.idx as usize);
        let [x, y] = match g.point_right {
            Some(p) => [p[0] * e.width_px as f64, p[1] * e.height_px as f64],
            None => [f64::NAN, f64::NAN],
        };
        PointStamped {
            header: self.header(item, FRAME_CAMERA_RIGHT),
            point: Point { x, y, z: 0.0 },
        }
    }

    /// An episode frame's state or action vector, named like the frame table's.
    fn state_or_action(&self, item: &Item) -> JointState {
        let f = planned(&self.episode.frames, item.idx as usize);
        let v = if item.kind == Kind::State {
            &f.state
        } else {
            &f.action
        };
        JointState {
            header: self.header(item, FRAME_BASE),
            name: STATE_NAMES.iter().map(|n| n.to_string()).collect(),
            position: v.iter().map(|x| *x as f64).collect(),
            velocity: vec![],
            effort: vec![],
        }
    }

    /// Closure in [0, 1]: the robot row's own gripper column, else the last gripper row at or
    /// before `t_session_s` (the first one before the gripper's first row); `None` without any.
    fn gripper_closure_at(&self, own_raw: Option<f64>, t_session_s: f64) -> Option<f64> {
        let cfg = &self.session.config.robot.gripper;
        if let Some(raw) = own_raw {
            return Some(cfg.closure(raw));
        }
        let g = &self.session.gripper.samples;
        let after = g.partition_point(|s| s.t_session_s <= t_session_s);
        let sample = g.get(after.saturating_sub(1))?;
        Some(cfg.closure(sample.raw))
    }

    /// The gaze circle drawn over camera frame `item.idx` of the gaze's eye, in pixels of that
    /// image (`dims`), stamped exactly like it.
    fn overlay(&self, item: &Item, dims: [u32; 2]) -> ImageAnnotations {
        let stamp = Time::from_ns(item.log_time_ns);
        let samples = &self.session.gaze.samples;
        let t_image = self
            .session
            .camera
            .frames
            .get(item.idx as usize)
            .map(|f| match self.gaze_eye {
                DisplayedImage::Left => f.t_session_s,
                DisplayedImage::Right => self
                    .session
                    .config
                    .camera
                    .clock
                    .session_from_device(f.t_right_device_s),
            })
            .unwrap_or(f64::NAN);
        let after = samples.partition_point(|s| s.t_session_s < t_image);
        let nearest = [after.checked_sub(1), Some(after)]
            .into_iter()
            .flatten()
            .filter_map(|k| samples.get(k))
            .min_by(|a, b| {
                (a.t_session_s - t_image)
                    .abs()
                    .total_cmp(&(b.t_session_s - t_image).abs())
            })
            .filter(|s| (s.t_session_s - t_image).abs() <= OVERLAY_MAX_GAP_S);
        let circles = nearest
            .and_then(|s| s.point)
            .map(|p| {
                let diameter = (dims[0].max(dims[1]) as f64 / 16.0).max(6.0);
                CircleAnnotation {
                    timestamp: stamp,
                    position: Point2 {
                        x: p.in_norm[0] * dims[0] as f64,
                        y: p.in_norm[1] * dims[1] as f64,
                    },
                    diameter,
                    thickness: (diameter / 6.0).max(1.0),
                    fill_color: Color {
                        r: 1.0,
                        g: 0.2,
                        b: 0.2,
                        a: 0.25,
                    },
                    outline_color: Color {
                        r: 1.0,
                        g: 0.2,
                        b: 0.2,
                        a: 1.0,
                    },
                    metadata: vec![],
                }
            })
            .into_iter()
            .collect();
        ImageAnnotations {
            timestamp: stamp,
            circles,
            points: vec![],
            texts: vec![],
            metadata: vec![],
        }
    }
}

/// The sample behind a planned item; the plan was built from these very streams, so a miss is
/// a bug in gazeline.
fn planned<T>(stream: &[T], i: usize) -> &T {
    stream
        .get(i)
        .unwrap_or_else(|| unreachable!("planned index {i} is in its stream"))
}

fn subtask_name(e: &Episode, index: Option<u8>) -> String {
    match index {
        Some(k) => e
            .subtask_names
            .get(k as usize)
            .cloned()
            .unwrap_or_else(|| format!("subtask_{k}")),
        None => String::new(),
    }
}

/// Pixel size of an encoded image from its header; the episode's stored size if unreadable.
fn image_dims(path: &Path, data: &[u8], e: &Episode) -> [u32; 2] {
    let dims = image::ImageReader::new(Cursor::new(data))
        .with_guessed_format()
        .ok()
        .and_then(|r| r.into_dimensions().ok());
    match dims {
        Some((w, h)) => [w, h],
        None => {
            warn!(
                "{}: image header unreadable; gaze overlay assumes {}x{} px",
                path.display(),
                e.width_px,
                e.height_px
            );
            [e.width_px, e.height_px]
        }
    }
}

/// `t_session_s - t_origin_s` in integer nanoseconds (never negative by construction).
fn ns_since(t_session_s: f64, t_origin_s: f64) -> u64 {
    ((t_session_s - t_origin_s) * 1e9).round().max(0.0) as u64
}

fn metadata_records(episode: &Episode, meta: &EpisodeMeta, plan: &Plan<'_>) -> Vec<Metadata> {
    let mut ep = BTreeMap::new();
    let mut put = |k: &str, v: String| {
        ep.insert(k.to_string(), v);
    };
    put("id", episode.id.clone());
    put("session_id", episode.session_id.clone());
    put("task", episode.task.clone());
    if let Some(instr) = &episode.instruction {
        put("instruction", instr.clone());
    }
    put("fps", episode.fps.to_string());
    put("frames", episode.frames.len().to_string());
    put("width_px", episode.width_px.to_string());
    put("height_px", episode.height_px.to_string());
    put(
        "image_encoding",
        episode.image_encoding.as_str().to_string(),
    );
    put("t0_session_s", fmt_f64(episode.t0_session_s));
    put("t_origin_s", fmt_f64(plan.t_origin_s));
    put(
        "gaze_image",
        match plan.gaze_eye {
            DisplayedImage::Left => "left",
            DisplayedImage::Right => "right",
        }
        .to_string(),
    );
    put(
        "last_action_is_pad",
        episode
            .frames
            .last()
            .map(|f| f.action_is_pad)
            .unwrap_or(false)
            .to_string(),
    );
    put("gazeline_version", meta.gazeline_version.clone());
    put_labels(&mut ep, episode, meta.split);

    let hashes = meta
        .source_files
        .iter()
        .map(|f| (f.path.clone(), f.sha256.clone()))
        .collect();
    let sizes = meta
        .source_files
        .iter()
        .map(|f| (f.path.clone(), f.bytes.to_string()))
        .collect();
    vec![
        Metadata {
            name: METADATA_EPISODE.into(),
            metadata: ep,
        },
        Metadata {
            name: "source_files".into(),
            metadata: hashes,
        },
        Metadata {
            name: "source_file_sizes".into(),
            metadata: sizes,
        },
    ]
}

/// The keys of the `episode` record that segmentation and the split decide (the only ones
/// [`relabel`] changes).
fn put_labels(
    ep: &mut BTreeMap<String, String>,
    episode: &Episode,
    split: Option<gazeline_session::Split>,
) {
    ep.insert(
        "split".into(),
        split.map(|s| s.as_str()).unwrap_or("").to_string(),
    );
    ep.insert("subtask_names".into(), json(&episode.subtask_names));
    ep.insert("subtasks".into(), json(&episode.subtasks));
}

/// Shortest text that parses back to the same f64 (Rust's `Display` for floats).
fn fmt_f64(x: f64) -> String {
    format!("{x}")
}

/// A metadata value that is JSON (lists of names and boundaries serialize infallibly).
fn json<T: Serialize + ?Sized>(v: &T) -> String {
    serde_json::to_string(v).unwrap_or_else(|e| format!("\"<unserializable: {e}>\""))
}

/// Where the episode MCAP of `episode_id` goes inside a dataset folder.
pub fn episode_path(dataset_dir: &Path, episode_id: &str) -> PathBuf {
    dataset_dir
        .join(crate::dataset::EPISODES_DIR)
        .join(format!("{episode_id}.mcap"))
}

/// Rewrite the episode MCAP at `path` (atomically) so that its `/episode/subtask` messages and
/// the `split`, `subtask_names` and `subtasks` of its `episode` metadata follow `episode` and
/// `split`; every other record stays as it is (header, schemas and channels with their ids and
/// metadata, every other message with its times and sequence number, the other metadata, the
/// attachments).
///
/// The file is streamed (one chunk in memory at a time) and written with the same writer
/// settings, in the same record order, as [`write_episode`]; so the result is byte-identical
/// to what `write_episode` writes for the same session with these labels (as long as the same
/// gazeline version wrote the original: the header's `library` is kept as it is).
///
/// `episode` must be the episode the file was written from: the frame count and id must match,
/// and subtask message `k` (its sequence number) gets the label of frame `k`.
pub fn relabel(
    path: &Path,
    episode: &Episode,
    split: Option<gazeline_session::Split>,
) -> Result<McapWriteStats> {
    use mcap::records::Record;

    let mut stats = McapWriteStats::default();
    write_atomic(path, |out| {
        // The writer starts at the header record and takes the output with it.
        let mut out = Some(out);
        let mut writer = None;
        let mut copy = RelabelCopy {
            path,
            episode,
            split,
            topics: BTreeMap::new(),
            subtask_messages: 0,
            episode_records: 0,
            in_summary: false,
            stats: &mut stats,
        };
        for_each_record(path, |record| {
            if copy.in_summary {
                // Repeated schemas and channels, statistics, indexes: the writer makes its own.
                return Ok(());
            }
            if let Record::Header(h) = &record {
                let Some(out) = out.take() else {
                    return Err(Error::invalid(path, "a second MCAP header record"));
                };
                writer = Some(
                    write_options(&h.profile, &h.library)
                        .create(out)
                        .map_err(|e| relabel_error(path, e))?,
                );
                return Ok(());
            }
            let Some(w) = writer.as_mut() else {
                return Err(Error::invalid(path, "records before the MCAP header"));
            };
            copy.record(w, record)
        })?;
        copy.check_counts()?;
        let Some(mut w) = writer else {
            return Err(Error::invalid(path, "no MCAP header record"));
        };
        w.finish().map_err(|e| relabel_error(path, e))?;
        Ok(())
    })?;
    stats.file_bytes = std::fs::metadata(path).at(path)?.len();
    Ok(stats)
}

/// A writer error while relabelling, naming the file.
fn relabel_error(path: &Path, e: mcap::McapError) -> Error {
    Error::invalid(path, format!("relabelling MCAP: {e}"))
}

/// What [`relabel`] keeps while the records after the header stream through its writer.
struct RelabelCopy<'a> {
    path: &'a Path,
    episode: &'a Episode,
    split: Option<gazeline_session::Split>,
    /// Channel id to topic, for the messages.
    topics: BTreeMap<u16, String>,
    subtask_messages: usize,
    episode_records: usize,
    /// Past the data end: the rest is the summary, which the writer makes itself.
    in_summary: bool,
    stats: &'a mut McapWriteStats,
}

impl RelabelCopy<'_> {
    /// Copy one record to `w`: the `episode` metadata with the new labels, every other
    /// record as it is (the writer makes its own chunk framing and indexes).
    fn record<W: std::io::Write + std::io::Seek>(
        &mut self,
        w: &mut mcap::Writer<W>,
        record: mcap::records::Record<'_>,
    ) -> Result<()> {
        use mcap::records::Record;
        let path = self.path;
        let mcap_err = |e| relabel_error(path, e);
        match record {
            Record::Metadata(mut m) => {
                if m.name == METADATA_EPISODE {
                    self.episode_records += 1;
                    check_same_episode(path, &m.metadata, self.episode)?;
                    put_labels(&mut m.metadata, self.episode, self.split);
                    if let Some(t) = m.metadata.get("t_origin_s") {
                        self.stats.t_origin_s = t.parse().unwrap_or(0.0);
                    }
                }
                w.write_metadata(&m).map_err(mcap_err)?;
            }
            Record::Attachment { header, data, .. } => {
                w.attach(&Attachment {
                    log_time: header.log_time,
                    create_time: header.create_time,
                    name: header.name,
                    media_type: header.media_type,
                    data,
                })
                .map_err(mcap_err)?;
            }
            Record::Schema { header, data } => {
                w.add_schema_with_id(header.id, &header.name, &header.encoding, &data)
                    .map_err(mcap_err)?;
            }
            Record::Channel(c) => {
                w.add_channel_with_id(
                    c.id,
                    c.schema_id,
                    &c.topic,
                    &c.message_encoding,
                    &c.metadata,
                )
                .map_err(mcap_err)?;
                self.stats
                    .messages_per_topic
                    .entry(c.topic.clone())
                    .or_insert(0);
                self.topics.insert(c.id, c.topic);
            }
            Record::Message { header, data } => self.message(w, &header, &data)?,
            Record::DataEnd(_) => self.in_summary = true,
            // Chunk framing, message indexes: the writer makes its own.
            _ => {}
        }
        Ok(())
    }

    /// Copy one message: a subtask message gets the label of the frame its sequence number
    /// names, every other message keeps its bytes.
    fn message<W: std::io::Write + std::io::Seek>(
        &mut self,
        w: &mut mcap::Writer<W>,
        header: &MessageHeader,
        data: &[u8],
    ) -> Result<()> {
        let (path, episode) = (self.path, self.episode);
        let mcap_err = |e| relabel_error(path, e);
        let topic = self.topics.get(&header.channel_id).ok_or_else(|| {
            Error::invalid(
                path,
                format!(
                    "message {} refers to unknown channel {}",
                    header.sequence, header.channel_id
                ),
            )
        })?;
        if topic == TOPIC_SUBTASK {
            let frame = episode
                .frames
                .get(header.sequence as usize)
                .ok_or_else(|| {
                    Error::invalid(
                        path,
                        format!(
                            "{TOPIC_SUBTASK} message {} has no frame in episode {:?} ({} frames)",
                            header.sequence,
                            episode.id,
                            episode.frames.len()
                        ),
                    )
                })?;
            let payload = StringMsg {
                data: subtask_name(episode, frame.subtask_index),
            }
            .encode();
            w.write_to_known_channel(header, &payload)
                .map_err(mcap_err)?;
            self.subtask_messages += 1;
        } else {
            w.write_to_known_channel(header, data).map_err(mcap_err)?;
        }
        let stats = &mut *self.stats;
        *stats.messages_per_topic.entry(topic.clone()).or_insert(0) += 1;
        stats.messages += 1;
        let t = header.log_time;
        stats.log_time_range_ns = Some(match stats.log_time_range_ns {
            None => (t, t),
            Some((a, b)) => (a.min(t), b.max(t)),
        });
        Ok(())
    }

    /// The file held exactly one `episode` record and one subtask message per frame.
    fn check_counts(&self) -> Result<()> {
        let (path, episode) = (self.path, self.episode);
        if self.episode_records != 1 {
            return Err(Error::invalid(
                path,
                format!(
                    "expected one `{METADATA_EPISODE}` metadata record, found {}",
                    self.episode_records
                ),
            ));
        }
        if self.subtask_messages != episode.frames.len() {
            return Err(Error::invalid(
                path,
                format!(
                    "{} {TOPIC_SUBTASK} messages for the {} frames of episode {:?}",
                    self.subtask_messages,
                    episode.frames.len(),
                    episode.id
                ),
            ));
        }
        Ok(())
    }
}

/// The `episode` record must describe `episode` (a relabel with another episode's frames
/// would silently mislabel the file).
fn check_same_episode(
    path: &Path,
    recorded: &BTreeMap<String, String>,
    episode: &Episode,
) -> Result<()> {
    let frames = episode.frames.len().to_string();
    for (key, expected) in [("id", &episode.id), ("frames", &frames)] {
        let found = recorded.get(key).map(String::as_str).unwrap_or("");
        if found != expected.as_str() {
            return Err(Error::invalid(
                path,
                format!("`{METADATA_EPISODE}` metadata `{key}` is {found:?}, expected {expected:?} (the episode being relabelled)"),
            ));
        }
    }
    Ok(())
}

/// The `episode` metadata record of an episode MCAP, reading only the records before the first
/// chunk's content (metadata and attachments come first in files [`write_episode`] writes; a
/// file from elsewhere is read on until the record turns up).
pub fn read_episode_metadata(path: &Path) -> Result<BTreeMap<String, String>> {
    use mcap::records::Record;
    let mut found = None;
    for_each_record(path, |record| {
        if found.is_none() {
            if let Record::Metadata(m) = record {
                if m.name == METADATA_EPISODE {
                    found = Some(m.metadata);
                }
            }
        }
        Ok(if found.is_some() {
            Visit::Stop
        } else {
            Visit::Continue
        })
    })?;
    found.ok_or_else(|| {
        Error::invalid(
            path,
            format!(
                "no `{METADATA_EPISODE}` metadata record (not an episode MCAP written by gazeline)"
            ),
        )
    })
}
