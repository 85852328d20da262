//! The operator's demonstration in session time: a TCP path through the four Replace subtasks
//! (minimum-jerk segments between rest points), the gripper's closure, and where each apple is.
//!
//! Conventions the rest of gazeline relies on:
//! - The TCP is the grasp centre between the finger pads; while an apple is held its centre is
//!   exactly the TCP.
//! - A `grasp` event is the instant the gripper starts closing, a `release` the instant it starts
//!   opening; the subtask that follows starts at that event (green_pick starts at 0).

use std::f64::consts::PI;

use gazeline_base::geometry::{Quat, Vec3};

use super::scene::Scene;
use gazeline_base::rng::Rng;

/// Names of the Replace subtasks, in order.
pub const SUBTASKS: [&str; 4] = ["green_pick", "green_place", "red_pick", "red_place"];

/// Finger stroke of the synthetic gripper (m): closure 0 = 0.14 m gap, 1 = closed. A wide
/// stroke (2F-140-like) makes a 6 cm apple stop the fingers near raw 150-160 of 255.
pub const GRIPPER_STROKE_M: f64 = 0.14;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Apple {
    Green = 0,
    Red = 1,
}

/// A rest point of the TCP: the path stops here (zero velocity) at `t_s`.
#[derive(Debug, Clone, Copy)]
struct Waypoint {
    t_s: f64,
    tcp_in_base: Vec3,
    /// Yaw of the tool about the base z axis (rad); 0 = fingers closing along base y.
    yaw_rad: f64,
}

/// One gripper motion: closure goes from `from` to `to` over `[t_s, t_s + duration_s]`.
#[derive(Debug, Clone, Copy)]
struct GripperMove {
    t_s: f64,
    duration_s: f64,
    from: f64,
    to: f64,
}

/// When one apple is grasped and released.
#[derive(Debug, Clone, Copy)]
pub struct Grasp {
    /// The gripper starts closing (the `grasp` event).
    pub t_close_s: f64,
    /// The fingers touch the apple; from here it moves with the TCP.
    pub t_contact_s: f64,
    /// The gripper starts opening (the `release` event); the apple stays where it is.
    pub t_open_s: f64,
    pub start_in_base: Vec3,
}

#[derive(Debug, Clone)]
pub struct Trajectory {
    waypoints: Vec<Waypoint>,
    gripper: Vec<GripperMove>,
    /// Green, then red.
    pub grasps: [Grasp; 2],
    /// Start of each subtask of [`SUBTASKS`] (session s).
    pub subtask_start_s: [f64; 4],
    /// Times the TCP arrives above each pick/place spot (used by the gaze model to lead).
    pub t_above_s: [f64; 4],
    /// Times each carry (lift end to above the goal) starts.
    pub t_carry_start_s: [f64; 2],
    pub duration_s: f64,
    /// Small wrist wobble (rad, Hz, rad) about the tool x and y axes: keeps the rotation vector
    /// near pi so it flips sign now and then, as real UR logs do.
    wobble: [[f64; 3]; 2],
}

/// Minimum-jerk profile: position fraction at normalized time `tau` in [0, 1].
pub fn min_jerk(tau: f64) -> f64 {
    let t = tau.clamp(0.0, 1.0);
    t * t * t * (10.0 - 15.0 * t + 6.0 * t * t)
}

struct Builder {
    waypoints: Vec<Waypoint>,
    tempo: f64,
}

impl Builder {
    fn now(&self) -> f64 {
        self.waypoints.last().map_or(0.0, |w| w.t_s)
    }
    /// Move to `p` in `duration_s` (scaled by the session tempo); returns the arrival time.
    fn go(&mut self, duration_s: f64, p: Vec3, yaw_rad: f64) -> f64 {
        let t_s = self.now() + duration_s * self.tempo;
        self.waypoints.push(Waypoint {
            t_s,
            tcp_in_base: p,
            yaw_rad,
        });
        t_s
    }
    /// Stay where we are until absolute time `t_s`.
    fn hold_until(&mut self, t_s: f64) {
        if let Some(&last) = self.waypoints.last() {
            if t_s > last.t_s {
                self.waypoints.push(Waypoint { t_s, ..last });
            }
        }
    }
}

fn above(p: Vec3, h: f64) -> Vec3 {
    [p[0], p[1], p[2] + h]
}

/// How the synthetic operator moves beyond the plan.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Operator {
    /// SD (m, per horizontal axis) of where each approach first arrives above its pick or place
    /// spot; the operator then corrects onto the spot (0.35-0.55 s) before descending. 0: every
    /// approach arrives on the spot (the default, and what `sample` gives). Demonstrations with
    /// misses show the arm beside its target and the move that fixes it, the states a closed
    /// loop reaches once its own errors build up (DART-style noise in the demonstrations, with
    /// images, states and actions consistent).
    pub approach_miss_sd_m: f64,
}

