//! The Replace world as a state machine: TCP pose, gripper closure and the two apples, advanced
//! one control step at a time by an action `a_t = s_{t+1} - s_t` in the dataset's state
//! encoding, and rendered by `synth`'s own renderer.
//!
//! Why a world of its own rather than `synth`'s planner: the planner knows in advance where
//! everything goes; here the apples move only because the gripper closed around them, so a
//! policy that misses the apple, or carries it to the wrong plate, sees the consequence.
//!
//! Rules (also in `docs/sim.md`):
//! - The commanded state `s_t + a_t` is decoded (xyz, roll/pitch/yaw from their cos/sin by
//!   `atan2`, closure clamped to [0, 1]), then limited: TCP speed, tool rotation rate and
//!   gripper rate per step, and the TCP stays inside [`Config::workspace_min_m`] ..
//!   [`Config::workspace_max_m`].
//! - The step is integrated in [`Config::substeps`] linear substeps. An apple is grasped in the
//!   substep where the finger gap closes to the apple's diameter, if its centre is then within
//!   [`Config::grasp_radius_m`] of the TCP (the grasp centre between the finger pads); it is
//!   then held at the TCP and the fingers stop on it (at most [`Config::max_squeeze_m`] in).
//!   Closing with nothing within reach grasps nothing.
//! - A held apple is let go when the finger gap opens past its diameter; it falls straight
//!   down onto the plate under its centre (within the plate's radius) or else onto the table.

use gazeline_base::geometry::{norm, sub, Quat, Vec3};
use gazeline_base::rng::{session_seed, Rng};
use gazeline_synth::render::{DynamicState, EyeRenderer};
use gazeline_synth::scene::{Scene, PLATE_HEIGHT_M, PLATE_NAMES, PLATE_RADIUS_M, TARGET_PLATE};
use gazeline_synth::trajectory::{Trajectory, GRIPPER_STROKE_M};
use serde::Serialize;

use crate::Config;

/// Which apple: the index into [`World::apples`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum AppleId {
    Green = 0,
    Red = 1,
}

impl AppleId {
    pub const BOTH: [AppleId; 2] = [AppleId::Green, AppleId::Red];
}

/// Where an apple is.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum AppleState {
    /// Resting, centre in the base frame (m); `plate` is the plate under it, if any.
    Resting {
        center_in_base: Vec3,
        plate: Option<usize>,
    },
    /// Between the fingers: its centre is the TCP.
    Held,
}

/// A gripper event of one step, for the success bookkeeping.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub enum Event {
    Grasped(AppleId),
    /// Let go; `plate` is where it came to rest (`None`: on the table).
    Released {
        apple: AppleId,
        plate: Option<usize>,
    },
}

/// The world at one instant.
#[derive(Debug, Clone, PartialEq)]
pub struct World {
    pub tcp_in_base: Vec3,
    /// Tool orientation as roll, pitch, yaw (rad; the dataset's convention,
    /// `R = Rz(yaw) Ry(pitch) Rx(roll)`).
    pub rpy_rad: Vec3,
    /// 0 open .. 1 closed (finger gap `GRIPPER_STROKE_M * (1 - closure)`).
    pub closure: f64,
    pub apples: [AppleState; 2],
}

/// One trial's fixed facts: the scene (plates, apples at the start, light, camera) and the
/// session seed that every random choice of the trial derives from.
#[derive(Debug, Clone)]
pub struct Trial {
    pub index: usize,
    pub session_seed: u64,
    pub scene: Scene,
    /// The synthetic operator's plan for this scene: its first pose is the trial's start, and
    /// the scripted policies of the tests replay it.
    pub trajectory: Trajectory,
}

impl Trial {
    /// Trial `index` of a run with `seed`: the scene and plan are drawn exactly as `synth`
    /// draws session `index` of `seed` (the `scene` and `trajectory` streams of
    /// `session_seed(seed, index)`), so trials come from the distribution the models were
    /// trained on, and a run is a function of `(seed, index)` alone.
    pub fn new(seed: u64, index: usize) -> Trial {
        let s = session_seed(seed, index);
        let scene = Scene::sample(&mut Rng::stream(s, "scene"));
        let trajectory = Trajectory::sample(&scene, &mut Rng::stream(s, "trajectory"));
        Trial {
            index,
            session_seed: s,
            scene,
            trajectory,
        }
    }

