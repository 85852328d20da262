//! Forward kinematics of Universal Robots arms, the TCP offset, and finding both from a log.
//!
//! Every UR arm is the same six-joint chain with its own lengths: standard Denavit-Hartenberg,
//! `Rz(theta) Tz(d) Tx(a) Rx(alpha)` per joint, alpha = (pi/2, 0, 0, pi/2, -pi/2, 0), a1 = a4 =
//! a5 = a6 = 0, d2 = d3 = 0, the joint angles (`actual_q`) straight into theta. The chain ends at
//! the tool flange (ROS `tool0`); the controller's TCP is the flange times the TCP offset set on
//! the teach pendant (translation + rotation vector, in the flange frame). These are the
//! nominal tables Universal Robots publishes; a real arm's controller uses its factory
//! calibration, so its `actual_TCP_pose` differs from nominal kinematics by up to a few mm.

use serde::{Deserialize, Serialize};

use crate::geometry::{add, norm, sub, Quat, Vec3};

/// A Universal Robots arm model (CB3 and e-Series, and the UR20/UR30).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum UrModel {
    Ur3,
    #[default]
    Ur5,
    Ur10,
    Ur3e,
    Ur5e,
    Ur10e,
    Ur16e,
    Ur20,
    Ur30,
}

/// `(d1, a2, a3, d4, d5, d6)` in metres, from Universal Robots' DH table (the same values as
/// the ROS description's `default_kinematics.yaml` of each model).
const DH: [(UrModel, [f64; 6]); 9] = [
    (
        UrModel::Ur3,
        [0.1519, -0.24365, -0.21325, 0.11235, 0.08535, 0.0819],
    ),
    (
        UrModel::Ur5,
        [0.089159, -0.425, -0.39225, 0.10915, 0.09465, 0.0823],
    ),
    (
        UrModel::Ur10,
        [0.1273, -0.612, -0.5723, 0.163941, 0.1157, 0.0922],
    ),
    (
        UrModel::Ur3e,
        [0.15185, -0.24355, -0.2132, 0.13105, 0.08535, 0.0921],
    ),
    (
        UrModel::Ur5e,
        [0.1625, -0.425, -0.3922, 0.1333, 0.0997, 0.0996],
    ),
    (
        UrModel::Ur10e,
        [0.1807, -0.6127, -0.57155, 0.17415, 0.11985, 0.11655],
    ),
    (
        UrModel::Ur16e,
        [0.1807, -0.4784, -0.36, 0.17415, 0.11985, 0.11655],
    ),
    (
        UrModel::Ur20,
        [0.2363, -0.8620, -0.7287, 0.2010, 0.1593, 0.1543],
    ),
    (
        UrModel::Ur30,
        [0.2363, -0.6370, -0.5037, 0.2010, 0.1593, 0.1543],
    ),
];

const ALPHA_RAD: [f64; 6] = [
    std::f64::consts::FRAC_PI_2,
    0.0,
    0.0,
    std::f64::consts::FRAC_PI_2,
    -std::f64::consts::FRAC_PI_2,
    0.0,
];

impl UrModel {
    pub const ALL: [UrModel; 9] = [
        UrModel::Ur3,
        UrModel::Ur5,
        UrModel::Ur10,
        UrModel::Ur3e,
        UrModel::Ur5e,
        UrModel::Ur10e,
        UrModel::Ur16e,
        UrModel::Ur20,
        UrModel::Ur30,
    ];

    /// The name in `session.toml` (`ur5e`).
    pub fn as_str(self) -> &'static str {
        match self {
            UrModel::Ur3 => "ur3",
            UrModel::Ur5 => "ur5",
            UrModel::Ur10 => "ur10",
            UrModel::Ur3e => "ur3e",
            UrModel::Ur5e => "ur5e",
            UrModel::Ur10e => "ur10e",
            UrModel::Ur16e => "ur16e",
            UrModel::Ur20 => "ur20",
            UrModel::Ur30 => "ur30",
        }
    }

    /// DH `d` and `a` of joints 1..6 (m).
    pub fn dh(self) -> ([f64; 6], [f64; 6]) {
        let t = DH.iter().find(|(m, _)| *m == self).map(|(_, t)| *t);
        let [d1, a2, a3, d4, d5, d6] = t.expect("every model has a table");
        ([d1, 0.0, 0.0, d4, d5, d6], [0.0, a2, a3, 0.0, 0.0, 0.0])
    }

    /// The tool flange in the base frame (`(position_m, base_from_flange)`) for joint angles
    /// `q_rad`.
    pub fn flange(self, q_rad: [f64; 6]) -> (Vec3, Quat) {
        let (d, a) = self.dh();
        let mut r = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        let mut p = [0.0; 3];
        for i in 0..6 {
            let (st, ct) = q_rad[i].sin_cos();
            let (sa, ca) = ALPHA_RAD[i].sin_cos();
            let ri = [
                [ct, -st * ca, st * sa],
                [st, ct * ca, -ct * sa],
                [0.0, sa, ca],
            ];
            p = add(
                p,
                crate::geometry::mat_vec(&r, [a[i] * ct, a[i] * st, d[i]]),
            );
            let mut next = [[0.0; 3]; 3];
            for (row, out) in r.iter().zip(next.iter_mut()) {
                for (j, o) in out.iter_mut().enumerate() {
                    *o = row[0] * ri[0][j] + row[1] * ri[1][j] + row[2] * ri[2][j];
                }
            }
            r = next;
        }
        (p, Quat::from_matrix(&r).canonical())
    }
}

