//! Readers of device formats. Each turns one device file into typed samples on session time
//! and a [`StreamReport`](gazeline_session::StreamReport) that accounts for every raw record.
//!
//! Structural problems (missing file, missing header or column, unknown format) are errors that
//! name the file and line; problems of single records are dropped and counted by reason, so
//! `records == kept + dropped_total()` for every stream.

pub mod camera;
pub mod gaze_csv;
pub mod gripper_csv;
pub mod hdf5_episode;
pub mod lines;
pub mod neon_recording;
pub mod npy;
pub mod pupil_cloud;
pub mod ros2_bag;
pub mod rtde;
pub mod scene_video;
pub mod sync_lines;
pub mod tobii_g3;
pub mod xdf;
/// Video files through ffmpeg (moved to `gazeline_base::video`, which the exporters share).
pub use gazeline_base::video;

use std::io::Read;
use std::path::{Path, PathBuf};

use flate2::read::MultiGzDecoder;
use serde::Serialize;

use gazeline_base::error::{Error, IoContext, Result};
use gazeline_session::config::{
    CameraFormat, GazeConfig, GazeFormat, GazeUnits, RobotConfig, RobotFormat,
};
use gazeline_session::{
    Annotations, GazeStream, ImageEncoding, RobotStream, Session, SessionConfig, ANNOTATIONS_FILE,
    SESSION_FILE,
};

pub use camera::{load_image, LoadedImage};

// A dataset folder is recognised by its manifest (written by ingest).
use gazeline_formats::dataset::MANIFEST_FILE;
/// The first bytes of every MCAP file.
pub const MCAP_MAGIC: &[u8] = b"\x89MCAP0\r\n";

/// Read a whole session folder (or its `session.toml`): the config, the annotations, and every
/// stream with its clock map applied.
pub fn load_session(dir: &Path) -> Result<Session> {
    let dir: PathBuf = if dir.is_file() {
        dir.parent().unwrap_or(Path::new(".")).to_path_buf()
    } else {
        dir.to_path_buf()
    };
    if !dir.join(SESSION_FILE).is_file() {
        return Err(Error::invalid(
            &dir,
            format!("not a session folder: expected a {SESSION_FILE} in it"),
        ));
    }
    let mut config = SessionConfig::load(&dir)?;
    if config.instruction.is_none() && config.robot.format == RobotFormat::Hdf5Episode {
        config.instruction = hdf5_episode::read_instruction(&dir.join(&config.robot.file));
    }
    let annotations = match &config.annotations {
        Some(file) => Some(Annotations::load(&dir.join(file))?),
        None => {
            let default = dir.join(ANNOTATIONS_FILE);
            if default.is_file() {
                Some(Annotations::load(&default)?)
            } else {
                None
            }
        }
    };

    let cam = &config.camera;
    let gaze_cfg = &config.gaze;
    let robot_cfg = &config.robot;
    let grip = &robot_cfg.gripper;
    // Bag images are written out as files; the folder lives as long as the session.
    let scratch = match cam.format {
        CameraFormat::ImageFolder => None,
        CameraFormat::Ros2Bag
        | CameraFormat::Hdf5Episode
        | CameraFormat::PupilCloud
        | CameraFormat::PupilCore
        | CameraFormat::NeonRecording => Some(std::sync::Arc::new(
            tempfile::Builder::new()
                .prefix("gazeline-bag-frames-")
                .tempdir()
                .map_err(|e| Error::io(std::env::temp_dir(), e))?,
        )),
    };
    let (camera, (gaze, robot)) = rayon::join(
        || read_camera(&dir, &config, scratch.as_ref().map(|s| s.path())),
        || {
            rayon::join(
                || read_gaze(&dir, gaze_cfg, cam, row_rate_hz(&config)),
                || read_robot(&dir, robot_cfg),
            )
        },
    );
    let (camera, gaze, robot) = (camera?, gaze?, robot?);
    let gripper = match (&grip.file, robot_cfg.format) {
        // A separate logger; without a clock of its own it shares the robot's.
        (Some(file), _) => gripper_csv::read_gripper_csv(
            &dir.join(file),
            &grip.column,
            grip.clock.as_ref().unwrap_or(&robot_cfg.clock),
        )?,
        (None, RobotFormat::Ros2Bag) => ros2_bag::read_bag_gripper(
            &dir.join(&robot_cfg.file),
            robot_cfg
                .topic
                .as_deref()
                .unwrap_or(ros2_bag::DEFAULT_JOINT_TOPIC),
            &grip.column,
            robot_cfg.stamp.unwrap_or_default(),
            grip.clock.as_ref().unwrap_or(&robot_cfg.clock),
        )?,
        (None, RobotFormat::Hdf5Episode) => {
            hdf5_episode::read_robot(
                &dir.join(&robot_cfg.file),
                robot_arm(&dir, robot_cfg)?,
                row_rate_hz(&config),
                grip.clock.as_ref().unwrap_or(&robot_cfg.clock),
            )?
            .1
        }
        (None, _) => rtde::gripper_from_robot(&robot, &grip.column),
    };
    Ok(Session {
        dir,
        config,
        annotations,
        camera,
        gaze,
        robot,
        gripper,
        scratch,
    })
}

