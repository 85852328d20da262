//! Rotations, poses and the pinhole camera. UR poses carry orientation as a rotation vector
//! (axis * angle, rad); we convert once to unit quaternions (w >= 0) and work with those.
//!
//! Frames: `base` is the UR5 base frame (x forward, y left, z up; the table top is z = 0 in the
//! synthetic scene); `camera` is the optical frame (x right, y down, z forward); `image` pixels
//! have their origin at the top-left corner of the top-left pixel.

use serde::{Deserialize, Serialize};

pub type Vec3 = [f64; 3];

/// Unit quaternion `[x, y, z, w]` (ROS / Hamilton order).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Quat(pub [f64; 4]);

impl Quat {
    pub const IDENTITY: Quat = Quat([0.0, 0.0, 0.0, 1.0]);

    /// From a rotation vector (axis * angle). Angles below 1e-12 rad give the identity.
    pub fn from_rotvec(r: Vec3) -> Quat {
        let theta = norm(r);
        if theta < 1e-12 {
            return Quat([r[0] * 0.5, r[1] * 0.5, r[2] * 0.5, 1.0]).normalized();
        }
        let s = (theta * 0.5).sin() / theta;
        Quat([r[0] * s, r[1] * s, r[2] * s, (theta * 0.5).cos()]).canonical()
    }

    /// Back to a rotation vector with angle in [0, pi].
    pub fn to_rotvec(self) -> Vec3 {
        let q = self.canonical().0;
        let v = [q[0], q[1], q[2]];
        let s = norm(v);
        if s < 1e-12 {
            return [2.0 * v[0], 2.0 * v[1], 2.0 * v[2]];
        }
        let theta = 2.0 * s.atan2(q[3]);
        [v[0] / s * theta, v[1] / s * theta, v[2] / s * theta]
    }

    pub fn normalized(self) -> Quat {
        let q = self.0;
        let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
        Quat([q[0] / n, q[1] / n, q[2] / n, q[3] / n])
    }

    /// Same rotation with w >= 0 (q and -q are one rotation).
    pub fn canonical(self) -> Quat {
        let q = self.normalized().0;
        if q[3] < 0.0 {
            Quat([-q[0], -q[1], -q[2], -q[3]])
        } else {
            Quat(q)
        }
    }

    /// The Hamilton product `self * o` (apply `o` first, then `self`).
    pub fn compose(self, o: Quat) -> Quat {
        let [x1, y1, z1, w1] = self.0;
        let [x2, y2, z2, w2] = o.0;
        Quat([
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        ])
    }

    pub fn conj(self) -> Quat {
        let q = self.0;
        Quat([-q[0], -q[1], -q[2], q[3]])
    }

    pub fn rotate(self, v: Vec3) -> Vec3 {
        let m = self.to_matrix();
        mat_vec(&m, v)
    }

    pub fn to_matrix(self) -> [[f64; 3]; 3] {
        let [x, y, z, w] = self.normalized().0;
        [
            [
                1.0 - 2.0 * (y * y + z * z),
                2.0 * (x * y - z * w),
                2.0 * (x * z + y * w),
            ],
            [
                2.0 * (x * y + z * w),
                1.0 - 2.0 * (x * x + z * z),
                2.0 * (y * z - x * w),
            ],
            [
                2.0 * (x * z - y * w),
                2.0 * (y * z + x * w),
                1.0 - 2.0 * (x * x + y * y),
            ],
        ]
    }

    pub fn from_matrix(m: &[[f64; 3]; 3]) -> Quat {
        let tr = m[0][0] + m[1][1] + m[2][2];
        let q = if tr > 0.0 {
            let s = (tr + 1.0).sqrt() * 2.0;
            [
                (m[2][1] - m[1][2]) / s,
                (m[0][2] - m[2][0]) / s,
                (m[1][0] - m[0][1]) / s,
                0.25 * s,
            ]
        } else if m[0][0] > m[1][1] && m[0][0] > m[2][2] {
            let s = (1.0 + m[0][0] - m[1][1] - m[2][2]).sqrt() * 2.0;
            [
                0.25 * s,
                (m[0][1] + m[1][0]) / s,
                (m[0][2] + m[2][0]) / s,
                (m[2][1] - m[1][2]) / s,
            ]
        } else if m[1][1] > m[2][2] {
            let s = (1.0 + m[1][1] - m[0][0] - m[2][2]).sqrt() * 2.0;
            [
                (m[0][1] + m[1][0]) / s,
                0.25 * s,
                (m[1][2] + m[2][1]) / s,
                (m[0][2] - m[2][0]) / s,
            ]
        } else {
            let s = (1.0 + m[2][2] - m[0][0] - m[1][1]).sqrt() * 2.0;
            [
                (m[0][2] + m[2][0]) / s,
                (m[1][2] + m[2][1]) / s,
                0.25 * s,
                (m[1][0] - m[0][1]) / s,
            ]
        };
        Quat(q).canonical()
    }

