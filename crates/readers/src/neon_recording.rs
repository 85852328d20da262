//! Pupil Labs Neon's native recording folder, as the Neon Companion app writes it and Pupil
//! Labs' own reader (`pl-neon-recording`) reads it: binary streams split into parts, each part
//! a data file and a time file.
//!
//! Gaze (what gazeline reads):
//! - `gaze ps<N>.raw`: records of two little-endian `float32`, x and y in scene-camera pixels
//!   (origin top-left); `gaze ps<N>.time`: one little-endian `int64` per record, UTC ns of the
//!   Companion phone's clock. Parts are read in the order of N (numerically: `ps10` after
//!   `ps9`) and joined.
//! - `gaze_200hz.raw` + `gaze_200hz.time` (the 200 Hz gaze computed after the recording) win
//!   over the real-time parts when both files are there.
//! - `worn ps<N>.raw` (or `worn_200hz.raw`): one `uint8` per gaze record, on the gaze's time
//!   files (worn has no time file of its own); 0 = not worn, a lost sample.
//! - `<stream>.dtype` beside the parts, when present, states the record layout as a Python
//!   literal of a numpy dtype (`[('x', '<f4'), ('y', '<f4')]`); it overrides the default.
//!
//! Quirks and what gazeline does with them (pl-neon-recording silently cuts data and time to
//! the shorter; here nothing goes uncounted):
//! - Data and time of different lengths: the records without a partner are dropped as
//!   `truncated` (the recording stopped between the two writes). A file whose size is not a
//!   whole number of records ends in a partial record: it counts as a record of its side
//!   (and so, having no partner, as truncated), and a warning names the file.
//! - NaN or infinite coordinates: kept as lost samples (a gap, not a drop).
//! - Time going back or repeating: dropped as everywhere in gazeline.
//! - No worn files: every sample counts as worn, said in a warning.

use std::path::{Path, PathBuf};

use gazeline_base::clock::ClockMap;
use gazeline_base::error::{Error, IoContext, Result};
use gazeline_session::{DropReason, GazePoint, GazeSample, GazeStream, StreamReport};

/// Names of the gaze stream's files.
pub const GAZE_BASENAME: &str = "gaze";
pub const WORN_BASENAME: &str = "worn";
pub const GAZE_200HZ: &str = "gaze_200hz";
pub const WORN_200HZ: &str = "worn_200hz";

/// One stream's files: `(data, time)` pairs in part order.
#[derive(Debug, Clone, PartialEq)]
pub struct Parts {
    pub pairs: Vec<(PathBuf, PathBuf)>,
    /// Whether these are the 200 Hz files.
    pub hz200: bool,
}

/// Whether `dir` looks like a Neon recording (gaze parts or the 200 Hz gaze files).
pub fn is_neon_recording(dir: &Path) -> bool {
    dir.is_dir() && gaze_parts(dir).is_ok_and(|p| !p.pairs.is_empty())
}

/// The `<basename> ps<N>.<ext>` files of `dir`, by N.
pub(crate) fn numbered(dir: &Path, basename: &str, ext: &str) -> Result<Vec<(u64, PathBuf)>> {
    let prefix = format!("{basename} ps");
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).at(dir)? {
        let path = entry.at(dir)?.path();
        let Some(name) = path.file_name().and_then(|n| n.to_str()) else {
            continue;
        };
        let Some(n) = name
            .strip_prefix(&prefix)
            .and_then(|r| r.strip_suffix(ext))
            .and_then(|n| n.parse::<u64>().ok())
        else {
            continue;
        };
        out.push((n, path));
    }
    out.sort();
    Ok(out)
}

/// The gaze stream's files: the 200 Hz pair when both exist, else the real-time parts whose
/// time file exists (a data part without one is listed in the error when none is left).
pub fn gaze_parts(dir: &Path) -> Result<Parts> {
    let (raw, time) = (
        dir.join(format!("{GAZE_200HZ}.raw")),
        dir.join(format!("{GAZE_200HZ}.time")),
    );
    if raw.is_file() && time.is_file() {
        return Ok(Parts {
            pairs: vec![(raw, time)],
            hz200: true,
        });
    }
    let pairs = numbered(dir, GAZE_BASENAME, ".raw")?
        .into_iter()
        .map(|(_, raw)| {
            let time = raw.with_extension("time");
            (raw, time)
        })
        .filter(|(_, t)| t.is_file())
        .collect();
    Ok(Parts {
        pairs,
        hz200: false,
    })
}

