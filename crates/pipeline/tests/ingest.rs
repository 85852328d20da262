//! End to end: synthetic sessions in real device formats -> ingest -> MCAP + Parquet + manifest.

use crate::common::files_under;
use std::path::Path;

use gazeline_pipeline::ingest::{self, IngestOptions};

#[test]
fn ingest_twice_is_byte_identical_and_leaves_no_temp_files() {
    let tmp = tempfile::tempdir().unwrap();
    let sessions = tmp.path().join("sessions");
    gazeline_synth::generate(&sessions, 2, 11).unwrap();
    let a = tmp.path().join("a");
    let b = tmp.path().join("b");
    let opts = IngestOptions::default();
    let sa = ingest::run(std::slice::from_ref(&sessions), &a, &opts).unwrap();
    assert!(sa.failures.is_empty(), "{:?}", sa.failures);
    let opts2 = IngestOptions {
        jobs: Some(1),
        ..IngestOptions::default()
    };
    ingest::run(std::slice::from_ref(&sessions), &b, &opts2).unwrap();
    let fa = files_under(&a);
    let fb = files_under(&b);
    assert_eq!(fa.keys().collect::<Vec<_>>(), fb.keys().collect::<Vec<_>>());
    for (k, v) in &fa {
        assert!(
            !k.to_string_lossy().contains(".gazeline-tmp-"),
            "temp file left: {}",
            k.display()
        );
        assert!(fb[k] == *v, "{} differs between runs", k.display());
    }
    // Each session gives its four files, plus dataset.json.
    let n_mcap = fa
        .keys()
        .filter(|k| k.extension().is_some_and(|e| e == "mcap"))
        .count();
    assert_eq!(n_mcap, 2);
    assert!(fa.contains_key(Path::new("dataset.json")));
}

#[test]
fn a_bad_session_fails_alone() {
    let tmp = tempfile::tempdir().unwrap();
    let sessions = tmp.path().join("sessions");
    let dirs = gazeline_synth::generate(&sessions, 2, 12).unwrap();
    // Break the second session's robot file: its required pose column disappears.
    let cfg = gazeline_session::SessionConfig::load(&dirs[1]).unwrap();
    let robot = dirs[1].join(&cfg.robot.file);
    let text = std::fs::read_to_string(&robot).unwrap();
    let broken = text.replacen("actual_TCP_pose_2", "actual_TCP_posX_2", 1);
    std::fs::write(&robot, broken).unwrap();
    let out = tmp.path().join("ds");
    let s = ingest::run(&[sessions], &out, &IngestOptions::default()).unwrap();
    assert_eq!(s.episodes.len(), 1);
    assert_eq!(s.failures.len(), 1);
    let msg = s.failures[0].1.to_string();
    assert!(
        msg.contains("robot_data.csv:1:") && msg.contains("actual_TCP_pose_2"),
        "{msg}"
    );
    let text = ingest::render_summary(&s);
    assert!(text.contains("1 written, 1 failed"), "{text}");
}

#[test]
fn shards_merged_by_copying_equal_one_run() {
    let tmp = tempfile::tempdir().unwrap();
    let sessions = tmp.path().join("sessions");
    gazeline_synth::generate(&sessions, 3, 13).unwrap();
    let whole = tmp.path().join("whole");
    ingest::run(
        std::slice::from_ref(&sessions),
        &whole,
        &IngestOptions::default(),
    )
    .unwrap();

    let merged = tmp.path().join("merged");
    let mut taken = 0;
    for k in 1..=2 {
        let part = tmp.path().join(format!("part{k}"));
        let opts = IngestOptions {
            shard: Some(gazeline_base::shard::Shard { k, n: 2 }),
            ..IngestOptions::default()
        };
        let s = ingest::run(std::slice::from_ref(&sessions), &part, &opts).unwrap();
        assert!(!s.split_assigned);
        taken += s.episodes.len();
        // "Merge by copying the folders together".
        for (rel, bytes) in files_under(&part) {
            // The shard record is `gazeline merge`'s; a merge by copying leaves it out.
            if rel == std::path::Path::new(gazeline_formats::dataset::SHARD_FILE) {
                continue;
            }
            let dst = merged.join(rel);
            std::fs::create_dir_all(dst.parent().unwrap()).unwrap();
            std::fs::write(dst, bytes).unwrap();
        }
    }
    assert_eq!(taken, 3, "each session in exactly one share");
    gazeline_pipeline::split::run(&merged, 0.1, 0, Some("green_plate")).unwrap();
    let (a, b) = (files_under(&whole), files_under(&merged));
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
    for (k, v) in &a {
        assert!(
            b[k] == *v,
            "{} differs between one run and merged shards",
            k.display()
        );
    }
}

