//! A gripper log of its own: a CSV with a `timestamp` column (seconds on the gripper logger's
//! clock, `robot.gripper.clock`) and the raw position column named in `session.toml`
//! (0 = open .. 255 = closed for a Robotiq 2F-85). Comma or space separated, any line ending.

use std::path::Path;

use crate::lines::{parse_f64, CsvFile, CsvLine};
use gazeline_base::clock::ClockMap;
use gazeline_base::error::Result;
use gazeline_session::{DropReason, GripperSample, GripperStream, StreamReport};

/// Read a gripper CSV; `column` holds the raw position.
pub fn read_gripper_csv(path: &Path, column: &str, clock: &ClockMap) -> Result<GripperStream> {
    let (mut csv, t_col, v_col) = open_gripper_csv(path, column)?;
    let width = csv.header.columns.len();
    let mut report = StreamReport::new(path);
    let mut samples: Vec<GripperSample> = Vec::new();
    csv.lines(&mut report, |line, report| {
        if let Some((t, raw)) = parse_row(&line, width, t_col, v_col, column, report) {
            let prev = samples.last().map(|p| (p.t_device_s, p.line));
            if super::drop_unless_increasing(report, line.no, t, prev) {
                return;
            }
            samples.push(GripperSample {
                line: line.no,
                t_device_s: t,
                t_session_s: clock.session_from_device(t),
                raw,
            });
        }
    })?;
    report.kept = samples.len() as u64;
    Ok(GripperStream { samples, report })
}

/// Open the CSV at its header and find the `timestamp` and `column` columns.
fn open_gripper_csv(path: &Path, column: &str) -> Result<(CsvFile, usize, usize)> {
    let csv = CsvFile::open_with(
        path,
        "gripper CSV (timestamp + position column)",
        None,
        &format!("empty file: expected a header with timestamp and {column}"),
    )?;
    let h = &csv.header;
    match h.positions(&["timestamp", column]) {
        Ok(found) => Ok((csv, found[0], found[1])),
        Err(missing) => Err(h.error(format!(
            "missing column {} (expected timestamp and the gripper column {column:?} from session.toml); columns found: {}",
            missing.join(", "),
            h.list(24)
        ))),
    }
}

/// A row's time and raw position, or `None` after dropping it. Only the field count is
/// checked, not the line end: a cut last row with every field is read.
fn parse_row(
    line: &CsvLine<'_>,
    width: usize,
    t_col: usize,
    v_col: usize,
    column: &str,
    report: &mut StreamReport,
) -> Option<(f64, f64)> {
    let (no, fields) = (line.no, line.fields);
    if fields.len() != width {
        report.drop_record(
            DropReason::Malformed,
            no,
            format!(
                "expected {width} fields like the header, got {}",
                fields.len()
            ),
        );
        return None;
    }
    let (Some(t), Some(raw)) = (
        fields.get(t_col).and_then(|f| parse_f64(f)),
        fields.get(v_col).and_then(|f| parse_f64(f)),
    ) else {
        let text = line.text;
        report.drop_record(
            DropReason::Malformed,
            no,
            format!("expected numbers in timestamp and {column}, got {text:?}"),
        );
        return None;
    };
    if !t.is_finite() || !raw.is_finite() {
        report.drop_record(
            DropReason::NonFinite,
            no,
            format!("timestamp {t} / {column} {raw} is not finite"),
        );
        return None;
    }
    Some((t, raw))
}