/// The worn files matching `gaze`'s parts (same part numbers), or `None` when there are none.
fn worn_files(dir: &Path, gaze: &Parts) -> Result<Option<Vec<PathBuf>>> {
    if gaze.hz200 {
        let p = dir.join(format!("{WORN_200HZ}.raw"));
        return Ok(p.is_file().then(|| vec![p]));
    }
    let files: Vec<PathBuf> = gaze
        .pairs
        .iter()
        .map(|(raw, _)| {
            let name = raw
                .file_name()
                .and_then(|n| n.to_str())
                .unwrap_or_default()
                .replacen(GAZE_BASENAME, WORN_BASENAME, 1);
            raw.with_file_name(name)
        })
        .collect();
    if files.iter().all(|f| !f.is_file()) {
        return Ok(None);
    }
    if let Some(missing) = files.iter().find(|f| !f.is_file()) {
        return Err(Error::invalid(
            missing,
            "missing: the other gaze parts have a worn file, this part has none; restore it or remove every worn file",
        ));
    }
    Ok(Some(files))
}

/// A gaze record's layout: its size and where x and y sit, each `f32` or `f64`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Layout {
    size: usize,
    x: (usize, bool),
    y: (usize, bool),
}

const DEFAULT_LAYOUT: Layout = Layout {
    size: 8,
    x: (0, false),
    y: (4, false),
};

/// `<basename>.dtype` (a numpy dtype as a Python literal, e.g. `[('x', '<f4'), ('y', '<f4')]`)
/// to a layout; fields other than x and y are skipped over. `None` when there is no file.
fn read_layout(dir: &Path, basename: &str) -> Result<Option<Layout>> {
    let path = dir.join(format!("{basename}.dtype"));
    if !path.is_file() {
        return Ok(None);
    }
    let text = std::fs::read_to_string(&path).at(&path)?;
    let bad = |why: String| {
        Error::invalid(
            &path,
            format!("{why}; expected a numpy dtype list like [('x', '<f4'), ('y', '<f4')]"),
        )
    };
    let body = text
        .trim()
        .strip_prefix('[')
        .and_then(|t| t.strip_suffix(']'))
        .ok_or_else(|| bad(format!("{:?} is not a list", text.trim())))?;
    let (mut offset, mut x, mut y) = (0usize, None, None);
    for item in body.split(')').map(str::trim).filter(|s| !s.is_empty()) {
        let item = item.trim_start_matches(',').trim().trim_start_matches('(');
        let parts: Vec<&str> = item
            .split(',')
            .map(|s| s.trim().trim_matches(|c| c == '\'' || c == '"'))
            .collect();
        let [name, ty] = parts[..] else {
            return Err(bad(format!("field {item:?} is not (name, type)")));
        };
        let (size, wide) = match ty {
            "<f4" | "float32" => (4, false),
            "<f8" | "float64" => (8, true),
            other => {
                let size = other
                    .trim_start_matches(['<', '>', '|', '='])
                    .get(1..)
                    .and_then(|n| n.parse::<usize>().ok())
                    .ok_or_else(|| bad(format!("type {other:?} of field {name:?}")))?;
                if name == "x" || name == "y" {
                    return Err(bad(format!(
                        "field {name:?} is {other:?}; gazeline reads x and y as little-endian float32 or float64"
                    )));
                }
                (size, false)
            }
        };
        match name {
            "x" => x = Some((offset, wide)),
            "y" => y = Some((offset, wide)),
            _ => {}
        }
        offset += size;
    }
    match (x, y) {
        (Some(x), Some(y)) => Ok(Some(Layout { size: offset, x, y })),
        _ => Err(bad("no fields named x and y".to_string())),
    }
}

fn f(bytes: &[u8], (at, wide): (usize, bool)) -> f64 {
    if wide {
        let mut b = [0u8; 8];
        b.copy_from_slice(&bytes[at..at + 8]);
        f64::from_le_bytes(b)
    } else {
        let mut b = [0u8; 4];
        b.copy_from_slice(&bytes[at..at + 4]);
        f64::from(f32::from_le_bytes(b))
    }
}

