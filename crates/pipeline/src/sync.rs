//! Session (streams on their own rates, already on session time) -> Episode (a fixed-rate grid).
//!
//! For each grid tick at `t0 + k / fps`: the nearest camera frame within a tolerance (else the
//! tick is dropped and counted), the robot state interpolated (linear position, slerp rotation,
//! linear gripper), and the gaze as the per-axis median of the valid eye-tracker samples in the
//! tick's window. Windows without a valid sample are filled across short gaps (blinks) and
//! marked invalid across long ones.

use std::collections::{BTreeMap, BTreeSet};

use serde::{Deserialize, Serialize};

use gazeline_base::error::{Error, Result};
use gazeline_base::geometry::Quat;
use gazeline_readers::camera::{load_image, LoadedImage};
use gazeline_session::config::DisplayedImage;
use gazeline_session::episode::{Episode, Frame};
use gazeline_session::{ImageEncoding, RobotSample, Session};

/// Knobs of the synchronization; the defaults are the paper's setting.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SyncOptions {
    /// Grid rate (the paper's sequences are 5 Hz).
    pub fps: u32,
    /// Largest |t_frame - t_tick| accepted for a camera frame; default half a tick.
    pub camera_tolerance_s: Option<f64>,
    /// Width of the window (centred on the tick) whose gaze samples are aggregated.
    pub gaze_window_s: f64,
    /// Longest gap of valid gaze that is filled by interpolation (blinks); longer is invalid.
    pub gaze_fill_max_s: f64,
    /// Stored frame size; frames of another size are resized and re-encoded.
    pub width_px: u32,
    pub height_px: u32,
}

impl Default for SyncOptions {
    fn default() -> Self {
        SyncOptions {
            fps: 5,
            camera_tolerance_s: None,
            gaze_window_s: 0.1,
            gaze_fill_max_s: 0.3,
            width_px: 256,
            height_px: 256,
        }
    }
}

impl SyncOptions {
    pub fn camera_tolerance(&self) -> f64 {
        self.camera_tolerance_s.unwrap_or(0.5 / self.fps as f64)
    }
}

/// Why a grid tick produced no frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TickDrop {
    /// No camera frame within the tolerance of the tick.
    NoCameraFrame,
    /// The nearest camera frame's image did not decode.
    UndecodableImage,
}

/// What the synchronization did with the session's samples.
// Deserialize: the episode report (ingest) is read back by verify and segment.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SyncReport {
    pub ticks: u64,
    pub frames: u64,
    pub ticks_dropped: BTreeMap<TickDrop, u64>,
    /// Raw camera frames chosen for at least one grid frame.
    pub camera_frames_used: u64,
    /// Raw gaze samples aggregated into some frame's gaze.
    pub gaze_samples_used: u64,
    /// Raw robot rows that bracket some tick (used by the interpolation).
    pub robot_samples_used: u64,
    pub gaze_frames_valid: u64,
    pub gaze_frames_filled: u64,
    pub gaze_frames_invalid: u64,
    /// Frames whose images were resized to the stored size.
    pub frames_resized: u64,
    /// Session-time span covered by the grid.
    pub t_start_session_s: f64,
    pub t_end_session_s: f64,
    pub warnings: Vec<String>,
}

/// A gap longer than this in a stream, inside the episode, is reported (a clock jump, a pause).
pub const MAX_QUIET_GAP_S: f64 = 1.0;