/// The camera stream that `config.camera` names; `scratch`: where bag frames are written.
fn read_camera(
    dir: &Path,
    config: &SessionConfig,
    scratch: Option<&Path>,
) -> Result<gazeline_session::CameraStream> {
    let cam = &config.camera;
    let file = dir.join(SESSION_FILE);
    match cam.format {
        CameraFormat::ImageFolder => {
            let timestamps = dir.join(cam.required(&cam.timestamps, "timestamps", &file)?);
            let (left, right) = (
                dir.join(cam.required(&cam.left, "left", &file)?),
                dir.join(cam.required(&cam.right, "right", &file)?),
            );
            if camera::is_xdf(&timestamps) {
                let stream = xdf::required_selector(
                    cam.timestamps_stream.as_deref(),
                    "camera.timestamps_stream",
                    &file,
                    &timestamps,
                )?;
                camera::read_camera_xdf(&timestamps, stream, &left, &right, &cam.clock)
            } else {
                camera::read_camera(&timestamps, &left, &right, &cam.clock)
            }
        }
        CameraFormat::Hdf5Episode => {
            let path = cam.required(&cam.file, "file", &file)?;
            hdf5_episode::read_camera(
                &dir.join(path),
                cam.images.unwrap_or_default(),
                cam.channel_order.unwrap_or_default(),
                cam.video.as_ref().map(|v| dir.join(v)).as_deref(),
                row_rate_hz(config),
                &cam.clock,
                scratch.unwrap_or(Path::new(".")),
            )
        }
        CameraFormat::Ros2Bag => {
            let bag = cam.required(&cam.bag, "bag", &file)?;
            let (left, right) = (
                cam.required(&cam.left_topic, "left_topic", &file)?,
                cam.required(&cam.right_topic, "right_topic", &file)?,
            );
            let scratch = scratch.unwrap_or(Path::new("."));
            ros2_bag::read_bag_camera(
                &dir.join(bag),
                [&left, &right],
                cam.stamp.unwrap_or_default(),
                &cam.clock,
                scratch,
            )
        }
        CameraFormat::PupilCloud | CameraFormat::PupilCore => {
            let device = if cam.format == CameraFormat::PupilCloud {
                scene_video::SceneTimes::PupilCloud
            } else {
                scene_video::SceneTimes::PupilCore
            };
            let what = format!(" (the recording's {})", device.usual_file());
            let timestamps = cam.required_as(&cam.timestamps, "timestamps", &what, &file)?;
            scene_video::read_scene_video(
                device,
                &dir.join(timestamps),
                cam.video.as_ref().map(|v| dir.join(v)).as_deref(),
                &cam.clock,
                Some(scratch.unwrap_or(Path::new("."))),
            )
        }
        CameraFormat::NeonRecording => {
            let folder = cam.required_as(&cam.file, "file", " (the recording folder)", &file)?;
            scene_video::read_neon_recording(
                &dir.join(folder),
                &cam.clock,
                Some(scratch.unwrap_or(Path::new("."))),
            )
        }
    }
}

