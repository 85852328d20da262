//! The operator's eyes: where they look (a schedule of fixations that lead the hand), how the
//! measured point deviates from that (landing error, drift, noise), blinks and lost eyes.
//!
//! The noise-free gaze point is what the operator meant to look at, projected into the stored
//! left image, including the saccade between two fixations; the written samples add what a
//! tracker adds. Both live in session time; the plan maps them to the gaze device clock.

use gazeline_base::geometry::Vec3;

use super::scene::Scene;
use super::trajectory::{min_jerk, Apple, Trajectory};
use gazeline_base::rng::Rng;

/// What a fixation is on: a fixed spot, or an apple (followed as it moves).
#[derive(Debug, Clone, Copy)]
pub enum GazeTarget {
    Point(Vec3),
    Apple(Apple),
}

/// One fixation, entered by a saccade that starts at `t_start_s`.
#[derive(Debug, Clone, Copy)]
pub struct Fixation {
    pub t_start_s: f64,
    pub saccade_s: f64,
    pub target: GazeTarget,
    /// Undershoot of the landing saccade, as a fraction of its amplitude, corrected after
    /// `correction_s` by a small second saccade.
    pub undershoot: f64,
    pub correction_s: f64,
}

/// A window where the tracker lost one eye (G3 writes that eye as `{}`).
#[derive(Debug, Clone, Copy)]
pub struct LostEye {
    pub t_start_s: f64,
    pub t_end_s: f64,
    /// 0 = left, 1 = right.
    pub eye: usize,
}

/// When the saccade from the grasped apple to its destination starts, relative to the grasp
/// event (the gripper's closing command, `Grasp::t_close_s`, which is where the segmentation
/// starts green_place and red_place): uniform in this range, one draw per carry from the
/// session's `gaze` stream.
///
/// Why here: in pick-and-place the eyes leave an object at about the moment it is grasped and
/// reach the destination while the hand is still lifting, 0.3-1 s ahead of it (Johansson et al.
/// 2001, Land and Hayhoe 2001); through a teleoperation headset the operator commands the close
/// and looks on while the gripper closes slowly. The range ends 50 ms before the closing
/// command so that the saccade (30-50 ms) has landed by then: the first frame of the next
/// subtask (at or up to one frame period after the command) sees the gaze on the destination,
/// with the whole 0.1 s window the sync takes the median over. The arm is then still at the
/// apple (it lifts straight up about 0.3 s after the close and carries from about 0.9 s), so at
/// that frame only the memory of the scene tells where the red apple goes: the paper's Table I
/// check frame.
pub const DESTINATION_SHIFT_S: (f64, f64) = (-0.2, -0.05);

/// No blink within this many seconds of a grasp or release event.
pub const BLINK_FREE_S: f64 = 0.3;

/// The start of the saccade to a destination for the grasp whose closing command is at
/// `t_close_s` ([`DESTINATION_SHIFT_S`]).
pub fn destination_shift_start_s(t_close_s: f64, rng: &mut Rng) -> f64 {
    t_close_s + rng.uniform(DESTINATION_SHIFT_S.0, DESTINATION_SHIFT_S.1)
}

#[derive(Debug, Clone)]
pub struct GazeModel {
    /// In time order; the first one is in place before the recording starts.
    pub fixations: Vec<Fixation>,
    /// `[start, end)` of each blink (session s): no sample at all.
    pub blinks: Vec<(f64, f64)>,
    pub lost_eyes: Vec<LostEye>,
}

