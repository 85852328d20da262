//! The `gazeline` binary itself: every subcommand's help has an example; the main flow
//! (synth, inspect, ingest, split, segment) on a temp folder, with exit codes and the summary
//! lines a user reads; a broken session fails alone.

use std::path::Path;
use std::process::{Command, Output};

fn gazeline(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_gazeline"))
        .args(args)
        .env_remove("GAZELINE_LOG")
        .output()
        .expect("the gazeline binary runs")
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Run and require exit code `code`; returns stdout.
fn expect_code(args: &[&str], code: i32) -> String {
    let o = gazeline(args);
    assert_eq!(
        o.status.code(),
        Some(code),
        "gazeline {args:?}\nstdout:\n{}\nstderr:\n{}",
        stdout(&o),
        stderr(&o)
    );
    stdout(&o)
}

fn p(path: &Path) -> &str {
    path.to_str().unwrap()
}

/// The subcommands listed by `gazeline --help` (the `Commands:` section, without `help`).
fn subcommands() -> Vec<String> {
    let help = expect_code(&["--help"], 0);
    help.lines()
        .skip_while(|l| !l.starts_with("Commands:"))
        .skip(1)
        .take_while(|l| l.starts_with("  "))
        .filter_map(|l| l.split_whitespace().next())
        .filter(|c| *c != "help")
        .map(str::to_string)
        .collect()
}

#[test]
fn every_subcommand_has_help_with_an_example() {
    let commands = subcommands();
    for c in ["synth", "inspect", "ingest", "split", "segment"] {
        assert!(commands.iter().any(|x| x == c), "{c} not in {commands:?}");
    }
    for c in &commands {
        let help = expect_code(&[c, "--help"], 0);
        assert!(
            help.contains("Example"),
            "`gazeline {c} --help` has no example:\n{help}"
        );
        assert!(
            help.contains(&format!("gazeline {c} ")),
            "{c}: the example runs {c}:\n{help}"
        );
    }
    let help = expect_code(&["segment", "--help"], 0);
    for flag in ["--task", "--overrides"] {
        assert!(help.contains(flag), "{help}");
    }
}

#[test]
fn synth_inspect_ingest_split_segment() {
    let tmp = tempfile::tempdir().unwrap();
    let sessions = tmp.path().join("sessions");
    let ds = tmp.path().join("ds");

    let out = expect_code(
        &[
            "-q",
            "synth",
            "--out",
            p(&sessions),
            "--sessions",
            "2",
            "--seed",
            "4",
        ],
        0,
    );
    assert_eq!(
        out.lines().count(),
        2,
        "one session folder per line:\n{out}"
    );
    let first = out.lines().next().unwrap().to_string();
    let id = Path::new(&first)
        .file_name()
        .unwrap()
        .to_str()
        .unwrap()
        .to_string();

    let out = expect_code(&["inspect", &first], 0);
    assert!(out.contains(&id), "{out}");
    let json = expect_code(&["inspect", &first, "--json"], 0);
    serde_json::from_str::<serde_json::Value>(&json).expect("inspect --json prints JSON");

    let out = expect_code(&["-q", "ingest", p(&sessions), "--out", p(&ds)], 0);
    assert!(out.contains("episodes 2 written, 0 failed"), "{out}");
    assert!(out.contains("split    "), "{out}");
    let mcap = ds.join(format!("episodes/{id}.mcap"));
    assert!(mcap.is_file() && ds.join("dataset.json").is_file());

    let out = expect_code(&["inspect", p(&mcap)], 0);
    assert!(out.contains("/episode/subtask"), "{out}");
    assert!(
        out.contains("annotations.toml"),
        "the MCAP attaches the annotations:\n{out}"
    );
    expect_code(&["inspect", p(&ds)], 0);

    let out = expect_code(&["split", p(&ds), "--val", "0.5", "--seed", "3"], 0);
    assert!(
        out.starts_with(&format!("split {}: ", ds.display())),
        "{out}"
    );

    let out = expect_code(&["-q", "segment", p(&ds)], 0);
    assert!(
        out.contains("episodes 2 segmented: 0 relabelled, 2 unchanged; 0 failed"),
        "{out}"
    );
    assert!(out.contains("starts   2 from gripper events"), "{out}");

    // Overrides for an episode the dataset does not have: the others run, exit code 2.
    let typo = tmp.path().join("typo.toml");
    std::fs::write(&typo, "[episodes.nope.start_frame]\nred_pick = 3\n").unwrap();
    let o = gazeline(&["-q", "segment", p(&ds), "--overrides", p(&typo)]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let out = stdout(&o);
    assert!(out.contains("episodes 2 segmented"), "{out}");
    assert!(out.contains("FAILED   ") && out.contains("nope"), "{out}");

    // A task file that does not parse: an error naming the file, exit code 1.
    let bad = tmp.path().join("bad_task.toml");
    std::fs::write(&bad, "name = 3\n").unwrap();
    let o = gazeline(&["-q", "segment", p(&ds), "--task", p(&bad)]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("bad_task.toml"), "{}", stderr(&o));
}

#[test]
fn ingest_with_one_broken_session_writes_the_other_and_exits_non_zero() {
    let tmp = tempfile::tempdir().unwrap();
    let sessions = tmp.path().join("sessions");
    let ds = tmp.path().join("ds");
    let out = expect_code(
        &[
            "-q",
            "synth",
            "--out",
            p(&sessions),
            "--sessions",
            "2",
            "--seed",
            "8",
        ],
        0,
    );
    let dirs: Vec<&str> = out.lines().collect();
    let broken = Path::new(dirs[0]);
    let good_id = Path::new(dirs[1]).file_name().unwrap().to_str().unwrap();
    std::fs::remove_file(broken.join("robot/robot_data.csv")).unwrap();

    let o = gazeline(&["-q", "ingest", p(&sessions), "--out", p(&ds)]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let out = stdout(&o);
    assert!(out.contains("episodes 1 written, 1 failed"), "{out}");
    let failed = out
        .lines()
        .find(|l| l.starts_with("FAILED"))
        .unwrap_or_else(|| panic!("{out}"));
    assert!(
        failed.contains("robot_data.csv"),
        "the failure names the file: {failed}"
    );
    for ext in ["mcap", "parquet", "json"] {
        assert!(
            ds.join(format!("episodes/{good_id}.{ext}")).is_file(),
            "{ext}"
        );
    }
    assert!(ds.join("dataset.json").is_file());
}

/// `gazeline inspect X | head`: a reader that has gone is not a crash (no panic, exit 0),
/// and `--device cuda` in a CPU build says how to get CUDA instead of failing later.
#[test]
fn a_closed_stdout_ends_quietly_and_cuda_without_the_feature_is_explained() {
    use std::process::Stdio;
    let sample = Path::new(env!("CARGO_MANIFEST_DIR")).join("sample_logs/replace_s7_0000");
    let mut child = Command::new(env!("CARGO_BIN_EXE_gazeline"))
        .args(["inspect", p(&sample)])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take()); // the reader closes before a line is written
    let o = child.wait_with_output().unwrap();
    let err = stderr(&o);
    assert!(!err.contains("panicked"), "{err}");
    assert_eq!(o.status.code(), Some(0), "{err}");

    if !cfg!(feature = "cuda") {
        let tmp = tempfile::tempdir().unwrap();
        let out = tmp.path().join("m");
        let o = gazeline(&["train", p(&sample), "--out", p(&out), "--device", "cuda:1"]);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(1), "{err}");
        assert!(
            err.contains("--device cuda:1: this gazeline was built without CUDA")
                && err.contains("--features cuda"),
            "{err}"
        );
        let o = gazeline(&["evaluate", p(&sample), "--model", "m", "--device", "gpu"]);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{err}"); // clap's usage error
        assert!(err.contains("expected cpu, cuda or cuda:N"), "{err}");
    }
}

/// Arguments out of range are usage errors (exit code 2) that name the option and the range,
/// refused before any folder is made or any session read.
#[test]
fn out_of_range_val_and_fps_are_refused_before_anything_is_written() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("ds");
    for val in ["1.5", "-0.1", "nan"] {
        // `--val=X`: a value that starts with '-' would be read as an option otherwise.
        let o = gazeline(&["split", p(&ds), &format!("--val={val}")]);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "--val {val}: {err}");
        assert!(
            err.contains(&format!("invalid value '{val}' for '--val <VAL>'"))
                && err.contains("expected a fraction of the episodes in [0, 1]"),
            "{err}"
        );
    }
    assert!(!ds.exists(), "split made the folder before refusing --val");
    // The bounds themselves are fractions: 0 and 1 get past the argument check (and then fail
    // on the folder, which has no episodes).
    for val in ["0", "1"] {
        let o = gazeline(&["split", p(&ds), "--val", val]);
        assert_eq!(o.status.code(), Some(1), "--val {val}: {}", stderr(&o));
        assert!(!stderr(&o).contains("--val"), "{}", stderr(&o));
    }
    std::fs::remove_dir_all(&ds).unwrap();

    let sample = Path::new(env!("CARGO_MANIFEST_DIR")).join("sample_logs/replace_s7_0000");
    let o = gazeline(&["ingest", p(&sample), "--out", p(&ds), "--fps", "0"]);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    // A grid of 0 frames per second has no ticks: the option and its range are named.
    assert!(
        err.contains("invalid value '0' for '--fps <FPS>'") && err.contains("0 is not in 1.."),
        "{err}"
    );
    assert!(
        !ds.exists(),
        "the output folder was made before the usage error"
    );
}

