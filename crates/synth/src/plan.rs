//! [`SessionPlan`]: everything about one synthetic session, decided before any byte is written —
//! scene, trajectory, gaze, device clocks and the exact device timestamps of every sample.
//!
//! Clock discipline: every sample's device timestamp is fixed first, in the precision it is
//! written with (whole microseconds for the camera and gaze, the f64 `t0 + k * 0.008` for the
//! robot, which `repr` round-trips), then mapped to session time with the very [`ClockMap`]
//! written into `session.toml`, and only then is the scene evaluated at that session time. So a
//! reader that parses the files and applies the maps gets the generator's times to the last bit
//! (microsecond rounding of the text aside).

use std::collections::BTreeMap;
use std::path::PathBuf;

use gazeline_base::clock::ClockMap;
use gazeline_base::geometry::{add, scale, sub, Quat, Vec3};
use gazeline_session::annotations::{GroundTruth, SceneFacts, TrueEvent};
use gazeline_session::config::{
    CameraConfig, CameraFormat, DisplayedImage, GazeConfig, GazeFormat, GripperConfig, RobotConfig,
    RobotFormat, SESSION_FORMAT_VERSION,
};
use gazeline_session::{Annotations, SessionConfig, ANNOTATIONS_FILE};

use super::formats::RtdeRow;
use super::gaze::{g3_fields, round_to, GazeData, GazeModel, GazeRecord, GazeTarget};
use super::render::DynamicState;
use super::scene::{Scene, PLATE_NAMES, TARGET_PLATE};
use super::trajectory::{Apple, Operator, Trajectory, SUBTASKS};
use gazeline_base::rng::{session_seed, Rng};

/// Nominal generator rates, also written into the ground truth.
pub const CAMERA_FPS: f64 = 15.0;
pub const GAZE_HZ: f64 = 100.0;
pub const ROBOT_HZ: f64 = 125.0;
/// The RTDE controller period (s): timestamps are `t0 + k * ROBOT_PERIOD_S` in f64.
pub const ROBOT_PERIOD_S: f64 = 0.008;
/// Probability that the camera drops a frame (the index skips; no file, no CSV row).
const FRAME_DROP_P: f64 = 0.015;

/// Relative paths inside a session folder.
pub const LEFT_DIR: &str = "camera/left";
pub const RIGHT_DIR: &str = "camera/right";
pub const TIMESTAMPS_CSV: &str = "camera/timestamps.csv";
pub const GAZE_FILE: &str = "gaze/gazedata.gz";
pub const ROBOT_FILE: &str = "robot/robot_data.csv";
/// The language instruction of every synthetic Replace session (and of the simulator's
/// rollouts, which are the same task).
pub const INSTRUCTION: &str =
    "Put the green apple on the right plate, then put the red apple where the green one was.";

/// The camera section of a synthetic session's `session.toml`: stereo JPEG folders with a
/// timestamps CSV, seen through `rig`, on `clock`.
pub fn camera_config(rig: &crate::scene::StereoRig, clock: ClockMap) -> CameraConfig {
    CameraConfig {
        format: CameraFormat::ImageFolder,
        left: Some(PathBuf::from(LEFT_DIR)),
        right: Some(PathBuf::from(RIGHT_DIR)),
        timestamps: Some(PathBuf::from(TIMESTAMPS_CSV)),
        timestamps_stream: None,
        bag: None,
        left_topic: None,
        right_topic: None,
        stamp: None,
        file: None,
        images: None,
        channel_order: None,
        video: None,
        clock,
        intrinsics: rig.intrinsics,
        right_intrinsics: None,
        base_from_left_camera: Some(rig.pose_config()),
        baseline_m: Some(rig.baseline_m),
    }
}

/// The robot section of a synthetic session's `session.toml`: an RTDE CSV at `file` with the
/// gripper in `output_int_register_24` (0 open, 255 closed), on `clock`.
pub fn robot_config(file: &str, clock: ClockMap) -> RobotConfig {
    RobotConfig {
        format: RobotFormat::RtdeCsv,
        file: PathBuf::from(file),
        clock,
        gripper: GripperConfig {
            column: "output_int_register_24".to_string(),
            file: None,
            clock: None,
            open_raw: 0.0,
            closed_raw: 255.0,
        },
        rate_hz: None,
        tcp: Default::default(),
        topic: None,
        tcp_topic: None,
        joint_names: None,
        stamp: None,
        stream: None,
        arm: None,
        model: None,
        tcp_offset: None,
    }
}

