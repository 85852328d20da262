//! Training shards for gazeline's gaze and policy models: `DIR/train/shard-00000.parquet`,
//! `DIR/val/...`, whole episodes (the models are sequence models), one row group per episode,
//! a target size per shard; `DIR/manifest.json` lists every shard with its episodes, rows,
//! bytes and SHA-256, `DIR/stats.json` holds the training split's statistics.
//!
//! Per frame: indices, timestamp, subtask, state, action, gaze (pixels, validity), both eyes'
//! stored frames as encoded and their 64x64 global images as raw RGB8 (HWC), so training
//! neither decodes nor resizes the global view.

use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;

use arrow::array::{
    ArrayRef, BinaryArray, BooleanArray, FixedSizeBinaryArray, FixedSizeListArray, Float32Array,
    Float64Array, Int16Array, Int64Array, StringArray,
};
use arrow::buffer::{Buffer, NullBuffer};
use arrow::datatypes::{DataType, Field, Schema, SchemaRef};
use arrow::record_batch::RecordBatch;
use serde::{Deserialize, Serialize};

use super::images::{GLOBAL_BYTES, GLOBAL_SIDE_PX};
use super::stats::{ExactStats, PixelStats};
use super::{
    load_episode, read_json, write_json, write_rolling, ExportOptions, Ordered, PlannedEpisode,
    WrittenFile,
};
use gazeline_base::error::{Error, Result};
use gazeline_base::stats::FeatureStats;
use gazeline_formats::dataset::{DatasetManifest, Split};
use gazeline_formats::frame_table::{GAZE_NAMES, STATE_DIM};
use gazeline_session::episode::{Frame, STATE_NAMES};

/// Files written (path, bytes) travel with each camera feature's pixel histograms, which an
/// export shard's record keeps for `gazeline merge`.
pub(crate) type PixelHistograms = Vec<(String, PixelStats)>;

/// The `format` of `manifest.json` (and of the shards' `gazeline` schema metadata).
pub const SHARDS_FORMAT: &str = "gazeline-shards/1";
pub const MANIFEST_FILE: &str = "manifest.json";
pub const STATS_FILE: &str = "stats.json";
/// Schema metadata key of each shard's header JSON.
pub const METADATA_KEY: &str = "gazeline";
/// Rows per Arrow batch (one episode is still one row group).
const BATCH_ROWS: usize = 256;

/// Column names of a shard, in schema order.
pub mod col {
    pub const EPISODE_ID: &str = "episode_id";
    pub const EPISODE_INDEX: &str = "episode_index";
    pub const FRAME_INDEX: &str = "frame_index";
    pub const INDEX: &str = "index";
    pub const TIMESTAMP: &str = "timestamp";
    pub const SUBTASK_INDEX: &str = "subtask_index";
    pub const STATE: &str = "state";
    pub const ACTION: &str = "action";
    pub const ACTION_IS_PAD: &str = "action_is_pad";
    pub const GAZE_LEFT_PX: &str = "gaze_left_px";
    pub const GAZE_RIGHT_PX: &str = "gaze_right_px";
    pub const GAZE_VALID: &str = "gaze_valid";
    pub const GAZE_RIGHT_VALID: &str = "gaze_right_valid";
    pub const CAMERA_STALE: &str = "camera_stale";
    pub const STATE_STALE: &str = "state_stale";
    pub const IMAGE_LEFT: &str = "image_left";
    pub const IMAGE_RIGHT: &str = "image_right";
    pub const GLOBAL_LEFT: &str = "global_left";
    pub const GLOBAL_RIGHT: &str = "global_right";
}

fn vector(n: i32) -> DataType {
    DataType::FixedSizeList(Arc::new(Field::new_list_field(DataType::Float32, false)), n)
}

