//! `gazeline clocks` on sessions `synth --sync-ttl` writes: the gaze clock found from the TTL
//! line's edges must be the one the synthetic rig ran on (its `session.toml` before we spoil
//! it), to 1 ms and 1 ppm, with an edge the glasses missed.

use std::io::{Read, Write};
use std::path::Path;
use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_gazeline");

fn gaze_clock(dir: &Path) -> (f64, f64) {
    let t: toml::Table = std::fs::read_to_string(dir.join("session.toml"))
        .unwrap()
        .parse()
        .unwrap();
    let c = &t["gaze"]["clock"];
    (
        c["offset_s"].as_float().unwrap(),
        c["drift_ppm"].as_float().unwrap(),
    )
}

fn events(dir: &Path) -> String {
    let mut text = String::new();
    flate2::read::MultiGzDecoder::new(std::fs::File::open(dir.join("gaze/eventdata.gz")).unwrap())
        .read_to_string(&mut text)
        .unwrap();
    text
}

fn write_events(dir: &Path, text: &str) {
    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    gz.write_all(text.as_bytes()).unwrap();
    std::fs::write(dir.join("gaze/eventdata.gz"), gz.finish().unwrap()).unwrap();
}

#[test]
fn clocks_finds_the_gaze_clock_from_ttl_edges_with_one_missing_and_writes_it() {
    let tmp = tempfile::tempdir().unwrap();
    let op = gazeline_synth::Operator::default();
    let dir = gazeline_synth::generate_rig(
        tmp.path(),
        1,
        5,
        &op,
        gazeline_synth::Rig {
            sync_ttl: true,
            lsl: false,
        },
    )
    .unwrap()
    .remove(0);
    let truth = gaze_clock(&dir);
    // The robot log has the line; the glasses saw every edge but the third pulse.
    let header = std::fs::read_to_string(dir.join("robot/robot_data.csv")).unwrap();
    assert!(header
        .lines()
        .next()
        .unwrap()
        .ends_with(" actual_digital_output_bits"));
    let text = events(&dir);
    let lines: Vec<&str> = text.lines().collect();
    assert!(lines.len() >= 12, "{} sync events", lines.len());
    assert!(lines[4].contains("\"value\":1") && lines[5].contains("\"value\":0"));
    let kept: String = lines
        .iter()
        .enumerate()
        .filter(|(i, _)| *i != 4 && *i != 5)
        .map(|(_, l)| format!("{l}\n"))
        .collect();
    write_events(&dir, &kept);
    // A gaze clock typed in wrong by 0.25 s and 80 ppm.
    let toml_text = std::fs::read_to_string(dir.join("session.toml")).unwrap();
    let wrong = toml_text.replacen(
        &format!(
            "[gaze.clock]\noffset_s = {}\ndrift_ppm = {}",
            truth.0, "0.0"
        ),
        &format!(
            "[gaze.clock]\noffset_s = {}\ndrift_ppm = 80.0",
            truth.0 + 0.25
        ),
        1,
    );
    assert_ne!(
        wrong, toml_text,
        "the [gaze.clock] table as synth writes it"
    );
    std::fs::write(dir.join("session.toml"), &wrong).unwrap();

    // Without --write: printed, not written.
    let o = Command::new(BIN).arg("clocks").arg(&dir).output().unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(
        stdout.contains("robot edges without a glasses edge"),
        "{stdout}"
    );
    assert_eq!(
        std::fs::read_to_string(dir.join("session.toml")).unwrap(),
        wrong
    );

    let o = Command::new(BIN)
        .args(["clocks", "--write"])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let found = gaze_clock(&dir);
    assert!((found.0 - truth.0).abs() < 1e-3, "{found:?} vs {truth:?}");
    assert!((found.1 - truth.1).abs() < 1.0, "{found:?} vs {truth:?}");
    // The rest of session.toml is as it was, and it still loads.
    let after = std::fs::read_to_string(dir.join("session.toml")).unwrap();
    assert!(after.contains("[robot.clock]") && after.contains("task = \"replace\""));
    gazeline_readers::load_session(&dir).unwrap();

    // No sync line in the session: the error names the file.
    std::fs::remove_file(dir.join("gaze/eventdata.gz")).unwrap();
    let o = Command::new(BIN).arg("clocks").arg(&dir).output().unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr.contains("eventdata.gz"), "{stderr}");
}

/// The shift `clocks --hand` prints.
fn hand_shift(dir: &Path) -> f64 {
    let o = Command::new(BIN)
        .args(["clocks", "--hand"])
        .arg(dir)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let s = stdout
        .split("best at s = ")
        .nth(1)
        .unwrap_or_else(|| panic!("{stdout}"));
    s.split(' ').next().unwrap().parse().unwrap()
}