/// One stereo pair as the camera stamped it (host clock, whole microseconds of Unix time).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameTiming {
    pub frame_index: u64,
    pub t_left_host_us: u64,
    pub t_right_host_us: u64,
    pub t_left_session_s: f64,
    pub t_right_session_s: f64,
}

/// The whole truth of one session; pure data, no I/O.
#[derive(Debug, Clone)]
pub struct SessionPlan {
    seed: u64,
    index: usize,
    session_seed: u64,
    pub(crate) scene: Scene,
    pub(crate) trajectory: Trajectory,
    pub(crate) gaze: GazeModel,
    camera_clock: ClockMap,
    gaze_clock: ClockMap,
    robot_clock: ClockMap,
    frames: Vec<FrameTiming>,
    gaze_records: Vec<GazeRecord>,
    /// Controller uptime of the first row = `robot_t0_ms / 1000`.
    robot_t0_ms: u64,
    robot_rows: usize,
    windows_line_endings: bool,
}

/// Plan session `index` of a run with `seed`; depends on nothing else.
pub fn plan_session(seed: u64, index: usize) -> SessionPlan {
    plan_session_with(seed, index, &Operator::default())
}

/// [`plan_session`] with an operator who may miss each approach and correct
/// ([`Operator::approach_miss_sd_m`]); the misses have their own seeded stream, so the scene is
/// the same as without them.
pub fn plan_session_with(seed: u64, index: usize, operator: &Operator) -> SessionPlan {
    let s_seed = session_seed(seed, index);
    let mut scene_rng = Rng::stream(s_seed, "scene");
    let scene = Scene::sample(&mut scene_rng);
    let mut misses = Rng::stream(s_seed, "approach_misses");
    let trajectory = Trajectory::sample_with(
        &scene,
        &mut Rng::stream(s_seed, "trajectory"),
        Some((operator, &mut misses)),
    );
    let duration = trajectory.duration_s;

    // Clocks. Camera: host Unix time, session 0 = the first left frame.
    let mut clock_rng = Rng::stream(s_seed, "clocks");
    let host_first_us =
        (1_718_000_000 + clock_rng.below(60_000_000)) * 1_000_000 + clock_rng.below(1_000_000);
    let camera_clock = ClockMap {
        offset_s: -(host_first_us as f64 / 1e6),
        drift_ppm: 0.0,
    };
    // Gaze: recording-relative seconds; the recording started a little before the session.
    let gaze_lead_us = 500_000 + clock_rng.below(1_500_000);
    let gaze_clock = ClockMap {
        offset_s: -(gaze_lead_us as f64 / 1e6),
        drift_ppm: 0.0,
    };
    // Robot: controller uptime, running fast or slow by some tens of ppm.
    let robot_t0_ms = 2_000_000 + clock_rng.below(40_000_000);
    let drift_ppm =
        round_to(clock_rng.uniform(20.0, 60.0), 1) * if clock_rng.chance(0.5) { 1.0 } else { -1.0 };
    let robot_lead_s = clock_rng.uniform(0.3, 0.6);
    let t0 = robot_t0_ms as f64 / 1000.0;
    let robot_clock = ClockMap {
        offset_s: -robot_lead_s - t0 * (1.0 + drift_ppm * 1e-6),
        drift_ppm,
    };
    let robot_tail_s = clock_rng.uniform(0.3, 0.6);
    let mut robot_rows = 0usize;
    while robot_clock.session_from_device(t0 + robot_rows as f64 * ROBOT_PERIOD_S)
        <= duration + robot_tail_s
    {
        robot_rows += 1;
    }

    // Camera frames: ~15 fps with a few ms of jitter, right 0.1-1 ms after left, rare drops.
    let mut cam_rng = Rng::stream(s_seed, "camera");
    let mut frames = Vec::new();
    let mut i = 0u64;
    loop {
        let nominal = if i == 0 {
            0.0
        } else {
            i as f64 / CAMERA_FPS + cam_rng.jitter(0.003)
        };
        if nominal > duration {
            break;
        }
        let dropped = i > 0 && cam_rng.chance(FRAME_DROP_P);
        let left_us = host_first_us + (nominal * 1e6).round() as u64;
        let right_us = left_us + 100 + cam_rng.below(900);
        if !dropped {
            frames.push(FrameTiming {
                frame_index: i,
                t_left_host_us: left_us,
                t_right_host_us: right_us,
                t_left_session_s: camera_clock.session_from_device(left_us as f64 / 1e6),
                t_right_session_s: camera_clock.session_from_device(right_us as f64 / 1e6),
            });
        }
        i += 1;
    }

    let gaze_t_end = duration + 0.5;
    let gaze = GazeModel::sample(
        &scene,
        &trajectory,
        gaze_t_end,
        &mut Rng::stream(s_seed, "gaze"),
    );
    let mut plan = SessionPlan {
        seed,
        index,
        session_seed: s_seed,
        scene,
        trajectory,
        gaze,
        camera_clock,
        gaze_clock,
        robot_clock,
        frames,
        gaze_records: Vec::new(),
        robot_t0_ms,
        robot_rows,
        windows_line_endings: index % 2 == 1,
    };
    plan.gaze_records = plan.sample_gaze(gaze_t_end, &mut Rng::stream(s_seed, "gaze_samples"));
    plan
}

