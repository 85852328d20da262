//! The bad-input corpus (see `README.md` here): broken sessions and files, each made from one
//! short real-format session by one mutation, all ingested in ONE run next to a good session.
//! Each case asserts the exact error (the session fails alone) or the exact drops and warnings
//! (the session converts); the good session and every recoverable case still convert.

use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

use gazeline_pipeline::ingest::{self, IngestOptions};

/// A mutation of the base session in `dir`.
type Mutate = fn(&Path);

struct Case {
    id: &'static str,
    mutate: Mutate,
    /// The outcome line, `<S>` standing for the case's session folder.
    expect: &'static str,
    /// Why that outcome is the right one for a user (not only what the program printed).
    why: &'static str,
}

// ---- helpers over the base session's files ---------------------------------------------------

const ROBOT: &str = "robot/robot_data.csv";
const GAZE: &str = "gaze/gazedata.gz";
const STAMPS: &str = "camera/timestamps.csv";

fn read(dir: &Path, rel: &str) -> Vec<u8> {
    std::fs::read(dir.join(rel)).unwrap()
}

fn write(dir: &Path, rel: &str, bytes: &[u8]) {
    std::fs::write(dir.join(rel), bytes).unwrap();
}

fn text(dir: &Path, rel: &str) -> String {
    String::from_utf8(read(dir, rel)).unwrap()
}

fn gunzip(bytes: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    flate2::read::MultiGzDecoder::new(bytes)
        .read_to_end(&mut out)
        .unwrap();
    out
}

fn gzip(bytes: &[u8]) -> Vec<u8> {
    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    gz.write_all(bytes).unwrap();
    gz.finish().unwrap()
}

/// Lines of a text file with their endings, so a rewrite keeps `\r\n` as it was.
fn lines(s: &str) -> Vec<String> {
    s.split_inclusive('\n').map(String::from).collect()
}

/// Rewrite data line `k` (0 = header) of a text file.
fn edit_line(dir: &Path, rel: &str, k: usize, f: impl Fn(&str) -> String) {
    let mut ls = lines(&text(dir, rel));
    ls[k] = f(&ls[k]);
    write(dir, rel, ls.concat().as_bytes());
}

/// Rewrite every data line of the gaze file (decompressed).
fn edit_gaze(dir: &Path, f: impl Fn(usize, &str) -> String) {
    let plain = String::from_utf8(gunzip(&read(dir, GAZE))).unwrap();
    let out: String = lines(&plain)
        .iter()
        .enumerate()
        .map(|(i, l)| f(i, l))
        .collect();
    write(dir, GAZE, &gzip(out.as_bytes()));
}

/// Replace the `timestamp` of a G3 JSON line.
fn gaze_time(line: &str, f: impl Fn(f64) -> f64) -> String {
    let (head, rest) = line.split_once("\"timestamp\":").unwrap();
    let (t, tail) = rest.split_once(',').unwrap();
    format!("{head}\"timestamp\":{},{tail}", f(t.parse().unwrap()))
}

/// Replace the first field (timestamp) of an RTDE row.
fn robot_time(line: &str, f: impl Fn(f64) -> f64) -> String {
    let (t, rest) = line.split_once(' ').unwrap();
    format!("{} {rest}", f(t.parse().unwrap()))
}

/// Replace field `col` of an RTDE row.
fn robot_field(line: &str, col: usize, value: &str) -> String {
    let end = line.trim_end_matches(['\r', '\n']);
    let eol = &line[end.len()..];
    let mut fields: Vec<&str> = end.split(' ').collect();
    fields[col] = value;
    format!("{}{eol}", fields.join(" "))
}

fn robot_column(dir: &Path, name: &str) -> usize {
    let header = lines(&text(dir, ROBOT))[0].clone();
    header
        .trim_end()
        .split(' ')
        .position(|c| c == name)
        .unwrap()
}

fn utf16(bytes: &[u8]) -> Vec<u8> {
    let s = String::from_utf8(bytes.to_vec()).unwrap();
    let mut out = vec![0xFF, 0xFE];
    for u in s.encode_utf16() {
        out.extend_from_slice(&u.to_le_bytes());
    }
    out
}

fn session_toml(dir: &Path, f: impl Fn(&str) -> String) {
    let s = text(dir, "session.toml");
    let t = f(&s);
    assert_ne!(s, t, "mutation changed nothing");
    write(dir, "session.toml", t.as_bytes());
}

/// The base session's G3 gaze rewritten as another tracker's file: each record's time (s) and
/// `gaze2d` (or `None` when lost), in file order.
fn g3_records(dir: &Path) -> Vec<(f64, Option<[f64; 2]>)> {
    let plain = String::from_utf8(gunzip(&read(dir, GAZE))).unwrap();
    plain
        .lines()
        .map(|l| {
            let v: serde_json::Value = serde_json::from_str(l).unwrap();
            let p = v["data"]["gaze2d"]
                .as_array()
                .map(|a| [a[0].as_f64().unwrap(), a[1].as_f64().unwrap()]);
            (v["timestamp"].as_f64().unwrap(), p)
        })
        .collect()
}

/// Make the session's gaze Tobii Pro HMD CSV (`gaze/hmd.csv`): each G3 point turned back into
/// the direction that projects onto it through the session's intrinsics (256 px, f 220, c 128),
/// both eyes alike, µs of the same clock.
fn to_tobii_hmd(dir: &Path) {
    let mut csv = String::from("device_time_stamp,system_time_stamp");
    for side in ["left", "right"] {
        for c in gazeline_readers::gaze_csv::TOBII_HMD_EYE_COLUMNS {
            csv.push_str(&format!(",{side}_{c}"));
        }
    }
    csv.push('\n');
    for (t, p) in g3_records(dir) {
        let us = (t * 1e6).round() as i64;
        let eye = match p {
            Some([x, y]) => {
                let d = [
                    -(x * 256.0 - 128.0) / 220.0,
                    -(y * 256.0 - 128.0) / 220.0,
                    1.0,
                ];
                let n = (d[0] * d[0] + d[1] * d[1] + 1.0).sqrt();
                format!(
                    "\"({}, {}, {})\",1,\"(30.0, -1.0, -38.0)\",1,3.5,1,\"(0.5, 0.5)\",1",
                    d[0] / n,
                    d[1] / n,
                    d[2] / n
                )
            }
            None => "\"(nan, nan, nan)\",0,\"(nan, nan, nan)\",0,,0,\"(nan, nan)\",0".into(),
        };
        csv.push_str(&format!("{us},{us},{eye},{eye}\n"));
    }
    write(dir, "gaze/hmd.csv", csv.as_bytes());
    session_toml(dir, |s| {
        s.replace("format = \"tobii_g3\"", "format = \"tobii_pro_hmd_csv\"")
            .replace("file = \"gaze/gazedata.gz\"", "file = \"gaze/hmd.csv\"")
            .replace("displayed_image = \"left\"\n", "")
    });
}

/// Make the session's gaze a Pupil Cloud export (`gaze/gaze.csv` in px of a 1600 x 1200 scene
/// camera, ns of the same clock, lost records not worn) with a `blinks.csv` of one blink.
fn to_pupil_cloud(dir: &Path) {
    let mut csv = String::from(
        "section id,recording id,timestamp [ns],gaze x [px],gaze y [px],worn,fixation id,blink id,azimuth [deg],elevation [deg]\n",
    );
    let records = g3_records(dir);
    for (t, p) in &records {
        let ns = (t * 1e9).round() as i64;
        let [x, y] = p.unwrap_or([0.5, 0.5]);
        let worn = u8::from(p.is_some());
        csv.push_str(&format!(
            "s,r,{ns},{},{},{worn},,,0.0,0.0\n",
            x * 1600.0,
            y * 1200.0
        ));
    }
    write(dir, "gaze/gaze.csv", csv.as_bytes());
    let b0 = (records[100].0 * 1e9).round() as i64;
    write(
        dir,
        "gaze/blinks.csv",
        format!("section id,recording id,blink id,start timestamp [ns],end timestamp [ns],duration [ms]\ns,r,1,{b0},{},100\n", b0 + 100_000_000).as_bytes(),
    );
    session_toml(dir, |s| {
        s.replace(
            "format = \"tobii_g3\"",
            "format = \"pupil_cloud\"\nimage_size_px = [1600, 1200]",
        )
        .replace("file = \"gaze/gazedata.gz\"", "file = \"gaze/gaze.csv\"")
    });
}