#[test]
fn undecodable_frames_are_passed_over_and_counted() {
    let tmp = tempfile::tempdir().unwrap();
    let sessions = tmp.path().join("sessions");
    let dirs = gazeline_synth::generate(&sessions, 1, 14).unwrap();
    // Cut four consecutive left frames in half (longer than one 200 ms tick).
    for index in 30..34 {
        let p = dirs[0].join(format!("camera/left/{index:06}.jpg"));
        if let Ok(bytes) = std::fs::read(&p) {
            std::fs::write(&p, &bytes[..bytes.len() / 2]).unwrap();
        }
    }
    let out = tmp.path().join("ds");
    let s = ingest::run(&[sessions], &out, &IngestOptions::default()).unwrap();
    assert!(s.failures.is_empty(), "{:?}", s.failures);
    let id = &s.episodes[0].id;
    let report: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("reports").join(format!("{id}.json"))).unwrap(),
    )
    .unwrap();
    // The ticks nearest the cut frames take the next nearest decodable one: no tick is lost.
    let passed_over = report["sync"]["camera_frames_undecodable"]
        .as_u64()
        .unwrap();
    assert!((1..=4).contains(&passed_over), "{}", report["sync"]);
    assert_eq!(s.episodes[0].ticks_dropped, 0);
    assert_eq!(report["sync"]["frames"], report["sync"]["ticks"]);
    let warning = report["sync"]["warnings"][0].as_str().unwrap();
    assert!(warning.contains("camera/left/0000"), "{warning}");
    // Frames stay contiguous: timestamps are frame_index / fps, none uses a cut frame.
    let table = gazeline_formats::frame_table::read_episode_with(
        &out.join("episodes").join(format!("{id}.parquet")),
        gazeline_formats::frame_table::Images::Skip,
    )
    .unwrap();
    for (i, f) in table.frames.iter().enumerate() {
        assert_eq!(f.frame_index as usize, i);
        assert!(!(30..34).contains(&f.camera_frame_index), "frame {i}");
    }
}

