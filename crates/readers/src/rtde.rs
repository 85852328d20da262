//! Universal Robots RTDE `record.py` CSV: a header of RTDE field names (vectors as
//! `name_0..name_5`), then one row per package. Space separated as upstream writes it (runs of
//! spaces accepted), comma separated when the header has commas (forks, ur_rtde). Any number of
//! `\r` before the `\n` (Windows `record.py` writes `\r\r\n`). Floats in Python `repr`.
//!
//! The same reader takes SDU `ur_rtde` `startFileRecording` files (comma, 6 decimals; its timer
//! repeats rows, dropped as duplicate timestamps, and skips some, seen as gaps), files without
//! `timestamp` (row k at `k / robot.rate_hz`), and joint-only files (TCP by UR5 forward
//! kinematics; where a file has both, [`FkCheck`] says how well they agree).

use std::path::Path;

use crate::lines::{parse_f64, CsvFile, CsvHeader};
use gazeline_base::clock::ClockMap;
use gazeline_base::error::{Error, Result};
use gazeline_base::kinematics::ur5_forward_kinematics;
use gazeline_session::config::TcpSource;
use gazeline_session::{
    DropReason, FkCheck, GripperSample, GripperStream, RobotSample, RobotStream, RobotTime,
    StreamReport, TcpFrom,
};

/// The TCP pose columns (x, y, z in m, rotation vector in rad, base frame).
pub const POSE_COLUMNS: [&str; 6] = [
    "actual_TCP_pose_0",
    "actual_TCP_pose_1",
    "actual_TCP_pose_2",
    "actual_TCP_pose_3",
    "actual_TCP_pose_4",
    "actual_TCP_pose_5",
];

/// How rows get their time and TCP pose beyond what the file says.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RtdeOptions {
    /// Rows per second when the file has no `timestamp` column (`robot.rate_hz`).
    pub rate_hz: Option<f64>,
    pub tcp: TcpSource,
    /// Without `timestamp` and `rate_hz`, number the rows 0, 1, 2 ... s instead of failing
    /// (`inspect` on a lone file, which then says the rate is unknown).
    pub allow_row_index_time: bool,
}

/// Where the needed values sit in a row.
struct Layout {
    /// `None`: no timestamp column, row k is at `k * dt_s`.
    timestamp: Option<usize>,
    dt_s: f64,
    pose: Option<[usize; 6]>,
    joints: Option<[usize; 6]>,
    /// TCP from the joints (forward kinematics) rather than the pose columns.
    use_fk: bool,
    gripper: Option<usize>,
    width: usize,
}

/// Read an RTDE CSV with its timestamps and pose columns (`record.py` default recipe).
/// `gripper_column`: the raw gripper position column in this file (`robot.gripper.column`
/// when the gripper has no file of its own); it must exist when given.
pub fn read_rtde(
    path: &Path,
    clock: &ClockMap,
    gripper_column: Option<&str>,
) -> Result<RobotStream> {
    read_rtde_with(path, clock, gripper_column, &RtdeOptions::default())
}

/// Read an RTDE or `ur_rtde` CSV; `opts` covers files without `timestamp` or without the
/// TCP pose (joint-only recipes, whose TCP comes from UR5 forward kinematics).
pub fn read_rtde_with(
    path: &Path,
    clock: &ClockMap,
    gripper_column: Option<&str>,
    opts: &RtdeOptions,
) -> Result<RobotStream> {
    let mut csv = CsvFile::open_with(
        path,
        "robot RTDE CSV (record.py or ur_rtde output)",
        None,
        "empty file: expected a header of RTDE field names (timestamp actual_TCP_pose_0 ...)",
    )?;
    let layout = Layout::of_header(&csv.header, gripper_column, opts)?;
    let time = match (layout.timestamp, opts.rate_hz) {
        (Some(_), _) => RobotTime::TimestampColumn,
        (None, Some(rate_hz)) => RobotTime::FixedRate { rate_hz },
        (None, None) => RobotTime::RowIndex,
    };
    let tcp = if layout.use_fk {
        TcpFrom::ForwardKinematics
    } else {
        TcpFrom::PoseColumns
    };
    let mut fk_check = (layout.pose.is_some() && layout.joints.is_some()).then(FkCheck::default);
    let mut report = StreamReport::new(path);
    let samples = read_samples(&mut csv, &layout, clock, &mut report, &mut fk_check)?;
    report.kept = samples.len() as u64;
    Ok(RobotStream {
        samples,
        report,
        columns: csv.header.columns,
        time,
        tcp,
        fk_check,
    })
}