/// Warnings about the streams' coverage of the episode: a stream that ends (or starts) well
/// inside the camera's span and so shortens the episode, and gaps inside the episode.
fn stream_warnings(
    session: &Session,
    camera_span: (f64, f64),
    episode_span: (f64, f64),
    out: &mut Vec<String>,
) {
    let (c0, c1) = camera_span;
    let (t0, t1) = episode_span;
    // (name, report, (session time, line) of each kept sample)
    type Stream<'a> = (&'a str, &'a gazeline_session::StreamReport, Vec<(f64, u64)>);
    let streams: [Stream<'_>; 4] = [
        (
            "camera",
            &session.camera.report,
            session
                .camera
                .frames
                .iter()
                .map(|f| (f.t_session_s, f.line))
                .collect(),
        ),
        (
            "gaze",
            &session.gaze.report,
            session
                .gaze
                .samples
                .iter()
                .map(|s| (s.t_session_s, s.line))
                .collect(),
        ),
        (
            "robot",
            &session.robot.report,
            session
                .robot
                .samples
                .iter()
                .map(|s| (s.t_session_s, s.line))
                .collect(),
        ),
        (
            "gripper",
            &session.gripper.report,
            session
                .gripper
                .samples
                .iter()
                .map(|s| (s.t_session_s, s.line))
                .collect(),
        ),
    ];
    for (name, report, times) in &streams {
        // A gripper column of the robot file says the same as the robot stream.
        if *name == "gripper" && report.file == session.robot.report.file {
            continue;
        }
        let file = report.file.display();
        if let (Some(first), Some(last)) = (times.first(), times.last()) {
            if *name != "camera" && *name != "gaze" {
                if last.0 < c1 - MAX_QUIET_GAP_S {
                    out.push(format!(
                        "{file}:{}: the {name} log ends at session time {:.3} s, {:.3} s before the camera's last frame: the episode stops there",
                        last.1, last.0, c1 - last.0
                    ));
                }
                if first.0 > c0 + MAX_QUIET_GAP_S {
                    out.push(format!(
                        "{file}:{}: the {name} log starts at session time {:.3} s, {:.3} s after the camera's first frame: the episode starts there",
                        first.1, first.0, first.0 - c0
                    ));
                }
            }
        }
        let gap = times
            .windows(2)
            .filter(|w| w[1].0 > t0 && w[0].0 < t1)
            .map(|w| (w[1].0 - w[0].0, w[0], w[1]))
            .filter(|(d, _, _)| *d > MAX_QUIET_GAP_S)
            .max_by(|a, b| a.0.total_cmp(&b.0));
        if let Some((d, a, b)) = gap {
            out.push(format!(
                "{file}:{}: the {name} stream has no sample for {d:.3} s (session time {:.3} s to {:.3} s, lines {} to {}): a clock jump or a recording pause inside the episode",
                b.1, a.0, b.0, a.1, b.1
            ));
        }
    }
}

/// Build the episode of `session` on the grid of `opts`. Subtasks are left empty (see
/// `segment`).
pub fn synchronize(session: &Session, opts: &SyncOptions) -> Result<(Episode, SyncReport)> {
    if opts.fps == 0 {
        return Err(Error::Usage("--fps must be at least 1".into()));
    }
    let spans = overlap(session)?;
    let (t_start, t_end) = (spans.start, spans.end);
    let mut report = SyncReport {
        t_start_session_s: t_start,
        t_end_session_s: t_end,
        ..Default::default()
    };
    stream_warnings(
        session,
        spans.camera,
        (t_start, t_end),
        &mut report.warnings,
    );
    let dt = 1.0 / opts.fps as f64;
    let n_ticks = ((t_end - t_start) / dt + 1e-9).floor() as u64 + 1;
    report.ticks = n_ticks;
    let valid_gaze: Vec<(f64, [f64; 2])> = session
        .gaze
        .samples
        .iter()
        .filter_map(|s| s.point.map(|p| (s.t_session_s, p.in_norm)))
        .collect();

    let mut grid = Grid {
        session,
        opts,
        valid_gaze: &valid_gaze,
        frames: Vec::with_capacity(n_ticks as usize),
        used_cam: BTreeSet::new(),
        used_robot: BTreeSet::new(),
        used_gaze: BTreeSet::new(),
        encoding: None,
    };
    for k in 0..n_ticks {
        grid.tick(k, t_start + k as f64 * dt, &mut report)?;
    }
    let Grid {
        mut frames,
        used_cam,
        used_robot,
        used_gaze,
        encoding,
        ..
    } = grid;
    if frames.is_empty() {
        return Err(Error::invalid(
            &session.dir,
            "no grid tick had a camera frame within tolerance; nothing to write",
        ));
    }
    if report.gaze_frames_valid + report.gaze_frames_filled == 0 {
        report.warnings.push(format!(
            "{}: no valid gaze in any frame ({} records, {} with a gaze point): every frame's gaze is invalid; check the eye tracker's file and gaze.clock in session.toml",
            session.gaze.report.file.display(),
            session.gaze.report.records,
            valid_gaze.len()
        ));
    }
    fill_actions(&mut frames);
    report.frames = frames.len() as u64;
    report.camera_frames_used = used_cam.len() as u64;
    report.robot_samples_used = used_robot.len() as u64;
    report.gaze_samples_used = used_gaze.len() as u64;

    let episode = episode_of(session, opts, t_start, encoding, frames);
    Ok((episode, report))
}

