//! One stream's summary, the same for every kind of input: samples, rate and jitter, spans on
//! the device clock and on session time, gaps, what was dropped, and the kind's own figures
//! (gaze validity, camera frames, robot columns). Sessions and lone device files both build
//! their reports from these.

use std::collections::BTreeMap;
use std::path::PathBuf;

use serde::Serialize;

use gazeline_readers::DetectedFormat;
use gazeline_session::{
    CameraStream, DropReason, FkCheck, GazeStream, GripperStream, RobotStream, RobotTime,
    StreamReport, TcpFrom,
};

/// An interval longer than this many median intervals is a gap.
pub const GAP_FACTOR: f64 = 1.5;
/// Streams that start later or end earlier than the video by more than this are reported.
pub const SPAN_TOLERANCE_S: f64 = 0.5;
/// Gaze validity below this fraction is reported as a problem.
pub const LOW_VALIDITY: f64 = 0.8;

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

pub(crate) fn camera_inspect(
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

pub(crate) fn gaze_inspect(
    stream: &GazeStream,
    format: DetectedFormat,
    in_session: bool,
) -> StreamInspect {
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

pub(crate) fn robot_inspect(
    stream: &RobotStream,
    format: DetectedFormat,
    in_session: bool,
) -> StreamInspect {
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

pub(crate) fn gripper_inspect(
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
