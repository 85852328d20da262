//! `gazeline segment`, `gazeline_formats::mcap::relabel` and the split's relabelling, on real bytes: two
//! synthetic sessions ingested once, then each test works on its own copy of the dataset.

use crate::common::files_under;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use gazeline_formats::dataset::{self, Split};
use gazeline_formats::frame_table;
use gazeline_formats::mcap::records::{read_attachment, read_messages, summarize};
use gazeline_formats::mcap::{self as mcap_writer, EpisodeMeta, TOPIC_SUBTASK};
use gazeline_formats::ros2::msgs::StringMsg;
use gazeline_pipeline::ingest::{self, IngestOptions};
use gazeline_pipeline::resegment::{self, StartsFrom};
use gazeline_pipeline::segment::{self, TaskDef};
use gazeline_session::episode::{BoundarySource, Episode, SubtaskBoundary};
use gazeline_session::Session;

/// The sessions and the dataset ingested from them, made once for all tests of this file.
struct Fixture {
    _tmp: tempfile::TempDir,
    sessions: PathBuf,
    dataset: PathBuf,
}

fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let tmp = tempfile::tempdir().unwrap();
        let sessions = tmp.path().join("sessions");
        gazeline_synth::generate(&sessions, 2, 5).unwrap();
        let dataset = tmp.path().join("dataset");
        let s = ingest::run(
            std::slice::from_ref(&sessions),
            &dataset,
            &IngestOptions::default(),
        )
        .unwrap();
        assert!(s.failures.is_empty(), "{:?}", s.failures);
        assert_eq!(s.episodes.len(), 2);
        for e in &s.episodes {
            assert!(e.segmentation_warning.is_none(), "{e:?}");
        }
        Fixture {
            _tmp: tmp,
            sessions,
            dataset,
        }
    })
}

/// A private copy of the ingested dataset.
fn dataset_copy(tmp: &Path) -> PathBuf {
    let to = tmp.join("dataset");
    copy_dir(&fixture().dataset, &to);
    to
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let p = e.unwrap().path();
        let dest = to.join(p.file_name().unwrap());
        if p.is_dir() {
            copy_dir(&p, &dest);
        } else {
            std::fs::copy(&p, &dest).unwrap();
        }
    }
}

fn ids(dataset: &Path) -> Vec<String> {
    dataset::load_episode_entries(dataset)
        .unwrap()
        .into_iter()
        .map(|e| e.id)
        .collect()
}

fn labels(dataset: &Path, id: &str) -> Episode {
    frame_table::read_episode_with(
        &dataset.join(format!("episodes/{id}.parquet")),
        frame_table::Images::Skip,
    )
    .unwrap()
    .into_episode()
}

fn subtask_strings(mcap: &Path) -> Vec<String> {
    read_messages(mcap, &[TOPIC_SUBTASK])
        .unwrap()
        .iter()
        .map(|m| m.decode::<StringMsg>().unwrap().data)
        .collect()
}

/// What the `/episode/subtask` messages must say for `e`'s labels.
fn expected_strings(e: &Episode) -> Vec<String> {
    e.frames
        .iter()
        .map(|f| {
            f.subtask_index
                .map(|k| e.subtask_names[k as usize].clone())
                .unwrap_or_default()
        })
        .collect()
}

fn episode_meta(mcap: &Path) -> BTreeMap<String, String> {
    summarize(mcap)
        .unwrap()
        .metadata("episode")
        .unwrap()
        .clone()
}

#[test]
fn segment_without_options_leaves_every_file_byte_identical() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = dataset_copy(tmp.path());
    let before = files_under(&ds);
    let s = resegment::run(&ds, None, None).unwrap();
    assert!(s.failures.is_empty(), "{:?}", s.failures);
    assert_eq!(s.episodes.len(), 2);
    for e in &s.episodes {
        assert!(!e.changed, "{e:?}");
        assert!(e.rewritten.is_empty(), "{e:?}");
        assert_eq!(e.starts_from, StartsFrom::Events);
        assert_eq!(e.boundaries.len(), 4, "{e:?}");
        assert!(e.warning.is_none());
    }
    let after = files_under(&ds);
    assert_eq!(
        before.keys().collect::<Vec<_>>(),
        after.keys().collect::<Vec<_>>()
    );
    for (k, v) in &before {
        assert!(after[k] == *v, "{} changed", k.display());
    }
    let text = resegment::render_summary(&s);
    assert!(
        text.contains("episodes 2 segmented: 0 relabelled, 2 unchanged; 0 failed"),
        "{text}"
    );
}

