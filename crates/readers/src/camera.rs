//! Stereo frames as two image folders plus `camera/timestamps.csv`
//! (`frame_index,t_left_s,t_right_s`, host clock seconds).
//!
//! Session load reads only the CSV and the folder listings; the images stay on disk until
//! [`load_image`] is called for a frame that is used. A camera record is a timestamp row, or a
//! frame index that has image files but no row (one record per index, whichever sides it has).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use crate::lines::{parse_f64, CsvFile, CsvLine};
use gazeline_base::clock::ClockMap;
use gazeline_base::error::{Error, IoContext, Result};
use gazeline_session::{CameraFrame, CameraStream, DropReason, ImageEncoding, StreamReport};

/// Header columns of the timestamp CSV (any order; extra columns are ignored).
pub const TIMESTAMP_COLUMNS: [&str; 3] = ["frame_index", "t_left_s", "t_right_s"];

/// Read the timestamp CSV and match its rows to the image files of both folders.
pub fn read_camera(
    timestamps: &Path,
    left_dir: &Path,
    right_dir: &Path,
    clock: &ClockMap,
) -> Result<CameraStream> {
    let left = list_frames(left_dir, "left camera frames")?;
    let right = list_frames(right_dir, "right camera frames")?;
    read_rows(timestamps, Some((&left, &right)), clock)
}

/// The frames of both folders timed by a stream of an XDF recording (`stream`: its name or
/// type; one sample per frame pair, the frame index in a channel, see
/// [`crate::xdf::read_camera_times`]), as the timestamp CSV's rows would time them.
pub fn read_camera_xdf(
    xdf: &Path,
    stream: &str,
    left_dir: &Path,
    right_dir: &Path,
    clock: &ClockMap,
) -> Result<CameraStream> {
    let left = list_frames(left_dir, "left camera frames")?;
    let right = list_frames(right_dir, "right camera frames")?;
    let (times, mut report) = crate::xdf::read_camera_times(xdf, stream)?;
    let mut rows = Rows::new(Some((&left, &right)), xdf, clock);
    for ft in times {
        let Some(frame_index) = ft.frame_index else {
            report.drop_record(
                DropReason::Malformed,
                ft.sample,
                format!(
                    "stream {stream:?} sample {}: the frame index is not a whole number",
                    ft.sample
                ),
            );
            continue;
        };
        let raw = ft.t_s.to_string();
        let row = TimestampRow {
            frame_index,
            t_left: ft.t_s,
            t_right: ft.t_s,
            raw: [&raw, &raw],
        };
        rows.add_row(row, ft.sample, &mut report);
    }
    report_orphans((&left, &right), &rows.named, xdf, &mut report);
    report.kept = rows.frames.len() as u64;
    Ok(CameraStream {
        frames: rows.frames,
        report,
    })
}

/// Whether `path` is an XDF file (by its first bytes).
pub fn is_xdf(path: &Path) -> bool {
    let mut magic = [0u8; 4];
    std::fs::File::open(path)
        .and_then(|mut f| std::io::Read::read_exact(&mut f, &mut magic))
        .is_ok()
        && magic == *crate::xdf::XDF_MAGIC
}

/// Read only the timestamp CSV (no image folders checked): for `inspect` on a lone CSV.
/// Frames get the paths `<csv folder>/left|right/<index>.jpg`, which may not exist.
pub fn read_camera_timestamps(timestamps: &Path, clock: &ClockMap) -> Result<CameraStream> {
    read_rows(timestamps, None, clock)
}

