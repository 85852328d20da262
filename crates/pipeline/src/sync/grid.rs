//! The per-tick work of the grid: for each tick the nearest decodable camera frame (stored at
//! the grid's size), the robot state interpolated between its bracketing rows, the gaze median
//! of the tick's window or a filled blink, each frame's staleness, and the actions between
//! frames. The nearest/bracket/interpolate helpers live here with their only user.

use std::collections::BTreeSet;

use gazeline_base::error::{Error, Result};
use gazeline_base::geometry::Quat;
use gazeline_readers::camera::{load_image, LoadedImage};
use gazeline_session::config::DisplayedImage;
use gazeline_session::episode::Frame;
use gazeline_session::{ImageEncoding, RobotSample, Session};

use super::{SyncOptions, SyncReport};

/// The frames built so far on the grid, and which raw samples they used.
pub(super) struct Grid<'a, 'b> {
    pub(super) session: &'a Session,
    pub(super) opts: &'a SyncOptions,
    /// (session time, normalized point, sample index) of every gaze sample with a point.
    pub(super) valid_gaze: &'a [(f64, [f64; 2], usize)],
    /// The same for the right image's points of a per-eye tracker.
    pub(super) valid_gaze_right: &'a [(f64, [f64; 2], usize)],
    pub(super) frames: Vec<Frame>,
    pub(super) used_cam: BTreeSet<usize>,
    pub(super) used_robot: BTreeSet<usize>,
    pub(super) used_gaze: BTreeSet<usize>,
    /// Camera frames whose images did not decode (shared by the parts of a session).
    pub(super) undecodable: &'b mut BTreeSet<usize>,
    /// The stored encoding of the first frame's left image.
    pub(super) encoding: Option<ImageEncoding>,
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

impl Grid<'_, '_> {
    /// Add the frame of grid tick `k` at session time `t`.
    pub(super) fn tick(&mut self, k: u64, t: f64, report: &mut SyncReport) -> Result<()> {
        let opts = self.opts;
        let (ci, left, right) = self.camera_frame(k, t, report)?;
        let cf = &self.session.camera.frames[ci];
        let mono = cf.right_path == cf.left_path;
        let (image_left, enc_l, resized_l) = store_image(left, &cf.left_path, opts)?;
        let (image_right, resized_r) = if mono {
            (image_left.clone(), resized_l)
        } else {
            let (image, _, resized) = store_image(right, &cf.right_path, opts)?;
            (image, resized)
        };
        if resized_l || resized_r {
            report.frames_resized += 1;
        }
        self.encoding.get_or_insert(enc_l);
        self.used_cam.insert(ci);
        let camera_frame_age_s = t - cf.t_session_s;
        let camera_stale = camera_frame_age_s.abs() > opts.camera_tolerance();

        let state = self.robot_state(t);
        let state_age_s = self.state_age(t);
        let state_stale = state_age_s > opts.state_tolerance();
        report.frames_camera_stale += u64::from(camera_stale);
        report.frames_state_stale += u64::from(state_stale);
        let gaze = self.gaze(self.valid_gaze, t);
        match (gaze.norm.is_some(), gaze.filled) {
            (true, false) => report.gaze_frames_valid += 1,
            (true, true) => report.gaze_frames_filled += 1,
            (false, _) => report.gaze_frames_invalid += 1,
        }
        let to_px = |norm: Option<[f64; 2]>| {
            norm.map(|p| {
                [
                    (p[0] * opts.width_px as f64) as f32,
                    (p[1] * opts.height_px as f64) as f32,
                ]
            })
        };
        let gaze_px = to_px(gaze.norm);
        let (gaze_left_px, gaze_right_px) = if self.session.gaze.per_eye {
            // Each eye into its own image (the reader refuses displayed_image = right).
            (gaze_px, to_px(self.gaze(self.valid_gaze_right, t).norm))
        } else if mono {
            // One scene camera: both images are the one the gaze is in.
            (gaze_px, gaze_px)
        } else {
            match self.session.config.gaze.displayed_image {
                DisplayedImage::Left => (gaze_px, None),
                DisplayedImage::Right => (None, gaze_px),
            }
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
            camera_frame_age_s,
            camera_stale,
            state_age_s,
            state_stale,
        });
        Ok(())
    }