#[test]
fn an_override_moves_one_boundary_of_one_episode_only() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = dataset_copy(tmp.path());
    let ids = ids(&ds);
    let (a, b) = (&ids[0], &ids[1]);
    let old = labels(&ds, a);
    let starts: BTreeMap<&str, u32> = old
        .subtasks
        .iter()
        .map(|x| (x.subtask.as_str(), x.start_frame))
        .collect();
    let moved = starts["red_pick"] + 3;
    assert!(moved < starts["red_place"], "{starts:?}");
    let overrides = tmp.path().join("fixes.toml");
    std::fs::write(
        &overrides,
        format!(
            "[episodes.{a}.start_frame]\ngreen_place = {}\nred_pick = {moved}\nred_place = {}\n",
            starts["green_place"], starts["red_place"]
        ),
    )
    .unwrap();
    let before = files_under(&ds);

    let s = resegment::run(&ds, None, Some(&overrides)).unwrap();
    assert!(s.failures.is_empty(), "{:?}", s.failures);
    let oa = s.episodes.iter().find(|e| &e.id == a).unwrap();
    let ob = s.episodes.iter().find(|e| &e.id == b).unwrap();
    assert!(oa.changed && !ob.changed);
    assert_eq!(oa.starts_from, StartsFrom::Overrides);
    assert_eq!(
        oa.rewritten,
        [
            format!("episodes/{a}.parquet"),
            format!("episodes/{a}.mcap"),
            format!("episodes/{a}.json"),
            format!("reports/{a}.json"),
        ]
    );

    // Parquet: subtask_index moved by three frames at the red_pick start, and only there.
    let new = labels(&ds, a);
    let changed_frames: Vec<u32> = old
        .frames
        .iter()
        .zip(&new.frames)
        .filter(|(o, n)| o.subtask_index != n.subtask_index)
        .map(|(o, _)| o.frame_index)
        .collect();
    let r = starts["red_pick"];
    assert_eq!(changed_frames, [r, r + 1, r + 2]);
    for f in &new.frames[r as usize..moved as usize] {
        assert_eq!(
            f.subtask_index,
            Some(1),
            "green_place goes on until the moved start"
        );
    }
    // Everything but the labels is as it was, images included.
    let full_old =
        frame_table::read_episode(&fixture().dataset.join(format!("episodes/{a}.parquet")))
            .unwrap()
            .into_episode();
    let full_new = frame_table::read_episode(&ds.join(format!("episodes/{a}.parquet")))
        .unwrap()
        .into_episode();
    for (o, n) in full_old.frames.iter().zip(&full_new.frames) {
        let mut n = n.clone();
        n.subtask_index = o.subtask_index;
        assert_eq!(*o, n);
    }

    // Entry: every boundary manual, red_pick at the moved frame.
    let entry = dataset::load_episode_entry(&ds, a).unwrap();
    assert!(entry
        .subtasks
        .iter()
        .all(|x| x.source == BoundarySource::Manual));
    assert_eq!(entry.subtasks[2].start_frame, moved);
    assert_eq!(entry.subtasks, new.subtasks);
    let manifest = dataset::load_manifest(&ds).unwrap();
    let listed = manifest.episodes.iter().find(|e| &e.id == a).unwrap();
    assert_eq!(listed.subtasks, new.subtasks);

    // MCAP: the per-frame strings and the metadata follow; every other topic is as it was.
    let mcap = ds.join(format!("episodes/{a}.mcap"));
    let strings = subtask_strings(&mcap);
    assert_eq!(strings, expected_strings(&new));
    assert_eq!(strings[r as usize], "green_place");
    assert_eq!(strings[moved as usize], "red_pick");
    let meta = episode_meta(&mcap);
    assert_eq!(
        meta["subtasks"],
        serde_json::to_string(&new.subtasks).unwrap()
    );
    let old_mcap = fixture().dataset.join(format!("episodes/{a}.mcap"));
    let old_meta = episode_meta(&old_mcap);
    for (k, v) in &old_meta {
        if k != "subtasks" {
            assert_eq!(meta[k], *v, "{k}");
        }
    }
    let others = |p: &Path| {
        read_messages(p, &[])
            .unwrap()
            .into_iter()
            .filter(|m| m.topic != TOPIC_SUBTASK)
            .collect::<Vec<_>>()
    };
    assert!(others(&mcap) == others(&old_mcap));

    // Report: the segmentation part says manual; the rest of the report is unchanged.
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(ds.join(format!("reports/{a}.json"))).unwrap())
            .unwrap();
    let old_report: serde_json::Value = serde_json::from_slice(
        &std::fs::read(fixture().dataset.join(format!("reports/{a}.json"))).unwrap(),
    )
    .unwrap();
    assert_eq!(
        report["segmentation"]["boundaries"][2]["start_frame"],
        moved
    );
    assert_eq!(report["segmentation"]["boundaries"][2]["source"], "manual");
    for k in ["episode", "session_dir", "streams", "sync", "mcap_messages"] {
        assert_eq!(report[k], old_report[k], "{k}");
    }

    // The other episode: not a byte changed.
    let after = files_under(&ds);
    for (k, v) in &before {
        let name = k.to_string_lossy();
        if name.contains(b.as_str()) {
            assert!(after[k] == *v, "{name} changed");
        }
    }

    // Again without the overrides file: the manual boundaries are kept, nothing changes.
    let again_before = files_under(&ds);
    let s = resegment::run(&ds, None, None).unwrap();
    let oa = s.episodes.iter().find(|e| &e.id == a).unwrap();
    assert_eq!(oa.starts_from, StartsFrom::KeptManual);
    assert!(!oa.changed);
    assert!(files_under(&ds) == again_before);
}

