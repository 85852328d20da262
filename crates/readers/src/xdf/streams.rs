//! The session streams read from a recording: the gaze, robot and camera frame-time streams
//! that a session selects by name or type, each on the recorder's clock with its report.

use std::path::Path;

use gazeline_base::clock::ClockMap;
use gazeline_base::error::{Error, Result};
use gazeline_session::config::{GazeUnits, TcpSource};
use gazeline_session::{DropReason, GazeSample, GazeStream, RobotStream, StreamReport};

use super::{read, ChannelFormat, Synchronized, Values, XdfFile, XdfStream};

/// The stream that `selector` names: by name, else by type; exactly one must match.
pub fn find_stream<'a>(file: &'a XdfFile, selector: &str, role: &str) -> Result<&'a XdfStream> {
    let by_name: Vec<&XdfStream> = file
        .streams
        .iter()
        .filter(|s| s.info.name == selector)
        .collect();
    let found = if by_name.is_empty() {
        file.streams
            .iter()
            .filter(|s| s.info.kind == selector)
            .collect()
    } else {
        by_name
    };
    match found.as_slice() {
        [one] => Ok(one),
        [] => Err(Error::invalid(
            &file.path,
            format!(
                "no stream named or typed {selector:?} for the {role}; the file has: {}",
                list_streams(file)
            ),
        )),
        many => Err(Error::invalid(
            &file.path,
            format!(
                "{} streams match {selector:?} for the {role} (ids {}): name one by its name; the file has: {}",
                many.len(),
                many.iter()
                    .map(|s| s.id.to_string())
                    .collect::<Vec<_>>()
                    .join(", "),
                list_streams(file)
            ),
        )),
    }
}

fn list_streams(file: &XdfFile) -> String {
    if file.streams.is_empty() {
        return "no streams".into();
    }
    file.streams
        .iter()
        .map(|s| {
            format!(
                "{:?} (type {:?}, {} x {})",
                s.info.name,
                s.info.kind,
                s.info.channel_count,
                s.info.channel_format.as_str()
            )
        })
        .collect::<Vec<_>>()
        .join(", ")
}

/// The selector a role needs (`gaze.stream`, ...), or the error saying to add it.
pub fn required_selector<'a>(
    selector: Option<&'a str>,
    key: &str,
    session_file: &Path,
    xdf: &Path,
) -> Result<&'a str> {
    selector.ok_or_else(|| {
        let streams = read(xdf)
            .map(|f| format!("; the file has: {}", list_streams(&f)))
            .unwrap_or_default();
        Error::invalid(
            session_file,
            format!(
                "{key} is required for an XDF source: the name or type of the LSL stream{streams}"
            ),
        )
    })
}

/// A stream's report: every sample read is a record; unreadable chunks' samples and the
/// samples dropped with a garbage clock offset are counted; the file's damage is warned.
fn report_for(file: &XdfFile, s: &XdfStream, sync: &Synchronized) -> StreamReport {
    let mut report = StreamReport::new(&file.path);
    report.records = s.len() as u64 + s.unreadable_samples;
    if s.unreadable_samples > 0 {
        *report.dropped.entry(DropReason::Truncated).or_insert(0) += s.unreadable_samples;
    }
    for p in file.problems.iter().chain(&s.problems) {
        report.warn_file(p);
    }
    for k in s.len() - sync.dropped_extra..s.len() {
        report.drop_record(
            DropReason::Malformed,
            k as u64 + 1,
            format!(
                "stream {:?} sample {}: past the footer's sample_count with an anomalous last clock offset (liblsl's extra-sample bug)",
                s.info.name,
                k + 1
            ),
        );
    }
    for n in &sync.notes {
        report.warn_file(format!("stream {:?}: {n}", s.info.name));
    }
    report
}

fn numeric<'a>(file: &XdfFile, s: &'a XdfStream, role: &str) -> Result<&'a XdfStream> {
    if s.info.channel_format == ChannelFormat::String {
        return Err(Error::invalid(
            &file.path,
            format!(
                "stream {:?} holds strings; the {role} needs a numeric stream",
                s.info.name
            ),
        ));
    }
    Ok(s)
}

/// Positions of `names` among the stream's channel labels.
fn label_positions(s: &XdfStream, names: &[&str]) -> Option<Vec<usize>> {
    names
        .iter()
        .map(|n| s.info.labels.iter().position(|l| l == n))
        .collect()
}

/// Which channels hold the gaze point: `x, y` (one point) or `left_x, left_y, right_x,
/// right_y` (the mean of the valid eyes).
fn gaze_channels(file: &XdfFile, s: &XdfStream, channels: Option<&[String]>) -> Result<Vec<usize>> {
    let err = |msg: String| Error::invalid(&file.path, format!("stream {:?}: {msg}", s.info.name));
    if let Some(names) = channels {
        if names.len() != 2 && names.len() != 4 {
            return Err(err(format!(
                "gaze.channels has {} names; expected 2 (x, y) or 4 (left x, left y, right x, right y)",
                names.len()
            )));
        }
        let refs: Vec<&str> = names.iter().map(String::as_str).collect();
        return label_positions(s, &refs).ok_or_else(|| {
            err(format!(
                "gaze.channels {names:?} are not all channel labels; the labels are {:?}",
                s.info.labels
            ))
        });
    }
    if let Some(p) = label_positions(s, &["x", "y"]) {
        return Ok(p);
    }
    if let Some(p) = label_positions(s, &["left_x", "left_y", "right_x", "right_y"]) {
        return Ok(p);
    }
    if s.info.channel_count == 2 {
        return Ok(vec![0, 1]);
    }
    Err(err(format!(
        "cannot tell which of its {} channels are the gaze point (labels {:?}): name them as gaze.channels = [\"x\", \"y\"] (or the four of both eyes)",
        s.info.channel_count, s.info.labels
    )))
}