    /// The world at the start: the operator's home pose, gripper open, apples on their plates.
    pub fn initial_world(&self) -> World {
        let (tcp, q) = self.trajectory.tcp_at(0.0);
        World {
            tcp_in_base: tcp,
            rpy_rad: q.to_rpy(),
            closure: 0.0,
            apples: [
                AppleState::Resting {
                    center_in_base: self.scene.green_start_in_base,
                    plate: Some(self.scene.green_plate),
                },
                AppleState::Resting {
                    center_in_base: self.scene.red_start_in_base,
                    plate: Some(TARGET_PLATE),
                },
            ],
        }
    }

    /// Name of the plate that held the green apple (where the red one must go).
    pub fn green_plate_name(&self) -> &'static str {
        PLATE_NAMES[self.scene.green_plate]
    }

    /// The renderer's noise key of `step` and `eye`: synth's keying of frame `step`, so the
    /// simulator's frames have the same sensor noise as a recorded session's.
    pub fn noise_key(&self, step: u64, eye: u64) -> u64 {
        self.session_seed ^ (step << 1 | eye).wrapping_mul(0x9E37_79B9)
    }
}

/// Encode a pose and closure as the dataset's 10-d state (`docs/session-format.md`): the
/// session crate's encoding, the one the sync writes.
pub use gazeline_session::episode::encode_state;

/// The pose and closure a 10-d state stands for: angles by `atan2(sin, cos)` (so a pair that
/// drifted off the unit circle still gives an angle), closure clamped to [0, 1].
pub fn decode_state(s: &[f32; 10]) -> (Vec3, Vec3, f64) {
    let f = |k: usize| f64::from(s[k]);
    let angle = |k: usize| f(k + 1).atan2(f(k));
    (
        [f(0), f(1), f(2)],
        [angle(3), angle(5), angle(7)],
        f(9).clamp(0.0, 1.0),
    )
}

/// Wrap an angle difference into (-pi, pi].
fn wrap(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    let r = (a + std::f64::consts::PI).rem_euclid(t) - std::f64::consts::PI;
    if r <= -std::f64::consts::PI {
        r + t
    } else {
        r
    }
}

impl World {
    pub fn state(&self) -> [f32; 10] {
        encode_state(self.tcp_in_base, self.rpy_rad, self.closure)
    }

    pub fn base_from_tool(&self) -> Quat {
        Quat::from_rpy(self.rpy_rad)
    }

    /// Centre of an apple now (the TCP while held).
    pub fn apple_in_base(&self, apple: AppleId) -> Vec3 {
        match self.apples[apple as usize] {
            AppleState::Resting { center_in_base, .. } => center_in_base,
            AppleState::Held => self.tcp_in_base,
        }
    }

    pub fn held(&self) -> Option<AppleId> {
        AppleId::BOTH
            .into_iter()
            .find(|a| self.apples[*a as usize] == AppleState::Held)
    }

    /// What the renderer draws.
    pub fn dynamic_state(&self) -> DynamicState {
        DynamicState {
            tcp_in_base: self.tcp_in_base,
            base_from_tool: self.base_from_tool(),
            closure: self.closure,
            green_in_base: self.apple_in_base(AppleId::Green),
            red_in_base: self.apple_in_base(AppleId::Red),
        }
    }

    /// Apply one action (state units, not z-scored) under the rules of the module doc; returns
    /// the gripper events of the step, in order.
    pub fn apply(&mut self, action: &[f32; 10], scene: &Scene, cfg: &Config) -> Vec<Event> {
        let s = self.state();
        let mut target = [0f32; 10];
        for k in 0..10 {
            target[k] = s[k] + action[k];
        }
        let (tcp_cmd, rpy_cmd, mut closure_cmd) = decode_state(&target);
        if let Some(at) = cfg.binary_gripper_at {
            closure_cmd = if closure_cmd >= at { 1.0 } else { 0.0 };
        }
        let dt = 1.0 / f64::from(cfg.fps);

        // Speed limits: scale the translation, clip each angle and the gripper.
        let mut d = sub(tcp_cmd, self.tcp_in_base);
        let dist = norm(d);
        let max_d = cfg.max_tcp_speed_m_s * dt;
        if dist > max_d {
            d = d.map(|x| x * max_d / dist);
        }
        let max_rot = cfg.max_rotation_rad_s * dt;
        let drpy: Vec3 =
            [0, 1, 2].map(|k| wrap(rpy_cmd[k] - self.rpy_rad[k]).clamp(-max_rot, max_rot));
        let max_g = cfg.max_gripper_rate_per_s * dt;
        let dg = (closure_cmd - self.closure).clamp(-max_g, max_g);

        let start_tcp = self.tcp_in_base;
        let start_rpy = self.rpy_rad;
        let start_closure = self.closure;
        let mut events = Vec::new();
        let n = cfg.substeps.max(1);
        for i in 1..=n {
            let f = i as f64 / n as f64;
            let mut tcp = [0.0; 3];
            for k in 0..3 {
                tcp[k] =
                    (start_tcp[k] + f * d[k]).clamp(cfg.workspace_min_m[k], cfg.workspace_max_m[k]);
            }
            self.tcp_in_base = tcp;
            self.rpy_rad = [0, 1, 2].map(|k| wrap(start_rpy[k] + f * drpy[k]));
            let wanted = start_closure + f * dg;
            self.substep_gripper(wanted, scene, cfg, &mut events);
        }
        events
    }

