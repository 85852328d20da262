//! `gazeline export`: a dataset folder to the files other tools read.
//!
//! - [`shards`]: the training shards of gazeline's own gaze and policy models (Parquet per split,
//!   whole episodes, 64x64 global images made once, `manifest.json` with hashes, `stats.json`
//!   of the training split).
//! - [`lerobot`]: LeRobot datasets, v3.0 (lerobot >= 0.4) and v2.1 (lerobot 0.3.x, openpi,
//!   GR00T), with camera frames as `image` features, exact statistics, the split and the
//!   subtasks. The two versions do not load each other's layout (lerobot >= 0.4 refuses v2.x,
//!   0.3.x cannot read v3), and consumers pinned to 0.3 still need v2.1, so both are written.
//!
//! Every export streams: one episode is in memory at a time (plus, for the exact quantiles, the
//! numeric values of the features, 8 bytes each). Episodes go train first, then val, each by
//! id, so `episode_index` K.. are the validation episodes. The same dataset gives the same
//! bytes: nothing depends on the clock, the output path or the thread count.

use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use arrow::datatypes::SchemaRef;
use arrow::record_batch::RecordBatch;
use parquet::arrow::ArrowWriter;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::metadata::KeyValue;
use parquet::file::properties::{EnabledStatistics, WriterProperties};
use parquet::schema::types::ColumnPath;
use rayon::prelude::*;
use serde::de::{DeserializeOwned, MapAccess, Visitor};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use gazeline_base::error::{Error, Result};
use gazeline_base::fsutil::write_atomic;
use gazeline_formats::dataset::{self, DatasetManifest, EpisodeEntry, Split};
use gazeline_formats::frame_table::{self as frame_table, EpisodeTable};

pub mod images;
pub mod lerobot;
pub mod merge;
pub mod shards;
pub mod stats;

pub use gazeline_base::video::{available as video_available, EncodeSettings, VideoCodec};

use images::FrameImage;

/// What `export` writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum ExportFormat {
    #[serde(rename = "shards")]
    Shards,
    #[serde(rename = "lerobot-v3")]
    LerobotV3,
    #[serde(rename = "lerobot-v2.1")]
    LerobotV21,
}

impl ExportFormat {
    pub fn as_str(self) -> &'static str {
        match self {
            ExportFormat::Shards => "shards",
            ExportFormat::LerobotV3 => "lerobot-v3",
            ExportFormat::LerobotV21 => "lerobot-v2.1",
        }
    }
}

impl std::fmt::Display for ExportFormat {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for ExportFormat {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "shards" => Ok(ExportFormat::Shards),
            "lerobot-v3" | "lerobot-v3.0" => Ok(ExportFormat::LerobotV3),
            "lerobot-v2.1" | "lerobot-v21" => Ok(ExportFormat::LerobotV21),
            other => Err(format!(
                "unknown export format `{other}`, expected shards, lerobot-v3 or lerobot-v2.1"
            )),
        }
    }
}

/// Settings of one export.
#[derive(Debug, Clone)]
pub struct ExportOptions {
    pub format: ExportFormat,
    /// Shards: start a new shard before an episode would take it past this size.
    pub shard_target_bytes: u64,
    /// LeRobot v3: `data_files_size_in_mb` (written to `info.json`).
    pub data_file_size_mb: u64,
    /// Show a progress bar over the episodes.
    pub progress: bool,
    /// LeRobot: cameras as MP4 `video` features encoded with these settings (`None`: `image`
    /// features, the stored JPEG/PNG bytes in the data files).
    pub video: Option<EncodeSettings>,
    /// LeRobot v3: `video_files_size_in_mb`, where a camera's next video file starts.
    pub video_file_size_mb: u64,
    /// LeRobot: the release the export is made for (where subtasks go, which `info.json` keys).
    pub lerobot_release: LerobotRelease,
    /// LeRobot: the names and layout of the gaze features.
    pub gaze_names: GazeNames,
    /// Export only this share of the episodes (a contiguous range of the export order), with
    /// the record `gazeline merge` needs ([`merge::EXPORT_SHARD_FILE`]).
    pub shard: Option<gazeline_base::shard::Shard>,
}

