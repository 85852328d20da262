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
use gazeline_session::config::{Arm, ChannelOrder, DisplayedImage, Hdf5Images};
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
        _: f64,
        _: &ClockMap,
        _: &Path,
    ) -> Result<CameraStream> {
        Err(unsupported(path))
    }
    pub fn gaze(
        path: &Path,
        _: DisplayedImage,
        _: [u32; 2],
        _: f64,
        _: &ClockMap,
    ) -> Result<GazeStream> {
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
    use gazeline_base::geometry::ur5_forward_kinematics;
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
        ds.read_raw::<T>()
            .map_err(|e| Error::invalid(path, format!("dataset {name} does not read: {e}")))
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
        let rows = datasets
            .iter()
            .find(|(n, _)| n == "gaze")
            .and_then(|(_, s)| s.first())
            .copied()
            .unwrap_or(0) as u64;
        Ok(EpisodeSummary {
            rows,
            instruction: instruction(&file, path),
            datasets,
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

    pub fn camera(
        path: &Path,
        images: Hdf5Images,
        order: ChannelOrder,
        rate_hz: f64,
        clock: &ClockMap,
        scratch: &Path,
    ) -> Result<CameraStream> {
        let file = open(path)?;
        let kind = match images {
            Hdf5Images::Global => "global",
            Hdf5Images::Foveated => "foveated",
        };
        let mut report = StreamReport::new(path);
        let mut sides = Vec::new();
        for side in ["left", "right"] {
            let name = format!("{side}_{kind}_img");
            let (ds, shape) = dataset(&file, path, &name, &[None, None, None, Some(3)])?;
            sides.push((name.clone(), shape.clone(), read::<u8>(&ds, path, &name)?));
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
                let mut png = Vec::new();
                image::ImageEncoder::write_image(
                    image::codecs::png::PngEncoder::new(&mut png),
                    &rgb,
                    w as u32,
                    h as u32,
                    image::ExtendedColorType::Rgb8,
                )
                .map_err(|e| {
                    Error::invalid(path, format!("row {}: PNG encoding failed: {e}", k + 1))
                })?;
                std::fs::write(&file, png).at(&file)?;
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
        eye: DisplayedImage,
        size_px: [u32; 2],
        rate_hz: f64,
        clock: &ClockMap,
    ) -> Result<GazeStream> {
        let file = open(path)?;
        let (ds, shape) = dataset(&file, path, "gaze", &[None, Some(4)])?;
        let values = read::<f32>(&ds, path, "gaze")?;
        let col = match eye {
            DisplayedImage::Left => 0,
            DisplayedImage::Right => 2,
        };
        let mut report = StreamReport::new(path);
        let mut samples = Vec::with_capacity(shape[0]);
        for (k, row) in values.chunks_exact(4).enumerate() {
            report.records += 1;
            let t = k as f64 / rate_hz;
            let (x, y) = (row[col] as f64, row[col + 1] as f64);
            // No validity in the file: a NaN point is a lost sample.
            let point = (x.is_finite() && y.is_finite()).then_some(GazePoint {
                in_norm: [x / size_px[0] as f64, y / size_px[1] as f64],
                left_eye_seen: row[0].is_finite() && row[1].is_finite(),
                right_eye_seen: row[2].is_finite() && row[3].is_finite(),
            });
            samples.push(GazeSample {
                line: k as u64 + 1,
                t_device_s: t,
                t_session_s: clock.session_from_device(t),
                point,
            });
        }
        report.kept = samples.len() as u64;
        Ok(GazeStream { samples, report })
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

/// The stereo frames (`<side>_<images>_img`), written as PNG files into `scratch`.
pub fn read_camera(
    path: &Path,
    images: Hdf5Images,
    order: ChannelOrder,
    rate_hz: f64,
    clock: &ClockMap,
    scratch: &Path,
) -> Result<CameraStream> {
    imp::camera(path, images, order, rate_hz, clock, scratch)
}

/// The gaze of the eye whose image is displayed, normalized by `size_px` (1280x720).
pub fn read_gaze(
    path: &Path,
    eye: DisplayedImage,
    size_px: [u32; 2],
    rate_hz: f64,
    clock: &ClockMap,
) -> Result<GazeStream> {
    imp::gaze(path, eye, size_px, rate_hz, clock)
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
        results.push(read_camera(path, images, order, DEFAULT_RATE_HZ, clock, &dir).map(drop));
    }
    for eye in [DisplayedImage::Left, DisplayedImage::Right] {
        results.push(read_gaze(path, eye, GAZE_IMAGE_SIZE_PX, DEFAULT_RATE_HZ, clock).map(drop));
    }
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
