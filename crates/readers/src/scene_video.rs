//! A head-worn eye tracker's scene camera as the session's camera: Pupil Labs Neon, Invisible
//! and Pupil Core record the wearer's view with one camera, the view their gaze points are in.
//!
//! Three layouts, one frame per timestamp:
//! - Pupil Cloud's "Timeseries + Scene Video" download: `world_timestamps.csv`
//!   (`section id,recording id,timestamp [ns]`, one row per frame, UTC ns of the Companion
//!   phone's clock, the clock of `gaze.csv`) and the scene video beside it (`world.mp4` by
//!   Pupil's naming, else the folder's one `.mp4`, or `camera.video`). Row k times frame k of
//!   the video. Neon Player's video export is read here too (`recording id,timestamp`).
//! - Neon's native recording folder: `Neon Scene Camera v1 ps<N>.mp4`, each part with its
//!   `Neon Scene Camera v1 ps<N>.time` (one little-endian int64 UTC ns per frame), parts in
//!   the order of N, as `pl-neon-recording` joins them.
//! - Pupil Core (Pupil Capture's recording folder): `world.mp4` with `world_timestamps.npy`
//!   (numpy float64, Pupil time in seconds, the clock of `gaze_positions.csv`); Pupil Player's
//!   world video export writes the same pair plus `world_timestamps.csv` (`numpy.savetxt`:
//!   `# timestamps [seconds],pts`, `%f`).
//!
//! gazeline's episodes are stereo (two images per frame, the paper's rig): a scene camera's
//! frame is both the left and the right image (the same file), and the ingest report says so.
//! Frames are decoded by ffmpeg into JPEG files (`gazeline_base::video::decode_to_jpeg_files`,
//! `-q:v 2`) in the session's scratch folder, which lives as long as the session.
//!
//! Quirks, and what gazeline does (nothing goes uncounted):
//! - A timestamp without a frame (the video ends first: Neon's `.time` can hold frames the
//!   encoder never wrote; `pl-neon-recording` cuts the times to the video without a word):
//!   dropped as `missing_image`, naming the row or record.
//! - A frame without a timestamp: dropped as `no_timestamp`, naming the frame (an `.npy` or
//!   `.time` cut off inside its data is marked truncated as well).
//! - A row that cannot be read still stands for its frame (one row per frame), so the frames
//!   after it keep their times; that frame is dropped as `malformed`.
//! - Time repeating or going back: the frame is dropped, as everywhere in gazeline.

use std::path::{Path, PathBuf};

use crate::lines::CsvFile;
use crate::npy;
use crate::pupil_cloud::ns_to_s;
use gazeline_base::clock::ClockMap;
use gazeline_base::error::{Error, IoContext, Result};
use gazeline_base::video::{self, VideoInfo};
use gazeline_session::config::CameraFormat;
use gazeline_session::{CameraFrame, CameraStream, DropReason, StreamReport};

/// The columns of `world_timestamps.csv` that gazeline reads.
pub const WORLD_TIMESTAMP_COLUMN: &str = "timestamp [ns]";
/// Neon Player's name for it (its video export; floating-point ns).
pub const NEON_PLAYER_TIMESTAMP_COLUMN: &str = "timestamp";
/// Said of every Neon Player export: its video is a rendering, not the scene camera.
const NEON_PLAYER_NOTE: &str = "Neon Player's video export (`recording id,timestamp`): its \
    world.mp4 is the app's rendering, with its overlays (the gaze circle) and gray frames where \
    the scene camera had none drawn into the pixels; for the camera's own frames ingest the \
    native recording folder (camera.format = \"neon_recording\")";
/// Pupil Player's CSV column (`numpy.savetxt` puts its `# ` before the header).
pub const PUPIL_PLAYER_TIMESTAMP_COLUMN: &str = "# timestamps [seconds]";
/// Said of every Pupil Player export: its video is a rendering, as Neon Player's is.
const PUPIL_PLAYER_NOTE: &str = "Pupil Player's world video export (`# timestamps \
    [seconds],pts`): its world.mp4 is Player's rendering, with the visualizations that were on \
    (the gaze circle by default) drawn into the pixels; for the camera's own frames ingest the \
    recording folder's world.mp4 with world_timestamps.npy";
