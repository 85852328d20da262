//! The dataset folder and its manifest, `DATASET/dataset.json`: episodes, feature names and
//! units, fps, split settings, exact statistics and the gazeline version.
//!
//! `ingest --shard K/N` runs on several machines whose output folders are merged by copying
//! them together, so nothing but per-episode files is authoritative: each episode has
//! `episodes/<id>.json` (its [`EpisodeEntry`]) next to `episodes/<id>.parquet` and `.mcap`, and
//! [`rebuild_manifest`] makes `dataset.json` from them. The manifest depends only on the set of
//! episode files, not on the order they were written or merged in: the same files give the
//! same bytes.

use std::collections::BTreeMap;
use std::path::{Component, Path};

use serde::{Deserialize, Serialize};

use crate::frame_table::{
    self as frame_table, col, frame_schema, image_encoding_serde, FrameTableMeta, Images, STATE_DIM,
};
use gazeline_base::error::{Error, IoContext, Result};
pub use gazeline_base::fsutil::sha256_file;
use gazeline_base::fsutil::write_bytes_atomic;
use gazeline_base::geometry::EULER_CONVENTION;
use gazeline_base::stats::{FeatureStats, StatsAccumulator};
use gazeline_session::episode::{Episode, SubtaskBoundary, STATE_NAMES};
use gazeline_session::ImageEncoding;
pub use gazeline_session::{SourceFile, Split};

/// The `format` value of `dataset.json`.
pub const DATASET_FORMAT: &str = "gazeline-dataset/1";
/// The manifest's file name in the dataset folder.
pub const MANIFEST_FILE: &str = "dataset.json";
/// The folder of per-episode files (`<id>.json`, `<id>.parquet`, `<id>.mcap`).
pub const EPISODES_DIR: &str = "episodes";
/// The folder of the ingest reports (`<id>.json`). Not under [`EPISODES_DIR`], where every
/// `.json` is an entry.
pub const REPORTS_DIR: &str = "reports";

/// The record a sharded ingest (`ingest --shard K/N`) leaves in its folder: the shard, the
/// options, and the SHA-256 of every file it holds, which `gazeline merge` checks.
pub const SHARD_FILE: &str = "shard.json";
/// The shard history `gazeline merge` leaves in the merged folder (beside `dataset.json`, which
/// stays byte-identical to a single-process ingest's).
pub const MERGE_FILE: &str = "merge.json";

/// Where episode `id`'s entry is, relative to the dataset folder: `episodes/<id>.json`.
pub fn entry_rel_path(id: &str) -> String {
    format!("{EPISODES_DIR}/{id}.json")
}

/// `DATASET/dataset.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetManifest {
    /// Always [`DATASET_FORMAT`].
    pub format: String,
    pub gazeline_version: String,
    pub task: String,
    pub subtask_names: Vec<String>,
    pub fps: u32,
    pub width_px: u32,
    pub height_px: u32,
    #[serde(with = "image_encoding_serde")]
    pub image_encoding: ImageEncoding,
    /// One entry per column of the frame table (all but `episode_id`).
    pub features: BTreeMap<String, FeatureSpec>,
    pub euler_convention: String,
    pub split: SplitSettings,
    /// Sorted by id.
    pub episodes: Vec<EpisodeEntry>,
    /// Exact statistics over all episodes: `state` (all frames), `action` (frames whose action
    /// is not padding), `gaze_left_px` / `gaze_right_px` (frames where that gaze is valid). A
    /// feature with no values at all (no right-eye gaze in the dataset) has no entry.
    pub stats: BTreeMap<String, FeatureStats>,
}

/// What one feature (column) holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FeatureSpec {
    /// `float32`, `float64`, `int16`, `int32`, `int64`, `bool`, `string`, or `image` (encoded
    /// JPEG/PNG bytes; the encoding is the manifest's `image_encoding`).
    pub dtype: String,
    /// `[N]` for vectors, `[1]` for scalars, `[height, width, channels]` for images.
    pub shape: Vec<u32>,
    /// Per-dimension names (`["height", "width", "channels"]` for images).
    pub names: Option<Vec<String>>,
    pub unit: Option<String>,
    pub nullable: bool,
    pub description: String,
}

