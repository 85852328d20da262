//! `gazeline clocks`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{bail, Context};

use gazeline_base::clock::ClockMap;
use gazeline_pipeline::clocks::{fit_ttl, TtlFit};
use gazeline_pipeline::receive_times::{fit_receive_times, session_clock_via_recorder, ReceiveFit};
use gazeline_readers::{ros2_bag, sync_lines};
use gazeline_session::config::{BagStamp, CameraFormat, GazeFormat, RobotFormat};
use gazeline_session::{SessionConfig, SESSION_FILE};

/// Find the gaze clock's mapping (`gaze.clock` in session.toml) from a TTL sync line that the
/// robot and the eye tracker both logged: the edges of robot digital output BIT in the RTDE
/// CSV (on the robot clock of session.toml) against the Glasses 3 sync-port events. Prints
/// each matched edge with its residual; writes the mapping only with --write.
#[derive(clap::Args)]
#[command(
    after_help = "Examples:\n  gazeline clocks sessions/replace_s1_0000\n  gazeline clocks SESSION --robot-column actual_digital_output_bits --bit 3 --write\n\nThe line should be pulsed at irregular intervals (e.g. 0.3-2 s apart) for the whole recording:\nthe pattern of intervals tells which edge is which, so a missed edge does not break the match.\nExit codes: 0 a mapping was found (and written with --write), 1 none could be found."
)]
pub struct Args {
    /// A session folder (or its session.toml).
    session: PathBuf,
    /// The glasses' event file holding the sync-port events (default: eventdata.gz beside the
    /// gaze file).
    #[arg(long)]
    events: Option<PathBuf>,
    /// The robot CSV column that logs the line: a bit mask (actual_digital_output_bits,
    /// actual_digital_input_bits) or a Boolean register column.
    #[arg(long, default_value = "actual_digital_output_bits")]
    robot_column: String,
    /// The bit of --robot-column (0-7 standard, 8-15 configurable, 16-17 tool).
    #[arg(long, default_value_t = 0, value_parser = clap::value_parser!(u32).range(0..64))]
    bit: u32,
    /// The sync-port direction the glasses logged the line in: "in" when the robot drives it.
    #[arg(long, default_value = "in")]
    direction: String,
    /// How far (s) a matched edge may sit from its partner (default 1.5 robot rows).
    #[arg(long)]
    tolerance_s: Option<f64>,
    /// Write the found mapping into session.toml's [gaze.clock] (the rest of the file is kept
    /// as it is, comments included).
    #[arg(long)]
    write: bool,
    /// Without a sync line: a coarse check of gaze.clock from how the gaze follows the hand
    /// (the TCP seen through camera.base_from_left_camera); finds offsets of seconds, not
    /// milliseconds, and never writes.
    #[arg(long, conflicts_with = "write")]
    hand: bool,
    /// For streams read from a ROS 2 bag: each sender's clock against the recorder's, from
    /// every message's `header.stamp` and `log_time` (the line under all of them), and each
    /// stream's clock through the robot's (or the first bag stream's); --write puts them in.
    #[arg(long, conflicts_with = "hand")]
    receive: bool,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let dir = if args.session.is_file() {
        args.session
            .parent()
            .unwrap_or(Path::new("."))
            .to_path_buf()
    } else {
        args.session.clone()
    };
    if args.hand {
        return hand_check(&dir);
    }
    if args.receive {
        return receive_check(&dir, args.write);
    }
    let config = SessionConfig::load(&dir)?;
    if !matches!(
        config.robot.format,
        RobotFormat::RtdeCsv | RobotFormat::UrRtdeCsv
    ) {
        bail!(
            "{}: clocks reads the sync line from an RTDE CSV robot log; this session's robot.format is {:?}",
            dir.join(SESSION_FILE).display(),
            config.robot.format
        );
    }
    if config.gaze.format != GazeFormat::TobiiG3 {
        bail!(
            "{}: clocks reads the sync line from Tobii Glasses 3 sync-port events; this session's gaze.format is {:?}",
            dir.join(SESSION_FILE).display(),
            config.gaze.format
        );
    }
    let gaze_file = dir.join(&config.gaze.file);
    let events = match &args.events {
        Some(p) => p.clone(),
        None => gaze_file.with_file_name("eventdata.gz"),
    };
    let robot_file = dir.join(&config.robot.file);
    let no_line = "reading the sync line (a session without one: `gazeline clocks --hand` checks the gaze clock coarsely)";
    let robot =
        sync_lines::read_rtde_bit(&robot_file, &args.robot_column, args.bit).context(no_line)?;
    let glasses = sync_lines::read_g3_syncport(&events, &args.direction).context(no_line)?;
    for (what, e) in [("robot", &robot), ("glasses", &glasses)] {
        if e.unreadable_count > 0 {
            eprintln!(
                "warning: {what}: {} record(s) could not be read; first: {}",
                e.unreadable_count,
                e.unreadable.join("; ")
            );
        }
    }
    let row = robot.row_interval_s.unwrap_or(0.008);
    let tolerance = args.tolerance_s.unwrap_or(1.5 * row);
    // The robot's edges on session time, through its clock in session.toml.
    let reference: Vec<(f64, u64)> = robot
        .rising
        .iter()
        .map(|&(t, l)| (config.robot.clock.session_from_device(t), l))
        .collect();
    let fit = fit_ttl(&reference, &glasses.rising, tolerance).with_context(|| {
        format!(
            "matching {} rising edges of {} bit {} in {} with {} sync-port edges in {}",
            robot.rising.len(),
            args.robot_column,
            args.bit,
            robot_file.display(),
            glasses.rising.len(),
            events.display()
        )
    })?;
    print_fit(&fit, &config, &robot_file, &events, row)?;
    if fit.residual_rms_s > row.max(1e-3) {
        eprintln!(
            "warning: the residual RMS ({:.3} ms) is above one robot row ({:.3} ms): check the pairing before trusting it",
            fit.residual_rms_s * 1e3,
            row * 1e3
        );
        if args.write {
            bail!("not writing a mapping whose residuals exceed one robot row");
        }
    }
    if args.write {
        write_gaze_clock(&dir.join(SESSION_FILE), &fit)?;
        outln!("wrote [gaze.clock] to {}", dir.join(SESSION_FILE).display());
    }
    Ok(ExitCode::SUCCESS)
}