    /// Spherical linear interpolation along the shorter arc.
    pub fn slerp(self, o: Quat, t: f64) -> Quat {
        let a = self.normalized().0;
        let mut b = o.normalized().0;
        let mut dot = a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3];
        if dot < 0.0 {
            b = [-b[0], -b[1], -b[2], -b[3]];
            dot = -dot;
        }
        if dot > 0.9995 {
            let q = [
                a[0] + t * (b[0] - a[0]),
                a[1] + t * (b[1] - a[1]),
                a[2] + t * (b[2] - a[2]),
                a[3] + t * (b[3] - a[3]),
            ];
            return Quat(q).normalized();
        }
        let theta0 = dot.acos();
        let theta = theta0 * t;
        let s0 = (theta0 - theta).sin() / theta0.sin();
        let s1 = theta.sin() / theta0.sin();
        Quat([
            s0 * a[0] + s1 * b[0],
            s0 * a[1] + s1 * b[1],
            s0 * a[2] + s1 * b[2],
            s0 * a[3] + s1 * b[3],
        ])
        .normalized()
    }

    /// Roll, pitch, yaw (rad) in the convention written to `dataset.json`:
    /// `R = Rz(yaw) * Ry(pitch) * Rx(roll)` (intrinsic z-y'-x'', the ROS `RPY` convention).
    ///
    /// At gimbal lock (pitch = +-90 deg) roll and yaw are not separable (only yaw - roll, or
    /// yaw + roll, is defined) and the usual `atan2`s read rounding noise: roll is then 0 and
    /// the whole turn about the vertical is yaw, so the three angles still give this rotation.
    pub fn to_rpy(self) -> Vec3 {
        let m = self.to_matrix();
        let pitch = (-m[2][0]).clamp(-1.0, 1.0).asin();
        // cos(pitch) from the first column; below this, m[2][1], m[2][2], m[1][0] and m[0][0]
        // are rounding noise (~1e-16) against a signal of this size.
        const GIMBAL_LOCK_COS: f64 = 1e-7;
        if m[0][0].hypot(m[1][0]) < GIMBAL_LOCK_COS {
            // With roll = 0: m[0][1] = -sin(yaw), m[1][1] = cos(yaw), for either sign of pitch.
            return [0.0, pitch, (-m[0][1]).atan2(m[1][1])];
        }
        let roll = m[2][1].atan2(m[2][2]);
        let yaw = m[1][0].atan2(m[0][0]);
        [roll, pitch, yaw]
    }

    pub fn from_rpy(rpy: Vec3) -> Quat {
        let (sr, cr) = (rpy[0] * 0.5).sin_cos();
        let (sp, cp) = (rpy[1] * 0.5).sin_cos();
        let (sy, cy) = (rpy[2] * 0.5).sin_cos();
        Quat([
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy,
        ])
        .canonical()
    }
}

/// The Euler convention gazeline writes into `dataset.json` next to the state names.
pub const EULER_CONVENTION: &str =
    "rpy: R = Rz(yaw) * Ry(pitch) * Rx(roll), angles in rad, base frame";

/// A rigid transform `target_from_source`: `p_target = rotation * p_source + translation`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Isometry {
    pub rotation: Quat,
    pub translation: Vec3,
}

impl Isometry {
    pub fn transform(&self, p: Vec3) -> Vec3 {
        add(self.rotation.rotate(p), self.translation)
    }

    pub fn inverse(&self) -> Isometry {
        let r = self.rotation.conj();
        let t = r.rotate(self.translation);
        Isometry {
            rotation: r,
            translation: [-t[0], -t[1], -t[2]],
        }
    }
}

/// A camera pose as written in `session.toml`: `base_from_camera`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseConfig {
    pub translation_m: Vec3,
    /// Unit quaternion `[x, y, z, w]`.
    pub rotation_xyzw: [f64; 4],
}

impl PoseConfig {
    pub fn isometry(&self) -> Isometry {
        Isometry {
            rotation: Quat(self.rotation_xyzw).normalized(),
            translation: self.translation_m,
        }
    }
}

/// Pinhole intrinsics of one eye of the stereo camera, in pixels of the stored frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Pinhole {
    pub width_px: u32,
    pub height_px: u32,
    pub fx_px: f64,
    pub fy_px: f64,
    pub cx_px: f64,
    pub cy_px: f64,
}

impl Pinhole {
    /// `image_from_camera`: a point in the optical frame to pixels; `None` behind the camera.
    pub fn project(&self, p_in_camera: Vec3) -> Option<[f64; 2]> {
        if p_in_camera[2] <= 1e-9 {
            return None;
        }
        Some([
            self.fx_px * p_in_camera[0] / p_in_camera[2] + self.cx_px,
            self.fy_px * p_in_camera[1] / p_in_camera[2] + self.cy_px,
        ])
    }