/// The Arrow schema of a shard (without the per-file metadata).
pub fn shard_schema() -> Schema {
    let f = |name: &str, t: DataType, nullable: bool, description: &str| {
        Field::new(name, t, nullable).with_metadata(HashMap::from([(
            "description".to_string(),
            description.to_string(),
        )]))
    };
    Schema::new(vec![
        f(
            col::EPISODE_ID,
            DataType::Utf8,
            false,
            "Episode id in the source dataset.",
        ),
        f(
            col::EPISODE_INDEX,
            DataType::Int64,
            false,
            "Position of the episode in the export: train episodes by id, then val episodes by id.",
        ),
        f(
            col::FRAME_INDEX,
            DataType::Int64,
            false,
            "Frame within the episode, from 0.",
        ),
        f(
            col::INDEX,
            DataType::Int64,
            false,
            "Row within the split, contiguous across the split's shards in manifest order.",
        ),
        f(
            col::TIMESTAMP,
            DataType::Float64,
            false,
            "Seconds since the episode start: frame_index / fps.",
        ),
        f(
            col::SUBTASK_INDEX,
            DataType::Int16,
            true,
            "Index into the manifest's subtask_names; null where the episode is unsegmented.",
        ),
        f(
            col::STATE,
            vector(STATE_DIM as i32),
            false,
            "Robot state (names in the manifest).",
        ),
        f(
            col::ACTION,
            vector(STATE_DIM as i32),
            false,
            "state[t+1] - state[t]; zero on the last frame.",
        ),
        f(
            col::ACTION_IS_PAD,
            DataType::Boolean,
            false,
            "The last frame: its action is padding.",
        ),
        f(
            col::GAZE_LEFT_PX,
            vector(2),
            true,
            "Gaze in pixels of the stored left frame, origin top-left; null when invalid.",
        ),
        f(
            col::GAZE_RIGHT_PX,
            vector(2),
            true,
            "Right-eye gaze in pixels of the stored right frame; null when invalid or absent.",
        ),
        f(
            col::GAZE_VALID,
            DataType::Boolean,
            false,
            "gaze_left_px is not null.",
        ),
        f(
            col::GAZE_RIGHT_VALID,
            DataType::Boolean,
            false,
            "gaze_right_px is not null.",
        ),
        f(
            col::CAMERA_STALE,
            DataType::Boolean,
            false,
            "No camera frame within the tolerance of the tick (a stall): the image is the nearest one.",
        ),
        f(
            col::STATE_STALE,
            DataType::Boolean,
            false,
            "No robot or gripper sample within the tolerance of the tick: state (and the actions next to it) interpolate across a gap.",
        ),
        f(
            col::IMAGE_LEFT,
            DataType::Binary,
            false,
            "Left stored frame, encoded as in the dataset (JPEG or PNG).",
        ),
        f(
            col::IMAGE_RIGHT,
            DataType::Binary,
            false,
            "Right stored frame, encoded.",
        ),
        f(
            col::GLOBAL_LEFT,
            DataType::FixedSizeBinary(GLOBAL_BYTES as i32),
            false,
            "Left frame resized to 64x64: raw RGB8, row-major HWC (64*64*3 bytes).",
        ),
        f(
            col::GLOBAL_RIGHT,
            DataType::FixedSizeBinary(GLOBAL_BYTES as i32),
            false,
            "Right frame resized to 64x64: raw RGB8, row-major HWC.",
        ),
    ])
}

