//! The group's HDF5 episodes (the public sample of the 2024 dual-arm dataset, `Pick_0.h5`):
//! one file per episode, one row per step at a fixed rate (5 Hz), no timestamps.
//!
//! | dataset | shape | read as |
//! |---|---|---|
//! | `desc` | (1,) fixed string | the language instruction |
//! | `gaze` | (T, 4) f32 | `[left x, left y, right x, right y]`, px of each eye's 1280x720 image |
//! | `left/right_global_img` | (T, 144, 256, 3) u8 | frames (default) |
//! | `left/right_foveated_img` | (T, 320, 360, 3) u8 | frames with `camera.images = "foveated"` |
//! | `left/right_state` | (T, 7) f32 | six UR5 joints (rad) + gripper; TCP by forward kinematics |
//!
//! Row k is at `k / rate_hz` seconds. A record is a row (1-based in messages). Reading needs
//! the HDF5 C library, so it is behind the cargo feature `hdf5`; without it every function
//! here says how to get it.

use std::path::Path;

use gazeline_base::clock::ClockMap;
use gazeline_base::error::{Error, Result};
use gazeline_session::config::{Arm, ChannelOrder, Hdf5Images};
use gazeline_session::{CameraStream, GazeStream, GripperStream, RobotStream};

/// The dataset's rate (its README: "the data frequency set at 5Hz").
pub const DEFAULT_RATE_HZ: f64 = 5.0;
/// The per-eye image that `gaze` is in pixels of.
pub const GAZE_IMAGE_SIZE_PX: [u32; 2] = [1280, 720];
/// The first bytes of an HDF5 file without a user block.
pub const HDF5_MAGIC: &[u8] = b"\x89HDF\r\n\x1a\n";

/// What one HDF5 episode holds, for `inspect`.
#[derive(Debug, Clone, serde::Serialize)]
pub struct EpisodeSummary {
    pub rows: u64,
    pub instruction: Option<String>,
    /// Every dataset with its shape.
    pub datasets: Vec<(String, Vec<usize>)>,
    /// The videos beside the file (`<stem>_global.mp4`, `<stem>_foveated.mp4`) that exist.
    pub videos: Vec<VideoSummary>,
}

/// One video beside an episode file.
#[derive(Debug, Clone, serde::Serialize)]
pub struct VideoSummary {
    pub images: Hdf5Images,
    pub path: std::path::PathBuf,
    /// What ffprobe read, or why it could not.
    pub info: std::result::Result<crate::video::VideoInfo, String>,
}

/// The videos beside `path` that exist, each probed.
pub fn videos_beside(path: &Path) -> Vec<VideoSummary> {
    [Hdf5Images::Global, Hdf5Images::Foveated]
        .into_iter()
        .map(|images| (images, video_beside(path, images)))
        .filter(|(_, p)| p.is_file())
        .map(|(images, p)| VideoSummary {
            images,
            info: crate::video::probe(&p).map_err(|e| e.to_string()),
            path: p,
        })
        .collect()
}

#[cfg(not(feature = "hdf5"))]
fn unsupported(path: &Path) -> Error {
    Error::invalid(
        path,
        "an HDF5 episode, but this gazeline was built without HDF5 support: rebuild it with \
         `cargo build --features hdf5` (needs the HDF5 C library, e.g. apt install libhdf5-dev)",
    )
}

#[cfg(not(feature = "hdf5"))]
mod imp {
    use super::*;
    pub fn summary(path: &Path) -> Result<EpisodeSummary> {
        Err(unsupported(path))
    }
    pub fn camera(
        path: &Path,
        _: Hdf5Images,
        _: ChannelOrder,
        _: Option<&Path>,
        _: f64,
        _: &ClockMap,
        _: &Path,
    ) -> Result<CameraStream> {
        Err(unsupported(path))
    }
    pub fn gaze(path: &Path, _: [u32; 2], _: f64, _: &ClockMap) -> Result<GazeStream> {
        Err(unsupported(path))
    }
    pub fn robot(
        path: &Path,
        _: Arm,
        _: f64,
        _: &ClockMap,
    ) -> Result<(RobotStream, GripperStream)> {
        Err(unsupported(path))
    }
}