#[test]
fn without_a_sync_line_the_hand_check_finds_a_gaze_clock_off_by_seconds() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = gazeline_synth::generate(tmp.path(), 1, 3)
        .unwrap()
        .remove(0);
    // The synthetic operator's eyes reach each target before the hand: with the right clock
    // the best shift is that lead, negative and within the plausible range.
    let right = hand_shift(&dir);
    let (lo, hi) = gazeline_pipeline::clocks::PLAUSIBLE_HAND_SHIFT_S;
    assert!((lo..=hi).contains(&right), "{right}");
    // The gaze clock 3 s late: the best shift moves by those 3 s (within the lead's spread).
    let (offset, _) = gaze_clock(&dir);
    let text = std::fs::read_to_string(dir.join("session.toml")).unwrap();
    let late = text.replacen(
        &format!("[gaze.clock]\noffset_s = {offset}\n"),
        &format!("[gaze.clock]\noffset_s = {}\n", offset + 3.0),
        1,
    );
    assert_ne!(late, text);
    std::fs::write(dir.join("session.toml"), late).unwrap();
    let shifted = hand_shift(&dir);
    assert!(
        (shifted - right - 3.0).abs() < 0.3,
        "{right} then {shifted}"
    );
}

/// `synth --lsl`: the same session recorded through Lab Streaming Layer (gaze, robot and
/// frame times as three streams on three clocks in one XDF file, with LabRecorder's jittered
/// clock offsets) ingests into the episode the device files give: the offsets are applied.
#[test]
fn an_lsl_recording_ingests_into_the_episode_of_the_device_files() {
    let tmp = tempfile::tempdir().unwrap();
    let op = gazeline_synth::Operator::default();
    let mut dirs = Vec::new();
    for (name, lsl) in [("files", false), ("lsl", true)] {
        let out = tmp.path().join(name);
        let rig = gazeline_synth::Rig {
            sync_ttl: false,
            lsl,
        };
        gazeline_synth::generate_rig(&out, 1, 7, &op, rig).unwrap();
        let ds = tmp.path().join(format!("ds_{name}"));
        let run = Command::new(BIN)
            .args(["-q", "ingest"])
            .arg(&out)
            .arg("--out")
            .arg(&ds)
            .output()
            .unwrap();
        assert!(
            run.status.success(),
            "{}",
            String::from_utf8_lossy(&run.stderr)
        );
        dirs.push(ds.join("episodes/replace_s7_0000.parquet"));
    }
    let xdf_session = tmp.path().join("lsl/replace_s7_0000");
    assert!(xdf_session.join("lsl/recording.xdf").is_file());
    assert!(!xdf_session.join("gaze").exists() && !xdf_session.join("robot").exists());
    let [a, b] =
        [&dirs[0], &dirs[1]].map(|p| gazeline_formats::frame_table::read_episode(p).unwrap());
    assert_eq!(a.frames.len(), b.frames.len());
    let mut gaze_px = 0.0f32;
    let mut state = 0.0f32;
    for (x, y) in a.frames.iter().zip(&b.frames) {
        // The same frame on each tick, the same subtask.
        assert_eq!(x.camera_frame_index, y.camera_frame_index);
        assert_eq!(x.subtask_index, y.subtask_index);
        assert_eq!(x.image_left, y.image_left);
        assert!((x.t_camera_session_s - y.t_camera_session_s).abs() < 1e-4);
        for (p, q) in x.state.iter().zip(&y.state) {
            state = state.max((p - q).abs());
        }
        assert_eq!(x.gaze_left_px.is_some(), y.gaze_left_px.is_some());
        if let (Some(p), Some(q)) = (x.gaze_left_px, y.gaze_left_px) {
            gaze_px = gaze_px.max((p[0] - q[0]).abs().max((p[1] - q[1]).abs()));
        }
    }
    // Tens of microseconds of clock error move a 1 m/s arm by tens of micrometres.
    assert!(state < 1e-4, "state differs by {state}");
    assert!(gaze_px < 0.01, "gaze differs by {gaze_px} px");
}

