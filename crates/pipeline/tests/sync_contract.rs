//! The synchronization's contract (`docs/sync.md`) checked on real-format sessions with a
//! stalled camera, a robot log with a hole and blinks of known length. Expected values are
//! worked out here from the raw files (timestamps, clock offsets, gaze records), not read back
//! from gazeline's reports.

use std::io::{Read, Write};
use std::path::{Path, PathBuf};

use arrow::array::{Array, BooleanArray, Float64Array};
use gazeline_export::{self as export, ExportFormat, ExportOptions};
use gazeline_formats::frame_table::{self, Images};
use gazeline_pipeline::ingest::{self, IngestOptions};
use gazeline_pipeline::sync::{StallPolicy, SyncOptions};

const STAMPS: &str = "camera/timestamps.csv";
const ROBOT: &str = "robot/robot_data.csv";
const GAZE: &str = "gaze/gazedata.gz";
const FPS: f64 = 5.0;
/// The default tolerance: half a grid period.
const TOL: f64 = 0.1;

fn toml_offset(dir: &Path, table: &str) -> f64 {
    let v: toml::Value = std::fs::read_to_string(dir.join("session.toml"))
        .unwrap()
        .parse()
        .unwrap();
    v[table]["clock"]["offset_s"].as_float().unwrap()
}

/// Session times of the camera rows (left capture; the sample sessions' camera has no drift).
fn camera_times(dir: &Path) -> Vec<f64> {
    let off = toml_offset(dir, "camera");
    std::fs::read_to_string(dir.join(STAMPS))
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(1).unwrap().parse::<f64>().unwrap() + off)
        .collect()
}

/// Remove the camera rows whose session time is in `[from, to)`.
fn stall_camera(dir: &Path, from: f64, to: f64) {
    let off = toml_offset(dir, "camera");
    let text = std::fs::read_to_string(dir.join(STAMPS)).unwrap();
    let kept: Vec<&str> = text
        .split_inclusive('\n')
        .enumerate()
        .filter(|(i, l)| {
            *i == 0 || {
                let t = l.split(',').nth(1).unwrap().parse::<f64>().unwrap() + off;
                !(from..to).contains(&t)
            }
        })
        .map(|(_, l)| l)
        .collect();
    std::fs::write(dir.join(STAMPS), kept.concat()).unwrap();
}

fn session(tmp: &Path, id: &str) -> PathBuf {
    crate::common::small_session(&tmp.join("sessions"), id, 3.5)
}

fn ingest_with(sessions: &Path, out: &Path, sync: SyncOptions) -> ingest::IngestSummary {
    let opts = IngestOptions {
        sync,
        ..IngestOptions::default()
    };
    ingest::run(&[sessions.to_path_buf()], out, &opts).unwrap()
}

/// Ticks from the first tick at `t0` to `t1`, and which of them are farther than `TOL` from
/// every one of `times`: the oracle for the grid and the camera flags.
fn expected_grid(t0: f64, t1: f64, times: &[f64]) -> Vec<(f64, bool)> {
    let n = ((t1 - t0 + 1e-6) * FPS).floor() as usize + 1;
    (0..n)
        .map(|k| {
            let t = t0 + k as f64 / FPS;
            let d = times
                .iter()
                .map(|x| (x - t).abs())
                .fold(f64::INFINITY, f64::min);
            (t, d > TOL)
        })
        .collect()
}

/// The grid's span for a small sample session: camera, robot and gripper overlap. The robot
/// and gripper start before and end after the camera there, so the camera's span is it.
fn camera_span(times: &[f64]) -> (f64, f64) {
    (times[0], *times.last().unwrap())
}

fn bools(batch: &arrow::record_batch::RecordBatch, name: &str) -> Vec<bool> {
    let a = batch
        .column_by_name(name)
        .unwrap_or_else(|| panic!("no column {name}"));
    let a = a.as_any().downcast_ref::<BooleanArray>().unwrap();
    (0..a.len()).map(|i| a.value(i)).collect()
}