    /// Closure change within one substep: grasp on the closing edge, release on the opening.
    fn substep_gripper(
        &mut self,
        wanted: f64,
        scene: &Scene,
        cfg: &Config,
        events: &mut Vec<Event>,
    ) {
        let r = scene.apple_radius_m;
        let touch = touch_closure(r);
        let squeezed = 1.0 - (2.0 * r - cfg.max_squeeze_m) / GRIPPER_STROKE_M;
        match self.held() {
            Some(apple) => {
                if wanted < touch {
                    let plate = support_plate(scene, self.tcp_in_base);
                    let z = plate.map_or(0.0, |_| PLATE_HEIGHT_M) + r;
                    self.apples[apple as usize] = AppleState::Resting {
                        center_in_base: [self.tcp_in_base[0], self.tcp_in_base[1], z],
                        plate,
                    };
                    events.push(Event::Released { apple, plate });
                    self.closure = wanted;
                } else {
                    // The fingers stop on the apple.
                    self.closure = wanted.min(squeezed);
                }
            }
            None => {
                let crossing = self.closure < touch && wanted >= touch;
                if crossing {
                    let reach = AppleId::BOTH
                        .into_iter()
                        .map(|a| (a, norm(sub(self.apple_in_base(a), self.tcp_in_base))))
                        .filter(|(_, dist)| *dist <= cfg.grasp_radius_m)
                        .min_by(|a, b| a.1.total_cmp(&b.1));
                    if let Some((apple, _)) = reach {
                        self.apples[apple as usize] = AppleState::Held;
                        events.push(Event::Grasped(apple));
                        self.closure = wanted.min(squeezed);
                        return;
                    }
                }
                self.closure = wanted;
            }
        }
    }
}

/// The closure at which the finger gap equals an apple's diameter: closing past it grasps
/// the apple (if within reach) or nothing.
pub fn touch_closure(apple_radius_m: f64) -> f64 {
    1.0 - 2.0 * apple_radius_m / GRIPPER_STROKE_M
}

/// The plate whose disc is under `p` (horizontal distance to its centre within its radius).
pub fn support_plate(scene: &Scene, p: Vec3) -> Option<usize> {
    (0..scene.plates_in_base.len()).find(|&i| {
        let c = scene.plates_in_base[i];
        ((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2)).sqrt() <= PLATE_RADIUS_M
    })
}

/// Both eyes' renderers of a scene (the static layer is traced once per trial).
pub struct Eyes {
    pub left: EyeRenderer,
    pub right: EyeRenderer,
    pub width_px: u32,
    pub height_px: u32,
}

impl Eyes {
    pub fn new(scene: &Scene) -> Eyes {
        let rig = scene.rig;
        let (left, right) = rayon::join(
            || EyeRenderer::new(scene, rig.base_from_camera(0)),
            || EyeRenderer::new(scene, rig.base_from_camera(1)),
        );
        Eyes {
            left,
            right,
            width_px: rig.intrinsics.width_px,
            height_px: rig.intrinsics.height_px,
        }
    }

    /// Left and right frames as packed RGB8, noise keyed by `keys` (see [`Trial::noise_key`]).
    pub fn render(&self, s: &DynamicState, keys: [u64; 2]) -> [Vec<u8>; 2] {
        let (l, r) = rayon::join(
            || self.left.render(s, keys[0]),
            || self.right.render(s, keys[1]),
        );
        [l, r]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn state_round_trip_and_wrap() {
        let s = encode_state([0.5, -0.1, 0.2], [3.1, 0.01, -0.2], 0.3);
        let (p, rpy, c) = decode_state(&s);
        assert!((p[1] + 0.1).abs() < 1e-6 && (rpy[0] - 3.1).abs() < 1e-6 && (c - 0.3).abs() < 1e-6);
        assert!((wrap(3.0 * std::f64::consts::PI) - std::f64::consts::PI).abs() < 1e-12);
        assert!((wrap(-0.5) + 0.5).abs() < 1e-12);
    }
}
