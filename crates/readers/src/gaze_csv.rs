//! Eye-tracker exports that are CSV-like tables, one sample a row: Tobii Pro SDK gaze data,
//! Pupil Core `gaze_positions.csv`, the SRanipal (HTC Vive Pro Eye) CSV logger, and a plain
//! `time,x,y,valid` table from rig software that computes its own 2-D point.
//!
//! Each reader turns its rows into [`GazeSample`]s whose point is normalized to the displayed
//! image ((0, 0) top-left, (1, 1) bottom-right) and exists only when the tracker said it is
//! valid. A row the tracker marks invalid is a lost sample (kept, no point), as in G3 files; a
//! row gazeline cannot read is dropped and counted.

use std::path::Path;

use crate::lines::{flag, number, number_or_empty, tuple_cell, CsvFile, Delimiter};
use gazeline_base::clock::ClockMap;
use gazeline_base::error::{Error, Result};
use gazeline_base::geometry::Pinhole;
use gazeline_session::config::GazeUnits;
use gazeline_session::{DropReason, GazePoint, GazeSample, GazeStream, StreamReport};

/// One parsed row: its device time, its point, and (per-eye trackers) the right image's point.
pub(crate) struct Row {
    t: f64,
    point: Option<GazePoint>,
    point_right: Option<[f64; 2]>,
}

impl Row {
    pub(crate) fn one(t: f64, point: Option<GazePoint>) -> Row {
        Row {
            t,
            point,
            point_right: None,
        }
    }

    /// Each eye in its own image: the left eye's point in the left image, the right's in the
    /// right image.
    fn per_eye(t: f64, left: Option<[f64; 2]>, right: Option<[f64; 2]>) -> Row {
        Row {
            t,
            point: left.map(|in_norm| GazePoint {
                in_norm,
                left_eye_seen: true,
                right_eye_seen: right.is_some(),
            }),
            point_right: right,
        }
    }
}

/// Keep a sample unless its time is not finite or does not increase.
fn push(
    samples: &mut Vec<GazeSample>,
    report: &mut StreamReport,
    clock: &ClockMap,
    line: u64,
    row: Row,
) {
    let Row {
        t,
        point,
        point_right,
    } = row;
    if !t.is_finite() {
        report.drop_record(
            DropReason::NonFinite,
            line,
            format!("time {t} is not finite"),
        );
        return;
    }
    let prev = samples.last().map(|p| (p.t_device_s, p.line));
    if super::drop_unless_increasing(report, line, t, prev) {
        return;
    }
    samples.push(GazeSample {
        line,
        t_device_s: t,
        t_session_s: clock.session_from_device(t),
        point,
        point_right,
    });
}

/// Every row of `csv` through `parse` (its time and point, or why it is malformed).
pub(crate) fn read_rows(
    csv: &mut CsvFile,
    path: &Path,
    clock: &ClockMap,
    mut parse: impl FnMut(&[&str]) -> std::result::Result<Row, String>,
) -> Result<GazeStream> {
    let mut report = StreamReport::new(path);
    let mut samples = Vec::new();
    csv.rows(&mut report, |no, f, report| match parse(f) {
        Ok(row) => push(&mut samples, report, clock, no, row),
        Err(msg) => report.drop_record(DropReason::Malformed, no, msg),
    })?;
    report.kept = samples.len() as u64;
    Ok(GazeStream {
        samples,
        report,
        ..Default::default()
    })
}

/// The mean of the eyes' points that exist; which eyes they were.
pub(crate) fn combine(left: Option<[f64; 2]>, right: Option<[f64; 2]>) -> Option<GazePoint> {
    let in_norm = match (left, right) {
        (Some(l), Some(r)) => [(l[0] + r[0]) * 0.5, (l[1] + r[1]) * 0.5],
        (Some(p), None) | (None, Some(p)) => p,
        (None, None) => return None,
    };
    Some(GazePoint {
        in_norm,
        left_eye_seen: left.is_some(),
        right_eye_seen: right.is_some(),
    })
}

// ------------------------------------------------------------------------- Tobii Pro SDK

/// The default clock column of Tobii Pro SDK data: the host computer's clock (µs).
pub const TOBII_PRO_DEFAULT_TIME: &str = "system_time_stamp";