#[cfg(feature = "hdf5")]
mod imp {
    use super::*;
    use gazeline_base::error::IoContext;
    use gazeline_base::kinematics::ur5_forward_kinematics;
    use gazeline_session::{
        CameraFrame, DropReason, GazePoint, GazeSample, GripperSample, RobotSample, RobotTime,
        StreamReport, TcpFrom,
    };

    fn open(path: &Path) -> Result<hdf5::File> {
        if !path.is_file() {
            return Err(Error::invalid(
                path,
                "missing file: expected an HDF5 episode (.h5) here",
            ));
        }
        hdf5::File::open(path).map_err(|e| {
            let e = e.to_string();
            // HDF5 locks a file it opens; a writer elsewhere holds it exclusively.
            let hint = if e.contains("unable to lock file") {
                " (another process has the file open for writing: wait until it is done, or \
                 set HDF5_USE_FILE_LOCKING=FALSE if the file is complete)"
            } else {
                ""
            };
            Error::invalid(path, format!("not a readable HDF5 file: {e}{hint}"))
        })
    }

    /// A dataset of `shape` (`None` = any length), or an error naming what the file has.
    fn dataset(
        file: &hdf5::File,
        path: &Path,
        name: &str,
        shape: &[Option<usize>],
    ) -> Result<(hdf5::Dataset, Vec<usize>)> {
        let ds = file.dataset(name).map_err(|_| {
            let have = file.member_names().unwrap_or_default().join(", ");
            Error::invalid(path, format!("missing dataset {name}; the file has {have}"))
        })?;
        let got = ds.shape();
        let fits = got.len() == shape.len()
            && got
                .iter()
                .zip(shape)
                .all(|(g, w)| w.is_none_or(|w| *g == w));
        if !fits {
            let want: Vec<String> = shape
                .iter()
                .map(|d| d.map_or("T".to_string(), |n| n.to_string()))
                .collect();
            return Err(Error::invalid(
                path,
                format!(
                    "dataset {name} has shape {got:?}, expected ({})",
                    want.join(", ")
                ),
            ));
        }
        Ok((ds, got))
    }

    fn read<T: hdf5::H5Type>(ds: &hdf5::Dataset, path: &Path, name: &str) -> Result<Vec<T>> {
        check_size(ds, path, name, std::mem::size_of::<T>())?;
        ds.read_raw::<T>().map_err(|e| {
            // A filter the library lacks fails deep inside it ("can't open directory:
            // .../plugins"): name the filter instead. (Asked only after a failure: an optional
            // filter the writer skipped is listed but not needed.)
            missing_filter(ds, path, name).unwrap_or_else(|| {
                Error::invalid(path, format!("dataset {name} does not read: {e}"))
            })
        })
    }

    /// The registered ids of the compression filters h5py users meet, with how to get each.
    const FILTERS: &[(i32, &str, &str)] = &[
        (
            32000,
            "LZF",
            "Debian: apt install hdf5-plugin-lzf (gazeline's own hdf5 builds include it)",
        ),
        (
            32001,
            "Blosc",
            "Debian: apt install hdf5-filter-plugin-blosc-serial",
        ),
        (32004, "LZ4", "Debian: apt install hdf5-filter-plugin"),
        (
            32008,
            "Bitshuffle",
            "Debian: apt install hdf5-filter-plugin",
        ),
        (307, "bzip2", "Debian: apt install hdf5-filter-plugin"),
        (
            32013,
            "ZFP",
            "Debian: apt install hdf5-filter-plugin-zfp-serial",
        ),
        (
            32015,
            "Zstandard",
            "pip install hdf5plugin, whose package folder plugins/ holds it",
        ),
        (1, "deflate (gzip)", "use a libhdf5 built with zlib"),
        (4, "szip", "use a libhdf5 built with szip (libaec)"),
    ];

