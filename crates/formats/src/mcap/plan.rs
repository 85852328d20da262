//! The plan of an episode MCAP: every message of the file as an [`Item`] (log time, stream,
//! sample), sorted before the first byte is written, and each message's CDR payload built from
//! its sample when its turn comes. What each topic says lives here; how the file is laid out
//! is the writer's.

use std::io::Cursor;
use std::path::Path;

use tracing::warn;

use super::{
    subtask_name, FRAME_BASE, FRAME_CAMERA_LEFT, FRAME_CAMERA_RIGHT, GRIPPER_JOINT_NAME,
    OVERLAY_MAX_GAP_S, STALENESS_LABELS, TOPIC_ACTION, TOPIC_EPISODE_GAZE, TOPIC_GAZE_RAW,
    TOPIC_GAZE_RAW_RIGHT, TOPIC_GRIPPER_RAW, TOPIC_IMAGE_LEFT, TOPIC_IMAGE_RIGHT,
    TOPIC_JOINT_STATES, TOPIC_OVERLAY_LEFT, TOPIC_OVERLAY_RIGHT, TOPIC_STALENESS, TOPIC_STATE,
    TOPIC_SUBTASK, TOPIC_TCP_POSE, UR_JOINT_NAMES,
};
use crate::ros2::msgs::{
    CircleAnnotation, Color, CompressedImage, Float64MultiArray, Header, ImageAnnotations,
    JointState, Point, Point2, PointStamped, Pose, PoseStamped, Quaternion, StringMsg, Time,
};
use crate::ros2::RosMessage;
use gazeline_base::error::{Error, IoContext, Result};
use gazeline_base::geometry::Quat;
use gazeline_session::config::DisplayedImage;
use gazeline_session::episode::{Episode, STATE_NAMES};
use gazeline_session::{ImageEncoding, Session};

/// The message streams, in the order that breaks log-time ties.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub(super) enum Kind {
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
pub(super) struct Item {
    pub(super) log_time_ns: u64,
    pub(super) kind: Kind,
    /// Index into the kind's stream (camera frames, robot rows, gaze samples, episode frames).
    idx: u32,
}

/// Everything decided before the first byte is written.
pub(super) struct Plan<'a> {
    session: &'a Session,
    episode: &'a Episode,
    pub(super) t_origin_s: f64,
    /// Which eye's image the normalized gaze refers to.
    pub(super) gaze_eye: DisplayedImage,
    /// The gripper stream comes from its own file (else it is the robot file's column).
    gripper_own_file: bool,
    pub(super) items: Vec<Item>,
}

impl<'a> Plan<'a> {
    pub(super) fn new(session: &'a Session, episode: &'a Episode) -> Result<Plan<'a>> {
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

    pub(super) fn always_present_kinds(&self) -> Vec<Kind> {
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

    pub(super) fn topic(&self, kind: Kind) -> &'static str {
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
    pub(super) fn payload(
        &self,
        item: &Item,
        overlay_dims: &mut Option<(u32, [u32; 2])>,
    ) -> Result<Vec<u8>> {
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
