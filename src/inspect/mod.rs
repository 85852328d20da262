//! `inspect`: what is in a session folder or a device file, in one screen (or as JSON).
//!
//! Every stream gets the same summary: how many samples, at which rate and jitter, over which
//! time span (device clock and, in a session, session time), the gaps, and what was dropped and
//! why. The format is found from the content ([`gazeline_readers::detect`]).

use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};

use serde::Serialize;

pub mod artifacts;
pub mod export;
pub mod outputs;

use gazeline_base::clock::ClockMap;
use gazeline_base::error::Result;
use gazeline_readers::{camera, gaze_csv, gripper_csv, rtde, tobii_g3, DetectedFormat};
use gazeline_session::{
    CameraStream, DropReason, FkCheck, GazeStream, GripperStream, ImageEncoding, RobotStream,
    RobotTime, Session, StreamReport, TcpFrom,
};

/// An interval longer than this many median intervals is a gap.
pub const GAP_FACTOR: f64 = 1.5;
/// Streams that start later or end earlier than the video by more than this are reported.
pub const SPAN_TOLERANCE_S: f64 = 0.5;
/// Gaze validity below this fraction is reported as a problem.
pub const LOW_VALIDITY: f64 = 0.8;

/// SRanipal and Tobii HMD directions need intrinsics to become points; a lone file is inspected with a
/// 90-degree square view (validity and rate do not depend on it).
const LONE_FILE_INTRINSICS: gazeline_base::geometry::Pinhole = gazeline_base::geometry::Pinhole {
    width_px: 1000,
    height_px: 1000,
    fx_px: 500.0,
    fy_px: 500.0,
    cx_px: 500.0,
    cy_px: 500.0,
};

/// What `inspect` found; one variant per kind of input.
///
/// Extension point: MCAP episodes, dataset folders, exports and models add their own variant
/// (and a `Display` arm) here; [`inspect`] dispatches on [`DetectedFormat`].
#[derive(Debug, Clone, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
#[allow(clippy::large_enum_variant)] // one report per command: its size does not matter
pub enum InspectReport {
    /// A session folder: all its streams and the problems between them.
    Session(SessionInspect),
    /// A single device file.
    Stream(StreamInspect),
    /// A single image file.
    Image(ImageInspect),
    /// An MCAP file (a gazeline episode or any other).
    Mcap(outputs::McapInspect),
    /// A gazeline dataset folder.
    Dataset(outputs::DatasetInspect),
    /// An export folder: training shards or a LeRobot dataset.
    Export(export::ExportInspect),
    /// A model folder written by `gazeline train`.
    Model(artifacts::ModelInspect),
    /// A Rerun recording written by `gazeline analyze`.
    Rrd(artifacts::RrdInspect),
    /// A rosbag2 folder: its files and topics.
    Ros2Bag(BagInspect),
    /// An HDF5 episode: its datasets, and the gaze and arm streams at the dataset's rate.
    Hdf5(Hdf5Inspect),
    /// An XDF recording: its streams, each on the recorder's clock.
    Xdf(XdfInspect),
}

/// An XDF file: every stream with its samples and clock, and the damage found.
#[derive(Debug, Clone, Serialize)]
pub struct XdfInspect {
    pub path: PathBuf,
    pub streams: Vec<gazeline_readers::xdf::StreamSummary>,
    pub problems: Vec<String>,
}

#[derive(Debug, Clone, Serialize)]
pub struct Hdf5Inspect {
    pub path: PathBuf,
    pub summary: gazeline_readers::hdf5_episode::EpisodeSummary,
    /// The row rate assumed (the file has no timestamps).
    pub rate_hz: f64,
    /// Gaze (both eyes, each in its own image), then the left and the right arm where present.
    pub streams: Vec<StreamInspect>,
}

/// A ROS 2 bag folder: the files `metadata.yaml` lists and every topic over all of them.
#[derive(Debug, Clone, Serialize)]
pub struct BagInspect {
    pub path: PathBuf,
    pub files: Vec<PathBuf>,
    /// (topic, type, messages).
    pub topics: Vec<(String, String, u64)>,
}