/// The row rate of formats whose rows carry no time (an HDF5 episode's streams share it):
/// `robot.rate_hz`, default the dataset's 5 Hz.
fn row_rate_hz(config: &SessionConfig) -> f64 {
    config
        .robot
        .rate_hz
        .filter(|r| r.is_finite() && *r > 0.0)
        .unwrap_or(hdf5_episode::DEFAULT_RATE_HZ)
}

fn robot_arm(dir: &Path, cfg: &RobotConfig) -> Result<gazeline_session::config::Arm> {
    cfg.arm.ok_or_else(|| {
        Error::invalid(
            dir.join(SESSION_FILE),
            "robot.arm (\"left\" or \"right\") is required for robot.format = \"hdf5_episode\"",
        )
    })
}

/// Read the gaze stream that `cfg` names (its file relative to `dir`). `camera`: its
/// intrinsics, for formats whose gaze is a direction per eye (Tobii Pro HMD, SRanipal) or in
/// pixels (plain CSV, Pupil Cloud); `row_rate_hz`: for formats whose rows carry no time (HDF5
/// episodes).
pub fn read_gaze(
    dir: &Path,
    cfg: &GazeConfig,
    camera: &gazeline_session::config::CameraConfig,
    row_rate_hz: f64,
) -> Result<GazeStream> {
    let file = dir.join(&cfg.file);
    let time = cfg.time_column.as_deref();
    let intrinsics = &camera.intrinsics;
    let right_intrinsics = camera.right_intrinsics.as_ref().unwrap_or(intrinsics);
    let image_size = cfg
        .image_size_px
        .unwrap_or([intrinsics.width_px, intrinsics.height_px]);
    let stream = match cfg.format {
        GazeFormat::TobiiG3 => tobii_g3::read_gazedata(&file, &cfg.clock),
        GazeFormat::TobiiProCsv => gaze_csv::read_tobii_pro_csv(
            &file,
            &cfg.clock,
            time.unwrap_or(gaze_csv::TOBII_PRO_DEFAULT_TIME),
        ),
        GazeFormat::PupilCore => gaze_csv::read_pupil_core(
            &file,
            &cfg.clock,
            cfg.min_confidence
                .unwrap_or(gaze_csv::PUPIL_DEFAULT_MIN_CONFIDENCE),
        ),
        GazeFormat::TobiiProHmdCsv => gaze_csv::read_tobii_pro_hmd_csv(
            &file,
            &cfg.clock,
            time.unwrap_or(gaze_csv::TOBII_PRO_DEFAULT_TIME),
            intrinsics,
            right_intrinsics,
        ),
        GazeFormat::PupilCloud => pupil_cloud::read_export(
            &file,
            &cfg.clock,
            image_size,
            cfg.blinks.as_ref().map(|b| dir.join(b)).as_deref(),
        ),
        GazeFormat::NeonRecording => neon_recording::read_gaze(&file, &cfg.clock, image_size),
        GazeFormat::SranipalCsv => gaze_csv::read_sranipal_csv(
            &file,
            &cfg.clock,
            time.unwrap_or(gaze_csv::SRANIPAL_DEFAULT_TIME),
            intrinsics,
            right_intrinsics,
        ),
        GazeFormat::Hdf5Episode => hdf5_episode::read_gaze(
            &file,
            cfg.image_size_px
                .unwrap_or(hdf5_episode::GAZE_IMAGE_SIZE_PX),
            row_rate_hz,
            &cfg.clock,
        ),
        GazeFormat::Ros2Bag => {
            let topic = cfg.topic.as_deref().ok_or_else(|| {
                Error::invalid(
                    dir.join(SESSION_FILE),
                    "gaze.topic is required for gaze.format = \"ros2_bag\"",
                )
            })?;
            let [w, h] = image_size;
            let scale = match cfg.units.unwrap_or(GazeUnits::Px) {
                GazeUnits::Px => [1.0 / w.max(1) as f64, 1.0 / h.max(1) as f64],
                GazeUnits::Normalized => [1.0, 1.0],
            };
            ros2_bag::read_bag_gaze(
                &file,
                topic,
                cfg.stamp.unwrap_or_default(),
                &cfg.clock,
                scale,
            )
        }
        GazeFormat::Xdf => xdf::read_gaze(
            &file,
            xdf::required_selector(
                cfg.stream.as_deref(),
                "gaze.stream",
                &dir.join(SESSION_FILE),
                &file,
            )?,
            cfg.channels.as_deref(),
            cfg.units,
            image_size,
            &cfg.clock,
        ),
        GazeFormat::PlainCsv => {
            let names = cfg
                .columns
                .clone()
                .unwrap_or(gaze_csv::PLAIN_DEFAULT_COLUMNS.map(String::from));
            gaze_csv::read_plain_csv(
                &file,
                &cfg.clock,
                [&names[0], &names[1], &names[2], &names[3]].map(|s| s.as_str()),
                cfg.units.unwrap_or_default(),
                image_size,
            )
        }
    }?;
    // A per-eye stream fills both images; there is no one displayed image to choose.
    if stream.per_eye && cfg.displayed_image == gazeline_session::config::DisplayedImage::Right {
        return Err(Error::invalid(
            dir.join(SESSION_FILE),
            "gaze.displayed_image = \"right\" does not apply to a tracker with a direction per \
             eye: each eye's gaze goes into its own image; remove the key",
        ));
    }
    Ok(stream)
}