impl Trajectory {
    pub fn sample(scene: &Scene, rng: &mut Rng) -> Trajectory {
        Self::sample_with(scene, rng, None)
    }

    /// [`Trajectory::sample`] with an [`Operator`] whose misses are drawn from `misses` (its own
    /// stream, so the plan's other draws, and the scene, stay those of `sample`).
    pub fn sample_with(
        scene: &Scene,
        rng: &mut Rng,
        misses: Option<(&Operator, &mut Rng)>,
    ) -> Trajectory {
        let mut misses = misses.filter(|(o, _)| o.approach_miss_sd_m > 0.0);
        // Arrive above `p` (maybe beside it first, then correct); returns the arrival on `p`.
        let mut arrive = |b: &mut Builder, duration_s: f64, p: Vec3, yaw: f64| -> f64 {
            match misses.as_mut() {
                Some((o, r)) => {
                    let sd = o.approach_miss_sd_m;
                    let off = [p[0] + r.normal() * sd, p[1] + r.normal() * sd, p[2]];
                    let fix_s = r.uniform(0.35, 0.55);
                    b.go(duration_s, off, yaw);
                    b.go(fix_s, p, yaw)
                }
                None => b.go(duration_s, p, yaw),
            }
        };
        let tempo = rng.uniform(0.9, 1.1);
        // Home: above and beyond the plates, so the camera sees the whole table under it.
        let home = [
            0.47 + rng.jitter(0.02),
            -0.02 + rng.jitter(0.03),
            0.25 + rng.jitter(0.02),
        ];
        let mut b = Builder {
            waypoints: vec![Waypoint {
                t_s: 0.0,
                tcp_in_base: home,
                yaw_rad: rng.jitter(0.08),
            }],
            tempo,
        };
        let hover = rng.uniform(0.11, 0.13);
        // The apple's squeeze (m) sets where the fingers stop: raw ~150-160.
        let contact_closure = |rng: &mut Rng| {
            let gap = 2.0 * scene.apple_radius_m - rng.uniform(0.003, 0.005);
            1.0 - gap / GRIPPER_STROKE_M
        };
        let mut gripper = Vec::new();
        let mut grasps = [None, None];
        let mut t_above = [0.0; 4];
        let mut t_carry = [0.0; 2];

        b.hold_until(rng.uniform(0.4, 0.7));
        // Green: its plate -> next to the red one; red: target plate -> where the green one was.
        let picks = [
            (scene.green_start_in_base, scene.green_goal_in_base),
            (scene.red_start_in_base, scene.green_start_in_base),
        ];
        for (k, &(start, goal)) in picks.iter().enumerate() {
            let yaw_pick = rng.jitter(0.12);
            let yaw_place = rng.jitter(0.12);
            // Pick: approach above the apple, descend, close, lift.
            let approach_s = if k == 0 {
                rng.uniform(1.2, 1.6)
            } else {
                rng.uniform(0.6, 0.9)
            };
            t_above[2 * k] = arrive(&mut b, approach_s, above(start, hover), yaw_pick);
            let at = b.go(rng.uniform(0.6, 0.8), start, yaw_pick);
            let t_close = at + rng.uniform(0.05, 0.1);
            let closure = contact_closure(rng);
            let close_s = 0.7 * closure * rng.uniform(0.9, 1.1);
            gripper.push(GripperMove {
                t_s: t_close,
                duration_s: close_s,
                from: 0.0,
                to: closure,
            });
            let t_contact = t_close + close_s;
            b.hold_until(t_contact + rng.uniform(0.12, 0.2));
            b.go(rng.uniform(0.5, 0.7), above(start, hover), yaw_pick);
            // Place: carry above the goal, descend, open, lift.
            t_carry[k] = b.now();
            let carry_s = rng.uniform(1.1, 1.5);
            t_above[2 * k + 1] = arrive(&mut b, carry_s, above(goal, hover), yaw_place);
            let at = b.go(rng.uniform(0.5, 0.7), goal, yaw_place);
            let t_open = at + rng.uniform(0.05, 0.1);
            gripper.push(GripperMove {
                t_s: t_open,
                duration_s: 0.7 * closure * rng.uniform(0.85, 1.0),
                from: closure,
                to: 0.0,
            });
            b.hold_until(t_open + rng.uniform(0.2, 0.3));
            b.go(rng.uniform(0.4, 0.6), above(goal, hover), yaw_place);
            grasps[k] = Some(Grasp {
                t_close_s: t_close,
                t_contact_s: t_contact,
                t_open_s: t_open,
                start_in_base: start,
            });
        }
        let retreat = [
            home[0] + rng.jitter(0.03),
            home[1] + rng.jitter(0.03),
            home[2],
        ];
        b.go(rng.uniform(0.8, 1.1), retreat, rng.jitter(0.08));
        let end = b.now() + rng.uniform(0.3, 0.5);
        b.hold_until(end);

        let [Some(green), Some(red)] = grasps else {
            unreachable!("both picks are planned above")
        };
        let mut wobble = [[0.0; 3]; 2];
        for w in wobble.iter_mut() {
            *w = [
                rng.uniform(0.006, 0.015),
                rng.uniform(0.1, 0.3),
                rng.uniform(0.0, std::f64::consts::TAU),
            ];
        }
        Trajectory {
            waypoints: b.waypoints,
            gripper,
            grasps: [green, red],
            subtask_start_s: [0.0, green.t_close_s, green.t_open_s, red.t_close_s],
            t_above_s: t_above,
            t_carry_start_s: t_carry,
            duration_s: end,
            wobble,
        }
    }