/// How `gazeline split` assigns episodes; carried here, applied by the split module.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SplitSettings {
    pub seed: u64,
    pub val_fraction: f64,
    /// The scene fact episodes are stratified by (Replace: the plate that held the green apple).
    pub stratify: Option<String>,
}

impl Default for SplitSettings {
    /// The command-line defaults: `--val 0.1 --seed 0`, no stratification.
    fn default() -> Self {
        SplitSettings {
            seed: 0,
            val_fraction: 0.1,
            stratify: None,
        }
    }
}

/// One episode, as listed in `dataset.json` and stored alone in `episodes/<id>.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpisodeEntry {
    /// Names the episode's files; letters, digits, `.`, `_`, `-`, not starting with `.`.
    pub id: String,
    pub session_id: String,
    pub frames: u32,
    /// `frames / fps`.
    pub duration_s: f64,
    /// `None` until `gazeline split` ran.
    pub split: Option<Split>,
    /// The stratum the split used for this episode, if it stratified.
    pub stratum: Option<String>,
    pub subtasks: Vec<SubtaskBoundary>,
    /// The raw session files the episode was made from, with their hashes.
    pub source_files: Vec<SourceFile>,
    /// Paths relative to the dataset folder.
    pub mcap: String,
    pub parquet: String,
    pub report: String,
}

impl EpisodeEntry {
    /// The entry of a freshly ingested episode, with the standard file names
    /// (`episodes/<id>.mcap`, `episodes/<id>.parquet`, `reports/<id>.json`) and no split yet.
    pub fn for_episode(episode: &Episode, source_files: Vec<SourceFile>) -> EpisodeEntry {
        let id = &episode.id;
        EpisodeEntry {
            id: id.clone(),
            session_id: episode.session_id.clone(),
            frames: u32::try_from(episode.frames.len()).unwrap_or(u32::MAX),
            duration_s: episode.duration_s(),
            split: None,
            stratum: None,
            subtasks: episode.subtasks.clone(),
            source_files,
            mcap: format!("{EPISODES_DIR}/{id}.mcap"),
            parquet: format!("{EPISODES_DIR}/{id}.parquet"),
            report: format!("{REPORTS_DIR}/{id}.json"),
        }
    }
}

/// Write `DATASET/episodes/<id>.json` atomically.
pub fn write_episode_entry(dataset_dir: &Path, entry: &EpisodeEntry) -> Result<()> {
    let path = dataset_dir.join(entry_rel_path(&entry.id));
    check_entry(&path, "", entry, None)?;
    write_bytes_atomic(&path, to_json(&path, entry)?.as_bytes())
}

/// Read one `episodes/<id>.json`, checking it on its own (the id must match the file name).
pub fn read_episode_entry(path: &Path) -> Result<EpisodeEntry> {
    let text = std::fs::read_to_string(path).at(path)?;
    let entry: EpisodeEntry = from_json(path, &text)?;
    check_entry(path, "", &entry, None)?;
    let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or("");
    if stem != entry.id {
        return Err(Error::invalid(
            path,
            format!(
                "field `id`: `{}`, expected `{stem}` (the file name)",
                entry.id
            ),
        ));
    }
    Ok(entry)
}

/// Read and validate `DATASET/dataset.json`.
pub fn load_manifest(dataset_dir: &Path) -> Result<DatasetManifest> {
    let path = dataset_dir.join(MANIFEST_FILE);
    let text = std::fs::read_to_string(&path).at(&path)?;
    let manifest: DatasetManifest = from_json(&path, &text)?;
    check_manifest(&path, &manifest)?;
    Ok(manifest)
}

/// Write `DATASET/dataset.json` atomically, after validating it.
pub fn write_manifest(dataset_dir: &Path, manifest: &DatasetManifest) -> Result<()> {
    let path = dataset_dir.join(MANIFEST_FILE);
    check_manifest(&path, manifest)?;
    write_bytes_atomic(&path, to_json(&path, manifest)?.as_bytes())
}

