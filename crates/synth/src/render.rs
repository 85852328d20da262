//! Ray casting of the scene into one eye's 256x256 frame: table, plates, apples and the gripper
//! as simple primitives, Lambertian shading with cast shadows, and mild sensor noise.
//!
//! What never moves (table, plates, their shadows) is traced once per eye and session; each
//! frame then only tests the apples and the gripper, which keeps a session's ~420 frames fast.
//! Pixel `(u, v)` is sampled at its centre `(u + 0.5, v + 0.5)` (pixel origin at the top-left
//! corner, as in `geometry`), so a projected point lands on the pixel that shows it.

use gazeline_base::geometry::{add, dot, mat_vec, normalize, scale, sub, Isometry, Quat, Vec3};

use super::scene::{Scene, PLATE_HEIGHT_M, PLATE_RADIUS_M};
use super::trajectory::GRIPPER_STROKE_M;
use gazeline_base::rng::hash_unit;

pub const GREEN_APPLE_RGB: [f64; 3] = [0.30, 0.62, 0.12];
pub const RED_APPLE_RGB: [f64; 3] = [0.78, 0.09, 0.07];
const PLATE_RGB: [f64; 3] = [0.93, 0.93, 0.90];
const TABLE_RGB: [f64; 3] = [0.62, 0.47, 0.32];
const FINGER_RGB: [f64; 3] = [0.16, 0.16, 0.18];
const PALM_RGB: [f64; 3] = [0.24, 0.24, 0.27];
const WRIST_RGB: [f64; 3] = [0.62, 0.67, 0.74];
/// Peak-to-peak of the uniform per-channel sensor noise, in 8-bit levels (mild: JPEG size).
const NOISE_LEVELS: f64 = 3.0;

/// Gripper geometry in the tool frame (TCP at the origin, +z towards the table, fingers
/// closing along y): finger width (x half), thickness (y), z span; palm; wrist cylinder.
const FINGER_HALF_X_M: f64 = 0.011;
const FINGER_THICK_M: f64 = 0.012;
const FINGER_Z_M: [f64; 2] = [-0.07, 0.018];
const PALM_HALF_M: [f64; 2] = [0.03, GRIPPER_STROKE_M / 2.0 + FINGER_THICK_M + 0.008];
const PALM_Z_M: [f64; 2] = [-0.115, -0.07];
const WRIST_RADIUS_M: f64 = 0.04;
const WRIST_Z_M: [f64; 2] = [-0.55, -0.115];

/// What moves, at one instant.
#[derive(Debug, Clone, Copy)]
pub struct DynamicState {
    pub tcp_in_base: Vec3,
    pub base_from_tool: Quat,
    pub closure: f64,
    pub green_in_base: Vec3,
    pub red_in_base: Vec3,
}

#[derive(Debug, Clone, Copy)]
struct Hit {
    t: f64,
    normal_in_base: Vec3,
    albedo: [f64; 3],
}

/// The static layer of one pixel: depth of the table/plate hit, its colour lit and in shadow.
#[derive(Debug, Clone, Copy)]
struct StaticPixel {
    t: f64,
    point_in_base: Vec3,
    lit: [f64; 3],
    shadowed: [f64; 3],
}

/// One eye's precomputed rays and static layer.
pub struct EyeRenderer {
    origin_in_base: Vec3,
    rays_in_base: Vec<Vec3>,
    statics: Vec<StaticPixel>,
    width: usize,
    height: usize,
    to_light: Vec3,
    intensity: f64,
    ambient: f64,
    apple_radius_m: f64,
    /// Peak-to-peak sensor noise (8-bit levels); [`NOISE_LEVELS`] unless changed.
    pub noise_levels: f64,
}

/// Per-frame gripper pose: `tool_from_base` as a matrix and translation, plus the finger gap.
struct ToolFrame {
    tool_from_base_m: [[f64; 3]; 3],
    base_from_tool: Quat,
    tcp_in_base: Vec3,
    half_gap_m: f64,
}

impl ToolFrame {
    fn new(s: &DynamicState) -> ToolFrame {
        ToolFrame {
            tool_from_base_m: s.base_from_tool.conj().to_matrix(),
            base_from_tool: s.base_from_tool,
            tcp_in_base: s.tcp_in_base,
            half_gap_m: 0.5 * GRIPPER_STROKE_M * (1.0 - s.closure.clamp(0.0, 1.0)),
        }
    }