    /// The unit ray (optical frame) through pixel coordinates `px`.
    pub fn ray(&self, px: [f64; 2]) -> Vec3 {
        normalize([
            (px[0] - self.cx_px) / self.fx_px,
            (px[1] - self.cy_px) / self.fy_px,
            1.0,
        ])
    }
}

pub fn add(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
pub fn sub(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
pub fn scale(a: Vec3, s: f64) -> Vec3 {
    [a[0] * s, a[1] * s, a[2] * s]
}
pub fn dot(a: Vec3, b: Vec3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
pub fn cross(a: Vec3, b: Vec3) -> Vec3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
pub fn norm(a: Vec3) -> f64 {
    dot(a, a).sqrt()
}
pub fn normalize(a: Vec3) -> Vec3 {
    let n = norm(a);
    if n == 0.0 {
        a
    } else {
        scale(a, 1.0 / n)
    }
}
pub fn mat_vec(m: &[[f64; 3]; 3], v: Vec3) -> Vec3 {
    [dot(m[0], v), dot(m[1], v), dot(m[2], v)]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: &[f64], b: &[f64], tol: f64) -> bool {
        a.iter().zip(b).all(|(x, y)| (x - y).abs() < tol)
    }

    #[test]
    fn rotvec_round_trip_and_equivalent_vectors() {
        let r = [0.3, -1.2, 2.0];
        let back = Quat::from_rotvec(r).to_rotvec();
        assert!(close(&r, &back, 1e-12), "{back:?}");
        // theta and 2*pi - theta with flipped axis are the same orientation (UR pendant vs RTDE).
        let theta = norm(r);
        let alt = scale(normalize(r), -(2.0 * std::f64::consts::PI - theta));
        let qa = Quat::from_rotvec(r).0;
        let qb = Quat::from_rotvec(alt).0;
        assert!(close(&qa, &qb, 1e-12), "{qa:?} vs {qb:?}");
    }

    #[test]
    fn rpy_round_trip_and_gripper_down() {
        let rpy = [0.2, -0.4, 1.1];
        let back = Quat::from_rpy(rpy).to_rpy();
        assert!(close(&rpy, &back, 1e-12));
        // A gripper pointing straight down is a rotation of pi about x: roll = pi.
        let q = Quat::from_rotvec([std::f64::consts::PI, 0.0, 0.0]);
        let down = q.rotate([0.0, 0.0, 1.0]);
        assert!(close(&down, &[0.0, 0.0, -1.0], 1e-12));
        assert!((q.to_rpy()[0].abs() - std::f64::consts::PI).abs() < 1e-9);
    }

    #[test]
    fn rpy_at_gimbal_lock_still_gives_the_rotation() {
        // Pitch +-90 deg with a roll and a yaw: the angles read back may differ (only yaw -
        // roll or yaw + roll is defined there), the rotation they give may not.
        let h = std::f64::consts::FRAC_PI_2;
        for rpy in [
            [0.4, h, 0.0],
            [0.0, h, 0.0],
            [0.3, -h, 0.6],
            [-2.0, h, 1.0],
            [1.0, -h, -3.0],
        ] {
            let q = Quat::from_rpy(rpy);
            let back = Quat::from_rpy(q.to_rpy());
            let dot: f64 = q.0.iter().zip(back.0).map(|(a, b)| a * b).sum();
            assert!(
                (dot.abs() - 1.0).abs() < 1e-12,
                "{rpy:?} -> {:?}",
                q.to_rpy()
            );
        }
    }

    #[test]
    fn slerp_halfway() {
        let a = Quat::IDENTITY;
        let b = Quat::from_rotvec([0.0, 0.0, 1.0]);
        let h = a.slerp(b, 0.5).to_rotvec();
        assert!(close(&h, &[0.0, 0.0, 0.5], 1e-12));
    }

    #[test]
    fn matrix_round_trip() {
        let q = Quat::from_rotvec([2.5, 0.4, -0.9]);
        let q2 = Quat::from_matrix(&q.to_matrix());
        assert!(close(&q.canonical().0, &q2.0, 1e-12));
    }

    #[test]
    fn pinhole_project_and_ray() {
        let cam = Pinhole {
            width_px: 256,
            height_px: 256,
            fx_px: 200.0,
            fy_px: 200.0,
            cx_px: 128.0,
            cy_px: 128.0,
        };
        let p = [0.1, -0.05, 1.0];
        let px = cam.project(p).unwrap();
        assert!(close(&px, &[148.0, 118.0], 1e-12));
        let ray = cam.ray(px);
        assert!(close(&ray, &normalize(p), 1e-12));
        assert!(cam.project([0.0, 0.0, -1.0]).is_none());
    }
}