/// Where one eye's 2-D point sits: a `"(x, y)"` tuple cell or split `_x`/`_y` columns.
enum PointColumns {
    Tuple(usize),
    Split(usize, usize),
}

/// Tobii Pro SDK screen-based gaze data (`EYETRACKER_GAZE_DATA`) as CSV. `time_column` is
/// `device_time_stamp` or `system_time_stamp` (µs from an arbitrary point). Each eye's
/// `*_gaze_point_on_display_area` is normalized to the active display area, (0, 0) top-left;
/// its `*_gaze_point_validity` 0 (or a NaN point) makes that eye lost. The sample's point is
/// the mean of the valid eyes.
pub fn read_tobii_pro_csv(path: &Path, clock: &ClockMap, time_column: &str) -> Result<GazeStream> {
    let what = "Tobii Pro SDK gaze data CSV (device_time_stamp,system_time_stamp,left_gaze_point_on_display_area,...)";
    let mut csv = CsvFile::open(path, what, None)?;
    let h = &csv.header;
    if h.find("left_gaze_point_on_display_area").is_none()
        && h.find("left_gaze_point_on_display_area_x").is_none()
        && h.find("left_gaze_direction_unit_vector").is_some()
    {
        return Err(Error::parse(
            path,
            h.line,
            "this is Tobii Pro HMD gaze data (left_gaze_direction_unit_vector ...), not \
             screen-based data: set gaze.format = \"tobii_pro_hmd_csv\" in session.toml",
        ));
    }
    let t_col = h.require(&[time_column], what)?[0];
    let eye = |side: &str| -> Result<(PointColumns, usize, String, String)> {
        let point = format!("{side}_gaze_point_on_display_area");
        let validity = format!("{side}_gaze_point_validity");
        let cols = match h.find(&point) {
            Some(c) => PointColumns::Tuple(c),
            None => {
                let idx = h.require(
                    &[&format!("{point}_x"), &format!("{point}_y"), &validity],
                    what,
                )?;
                PointColumns::Split(idx[0], idx[1])
            }
        };
        let v = h.require(&[&validity], what)?[0];
        Ok((cols, v, point, validity))
    };
    let eyes = [eye("left")?, eye("right")?];
    let t_name = time_column.to_string();

    read_rows(&mut csv, path, clock, |f| {
        let t_us = number(f, t_col, &t_name)?;
        let mut points = [None, None];
        for (slot, (cols, v_col, name, v_name)) in points.iter_mut().zip(&eyes) {
            let valid = flag(f, *v_col, v_name)?;
            let p = match cols {
                PointColumns::Tuple(c) => tuple_cell::<2>(f, *c, name)?,
                PointColumns::Split(cx, cy) => [
                    number_or_empty(f, *cx, name)?.unwrap_or(f64::NAN),
                    number_or_empty(f, *cy, name)?.unwrap_or(f64::NAN),
                ],
            };
            *slot = (valid && p.iter().all(|x| x.is_finite())).then_some(p);
        }
        Ok(Row::one(t_us / 1e6, combine(points[0], points[1])))
    })
}

// ------------------------------------------------------------------------- Tobii Pro HMD

/// The per-eye columns of Tobii Pro SDK HMD gaze data (`EYETRACKER_HMD_GAZE_DATA`), after the
/// `left_`/`right_` prefix, in the SDK's order.
pub const TOBII_HMD_EYE_COLUMNS: [&str; 8] = [
    "gaze_direction_unit_vector",
    "gaze_direction_validity",
    "gaze_origin_position_in_hmd_coordinates",
    "gaze_origin_validity",
    "pupil_diameter",
    "pupil_validity",
    "pupil_position_in_tracking_area",
    "pupil_position_validity",
];

/// How far from 1 a valid gaze direction's length may be (the SDK writes unit vectors to
/// float32 precision; more means the column is not a direction).
const UNIT_VECTOR_TOLERANCE: f64 = 1e-3;