    /// The error for a dataset whose filter pipeline holds a filter this libhdf5 cannot
    /// decode, naming it and how to get it; `None` when every filter is there.
    fn missing_filter(ds: &hdf5::Dataset, path: &Path, name: &str) -> Option<Error> {
        for f in ds.filters() {
            if f.is_available() {
                continue;
            }
            let id = f.id();
            let (what, how) = FILTERS
                .iter()
                .find(|(i, _, _)| *i == id)
                .map(|(_, w, h)| (w.to_string(), h.to_string()))
                .unwrap_or_else(|| {
                    (
                        format!("filter {id}"),
                        "find its plugin by this id in the HDF Group's registry of filters"
                            .to_string(),
                    )
                });
            return Some(Error::invalid(
                path,
                format!(
                    "dataset {name} is compressed with {what} (HDF5 filter id {id}), which this \
                     HDF5 library cannot decode: {how}, then point HDF5_PLUGIN_PATH at the \
                     folder holding the plugin (Debian: /usr/lib/x86_64-linux-gnu/hdf5/serial/\
                     plugins); or rewrite the file without it (h5repack -f NONE)"
                ),
            ));
        }
        None
    }

    /// The element count of the dataset's shape; `None` past 2^64.
    fn declared_elements(ds: &hdf5::Dataset) -> Option<u64> {
        ds.shape()
            .iter()
            .try_fold(1u64, |acc, d| acc.checked_mul(*d as u64))
    }

    /// A damaged header can declare a dataset of exabytes, and the library allocates the whole
    /// buffer before reading: refuse sizes no file of this size can hold (even compressed
    /// 4096:1), instead of aborting on the allocation.
    fn check_size(ds: &hdf5::Dataset, path: &Path, name: &str, elem: usize) -> Result<()> {
        let file_len = std::fs::metadata(path).at(path)?.len();
        let limit = file_len.saturating_mul(4096).saturating_add(1 << 20);
        let shape = ds.shape();
        // The stored element can be larger than the one read (a damaged type of 4 GB was seen);
        // the library converts through buffers of the stored size.
        let stored = ds.dtype().map_err(|e| {
            Error::invalid(path, format!("dataset {name} has an unreadable type: {e}"))
        })?;
        let n = declared_elements(ds);
        let elem = elem.max(stored.size());
        let bytes = n.and_then(|n| n.checked_mul(elem as u64));
        if bytes.is_none_or(|b| b > limit) {
            return Err(Error::invalid(
                path,
                format!(
                    "dataset {name} declares shape {shape:?} of {elem}-byte elements ({} bytes), \
                     more than a {file_len}-byte file can hold: the file is damaged or truncated",
                    bytes.map_or("over 2^64".to_string(), |b| b.to_string())
                ),
            ));
        }
        // Contiguous data must lie inside the file and hold every stored element: libhdf5 1.10
        // reads a damaged layout's out-of-file range with a plain memcpy (seen by fuzzing).
        let stored_need = n.and_then(|n| n.checked_mul(stored.size() as u64));
        if let (Some(offset), Some(need)) = (ds.offset(), stored_need) {
            let have = ds.storage_size();
            if have < need || offset.saturating_add(have) > file_len {
                return Err(Error::invalid(
                    path,
                    format!(
                        "dataset {name}: {need} bytes of data declared, {have} stored at byte \
                         {offset} of a {file_len}-byte file: the file is damaged or truncated"
                    ),
                ));
            }
        }
        Ok(())
    }

    pub fn summary(path: &Path) -> Result<EpisodeSummary> {
        let file = open(path)?;
        let mut datasets = Vec::new();
        for name in file.member_names().unwrap_or_default() {
            if let Ok(ds) = file.dataset(&name) {
                datasets.push((name, ds.shape()));
            }
        }
        let rows = rows(&file).unwrap_or(0) as u64;
        Ok(EpisodeSummary {
            rows,
            instruction: instruction(&file, path),
            datasets,
            videos: videos_beside(path),
        })
    }

    /// `desc` as text (a fixed-length byte string up to 256 bytes).
    fn instruction(file: &hdf5::File, path: &Path) -> Option<String> {
        let ds = file.dataset("desc").ok()?;
        // One short string: a damaged shape or a huge stored type must not size the buffers.
        use hdf5::types::TypeDescriptor::{FixedAscii, FixedUnicode};
        let is_string = match ds.dtype().and_then(|t| t.to_descriptor()) {
            Ok(FixedAscii(n) | FixedUnicode(n)) => n <= 256,
            _ => false,
        };
        if !is_string || declared_elements(&ds).is_none_or(|n| n > 16) {
            return None;
        }
        check_size(&ds, path, "desc", 256).ok()?;
        let v = ds.read_raw::<hdf5::types::FixedAscii<256>>().ok()?;
        v.first()
            .map(|s| s.as_str().trim_end_matches('\0').to_string())
    }

