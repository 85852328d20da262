//! Crash safety: `gazeline ingest` and `gazeline export` are SIGKILLed at many points while they
//! write, one run after another on the same output folder, then run to the end. At every kill
//! no file under a final name differs from what the uninterrupted run writes there (so none is
//! partial), and the finished folder is byte-identical to the uninterrupted run's.
//!
//! The kill points are deterministic: `GAZELINE_TEST_PAUSE_AT=N` makes the writer thread that
//! reaches the N-th write point (mid-write, before the rename, after it; see `fsutil`) report
//! it on stderr and stop; the test then sends SIGKILL. No sleeps, no timing.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use crate::common::{files_under, small_session};

const BIN: &str = env!("CARGO_BIN_EXE_gazeline");

/// Every file under a final name (not gazeline's bookkeeping), read while other writer
/// threads may still be at work: temp files are skipped by name before they are read, and a
/// file renamed away between listing and reading is skipped.
fn outputs(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let Ok(items) = std::fs::read_dir(&d) else {
            continue;
        };
        for item in items.flatten() {
            let p = item.path();
            let rel = p.strip_prefix(dir).unwrap().to_path_buf();
            if p.is_dir() {
                stack.push(p);
            } else if !is_bookkeeping(&rel) {
                match std::fs::read(&p) {
                    Ok(bytes) => {
                        out.insert(rel, bytes);
                    }
                    Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                    Err(e) => panic!("{}: {e}", p.display()),
                }
            }
        }
    }
    out
}

fn is_bookkeeping(rel: &Path) -> bool {
    let name = rel.file_name().and_then(|n| n.to_str()).unwrap_or("");
    name.starts_with(".gazeline-tmp-")
        || name == gazeline_base::lock::LOCK_FILE
        || name == gazeline_export::EXPORT_IN_PROGRESS_FILE
}

/// Run `args` until its `at`-th write point and SIGKILL it there. False when the command
/// finished before reaching it (then it ran to the end).
fn kill_at(args: &[&str], at: u64, check: impl Fn()) -> bool {
    let mut child = Command::new(BIN)
        .args(args)
        .env("GAZELINE_TEST_PAUSE_AT", at.to_string())
        .env("GAZELINE_LOG", "warn")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let stderr = BufReader::new(child.stderr.take().unwrap());
    let mut paused = false;
    for line in stderr.lines() {
        let line = line.unwrap();
        if line.starts_with("gazeline-test-paused ") {
            paused = true;
            break;
        }
    }
    if paused {
        // The process is stopped at the point (its other threads may still be writing).
        check();
        child.kill().unwrap(); // SIGKILL on Unix
    }
    let status = child.wait().unwrap();
    if !paused {
        assert!(status.success(), "{args:?} failed without a kill: {status}");
    }
    paused
}

/// Every file under a final name equals the reference's file of that name.
fn assert_no_partial_final_file(dir: &Path, reference: &BTreeMap<PathBuf, Vec<u8>>, at: u64) {
    for (rel, bytes) in outputs(dir) {
        let Some(want) = reference.get(&rel) else {
            panic!(
                "kill point {at}: {} is not an output of the uninterrupted run",
                rel.display()
            );
        };
        assert!(
            *want == bytes,
            "kill point {at}: {} under its final name differs from the finished file ({} of {} bytes)",
            rel.display(),
            bytes.len(),
            want.len()
        );
    }
}

/// Kill `args` at up to `max_kills` points spread over its write points (every point when it
/// has fewer), then run it to the end; returns how many kills happened.
fn kill_many_then_finish(
    args: &[&str],
    out: &Path,
    reference: &BTreeMap<PathBuf, Vec<u8>>,
    max_kills: u64,
) -> u64 {
    // Three write points per written file; rewrites make a few more.
    let points = 3 * reference.len() as u64 + 3;
    let stride = points.div_ceil(max_kills).max(1);
    let mut kills = 0;
    let mut at = 1;
    while at <= points {
        if kill_at(args, at, || {
            assert_no_partial_final_file(out, reference, at)
        }) {
            kills += 1;
            eprintln!("killed {} at write point {at}", args[0]);
            assert_no_partial_final_file(out, reference, at);
        }
        at += stride;
    }
    let status = Command::new(BIN)
        .args(args)
        .env("GAZELINE_LOG", "error")
        .stdout(Stdio::null())
        .status()
        .unwrap();
    assert!(status.success(), "{args:?} after the kills: {status}");
    kills
}

fn assert_same_tree(got: &Path, want: &BTreeMap<PathBuf, Vec<u8>>) {
    let files = files_under(got);
    let names: Vec<&PathBuf> = files.keys().collect();
    assert_eq!(
        names,
        want.keys().collect::<Vec<_>>(),
        "files after the kills and the rerun differ from the uninterrupted run"
    );
    for (rel, bytes) in &files {
        assert!(want[rel] == *bytes, "{} differs", rel.display());
    }
}