/// The world camera's frame times in a Pupil Capture recording folder.
pub const PUPIL_CORE_WORLD_TIMES: &str = "world_timestamps.npy";
/// Pupil's name for a video's frame times: `<video>_timestamps.npy` (or `.csv`).
const PUPIL_TIMESTAMPS_SUFFIX: &str = "_timestamps";
/// The name Pupil Cloud gives the scene camera's frame times.
pub const WORLD_TIMESTAMPS_FILE: &str = "world_timestamps.csv";
/// The scene camera's stream in a Neon recording folder.
pub const NEON_SCENE_BASENAME: &str = "Neon Scene Camera v1";

/// The warning every scene-camera stream carries, so a reader of the report knows the two
/// images of each episode frame are one.
const MONO_NOTE: &str = "note: one scene camera, each frame is both the left and the right image \
                         (gazeline's episodes are stereo)";

/// One timestamp slot of a video: the frame it times, by position.
#[derive(Debug, Clone, Copy)]
struct Slot {
    /// 1-based row (CSV line) or time record, for messages and `CameraFrame::line`.
    line: u64,
    /// `None`: the row could not be read (already counted as malformed).
    ns: Option<i64>,
}

/// One video and the slots that time its frames, in order.
struct Part {
    /// `None`: the times alone (`inspect` of a lone `world_timestamps.csv`), one frame a slot.
    video: Option<PathBuf>,
    slots: Vec<Slot>,
    /// Where the slots came from, for messages (`world_timestamps.csv`, `... ps1.time`).
    times: PathBuf,
}

/// Which device wrote a frame-times file: the camera formats that read it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SceneTimes {
    /// Pupil Cloud's `world_timestamps.csv` (integer ns) or Neon Player's (float ns).
    PupilCloud,
    /// Pupil Capture's `world_timestamps.npy` or Pupil Player's `world_timestamps.csv`
    /// (seconds of Pupil time).
    PupilCore,
}

impl SceneTimes {
    /// The `camera.format` that reads these times.
    pub fn format(self) -> CameraFormat {
        match self {
            SceneTimes::PupilCloud => CameraFormat::PupilCloud,
            SceneTimes::PupilCore => CameraFormat::PupilCore,
        }
    }

    /// Who writes them, for messages.
    fn device(self) -> &'static str {
        match self {
            SceneTimes::PupilCloud => "Pupil Cloud's",
            SceneTimes::PupilCore => "Pupil Core's",
        }
    }

    /// The file a recording keeps them in, for messages.
    pub fn usual_file(self) -> &'static str {
        match self {
            SceneTimes::PupilCloud => WORLD_TIMESTAMPS_FILE,
            SceneTimes::PupilCore => PUPIL_CORE_WORLD_TIMES,
        }
    }
}

/// Read Pupil Cloud's `world_timestamps.csv` and the scene video (`video`, default the one
/// `.mp4` in the same folder). With `scratch`, every frame is decoded into it; without
/// (`inspect`), the frames are counted by ffprobe and their paths are the video's.
pub fn read_pupil_cloud(
    timestamps: &Path,
    video: Option<&Path>,
    clock: &ClockMap,
    scratch: Option<&Path>,
) -> Result<CameraStream> {
    read_scene_video(SceneTimes::PupilCloud, timestamps, video, clock, scratch)
}

/// Read Pupil Core's `world_timestamps.npy` (or Pupil Player's `world_timestamps.csv`) and its
/// video (`video`, default `world.mp4` beside it, Pupil's naming). `scratch` as in
/// [`read_pupil_cloud`].
pub fn read_pupil_core(
    timestamps: &Path,
    video: Option<&Path>,
    clock: &ClockMap,
    scratch: Option<&Path>,
) -> Result<CameraStream> {
    read_scene_video(SceneTimes::PupilCore, timestamps, video, clock, scratch)
}