/// The gaze stream that `selector` names. Units: `units` when given, else pixels when the
/// point's channel unit says pixels (Pupil Labs' LSL relay), else normalized to the displayed
/// image (LSL's Tobii Pro app: the display area). A NaN coordinate is a lost sample (eye).
pub fn read_gaze(
    path: &Path,
    selector: &str,
    channels: Option<&[String]>,
    units: Option<GazeUnits>,
    image_size_px: [u32; 2],
    clock: &ClockMap,
) -> Result<GazeStream> {
    let file = read(path)?;
    let s = numeric(&file, find_stream(&file, selector, "gaze")?, "gaze")?;
    let cols = gaze_channels(&file, s, channels)?;
    let px =
        match units {
            Some(u) => u == GazeUnits::Px,
            None => s.info.units.get(cols[0]).is_some_and(|u| {
                matches!(u.to_ascii_lowercase().as_str(), "pixels" | "px" | "pixel")
            }),
        };
    let scale = if px {
        [
            1.0 / image_size_px[0].max(1) as f64,
            1.0 / image_size_px[1].max(1) as f64,
        ]
    } else {
        [1.0, 1.0]
    };
    let sync = s.synchronized();
    let mut report = report_for(&file, s, &sync);
    let mut samples: Vec<GazeSample> = Vec::with_capacity(sync.time_s.len());
    for (k, &t) in sync.time_s.iter().enumerate() {
        let line = k as u64 + 1;
        let row = s.row(k);
        let eye = |i: usize| {
            let (x, y) = (row[cols[i]], row[cols[i + 1]]);
            (x.is_finite() && y.is_finite()).then_some([x * scale[0], y * scale[1]])
        };
        let point = if cols.len() == 2 {
            eye(0).map(|in_norm| gazeline_session::GazePoint {
                in_norm,
                left_eye_seen: true,
                right_eye_seen: true,
            })
        } else {
            crate::gaze_csv::combine(eye(0), eye(2))
        };
        if !t.is_finite() {
            report.drop_record(
                DropReason::NonFinite,
                line,
                format!("time stamp {t} is not finite"),
            );
            continue;
        }
        crate::push_gaze_sample(&mut samples, &mut report, line, t, clock, point);
    }
    Ok(crate::gaze_stream(samples, report))
}

/// The robot stream that `selector` names: channels labelled as RTDE fields
/// (`actual_TCP_pose_0..5` and/or `actual_q_0..5`, and the gripper column when it is in this
/// stream), each sample's time its synchronized time stamp.
pub fn read_robot(
    path: &Path,
    selector: &str,
    clock: &ClockMap,
    gripper_column: Option<&str>,
    tcp: TcpSource,
) -> Result<RobotStream> {
    let file = read(path)?;
    let s = numeric(&file, find_stream(&file, selector, "robot")?, "robot")?;
    if s.info.labels.len() != s.info.channel_count {
        return Err(Error::invalid(
            path,
            format!(
                "stream {:?} has {} channel labels for {} channels: the robot stream's channels must be labelled as RTDE fields (actual_TCP_pose_0 ... or actual_q_0 ...) in desc/channels",
                s.info.name,
                s.info.labels.len(),
                s.info.channel_count
            ),
        ));
    }
    let sync = s.synchronized();
    let report = report_for(&file, s, &sync);
    let rows = sync
        .time_s
        .iter()
        .enumerate()
        .map(|(k, &t)| (k as u64 + 1, t, s.row(k)));
    crate::rtde::read_numeric_rows(
        path,
        &format!("stream {:?}", s.info.name),
        &s.info.labels,
        rows,
        clock,
        gripper_column,
        tcp,
        report,
    )
}

/// One camera frame time from an XDF stream: the frame index and its time on the recorder's
/// clock (both eyes at once).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameTime {
    /// 1-based sample number in the stream.
    pub sample: u64,
    pub frame_index: Option<u64>,
    pub t_s: f64,
}

/// The frame times of the stream that `selector` names: one sample per frame pair, the frame
/// index in the channel labelled `frame_index` (else the first channel; strings are parsed),
/// the time its synchronized time stamp. Also the stream's report so far.
pub fn read_camera_times(path: &Path, selector: &str) -> Result<(Vec<FrameTime>, StreamReport)> {
    let file = read(path)?;
    let s = find_stream(&file, selector, "camera frame times")?;
    if s.info.channel_count == 0 {
        return Err(Error::invalid(
            path,
            format!(
                "stream {:?} has no channels: expected the frame index in a channel (labelled frame_index, or the first)",
                s.info.name
            ),
        ));
    }
    let col = s
        .info
        .labels
        .iter()
        .position(|l| l == "frame_index")
        .unwrap_or(0);
    let sync = s.synchronized();
    let report = report_for(&file, s, &sync);
    let frames = sync
        .time_s
        .iter()
        .enumerate()
        .map(|(k, &t)| {
            let frame_index = match &s.values {
                Values::Numeric(_) => {
                    let v = s.row(k)[col];
                    (v.is_finite() && v >= 0.0 && v.fract() == 0.0 && v < 9.0e15)
                        .then_some(v as u64)
                }
                Values::Strings(rows) => rows[k][col].trim().parse().ok(),
            };
            FrameTime {
                sample: k as u64 + 1,
                frame_index,
                t_s: t,
            }
        })
        .collect();
    Ok((frames, report))
}