/// Read the robot stream that `cfg` names (its file relative to `dir`).
pub fn read_robot(dir: &Path, cfg: &RobotConfig) -> Result<RobotStream> {
    let mut robot = read_robot_stream(dir, cfg)?;
    apply_arm(&mut robot, cfg);
    Ok(robot)
}

/// The readers give the TCP of a joint-only stream by UR5 kinematics with no tool; a session
/// naming another `robot.model` or a `robot.tcp_offset` gets its TCP from those instead.
fn apply_arm(robot: &mut RobotStream, cfg: &RobotConfig) {
    use gazeline_base::kinematics::{forward_kinematics, TcpOffset, UrModel};
    let model = cfg.model.unwrap_or_default();
    let offset = TcpOffset(cfg.tcp_offset.unwrap_or_default());
    if robot.tcp != gazeline_session::TcpFrom::ForwardKinematics
        || (model == UrModel::Ur5 && offset.is_zero())
    {
        return;
    }
    for s in &mut robot.samples {
        if let Some(q) = s.joints_rad {
            let (p, r) = forward_kinematics(model, &offset, q);
            s.tcp_in_base_m = p;
            s.tcp_rotvec_rad = r.to_rotvec();
        }
    }
}

fn read_robot_stream(dir: &Path, cfg: &RobotConfig) -> Result<RobotStream> {
    if cfg.format == RobotFormat::Hdf5Episode {
        let rate = cfg
            .rate_hz
            .filter(|r| r.is_finite() && *r > 0.0)
            .unwrap_or(hdf5_episode::DEFAULT_RATE_HZ);
        return Ok(hdf5_episode::read_robot(
            &dir.join(&cfg.file),
            robot_arm(dir, cfg)?,
            rate,
            &cfg.clock,
        )?
        .0);
    }
    if cfg.format == RobotFormat::Ros2Bag {
        let names = cfg
            .joint_names
            .clone()
            .unwrap_or(ros2_bag::UR_JOINT_NAMES.map(String::from));
        return ros2_bag::read_bag_robot(
            &dir.join(&cfg.file),
            cfg.topic
                .as_deref()
                .unwrap_or(ros2_bag::DEFAULT_JOINT_TOPIC),
            cfg.tcp_topic.as_deref(),
            &names,
            cfg.stamp.unwrap_or_default(),
            &cfg.clock,
        );
    }
    let grip = &cfg.gripper;
    let column_here = grip.file.is_none().then_some(grip.column.as_str());
    if cfg.format == RobotFormat::Xdf {
        let file = dir.join(&cfg.file);
        let stream = xdf::required_selector(
            cfg.stream.as_deref(),
            "robot.stream",
            &dir.join(SESSION_FILE),
            &file,
        )?;
        return xdf::read_robot(&file, stream, &cfg.clock, column_here, cfg.tcp);
    }
    let opts = rtde::RtdeOptions {
        rate_hz: cfg.rate_hz,
        tcp: cfg.tcp,
        allow_row_index_time: false,
    };
    rtde::read_rtde_with(&dir.join(&cfg.file), &cfg.clock, column_here, &opts)
}