/// Image files of one folder by frame index: `<index>.jpg|jpeg|png`, any zero padding.
/// Other files are ignored.
pub fn list_frames(dir: &Path, what: &str) -> Result<BTreeMap<u64, PathBuf>> {
    if !dir.is_dir() {
        return Err(Error::invalid(
            dir,
            format!("missing folder: expected the {what} (files <frame_index>.jpg or .png)"),
        ));
    }
    let mut frames = BTreeMap::new();
    for entry in std::fs::read_dir(dir).at(dir)? {
        let entry = entry.at(dir)?;
        let path = entry.path();
        let Some(index) = frame_index_of(&path) else {
            continue;
        };
        // Two names for one index (`7.jpg` and `0007.jpg`): keep the first in name order, so
        // the choice does not depend on the directory's listing order.
        match frames.get(&index) {
            Some(existing) if existing <= &path => {}
            _ => {
                frames.insert(index, path);
            }
        }
    }
    Ok(frames)
}

fn frame_index_of(path: &Path) -> Option<u64> {
    let ext = path.extension()?.to_str()?.to_ascii_lowercase();
    if !matches!(ext.as_str(), "jpg" | "jpeg" | "png") {
        return None;
    }
    let stem = path.file_stem()?.to_str()?;
    if stem.is_empty() || !stem.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    stem.parse().ok()
}

/// The left and right folders' image files by frame index.
type Folders<'a> = (&'a BTreeMap<u64, PathBuf>, &'a BTreeMap<u64, PathBuf>);

/// The timestamp rows as frames; with `folders`, matched to their image files and the files
/// without a row counted.
fn read_rows(
    timestamps: &Path,
    folders: Option<Folders<'_>>,
    clock: &ClockMap,
) -> Result<CameraStream> {
    let (mut csv, idx) = open_timestamps(timestamps)?;
    let mut report = StreamReport::new(timestamps);
    let mut rows = Rows::new(folders, timestamps, clock);
    // No width check: the columns are looked up, and a short row is malformed in `parse_row`.
    csv.lines(&mut report, |line, report| rows.add(&line, idx, report))?;
    if let Some(folders) = folders {
        report_orphans(folders, &rows.named, timestamps, &mut report);
    }
    report.kept = rows.frames.len() as u64;
    Ok(CameraStream {
        frames: rows.frames,
        report,
    })
}

/// Open the timestamp CSV at its header and find the columns of [`TIMESTAMP_COLUMNS`].
fn open_timestamps(timestamps: &Path) -> Result<(CsvFile, [usize; 3])> {
    let csv = CsvFile::open_with(
        timestamps,
        "camera timestamp CSV (frame_index,t_left_s,t_right_s)",
        None,
        "empty file: expected a header frame_index,t_left_s,t_right_s",
    )?;
    let h = &csv.header;
    let idx = match h.positions(&TIMESTAMP_COLUMNS) {
        Ok(found) => [found[0], found[1], found[2]],
        Err(missing) => {
            return Err(h.error(format!(
            "expected a header with columns frame_index,t_left_s,t_right_s; missing {}; found {}",
            missing.join(", "),
            h.list(10)
        )))
        }
    };
    Ok((csv, idx))
}

/// The frames kept so far, and what the next row is checked against.
struct Rows<'a> {
    folders: Option<Folders<'a>>,
    /// Where a lone CSV's frames are said to be.
    default_dir: &'a Path,
    clock: &'a ClockMap,
    frames: Vec<CameraFrame>,
    /// Every frame index some row names, kept or not: its images are not orphans.
    named: BTreeSet<u64>,
    last_index: Option<u64>,
}

/// One timestamp row as read, before it is checked against the others.
struct TimestampRow<'a> {
    frame_index: u64,
    t_left: f64,
    t_right: f64,
    /// The time cells as written, for messages.
    raw: [&'a str; 2],
}

impl<'a> Rows<'a> {
    /// No frames yet; a lone file's frames are said to be beside `times_file`.
    fn new(folders: Option<Folders<'a>>, times_file: &'a Path, clock: &'a ClockMap) -> Self {
        Rows {
            folders,
            default_dir: times_file.parent().unwrap_or(Path::new(".")),
            clock,
            frames: Vec::new(),
            named: BTreeSet::new(),
            last_index: None,
        }
    }

    /// Keep one row as a frame, or drop it and say why.
    fn add(&mut self, line: &CsvLine<'_>, idx: [usize; 3], report: &mut StreamReport) {
        if let Some(row) = parse_row(line, idx, report) {
            self.add_row(row, line.no, report);
        }
    }