impl GazeModel {
    /// Plan the gaze for a trajectory: look at the apple to pick 0.3-0.6 s before the hand is
    /// above it, and leave it for the destination around the grasp ([`DESTINATION_SHIFT_S`]):
    /// gaze leads the hand, so the eyes are on the destination before the arm moves there.
    pub fn sample(scene: &Scene, traj: &Trajectory, t_end_s: f64, rng: &mut Rng) -> GazeModel {
        let mut fix = Vec::new();
        let mut push = |t_start_s: f64, target: GazeTarget, rng: &mut Rng| {
            fix.push(Fixation {
                t_start_s,
                saccade_s: rng.uniform(0.03, 0.05),
                target,
                undershoot: rng.uniform(0.03, 0.1),
                correction_s: rng.uniform(0.12, 0.25),
            });
        };
        // Before the task, a look around the scene: the target plate or the middle plate.
        let first = if rng.chance(0.5) {
            scene.plate_top_in_base(super::scene::TARGET_PLATE)
        } else {
            scene.plate_top_in_base(1)
        };
        push(f64::NEG_INFINITY, GazeTarget::Point(first), rng);
        push(rng.uniform(0.05, 0.3), GazeTarget::Apple(Apple::Green), rng);
        // A quick check of the red apple on the target plate and back, in some sessions.
        if rng.chance(0.5) {
            let t = traj.t_above_s[0] - rng.uniform(1.0, 1.2);
            if t > 0.5 {
                push(t - 0.5, GazeTarget::Apple(Apple::Red), rng);
                push(t, GazeTarget::Apple(Apple::Green), rng);
            }
        }
        let lead = |rng: &mut Rng| rng.uniform(0.3, 0.6);
        // Green place: the destination on the target plate, as the gripper closes.
        push(
            destination_shift_start_s(traj.grasps[0].t_close_s, rng),
            GazeTarget::Point(scene.green_goal_in_base),
            rng,
        );
        // Red pick: the red apple, leading the hand (but not before the green one is let go).
        let t_red = (traj.t_above_s[2] - lead(rng)).max(traj.grasps[0].t_open_s + 0.1);
        push(t_red, GazeTarget::Apple(Apple::Red), rng);
        // Red place: the plate where the green apple was — the memory part of the task. The
        // eyes are there at the first red_place frame, while the arm still holds still at the
        // red apple: at that frame only a memory of the green apple's start tells the plate.
        push(
            destination_shift_start_s(traj.grasps[1].t_close_s, rng),
            GazeTarget::Point(scene.green_start_in_base),
            rng,
        );
        // After the release: a last look at the target plate.
        push(
            traj.grasps[1].t_open_s + rng.uniform(0.5, 0.9),
            GazeTarget::Point(scene.plate_top_in_base(super::scene::TARGET_PLATE)),
            rng,
        );

        // Blinks, held back near each grasp and release (people rarely blink at a contact
        // event): a blink that would touch [event - BLINK_FREE_S, event + BLINK_FREE_S] is
        // moved to start just after that window. The number of draws does not change.
        let events: Vec<f64> = traj
            .grasps
            .iter()
            .flat_map(|g| [g.t_close_s, g.t_open_s])
            .collect();
        let mut blinks = Vec::new();
        let mut t = rng.uniform(0.8, 3.0);
        while t < t_end_s {
            let d = rng.uniform(0.1, 0.25);
            for &e in &events {
                if t < e + BLINK_FREE_S && t + d > e - BLINK_FREE_S {
                    t = e + BLINK_FREE_S;
                }
            }
            if t >= t_end_s {
                break;
            }
            blinks.push((t, t + d));
            t += d + rng.uniform(2.5, 5.0);
        }
        let mut lost_eyes = Vec::new();
        for _ in 0..(1 + rng.below(2)) {
            let t0 = rng.uniform(0.5, (t_end_s - 1.0).max(1.0));
            lost_eyes.push(LostEye {
                t_start_s: t0,
                t_end_s: t0 + rng.uniform(0.15, 0.6),
                eye: if rng.chance(0.75) { 1 } else { 0 },
            });
        }
        GazeModel {
            fixations: fix,
            blinks,
            lost_eyes,
        }
    }

    pub fn in_blink(&self, t_session_s: f64) -> bool {
        self.blinks
            .iter()
            .any(|&(a, b)| (a..b).contains(&t_session_s))
    }

    /// Which eyes the tracker sees at `t_session_s` (`[left, right]`).
    pub fn eyes_seen(&self, t_session_s: f64) -> [bool; 2] {
        let mut seen = [true, true];
        for l in &self.lost_eyes {
            if (l.t_start_s..l.t_end_s).contains(&t_session_s) {
                seen[l.eye] = false;
            }
        }
        seen
    }

    /// Index of the fixation in effect (its saccade may still be running) at `t_session_s`.
    pub fn fixation_index(&self, t_session_s: f64) -> usize {
        self.fixations
            .partition_point(|f| f.t_start_s <= t_session_s)
            .saturating_sub(1)
    }