#[test]
fn mcap_and_parquet_read_back_with_the_report_counts() {
    use gazeline_formats::mcap as m;
    let tmp = tempfile::tempdir().unwrap();
    let sessions = tmp.path().join("sessions");
    gazeline_synth::generate(&sessions, 1, 15).unwrap();
    let out = tmp.path().join("ds");
    let s = ingest::run(&[sessions], &out, &IngestOptions::default()).unwrap();
    let id = &s.episodes[0].id;
    let report: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("reports").join(format!("{id}.json"))).unwrap(),
    )
    .unwrap();
    let summary = gazeline_formats::mcap::records::summarize(
        &out.join("episodes").join(format!("{id}.mcap")),
    )
    .unwrap();
    assert_eq!(summary.profile, "ros2");
    assert!(summary.has_summary_section && summary.log_time_ordered);
    let count = |topic: &str| summary.channel(topic).map(|c| c.message_count).unwrap();
    let kept = |stream: &str| report["streams"][stream]["kept"].as_u64().unwrap();
    let records = |stream: &str| report["streams"][stream]["records"].as_u64().unwrap();
    // Every raw sample kept by the readers is in the MCAP at its native rate.
    assert_eq!(count(m::TOPIC_IMAGE_LEFT), kept("camera"));
    assert_eq!(count(m::TOPIC_IMAGE_RIGHT), kept("camera"));
    assert_eq!(count(m::TOPIC_GAZE_RAW), kept("gaze"));
    assert_eq!(count(m::TOPIC_JOINT_STATES), kept("robot"));
    assert_eq!(count(m::TOPIC_TCP_POSE), kept("robot"));
    // ... and nothing was dropped in this clean session, so kept == records.
    for stream in ["camera", "gaze", "robot"] {
        assert_eq!(kept(stream), records(stream), "{stream}");
    }
    for c in &summary.channels {
        assert_eq!(c.message_encoding, "cdr", "{}", c.topic);
        assert_eq!(c.schema_encoding, "ros2msg", "{}", c.topic);
    }
    let frames = s.episodes[0].frames;
    assert_eq!(count(m::TOPIC_STATE), frames);
    assert_eq!(count(m::TOPIC_SUBTASK), frames);
    assert!(summary.attachments.iter().any(|a| a.name == "session.toml"));

    // The Parquet frame table with arrow, column by column.
    let file = std::fs::File::open(out.join("episodes").join(format!("{id}.parquet"))).unwrap();
    let reader = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(file)
        .unwrap()
        .build()
        .unwrap();
    let mut rows = 0;
    for batch in reader {
        let batch = batch.unwrap();
        rows += batch.num_rows();
        let ts = batch
            .column_by_name("timestamp")
            .unwrap()
            .as_any()
            .downcast_ref::<arrow::array::Float64Array>()
            .unwrap();
        for i in 0..batch.num_rows() {
            assert_eq!(ts.value(i), i as f64 / 5.0);
        }
        let state = batch.column_by_name("state").unwrap();
        assert_eq!(
            state.data_type(),
            &arrow::datatypes::DataType::FixedSizeList(
                std::sync::Arc::new(arrow::datatypes::Field::new(
                    "item",
                    arrow::datatypes::DataType::Float32,
                    false
                )),
                10
            )
        );
    }
    assert_eq!(rows as u64, frames);
}

/// Two folders that claim one `session_id` would write the same output files. Each of them
/// fails with an error naming its own `session.toml` and the other folder; the session with
/// its own id is written as usual.
#[test]
fn a_duplicate_session_id_fails_those_sessions_alone() {
    let tmp = tempfile::tempdir().unwrap();
    let first = tmp.path().join("first");
    let second = tmp.path().join("second");
    crate::common::small_session(&first, "solo", 1.5);
    let a = crate::common::small_session(&first, "twin", 1.5);
    let b = crate::common::small_session(&second, "twin", 1.5);
    let out = tmp.path().join("ds");
    let s = ingest::run(&[first, second], &out, &IngestOptions::default()).unwrap();

    let written: Vec<&str> = s.episodes.iter().map(|e| e.id.as_str()).collect();
    assert_eq!(written, ["solo"], "the session with its own id is written");
    assert!(out.join("episodes/solo.parquet").is_file());
    assert!(
        !out.join("episodes/twin.parquet").exists(),
        "neither twin is written"
    );
    let mut failed: Vec<(&Path, String)> = s
        .failures
        .iter()
        .map(|(d, e)| (d.as_path(), e.to_string()))
        .collect();
    failed.sort();
    assert_eq!(failed.len(), 2, "{failed:?}");
    for ((dir, msg), other) in failed.iter().zip([&b, &a]) {
        let own_toml = dir.join("session.toml");
        assert!(
            msg.starts_with(&format!("{}: ", own_toml.display())),
            "names its session.toml: {msg}"
        );
        assert!(
            msg.contains(&format!(
                "session_id \"twin\" is also used by {}",
                other.display()
            )),
            "names the other folder: {msg}"
        );
        assert!(
            msg.contains("give each session its own session_id"),
            "says what to do: {msg}"
        );
    }
    assert_eq!(failed[0].0, a.as_path());
    let text = ingest::render_summary(&s);
    assert!(text.contains("1 written, 2 failed"), "{text}");
}