/// A LeRobot release line (`0.3` .. `0.7`): what an export is written for. Releases before
/// 0.4 read v2.1 only, 0.4 and later v3.0 only; 0.6 added the language columns
/// (`language_persistent`, `language_events`) that carry subtasks beside the task.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
pub struct LerobotRelease {
    pub minor: u32,
}

impl LerobotRelease {
    /// The newest release gazeline's exports were checked against.
    pub const NEWEST: LerobotRelease = LerobotRelease { minor: 7 };
    /// The last release line that reads v2.1.
    pub const V21: LerobotRelease = LerobotRelease { minor: 3 };

    /// The default for a format: the newest release that reads it.
    pub fn default_for(format: ExportFormat) -> LerobotRelease {
        match format {
            ExportFormat::LerobotV21 => LerobotRelease::V21,
            _ => LerobotRelease::NEWEST,
        }
    }

    /// Whether the release has the language columns (0.6 and later).
    pub fn has_language_columns(self) -> bool {
        self.minor >= 6
    }

    /// Whether `format` loads in this release; the error says which to choose instead.
    pub fn check(self, format: ExportFormat) -> std::result::Result<(), String> {
        match format {
            ExportFormat::LerobotV21 if self.minor >= 4 => Err(format!(
                "lerobot {self} reads v3.0 only: use --format lerobot-v3 (or --lerobot-version 0.3)"
            )),
            ExportFormat::LerobotV3 if self.minor < 4 => Err(format!(
                "lerobot {self} reads v2.1 only: use --format lerobot-v2.1"
            )),
            _ => Ok(()),
        }
    }
}

impl std::fmt::Display for LerobotRelease {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "0.{}", self.minor)
    }
}

impl FromStr for LerobotRelease {
    type Err = String;
    /// `0.4`, `0.4.4`, `v0.7.1`: the major and minor matter, the patch level does not.
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        let bad = || {
            format!(
                "`{s}` is not a LeRobot release: expected 0.3 to 0.{} (for example 0.4 or 0.7.1)",
                LerobotRelease::NEWEST.minor
            )
        };
        let mut parts = s.trim_start_matches('v').split('.');
        let (Some("0"), Some(minor)) = (parts.next(), parts.next()) else {
            return Err(bad());
        };
        let minor: u32 = minor.parse().map_err(|_| bad())?;
        if !(3..=LerobotRelease::NEWEST.minor).contains(&minor) {
            return Err(bad());
        }
        Ok(LerobotRelease { minor })
    }
}

/// Names and layout of the gaze features of a LeRobot export.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum GazeNames {
    /// gazeline's: `gaze.left_px` (pixels), `gaze.left_norm` ([-1, 1]), `gaze.valid`, and the
    /// right eye's when the dataset has one.
    Gazeline,
    /// The AV-ALOHA datasets' ("Look, Focus, Act"): top-level `left_eye` and `right_eye`,
    /// float32 (2,) in [-1, 1] of each eye's image, filled across invalid frames; cameras
    /// `observation.images.zed_cam_left|right`.
    AvAloha,
}

impl FromStr for GazeNames {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "gazeline" => Ok(GazeNames::Gazeline),
            "av-aloha" | "av_aloha" => Ok(GazeNames::AvAloha),
            other => Err(format!(
                "unknown gaze layout `{other}`: expected gazeline or av-aloha"
            )),
        }
    }
}

impl GazeNames {
    pub fn as_str(self) -> &'static str {
        match self {
            GazeNames::Gazeline => "gazeline",
            GazeNames::AvAloha => "av-aloha",
        }
    }
}

