//! Stereo frames as two image folders plus `camera/timestamps.csv`
//! (`frame_index,t_left_s,t_right_s`, host clock seconds).
//!
//! Session load reads only the CSV and the folder listings; the images stay on disk until
//! [`load_image`] is called for a frame that is used. A camera record is a timestamp row, or a
//! frame index that has image files but no row (one record per index, whichever sides it has).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use gazeline_base::clock::ClockMap;
use gazeline_base::error::{Error, IoContext, Result};
use crate::lines::{list_columns, parse_f64, text_lines, Delimiter, Next};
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

type Folders<'a> = (&'a BTreeMap<u64, PathBuf>, &'a BTreeMap<u64, PathBuf>);

fn read_rows(
    timestamps: &Path,
    folders: Option<Folders<'_>>,
    clock: &ClockMap,
) -> Result<CameraStream> {
    let mut lines = text_lines(
        timestamps,
        "camera timestamp CSV (frame_index,t_left_s,t_right_s)",
    )?;
    let mut report = StreamReport::new(timestamps);
    let mut frames: Vec<CameraFrame> = Vec::new();
    let mut named: BTreeSet<u64> = BTreeSet::new();
    let default_dir = timestamps.parent().unwrap_or(Path::new("."));

    // Header.
    let (delim, idx) = loop {
        match lines.next_line()? {
            Next::Line(l) if l.is_blank() => continue,
            Next::Line(l) => {
                let text = l
                    .text()
                    .map_err(|_| Error::parse(timestamps, l.no, "header is not UTF-8 text"))?;
                let delim = Delimiter::sniff(text);
                let mut fields = Vec::new();
                delim.split(text, &mut fields);
                let columns: Vec<String> = fields.iter().map(|s| s.to_string()).collect();
                let mut idx = [0usize; 3];
                let mut missing = Vec::new();
                for (k, name) in TIMESTAMP_COLUMNS.iter().enumerate() {
                    match columns.iter().position(|c| c == name) {
                        Some(i) => idx[k] = i,
                        None => missing.push(*name),
                    }
                }
                if !missing.is_empty() {
                    return Err(Error::parse(
                        timestamps,
                        l.no,
                        format!(
                            "expected a header with columns frame_index,t_left_s,t_right_s; missing {}; found {}",
                            missing.join(", "),
                            list_columns(&columns, 10)
                        ),
                    ));
                }
                break (delim, idx);
            }
            Next::Eof | Next::Truncated { .. } => {
                return Err(Error::parse(
                    timestamps,
                    1,
                    "empty file: expected a header frame_index,t_left_s,t_right_s",
                ))
            }
        }
    };

    let mut last_index: Option<u64> = None;
    // A text file has no truncation of its own: a cut last line shows up as a bad row.
    while let Next::Line(line) = lines.next_line()? {
        let mut fields = Vec::with_capacity(3);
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
        let get = |k: usize| fields.get(idx[k]).copied();
        let (Some(fi), Some(tl), Some(tr)) = (get(0), get(1), get(2)) else {
            report.drop_record(
                DropReason::Malformed,
                no,
                format!("expected frame_index,t_left_s,t_right_s, got {text:?}"),
            );
            continue;
        };
        let (Ok(frame_index), Some(t_left), Some(t_right)) =
            (fi.parse::<u64>(), parse_f64(tl), parse_f64(tr))
        else {
            report.drop_record(
                DropReason::Malformed,
                no,
                format!("expected an integer frame_index and two times in seconds, got {text:?}"),
            );
            continue;
        };
        named.insert(frame_index);
        if !t_left.is_finite() || !t_right.is_finite() {
            report.drop_record(
                DropReason::NonFinite,
                no,
                format!("frame {frame_index}: timestamp is not finite ({tl}, {tr})"),
            );
            continue;
        }
        if let Some(prev) = last_index {
            if frame_index <= prev {
                report.drop_record(
                    DropReason::Malformed,
                    no,
                    format!("frame_index {frame_index} does not increase (previous kept {prev})"),
                );
                continue;
            }
        }
        if let Some(prev) = frames.last() {
            if t_left == prev.t_left_device_s {
                report.drop_record(
                    DropReason::DuplicateTimestamp,
                    no,
                    format!(
                        "frame {frame_index}: t_left_s {t_left} repeats frame {} (line {})",
                        prev.frame_index, prev.line
                    ),
                );
                continue;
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
                continue;
            }
        }
        let (left_path, right_path) = match folders {
            Some((left, right)) => match (left.get(&frame_index), right.get(&frame_index)) {
                (Some(l), Some(r)) => (l.clone(), r.clone()),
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
                    continue;
                }
            },
            None => (
                default_dir.join("left").join(format!("{frame_index}.jpg")),
                default_dir.join("right").join(format!("{frame_index}.jpg")),
            ),
        };
        last_index = Some(frame_index);
        frames.push(CameraFrame {
            frame_index,
            line: no,
            t_left_device_s: t_left,
            t_right_device_s: t_right,
            t_session_s: clock.session_from_device(t_left),
            left_path,
            right_path,
        });
    }

    // Image files that no row names.
    if let Some((left, right)) = folders {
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

    report.kept = frames.len() as u64;
    Ok(CameraStream { frames, report })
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
