//! A state-feedback operator: from any world, the action that carries on with the Replace task.
//!
//! Why: the synthetic planner ([`crate::agent::PlannerReplay`]) knows a plan in time, not a
//! rule in state; once a policy has put the arm 2 cm beside the apple or closed the gripper on
//! nothing, the plan's next state is no answer. This operator reads the world (privileged: the
//! apples' true positions, which apple is held) and answers there, which is what DAgger needs
//! to label the states a policy reaches by itself, and what the tests use to check that the
//! task can be recovered from such states.
//!
//! The rule, a function of the world alone (no memory, so any state can be labelled):
//! 1. What to do next: while the green apple is not resting on the target plate, it is the
//!    object (the red one, if held, is put back where it started); then the red apple, until it
//!    rests on the plate that held the green one; then go home.
//! 2. Holding nothing: open a gripper closed past the apple's width (a close on air), or one
//!    closing away from the object; close when within [`Expert::ACT_WITHIN_M`] of its centre;
//!    else go above the object at hover height (lifting straight up first when low and more
//!    than [`Expert::NEAR_M`] away), correct in place when low and near, and descend when
//!    within [`Expert::ON_TARGET_M`] horizontally. A gripper part-closed near the apple keeps
//!    its closure while the arm corrects (a grasp can still succeed from there).
//! 3. Holding: the same moves to the goal, and open when within [`Expert::ACT_WITHIN_M`].
//!
//! Moves are proportional ([`Expert::GAIN`] of the remaining distance a step) up to
//! [`Expert::MAX_STEP_M`] a step, about the demonstrations' top speed; the gripper moves at the
//! demonstrations' rate. The tool's orientation is left as it is (the grasp rule does not
//! depend on it).

use gazeline_base::geometry::{norm, sub, Vec3};
use gazeline_synth::scene::TARGET_PLATE;
use gazeline_synth::trajectory::GRIPPER_STROKE_M;

use crate::env::{encode_state, touch_closure, AppleId, AppleState, Trial, World};

/// The operator's constants; see the module doc.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Expert {
    /// Hover height above an apple's centre (the demonstrations': 0.11-0.13 m).
    pub hover_m: f64,
}

impl Default for Expert {
    fn default() -> Expert {
        Expert { hover_m: 0.12 }
    }
}

/// Horizontal and vertical distance from `a` to `b`.
fn dh_dz(a: Vec3, b: Vec3) -> (f64, f64) {
    (
        ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt(),
        (b[2] - a[2]).abs(),
    )
}

/// What the operator is doing at a state (also written into the labels' docs and tests).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Open the gripper where the arm is.
    Open,
    /// Move the TCP toward a point.
    Move,
    /// Close the gripper on the object.
    Close,
}

impl Expert {
    /// Fraction of the remaining distance covered in one step.
    pub const GAIN: f64 = 0.6;
    /// Top TCP step (m): 0.35 m/s at 5 Hz, the demonstrations' peak speed.
    pub const MAX_STEP_M: f64 = 0.07;
    /// Horizontal distance within which the TCP descends onto its target.
    pub const ON_TARGET_M: f64 = 0.004;
    /// Vertical distance within which the TCP is at its target's height.
    pub const AT_HEIGHT_M: f64 = 0.004;
    /// Distance (horizontal, and vertical) within which the gripper may close on an apple or
    /// open over a goal: well inside the 2 cm grasp rule, so a closing started here succeeds.
    pub const ACT_WITHIN_M: f64 = 0.008;
    /// A gripper already closing near the apple keeps its closure while the arm corrects,
    /// within this horizontal distance and [`Expert::KEEP_CLOSING_DZ_M`] of height.
    pub const KEEP_CLOSING_DH_M: f64 = 0.02;
    pub const KEEP_CLOSING_DZ_M: f64 = 0.04;
    /// Horizontal distance within which a low TCP corrects in place instead of lifting first.
    pub const NEAR_M: f64 = 0.03;
    /// Gripper closure change per step (the demonstrations close 0.6 in about 0.4 s).
    pub const GRIPPER_STEP: f64 = 0.3;

    /// The object and where it goes: `(apple, goal centre)`; `None` when the task is done.
    fn job(world: &World, trial: &Trial) -> Option<(AppleId, Vec3)> {
        let scene = &trial.scene;
        let on = |a: AppleId, plate: usize| matches!(world.apples[a as usize], AppleState::Resting { plate: Some(p), .. } if p == plate);
        if !on(AppleId::Green, TARGET_PLATE) {
            if world.held() == Some(AppleId::Red) {
                return Some((AppleId::Red, scene.red_start_in_base));
            }
            return Some((AppleId::Green, scene.green_goal_in_base));
        }
        if !on(AppleId::Red, scene.green_plate) {
            return Some((AppleId::Red, scene.green_start_in_base));
        }
        None
    }