impl ExportOptions {
    /// The command-line defaults: 256 MB shards, 100 MB v3 data files and 200 MB video files
    /// (LeRobot's defaults), images, the newest LeRobot release that reads the format.
    pub fn new(format: ExportFormat) -> ExportOptions {
        ExportOptions {
            format,
            shard_target_bytes: 256 * 1024 * 1024,
            data_file_size_mb: 100,
            progress: false,
            video: None,
            video_file_size_mb: 200,
            lerobot_release: LerobotRelease::default_for(format),
            gaze_names: GazeNames::Gazeline,
            shard: None,
        }
    }
}

/// What an export wrote, for the one-screen summary.
#[derive(Debug, Clone, Serialize)]
pub struct ExportSummary {
    pub format: ExportFormat,
    pub out: PathBuf,
    pub episodes: usize,
    pub train_episodes: usize,
    pub val_episodes: usize,
    pub frames: u64,
    /// Every file written, relative to `out`, with its size.
    pub files: Vec<(String, u64)>,
    /// Things the user should know (unassigned episodes exported as train, ...).
    pub notes: Vec<String>,
}

/// One episode in export order.
#[derive(Debug, Clone)]
pub struct PlannedEpisode {
    /// Position in the export (LeRobot `episode_index`): train first, then val.
    pub index: usize,
    pub entry: EpisodeEntry,
    pub split: Split,
}

/// Written into the export folder before its first file and removed after its last: an
/// export that was killed leaves it, and the next export of the same format takes the
/// folder over (instead of refusing it as "not a gazeline export").
pub const EXPORT_IN_PROGRESS_FILE: &str = ".gazeline-export-in-progress";

/// The format named by the in-progress marker in `out` (`None` without a marker; `Some(None)`
/// when it names no format gazeline knows).
fn read_marker(out: &Path) -> Option<Option<ExportFormat>> {
    let text = std::fs::read_to_string(out.join(EXPORT_IN_PROGRESS_FILE)).ok()?;
    Some(ExportFormat::from_str(text.trim()).ok())
}

/// Export `dataset_dir` to `out` in `opts.format` (only a share of the episodes with
/// `opts.shard`).
pub fn run(dataset_dir: &Path, out: &Path, opts: &ExportOptions) -> Result<ExportSummary> {
    let manifest = dataset::load_manifest(dataset_dir)?;
    let (full_plan, mut notes) = plan(&manifest);
    if full_plan.is_empty() {
        return Err(Error::invalid(
            dataset_dir.join(dataset::MANIFEST_FILE),
            "the dataset has no episodes; nothing to export",
        ));
    }
    if opts.format != ExportFormat::Shards {
        opts.lerobot_release
            .check(opts.format)
            .map_err(Error::Usage)?;
    } else if opts.video.is_some() {
        return Err(Error::Usage(
            "--video is for the LeRobot formats; training shards keep the stored frames".into(),
        ));
    }
    if opts.shard.is_some() && opts.video.is_some() {
        return Err(Error::Usage(
            "--shard with --video is not supported yet: `gazeline merge` joins image exports; \
             export the merged dataset with --video in one process"
                .into(),
        ));
    }
    let (plan, first) = match opts.shard {
        Some(shard) => merge::select(shard, &full_plan),
        None => (full_plan.clone(), 0),
    };
    prepare_out(out, opts.format)?;
    let marker = out.join(EXPORT_IN_PROGRESS_FILE);
    gazeline_base::fsutil::write_bytes_atomic(&marker, format!("{}\n", opts.format).as_bytes())?;
    let (mut files, pixels) = if plan.is_empty() {
        (Vec::new(), Vec::new())
    } else {
        match opts.format {
            ExportFormat::Shards => shards::write(dataset_dir, &manifest, &plan, out, opts)?,
            ExportFormat::LerobotV21 | ExportFormat::LerobotV3 => {
                let written = lerobot::write(dataset_dir, &manifest, &plan, out, opts)?;
                notes.extend(written.notes);
                (written.files, written.pixels)
            }
        }
    };
    if let Some(shard) = opts.shard {
        files.push(merge::write_shard_record(
            dataset_dir,
            out,
            opts,
            shard,
            merge::ShardPlan {
                full: full_plan.len(),
                first,
                plan: &plan,
            },
            &pixels,
            &files,
        )?);
        notes.push(format!(
            "shard {}/{} of the export: episodes {}..{} of {}; join the shards with `gazeline merge`",
            shard.k,
            shard.n,
            first,
            first + plan.len(),
            full_plan.len()
        ));
    }
    {
        use gazeline_base::error::IoContext;
        std::fs::remove_file(&marker).at(&marker)?;
    }
    let val_episodes = plan.iter().filter(|p| p.split == Split::Val).count();
    if val_episodes == 0 && opts.shard.is_none() {
        notes.push("no validation episodes: run `gazeline split` to hold some out".into());
    }
    Ok(ExportSummary {
        format: opts.format,
        out: out.to_path_buf(),
        episodes: plan.len(),
        train_episodes: plan.len() - val_episodes,
        val_episodes,
        frames: plan.iter().map(|p| u64::from(p.entry.frames)).sum(),
        files,
        notes,
    })
}

