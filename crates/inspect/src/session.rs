//! A whole session: every stream on session time, and the problems between them (streams that
//! start late or end early against the video, a gaze file that is not where it should be).

use std::path::{Path, PathBuf};

use serde::Serialize;

use gazeline_readers::{tobii_g3, DetectedFormat};
use gazeline_session::{RobotTime, Session};

use crate::stream::{
    camera_inspect, gaze_inspect, gripper_inspect, robot_inspect, StreamInspect, StreamKind,
    SPAN_TOLERANCE_S,
};

#[derive(Debug, Clone, Serialize)]
pub struct SessionInspect {
    pub path: PathBuf,
    pub session_id: String,
    pub task: String,
    /// The annotations file that was read, if any.
    pub annotations: Option<PathBuf>,
    /// camera, gaze, robot, gripper.
    pub streams: Vec<StreamInspect>,
    /// Summary problems of every stream and between streams, then the streams' warnings.
    pub problems: Vec<String>,
}

/// Summarize a loaded session.
pub fn inspect_session(session: &Session) -> SessionInspect {
    let camera_format = match session.config.camera.format {
        gazeline_session::config::CameraFormat::ImageFolder => DetectedFormat::CameraTimestamps,
        gazeline_session::config::CameraFormat::Ros2Bag => {
            gazeline_readers::detect(&session.camera.report.file).unwrap_or(DetectedFormat::Mcap)
        }
        gazeline_session::config::CameraFormat::Hdf5Episode => DetectedFormat::Hdf5,
        gazeline_session::config::CameraFormat::PupilCloud => {
            DetectedFormat::PupilCloudWorldTimestamps
        }
        gazeline_session::config::CameraFormat::NeonRecording => DetectedFormat::NeonRecording,
        gazeline_session::config::CameraFormat::PupilCore => {
            DetectedFormat::PupilCoreWorldTimestamps
        }
    };
    let cam = camera_inspect(&session.camera, camera_format, true, true);
    // The formats as found in the files (session.toml chose the readers).
    let gaze_format =
        gazeline_readers::detect(&session.gaze.report.file).unwrap_or(DetectedFormat::TobiiG3 {
            gzip: is_gzip(&session.gaze.report.file),
        });
    let gaze = gaze_inspect(&session.gaze, gaze_format, true);
    let robot_format =
        gazeline_readers::detect(&session.robot.report.file).unwrap_or(DetectedFormat::RtdeCsv {
            timestamp: session.robot.time == RobotTime::TimestampColumn,
        });
    let robot = robot_inspect(&session.robot, robot_format.clone(), true);
    let gripper_format = if session.config.robot.gripper.file.is_some() {
        DetectedFormat::GripperCsv {
            columns: vec![session.config.robot.gripper.column.clone()],
        }
    } else {
        robot_format
    };
    let gripper = gripper_inspect(&session.gripper, gripper_format, true);

    let mut problems = Vec::new();
    // Coverage of the video by the other streams, in session time.
    if let Some(video) = cam.span_session_s {
        for s in [&gaze, &robot, &gripper] {
            let name = match s.stream {
                StreamKind::Gaze => "gaze",
                StreamKind::Robot => "robot log",
                StreamKind::Gripper => "gripper log",
                StreamKind::Camera => "camera",
            };
            let Some(span) = s.span_session_s else {
                problems.push(format!("{name} has no samples"));
                continue;
            };
            if span.end_s < video.start_s || span.start_s > video.end_s {
                problems.push(format!(
                    "{name} ({:.3}..{:.3} s) and the video ({:.3}..{:.3} s) do not overlap in session time: check the clock offsets in session.toml",
                    span.start_s, span.end_s, video.start_s, video.end_s
                ));
                continue;
            }
            let late = span.start_s - video.start_s;
            if late > SPAN_TOLERANCE_S {
                problems.push(format!("{name} starts {late:.1} s after the video"));
            }
            let early = video.end_s - span.end_s;
            if early > SPAN_TOLERANCE_S {
                problems.push(format!("{name} ends {early:.1} s before the video"));
            }
        }
    } else {
        problems.push("camera has no frames".into());
    }
    let streams = vec![cam, gaze, robot, gripper];
    let mut all = Vec::new();
    for s in &streams {
        all.extend(
            s.problems
                .iter()
                .map(|p| format!("{}: {p}", s.stream.as_str())),
        );
    }
    all.extend(problems);
    for s in &streams {
        all.extend(s.warnings.iter().cloned());
    }
    let annotations = session.annotations.as_ref().map(|_| {
        session.dir.join(
            session
                .config
                .annotations
                .clone()
                .unwrap_or_else(|| gazeline_session::ANNOTATIONS_FILE.into()),
        )
    });
    SessionInspect {
        path: session.dir.clone(),
        session_id: session.config.session_id.clone(),
        task: session.config.task.clone(),
        annotations,
        streams,
        problems: all,
    }
}

fn is_gzip(path: &Path) -> bool {
    gazeline_readers::lines::head_bytes(path, 2).is_ok_and(|h| h == tobii_g3::GZIP_MAGIC)
}
