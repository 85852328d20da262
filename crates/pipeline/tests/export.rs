//! `gazeline export`: the written files' layout, schemas and metadata, checked with arrow
//! against LeRobot's rules as `docs/export.md` states them (v3.0 and v2.1 layouts, `info.json`
//! features, per-episode stats); determinism. `inspect` on exports is tested with the inspect
//! crate (`crates/inspect/tests/reports.rs`).
//! (The real-lerobot load is `scripts/check_lerobot_export.py`, see docs/export.md.)

use crate::common::files_under;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use arrow::array::{Array, AsArray};
use arrow::datatypes::{DataType, Float32Type, Int64Type};
use arrow::record_batch::RecordBatch;
use gazeline_export::{self as export, ExportFormat, ExportOptions};
use gazeline_formats::dataset::{self, Split};
use gazeline_pipeline::ingest::{self, IngestOptions};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use serde_json::Value;

/// A 3-episode dataset (2 train, 1 val), made once for all tests.
fn dataset() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let root = tempfile::tempdir().unwrap().keep();
        let sessions = root.join("sessions");
        gazeline_synth::generate(&sessions, 3, 21).unwrap();
        let ds = root.join("ds");
        let opts = IngestOptions {
            val_fraction: 0.34,
            ..IngestOptions::default()
        };
        let s = ingest::run(&[sessions], &ds, &opts).unwrap();
        assert!(s.failures.is_empty());
        ds
    })
}

fn export_to(format: ExportFormat, out: &Path) -> export::ExportSummary {
    export::run(dataset(), out, &ExportOptions::new(format)).unwrap()
}