/// Train episodes (and unassigned ones, with a note), then val, each sorted by id.
pub fn plan(manifest: &DatasetManifest) -> (Vec<PlannedEpisode>, Vec<String>) {
    let mut sorted: Vec<&EpisodeEntry> = manifest.episodes.iter().collect();
    sorted.sort_by(|a, b| a.id.cmp(&b.id));
    let unassigned = sorted.iter().filter(|e| e.split.is_none()).count();
    let mut notes = Vec::new();
    if unassigned > 0 {
        notes.push(format!(
            "{unassigned} episode(s) without a split side exported as train"
        ));
    }
    let side = |e: &EpisodeEntry| e.split.unwrap_or(Split::Train);
    let plan = [Split::Train, Split::Val]
        .into_iter()
        .flat_map(|s| sorted.iter().filter(move |e| side(e) == s))
        .enumerate()
        .map(|(index, e)| PlannedEpisode {
            index,
            entry: (*e).clone(),
            split: side(e),
        })
        .collect();
    (plan, notes)
}

/// The output folder must be new, empty, or an earlier export of the same format, finished or
/// interrupted (whose files are then replaced). Anything else is refused rather than
/// overwritten. The lock file and temp files of gazeline's own writers do not count.
pub(crate) fn prepare_out(out: &Path, format: ExportFormat) -> Result<()> {
    use gazeline_base::error::IoContext;
    if !out.exists() {
        return std::fs::create_dir_all(out).at(out);
    }
    if !out.is_dir() {
        return Err(Error::invalid(out, "exists and is not a folder"));
    }
    let mut others = false;
    for item in std::fs::read_dir(out).at(out)? {
        let name = item.at(out)?.file_name();
        let name = name.to_string_lossy();
        if name != gazeline_base::lock::LOCK_FILE
            && !name.starts_with(gazeline_base::fsutil::TEMP_PREFIX)
        {
            others = true;
        }
    }
    if !others {
        return Ok(());
    }
    let found = match read_marker(out) {
        Some(marker) => marker,
        // A shard export with no episodes holds only its shard record.
        None => detect(out).or_else(|| merge::record_format(out)),
    };
    match found {
        Some(found) if found == format => {
            for name in owned_paths(format) {
                let p = out.join(name);
                if p.is_dir() {
                    std::fs::remove_dir_all(&p).at(&p)?;
                } else if p.is_file() {
                    std::fs::remove_file(&p).at(&p)?;
                }
            }
            Ok(())
        }
        Some(found) => Err(Error::invalid(
            out,
            format!("holds a {found} export; choose another --out for {format}"),
        )),
        None => Err(Error::invalid(
            out,
            "exists, is not empty and is not a gazeline export; choose another --out",
        )),
    }
}