/// The paths of `episodes/*.json`, sorted; an error when there are none.
fn episode_entry_paths(dataset_dir: &Path) -> Result<Vec<std::path::PathBuf>> {
    let episodes_dir = dataset_dir.join(EPISODES_DIR);
    let mut entry_paths = Vec::new();
    for item in std::fs::read_dir(&episodes_dir).at(&episodes_dir)? {
        let path = item.at(&episodes_dir)?.path();
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
        // Dot files include write_atomic's temp files of a writer still at work.
        if name.ends_with(".json") && !name.starts_with('.') && path.is_file() {
            entry_paths.push(path);
        }
    }
    entry_paths.sort();
    if entry_paths.is_empty() {
        return Err(Error::invalid(
            &episodes_dir,
            "no episode entries (<id>.json); ingest some sessions first",
        ));
    }
    Ok(entry_paths)
}

/// All episode entries of a dataset folder, sorted by id.
pub fn load_episode_entries(dataset_dir: &Path) -> Result<Vec<EpisodeEntry>> {
    episode_entry_paths(dataset_dir)?
        .iter()
        .map(|p| read_episode_entry(p))
        .collect()
}

/// The entry of episode `id`, if the dataset has one.
pub fn load_episode_entry(dataset_dir: &Path, id: &str) -> Result<EpisodeEntry> {
    read_episode_entry(&dataset_dir.join(entry_rel_path(id)))
}

/// Make `dataset.json` from `episodes/*.json` and the Parquet files they name: the header from
/// the frame tables (which must agree on task, fps, frame size, encoding and names), the
/// episodes sorted by id, and exact statistics over all of them. Writes it atomically and
/// returns it.
pub fn rebuild_manifest(dataset_dir: &Path, split: &SplitSettings) -> Result<DatasetManifest> {
    let entry_paths = episode_entry_paths(dataset_dir)?;
    let mut episodes = Vec::with_capacity(entry_paths.len());
    let mut header: Option<(std::path::PathBuf, FrameTableMeta)> = None;
    let mut state = StatsAccumulator::new(STATE_DIM);
    let mut action = StatsAccumulator::new(STATE_DIM);
    let mut gaze_left = StatsAccumulator::new(2);
    let mut gaze_right = StatsAccumulator::new(2);

    for entry_path in &entry_paths {
        let entry = read_episode_entry(entry_path)?;
        let parquet_path = dataset_dir.join(&entry.parquet);
        let table = frame_table::read_episode_with(&parquet_path, Images::Skip)?;
        check_entry_against_table(
            entry_path,
            &entry,
            &parquet_path,
            &table.meta,
            table.frames.len(),
        )?;
        match &header {
            None => header = Some((parquet_path.clone(), table.meta.clone())),
            Some((first_path, first)) => {
                same_header(&parquet_path, &table.meta, first_path, first)?
            }
        }
        let stats_err = |column: &str, row: usize, e: gazeline_base::stats::StatsInputError| {
            Error::invalid(&parquet_path, format!("column `{column}`, row {row}: {e}"))
        };
        for (row, frame) in table.frames.iter().enumerate() {
            state
                .push(&frame.state)
                .map_err(|e| stats_err(col::STATE, row, e))?;
            if !frame.action_is_pad {
                action
                    .push(&frame.action)
                    .map_err(|e| stats_err(col::ACTION, row, e))?;
            }
            if let Some(g) = &frame.gaze_left_px {
                gaze_left
                    .push(g)
                    .map_err(|e| stats_err(col::GAZE_LEFT_PX, row, e))?;
            }
            if let Some(g) = &frame.gaze_right_px {
                gaze_right
                    .push(g)
                    .map_err(|e| stats_err(col::GAZE_RIGHT_PX, row, e))?;
            }
        }
        episodes.push(entry);
    }
    // entry_paths is non-empty, so the first episode set the header.
    let Some((_, meta)) = header else {
        return Err(Error::invalid(
            dataset_dir.join(EPISODES_DIR),
            "no episode entries",
        ));
    };

    let mut stats = BTreeMap::new();
    for (name, acc) in [
        (col::STATE, state),
        (col::ACTION, action),
        (col::GAZE_LEFT_PX, gaze_left),
        (col::GAZE_RIGHT_PX, gaze_right),
    ] {
        if let Some(s) = acc.finish() {
            stats.insert(name.to_string(), s);
        }
    }

    let manifest = DatasetManifest {
        format: DATASET_FORMAT.to_string(),
        gazeline_version: env!("CARGO_PKG_VERSION").to_string(),
        task: meta.task,
        subtask_names: meta.subtask_names,
        fps: meta.fps,
        width_px: meta.width_px,
        height_px: meta.height_px,
        image_encoding: meta.image_encoding,
        features: features(meta.width_px, meta.height_px),
        euler_convention: meta.euler_convention,
        split: split.clone(),
        episodes,
        stats,
    };
    write_manifest(dataset_dir, &manifest)?;
    Ok(manifest)
}