/// Tobii Pro SDK HMD gaze data as CSV (a pandas dump of the SDK's dictionaries: `"(x, y, z)"`
/// tuple cells with `nan`, a NaN pupil diameter as an empty cell, validities 0/1).
/// `time_column`: `device_time_stamp` or `system_time_stamp` (µs). HMD data has no 2-D
/// point: each eye whose `gaze_direction_validity` is 1 has its `gaze_direction_unit_vector`
/// (HMD coordinates: +x to the user's left, +y up, +z forward) projected into that eye's
/// image, the left eye through `left`, the right through `right`, the image taken to be
/// normal to the HMD's z axis and to fill the camera's field of view. Checked per row: a
/// valid direction is a unit vector pointing forward (else that eye is lost), a valid origin
/// (mm) and pupil position are finite, a valid pupil diameter is a positive number of mm.
pub fn read_tobii_pro_hmd_csv(
    path: &Path,
    clock: &ClockMap,
    time_column: &str,
    left: &Pinhole,
    right: &Pinhole,
) -> Result<GazeStream> {
    let what = "Tobii Pro SDK HMD gaze data CSV (device_time_stamp,system_time_stamp,left_gaze_direction_unit_vector,left_gaze_direction_validity,...)";
    let mut csv = CsvFile::open(path, what, None)?;
    let t_col = csv.header.require(&[time_column], what)?[0];
    let columns = |side: &str| -> Result<(Vec<usize>, Vec<String>)> {
        let names: Vec<String> = TOBII_HMD_EYE_COLUMNS
            .iter()
            .map(|c| format!("{side}_{c}"))
            .collect();
        let refs: Vec<&str> = names.iter().map(String::as_str).collect();
        Ok((csv.header.require(&refs, what)?, names))
    };
    let eyes = [columns("left")?, columns("right")?];
    let cams = [left, right];
    let t_name = time_column.to_string();
    let mut stream = read_rows(&mut csv, path, clock, |f| {
        let t_us = number(f, t_col, &t_name)?;
        let mut points = [None, None];
        for ((slot, (idx, names)), cam) in points.iter_mut().zip(&eyes).zip(cams) {
            *slot = hmd_eye(f, idx, names, cam)?;
        }
        Ok(Row::per_eye(t_us / 1e6, points[0], points[1]))
    })?;
    stream.per_eye = true;
    Ok(stream)
}

/// One eye of an HMD row: its point in its image, `None` when the tracker lost it; `Err`
/// when a cell the tracker marks valid does not hold what it should.
fn hmd_eye(
    f: &[&str],
    idx: &[usize],
    names: &[String],
    cam: &Pinhole,
) -> std::result::Result<Option<[f64; 2]>, String> {
    let direction = tuple_cell::<3>(f, idx[0], &names[0])?;
    let direction_valid = flag(f, idx[1], &names[1])?;
    let origin = tuple_cell::<3>(f, idx[2], &names[2])?;
    if flag(f, idx[3], &names[3])? && !origin.iter().all(|x| x.is_finite()) {
        return Err(format!(
            "column {}: marked valid but holds {origin:?}; expected a position in mm",
            names[2]
        ));
    }
    let diameter = number_or_empty(f, idx[4], &names[4])?;
    if flag(f, idx[5], &names[5])? && !diameter.is_some_and(|d| d.is_finite() && d > 0.0) {
        let found = diameter.map_or("is empty".to_string(), |d| format!("holds {d}"));
        return Err(format!(
            "column {}: marked valid but {found}; expected a diameter in mm",
            names[4]
        ));
    }
    let pupil = tuple_cell::<2>(f, idx[6], &names[6])?;
    if flag(f, idx[7], &names[7])? && !pupil.iter().all(|x| x.is_finite()) {
        return Err(format!(
            "column {}: marked valid but holds {pupil:?}; expected a position in 0..1",
            names[6]
        ));
    }
    if !direction_valid {
        return Ok(None);
    }
    let norm = direction.iter().map(|x| x * x).sum::<f64>().sqrt();
    let off = (1.0 - norm).abs();
    // NaN counts as off: a valid direction must be a number.
    if off.is_nan() || off > UNIT_VECTOR_TOLERANCE {
        return Err(format!(
            "column {}: marked valid but its length is {norm}; expected a unit vector",
            names[0]
        ));
    }
    Ok(project_direction(direction, cam))
}

// ------------------------------------------------------------------------- Pupil Core

/// Pupil Player's default `min_data_confidence`.
pub const PUPIL_DEFAULT_MIN_CONFIDENCE: f64 = 0.6;