    /// The camera frame nearest `t` (by its left capture time; a tie goes to the earlier
    /// frame) whose two images decode, and the images. A frame that does not decode is passed
    /// over for the next nearest and warned about once.
    fn camera_frame(
        &mut self,
        k: u64,
        t: f64,
        report: &mut SyncReport,
    ) -> Result<(usize, LoadedImage, LoadedImage)> {
        let cam = &self.session.camera.frames;
        // Candidates outward from t: the two neighbours of t, then alternately by distance.
        let i = cam.partition_point(|f| f.t_session_s < t);
        let (mut before, mut after) = (i.checked_sub(1), (i < cam.len()).then_some(i));
        let mut first_bad: Option<String> = None;
        loop {
            let pick = match (before, after) {
                (Some(b), Some(a)) => {
                    if t - cam[b].t_session_s <= cam[a].t_session_s - t {
                        before = b.checked_sub(1);
                        b
                    } else {
                        after = (a + 1 < cam.len()).then_some(a + 1);
                        a
                    }
                }
                (Some(b), None) => {
                    before = b.checked_sub(1);
                    b
                }
                (None, Some(a)) => {
                    after = (a + 1 < cam.len()).then_some(a + 1);
                    a
                }
                (None, None) => {
                    return Err(Error::invalid(
                        &self.session.camera.report.file,
                        format!(
                            "none of the {} camera frames' images decode (the first: {}); nothing to write: check the frames the timestamps point to",
                            cam.len(),
                            first_bad.as_deref().unwrap_or("see the earlier ticks")
                        ),
                    ))
                }
            };
            if self.undecodable.contains(&pick) {
                continue;
            }
            let cf = &cam[pick];
            // One scene camera: its frame is both images, read once.
            let loaded = load_image(&cf.left_path).and_then(|l| {
                let r = if cf.right_path == cf.left_path {
                    l.clone()
                } else {
                    load_image(&cf.right_path)?
                };
                Ok((l, r))
            });
            match loaded {
                Ok((left, right)) => return Ok((pick, left, right)),
                Err(e) => {
                    self.undecodable.insert(pick);
                    first_bad.get_or_insert_with(|| e.to_string());
                    if report.warnings.len() < gazeline_session::MAX_WARNINGS_KEPT {
                        report.warnings.push(format!(
                            "tick {k}: camera frame {} passed over for the next nearest: {e}",
                            cf.frame_index
                        ));
                    }
                }
            }
        }
    }

    /// The larger of the distances from `t` to the nearest robot row and gripper sample.
    fn state_age(&self, t: f64) -> f64 {
        fn age<T>(items: &[T], t: f64, time: impl Fn(&T) -> f64) -> f64 {
            nearest(items, t, &time).map_or(f64::INFINITY, |i| (time(&items[i]) - t).abs())
        }
        let r = age(&self.session.robot.samples, t, |s| s.t_session_s);
        let g = age(&self.session.gripper.samples, t, |s| s.t_session_s);
        r.max(g)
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
        gazeline_session::episode::encode_state(
            pos,
            rot.to_rpy(),
            self.session.config.robot.gripper.closure(raw),
        )
    }

    /// The gaze at `t`: the per-axis median of the valid samples in the window around it,
    /// else a blink-length gap filled by interpolating its two sides, else invalid.
    fn gaze(&mut self, valid_gaze: &[(f64, [f64; 2], usize)], t: f64) -> TickGaze {
        let half = self.opts.gaze_window_s * 0.5;
        let lo = valid_gaze.partition_point(|(ts, _, _)| *ts < t - half);
        let hi = valid_gaze.partition_point(|(ts, _, _)| *ts < t + half);
        if hi > lo {
            let xs: Vec<f64> = valid_gaze[lo..hi].iter().map(|(_, p, _)| p[0]).collect();
            let ys: Vec<f64> = valid_gaze[lo..hi].iter().map(|(_, p, _)| p[1]).collect();
            self.used_gaze
                .extend(valid_gaze[lo..hi].iter().map(|(_, _, i)| *i));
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
            (Some(&(ta, pa, _)), Some(&(tb, pb, _))) if tb - ta <= self.opts.gaze_fill_max_s => {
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
pub(super) fn fill_actions(frames: &mut [Frame]) {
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