/// Make the session's gaze a Neon native recording (`gaze/neon/`: `gaze ps1.raw` float32 px of
/// a 1600 x 1200 scene camera, `gaze ps1.time` int64 ns of the same clock, `worn ps1.raw` 0
/// for lost records).
fn to_neon_recording(dir: &Path) {
    let (mut raw, mut time, mut worn) = (Vec::new(), Vec::new(), Vec::new());
    std::fs::create_dir_all(dir.join("gaze/neon")).unwrap();
    for (t, p) in g3_records(dir) {
        let [x, y] = p.unwrap_or([0.5, 0.5]);
        raw.extend_from_slice(&((x * 1600.0) as f32).to_le_bytes());
        raw.extend_from_slice(&((y * 1200.0) as f32).to_le_bytes());
        time.extend_from_slice(&((t * 1e9).round() as i64).to_le_bytes());
        worn.push(u8::from(p.is_some()));
    }
    write(dir, "gaze/neon/gaze ps1.raw", &raw);
    write(dir, "gaze/neon/gaze ps1.time", &time);
    write(dir, "gaze/neon/worn ps1.raw", &worn);
    session_toml(dir, |s| {
        s.replace(
            "format = \"tobii_g3\"",
            "format = \"neon_recording\"\nimage_size_px = [1600, 1200]",
        )
        .replace("file = \"gaze/gazedata.gz\"", "file = \"gaze/neon\"")
    });
}

/// Make the session's camera one scene camera, as Pupil Cloud exports it: the left frames
/// encoded into `camera/scene.mp4` (H.264, ffmpeg) and `camera/world_timestamps.csv` with
/// each frame's left time in ns.
fn to_pupil_cloud_camera(dir: &Path) {
    let times = encode_scene_video(dir, "camera/scene.mp4");
    let mut csv = String::from("section id,recording id,timestamp [ns]\n");
    for t in times {
        csv.push_str(&format!("s1,r1,{}\n", (t * 1e9).round() as i64));
    }
    write(dir, "camera/world_timestamps.csv", csv.as_bytes());
    scene_camera_toml(dir, "pupil_cloud", "camera/world_timestamps.csv");
}

/// The same as Pupil Capture records it: `camera/world.mp4` and `camera/world_timestamps.npy`
/// (numpy's version 1.0 layout, float64 seconds).
fn to_pupil_core_camera(dir: &Path) {
    let times = encode_scene_video(dir, "camera/world.mp4");
    let mut header = format!(
        "{{'descr': '<f8', 'fortran_order': False, 'shape': ({},), }}",
        times.len()
    );
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut npy = b"\x93NUMPY\x01\x00".to_vec();
    npy.extend((header.len() as u16).to_le_bytes());
    npy.extend(header.as_bytes());
    for t in times {
        npy.extend(t.to_le_bytes());
    }
    write(dir, "camera/world_timestamps.npy", &npy);
    scene_camera_toml(dir, "pupil_core", "camera/world_timestamps.npy");
}

fn scene_camera_toml(dir: &Path, format: &str, timestamps: &str) {
    session_toml(dir, |s| {
        s.replace(
            "format = \"image_folder\"",
            &format!("format = \"{format}\""),
        )
        .replace("left = \"camera/left\"\n", "")
        .replace("right = \"camera/right\"\n", "")
        .replace(
            "timestamps = \"camera/timestamps.csv\"",
            &format!("timestamps = \"{timestamps}\""),
        )
    });
}

/// Encode the session's left frames, in `timestamps.csv` order, into `video` (H.264 by
/// ffmpeg); returns each frame's left time.
fn encode_scene_video(dir: &Path, video: &str) -> Vec<f64> {
    use std::process::{Command, Stdio};
    let stamps = text(dir, STAMPS);
    let mut rgb = Vec::new();
    let mut times = Vec::new();
    let (mut w, mut h) = (0, 0);
    for line in stamps.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let index: u64 = f[0].trim().parse().unwrap();
        let t: f64 = f[1].trim().parse().unwrap();
        let img = std::fs::read_dir(dir.join("camera/left"))
            .unwrap()
            .map(|e| e.unwrap().path())
            .find(|p| {
                p.file_stem()
                    .and_then(|s| s.to_str())
                    .and_then(|s| s.parse::<u64>().ok())
                    == Some(index)
            })
            .unwrap();
        let img = image::open(img).unwrap().to_rgb8();
        (w, h) = img.dimensions();
        rgb.extend_from_slice(img.as_raw());
        times.push(t);
    }
    let mut child = Command::new("ffmpeg")
        .args([
            "-y",
            "-loglevel",
            "error",
            "-f",
            "rawvideo",
            "-pix_fmt",
            "rgb24",
            "-s",
        ])
        .arg(format!("{w}x{h}"))
        .args([
            "-r", "15", "-i", "-", "-c:v", "libx264", "-pix_fmt", "yuv420p", "-crf", "18",
        ])
        .arg(dir.join(video))
        .stdin(Stdio::piped())
        .spawn()
        .expect("ffmpeg (the scene video cases encode their video with it)");
    child.stdin.take().unwrap().write_all(&rgb).unwrap();
    assert!(child.wait().unwrap().success());
    times
}

/// Make the session's gaze an LSL stream of an XDF recording (`gaze/recording.xdf`, stream
/// `g3_gaze`: x, y normalized, NaN when lost), on the glasses' clock with zero offsets.
fn to_xdf(dir: &Path) {
    use gazeline_synth::lsl::{LslStream, XdfWriter};
    let samples: Vec<(f64, f64, Vec<f64>)> = g3_records(dir)
        .into_iter()
        .map(|(t, p)| (t, t, p.unwrap_or([f64::NAN; 2]).to_vec()))
        .collect();
    let (t0, t1) = (samples[0].0, samples[samples.len() - 1].0);
    let stream = LslStream {
        name: "g3_gaze".into(),
        kind: "Gaze".into(),
        nominal_srate: 100.0,
        source_id: "g3".into(),
        hostname: "relay".into(),
        channels: vec![
            ("x".into(), "normalized".into()),
            ("y".into(), "normalized".into()),
        ],
        samples,
        clock_offsets: vec![(t0, 0.0), (t1, 0.0)],
        footer_sample_count: None,
    };
    write(
        dir,
        "gaze/recording.xdf",
        &XdfWriter::write(&[stream], "bad-input corpus"),
    );
    session_toml(dir, |s| {
        s.replace(
            "format = \"tobii_g3\"",
            "format = \"xdf\"\nstream = \"g3_gaze\"",
        )
        .replace(
            "file = \"gaze/gazedata.gz\"",
            "file = \"gaze/recording.xdf\"",
        )
    });
}

/// Remove the camera rows captured between `from_s` and `to_s` after the first frame: a stall.
fn camera_stall(dir: &Path, from_s: f64, to_s: f64) {
    let ls = lines(&text(dir, STAMPS));
    let t = |l: &str| l.split(',').nth(1).unwrap().parse::<f64>().unwrap();
    let t0 = t(&ls[1]);
    let kept: Vec<String> = ls
        .iter()
        .enumerate()
        .filter(|(i, l)| *i == 0 || !(from_s..to_s).contains(&(t(l) - t0)))
        .map(|(_, l)| l.clone())
        .collect();
    assert!(kept.len() < ls.len());
    write(dir, STAMPS, kept.concat().as_bytes());
}

fn first_image(dir: &Path, side: &str) -> PathBuf {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir.join("camera").join(side))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    files[3].clone()
}

// ---- the corpus -------------------------------------------------------------------------------