/// The `features` map: every column of the frame table but `episode_id`, from the same field
/// metadata (unit, names, description) the Parquet schema carries.
pub fn features(width_px: u32, height_px: u32) -> BTreeMap<String, FeatureSpec> {
    use arrow::datatypes::DataType;
    let mut out = BTreeMap::new();
    for field in frame_schema().fields() {
        if field.name() == col::EPISODE_ID {
            continue;
        }
        let meta = field.metadata();
        let names: Option<Vec<String>> =
            meta.get("names").and_then(|n| serde_json::from_str(n).ok());
        let (dtype, shape, names) = match field.data_type() {
            DataType::Binary => (
                "image".to_string(),
                vec![height_px, width_px, 3],
                Some(vec!["height".into(), "width".into(), "channels".into()]),
            ),
            DataType::FixedSizeList(item, n) => (
                dtype_name(item.data_type()),
                vec![u32::try_from(*n).unwrap_or(0)],
                names,
            ),
            other => (dtype_name(other), vec![1], names),
        };
        out.insert(
            field.name().clone(),
            FeatureSpec {
                dtype,
                shape,
                names,
                unit: meta.get("unit").cloned(),
                nullable: field.is_nullable(),
                description: meta.get("description").cloned().unwrap_or_default(),
            },
        );
    }
    out
}

fn dtype_name(data_type: &arrow::datatypes::DataType) -> String {
    use arrow::datatypes::DataType;
    match data_type {
        DataType::Utf8 => "string",
        DataType::Boolean => "bool",
        DataType::Int16 => "int16",
        DataType::Int32 => "int32",
        DataType::Int64 => "int64",
        DataType::Float32 => "float32",
        DataType::Float64 => "float64",
        _ => "unknown",
    }
    .to_string()
}

fn to_json<T: Serialize>(path: &Path, value: &T) -> Result<String> {
    serde_json::to_string_pretty(value)
        .map(|s| s + "\n")
        .map_err(|e| Error::invalid(path, format!("does not serialize: {e}")))
}

/// Parse JSON naming the file and line on error. Floats read back to the last bit because
/// serde_json is built with `float_roundtrip` (without it about one in ten 17-digit numbers
/// comes back one unit off, and a manifest would not read back as written).
pub(crate) fn from_json<T: for<'de> Deserialize<'de>>(path: &Path, text: &str) -> Result<T> {
    serde_json::from_str::<T>(text).map_err(|e| Error::parse(path, e.line() as u64, e.to_string()))
}

fn field_err(path: &Path, field: &str, message: impl std::fmt::Display) -> Error {
    Error::invalid(path, format!("field `{field}`: {message}"))
}

fn check_id(path: &Path, field: &str, id: &str) -> Result<()> {
    let ok = !id.is_empty()
        && !id.starts_with('.')
        && id
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-'));
    if ok {
        Ok(())
    } else {
        Err(field_err(
            path,
            field,
            format!("`{id}`, expected letters, digits, `.`, `_`, `-` (not starting with `.`)"),
        ))
    }
}

/// A path inside the dataset folder: relative, no `..`.
fn check_relative(path: &Path, field: &str, value: &str) -> Result<()> {
    let p = Path::new(value);
    let ok = !value.is_empty() && p.components().all(|c| matches!(c, Component::Normal(_)));
    if ok {
        Ok(())
    } else {
        Err(field_err(
            path,
            field,
            format!("`{value}`, expected a relative path inside the dataset folder"),
        ))
    }
}