impl Layout {
    /// Find the columns a row is read from, with the checks that make a header unusable.
    fn of_header(
        h: &CsvHeader,
        gripper_column: Option<&str>,
        opts: &RtdeOptions,
    ) -> Result<Layout> {
        if h.columns.first().and_then(|c| parse_f64(c)).is_some() {
            return Err(h.error(format!(
                "missing header: expected RTDE field names (timestamp actual_TCP_pose_0 ...), found numbers {}",
                h.list(4)
            )));
        }
        let (pose, joints, use_fk) = tcp_columns(h, opts.tcp)?;
        let (timestamp, dt_s) = row_time(h, opts)?;
        let gripper = match gripper_column {
            None => None,
            Some(name) => Some(h.find(name).ok_or_else(|| {
                h.error(format!(
                    "missing gripper column {name:?} (robot.gripper.column in session.toml); columns found: {}",
                    h.list(24)
                ))
            })?),
        };
        Ok(Layout {
            timestamp,
            dt_s,
            pose,
            joints,
            use_fk,
            gripper,
            width: h.columns.len(),
        })
    }
}

/// `prefix_0` .. `prefix_5`: the six columns of an RTDE vector field.
fn names6(prefix: &str) -> Vec<String> {
    (0..6).map(|j| format!("{prefix}_{j}")).collect()
}

/// The positions of the six columns of `prefix`, if all are there.
fn idx6(h: &CsvHeader, prefix: &str) -> Option<[usize; 6]> {
    let mut out = [0usize; 6];
    for (j, slot) in out.iter_mut().enumerate() {
        *slot = h.find(&format!("{prefix}_{j}"))?;
    }
    Some(out)
}

/// The error naming the columns of `names` that the header lacks; `why` follows the names.
fn missing_columns(h: &CsvHeader, names: &[String], why: &str) -> Error {
    let missing: Vec<&str> = names
        .iter()
        .map(String::as_str)
        .filter(|c| h.find(c).is_none())
        .collect();
    h.error(format!(
        "missing required column{} {}{why}; columns found: {}",
        if missing.len() > 1 { "s" } else { "" },
        missing.join(", "),
        h.list(24)
    ))
}

/// The pose and joint columns, and whether the TCP comes from the joints (`robot.tcp`).
fn tcp_columns(
    h: &CsvHeader,
    tcp: TcpSource,
) -> Result<(Option<[usize; 6]>, Option<[usize; 6]>, bool)> {
    let pose = idx6(h, "actual_TCP_pose");
    let joints = idx6(h, "actual_q");
    let no_pose = |why: &str| missing_columns(h, &names6("actual_TCP_pose"), why);
    let use_fk = match tcp {
        TcpSource::PoseColumns => {
            if pose.is_none() {
                return Err(no_pose(""));
            }
            false
        }
        TcpSource::ForwardKinematics => {
            if joints.is_none() {
                return Err(missing_columns(
                    h,
                    &names6("actual_q"),
                    " (robot.tcp = \"forward_kinematics\" needs the joint angles)",
                ));
            }
            true
        }
        // Only a recipe without any pose column is joint-only; a partial pose is a broken file.
        TcpSource::Auto => {
            let any_pose = h.columns.iter().any(|c| c.starts_with("actual_TCP_pose_"));
            match (pose, joints) {
                (Some(_), _) => false,
                (None, Some(_)) if !any_pose => true,
                (None, Some(_)) => return Err(no_pose("")),
                (None, None) => {
                    return Err(no_pose(
                        " (or actual_q_0..5 for the TCP by UR5 forward kinematics)",
                    ))
                }
            }
        }
    };
    Ok((pose, joints, use_fk))
}

/// The timestamp column, or the time step between rows when there is none (`robot.rate_hz`,
/// or 1 s for row-index time).
fn row_time(h: &CsvHeader, opts: &RtdeOptions) -> Result<(Option<usize>, f64)> {
    let timestamp = h.find("timestamp");
    let dt_s = match (timestamp, opts.rate_hz) {
        (Some(_), _) => 0.0,
        (None, Some(rate)) if rate.is_finite() && rate > 0.0 => 1.0 / rate,
        (None, Some(rate)) => {
            return Err(Error::invalid(
                &h.path,
                format!("robot.rate_hz = {rate} in session.toml: expected a rate above 0 rows per second"),
            ))
        }
        (None, None) if opts.allow_row_index_time => 1.0,
        (None, None) => {
            return Err(h.error(format!(
                "no timestamp column: give the recording rate as robot.rate_hz in session.toml (rows per second, e.g. 125 or 500); columns found: {}",
                h.list(24)
            )))
        }
    };
    Ok((timestamp, dt_s))
}