fn cases() -> Vec<Case> {
    vec![
        // Gaze: Tobii Glasses 3 gazedata.gz
        Case { id: "gaze_truncated_gzip", mutate: |d| {
            let b = read(d, GAZE);
            write(d, GAZE, &b[..b.len() * 6 / 10]);
        }, expect:
            "ok frames=18; gaze: dropped [truncated=1], truncated, first warning \"<S>/gaze/gazedata.gz:281: gzip stream ends early (truncated file): the last line is cut off (120 bytes)\"; gaze frames valid=8 invalid=10; sync warning \"<S>/gaze/gazedata.gz:280: the gaze stream ends at session time 1.469 s, 1.997 s before the camera's last frame: the frames after it have no gaze\"; sync warning \"<S>/gaze/gazedata.gz: only 8 of 18 frames (44 %) have a valid gaze (below 50 %): check the eye tracker's calibration and file\"",
            why: "a cut-off gzip still holds its complete lines: keep them, count the cut one, and say the gaze ends early and is mostly missing" },
        Case { id: "gaze_empty_file", mutate: |d| write(d, GAZE, b""), expect:
            "FAILED <S>/gaze/gazedata.gz: no usable gaze samples (0 records, all dropped); nothing to synchronize: fix or replace this file",
            why: "a gaze file with no record at all is the wrong or a broken file: nothing in it can be gaze, so the session fails with the file named" },
        Case { id: "gaze_invalid_whole_session", mutate: |d| edit_gaze(d, |_, l| {
            let t = l.split("\"timestamp\":").nth(1).unwrap().split(',').next().unwrap().to_string();
            format!("{{\"type\":\"gaze\",\"timestamp\":{t},\"data\":{{}}}}\n")
        }), expect:
            "ok frames=18; gaze frames valid=0 invalid=18; sync warning \"<S>/gaze/gazedata.gz: no valid gaze in any frame (483 records, 0 with a gaze point): every frame's gaze is invalid; check the eye tracker's file and gaze.clock in session.toml\"",
            why: "well-formed records where the tracker saw no eyes are a real recording: convert, every frame's gaze invalid, and say so" },
        Case { id: "gaze_infinite_timestamp", mutate: |d| edit_gaze(d, |i, l| {
            if i == 10 { l.replacen("\"timestamp\":", "\"timestamp\":1e999,\"x\":", 1) } else { l.to_string() }
        }), expect:
            "ok frames=18; gaze: dropped [malformed=1], first warning \"<S>/gaze/gazedata.gz:11: expected a JSON object {\\\"type\\\":\\\"gaze\\\",\\\"timestamp\\\":s,\\\"data\\\":{...}}: number out of range at line 1 column 32\"; gaze frames valid=18 invalid=0",
            why: "one unparseable record is dropped and counted; the rest is gaze" },
        Case { id: "gaze_nan_point", mutate: |d| edit_gaze(d, |i, l| {
            if i == 20 { l.replacen("\"gaze2d\":[", "\"gaze2d\":[NaN,", 1) } else { l.to_string() }
        }), expect:
            "ok frames=18; gaze: dropped [malformed=1], first warning \"<S>/gaze/gazedata.gz:21: expected a JSON object {\\\"type\\\":\\\"gaze\\\",\\\"timestamp\\\":s,\\\"data\\\":{...}}: expected value at line 1 column 55\"; gaze frames valid=18 invalid=0",
            why: "NaN is not JSON: that record is malformed, dropped and counted" },
        Case { id: "gaze_timestamps_backwards", mutate: |d| edit_gaze(d, |i, l| {
            if (30..35).contains(&i) { gaze_time(l, |_| 0.0001) } else { l.to_string() }
        }), expect:
            "ok frames=18; gaze: dropped [timestamp_backwards=5], first warning \"<S>/gaze/gazedata.gz:31: timestamp 0.0001 is before 0.2975 (line 30)\"; gaze frames valid=18 invalid=0",
            why: "samples that go back in time cannot be placed: dropped and counted, the first one named with the time it contradicts" },
        Case { id: "gaze_jumps_by_hours", mutate: |d| edit_gaze(d, |i, l| {
            if i >= 150 { gaze_time(l, |t| t + 7200.0) } else { l.to_string() }
        }), expect:
            "ok frames=18; gaze frames valid=2 invalid=16; sync warning \"<S>/gaze/gazedata.gz:151: the gaze stream has no sample for 7200.010 s (session time 0.169 s to 7200.179 s, lines 150 to 151): a clock jump or a recording pause inside the episode\"; sync warning \"<S>/gaze/gazedata.gz: only 2 of 18 frames (11 %) have a valid gaze (below 50 %): check the eye tracker's calibration and file\"",
            why: "after a two-hour jump no gaze falls in the episode: those frames are invalid, and the gap and the low share are warned about" },
        Case { id: "gaze_utf16", mutate: |d| {
            let plain = gunzip(&read(d, GAZE));
            write(d, GAZE, &gzip(&utf16(&plain)));
        }, expect:
            "FAILED <S>/gaze/gazedata.gz:1: the file is UTF-16 text (it starts with a byte-order mark); expected UTF-8: save it as UTF-8 (iconv -f UTF-16 -t UTF-8)",
            why: "a UTF-16 file is readable after a conversion the user can run: refuse it with that command" },
        Case { id: "gaze_random_bytes", mutate: |d| {
            let junk: Vec<u8> = (0..4096u32).map(|i| (i.wrapping_mul(2654435761) >> 13) as u8).collect();
            write(d, GAZE, &junk);
        }, expect:
            "FAILED <S>/gaze/gazedata.gz: no usable gaze samples (18 records, all dropped, first: <S>/gaze/gazedata.gz:1: expected a JSON object {\"type\":\"gaze\",\"timestamp\":s,\"data\":{...}}: expected value at line 1 column 1); nothing to synchronize: fix or replace this file",
            why: "bytes that hold no gaze record are not a gaze file: fail the session rather than write an episode without gaze" },
        Case { id: "gaze_missing_file", mutate: |d| std::fs::remove_file(d.join(GAZE)).unwrap(), expect:
            "FAILED <S>/gaze/gazedata.gz: missing file: expected the Tobii Glasses 3 gazedata (JSON lines, gzip or plain) here",
            why: "the session names a file that is not there: fail with what was expected" },
        // Gaze: Tobii Pro HMD CSV and Pupil Cloud, made from the base session's gaze
        Case { id: "hmd_direction_not_unit", mutate: |d| {
            to_tobii_hmd(d);
            edit_line(d, "gaze/hmd.csv", 40, |l| {
                let (a, rest) = l.split_once("\"(").unwrap();
                let (_, b) = rest.split_once(")\"").unwrap();
                format!("{a}\"(0.0, 0.0, 2.0)\"{b}")
            });
        }, expect:
            "ok frames=18; gaze: dropped [malformed=1], first warning \"<S>/gaze/hmd.csv:41: column left_gaze_direction_unit_vector: marked valid but its length is 2; expected a unit vector\"; gaze frames valid=18 invalid=0",
            why: "a direction marked valid that is not a unit vector is not a direction: that row is dropped and counted, the column named; the rest converts" },
        Case { id: "hmd_read_as_screen_based", mutate: |d| {
            to_tobii_hmd(d);
            session_toml(d, |s| s.replace("format = \"tobii_pro_hmd_csv\"", "format = \"tobii_pro_csv\""));
        }, expect:
            "FAILED <S>/gaze/hmd.csv:1: this is Tobii Pro HMD gaze data (left_gaze_direction_unit_vector ...), not screen-based data: set gaze.format = \"tobii_pro_hmd_csv\" in session.toml",
            why: "HMD data under the screen-based format has no point on a display: fail and name the format to set" },
        Case { id: "pupil_cloud_blink_row_unreadable", mutate: |d| {
            to_pupil_cloud(d);
            edit_line(d, "gaze/blinks.csv", 1, |l| l.replacen(",1,", ",1,x", 1));
        }, expect:
            "FAILED <S>/gaze/blinks.csv:2: column start timestamp [ns]: expected integer nanoseconds, got \"x1007611000\"; fix or remove the row",
            why: "a blink that cannot be read would leave closed-eye samples in the gaze unseen: fail the session, naming the blinks file and line" },
        Case { id: "pupil_cloud_never_worn", mutate: |d| {
            to_pupil_cloud(d);
            let t = text(d, "gaze/gaze.csv").replace(",1,,,0.0,0.0", ",0,,,0.0,0.0");
            write(d, "gaze/gaze.csv", t.as_bytes());
        }, expect:
            "ok frames=18; gaze frames valid=0 invalid=18; sync warning \"<S>/gaze/gaze.csv: no valid gaze in any frame (483 records, 0 with a gaze point): every frame's gaze is invalid; check the eye tracker's file and gaze.clock in session.toml\"",
            why: "glasses that were never worn give a well-formed file without gaze: convert, every frame's gaze invalid, and say so" },
        Case { id: "neon_recording_time_cut_short", mutate: |d| {
            to_neon_recording(d);
            let t = read(d, "gaze/neon/gaze ps1.time");
            write(d, "gaze/neon/gaze ps1.time", &t[..t.len() - 8 * 3 - 5]);
        }, expect:
            "ok frames=18; gaze: dropped [truncated=4], first warning \"<S>/gaze/neon: `gaze ps1.time` ends with 3 byte(s) of a partial record\"; gaze frames valid=18 invalid=0",
            why: "a recording that stopped between writing gaze and its times: the gaze records without a time (the partial time record among them) are counted as truncated, the partial record named; the rest converts" },
        Case { id: "neon_recording_worn_part_missing", mutate: |d| {
            to_neon_recording(d);
            write(d, "gaze/neon/gaze ps2.raw", &read(d, "gaze/neon/gaze ps1.raw")[..16]);
            write(d, "gaze/neon/gaze ps2.time", &[0u8; 16]);
        }, expect:
            "FAILED <S>/gaze/neon/worn ps2.raw: missing: the other gaze parts have a worn file, this part has none; restore it or remove every worn file",
            why: "worn files for some gaze parts but not all: which samples were worn is unknown for that part, so fail, naming the missing file" },
        Case { id: "pupil_cloud_scene_row_unreadable", mutate: |d| {
            to_pupil_cloud_camera(d);
            edit_line(d, "camera/world_timestamps.csv", 30, |_| "s1,r1,17e8\n".into());
        }, expect:
            "ok frames=18; camera: dropped [malformed=1], first warning \"<S>/camera/world_timestamps.csv:31: column timestamp [ns]: expected integer nanoseconds, got \\\"17e8\\\"\"; gaze frames valid=18 invalid=0",
            why: "a row of world_timestamps.csv that is not integer nanoseconds: its frame has no time and is dropped as malformed, naming the line; every row still times its own frame, so the frames after it keep their times" },
        Case { id: "pupil_cloud_scene_video_shorter_than_rows", mutate: |d| {
            to_pupil_cloud_camera(d);
            let mut t = text(d, "camera/world_timestamps.csv");
            let last: i64 = t.lines().last().unwrap().rsplit(',').next().unwrap().parse().unwrap();
            for k in 1..=2 {
                t.push_str(&format!("s1,r1,{}\n", last + k * 66_666_667));
            }
            write(d, "camera/world_timestamps.csv", t.as_bytes());
        }, expect:
            "ok frames=18; camera: dropped [missing_image=2], first warning \"<S>/camera/world_timestamps.csv:55: a time for frame 54 of scene.mp4, which has 53 frames\"; gaze frames valid=18 invalid=0",
            why: "more timestamp rows than the video has frames (the download cut short, or the video of another recording): the rows without a frame are counted as missing images, the first named, and the rest converts" },
        Case { id: "pupil_cloud_scene_video_missing", mutate: |d| {
            to_pupil_cloud_camera(d);
            std::fs::remove_file(d.join("camera/scene.mp4")).unwrap();
        }, expect:
            "FAILED <S>/camera: no scene video: expected the recording's .mp4 beside world_timestamps.csv (Pupil Cloud: download \"Timeseries Data + Scene Video\"), or name it with camera.video",
            why: "the export without its scene video (Pupil Cloud's Timeseries download without the video): fail, saying which download holds it and how to name it" },
        Case { id: "pupil_core_world_timestamps_cut_short", mutate: |d| {
            to_pupil_core_camera(d);
            let b = std::fs::read(d.join("camera/world_timestamps.npy")).unwrap();
            write(d, "camera/world_timestamps.npy", &b[..b.len() - 20]);
        }, expect:
            "ok frames=17; camera: dropped [no_timestamp=3], truncated, first warning \"<S>/camera/world_timestamps.npy: the array ends after 50 of the 53 values its header states (4 byte(s) of a partial value): the file was cut off; frames past the last value have no time\"; gaze frames valid=17 invalid=0",
            why: "Pupil Capture's world_timestamps.npy cut off inside its data (a recording copied before it was closed): the frames past the last whole value have no time and are counted, the file is marked truncated with how much it lacks, and the rest converts" },
        Case { id: "pupil_core_world_timestamps_not_numbers", mutate: |d| {
            to_pupil_core_camera(d);
            let mut b = std::fs::read(d.join("camera/world_timestamps.npy")).unwrap();
            let at = b.windows(5).position(|w| w == b"'<f8'").unwrap();
            b[at..at + 5].copy_from_slice(b"'|O' ");
            write(d, "camera/world_timestamps.npy", &b);
        }, expect:
            "FAILED <S>/camera/world_timestamps.npy: expected a 1-D numpy .npy array of numbers: dtype \"|O\", expected a float or integer of 4 or 8 bytes ('<f8')",
            why: "an .npy that holds Python objects (pickled), not frame times: fail, naming the file and the dtype numpy wrote against the one expected" },
        Case { id: "xdf_gaze_stream_not_in_file", mutate: |d| {
            to_xdf(d);
            session_toml(d, |s| s.replace("stream = \"g3_gaze\"", "stream = \"Tobii\""));
        }, expect:
            "FAILED <S>/gaze/recording.xdf: no stream named or typed \"Tobii\" for the gaze; the file has: \"g3_gaze\" (type \"Gaze\", 2 x double64)",
            why: "a stream name that is not in the recording: fail, listing the streams the file has, so the user can pick one" },
        Case { id: "xdf_recording_cut_off", mutate: |d| {
            to_xdf(d);
            let b = read(d, "gaze/recording.xdf");
            write(d, "gaze/recording.xdf", &b[..b.len() * 3 / 4]);
        }, expect:
            "ok frames=18; gaze: dropped [truncated=50], first warning \"<S>/gaze/recording.xdf: byte 9479: the chunk claims 1258 bytes, the file ends after 372: the recording was cut off here (50 samples of stream 1 lost)\"; gaze frames valid=12 invalid=6; sync warning \"<S>/gaze/recording.xdf:351: the gaze stream ends at session time 2.179 s, 1.287 s before the camera's last frame: the frames after it have no gaze\"",
            why: "a recording cut off inside a chunk (the recorder crashed): keep every chunk before it, count the cut chunk's samples as truncated, and say where" },
        // Robot: RTDE record.py CSV
        Case { id: "robot_empty_file", mutate: |d| write(d, ROBOT, b""), expect:
            "FAILED <S>/robot/robot_data.csv:1: empty file: expected a header of RTDE field names (timestamp actual_TCP_pose_0 ...)",
            why: "an empty robot log has no header to read: fail, saying what the header should be" },
        Case { id: "robot_header_only", mutate: |d| {
            let h = lines(&text(d, ROBOT))[0].clone();
            write(d, ROBOT, h.as_bytes());
        }, expect:
            "FAILED <S>/robot/robot_data.csv: no usable robot samples (0 records, all dropped); nothing to synchronize: fix or replace this file",
            why: "a header without rows gives no state to interpolate: fail, naming the file" },
        Case { id: "robot_nan_value", mutate: |d| edit_line(d, ROBOT, 40, |l| robot_field(l, 2, "nan")), expect:
            "ok frames=18; robot: dropped [non_finite=1], first warning \"<S>/robot/robot_data.csv:41: column actual_TCP_pose_1 is nan\"; gaze frames valid=18 invalid=0",
            why: "one row with NaN is dropped and counted; the neighbours interpolate across it" },
        Case { id: "robot_infinite_value", mutate: |d| edit_line(d, ROBOT, 41, |l| robot_field(l, 3, "-inf")), expect:
            "ok frames=18; robot: dropped [non_finite=1], first warning \"<S>/robot/robot_data.csv:42: column actual_TCP_pose_2 is -inf\"; gaze frames valid=18 invalid=0",
            why: "one row with an infinite value is dropped and counted like NaN" },
        Case { id: "robot_timestamp_backwards", mutate: |d| edit_line(d, ROBOT, 50, |l| robot_time(l, |t| t - 1.0)), expect:
            "ok frames=18; robot: dropped [timestamp_backwards=1], first warning \"<S>/robot/robot_data.csv:51: timestamp 18117.625 is before 18118.617 (line 50)\"; gaze frames valid=18 invalid=0",
            why: "a row that goes back in time cannot be placed: dropped and counted" },
        Case { id: "robot_duplicate_row", mutate: |d| {
            let mut ls = lines(&text(d, ROBOT));
            let row = ls[60].clone();
            ls.insert(61, row);
            write(d, ROBOT, ls.concat().as_bytes());
        }, expect:
            "ok frames=18; robot: dropped [duplicate_timestamp=1], first warning \"<S>/robot/robot_data.csv:62: timestamp 18118.705 repeats line 61\"; gaze frames valid=18 invalid=0",
            why: "a repeated timestamp is the same sample twice: the second is dropped and counted" },
        Case { id: "robot_shorter_than_video", mutate: |d| {
            let ls = lines(&text(d, ROBOT));
            let n = ls.len() / 2;
            write(d, ROBOT, ls[..n].concat().as_bytes());
        }, expect:
            "ok frames=8; gaze frames valid=8 invalid=0; sync warning \"<S>/robot/robot_data.csv:245: the robot stream ends at session time 1.524 s, 1.942 s before the camera's last frame: the episode stops there\"; segmentation warning \"gripper events do not fit task \\\"replace\\\": subtask \\\"green_pick\\\" ends at a grasp event but none follows; events found: []; no boundaries written (add manual starts to annotations.toml or an overrides file)\"",
            why: "the state exists only while the robot logged: the episode stops there, and the warning says by how much" },
        Case { id: "robot_jumps_by_hours", mutate: |d| {
            let ls: Vec<String> = lines(&text(d, ROBOT)).iter().enumerate().map(|(i, l)| {
                if i > 200 { robot_time(l, |t| t + 3600.0) } else { l.clone() }
            }).collect();
            write(d, ROBOT, ls.concat().as_bytes());
        }, expect:
            "ok frames=7; ticks dropped [long_stall=11]; gaze frames valid=7 invalid=0; sync warning \"<S>/robot/robot_data.csv:202: the robot stream has no sample for 3600.142 s (session time 1.172 s to 3601.314 s, lines 201 to 202): 11 ticks dropped and the episode split there (longer than --max-stall 1 s)\"; segmentation warning \"gripper events do not fit task \\\"replace\\\": the event ending \\\"green_pick\\\" is after the last frame; no boundaries written\"",
            why: "no state exists for an hour: the ticks there are dropped and counted, not filled with a pose frozen from before the gap" },
        Case { id: "robot_utf16", mutate: |d| {
            let b = read(d, ROBOT);
            write(d, ROBOT, &utf16(&b));
        }, expect:
            "FAILED <S>/robot/robot_data.csv:1: the file is UTF-16 text (it starts with a byte-order mark); expected UTF-8: save it as UTF-8 (iconv -f UTF-16 -t UTF-8)",
            why: "as for the gaze: refuse UTF-16 with the conversion command" },
        Case { id: "robot_latin1_row", mutate: |d| {
            let mut ls = lines(&text(d, ROBOT)).into_iter().map(String::into_bytes).collect::<Vec<_>>();
            ls[70].insert(0, 0xE9);
            write(d, ROBOT, &ls.concat());
        }, expect:
            "ok frames=18; robot: dropped [malformed=1], first warning \"<S>/robot/robot_data.csv:71: not UTF-8 text\"; gaze frames valid=18 invalid=0",
            why: "a row with a non-UTF-8 byte is dropped and counted; the rest of the file reads" },
        Case { id: "robot_cut_mid_row", mutate: |d| {
            let b = read(d, ROBOT);
            let end = b.len() - 40;
            write(d, ROBOT, &b[..end]);
        }, expect:
            "ok frames=18; robot: dropped [truncated=1], truncated, first warning \"<S>/robot/robot_data.csv:491: the last line is cut off: 12 of 16 fields and no line end\"; gaze frames valid=18 invalid=0",
            why: "the last row was cut while writing: drop it, count it, flag the file truncated" },
        Case { id: "robot_missing_pose_column", mutate: |d| edit_line(d, ROBOT, 0, |l| l.replacen("actual_TCP_pose_2", "actual_TCP_posX_2", 1)), expect:
            "FAILED <S>/robot/robot_data.csv:1: missing required column actual_TCP_pose_2 (or actual_q_0..5 for the TCP by UR5 forward kinematics); columns found: \"timestamp\", \"actual_TCP_pose_0\", \"actual_TCP_pose_1\", \"actual_TCP_posX_2\", \"actual_TCP_pose_3\", \"actual_TCP_pose_4\", \"actual_TCP_pose_5\", \"actual_TCP_speed_0\", \"actual_TCP_speed_1\", \"actual_TCP_speed_2\", \"actual_TCP_speed_3\", \"actual_TCP_speed_4\", \"actual_TCP_speed_5\", \"output_int_register_24\", \"speed_scaling\", \"runtime_state\"",
            why: "without the pose (or the joints) there is no state: fail, listing the columns the file has" },
        Case { id: "robot_missing_gripper_column", mutate: |d| edit_line(d, ROBOT, 0, |l| l.replacen("output_int_register_24", "output_int_register_25", 1)), expect:
            "FAILED <S>/robot/robot_data.csv:1: missing gripper column \"output_int_register_24\" (robot.gripper.column in session.toml); columns found: \"timestamp\", \"actual_TCP_pose_0\", \"actual_TCP_pose_1\", \"actual_TCP_pose_2\", \"actual_TCP_pose_3\", \"actual_TCP_pose_4\", \"actual_TCP_pose_5\", \"actual_TCP_speed_0\", \"actual_TCP_speed_1\", \"actual_TCP_speed_2\", \"actual_TCP_speed_3\", \"actual_TCP_speed_4\", \"actual_TCP_speed_5\", \"output_int_register_25\", \"speed_scaling\", \"runtime_state\"",
            why: "the configured gripper column is absent: fail, listing the columns so the user can fix session.toml" },
        Case { id: "all_clocks_jump_by_years", mutate: |d| {
            // The last camera row and robot row far in the future: the streams "overlap" for
            // years, which no recording does.
            let mut ls = lines(&text(d, ROBOT));
            let last = ls.len() - 1;
            ls[last] = robot_time(&ls[last], |t| t + 1e9);
            write(d, ROBOT, ls.concat().as_bytes());
            let mut ls = lines(&text(d, STAMPS));
            let last = ls.len() - 1;
            let f: Vec<String> = ls[last].trim_end().split(',').map(String::from).collect();
            let tl: f64 = f[1].parse().unwrap();
            let tr: f64 = f[2].parse().unwrap();
            ls[last] = format!("{},{:.6},{:.6}\n", f[0], tl + 1e9, tr + 1e9);
            write(d, STAMPS, ls.concat().as_bytes());
        }, expect:
            "FAILED <S>: the streams overlap for 1000000003 s (camera 0.000..1000000003.466 s, robot -0.420..1000037203.492 s, gripper -0.420..1000037203.492 s), more than 24 h: a timestamp or a clock offset in session.toml is wrong",
            why: "an overlap of years is a wrong timestamp or offset, not a recording: fail with every stream's span" },
        // Gripper
        Case { id: "gripper_never_closes", mutate: |d| {
            let col = robot_column(d, "output_int_register_24");
            let ls: Vec<String> = lines(&text(d, ROBOT)).iter().enumerate().map(|(i, l)| {
                if i == 0 { l.clone() } else { robot_field(l, col, "0") }
            }).collect();
            write(d, ROBOT, ls.concat().as_bytes());
        }, expect:
            "ok frames=18; gaze frames valid=18 invalid=0; segmentation warning \"gripper events do not fit task \\\"replace\\\": subtask \\\"green_pick\\\" ends at a grasp event but none follows; events found: []; no boundaries written (add manual starts to annotations.toml or an overrides file)\"",
            why: "a gripper that never closes is valid data; only the segmentation cannot find the task's events, and says so" },
        Case { id: "gripper_nan_values", mutate: |d| {
            let col = robot_column(d, "output_int_register_24");
            let ls: Vec<String> = lines(&text(d, ROBOT)).iter().enumerate().map(|(i, l)| {
                if (100..110).contains(&i) { robot_field(l, col, "nan") } else { l.clone() }
            }).collect();
            write(d, ROBOT, ls.concat().as_bytes());
        }, expect:
            "ok frames=18; gripper: dropped [non_finite=10], first warning \"<S>/robot/robot_data.csv:101: gripper column \\\"output_int_register_24\\\" is not a finite number\"; gaze frames valid=18 invalid=0",
            why: "non-finite gripper values are dropped and counted; the gripper interpolates across them" },
        // Stalls, and streams that do not cover the camera
        Case { id: "camera_stall_600ms", mutate: |d| camera_stall(d, 1.0, 1.6), expect:
            "ok frames=18; camera: dropped [no_timestamp=10], first warning \"<S>/camera/left/000015.jpg: frame 15 has image files but no row in <S>/camera/timestamps.csv\"; stale camera=2 state=0; gaze frames valid=18 invalid=0; sync warning \"<S>/camera/timestamps.csv:17: the camera stream has no sample for 0.734 s (session time 0.932 s to 1.666 s, lines 16 to 17): 2 ticks kept and flagged stale\"", why: "a 0.6 s stall is shorter than --max-stall: every tick stays (timestamps stay true), the ticks more than 0.1 s from any frame keep the nearest image and are flagged, and the stall is named" },
        Case { id: "camera_stall_1500ms", mutate: |d| camera_stall(d, 1.0, 2.5), expect:
            "ok part 1/2 frames=6; camera: dropped [no_timestamp=23], first warning \"<S>/camera/left/000015.jpg: frame 15 has image files but no row in <S>/camera/timestamps.csv\"; ticks dropped [long_stall=7]; gaze frames valid=6 invalid=0; sync warning \"<S>/camera/timestamps.csv:17: the camera stream has no sample for 1.600 s (session time 0.932 s to 2.531 s, lines 16 to 17): 7 ticks dropped and the episode split there (longer than --max-stall 1 s)\"; segmentation warning \"gripper events do not fit task \\\"replace\\\": the event ending \\\"green_pick\\\" is after the last frame; no boundaries written\"", why: "a stall longer than --max-stall splits the episode by default: the ticks inside are counted, not written, and the parts keep true timestamps" },
        Case { id: "robot_ends_half_a_second_early", mutate: |d| {
            let ls = lines(&text(d, ROBOT));
            let n = ls.len() - 60;
            write(d, ROBOT, ls[..n].concat().as_bytes());
        }, expect:
            "ok frames=16; gaze frames valid=16 invalid=0; sync warning \"<S>/robot/robot_data.csv:431: the robot stream ends at session time 3.012 s, 0.454 s before the camera's last frame: the episode stops there\"; segmentation warning \"gripper events do not fit task \\\"replace\\\": subtask \\\"green_pick\\\" ends at a grasp event but none follows; events found: []; no boundaries written (add manual starts to annotations.toml or an overrides file)\"", why: "a robot log ending 0.45 s before the last image cuts the episode short by more than the 0.3 s allowed: say where and by how much" },
        Case { id: "robot_starts_late", mutate: |d| {
            let mut ls = lines(&text(d, ROBOT));
            ls.drain(1..120);
            write(d, ROBOT, ls.concat().as_bytes());
        }, expect:
            "ok frames=15; gaze frames valid=15 invalid=0; sync warning \"<S>/robot/robot_data.csv:2: the robot stream starts at session time 0.532 s, 0.532 s after the camera's first frame: the episode starts there\"", why: "the episode can only start when the robot log does: say that it starts late and by how much" },
        Case { id: "gaze_clock_outside_the_episode", mutate: |d| session_toml(d, |s| s.replace("offset_s = -1.32802", "offset_s = 100.0")), expect:
            "ok frames=18; gaze frames valid=0 invalid=18; sync warning \"<S>/gaze/gazedata.gz: the gaze stream spans session time 100.008 s to 104.828 s, entirely outside the episode's 0.000 s to 3.466 s: every frame's gaze is invalid; check gaze.clock in session.toml\"; sync warning \"<S>/gaze/gazedata.gz: no valid gaze in any frame (483 records, 468 with a gaze point): every frame's gaze is invalid; check the eye tracker's file and gaze.clock in session.toml\"", why: "a gaze clock offset that puts every sample outside the episode is a configuration mistake: convert (the rest is good) and say which setting to check" },
        Case { id: "streams_do_not_overlap", mutate: |d| session_toml(d, |s| s.replace("offset_s = -1753164398.140153", "offset_s = -1753160398.140153")), expect:
            "FAILED <S>: the streams do not overlap in session time (camera 4000.000..4003.466 s, robot -0.420..3.492 s, gripper -0.420..3.492 s); check the clock offsets in session.toml", why: "a camera clock offset 4000 s off leaves no time where camera and robot both recorded, the commonest misconfiguration: fail with every stream's span and the setting to check" },
        Case { id: "camera_no_image_decodes", mutate: |d| {
            for side in ["left", "right"] {
                for e in std::fs::read_dir(d.join("camera").join(side)).unwrap() {
                    std::fs::write(e.unwrap().path(), b"not an image\n").unwrap();
                }
            }
        }, expect:
            "FAILED <S>/camera/timestamps.csv: none of the 53 camera frames' images decode (the first: <S>/camera/left/000000.jpg: expected a JPEG (ff d8 ff) or PNG (89 50 4e 47) image, file starts with 6e 6f 74 20 61 6e 20 69); nothing to write: check the frames the timestamps point to", why: "with no image that decodes there is no frame to put on any tick: fail, naming the camera's file" },
        // Camera: frames and timestamps.csv
        Case { id: "camera_truncated_jpeg", mutate: |d| {
            let p = first_image(d, "left");
            let b = std::fs::read(&p).unwrap();
            std::fs::write(&p, &b[..b.len() / 2]).unwrap();
        }, expect:
            "ok frames=18; camera frames passed over=1; gaze frames valid=18 invalid=0; sync warning \"tick 1: camera frame 3 passed over for the next nearest: <S>/camera/left/000003.jpg: JPEG is truncated: expected the end-of-image marker ff d9 at the end of its 2390 bytes\"",
            why: "a frame that does not decode is passed over for the next nearest (66 ms away, within the tolerance): the grid keeps its tick and the frame is counted and named" },
        Case { id: "camera_empty_jpeg", mutate: |d| std::fs::write(first_image(d, "right"), b"").unwrap(), expect:
            "ok frames=18; camera frames passed over=1; gaze frames valid=18 invalid=0; sync warning \"tick 1: camera frame 3 passed over for the next nearest: <S>/camera/right/000003.jpg: expected a JPEG (ff d8 ff) or PNG (89 50 4e 47) image, file starts with nothing (empty file)\"",
            why: "an empty image file is passed over like a truncated one" },
        Case { id: "camera_text_as_jpeg", mutate: |d| std::fs::write(first_image(d, "left"), b"not an image\n").unwrap(), expect:
            "ok frames=18; camera frames passed over=1; gaze frames valid=18 invalid=0; sync warning \"tick 1: camera frame 3 passed over for the next nearest: <S>/camera/left/000003.jpg: expected a JPEG (ff d8 ff) or PNG (89 50 4e 47) image, file starts with 6e 6f 74 20 61 6e 20 69\"",
            why: "a text file named .jpg is passed over like a truncated one" },
        Case { id: "camera_duplicate_frame", mutate: |d| {
            let mut ls = lines(&text(d, STAMPS));
            let row = ls[5].clone();
            ls.insert(6, row);
            write(d, STAMPS, ls.concat().as_bytes());
        }, expect:
            "ok frames=18; camera: dropped [malformed=1], first warning \"<S>/camera/timestamps.csv:7: frame_index 4 does not increase (previous kept 4)\"; gaze frames valid=18 invalid=0",
            why: "a repeated frame index is the same frame twice: dropped and counted" },
        Case { id: "camera_timestamp_backwards", mutate: |d| edit_line(d, STAMPS, 8, |l| {
            let f: Vec<&str> = l.trim_end().split(',').collect();
            let t: f64 = f[1].parse().unwrap();
            format!("{},{:.6},{}\n", f[0], t - 5.0, f[2])
        }), expect:
            "ok frames=18; camera: dropped [timestamp_backwards=1], first warning \"<S>/camera/timestamps.csv:9: frame 7: t_left_s 1753164393.605509 is before 1753164398.537273 of frame 6 (line 8)\"; gaze frames valid=18 invalid=0",
            why: "a frame that goes back in time cannot be placed: dropped and counted" },
        Case { id: "camera_jumps_by_hours", mutate: |d| {
            let ls: Vec<String> = lines(&text(d, STAMPS)).iter().enumerate().map(|(i, l)| {
                if i > 20 {
                    let f: Vec<&str> = l.trim_end().split(',').collect();
                    let tl: f64 = f[1].parse().unwrap();
                    let tr: f64 = f[2].parse().unwrap();
                    format!("{},{:.6},{:.6}\n", f[0], tl + 3600.0, tr + 3600.0)
                } else { l.clone() }
            }).collect();
            write(d, STAMPS, ls.concat().as_bytes());
        }, expect:
            "ok frames=7; ticks dropped [long_stall=11]; gaze frames valid=7 invalid=0; sync warning \"<S>/gaze/gazedata.gz:483: the gaze stream ends at session time 3.500 s, 3599.967 s before the camera's last frame: the frames after it have no gaze\"; sync warning \"<S>/robot/robot_data.csv:491: the robot stream ends at session time 3.492 s, 3599.974 s before the camera's last frame: the episode stops there\"; sync warning \"<S>/camera/timestamps.csv:22: the camera stream has no sample for 3600.069 s (session time 1.265 s to 3601.334 s, lines 21 to 22): 11 ticks dropped and the episode split there (longer than --max-stall 1 s)\"; segmentation warning \"gripper events do not fit task \\\"replace\\\": the event ending \\\"green_pick\\\" is after the last frame; no boundaries written\"",
            why: "no image exists for an hour: those ticks are dropped and counted (the episode ends at the stall), and the streams that end long before the camera's last frame are named" },
        Case { id: "camera_nan_timestamp", mutate: |d| edit_line(d, STAMPS, 9, |l| {
            let f: Vec<&str> = l.trim_end().split(',').collect();
            format!("{},nan,{}\n", f[0], f[2])
        }), expect:
            "ok frames=18; camera: dropped [non_finite=1], first warning \"<S>/camera/timestamps.csv:10: frame 8: timestamp is not finite (nan, 1753164398.676792)\"; gaze frames valid=18 invalid=0",
            why: "a frame without a finite time cannot be placed: dropped and counted" },
        Case { id: "camera_missing_image", mutate: |d| std::fs::remove_file(first_image(d, "right")).unwrap(), expect:
            "ok frames=18; camera: dropped [missing_image=1], first warning \"<S>/camera/timestamps.csv:5: frame 3: no right image file\"; gaze frames valid=18 invalid=0",
            why: "a row whose image is missing is dropped and counted; the others are frames" },
        Case { id: "camera_image_without_row", mutate: |d| {
            let p = first_image(d, "left");
            std::fs::copy(&p, d.join("camera/left/000999.jpg")).unwrap();
        }, expect:
            "ok frames=18; camera: dropped [no_timestamp=1], first warning \"<S>/camera/left/000999.jpg: frame 999 has image files but no row in <S>/camera/timestamps.csv\"; gaze frames valid=18 invalid=0",
            why: "an image without a timestamp row cannot be placed: counted, named, not used" },
        Case { id: "camera_timestamps_empty", mutate: |d| write(d, STAMPS, b""), expect:
            "FAILED <S>/camera/timestamps.csv:1: empty file: expected a header frame_index,t_left_s,t_right_s",
            why: "an empty timestamps file has no header: fail, saying what it should be" },
        Case { id: "camera_timestamps_utf16", mutate: |d| {
            let b = read(d, STAMPS);
            write(d, STAMPS, &utf16(&b));
        }, expect:
            "FAILED <S>/camera/timestamps.csv:1: the file is UTF-16 text (it starts with a byte-order mark); expected UTF-8: save it as UTF-8 (iconv -f UTF-16 -t UTF-8)",
            why: "as for the gaze: refuse UTF-16 with the conversion command" },
        // session.toml, annotations, task
        Case { id: "toml_names_missing_file", mutate: |d| session_toml(d, |s| s.replace("robot/robot_data.csv", "robot/robot_data_v2.csv")), expect:
            "FAILED <S>/robot/robot_data_v2.csv: missing file: expected the robot RTDE CSV (record.py or ur_rtde output) here",
            why: "session.toml names a file that is not there: fail with the path and what was expected" },
        Case { id: "toml_names_missing_folder", mutate: |d| session_toml(d, |s| s.replace("left = \"camera/left\"", "left = \"camera/left_eye\"")), expect:
            "FAILED <S>/camera/left_eye: missing folder: expected the left camera frames (files <frame_index>.jpg or .png)",
            why: "as for a missing file, for the frames' folder" },
        Case { id: "toml_syntax_error", mutate: |d| session_toml(d, |s| s.replace("[robot.clock]", "[robot.clock")), expect:
            "FAILED <S>/session.toml:52: invalid table header; expected `.`, `]`",
            why: "a TOML syntax error: fail with the line and what the parser expected" },
        Case { id: "toml_unknown_key", mutate: |d| session_toml(d, |s| s.replace("[robot.gripper]", "[robot.gripper]\ncolour = \"red\"")), expect:
            "FAILED <S>/session.toml:57: unknown field `colour`, expected one of `column`, `file`, `clock`, `open_raw`, `closed_raw`",
            why: "an unknown key is a typo that would otherwise be ignored: fail, listing the keys allowed there" },
        Case { id: "toml_future_version", mutate: |d| session_toml(d, |s| s.replace("format_version = 1", "format_version = 2")), expect:
            "FAILED <S>/session.toml: format_version 2 is not supported; this gazeline reads format_version 1",
            why: "a file written for a newer format may mean something this version cannot know: refuse" },
        Case { id: "toml_nan_clock", mutate: |d| session_toml(d, |s| s.replace("offset_s = -1.32802", "offset_s = nan")), expect:
            "FAILED <S>/session.toml: gaze.clock.offset_s is NaN; expected a finite number",
            why: "a NaN clock offset would put every sample nowhere: refuse it by name" },
        Case { id: "toml_utf16", mutate: |d| {
            let b = read(d, "session.toml");
            write(d, "session.toml", &utf16(&b));
        }, expect:
            "FAILED <S>/session.toml:1: not UTF-8 text (byte 0 is invalid, the file starts with a UTF-16 byte-order mark); save the file as UTF-8",
            why: "TOML must be UTF-8: refuse with how to fix it" },
        Case { id: "toml_unknown_task", mutate: |d| session_toml(d, |s| s.replace("task = \"replace\"", "task = \"stack\"")), expect:
            "FAILED <S>/session.toml: task \"stack\" is not built in (built in: replace) and <S>/stack.task.toml does not exist: add that task file or fix `task`",
            why: "a task that is neither built in nor defined by a file cannot be segmented: fail, saying which file to add" },
        Case { id: "annotations_syntax_error", mutate: |d| {
            let s = text(d, "annotations.toml");
            write(d, "annotations.toml", s.replacen("[scene]", "[scene", 1).as_bytes());
        }, expect:
            "FAILED <S>/annotations.toml:1: invalid table header; expected `.`, `]`",
            why: "a broken annotations file would lose the scene and the manual starts: fail with the line" },
    ]
}