impl SessionPlan {
    /// `replace_s{seed}_{index:04}`: also the folder name.
    pub fn session_id(&self) -> String {
        format!("replace_s{}_{:04}", self.seed, self.index)
    }

    pub fn seed(&self) -> u64 {
        self.seed
    }

    pub fn index(&self) -> usize {
        self.index
    }

    /// The hash of (seed, index) that every random choice of this session derives from.
    pub fn session_seed(&self) -> u64 {
        self.session_seed
    }
    /// The scene: plates, apples, the stereo rig.
    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// The arm's and gripper's path through the task.
    pub fn trajectory(&self) -> &Trajectory {
        &self.trajectory
    }

    /// Session length (s): the camera covers [0, duration]; gaze and robot a little more.
    pub fn duration_s(&self) -> f64 {
        self.trajectory.duration_s
    }

    /// Sessions with odd index write `\r\r\n` robot lines (the Windows `record.py` quirk).
    pub fn windows_line_endings(&self) -> bool {
        self.windows_line_endings
    }

    pub fn frames(&self) -> &[FrameTiming] {
        &self.frames
    }

    pub fn gaze_records(&self) -> &[GazeRecord] {
        &self.gaze_records
    }

    pub fn camera_clock(&self) -> ClockMap {
        self.camera_clock
    }
    pub fn gaze_clock(&self) -> ClockMap {
        self.gaze_clock
    }
    pub fn robot_clock(&self) -> ClockMap {
        self.robot_clock
    }