/// What a path holds, found from its content (never from its name).
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
#[serde(tag = "format", rename_all = "snake_case")]
pub enum DetectedFormat {
    /// A folder with `session.toml`.
    SessionDir,
    /// A `session.toml` file itself (its folder is the session).
    SessionFile,
    /// A folder with `dataset.json` (written by ingest).
    DatasetDir,
    /// `frame_index,t_left_s,t_right_s`.
    CameraTimestamps,
    /// Tobii Pro Glasses 3 JSON lines; `gzip` when compressed.
    TobiiG3 {
        gzip: bool,
    },
    /// Universal Robots RTDE CSV (`record.py`); `timestamp: false` when the recipe had none.
    RtdeCsv {
        timestamp: bool,
    },
    /// SDU `ur_rtde` `startFileRecording` CSV (comma, fixed 6 decimals).
    UrRtdeCsv {
        timestamp: bool,
    },
    /// Tobii Pro SDK screen-based gaze data as CSV (`tuples`: pandas `"(x, y)"` cells).
    TobiiProCsv {
        tuples: bool,
    },
    /// Tobii Pro SDK HMD gaze data as CSV (a gaze direction per eye).
    TobiiProHmdCsv,
    /// Pupil Labs Cloud `gaze.csv` (Neon, Invisible).
    PupilCloudGaze,
    /// Pupil Labs Cloud `blinks.csv`.
    PupilCloudBlinks,
    /// Pupil Labs Cloud `world_timestamps.csv`: the scene camera's frame times.
    PupilCloudWorldTimestamps,
    /// Pupil Core's `world_timestamps.npy` or Pupil Player's `world_timestamps.csv`: the world
    /// camera's frame times.
    PupilCoreWorldTimestamps,
    /// A Pupil Labs Neon native recording folder (`gaze ps1.raw` + `.time`).
    NeonRecording,
    /// Pupil Core `gaze_positions.csv`.
    PupilCore,
    /// SRanipal (HTC Vive Pro Eye) CSV logger.
    SranipalCsv,
    /// A plain `time,x,y,valid` gaze table.
    PlainGazeCsv,
    /// A gripper log: `timestamp` plus value columns; `columns` are the non-timestamp ones.
    GripperCsv {
        columns: Vec<String>,
    },
    Image {
        encoding: ImageEncoding,
    },
    /// An MCAP file (gazeline episodes, ROS 2 bags, ZED SVO2).
    Mcap,
    /// A rosbag2 folder (`metadata.yaml` + `.mcap` files) with this many files.
    Ros2Bag {
        files: usize,
    },
    /// An HDF5 file (the group's episodes: `Pick_0.h5`).
    Hdf5,
    /// A Lab Streaming Layer recording (XDF, LabRecorder).
    Xdf,
}