// ---- running and describing -------------------------------------------------------------------

fn rel(dir: &Path, s: &str) -> String {
    s.replace(&dir.display().to_string(), "<S>")
}

/// One line that says how a session came out of the run.
fn outcome(
    dir: &Path,
    failure: Option<&gazeline_base::Error>,
    report: Option<&serde_json::Value>,
    base_segmentation: Option<&str>,
) -> String {
    if let Some(e) = failure {
        return format!("FAILED {}", rel(dir, &e.to_string()));
    }
    let Some(report) = report else {
        return "NO REPORT".into();
    };
    let mut parts = vec![format!("ok frames={}", report["sync"]["frames"])];
    if let Some(part) = report["sync"]["part"].as_array() {
        parts[0] = format!(
            "ok part {}/{} frames={}",
            part[0], part[1], report["sync"]["frames"]
        );
    }
    for stream in ["camera", "gaze", "robot"] {
        let s = &report["streams"][stream];
        let dropped = s["dropped"].as_object().unwrap();
        let warnings = s["warnings"].as_array().unwrap();
        if dropped.is_empty() && warnings.is_empty() && s["truncated"] == false {
            continue;
        }
        let d: Vec<String> = dropped.iter().map(|(k, v)| format!("{k}={v}")).collect();
        parts.push(format!(
            "{stream}: dropped [{}]{}, first warning {:?}",
            d.join(" "),
            if s["truncated"] == true {
                ", truncated"
            } else {
                ""
            },
            rel(dir, warnings.first().and_then(|w| w.as_str()).unwrap_or(""))
        ));
    }
    // The gripper stream (a column of the robot file here) is not in the ingest report.
    let session = gazeline_readers::load_session(dir).unwrap();
    let g = &session.gripper.report;
    if !g.dropped.is_empty() {
        let d: Vec<String> = g
            .dropped
            .iter()
            .map(|(k, v)| format!("{}={v}", k.as_str()))
            .collect();
        parts.push(format!(
            "gripper: dropped [{}], first warning {:?}",
            d.join(" "),
            rel(dir, g.warnings.first().map(String::as_str).unwrap_or(""))
        ));
    }
    let sync = &report["sync"];
    let ticks = sync["ticks_dropped"].as_object().unwrap();
    if !ticks.is_empty() {
        let d: Vec<String> = ticks.iter().map(|(k, v)| format!("{k}={v}")).collect();
        parts.push(format!("ticks dropped [{}]", d.join(" ")));
    }
    let (cam, state) = (&sync["frames_camera_stale"], &sync["frames_state_stale"]);
    if cam != 0 || state != 0 {
        parts.push(format!("stale camera={cam} state={state}"));
    }
    if sync["camera_frames_undecodable"] != 0 {
        parts.push(format!(
            "camera frames passed over={}",
            sync["camera_frames_undecodable"]
        ));
    }
    parts.push(format!(
        "gaze frames valid={} invalid={}",
        sync["gaze_frames_valid"], sync["gaze_frames_invalid"]
    ));
    for w in sync["warnings"].as_array().unwrap() {
        parts.push(format!("sync warning {:?}", rel(dir, w.as_str().unwrap())));
    }
    // The short base session ends before its first release: only a different warning counts.
    let seg = report["segmentation"]["warning"].as_str();
    if seg != base_segmentation {
        parts.push(format!("segmentation warning {:?}", seg.unwrap_or("")));
    }
    parts.join("; ")
}