/// The whole records of `files`, each `size` bytes, joined into one buffer, and how many
/// files end in a partial record (each one named in a warning of `report`).
fn records(files: &[PathBuf], size: usize, report: &mut StreamReport) -> Result<(Vec<u8>, usize)> {
    let (mut out, mut partial) = (Vec::new(), 0);
    for file in files {
        let bytes = std::fs::read(file).at(file)?;
        let whole = bytes.len() / size * size;
        out.extend_from_slice(&bytes[..whole]);
        if whole < bytes.len() {
            partial += 1;
            let name = file
                .file_name()
                .map(|n| n.to_string_lossy())
                .unwrap_or_default();
            report.warn_file(format!(
                "`{name}` ends with {} byte(s) of a partial record",
                bytes.len() - whole
            ));
        }
    }
    Ok((out, partial))
}

/// Read a Neon recording folder's gaze (see the module doc). `size_px`: the scene camera's
/// image size (the pixels are divided by it; Neon's is 1600 x 1200). Device time is UTC
/// seconds of the phone's clock. A sample's `line` is its record number, 1-based, across
/// the parts.
pub fn read_gaze(dir: &Path, clock: &ClockMap, size_px: [u32; 2]) -> Result<GazeStream> {
    let parts = gaze_parts(dir)?;
    if parts.pairs.is_empty() {
        return Err(Error::invalid(
            dir,
            format!(
                "no Neon gaze: expected `{GAZE_BASENAME} ps1.raw` with `{GAZE_BASENAME} ps1.time` (or `{GAZE_200HZ}.raw` with `{GAZE_200HZ}.time`) in this folder"
            ),
        ));
    }
    let basename = if parts.hz200 {
        GAZE_200HZ
    } else {
        GAZE_BASENAME
    };
    let layout = read_layout(dir, basename)?.unwrap_or(DEFAULT_LAYOUT);
    let mut report = StreamReport::new(dir);
    let data_files: Vec<PathBuf> = parts.pairs.iter().map(|p| p.0.clone()).collect();
    let time_files: Vec<PathBuf> = parts.pairs.iter().map(|p| p.1.clone()).collect();
    let (data, data_cut) = records(&data_files, layout.size, &mut report)?;
    let (times, time_cut) = records(&time_files, 8, &mut report)?;
    let data: Vec<&[u8]> = data.chunks_exact(layout.size).collect();
    let times: Vec<&[u8]> = times.chunks_exact(8).collect();
    let worn = match worn_files(dir, &parts)? {
        Some(files) => Some(records(&files, 1, &mut report)?.0),
        None => {
            report.warn_file(
                "no worn files: every sample is taken as worn (Neon writes `worn ps<N>.raw` beside the gaze)",
            );
            None
        }
    };
    // A partial record is a record cut off: it counts on its file's side, then the longer
    // side's records are the stream's records, and those without a partner are truncated.
    let data_records = data.len() + data_cut;
    let time_records = times.len() + time_cut;
    let n = data.len().min(times.len());
    report.records = data_records.max(time_records) as u64;
    let unpaired = report.records - n as u64;
    if unpaired > 0 {
        *report.dropped.entry(DropReason::Truncated).or_insert(0) += unpaired;
        report.warn(
            n as u64 + 1,
            format!(
                "{unpaired} record(s) at the end without a partner (gaze {data_records} records, time {time_records}): the recording stopped between the two writes"
            ),
        );
    }
    if let Some(w) = &worn {
        if w.len() < n {
            report.warn(
                w.len() as u64 + 1,
                format!(
                    "worn has {} records for {n} gaze records: the ones after it count as worn",
                    w.len()
                ),
            );
        }
    }
    let scale = [
        1.0 / f64::from(size_px[0].max(1)),
        1.0 / f64::from(size_px[1].max(1)),
    ];
    let mut samples: Vec<GazeSample> = Vec::with_capacity(n);
    for k in 0..n {
        let line = k as u64 + 1;
        let mut b = [0u8; 8];
        b.copy_from_slice(times[k]);
        let t = crate::pupil_cloud::ns_to_s(i64::from_le_bytes(b));
        let (x, y) = (f(data[k], layout.x), f(data[k], layout.y));
        let worn_here = worn.as_ref().and_then(|w| w.get(k)).is_none_or(|&v| v != 0);
        let point = (worn_here && x.is_finite() && y.is_finite()).then_some(GazePoint {
            in_norm: [x * scale[0], y * scale[1]],
            // Neon's gaze is binocular: both eye cameras feed every sample.
            left_eye_seen: true,
            right_eye_seen: true,
        });
        crate::push_gaze_sample(&mut samples, &mut report, line, t, clock, point);
    }
    Ok(crate::gaze_stream(samples, report))
}