/// Every data row as a robot sample, or dropped and counted in `report`.
fn read_samples(
    csv: &mut CsvFile,
    layout: &Layout,
    clock: &ClockMap,
    report: &mut StreamReport,
    fk_check: &mut Option<FkCheck>,
) -> Result<Vec<RobotSample>> {
    let mut samples: Vec<RobotSample> = Vec::new();
    // The closure names columns in messages while `lines` holds the file.
    let columns = csv.header.columns.clone();
    csv.lines(report, |line, report| {
        // Without timestamps a row's time is its place among the data rows, bad rows included.
        let row_index = report.records - 1;
        let width = layout.width;
        if line.drop_unless_whole(width, report, |got| {
            format!("expected {width} fields like the header, got {got}")
        }) {
            return;
        }
        let no = line.no;
        let cell = |col: usize| {
            (
                columns.get(col).map_or("?", |s| s.as_str()),
                line.fields.get(col).copied().unwrap_or(""),
            )
        };
        let fields = line.fields;
        match parse_row(
            |col| fields.get(col).and_then(|f| parse_f64(f)),
            layout,
            row_index,
        ) {
            Err(RowError::NotANumber(col)) => {
                let (name, value) = cell(col);
                report.drop_record(
                    DropReason::Malformed,
                    no,
                    format!("column {name}: expected a number, got {value:?}"),
                );
            }
            Err(RowError::NonFinite(col)) => {
                let (name, value) = cell(col);
                report.drop_record(
                    DropReason::NonFinite,
                    no,
                    format!("column {name} is {value}"),
                );
            }
            Ok(row) => {
                let prev = samples.last().map(|p| (p.t_device_s, p.line));
                if super::drop_unless_increasing(report, no, row.t, prev) {
                    return;
                }
                samples.push(sample_of(&row, no, layout, clock, fk_check));
            }
        }
    })?;
    Ok(samples)
}

/// The robot sample of a parsed row: its TCP from the pose columns or by forward kinematics,
/// and the two compared when the file has both.
fn sample_of(
    row: &Row,
    no: u64,
    layout: &Layout,
    clock: &ClockMap,
    fk_check: &mut Option<FkCheck>,
) -> RobotSample {
    let (tcp_in_base_m, tcp_rotvec_rad) = match (layout.use_fk, row.joints) {
        (true, Some(q)) => {
            let (p, rot) = ur5_forward_kinematics(q);
            (p, rot.to_rotvec())
        }
        _ => (
            [row.pose[0], row.pose[1], row.pose[2]],
            [row.pose[3], row.pose[4], row.pose[5]],
        ),
    };
    if let (Some(check), Some(q), Some(_)) = (fk_check.as_mut(), row.joints, layout.pose) {
        check.add(&row.pose, q);
    }
    RobotSample {
        line: no,
        t_device_s: row.t,
        t_session_s: clock.session_from_device(row.t),
        tcp_in_base_m,
        tcp_rotvec_rad,
        joints_rad: row.joints,
        gripper_raw: row.gripper,
    }
}

struct Row {
    t: f64,
    pose: [f64; 6],
    joints: Option<[f64; 6]>,
    /// `None` when the column is absent or its value is not a finite number: the robot row is
    /// still good, only the gripper sample is lost (see [`gripper_from_robot`]).
    gripper: Option<f64>,
}

enum RowError {
    NotANumber(usize),
    NonFinite(usize),
}

