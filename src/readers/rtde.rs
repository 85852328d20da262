//! Universal Robots RTDE `record.py` CSV: a header of RTDE field names (vectors as
//! `name_0..name_5`), then one row per package. Space separated as upstream writes it (runs of
//! spaces accepted), comma separated when the header has commas (forks, ur_rtde). Any number of
//! `\r` before the `\n` (Windows `record.py` writes `\r\r\n`). Floats in Python `repr`.

use std::path::Path;

use crate::clock::ClockMap;
use crate::error::{Error, Result};
use crate::readers::lines::{list_columns, parse_f64, text_lines, Delimiter, Next};
use crate::session::{
    DropReason, GripperSample, GripperStream, RobotSample, RobotStream, StreamReport,
};

/// The columns a robot file must have.
pub const REQUIRED_COLUMNS: [&str; 7] = [
    "timestamp",
    "actual_TCP_pose_0",
    "actual_TCP_pose_1",
    "actual_TCP_pose_2",
    "actual_TCP_pose_3",
    "actual_TCP_pose_4",
    "actual_TCP_pose_5",
];

/// Where the needed values sit in a row.
struct Layout {
    timestamp: usize,
    pose: [usize; 6],
    joints: Option<[usize; 6]>,
    gripper: Option<usize>,
    width: usize,
}

