//! LeRobot datasets, v3.0 for lerobot >= 0.4 and v2.1 for lerobot 0.3.x, openpi and GR00T's
//! flavour, with camera frames as `image` features (the stored JPEG/PNG bytes in
//! `struct<bytes: binary, path: string>`) or, with `--video`, as `video` features (MP4 files
//! beside the data, written by [`video`]). The rules are those LeRobot's loaders apply:
//! every column declared in `info.json` and every declared non-video feature a column of the
//! exact Arrow type (an extra column fails the load), vectors as `fixed_size_list<float32>`,
//! v2.1's `huggingface` schema metadata with datasets-3.6 `Sequence` features, v3's
//! `tasks.parquet` with `task` as its pandas index, timestamps on the fps grid (v2.1 refuses a
//! step off 1/fps by more than 1e-4 s), no `/` in feature names and no `image` in non-image
//! ones, and statistics for every feature (images per channel, shaped (3, 1, 1)).
//!
//! Features (`info.json`), in column order:
//! - `observation.images.left|right` (image or video, `[H, W, 3]`), `observation.state` and
//!   `action` (float32 `[10]`, names declared): what policies take.
//! - `gaze.left_px`, `gaze.left_norm`, `gaze.valid` (and the right eye's when the dataset has
//!   it), `aux.action_is_pad`, the raw clock times and the stale flags `aux.*`: outside
//!   `observation.*`/`action*`, so LeRobot policies never take them as inputs. Invalid gaze is
//!   written as (0, 0) with `gaze.valid = false` (LeRobot columns cannot be null). With
//!   [`GazeNames::AvAloha`] the gaze is `left_eye`/`right_eye` instead, the AV-ALOHA layout.
//! - Subtasks: `language_persistent`/`language_events` for lerobot >= 0.6, else
//!   `annotation.human.subtask` (GR00T style, an index into the tasks).
//! - The five required columns: `timestamp` (float32 = frame_index / fps), `frame_index`,
//!   `episode_index`, `index`, `task_index`, contiguous across the dataset.
//!
//! Tasks: each episode's task is its instruction (`session.toml`), or the dataset's task name
//! when it has none; every frame's `task_index` points at it, so `ds[i]["task"]` is the
//! sentence a language-conditioned policy trains on. For releases without language columns
//! the subtask names follow the instructions in the task list, for `annotation.human.subtask`
//! to point at. Statistics are exact over all episodes (as
//! LeRobot computes them): state, timestamps, indices over every frame; `action` over frames
//! whose action is not padding; gaze over frames where it is valid; images per channel of
//! pixel / 255 over every pixel of every frame.
//!
//! The parts, in the order an export runs them: `layout.rs` (the folders, files and keys of
//! both versions), `features.rs` (what the columns are), `tasks.rs` (the task list),
//! `rows.rs` (each column's values), `stats.rs` (the statistics), `video.rs` (the MP4 files of
//! `--video`), `data.rs` (the data files), `meta.rs` (the metadata files), and `read.rs`
//! (the metadata read back, for `verify` and `inspect`).

mod data;
mod features;
mod layout;
mod meta;
mod read;
mod rows;
mod stats;
mod tasks;
mod video;

pub use layout::{
    CHUNKS_SIZE, DATA_DIR, EPISODES_JSONL_FILE, EPISODES_PARQUET_FILE, EPISODES_STATS_JSONL_FILE,
    GAZELINE_FILE, HF_METADATA_KEY, INFO_FILE, LANGUAGE_EVENTS, LANGUAGE_PERSISTENT, META_DIR,
    PANDAS_METADATA_KEY, ROBOT_TYPE, SPLITS_FILE, STATS_FILE, TASKS_JSONL_FILE, TASKS_PARQUET_FILE,
    VIDEOS_DIR,
};
pub(crate) use read::read_codebase_version;
pub use read::{
    jsonl_lines, read_info, read_stats_keys, EpisodeLine, Info, InfoFeature, PandasMeta, TaskLine,
};
pub(crate) use stats::stats_json;

use std::path::Path;

use crate::stats::PixelStats;
use crate::{write_json, ExportFormat, ExportOptions, GazeNames, PlannedEpisode};
use data::write_data;
use features::{features, info_features, Kind, Layout, Source};
use gazeline_base::error::Result;
use gazeline_formats::dataset::DatasetManifest;
use meta::{
    info_json, split_ranges, write_episodes_parquet, write_gazeline_meta, write_splits,
    write_tasks_parquet, write_v21_meta, InfoCounts,
};
use stats::{stats_map, Acc};
use tasks::task_table;
use video::{CameraVideo, VideoLayout};

