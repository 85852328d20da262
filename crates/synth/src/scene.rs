//! The static facts of one synthetic Replace session: table, three identical plates, two apples,
//! light, and the stereo camera fixed in the robot base frame.
//!
//! Base frame (UR5): x forward, y left, z up, table top at z = 0. The camera sits above and
//! behind the plates looking forward and down, so the robot's right (-y) is the image's right and
//! the target plate (`plate_right`, most negative y) is on the right of the picture, as in the
//! paper.

use gazeline_base::geometry::{cross, normalize, sub, Isometry, Pinhole, PoseConfig, Quat, Vec3};

use gazeline_base::rng::Rng;

/// Plate names in the order of [`Scene::plates`]; the last one is the target.
pub const PLATE_NAMES: [&str; 3] = ["plate_left", "plate_middle", "plate_right"];
/// Index of the target plate in [`Scene::plates`].
pub const TARGET_PLATE: usize = 2;

/// Plate disc radius and thickness (m): all plates are the same, so once the green apple has
/// left, only memory tells the two source plates apart.
pub const PLATE_RADIUS_M: f64 = 0.075;
pub const PLATE_HEIGHT_M: f64 = 0.012;

/// Stored image size (px) and focal length (px) of each eye.
pub const IMAGE_SIZE_PX: u32 = 256;
pub const FOCAL_PX: f64 = 220.0;

/// A directional light plus ambient term (Lambertian shading).
#[derive(Debug, Clone, Copy)]
pub struct Light {
    /// Unit vector from the scene towards the light, base frame.
    pub to_light_in_base: Vec3,
    pub intensity: f64,
    pub ambient: f64,
}

/// The stereo rig: left eye pose and intrinsics; the right eye is the left one shifted by
/// `baseline_m` along the left camera's +x (the convention of `session.toml`).
#[derive(Debug, Clone, Copy)]
pub struct StereoRig {
    pub intrinsics: Pinhole,
    pub base_from_left_camera: Isometry,
    pub baseline_m: f64,
}

impl StereoRig {
    /// `base_from_camera` of eye 0 (left) or 1 (right).
    pub fn base_from_camera(&self, eye: usize) -> Isometry {
        let mut iso = self.base_from_left_camera;
        if eye == 1 {
            let x_axis = iso.rotation.rotate([1.0, 0.0, 0.0]);
            for (t, x) in iso.translation.iter_mut().zip(x_axis) {
                *t += self.baseline_m * x;
            }
        }
        iso
    }

    pub fn pose_config(&self) -> PoseConfig {
        PoseConfig {
            translation_m: self.base_from_left_camera.translation,
            rotation_xyzw: self.base_from_left_camera.rotation.0,
        }
    }
}

#[derive(Debug, Clone)]
pub struct Scene {
    /// Plate centres on the table (z = 0), in [`PLATE_NAMES`] order.
    pub plates_in_base: [Vec3; 3],
    /// Which source plate (0 or 1) holds the green apple at the start.
    pub green_plate: usize,
    pub apple_radius_m: f64,
    /// Apple centres at the start, base frame.
    pub green_start_in_base: Vec3,
    pub red_start_in_base: Vec3,
    /// Where the operator puts the green apple: on the target plate, next to the red one.
    pub green_goal_in_base: Vec3,
    pub light: Light,
    /// Phase of the table's wood grain, so tables differ between sessions.
    pub table_grain_phase: f64,
    pub rig: StereoRig,
}

impl Scene {
    /// Where a base-frame point lands in the left image (px), if in front of the camera.
    pub fn left_px_of(&self, point_in_base: Vec3) -> Option<[f64; 2]> {
        let camera_from_base = self.rig.base_from_left_camera.inverse();
        self.rig
            .intrinsics
            .project(camera_from_base.transform(point_in_base))
    }