    /// Nearest gripper hit along a base-frame ray, closer than `t_max`.
    fn hit(&self, o: Vec3, d: Vec3, t_max: f64) -> Option<Hit> {
        let ot = mat_vec(&self.tool_from_base_m, sub(o, self.tcp_in_base));
        let dt = mat_vec(&self.tool_from_base_m, d);
        // Bounding box of the whole gripper first: most rays miss it.
        let r = WRIST_RADIUS_M.max(PALM_HALF_M[1]);
        ray_box(ot, dt, [-r, -r, WRIST_Z_M[0]], [r, r, FINGER_Z_M[1]], t_max)?;
        let mut best: Option<(f64, Vec3, [f64; 3])> = None;
        let mut consider = |h: Option<(f64, Vec3)>, rgb: [f64; 3]| {
            if let Some((t, n)) = h {
                if best.is_none_or(|b| t < b.0) {
                    best = Some((t, n, rgb));
                }
            }
        };
        let g = self.half_gap_m;
        for side in [-1.0, 1.0] {
            let (y0, y1) = if side > 0.0 {
                (g, g + FINGER_THICK_M)
            } else {
                (-g - FINGER_THICK_M, -g)
            };
            consider(
                ray_box(
                    ot,
                    dt,
                    [-FINGER_HALF_X_M, y0, FINGER_Z_M[0]],
                    [FINGER_HALF_X_M, y1, FINGER_Z_M[1]],
                    t_max,
                ),
                FINGER_RGB,
            );
        }
        consider(
            ray_box(
                ot,
                dt,
                [-PALM_HALF_M[0], -PALM_HALF_M[1], PALM_Z_M[0]],
                [PALM_HALF_M[0], PALM_HALF_M[1], PALM_Z_M[1]],
                t_max,
            ),
            PALM_RGB,
        );
        consider(
            ray_cylinder_z(ot, dt, [0.0, 0.0], WRIST_RADIUS_M, WRIST_Z_M, t_max),
            WRIST_RGB,
        );
        best.map(|(t, n_tool, albedo)| Hit {
            t,
            normal_in_base: self.base_from_tool.rotate(n_tool),
            albedo,
        })
    }
}

impl EyeRenderer {
    /// Trace the static layer (table, plates, plate shadows) for eye `base_from_camera`.
    pub fn new(scene: &Scene, base_from_camera: Isometry) -> EyeRenderer {
        let cam = scene.rig.intrinsics;
        let (width, height) = (cam.width_px as usize, cam.height_px as usize);
        let origin = base_from_camera.translation;
        let to_light = scene.light.to_light_in_base;
        let mut rays = Vec::with_capacity(width * height);
        let mut statics = Vec::with_capacity(width * height);
        for v in 0..height {
            for u in 0..width {
                let ray_cam = cam.ray([u as f64 + 0.5, v as f64 + 0.5]);
                let d = base_from_camera.rotation.rotate(ray_cam);
                rays.push(d);
                statics.push(trace_static(scene, origin, d, to_light));
            }
        }
        EyeRenderer {
            origin_in_base: origin,
            rays_in_base: rays,
            statics,
            width,
            height,
            to_light,
            intensity: scene.light.intensity,
            ambient: scene.light.ambient,
            apple_radius_m: scene.apple_radius_m,
            noise_levels: NOISE_LEVELS,
        }
    }

    /// Nearest apple or gripper hit along a ray, closer than `t_max`.
    fn hit_dynamic(
        &self,
        s: &DynamicState,
        tool: &ToolFrame,
        o: Vec3,
        d: Vec3,
        t_max: f64,
    ) -> Option<Hit> {
        let mut best = tool.hit(o, d, t_max);
        for (c, rgb) in [
            (s.green_in_base, GREEN_APPLE_RGB),
            (s.red_in_base, RED_APPLE_RGB),
        ] {
            let lim = best.map_or(t_max, |b| b.t);
            if let Some(t) = ray_sphere(o, d, c, self.apple_radius_m, lim) {
                let p = add(o, scale(d, t));
                best = Some(Hit {
                    t,
                    normal_in_base: normalize(sub(p, c)),
                    albedo: rgb,
                });
            }
        }
        best
    }