/// Receive times: a ROS 2 bag whose robot, camera and gaze stamp their messages on three
/// clocks of their own (offsets of seconds, drifts of tens of ppm), received by one recorder
/// with jittery latencies. `clocks --receive --write` must give the camera and gaze the
/// clocks that put their stamps on the robot's session time, to 0.3 ms and 1 ppm over the
/// minute, and leave the robot's clock (the reference) as it is.
#[test]
fn receive_times_in_a_bag_give_each_senders_clock() {
    use gazeline_formats::ros2::msgs::{
        CompressedImage, Header, JointState, Point, PointStamped, Time,
    };
    use gazeline_formats::ros2::RosMessage;

    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("s");
    std::fs::create_dir_all(dir.join("bag")).unwrap();
    // True time tau = the recorder's clock (s since T0). A sender stamps
    // T0 + delta + tau * (1 + eps).
    const T0: f64 = 1_700_000_000.0;
    let clocks = [
        ("robot", 0.75, 25e-6),
        ("camera", -1.30, -15e-6),
        ("gaze", 3.20, 60e-6),
    ];
    let stamp = |k: usize, tau: f64| T0 + clocks[k].1 + tau * (1.0 + clocks[k].2);
    let mut rng = gazeline_base::rng::Rng::stream(3, "latency");
    let mut items: Vec<(u64, &str, Vec<u8>)> = Vec::new();
    let ns = |s: f64| (s * 1e9).round() as u64;
    let header = |s: f64| Header::new(Time::from_ns(ns(s)), "x");
    let mut push = |items: &mut Vec<(u64, &str, Vec<u8>)>, tau: f64, topic, data: Vec<u8>| {
        // 0.3 ms at least, mostly up to 3 ms, one in 20 up to 40 ms more.
        let mut lat = rng.uniform(0.0003, 0.003);
        if rng.uniform(0.0, 1.0) < 0.05 {
            lat += rng.uniform(0.0, 0.04);
        }
        items.push((ns(T0 + tau + lat), topic, data));
    };
    for i in 0..7500 {
        let tau = i as f64 / 125.0;
        let js = JointState {
            header: header(stamp(0, tau)),
            name: vec!["shoulder_pan_joint".into()],
            position: vec![0.0],
            velocity: vec![],
            effort: vec![],
        };
        push(&mut items, tau, "/joint_states", js.encode());
    }
    for i in 0..900 {
        let tau = i as f64 / 15.0;
        let img = CompressedImage {
            header: header(stamp(1, tau)),
            format: "jpeg".into(),
            data: vec![],
        };
        push(&mut items, tau, "/zed/left/compressed", img.encode());
    }
    for i in 0..6000 {
        let tau = i as f64 / 100.0;
        let p = PointStamped {
            header: header(stamp(2, tau)),
            point: Point {
                x: 4.0,
                y: 2.0,
                z: 0.0,
            },
        };
        push(&mut items, tau, "/gaze", p.encode());
    }
    items.sort_by_key(|(t, topic, _)| (*t, *topic));
    let file = dir.join("bag/run_0.mcap");
    let mut w = mcap::WriteOptions::new()
        .profile("ros2")
        .create(std::io::BufWriter::new(
            std::fs::File::create(&file).unwrap(),
        ))
        .unwrap();
    let meta = std::collections::BTreeMap::new();
    let mut ch = std::collections::BTreeMap::new();
    for (topic, ty) in [
        ("/joint_states", "sensor_msgs/msg/JointState"),
        ("/zed/left/compressed", "sensor_msgs/msg/CompressedImage"),
        ("/gaze", "geometry_msgs/msg/PointStamped"),
    ] {
        let s = w.add_schema(ty, "ros2msg", b"").unwrap();
        ch.insert(topic, w.add_channel(s, topic, "cdr", &meta).unwrap());
    }
    for (seq, (t, topic, data)) in items.iter().enumerate() {
        let h = mcap::records::MessageHeader {
            channel_id: ch[topic],
            sequence: seq as u32,
            log_time: *t,
            publish_time: *t,
        };
        w.write_to_known_channel(&h, data).unwrap();
    }
    w.finish().unwrap();
    drop(w);
    let toml_text = crate::common::bag::session_toml("bag/run_0.mcap", "header_stamp", false)
        .replace("[robot]", "# the arm's controller\n[robot]");
    std::fs::write(dir.join("session.toml"), &toml_text).unwrap();

    let out = Command::new(BIN)
        .args(["clocks", "--receive", "--write"])
        .arg(&dir)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    println!("{stdout}");
    for topic in ["/joint_states", "/zed/left/compressed", "/gaze"] {
        assert!(stdout.contains(topic), "{stdout}");
    }
    let cfg = gazeline_session::SessionConfig::load(&dir).unwrap();
    assert_eq!(
        cfg.robot.clock.offset_s, -1_700_000_000.0,
        "the reference stays"
    );
    // Session time as the robot's stamps define it, at true time tau.
    let session_at = |tau: f64| cfg.robot.clock.session_from_device(stamp(0, tau));
    for (k, c) in [(1, cfg.camera.clock), (2, cfg.gaze.clock)] {
        for tau in [0.0, 30.0, 59.9] {
            let err = c.session_from_device(stamp(k, tau)) - session_at(tau);
            assert!(
                err.abs() < 3e-4,
                "{}: {err} s at {tau}\n{stdout}",
                clocks[k].0
            );
        }
        let want_ppm = ((1.0 + clocks[0].2) / (1.0 + clocks[k].2) - 1.0) * 1e6;
        assert!(
            (c.drift_ppm - want_ppm).abs() < 1.0,
            "{}: {} ppm, want {want_ppm}",
            clocks[k].0,
            c.drift_ppm
        );
    }
    // Only the clocks changed: the comment is kept.
    let text = std::fs::read_to_string(dir.join("session.toml")).unwrap();
    assert!(text.contains("# the arm's controller"));
}