#[test]
fn every_bad_input_gets_its_exact_error_or_warning_and_the_rest_converts() {
    let cases = cases();
    assert!(cases.len() >= 30);
    let tmp = tempfile::tempdir().unwrap();
    let base = crate::common::small_session(tmp.path(), "base", 3.5);
    let sessions = tmp.path().join("sessions");
    let mut dirs = BTreeMap::new();
    for id in std::iter::once("good").chain(cases.iter().map(|c| c.id)) {
        let dir = sessions.join(id);
        for (rel, bytes) in crate::common::files_under(&base) {
            let p = dir.join(rel);
            std::fs::create_dir_all(p.parent().unwrap()).unwrap();
            std::fs::write(p, bytes).unwrap();
        }
        let toml = std::fs::read_to_string(dir.join("session.toml")).unwrap();
        std::fs::write(
            dir.join("session.toml"),
            toml.replace("\"base\"", &format!("\"{id}\"")),
        )
        .unwrap();
        dirs.insert(id, dir);
    }
    for c in &cases {
        (c.mutate)(&dirs[c.id]);
    }

    let out = tmp.path().join("ds");
    let summary = ingest::run(
        std::slice::from_ref(&sessions),
        &out,
        &IngestOptions::default(),
    )
    .unwrap();
    let failures: BTreeMap<&Path, &gazeline_base::Error> = summary
        .failures
        .iter()
        .map(|(d, e)| (d.as_path(), e))
        .collect();
    // A session split at a long stall has reports `<id>_part<N>`: the first part's stands.
    let report = |id: &str| -> Option<serde_json::Value> {
        let p = out.join("reports").join(format!("{id}.json"));
        let p1 = out.join("reports").join(format!("{id}_part1.json"));
        std::fs::read_to_string(p)
            .or_else(|_| std::fs::read_to_string(p1))
            .ok()
            .map(|t| serde_json::from_str(&t).unwrap())
    };

    let good_report = report("good").unwrap();
    let base_seg = good_report["segmentation"]["warning"].as_str();
    let good = outcome(
        &dirs["good"],
        failures.get(dirs["good"].as_path()).copied(),
        Some(&good_report),
        base_seg,
    );
    assert_eq!(good, "ok frames=18; gaze frames valid=18 invalid=0");

    let mut wrong = Vec::new();
    for c in &cases {
        let dir = &dirs[c.id];
        let got = outcome(
            dir,
            failures.get(dir.as_path()).copied(),
            report(c.id).as_ref(),
            base_seg,
        );
        if got != c.expect {
            wrong.push(format!(
                "{} ({}):\n  expected {:?}\n  got      {:?}",
                c.id, c.why, c.expect, got
            ));
        }
    }
    assert!(
        wrong.is_empty(),
        "{} case(s) differ:\n{}",
        wrong.len(),
        wrong.join("\n")
    );

    // Every session that converted is a complete, verified episode.
    let v = gazeline_pipeline::verify::verify(&out).unwrap();
    assert!(v.ok(), "{v}");
    // Every session converted (into one episode, or parts) or failed; none went missing.
    let converted: std::collections::BTreeSet<&str> = summary
        .episodes
        .iter()
        .map(|e| e.session_id.as_str())
        .collect();
    assert_eq!(converted.len() + summary.failures.len(), cases.len() + 1);
    // The split session's second part: the ticks after the stall, on a fresh grid.
    let part2 = report("camera_stall_1500ms_part2").unwrap();
    assert_eq!(part2["sync"]["part"], serde_json::json!([2, 2]));
    assert_eq!(part2["sync"]["frames"], 5, "ticks 2.6 s to 3.4 s");
}