    /// Position and yaw at `t_session_s` (clamped to the first and last rest points).
    fn interp(&self, t_session_s: f64) -> (Vec3, f64) {
        let w = &self.waypoints;
        let i = w.partition_point(|p| p.t_s <= t_session_s);
        if i == 0 {
            return (w[0].tcp_in_base, w[0].yaw_rad);
        }
        if i >= w.len() {
            let last = w[w.len() - 1];
            return (last.tcp_in_base, last.yaw_rad);
        }
        let (a, b) = (w[i - 1], w[i]);
        let s = min_jerk((t_session_s - a.t_s) / (b.t_s - a.t_s));
        let p = [
            a.tcp_in_base[0] + (b.tcp_in_base[0] - a.tcp_in_base[0]) * s,
            a.tcp_in_base[1] + (b.tcp_in_base[1] - a.tcp_in_base[1]) * s,
            a.tcp_in_base[2] + (b.tcp_in_base[2] - a.tcp_in_base[2]) * s,
        ];
        (p, a.yaw_rad + (b.yaw_rad - a.yaw_rad) * s)
    }

    /// TCP position (base, m) and orientation at `t_session_s`. The tool points down: tool z =
    /// -base z, fingers closing along tool y (base y at yaw 0).
    pub fn tcp_at(&self, t_session_s: f64) -> (Vec3, Quat) {
        let (p, yaw) = self.interp(t_session_s);
        let wob = |w: [f64; 3]| w[0] * (std::f64::consts::TAU * w[1] * t_session_s + w[2]).sin();
        let q = Quat::from_rpy([0.0, 0.0, yaw])
            .compose(Quat::from_rotvec([PI + wob(self.wobble[0]), 0.0, 0.0]))
            .compose(Quat::from_rotvec([0.0, wob(self.wobble[1]), 0.0]));
        (p, q.canonical())
    }

    /// Gripper closure in [0, 1] (0 open) at `t_session_s`.
    pub fn gripper_closure_at(&self, t_session_s: f64) -> f64 {
        let mut c = 0.0;
        for m in &self.gripper {
            if t_session_s < m.t_s {
                break;
            }
            let s = min_jerk((t_session_s - m.t_s) / m.duration_s);
            c = m.from + (m.to - m.from) * s;
        }
        c
    }

    /// Centre of an apple (base, m) at `t_session_s`: at rest until the fingers touch it, with
    /// the TCP while held, and where it was let go afterwards.
    pub fn apple_in_base(&self, apple: Apple, t_session_s: f64) -> Vec3 {
        let g = self.grasps[apple as usize];
        if t_session_s < g.t_contact_s {
            g.start_in_base
        } else if t_session_s < g.t_open_s {
            self.tcp_at(t_session_s).0
        } else {
            self.tcp_at(g.t_open_s).0
        }
    }

