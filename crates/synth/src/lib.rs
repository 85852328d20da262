//! Synthetic Replace-task sessions in the real device formats (`gazeline synth`).
//!
//! Why: every later stage (readers, sync, segmentation, metrics) needs sessions whose truth is
//! known exactly. [`plan_session`] decides everything about a session as pure data (scene, TCP
//! path, gripper, gaze, device clocks, every device timestamp); [`write_session`] turns a plan
//! into the folder a real rig would leave behind:
//!
//! ```text
//! session.toml            SessionConfig (format_version 1, task "replace"), exact clock maps
//! annotations.toml        scene facts + ground_truth (events, subtask starts, rates, plates)
//! camera/left/000000.jpg  256x256 JPEG per eye; dropped frames leave a gap in the index
//! camera/right/000000.jpg
//! camera/timestamps.csv   frame_index,t_left_s,t_right_s  (host Unix s, 6 decimals, \n)
//! gaze/gazedata.gz        Tobii Pro Glasses 3 JSON lines, gzip
//! robot/robot_data.csv    UR RTDE record.py CSV (space separated, repr floats, \r\n or \r\r\n)
//! ```
//!
//! Everything is a function of `(seed, index)` (see `gazeline_base::rng`), so the same call writes the same
//! bytes forever and adding sessions to a run never changes the earlier ones.

pub mod formats;
pub mod gaze;
pub mod jpeg;
pub mod lsl;
pub mod plan;
pub mod render;
pub mod scene;
pub mod sync_ttl;
pub mod trajectory;

use std::io::Write;
use std::path::{Path, PathBuf};

use rayon::prelude::*;

use gazeline_base::error::{Error, IoContext, Result};
use gazeline_base::fsutil::{write_atomic, write_bytes_atomic};
use gazeline_session::{ANNOTATIONS_FILE, SESSION_FILE};

pub use plan::{plan_session, plan_session_with, FrameTiming, SessionPlan};
pub use trajectory::{Operator, SUBTASKS};

/// JPEG quality of the stored frames (IJG scale): 62 keeps a 14 s session near 2.4 MB, of which
/// ~0.5 MB is the robot CSV (~4.6 KB per 4:2:0 frame, two eyes at 15 fps).
pub const JPEG_QUALITY: u8 = 62;

/// Write `sessions` sessions `out/replace_s{seed}_{index:04}` in parallel; returns their folders
/// in index order.
pub fn generate(out: &Path, sessions: usize, seed: u64) -> Result<Vec<PathBuf>> {
    generate_with(out, sessions, seed, &Operator::default())
}

/// [`generate`] with the given [`Operator`].
pub fn generate_with(
    out: &Path,
    sessions: usize,
    seed: u64,
    operator: &Operator,
) -> Result<Vec<PathBuf>> {
    generate_rig(out, sessions, seed, operator, Rig::default())
}

/// How the synthetic rig records beyond the default device files.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Rig {
    /// The TTL sync line of [`sync_ttl`].
    pub sync_ttl: bool,
    /// Gaze, robot and frame times through Lab Streaming Layer into one XDF file ([`lsl`])
    /// instead of the device files.
    pub lsl: bool,
}

/// [`generate_with`], recorded as `rig` says.
pub fn generate_rig(
    out: &Path,
    sessions: usize,
    seed: u64,
    operator: &Operator,
    rig: Rig,
) -> Result<Vec<PathBuf>> {
    if rig.sync_ttl && rig.lsl {
        return Err(Error::Usage(
            "--sync-ttl and --lsl do not combine: an LSL recording carries its own clock offsets"
                .into(),
        ));
    }
    std::fs::create_dir_all(out).at(out)?;
    (0..sessions)
        .into_par_iter()
        .map(|index| {
            let plan = plan_session_with(seed, index, operator);
            let dir = out.join(plan.session_id());
            write_session_with(&plan, &dir, rig)?;
            tracing::debug!(session = %plan.session_id(), "wrote synthetic session");
            Ok(dir)
        })
        .collect()
}

/// Write one planned session into `dir` (created if needed). Frames left over from an earlier
/// run in the same folder are removed; `session.toml` is written last, so a folder that has it
/// is complete.
pub fn write_session(plan: &SessionPlan, dir: &Path) -> Result<()> {
    write_session_with(plan, dir, Rig::default())
}