/// Checks of one entry; `prefix` names it in the manifest (`episodes[3].`), and `header`
/// (fps, subtask names) adds the checks that need the dataset's header.
fn check_entry(
    path: &Path,
    prefix: &str,
    entry: &EpisodeEntry,
    header: Option<(u32, &[String])>,
) -> Result<()> {
    let f = |name: &str| format!("{prefix}{name}");
    check_id(path, &f("id"), &entry.id)?;
    if entry.frames == 0 {
        return Err(field_err(path, &f("frames"), "0, expected > 0"));
    }
    if !entry.duration_s.is_finite() || entry.duration_s <= 0.0 {
        return Err(field_err(
            path,
            &f("duration_s"),
            format!("{}, expected > 0", entry.duration_s),
        ));
    }
    for (name, value) in [
        ("mcap", &entry.mcap),
        ("parquet", &entry.parquet),
        ("report", &entry.report),
    ] {
        check_relative(path, &f(name), value)?;
    }
    for (i, source) in entry.source_files.iter().enumerate() {
        let ok = source.sha256.len() == 64
            && source
                .sha256
                .chars()
                .all(|c| c.is_ascii_digit() || ('a'..='f').contains(&c));
        if !ok {
            return Err(field_err(
                path,
                &f(&format!("source_files[{i}].sha256")),
                format!("`{}`, expected 64 lowercase hex digits", source.sha256),
            ));
        }
    }
    let mut previous: Option<u32> = None;
    for (i, boundary) in entry.subtasks.iter().enumerate() {
        let field = f(&format!("subtasks[{i}]"));
        if boundary.start_frame >= entry.frames {
            return Err(field_err(
                path,
                &format!("{field}.start_frame"),
                format!(
                    "{}, expected < frames = {}",
                    boundary.start_frame, entry.frames
                ),
            ));
        }
        if previous.is_some_and(|p| boundary.start_frame <= p) {
            return Err(field_err(
                path,
                &format!("{field}.start_frame"),
                format!(
                    "{}, expected after the previous boundary",
                    boundary.start_frame
                ),
            ));
        }
        previous = Some(boundary.start_frame);
        if let Some((_, names)) = header {
            if !names.contains(&boundary.subtask) {
                return Err(field_err(
                    path,
                    &format!("{field}.subtask"),
                    format!("`{}`, expected one of {names:?}", boundary.subtask),
                ));
            }
        }
    }
    if let Some((fps, _)) = header {
        let expected = f64::from(entry.frames) / f64::from(fps);
        // JSON keeps it to the last bit or one below; allow for a rounding.
        if (entry.duration_s - expected).abs() > 1e-9 * expected.max(1.0) {
            return Err(field_err(
                path,
                &f("duration_s"),
                format!("{}, expected frames / fps = {expected}", entry.duration_s),
            ));
        }
    }
    Ok(())
}

fn check_entry_against_table(
    entry_path: &Path,
    entry: &EpisodeEntry,
    parquet_path: &Path,
    meta: &FrameTableMeta,
    rows: usize,
) -> Result<()> {
    let mismatch = |field: &str, entry_value: String, table_value: String| {
        field_err(
            entry_path,
            field,
            format!(
                "{entry_value}, but {} has {table_value}",
                parquet_path.display()
            ),
        )
    };
    if meta.episode_id != entry.id {
        return Err(mismatch(
            "id",
            entry.id.clone(),
            format!("episode_id `{}`", meta.episode_id),
        ));
    }
    if meta.session_id != entry.session_id {
        return Err(mismatch(
            "session_id",
            entry.session_id.clone(),
            format!("session_id `{}`", meta.session_id),
        ));
    }
    if rows != entry.frames as usize {
        return Err(mismatch(
            "frames",
            entry.frames.to_string(),
            format!("{rows} rows"),
        ));
    }
    if meta.subtasks != entry.subtasks {
        return Err(mismatch(
            "subtasks",
            format!("{:?}", entry.subtasks),
            format!(
                "subtasks {:?}; rewrite both after segmenting",
                meta.subtasks
            ),
        ));
    }
    check_entry(entry_path, "", entry, Some((meta.fps, &meta.subtask_names)))
}

