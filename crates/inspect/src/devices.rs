//! Lone device files and recordings that are not a session: a camera timestamp file, a scene
//! camera's frame times, a gaze CSV, an HDF5 episode, an XDF recording, a ROS 2 bag, an image.

use std::path::{Path, PathBuf};

use serde::Serialize;

use gazeline_base::clock::ClockMap;
use gazeline_base::error::Result;
use gazeline_readers::{camera, gaze_csv, gripper_csv, rtde, tobii_g3, DetectedFormat};
use gazeline_session::{GazeStream, ImageEncoding};

use crate::stream::{camera_inspect, gaze_inspect, gripper_inspect, robot_inspect, StreamInspect};
use crate::InspectReport;

/// SRanipal and Tobii HMD directions need intrinsics to become points; a lone file is inspected with a
/// 90-degree square view (validity and rate do not depend on it).
const LONE_FILE_INTRINSICS: gazeline_base::geometry::Pinhole = gazeline_base::geometry::Pinhole {
    width_px: 1000,
    height_px: 1000,
    fx_px: 500.0,
    fy_px: 500.0,
    cx_px: 500.0,
    cy_px: 500.0,
};

/// An XDF file: every stream with its samples and clock, and the damage found.
#[derive(Debug, Clone, Serialize)]
pub struct XdfInspect {
    pub path: PathBuf,
    pub streams: Vec<gazeline_readers::xdf::StreamSummary>,
    pub problems: Vec<String>,
}

#[derive(Debug, Clone, Serialize)]
pub struct Hdf5Inspect {
    pub path: PathBuf,
    pub summary: gazeline_readers::hdf5_episode::EpisodeSummary,
    /// The row rate assumed (the file has no timestamps).
    pub rate_hz: f64,
    /// Gaze (both eyes, each in its own image), then the left and the right arm where present.
    pub streams: Vec<StreamInspect>,
}