/// A row's values by `layout`, or the first column that is not a finite number. `cell`: the
/// number in a column, `None` when it is not one.
fn parse_row(
    cell: impl Fn(usize) -> Option<f64>,
    layout: &Layout,
    row_index: u64,
) -> std::result::Result<Row, RowError> {
    let num = |col: usize| -> std::result::Result<f64, RowError> {
        let v = cell(col).ok_or(RowError::NotANumber(col))?;
        if v.is_finite() {
            Ok(v)
        } else {
            Err(RowError::NonFinite(col))
        }
    };
    let t = match layout.timestamp {
        Some(col) => num(col)?,
        None => row_index as f64 * layout.dt_s,
    };
    let six = |cols: Option<[usize; 6]>| -> std::result::Result<Option<[f64; 6]>, RowError> {
        let Some(cols) = cols else { return Ok(None) };
        let mut v = [0.0; 6];
        for (x, &col) in v.iter_mut().zip(&cols) {
            *x = num(col)?;
        }
        Ok(Some(v))
    };
    let pose = six(layout.pose)?.unwrap_or([0.0; 6]);
    let joints = six(layout.joints)?;
    let gripper = layout.gripper.and_then(&cell).filter(|v| v.is_finite());
    Ok(Row {
        t,
        pose,
        joints,
        gripper,
    })
}

/// Robot samples from rows that are numbers already: an XDF stream whose channels are labelled
/// as RTDE fields (`names`), each row its record number, time and values. The columns are
/// chosen as for a CSV (pose columns, or the joints by forward kinematics; the gripper column);
/// `what` names the stream in errors; `report` has the stream's records so far.
#[allow(clippy::too_many_arguments)]
pub(crate) fn read_numeric_rows<'a>(
    path: &Path,
    what: &str,
    names: &[String],
    rows: impl Iterator<Item = (u64, f64, &'a [f64])>,
    clock: &ClockMap,
    gripper_column: Option<&str>,
    tcp: TcpSource,
    mut report: StreamReport,
) -> Result<RobotStream> {
    // Column 0 is the time stamp; the channels follow.
    let mut columns = vec!["timestamp".to_string()];
    columns.extend(names.iter().cloned());
    let header = CsvHeader {
        path: path.to_path_buf(),
        line: 0,
        columns,
        delim: crate::lines::Delimiter::Comma,
    };
    let opts = RtdeOptions {
        tcp,
        ..Default::default()
    };
    let layout = Layout::of_header(&header, gripper_column, &opts).map_err(|e| match e {
        Error::Parse { message, .. } => Error::invalid(
            path,
            format!("{what}: {message} (the stream's channel labels are its columns)"),
        ),
        other => other,
    })?;
    let mut fk_check = (layout.pose.is_some() && layout.joints.is_some()).then(FkCheck::default);
    let mut samples: Vec<RobotSample> = Vec::new();
    for (no, t, values) in rows {
        let cell = |col: usize| {
            if col == 0 {
                Some(t)
            } else {
                values.get(col - 1).copied()
            }
        };
        match parse_row(cell, &layout, no - 1) {
            Err(RowError::NotANumber(col) | RowError::NonFinite(col)) => report.drop_record(
                DropReason::NonFinite,
                no,
                format!(
                    "{what} sample {no}: channel {} is not a finite number",
                    header.columns.get(col).map_or("?", |s| s.as_str())
                ),
            ),
            Ok(row) => {
                let prev = samples.last().map(|p| (p.t_device_s, p.line));
                if super::drop_unless_increasing(&mut report, no, row.t, prev) {
                    continue;
                }
                samples.push(sample_of(&row, no, &layout, clock, &mut fk_check));
            }
        }
    }
    report.kept = samples.len() as u64;
    Ok(RobotStream {
        samples,
        report,
        columns: names.to_vec(),
        time: RobotTime::TimestampColumn,
        tcp: if layout.use_fk {
            TcpFrom::ForwardKinematics
        } else {
            TcpFrom::PoseColumns
        },
        fk_check,
    })
}

/// The gripper stream of a robot file that carries the gripper column: one record per kept
/// robot row; a row whose gripper value is not a finite number is dropped here only.
pub fn gripper_from_robot(robot: &RobotStream, column: &str) -> GripperStream {
    let mut report = StreamReport::new(&robot.report.file);
    let mut samples = Vec::with_capacity(robot.samples.len());
    for s in &robot.samples {
        report.records += 1;
        match s.gripper_raw {
            Some(raw) => samples.push(GripperSample {
                line: s.line,
                t_device_s: s.t_device_s,
                t_session_s: s.t_session_s,
                raw,
            }),
            None => report.drop_record(
                DropReason::NonFinite,
                s.line,
                format!("gripper column {column:?} is not a finite number"),
            ),
        }
    }
    report.kept = samples.len() as u64;
    GripperStream { samples, report }
}
