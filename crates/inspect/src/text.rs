//! The reports as a person reads them: `Display` of [`InspectReport`] and of the session and
//! device-file reports (gazeline's outputs have theirs beside their types), the stream table,
//! and the list of problems (the first few, then a pointer to `--json`).

use std::fmt;

use gazeline_session::{RobotTime, TcpFrom};

use crate::session::SessionInspect;
use crate::stream::{Span, StreamInspect, StreamKind};
use crate::InspectReport;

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

pub(crate) fn write_problems(f: &mut fmt::Formatter<'_>, problems: &[String]) -> fmt::Result {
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