/// Every row of every Parquet file under `dir` (sorted by path), as batches.
fn parquet_batches(dir: &Path) -> Vec<arrow::record_batch::RecordBatch> {
    let mut files: Vec<PathBuf> = crate::common::files_under(dir)
        .into_keys()
        .filter(|p| p.extension().is_some_and(|e| e == "parquet"))
        .map(|p| dir.join(p))
        .collect();
    files.sort();
    let mut out = Vec::new();
    for f in files {
        let r = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(
            std::fs::File::open(&f).unwrap(),
        )
        .unwrap()
        .build()
        .unwrap();
        out.extend(r.map(|b| b.unwrap()));
    }
    out
}

#[test]
fn a_camera_stall_keeps_every_tick_and_flags_it_in_every_output() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = session(tmp.path(), "stall");
    stall_camera(&dir, 1.0, 1.6);
    let times = camera_times(&dir);
    let (t0, t1) = camera_span(&times);
    let grid = expected_grid(t0, t1, &times);
    let stale_expected = grid.iter().filter(|(_, s)| *s).count();
    assert!(stale_expected >= 2, "the stall must leave stale ticks");

    let out = tmp.path().join("ds");
    let summary = ingest_with(&tmp.path().join("sessions"), &out, SyncOptions::default());
    assert!(summary.failures.is_empty(), "{:?}", summary.failures);
    assert_eq!(summary.episodes.len(), 1);
    let text = ingest::render_summary(&summary);
    assert!(
        text.contains(&format!(
            "stale    {stale_expected} frames with a stale camera image"
        )),
        "{text}"
    );

    let table =
        frame_table::read_episode_with(&out.join("episodes/stall.parquet"), Images::Skip).unwrap();
    assert_eq!(table.frames.len(), grid.len(), "every tick is a frame");
    for (i, (f, (t, stale))) in table.frames.iter().zip(&grid).enumerate() {
        assert_eq!(f.frame_index as usize, i);
        assert!((f.t_session_s - t).abs() < 1e-9, "frame {i}: tick at {t}");
        assert_eq!(f.camera_stale, *stale, "frame {i} at {t}");
        // The image is the nearest frame: its age is the distance to it.
        let nearest = times
            .iter()
            .copied()
            .min_by(|a, b| (a - t).abs().total_cmp(&(b - t).abs()))
            .unwrap();
        assert!((f.camera_frame_age_s - (t - nearest)).abs() < 1e-9);
        assert!(!f.state_stale, "the robot logs at 125 Hz throughout");
    }
    // One period per action: action[t] = state[t+1] - state[t] on consecutive ticks.
    for w in table.frames.windows(2) {
        for d in 0..10 {
            assert_eq!(w[0].action[d], w[1].state[d] - w[0].state[d]);
        }
    }
    assert!(table.frames.last().unwrap().action_is_pad);

    // The MCAP's /episode/staleness: one message per frame, the flag as the second value.
    let bytes = std::fs::read(out.join("episodes/stall.mcap")).unwrap();
    let mut flags = Vec::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        if m.channel.topic == gazeline_formats::mcap::TOPIC_STALENESS {
            use gazeline_formats::ros2::RosMessage;
            let msg = gazeline_formats::ros2::msgs::Float64MultiArray::decode(&m.data).unwrap();
            assert_eq!(
                msg.layout.dim[0].label,
                gazeline_formats::mcap::STALENESS_LABELS
            );
            flags.push(msg.data[1] == 1.0);
        }
    }
    assert_eq!(
        flags,
        grid.iter().map(|(_, s)| *s).collect::<Vec<_>>(),
        "MCAP flags"
    );

    // Shards and both LeRobot versions carry the flag per frame.
    for (format, column) in [
        (ExportFormat::Shards, "camera_stale"),
        (ExportFormat::LerobotV3, "aux.camera_stale"),
        (ExportFormat::LerobotV21, "aux.camera_stale"),
    ] {
        let dst = tmp.path().join(format.as_str());
        export::run(&out, &dst, &ExportOptions::new(format)).unwrap();
        // The frames: every Parquet of a shards export, data/ of a LeRobot one.
        let frames_dir = if format == ExportFormat::Shards {
            dst.clone()
        } else {
            dst.join("data")
        };
        let n: usize = parquet_batches(&frames_dir)
            .iter()
            .map(|b| bools(b, column).iter().filter(|x| **x).count())
            .sum();
        assert_eq!(n, stale_expected, "{format:?}");
        if format != ExportFormat::Shards {
            let ages: Vec<f64> = parquet_batches(&frames_dir)
                .iter()
                .flat_map(|b| {
                    let a = b.column_by_name("aux.camera_frame_age_s").unwrap();
                    let a = a.as_any().downcast_ref::<Float64Array>().unwrap();
                    (0..a.len()).map(|i| a.value(i)).collect::<Vec<_>>()
                })
                .collect();
            assert_eq!(ages.len(), grid.len());
        }
    }
}

