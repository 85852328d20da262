//! A person's look at synthetic frames: a few left frames of synthetic sessions, with the
//! noise-free gaze target (white) and the projected TCP (magenta) marked, as PNG files and a
//! 3x2 grid per session (start left, start right, then the later left frames at 2x scale).
//! With `--session` it also writes the whole session folder, as `gazeline synth` writes it, and
//! says how long that took.
//!
//!     cargo run --release -p gazeline-synth --example look_at_frames -- [OUT] [SEED] [--session]
//!
//! OUT defaults to `/tmp/gazeline_synth_frames`, SEED to 7 (the seed of `sample_logs/`); the
//! sessions are indices 0, 1 and 2 of that seed.

use std::path::PathBuf;

use gazeline_synth::{plan_session, render, write_session, JPEG_QUALITY};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let session = args.iter().any(|a| a == "--session");
    let mut positional = args.iter().filter(|a| !a.starts_with("--"));
    let out = PathBuf::from(
        positional
            .next()
            .map_or("/tmp/gazeline_synth_frames", |s| s.as_str()),
    );
    let seed: u64 = positional.next().map_or(Ok(7), |s| s.parse())?;
    std::fs::create_dir_all(&out)?;
    for index in [0usize, 1, 2] {
        let plan = plan_session(seed, index);
        let traj = plan.trajectory();
        let r = render::EyeRenderer::new(plan.scene(), plan.scene().rig.base_from_camera(0));
        let rr = render::EyeRenderer::new(plan.scene(), plan.scene().rig.base_from_camera(1));
        let times = [
            ("start", 0.0),
            ("green_grasp", traj.grasps[0].t_contact_s + 0.05),
            ("green_carry", traj.t_carry_start_s[0] + 0.6),
            ("red_carry", traj.t_carry_start_s[1] + 0.6),
            ("end", plan.duration_s()),
        ];
        // A 3x2 grid at 2x scale: start left, start right, then the later left frames.
        let mut grid = image::RgbImage::new(3 * 512, 2 * 512);
        let mut cell = 0u32;
        for (name, t) in times {
            for (eye, rend) in [("left", &r), ("right", &rr)] {
                if eye == "right" && name != "start" {
                    continue;
                }
                let raw = rend.render(&plan.dynamic_state_at(t), 3);
                let jpeg = render::encode_jpeg(&raw, 256, 256, JPEG_QUALITY);
                let mut rgb = image::load_from_memory(&jpeg)?.to_rgb8().into_raw();
                // Mark the noise-free gaze (white) and the projected TCP (magenta) on the left.
                if eye == "left" {
                    let mut mark = |p: Option<[f64; 2]>, c: [u8; 3]| {
                        if let Some(p) = p {
                            for d in -3i64..=3 {
                                for (u, v) in [
                                    (p[0] as i64 + d, p[1] as i64),
                                    (p[0] as i64, p[1] as i64 + d),
                                ] {
                                    if (0..256).contains(&u) && (0..256).contains(&v) {
                                        let i = (v as usize * 256 + u as usize) * 3;
                                        rgb[i..i + 3].copy_from_slice(&c);
                                    }
                                }
                            }
                        }
                    };
                    mark(plan.gaze_target_left_px(t), [255, 255, 255]);
                    mark(plan.left_px_of(plan.tcp_at(t).0), [255, 0, 255]);
                }
                let img = image::RgbImage::from_raw(256, 256, rgb).ok_or("a 256x256 frame")?;
                img.save(out.join(format!("s{index}_{name}_{eye}.png")))?;
                let (gx, gy) = ((cell % 3) * 512, (cell / 3) * 512);
                for (x, y, p) in img.enumerate_pixels() {
                    for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                        grid.put_pixel(gx + 2 * x + dx, gy + 2 * y + dy, *p);
                    }
                }
                cell += 1;
            }
        }
        grid.save(out.join(format!("s{index}_grid.png")))?;
        if session {
            let dir = out.join(format!("session_{index}"));
            let t = std::time::Instant::now();
            write_session(&plan, &dir)?;
            eprintln!(
                "{}: one session in {:.2} s",
                dir.display(),
                t.elapsed().as_secs_f64()
            );
        }
    }
    eprintln!("frames written to {}", out.display());
    Ok(())
}