fn print_fit(
    fit: &TtlFit,
    config: &SessionConfig,
    robot_file: &Path,
    events: &Path,
    row_s: f64,
) -> anyhow::Result<()> {
    outln!(
        "{} edge pairs: {} (robot, session time) and {} (glasses, device time)",
        fit.pairs.len(),
        robot_file.display(),
        events.display()
    );
    outln!("  robot line  session s     glasses line  device s      residual ms");
    for p in &fit.pairs {
        outln!(
            "  {:>10}  {:>12.6}  {:>12}  {:>12.6}  {:>+10.3}",
            p.reference_line,
            p.reference_s,
            p.device_line,
            p.device_s,
            p.residual_s * 1e3
        );
    }
    let lines = |v: &[u64]| {
        v.iter()
            .map(|l| l.to_string())
            .collect::<Vec<_>>()
            .join(", ")
    };
    if !fit.unmatched_reference.is_empty() {
        outln!(
            "  robot edges without a glasses edge (missed by the glasses?): lines {}",
            lines(&fit.unmatched_reference)
        );
    }
    if !fit.unmatched_device.is_empty() {
        outln!(
            "  glasses edges without a robot edge (spurious?): lines {}",
            lines(&fit.unmatched_device)
        );
    }
    outln!(
        "residuals: RMS {:.3} ms, max {:.3} ms (one robot row: {:.3} ms)",
        fit.residual_rms_s * 1e3,
        fit.residual_max_s * 1e3,
        row_s * 1e3
    );
    let now = config.gaze.clock;
    outln!(
        "gaze clock found:      offset_s = {:.6}, drift_ppm = {:.3}",
        fit.clock.offset_s,
        fit.clock.drift_ppm
    );
    outln!(
        "gaze clock in session: offset_s = {:.6}, drift_ppm = {:.3} (differs by {:+.3} ms at the first edge)",
        now.offset_s,
        now.drift_ppm,
        fit.pairs
            .first()
            .map_or(0.0, |p| (fit.clock.session_from_device(p.device_s)
                - now.session_from_device(p.device_s))
                * 1e3)
    );
    outln!(
        "\n[gaze.clock]\noffset_s = {}\ndrift_ppm = {}",
        fit.clock.offset_s,
        fit.clock.drift_ppm
    );
    Ok(())
}