    /// Keep a parsed row (record `no`) as a frame, or drop it and say why.
    fn add_row(&mut self, row: TimestampRow<'_>, no: u64, report: &mut StreamReport) {
        self.named.insert(row.frame_index);
        if self.drop_out_of_order(&row, no, report) {
            return;
        }
        let Some((left_path, right_path)) = self.image_paths(row.frame_index, no, report) else {
            return;
        };
        self.last_index = Some(row.frame_index);
        self.frames.push(CameraFrame {
            frame_index: row.frame_index,
            line: no,
            t_left_device_s: row.t_left,
            t_right_device_s: row.t_right,
            t_session_s: self.clock.session_from_device(row.t_left),
            left_path,
            right_path,
        });
    }

    /// Drop a row whose time is not finite, or whose index or left time does not increase
    /// over the last kept frame; true when dropped.
    fn drop_out_of_order(
        &self,
        row: &TimestampRow<'_>,
        no: u64,
        report: &mut StreamReport,
    ) -> bool {
        let frame_index = row.frame_index;
        let t_left = row.t_left;
        if !t_left.is_finite() || !row.t_right.is_finite() {
            let [tl, tr] = row.raw;
            report.drop_record(
                DropReason::NonFinite,
                no,
                format!("frame {frame_index}: timestamp is not finite ({tl}, {tr})"),
            );
            return true;
        }
        if let Some(prev) = self.last_index {
            if frame_index <= prev {
                report.drop_record(
                    DropReason::Malformed,
                    no,
                    format!("frame_index {frame_index} does not increase (previous kept {prev})"),
                );
                return true;
            }
        }
        if let Some(prev) = self.frames.last() {
            if t_left == prev.t_left_device_s {
                report.drop_record(
                    DropReason::DuplicateTimestamp,
                    no,
                    format!(
                        "frame {frame_index}: t_left_s {t_left} repeats frame {} (line {})",
                        prev.frame_index, prev.line
                    ),
                );
                return true;
            }
            if t_left < prev.t_left_device_s {
                report.drop_record(
                    DropReason::TimestampBackwards,
                    no,
                    format!(
                        "frame {frame_index}: t_left_s {t_left} is before {} of frame {} (line {})",
                        prev.t_left_device_s, prev.frame_index, prev.line
                    ),
                );
                return true;
            }
        }
        false
    }

    /// The left and right image files of a frame: from the folders (dropped as a missing
    /// image when either side has none), else the default paths beside a lone CSV.
    fn image_paths(
        &self,
        frame_index: u64,
        no: u64,
        report: &mut StreamReport,
    ) -> Option<(PathBuf, PathBuf)> {
        let Some((left, right)) = self.folders else {
            return Some((
                self.default_dir
                    .join("left")
                    .join(format!("{frame_index}.jpg")),
                self.default_dir
                    .join("right")
                    .join(format!("{frame_index}.jpg")),
            ));
        };
        match (left.get(&frame_index), right.get(&frame_index)) {
            (Some(l), Some(r)) => Some((l.clone(), r.clone())),
            (l, r) => {
                let sides: Vec<&str> = [("left", l.is_none()), ("right", r.is_none())]
                    .iter()
                    .filter(|(_, missing)| *missing)
                    .map(|(s, _)| *s)
                    .collect();
                report.drop_record(
                    DropReason::MissingImage,
                    no,
                    format!("frame {frame_index}: no {} image file", sides.join(" or ")),
                );
                None
            }
        }
    }
}