    /// The instruction of an episode file, if it has one.
    pub fn read_instruction(path: &Path) -> Option<String> {
        instruction(&hdf5::File::open(path).ok()?, path)
    }

    /// Rows of the episode: those of `gaze`, else of the first per-row dataset.
    fn rows(file: &hdf5::File) -> Option<usize> {
        if let Ok(ds) = file.dataset("gaze") {
            return ds.shape().first().copied();
        }
        file.member_names()
            .ok()?
            .iter()
            .filter(|n| *n != "desc")
            .find_map(|n| file.dataset(n).ok()?.shape().first().copied())
    }

    pub fn camera(
        path: &Path,
        images: Hdf5Images,
        order: ChannelOrder,
        video: Option<&Path>,
        rate_hz: f64,
        clock: &ClockMap,
        scratch: &Path,
    ) -> Result<CameraStream> {
        let file = open(path)?;
        let kind = images.as_str();
        let names = [format!("left_{kind}_img"), format!("right_{kind}_img")];
        let has_datasets = names.iter().all(|n| file.dataset(n).is_ok());
        if video.is_none() && has_datasets {
            return camera_from_datasets(&file, path, &names, order, rate_hz, clock, scratch);
        }
        let video = video
            .map(Path::to_path_buf)
            .unwrap_or_else(|| video_beside(path, images));
        if !video.is_file() {
            let have = file.member_names().unwrap_or_default().join(", ");
            return Err(Error::invalid(
                path,
                format!(
                    "no frames: missing datasets {} and {} (the file has {have}), and no video \
                     {} beside it. The group's episodes keep their frames in <stem>_global.mp4 \
                     and <stem>_foveated.mp4 next to the .h5: put them there, \
                     or name the video with camera.video in session.toml",
                    names[0],
                    names[1],
                    video.display()
                ),
            ));
        }
        let rows = rows(&file).unwrap_or(0);
        camera_from_video(path, &video, rows, rate_hz, clock, scratch)
    }

    fn png(rgb: &[u8], w: usize, h: usize, file: &Path, what: &dyn Fn() -> String) -> Result<()> {
        let mut png = Vec::new();
        image::ImageEncoder::write_image(
            image::codecs::png::PngEncoder::new(&mut png),
            rgb,
            w as u32,
            h as u32,
            image::ExtendedColorType::Rgb8,
        )
        .map_err(|e| Error::invalid(file, format!("{}: PNG encoding failed: {e}", what())))?;
        std::fs::write(file, png).at(file)
    }