/// A frame-times file of `device` and its video; the file must be that device's.
pub fn read_scene_video(
    device: SceneTimes,
    timestamps: &Path,
    video: Option<&Path>,
    clock: &ClockMap,
    scratch: Option<&Path>,
) -> Result<CameraStream> {
    let mut report = StreamReport::new(timestamps);
    let (found, slots) = read_frame_times(timestamps, &mut report)?;
    if found != device {
        return Err(Error::invalid(
            timestamps,
            format!(
                "these are {} frame times: use camera.format = \"{}\", not \"{}\"",
                found.device(),
                found.format().name(),
                device.format().name()
            ),
        ));
    }
    let video = match video {
        Some(v) => v.to_path_buf(),
        None => video_beside(timestamps)?,
    };
    let parts = vec![Part {
        video: Some(video),
        slots,
        times: timestamps.to_path_buf(),
    }];
    frames_of(parts, report, clock, scratch)
}

/// A frame-times file alone (any of the layouts above), for `inspect` without the video: one
/// frame per row, each frame's path the file's.
pub fn read_world_timestamps_only(timestamps: &Path, clock: &ClockMap) -> Result<CameraStream> {
    let mut report = StreamReport::new(timestamps);
    let (_, slots) = read_frame_times(timestamps, &mut report)?;
    let parts = vec![Part {
        video: None,
        slots,
        times: timestamps.to_path_buf(),
    }];
    frames_of(parts, report, clock, None)
}

/// The slots of a frame-times file, whichever device wrote it: numpy's magic bytes make it
/// Pupil Capture's `.npy`, else a CSV by its header.
fn read_frame_times(path: &Path, report: &mut StreamReport) -> Result<(SceneTimes, Vec<Slot>)> {
    if crate::lines::head_bytes(path, npy::NPY_MAGIC.len())?.starts_with(npy::NPY_MAGIC) {
        return Ok((SceneTimes::PupilCore, read_npy_times(path, report)?));
    }
    read_world_timestamps(path, report)
}

/// `world_timestamps.npy`: seconds of Pupil time, one per frame. A value that is not a finite
/// time keeps its slot (dropped as malformed); an array cut short counts as truncated.
fn read_npy_times(path: &Path, report: &mut StreamReport) -> Result<Vec<Slot>> {
    let v = npy::read_vector(path)?;
    let mut slots = Vec::with_capacity(v.values.len());
    for (k, &t) in v.values.iter().enumerate() {
        let line = k as u64 + 1;
        report.records += 1;
        let ns = seconds_to_ns(t);
        if ns.is_none() {
            report.drop_record(
                DropReason::Malformed,
                line,
                format!("value {line}: expected a time in seconds, got {t}"),
            );
        }
        slots.push(Slot { line, ns });
    }
    let lacking = v.declared - v.values.len() as u64;
    if lacking > 0 {
        report.truncated = true;
        report.warn_file(format!(
            "the array ends after {} of the {} values its header states ({} byte(s) of a \
             partial value): the file was cut off; frames past the last value have no time",
            v.values.len(),
            v.declared,
            v.partial_bytes
        ));
    }
    Ok(slots)
}

/// Seconds to whole ns, `None` for what is not a time.
fn seconds_to_ns(t: f64) -> Option<i64> {
    whole_ns(t * 1e9)
}

/// A nanosecond count to whole ns, `None` for what is not a time. Float ns are rounded as they
/// are: going through seconds would move ns values near 1.7e18 by up to a few hundred ns.
fn whole_ns(ns: f64) -> Option<i64> {
    let ns = ns.round();
    (ns.is_finite() && ns.abs() < 9.2e18).then_some(ns as i64)
}