/// A ROS 2 bag folder: the files `metadata.yaml` lists and every topic over all of them.
#[derive(Debug, Clone, Serialize)]
pub struct BagInspect {
    pub path: PathBuf,
    pub files: Vec<PathBuf>,
    /// (topic, type, messages).
    pub topics: Vec<(String, String, u64)>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ImageInspect {
    pub path: PathBuf,
    pub encoding: ImageEncoding,
    pub width_px: u32,
    pub height_px: u32,
    pub bytes: u64,
}

/// A device file or recording that is not a session (and not one of gazeline's outputs),
/// read with its reader's defaults on the device clock.
pub(crate) fn inspect_file(path: &Path, format: DetectedFormat) -> Result<InspectReport> {
    let id = ClockMap::IDENTITY;
    match &format {
        DetectedFormat::CameraTimestamps => {
            Ok(InspectReport::Stream(inspect_camera_file(path, &format)?))
        }
        DetectedFormat::TobiiG3 { .. } => {
            let stream = tobii_g3::read_gazedata(path, &id)?;
            Ok(InspectReport::Stream(gaze_inspect(
                &stream,
                format.clone(),
                false,
            )))
        }
        DetectedFormat::RtdeCsv { .. } | DetectedFormat::UrRtdeCsv { .. } => {
            let opts = rtde::RtdeOptions {
                allow_row_index_time: true,
                ..Default::default()
            };
            let stream = rtde::read_rtde_with(path, &id, None, &opts)?;
            Ok(InspectReport::Stream(robot_inspect(
                &stream,
                format.clone(),
                false,
            )))
        }
        DetectedFormat::PupilCloudWorldTimestamps | DetectedFormat::PupilCoreWorldTimestamps => {
            // A Pupil Core recording folder: its world camera.
            let times = if path.is_dir() {
                path.join(gazeline_readers::scene_video::PUPIL_CORE_WORLD_TIMES)
            } else {
                path.to_path_buf()
            };
            Ok(InspectReport::Stream(inspect_world_timestamps(
                &times, &format,
            )?))
        }
        DetectedFormat::PupilCloudBlinks => {
            // Blinks mean something only against the samples: inspect the gaze beside them.
            let gaze = path.with_file_name("gaze.csv");
            if !gaze.is_file() {
                return Err(gazeline_base::error::Error::invalid(
                    path,
                    "a Pupil Cloud blinks.csv: inspect the export's gaze.csv, which reads these \
                     blinks (no gaze.csv beside this file)",
                ));
            }
            let stream = read_gaze_csv(&gaze, &DetectedFormat::PupilCloudGaze)?;
            Ok(InspectReport::Stream(gaze_inspect(
                &stream,
                DetectedFormat::PupilCloudGaze,
                false,
            )))
        }
        DetectedFormat::NeonRecording => {
            // Neon's scene camera is 1600 x 1200 px.
            let size = gazeline_readers::pupil_cloud::NEON_SCENE_PX;
            let stream = gazeline_readers::neon_recording::read_gaze(path, &id, size)?;
            Ok(InspectReport::Stream(gaze_inspect(
                &stream,
                format.clone(),
                false,
            )))
        }
        DetectedFormat::TobiiProCsv { .. }
        | DetectedFormat::TobiiProHmdCsv
        | DetectedFormat::PupilCloudGaze
        | DetectedFormat::PupilCore
        | DetectedFormat::SranipalCsv
        | DetectedFormat::PlainGazeCsv => {
            let stream = read_gaze_csv(path, &format)?;
            Ok(InspectReport::Stream(gaze_inspect(
                &stream,
                format.clone(),
                false,
            )))
        }
        DetectedFormat::GripperCsv { columns } => {
            let column = columns.first().cloned().unwrap_or_default();
            let stream = gripper_csv::read_gripper_csv(path, &column, &id)?;
            Ok(InspectReport::Stream(gripper_inspect(
                &stream,
                format.clone(),
                false,
            )))
        }
        DetectedFormat::Image { .. } => {
            let img = gazeline_readers::load_image(path)?;
            Ok(InspectReport::Image(ImageInspect {
                path: path.to_path_buf(),
                encoding: img.encoding,
                width_px: img.width_px,
                height_px: img.height_px,
                bytes: img.bytes.len() as u64,
            }))
        }
        DetectedFormat::Xdf => {
            let file = gazeline_readers::xdf::read(path)?;
            let mut problems = file.problems.clone();
            for s in &file.streams {
                problems.extend(s.problems.iter().map(|p| format!("stream {}: {p}", s.id)));
            }
            Ok(InspectReport::Xdf(XdfInspect {
                path: path.to_path_buf(),
                streams: file.summaries(),
                problems,
            }))
        }
        DetectedFormat::Hdf5 => Ok(InspectReport::Hdf5(inspect_hdf5(path, &format)?)),
        DetectedFormat::Ros2Bag { .. } => {
            let files = gazeline_readers::ros2_bag::bag_files(path)?;
            let topics = gazeline_readers::ros2_bag::bag_topics(&files)?
                .into_iter()
                .map(|(t, (ty, n))| (t, ty, n))
                .collect();
            Ok(InspectReport::Ros2Bag(BagInspect {
                path: path.to_path_buf(),
                files,
                topics,
            }))
        }
        DetectedFormat::SessionDir
        | DetectedFormat::SessionFile
        | DetectedFormat::DatasetDir
        | DetectedFormat::Mcap => unreachable!("inspect() reads {format:?} itself"),
    }
}

/// A lone camera `timestamps.csv`; its images are checked when `left/` and `right/` are
/// beside it.
pub(crate) fn inspect_camera_file(path: &Path, format: &DetectedFormat) -> Result<StreamInspect> {
    let id = ClockMap::IDENTITY;
    let dir = path.parent().unwrap_or(Path::new("."));
    let (left, right) = (dir.join("left"), dir.join("right"));
    let checked = left.is_dir() && right.is_dir();
    let stream = if checked {
        camera::read_camera(path, &left, &right, &id)?
    } else {
        camera::read_camera_timestamps(path, &id)?
    };
    let mut s = camera_inspect(&stream, format.clone(), checked, false);
    if !checked {
        s.problems
            .push("image folders not checked (no left/ and right/ next to the CSV)".into());
    }
    Ok(s)
}

/// A scene camera's frame times (Pupil Cloud's or Pupil Core's), with the video beside it when
/// there is one (its frames counted by ffprobe against the times, not decoded).
pub(crate) fn inspect_world_timestamps(
    path: &Path,
    format: &DetectedFormat,
) -> Result<StreamInspect> {
    let id = ClockMap::IDENTITY;
    use gazeline_readers::scene_video::{self, SceneTimes};
    let device = if *format == DetectedFormat::PupilCoreWorldTimestamps {
        SceneTimes::PupilCore
    } else {
        SceneTimes::PupilCloud
    };
    let with_video = scene_video::read_scene_video(device, path, None, &id, None);
    let (stream, checked, problem) = match with_video {
        Ok(stream) => (stream, true, None),
        Err(e) => (
            scene_video::read_world_timestamps_only(path, &id)?,
            false,
            Some(format!("scene video not checked: {e}")),
        ),
    };
    let mut s = camera_inspect(&stream, format.clone(), checked, false);
    s.problems.extend(problem);
    Ok(s)
}

/// A lone gaze CSV of the Tobii Pro, Pupil Core, SRanipal or plain layout, with each
/// reader's defaults.
pub(crate) fn read_gaze_csv(path: &Path, format: &DetectedFormat) -> Result<GazeStream> {
    let id = ClockMap::IDENTITY;
    match format {
        DetectedFormat::TobiiProCsv { .. } => {
            gaze_csv::read_tobii_pro_csv(path, &id, gaze_csv::TOBII_PRO_DEFAULT_TIME)
        }
        DetectedFormat::PupilCore => {
            gaze_csv::read_pupil_core(path, &id, gaze_csv::PUPIL_DEFAULT_MIN_CONFIDENCE)
        }
        DetectedFormat::SranipalCsv => gaze_csv::read_sranipal_csv(
            path,
            &id,
            gaze_csv::SRANIPAL_DEFAULT_TIME,
            &LONE_FILE_INTRINSICS,
            &LONE_FILE_INTRINSICS,
        ),
        DetectedFormat::TobiiProHmdCsv => gaze_csv::read_tobii_pro_hmd_csv(
            path,
            &id,
            gaze_csv::TOBII_PRO_DEFAULT_TIME,
            &LONE_FILE_INTRINSICS,
            &LONE_FILE_INTRINSICS,
        ),
        // Pixels of an unknown scene camera: counts and rate do not depend on the size.
        DetectedFormat::PupilCloudGaze => gazeline_readers::pupil_cloud::read_export(
            path,
            &id,
            gazeline_readers::pupil_cloud::NEON_SCENE_PX,
            None,
        ),
        _ => gaze_csv::read_plain_csv(
            path,
            &id,
            gaze_csv::PLAIN_DEFAULT_COLUMNS,
            Default::default(),
            [1, 1],
        ),
    }
}

/// An HDF5 episode: its datasets, the gaze of both eyes and each arm that is there.
pub(crate) fn inspect_hdf5(path: &Path, format: &DetectedFormat) -> Result<Hdf5Inspect> {
    let summary = gazeline_readers::hdf5_episode::summary(path)?;
    let id = ClockMap::IDENTITY;
    let rate = gazeline_readers::hdf5_episode::DEFAULT_RATE_HZ;
    let mut streams = vec![gaze_inspect(
        &gazeline_readers::hdf5_episode::read_gaze(
            path,
            gazeline_readers::hdf5_episode::GAZE_IMAGE_SIZE_PX,
            rate,
            &id,
        )?,
        format.clone(),
        false,
    )];
    for arm in [
        gazeline_session::config::Arm::Left,
        gazeline_session::config::Arm::Right,
    ] {
        if let Ok((robot, _)) = gazeline_readers::hdf5_episode::read_robot(path, arm, rate, &id) {
            streams.push(robot_inspect(&robot, format.clone(), false));
        }
    }
    Ok(Hdf5Inspect {
        path: path.to_path_buf(),
        summary,
        rate_hz: rate,
        streams,
    })
}