    /// Frames from the episode's MP4: each decoded frame holds both eyes side by side (left
    /// eye in the left half), one frame per HDF5 row.
    fn camera_from_video(
        path: &Path,
        video: &Path,
        rows: usize,
        rate_hz: f64,
        clock: &ClockMap,
        scratch: &Path,
    ) -> Result<CameraStream> {
        let info = crate::video::probe(video)?;
        if info.width % 2 != 0 {
            return Err(Error::invalid(
                video,
                format!(
                    "frames are {} x {} px: an odd width cannot hold two eyes side by side",
                    info.width, info.height
                ),
            ));
        }
        if info.frames != rows as u64 {
            return Err(Error::invalid(
                video,
                format!(
                    "{} frames, but {} has {rows} rows: one frame per row is expected (is this \
                     the video of another episode, or cut short?)",
                    info.frames,
                    path.display()
                ),
            ));
        }
        let mut report = StreamReport::new(video);
        if let Some(fps) = info.fps.filter(|f| (f - rate_hz).abs() > 1e-6) {
            report.warn(
                0,
                format!(
                    "the video says {fps} fps, the episode's rows are at {rate_hz} Hz: frames \
                     are timed by row"
                ),
            );
        }
        for side in ["left", "right"] {
            std::fs::create_dir_all(scratch.join(side)).at(scratch)?;
        }
        let (w, h) = (info.width as usize / 2, info.height as usize);
        let mut frames = Vec::with_capacity(rows);
        let mut half = vec![0u8; w * h * 3];
        let decoded = crate::video::decode_rgb(video, &info, |k, rgb| {
            report.records += 1;
            let mut paths = Vec::with_capacity(2);
            for (i, side) in ["left", "right"].into_iter().enumerate() {
                for y in 0..h {
                    let row = &rgb[(y * 2 * w + i * w) * 3..(y * 2 * w + (i + 1) * w) * 3];
                    half[y * w * 3..(y + 1) * w * 3].copy_from_slice(row);
                }
                let file = scratch.join(side).join(format!("{k}.png"));
                png(&half, w, h, &file, &|| format!("frame {}", k + 1))?;
                paths.push(file);
            }
            let t = k as f64 / rate_hz;
            let right_path = paths.pop().expect("two sides");
            let left_path = paths.pop().expect("two sides");
            frames.push(CameraFrame {
                frame_index: k,
                line: k + 1,
                t_left_device_s: t,
                t_right_device_s: t,
                t_session_s: clock.session_from_device(t),
                left_path,
                right_path,
            });
            Ok(())
        })?;
        if decoded != info.frames {
            return Err(Error::invalid(
                video,
                format!(
                    "the container lists {} frames but {decoded} decoded",
                    info.frames
                ),
            ));
        }
        report.kept = frames.len() as u64;
        Ok(CameraStream { frames, report })
    }

    fn camera_from_datasets(
        file: &hdf5::File,
        path: &Path,
        names: &[String; 2],
        order: ChannelOrder,
        rate_hz: f64,
        clock: &ClockMap,
        scratch: &Path,
    ) -> Result<CameraStream> {
        let mut report = StreamReport::new(path);
        let mut sides = Vec::new();
        for (side, name) in ["left", "right"].into_iter().zip(names) {
            let (ds, shape) = dataset(file, path, name, &[None, None, None, Some(3)])?;
            sides.push((name.clone(), shape.clone(), read::<u8>(&ds, path, name)?));
            std::fs::create_dir_all(scratch.join(side)).at(scratch)?;
        }
        let (ln, ls, left) = &sides[0];
        let (rn, rs, right) = &sides[1];
        if ls != rs {
            return Err(Error::invalid(
                path,
                format!("{ln} has shape {ls:?} but {rn} {rs:?}"),
            ));
        }
        let (rows, h, w) = (ls[0], ls[1], ls[2]);
        if h == 0 || w == 0 {
            return Err(Error::invalid(
                path,
                format!("{ln} has shape {ls:?}: images of zero pixels"),
            ));
        }
        let frame_bytes = h * w * 3;
        let mut frames = Vec::with_capacity(rows);
        for k in 0..rows {
            report.records += 1;
            let t = k as f64 / rate_hz;
            let mut paths = Vec::new();
            for (side, data) in [("left", left), ("right", right)] {
                let Some(px) = data.get(k * frame_bytes..(k + 1) * frame_bytes) else {
                    continue;
                };
                let rgb: Vec<u8> = match order {
                    ChannelOrder::Rgb => px.to_vec(),
                    ChannelOrder::Bgr => px.chunks(3).flat_map(|c| [c[2], c[1], c[0]]).collect(),
                };
                let file = scratch.join(side).join(format!("{k}.png"));
                png(&rgb, w, h, &file, &|| format!("row {}", k + 1))?;
                paths.push(file);
            }
            let [left_path, right_path]: [std::path::PathBuf; 2] = match paths.try_into() {
                Ok(p) => p,
                Err(_) => {
                    report.drop_record(
                        DropReason::MissingImage,
                        k as u64 + 1,
                        format!("row {}: image data ends early", k + 1),
                    );
                    continue;
                }
            };
            frames.push(CameraFrame {
                frame_index: k as u64,
                line: k as u64 + 1,
                t_left_device_s: t,
                t_right_device_s: t,
                t_session_s: clock.session_from_device(t),
                left_path,
                right_path,
            });
        }
        report.kept = frames.len() as u64;
        Ok(CameraStream { frames, report })
    }