/// The rows of a `world_timestamps.csv` as slots (a row that cannot be read is dropped as
/// malformed here and keeps its slot). Pupil Cloud writes `timestamp [ns]` as integers; Neon
/// Player's video export writes `timestamp` as floating-point ns (numpy float64 through
/// `csv.DictWriter`: `1.70000000001e+18`, 256 ns steps at today's epoch), rounded here;
/// Pupil Player writes `# timestamps [seconds]` with `%f` (µs).
fn read_world_timestamps(
    path: &Path,
    report: &mut StreamReport,
) -> Result<(SceneTimes, Vec<Slot>)> {
    let what = "Pupil Cloud world_timestamps.csv (section id,recording id,timestamp [ns]), Neon Player's (recording id,timestamp) or Pupil Player's (# timestamps [seconds],pts)";
    let mut csv = CsvFile::open(path, what, None)?;
    #[derive(Clone, Copy, PartialEq)]
    enum Unit {
        IntNs,
        FloatNs,
        FloatS,
    }
    let layouts = [
        (
            WORLD_TIMESTAMP_COLUMN,
            Unit::IntNs,
            SceneTimes::PupilCloud,
            None,
        ),
        (
            NEON_PLAYER_TIMESTAMP_COLUMN,
            Unit::FloatNs,
            SceneTimes::PupilCloud,
            Some(NEON_PLAYER_NOTE),
        ),
        (
            PUPIL_PLAYER_TIMESTAMP_COLUMN,
            Unit::FloatS,
            SceneTimes::PupilCore,
            Some(PUPIL_PLAYER_NOTE),
        ),
    ];
    let Some((col, (name, unit, device, note))) = layouts
        .iter()
        .find_map(|l| csv.header.find(l.0).map(|c| (c, *l)))
    else {
        let names: Vec<&str> = layouts.iter().map(|l| l.0).collect();
        return Err(csv.header.error(format!(
            "expected one of the columns {names:?} ({what}); found {}",
            csv.header.list(8)
        )));
    };
    if let Some(note) = note {
        report.warn_file(note);
    }
    let width = csv.header.columns.len();
    let mut slots = Vec::new();
    csv.lines(report, |line, report| {
        // A line the CSV layer dropped (not UTF-8) is a row all the same.
        let mut ns = None;
        let dropped = line.drop_unless_whole(width, report, |got| {
            format!("expected {width} fields like the header, got {got}")
        });
        if !dropped {
            let raw = line.fields.get(col).copied().unwrap_or("").trim();
            let parsed = match unit {
                Unit::IntNs => raw.parse::<i64>().ok(),
                Unit::FloatNs => raw.parse::<f64>().ok().and_then(whole_ns),
                Unit::FloatS => raw.parse::<f64>().ok().and_then(seconds_to_ns),
            };
            match parsed {
                Some(v) => ns = Some(v),
                None => report.drop_record(
                    DropReason::Malformed,
                    line.no,
                    format!(
                        "column {name}: expected {}, got {raw:?}",
                        match unit {
                            Unit::IntNs => "integer nanoseconds",
                            Unit::FloatNs => "a number of nanoseconds",
                            Unit::FloatS => "a number of seconds",
                        }
                    ),
                ),
            }
        }
        slots.push(Slot { line: line.no, ns });
    })?;
    // A row the CSV layer dropped (not UTF-8 text) has no slot, so the rows after it would
    // time the wrong frames: refuse the file, naming the line.
    if report.records as usize != slots.len() {
        let at = report
            .warnings
            .iter()
            .rev()
            .find(|w| w.ends_with("not UTF-8 text"))
            .cloned()
            .unwrap_or_default();
        return Err(Error::invalid(
            path,
            format!(
                "a row that is not text ({at}): one row per frame, so the frames after it \
                 cannot be timed; fix or remove the row"
            ),
        ));
    }
    Ok((device, slots))
}

