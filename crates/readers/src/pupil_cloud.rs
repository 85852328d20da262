//! Pupil Labs Cloud exports (Neon, Invisible): the "Timeseries" download, one folder per
//! recording with `gaze.csv`, `blinks.csv`, `world_timestamps.csv` and more.
//!
//! `gaze.csv`: `section id,recording id,timestamp [ns],gaze x [px],gaze y [px],worn,fixation
//! id,blink id,azimuth [deg],elevation [deg]`. Times are UTC nanoseconds of the Companion
//! phone's clock; the point is in scene-camera pixels, origin top-left. The file has no NaN
//! and no confidence: a sample is lost when the glasses were not worn (`worn` 0) or it falls
//! in a blink (its `blink id` cell, or an interval of `blinks.csv`), and those rows keep
//! finite coordinates, so the reader, not the data, must drop the point.

use std::path::Path;

use crate::gaze_csv::{read_rows, Row};
use crate::lines::{number, number_or_empty, CsvFile};
use gazeline_base::clock::ClockMap;
use gazeline_base::error::{Error, Result};
use gazeline_session::{GazePoint, GazeStream, StreamReport};

/// The columns of Pupil Cloud's `gaze.csv` that gazeline reads.
pub const GAZE_COLUMNS: [&str; 5] = [
    "timestamp [ns]",
    "gaze x [px]",
    "gaze y [px]",
    "worn",
    "blink id",
];
/// The columns of `blinks.csv` that gazeline reads.
pub const BLINK_COLUMNS: [&str; 3] = ["blink id", "start timestamp [ns]", "end timestamp [ns]"];
/// The blinks file beside `gaze.csv` in a Cloud download.
pub const BLINKS_FILE: &str = "blinks.csv";
/// Scene-camera sizes (px) of the two devices, for `gaze.image_size_px`.
pub const NEON_SCENE_PX: [u32; 2] = [1600, 1200];
pub const INVISIBLE_SCENE_PX: [u32; 2] = [1088, 1080];

/// One blink: `[start, end]` in UTC ns, both ends inside.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Blink {
    pub start_ns: i64,
    pub end_ns: i64,
}

/// Read `blinks.csv`. A row that cannot be read is an error naming its line: a blink lost
/// unseen would leave closed-eye samples in the gaze.
pub fn read_blinks(path: &Path) -> Result<Vec<Blink>> {
    let what = "Pupil Cloud blinks.csv (section id,recording id,blink id,start timestamp [ns],end timestamp [ns],duration [ms])";
    let mut csv = CsvFile::open(path, what, None)?;
    let idx = csv.header.require(&BLINK_COLUMNS, what)?;
    let width = csv.header.columns.len();
    let mut report = StreamReport::new(path);
    let mut blinks = Vec::new();
    let mut bad: Option<(u64, String)> = None;
    csv.lines(&mut report, |line, _| {
        if bad.is_some() {
            return;
        }
        let f = line.fields;
        let parse = || -> std::result::Result<Blink, String> {
            if f.len() != width {
                return Err(format!(
                    "expected {width} fields like the header, got {}",
                    f.len()
                ));
            }
            let start_ns = int_ns(f, idx[1], BLINK_COLUMNS[1])?;
            let end_ns = int_ns(f, idx[2], BLINK_COLUMNS[2])?;
            if end_ns < start_ns {
                return Err(format!(
                    "blink ends ({end_ns}) before it starts ({start_ns}); expected end >= start"
                ));
            }
            Ok(Blink { start_ns, end_ns })
        };
        match parse() {
            Ok(b) => blinks.push(b),
            Err(msg) => bad = Some((line.no, msg)),
        }
    })?;
    if let Some((line, msg)) = bad {
        return Err(Error::parse(
            path,
            line,
            format!("{msg}; fix or remove the row"),
        ));
    }
    if let Some(w) = report.warnings.first() {
        // A line that is not UTF-8 (dropped by `lines`); the warning starts "<file>:<line>: ".
        let prefix = format!("{}:", path.display());
        let at = w.strip_prefix(&prefix).unwrap_or(w);
        return Err(Error::invalid(path, format!("line {at}")));
    }
    blinks.sort_by_key(|b| (b.start_ns, b.end_ns));
    Ok(blinks)
}