/// Read an RTDE CSV. `gripper_column`: the raw gripper position column in this file
/// (`robot.gripper.column` when the gripper has no file of its own); it must exist when given.
pub fn read_rtde(
    path: &Path,
    clock: &ClockMap,
    gripper_column: Option<&str>,
) -> Result<RobotStream> {
    let mut lines = text_lines(path, "robot RTDE CSV (record.py output)")?;
    let mut report = StreamReport::new(path);

    // Header: the first non-blank line.
    let (header_no, header) = loop {
        match lines.next_line()? {
            Next::Line(l) if l.is_blank() => continue,
            Next::Line(l) => {
                let text = l
                    .text()
                    .map_err(|_| Error::parse(path, l.no, "header is not UTF-8 text"))?;
                break (l.no, text.to_string());
            }
            Next::Eof | Next::Truncated { .. } => {
                return Err(Error::parse(
                    path,
                    1,
                    "empty file: expected a header of RTDE field names (timestamp actual_TCP_pose_0 ...)",
                ))
            }
        }
    };
    let delim = Delimiter::sniff(&header);
    let mut fields = Vec::new();
    delim.split(&header, &mut fields);
    let columns: Vec<String> = fields.iter().map(|s| s.to_string()).collect();
    if columns.first().and_then(|c| parse_f64(c)).is_some() {
        return Err(Error::parse(
            path,
            header_no,
            format!(
                "missing header: expected RTDE field names (timestamp actual_TCP_pose_0 ...), found numbers {}",
                list_columns(&columns, 4)
            ),
        ));
    }
    let find = |name: &str| columns.iter().position(|c| c == name);
    let missing: Vec<&str> = REQUIRED_COLUMNS
        .iter()
        .copied()
        .filter(|c| find(c).is_none())
        .collect();
    if !missing.is_empty() {
        return Err(Error::parse(
            path,
            header_no,
            format!(
                "missing required column{} {}; columns found: {}",
                if missing.len() > 1 { "s" } else { "" },
                missing.join(", "),
                list_columns(&columns, 24)
            ),
        ));
    }
    let gripper = match gripper_column {
        None => None,
        Some(name) => Some(find(name).ok_or_else(|| {
            Error::parse(
                path,
                header_no,
                format!(
                    "missing gripper column {name:?} (robot.gripper.column in session.toml); columns found: {}",
                    list_columns(&columns, 24)
                ),
            )
        })?),
    };
    let idx6 = |prefix: &str| -> Option<[usize; 6]> {
        let mut out = [0usize; 6];
        for (j, slot) in out.iter_mut().enumerate() {
            *slot = find(&format!("{prefix}_{j}"))?;
        }
        Some(out)
    };
    let layout = Layout {
        timestamp: find("timestamp").unwrap_or(0),
        pose: idx6("actual_TCP_pose").unwrap_or([0; 6]),
        joints: idx6("actual_q"),
        gripper,
        width: columns.len(),
    };

    let mut samples: Vec<RobotSample> = Vec::new();
    // A text file has no truncation of its own: a cut last line shows up as a bad row.
    while let Next::Line(line) = lines.next_line()? {
        let mut fields = Vec::with_capacity(layout.width);
        if line.is_blank() {
            continue;
        }
        report.records += 1;
        let no = line.no;
        let Ok(text) = line.text() else {
            report.drop_record(DropReason::Malformed, no, "not UTF-8 text");
            continue;
        };
        delim.split(text, &mut fields);
        if fields.len() != layout.width {
            if line.complete {
                report.drop_record(
                    DropReason::Malformed,
                    no,
                    format!(
                        "expected {} fields like the header, got {}",
                        layout.width,
                        fields.len()
                    ),
                );
            } else {
                // The file ends in the middle of its last row (a recorder killed mid-write).
                report.truncated = true;
                report.drop_record(
                    DropReason::Truncated,
                    no,
                    format!(
                        "the last line is cut off: {} of {} fields and no line end",
                        fields.len(),
                        layout.width
                    ),
                );
            }
            continue;
        }
        match parse_row(&fields, &layout) {
            Err(RowError::NotANumber(col)) => {
                report.drop_record(
                    DropReason::Malformed,
                    no,
                    format!(
                        "column {}: expected a number, got {:?}",
                        columns.get(col).map_or("?", |s| s.as_str()),
                        fields.get(col).copied().unwrap_or("")
                    ),
                );
            }
            Err(RowError::NonFinite(col)) => {
                report.drop_record(
                    DropReason::NonFinite,
                    no,
                    format!(
                        "column {} is {}",
                        columns.get(col).map_or("?", |s| s.as_str()),
                        fields.get(col).copied().unwrap_or("")
                    ),
                );
            }
            Ok(row) => {
                let prev = samples.last().map(|p| (p.t_device_s, p.line));
                if super::drop_unless_increasing(&mut report, no, row.t, prev) {
                    continue;
                }
                samples.push(RobotSample {
                    line: no,
                    t_device_s: row.t,
                    t_session_s: clock.session_from_device(row.t),
                    tcp_in_base_m: [row.pose[0], row.pose[1], row.pose[2]],
                    tcp_rotvec_rad: [row.pose[3], row.pose[4], row.pose[5]],
                    joints_rad: row.joints,
                    gripper_raw: row.gripper,
                });
            }
        }
    }
    report.kept = samples.len() as u64;
    Ok(RobotStream {
        samples,
        report,
        columns,
    })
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

fn parse_row(fields: &[&str], layout: &Layout) -> std::result::Result<Row, RowError> {
    let num = |col: usize| -> std::result::Result<f64, RowError> {
        let v = fields
            .get(col)
            .and_then(|f| parse_f64(f))
            .ok_or(RowError::NotANumber(col))?;
        if v.is_finite() {
            Ok(v)
        } else {
            Err(RowError::NonFinite(col))
        }
    };
    let t = num(layout.timestamp)?;
    let mut pose = [0.0; 6];
    for (p, &col) in pose.iter_mut().zip(&layout.pose) {
        *p = num(col)?;
    }
    let joints = match layout.joints {
        None => None,
        Some(cols) => {
            let mut q = [0.0; 6];
            for (v, &col) in q.iter_mut().zip(&cols) {
                *v = num(col)?;
            }
            Some(q)
        }
    };
    let gripper = layout
        .gripper
        .and_then(|col| fields.get(col).and_then(|f| parse_f64(f)))
        .filter(|v| v.is_finite());
    Ok(Row {
        t,
        pose,
        joints,
        gripper,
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