    /// The plate that held the green apple at the start (`plate_left` or `plate_middle`).
    pub fn green_plate(&self) -> &'static str {
        PLATE_NAMES[self.scene.green_plate]
    }

    /// TCP position (base, m) and orientation at `t_session_s`, noise-free.
    pub fn tcp_at(&self, t_session_s: f64) -> (Vec3, Quat) {
        self.trajectory.tcp_at(t_session_s)
    }

    /// Gripper closure in [0, 1] (0 open), noise-free; the file holds `round(255 * closure)`.
    pub fn gripper_closure_at(&self, t_session_s: f64) -> f64 {
        self.trajectory.gripper_closure_at(t_session_s)
    }

    /// The raw Robotiq position written in `output_int_register_24`.
    pub fn gripper_raw_at(&self, t_session_s: f64) -> i32 {
        (self.gripper_closure_at(t_session_s) * 255.0).round() as i32
    }

    /// Centre of the green or red apple (base, m) at `t_session_s`.
    pub fn apple_in_base(&self, green: bool, t_session_s: f64) -> Vec3 {
        let apple = if green { Apple::Green } else { Apple::Red };
        self.trajectory.apple_in_base(apple, t_session_s)
    }

    /// `image_from_camera * camera_from_base * point_in_base` for the stored left image (px,
    /// origin top-left); `None` only behind the camera (points off the image are returned).
    pub fn left_px_of(&self, point_in_base: Vec3) -> Option<[f64; 2]> {
        self.scene.left_px_of(point_in_base)
    }

    fn left_px_or_centre(&self, p: Vec3) -> [f64; 2] {
        let c = self.scene.rig.intrinsics;
        self.left_px_of(p).unwrap_or([c.cx_px, c.cy_px])
    }

    fn target_in_base(&self, target: GazeTarget, t_session_s: f64) -> Vec3 {
        match target {
            GazeTarget::Point(p) => p,
            GazeTarget::Apple(a) => self.trajectory.apple_in_base(a, t_session_s),
        }
    }

    /// The noise-free gaze point on the stored left image (px): the fixated target, or the
    /// saccade towards it; `None` during blinks.
    pub fn gaze_target_left_px(&self, t_session_s: f64) -> Option<[f64; 2]> {
        if self.gaze.in_blink(t_session_s) {
            return None;
        }
        Some(
            self.gaze
                .intended_px(t_session_s, &|p| self.left_px_or_centre(p), &|g, t| {
                    self.target_in_base(g, t)
                }),
        )
    }

    /// Positions of everything that moves, for the renderer.
    pub fn dynamic_state_at(&self, t_session_s: f64) -> DynamicState {
        let (tcp, q) = self.tcp_at(t_session_s);
        DynamicState {
            tcp_in_base: tcp,
            base_from_tool: q,
            closure: self.gripper_closure_at(t_session_s),
            green_in_base: self.trajectory.apple_in_base(Apple::Green, t_session_s),
            red_in_base: self.trajectory.apple_in_base(Apple::Red, t_session_s),
        }
    }

    /// The 100 Hz tracker samples: device time first (whole µs), then the truth at the mapped
    /// session time plus landing error, slow drift and fixation noise.
    fn sample_gaze(&self, t_end_session_s: f64, rng: &mut Rng) -> Vec<GazeRecord> {
        let cam = self.scene.rig.intrinsics;
        let size = [cam.width_px as f64, cam.height_px as f64];
        let first_us = 2_000 + rng.below(7_000);
        let (drift_sigma_px, drift_tau_s, white_sigma_px) = (1.2, 1.5, 0.7);
        let mut drift = [rng.normal() * drift_sigma_px, rng.normal() * drift_sigma_px];
        let pupil_base = [rng.uniform(3.0, 4.2), rng.uniform(3.0, 4.2)];
        let phase = rng.uniform(0.0, std::f64::consts::TAU);
        let mut out = Vec::new();
        let dt = 1.0 / GAZE_HZ;
        let mut last_us = 0u64;
        for k in 0u64.. {
            let jitter = rng.below(301) as i64 - 150;
            let us = (first_us as i64 + k as i64 * 10_000 + jitter).max(last_us as i64 + 1) as u64;
            last_us = us;
            let t = self.gaze_clock.session_from_device(us as f64 / 1e6);
            if t > t_end_session_s {
                break;
            }
            let a = 1.0 - dt / drift_tau_s;
            let b = drift_sigma_px * (2.0 * dt / drift_tau_s).sqrt();
            drift = [
                a * drift[0] + b * rng.normal(),
                a * drift[1] + b * rng.normal(),
            ];
            let data = match self.gaze_target_left_px(t) {
                None => None,
                Some(intended) => {
                    let land =
                        self.gaze
                            .landing_error_px(t, &|p| self.left_px_or_centre(p), &|g, tt| {
                                self.target_in_base(g, tt)
                            });
                    let px = [
                        intended[0] + land[0] + drift[0] + white_sigma_px * rng.normal(),
                        intended[1] + land[1] + drift[1] + white_sigma_px * rng.normal(),
                    ];
                    let slow = (0.7 * t + phase).sin();
                    let pupils = [pupil_base[0] + 0.15 * slow, pupil_base[1] + 0.15 * slow];
                    let (gaze3d_mm, eyes) = g3_fields(
                        px,
                        cam.fx_px,
                        [cam.cx_px, cam.cy_px],
                        620.0 + 40.0 * slow,
                        pupils,
                        self.gaze.eyes_seen(t),
                        rng,
                    );
                    Some(GazeData {
                        gaze2d: [round_to(px[0] / size[0], 4), round_to(px[1] / size[1], 4)],
                        gaze3d_mm,
                        eyes,
                    })
                }
            };
            out.push(GazeRecord {
                t_device_us: us,
                t_session_s: t,
                data,
            });
        }
        out
    }

    /// The RTDE rows as the controller reports them: noise-free truth plus encoder-level noise
    /// (~1e-5 m), speeds by central differences, the orientation as a UR rotation vector (angle
    /// in [0, pi], so it flips sign when the tool wobbles through pi).
    pub fn robot_rows(&self) -> Vec<RtdeRow> {
        let mut rng = Rng::stream(self.session_seed, "robot_noise");
        let t0 = self.robot_t0_ms as f64 / 1000.0;
        let h = 1e-3;
        (0..self.robot_rows)
            .map(|k| {
                let timestamp = t0 + k as f64 * ROBOT_PERIOD_S;
                let t = self.robot_clock.session_from_device(timestamp);
                let (p, q) = self.tcp_at(t);
                let rv = q.to_rotvec();
                let (pa, qa) = self.tcp_at(t - h);
                let (pb, qb) = self.tcp_at(t + h);
                let v = scale(sub(pb, pa), 0.5 / h);
                let w = scale(qb.compose(qa.conj()).to_rotvec(), 0.5 / h);
                let mut pose = [p[0], p[1], p[2], rv[0], rv[1], rv[2]];
                for (j, x) in pose.iter_mut().enumerate() {
                    *x += rng.normal() * if j < 3 { 1.5e-5 } else { 2e-5 };
                }
                let mut speed = [v[0], v[1], v[2], w[0], w[1], w[2]];
                for (j, x) in speed.iter_mut().enumerate() {
                    *x += rng.normal() * if j < 3 { 1e-4 } else { 3e-4 };
                }
                RtdeRow {
                    timestamp,
                    tcp_pose: pose,
                    tcp_speed: speed,
                    gripper_raw: self.gripper_raw_at(t),
                    speed_scaling: 1.0,
                    runtime_state: 2,
                }
            })
            .collect()
    }

    /// `session.toml`.
    pub fn config(&self) -> SessionConfig {
        let rig = &self.scene.rig;
        SessionConfig {
            format_version: SESSION_FORMAT_VERSION,
            session_id: self.session_id(),
            task: "replace".to_string(),
            instruction: Some(INSTRUCTION.to_string()),
            camera: camera_config(rig, self.camera_clock),
            gaze: GazeConfig {
                format: GazeFormat::TobiiG3,
                file: PathBuf::from(GAZE_FILE),
                clock: self.gaze_clock,
                displayed_image: DisplayedImage::Left,
                time_column: None,
                min_confidence: None,
                units: None,
                image_size_px: None,
                columns: None,
                topic: None,
                stamp: None,
                blinks: None,
                stream: None,
                channels: None,
            },
            robot: robot_config(ROBOT_FILE, self.robot_clock),
            annotations: Some(PathBuf::from(ANNOTATIONS_FILE)),
        }
    }

    /// `annotations.toml`: scene facts and the generator's ground truth; no manual boundaries.
    pub fn annotations(&self) -> Annotations {
        let scene = &self.scene;
        let plate_centers_left_px = (0..3)
            .map(|i| {
                let px = self.left_px_or_centre(scene.plate_top_in_base(i));
                (PLATE_NAMES[i].to_string(), px)
            })
            .collect();
        let plate_centers_in_base_m = (0..3)
            .map(|i| (PLATE_NAMES[i].to_string(), scene.plates_in_base[i]))
            .collect();
        let subtask_start_s: BTreeMap<String, f64> = SUBTASKS
            .iter()
            .zip(self.trajectory.subtask_start_s)
            .map(|(n, t)| (n.to_string(), t))
            .collect();
        Annotations {
            subtask_start_s: BTreeMap::new(),
            scene: Some(SceneFacts {
                plate_centers_left_px,
                source_plates: vec![PLATE_NAMES[0].to_string(), PLATE_NAMES[1].to_string()],
                green_plate: self.green_plate().to_string(),
                target_plate: PLATE_NAMES[TARGET_PLATE].to_string(),
            }),
            ground_truth: Some(GroundTruth {
                events: self
                    .trajectory
                    .events()
                    .into_iter()
                    .map(|(kind, t)| TrueEvent {
                        kind: kind.to_string(),
                        t_session_s: t,
                    })
                    .collect(),
                subtask_start_s,
                camera_fps: CAMERA_FPS,
                gaze_hz: GAZE_HZ,
                robot_hz: ROBOT_HZ,
                plate_centers_in_base_m,
            }),
        }
    }

    /// A point on the gripper's palm (base, m) at `t_session_s`, for picture checks: the TCP
    /// moved up the tool axis into the palm block.
    pub fn palm_in_base(&self, t_session_s: f64) -> Vec3 {
        let (p, q) = self.tcp_at(t_session_s);
        add(p, q.rotate([0.0, 0.0, -0.092]))
    }
}