/// `manifest.json`, written and read back (training, `verify`, `inspect`) as this type.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShardsManifest {
    pub format: String,
    pub gazeline_version: String,
    /// SHA-256 of the source `dataset.json`.
    pub source_dataset_sha256: String,
    pub task: String,
    pub fps: u32,
    pub subtask_names: Vec<String>,
    pub state_names: Vec<String>,
    pub gaze_names: Vec<String>,
    pub image: ImageInfo,
    pub global_image: GlobalImageInfo,
    pub target_shard_bytes: u64,
    /// train, val: the episodes (in order) and frame counts.
    pub splits: Ordered<SplitInfo>,
    pub shards: Vec<ShardInfo>,
    pub stats_file: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ImageInfo {
    pub width_px: u32,
    pub height_px: u32,
    pub encoding: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GlobalImageInfo {
    pub width_px: u32,
    pub height_px: u32,
    pub layout: String,
    pub resize: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SplitInfo {
    pub episodes: Vec<String>,
    pub frames: u64,
    pub shards: usize,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShardInfo {
    pub path: String,
    pub split: String,
    /// Episode ids, in row order.
    pub episodes: Vec<String>,
    pub rows: u64,
    pub bytes: u64,
    pub sha256: String,
}

/// `stats.json`: the normalization the models use, over the training split only.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShardsStats {
    pub format: String,
    pub split: String,
    pub episodes: usize,
    pub frames: u64,
    /// state (all frames), action (not padding), gaze_*_px (valid frames), image_* and
    /// global_* (per channel of pixel / 255).
    pub features: Ordered<FeatureStats>,
}

/// The training split's accumulators.
struct TrainStats {
    state: ExactStats,
    action: ExactStats,
    gaze_left: ExactStats,
    gaze_right: ExactStats,
    images: [PixelStats; 4],
    episodes: usize,
    frames: u64,
}

/// The header JSON of every shard of one split (schema metadata [`METADATA_KEY`]): what a
/// reader of one shard needs without the manifest. Fields in alphabetical order, the order the
/// header has always been written in.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShardHeader {
    pub format: String,
    pub fps: u32,
    pub gaze_names: Vec<String>,
    pub height_px: u32,
    pub image_encoding: String,
    pub split: String,
    pub state_names: Vec<String>,
    pub subtask_names: Vec<String>,
    pub task: String,
    pub width_px: u32,
}

impl ShardHeader {
    pub(crate) fn new(manifest: &DatasetManifest, split: Split) -> ShardHeader {
        ShardHeader {
            format: SHARDS_FORMAT.into(),
            fps: manifest.fps,
            gaze_names: GAZE_NAMES.iter().map(|s| s.to_string()).collect(),
            height_px: manifest.height_px,
            image_encoding: manifest.image_encoding.as_str().into(),
            split: split.as_str().into(),
            state_names: STATE_NAMES.iter().map(|s| s.to_string()).collect(),
            subtask_names: manifest.subtask_names.clone(),
            task: manifest.task.clone(),
            width_px: manifest.width_px,
        }
    }

    /// The header of the shard at `path`, from its schema metadata.
    pub fn from_metadata(path: &Path, metadata: &HashMap<String, String>) -> Result<ShardHeader> {
        let text = metadata.get(METADATA_KEY).ok_or_else(|| {
            Error::invalid(
                path,
                format!("no {METADATA_KEY:?} header in the schema metadata"),
            )
        })?;
        serde_json::from_str(text).map_err(|e| {
            Error::invalid(
                path,
                format!("{METADATA_KEY:?} header in the schema metadata: expected a {SHARDS_FORMAT} shard header: {e}"),
            )
        })
    }
}

/// Read `manifest.json` (the path of the file) as written.
pub fn read_manifest(path: &Path) -> Result<ShardsManifest> {
    read_json(path, &format!("a {SHARDS_FORMAT} {MANIFEST_FILE}"))
}

/// Read `stats.json` (the path of the file) as written.
pub fn read_stats(path: &Path) -> Result<ShardsStats> {
    read_json(path, &format!("a {SHARDS_FORMAT} {STATS_FILE}"))
}

/// Only the `format` of a manifest, `None` when it does not read: how an export folder is
/// recognised, even with a manifest damaged elsewhere.
pub(crate) fn read_format(path: &Path) -> Option<String> {
    #[derive(Deserialize)]
    struct FormatOnly {
        format: String,
    }
    let text = std::fs::read_to_string(path).ok()?;
    serde_json::from_str::<FormatOnly>(&text)
        .ok()
        .map(|f| f.format)
}

pub(crate) fn write(
    dataset_dir: &Path,
    manifest: &DatasetManifest,
    plan: &[PlannedEpisode],
    out: &Path,
    opts: &ExportOptions,
) -> Result<(Vec<(String, u64)>, PixelHistograms)> {
    let bar = gazeline_base::progress::bar(plan.len() as u64, "export", opts.progress);
    let mut train = TrainStats::new();
    let mut shard_infos = Vec::new();
    let mut splits = Ordered::default();
    for split in [Split::Train, Split::Val] {
        let episodes: Vec<&PlannedEpisode> = plan.iter().filter(|p| p.split == split).collect();
        let files = write_split(
            dataset_dir,
            manifest,
            split,
            &episodes,
            out,
            opts,
            &mut train,
            &|| bar.inc(1),
        )?;
        for f in &files {
            shard_infos.push(ShardInfo {
                path: f.rel_path.clone(),
                split: split.as_str().to_string(),
                episodes: f
                    .items
                    .iter()
                    .map(|&i| episodes[i].entry.id.clone())
                    .collect(),
                rows: f.rows,
                bytes: f.bytes,
                sha256: f.sha256.clone(),
            });
        }
        splits.push(
            split.as_str(),
            SplitInfo {
                episodes: episodes.iter().map(|p| p.entry.id.clone()).collect(),
                frames: episodes.iter().map(|p| u64::from(p.entry.frames)).sum(),
                shards: files.len(),
            },
        );
    }
    bar.finish_and_clear();

    // The training split's pixel histograms, for a merge of shard exports.
    let pixels = IMAGE_FEATURES
        .iter()
        .zip(&train.images)
        .map(|(name, p)| (name.to_string(), p.clone()))
        .collect();
    let stats = train.finish();
    let shards_manifest = shards_manifest(dataset_dir, manifest, opts, splits, shard_infos)?;
    let mut written: Vec<(String, u64)> = shards_manifest
        .shards
        .iter()
        .map(|s| (s.path.clone(), s.bytes))
        .collect();
    written.push(write_json(out, STATS_FILE, &stats)?);
    written.push(write_json(out, MANIFEST_FILE, &shards_manifest)?);
    Ok((written, pixels))
}

/// The image features of `stats.json`, in its order: per RGB channel of pixel / 255.
pub const IMAGE_FEATURES: [&str; 4] = [
    col::IMAGE_LEFT,
    col::IMAGE_RIGHT,
    col::GLOBAL_LEFT,
    col::GLOBAL_RIGHT,
];

/// The shards of one split, `DIR/<split>/shard-NNNNN.parquet`: whole episodes in plan order,
/// the training split's statistics gathered on the way; `done` after each episode.
#[allow(clippy::too_many_arguments)]
fn write_split(
    dataset_dir: &Path,
    manifest: &DatasetManifest,
    split: Split,
    episodes: &[&PlannedEpisode],
    out: &Path,
    opts: &ExportOptions,
    train: &mut TrainStats,
    done: &dyn Fn(),
) -> Result<Vec<WrittenFile>> {
    let header = serde_json::to_string(&ShardHeader::new(manifest, split))
        .map_err(|e| Error::Usage(format!("shard header does not serialize: {e}")))?;
    let schema: SchemaRef = Arc::new(
        shard_schema().with_metadata(HashMap::from([(METADATA_KEY.into(), header.clone())])),
    );
    let props = super::parquet_props(
        &[
            col::IMAGE_LEFT,
            col::IMAGE_RIGHT,
            col::GLOBAL_LEFT,
            col::GLOBAL_RIGHT,
        ],
        vec![(METADATA_KEY.into(), header)],
    );
    let mut index = 0i64;
    let estimate = |p: &&PlannedEpisode| {
        let source = std::fs::metadata(dataset_dir.join(&p.entry.parquet))
            .map(|m| m.len())
            .unwrap_or(0);
        source + u64::from(p.entry.frames) * 2 * GLOBAL_BYTES as u64
    };
    write_rolling(
        out,
        |n| format!("{}/shard-{n:05}.parquet", split.as_str()),
        episodes,
        opts.shard_target_bytes,
        estimate,
        &schema,
        &props,
        |p| {
            let loaded = load_episode(dataset_dir, manifest, p, true)?;
            if split == Split::Train {
                add_train_stats(train, &loaded, &loaded.parquet_path)?;
            }
            let batches = episode_batches(&schema, p, index, manifest.fps, &loaded)?;
            index += loaded.table.frames.len() as i64;
            done();
            Ok(batches)
        },
    )
}

/// One episode's rows in batches of [`BATCH_ROWS`]; its first row has `index` `first_index`.
fn episode_batches(
    schema: &SchemaRef,
    p: &PlannedEpisode,
    first_index: i64,
    fps: u32,
    loaded: &super::LoadedEpisode,
) -> Result<Vec<RecordBatch>> {
    let frames = &loaded.table.frames;
    let mut batches = Vec::new();
    for (chunk_no, chunk) in frames.chunks(BATCH_ROWS).enumerate() {
        let start = chunk_no * BATCH_ROWS;
        let imgs = &loaded.images[start..start + chunk.len()];
        let globals = |eye: usize| -> Vec<&[u8]> {
            imgs.iter()
                .map(|i| i[eye].global.as_deref().unwrap_or(&[]))
                .collect()
        };
        batches.push(batch(
            schema,
            &p.entry.id,
            p.index as i64,
            first_index + start as i64,
            fps,
            chunk,
            [globals(0), globals(1)],
        )?);
    }
    Ok(batches)
}

/// `manifest.json` of the written shards.
fn shards_manifest(
    dataset_dir: &Path,
    manifest: &DatasetManifest,
    opts: &ExportOptions,
    splits: Ordered<SplitInfo>,
    shards: Vec<ShardInfo>,
) -> Result<ShardsManifest> {
    let (dataset_sha, _) = gazeline_formats::dataset::sha256_file(
        &dataset_dir.join(gazeline_formats::dataset::MANIFEST_FILE),
    )?;
    Ok(ShardsManifest {
        format: SHARDS_FORMAT.into(),
        gazeline_version: env!("CARGO_PKG_VERSION").into(),
        source_dataset_sha256: dataset_sha,
        task: manifest.task.clone(),
        fps: manifest.fps,
        subtask_names: manifest.subtask_names.clone(),
        state_names: STATE_NAMES.iter().map(|s| s.to_string()).collect(),
        gaze_names: GAZE_NAMES.iter().map(|s| s.to_string()).collect(),
        image: ImageInfo {
            width_px: manifest.width_px,
            height_px: manifest.height_px,
            encoding: manifest.image_encoding.as_str().into(),
        },
        global_image: GlobalImageInfo {
            width_px: GLOBAL_SIDE_PX,
            height_px: GLOBAL_SIDE_PX,
            layout: "rgb8, row-major HWC".into(),
            resize: "mean of each block when the size is a multiple of 64, else bilinear".into(),
        },
        target_shard_bytes: opts.shard_target_bytes,
        splits,
        shards,
        stats_file: STATS_FILE.into(),
    })
}

impl TrainStats {
    fn new() -> TrainStats {
        TrainStats {
            state: ExactStats::new(STATE_DIM),
            action: ExactStats::new(STATE_DIM),
            gaze_left: ExactStats::new(2),
            gaze_right: ExactStats::new(2),
            images: Default::default(),
            episodes: 0,
            frames: 0,
        }
    }

    /// `stats.json`: each feature that has values, numeric ones first.
    fn finish(self) -> ShardsStats {
        let mut features = Ordered::default();
        for (name, s) in [
            (col::STATE, self.state.finish()),
            (col::ACTION, self.action.finish()),
            (col::GAZE_LEFT_PX, self.gaze_left.finish()),
            (col::GAZE_RIGHT_PX, self.gaze_right.finish()),
        ] {
            if let Some(s) = s {
                features.push(name, s);
            }
        }
        for (name, p) in IMAGE_FEATURES.iter().zip(&self.images) {
            if let Some(s) = p.finish() {
                features.push(*name, s);
            }
        }
        ShardsStats {
            format: SHARDS_FORMAT.into(),
            split: Split::Train.as_str().into(),
            episodes: self.episodes,
            frames: self.frames,
            features,
        }
    }
}

fn add_train_stats(
    train: &mut TrainStats,
    loaded: &super::LoadedEpisode,
    path: &Path,
) -> Result<()> {
    let bad = |column: &str, row: usize, d: usize| {
        Error::invalid(
            path,
            format!("column `{column}`, row {row}, dimension {d}: expected a finite number"),
        )
    };
    let f64s = |v: &[f32]| v.iter().map(|&x| f64::from(x)).collect::<Vec<_>>();
    for (row, f) in loaded.table.frames.iter().enumerate() {
        train
            .state
            .push(&f64s(&f.state))
            .map_err(|d| bad(col::STATE, row, d))?;
        if !f.action_is_pad {
            train
                .action
                .push(&f64s(&f.action))
                .map_err(|d| bad(col::ACTION, row, d))?;
        }
        if let Some(g) = &f.gaze_left_px {
            train
                .gaze_left
                .push(&f64s(g))
                .map_err(|d| bad(col::GAZE_LEFT_PX, row, d))?;
        }
        if let Some(g) = &f.gaze_right_px {
            train
                .gaze_right
                .push(&f64s(g))
                .map_err(|d| bad(col::GAZE_RIGHT_PX, row, d))?;
        }
    }
    for eyes in &loaded.images {
        train.images[0].absorb(&eyes[0].stats);
        train.images[1].absorb(&eyes[1].stats);
        train.images[2].absorb(&eyes[0].global_stats);
        train.images[3].absorb(&eyes[1].global_stats);
    }
    train.episodes += 1;
    train.frames += loaded.table.frames.len() as u64;
    Ok(())
}

fn fixed_list(values: Vec<f32>, n: i32, nulls: Option<NullBuffer>) -> Result<ArrayRef> {
    let item = Arc::new(Field::new_list_field(DataType::Float32, false));
    FixedSizeListArray::try_new(item, n, Arc::new(Float32Array::from(values)), nulls)
        .map(|a| Arc::new(a) as ArrayRef)
        .map_err(|e| Error::Usage(format!("building a shard column: {e}")))
}

/// Gaze column: invalid rows are null (their slots hold zeros).
fn gaze_column(frames: &[Frame], get: impl Fn(&Frame) -> Option<[f32; 2]>) -> Result<ArrayRef> {
    let valid: Vec<bool> = frames.iter().map(|f| get(f).is_some()).collect();
    let values = frames
        .iter()
        .flat_map(|f| get(f).unwrap_or([0.0, 0.0]))
        .collect();
    fixed_list(values, 2, Some(NullBuffer::from(valid)))
}

fn batch(
    schema: &SchemaRef,
    episode_id: &str,
    episode_index: i64,
    first_index: i64,
    fps: u32,
    frames: &[Frame],
    globals: [Vec<&[u8]>; 2],
) -> Result<RecordBatch> {
    let n = frames.len();
    let fixed_binary = |rows: &[&[u8]]| -> Result<ArrayRef> {
        if rows.iter().any(|r| r.len() != GLOBAL_BYTES) {
            return Err(Error::Usage("global image missing (a gazeline bug)".into()));
        }
        let buffer = Buffer::from(rows.concat());
        FixedSizeBinaryArray::try_new(GLOBAL_BYTES as i32, buffer, None)
            .map(|a| Arc::new(a) as ArrayRef)
            .map_err(|e| Error::Usage(format!("building a shard column: {e}")))
    };
    let columns: Vec<ArrayRef> = vec![
        Arc::new(StringArray::from(vec![episode_id; n])),
        Arc::new(Int64Array::from(vec![episode_index; n])),
        Arc::new(Int64Array::from_iter_values(
            frames.iter().map(|f| i64::from(f.frame_index)),
        )),
        Arc::new(Int64Array::from_iter_values(
            (0..n as i64).map(|i| first_index + i),
        )),
        Arc::new(Float64Array::from_iter_values(
            frames.iter().map(|f| f.timestamp_s(fps)),
        )),
        Arc::new(Int16Array::from_iter(
            frames.iter().map(|f| f.subtask_index.map(i16::from)),
        )),
        fixed_list(
            frames.iter().flat_map(|f| f.state).collect(),
            STATE_DIM as i32,
            None,
        )?,
        fixed_list(
            frames.iter().flat_map(|f| f.action).collect(),
            STATE_DIM as i32,
            None,
        )?,
        Arc::new(BooleanArray::from_iter(
            frames.iter().map(|f| Some(f.action_is_pad)),
        )),
        gaze_column(frames, |f| f.gaze_left_px)?,
        gaze_column(frames, |f| f.gaze_right_px)?,
        Arc::new(BooleanArray::from_iter(
            frames.iter().map(|f| Some(f.gaze_left_px.is_some())),
        )),
        Arc::new(BooleanArray::from_iter(
            frames.iter().map(|f| Some(f.gaze_right_px.is_some())),
        )),
        Arc::new(BooleanArray::from_iter(
            frames.iter().map(|f| Some(f.camera_stale)),
        )),
        Arc::new(BooleanArray::from_iter(
            frames.iter().map(|f| Some(f.state_stale)),
        )),
        Arc::new(BinaryArray::from_iter_values(
            frames.iter().map(|f| f.image_left.as_slice()),
        )),
        Arc::new(BinaryArray::from_iter_values(
            frames.iter().map(|f| f.image_right.as_slice()),
        )),
        fixed_binary(&globals[0])?,
        fixed_binary(&globals[1])?,
    ];
    RecordBatch::try_new(schema.clone(), columns)
        .map_err(|e| Error::Usage(format!("building a shard batch (a gazeline bug): {e}")))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample_manifest() -> ShardsManifest {
        let mut splits = Ordered::default();
        splits.push(
            "train",
            SplitInfo {
                episodes: vec!["a".into()],
                frames: 3,
                shards: 1,
            },
        );
        splits.push(
            "val",
            SplitInfo {
                episodes: vec![],
                frames: 0,
                shards: 0,
            },
        );
        ShardsManifest {
            format: SHARDS_FORMAT.into(),
            gazeline_version: "0.1.0".into(),
            source_dataset_sha256: "0".repeat(64),
            task: "replace".into(),
            fps: 5,
            subtask_names: vec!["pick".into()],
            state_names: STATE_NAMES.iter().map(|s| s.to_string()).collect(),
            gaze_names: GAZE_NAMES.iter().map(|s| s.to_string()).collect(),
            image: ImageInfo {
                width_px: 256,
                height_px: 256,
                encoding: "jpeg".into(),
            },
            global_image: GlobalImageInfo {
                width_px: 64,
                height_px: 64,
                layout: "rgb8, row-major HWC".into(),
                resize: "box".into(),
            },
            target_shard_bytes: 1 << 20,
            splits,
            shards: vec![ShardInfo {
                path: "train/shard-00000.parquet".into(),
                split: "train".into(),
                episodes: vec!["a".into()],
                rows: 3,
                bytes: 1234,
                sha256: "f".repeat(64),
            }],
            stats_file: STATS_FILE.into(),
        }
    }

    #[test]
    fn manifest_reads_back_as_written_in_its_key_order() {
        let tmp = tempfile::tempdir().unwrap();
        let m = sample_manifest();
        write_json(tmp.path(), MANIFEST_FILE, &m).unwrap();
        let path = tmp.path().join(MANIFEST_FILE);
        let back = read_manifest(&path).unwrap();
        assert_eq!(back, m);
        // Rewritten from what was read: the same bytes (the splits keep their order).
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(serde_json::to_string_pretty(&back).unwrap() + "\n", text);
        assert_eq!(read_format(&path).as_deref(), Some(SHARDS_FORMAT));
    }

    #[test]
    fn a_manifest_with_a_missing_field_names_the_file_and_the_field() {
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join(MANIFEST_FILE);
        let text = serde_json::to_string_pretty(&sample_manifest())
            .unwrap()
            .replace("      \"sha256\": \"ffffffffffffffffffffffffffffffffffffffffffffffffffffffffffffffff\"\n", "");
        let text = text.replace("\"bytes\": 1234,", "\"bytes\": 1234");
        std::fs::write(&path, text).unwrap();
        let err = read_manifest(&path).unwrap_err().to_string();
        assert!(err.starts_with(&format!("{}:", path.display())), "{err}");
        assert!(
            err.contains("expected a gazeline-shards/1 manifest.json")
                && err.contains("missing field `sha256`"),
            "{err}"
        );
        // The format alone still reads: the folder is recognised as shards.
        assert_eq!(read_format(&path).as_deref(), Some(SHARDS_FORMAT));
        std::fs::write(&path, "{\"format\": 3}").unwrap();
        assert_eq!(read_format(&path), None);
    }

    #[test]
    fn a_stats_file_of_another_shape_names_the_file() {
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join(STATS_FILE);
        std::fs::write(
            &path,
            "{\"format\": \"gazeline-shards/1\", \"split\": \"train\"}\n",
        )
        .unwrap();
        let err = read_stats(&path).unwrap_err().to_string();
        assert!(err.starts_with(&format!("{}:1:", path.display())), "{err}");
        assert!(err.contains("missing field `episodes`"), "{err}");
    }

    #[test]
    fn shard_header_keeps_the_bytes_of_the_untyped_header() {
        let header = ShardHeader {
            format: SHARDS_FORMAT.into(),
            fps: 5,
            gaze_names: GAZE_NAMES.iter().map(|s| s.to_string()).collect(),
            height_px: 240,
            image_encoding: "png".into(),
            split: "val".into(),
            state_names: STATE_NAMES.iter().map(|s| s.to_string()).collect(),
            subtask_names: vec!["a".into(), "b".into()],
            task: "replace".into(),
            width_px: 320,
        };
        // What the header was before it had a type: a `json!` object (sorted keys).
        let untyped = serde_json::json!({
            "format": SHARDS_FORMAT,
            "split": "val",
            "fps": 5,
            "task": "replace",
            "subtask_names": ["a", "b"],
            "state_names": STATE_NAMES,
            "gaze_names": GAZE_NAMES,
            "width_px": 320,
            "height_px": 240,
            "image_encoding": "png",
        })
        .to_string();
        assert_eq!(serde_json::to_string(&header).unwrap(), untyped);
        let path = Path::new("train/shard-00000.parquet");
        let meta = HashMap::from([(METADATA_KEY.to_string(), untyped)]);
        assert_eq!(ShardHeader::from_metadata(path, &meta).unwrap(), header);
        let meta = HashMap::from([(METADATA_KEY.to_string(), "{\"fps\": 5}".to_string())]);
        let err = ShardHeader::from_metadata(path, &meta)
            .unwrap_err()
            .to_string();
        assert!(
            err.starts_with("train/shard-00000.parquet: \"gazeline\" header")
                && err.contains("missing field"),
            "{err}"
        );
        let err = ShardHeader::from_metadata(path, &HashMap::new())
            .unwrap_err()
            .to_string();
        assert_eq!(
            err,
            "train/shard-00000.parquet: no \"gazeline\" header in the schema metadata"
        );
    }
}