/// `--hand`: cross-correlate the gaze with the TCP's point in the left image.
fn hand_check(dir: &Path) -> anyhow::Result<ExitCode> {
    let session = gazeline_readers::load_session(dir)?;
    let cam = &session.config.camera;
    let Some(pose) = &cam.base_from_left_camera else {
        bail!(
            "{}: --hand needs camera.base_from_left_camera (where the camera sees the robot from)",
            dir.join(SESSION_FILE).display()
        );
    };
    let camera_from_base = pose.isometry().inverse();
    let k = &cam.intrinsics;
    let hand: Vec<(f64, [f64; 2])> = session
        .robot
        .samples
        .iter()
        .filter_map(|r| {
            let px = k.project(camera_from_base.transform(r.tcp_in_base_m))?;
            Some((
                r.t_session_s,
                [px[0] / k.width_px as f64, px[1] / k.height_px as f64],
            ))
        })
        .collect();
    let gaze: Vec<(f64, [f64; 2])> = session
        .gaze
        .samples
        .iter()
        .filter_map(|g| g.point.map(|p| (g.t_session_s, p.in_norm)))
        .collect();
    let Some(fit) = gazeline_pipeline::clocks::gaze_hand_shift(&gaze, &hand, 5.0, 0.02) else {
        bail!(
            "{}: gaze and hand overlap too little to compare (need 2 s or more of both)",
            dir.display()
        );
    };
    let (lo, hi) = gazeline_pipeline::clocks::PLAUSIBLE_HAND_SHIFT_S;
    outln!(
        "gaze(t + s) follows the hand's image point best at s = {:+.2} s (correlation {:.2}; the best at least 1 s away: {:.2}; {} instants)",
        fit.shift_s,
        fit.correlation,
        fit.runner_up,
        fit.pairs
    );
    outln!(
        "with a right gaze clock s lies in {lo:+.1}..{hi:+.1} s (the eyes reach each target before the hand); sessions of one rig and operator have similar s (within about a second), so one whose s differs from the others' by several seconds, d, has gaze.clock off by about d (offset_s -= d)"
    );
    if !(lo..=hi).contains(&fit.shift_s) {
        eprintln!(
            "warning: s = {:+.2} s is outside {lo:+.1}..{hi:+.1} s: gaze.clock (offset_s = {}) is likely off by seconds",
            fit.shift_s, session.config.gaze.clock.offset_s
        );
    }
    if fit.correlation - fit.runner_up < 0.1 {
        eprintln!(
            "warning: the peak stands out little from the rest (margin {:.2}): do not trust this shift",
            fit.correlation - fit.runner_up
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// Set `gaze.clock` in `session.toml`, keeping every other line, then rename over it.
fn write_gaze_clock(path: &Path, fit: &TtlFit) -> anyhow::Result<()> {
    write_clocks(path, &[("gaze", fit.clock)])
}

/// Set `<table>.clock` for each `(table, clock)` in `session.toml` (tables are
/// dot-separated paths like `gaze`), keeping every other line, then rename over it.
fn write_clocks(path: &Path, clocks: &[(&str, ClockMap)]) -> anyhow::Result<()> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut doc: toml_edit::DocumentMut = text
        .parse()
        .with_context(|| format!("parsing {}", path.display()))?;
    for (table, c) in clocks {
        let mut item = doc.as_item_mut();
        for key in table.split('.') {
            item = &mut item[key];
        }
        let t = item
            .as_table_like_mut()
            .with_context(|| format!("{}: no [{table}] table", path.display()))?;
        match t.get_mut("clock") {
            Some(item) if item.is_table() => {
                let t = item.as_table_mut().expect("a table");
                t["offset_s"] = toml_edit::value(c.offset_s);
                t["drift_ppm"] = toml_edit::value(c.drift_ppm);
            }
            _ => {
                let mut clock = toml_edit::InlineTable::new();
                clock.insert("offset_s", c.offset_s.into());
                clock.insert("drift_ppm", c.drift_ppm.into());
                t.insert("clock", toml_edit::Item::Value(clock.into()));
            }
        }
    }
    gazeline_base::fsutil::write_bytes_atomic(path, doc.to_string().as_bytes())?;
    Ok(())
}

/// A stream of the session that `session.toml` reads from a ROS 2 bag.
struct BagStream<'a> {
    /// The `session.toml` table whose `clock` maps its stamps.
    table: &'static str,
    bag: PathBuf,
    topic: &'a str,
    /// The setting that named the topic (for the error when the bag lacks it).
    key: &'static str,
    stamp: Option<BagStamp>,
    clock: ClockMap,
}

/// One stream of the session read from a ROS 2 bag, with its receive-time fit.
struct BagRole {
    /// The `session.toml` table whose `clock` maps its stamps.
    table: &'static str,
    bag: PathBuf,
    topic: String,
    stamp: BagStamp,
    clock: ClockMap,
    /// Recorder time from the stream's stamps (identity for `log_time`).
    recorder_from_stamp: ClockMap,
    fit: Option<ReceiveFit>,
}

/// `--receive`: each bag stream's sender clock against the recorder's `log_time`.
fn receive_check(dir: &Path, write: bool) -> anyhow::Result<ExitCode> {
    let config = SessionConfig::load(dir)?;
    let toml = dir.join(SESSION_FILE);
    let mut streams: Vec<BagStream<'_>> = Vec::new();
    let robot = &config.robot;
    if robot.format == RobotFormat::Ros2Bag {
        let (topic, key) = match (&robot.tcp_topic, &robot.topic) {
            (Some(t), _) => (t.as_str(), "robot.tcp_topic"),
            (None, t) => (
                t.as_deref().unwrap_or(ros2_bag::DEFAULT_JOINT_TOPIC),
                "robot.topic",
            ),
        };
        let bag = dir.join(&robot.file);
        streams.push(BagStream {
            table: "robot",
            bag,
            topic,
            key,
            stamp: robot.stamp,
            clock: robot.clock,
        });
    }
    let cam = &config.camera;
    if let (CameraFormat::Ros2Bag, Some(bag), Some(topic)) = (cam.format, &cam.bag, &cam.left_topic)
    {
        let bag = dir.join(bag);
        streams.push(BagStream {
            table: "camera",
            bag,
            topic,
            key: "camera.left_topic",
            stamp: cam.stamp,
            clock: cam.clock,
        });
    }
    let gaze = &config.gaze;
    if let (GazeFormat::Ros2Bag, Some(topic)) = (gaze.format, &gaze.topic) {
        let bag = dir.join(&gaze.file);
        streams.push(BagStream {
            table: "gaze",
            bag,
            topic,
            key: "gaze.topic",
            stamp: gaze.stamp,
            clock: gaze.clock,
        });
    }
    // Each bag read once, for all of its streams' topics.
    let mut by_bag: BTreeMap<&Path, BTreeMap<String, ros2_bag::ReceiveTimes>> = BTreeMap::new();
    for s in &streams {
        if by_bag.contains_key(s.bag.as_path()) {
            continue;
        }
        let wanted: Vec<(&str, &str)> = streams
            .iter()
            .filter(|o| o.bag == s.bag)
            .map(|o| (o.topic, o.key))
            .collect();
        let times = ros2_bag::receive_times(&s.bag, &wanted)
            .with_context(|| format!("reading the receive times in {}", s.bag.display()))?;
        by_bag.insert(&s.bag, times);
    }
    let mut roles: Vec<BagRole> = Vec::new();
    for s in &streams {
        let (table, topic, bag) = (s.table, s.topic, &s.bag);
        let ros2_bag::ReceiveTimes { pairs, report } = &by_bag[bag.as_path()][topic];
        if report.dropped_total() > 0 {
            eprintln!(
                "warning: {table} ({topic}): {} message(s) without a readable header; first: {}",
                report.dropped_total(),
                report.warnings.first().map_or("", |w| w.as_str())
            );
        }
        let stamp = s.stamp.unwrap_or_default();
        let fit = fit_receive_times(pairs);
        let recorder_from_stamp = match (stamp, &fit) {
            (BagStamp::LogTime, _) => ClockMap::IDENTITY,
            (BagStamp::HeaderStamp, Some(f)) => f.recorder_from_sender,
            (BagStamp::HeaderStamp, None) => bail!(
                "{table} ({topic} in {}): {} message(s), too few to fit a clock (two send times at least)",
                bag.display(),
                pairs.len()
            ),
        };
        roles.push(BagRole {
            table,
            bag: bag.clone(),
            topic: topic.to_string(),
            stamp,
            clock: s.clock,
            recorder_from_stamp,
            fit,
        });
    }
    let Some(reference) = roles.first() else {
        bail!(
            "{}: no stream of this session is read from a ROS 2 bag; --receive needs a recorder's receive times (log_time) beside the senders' header stamps",
            toml.display()
        );
    };
    outln!(
        "receive times in {} (recorder: log_time; senders: header.stamp)",
        reference.bag.display()
    );
    outln!("  stream  topic                           messages  span s   recorder - sender at start ms  drift ppm  latency ms (median / p99 / max)");
    for r in &roles {
        match &r.fit {
            Some(f) => {
                outln!(
                    "  {:<7} {:<31} {:>8}  {:>7.1}  {:>29.3}  {:>9.3}  {:.3} / {:.3} / {:.3}",
                    r.table,
                    r.topic,
                    f.messages,
                    f.span_s,
                    sender_lead_ms(f),
                    f.recorder_from_sender.drift_ppm,
                    f.latency_median_s * 1e3,
                    f.latency_p99_s * 1e3,
                    f.latency_max_s * 1e3
                );
                if f.messages < 100 || f.span_s < 10.0 {
                    eprintln!(
                        "warning: {} ({}): {} messages over {:.1} s are few for a clock fit; the drift especially is uncertain",
                        r.table, r.topic, f.messages, f.span_s
                    );
                }
            }
            None => outln!("  {:<7} {:<31} (too few messages to fit)", r.table, r.topic),
        }
    }
    // (role, its clock found through the reference's).
    let mut found: Vec<(&BagRole, ClockMap)> = Vec::new();
    for r in &roles[1..] {
        if r.bag != reference.bag {
            eprintln!(
                "warning: {} is read from {}, not {}: another recorder, so its clock is not found through {}'s",
                r.table,
                r.bag.display(),
                reference.bag.display(),
                reference.table
            );
            continue;
        }
        let c = session_clock_via_recorder(
            &reference.clock,
            &reference.recorder_from_stamp,
            &r.recorder_from_stamp,
        );
        found.push((r, c));
    }
    outln!(
        "\nreference: {} (stamp = \"{}\"; its clock in session.toml stays: offset_s = {}, drift_ppm = {})",
        reference.table,
        match reference.stamp {
            BagStamp::LogTime => "log_time",
            BagStamp::HeaderStamp => "header_stamp",
        },
        reference.clock.offset_s,
        reference.clock.drift_ppm
    );
    for (r, c) in &found {
        let t = r.clock.device_from_session(0.0);
        let moved = (c.session_from_device(t) - r.clock.session_from_device(t)) * 1e3;
        outln!(
            "\n[{}.clock]   # {moved:+.3} ms against session.toml at session time 0\noffset_s = {}\ndrift_ppm = {}",
            r.table,
            c.offset_s,
            c.drift_ppm
        );
    }
    if write {
        if found.is_empty() {
            bail!("nothing to write: no stream besides the reference is read from the same bag");
        }
        let clocks: Vec<(&str, ClockMap)> = found.iter().map(|(r, c)| (r.table, *c)).collect();
        write_clocks(&toml, &clocks)?;
        let names: Vec<&str> = clocks.iter().map(|(t, _)| *t).collect();
        outln!(
            "wrote [{}] clock(s) to {}",
            names.join("], ["),
            toml.display()
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// How far (ms) the recorder's clock is ahead of the sender's at the sender's first message:
/// the receive time minus the send time, latency excluded.
fn sender_lead_ms(f: &ReceiveFit) -> f64 {
    let c = f.recorder_from_sender;
    // At sender time t, recorder - sender = offset + t * drift.
    let t = f.first_sent_s;
    (c.session_from_device(t) - t) * 1e3
}
