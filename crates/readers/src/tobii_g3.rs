//! Tobii Pro Glasses 3 `gazedata`: JSON lines, gzip'ed (`gazedata.gz`) or plain, told apart by
//! the gzip magic bytes. Decoded as a stream, one line in memory at a time.
//!
//! `{"type":"gaze","timestamp":t,"data":{"gaze2d":[x,y],...,"eyeleft":{...},"eyeright":{...}}}`
//! with `t` in seconds from the recording start and `gaze2d` normalized to the displayed image
//! ((0, 0) top-left). `"data":{}` is a lost sample (kept with no point); an empty eye object is a
//! lost eye (the point is kept, that eye is flagged unseen).

use std::fs::File;
use std::io::{BufRead, BufReader, Read, Seek, SeekFrom};
use std::path::Path;

use flate2::read::MultiGzDecoder;
use serde::Deserialize;

use crate::lines::{open_input, LineReader, Next, RawLine};
use gazeline_base::clock::ClockMap;
use gazeline_base::error::{IoContext, Result};
use gazeline_session::{DropReason, GazePoint, GazeSample, GazeStream, StreamReport};

/// The two bytes every gzip member starts with.
pub const GZIP_MAGIC: [u8; 2] = [0x1f, 0x8b];

#[derive(Deserialize)]
struct G3Line {
    #[serde(rename = "type")]
    kind: String,
    timestamp: f64,
    data: G3Data,
}

#[derive(Deserialize)]
struct G3Data {
    #[serde(default)]
    gaze2d: Option<[f64; 2]>,
    #[serde(default)]
    eyeleft: Option<serde_json::Map<String, serde_json::Value>>,
    #[serde(default)]
    eyeright: Option<serde_json::Map<String, serde_json::Value>>,
}

/// Open a gazedata file as a line reader over its decoded text; `true` when it was gzip.
pub(crate) fn open_gazedata(path: &Path) -> Result<(LineReader<Box<dyn BufRead>>, bool)> {
    let mut file = open_input(path, "Tobii Glasses 3 gazedata (JSON lines, gzip or plain)")?;
    let mut magic = [0u8; 2];
    let n = read_up_to(&mut file, &mut magic).at(path)?;
    file.seek(SeekFrom::Start(0)).at(path)?;
    let gzip = n == 2 && magic == GZIP_MAGIC;
    let reader: Box<dyn BufRead> = if gzip {
        Box::new(BufReader::new(MultiGzDecoder::new(BufReader::new(file))))
    } else {
        Box::new(BufReader::new(file))
    };
    Ok((LineReader::new(reader, path), gzip))
}

fn read_up_to(file: &mut File, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut filled = 0;
    while filled < buf.len() {
        match file.read(&mut buf[filled..])? {
            0 => break,
            k => filled += k,
        }
    }
    Ok(filled)
}

/// Read a G3 gazedata file (gzip or plain).
pub fn read_gazedata(path: &Path, clock: &ClockMap) -> Result<GazeStream> {
    let (mut lines, gzip) = open_gazedata(path)?;
    let mut report = StreamReport::new(path);
    let mut samples: Vec<GazeSample> = Vec::new();
    loop {
        match lines.next_line()? {
            Next::Eof => break,
            Next::Truncated { partial } => {
                report.truncated = true;
                match partial {
                    Some(l) if !l.is_blank() => {
                        report.records += 1;
                        report.drop_record(
                            DropReason::Truncated,
                            l.no,
                            format!(
                                "{}: the last line is cut off ({} bytes)",
                                cut_off_what(gzip),
                                l.bytes.len()
                            ),
                        );
                    }
                    _ => {
                        let next = lines.line_no() + 1;
                        report.warn(next, format!("{}: stopped here", cut_off_what(gzip)));
                    }
                }
                break;
            }
            Next::Line(l) => {
                if l.is_blank() {
                    continue;
                }
                report.records += 1;
                take_line(&l, clock, &mut samples, &mut report);
            }
        }
    }
    report.kept = samples.len() as u64;
    Ok(GazeStream {
        samples,
        report,
        ..Default::default()
    })
}

fn cut_off_what(gzip: bool) -> &'static str {
    if gzip {
        "gzip stream ends early (truncated file)"
    } else {
        "file ends early"
    }
}

fn take_line(
    l: &RawLine<'_>,
    clock: &ClockMap,
    samples: &mut Vec<GazeSample>,
    report: &mut StreamReport,
) {
    let parsed: G3Line = match serde_json::from_slice(l.bytes) {
        Ok(p) => p,
        Err(e) => {
            if !l.complete {
                // A plain file cut in the middle of its last line.
                report.truncated = true;
                report.drop_record(
                    DropReason::Truncated,
                    l.no,
                    format!("the last line is cut off ({} bytes, {e})", l.bytes.len()),
                );
            } else {
                report.drop_record(
                    DropReason::Malformed,
                    l.no,
                    format!(
                        "expected a JSON object {{\"type\":\"gaze\",\"timestamp\":s,\"data\":{{...}}}}: {e}"
                    ),
                );
            }
            return;
        }
    };
    if parsed.kind != "gaze" {
        report.drop_record(
            DropReason::NotGaze,
            l.no,
            format!("line of type {:?}, not \"gaze\"", parsed.kind),
        );
        return;
    }
    let t = parsed.timestamp;
    let prev = samples.last().map(|p| (p.t_device_s, p.line));
    if super::drop_unless_increasing(report, l.no, t, prev) {
        return;
    }
    let seen = |eye: &Option<serde_json::Map<String, serde_json::Value>>| {
        eye.as_ref().is_some_and(|m| !m.is_empty())
    };
    let point = parsed.data.gaze2d.map(|in_norm| GazePoint {
        in_norm,
        left_eye_seen: seen(&parsed.data.eyeleft),
        right_eye_seen: seen(&parsed.data.eyeright),
    });
    samples.push(GazeSample {
        line: l.no,
        t_device_s: t,
        t_session_s: clock.session_from_device(t),
        point,
        point_right: None,
    });
}