impl DetectedFormat {
    /// A short human name.
    pub fn describe(&self) -> String {
        match self {
            DetectedFormat::SessionDir => "session folder".into(),
            DetectedFormat::SessionFile => "session.toml".into(),
            DetectedFormat::DatasetDir => "dataset folder".into(),
            DetectedFormat::CameraTimestamps => "camera timestamp CSV".into(),
            DetectedFormat::TobiiG3 { gzip: true } => "Tobii Glasses 3 gazedata (gzip)".into(),
            DetectedFormat::TobiiG3 { gzip: false } => "Tobii Glasses 3 gazedata (plain)".into(),
            DetectedFormat::RtdeCsv { timestamp } => format!(
                "UR RTDE CSV{}",
                if *timestamp { "" } else { " without timestamp" }
            ),
            DetectedFormat::UrRtdeCsv { timestamp } => format!(
                "ur_rtde startFileRecording CSV{}",
                if *timestamp { "" } else { " without timestamp" }
            ),
            DetectedFormat::TobiiProCsv { tuples: true } => {
                "Tobii Pro SDK gaze CSV (pandas tuple cells)".into()
            }
            DetectedFormat::TobiiProCsv { tuples: false } => "Tobii Pro SDK gaze CSV".into(),
            DetectedFormat::TobiiProHmdCsv => "Tobii Pro SDK HMD gaze CSV".into(),
            DetectedFormat::PupilCloudGaze => "Pupil Cloud gaze.csv (Neon, Invisible)".into(),
            DetectedFormat::PupilCloudBlinks => "Pupil Cloud blinks.csv".into(),
            DetectedFormat::PupilCloudWorldTimestamps => {
                "Pupil Cloud world_timestamps.csv (scene camera)".into()
            }
            DetectedFormat::PupilCoreWorldTimestamps => {
                "Pupil Core video frame times (world_timestamps.npy or Player's CSV)".into()
            }
            DetectedFormat::NeonRecording => "Neon recording folder (native)".into(),
            DetectedFormat::PupilCore => "Pupil Core gaze_positions.csv".into(),
            DetectedFormat::SranipalCsv => "SRanipal eye CSV".into(),
            DetectedFormat::PlainGazeCsv => "plain gaze CSV (time,x,y,valid)".into(),
            DetectedFormat::GripperCsv { .. } => "gripper CSV".into(),
            DetectedFormat::Image { encoding } => format!("{} image", encoding.as_str()),
            DetectedFormat::Mcap => "MCAP".into(),
            DetectedFormat::Hdf5 => "HDF5 episode".into(),
            DetectedFormat::Xdf => "XDF recording (Lab Streaming Layer)".into(),
            DetectedFormat::Ros2Bag { files } => format!(
                "ROS 2 bag folder ({files} MCAP file{})",
                if *files == 1 { "" } else { "s" }
            ),
        }
    }
}