    /// Render one frame as packed RGB8; `noise_key` selects this frame's sensor noise.
    pub fn render(&self, s: &DynamicState, noise_key: u64) -> Vec<u8> {
        let tool = ToolFrame::new(s);
        let mut linear: Vec<[f64; 3]> = Vec::with_capacity(self.width * self.height);
        let eps = 1e-6;
        for (d, st) in self.rays_in_base.iter().zip(&self.statics) {
            let colour = match self.hit_dynamic(s, &tool, self.origin_in_base, *d, st.t) {
                Some(h) => {
                    let p = add(self.origin_in_base, scale(*d, h.t));
                    let p_off = add(p, scale(h.normal_in_base, 1e-4));
                    let lambert = dot(h.normal_in_base, self.to_light).max(0.0);
                    let lit = lambert > 0.0
                        && self
                            .hit_dynamic(s, &tool, p_off, self.to_light, f64::INFINITY)
                            .is_none();
                    let k = self.ambient + if lit { self.intensity * lambert } else { 0.0 };
                    h.albedo.map(|a| a * k)
                }
                None if st.t.is_finite() => {
                    let p = add(st.point_in_base, [0.0, 0.0, eps]);
                    if self
                        .hit_dynamic(s, &tool, p, self.to_light, f64::INFINITY)
                        .is_some()
                    {
                        st.shadowed
                    } else {
                        st.lit
                    }
                }
                None => st.lit,
            };
            linear.push(colour);
        }
        let blurred = blur_121(&linear, self.width, self.height);
        let mut rgb = Vec::with_capacity(self.width * self.height * 3);
        for (i, colour) in blurred.iter().enumerate() {
            for (c, value) in colour.iter().enumerate() {
                let n = (hash_unit(noise_key, i as u64, c as u64) - 0.5) * self.noise_levels;
                rgb.push((value * 255.0 + n).round().clamp(0.0, 255.0) as u8);
            }
        }
        rgb
    }
}

/// A separable [1 2 1] / 4 blur (edges clamped): the lens is not perfectly sharp, and soft edges
/// roughly halve the JPEG size of these one-sample-per-pixel frames.
fn blur_121(img: &[[f64; 3]], w: usize, h: usize) -> Vec<[f64; 3]> {
    let mix = |a: [f64; 3], b: [f64; 3], c: [f64; 3]| {
        [0, 1, 2].map(|k| 0.25 * a[k] + 0.5 * b[k] + 0.25 * c[k])
    };
    let mut tmp = vec![[0.0; 3]; w * h];
    for y in 0..h {
        for x in 0..w {
            let row = y * w;
            tmp[row + x] = mix(
                img[row + x.saturating_sub(1)],
                img[row + x],
                img[row + (x + 1).min(w - 1)],
            );
        }
    }
    let mut out = vec![[0.0; 3]; w * h];
    for y in 0..h {
        for x in 0..w {
            out[y * w + x] = mix(
                tmp[y.saturating_sub(1) * w + x],
                tmp[y * w + x],
                tmp[(y + 1).min(h - 1) * w + x],
            );
        }
    }
    out
}

/// Trace the table and the plates; the table carries a mild wood grain.
fn trace_static(scene: &Scene, o: Vec3, d: Vec3, to_light: Vec3) -> StaticPixel {
    let mut best: Option<(f64, Vec3, [f64; 3])> = None;
    if d[2] < -1e-9 {
        let t = -o[2] / d[2];
        let p = add(o, scale(d, t));
        let ph = scene.table_grain_phase;
        let grain = 1.0
            + 0.025 * (38.0 * p[0] + 2.5 * (6.0 * p[1] + ph).sin()).sin()
            + 0.015 * (9.0 * p[1] + 3.0 * p[0] + ph).sin();
        best = Some((t, [0.0, 0.0, 1.0], TABLE_RGB.map(|c| c * grain)));
    }
    for plate in &scene.plates_in_base {
        let lim = best.map_or(f64::INFINITY, |b| b.0);
        if let Some((t, n)) = ray_plate(o, d, *plate, lim) {
            best = Some((t, n, PLATE_RGB));
        }
    }
    let Some((t, n, albedo)) = best else {
        // Above the horizon: a dim wall colour.
        let wall = [0.55, 0.56, 0.58];
        return StaticPixel {
            t: f64::INFINITY,
            point_in_base: o,
            lit: wall,
            shadowed: wall,
        };
    };
    let p = add(o, scale(d, t));
    let p_off = add(p, scale(n, 1e-6));
    let lambert = dot(n, to_light).max(0.0);
    let blocked = scene
        .plates_in_base
        .iter()
        .any(|pl| ray_plate(p_off, to_light, *pl, f64::INFINITY).is_some());
    let k_lit = scene.light.ambient
        + if blocked {
            0.0
        } else {
            scene.light.intensity * lambert
        };
    StaticPixel {
        t,
        point_in_base: p,
        lit: albedo.map(|a| a * k_lit),
        shadowed: albedo.map(|a| a * scene.light.ambient),
    }
}