/// [`write_session`], recorded as `rig` says.
pub fn write_session_with(plan: &SessionPlan, dir: &Path, rig: Rig) -> Result<()> {
    let left_dir = dir.join(plan::LEFT_DIR);
    let right_dir = dir.join(plan::RIGHT_DIR);
    for d in [&left_dir, &right_dir] {
        std::fs::create_dir_all(d).at(d)?;
    }
    write_frames(plan, &left_dir, &right_dir)?;
    if rig.lsl {
        let mut config = plan.config();
        lsl::write(plan, &plan.robot_rows(), dir, &mut config)?;
        write_bytes_atomic(
            &dir.join(ANNOTATIONS_FILE),
            plan.annotations().to_toml().as_bytes(),
        )?;
        return write_bytes_atomic(&dir.join(SESSION_FILE), config.to_toml().as_bytes());
    }
    let sync_ttl = rig.sync_ttl;
    write_timestamps(plan, &dir.join(plan::TIMESTAMPS_CSV))?;
    write_gaze(plan, &dir.join(plan::GAZE_FILE))?;
    let rows = plan.robot_rows();
    let line = sync_ttl.then(|| sync_ttl::SyncLine::of(plan, rows.len()));
    write_robot(plan, &rows, line.as_ref(), &dir.join(plan::ROBOT_FILE))?;
    if let Some(line) = &line {
        sync_ttl::write_events(plan, &rows, line, dir)?;
    }
    write_bytes_atomic(
        &dir.join(ANNOTATIONS_FILE),
        plan.annotations().to_toml().as_bytes(),
    )?;
    write_bytes_atomic(&dir.join(SESSION_FILE), plan.config().to_toml().as_bytes())?;
    Ok(())
}

/// The frame file name of `frame_index`.
pub fn frame_file_name(frame_index: u64) -> String {
    format!("{frame_index:06}.jpg")
}

fn write_frames(plan: &SessionPlan, left_dir: &Path, right_dir: &Path) -> Result<()> {
    let rig = plan.scene.rig;
    let (left, right) = rayon::join(
        || render::EyeRenderer::new(&plan.scene, rig.base_from_camera(0)),
        || render::EyeRenderer::new(&plan.scene, rig.base_from_camera(1)),
    );
    let (w, h) = (rig.intrinsics.width_px, rig.intrinsics.height_px);
    plan.frames().par_iter().try_for_each(|f| {
        for (eye, renderer, t, dir) in [
            (0u64, &left, f.t_left_session_s, left_dir),
            (1u64, &right, f.t_right_session_s, right_dir),
        ] {
            let key = plan.session_seed() ^ (f.frame_index << 1 | eye).wrapping_mul(0x9E37_79B9);
            let rgb = renderer.render(&plan.dynamic_state_at(t), key);
            let path = dir.join(frame_file_name(f.frame_index));
            let jpeg = render::encode_jpeg(&rgb, w, h, JPEG_QUALITY);
            write_bytes_atomic(&path, &jpeg)?;
        }
        Ok::<(), Error>(())
    })?;
    // Stale frames from an earlier, longer run would look like frames of this session.
    let keep: std::collections::BTreeSet<String> = plan
        .frames()
        .iter()
        .map(|f| frame_file_name(f.frame_index))
        .collect();
    for d in [left_dir, right_dir] {
        for entry in std::fs::read_dir(d).at(d)? {
            let entry = entry.at(d)?;
            let name = entry.file_name().to_string_lossy().into_owned();
            if name.ends_with(".jpg") && !keep.contains(&name) {
                std::fs::remove_file(entry.path()).at(entry.path())?;
            }
        }
    }
    Ok(())
}

fn write_timestamps(plan: &SessionPlan, path: &Path) -> Result<()> {
    let mut s = String::from("frame_index,t_left_s,t_right_s\n");
    for f in plan.frames() {
        s.push_str(&format!(
            "{},{},{}\n",
            f.frame_index,
            formats::micros_6dp(f.t_left_host_us),
            formats::micros_6dp(f.t_right_host_us)
        ));
    }
    write_bytes_atomic(path, s.as_bytes())
}

fn write_gaze(plan: &SessionPlan, path: &Path) -> Result<()> {
    let mut text = String::with_capacity(plan.gaze_records().len() * 360);
    for rec in plan.gaze_records() {
        formats::push_g3_line(&mut text, rec);
    }
    write_atomic(path, |w| {
        // GzEncoder writes mtime 0 and no file name: the bytes depend on the text only.
        let mut gz = flate2::write::GzEncoder::new(w, flate2::Compression::default());
        gz.write_all(text.as_bytes()).at(path)?;
        gz.finish().at(path)?;
        Ok(())
    })
}

/// The RTDE CSV; with a sync line, its output column last (as a recipe listing it last).
fn write_robot(
    plan: &SessionPlan,
    rows: &[formats::RtdeRow],
    line: Option<&sync_ttl::SyncLine>,
    path: &Path,
) -> Result<()> {
    let eol = formats::rtde_line_ending(plan.windows_line_endings());
    let mut s = String::with_capacity(rows.len() * 310);
    s.push_str(&formats::rtde_header().join(" "));
    if line.is_some() {
        s.push(' ');
        s.push_str(sync_ttl::COLUMN);
    }
    s.push_str(eol);
    for (k, row) in rows.iter().enumerate() {
        match line {
            Some(line) => {
                formats::push_rtde_row(&mut s, row, "");
                s.push_str(if line.high[k] { " 1" } else { " 0" });
                s.push_str(eol);
            }
            None => formats::push_rtde_row(&mut s, row, eol),
        }
    }
    write_bytes_atomic(path, s.as_bytes())
}

#[cfg(test)]
mod tests;