/// All episodes of a dataset share the header of the first (sorted by id).
fn same_header(
    path: &Path,
    meta: &FrameTableMeta,
    first_path: &Path,
    first: &FrameTableMeta,
) -> Result<()> {
    let pairs: [(&str, String, String); 7] = [
        ("task", meta.task.clone(), first.task.clone()),
        ("fps", meta.fps.to_string(), first.fps.to_string()),
        (
            "width_px",
            meta.width_px.to_string(),
            first.width_px.to_string(),
        ),
        (
            "height_px",
            meta.height_px.to_string(),
            first.height_px.to_string(),
        ),
        (
            "image_encoding",
            meta.image_encoding.as_str().to_string(),
            first.image_encoding.as_str().to_string(),
        ),
        (
            "subtask_names",
            format!("{:?}", meta.subtask_names),
            format!("{:?}", first.subtask_names),
        ),
        (
            "euler_convention",
            meta.euler_convention.clone(),
            first.euler_convention.clone(),
        ),
    ];
    for (field, value, expected) in pairs {
        if value != expected {
            return Err(Error::invalid(
                path,
                format!(
                    "metadata `{field}` is {value}, but {} has {expected}; one dataset holds one \
                     task at one rate and frame size",
                    first_path.display()
                ),
            ));
        }
    }
    Ok(())
}