/// The episode of `frames`: its header from the session config and the grid's settings.
fn episode_of(
    session: &Session,
    opts: &SyncOptions,
    t_start: f64,
    encoding: Option<ImageEncoding>,
    frames: Vec<Frame>,
) -> Episode {
    let cfg = &session.config;
    Episode {
        id: cfg.session_id.clone(),
        session_id: cfg.session_id.clone(),
        task: cfg.task.clone(),
        instruction: cfg.instruction.clone(),
        fps: opts.fps,
        width_px: opts.width_px,
        height_px: opts.height_px,
        image_encoding: encoding.unwrap_or(ImageEncoding::Jpeg),
        has_right_gaze: cfg.gaze.displayed_image == DisplayedImage::Right,
        subtask_names: Vec::new(),
        subtasks: Vec::new(),
        t0_session_s: t_start,
        frames,
    }
}

/// The camera's session-time span (the coverage warnings measure against it) and the
/// episode's: where camera, robot and gripper overlap.
struct Spans {
    camera: (f64, f64),
    start: f64,
    end: f64,
}

/// The first and last session time of a stream; a stream without samples is an error that
/// names its file, how many records it had and why they went.
fn stream_span(
    name: &str,
    r: &gazeline_session::StreamReport,
    first: Option<f64>,
    last: Option<f64>,
) -> Result<(f64, f64)> {
    match (first, last) {
        (Some(a), Some(b)) => Ok((a, b)),
        _ => Err(Error::invalid(
            &r.file,
            format!(
                "no usable {name} samples ({} records, all dropped{}); nothing to synchronize: fix or replace this file",
                r.records,
                r.warnings
                    .first()
                    .map(|w| format!(", first: {w}"))
                    .unwrap_or_default()
            ),
        )),
    }
}

/// The time range that camera, robot and gripper all cover: the episode's. An empty or
/// implausibly long overlap is a clock problem, reported with every stream's span.
fn overlap(session: &Session) -> Result<Spans> {
    let cam = &session.camera.frames;
    let robot = &session.robot.samples;
    let gripper = &session.gripper.samples;
    let dir = &session.dir;
    let (c0, c1) = stream_span(
        "camera",
        &session.camera.report,
        cam.first().map(|f| f.t_session_s),
        cam.last().map(|f| f.t_session_s),
    )?;
    let (r0, r1) = stream_span(
        "robot",
        &session.robot.report,
        robot.first().map(|s| s.t_session_s),
        robot.last().map(|s| s.t_session_s),
    )?;
    let (g0, g1) = stream_span(
        "gripper",
        &session.gripper.report,
        gripper.first().map(|s| s.t_session_s),
        gripper.last().map(|s| s.t_session_s),
    )?;
    let t_start = c0.max(r0).max(g0);
    let t_end = c1.min(r1).min(g1);
    if t_end <= t_start {
        return Err(Error::invalid(
            dir,
            format!(
                "the streams do not overlap in session time (camera {c0:.3}..{c1:.3} s, robot \
                 {r0:.3}..{r1:.3} s, gripper {g0:.3}..{g1:.3} s); check the clock offsets in session.toml"
            ),
        ));
    }

    // A grid over days of "overlap" is a wrong clock or timestamp, not a recording; without
    // this bound a bad timestamp would make a loop of billions of ticks.
    const MAX_EPISODE_S: f64 = 24.0 * 3600.0;
    if t_end - t_start > MAX_EPISODE_S {
        return Err(Error::invalid(
            dir,
            format!(
                "the streams overlap for {:.0} s (camera {c0:.3}..{c1:.3} s, robot {r0:.3}..{r1:.3} s, gripper {g0:.3}..{g1:.3} s), more than 24 h: a timestamp or a clock offset in session.toml is wrong",
                t_end - t_start
            ),
        ));
    }
    Ok(Spans {
        camera: (c0, c1),
        start: t_start,
        end: t_end,
    })
}