/// The TCP in the flange frame, as the teach pendant and RTDE's `tcp_offset` give it: a
/// translation (m) and a rotation vector (rad).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct TcpOffset(pub [f64; 6]);

impl TcpOffset {
    pub fn is_zero(&self) -> bool {
        self.0.iter().all(|v| *v == 0.0)
    }

    /// `T_base_tcp = T_base_flange * T_flange_tcp`.
    pub fn apply(&self, flange: (Vec3, Quat)) -> (Vec3, Quat) {
        let (p, q) = flange;
        let t = [self.0[0], self.0[1], self.0[2]];
        let r = Quat::from_rotvec([self.0[3], self.0[4], self.0[5]]);
        (add(p, q.rotate(t)), q.compose(r).canonical())
    }
}

/// The tool flange in the UR5 base frame (the frame of RTDE `actual_TCP_pose` with a zero TCP
/// offset) from the six joint angles (rad): [`UrModel::Ur5`]'s chain. Returns
/// `(tcp_in_base_m, base_from_tcp)`.
pub fn ur5_forward_kinematics(q_rad: [f64; 6]) -> (Vec3, Quat) {
    UrModel::Ur5.flange(q_rad)
}

/// The TCP in the base frame (the frame of RTDE `actual_TCP_pose`) of `model` with `offset`.
pub fn forward_kinematics(model: UrModel, offset: &TcpOffset, q_rad: [f64; 6]) -> (Vec3, Quat) {
    offset.apply(model.flange(q_rad))
}

/// The angle (rad) of the rotation between two orientations.
pub fn angle_between(a: Quat, b: Quat) -> f64 {
    let d = a.conj().compose(b).canonical();
    2.0 * norm([d.0[0], d.0[1], d.0[2]]).atan2(d.0[3].abs())
}

/// How one arm model and TCP offset explain a log's joints and TCP poses.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ArmFit {
    pub model: UrModel,
    /// The least-squares TCP offset for this model.
    pub offset: TcpOffset,
    pub rows: usize,
    pub rms_position_error_m: f64,
    pub max_position_error_m: f64,
    pub max_rotation_error_rad: f64,
}

