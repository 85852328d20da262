//! Hardware sync lines: the edges of one TTL line as each device logged it, on that device's
//! clock. A lab wires a robot digital output to the eye tracker's sync input and drives it with
//! irregular pulses; the same edges then sit in both logs, and `gazeline clocks` finds the clock
//! mapping that lines them up (`docs/sync.md`).
//!
//! - Tobii Pro Glasses 3 `eventdata(.gz)`: JSON lines, `{"type":"syncport","timestamp":s,
//!   "data":{"direction":"in","value":1}}` (1 = line high), beside `"event"` lines of the API.
//! - UR RTDE CSV: a digital-output column, `actual_digital_output_bits` (a decimal bit mask,
//!   bit k = standard output k) or a Boolean register column (`True`/`False`), one row per
//!   controller sample; an edge is the first row that shows the new level.

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::lines::{CsvFile, Next};
use gazeline_base::error::{Error, Result};

/// The rising edges of a line in one device's log.
#[derive(Debug, Clone, PartialEq)]
pub struct LineEdges {
    pub file: PathBuf,
    /// Device time (s) and 1-based line of each rising edge, in file order.
    pub rising: Vec<(f64, u64)>,
    /// Falling edges seen (not used for the fit: a pulse's width is the driver's, not a time
    /// both devices saw independently).
    pub falling: u64,
    /// Lines or rows read, and the ones that could not be read (file:line: why, first few).
    pub records: u64,
    pub unreadable: Vec<String>,
    pub unreadable_count: u64,
    /// The median interval between rows (RTDE): how well an edge time is known.
    pub row_interval_s: Option<f64>,
}

impl LineEdges {
    fn new(file: &Path) -> LineEdges {
        LineEdges {
            file: file.to_path_buf(),
            rising: Vec::new(),
            falling: 0,
            records: 0,
            unreadable: Vec::new(),
            unreadable_count: 0,
            row_interval_s: None,
        }
    }

    fn unreadable(&mut self, line: u64, why: impl AsRef<str>) {
        let message = format!("{}:{line}: {}", self.file.display(), why.as_ref());
        self.note_unreadable(message);
    }

    /// Count one unreadable record; keep the first few messages (`file:line: why`).
    fn note_unreadable(&mut self, message: String) {
        self.unreadable_count += 1;
        if self.unreadable.len() < 5 {
            self.unreadable.push(message);
        }
    }
}

#[derive(Deserialize)]
struct G3Event {
    #[serde(rename = "type")]
    kind: String,
    timestamp: f64,
    #[serde(default)]
    data: serde_json::Value,
}

/// The sync-port edges of a Glasses 3 `eventdata` file (gzip or plain) in `direction` (`"in"`
/// for a line the glasses receive).
pub fn read_g3_syncport(path: &Path, direction: &str) -> Result<LineEdges> {
    let (mut lines, _gzip) = crate::tobii_g3::open_gazedata(path)?;
    let mut out = LineEdges::new(path);
    let mut level: Option<bool> = None;
    loop {
        let l = match lines.next_line()? {
            Next::Eof => break,
            Next::Truncated { .. } => {
                let no = lines.line_no() + 1;
                out.unreadable(no, "the file ends early (cut off)");
                break;
            }
            Next::Line(l) => l,
        };
        if l.is_blank() {
            continue;
        }
        out.records += 1;
        let e: G3Event = match serde_json::from_slice(l.bytes) {
            Ok(e) => e,
            Err(err) => {
                out.unreadable(l.no, format!("expected a JSON object {{\"type\":...,\"timestamp\":s,\"data\":{{...}}}}: {err}"));
                continue;
            }
        };
        if e.kind != "syncport"
            || e.data.get("direction").and_then(|d| d.as_str()) != Some(direction)
        {
            continue;
        }
        let Some(value) = e.data.get("value").and_then(|v| v.as_i64()) else {
            out.unreadable(
                l.no,
                "a syncport event without an integer data.value (0 or 1)",
            );
            continue;
        };
        if !e.timestamp.is_finite() {
            out.unreadable(l.no, format!("timestamp {} is not finite", e.timestamp));
            continue;
        }
        let high = value != 0;
        match (level, high) {
            (Some(true), true) | (Some(false), false) => {} // repeated level: no edge
            (_, true) => out.rising.push((e.timestamp, l.no)),
            (_, false) => out.falling += u64::from(level.is_some()),
        }
        level = Some(high);
    }
    Ok(out)
}

/// The edges of bit `bit` of `column` in an RTDE CSV (`timestamp` column required). The
/// first row is the starting level, not an edge.
pub fn read_rtde_bit(path: &Path, column: &str, bit: u32) -> Result<LineEdges> {
    let what = "robot RTDE CSV (record.py or ur_rtde output) with a timestamp column";
    let mut csv = CsvFile::open(path, what, None)?;
    let idx = csv.header.require(&["timestamp", column], what)?;
    let mut out = LineEdges::new(path);
    let mut report = gazeline_session::StreamReport::new(path);
    let mut level: Option<bool> = None;
    let mut times = Vec::new();
    let mut bad: Vec<(u64, String)> = Vec::new();
    csv.rows(&mut report, |no, f, _| {
        let t = f.get(idx[0]).and_then(|s| s.trim().parse::<f64>().ok());
        let raw = f.get(idx[1]).copied().unwrap_or("").trim();
        let high = match raw {
            "True" | "true" => Some(true),
            "False" | "false" => Some(false),
            _ => raw.parse::<u64>().ok().map(|v| (v >> bit) & 1 == 1),
        };
        let (Some(t), Some(high)) = (t.filter(|t| t.is_finite()), high) else {
            bad.push((
                no,
                format!("expected a finite timestamp and an integer bit mask or True/False in {column}, got {raw:?}"),
            ));
            return;
        };
        times.push(t);
        if level == Some(false) && high {
            out.rising.push((t, no));
        } else if level == Some(true) && !high {
            out.falling += 1;
        }
        level = Some(high);
    })?;
    out.records = report.records;
    for (no, why) in bad {
        out.unreadable(no, why);
    }
    // Rows of the wrong width, already "file:line: why".
    report
        .warnings
        .into_iter()
        .for_each(|w| out.note_unreadable(w));
    let mut dt: Vec<f64> = times.windows(2).map(|w| w[1] - w[0]).collect();
    dt.sort_by(f64::total_cmp);
    out.row_interval_s = dt.get(dt.len() / 2).copied();
    if level.is_none() {
        return Err(Error::invalid(
            path,
            format!("no readable row: expected rows with a timestamp and {column}"),
        ));
    }
    Ok(out)
}