/// What an export of `format` owns in its folder (removed before it is written again).
fn owned_paths(format: ExportFormat) -> &'static [&'static str] {
    match format {
        ExportFormat::Shards => &[
            shards::MANIFEST_FILE,
            shards::STATS_FILE,
            "train",
            "val",
            merge::EXPORT_SHARD_FILE,
        ],
        ExportFormat::LerobotV3 | ExportFormat::LerobotV21 => &[
            lerobot::DATA_DIR,
            lerobot::META_DIR,
            lerobot::VIDEOS_DIR,
            "images",
            merge::EXPORT_SHARD_FILE,
        ],
    }
}

/// Which export `dir` holds, from its content: a shards `manifest.json`, or a LeRobot
/// `meta/info.json` (any LeRobot dataset, not only gazeline's). Only the format field is read,
/// so a damaged manifest is still recognised (and `verify` names what is wrong with it).
pub fn detect(dir: &Path) -> Option<ExportFormat> {
    if shards::read_format(&dir.join(shards::MANIFEST_FILE)).as_deref()
        == Some(shards::SHARDS_FORMAT)
    {
        return Some(ExportFormat::Shards);
    }
    match lerobot::read_codebase_version(&dir.join(lerobot::INFO_FILE))?.as_str() {
        v if v.starts_with("v3.") => Some(ExportFormat::LerobotV3),
        v if v.starts_with("v2.") => Some(ExportFormat::LerobotV21),
        _ => None,
    }
}

/// A source episode with its frames decoded: per frame, left and right.
pub(crate) struct LoadedEpisode {
    pub table: EpisodeTable,
    pub images: Vec<[FrameImage; 2]>,
    pub parquet_path: PathBuf,
}

