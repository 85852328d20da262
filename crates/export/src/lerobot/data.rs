//! The data files: every planned episode loaded once, its rows written in the version's file
//! layout, its statistics counted and its camera frames handed to the video encoders as it
//! passes, leaving for the metadata a record of each episode. Its own file because it is the
//! one streaming pass over the dataset.

use std::path::Path;

use arrow::datatypes::SchemaRef;
use arrow::record_batch::RecordBatch;

use super::features::{data_schema, Feature, Kind};
use super::layout::{CHUNKS_SIZE, DATA_DIR, HF_METADATA_KEY};
use super::rows::{column, filled_eye, normalize, RowContext};
use super::stats::{episode_stats, Acc};
use super::tasks::TaskTable;
use super::video::CameraVideo;
use crate::{
    load_episode, parquet_props, write_rolling, ExportFormat, ExportOptions, GazeNames,
    LoadedEpisode, PlannedEpisode, WrittenFile,
};
use gazeline_base::error::{Error, Result};
use gazeline_base::stats::FeatureStats;
use gazeline_formats::dataset::{DatasetManifest, Split};

const BATCH_ROWS: usize = 256;

/// What the metadata files need of one written episode.
pub(super) struct EpisodeRecord {
    pub(super) index: usize,
    pub(super) id: String,
    pub(super) split: Split,
    pub(super) length: u64,
    pub(super) tasks: Vec<String>,
    pub(super) from_index: i64,
    /// (start frame, end frame exclusive, subtask name).
    pub(super) subtasks: Vec<(u32, u32, String)>,
    pub(super) stats: Vec<Option<FeatureStats>>,
}

/// What writing the data files leaves for the metadata.
pub(super) struct DataFiles {
    pub(super) files: Vec<WrittenFile>,
    pub(super) records: Vec<EpisodeRecord>,
    /// Every feature's statistics over all episodes.
    pub(super) global: Vec<Acc>,
    pub(super) total_frames: i64,
}

/// The data files, `data/chunk-NNN/...` in the version's layout: v2.1 one file per episode,
/// v3 files of up to `data_file_size_mb`; episodes in plan order, `index` contiguous. The
/// cameras' videos are encoded as the episodes pass.
#[allow(clippy::too_many_arguments)]
pub(super) fn write_data(
    dataset_dir: &Path,
    manifest: &DatasetManifest,
    plan: &[PlannedEpisode],
    out: &Path,
    opts: &ExportOptions,
    features: &[Feature],
    table: &TaskTable,
    videos: &mut [CameraVideo],
) -> Result<DataFiles> {
    let tasks = &table.tasks;
    let av = opts.gaze_names == GazeNames::AvAloha;
    let (schema, hf_json) = data_schema(features);
    let image_columns: Vec<String> = features
        .iter()
        .filter(|f| f.kind == Kind::Image)
        .flat_map(|f| [format!("{}.bytes", f.key)])
        .collect();
    let image_refs: Vec<&str> = image_columns.iter().map(String::as_str).collect();
    let props = parquet_props(&image_refs, vec![(HF_METADATA_KEY.into(), hf_json)]);
    let bar = gazeline_base::progress::bar(plan.len() as u64, "export", opts.progress);

    let mut global: Vec<Acc> = features.iter().map(Acc::new).collect();
    let mut records: Vec<EpisodeRecord> = Vec::with_capacity(plan.len());
    let mut next_index = 0i64;
    let mut make_batches = |p: &PlannedEpisode| -> Result<Vec<RecordBatch>> {
        let loaded = load_episode(dataset_dir, manifest, p, false)?;
        let frames = &loaded.table.frames;
        let (w, h) = (manifest.width_px, manifest.height_px);
        let eyes = if av {
            let left: Vec<_> = frames
                .iter()
                .map(|f| f.gaze_left_px.map(|g| normalize(g, w, h)))
                .collect();
            let right: Vec<_> = if frames.iter().any(|f| f.gaze_right_px.is_some()) {
                frames
                    .iter()
                    .map(|f| f.gaze_right_px.map(|g| normalize(g, w, h)))
                    .collect()
            } else {
                left.clone()
            };
            [filled_eye(&left), filled_eye(&right)]
        } else {
            [Vec::new(), Vec::new()]
        };
        let ctx = RowContext {
            fps: manifest.fps,
            episode_index: p.index as i64,
            first_index: next_index,
            frames,
            encoding: loaded.table.meta.image_encoding,
            task_index: table.episode_task[&p.entry.id],
            subtask_tasks: &table.subtask_tasks,
            width_px: w,
            height_px: h,
            eyes,
            subtask_starts: loaded
                .table
                .meta
                .subtasks
                .iter()
                .map(|b| (b.start_frame, b.subtask.clone()))
                .collect(),
        };
        for v in videos.iter_mut() {
            v.add_episode(
                out,
                dataset_dir,
                manifest,
                plan,
                p.index,
                frames,
                &loaded.parquet_path,
            )?;
        }
        let accs = episode_stats(features, &loaded, &ctx)?;
        for (g, a) in global.iter_mut().zip(&accs) {
            g.absorb(a);
        }
        let batches = episode_batches(&schema, features, &ctx, &loaded.parquet_path)?;
        records.push(episode_record(p, &loaded, &ctx, tasks, &accs));
        next_index += ctx.frames.len() as i64;
        bar.inc(1);
        Ok(batches)
    };

    let with_video = opts.video.is_some();
    let estimate = |p: &PlannedEpisode| {
        if with_video {
            // Without the frames a row is a few hundred bytes.
            return u64::from(p.entry.frames) * 400;
        }
        std::fs::metadata(dataset_dir.join(&p.entry.parquet))
            .map(|m| m.len())
            .unwrap_or(0)
    };
    let files = match opts.format {
        ExportFormat::LerobotV21 => write_rolling(
            out,
            |n| {
                format!(
                    "{DATA_DIR}/chunk-{:03}/episode_{n:06}.parquet",
                    n / CHUNKS_SIZE
                )
            },
            plan,
            0,
            estimate,
            &schema,
            &props,
            &mut make_batches,
        )?,
        _ => write_rolling(
            out,
            |n| {
                format!(
                    "{DATA_DIR}/chunk-{:03}/file-{:03}.parquet",
                    n / CHUNKS_SIZE,
                    n % CHUNKS_SIZE
                )
            },
            plan,
            opts.data_file_size_mb * 1024 * 1024,
            estimate,
            &schema,
            &props,
            &mut make_batches,
        )?,
    };
    for v in videos.iter_mut() {
        v.finish(out, dataset_dir, manifest, plan)?;
    }
    bar.finish_and_clear();
    Ok(DataFiles {
        files,
        records,
        global,
        total_frames: next_index,
    })
}