/// The frames built so far on the grid, and which raw samples they used.
struct Grid<'a> {
    session: &'a Session,
    opts: &'a SyncOptions,
    /// (session time, normalized point) of every gaze sample with a point.
    valid_gaze: &'a [(f64, [f64; 2])],
    frames: Vec<Frame>,
    used_cam: BTreeSet<usize>,
    used_robot: BTreeSet<usize>,
    used_gaze: BTreeSet<usize>,
    /// The stored encoding of the first frame's left image.
    encoding: Option<ImageEncoding>,
}

/// The gaze of one grid tick, before it is put in pixels.
struct TickGaze {
    /// Normalized point; `None` when the tick's gaze is invalid.
    norm: Option<[f64; 2]>,
    /// Raw samples aggregated (0 when filled or invalid).
    samples: u32,
    /// Interpolated across a short gap rather than measured.
    filled: bool,
}

impl Grid<'_> {
    /// Add the frame of grid tick `k` at session time `t`, or count why it has none.
    fn tick(&mut self, k: u64, t: f64, report: &mut SyncReport) -> Result<()> {
        let opts = self.opts;
        let Some((ci, left, right)) = self.camera_frame(k, t, report) else {
            return Ok(());
        };
        let cf = &self.session.camera.frames[ci];
        let (image_left, enc_l, resized_l) = store_image(left, &cf.left_path, opts)?;
        let (image_right, _, resized_r) = store_image(right, &cf.right_path, opts)?;
        if resized_l || resized_r {
            report.frames_resized += 1;
        }
        self.encoding.get_or_insert(enc_l);
        self.used_cam.insert(ci);

        let state = self.robot_state(t);
        let gaze = self.gaze(t);
        match (gaze.norm.is_some(), gaze.filled) {
            (true, false) => report.gaze_frames_valid += 1,
            (true, true) => report.gaze_frames_filled += 1,
            (false, _) => report.gaze_frames_invalid += 1,
        }
        let gaze_px = gaze.norm.map(|p| {
            [
                (p[0] * opts.width_px as f64) as f32,
                (p[1] * opts.height_px as f64) as f32,
            ]
        });
        let (gaze_left_px, gaze_right_px) = match self.session.config.gaze.displayed_image {
            DisplayedImage::Left => (gaze_px, None),
            DisplayedImage::Right => (None, gaze_px),
        };

        self.frames.push(Frame {
            frame_index: self.frames.len() as u32,
            image_left,
            image_right,
            state,
            action: [0.0; 10],
            action_is_pad: false,
            gaze_left_px,
            gaze_right_px,
            gaze_samples: gaze.samples,
            gaze_filled: gaze.filled,
            subtask_index: None,
            t_session_s: t,
            camera_frame_index: cf.frame_index,
            t_camera_device_s: cf.t_left_device_s,
            t_camera_session_s: cf.t_session_s,
        });
        Ok(())
    }

    /// The camera frame nearest `t` and its two decoded images; `None` (counted in the
    /// report) when it is outside the tolerance or an image does not decode.
    fn camera_frame(
        &self,
        k: u64,
        t: f64,
        report: &mut SyncReport,
    ) -> Option<(usize, LoadedImage, LoadedImage)> {
        let cam = &self.session.camera.frames;
        let ci = nearest(cam, t, |f| f.t_session_s)?;
        let cf = &cam[ci];
        if (cf.t_session_s - t).abs() > self.opts.camera_tolerance() {
            *report
                .ticks_dropped
                .entry(TickDrop::NoCameraFrame)
                .or_insert(0) += 1;
            return None;
        }
        let images = load_image(&cf.left_path).and_then(|l| Ok((l, load_image(&cf.right_path)?)));
        match images {
            Ok((left, right)) => Some((ci, left, right)),
            Err(e) => {
                *report
                    .ticks_dropped
                    .entry(TickDrop::UndecodableImage)
                    .or_insert(0) += 1;
                if report.warnings.len() < gazeline_session::MAX_WARNINGS_KEPT {
                    report.warnings.push(format!("tick {k} dropped: {e}"));
                }
                None
            }
        }
    }

    /// The state vector at `t`: TCP position, roll/pitch/yaw as cos/sin pairs (no wrap at
    /// +-pi), gripper closure; pose and gripper interpolated between their bracketing rows.
    fn robot_state(&mut self, t: f64) -> [f32; 10] {
        let (pos, rot, (ia, ib)) = interpolate_pose(&self.session.robot.samples, t);
        self.used_robot.insert(ia);
        self.used_robot.insert(ib);
        let raw = interpolate_scalar(
            &self.session.gripper.samples,
            t,
            |s| s.t_session_s,
            |s| s.raw,
        );
        let rpy = rot.to_rpy();
        [
            pos[0] as f32,
            pos[1] as f32,
            pos[2] as f32,
            rpy[0].cos() as f32,
            rpy[0].sin() as f32,
            rpy[1].cos() as f32,
            rpy[1].sin() as f32,
            rpy[2].cos() as f32,
            rpy[2].sin() as f32,
            self.session.config.robot.gripper.closure(raw) as f32,
        ]
    }

    /// The gaze at `t`: the per-axis median of the valid samples in the window around it,
    /// else a blink-length gap filled by interpolating its two sides, else invalid.
    fn gaze(&mut self, t: f64) -> TickGaze {
        let valid_gaze = self.valid_gaze;
        let half = self.opts.gaze_window_s * 0.5;
        let lo = valid_gaze.partition_point(|(ts, _)| *ts < t - half);
        let hi = valid_gaze.partition_point(|(ts, _)| *ts < t + half);
        if hi > lo {
            let xs: Vec<f64> = valid_gaze[lo..hi].iter().map(|(_, p)| p[0]).collect();
            let ys: Vec<f64> = valid_gaze[lo..hi].iter().map(|(_, p)| p[1]).collect();
            self.used_gaze.extend(lo..hi);
            return TickGaze {
                norm: Some([median(xs), median(ys)]),
                samples: (hi - lo) as u32,
                filled: false,
            };
        }
        // lo == hi: the last valid sample before the window is lo-1, the next is hi.
        match (
            lo.checked_sub(1).and_then(|i| valid_gaze.get(i)),
            valid_gaze.get(hi),
        ) {
            (Some(&(ta, pa)), Some(&(tb, pb))) if tb - ta <= self.opts.gaze_fill_max_s => {
                let w = ((t - ta) / (tb - ta)).clamp(0.0, 1.0);
                TickGaze {
                    norm: Some([pa[0] + w * (pb[0] - pa[0]), pa[1] + w * (pb[1] - pa[1])]),
                    samples: 0,
                    filled: true,
                }
            }
            _ => TickGaze {
                norm: None,
                samples: 0,
                filled: false,
            },
        }
    }
}