/// Read one episode's frame table (images included), check it against the manifest, and
/// decode its frames in parallel (statistics, and the global images when `with_global`).
pub(crate) fn load_episode(
    dataset_dir: &Path,
    manifest: &DatasetManifest,
    planned: &PlannedEpisode,
    with_global: bool,
) -> Result<LoadedEpisode> {
    let parquet_path = dataset_dir.join(&planned.entry.parquet);
    let table = frame_table::read_episode(&parquet_path)?;
    let m = &table.meta;
    let header_mismatch = |what: &str, found: String, expected: String| {
        Error::invalid(
            &parquet_path,
            format!("{what} is {found}, but dataset.json says {expected}"),
        )
    };
    if m.fps != manifest.fps {
        return Err(header_mismatch(
            "fps",
            m.fps.to_string(),
            manifest.fps.to_string(),
        ));
    }
    if (m.width_px, m.height_px) != (manifest.width_px, manifest.height_px) {
        return Err(header_mismatch(
            "the frame size",
            format!("{}x{}", m.width_px, m.height_px),
            format!("{}x{}", manifest.width_px, manifest.height_px),
        ));
    }
    if m.subtask_names != manifest.subtask_names {
        return Err(header_mismatch(
            "subtask_names",
            format!("{:?}", m.subtask_names),
            format!("{:?}", manifest.subtask_names),
        ));
    }
    if table.frames.len() != planned.entry.frames as usize {
        return Err(header_mismatch(
            "the frame count",
            table.frames.len().to_string(),
            planned.entry.frames.to_string(),
        ));
    }
    let (w, h) = (m.width_px, m.height_px);
    let images = table
        .frames
        .par_iter()
        .map(|f| {
            let eye = |bytes: &[u8], column: &str| {
                images::analyze(bytes, w, h, with_global).map_err(|e| {
                    Error::invalid(
                        &parquet_path,
                        format!("column `{column}`, row {}: {e}", f.frame_index),
                    )
                })
            };
            Ok([
                eye(&f.image_left, frame_table::col::IMAGE_LEFT)?,
                eye(&f.image_right, frame_table::col::IMAGE_RIGHT)?,
            ])
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(LoadedEpisode {
        table,
        images,
        parquet_path,
    })
}

/// One Parquet file written by [`write_rolling`].
#[derive(Debug, Clone)]
pub(crate) struct WrittenFile {
    /// Relative to the export folder, `/`-separated.
    pub rel_path: String,
    /// Positions (in the slice given) of the episodes it holds.
    pub items: Vec<usize>,
    pub rows: u64,
    pub bytes: u64,
    pub sha256: String,
}

/// Write `items` (episodes) into Parquet files named `rel_path(file_number)`, one row group per
/// item, whole items only: a new file starts when the current one holds at least one item and
/// its size plus `estimate(item)` would pass `target_bytes` (0: one item per file).
/// `batches` makes an item's rows (and may update the caller's statistics).
#[allow(clippy::too_many_arguments)]
pub(crate) fn write_rolling<E>(
    out: &Path,
    rel_path: impl Fn(usize) -> String,
    items: &[E],
    target_bytes: u64,
    estimate: impl Fn(&E) -> u64,
    schema: &SchemaRef,
    props: &WriterProperties,
    mut batches: impl FnMut(&E) -> Result<Vec<RecordBatch>>,
) -> Result<Vec<WrittenFile>> {
    let mut files = Vec::new();
    let mut next = 0usize;
    while next < items.len() {
        let rel = rel_path(files.len());
        let path = out.join(&rel);
        let mut written = WrittenFile {
            rel_path: rel,
            items: Vec::new(),
            rows: 0,
            bytes: 0,
            sha256: String::new(),
        };
        write_atomic(&path, |w: &mut BufWriter<&mut std::fs::File>| {
            let parquet_err = |e: parquet::errors::ParquetError| {
                Error::invalid(&path, format!("writing Parquet: {e}"))
            };
            let mut writer = ArrowWriter::try_new(w, schema.clone(), Some(props.clone()))
                .map_err(parquet_err)?;
            while let Some(item) = items.get(next) {
                let size = writer.bytes_written() as u64;
                if !written.items.is_empty() && size + estimate(item) > target_bytes {
                    break;
                }
                for batch in batches(item)? {
                    written.rows += batch.num_rows() as u64;
                    writer.write(&batch).map_err(parquet_err)?;
                }
                // Ends the row group: one per episode.
                writer.flush().map_err(parquet_err)?;
                written.items.push(next);
                next += 1;
            }
            writer.close().map_err(parquet_err)?;
            Ok(())
        })?;
        let (sha256, bytes) = dataset::sha256_file(&path)?;
        written.sha256 = sha256;
        written.bytes = bytes;
        files.push(written);
    }
    Ok(files)
}

/// Writer settings of every export's Parquet: zstd, no row-group size limit (row groups end at
/// each episode), no dictionaries or statistics on the encoded image columns, and the given
/// key-value metadata.
pub(crate) fn parquet_props(
    binary_columns: &[&str],
    key_value: Vec<(String, String)>,
) -> WriterProperties {
    // Level 3 is valid for zstd; `try_new` only fails outside 1..=22.
    let zstd = ZstdLevel::try_new(3).unwrap_or_default();
    let mut props = WriterProperties::builder()
        .set_compression(Compression::ZSTD(zstd))
        .set_max_row_group_row_count(None)
        .set_max_row_group_bytes(None);
    if !key_value.is_empty() {
        props = props.set_key_value_metadata(Some(
            key_value
                .into_iter()
                .map(|(k, v)| KeyValue::new(k, v))
                .collect(),
        ));
    }
    for c in binary_columns {
        let path = ColumnPath::from(c.split('.').map(String::from).collect::<Vec<_>>());
        props = props
            .set_column_dictionary_enabled(path.clone(), false)
            .set_column_statistics_enabled(path, EnabledStatistics::None);
    }
    props.build()
}

/// A JSON object whose keys keep the order they were pushed in (serde_json's own map sorts).
#[derive(Debug, Clone, PartialEq)]
pub struct Ordered<T>(pub Vec<(String, T)>);

impl<T> Default for Ordered<T> {
    fn default() -> Self {
        Ordered(Vec::new())
    }
}

impl<T> Ordered<T> {
    pub fn push(&mut self, key: impl Into<String>, value: T) {
        self.0.push((key.into(), value));
    }

    /// The entries in file (push) order.
    pub fn iter(&self) -> impl Iterator<Item = (&str, &T)> {
        self.0.iter().map(|(k, v)| (k.as_str(), v))
    }
}

impl<T: Serialize> Serialize for Ordered<T> {
    fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        use serde::ser::SerializeMap;
        let mut map = s.serialize_map(Some(self.0.len()))?;
        for (k, v) in &self.0 {
            map.serialize_entry(k, v)?;
        }
        map.end()
    }
}

/// Reads an object back in file order, keeping every key (a repeated one too).
impl<'de, T: Deserialize<'de>> Deserialize<'de> for Ordered<T> {
    fn deserialize<D: Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        struct OrderedVisitor<T>(std::marker::PhantomData<T>);
        impl<'de, T: Deserialize<'de>> Visitor<'de> for OrderedVisitor<T> {
            type Value = Ordered<T>;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a JSON object")
            }
            fn visit_map<A: MapAccess<'de>>(
                self,
                mut map: A,
            ) -> std::result::Result<Self::Value, A::Error> {
                let mut out = Vec::with_capacity(map.size_hint().unwrap_or(0));
                while let Some(entry) = map.next_entry()? {
                    out.push(entry);
                }
                Ok(Ordered(out))
            }
        }
        d.deserialize_map(OrderedVisitor(std::marker::PhantomData))
    }
}