    /// Noise-free gaze point in left-image pixels, blinks ignored; `project` maps a base point
    /// to the left image and `target_in_base` resolves a moving target.
    pub fn intended_px<P, T>(&self, t_session_s: f64, project: &P, target_in_base: &T) -> [f64; 2]
    where
        P: Fn(Vec3) -> [f64; 2],
        T: Fn(GazeTarget, f64) -> Vec3,
    {
        let i = self.fixation_index(t_session_s);
        let f = self.fixations[i];
        let here = project(target_in_base(f.target, t_session_s));
        if i == 0 || t_session_s >= f.t_start_s + f.saccade_s {
            return here;
        }
        let prev = self.fixations[i - 1];
        let from = project(target_in_base(prev.target, f.t_start_s));
        let s = min_jerk((t_session_s - f.t_start_s) / f.saccade_s);
        [
            from[0] + (here[0] - from[0]) * s,
            from[1] + (here[1] - from[1]) * s,
        ]
    }

    /// The landing error of the current fixation's saccade (px), zero once corrected.
    pub fn landing_error_px<P, T>(
        &self,
        t_session_s: f64,
        project: &P,
        target_in_base: &T,
    ) -> [f64; 2]
    where
        P: Fn(Vec3) -> [f64; 2],
        T: Fn(GazeTarget, f64) -> Vec3,
    {
        let i = self.fixation_index(t_session_s);
        let f = self.fixations[i];
        let landed = f.t_start_s + f.saccade_s;
        if i == 0 || t_session_s < landed || t_session_s >= landed + f.correction_s {
            return [0.0, 0.0];
        }
        let prev = self.fixations[i - 1];
        let from = project(target_in_base(prev.target, f.t_start_s));
        let to = project(target_in_base(f.target, landed));
        [
            (from[0] - to[0]) * f.undershoot,
            (from[1] - to[1]) * f.undershoot,
        ]
    }
}

/// One eye of a G3 sample (mm and unit vectors in the glasses frame: x left, y up, z forward).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EyeSample {
    pub gaze_origin_mm: Vec3,
    pub gaze_direction: Vec3,
    pub pupil_diameter_mm: f64,
}

/// A valid G3 sample's data.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GazeData {
    /// Normalized to the displayed left image, (0, 0) top-left.
    pub gaze2d: [f64; 2],
    pub gaze3d_mm: Vec3,
    /// `[left, right]`; `None` = that eye was lost.
    pub eyes: [Option<EyeSample>; 2],
}

/// One line of `gazedata.gz`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GazeRecord {
    /// Recording-relative device time in whole microseconds (written with 6 decimals).
    pub t_device_us: u64,
    pub t_session_s: f64,
    /// `None` = lost sample (blink), written as `"data":{}`.
    pub data: Option<GazeData>,
}

/// Round to `decimals` places, so the written numbers are short like the tracker's.
pub fn round_to(x: f64, decimals: i32) -> f64 {
    let m = 10f64.powi(decimals);
    (x * m).round() / m
}

/// Turn a measured gaze point (left-image px) into the G3 3-D fields: a cyclopean ray through
/// the displayed image (same field of view as the camera), converged at `distance_mm`.
pub fn g3_fields(
    gaze_px: [f64; 2],
    focal_px: f64,
    center_px: [f64; 2],
    distance_mm: f64,
    pupils_mm: [f64; 2],
    seen: [bool; 2],
    rng: &mut Rng,
) -> (Vec3, [Option<EyeSample>; 2]) {
    let dir = gazeline_base::geometry::normalize([
        -(gaze_px[0] - center_px[0]) / focal_px,
        -(gaze_px[1] - center_px[1]) / focal_px,
        1.0,
    ]);
    let gaze3d = gazeline_base::geometry::scale(dir, distance_mm);
    let origins = [[31.2, -10.4, -25.3], [-31.4, -9.6, -25.9]];
    let mut eyes = [None, None];
    for e in 0..2 {
        if !seen[e] {
            continue;
        }
        let o = [
            origins[e][0] + rng.jitter(0.3),
            origins[e][1] + rng.jitter(0.3),
            origins[e][2] + rng.jitter(0.3),
        ];
        let d = gazeline_base::geometry::normalize(gazeline_base::geometry::sub(gaze3d, o));
        eyes[e] = Some(EyeSample {
            gaze_origin_mm: o.map(|v| round_to(v, 2)),
            gaze_direction: d.map(|v| round_to(v + rng.jitter(0.0005), 4)),
            pupil_diameter_mm: round_to(pupils_mm[e], 3),
        });
    }
    (gaze3d.map(|v| round_to(v, 2)), eyes)
}
