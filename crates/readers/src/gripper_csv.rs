//! A gripper log of its own: a CSV with a `timestamp` column (seconds on the gripper logger's
//! clock, `robot.gripper.clock`) and the raw position column named in `session.toml`
//! (0 = open .. 255 = closed for a Robotiq 2F-85). Comma or space separated, any line ending.

use std::path::Path;

use gazeline_base::clock::ClockMap;
use gazeline_base::error::{Error, Result};
use crate::lines::{list_columns, parse_f64, text_lines, Delimiter, Next};
use gazeline_session::{DropReason, GripperSample, GripperStream, StreamReport};

/// Read a gripper CSV; `column` holds the raw position.
pub fn read_gripper_csv(path: &Path, column: &str, clock: &ClockMap) -> Result<GripperStream> {
    let mut lines = text_lines(path, "gripper CSV (timestamp + position column)")?;
    let mut report = StreamReport::new(path);

    let (delim, width, t_col, v_col) = loop {
        match lines.next_line()? {
            Next::Line(l) if l.is_blank() => continue,
            Next::Line(l) => {
                let text = l
                    .text()
                    .map_err(|_| Error::parse(path, l.no, "header is not UTF-8 text"))?;
                let delim = Delimiter::sniff(text);
                let mut fields = Vec::new();
                delim.split(text, &mut fields);
                let columns: Vec<String> = fields.iter().map(|s| s.to_string()).collect();
                let t_col = columns.iter().position(|c| c == "timestamp");
                let v_col = columns.iter().position(|c| c == column);
                match (t_col, v_col) {
                    (Some(t), Some(v)) => break (delim, columns.len(), t, v),
                    _ => {
                        let missing: Vec<&str> = [("timestamp", t_col), (column, v_col)]
                            .iter()
                            .filter(|(_, i)| i.is_none())
                            .map(|(n, _)| *n)
                            .collect();
                        return Err(Error::parse(
                            path,
                            l.no,
                            format!(
                                "missing column {} (expected timestamp and the gripper column {column:?} from session.toml); columns found: {}",
                                missing.join(", "),
                                list_columns(&columns, 24)
                            ),
                        ));
                    }
                }
            }
            Next::Eof | Next::Truncated { .. } => {
                return Err(Error::parse(
                    path,
                    1,
                    format!("empty file: expected a header with timestamp and {column}"),
                ))
            }
        }
    };

    let mut samples: Vec<GripperSample> = Vec::new();
    // A text file has no truncation of its own: a cut last line shows up as a bad row.
    while let Next::Line(line) = lines.next_line()? {
        let mut fields = Vec::with_capacity(width);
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
        if fields.len() != width {
            report.drop_record(
                DropReason::Malformed,
                no,
                format!(
                    "expected {width} fields like the header, got {}",
                    fields.len()
                ),
            );
            continue;
        }
        let (Some(t), Some(raw)) = (
            fields.get(t_col).and_then(|f| parse_f64(f)),
            fields.get(v_col).and_then(|f| parse_f64(f)),
        ) else {
            report.drop_record(
                DropReason::Malformed,
                no,
                format!("expected numbers in timestamp and {column}, got {text:?}"),
            );
            continue;
        };
        if !t.is_finite() || !raw.is_finite() {
            report.drop_record(
                DropReason::NonFinite,
                no,
                format!("timestamp {t} / {column} {raw} is not finite"),
            );
            continue;
        }
        let prev = samples.last().map(|p| (p.t_device_s, p.line));
        if super::drop_unless_increasing(&mut report, no, t, prev) {
            continue;
        }
        samples.push(GripperSample {
            line: no,
            t_device_s: t,
            t_session_s: clock.session_from_device(t),
            raw,
        });
    }
    report.kept = samples.len() as u64;
    Ok(GripperStream { samples, report })
}