/// An integer nanosecond cell.
fn int_ns(f: &[&str], col: usize, name: &str) -> std::result::Result<i64, String> {
    let raw = f.get(col).copied().unwrap_or("").trim();
    raw.parse::<i64>()
        .map_err(|_| format!("column {name}: expected integer nanoseconds, got {raw:?}"))
}

/// UTC nanoseconds to seconds, split in integers first (ns since 1970 do not fit an f64).
pub(crate) fn ns_to_s(ns: i64) -> f64 {
    ns.div_euclid(1_000_000_000) as f64 + ns.rem_euclid(1_000_000_000) as f64 * 1e-9
}

/// Read Pupil Cloud `gaze.csv`. `size_px`: the scene camera's image size (the pixels are
/// divided by it; [`NEON_SCENE_PX`], [`INVISIBLE_SCENE_PX`]); `blinks`: the blink intervals
/// (from [`read_blinks`]), or `None` when there is no `blinks.csv`, so only the `blink id`
/// cells mark blinks. Device time is UTC seconds.
pub fn read_gaze(
    path: &Path,
    clock: &ClockMap,
    size_px: [u32; 2],
    blinks: Option<&[Blink]>,
) -> Result<GazeStream> {
    let what = "Pupil Cloud gaze.csv (section id,recording id,timestamp [ns],gaze x [px],gaze y [px],worn,fixation id,blink id,...)";
    let mut csv = CsvFile::open(path, what, None)?;
    let idx = csv.header.require(&GAZE_COLUMNS[..3], what)?;
    // Older Invisible exports (before enrichment v2) have no `worn`; without `blink id` only
    // blinks.csv marks blinks.
    let worn_col = csv.header.find(GAZE_COLUMNS[3]);
    let blink_col = csv.header.find(GAZE_COLUMNS[4]);
    let scale = [
        1.0 / size_px[0].max(1) as f64,
        1.0 / size_px[1].max(1) as f64,
    ];
    let mut stream = read_rows(&mut csv, path, clock, |f| {
        let ns = int_ns(f, idx[0], GAZE_COLUMNS[0])?;
        let x = number(f, idx[1], GAZE_COLUMNS[1])?;
        let y = number(f, idx[2], GAZE_COLUMNS[2])?;
        let worn = match worn_col {
            Some(c) => number_or_empty(f, c, GAZE_COLUMNS[3])?.is_none_or(|w| w != 0.0),
            None => true,
        };
        let in_blink_cell =
            blink_col.is_some_and(|c| !f.get(c).copied().unwrap_or("").trim().is_empty());
        // The first blink not over before this sample (blinks are sorted by start and do
        // not overlap, so also by end).
        let in_blink = blinks.is_some_and(|b| {
            b.get(b.partition_point(|b| b.end_ns < ns))
                .is_some_and(|b| b.start_ns <= ns)
        });
        let seen = worn && !in_blink_cell && !in_blink && x.is_finite() && y.is_finite();
        let point = seen.then_some(GazePoint {
            in_norm: [x * scale[0], y * scale[1]],
            // Cloud gaze is binocular: both eye cameras feed every sample.
            left_eye_seen: true,
            right_eye_seen: true,
        });
        Ok(Row::one(ns_to_s(ns), point))
    })?;
    stream.blinks = blinks.map(|b| b.len() as u64);
    Ok(stream)
}

/// `gaze.csv` with the `blinks.csv` beside it when there is one (`blinks` overrides where).
pub fn read_export(
    gaze: &Path,
    clock: &ClockMap,
    size_px: [u32; 2],
    blinks: Option<&Path>,
) -> Result<GazeStream> {
    let default = gaze.with_file_name(BLINKS_FILE);
    let blinks_path = match blinks {
        Some(p) => Some(p.to_path_buf()),
        None => default.is_file().then_some(default),
    };
    let blinks = blinks_path.as_deref().map(read_blinks).transpose()?;
    read_gaze(gaze, clock, size_px, blinks.as_deref())
}