/// Fits every UR model to `rows` of (joints rad, `actual_TCP_pose` = xyz m + rotation vector)
/// and returns the fits, best (smallest RMS position residual) first; empty without rows.
///
/// For a model, the TCP offset that best explains the rows has a closed form: with the flange
/// at `(p_i, R_i)` and the logged TCP at `(m_i, M_i)`, the translation minimising
/// `sum |p_i + R_i t - m_i|^2` is `t = mean R_i^T (m_i - p_i)` (each `R_i` is a rotation), and the
/// rotation is the normalized mean of the quaternions `R_i^T M_i` (sign-aligned), the chordal
/// mean, exact when the rows agree.
pub fn fit_arm(rows: &[([f64; 6], [f64; 6])]) -> Vec<ArmFit> {
    if rows.is_empty() {
        return Vec::new();
    }
    let mut fits: Vec<ArmFit> = UrModel::ALL
        .iter()
        .map(|&model| {
            let flanges: Vec<(Vec3, Quat)> = rows.iter().map(|(q, _)| model.flange(*q)).collect();
            let n = rows.len() as f64;
            let mut t = [0.0; 3];
            let mut qsum = [0.0; 4];
            let mut first: Option<Quat> = None;
            for ((p, r), (_, pose)) in flanges.iter().zip(rows) {
                let m = [pose[0], pose[1], pose[2]];
                let local = r.conj().rotate(sub(m, *p));
                t = add(t, local);
                let rel = r
                    .conj()
                    .compose(Quat::from_rotvec([pose[3], pose[4], pose[5]]));
                let f = *first.get_or_insert(rel);
                let sign = if (0..4).map(|k| f.0[k] * rel.0[k]).sum::<f64>() < 0.0 {
                    -1.0
                } else {
                    1.0
                };
                for k in 0..4 {
                    qsum[k] += sign * rel.0[k];
                }
            }
            let t = [t[0] / n, t[1] / n, t[2] / n];
            let rot = Quat(qsum).normalized().canonical().to_rotvec();
            let offset = TcpOffset([t[0], t[1], t[2], rot[0], rot[1], rot[2]]);
            let (mut sq, mut max_p, mut max_r) = (0.0, 0.0f64, 0.0f64);
            for (flange, (_, pose)) in flanges.iter().zip(rows) {
                let (p, q) = offset.apply(*flange);
                let e = norm(sub(p, [pose[0], pose[1], pose[2]]));
                sq += e * e;
                max_p = max_p.max(e);
                let logged = Quat::from_rotvec([pose[3], pose[4], pose[5]]);
                max_r = max_r.max(angle_between(q, logged));
            }
            ArmFit {
                model,
                offset,
                rows: rows.len(),
                rms_position_error_m: (sq / n).sqrt(),
                max_position_error_m: max_p,
                max_rotation_error_rad: max_r,
            }
        })
        .collect();
    fits.sort_by(|a, b| a.rms_position_error_m.total_cmp(&b.rms_position_error_m));
    fits
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    fn random_q(rng: &mut Rng) -> [f64; 6] {
        std::array::from_fn(|_| rng.uniform(-3.0, 3.0))
    }

    fn close(a: &[f64], b: &[f64], tol: f64) -> bool {
        a.iter().zip(b).all(|(x, y)| (x - y).abs() < tol)
    }

    #[test]
    fn ur5_zero_pose_is_the_published_one() {
        // All joints at 0: the arm lies straight out along -x; the pendant shows
        // x = -817.25 mm, y = -191.45 mm, z = -5.491 mm (a2 + a3, -(d4 + d6), d1 - d5).
        let (p, q) = ur5_forward_kinematics([0.0; 6]);
        assert!(close(&p, &[-0.81725, -0.19145, -0.005491], 1e-12), "{p:?}");
        // Joint 1 and joint 4/5 twists leave the flange rotated by +pi/2 about base x: tool z
        // points along base -y, tool x along base +x.
        let m = q.to_matrix();
        let expected = [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]];
        for (row, want) in m.iter().zip(&expected) {
            assert!(close(row, want, 1e-12), "{m:?}");
        }
    }

    /// The zero pose with a zero TCP, from the table alone: the flange at (a2 + a3, -(d4 + d6),
    /// d1 - d5), rotated pi/2 about x.
    #[test]
    fn zero_pose_of_every_model_is_the_table() {
        for m in UrModel::ALL {
            let (d, a) = m.dh();
            let (p, q) = m.flange([0.0; 6]);
            let want = [a[1] + a[2], -(d[3] + d[5]), d[0] - d[4]];
            assert!(norm(sub(p, want)) < 1e-12, "{m:?}: {p:?} vs {want:?}");
            let rx = Quat::from_rotvec([std::f64::consts::FRAC_PI_2, 0.0, 0.0]);
            assert!(angle_between(q, rx) < 1e-12, "{m:?}");
        }
        // UR5e: (-0.8172, -0.2329, 0.0628).
        let (p, _) = UrModel::Ur5e.flange([0.0; 6]);
        assert!(norm(sub(p, [-0.8172, -0.2329, 0.0628])) < 1e-9, "{p:?}");
    }

    /// Poses logged by a UR10e with a gripper 17 cm out and tilted: the fit names the UR10e and
    /// that offset, and every other model explains the rows far worse.
    #[test]
    fn fit_recovers_model_and_tcp_offset() {
        let mut rng = Rng::new(9);
        let offset = TcpOffset([0.01, -0.02, 0.17, 0.0, 0.0, 0.4]);
        let rows: Vec<([f64; 6], [f64; 6])> = (0..60)
            .map(|_| {
                let q = random_q(&mut rng);
                let (p, r) = forward_kinematics(UrModel::Ur10e, &offset, q);
                let v = r.to_rotvec();
                (q, [p[0], p[1], p[2], v[0], v[1], v[2]])
            })
            .collect();
        let fits = fit_arm(&rows);
        let best = fits[0];
        assert_eq!(best.model, UrModel::Ur10e);
        for k in 0..6 {
            assert!(
                (best.offset.0[k] - offset.0[k]).abs() < 1e-9,
                "{:?}",
                best.offset
            );
        }
        assert!(best.max_position_error_m < 1e-9 && best.max_rotation_error_rad < 1e-9);
        assert!(fits[1].rms_position_error_m > 0.01, "{:?}", fits[1]);
        assert!(fit_arm(&[]).is_empty());
    }
}