#[test]
fn a_task_whose_events_cannot_fit_gives_the_warning_and_no_boundaries() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = dataset_copy(tmp.path());
    let task = tmp.path().join("three_grasps.toml");
    let mut text = String::from("name = \"replace\"\n");
    for (name, ends) in [
        ("a", "grasp"),
        ("b", "release"),
        ("c", "grasp"),
        ("d", "release"),
        ("e", "grasp"),
        ("f", "end"),
    ] {
        text += &format!("[[subtasks]]\nname = \"{name}\"\nends_at = \"{ends}\"\n");
    }
    std::fs::write(&task, text).unwrap();
    assert_eq!(TaskDef::load(&task).unwrap().subtasks.len(), 6);

    let s = resegment::run(&ds, Some(&task), None).unwrap();
    assert!(s.failures.is_empty(), "{:?}", s.failures);
    for o in &s.episodes {
        assert!(o.changed);
        assert!(o.boundaries.is_empty());
        let w = o.warning.as_deref().unwrap();
        assert!(w.contains("do not fit task"), "{w}");
        assert!(w.contains("no boundaries written"), "{w}");

        let e = labels(&ds, &o.id);
        assert_eq!(e.subtask_names, ["a", "b", "c", "d", "e", "f"]);
        assert!(e.subtasks.is_empty());
        assert!(e.frames.iter().all(|f| f.subtask_index.is_none()));
        assert!(dataset::load_episode_entry(&ds, &o.id)
            .unwrap()
            .subtasks
            .is_empty());
        let mcap = ds.join(format!("episodes/{}.mcap", o.id));
        assert!(subtask_strings(&mcap).iter().all(String::is_empty));
        let meta = episode_meta(&mcap);
        assert_eq!(meta["subtasks"], "[]");
        assert_eq!(meta["subtask_names"], r#"["a","b","c","d","e","f"]"#);
        let report: serde_json::Value = serde_json::from_slice(
            &std::fs::read(ds.join(format!("reports/{}.json", o.id))).unwrap(),
        )
        .unwrap();
        assert_eq!(report["segmentation"]["warning"], w);
        assert_eq!(report["segmentation"]["boundaries"], serde_json::json!([]));
    }
    let manifest = dataset::load_manifest(&ds).unwrap();
    assert_eq!(manifest.subtask_names, ["a", "b", "c", "d", "e", "f"]);
    let text = resegment::render_summary(&s);
    assert!(text.contains("2 without boundaries"), "{text}");
    assert!(text.contains("warning  "), "{text}");

    // Back to the built-in task: the events fit again and the first files come back.
    let s = resegment::run(&ds, None, None).unwrap();
    assert!(s.episodes.iter().all(|o| o.changed && o.warning.is_none()));
    for id in ids(&ds) {
        for f in [
            format!("episodes/{id}.parquet"),
            format!("episodes/{id}.mcap"),
            format!("episodes/{id}.json"),
        ] {
            assert!(
                std::fs::read(ds.join(&f)).unwrap()
                    == std::fs::read(fixture().dataset.join(&f)).unwrap(),
                "{f} differs from the ingested one"
            );
        }
    }
}

