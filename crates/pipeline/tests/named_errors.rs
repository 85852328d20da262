//! The structural errors of a session folder that a user meets, each made from a real session
//! (the first seconds of `sample_logs/replace_s7_0000`) with one change: the message names the
//! file and says what to do, and in an ingest the session fails alone.

use std::path::{Path, PathBuf};

use gazeline_pipeline::ingest::{self, IngestOptions};
use gazeline_pipeline::segment::TaskDef;

/// `session.toml` of `dir` rewritten by `edit` (which must change it).
fn edit_session_toml(dir: &Path, edit: impl Fn(&str) -> String) {
    let path = dir.join("session.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    let edited = edit(&text);
    assert_ne!(edited, text, "the edit changed nothing");
    std::fs::write(&path, edited).unwrap();
}

/// A good and a broken session ingested together: the broken one's error, after checking
/// that the good one was written and the broken one was not.
fn ingest_with_broken(tmp: &Path, broken_id: &str, break_it: impl Fn(&Path)) -> (PathBuf, String) {
    let sessions = tmp.join("sessions");
    crate::common::small_session(&sessions, "good", 1.5);
    let broken = crate::common::small_session(&sessions, broken_id, 1.5);
    break_it(&broken);
    let out = tmp.join("ds");
    let s = ingest::run(&[sessions], &out, &IngestOptions::default()).unwrap();
    let written: Vec<&str> = s.episodes.iter().map(|e| e.id.as_str()).collect();
    assert_eq!(
        written,
        ["good"],
        "the good session is written: {:?}",
        s.failures
    );
    assert!(out.join("episodes/good.parquet").is_file());
    assert_eq!(s.failures.len(), 1, "{:?}", s.failures);
    assert_eq!(s.failures[0].0, broken);
    (broken, s.failures[0].1.to_string())
}

#[test]
fn a_session_id_that_is_not_a_safe_file_name_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    // The id names the output files (episodes/<id>.mcap): "../x" would write beside the
    // dataset, "a/b" into a folder of its own.
    for (i, bad) in ["../escape", "a/b", "", "spaced id"]
        .into_iter()
        .enumerate()
    {
        let root = tmp.path().join(i.to_string());
        let (dir, msg) = ingest_with_broken(&root, "unsafe", |d| {
            edit_session_toml(d, |t| {
                t.replace("session_id = \"unsafe\"", &format!("session_id = {bad:?}"))
            })
        });
        assert_eq!(
            msg,
            format!(
                "{}: session_id {bad:?} must be non-empty ASCII letters, digits, '_' or '-' (it names output files)",
                dir.join("session.toml").display()
            )
        );
        // Nothing was written outside the dataset folder, nor under the bad id inside it.
        let mut top: Vec<String> = std::fs::read_dir(&root)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        top.sort();
        assert_eq!(top, ["ds", "sessions"]);
        for file in crate::common::files_under(&root.join("ds")).keys() {
            let name = file.to_string_lossy();
            assert!(
                !name.contains("escape") && !name.contains("unsafe"),
                "{name}"
            );
        }
    }
}