    pub fn gaze(
        path: &Path,
        size_px: [u32; 2],
        rate_hz: f64,
        clock: &ClockMap,
    ) -> Result<GazeStream> {
        let file = open(path)?;
        let (ds, shape) = dataset(&file, path, "gaze", &[None, Some(4)])?;
        let values = read::<f32>(&ds, path, "gaze")?;
        let mut report = StreamReport::new(path);
        let mut samples = Vec::with_capacity(shape[0]);
        let norm = |x: f32, y: f32| {
            let (x, y) = (x as f64, y as f64);
            // No validity in the file: a NaN point is a lost eye.
            (x.is_finite() && y.is_finite())
                .then_some([x / size_px[0] as f64, y / size_px[1] as f64])
        };
        for (k, row) in values.chunks_exact(4).enumerate() {
            report.records += 1;
            let t = k as f64 / rate_hz;
            // Each eye's point is in its own image: the left eye's in the left image, the
            // right's in the right one.
            let (left, right) = (norm(row[0], row[1]), norm(row[2], row[3]));
            samples.push(GazeSample {
                line: k as u64 + 1,
                t_device_s: t,
                t_session_s: clock.session_from_device(t),
                point: left.map(|in_norm| GazePoint {
                    in_norm,
                    left_eye_seen: true,
                    right_eye_seen: right.is_some(),
                }),
                point_right: right,
            });
        }
        report.kept = samples.len() as u64;
        Ok(GazeStream {
            samples,
            report,
            per_eye: true,
            blinks: None,
        })
    }

    pub fn robot(
        path: &Path,
        arm: Arm,
        rate_hz: f64,
        clock: &ClockMap,
    ) -> Result<(RobotStream, GripperStream)> {
        let file = open(path)?;
        let name = format!("{}_state", arm.as_str());
        let (ds, _) = dataset(&file, path, &name, &[None, Some(7)])?;
        let values = read::<f32>(&ds, path, &name)?;
        let mut report = StreamReport::new(path);
        let mut grip_report = StreamReport::new(path);
        let mut samples = Vec::new();
        let mut grip = Vec::new();
        for (k, row) in values.chunks_exact(7).enumerate() {
            let no = k as u64 + 1;
            let t = k as f64 / rate_hz;
            report.records += 1;
            grip_report.records += 1;
            let mut q = [0.0; 6];
            for (v, r) in q.iter_mut().zip(row) {
                *v = *r as f64;
            }
            if q.iter().all(|v| v.is_finite()) {
                let (p, rot) = ur5_forward_kinematics(q);
                samples.push(RobotSample {
                    line: no,
                    t_device_s: t,
                    t_session_s: clock.session_from_device(t),
                    tcp_in_base_m: p,
                    tcp_rotvec_rad: rot.to_rotvec(),
                    joints_rad: Some(q),
                    gripper_raw: Some(row[6] as f64),
                });
            } else {
                report.drop_record(
                    DropReason::NonFinite,
                    no,
                    format!("{name} row {no}: joints {q:?} are not all finite"),
                );
            }
            let g = row[6] as f64;
            if g.is_finite() {
                grip.push(GripperSample {
                    line: no,
                    t_device_s: t,
                    t_session_s: clock.session_from_device(t),
                    raw: g,
                });
            } else {
                grip_report.drop_record(
                    DropReason::NonFinite,
                    no,
                    format!("{name} row {no}: gripper is {g}"),
                );
            }
        }
        report.kept = samples.len() as u64;
        grip_report.kept = grip.len() as u64;
        let robot = RobotStream {
            samples,
            report,
            columns: vec![name],
            time: RobotTime::FixedRate { rate_hz },
            tcp: TcpFrom::ForwardKinematics,
            fk_check: None,
        };
        Ok((
            robot,
            GripperStream {
                samples: grip,
                report: grip_report,
            },
        ))
    }
}

/// Datasets, rows and instruction of an episode file.
pub fn summary(path: &Path) -> Result<EpisodeSummary> {
    imp::summary(path)
}