/// The session and the synchronized episode exactly as ingest made them.
fn session_and_episode(id: &str) -> (Session, Episode) {
    let session = gazeline_readers::load_session(&fixture().sessions.join(id)).unwrap();
    let (mut episode, _) =
        gazeline_pipeline::sync::synchronize(&session, &IngestOptions::default().sync).unwrap();
    let closure: Vec<(f64, f64)> = session
        .gripper
        .samples
        .iter()
        .map(|s| (s.t_session_s, session.config.robot.gripper.closure(s.raw)))
        .collect();
    segment::segment_episode(&mut episode, &TaskDef::replace(), &closure, None);
    (session, episode)
}

fn ingest_meta(dataset: &Path, session: &Session, split: Option<Split>) -> EpisodeMeta {
    let entry = dataset::load_episode_entry(dataset, &session.config.session_id).unwrap();
    let text = |name: &str| std::fs::read_to_string(session.dir.join(name)).unwrap();
    EpisodeMeta::new(split, entry.source_files, text("session.toml"))
        .with_annotations(Some(text("annotations.toml")))
}

#[test]
fn relabel_gives_the_bytes_write_episode_gives() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = dataset_copy(tmp.path());
    let id = &ids(&ds)[0];
    let (session, episode) = session_and_episode(id);
    let ingested = ds.join(format!("episodes/{id}.mcap"));
    let split = dataset::load_episode_entry(&ds, id).unwrap().split;

    // What ingest wrote is what write_episode writes (the fixture is the real thing).
    let direct = tmp.path().join("direct.mcap");
    mcap_writer::write_episode(
        &direct,
        &session,
        &episode,
        &ingest_meta(&ds, &session, split),
    )
    .unwrap();
    assert!(std::fs::read(&direct).unwrap() == std::fs::read(&ingested).unwrap());
    // The annotations ride along as a second attachment.
    assert_eq!(
        read_attachment(&ingested, "annotations.toml")
            .unwrap()
            .unwrap(),
        std::fs::read(session.dir.join("annotations.toml")).unwrap()
    );
    let s = summarize(&ingested).unwrap();
    let names: Vec<(&str, &str)> = s
        .attachments
        .iter()
        .map(|a| (a.name.as_str(), a.media_type.as_str()))
        .collect();
    assert_eq!(
        names,
        [
            ("session.toml", "application/toml"),
            ("annotations.toml", "application/toml")
        ]
    );

    // Other labels and the other side: relabel == write_episode, byte for byte.
    let mut other = episode.clone();
    let mut b = other.subtasks.clone();
    b[1].start_frame += 2;
    b[3].start_frame -= 1;
    for x in &mut b {
        x.source = BoundarySource::Manual;
    }
    segment::apply_boundaries(&mut other, &b);
    let flipped = match split {
        Some(Split::Val) => Some(Split::Train),
        _ => Some(Split::Val),
    };
    let want = tmp.path().join("want.mcap");
    let want_stats = mcap_writer::write_episode(
        &want,
        &session,
        &other,
        &ingest_meta(&ds, &session, flipped),
    )
    .unwrap();
    let stats = mcap_writer::relabel(&ingested, &other, flipped).unwrap();
    assert!(
        std::fs::read(&want).unwrap() == std::fs::read(&ingested).unwrap(),
        "relabelled file differs from write_episode's"
    );
    assert_eq!(stats, want_stats);
    assert_eq!(subtask_strings(&ingested), expected_strings(&other));

    // No labels at all (events that do not fit), no side: still the same bytes.
    let mut none = episode.clone();
    segment::apply_boundaries(&mut none, &[]);
    mcap_writer::write_episode(&want, &session, &none, &ingest_meta(&ds, &session, None)).unwrap();
    mcap_writer::relabel(&ingested, &none, None).unwrap();
    assert!(std::fs::read(&want).unwrap() == std::fs::read(&ingested).unwrap());

    // And back: the ingested bytes again.
    mcap_writer::relabel(&ingested, &episode, split).unwrap();
    assert!(std::fs::read(&direct).unwrap() == std::fs::read(&ingested).unwrap());
}