    /// `(kind, t_session_s)` of every gripper event, in order.
    pub fn events(&self) -> Vec<(&'static str, f64)> {
        self.grasps
            .iter()
            .flat_map(|g| [("grasp", g.t_close_s), ("release", g.t_open_s)])
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use gazeline_base::geometry::norm;

    fn plan() -> (Scene, Trajectory) {
        let mut rng = Rng::new(11);
        let scene = Scene::sample(&mut rng);
        let traj = Trajectory::sample(&scene, &mut rng);
        (scene, traj)
    }

    #[test]
    fn about_fourteen_seconds_and_events_in_order() {
        let (_, traj) = plan();
        assert!(
            (11.5..16.5).contains(&traj.duration_s),
            "{}",
            traj.duration_s
        );
        let ev = traj.events();
        let kinds: Vec<&str> = ev.iter().map(|e| e.0).collect();
        assert_eq!(kinds, ["grasp", "release", "grasp", "release"]);
        assert!(ev.windows(2).all(|w| w[0].1 < w[1].1));
        assert!(traj.subtask_start_s.windows(2).all(|w| w[0] < w[1]));
    }

    #[test]
    fn apples_follow_the_tcp_and_end_swapped() {
        let (scene, traj) = plan();
        let g = traj.grasps[0];
        let mid = 0.5 * (g.t_contact_s + g.t_open_s);
        let d = norm(gazeline_base::geometry::sub(
            traj.apple_in_base(Apple::Green, mid),
            traj.tcp_at(mid).0,
        ));
        assert!(d < 1e-12);
        // The TCP reaches the resting apple exactly, so nothing jumps at contact.
        let at_contact = traj.tcp_at(g.t_contact_s).0;
        assert!(norm(gazeline_base::geometry::sub(at_contact, g.start_in_base)) < 1e-9);
        let end = traj.duration_s;
        let green_end = traj.apple_in_base(Apple::Green, end);
        let red_end = traj.apple_in_base(Apple::Red, end);
        assert!(
            norm(gazeline_base::geometry::sub(
                green_end,
                scene.green_goal_in_base
            )) < 1e-9
        );
        assert!(
            norm(gazeline_base::geometry::sub(
                red_end,
                scene.green_start_in_base
            )) < 1e-9
        );
        // Closed on the apple: raw ~150-160, not 255.
        let raw = (traj.gripper_closure_at(mid) * 255.0).round();
        assert!((140.0..175.0).contains(&raw), "{raw}");
        assert_eq!(traj.gripper_closure_at(end), 0.0);
    }

    #[test]
    fn tool_points_down() {
        let (_, traj) = plan();
        for k in 0..100 {
            let (_, q) = traj.tcp_at(k as f64 * 0.15);
            let z_tool = q.rotate([0.0, 0.0, 1.0]);
            assert!(z_tool[2] < -0.99, "{z_tool:?}");
        }
    }

    /// An operator who misses each approach: the same scene and the same other draws, every
    /// grasp and release still exactly on its spot, and the arm beside the spot just before
    /// (the correction the policy is to learn), by about the SD asked for.
    #[test]
    fn approach_misses_land_beside_the_spot_and_are_corrected() {
        let mut rng = Rng::new(11);
        let scene = Scene::sample(&mut rng);
        let base = Trajectory::sample(&scene, &mut rng.clone());
        let none = Operator::default();
        let same =
            Trajectory::sample_with(&scene, &mut rng.clone(), Some((&none, &mut Rng::new(5))));
        assert_eq!(format!("{base:?}"), format!("{same:?}"));
        let op = Operator {
            approach_miss_sd_m: 0.03,
        };
        let mut offsets = Vec::new();
        for seed in 0..40 {
            let t =
                Trajectory::sample_with(&scene, &mut rng.clone(), Some((&op, &mut Rng::new(seed))));
            for (k, g) in t.grasps.iter().enumerate() {
                let at = t.tcp_at(g.t_contact_s).0;
                assert!(norm(gazeline_base::geometry::sub(at, g.start_in_base)) < 1e-9);
                // Where the first approach ended: the waypoint before the corrected arrival.
                let i = t
                    .waypoints
                    .iter()
                    .position(|w| w.t_s == t.t_above_s[2 * k])
                    .unwrap();
                let (miss, spot) = (t.waypoints[i - 1].tcp_in_base, t.waypoints[i].tcp_in_base);
                assert_eq!(miss[2], spot[2]);
                offsets.push(((miss[0] - spot[0]).powi(2) + (miss[1] - spot[1]).powi(2)).sqrt());
            }
            let green_end = t.apple_in_base(Apple::Green, t.duration_s);
            assert!(
                norm(gazeline_base::geometry::sub(
                    green_end,
                    scene.green_goal_in_base
                )) < 1e-9
            );
        }
        // |offset| of a 2-D normal with SD 3 cm per axis: mean 3.76 cm (sd * sqrt(pi / 2)).
        let mean = offsets.iter().sum::<f64>() / offsets.len() as f64;
        assert!((0.03..0.045).contains(&mean), "{mean}");
        assert!(offsets.iter().all(|o| *o > 0.0));
    }
}
