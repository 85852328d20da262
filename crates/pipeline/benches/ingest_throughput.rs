//! Ingest throughput: frames per second end to end (1 and 2 jobs) beside the bound set by
//! decoding (and re-encoding) the same camera frames alone.
//!
//! Run: `cargo bench -p gazeline-pipeline --bench ingest_throughput -- [SESSIONS] [SEED]`
//! (defaults 8, 1).
//! Figures go to docs/PERFORMANCE.md by hand, with the machine they came from.

use std::path::{Path, PathBuf};
use std::time::Instant;

use gazeline_pipeline::ingest::{self, IngestOptions};

fn main() {
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| a != "--bench")
        .collect();
    let sessions: usize = args.first().and_then(|s| s.parse().ok()).unwrap_or(8);
    let seed: u64 = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(1);
    let tmp = tempfile::tempdir().expect("temp dir");
    let src = tmp.path().join("sessions");
    let t = Instant::now();
    let dirs = gazeline_synth::generate(&src, sessions, seed).expect("synth");
    println!(
        "synth: {sessions} sessions in {:.2} s",
        t.elapsed().as_secs_f64()
    );

    let frames = camera_frames(&dirs);
    let bytes: u64 = frames
        .iter()
        .map(|p| std::fs::metadata(p).map(|m| m.len()).unwrap_or(0))
        .sum();
    println!(
        "raw camera frames: {} files ({:.1} MB)",
        frames.len(),
        bytes as f64 / 1e6
    );

    // Bound 1: decode every raw camera frame (what ingest's validation must do at least for
    // the frames it uses), single thread.
    let t = Instant::now();
    for p in &frames {
        let b = std::fs::read(p).expect("read");
        let _ = image::load_from_memory(&b).expect("decode");
    }
    let dec = t.elapsed().as_secs_f64();
    // Bound 2: decode + re-encode (what a converter that re-encodes every frame pays).
    let t = Instant::now();
    for p in &frames {
        let b = std::fs::read(p).expect("read");
        let img = image::load_from_memory(&b).expect("decode").to_rgb8();
        let mut out = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 90)
            .encode_image(&img)
            .expect("encode");
    }
    let decenc = t.elapsed().as_secs_f64();
    println!(
        "decode only:       {:>8.0} raw frames/s (1 thread)",
        frames.len() as f64 / dec
    );
    println!(
        "decode + encode:   {:>8.0} raw frames/s (1 thread)",
        frames.len() as f64 / decenc
    );

    for jobs in [1usize, 2] {
        let out = tmp.path().join(format!("ds_{jobs}"));
        let opts = IngestOptions {
            jobs: Some(jobs),
            ..IngestOptions::default()
        };
        let t = Instant::now();
        let s = ingest::run(std::slice::from_ref(&src), &out, &opts).expect("ingest");
        let el = t.elapsed().as_secs_f64();
        let grid: u64 = s.episodes.iter().map(|e| e.frames).sum();
        println!(
            "ingest --jobs {jobs}:   {:>8.0} raw frames/s, {:>6.0} episode frames/s ({} episodes, {grid} frames at 5 fps, {:.2} s)",
            frames.len() as f64 / el,
            grid as f64 / el,
            s.episodes.len(),
            el
        );
    }
}

/// All left and right camera image files of the sessions.
fn camera_frames(dirs: &[PathBuf]) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for d in dirs {
        for side in ["left", "right"] {
            let dir: &Path = &d.join("camera").join(side);
            let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
                .expect("camera folder")
                .filter_map(|e| e.ok().map(|e| e.path()))
                .collect();
            files.sort();
            out.extend(files);
        }
    }
    out
}
