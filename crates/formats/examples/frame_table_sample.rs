//! Writes a small hand-built episode as a frame table, to check that other tools read it:
//!
//! ```text
//! cargo run -p gazeline-formats --example frame_table_sample -- /tmp/sample.parquet
//! python3 -c "import pandas as pd; print(pd.read_parquet('/tmp/sample.parquet'))"
//! ```

use std::path::PathBuf;

use gazeline_session::episode::{BoundarySource, Episode, Frame, SubtaskBoundary};
use gazeline_session::ImageEncoding;
use image::ImageEncoder;

fn png(grey: u8) -> anyhow::Result<Vec<u8>> {
    let mut out = Vec::new();
    image::codecs::png::PngEncoder::new(&mut out).write_image(
        &[grey; 8 * 8 * 3],
        8,
        8,
        image::ExtendedColorType::Rgb8,
    )?;
    Ok(out)
}

fn main() -> anyhow::Result<()> {
    let path = PathBuf::from(
        std::env::args()
            .nth(1)
            .unwrap_or_else(|| "frame_table_sample.parquet".into()),
    );
    let n = 4u32;
    let gaze = [Some([1.0, 2.0]), None, Some([3.5, 4.25]), Some([7.0, 0.0])];
    let mut frames = Vec::new();
    for t in 0..n {
        let state = std::array::from_fn(|d| t as f32 + d as f32 / 10.0);
        let last = t + 1 == n;
        frames.push(Frame {
            frame_index: t,
            image_left: png(t as u8 * 60)?,
            image_right: png(255 - t as u8 * 60)?,
            state,
            action: if last { [0.0; 10] } else { [1.0; 10] },
            action_is_pad: last,
            gaze_left_px: gaze[t as usize],
            gaze_right_px: gaze[t as usize].map(|[x, y]| [x + 0.5, y]),
            gaze_samples: if gaze[t as usize].is_some() { 3 } else { 0 },
            gaze_filled: false,
            subtask_index: (t < 3).then_some(u8::from(t >= 2)),
            t_session_s: 12.5 + f64::from(t) * 0.1,
            camera_frame_index: 100 + u64::from(t),
            t_camera_device_s: 1000.25 + f64::from(t) * 0.1,
            t_camera_session_s: 12.5 + f64::from(t) * 0.1,
            camera_frame_age_s: 0.0,
            camera_stale: false,
            state_age_s: 0.0,
            state_stale: false,
        });
    }
    let episode = Episode {
        id: "sample-000".into(),
        session_id: "sample-000".into(),
        task: "replace".into(),
        instruction: None,
        fps: 10,
        width_px: 8,
        height_px: 8,
        image_encoding: ImageEncoding::Png,
        has_right_gaze: true,
        subtask_names: ["green_pick", "green_place", "red_pick", "red_place"]
            .map(String::from)
            .to_vec(),
        subtasks: vec![
            SubtaskBoundary {
                subtask: "green_pick".into(),
                start_frame: 0,
                source: BoundarySource::Events,
            },
            SubtaskBoundary {
                subtask: "green_place".into(),
                start_frame: 2,
                source: BoundarySource::Events,
            },
        ],
        t0_session_s: 12.5,
        frames,
    };
    let bytes = gazeline_formats::frame_table::write_episode(&path, &episode)?;
    println!("wrote {} ({bytes} bytes)", path.display());
    Ok(())
}