    /// Draw the per-session variation: positions jittered by a few cm, light, camera jitter.
    pub fn sample(rng: &mut Rng) -> Scene {
        let nominal = [[0.50, 0.18, 0.0], [0.50, 0.0, 0.0], [0.50, -0.18, 0.0]];
        let mut plates_in_base = nominal;
        for p in plates_in_base.iter_mut() {
            p[0] += rng.jitter(0.025);
            // Spacing 0.18 m, diameter 0.15 m: +-1.2 cm sideways always leaves a gap.
            p[1] += rng.jitter(0.012);
        }
        let green_plate = rng.below(2) as usize;
        let apple_radius_m = 0.03 + rng.jitter(0.002);
        let apple_z = PLATE_HEIGHT_M + apple_radius_m;
        let g = plates_in_base[green_plate];
        let green_start_in_base = [g[0] + rng.jitter(0.015), g[1] + rng.jitter(0.015), apple_z];
        // Two apples one behind the other (along x) on the target plate, the red one further
        // from the camera: the fingers close along y, so the open gripper clears the neighbour.
        let t = plates_in_base[TARGET_PLATE];
        let half_gap = apple_radius_m + 0.004 + rng.uniform(0.0, 0.004);
        let red_start_in_base = [t[0] + half_gap, t[1] + rng.jitter(0.01), apple_z];
        let green_goal_in_base = [t[0] - half_gap, t[1] + rng.jitter(0.01), apple_z];

        let light = Light {
            // From beyond the table: shadows fall towards the camera, so the gripper at its
            // home pose above the plates never darkens the apples in the first frames.
            to_light_in_base: normalize([rng.uniform(0.3, 0.7), rng.uniform(-0.5, 0.5), 1.0]),
            intensity: rng.uniform(0.65, 0.85),
            ambient: rng.uniform(0.25, 0.35),
        };

        let eye_in_base = [
            0.15 + rng.jitter(0.01),
            0.0325 + rng.jitter(0.01),
            0.45 + rng.jitter(0.01),
        ];
        let look_at_in_base = [0.50 + rng.jitter(0.01), rng.jitter(0.01), 0.0];
        let rotation = look_rotation(sub(look_at_in_base, eye_in_base));
        let rig = StereoRig {
            intrinsics: Pinhole {
                width_px: IMAGE_SIZE_PX,
                height_px: IMAGE_SIZE_PX,
                fx_px: FOCAL_PX,
                fy_px: FOCAL_PX,
                cx_px: IMAGE_SIZE_PX as f64 / 2.0,
                cy_px: IMAGE_SIZE_PX as f64 / 2.0,
            },
            base_from_left_camera: Isometry {
                rotation,
                translation: eye_in_base,
            },
            baseline_m: 0.065,
        };
        Scene {
            plates_in_base,
            green_plate,
            apple_radius_m,
            green_start_in_base,
            red_start_in_base,
            green_goal_in_base,
            light,
            table_grain_phase: rng.uniform(0.0, std::f64::consts::TAU),
            rig,
        }
    }

    /// The source plate that did not hold the green apple.
    pub fn other_source_plate(&self) -> usize {
        1 - self.green_plate
    }

    /// Centre of a plate's top surface (what an operator looks at).
    pub fn plate_top_in_base(&self, plate: usize) -> Vec3 {
        let p = self.plates_in_base[plate];
        [p[0], p[1], PLATE_HEIGHT_M]
    }
}

/// `base_from_camera` rotation of an optical frame (x right, y down, z forward) looking along
/// `forward_in_base` with the base z axis up in the picture.
fn look_rotation(forward_in_base: Vec3) -> Quat {
    let z = normalize(forward_in_base);
    let x = normalize(cross(z, [0.0, 0.0, 1.0]));
    let y = cross(z, x);
    // Columns are the camera axes in base coordinates.
    let m = [[x[0], y[0], z[0]], [x[1], y[1], z[1]], [x[2], y[2], z[2]]];
    Quat::from_matrix(&m)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn target_plate_is_on_the_right_of_the_left_image() {
        let scene = Scene::sample(&mut Rng::new(1));
        let cam_from_base = scene.rig.base_from_left_camera.inverse();
        let u: Vec<f64> = (0..3)
            .map(|i| {
                let p = cam_from_base.transform(scene.plate_top_in_base(i));
                scene.rig.intrinsics.project(p).unwrap()[0]
            })
            .collect();
        assert!(u[0] < u[1] && u[1] < u[2], "{u:?}");
        assert!(u.iter().all(|&x| (10.0..246.0).contains(&x)), "{u:?}");
    }
}