/// `action[t] = state[t+1] - state[t]`; the last frame's action is zero and flagged.
fn fill_actions(frames: &mut [Frame]) {
    let n = frames.len();
    for i in 0..n {
        if i + 1 < n {
            let next = frames[i + 1].state;
            let f = &mut frames[i];
            for ((a, n), s) in f.action.iter_mut().zip(next).zip(f.state) {
                *a = n - s;
            }
        } else {
            frames[i].action = [0.0; 10];
            frames[i].action_is_pad = true;
        }
    }
}

/// Keep the source bytes when the frame already has the stored size; else resize and
/// re-encode (JPEG q90, deterministic).
fn store_image(
    img: LoadedImage,
    path: &std::path::Path,
    opts: &SyncOptions,
) -> Result<(Vec<u8>, ImageEncoding, bool)> {
    if img.width_px == opts.width_px && img.height_px == opts.height_px {
        return Ok((img.bytes, img.encoding, false));
    }
    let decoded = image::load_from_memory(&img.bytes)
        .map_err(|e| Error::invalid(path, format!("image does not decode: {e}")))?;
    let resized = decoded
        .resize_exact(
            opts.width_px,
            opts.height_px,
            image::imageops::FilterType::Triangle,
        )
        .to_rgb8();
    let mut out = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 90)
        .encode_image(&resized)
        .map_err(|e| Error::invalid(path, format!("re-encoding failed: {e}")))?;
    Ok((out, ImageEncoding::Jpeg, true))
}

