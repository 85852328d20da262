//! Writes a small synthetic episode MCAP (2 s: 30 Hz stereo JPEGs, 60 Hz gaze with a blink,
//! 125 Hz robot rows, 10 Hz episode frames) to check the file in Foxglove, Rerun and the
//! Python `mcap` reader:
//!
//! ```text
//! cargo run -p gazeline-formats --example mcap_episode_demo -- /tmp/demo.mcap
//! rerun mcap convert /tmp/demo.mcap -o /tmp/demo.rrd
//! ```

use std::path::{Path, PathBuf};

use gazeline_formats::mcap::{write_episode, EpisodeMeta};
use gazeline_session::episode::{BoundarySource, Episode, Frame, SubtaskBoundary};
use gazeline_session::{
    CameraFrame, CameraStream, GazePoint, GazeSample, GazeStream, GripperStream, ImageEncoding,
    RobotSample, RobotStream, Session, SessionConfig,
};

const SESSION_TOML: &str = r#"format_version = 1
session_id = "demo"

[camera]
format = "image_folder"
left = "camera/left"
right = "camera/right"
timestamps = "camera/timestamps.csv"
clock = { offset_s = 0.0 }
intrinsics = { width_px = 128, height_px = 96, fx_px = 100.0, fy_px = 100.0, cx_px = 64.0, cy_px = 48.0 }

[gaze]
format = "tobii_g3"
file = "gaze/gazedata.gz"
clock = { offset_s = 0.0 }

[robot]
format = "rtde_csv"
file = "robot/robot_data.csv"
clock = { offset_s = 0.0 }

[robot.gripper]
column = "output_int_register_0"
"#;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let out = PathBuf::from(std::env::args().nth(1).unwrap_or("demo.mcap".into()));
    let tmp = tempfile::tempdir()?;
    let dir = tmp.path();
    let config = SessionConfig::parse(SESSION_TOML, &dir.join("session.toml"))?;
    let (w, h) = (128u32, 96u32);
    let gaze_at = |t: f64| [0.5 + 0.3 * (t * 2.0).cos(), 0.5 + 0.3 * (t * 2.0).sin()];
    let mut frames = Vec::new();
    for i in 0..60u64 {
        let t = i as f64 / 30.0;
        let mut paths = Vec::new();
        for eye in ["left", "right"] {
            std::fs::create_dir_all(dir.join("camera").join(eye))?;
            let p = dir.join(format!("camera/{eye}/{i:06}.jpg"));
            let g = gaze_at(t);
            let img = image::RgbImage::from_fn(w, h, |x, y| {
                let dx = x as f64 - g[0] * w as f64;
                let dy = y as f64 - g[1] * h as f64;
                let spot = if dx * dx + dy * dy < 100.0 { 255 } else { 0 };
                image::Rgb([spot, (x * 2) as u8, (y * 2) as u8])
            });
            img.save_with_format(&p, image::ImageFormat::Jpeg)?;
            paths.push(p);
        }
        frames.push(CameraFrame {
            frame_index: i,
            line: i + 2,
            t_left_device_s: t,
            t_right_device_s: t + 0.002,
            t_session_s: t,
            left_path: paths[0].clone(),
            right_path: paths[1].clone(),
        });
    }
    let gaze = (0..120u64)
        .map(|i| {
            let t = i as f64 / 60.0;
            GazeSample {
                line: i + 1,
                t_device_s: t,
                t_session_s: t,
                point: (!(50..56).contains(&i)).then_some(GazePoint {
                    in_norm: gaze_at(t),
                    left_eye_seen: true,
                    right_eye_seen: true,
                }),
                point_right: None,
            }
        })
        .collect();
    let robot = (0..250u64)
        .map(|i| {
            let t = i as f64 / 125.0;
            RobotSample {
                line: i + 2,
                t_device_s: t,
                t_session_s: t,
                tcp_in_base_m: [0.4 + 0.1 * t, -0.1, 0.3 - 0.05 * t],
                tcp_rotvec_rad: [std::f64::consts::PI, 0.0, 0.2 * t],
                joints_rad: Some([0.2 * t, -1.5, 1.2, -1.0 - 0.1 * t, -1.57, 0.3 * t]),
                gripper_raw: Some(if t < 1.0 { 0.0 } else { 255.0 * (t - 1.0) }),
            }
        })
        .collect();
    let session = Session {
        dir: dir.to_path_buf(),
        config,
        annotations: None,
        camera: CameraStream {
            frames,
            report: Default::default(),
        },
        gaze: GazeStream {
            samples: gaze,
            report: Default::default(),
            ..Default::default()
        },
        robot: RobotStream {
            samples: robot,
            report: Default::default(),
            columns: vec![],
            ..Default::default()
        },
        gripper: GripperStream::default(),
        scratch: None,
    };
    let ep_frames = (0..20u32)
        .map(|i| {
            let t = i as f64 / 10.0;
            let g = gaze_at(t);
            let mut state = [0f32; 10];
            state[0] = (0.4 + 0.1 * t) as f32;
            state[9] = if t < 1.0 { 0.0 } else { (t - 1.0) as f32 };
            Frame {
                frame_index: i,
                image_left: vec![],
                image_right: vec![],
                state,
                action: [0.01; 10],
                action_is_pad: i == 19,
                gaze_left_px: Some([(g[0] * w as f64) as f32, (g[1] * h as f64) as f32]),
                gaze_right_px: None,
                gaze_samples: 6,
                gaze_filled: false,
                subtask_index: Some(u8::from(t >= 1.0)),
                t_session_s: t,
                camera_frame_index: 3 * i as u64,
                t_camera_device_s: t,
                t_camera_session_s: t,
                camera_frame_age_s: 0.0,
                camera_stale: false,
                state_age_s: 0.0,
                state_stale: false,
            }
        })
        .collect();
    let episode = Episode {
        id: "demo".into(),
        session_id: "demo".into(),
        task: "replace".into(),
        instruction: Some("put the green apple on the other plate".into()),
        fps: 10,
        width_px: w,
        height_px: h,
        image_encoding: ImageEncoding::Jpeg,
        has_right_gaze: false,
        subtask_names: vec!["green_pick".into(), "green_place".into()],
        subtasks: vec![
            SubtaskBoundary {
                subtask: "green_pick".into(),
                start_frame: 0,
                source: BoundarySource::Events,
            },
            SubtaskBoundary {
                subtask: "green_place".into(),
                start_frame: 10,
                source: BoundarySource::Events,
            },
        ],
        t0_session_s: 0.0,
        frames: ep_frames,
    };
    let meta = EpisodeMeta::new(
        Some(gazeline_formats::dataset::Split::Val),
        vec![],
        SESSION_TOML,
    );
    let stats = write_episode(Path::new(&out), &session, &episode, &meta)?;
    println!("{}", serde_json::to_string_pretty(&stats)?);
    Ok(())
}