/// `train --lstm-init chrono` sets an LSTM's gate biases: another arch is refused by name
/// before any dataset is read.
#[test]
fn train_refuses_an_lstm_initialisation_for_another_arch() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("m");
    let data = tmp.path().join("no_dataset_needed");
    let o = gazeline(&[
        "train",
        p(&data),
        "--arch",
        "transformer",
        "--lstm-init",
        "chrono",
        "--out",
        p(&out),
    ]);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("the chrono LSTM initialisation is for --arch lstm"),
        "{err}"
    );
    assert!(!out.join("model.safetensors").exists());
}

/// `sim --binary-gripper` takes a closure: a value outside (0, 1] is refused before any model
/// is loaded or any output written, naming the option and the value.
#[test]
fn sim_refuses_a_binary_gripper_threshold_outside_the_closure_range() {
    let tmp = tempfile::tempdir().unwrap();
    let models = Path::new(env!("CARGO_MANIFEST_DIR")).join("sample_logs/models");
    let out = tmp.path().join("sim");
    for c in ["1.5", "0", "nan"] {
        let o = gazeline(&[
            "sim",
            "--models-dir",
            p(&models),
            "--archs",
            "transformer",
            "--trials",
            "1",
            "--binary-gripper",
            c,
            "--out",
            p(&out),
        ]);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(1), "{c}: {err}");
        assert!(
            err.contains("--binary-gripper must be a closure in (0, 1]"),
            "{c}: {err}"
        );
        assert!(!out.exists(), "{c}: the output folder was made");
    }
}