/// The video of `timestamps`: Pupil's `<video>_timestamps.*` names `<video>.mp4` (Pupil Core,
/// Neon Player); else the one `.mp4` in its folder (Pupil Cloud names it after the
/// recording).
fn video_beside(timestamps: &Path) -> Result<PathBuf> {
    let named = timestamps
        .file_stem()
        .and_then(|s| s.to_str())
        .and_then(|s| s.strip_suffix(PUPIL_TIMESTAMPS_SUFFIX))
        .map(|v| timestamps.with_file_name(format!("{v}.mp4")));
    if let Some(v) = named.filter(|v| v.is_file()) {
        return Ok(v);
    }
    let dir = timestamps.parent().unwrap_or(Path::new("."));
    let dir = if dir.as_os_str().is_empty() {
        Path::new(".")
    } else {
        dir
    };
    let mut videos: Vec<PathBuf> = std::fs::read_dir(dir)
        .at(dir)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file() && p.extension().is_some_and(|e| e.eq_ignore_ascii_case("mp4")))
        .collect();
    videos.sort();
    match videos.len() {
        1 => Ok(videos.remove(0)),
        0 => Err(Error::invalid(
            dir,
            format!(
                "no scene video: expected the recording's .mp4 beside {WORLD_TIMESTAMPS_FILE} \
                 (Pupil Cloud: download \"Timeseries Data + Scene Video\"), or name it with \
                 camera.video"
            ),
        )),
        _ => Err(Error::invalid(
            dir,
            format!(
                "{} .mp4 files ({}): name the scene video with camera.video",
                videos.len(),
                videos
                    .iter()
                    .filter_map(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        )),
    }
}

/// Read a Neon recording folder's scene camera: `Neon Scene Camera v1 ps<N>.mp4` with its
/// `.time`, parts in the order of N. `scratch` as in [`read_pupil_cloud`].
pub fn read_neon_recording(
    dir: &Path,
    clock: &ClockMap,
    scratch: Option<&Path>,
) -> Result<CameraStream> {
    let videos = crate::neon_recording::numbered(dir, NEON_SCENE_BASENAME, ".mp4")?;
    if videos.is_empty() {
        return Err(Error::invalid(
            dir,
            format!(
                "no Neon scene video: expected `{NEON_SCENE_BASENAME} ps1.mp4` with \
                 `{NEON_SCENE_BASENAME} ps1.time` in this folder"
            ),
        ));
    }
    let mut report = StreamReport::new(dir);
    let mut parts = Vec::with_capacity(videos.len());
    let mut line = 0u64;
    for (_, video) in videos {
        let times = video.with_extension("time");
        if !times.is_file() {
            return Err(Error::invalid(
                &times,
                format!(
                    "missing: the scene video part {} has no time file (one little-endian \
                     int64 ns per frame)",
                    file_name(&video)
                ),
            ));
        }
        let bytes = std::fs::read(&times).at(&times)?;
        let whole = bytes.len() / 8 * 8;
        let mut slots = Vec::with_capacity(whole / 8);
        for rec in bytes[..whole].chunks_exact(8) {
            line += 1;
            let mut b = [0u8; 8];
            b.copy_from_slice(rec);
            slots.push(Slot {
                line,
                ns: Some(i64::from_le_bytes(b)),
            });
        }
        if whole < bytes.len() {
            line += 1;
            report.records += 1;
            report.truncated = true;
            report.drop_record(
                DropReason::Truncated,
                line,
                format!(
                    "`{}` ends with {} byte(s) of a partial time record",
                    file_name(&times),
                    bytes.len() - whole
                ),
            );
        }
        report.records += slots.len() as u64;
        parts.push(Part {
            video: Some(video),
            slots,
            times,
        });
    }
    frames_of(parts, report, clock, scratch)
}

fn file_name(p: &Path) -> String {
    p.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// Pair each part's slots with its video's frames (slot k times frame k) and write the kept
/// frames into `scratch`. `report.records` already counts every slot.
fn frames_of(
    parts: Vec<Part>,
    mut report: StreamReport,
    clock: &ClockMap,
    scratch: Option<&Path>,
) -> Result<CameraStream> {
    let mut frames: Vec<CameraFrame> = Vec::new();
    let mut last: Option<(i64, u64, u64)> = None; // (ns, frame_index, line) of the last kept
    let mut first_index = 0u64;
    if let Some(dir) = scratch {
        std::fs::create_dir_all(dir).at(dir)?;
    }
    for part in parts {
        let info = part.video.as_deref().map(video::probe).transpose()?;
        let n = info.as_ref().map_or(part.slots.len() as u64, |i| i.frames);
        let video_name = part.video.as_deref().map(file_name).unwrap_or_default();
        // Which frames are kept, decided from the times alone (before any decoding).
        let mut keep: Vec<Option<(u64, i64)>> = vec![None; n as usize];
        for (k, slot) in part.slots.iter().enumerate() {
            let index = first_index + k as u64;
            if k as u64 >= n {
                report.drop_record(
                    DropReason::MissingImage,
                    slot.line,
                    format!(
                        "a time for frame {} of {video_name}, which has {n} frames",
                        k + 1
                    ),
                );
                continue;
            }
            let Some(ns) = slot.ns else { continue };
            if let Some((prev, prev_index, prev_line)) = last {
                if ns <= prev {
                    let (reason, how) = if ns == prev {
                        (DropReason::DuplicateTimestamp, "repeats")
                    } else {
                        (DropReason::TimestampBackwards, "is before")
                    };
                    report.drop_record(
                        reason,
                        slot.line,
                        format!(
                            "frame {index}: {ns} ns {how} {prev} ns of frame {prev_index} \
                             (record {prev_line})"
                        ),
                    );
                    continue;
                }
            }
            last = Some((ns, index, slot.line));
            keep[k] = Some((slot.line, ns));
        }
        let timed = part.slots.len() as u64;
        for k in timed..n {
            report.records += 1;
            report.drop_file(
                DropReason::NoTimestamp,
                part.video.as_deref().unwrap_or(&part.times),
                format!(
                    "frame {} of {video_name} has no time in {}",
                    k + 1,
                    file_name(&part.times)
                ),
            );
        }
        let paths = match (scratch, &part.video, &info) {
            (Some(dir), Some(video), Some(info)) => decode_frames(video, info, first_index, dir)?,
            (_, video, _) => vec![video.clone().unwrap_or(part.times.clone()); n as usize],
        };
        for (k, kept) in keep.iter().enumerate() {
            let Some((line, ns)) = *kept else { continue };
            let t = ns_to_s(ns);
            frames.push(CameraFrame {
                frame_index: first_index + k as u64,
                line,
                t_left_device_s: t,
                t_right_device_s: t,
                t_session_s: clock.session_from_device(t),
                left_path: paths[k].clone(),
                right_path: paths[k].clone(),
            });
        }
        first_index += n;
    }
    // Last, so the first warning is the first problem.
    report.warn_file(MONO_NOTE);
    report.kept = frames.len() as u64;
    Ok(CameraStream { frames, report })
}

/// Decode `video` into `dir` as `<index>.jpg`, one file per frame; the path of every frame
/// in order. (Every frame is written, the dropped ones too: ffmpeg writes a video's frames in
/// one run, and a dropped frame costs only its file in the session's scratch folder.)
fn decode_frames(
    video: &Path,
    info: &VideoInfo,
    first_index: u64,
    dir: &Path,
) -> Result<Vec<PathBuf>> {
    // A folder of its own, so only this run's files are counted.
    let dir = dir.join(format!("from{first_index}"));
    if dir.exists() {
        std::fs::remove_dir_all(&dir).at(&dir)?;
    }
    std::fs::create_dir_all(&dir).at(&dir)?;
    let decoded = video::decode_to_jpeg_files(video, &dir, first_index)?;
    if decoded != info.frames {
        return Err(Error::invalid(
            video,
            format!(
                "the container says {} frames, the decoder gave {decoded}: the video is damaged",
                info.frames
            ),
        ));
    }
    Ok((0..info.frames)
        .map(|k| dir.join(format!("{}.jpg", first_index + k)))
        .collect())
}