/// A row's frame index and two times, or `None` after dropping it as malformed.
fn parse_row<'a>(
    line: &CsvLine<'a>,
    idx: [usize; 3],
    report: &mut StreamReport,
) -> Option<TimestampRow<'a>> {
    let (no, text) = (line.no, line.text);
    let get = |k: usize| line.fields.get(idx[k]).copied();
    let (Some(fi), Some(tl), Some(tr)) = (get(0), get(1), get(2)) else {
        report.drop_record(
            DropReason::Malformed,
            no,
            format!("expected frame_index,t_left_s,t_right_s, got {text:?}"),
        );
        return None;
    };
    let (Ok(frame_index), Some(t_left), Some(t_right)) =
        (fi.parse::<u64>(), parse_f64(tl), parse_f64(tr))
    else {
        report.drop_record(
            DropReason::Malformed,
            no,
            format!("expected an integer frame_index and two times in seconds, got {text:?}"),
        );
        return None;
    };
    Some(TimestampRow {
        frame_index,
        t_left,
        t_right,
        raw: [tl, tr],
    })
}

/// Count the image files that no row names, each dropped as having no timestamp.
fn report_orphans(
    (left, right): Folders<'_>,
    named: &BTreeSet<u64>,
    timestamps: &Path,
    report: &mut StreamReport,
) {
    let orphans: BTreeSet<u64> = left
        .keys()
        .chain(right.keys())
        .filter(|i| !named.contains(i))
        .copied()
        .collect();
    for index in orphans {
        report.records += 1;
        let path = left.get(&index).or_else(|| right.get(&index));
        if let Some(path) = path {
            report.drop_file(
                DropReason::NoTimestamp,
                path,
                format!(
                    "frame {index} has image files but no row in {}",
                    timestamps.display()
                ),
            );
        }
    }
}

/// An image read from disk and checked to decode.
#[derive(Debug, Clone, PartialEq)]
pub struct LoadedImage {
    /// The file's bytes as stored (written to datasets as they are when no resize is needed).
    pub bytes: Vec<u8>,
    /// Sniffed from the content, not the file name.
    pub encoding: ImageEncoding,
    pub width_px: u32,
    pub height_px: u32,
}

/// Read an image file and decode it fully, so that a truncated or corrupt frame is an error
/// naming the file rather than a black frame in a dataset.
pub fn load_image(path: &Path) -> Result<LoadedImage> {
    let bytes = std::fs::read(path).at(path)?;
    let encoding = ImageEncoding::sniff(&bytes).ok_or_else(|| {
        let head: Vec<String> = bytes.iter().take(8).map(|b| format!("{b:02x}")).collect();
        Error::invalid(
            path,
            format!(
                "expected a JPEG (ff d8 ff) or PNG (89 50 4e 47) image, file starts with {}",
                if head.is_empty() {
                    "nothing (empty file)".to_string()
                } else {
                    head.join(" ")
                }
            ),
        )
    })?;
    // The JPEG decoder fills a cut-off scan with grey instead of failing, so check that the
    // stream ends with the End Of Image marker (trailing padding bytes allowed).
    if encoding == ImageEncoding::Jpeg {
        let end = bytes
            .iter()
            .rposition(|&b| b != 0x00 && b != 0xFF && !b.is_ascii_whitespace())
            .map_or(0, |i| i + 1);
        let ends_with_eoi = end >= 2 && bytes.get(end - 1) == Some(&0xD9) && {
            // The byte before D9 must be FF (we stopped at D9, so look one back).
            bytes.get(end - 2) == Some(&0xFF)
        };
        if !ends_with_eoi {
            return Err(Error::invalid(
                path,
                format!(
                    "JPEG is truncated: expected the end-of-image marker ff d9 at the end of its {} bytes",
                    bytes.len()
                ),
            ));
        }
    }
    let format = match encoding {
        ImageEncoding::Jpeg => image::ImageFormat::Jpeg,
        ImageEncoding::Png => image::ImageFormat::Png,
    };
    let decoded = image::load_from_memory_with_format(&bytes, format).map_err(|e| {
        Error::invalid(
            path,
            format!("{} image does not decode: {e}", encoding.as_str()),
        )
    })?;
    Ok(LoadedImage {
        width_px: decoded.width(),
        height_px: decoded.height(),
        bytes,
        encoding,
    })
}