/// Pupil Core `gaze_positions.csv` (Pupil Player raw data exporter). `gaze_timestamp` is Pupil
/// time (s); `norm_pos_x/y` are normalized to the world image with the origin at the
/// **bottom**-left, so y is flipped here. A sample below `min_confidence` or with empty
/// `norm_pos` cells has no point. `base_data` tokens `<pupil_ts>-<eye_id>` say which eyes
/// contributed (eye 0 = right, eye 1 = left).
pub fn read_pupil_core(path: &Path, clock: &ClockMap, min_confidence: f64) -> Result<GazeStream> {
    let what = "Pupil Core gaze_positions.csv (gaze_timestamp,world_index,confidence,norm_pos_x,norm_pos_y,...)";
    let mut csv = CsvFile::open(path, what, None)?;
    let idx = csv.header.require(
        &["gaze_timestamp", "confidence", "norm_pos_x", "norm_pos_y"],
        what,
    )?;
    let (t_col, c_col, x_col, y_col) = (idx[0], idx[1], idx[2], idx[3]);
    let base_col = csv.header.find("base_data");

    read_rows(&mut csv, path, clock, |f| {
        let t = number(f, t_col, "gaze_timestamp")?;
        let confidence = number(f, c_col, "confidence")?;
        let x = number_or_empty(f, x_col, "norm_pos_x")?;
        let y = number_or_empty(f, y_col, "norm_pos_y")?;
        let (left, right) = match base_col.and_then(|c| f.get(c)) {
            Some(base) => {
                let eye = |id: &str| {
                    base.split_whitespace()
                        .any(|tok| tok.rsplit('-').next() == Some(id))
                };
                (eye("1"), eye("0"))
            }
            None => (true, true),
        };
        let point = match (x, y) {
            (Some(x), Some(y))
                if confidence >= min_confidence && x.is_finite() && y.is_finite() =>
            {
                Some(GazePoint {
                    in_norm: [x, 1.0 - y],
                    left_eye_seen: left,
                    right_eye_seen: right,
                })
            }
            _ => None,
        };
        Ok(Row::one(t, point))
    })
}

// ------------------------------------------------------------------------- SRanipal

/// The default clock column of the SRanipal logger: .NET `DateTime.Now.Ticks` (100 ns).
pub const SRANIPAL_DEFAULT_TIME: &str = "time(100ns)";
/// .NET ticks at the Unix epoch (0001-01-01 to 1970-01-01 in 100 ns).
pub const DOTNET_TICKS_AT_UNIX_EPOCH: i64 = 621_355_968_000_000_000;
/// `SINGLE_EYE_DATA_GAZE_DIRECTION_VALIDITY`: a bit *position* in `eye_valid_*`.
pub const SRANIPAL_GAZE_DIRECTION_BIT: u32 = 1;