    /// The closure at which the fingers would stop on an apple (the demonstrations' squeeze).
    fn grip_closure(trial: &Trial) -> f64 {
        1.0 - (2.0 * trial.scene.apple_radius_m - 0.004) / GRIPPER_STROKE_M
    }

    /// Where the TCP should head for `target` (an apple's or a goal's centre): the move rule of
    /// the module doc; `None` when it is on the target.
    fn waypoint(&self, tcp: Vec3, target: Vec3) -> Option<Vec3> {
        let (dh, dz) = dh_dz(tcp, target);
        let hover_z = target[2] + self.hover_m;
        let low = tcp[2] < hover_z - 0.02;
        if dh <= Self::ON_TARGET_M {
            if dz <= Self::AT_HEIGHT_M {
                return None;
            }
            return Some(target);
        }
        if low && dh > Self::NEAR_M {
            return Some([tcp[0], tcp[1], hover_z]);
        }
        if low {
            // Near and low (a grasp that missed by a little): slide over at this height, but
            // never below the target.
            return Some([target[0], target[1], tcp[2].max(target[2])]);
        }
        Some([target[0], target[1], hover_z])
    }

    /// The phase and the commanded TCP point and closure at `world`.
    pub fn plan(&self, world: &World, trial: &Trial) -> (Phase, Vec3, f64) {
        let tcp = world.tcp_in_base;
        let c = world.closure;
        let Some((apple, goal)) = Self::job(world, trial) else {
            let (home, _) = trial.trajectory.tcp_at(0.0);
            if c > 0.01 {
                return (Phase::Open, tcp, 0.0);
            }
            let lifted = [tcp[0], tcp[1], tcp[2].max(home[2])];
            let to = if tcp[2] < home[2] - 0.02 {
                lifted
            } else {
                home
            };
            return (Phase::Move, to, 0.0);
        };
        let within = |p: Vec3| {
            let (h, z) = dh_dz(tcp, p);
            h <= Self::ACT_WITHIN_M && z <= Self::ACT_WITHIN_M
        };
        match world.held() {
            Some(held) if held == apple => match self.waypoint(tcp, goal) {
                _ if within(goal) => (Phase::Open, tcp, 0.0),
                Some(p) => (Phase::Move, p, c),
                None => (Phase::Open, tcp, 0.0),
            },
            // Holding the other apple (only the red one before the green is done, handled in
            // `job`): unreachable by construction, so put it down where it is.
            Some(_) => (Phase::Open, tcp, 0.0),
            None => {
                let object = world.apple_in_base(apple);
                let (h, z) = dh_dz(tcp, object);
                if c >= touch_closure(trial.scene.apple_radius_m) {
                    // Closed past the apple's width with nothing in hand: open, then retry.
                    return (Phase::Open, tcp, 0.0);
                }
                if within(object) {
                    // On the apple with the fingers still open enough to close around it.
                    return (Phase::Close, tcp, Self::grip_closure(trial));
                }
                let to = self.waypoint(tcp, object).unwrap_or(object);
                if c > 0.01 && !(h <= Self::KEEP_CLOSING_DH_M && z <= Self::KEEP_CLOSING_DZ_M) {
                    // Closing far from the apple: open first.
                    return (Phase::Open, tcp, 0.0);
                }
                // Near with the fingers part-closed: keep them so while the arm corrects.
                (Phase::Move, to, c)
            }
        }
    }

    /// The action `a_t = s_{t+1} - s_t` (state units) the operator takes at `world`. Move
    /// phases carry the closure they want (kept, or 0 to open on the way).
    pub fn action(&self, world: &World, trial: &Trial) -> [f32; 10] {
        let (phase, to, closure) = self.plan(world, trial);
        let tcp = world.tcp_in_base;
        let next_tcp = match phase {
            Phase::Move => {
                let d = sub(to, tcp);
                let dist = norm(d);
                let step = (Self::GAIN * dist).min(Self::MAX_STEP_M);
                if dist > 0.0 {
                    [0, 1, 2].map(|k| tcp[k] + d[k] * step / dist)
                } else {
                    tcp
                }
            }
            Phase::Open | Phase::Close => tcp,
        };
        let c = world.closure;
        let next_c = c + (closure - c).clamp(-Self::GRIPPER_STEP, Self::GRIPPER_STEP);
        let now = world.state();
        let next = encode_state(next_tcp, world.rpy_rad, next_c);
        let mut a = [0f32; 10];
        for k in 0..10 {
            a[k] = next[k] - now[k];
        }
        a
    }
}