/// Read a JSON file an export wrote as `T`; the error names the file, the line and what the
/// file should hold (`what`). Floats read back to the last bit (serde_json's `float_roundtrip`).
pub(crate) fn read_json<T: DeserializeOwned>(path: &Path, what: &str) -> Result<T> {
    use gazeline_base::error::IoContext;
    let text = std::fs::read_to_string(path).at(path)?;
    serde_json::from_str(&text)
        .map_err(|e| Error::parse(path, e.line() as u64, format!("expected {what}: {e}")))
}

/// Pretty JSON with a final newline, written atomically; returns (relative path, bytes).
pub(crate) fn write_json<T: Serialize>(out: &Path, rel: &str, value: &T) -> Result<(String, u64)> {
    let path = out.join(rel);
    let text = serde_json::to_string_pretty(value)
        .map_err(|e| Error::invalid(&path, format!("does not serialize: {e}")))?
        + "\n";
    gazeline_base::fsutil::write_bytes_atomic(&path, text.as_bytes())?;
    Ok((rel.to_string(), text.len() as u64))
}

/// One screen about what was written.
pub fn render_summary(s: &ExportSummary) -> String {
    let total: u64 = s.files.iter().map(|(_, b)| b).sum();
    let mut text = format!(
        "exported {} episodes ({} train, {} val), {} frames as {} to {}\n  {} files, {:.1} MB\n",
        s.episodes,
        s.train_episodes,
        s.val_episodes,
        s.frames,
        s.format,
        s.out.display(),
        s.files.len(),
        total as f64 / 1e6
    );
    const SHOWN: usize = 12;
    for (path, bytes) in s.files.iter().take(SHOWN) {
        text += &format!("  {path:<56} {:>10.1} kB\n", *bytes as f64 / 1e3);
    }
    if s.files.len() > SHOWN {
        text += &format!("  ... and {} more files\n", s.files.len() - SHOWN);
    }
    for n in &s.notes {
        text += &format!("note: {n}\n");
    }
    text
}