/// The HTC Vive Pro Eye SRanipal CSV logger: `;` separated, CRLF. `time(100ns)` is .NET ticks
/// of the PC's local clock (to Unix-epoch seconds here, in integers first: ticks do not fit an
/// f64 exactly); `time_stamp(ms)` is SRanipal's int32 ms, unwrapped where it wraps negative.
/// An eye counts when bit 1 (gaze direction) of its `eye_valid_*` mask is set (31 = all
/// valid). SRanipal has no 2-D point: each valid eye's `gaze_direct_*` (right-handed, +x left,
/// +y up, +z forward) is projected into that eye's image, the left eye through `left`, the
/// right through `right` (the displayed image taken to fill the camera's field of view).
pub fn read_sranipal_csv(
    path: &Path,
    clock: &ClockMap,
    time_column: &str,
    left: &Pinhole,
    right: &Pinhole,
) -> Result<GazeStream> {
    let what = "SRanipal CSV (time(100ns);time_stamp(ms);...;eye_valid_L;eye_valid_R;...;gaze_direct_L.x;...)";
    let mut csv = CsvFile::open(path, what, Some(Delimiter::Semicolon))?;
    let names = [
        time_column,
        "eye_valid_L",
        "eye_valid_R",
        "gaze_direct_L.x",
        "gaze_direct_L.y",
        "gaze_direct_L.z",
        "gaze_direct_R.x",
        "gaze_direct_R.y",
        "gaze_direct_R.z",
    ];
    let idx = csv.header.require(&names, what)?;
    let ticks = time_column == SRANIPAL_DEFAULT_TIME;
    let t_name = time_column.to_string();
    // (previous raw ms, wraps so far) for the int32 millisecond counter.
    let mut ms_state: Option<(i64, i64)> = None;

    let cams = [left, right];
    let mut stream = read_rows(&mut csv, path, clock, |f| {
        let raw_t = f.get(idx[0]).copied().unwrap_or("").trim();
        let int = raw_t
            .parse::<i64>()
            .map_err(|_| format!("column {t_name}: expected an integer, got {raw_t:?}"))?;
        let t = if ticks {
            (int - DOTNET_TICKS_AT_UNIX_EPOCH) as f64 * 1e-7
        } else {
            let (prev, wraps) = ms_state.unwrap_or((int, 0));
            let wraps = if prev - int > 1 << 31 {
                wraps + 1
            } else {
                wraps
            };
            ms_state = Some((int, wraps));
            (int + wraps * (1i64 << 32)) as f64 * 1e-3
        };
        let mut points = [None, None];
        for (k, slot) in points.iter_mut().enumerate() {
            let (v_col, d0) = (idx[1 + k], 3 + 3 * k);
            let v_name = names[1 + k];
            let raw = f.get(v_col).copied().unwrap_or("").trim();
            let mask = raw.parse::<u64>().map_err(|_| {
                format!("column {v_name}: expected a validity bit mask (0..31), got {raw:?}")
            })?;
            let d = [
                number(f, idx[d0], names[d0])?,
                number(f, idx[d0 + 1], names[d0 + 1])?,
                number(f, idx[d0 + 2], names[d0 + 2])?,
            ];
            if (mask >> SRANIPAL_GAZE_DIRECTION_BIT) & 1 == 1 {
                *slot = project_direction(d, cams[k]);
            }
        }
        Ok(Row::per_eye(t, points[0], points[1]))
    })?;
    stream.per_eye = true;
    Ok(stream)
}

/// A gaze direction in the headset's frame (+x to the user's left, +y up, +z forward; SRanipal
/// and Tobii HMD alike) to the normalized point of an image normal to +z through `cam`.
fn project_direction(d: [f64; 3], cam: &Pinhole) -> Option<[f64; 2]> {
    // NaN or a direction away from the display: no point.
    if d[2].is_nan() || d[2] <= 0.0 || !d.iter().all(|x| x.is_finite()) {
        return None;
    }
    // Camera optical frame: x right = -x_sranipal, y down = -y_sranipal.
    let u_px = cam.cx_px + cam.fx_px * (-d[0] / d[2]);
    let v_px = cam.cy_px + cam.fy_px * (-d[1] / d[2]);
    Some([u_px / cam.width_px as f64, v_px / cam.height_px as f64])
}

// ------------------------------------------------------------------------- plain CSV

/// The default column names of a plain gaze CSV.
pub const PLAIN_DEFAULT_COLUMNS: [&str; 4] = ["time", "x", "y", "valid"];

/// A plain gaze table: time (s, on the gaze clock), x, y (pixels of an image of `size_px`, or
/// normalized), valid (0/1, true/false). Comma, `;` or space separated. Empty or NaN x/y, or
/// valid 0, make a lost sample.
pub fn read_plain_csv(
    path: &Path,
    clock: &ClockMap,
    columns: [&str; 4],
    units: GazeUnits,
    size_px: [u32; 2],
) -> Result<GazeStream> {
    let what = format!("plain gaze CSV ({})", columns.join(","));
    let mut csv = CsvFile::open(path, &what, None)?;
    let idx = csv.header.require(&columns, &what)?;
    let scale = match units {
        GazeUnits::Normalized => [1.0, 1.0],
        GazeUnits::Px => [
            1.0 / size_px[0].max(1) as f64,
            1.0 / size_px[1].max(1) as f64,
        ],
    };
    read_rows(&mut csv, path, clock, |f| {
        let t = number(f, idx[0], columns[0])?;
        let x = number_or_empty(f, idx[1], columns[1])?;
        let y = number_or_empty(f, idx[2], columns[2])?;
        let valid = flag(f, idx[3], columns[3])?;
        let point = match (x, y) {
            (Some(x), Some(y)) if valid && x.is_finite() && y.is_finite() => Some(GazePoint {
                in_norm: [x * scale[0], y * scale[1]],
                left_eye_seen: true,
                right_eye_seen: true,
            }),
            _ => None,
        };
        Ok(Row::one(t, point))
    })
}