/// Index of the element whose time is nearest `t` (elements sorted by time).
fn nearest<T>(items: &[T], t: f64, time: impl Fn(&T) -> f64) -> Option<usize> {
    if items.is_empty() {
        return None;
    }
    let i = items.partition_point(|x| time(x) < t);
    let candidates = [i.checked_sub(1), (i < items.len()).then_some(i)];
    candidates.into_iter().flatten().min_by(|&a, &b| {
        (time(&items[a]) - t)
            .abs()
            .total_cmp(&(time(&items[b]) - t).abs())
    })
}

/// The bracketing indices (a, b) with time(a) <= t <= time(b), clamped at the ends, and the
/// weight of b.
fn bracket<T>(items: &[T], t: f64, time: impl Fn(&T) -> f64) -> (usize, usize, f64) {
    let i = items.partition_point(|x| time(x) <= t);
    if i == 0 {
        return (0, 0, 0.0);
    }
    if i >= items.len() {
        let last = items.len() - 1;
        return (last, last, 0.0);
    }
    let (a, b) = (i - 1, i);
    let (ta, tb) = (time(&items[a]), time(&items[b]));
    let w = if tb > ta { (t - ta) / (tb - ta) } else { 0.0 };
    (a, b, w.clamp(0.0, 1.0))
}

fn interpolate_pose(robot: &[RobotSample], t: f64) -> ([f64; 3], Quat, (usize, usize)) {
    let (a, b, w) = bracket(robot, t, |s| s.t_session_s);
    let (sa, sb) = (&robot[a], &robot[b]);
    let pos = [
        sa.tcp_in_base_m[0] + w * (sb.tcp_in_base_m[0] - sa.tcp_in_base_m[0]),
        sa.tcp_in_base_m[1] + w * (sb.tcp_in_base_m[1] - sa.tcp_in_base_m[1]),
        sa.tcp_in_base_m[2] + w * (sb.tcp_in_base_m[2] - sa.tcp_in_base_m[2]),
    ];
    let qa = Quat::from_rotvec(sa.tcp_rotvec_rad);
    let qb = Quat::from_rotvec(sb.tcp_rotvec_rad);
    (pos, qa.slerp(qb, w), (a, b))
}

fn interpolate_scalar<T>(
    items: &[T],
    t: f64,
    time: impl Fn(&T) -> f64,
    value: impl Fn(&T) -> f64,
) -> f64 {
    let (a, b, w) = bracket(items, t, &time);
    let (va, vb) = (value(&items[a]), value(&items[b]));
    va + w * (vb - va)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_and_bracket() {
        let ts = [0.0, 1.0, 2.0, 3.0];
        assert_eq!(nearest(&ts, 1.4, |x| *x), Some(1));
        assert_eq!(nearest(&ts, 1.6, |x| *x), Some(2));
        assert_eq!(nearest(&ts, -5.0, |x| *x), Some(0));
        assert_eq!(nearest(&ts, 9.0, |x| *x), Some(3));
        assert_eq!(bracket(&ts, 1.25, |x| *x), (1, 2, 0.25));
        assert_eq!(bracket(&ts, 3.0, |x| *x), (3, 3, 0.0));
        assert_eq!(bracket(&ts, -1.0, |x| *x), (0, 0, 0.0));
    }

    #[test]
    fn median_even_and_odd() {
        assert_eq!(median(vec![3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(vec![4.0, 1.0, 2.0, 3.0]), 2.5);
    }
}