fn json(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn read_parquet(path: &Path) -> (arrow::datatypes::SchemaRef, Vec<RecordBatch>, usize) {
    let b = ParquetRecordBatchReaderBuilder::try_new(File::open(path).unwrap()).unwrap();
    let schema = b.schema().clone();
    let row_groups = b.metadata().num_row_groups();
    let batches = b.build().unwrap().map(|b| b.unwrap()).collect();
    (schema, batches, row_groups)
}

fn ints(batches: &[RecordBatch], name: &str) -> Vec<i64> {
    batches
        .iter()
        .flat_map(|b| {
            b.column_by_name(name)
                .unwrap()
                .as_primitive::<Int64Type>()
                .values()
                .to_vec()
        })
        .collect()
}

/// Episode ids in export order (train by id, then val by id) and their frame counts.
fn expected_order() -> Vec<(String, Split, u32)> {
    let m = dataset::load_manifest(dataset()).unwrap();
    let mut v: Vec<_> = m
        .episodes
        .iter()
        .map(|e| (e.id.clone(), e.split.unwrap(), e.frames))
        .collect();
    v.sort_by_key(|(id, s, _)| (*s == Split::Val, id.clone()));
    v
}

/// The required columns and the LeRobot types common to v2.1 and v3.0.
fn check_lerobot_data_schema(schema: &arrow::datatypes::Schema, info: &Value) {
    let features = info["features"].as_object().unwrap();
    let mut columns: Vec<&str> = schema.fields().iter().map(|f| f.name().as_str()).collect();
    // Video features live in MP4 files, not in the data files.
    let mut declared: Vec<&str> = features
        .iter()
        .filter(|(_, f)| f["dtype"] != "video")
        .map(|(k, _)| k.as_str())
        .collect();
    columns.sort();
    declared.sort();
    assert_eq!(
        columns, declared,
        "every declared feature is a column and no more"
    );
    let t = |n: &str| schema.field_with_name(n).unwrap().data_type().clone();
    assert_eq!(t("timestamp"), DataType::Float32);
    for c in ["frame_index", "episode_index", "index", "task_index"] {
        assert_eq!(t(c), DataType::Int64, "{c}");
        assert_eq!(features[c]["shape"], serde_json::json!([1]));
        assert_eq!(features[c]["names"], Value::Null);
    }
    for cam in ["observation.images.left", "observation.images.right"] {
        if features[cam]["dtype"] == "video" {
            continue;
        }
        let DataType::Struct(fields) = t(cam) else {
            panic!("{cam} is not a struct")
        };
        assert_eq!(fields[0].name(), "bytes");
        assert_eq!(fields[0].data_type(), &DataType::Binary);
        assert_eq!(fields[1].name(), "path");
        assert_eq!(fields[1].data_type(), &DataType::Utf8);
        assert_eq!(features[cam]["dtype"], "image");
        assert_eq!(features[cam]["shape"], serde_json::json!([256, 256, 3]));
        assert_eq!(
            features[cam]["names"],
            serde_json::json!(["height", "width", "channels"])
        );
    }
    for (c, n) in [
        ("observation.state", 10),
        ("action", 10),
        ("gaze.left_px", 2),
    ] {
        match t(c) {
            DataType::FixedSizeList(item, len) => {
                assert_eq!((item.data_type(), len), (&DataType::Float32, n), "{c}");
            }
            other => panic!("{c}: {other:?}"),
        }
        assert_eq!(features[c]["dtype"], "float32");
        assert_eq!(features[c]["shape"], serde_json::json!([n]));
    }
    assert_eq!(features["observation.state"]["names"][9], "gripper_closure");
    assert_eq!(features["action"]["names"][0], "tcp_x_m");
    // Gaze, validity and raw clocks are not policy inputs.
    for k in declared.iter() {
        let is_policy = k.starts_with("observation") || k.starts_with("action");
        let aux = k.starts_with("gaze.") || k.starts_with("aux.");
        assert!(!(is_policy && aux));
        assert!(!k.contains('/'));
        assert!(!k.contains("image") || features[*k]["dtype"] == "image");
    }
    assert!(features.contains_key("gaze.valid") && features.contains_key("aux.t_camera_device_s"));
}

/// Contiguous indices, frame_index from 0 per episode, timestamp = frame_index / fps.
fn check_rows(batches: &[RecordBatch], fps: f64, first_index: i64) -> Vec<(i64, usize)> {
    let index = ints(batches, "index");
    let frame = ints(batches, "frame_index");
    let episode = ints(batches, "episode_index");
    let ts: Vec<f32> = batches
        .iter()
        .flat_map(|b| {
            b.column_by_name("timestamp")
                .unwrap()
                .as_primitive::<Float32Type>()
                .values()
                .to_vec()
        })
        .collect();
    let mut lengths: Vec<(i64, usize)> = Vec::new();
    for i in 0..index.len() {
        assert_eq!(index[i], first_index + i as i64);
        assert_eq!(ts[i], (frame[i] as f64 / fps) as f32);
        match lengths.last_mut() {
            Some((e, n)) if *e == episode[i] => {
                assert_eq!(frame[i], *n as i64);
                *n += 1;
            }
            _ => {
                assert_eq!(frame[i], 0);
                lengths.push((episode[i], 1));
            }
        }
    }
    lengths
}

/// Each episode's instruction (its task), in export order, from the episode files' headers.
fn instructions() -> Vec<String> {
    let m = dataset::load_manifest(dataset()).unwrap();
    expected_order()
        .iter()
        .map(|(id, _, _)| {
            let e = m.episodes.iter().find(|e| &e.id == id).unwrap();
            gazeline_formats::frame_table::read_episode_meta(&dataset().join(&e.parquet))
                .unwrap()
                .instruction
                .expect("synth sessions carry an instruction")
        })
        .collect()
}

fn strings(batches: &[RecordBatch], name: &str) -> Vec<String> {
    batches
        .iter()
        .flat_map(|b| {
            b.column_by_name(name)
                .unwrap()
                .as_string::<i32>()
                .iter()
                .map(|s| s.unwrap().to_string())
                .collect::<Vec<_>>()
        })
        .collect()
}

fn check_stats_entry(stats: &Value, key: &str, image: bool, quantiles: bool) {
    let s = &stats[key];
    assert!(s.is_object(), "stats for {key}");
    let mut names = vec!["min", "max", "mean", "std"];
    if quantiles {
        names.extend(["q01", "q10", "q50", "q90", "q99"]);
    }
    for n in names {
        let v = s[n].as_array().unwrap_or_else(|| panic!("{key}/{n}"));
        if image {
            assert_eq!(v.len(), 3, "{key}/{n}: 3 channels");
            for c in v {
                let x = c[0][0].as_f64().unwrap();
                assert!((0.0..=1.0).contains(&x), "{key}/{n} in [0, 1]");
            }
        } else {
            assert!(!v.is_empty() && v.iter().all(|x| x.as_f64().unwrap().is_finite()));
        }
    }
    assert_eq!(s["count"].as_array().unwrap().len(), 1);
}

#[test]
fn shards_whole_episodes_manifest_hashes_and_train_stats() {
    let out = tempfile::tempdir().unwrap();
    let summary = export_to(ExportFormat::Shards, out.path());
    let order = expected_order();
    assert_eq!((summary.train_episodes, summary.val_episodes), (2, 1));
    let manifest = json(&out.path().join("manifest.json"));
    assert_eq!(manifest["format"], "gazeline-shards/1");
    let shards = manifest["shards"].as_array().unwrap();
    assert_eq!(
        shards.len(),
        2,
        "one train shard and one val shard at 256 MB"
    );
    for s in shards {
        let path = out.path().join(s["path"].as_str().unwrap());
        let (sha, bytes) = dataset::sha256_file(&path).unwrap();
        assert_eq!(s["sha256"], sha.as_str());
        assert_eq!(s["bytes"], bytes);
        let (schema, batches, row_groups) = read_parquet(&path);
        let eps = s["episodes"].as_array().unwrap();
        assert_eq!(row_groups, eps.len(), "one row group per episode");
        let rows: usize = batches.iter().map(|b| b.num_rows()).sum();
        assert_eq!(s["rows"], rows);
        assert_eq!(
            schema.field_with_name("global_left").unwrap().data_type(),
            &DataType::FixedSizeBinary(64 * 64 * 3)
        );
        // Indices contiguous within the split; episode_index is the export position.
        assert_eq!(
            ints(&batches, "index"),
            (0..rows as i64).collect::<Vec<_>>()
        );
        let first_ep = ints(&batches, "episode_index")[0] as usize;
        assert_eq!(order[first_ep].0, eps[0].as_str().unwrap());
    }
    assert_eq!(shards[0]["split"], "train");
    assert_eq!(shards[0]["path"], "train/shard-00000.parquet");
    assert_eq!(shards[1]["path"], "val/shard-00000.parquet");
    let stats = json(&out.path().join("stats.json"));
    assert_eq!(stats["split"], "train");
    let train_frames: u64 = order
        .iter()
        .filter(|o| o.1 == Split::Train)
        .map(|o| u64::from(o.2))
        .sum();
    assert_eq!(stats["frames"], train_frames);
    assert_eq!(stats["features"]["state"]["count"], train_frames);
    assert_eq!(
        stats["features"]["action"]["count"],
        train_frames - 2,
        "padding excluded"
    );
    for k in ["image_left", "image_right", "global_left", "global_right"] {
        assert_eq!(stats["features"][k]["mean"].as_array().unwrap().len(), 3);
    }
    // Global images are close to the stored ones (a box average keeps the channel means).
    let g = stats["features"]["global_left"]["mean"][0]
        .as_f64()
        .unwrap();
    let s = stats["features"]["image_left"]["mean"][0].as_f64().unwrap();
    assert!((g - s).abs() < 2e-3, "{g} vs {s}");

    // A tiny target size gives one episode per shard.
    let small = tempfile::tempdir().unwrap();
    let opts = ExportOptions {
        shard_target_bytes: 1,
        ..ExportOptions::new(ExportFormat::Shards)
    };
    export::run(dataset(), small.path(), &opts).unwrap();
    let m = json(&small.path().join("manifest.json"));
    assert_eq!(m["shards"].as_array().unwrap().len(), 3);
    assert_eq!(m["shards"][1]["path"], "train/shard-00001.parquet");
}

#[test]
fn lerobot_v21_layout_schema_and_metadata() {
    let out = tempfile::tempdir().unwrap();
    export_to(ExportFormat::LerobotV21, out.path());
    let dir = out.path();
    let order = expected_order();
    let instructions = instructions();
    let info = json(&dir.join("meta/info.json"));
    assert_eq!(info["codebase_version"], "v2.1");
    assert_eq!(info["total_episodes"], 3);
    assert_eq!(info["total_chunks"], 1);
    assert_eq!(info["total_videos"], 0);
    assert_eq!(info["chunks_size"], 1000);
    assert_eq!(info["video_path"], Value::Null);
    assert_eq!(
        info["splits"],
        serde_json::json!({"train": "0:2", "val": "2:3"})
    );
    assert_eq!(
        info["data_path"],
        "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"
    );
    assert_eq!(
        info["features"]["annotation.human.subtask"]["dtype"],
        "int64"
    );
    let fps = info["fps"].as_f64().unwrap();
    let mut first_index = 0i64;
    let episodes: Vec<Value> = std::fs::read_to_string(dir.join("meta/episodes.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    for (e, (_, _, frames)) in order.iter().enumerate() {
        let path = dir.join(format!("data/chunk-000/episode_{e:06}.parquet"));
        let (schema, batches, row_groups) = read_parquet(&path);
        assert_eq!(row_groups, 1);
        check_lerobot_data_schema(&schema, &info);
        let hf: Value = serde_json::from_str(&schema.metadata()["huggingface"]).unwrap();
        let f = &hf["info"]["features"];
        assert_eq!(f["observation.images.left"]["_type"], "Image");
        assert_eq!(f["observation.state"]["_type"], "Sequence");
        assert_eq!(f["observation.state"]["length"], 10);
        assert_eq!(f["observation.state"]["feature"]["dtype"], "float32");
        assert_eq!(
            f["timestamp"],
            serde_json::json!({"dtype": "float32", "_type": "Value"})
        );
        assert!(!schema.metadata()["huggingface"].contains("\"List\""));
        let lengths = check_rows(&batches, fps, first_index);
        assert_eq!(lengths, vec![(e as i64, *frames as usize)]);
        assert_eq!(episodes[e]["length"], *frames);
        assert_eq!(episodes[e]["episode_index"], e);
        let tasks: Vec<Value> = std::fs::read_to_string(dir.join("meta/tasks.jsonl"))
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        let task = |i: i64| tasks[i as usize]["task"].as_str().unwrap().to_string();
        assert_eq!(
            episodes[e]["tasks"],
            serde_json::json!([instructions[e]]),
            "the episode's task is its instruction"
        );
        // Every frame points at the instruction; the annotation at the frame's subtask name.
        assert!(ints(&batches, "task_index")
            .iter()
            .all(|&t| task(t) == instructions[e]));
        let subtasks: Vec<String> = ints(&batches, "annotation.human.subtask")
            .iter()
            .map(|&t| task(t))
            .collect();
        assert_eq!(subtasks.first().unwrap(), "green_pick");
        assert_eq!(subtasks.last().unwrap(), "red_place");
        first_index += *frames as i64;
    }
    let tasks: Vec<Value> = std::fs::read_to_string(dir.join("meta/tasks.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(
        tasks[0],
        serde_json::json!({"task_index": 0, "task": instructions[0]})
    );
    assert!(tasks.iter().any(|t| t["task"] == "green_pick"));
    let gz = json(&dir.join("meta/gazeline.json"));
    assert_eq!(gz["task_name"], "replace");
    assert_eq!(gz["lerobot_release"], "0.3");
    let ep_stats: Vec<Value> = std::fs::read_to_string(dir.join("meta/episodes_stats.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(ep_stats.len(), 3);
    for s in &ep_stats {
        for (key, feature) in info["features"].as_object().unwrap() {
            check_stats_entry(&s["stats"], key, feature["dtype"] == "image", false);
        }
        assert!(
            s["stats"]["action"].get("q01").is_none(),
            "v2.1: min/max/mean/std/count"
        );
    }
    let stats = json(&dir.join("meta/stats.json"));
    check_stats_entry(&stats, "observation.state", false, true);
    let splits = json(&dir.join("meta/splits.json"));
    assert_eq!(splits["train"], serde_json::json!([0, 1]));
    assert_eq!(splits["val"], serde_json::json!([2]));
    assert_eq!(splits["episodes"][2]["episode_id"], order[2].0.as_str());
}

#[test]
fn lerobot_v3_layout_schema_and_metadata() {
    let out = tempfile::tempdir().unwrap();
    export_to(ExportFormat::LerobotV3, out.path());
    let dir = out.path();
    let order = expected_order();
    let instructions = instructions();
    let mut distinct = instructions.clone();
    distinct.dedup();
    let info = json(&dir.join("meta/info.json"));
    assert_eq!(info["codebase_version"], "v3.0");
    assert_eq!(info["data_files_size_in_mb"], 100);
    assert_eq!(info["total_tasks"], distinct.len());
    assert_eq!(
        info["splits"],
        serde_json::json!({"train": "0:2", "val": "2:3"})
    );
    assert!(info.get("total_chunks").is_none());
    let (schema, batches, row_groups) = read_parquet(&dir.join("data/chunk-000/file-000.parquet"));
    assert_eq!(row_groups, 3, "one row group per episode");
    check_lerobot_data_schema(&schema, &info);
    // The newest release: subtasks as language rows, not an annotation column.
    assert!(schema.field_with_name("annotation.human.subtask").is_err());
    assert_eq!(info["features"]["language_persistent"]["dtype"], "language");
    let persistent = batches[0]
        .column_by_name("language_persistent")
        .unwrap()
        .as_list::<i32>();
    let rows = persistent.value(0);
    let rows = rows.as_struct();
    let content: Vec<&str> = rows
        .column_by_name("content")
        .unwrap()
        .as_string::<i32>()
        .iter()
        .map(|s| s.unwrap())
        .collect();
    assert_eq!(
        content,
        ["green_pick", "green_place", "red_pick", "red_place"]
    );
    let style = rows.column_by_name("style").unwrap().as_string::<i32>();
    assert!(style.iter().all(|s| s == Some("subtask")));
    let starts = rows
        .column_by_name("timestamp")
        .unwrap()
        .as_primitive::<Float32Type>();
    assert_eq!(starts.value(0), 0.0);
    // Every frame of the episode carries the same rows.
    assert_eq!(persistent.value(1).len(), 4);
    let events = batches[0]
        .column_by_name("language_events")
        .unwrap()
        .as_list::<i32>();
    assert!((0..events.len()).all(|i| events.value(i).is_empty()));
    let lengths = check_rows(&batches, info["fps"].as_f64().unwrap(), 0);
    let expected: Vec<(i64, usize)> = order
        .iter()
        .enumerate()
        .map(|(i, o)| (i as i64, o.2 as usize))
        .collect();
    assert_eq!(lengths, expected);

    // tasks.parquet: task_index + the task strings as the pandas index, in task order.
    let (tschema, tbatches, _) = read_parquet(&dir.join("meta/tasks.parquet"));
    let pandas: Value = serde_json::from_str(&tschema.metadata()["pandas"]).unwrap();
    assert_eq!(pandas["index_columns"], serde_json::json!(["task"]));
    assert_eq!(
        ints(&tbatches, "task_index"),
        (0..distinct.len() as i64).collect::<Vec<_>>()
    );
    assert_eq!(strings(&tbatches, "task"), distinct);

    // meta/episodes: positional, with where each episode's rows are, stats and subtasks.
    let (eschema, eb, _) = read_parquet(&dir.join("meta/episodes/chunk-000/file-000.parquet"));
    assert_eq!(ints(&eb, "episode_index"), vec![0, 1, 2]);
    let from = ints(&eb, "dataset_from_index");
    let to = ints(&eb, "dataset_to_index");
    let len = ints(&eb, "length");
    assert_eq!(from[0], 0);
    for i in 0..3 {
        assert_eq!(to[i] - from[i], len[i]);
        assert_eq!(len[i], order[i].2 as i64);
        if i > 0 {
            assert_eq!(from[i], to[i - 1]);
        }
    }
    assert_eq!(ints(&eb, "data/chunk_index"), vec![0, 0, 0]);
    assert_eq!(ints(&eb, "data/file_index"), vec![0, 0, 0]);
    for c in [
        "tasks",
        "meta/episodes/chunk_index",
        "stats/observation.state/q01",
        "stats/observation.images.left/mean",
        "stats/action/count",
        "subtask_names",
        "subtask_start_frames",
        "subtask_end_frames",
        "subtask_start_times",
        "subtask_end_times",
    ] {
        assert!(eschema.field_with_name(c).is_ok(), "{c}");
    }
    let names = eb[0]
        .column_by_name("subtask_names")
        .unwrap()
        .as_list::<i32>();
    let first: Vec<String> = names
        .value(0)
        .as_string::<i32>()
        .iter()
        .map(|s| s.unwrap().to_string())
        .collect();
    assert_eq!(
        first,
        ["green_pick", "green_place", "red_pick", "red_place"]
    );
    let ends = eb[0]
        .column_by_name("subtask_end_frames")
        .unwrap()
        .as_list::<i32>();
    let ends = ends.value(0);
    let ends = ends.as_primitive::<Int64Type>();
    assert_eq!(
        ends.value(ends.len() - 1),
        len[0],
        "the last subtask ends at the episode end"
    );

    // The first subtask start in language rows is the SARM list's.
    let starts_s = eb[0]
        .column_by_name("subtask_start_times")
        .unwrap()
        .as_list::<i32>();
    let starts_s = starts_s.value(0);
    let starts_s = starts_s.as_primitive::<arrow::datatypes::Float64Type>();
    assert_eq!(starts.value(1), starts_s.value(1) as f32);
    let stats = json(&dir.join("meta/stats.json"));
    for (key, feature) in info["features"].as_object().unwrap() {
        if feature["dtype"] == "language" {
            assert!(stats.get(key).is_none(), "LeRobot keeps no language stats");
            continue;
        }
        check_stats_entry(&stats, key, feature["dtype"] == "image", true);
    }
    // Exact: the state statistics equal dataset.json's (all episodes, same numpy rules).
    let m = dataset::load_manifest(dataset()).unwrap();
    let mean: Vec<f64> = stats["observation.state"]["mean"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert_eq!(mean, m.stats["state"].mean);
    assert_eq!(
        stats["observation.state"]["q99"][0].as_f64().unwrap(),
        m.stats["state"].q99[0]
    );
    assert_eq!(stats["action"]["count"][0], m.stats["action"].count);
}

#[test]
fn exports_are_byte_identical_and_refuse_foreign_folders() {
    for format in [
        ExportFormat::Shards,
        ExportFormat::LerobotV21,
        ExportFormat::LerobotV3,
    ] {
        let a = tempfile::tempdir().unwrap();
        let b = tempfile::tempdir().unwrap();
        export_to(format, a.path());
        export_to(format, b.path());
        let (fa, fb) = (files_under(a.path()), files_under(b.path()));
        assert!(fa
            .keys()
            .all(|p| !p.to_string_lossy().contains(".gazeline-tmp")));
        assert_eq!(fa, fb, "{format}: byte-identical");
        // Exporting again into the same folder replaces it.
        export_to(format, a.path());
        assert_eq!(files_under(a.path()), fb);
    }
    // A folder that holds something else is not overwritten.
    let other = tempfile::tempdir().unwrap();
    std::fs::write(other.path().join("notes.txt"), "mine").unwrap();
    let err = export::run(
        dataset(),
        other.path(),
        &ExportOptions::new(ExportFormat::Shards),
    )
    .unwrap_err();
    assert!(err.to_string().contains("not a gazeline export"), "{err}");
}

#[test]
fn lerobot_v3_for_an_older_release_keeps_subtasks_in_an_annotation_column() {
    let out = tempfile::tempdir().unwrap();
    let opts = ExportOptions {
        lerobot_release: "0.4.4".parse().unwrap(),
        ..ExportOptions::new(ExportFormat::LerobotV3)
    };
    export::run(dataset(), out.path(), &opts).unwrap();
    let info = json(&out.path().join("meta/info.json"));
    assert!(info["features"].get("language_persistent").is_none());
    let (schema, batches, _) = read_parquet(&out.path().join("data/chunk-000/file-000.parquet"));
    check_lerobot_data_schema(&schema, &info);
    let (_, tb, _) = read_parquet(&out.path().join("meta/tasks.parquet"));
    let tasks = strings(&tb, "task");
    let names: Vec<&str> = ints(&batches, "annotation.human.subtask")
        .iter()
        .map(|&t| tasks[t as usize].as_str())
        .collect();
    assert_eq!(names[0], "green_pick");
    assert!(names.contains(&"red_place"));
    assert!(ints(&batches, "task_index")
        .iter()
        .all(|&t| instructions().contains(&tasks[t as usize])));
    // A release that cannot read the format is refused before anything is written.
    let bad = tempfile::tempdir().unwrap();
    let opts = ExportOptions {
        lerobot_release: "0.3".parse().unwrap(),
        ..ExportOptions::new(ExportFormat::LerobotV3)
    };
    let err = export::run(dataset(), &bad.path().join("x"), &opts).unwrap_err();
    assert!(err.to_string().contains("reads v2.1 only"), "{err}");
    assert!(!bad.path().join("x").exists());
    assert!("0.9".parse::<export::LerobotRelease>().is_err());
}

/// (frames, codec, pix_fmt, pts in seconds) of a video, read by ffprobe.
fn probe_video(path: &Path) -> (usize, String, String, Vec<f64>) {
    let out = std::process::Command::new("ffprobe")
        .args(["-v", "error", "-select_streams", "v:0", "-show_entries"])
        .args(["stream=codec_name,pix_fmt:frame=pts_time", "-of", "json"])
        .arg(path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    let pts: Vec<f64> = v["frames"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f["pts_time"].as_str().unwrap().parse().unwrap())
        .collect();
    let s = &v["streams"][0];
    (
        pts.len(),
        s["codec_name"].as_str().unwrap().into(),
        s["pix_fmt"].as_str().unwrap().into(),
        pts,
    )
}

/// PSNR (dB) of a video's frames against the episodes' stored left frames, computed here.
fn psnr_against_source(video: &Path, episode_ids: &[String]) -> f64 {
    let m = dataset::load_manifest(dataset()).unwrap();
    let out = std::process::Command::new("ffmpeg")
        .args(["-v", "error", "-i"])
        .arg(video)
        .args(["-f", "rawvideo", "-pix_fmt", "rgb24", "-"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let frame = (m.width_px * m.height_px * 3) as usize;
    let mut decoded = out.stdout.chunks(frame);
    let (mut sse, mut n) = (0f64, 0f64);
    for id in episode_ids {
        let e = m.episodes.iter().find(|e| &e.id == id).unwrap();
        let table =
            gazeline_formats::frame_table::read_episode(&dataset().join(&e.parquet)).unwrap();
        for f in &table.frames {
            let src = image::load_from_memory(&f.image_left).unwrap().to_rgb8();
            let got = decoded.next().expect("as many frames as the source");
            for (a, b) in got.iter().zip(src.as_raw()) {
                let d = f64::from(*a) - f64::from(*b);
                sse += d * d;
                n += 1.0;
            }
        }
    }
    assert!(decoded.next().is_none(), "no extra frame");
    10.0 * (255.0f64 * 255.0 / (sse / n)).log10()
}

#[test]
fn video_exports_lay_out_mp4_files_as_lerobot_and_state_their_pixel_error() {
    if !gazeline_export::video_available() {
        eprintln!("SKIPPED: ffmpeg/ffprobe not installed (CI installs Debian's ffmpeg)");
        return;
    }
    let order = expected_order();
    let ids: Vec<String> = order.iter().map(|o| o.0.clone()).collect();
    let total: usize = order.iter().map(|o| o.2 as usize).sum();
    let video = |format| ExportOptions {
        video: Some(export::EncodeSettings::default()),
        ..ExportOptions::new(format)
    };

    // v3.0: one file per camera holding every episode, each at its from_timestamp.
    let a = tempfile::tempdir().unwrap();
    export::run(dataset(), a.path(), &video(ExportFormat::LerobotV3)).unwrap();
    let info = json(&a.path().join("meta/info.json"));
    let cam = &info["features"]["observation.images.left"];
    assert_eq!(cam["dtype"], "video");
    assert_eq!(cam["info"]["video.codec"], "av1");
    assert_eq!(cam["info"]["video.pix_fmt"], "yuv420p");
    assert_eq!(cam["info"]["video.g"], 2);
    assert_eq!(
        info["video_path"],
        "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
    );
    let (schema, _, _) = read_parquet(&a.path().join("data/chunk-000/file-000.parquet"));
    check_lerobot_data_schema(&schema, &info);
    assert!(
        schema.field_with_name("observation.images.left").is_err(),
        "no image column"
    );
    let file = a
        .path()
        .join("videos/observation.images.left/chunk-000/file-000.mp4");
    let (frames, codec, pix_fmt, pts) = probe_video(&file);
    assert_eq!(
        (frames, codec.as_str(), pix_fmt.as_str()),
        (total, "av1", "yuv420p")
    );
    let fps = info["fps"].as_f64().unwrap();
    for (k, t) in pts.iter().enumerate() {
        assert!((t - k as f64 / fps).abs() < 1e-4, "frame {k} at {t} s");
    }
    let (_, eb, _) = read_parquet(&a.path().join("meta/episodes/chunk-000/file-000.parquet"));
    let floats = |name: &str| -> Vec<f64> {
        eb[0]
            .column_by_name(name)
            .unwrap()
            .as_primitive::<arrow::datatypes::Float64Type>()
            .values()
            .to_vec()
    };
    let from = floats("videos/observation.images.left/from_timestamp");
    let to = floats("videos/observation.images.left/to_timestamp");
    let mut start = 0usize;
    for (i, o) in order.iter().enumerate() {
        assert_eq!(from[i], start as f64 / fps);
        start += o.2 as usize;
        assert_eq!(to[i], start as f64 / fps);
    }
    // The stated PSNR is the one computed here from the decoded file and the stored frames.
    let stated = json(&a.path().join("meta/gazeline.json"))["video"]["features"]
        ["observation.images.left"]["psnr_db"]
        .as_f64()
        .unwrap();
    let measured = psnr_against_source(&file, &ids);
    assert!((stated - measured).abs() < 2e-3, "{stated} vs {measured}");
    assert!(
        measured > 30.0,
        "CRF 30 AV1 of the synthetic scene: {measured} dB"
    );

    // Byte-identical again.
    let b = tempfile::tempdir().unwrap();
    export::run(dataset(), b.path(), &video(ExportFormat::LerobotV3)).unwrap();
    assert_eq!(files_under(a.path()), files_under(b.path()));

    // v2.1: one file per episode, listed in total_videos.
    let c = tempfile::tempdir().unwrap();
    export::run(dataset(), c.path(), &video(ExportFormat::LerobotV21)).unwrap();
    let info = json(&c.path().join("meta/info.json"));
    assert_eq!(info["total_videos"], 2 * order.len());
    for (e, o) in order.iter().enumerate() {
        let f = c.path().join(format!(
            "videos/chunk-000/observation.images.right/episode_{e:06}.mp4"
        ));
        assert_eq!(probe_video(&f).0, o.2 as usize, "{}", f.display());
    }
    let (schema, _, _) = read_parquet(&c.path().join("data/chunk-000/episode_000000.parquet"));
    check_lerobot_data_schema(&schema, &info);
}

#[test]
fn av_aloha_gaze_names_write_their_features_normalized_and_filled() {
    let out = tempfile::tempdir().unwrap();
    let opts = ExportOptions {
        gaze_names: export::GazeNames::AvAloha,
        ..ExportOptions::new(ExportFormat::LerobotV21)
    };
    export::run(dataset(), out.path(), &opts).unwrap();
    let info = json(&out.path().join("meta/info.json"));
    let f = &info["features"];
    for k in ["left_eye", "right_eye"] {
        assert_eq!(f[k]["dtype"], "float32");
        assert_eq!(f[k]["shape"], serde_json::json!([2]));
        assert_eq!(f[k]["names"], Value::Null);
    }
    assert!(f.get("observation.images.zed_cam_left").is_some());
    assert!(f.get("gaze.left_px").is_none());
    let m = dataset::load_manifest(dataset()).unwrap();
    let (w, h) = (f64::from(m.width_px), f64::from(m.height_px));
    let mut blinks = 0;
    for e in 0..expected_order().len() {
        let (_, batches, _) = read_parquet(
            &out.path()
                .join(format!("data/chunk-000/episode_{e:06}.parquet")),
        );
        let pairs = |name: &str| -> Vec<[f64; 2]> {
            let l = batches[0]
                .column_by_name(name)
                .unwrap()
                .as_fixed_size_list();
            let v = l.values().as_primitive::<Float32Type>();
            (0..l.len())
                .map(|i| [f64::from(v.value(2 * i)), f64::from(v.value(2 * i + 1))])
                .collect()
        };
        let eye = pairs("left_eye");
        let px = pairs("aux.gaze_left_px");
        let valid: Vec<bool> = batches[0]
            .column_by_name("aux.gaze_valid")
            .unwrap()
            .as_boolean()
            .iter()
            .map(|b| b.unwrap())
            .collect();
        blinks += valid.iter().filter(|v| !**v).count();
        for i in 0..eye.len() {
            if valid[i] {
                // AV-ALOHA's formula: x / W * 2 - 1, y / H * 2 - 1.
                assert!((eye[i][0] - (px[i][0] / w * 2.0 - 1.0)).abs() < 1e-6);
                assert!((eye[i][1] - (px[i][1] / h * 2.0 - 1.0)).abs() < 1e-6);
            } else {
                // Between the valid frames around the gap, linearly.
                let prev = (0..i).rev().find(|&j| valid[j]);
                let next = (i + 1..eye.len()).find(|&j| valid[j]);
                let want = match (prev, next) {
                    (Some(a), Some(b)) => {
                        let t = (i - a) as f64 / (b - a) as f64;
                        [0, 1].map(|d| eye[a][d] + t * (eye[b][d] - eye[a][d]))
                    }
                    (Some(a), None) => eye[a],
                    (None, Some(b)) => eye[b],
                    (None, None) => [0.0, 0.0],
                };
                assert!((eye[i][0] - want[0]).abs() < 1e-5 && (eye[i][1] - want[1]).abs() < 1e-5);
            }
        }
        // The synthetic scene's gaze stays inside the image.
        assert!(eye.iter().flatten().all(|v| (-1.0..=1.0).contains(v)));
    }
    // Ingest fills the synthetic blinks, so every frame here is valid; the filling across
    // invalid frames is tested beside `filled_eye` in the exporter.
    assert_eq!(blinks, 0);
}