#[test]
fn a_long_stall_splits_the_episode_or_is_refused_or_flagged_as_asked() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = session(tmp.path(), "long");
    stall_camera(&dir, 1.0, 2.5);
    let times = camera_times(&dir);
    let (t0, t1) = camera_span(&times);
    let grid = expected_grid(t0, t1, &times);
    let stale: Vec<usize> = (0..grid.len()).filter(|&k| grid[k].1).collect();
    let (first, last) = (stale[0], *stale.last().unwrap());
    assert_eq!(last - first + 1, stale.len(), "one contiguous stall");
    let sessions = tmp.path().join("sessions");

    // Default (split): the ticks before and after the stall, each part on true time.
    let out = tmp.path().join("split");
    let s = ingest_with(&sessions, &out, SyncOptions::default());
    assert!(s.failures.is_empty(), "{:?}", s.failures);
    let ids: Vec<&str> = s.episodes.iter().map(|e| e.id.as_str()).collect();
    assert_eq!(ids, ["long_part1", "long_part2"]);
    assert_eq!(
        s.episodes[0].split, s.episodes[1].split,
        "one session, one side"
    );
    let p1 = frame_table::read_episode_with(&out.join("episodes/long_part1.parquet"), Images::Skip)
        .unwrap();
    let p2 = frame_table::read_episode_with(&out.join("episodes/long_part2.parquet"), Images::Skip)
        .unwrap();
    assert_eq!(p1.frames.len(), first);
    assert_eq!(p2.frames.len(), grid.len() - last - 1);
    assert!((p2.meta.t0_session_s - grid[last + 1].0).abs() < 1e-9);
    for part in [&p1, &p2] {
        assert!(part.frames.iter().all(|f| !f.camera_stale));
        for w in part.frames.windows(2) {
            assert!((w[1].t_session_s - w[0].t_session_s - 1.0 / FPS).abs() < 1e-9);
        }
    }
    assert_eq!(s.episodes[0].ticks_dropped, stale.len() as u64);
    assert!(gazeline_pipeline::verify::verify(&out).unwrap().ok());

    // Refuse: the session fails, naming the camera file, the gap and the way out.
    let out = tmp.path().join("refuse");
    let s = ingest_with(
        &sessions,
        &out,
        SyncOptions {
            stall: StallPolicy::Refuse,
            ..SyncOptions::default()
        },
    );
    assert!(s.episodes.is_empty());
    let err = s.failures[0].1.to_string();
    assert!(
        err.starts_with(&dir.join(STAMPS).display().to_string()),
        "{err}"
    );
    assert!(
        err.contains("--stall split") && err.contains("--stall flag"),
        "{err}"
    );

    // Flag: one episode with every tick, the stall's ticks flagged.
    let out = tmp.path().join("flag");
    let s = ingest_with(
        &sessions,
        &out,
        SyncOptions {
            stall: StallPolicy::Flag,
            ..SyncOptions::default()
        },
    );
    assert_eq!(s.episodes.len(), 1);
    let t =
        frame_table::read_episode_with(&out.join("episodes/long.parquet"), Images::Skip).unwrap();
    let flagged: Vec<usize> = (0..t.frames.len())
        .filter(|&k| t.frames[k].camera_stale)
        .collect();
    assert_eq!(flagged, stale);

    // A limit above the stall keeps it whatever the policy.
    let out = tmp.path().join("limit");
    let s = ingest_with(
        &sessions,
        &out,
        SyncOptions {
            max_stall_s: 2.0,
            stall: StallPolicy::Refuse,
            ..SyncOptions::default()
        },
    );
    assert_eq!((s.episodes.len(), s.failures.len()), (1, 0));
    assert_eq!(s.episodes[0].frames, grid.len() as u64);
}