fn check_manifest(path: &Path, m: &DatasetManifest) -> Result<()> {
    if m.format != DATASET_FORMAT {
        return Err(field_err(
            path,
            "format",
            format!("`{}`, expected `{DATASET_FORMAT}`", m.format),
        ));
    }
    if m.fps == 0 {
        return Err(field_err(path, "fps", "0, expected > 0"));
    }
    if m.width_px == 0 || m.height_px == 0 {
        return Err(field_err(
            path,
            "width_px",
            format!(
                "{}x{}, expected a non-empty frame size",
                m.width_px, m.height_px
            ),
        ));
    }
    for (i, name) in m.subtask_names.iter().enumerate() {
        if name.is_empty() || m.subtask_names[..i].contains(name) {
            return Err(field_err(
                path,
                &format!("subtask_names[{i}]"),
                format!("`{name}`, expected a non-empty name not used before"),
            ));
        }
    }
    if m.euler_convention.is_empty() {
        return Err(field_err(path, "euler_convention", "empty"));
    }
    if m.euler_convention != EULER_CONVENTION {
        tracing::debug!(
            "{}: euler_convention differs from this gazeline's: {}",
            path.display(),
            m.euler_convention
        );
    }
    if !(0.0..=1.0).contains(&m.split.val_fraction) {
        return Err(field_err(
            path,
            "split.val_fraction",
            format!("{}, expected a number in [0, 1]", m.split.val_fraction),
        ));
    }
    for name in [col::STATE, col::ACTION] {
        let spec = m
            .features
            .get(name)
            .ok_or_else(|| field_err(path, &format!("features.{name}"), "missing"))?;
        let expected: Vec<String> = STATE_NAMES.iter().map(|s| s.to_string()).collect();
        if spec.shape != [STATE_DIM as u32] || spec.names.as_ref() != Some(&expected) {
            return Err(field_err(
                path,
                &format!("features.{name}"),
                format!(
                    "shape {:?} names {:?}, expected [{STATE_DIM}] and {expected:?}",
                    spec.shape, spec.names
                ),
            ));
        }
    }
    for (i, entry) in m.episodes.iter().enumerate() {
        if i > 0 && m.episodes[i - 1].id >= entry.id {
            return Err(field_err(
                path,
                &format!("episodes[{i}].id"),
                format!("`{}`, expected ids sorted and unique", entry.id),
            ));
        }
        check_entry(
            path,
            &format!("episodes[{i}]."),
            entry,
            Some((m.fps, &m.subtask_names)),
        )?;
    }
    for (name, stats) in &m.stats {
        let field = format!("stats.{name}");
        let spec = m
            .features
            .get(name)
            .ok_or_else(|| field_err(path, &field, "no such feature in `features`"))?;
        let dim: u32 = spec.shape.iter().product();
        if stats.count == 0 {
            return Err(field_err(
                path,
                &format!("{field}.count"),
                "0, expected > 0",
            ));
        }
        for (key, values) in stats.vectors() {
            if values.len() != dim as usize || values.iter().any(|v| !v.is_finite()) {
                return Err(field_err(
                    path,
                    &format!("{field}.{key}"),
                    format!("{} values, expected {dim} finite numbers", values.len()),
                ));
            }
        }
        for d in 0..dim as usize {
            let ordered = [
                stats.min[d],
                stats.q01[d],
                stats.q10[d],
                stats.q50[d],
                stats.q90[d],
                stats.q99[d],
                stats.max[d],
            ];
            if ordered.windows(2).any(|w| w[0] > w[1]) || stats.std[d] < 0.0 {
                return Err(field_err(
                    path,
                    &field,
                    format!("dimension {d}: expected min <= q01 <= ... <= q99 <= max and std >= 0"),
                ));
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame_table::{fixtures, write_episode};

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() <= 1e-12 * b.abs().max(1.0)
    }

    /// Two episodes: "a" with states 0, 1, 2 and "b" with 10, 11 (every dimension alike),
    /// gaze valid on 3 of the 5 frames.
    fn make_dataset(dir: &Path) {
        let a = fixtures::episode("a", 0.0, &[Some([10.0, 20.0]), None, Some([30.0, 40.0])]);
        let mut b = fixtures::episode("b", 10.0, &[Some([50.0, 60.0]), None]);
        b.has_right_gaze = false;
        for f in &mut b.frames {
            f.gaze_right_px = None;
        }
        for episode in [&b, &a] {
            let entry = EpisodeEntry::for_episode(
                episode,
                vec![SourceFile {
                    path: "gazedata.gz".into(),
                    sha256: "0".repeat(64),
                    bytes: 1,
                }],
            );
            write_episode(&dir.join(&entry.parquet), episode).unwrap();
            write_episode_entry(dir, &entry).unwrap();
        }
    }

    #[test]
    fn rebuild_computes_exact_stats_over_all_episodes() {
        let dir = tempfile::tempdir().unwrap();
        make_dataset(dir.path());
        let m = rebuild_manifest(dir.path(), &SplitSettings::default()).unwrap();

        assert_eq!(
            m.episodes.iter().map(|e| e.id.as_str()).collect::<Vec<_>>(),
            ["a", "b"]
        );
        assert_eq!((m.fps, m.width_px, m.task.as_str()), (10, 8, "replace"));
        assert_eq!(m.episodes[1].frames, 2);
        assert_eq!(m.episodes[1].duration_s, 0.2);

        // state: values 0, 1, 2, 10, 11 in every dimension.
        let s = &m.stats["state"];
        assert_eq!(s.count, 5);
        assert!(close(s.mean[0], 4.8));
        // deviations -4.8 -3.8 -2.8 5.2 6.2: squares sum to 110.8, / 5 = 22.16.
        assert!(close(s.std[9], 22.16f64.sqrt()));
        assert_eq!((s.min[3], s.max[3], s.q50[3]), (0.0, 11.0, 2.0));
        assert!(close(s.q01[0], 0.04)); // h = 0.04 between 0 and 1
        assert!(close(s.q10[0], 0.4));
        assert!(close(s.q90[0], 10.6)); // h = 3.6 between 10 and 11
        assert!(close(s.q99[0], 10.96));

        // action: the two pad frames are left out, the rest are all 1.
        let a = &m.stats["action"];
        assert_eq!((a.count, a.mean[0], a.std[0], a.q01[0]), (3, 1.0, 0.0, 1.0));

        // gaze_left_px over the 3 valid frames: x 10, 30, 50; y 20, 40, 60.
        let g = &m.stats["gaze_left_px"];
        assert_eq!(g.count, 3);
        assert_eq!((g.mean[0], g.mean[1]), (30.0, 40.0));
        assert!(close(g.std[0], (800.0f64 / 3.0).sqrt()));
        assert_eq!((g.q50[0], g.min[1], g.max[1]), (30.0, 20.0, 60.0));
        // gaze_right_px: only episode "a" has it (x + 0.5): 10.5, 30.5.
        let r = &m.stats["gaze_right_px"];
        assert_eq!((r.count, r.mean[0]), (2, 20.5));

        assert_eq!(
            m.features["state"].names.as_ref().unwrap()[9],
            "gripper_closure"
        );
        assert_eq!(m.features["image_left"].shape, [8, 8, 3]);
        assert_eq!(m.features["gaze_left_px"].unit.as_deref(), Some("px"));
    }

    #[test]
    fn manifest_round_trips_and_rebuilds_to_the_same_bytes() {
        let dir = tempfile::tempdir().unwrap();
        make_dataset(dir.path());
        let split = SplitSettings {
            seed: 7,
            val_fraction: 0.25,
            stratify: Some("green_plate".into()),
        };
        let built = rebuild_manifest(dir.path(), &split).unwrap();
        let first = std::fs::read(dir.path().join(MANIFEST_FILE)).unwrap();
        assert_eq!(load_manifest(dir.path()).unwrap(), built);

        let again = rebuild_manifest(dir.path(), &split).unwrap();
        assert_eq!(again, built);
        assert_eq!(
            std::fs::read(dir.path().join(MANIFEST_FILE)).unwrap(),
            first
        );
    }

    #[test]
    fn split_fields_are_carried() {
        let dir = tempfile::tempdir().unwrap();
        make_dataset(dir.path());
        let path = dir.path().join("episodes/a.json");
        let mut entry = read_episode_entry(&path).unwrap();
        entry.split = Some(Split::Val);
        entry.stratum = Some("plate_1".into());
        write_episode_entry(dir.path(), &entry).unwrap();
        let m = rebuild_manifest(dir.path(), &SplitSettings::default()).unwrap();
        assert_eq!(m.episodes[0].split, Some(Split::Val));
        assert_eq!(m.episodes[1].split, None);
        let text = std::fs::read_to_string(dir.path().join(MANIFEST_FILE)).unwrap();
        assert!(text.contains("\"split\": \"val\""), "{text}");
        assert!(text.contains("\"stratum\": \"plate_1\""));
    }

    #[test]
    fn bad_manifest_names_file_and_field() {
        let dir = tempfile::tempdir().unwrap();
        make_dataset(dir.path());
        rebuild_manifest(dir.path(), &SplitSettings::default()).unwrap();
        let path = dir.path().join(MANIFEST_FILE);
        let text = std::fs::read_to_string(&path).unwrap();

        std::fs::write(&path, text.replace("\"fps\": 10", "\"fps\": 0")).unwrap();
        let err = load_manifest(dir.path()).unwrap_err().to_string();
        assert!(
            err.contains("dataset.json") && err.contains("field `fps`"),
            "{err}"
        );

        std::fs::write(&path, text.replace("\"frames\": 2,", "\"frames\": 5,")).unwrap();
        let err = load_manifest(dir.path()).unwrap_err().to_string();
        assert!(err.contains("field `episodes[1].duration_s`"), "{err}");

        std::fs::write(&path, text.replace("\"fps\": 10", "\"fsp\": 10")).unwrap();
        let err = load_manifest(dir.path()).unwrap_err().to_string();
        assert!(err.contains("unknown field `fsp`"), "{err}");
    }

    #[test]
    fn entry_that_disagrees_with_its_parquet_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        make_dataset(dir.path());
        let mut entry = read_episode_entry(&dir.path().join("episodes/b.json")).unwrap();
        entry.frames = 3;
        entry.duration_s = 0.3;
        write_episode_entry(dir.path(), &entry).unwrap();
        let err = rebuild_manifest(dir.path(), &SplitSettings::default())
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("b.json") && err.contains("field `frames`") && err.contains("2 rows"),
            "{err}"
        );
    }

    #[test]
    fn entry_file_name_must_match_id() {
        let dir = tempfile::tempdir().unwrap();
        make_dataset(dir.path());
        std::fs::copy(
            dir.path().join("episodes/a.json"),
            dir.path().join("episodes/c.json"),
        )
        .unwrap();
        let err = rebuild_manifest(dir.path(), &SplitSettings::default())
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("c.json") && err.contains("field `id`"),
            "{err}"
        );
    }

    #[test]
    fn json_floats_read_back_to_the_last_bit() {
        let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
        let values: Vec<f64> = (0..20_000)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                (x >> 11) as f64 / (1u64 << 53) as f64 * 100.0 - 50.0
            })
            .collect();
        let text = serde_json::to_string(&values).unwrap();
        let back: Vec<f64> = from_json(Path::new("floats.json"), &text).unwrap();
        assert!(back
            .iter()
            .zip(&values)
            .all(|(a, b)| a.to_bits() == b.to_bits()));
    }

    #[test]
    fn sha256_of_a_known_string() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("abc.txt");
        std::fs::write(&path, b"abc").unwrap();
        let (hex, bytes) = sha256_file(&path).unwrap();
        assert_eq!(bytes, 3);
        assert_eq!(
            hex,
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }
}