/// Find what `path` holds from its content.
pub fn detect(path: &Path) -> Result<DetectedFormat> {
    if path.is_dir() {
        if path.join(SESSION_FILE).is_file() {
            return Ok(DetectedFormat::SessionDir);
        }
        if path.join(MANIFEST_FILE).is_file() {
            return Ok(DetectedFormat::DatasetDir);
        }
        if path.join("metadata.yaml").is_file() {
            let files = ros2_bag::bag_files(path)?;
            return Ok(DetectedFormat::Ros2Bag { files: files.len() });
        }
        if neon_recording::is_neon_recording(path) {
            return Ok(DetectedFormat::NeonRecording);
        }
        if path.join(scene_video::PUPIL_CORE_WORLD_TIMES).is_file() {
            return Ok(DetectedFormat::PupilCoreWorldTimestamps);
        }
        return Err(Error::invalid(
            path,
            format!(
                "unknown folder: expected a session folder (with {SESSION_FILE}), a dataset folder (with {MANIFEST_FILE}), a ROS 2 bag folder (with metadata.yaml), a Neon recording (with `gaze ps1.raw`) or a Pupil Core recording (with `{}`)",
                scene_video::PUPIL_CORE_WORLD_TIMES
            ),
        ));
    }
    let head = lines::head_bytes(path, 64 * 1024)?;
    if head.starts_with(MCAP_MAGIC) {
        return Ok(DetectedFormat::Mcap);
    }
    if head.starts_with(hdf5_episode::HDF5_MAGIC) {
        return Ok(DetectedFormat::Hdf5);
    }
    if head.starts_with(xdf::XDF_MAGIC) {
        return Ok(DetectedFormat::Xdf);
    }
    if head.starts_with(npy::NPY_MAGIC) {
        // Pupil Capture keeps each video's frame times in `<video>_timestamps.npy`.
        npy::parse_vector(path, &head).map_err(|e| unknown(path, &format!("{e}")))?;
        return Ok(DetectedFormat::PupilCoreWorldTimestamps);
    }
    if let Some(encoding) = ImageEncoding::sniff(&head) {
        return Ok(DetectedFormat::Image { encoding });
    }
    if head.starts_with(&tobii_g3::GZIP_MAGIC) {
        // Decode the first line only.
        let file = std::fs::File::open(path).at(path)?;
        let mut text = Vec::new();
        let _ = MultiGzDecoder::new(file)
            .take(64 * 1024)
            .read_to_end(&mut text);
        if looks_like_g3(first_line(&text)) {
            return Ok(DetectedFormat::TobiiG3 { gzip: true });
        }
        return Err(unknown(
            path,
            "gzip file whose first line is not a G3 JSON object",
        ));
    }
    let first = first_line(&head);
    if looks_like_g3(first) {
        return Ok(DetectedFormat::TobiiG3 { gzip: false });
    }
    let Ok(first_text) = std::str::from_utf8(first) else {
        return Err(unknown(path, "binary content"));
    };
    let delim = lines::Delimiter::sniff(first_text);
    let mut fields = Vec::new();
    delim.split(first_text, &mut fields);
    let has = |name: &str| fields.contains(&name);
    if camera::TIMESTAMP_COLUMNS.iter().all(|c| has(c)) {
        return Ok(DetectedFormat::CameraTimestamps);
    }
    if has("time(100ns)") || (has("eye_valid_L") && delim == lines::Delimiter::Semicolon) {
        return Ok(DetectedFormat::SranipalCsv);
    }
    if has("gaze_timestamp") && has("norm_pos_x") {
        return Ok(DetectedFormat::PupilCore);
    }
    if has("timestamp [ns]") && has("gaze x [px]") {
        return Ok(DetectedFormat::PupilCloudGaze);
    }
    // Other Cloud files have `timestamp [ns]` too (imu.csv, events.csv): only these three,
    // or Neon Player's two.
    let world_cloud = [
        "section id",
        "recording id",
        scene_video::WORLD_TIMESTAMP_COLUMN,
    ];
    let world_player = ["recording id", scene_video::NEON_PLAYER_TIMESTAMP_COLUMN];
    if (fields.len() == 3 && world_cloud.iter().all(|c| has(c)))
        || (fields.len() == 2 && world_player.iter().all(|c| has(c)))
    {
        return Ok(DetectedFormat::PupilCloudWorldTimestamps);
    }
    if fields.first() == Some(&scene_video::PUPIL_PLAYER_TIMESTAMP_COLUMN) {
        return Ok(DetectedFormat::PupilCoreWorldTimestamps);
    }
    if pupil_cloud::BLINK_COLUMNS.iter().all(|c| has(c)) {
        return Ok(DetectedFormat::PupilCloudBlinks);
    }
    if has("device_time_stamp") && has("system_time_stamp") {
        if has("left_gaze_point_on_display_area") {
            return Ok(DetectedFormat::TobiiProCsv { tuples: true });
        }
        if has("left_gaze_point_on_display_area_x") {
            return Ok(DetectedFormat::TobiiProCsv { tuples: false });
        }
        if has("left_gaze_direction_unit_vector") {
            return Ok(DetectedFormat::TobiiProHmdCsv);
        }
        return Err(unknown(
            path,
            "Tobii Pro SDK data with neither left_gaze_point_on_display_area nor left_gaze_direction_unit_vector",
        ));
    }
    if fields
        .iter()
        .any(|f| f.starts_with("actual_") || f.starts_with("target_"))
    {
        let timestamp = has("timestamp");
        if delim == lines::Delimiter::Comma && fixed_six_decimals(&head) {
            return Ok(DetectedFormat::UrRtdeCsv { timestamp });
        }
        return Ok(DetectedFormat::RtdeCsv { timestamp });
    }
    if gaze_csv::PLAIN_DEFAULT_COLUMNS.iter().all(|c| has(c)) {
        return Ok(DetectedFormat::PlainGazeCsv);
    }
    if has("timestamp") && fields.len() >= 2 {
        let columns = fields
            .iter()
            .filter(|f| **f != "timestamp")
            .map(|s| s.to_string())
            .collect();
        return Ok(DetectedFormat::GripperCsv { columns });
    }
    if let Ok(text) = std::str::from_utf8(&head) {
        if let Ok(value) = text.parse::<toml::Table>() {
            if value.contains_key("session_id") && value.contains_key("format_version") {
                return Ok(DetectedFormat::SessionFile);
            }
        }
    }
    Err(unknown(path, "text that matches none of them"))
}