/// Remove the robot rows with session time in `[from, to)` (the RTDE timestamp mapped by the
/// session's robot clock: offset and drift).
fn robot_hole(dir: &Path, from: f64, to: f64) {
    let v: toml::Value = std::fs::read_to_string(dir.join("session.toml"))
        .unwrap()
        .parse()
        .unwrap();
    let off = v["robot"]["clock"]["offset_s"].as_float().unwrap();
    let drift = v["robot"]["clock"]["drift_ppm"].as_float().unwrap_or(0.0);
    let text = std::fs::read_to_string(dir.join(ROBOT)).unwrap();
    let session_t = |t: f64| t * (1.0 + drift * 1e-6) + off;
    let kept: Vec<&str> = text
        .split_inclusive('\n')
        .enumerate()
        .filter(|(i, l)| {
            *i == 0 || {
                let t: f64 = l.split(' ').next().unwrap().parse().unwrap();
                !(from..to).contains(&session_t(t))
            }
        })
        .map(|(_, l)| l)
        .collect();
    std::fs::write(dir.join(ROBOT), kept.concat()).unwrap();
}

#[test]
fn a_robot_hole_flags_the_state_and_a_long_one_is_not_interpolated() {
    let tmp = tempfile::tempdir().unwrap();
    let short = session(tmp.path(), "short");
    robot_hole(&short, 1.05, 1.75);
    let long = session(tmp.path(), "long");
    robot_hole(&long, 1.05, 2.95);
    let out = tmp.path().join("ds");
    let s = ingest_with(&tmp.path().join("sessions"), &out, SyncOptions::default());
    assert!(s.failures.is_empty(), "{:?}", s.failures);

    // 0.7 s hole: ticks at 1.2, 1.4 and 1.6 s are more than 0.1 s from both sides (1.05-ish
    // and 1.75-ish); the state there is interpolated and says so.
    let t =
        frame_table::read_episode_with(&out.join("episodes/short.parquet"), Images::Skip).unwrap();
    let flagged: Vec<f64> = t
        .frames
        .iter()
        .filter(|f| f.state_stale)
        .map(|f| (f.t_session_s * 10.0).round() / 10.0)
        .collect();
    assert_eq!(flagged, [1.2, 1.4, 1.6]);
    for f in t.frames.iter().filter(|f| f.state_stale) {
        assert!(
            f.state_age_s > TOL && f.state_age_s < 0.4,
            "{}",
            f.state_age_s
        );
    }
    // 1.9 s hole: longer than --max-stall (1 s), so no frame carries a state made across it.
    let ids: Vec<&str> = s
        .episodes
        .iter()
        .filter(|e| e.session_id == "long")
        .map(|e| e.id.as_str())
        .collect();
    assert_eq!(ids, ["long_part1", "long_part2"]);
    for id in ids {
        let t = frame_table::read_episode_with(
            &out.join(format!("episodes/{id}.parquet")),
            Images::Skip,
        )
        .unwrap();
        assert!(t.frames.iter().all(|f| !f.state_stale), "{id}");
    }
}

/// The gaze records: (line, device timestamp, normalized point or None when lost).
type GazeRecord = (usize, f64, Option<[f64; 2]>);