#[test]
fn a_key_that_the_format_requires_is_named_when_it_is_missing() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = crate::common::small_session(tmp.path(), "keys", 1.0);
    let original = std::fs::read_to_string(dir.join("session.toml")).unwrap();
    let toml = dir.join("session.toml");
    // (edit of the sample's session.toml, the key the message must name, the format).
    let cases: [(&dyn Fn(&str) -> String, &str); 8] = [
        (
            &|t| t.replace("left = \"camera/left\"\n", ""),
            "camera.left is required for camera.format = \"image_folder\"",
        ),
        (
            &|t| t.replace("right = \"camera/right\"\n", ""),
            "camera.right is required for camera.format = \"image_folder\"",
        ),
        (
            &|t| t.replace("timestamps = \"camera/timestamps.csv\"\n", ""),
            "camera.timestamps is required for camera.format = \"image_folder\"",
        ),
        (
            &|t| t.replace("format = \"image_folder\"", "format = \"ros2_bag\""),
            "camera.bag is required for camera.format = \"ros2_bag\"",
        ),
        (
            &|t| {
                t.replace(
                    "format = \"image_folder\"",
                    "format = \"ros2_bag\"\nbag = \"bag.mcap\"",
                )
            },
            "camera.left_topic is required for camera.format = \"ros2_bag\"",
        ),
        (
            &|t| t.replace("format = \"image_folder\"", "format = \"hdf5_episode\""),
            "camera.file is required for camera.format = \"hdf5_episode\"",
        ),
        (
            &|t| t.replace("format = \"tobii_g3\"", "format = \"ros2_bag\""),
            "gaze.topic is required for gaze.format = \"ros2_bag\"",
        ),
        (
            &|t| t.replace("format = \"rtde_csv\"", "format = \"hdf5_episode\""),
            "robot.arm (\"left\" or \"right\") is required for robot.format = \"hdf5_episode\"",
        ),
    ];
    for (edit, want) in cases {
        let edited = edit(&original);
        assert_ne!(edited, original, "{want}");
        std::fs::write(&toml, &edited).unwrap();
        let msg = gazeline_readers::load_session(&dir)
            .unwrap_err()
            .to_string();
        // The file and the key to set in it.
        assert_eq!(msg, format!("{}: {want}", toml.display()));
    }
    // And in an ingest the session fails alone with that message.
    let (broken, msg) = ingest_with_broken(&tmp.path().join("ingest"), "nokey", |d| {
        edit_session_toml(d, |t| t.replace("left = \"camera/left\"\n", ""))
    });
    assert_eq!(
        msg,
        format!(
            "{}: camera.left is required for camera.format = \"image_folder\"",
            broken.join("session.toml").display()
        )
    );
}

#[test]
fn task_file_checks_name_the_file_and_the_rule() {
    let tmp = tempfile::tempdir().unwrap();
    let pick = "[[subtasks]]\nname = \"pick\"\nends_at = \"grasp\"\n";
    let place = "[[subtasks]]\nname = \"place\"\nends_at = \"end\"\n";
    let cases: [(String, &str); 4] = [
        // No subtask: nothing to label frames with.
        ("name = \"stack\"\nsubtasks = []\n".to_string(), "a task needs at least one subtask"),
        // The last subtask runs to the end of the episode; one that ends at an event is not last.
        (
            format!("name = \"stack\"\n{place}{pick}"),
            "subtask \"place\": `ends_at = \"end\"` is for the last subtask only, and the last must have it",
        ),
        (
            format!("name = \"stack\"\n{pick}"),
            "subtask \"pick\": `ends_at = \"end\"` is for the last subtask only, and the last must have it",
        ),
        // Hysteresis needs open_below < close_above, else one closure value is both states.
        (
            format!("name = \"stack\"\n{pick}{place}[gripper]\nclose_above = 0.3\nopen_below = 0.3\n"),
            "gripper.open_below must be below gripper.close_above (hysteresis)",
        ),
    ];
    for (i, (text, want)) in cases.iter().enumerate() {
        let file = tmp.path().join(format!("case{i}.task.toml"));
        std::fs::write(&file, text).unwrap();
        let msg = TaskDef::load(&file).unwrap_err().to_string();
        assert_eq!(msg, format!("{}: {want}", file.display()));
    }
    // A good file with the same parts loads: the failures above are the rules', not the syntax's.
    let file = tmp.path().join("good.task.toml");
    std::fs::write(&file, format!("name = \"stack\"\n{pick}{place}")).unwrap();
    assert_eq!(TaskDef::load(&file).unwrap().names(), ["pick", "place"]);

    // A session whose task file breaks a rule fails alone, naming the task file.
    let (broken, msg) = ingest_with_broken(&tmp.path().join("ingest"), "badtask", |d| {
        edit_session_toml(d, |t| t.replace("task = \"replace\"", "task = \"stack\""));
        std::fs::write(
            d.join("stack.task.toml"),
            format!("name = \"stack\"\n{pick}"),
        )
        .unwrap();
    });
    assert_eq!(
        msg,
        format!(
            "{}: subtask \"pick\": `ends_at = \"end\"` is for the last subtask only, and the last must have it",
            broken.join("stack.task.toml").display()
        )
    );
}