/// The stereo frames, written as PNG files into `scratch`: from the `<side>_<images>_img`
/// datasets when the file has them and no `video` is named, else from the video (`video`, or
/// `<stem>_<images>.mp4` beside the file), split into its left and right halves.
pub fn read_camera(
    path: &Path,
    images: Hdf5Images,
    order: ChannelOrder,
    video: Option<&Path>,
    rate_hz: f64,
    clock: &ClockMap,
    scratch: &Path,
) -> Result<CameraStream> {
    imp::camera(path, images, order, video, rate_hz, clock, scratch)
}

/// `<stem>_<images>.mp4` in the folder of `path`, where the group's episodes keep their frames.
pub fn video_beside(path: &Path, images: Hdf5Images) -> std::path::PathBuf {
    let stem = path.file_stem().unwrap_or_default().to_string_lossy();
    path.with_file_name(format!("{stem}_{}.mp4", images.as_str()))
}

/// The gaze of both eyes, each in its own image (the left eye's as `point`, the right's as
/// `point_right`), normalized by `size_px` (1280x720).
pub fn read_gaze(
    path: &Path,
    size_px: [u32; 2],
    rate_hz: f64,
    clock: &ClockMap,
) -> Result<GazeStream> {
    imp::gaze(path, size_px, rate_hz, clock)
}

/// One arm's state: the robot stream (TCP by UR5 forward kinematics) and its gripper value.
pub fn read_robot(
    path: &Path,
    arm: Arm,
    rate_hz: f64,
    clock: &ClockMap,
) -> Result<(RobotStream, GripperStream)> {
    imp::robot(path, arm, rate_hz, clock)
}

/// The episode's `desc`, when the file has one and HDF5 support is built in.
pub fn read_instruction(path: &Path) -> Option<String> {
    #[cfg(feature = "hdf5")]
    {
        imp::read_instruction(path)
    }
    #[cfg(not(feature = "hdf5"))]
    {
        let _ = path;
        None
    }
}

/// Every read the readers can make of `path` (both image kinds, the gaze of both eyes, both
/// arms, the instruction), each on its own so one's error cannot hide another's crash; the
/// first error, if any. `__probe-hdf5` runs it in a child process, the fuzz target in-process.
pub fn probe(path: &Path, clock: &ClockMap) -> Result<()> {
    let scratch = tempfile::tempdir().map_err(|e| Error::invalid(path, e.to_string()))?;
    let mut results = vec![summary(path).map(drop)];
    let _ = read_instruction(path);
    for (i, (images, order)) in [
        (Hdf5Images::Global, ChannelOrder::Rgb),
        (Hdf5Images::Foveated, ChannelOrder::Bgr),
    ]
    .into_iter()
    .enumerate()
    {
        let dir = scratch.path().join(format!("frames{i}"));
        results
            .push(read_camera(path, images, order, None, DEFAULT_RATE_HZ, clock, &dir).map(drop));
    }
    results.push(read_gaze(path, GAZE_IMAGE_SIZE_PX, DEFAULT_RATE_HZ, clock).map(drop));
    for arm in [Arm::Left, Arm::Right] {
        results.push(read_robot(path, arm, DEFAULT_RATE_HZ, clock).map(drop));
    }
    results.into_iter().collect()
}

/// Runs [`probe`] on `path` in a child process (`exe __probe-hdf5 PATH`), so that a file
/// which crashes libhdf5 itself (1.10 segfaults on some damaged headers, found by fuzzing)
/// fails its one session with an error instead of taking the whole run down.
pub fn probe_in_child(exe: &Path, path: &Path) -> Result<()> {
    let status = std::process::Command::new(exe)
        .arg("__probe-hdf5")
        .arg(path)
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .status()
        .map_err(|e| Error::invalid(path, format!("could not start {}: {e}", exe.display())))?;
    if status.success() {
        return Ok(());
    }
    #[cfg(unix)]
    let how = std::os::unix::process::ExitStatusExt::signal(&status)
        .map_or_else(|| status.to_string(), |s| format!("signal {s}"));
    #[cfg(not(unix))]
    let how = status.to_string();
    Err(Error::invalid(
        path,
        format!(
            "the HDF5 library crashed reading this file ({how}, in a separate process): the \
             file is damaged. libhdf5 1.10 cannot read such files safely; 1.14 or later refuses \
             them with an error"
        ),
    ))
}