fn read_gaze(dir: &Path) -> (Vec<String>, Vec<GazeRecord>) {
    let mut text = String::new();
    flate2::read::MultiGzDecoder::new(std::fs::File::open(dir.join(GAZE)).unwrap())
        .read_to_string(&mut text)
        .unwrap();
    let lines: Vec<String> = text.split_inclusive('\n').map(String::from).collect();
    let recs = lines
        .iter()
        .enumerate()
        .map(|(i, l)| {
            let v: serde_json::Value = serde_json::from_str(l).unwrap();
            let p = v["data"]["gaze2d"]
                .as_array()
                .map(|a| [a[0].as_f64().unwrap(), a[1].as_f64().unwrap()]);
            (i, v["timestamp"].as_f64().unwrap(), p)
        })
        .collect();
    (lines, recs)
}

/// Blank (as lost) the gaze records strictly between the valid samples `a` and `b` (indices
/// into the records), so that the gap between them is their time difference.
fn blank_between(lines: &mut [String], a: usize, b: usize) {
    for l in &mut lines[a + 1..b] {
        let v: serde_json::Value = serde_json::from_str(l).unwrap();
        *l = format!(
            "{{\"type\":\"gaze\",\"timestamp\":{},\"data\":{{}}}}\n",
            v["timestamp"]
        );
    }
}

#[test]
fn blinks_are_filled_linearly_up_to_the_limit_and_no_further() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = session(tmp.path(), "blink");
    let off = toml_offset(&dir, "gaze");
    let (mut lines, recs) = read_gaze(&dir);
    let t_of = |i: usize| recs[i].1 + off;
    // A blink centred on the tick at 2.0 s: the last valid sample before 1.8 s and the first
    // after 2.2 s, so the window of the 2.0 s tick (+-50 ms) is empty and the gap is ~0.4 s.
    let valid: Vec<usize> = (0..recs.len()).filter(|&i| recs[i].2.is_some()).collect();
    let a = *valid.iter().rev().find(|&&i| t_of(i) < 1.8).unwrap();
    let b = *valid.iter().find(|&&i| t_of(i) > 2.2).unwrap();
    blank_between(&mut lines, a, b);
    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    gz.write_all(lines.concat().as_bytes()).unwrap();
    std::fs::write(dir.join(GAZE), gz.finish().unwrap()).unwrap();
    let (ta, tb) = (t_of(a), t_of(b));
    let gap = tb - ta;
    assert!((0.4..0.45).contains(&gap), "{gap}");

    let frame_at = |limit: f64| {
        let out = tmp.path().join(format!("ds_{limit}"));
        let s = ingest_with(
            &tmp.path().join("sessions"),
            &out,
            SyncOptions {
                gaze_fill_max_s: limit,
                ..SyncOptions::default()
            },
        );
        assert!(s.failures.is_empty(), "{:?}", s.failures);
        let t = frame_table::read_episode_with(&out.join("episodes/blink.parquet"), Images::Skip)
            .unwrap();
        let f = t
            .frames
            .into_iter()
            .find(|f| (f.t_session_s - 2.0).abs() < 1e-6)
            .unwrap();
        (f.gaze_left_px, f.gaze_filled, f.gaze_samples)
    };
    // Linear between the two samples either side, in pixels of the 256-px frame.
    let (pa, pb) = (recs[a].2.unwrap(), recs[b].2.unwrap());
    let w = (2.0 - ta) / gap;
    let expect = [
        ((pa[0] + w * (pb[0] - pa[0])) * 256.0) as f32,
        ((pa[1] + w * (pb[1] - pa[1])) * 256.0) as f32,
    ];
    // The default limit (0.5 s) covers this 0.4 s blink.
    let (px, filled, n) = frame_at(gazeline_pipeline::sync::DEFAULT_BLINK_FILL_MAX_S);
    assert!(filled && n == 0);
    let px = px.unwrap();
    assert!(
        (px[0] - expect[0]).abs() < 1e-3 && (px[1] - expect[1]).abs() < 1e-3,
        "{px:?} vs {expect:?}"
    );
    // A limit just over the gap fills it; just under leaves the frame invalid.
    let (px, filled, _) = frame_at(gap + 1e-6);
    assert!(filled && px.is_some());
    let (px, filled, _) = frame_at(gap - 1e-6);
    assert!(!filled && px.is_none());
}