fn unknown(path: &Path, found: &str) -> Error {
    Error::invalid(
        path,
        format!(
            "unknown format: expected a session folder, camera timestamps CSV, Tobii G3 gazedata, \
             Tobii Pro SDK CSV (screen-based or HMD), Pupil Core gaze_positions.csv, Pupil Cloud \
             gaze.csv or blinks.csv, SRanipal CSV, plain gaze CSV \
             (time,x,y,valid), RTDE or ur_rtde CSV, gripper CSV, JPEG/PNG image, MCAP file or \
             dataset folder; found {found}"
        ),
    )
}

/// Whether the first data row's non-integer numbers all have exactly six decimals, as
/// `ur_rtde` writes them (`std::fixed << setprecision(6)`); `record.py` writes Python `repr`.
fn fixed_six_decimals(head: &[u8]) -> bool {
    let Ok(text) = std::str::from_utf8(head) else {
        return false;
    };
    let Some(row) = text.lines().map(str::trim).filter(|l| !l.is_empty()).nth(1) else {
        return false;
    };
    let mut decimals = row
        .split(',')
        .filter_map(|f| f.trim().split_once('.').map(|(_, frac)| frac.len()))
        .peekable();
    decimals.peek().is_some() && decimals.all(|n| n == 6)
}

fn first_line(bytes: &[u8]) -> &[u8] {
    let bytes = bytes.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(bytes);
    let end = bytes
        .iter()
        .position(|&b| b == b'\n')
        .unwrap_or(bytes.len());
    let mut line = &bytes[..end];
    while let Some(rest) = line.strip_suffix(b"\r") {
        line = rest;
    }
    line
}

fn looks_like_g3(line: &[u8]) -> bool {
    if !line.trim_ascii_start().starts_with(b"{") {
        return false;
    }
    serde_json::from_slice::<serde_json::Value>(line)
        .is_ok_and(|v| v.get("type").is_some_and(|t| t.is_string()) && v.get("timestamp").is_some())
}

/// Append a one-point gaze sample at device time `t` (session time through `clock`), unless
/// its time does not increase: then it is dropped and counted, as everywhere.
pub(crate) fn push_gaze_sample(
    samples: &mut Vec<gazeline_session::GazeSample>,
    report: &mut gazeline_session::StreamReport,
    line: u64,
    t: f64,
    clock: &gazeline_base::clock::ClockMap,
    point: Option<gazeline_session::GazePoint>,
) {
    let prev = samples.last().map(|p| (p.t_device_s, p.line));
    if drop_unless_increasing(report, line, t, prev) {
        return;
    }
    samples.push(gazeline_session::GazeSample {
        line,
        t_device_s: t,
        t_session_s: clock.session_from_device(t),
        point,
        point_right: None,
    });
}

/// A one-point gaze stream of `samples`, its report's `kept` set.
pub(crate) fn gaze_stream(
    samples: Vec<gazeline_session::GazeSample>,
    mut report: gazeline_session::StreamReport,
) -> gazeline_session::GazeStream {
    report.kept = samples.len() as u64;
    gazeline_session::GazeStream {
        samples,
        report,
        ..Default::default()
    }
}

/// Drop and count a sample whose device time does not increase over the previous kept one
/// (`prev` = its time and line); true when it was dropped. RTDE, gripper and G3 files share
/// this rule and its messages.
pub(crate) fn drop_unless_increasing(
    report: &mut gazeline_session::StreamReport,
    line: u64,
    t: f64,
    prev: Option<(f64, u64)>,
) -> bool {
    use gazeline_session::DropReason;
    let Some((t_prev, prev_line)) = prev else {
        return false;
    };
    if t == t_prev {
        report.drop_record(
            DropReason::DuplicateTimestamp,
            line,
            format!("timestamp {t} repeats line {prev_line}"),
        );
        return true;
    }
    if t < t_prev {
        report.drop_record(
            DropReason::TimestampBackwards,
            line,
            format!("timestamp {t} is before {t_prev} (line {prev_line})"),
        );
        return true;
    }
    false
}
