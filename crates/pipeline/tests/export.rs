//! `gazeline export`: the written files' layout, schemas and metadata, checked with arrow
//! against LeRobot's rules as `docs/export.md` states them (v3.0 and v2.1 layouts, `info.json`
//! features, per-episode stats); determinism. `inspect` on exports is tested in the binary's
//! tests (`tests/inspect.rs`).
//! (The real-lerobot load is `scripts/check_lerobot_export.py`, see docs/export.md.)

use crate::common::files_under;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use arrow::array::AsArray;
use arrow::datatypes::{DataType, Float32Type, Int64Type};
use arrow::record_batch::RecordBatch;
use gazeline_formats::dataset::{self, Split};
use gazeline_formats::export::{self, ExportFormat, ExportOptions};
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
    let mut declared: Vec<&str> = features.keys().map(String::as_str).collect();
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
        assert_eq!(
            episodes[e]["tasks"][0], "replace",
            "the dataset's task first"
        );
        // task_index points at subtask strings; the annotation column is the same index.
        assert_eq!(
            ints(&batches, "task_index"),
            ints(&batches, "annotation.human.subtask")
        );
        first_index += *frames as i64;
    }
    let tasks: Vec<Value> = std::fs::read_to_string(dir.join("meta/tasks.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(
        tasks[0],
        serde_json::json!({"task_index": 0, "task": "replace"})
    );
    assert_eq!(tasks[1]["task"], "green_pick");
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
    let info = json(&dir.join("meta/info.json"));
    assert_eq!(info["codebase_version"], "v3.0");
    assert_eq!(info["data_files_size_in_mb"], 100);
    assert_eq!(info["total_tasks"], 5);
    assert_eq!(
        info["splits"],
        serde_json::json!({"train": "0:2", "val": "2:3"})
    );
    assert!(info.get("total_chunks").is_none());
    let (schema, batches, row_groups) = read_parquet(&dir.join("data/chunk-000/file-000.parquet"));
    assert_eq!(row_groups, 3, "one row group per episode");
    check_lerobot_data_schema(&schema, &info);
    assert!(schema.field_with_name("annotation.human.subtask").is_err());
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
    assert_eq!(ints(&tbatches, "task_index"), vec![0, 1, 2, 3, 4]);
    let t = tbatches[0]
        .column_by_name("task")
        .unwrap()
        .as_string::<i32>();
    assert_eq!(
        (t.value(0), t.value(1), t.value(4)),
        ("replace", "green_pick", "red_place")
    );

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

    let stats = json(&dir.join("meta/stats.json"));
    for (key, feature) in info["features"].as_object().unwrap() {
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