/// What a LeRobot export wrote, and what the user should know about it.
pub(crate) struct Written {
    pub files: Vec<(String, u64)>,
    pub notes: Vec<String>,
    /// The camera features' pixel histograms, for the record of an export shard.
    pub pixels: Vec<(String, PixelStats)>,
}

pub(crate) fn write(
    dataset_dir: &Path,
    manifest: &DatasetManifest,
    plan: &[PlannedEpisode],
    out: &Path,
    opts: &ExportOptions,
) -> Result<Written> {
    let version = opts.format;
    let layout = Layout::of(manifest, opts);
    let features = features(layout);
    let table = task_table(dataset_dir, manifest, layout)?;
    let tasks = &table.tasks;
    let mut videos: Vec<CameraVideo> = match &opts.video {
        None => Vec::new(),
        Some(settings) => {
            let video_layout = match version {
                ExportFormat::LerobotV21 => VideoLayout::V21,
                _ => VideoLayout::V3 {
                    limit_bytes: opts.video_file_size_mb * 1024 * 1024,
                },
            };
            features
                .iter()
                .filter(|f| f.kind == Kind::Video)
                .map(|f| {
                    let eye = usize::from(f.source == Source::ImageRight);
                    CameraVideo::new(f.key, eye, video_layout, settings, plan.len())
                })
                .collect()
        }
    };
    let data = write_data(
        dataset_dir,
        manifest,
        plan,
        out,
        opts,
        &features,
        &table,
        &mut videos,
    )?;
    let mut written: Vec<(String, u64)> = data
        .files
        .iter()
        .map(|f| (f.rel_path.clone(), f.bytes))
        .collect();
    for v in &videos {
        written.extend(v.files.iter().map(|f| (f.rel_path.clone(), f.bytes)));
    }
    let mut notes = Vec::new();
    for v in &videos {
        let e = &v.error;
        notes.push(format!(
            "{}: {} video file(s), {:.1} MB, PSNR {:.2} dB against the stored frames (worst frame {:.2} dB)",
            v.key,
            v.files.len(),
            v.files.iter().map(|f| f.bytes).sum::<u64>() as f64 / 1e6,
            e.psnr_db(),
            e.min_frame_psnr_db.unwrap_or(f64::INFINITY)
        ));
    }
    if layout.gaze == GazeNames::AvAloha && !layout.right_gaze {
        notes.push(
            "right_eye repeats left_eye: the dataset has no right-eye gaze (AV-ALOHA's layout \
             needs both)"
                .into(),
        );
    }

    let splits = split_ranges(plan);
    let info = info_json(
        version,
        manifest,
        opts,
        InfoCounts {
            episodes: plan.len(),
            frames: data.total_frames,
            tasks: tasks.len(),
            videos: videos.iter().map(|v| v.files.len()).sum(),
        },
        &splits,
        info_features(&features, manifest, layout, opts.video.as_ref()),
    );
    written.push(write_json(out, INFO_FILE, &info)?);
    // v3 reads stats.json; v2.1 aggregates episodes_stats.jsonl and ignores it (harmless, and
    // where openpi-style tools and the quantile normalizers find q01..q99).
    written.push(write_json(
        out,
        STATS_FILE,
        &stats_map(&features, &data.global, true),
    )?);
    written.push(write_splits(out, &data.records, &splits)?);
    written.push(write_gazeline_meta(out, manifest, layout, opts, &videos)?);

    match version {
        ExportFormat::LerobotV21 => {
            written.extend(write_v21_meta(out, &features, tasks, &data.records)?);
        }
        _ => {
            written.push(write_tasks_parquet(out, tasks)?);
            written.push(write_episodes_parquet(
                out,
                &features,
                &data.records,
                &data.files,
                &videos,
                manifest.fps,
                version == ExportFormat::LerobotV3,
            )?);
        }
    }
    // The camera features' pixel histograms over all episodes, for `export::merge`.
    let pixels = (features.iter().zip(&data.global))
        .filter_map(|(f, a)| match a {
            Acc::Pixels(p) => Some((f.key.to_string(), p.clone())),
            _ => None,
        })
        .collect();
    Ok(Written {
        files: written,
        notes,
        pixels,
    })
}