#[derive(Debug, Clone, Serialize)]
pub struct SessionInspect {
    pub path: PathBuf,
    pub session_id: String,
    pub task: String,
    /// The annotations file that was read, if any.
    pub annotations: Option<PathBuf>,
    /// camera, gaze, robot, gripper.
    pub streams: Vec<StreamInspect>,
    /// Summary problems of every stream and between streams, then the streams' warnings.
    pub problems: Vec<String>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StreamKind {
    Camera,
    Gaze,
    Robot,
    Gripper,
}

impl StreamKind {
    pub fn as_str(self) -> &'static str {
        match self {
            StreamKind::Camera => "camera",
            StreamKind::Gaze => "gaze",
            StreamKind::Robot => "robot",
            StreamKind::Gripper => "gripper",
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct StreamInspect {
    pub stream: StreamKind,
    pub format: DetectedFormat,
    pub file: PathBuf,
    /// Samples kept (frames for the camera).
    pub samples: u64,
    /// Raw records seen: `records == samples + dropped total`.
    pub records: u64,
    pub dropped: BTreeMap<DropReason, u64>,
    pub truncated: bool,
    /// From the intervals between kept samples on the device clock.
    pub rate: Option<RateStats>,
    /// First and last kept sample on the device clock.
    pub span_device_s: Option<Span>,
    /// The same on session time (sessions only).
    pub span_session_s: Option<Span>,
    pub gaps: GapStats,
    pub gaze: Option<GazeValidity>,
    pub camera: Option<CameraFrameStats>,
    pub robot: Option<RobotColumns>,
    /// Problems found in this stream, in words.
    pub problems: Vec<String>,
    /// The reader's first warnings, as `file:line: message`.
    pub warnings: Vec<String>,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RateStats {
    /// 1 / median interval.
    pub rate_hz: f64,
    pub median_interval_s: f64,
    /// Standard deviation of the intervals that are not gaps, ms.
    pub jitter_std_ms: f64,
    /// Interquartile range of the intervals, ms (robust to gaps).
    pub jitter_iqr_ms: f64,
    pub min_interval_s: f64,
    pub max_interval_s: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Span {
    pub start_s: f64,
    pub end_s: f64,
    pub duration_s: f64,
}

impl Span {
    fn new(start_s: f64, end_s: f64) -> Span {
        Span {
            start_s,
            end_s,
            duration_s: end_s - start_s,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Default)]
pub struct GapStats {
    /// Intervals longer than this are gaps (`GAP_FACTOR` x the median).
    pub threshold_s: f64,
    pub count: u64,
    pub largest: Option<Gap>,
}

/// The interval between two kept samples.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Gap {
    pub duration_s: f64,
    /// Device time of the sample before the gap.
    pub start_device_s: f64,
    /// Lines (1-based) of the samples before and after the gap.
    pub from_line: u64,
    pub to_line: u64,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct GazeValidity {
    /// Samples with a gaze point / all kept samples.
    pub valid_fraction: f64,
    /// Samples with a point where the tracker saw that eye / all kept samples.
    pub left_eye_fraction: f64,
    pub right_eye_fraction: f64,
    /// Samples with no gaze point (G3 `"data":{}`, a blink, track loss, not worn).
    pub lost_samples: u64,
    /// Blink intervals the tracker exported beside the samples (Pupil Cloud `blinks.csv`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub blinks: Option<u64>,
    /// Each eye's gaze lands in its own image (Tobii Pro HMD, SRanipal).
    pub per_eye: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CameraFrameStats {
    pub first_index: u64,
    pub last_index: u64,
    /// Frame indices missing between kept frames (the camera, or a dropped row, skipped them).
    pub dropped_by_camera: u64,
    /// Places where the frame index jumps by more than one.
    pub index_gaps: u64,
    /// Whether the image folders were listed (false for a lone timestamp CSV).
    pub images_checked: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RobotColumns {
    pub columns: usize,
    /// The one dataset the stream is read from, for HDF5 episodes (`right_state`).
    pub dataset: Option<String>,
    pub has_joints: bool,
    pub has_gripper: bool,
    /// Where the sample times come from (a `timestamp` column or a given rate).
    pub time: RobotTime,
    pub tcp: TcpFrom,
    /// How well the TCP pose and the joints agree, when the file has both.
    pub fk_check: Option<FkCheck>,
    /// The UR model and TCP offset that best explain the joints and the TCP poses (when the
    /// file has both), then the runner-up model.
    pub arm_fit: Vec<gazeline_base::kinematics::ArmFit>,
    /// The largest range (max - min, rad) of any joint over the fitted rows: with the arm at
    /// rest every model fits with some TCP offset, so the fit tells nothing.
    pub fit_joint_range_rad: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ImageInspect {
    pub path: PathBuf,
    pub encoding: ImageEncoding,
    pub width_px: u32,
    pub height_px: u32,
    pub bytes: u64,
}

/// Inspect a session folder, its `session.toml`, or any single device file.
pub fn inspect(path: &Path) -> Result<InspectReport> {
    if path.is_dir() && artifacts::is_model_dir(path) {
        return Ok(InspectReport::Model(artifacts::inspect_model(path)?));
    }
    if path.is_file() && path.extension().is_some_and(|e| e == "rrd") {
        return Ok(InspectReport::Rrd(artifacts::inspect_rrd(path)?));
    }
    let format = gazeline_readers::detect(path)?;
    let id = ClockMap::IDENTITY;
    match &format {
        DetectedFormat::SessionDir | DetectedFormat::SessionFile => {
            let session = gazeline_readers::load_session(path)?;
            Ok(InspectReport::Session(inspect_session(&session)))
        }
        DetectedFormat::CameraTimestamps => {
            Ok(InspectReport::Stream(inspect_camera_file(path, &format)?))
        }
        DetectedFormat::TobiiG3 { .. } => {
            let stream = tobii_g3::read_gazedata(path, &id)?;
            Ok(InspectReport::Stream(gaze_inspect(
                &stream,
                format.clone(),
                false,
            )))
        }
        DetectedFormat::RtdeCsv { .. } | DetectedFormat::UrRtdeCsv { .. } => {
            let opts = rtde::RtdeOptions {
                allow_row_index_time: true,
                ..Default::default()
            };
            let stream = rtde::read_rtde_with(path, &id, None, &opts)?;
            Ok(InspectReport::Stream(robot_inspect(
                &stream,
                format.clone(),
                false,
            )))
        }
        DetectedFormat::PupilCloudWorldTimestamps | DetectedFormat::PupilCoreWorldTimestamps => {
            // A Pupil Core recording folder: its world camera.
            let times = if path.is_dir() {
                path.join(gazeline_readers::scene_video::PUPIL_CORE_WORLD_TIMES)
            } else {
                path.to_path_buf()
            };
            Ok(InspectReport::Stream(inspect_world_timestamps(
                &times, &format,
            )?))
        }
        DetectedFormat::PupilCloudBlinks => {
            // Blinks mean something only against the samples: inspect the gaze beside them.
            let gaze = path.with_file_name("gaze.csv");
            if !gaze.is_file() {
                return Err(gazeline_base::error::Error::invalid(
                    path,
                    "a Pupil Cloud blinks.csv: inspect the export's gaze.csv, which reads these \
                     blinks (no gaze.csv beside this file)",
                ));
            }
            let stream = read_gaze_csv(&gaze, &DetectedFormat::PupilCloudGaze)?;
            Ok(InspectReport::Stream(gaze_inspect(
                &stream,
                DetectedFormat::PupilCloudGaze,
                false,
            )))
        }
        DetectedFormat::NeonRecording => {
            // Neon's scene camera is 1600 x 1200 px.
            let size = gazeline_readers::pupil_cloud::NEON_SCENE_PX;
            let stream = gazeline_readers::neon_recording::read_gaze(path, &id, size)?;
            Ok(InspectReport::Stream(gaze_inspect(
                &stream,
                format.clone(),
                false,
            )))
        }
        DetectedFormat::TobiiProCsv { .. }
        | DetectedFormat::TobiiProHmdCsv
        | DetectedFormat::PupilCloudGaze
        | DetectedFormat::PupilCore
        | DetectedFormat::SranipalCsv
        | DetectedFormat::PlainGazeCsv => {
            let stream = read_gaze_csv(path, &format)?;
            Ok(InspectReport::Stream(gaze_inspect(
                &stream,
                format.clone(),
                false,
            )))
        }
        DetectedFormat::GripperCsv { columns } => {
            let column = columns.first().cloned().unwrap_or_default();
            let stream = gripper_csv::read_gripper_csv(path, &column, &id)?;
            Ok(InspectReport::Stream(gripper_inspect(
                &stream,
                format.clone(),
                false,
            )))
        }
        DetectedFormat::Image { .. } => {
            let img = gazeline_readers::load_image(path)?;
            Ok(InspectReport::Image(ImageInspect {
                path: path.to_path_buf(),
                encoding: img.encoding,
                width_px: img.width_px,
                height_px: img.height_px,
                bytes: img.bytes.len() as u64,
            }))
        }
        DetectedFormat::Mcap => Ok(InspectReport::Mcap(outputs::inspect_mcap(path)?)),
        DetectedFormat::Xdf => {
            let file = gazeline_readers::xdf::read(path)?;
            let mut problems = file.problems.clone();
            for s in &file.streams {
                problems.extend(s.problems.iter().map(|p| format!("stream {}: {p}", s.id)));
            }
            Ok(InspectReport::Xdf(XdfInspect {
                path: path.to_path_buf(),
                streams: file.summaries(),
                problems,
            }))
        }
        DetectedFormat::Hdf5 => Ok(InspectReport::Hdf5(inspect_hdf5(path, &format)?)),
        DetectedFormat::Ros2Bag { .. } => {
            let files = gazeline_readers::ros2_bag::bag_files(path)?;
            let topics = gazeline_readers::ros2_bag::bag_topics(&files)?
                .into_iter()
                .map(|(t, (ty, n))| (t, ty, n))
                .collect();
            Ok(InspectReport::Ros2Bag(BagInspect {
                path: path.to_path_buf(),
                files,
                topics,
            }))
        }
        DetectedFormat::DatasetDir => Ok(InspectReport::Dataset(outputs::inspect_dataset(path)?)),
        DetectedFormat::ExportDir { .. } => {
            Ok(InspectReport::Export(export::inspect_export(path)?))
        }
    }
}

/// A lone camera `timestamps.csv`; its images are checked when `left/` and `right/` are
/// beside it.
fn inspect_camera_file(path: &Path, format: &DetectedFormat) -> Result<StreamInspect> {
    let id = ClockMap::IDENTITY;
    let dir = path.parent().unwrap_or(Path::new("."));
    let (left, right) = (dir.join("left"), dir.join("right"));
    let checked = left.is_dir() && right.is_dir();
    let stream = if checked {
        camera::read_camera(path, &left, &right, &id)?
    } else {
        camera::read_camera_timestamps(path, &id)?
    };
    let mut s = camera_inspect(&stream, format.clone(), checked, false);
    if !checked {
        s.problems
            .push("image folders not checked (no left/ and right/ next to the CSV)".into());
    }
    Ok(s)
}

/// A scene camera's frame times (Pupil Cloud's or Pupil Core's), with the video beside it when
/// there is one (its frames counted by ffprobe against the times, not decoded).
fn inspect_world_timestamps(path: &Path, format: &DetectedFormat) -> Result<StreamInspect> {
    let id = ClockMap::IDENTITY;
    use gazeline_readers::scene_video::{self, SceneTimes};
    let device = if *format == DetectedFormat::PupilCoreWorldTimestamps {
        SceneTimes::PupilCore
    } else {
        SceneTimes::PupilCloud
    };
    let with_video = scene_video::read_scene_video(device, path, None, &id, None);
    let (stream, checked, problem) = match with_video {
        Ok(stream) => (stream, true, None),
        Err(e) => (
            scene_video::read_world_timestamps_only(path, &id)?,
            false,
            Some(format!("scene video not checked: {e}")),
        ),
    };
    let mut s = camera_inspect(&stream, format.clone(), checked, false);
    s.problems.extend(problem);
    Ok(s)
}

/// A lone gaze CSV of the Tobii Pro, Pupil Core, SRanipal or plain layout, with each
/// reader's defaults.
fn read_gaze_csv(path: &Path, format: &DetectedFormat) -> Result<GazeStream> {
    let id = ClockMap::IDENTITY;
    match format {
        DetectedFormat::TobiiProCsv { .. } => {
            gaze_csv::read_tobii_pro_csv(path, &id, gaze_csv::TOBII_PRO_DEFAULT_TIME)
        }
        DetectedFormat::PupilCore => {
            gaze_csv::read_pupil_core(path, &id, gaze_csv::PUPIL_DEFAULT_MIN_CONFIDENCE)
        }
        DetectedFormat::SranipalCsv => gaze_csv::read_sranipal_csv(
            path,
            &id,
            gaze_csv::SRANIPAL_DEFAULT_TIME,
            &LONE_FILE_INTRINSICS,
            &LONE_FILE_INTRINSICS,
        ),
        DetectedFormat::TobiiProHmdCsv => gaze_csv::read_tobii_pro_hmd_csv(
            path,
            &id,
            gaze_csv::TOBII_PRO_DEFAULT_TIME,
            &LONE_FILE_INTRINSICS,
            &LONE_FILE_INTRINSICS,
        ),
        // Pixels of an unknown scene camera: counts and rate do not depend on the size.
        DetectedFormat::PupilCloudGaze => gazeline_readers::pupil_cloud::read_export(
            path,
            &id,
            gazeline_readers::pupil_cloud::NEON_SCENE_PX,
            None,
        ),
        _ => gaze_csv::read_plain_csv(
            path,
            &id,
            gaze_csv::PLAIN_DEFAULT_COLUMNS,
            Default::default(),
            [1, 1],
        ),
    }
}

/// An HDF5 episode: its datasets, the gaze of both eyes and each arm that is there.
fn inspect_hdf5(path: &Path, format: &DetectedFormat) -> Result<Hdf5Inspect> {
    let summary = gazeline_readers::hdf5_episode::summary(path)?;
    let id = ClockMap::IDENTITY;
    let rate = gazeline_readers::hdf5_episode::DEFAULT_RATE_HZ;
    let mut streams = vec![gaze_inspect(
        &gazeline_readers::hdf5_episode::read_gaze(
            path,
            gazeline_readers::hdf5_episode::GAZE_IMAGE_SIZE_PX,
            rate,
            &id,
        )?,
        format.clone(),
        false,
    )];
    for arm in [
        gazeline_session::config::Arm::Left,
        gazeline_session::config::Arm::Right,
    ] {
        if let Ok((robot, _)) = gazeline_readers::hdf5_episode::read_robot(path, arm, rate, &id) {
            streams.push(robot_inspect(&robot, format.clone(), false));
        }
    }
    Ok(Hdf5Inspect {
        path: path.to_path_buf(),
        summary,
        rate_hz: rate,
        streams,
    })
}

/// Summarize a loaded session.
pub fn inspect_session(session: &Session) -> SessionInspect {
    let camera_format = match session.config.camera.format {
        gazeline_session::config::CameraFormat::ImageFolder => DetectedFormat::CameraTimestamps,
        gazeline_session::config::CameraFormat::Ros2Bag => {
            gazeline_readers::detect(&session.camera.report.file).unwrap_or(DetectedFormat::Mcap)
        }
        gazeline_session::config::CameraFormat::Hdf5Episode => DetectedFormat::Hdf5,
        gazeline_session::config::CameraFormat::PupilCloud => {
            DetectedFormat::PupilCloudWorldTimestamps
        }
        gazeline_session::config::CameraFormat::NeonRecording => DetectedFormat::NeonRecording,
        gazeline_session::config::CameraFormat::PupilCore => {
            DetectedFormat::PupilCoreWorldTimestamps
        }
    };
    let cam = camera_inspect(&session.camera, camera_format, true, true);
    // The formats as found in the files (session.toml chose the readers).
    let gaze_format =
        gazeline_readers::detect(&session.gaze.report.file).unwrap_or(DetectedFormat::TobiiG3 {
            gzip: is_gzip(&session.gaze.report.file),
        });
    let gaze = gaze_inspect(&session.gaze, gaze_format, true);
    let robot_format =
        gazeline_readers::detect(&session.robot.report.file).unwrap_or(DetectedFormat::RtdeCsv {
            timestamp: session.robot.time == RobotTime::TimestampColumn,
        });
    let robot = robot_inspect(&session.robot, robot_format.clone(), true);
    let gripper_format = if session.config.robot.gripper.file.is_some() {
        DetectedFormat::GripperCsv {
            columns: vec![session.config.robot.gripper.column.clone()],
        }
    } else {
        robot_format
    };
    let gripper = gripper_inspect(&session.gripper, gripper_format, true);

    let mut problems = Vec::new();
    // Coverage of the video by the other streams, in session time.
    if let Some(video) = cam.span_session_s {
        for s in [&gaze, &robot, &gripper] {
            let name = match s.stream {
                StreamKind::Gaze => "gaze",
                StreamKind::Robot => "robot log",
                StreamKind::Gripper => "gripper log",
                StreamKind::Camera => "camera",
            };
            let Some(span) = s.span_session_s else {
                problems.push(format!("{name} has no samples"));
                continue;
            };
            if span.end_s < video.start_s || span.start_s > video.end_s {
                problems.push(format!(
                    "{name} ({:.3}..{:.3} s) and the video ({:.3}..{:.3} s) do not overlap in session time: check the clock offsets in session.toml",
                    span.start_s, span.end_s, video.start_s, video.end_s
                ));
                continue;
            }
            let late = span.start_s - video.start_s;
            if late > SPAN_TOLERANCE_S {
                problems.push(format!("{name} starts {late:.1} s after the video"));
            }
            let early = video.end_s - span.end_s;
            if early > SPAN_TOLERANCE_S {
                problems.push(format!("{name} ends {early:.1} s before the video"));
            }
        }
    } else {
        problems.push("camera has no frames".into());
    }
    let streams = vec![cam, gaze, robot, gripper];
    let mut all = Vec::new();
    for s in &streams {
        all.extend(
            s.problems
                .iter()
                .map(|p| format!("{}: {p}", s.stream.as_str())),
        );
    }
    all.extend(problems);
    for s in &streams {
        all.extend(s.warnings.iter().cloned());
    }
    let annotations = session.annotations.as_ref().map(|_| {
        session.dir.join(
            session
                .config
                .annotations
                .clone()
                .unwrap_or_else(|| gazeline_session::ANNOTATIONS_FILE.into()),
        )
    });
    SessionInspect {
        path: session.dir.clone(),
        session_id: session.config.session_id.clone(),
        task: session.config.task.clone(),
        annotations,
        streams,
        problems: all,
    }
}

fn is_gzip(path: &Path) -> bool {
    gazeline_readers::lines::head_bytes(path, 2).is_ok_and(|h| h == tobii_g3::GZIP_MAGIC)
}

/// Times (device, session) and lines of the kept samples, the common input of the summaries.
struct Timeline {
    device: Vec<f64>,
    session: Vec<f64>,
    lines: Vec<u64>,
}

fn base_inspect(
    stream: StreamKind,
    format: DetectedFormat,
    report: &StreamReport,
    t: &Timeline,
    in_session: bool,
) -> StreamInspect {
    let (rate, gaps) = timing(&t.device, &t.lines);
    let span = |v: &[f64]| match (v.first(), v.last()) {
        (Some(&a), Some(&b)) => Some(Span::new(a, b)),
        _ => None,
    };
    let mut problems = Vec::new();
    if report.kept == 0 {
        problems.push("no samples".to_string());
    }
    let dropped = report.dropped_total();
    if dropped > 0 {
        let reasons: Vec<String> = report
            .dropped
            .iter()
            .map(|(r, n)| format!("{n} {}", r.as_str()))
            .collect();
        problems.push(format!(
            "{dropped} of {} records dropped ({})",
            report.records,
            reasons.join(", ")
        ));
    }
    if report.truncated {
        problems.push("the file is truncated (its end is missing)".into());
    }
    if let Some(g) = gaps.largest {
        problems.push(format!(
            "{} gap{} longer than {:.1} ms; largest {:.1} ms between lines {} and {} (t = {:.3} s)",
            gaps.count,
            if gaps.count == 1 { "" } else { "s" },
            gaps.threshold_s * 1e3,
            g.duration_s * 1e3,
            g.from_line,
            g.to_line,
            g.start_device_s
        ));
    }
    StreamInspect {
        stream,
        format,
        file: report.file.clone(),
        samples: report.kept,
        records: report.records,
        dropped: report.dropped.clone(),
        truncated: report.truncated,
        rate,
        span_device_s: span(&t.device),
        span_session_s: if in_session { span(&t.session) } else { None },
        gaps,
        gaze: None,
        camera: None,
        robot: None,
        problems,
        warnings: report.warnings.clone(),
    }
}

/// Rate, jitter and gaps from the kept sample times.
fn timing(times: &[f64], lines: &[u64]) -> (Option<RateStats>, GapStats) {
    let intervals: Vec<f64> = times.windows(2).map(|w| w[1] - w[0]).collect();
    if intervals.is_empty() {
        return (None, GapStats::default());
    }
    let mut sorted = intervals.clone();
    sorted.sort_by(f64::total_cmp);
    let q = |p: f64| quantile(&sorted, p);
    let median = q(0.5);
    let threshold = GAP_FACTOR * median;
    // Jitter is the timing noise of the regular intervals; gaps are counted on their own.
    let regular: Vec<f64> = intervals
        .iter()
        .copied()
        .filter(|&d| d <= threshold)
        .collect();
    let n = regular.len().max(1) as f64;
    let mean = regular.iter().sum::<f64>() / n;
    let var = regular.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / n;
    let rate = RateStats {
        rate_hz: if median > 0.0 { 1.0 / median } else { 0.0 },
        median_interval_s: median,
        jitter_std_ms: var.sqrt() * 1e3,
        jitter_iqr_ms: (q(0.75) - q(0.25)) * 1e3,
        min_interval_s: sorted.first().copied().unwrap_or(0.0),
        max_interval_s: sorted.last().copied().unwrap_or(0.0),
    };
    let mut gaps = GapStats {
        threshold_s: threshold,
        ..Default::default()
    };
    for (i, &d) in intervals.iter().enumerate() {
        if d > threshold {
            gaps.count += 1;
            if gaps.largest.is_none_or(|g| d > g.duration_s) {
                gaps.largest = Some(Gap {
                    duration_s: d,
                    start_device_s: times[i],
                    from_line: lines.get(i).copied().unwrap_or(0),
                    to_line: lines.get(i + 1).copied().unwrap_or(0),
                });
            }
        }
    }
    (Some(rate), gaps)
}

/// Linear-interpolated quantile of sorted values.
fn quantile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let pos = p * (sorted.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = pos.ceil() as usize;
    let frac = pos - lo as f64;
    sorted[lo] + (sorted[hi] - sorted[lo]) * frac
}

fn camera_inspect(
    stream: &CameraStream,
    format: DetectedFormat,
    images_checked: bool,
    in_session: bool,
) -> StreamInspect {
    let t = Timeline {
        device: stream.frames.iter().map(|f| f.t_left_device_s).collect(),
        session: stream.frames.iter().map(|f| f.t_session_s).collect(),
        lines: stream.frames.iter().map(|f| f.line).collect(),
    };
    let mut s = base_inspect(StreamKind::Camera, format, &stream.report, &t, in_session);
    if let (Some(first), Some(last)) = (stream.frames.first(), stream.frames.last()) {
        let mut dropped = 0;
        let mut index_gaps = 0;
        for w in stream.frames.windows(2) {
            let step = w[1].frame_index.saturating_sub(w[0].frame_index);
            if step > 1 {
                dropped += step - 1;
                index_gaps += 1;
            }
        }
        if dropped > 0 {
            s.problems.push(format!(
                "{dropped} frame{} missing from frame_index {}..{} ({index_gaps} place{})",
                if dropped == 1 { "" } else { "s" },
                first.frame_index,
                last.frame_index,
                if index_gaps == 1 { "" } else { "s" }
            ));
        }
        s.camera = Some(CameraFrameStats {
            first_index: first.frame_index,
            last_index: last.frame_index,
            dropped_by_camera: dropped,
            index_gaps,
            images_checked,
        });
    }
    s
}

fn gaze_inspect(stream: &GazeStream, format: DetectedFormat, in_session: bool) -> StreamInspect {
    let t = Timeline {
        device: stream.samples.iter().map(|g| g.t_device_s).collect(),
        session: stream.samples.iter().map(|g| g.t_session_s).collect(),
        lines: stream.samples.iter().map(|g| g.line).collect(),
    };
    let mut s = base_inspect(StreamKind::Gaze, format, &stream.report, &t, in_session);
    let n = stream.samples.len();
    if n > 0 {
        let count = |f: &dyn Fn(&gazeline_session::GazeSample) -> bool| {
            stream.samples.iter().filter(|g| f(g)).count()
        };
        let (valid, left, right) = if stream.per_eye {
            // A sample counts when either eye has its point.
            (
                count(&|g| g.point.is_some() || g.point_right.is_some()),
                count(&|g| g.point.is_some()),
                count(&|g| g.point_right.is_some()),
            )
        } else {
            (
                count(&|g| g.point.is_some()),
                count(&|g| g.point.is_some_and(|p| p.left_eye_seen)),
                count(&|g| g.point.is_some_and(|p| p.right_eye_seen)),
            )
        };
        let v = GazeValidity {
            valid_fraction: valid as f64 / n as f64,
            left_eye_fraction: left as f64 / n as f64,
            right_eye_fraction: right as f64 / n as f64,
            lost_samples: (n - valid) as u64,
            blinks: stream.blinks,
            per_eye: stream.per_eye,
        };
        if v.valid_fraction < LOW_VALIDITY {
            s.problems.push(format!(
                "only {:.1}% of gaze samples have a gaze point",
                v.valid_fraction * 100.0
            ));
        }
        s.gaze = Some(v);
    }
    s
}

fn robot_inspect(stream: &RobotStream, format: DetectedFormat, in_session: bool) -> StreamInspect {
    let hdf5 = matches!(format, DetectedFormat::Hdf5);
    let t = Timeline {
        device: stream.samples.iter().map(|r| r.t_device_s).collect(),
        session: stream.samples.iter().map(|r| r.t_session_s).collect(),
        lines: stream.samples.iter().map(|r| r.line).collect(),
    };
    let mut s = base_inspect(StreamKind::Robot, format, &stream.report, &t, in_session);
    if stream.time == RobotTime::RowIndex {
        // Row numbers are not times: no rate to report, and a session must give one.
        s.rate = None;
        s.problems.push(
            "no timestamp column: the rate is unknown (times shown are row numbers); a session must give robot.rate_hz".into(),
        );
    }
    let fit_rows: Vec<([f64; 6], [f64; 6])> = if stream.tcp == TcpFrom::PoseColumns {
        stream
            .samples
            .iter()
            .filter_map(|r| {
                let (p, v) = (r.tcp_in_base_m, r.tcp_rotvec_rad);
                r.joints_rad
                    .map(|q| (q, [p[0], p[1], p[2], v[0], v[1], v[2]]))
            })
            .collect()
    } else {
        Vec::new()
    };
    let mut arm_fit = gazeline_base::kinematics::fit_arm(&fit_rows);
    arm_fit.truncate(2);
    let fit_joint_range_rad = (0..6)
        .map(|j| {
            let values = fit_rows.iter().map(|(q, _)| q[j]);
            values.clone().fold(f64::MIN, f64::max) - values.fold(f64::MAX, f64::min)
        })
        .filter(|r| r.is_finite())
        .fold(0.0, f64::max);
    s.robot = Some(RobotColumns {
        columns: stream.columns.len(),
        dataset: hdf5.then(|| stream.columns.first().cloned()).flatten(),
        arm_fit,
        fit_joint_range_rad,
        has_joints: stream
            .samples
            .first()
            .is_some_and(|r| r.joints_rad.is_some()),
        has_gripper: stream.samples.iter().any(|r| r.gripper_raw.is_some()),
        time: stream.time,
        tcp: stream.tcp,
        fk_check: stream.fk_check,
    });
    s
}

fn gripper_inspect(
    stream: &GripperStream,
    format: DetectedFormat,
    in_session: bool,
) -> StreamInspect {
    let t = Timeline {
        device: stream.samples.iter().map(|g| g.t_device_s).collect(),
        session: stream.samples.iter().map(|g| g.t_session_s).collect(),
        lines: stream.samples.iter().map(|g| g.line).collect(),
    };
    base_inspect(StreamKind::Gripper, format, &stream.report, &t, in_session)
}

/// How many problems the human summary lists before pointing to `--json`.
const PROBLEMS_SHOWN: usize = 12;

impl fmt::Display for InspectReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            InspectReport::Session(s) => s.fmt(f),
            InspectReport::Stream(s) => {
                writeln!(f, "{}: {}", s.format.describe(), s.file.display())?;
                write_stream_table(f, std::slice::from_ref(s))?;
                let problems: Vec<String> = s
                    .problems
                    .iter()
                    .cloned()
                    .chain(s.warnings.iter().cloned())
                    .collect();
                write_problems(f, &problems)
            }
            InspectReport::Mcap(m) => m.fmt(f),
            InspectReport::Model(m) => m.fmt(f),
            InspectReport::Rrd(r) => r.fmt(f),
            InspectReport::Dataset(d) => d.fmt(f),
            InspectReport::Export(e) => e.fmt(f),
            InspectReport::Hdf5(h) => {
                writeln!(
                    f,
                    "HDF5 episode: {} ({} rows at {} Hz, no timestamps)",
                    h.path.display(),
                    h.summary.rows,
                    h.rate_hz
                )?;
                if let Some(i) = &h.summary.instruction {
                    writeln!(f, "instruction: {i}")?;
                }
                for (name, shape) in &h.summary.datasets {
                    writeln!(f, "  {name:<24} {shape:?}")?;
                }
                for v in &h.summary.videos {
                    let name = v.path.file_name().unwrap_or_default().to_string_lossy();
                    match &v.info {
                        Ok(i) => {
                            writeln!(
                            f,
                            "  {name:<24} {} frames, {} x {} px ({} eyes side by side, {} x {} \
                             each), {}{}{}",
                            i.frames,
                            i.width,
                            i.height,
                            v.images.as_str(),
                            i.width / 2,
                            i.height,
                            i.codec,
                            i.codec_tag.as_ref().map_or(String::new(), |t| format!(" ({t})")),
                            i.fps.map_or(String::new(), |r| format!(", {r} fps")),
                        )?
                        }
                        Err(e) => writeln!(f, "  {name:<24} does not read: {e}")?,
                    }
                }
                if h.summary.videos.is_empty()
                    && !h.summary.datasets.iter().any(|(n, _)| n.ends_with("_img"))
                {
                    writeln!(
                        f,
                        "  (no images: no *_img datasets and no <stem>_global.mp4 / \
                         <stem>_foveated.mp4 beside the file)"
                    )?;
                }
                write_stream_table(f, &h.streams)?;
                let problems: Vec<String> = h
                    .streams
                    .iter()
                    .flat_map(|s| {
                        s.problems
                            .iter()
                            .map(move |p| format!("{}: {p}", s.stream.as_str()))
                    })
                    .collect();
                write_problems(f, &problems)
            }
            InspectReport::Xdf(x) => {
                writeln!(
                    f,
                    "XDF recording: {} ({} streams; times on the recorder's clock)",
                    x.path.display(),
                    x.streams.len()
                )?;
                let nw = x
                    .streams
                    .iter()
                    .map(|s| s.info.name.len())
                    .max()
                    .unwrap_or(0)
                    .max(4);
                let tw = x
                    .streams
                    .iter()
                    .map(|s| s.info.kind.len())
                    .max()
                    .unwrap_or(0)
                    .max(4);
                writeln!(
                    f,
                    "  {:>4} {:<nw$} {:<tw$} {:>8} {:>8} {:>8} {:>9} {:>7}  recorder clock s",
                    "id", "name", "type", "channels", "format", "samples", "rate Hz", "offsets"
                )?;
                for s in &x.streams {
                    let span = match (s.first_time_s, s.last_time_s) {
                        (Some(a), Some(b)) => format!("{a:.3}..{b:.3}"),
                        _ => "-".into(),
                    };
                    let rate = match s.effective_srate {
                        Some(r) => format!("{r:.2}"),
                        None if s.info.nominal_srate == 0.0 => "irregular".into(),
                        None => "-".into(),
                    };
                    let format = s.info.channel_format.as_str();
                    writeln!(
                        f,
                        "  {:>4} {:<nw$} {:<tw$} {:>8} {:>8} {:>8} {:>9} {:>7}  {}",
                        s.id,
                        s.info.name,
                        s.info.kind,
                        s.info.channel_count,
                        format,
                        s.samples,
                        rate,
                        s.clock_offsets,
                        span
                    )?;
                    if s.clock_segments.len() > 1 {
                        writeln!(
                            f,
                            "       {} clock segments (a clock reset): {}",
                            s.clock_segments.len(),
                            s.clock_segments
                                .iter()
                                .map(|c| format!(
                                    "samples {}..{} at {:.3}..{:.3} s",
                                    c.segment.samples.0,
                                    c.segment.samples.1,
                                    c.first_time_s,
                                    c.last_time_s
                                ))
                                .collect::<Vec<_>>()
                                .join(", ")
                        )?;
                    }
                    if !s.info.labels.is_empty() {
                        let shown: Vec<&str> =
                            s.info.labels.iter().take(8).map(String::as_str).collect();
                        writeln!(
                            f,
                            "       channels: {}{}",
                            shown.join(", "),
                            if s.info.labels.len() > 8 { ", ..." } else { "" }
                        )?;
                    }
                    if s.unreadable_samples > 0 || s.dropped_extra > 0 {
                        writeln!(
                            f,
                            "       lost: {} samples in unreadable chunks, {} dropped past the footer's count",
                            s.unreadable_samples, s.dropped_extra
                        )?;
                    }
                }
                write_problems(f, &x.problems)
            }
            InspectReport::Ros2Bag(b) => {
                writeln!(
                    f,
                    "ROS 2 bag: {} ({} files)",
                    b.path.display(),
                    b.files.len()
                )?;
                for (topic, ty, n) in &b.topics {
                    let ty = if ty.is_empty() { "(no schema)" } else { ty };
                    writeln!(f, "  {topic:<40} {ty:<36} {n:>8} messages")?;
                }
                Ok(())
            }
            InspectReport::Image(i) => writeln!(
                f,
                "{} image: {} ({} x {} px, {} bytes)",
                i.encoding.as_str(),
                i.path.display(),
                i.width_px,
                i.height_px,
                i.bytes
            ),
        }
    }
}

impl fmt::Display for SessionInspect {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "session {} (task {}): {}",
            self.session_id,
            self.task,
            self.path.display()
        )?;
        match &self.annotations {
            Some(a) => writeln!(f, "annotations: {}", a.display())?,
            None => writeln!(f, "annotations: none")?,
        }
        write_stream_table(f, &self.streams)?;
        write_problems(f, &self.problems)
    }
}

fn rate_text(s: &StreamInspect) -> String {
    match s.rate {
        None => "-".into(),
        Some(r) => {
            let unit = if s.stream == StreamKind::Camera {
                "fps"
            } else {
                "Hz"
            };
            format!("{:.1} {unit} ±{:.2} ms", r.rate_hz, r.jitter_std_ms)
        }
    }
}

fn span_text(span: Option<Span>) -> String {
    match span {
        None => "-".into(),
        Some(s) => format!("{:.3}..{:.3} ({:.3} s)", s.start_s, s.end_s, s.duration_s),
    }
}

fn write_stream_table(f: &mut fmt::Formatter<'_>, streams: &[StreamInspect]) -> fmt::Result {
    let in_session = streams.iter().any(|s| s.span_session_s.is_some());
    write!(
        f,
        "  {:<8} {:>8} {:<22} {:<32}",
        "stream", "samples", "rate (± jitter σ)", "device clock s"
    )?;
    if in_session {
        write!(f, " {:<28}", "session s")?;
    }
    writeln!(f, " {:>5} {:>7}", "gaps", "dropped")?;
    for s in streams {
        write!(
            f,
            "  {:<8} {:>8} {:<22} {:<32}",
            s.stream.as_str(),
            s.samples,
            rate_text(s),
            span_text(s.span_device_s)
        )?;
        if in_session {
            write!(f, " {:<28}", span_text(s.span_session_s))?;
        }
        writeln!(
            f,
            " {:>5} {:>7}",
            s.gaps.count,
            s.records.saturating_sub(s.samples)
        )?;
    }
    for s in streams {
        if let Some(g) = &s.gaze {
            let eyes = if g.per_eye {
                "left eye in the left image"
            } else {
                "left eye"
            };
            let right = if g.per_eye {
                "right eye in the right image"
            } else {
                "right eye"
            };
            write!(
                f,
                "  gaze validity: {:.1}% ({eyes} {:.1}%, {right} {:.1}%), {} lost samples",
                g.valid_fraction * 100.0,
                g.left_eye_fraction * 100.0,
                g.right_eye_fraction * 100.0,
                g.lost_samples
            )?;
            match g.blinks {
                Some(b) => writeln!(f, ", {b} blinks")?,
                None => writeln!(f)?,
            }
        }
        if let Some(c) = &s.camera {
            writeln!(
                f,
                "  camera frames: index {}..{}, {} missing in {} place{}",
                c.first_index,
                c.last_index,
                c.dropped_by_camera,
                c.index_gaps,
                if c.index_gaps == 1 { "" } else { "s" }
            )?;
        }
        if let Some(r) = &s.robot {
            let time = match r.time {
                RobotTime::TimestampColumn => String::new(),
                RobotTime::FixedRate { rate_hz } => {
                    format!(", no timestamp: {rate_hz} Hz from robot.rate_hz")
                }
                RobotTime::RowIndex => ", no timestamp: rate unknown".to_string(),
            };
            let tcp = match r.tcp {
                TcpFrom::PoseColumns => "",
                TcpFrom::ForwardKinematics => ", TCP from UR5 forward kinematics",
            };
            let columns = match &r.dataset {
                Some(d) => format!("dataset {d}"),
                None => format!("columns: {}", r.columns),
            };
            writeln!(
                f,
                "  robot {columns}{}{}{time}{tcp}",
                if r.has_joints { ", joints" } else { "" },
                if r.has_gripper { ", gripper" } else { "" }
            )?;
            if let Some(c) = r.fk_check {
                writeln!(
                    f,
                    "  TCP pose vs UR5 forward kinematics over {} rows: max {:.3} mm, {:.3} deg",
                    c.rows,
                    c.max_position_error_m * 1e3,
                    c.max_rotation_error_rad.to_degrees()
                )?;
            }
            // Below 3 degrees of motion the models cannot be told apart.
            let at_rest = r.fit_joint_range_rad < 0.05;
            if let (Some(best), true) = (r.arm_fit.first(), at_rest) {
                writeln!(
                    f,
                    "  arm fit: not possible from these {} rows: no joint moves more than {:.3} \
                     deg, and at rest every UR model explains the TCP with some tool offset; a \
                     log in which the arm moves names the model",
                    best.rows,
                    r.fit_joint_range_rad.to_degrees()
                )?;
            } else if let Some(best) = r.arm_fit.first() {
                // No "-0.0" for a component that is zero to the digits shown.
                let o = best.offset.0.map(|v| if v.abs() < 5e-7 { 0.0 } else { v });
                let next = r.arm_fit.get(1).map_or(String::new(), |n| {
                    format!(
                        "; next best {}: {:.1} mm",
                        n.model.as_str(),
                        n.rms_position_error_m * 1e3
                    )
                });
                writeln!(
                    f,
                    "  arm fit over {} rows: {} with TCP offset ({:.1}, {:.1}, {:.1}) mm, \
                     rotation vector ({:.4}, {:.4}, {:.4}) rad; residual rms {:.3} mm, max {:.3} \
                     mm, {:.3} deg{next}",
                    best.rows,
                    best.model.as_str(),
                    o[0] * 1e3,
                    o[1] * 1e3,
                    o[2] * 1e3,
                    o[3],
                    o[4],
                    o[5],
                    best.rms_position_error_m * 1e3,
                    best.max_position_error_m * 1e3,
                    best.max_rotation_error_rad.to_degrees()
                )?;
                writeln!(
                    f,
                    "  for session.toml [robot]: model = \"{}\", tcp_offset = [{:.5}, {:.5}, \
                     {:.5}, {:.5}, {:.5}, {:.5}]",
                    best.model.as_str(),
                    o[0],
                    o[1],
                    o[2],
                    o[3],
                    o[4],
                    o[5]
                )?;
            }
        }
        if !s.dropped.is_empty() {
            let reasons: Vec<String> = s
                .dropped
                .iter()
                .map(|(r, n)| format!("{} {n}", r.as_str()))
                .collect();
            writeln!(f, "  {} dropped: {}", s.stream.as_str(), reasons.join(", "))?;
        }
    }
    Ok(())
}

fn write_problems(f: &mut fmt::Formatter<'_>, problems: &[String]) -> fmt::Result {
    if problems.is_empty() {
        return writeln!(f, "no problems found");
    }
    writeln!(f, "problems:")?;
    for p in problems.iter().take(PROBLEMS_SHOWN) {
        writeln!(f, "  - {p}")?;
    }
    if problems.len() > PROBLEMS_SHOWN {
        writeln!(
            f,
            "  ... and {} more (--json lists them all)",
            problems.len() - PROBLEMS_SHOWN
        )?;
    }
    Ok(())
}
