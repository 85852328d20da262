//! Where everything of a LeRobot dataset lies, in both versions: the folders, the metadata
//! files, the chunk size and the schema-metadata keys. Its own file because every other part
//! (the data and video writers, the metadata, the read-back) and the callers outside
//! (`verify`, `inspect`, `merge`) name these paths, and none of them should need the others.

/// `robot_type` in `info.json`.
pub const ROBOT_TYPE: &str = "ur5";
/// v2.1: episodes per chunk folder; v3.0: files per chunk folder.
pub const CHUNKS_SIZE: usize = 1000;
/// The folder of the data files (`data/chunk-NNN/...`).
pub const DATA_DIR: &str = "data";
/// The folder of the video files (`--video`).
pub const VIDEOS_DIR: &str = "videos";
/// gazeline's side file: the dataset's task name, the release targeted, the gaze layout, and
/// the video settings with the pixel error they gave.
pub const GAZELINE_FILE: &str = "meta/gazeline.json";
/// LeRobot's column of subtask, plan and memory rows, repeated on every frame of an episode.
pub const LANGUAGE_PERSISTENT: &str = "language_persistent";
/// LeRobot's column of rows that happen at one frame (none from gazeline).
pub const LANGUAGE_EVENTS: &str = "language_events";
/// The folder of the metadata files.
pub const META_DIR: &str = "meta";
/// The dataset's declaration: version, counts, fps, splits, features.
pub const INFO_FILE: &str = "meta/info.json";
/// Statistics over all episodes (v3 reads it; v2.1 aggregates `episodes_stats.jsonl`).
pub const STATS_FILE: &str = "meta/stats.json";
/// The side file with the episode lists of each split.
pub const SPLITS_FILE: &str = "meta/splits.json";
/// v2.1: one line per task.
pub const TASKS_JSONL_FILE: &str = "meta/tasks.jsonl";
/// v2.1: one line per episode (index, tasks, length).
pub const EPISODES_JSONL_FILE: &str = "meta/episodes.jsonl";
/// v2.1: one line per episode with its statistics.
pub const EPISODES_STATS_JSONL_FILE: &str = "meta/episodes_stats.jsonl";
/// v3: the tasks, `task` the pandas index.
pub const TASKS_PARQUET_FILE: &str = "meta/tasks.parquet";
/// v3: one row per episode: where its rows are, its statistics, its subtasks.
pub const EPISODES_PARQUET_FILE: &str = "meta/episodes/chunk-000/file-000.parquet";
/// The schema-metadata key of pandas' own metadata (v3 `tasks.parquet`).
pub const PANDAS_METADATA_KEY: &str = "pandas";
/// Schema-metadata key Hugging Face `datasets` reads the features from.
pub const HF_METADATA_KEY: &str = "huggingface";