/// A plate: vertical cylinder on the table, radius [`PLATE_RADIUS_M`], top at [`PLATE_HEIGHT_M`].
fn ray_plate(o: Vec3, d: Vec3, center: Vec3, t_max: f64) -> Option<(f64, Vec3)> {
    ray_cylinder_z(
        sub(o, center),
        d,
        [0.0, 0.0],
        PLATE_RADIUS_M,
        [0.0, PLATE_HEIGHT_M],
        t_max,
    )
}

fn ray_sphere(o: Vec3, d: Vec3, c: Vec3, r: f64, t_max: f64) -> Option<f64> {
    let oc = sub(o, c);
    let b = dot(oc, d);
    let cc = dot(oc, oc) - r * r;
    let disc = b * b - cc;
    if disc < 0.0 {
        return None;
    }
    let t = -b - disc.sqrt();
    (t > 1e-9 && t < t_max).then_some(t)
}

/// Slab test against an axis-aligned box; returns the entry distance and face normal.
fn ray_box(o: Vec3, d: Vec3, lo: Vec3, hi: Vec3, t_max: f64) -> Option<(f64, Vec3)> {
    let mut t_near = f64::NEG_INFINITY;
    let mut t_far = t_max;
    let mut axis = 0;
    for a in 0..3 {
        if d[a].abs() < 1e-15 {
            if o[a] < lo[a] || o[a] > hi[a] {
                return None;
            }
            continue;
        }
        let inv = 1.0 / d[a];
        let (mut t0, mut t1) = ((lo[a] - o[a]) * inv, (hi[a] - o[a]) * inv);
        if t0 > t1 {
            std::mem::swap(&mut t0, &mut t1);
        }
        if t0 > t_near {
            t_near = t0;
            axis = a;
        }
        t_far = t_far.min(t1);
        if t_near > t_far {
            return None;
        }
    }
    if t_near <= 1e-9 {
        return None;
    }
    let mut n = [0.0; 3];
    n[axis] = -d[axis].signum();
    Some((t_near, n))
}

/// A capped cylinder along z with axis at `(axis_xy)`, `z` in `z_range`.
fn ray_cylinder_z(
    o: Vec3,
    d: Vec3,
    axis_xy: [f64; 2],
    r: f64,
    z_range: [f64; 2],
    t_max: f64,
) -> Option<(f64, Vec3)> {
    let mut best: Option<(f64, Vec3)> = None;
    let (ox, oy) = (o[0] - axis_xy[0], o[1] - axis_xy[1]);
    let a = d[0] * d[0] + d[1] * d[1];
    if a > 1e-15 {
        let b = ox * d[0] + oy * d[1];
        let c = ox * ox + oy * oy - r * r;
        let disc = b * b - a * c;
        if disc >= 0.0 {
            let t = (-b - disc.sqrt()) / a;
            let z = o[2] + t * d[2];
            if t > 1e-9 && t < t_max && z >= z_range[0] && z <= z_range[1] {
                best = Some((t, [(ox + t * d[0]) / r, (oy + t * d[1]) / r, 0.0]));
            }
        }
    }
    if d[2].abs() > 1e-15 {
        for (z, nz) in [(z_range[0], -1.0), (z_range[1], 1.0)] {
            let t = (z - o[2]) / d[2];
            if t > 1e-9 && t < best.map_or(t_max, |b| b.0) && d[2] * nz < 0.0 {
                let (x, y) = (ox + t * d[0], oy + t * d[1]);
                if x * x + y * y <= r * r {
                    best = Some((t, [0.0, 0.0, nz]));
                }
            }
        }
    }
    best
}

/// Encode packed RGB8 as a baseline 4:2:0 JPEG (see [`super::jpeg`] for why in-house).
pub fn encode_jpeg(rgb: &[u8], width: u32, height: u32, quality: u8) -> Vec<u8> {
    super::jpeg::encode_rgb420(rgb, width as usize, height as usize, quality)
}