/// One episode's rows in batches of [`BATCH_ROWS`].
fn episode_batches(
    schema: &SchemaRef,
    features: &[Feature],
    ctx: &RowContext,
    parquet_path: &Path,
) -> Result<Vec<RecordBatch>> {
    let n = ctx.frames.len();
    let mut batches = Vec::new();
    for start in (0..n).step_by(BATCH_ROWS) {
        let rows = start..(start + BATCH_ROWS).min(n);
        let columns = features
            .iter()
            .filter(|f| f.kind != Kind::Video)
            .map(|f| column(f, ctx, rows.clone()))
            .collect();
        batches.push(RecordBatch::try_new(schema.clone(), columns).map_err(|e| {
            Error::invalid(
                parquet_path,
                format!("building LeRobot rows (a gazeline bug): {e}"),
            )
        })?);
    }
    Ok(batches)
}

/// What the metadata files keep of a written episode: its subtask spans, its task (the
/// instruction every frame points at; LeRobot's eval_split groups by it) and its statistics.
fn episode_record(
    p: &PlannedEpisode,
    loaded: &LoadedEpisode,
    ctx: &RowContext,
    tasks: &[String],
    accs: &[Acc],
) -> EpisodeRecord {
    let n = ctx.frames.len();
    let boundaries = &loaded.table.meta.subtasks;
    let subtasks = boundaries
        .iter()
        .enumerate()
        .map(|(i, b)| {
            let end = boundaries
                .get(i + 1)
                .map_or(n as u32, |next| next.start_frame);
            (b.start_frame, end, b.subtask.clone())
        })
        .collect::<Vec<_>>();
    let ep_tasks = tasks
        .get(ctx.task_index as usize)
        .cloned()
        .into_iter()
        .collect();
    EpisodeRecord {
        index: p.index,
        id: p.entry.id.clone(),
        split: p.split,
        length: n as u64,
        tasks: ep_tasks,
        from_index: ctx.first_index,
        subtasks,
        stats: accs.iter().map(Acc::finish).collect(),
    }
}