#[test]
fn relabel_refuses_another_episode() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = dataset_copy(tmp.path());
    let ids = ids(&ds);
    let mcap = ds.join(format!("episodes/{}.mcap", ids[0]));
    let before = std::fs::read(&mcap).unwrap();
    let other = labels(&ds, &ids[1]);
    let err = mcap_writer::relabel(&mcap, &other, None).unwrap_err();
    assert!(err.to_string().contains("metadata `id`"), "{err}");
    let mut short = labels(&ds, &ids[0]);
    short.frames.pop();
    let err = mcap_writer::relabel(&mcap, &short, None).unwrap_err();
    assert!(err.to_string().contains("metadata `frames`"), "{err}");
    assert!(
        std::fs::read(&mcap).unwrap() == before,
        "a refused relabel leaves the file"
    );
}

#[test]
fn split_with_another_seed_relabels_the_mcap_metadata() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = dataset_copy(tmp.path());
    // Ingest's split records its side in each MCAP already.
    for e in dataset::load_episode_entries(&ds).unwrap() {
        let side = e.split.unwrap();
        assert_eq!(episode_meta(&ds.join(&e.mcap))["split"], side.as_str());
    }
    // Clear the sides and split again with half the episodes in val, seed after seed, until
    // each episode has been on both sides: every MCAP follows.
    let mut seen: BTreeMap<String, Vec<Split>> = BTreeMap::new();
    let mut last_seed = 0;
    for seed in 1u64..=20 {
        let both = |v: &Vec<Split>| v.contains(&Split::Val) && v.contains(&Split::Train);
        if seen.len() == 2 && seen.values().all(both) {
            break;
        }
        last_seed = seed;
        for mut e in dataset::load_episode_entries(&ds).unwrap() {
            e.split = None;
            dataset::write_episode_entry(&ds, &e).unwrap();
        }
        let sides = gazeline_pipeline::split::run(&ds, 0.5, seed, None).unwrap();
        assert_eq!(sides.values().filter(|s| **s == Split::Val).count(), 1);
        for (id, side) in &sides {
            let mcap = ds.join(format!("episodes/{id}.mcap"));
            let meta = episode_meta(&mcap);
            assert_eq!(meta["split"], side.as_str(), "seed {seed}: {id}");
            seen.entry(id.clone()).or_default().push(*side);
            // Only the metadata's split: the labels are those of the Parquet.
            assert_eq!(subtask_strings(&mcap), expected_strings(&labels(&ds, id)));
        }
    }
    // Some seed put each episode on each side, so both directions were relabelled.
    for (id, sides) in &seen {
        assert!(
            sides.contains(&Split::Val) && sides.contains(&Split::Train),
            "{id}: {sides:?}"
        );
    }
    // A split that changes nothing rewrites no MCAP.
    let before = files_under(&ds.join("episodes"));
    gazeline_pipeline::split::run(&ds, 0.5, last_seed, None).unwrap();
    assert!(files_under(&ds.join("episodes")) == before);
}

#[test]
fn overrides_for_an_unknown_episode_are_a_failure() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = dataset_copy(tmp.path());
    let overrides = tmp.path().join("typo.toml");
    std::fs::write(
        &overrides,
        "[episodes.no_such_episode.start_s]\nred_pick = 3.0\n",
    )
    .unwrap();
    let s = resegment::run(&ds, None, Some(&overrides)).unwrap();
    assert_eq!(s.failures.len(), 1);
    assert!(
        s.failures[0].1.to_string().contains("no_such_episode"),
        "{:?}",
        s.failures
    );
    assert_eq!(s.episodes.len(), 2, "the other episodes still ran");
}

#[test]
fn manual_boundaries_in_session_time_are_recorded_as_manual() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = dataset_copy(tmp.path());
    let id = &ids(&ds)[1];
    let e = labels(&ds, id);
    let t = |k: usize| e.frames[k].t_session_s;
    let s_of =
        |name: &str| -> &SubtaskBoundary { e.subtasks.iter().find(|b| b.subtask == name).unwrap() };
    let place = s_of("green_place").start_frame as usize;
    let overrides = tmp.path().join("by_time.toml");
    std::fs::write(
        &overrides,
        format!(
            "[episodes.{id}.start_s]\ngreen_place = {}\nred_pick = {}\nred_place = {}\n",
            t(place - 2),
            t(s_of("red_pick").start_frame as usize),
            t(s_of("red_place").start_frame as usize)
        ),
    )
    .unwrap();
    let s = resegment::run(&ds, None, Some(&overrides)).unwrap();
    let o = s.episodes.iter().find(|o| &o.id == id).unwrap();
    assert_eq!(o.boundaries[1].start_frame as usize, place - 2);
    assert!(o
        .boundaries
        .iter()
        .all(|b| b.source == BoundarySource::Manual));
}