#[test]
fn ingest_and_export_killed_anywhere_finish_byte_identical() {
    let tmp = tempfile::tempdir().unwrap();
    let sessions = tmp.path().join("sessions");
    small_session(&sessions, "crash_a", 3.5);
    small_session(&sessions, "crash_b", 2.5);
    let sessions_arg = sessions.to_str().unwrap();

    // The uninterrupted runs.
    let ref_ds = tmp.path().join("ref_ds");
    let status = Command::new(BIN)
        .args(["ingest", sessions_arg, "--out", ref_ds.to_str().unwrap()])
        .args(["-q"])
        .stdout(Stdio::null())
        .status()
        .unwrap();
    assert!(status.success());
    let reference_ds = files_under(&ref_ds);
    assert!(
        reference_ds.keys().all(|p| !is_bookkeeping(p)),
        "{reference_ds:?}"
    );
    let ds_str = ref_ds.to_str().unwrap().to_string();
    let mut reference_exports = Vec::new();
    for format in ["shards", "lerobot-v3"] {
        let out = tmp.path().join(format!("ref_{format}"));
        let status = Command::new(BIN)
            .args(["export", &ds_str, "--format", format, "--out"])
            .arg(&out)
            .arg("-q")
            .stdout(Stdio::null())
            .status()
            .unwrap();
        assert!(status.success());
        reference_exports.push((format, files_under(&out)));
    }

    // Ingest, killed again and again into one folder.
    let ds = tmp.path().join("ds");
    let ds_arg = ds.to_str().unwrap().to_string();
    let kills = kill_many_then_finish(
        &["ingest", sessions_arg, "--out", &ds_arg],
        &ds,
        &reference_ds,
        u64::MAX,
    );
    assert!(kills >= 20, "only {kills} kills of ingest");
    assert_same_tree(&ds, &reference_ds);
    let status = Command::new(BIN)
        .args(["verify", &ds_arg])
        .stdout(Stdio::null())
        .status()
        .unwrap();
    assert!(status.success(), "verify after the kills: {status}");

    // Export, killed again and again (from the reference dataset, so a difference could only
    // come from the export).
    for (format, reference) in &reference_exports {
        let out = tmp.path().join(format!("out_{format}"));
        let out_arg = out.to_str().unwrap().to_string();
        let kills = kill_many_then_finish(
            &["export", &ds_str, "--format", format, "--out", &out_arg],
            &out,
            reference,
            u64::MAX,
        );
        assert!(kills >= 8, "only {kills} kills of export {format}");
        assert_same_tree(&out, reference);
    }
}

#[test]
fn a_second_writer_on_the_same_folder_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let sessions = tmp.path().join("sessions");
    small_session(&sessions, "lock_a", 1.5);
    let out = tmp.path().join("ds");
    // This process holds the folder, as a running ingest would.
    let lock = gazeline_base::lock::OutputLock::acquire(&out, "ingest").unwrap();
    let run = Command::new(BIN)
        .args(["ingest"])
        .arg(&sessions)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(run.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(
        stderr.contains(&format!(
            "another gazeline is writing to this folder (pid {}, `gazeline ingest`); wait for it to finish, or stop it, then run `ingest` again",
            std::process::id()
        )),
        "{stderr}"
    );
    assert!(!out.join("dataset.json").exists());
    drop(lock);
    // Released: the same command now runs.
    let run = Command::new(BIN)
        .args(["ingest", "-q"])
        .arg(&sessions)
        .arg("--out")
        .arg(&out)
        .stdout(Stdio::null())
        .status()
        .unwrap();
    assert!(run.success());
    assert!(!out.join(gazeline_base::lock::LOCK_FILE).exists());
}

#[test]
fn a_stale_lock_of_a_killed_run_is_recovered() {
    let tmp = tempfile::tempdir().unwrap();
    let sessions = tmp.path().join("sessions");
    small_session(&sessions, "stale_a", 1.5);
    let out = tmp.path().join("ds");
    // Kill an ingest while it holds the lock (paused at its first write point).
    let args = [
        "ingest",
        sessions.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ];
    assert!(kill_at(&args, 1, || {
        let text = std::fs::read_to_string(out.join(gazeline_base::lock::LOCK_FILE)).unwrap();
        assert!(
            text.starts_with("pid ") && text.ends_with("command ingest\n"),
            "{text}"
        );
    }));
    assert!(
        out.join(gazeline_base::lock::LOCK_FILE).exists(),
        "the killed run leaves its lock file"
    );
    let run = Command::new(BIN)
        .args(args)
        .env("GAZELINE_LOG", "warn")
        .output()
        .unwrap();
    assert!(run.status.success());
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(
        stderr.contains("taking over the lock of a writer that ended without releasing it (pid "),
        "{stderr}"
    );
    assert!(!out.join(gazeline_base::lock::LOCK_FILE).exists());
}
