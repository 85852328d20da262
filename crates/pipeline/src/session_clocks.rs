//! `gazeline clocks` for one session: find a device clock from the session's own files and,
//! when asked, write it into `session.toml`. Three ways, each a function returning a typed
//! report whose `Display` is the command's text:
//!
//! - [`sync_line`]: a TTL line the robot (an RTDE digital-output bit) and the glasses (Tobii
//!   Glasses 3 sync-port events) both logged: [`crate::clocks::fit_ttl`] gives the gaze clock.
//! - [`hand_check`]: without a sync line, how the gaze follows the hand's image point
//!   ([`crate::clocks::gaze_hand_shift`]): seconds, not milliseconds, and never written.
//! - [`receive_clocks`]: streams read from a ROS 2 bag, each sender's `header.stamp` clock
//!   against the recorder's `log_time` ([`crate::receive_times`]), composed through one
//!   reference stream's clock.
//!
//! The reports carry the warnings (for stderr) and, where a write was asked for but refused,
//! why; the caller prints the report, then fails with that reason.

use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};

use crate::clocks::{fit_ttl, HandFit, TtlFit, PLAUSIBLE_HAND_SHIFT_S};
use crate::receive_times::{fit_receive_times, session_clock_via_recorder, ReceiveFit};
use gazeline_base::clock::ClockMap;
use gazeline_base::error::{Error, Result, ResultContext};
use gazeline_readers::{ros2_bag, sync_lines};
use gazeline_session::config::{write_clocks, BagStamp, CameraFormat, GazeFormat, RobotFormat};
use gazeline_session::{SessionConfig, SESSION_FILE};

/// The folder of a session given as its folder or its `session.toml`.
pub fn session_dir(path: &Path) -> PathBuf {
    if path.is_file() {
        path.parent().unwrap_or(Path::new(".")).to_path_buf()
    } else {
        path.to_path_buf()
    }
}

/// Where the sync line was logged ([`sync_line`]).
#[derive(Debug, Clone)]
pub struct SyncLineOptions {
    /// The glasses' event file with the sync-port events; `None`: `eventdata.gz` beside the
    /// gaze file.
    pub events: Option<PathBuf>,
    /// The RTDE column that logs the line (a bit mask or a Boolean register column).
    pub robot_column: String,
    pub bit: u32,
    /// The sync-port direction the glasses logged the line in (`in` when the robot drives it).
    pub direction: String,
    /// How far a matched edge may sit from its partner; `None`: 1.5 robot rows.
    pub tolerance_s: Option<f64>,
    /// Write the mapping into `session.toml`'s `[gaze.clock]`.
    pub write: bool,
}

impl Default for SyncLineOptions {
    fn default() -> Self {
        SyncLineOptions {
            events: None,
            robot_column: "actual_digital_output_bits".into(),
            bit: 0,
            direction: "in".into(),
            tolerance_s: None,
            write: false,
        }
    }
}

/// The gaze clock found from the sync line.
#[derive(Debug, Clone)]
pub struct SyncLineClock {
    pub fit: TtlFit,
    pub robot_file: PathBuf,
    pub events: PathBuf,
    /// The robot log's row interval (the resolution of its edges).
    pub row_s: f64,
    /// `gaze.clock` as `session.toml` had it.
    pub current: ClockMap,
    /// The file the mapping was written to (`write`).
    pub written: Option<PathBuf>,
    /// Why a write that was asked for was refused.
    pub write_refused: Option<String>,
    pub warnings: Vec<String>,
}

/// `gazeline clocks SESSION`: the gaze clock from the TTL line in the robot's RTDE CSV and
/// the glasses' sync-port events.
pub fn sync_line(dir: &Path, opts: &SyncLineOptions) -> Result<SyncLineClock> {
    let config = SessionConfig::load(dir)?;
    let toml = dir.join(SESSION_FILE);
    if !matches!(
        config.robot.format,
        RobotFormat::RtdeCsv | RobotFormat::UrRtdeCsv
    ) {
        return Err(Error::invalid(
            &toml,
            format!(
                "clocks reads the sync line from an RTDE CSV robot log; this session's robot.format is {:?}",
                config.robot.format
            ),
        ));
    }
    if config.gaze.format != GazeFormat::TobiiG3 {
        return Err(Error::invalid(
            &toml,
            format!(
                "clocks reads the sync line from Tobii Glasses 3 sync-port events; this session's gaze.format is {:?}",
                config.gaze.format
            ),
        ));
    }
    let gaze_file = dir.join(&config.gaze.file);
    let events = match &opts.events {
        Some(p) => p.clone(),
        None => gaze_file.with_file_name("eventdata.gz"),
    };
    let robot_file = dir.join(&config.robot.file);
    let no_line = || {
        "reading the sync line (a session without one: `gazeline clocks --hand` checks the gaze clock coarsely)"
    };
    let robot =
        sync_lines::read_rtde_bit(&robot_file, &opts.robot_column, opts.bit).context(no_line)?;
    let glasses = sync_lines::read_g3_syncport(&events, &opts.direction).context(no_line)?;
    let mut warnings = Vec::new();
    for (what, e) in [("robot", &robot), ("glasses", &glasses)] {
        if e.unreadable_count > 0 {
            warnings.push(format!(
                "{what}: {} record(s) could not be read; first: {}",
                e.unreadable_count,
                e.unreadable.join("; ")
            ));
        }
    }
    let row_s = robot.row_interval_s.unwrap_or(0.008);
    let tolerance = opts.tolerance_s.unwrap_or(1.5 * row_s);
    // The robot's edges on session time, through its clock in session.toml.
    let reference: Vec<(f64, u64)> = robot
        .rising
        .iter()
        .map(|&(t, l)| (config.robot.clock.session_from_device(t), l))
        .collect();
    let fit = fit_ttl(&reference, &glasses.rising, tolerance).context(|| {
        // The unreadable records may be why: they go with the error.
        let unreadable: String = warnings
            .iter()
            .map(|w| format!(" (warning: {w})"))
            .collect();
        format!(
            "matching {} rising edges of {} bit {} in {} with {} sync-port edges in {}{unreadable}",
            robot.rising.len(),
            opts.robot_column,
            opts.bit,
            robot_file.display(),
            glasses.rising.len(),
            events.display()
        )
    })?;
    let mut report = SyncLineClock {
        fit,
        robot_file,
        events,
        row_s,
        current: config.gaze.clock,
        written: None,
        write_refused: None,
        warnings,
    };
    if report.fit.residual_rms_s > row_s.max(1e-3) {
        report.warnings.push(format!(
            "the residual RMS ({:.3} ms) is above one robot row ({:.3} ms): check the pairing before trusting it",
            report.fit.residual_rms_s * 1e3,
            row_s * 1e3
        ));
        if opts.write {
            report.write_refused =
                Some("not writing a mapping whose residuals exceed one robot row".into());
        }
    }
    if opts.write && report.write_refused.is_none() {
        write_clocks(&toml, &[("gaze", report.fit.clock)])?;
        report.written = Some(toml);
    }
    Ok(report)
}

impl fmt::Display for SyncLineClock {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let fit = &self.fit;
        writeln!(
            f,
            "{} edge pairs: {} (robot, session time) and {} (glasses, device time)",
            fit.pairs.len(),
            self.robot_file.display(),
            self.events.display()
        )?;
        writeln!(
            f,
            "  robot line  session s     glasses line  device s      residual ms"
        )?;
        for p in &fit.pairs {
            writeln!(
                f,
                "  {:>10}  {:>12.6}  {:>12}  {:>12.6}  {:>+10.3}",
                p.reference_line,
                p.reference_s,
                p.device_line,
                p.device_s,
                p.residual_s * 1e3
            )?;
        }
        let lines = |v: &[u64]| {
            v.iter()
                .map(|l| l.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        };
        if !fit.unmatched_reference.is_empty() {
            writeln!(
                f,
                "  robot edges without a glasses edge (missed by the glasses?): lines {}",
                lines(&fit.unmatched_reference)
            )?;
        }
        if !fit.unmatched_device.is_empty() {
            writeln!(
                f,
                "  glasses edges without a robot edge (spurious?): lines {}",
                lines(&fit.unmatched_device)
            )?;
        }
        writeln!(
            f,
            "residuals: RMS {:.3} ms, max {:.3} ms (one robot row: {:.3} ms)",
            fit.residual_rms_s * 1e3,
            fit.residual_max_s * 1e3,
            self.row_s * 1e3
        )?;
        let now = self.current;
        writeln!(
            f,
            "gaze clock found:      offset_s = {:.6}, drift_ppm = {:.3}",
            fit.clock.offset_s, fit.clock.drift_ppm
        )?;
        writeln!(
            f,
            "gaze clock in session: offset_s = {:.6}, drift_ppm = {:.3} (differs by {:+.3} ms at the first edge)",
            now.offset_s,
            now.drift_ppm,
            fit.pairs
                .first()
                .map_or(0.0, |p| (fit.clock.session_from_device(p.device_s)
                    - now.session_from_device(p.device_s))
                    * 1e3)
        )?;
        writeln!(
            f,
            "\n[gaze.clock]\noffset_s = {}\ndrift_ppm = {}",
            fit.clock.offset_s, fit.clock.drift_ppm
        )?;
        if let Some(p) = &self.written {
            writeln!(f, "wrote [gaze.clock] to {}", p.display())?;
        }
        Ok(())
    }
}

/// How the gaze follows the hand ([`hand_check`]).
#[derive(Debug, Clone)]
pub struct HandCheck {
    pub fit: HandFit,
    pub warnings: Vec<String>,
}

/// `gazeline clocks --hand`: cross-correlate the gaze with the TCP's point in the left image.
pub fn hand_check(dir: &Path) -> Result<HandCheck> {
    let session = gazeline_readers::load_session(dir)?;
    let cam = &session.config.camera;
    let Some(pose) = &cam.base_from_left_camera else {
        return Err(Error::invalid(
            dir.join(SESSION_FILE),
            "--hand needs camera.base_from_left_camera (where the camera sees the robot from)",
        ));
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
    let Some(fit) = crate::clocks::gaze_hand_shift(&gaze, &hand, 5.0, 0.02) else {
        return Err(Error::invalid(
            dir,
            "gaze and hand overlap too little to compare (need 2 s or more of both)",
        ));
    };
    let (lo, hi) = PLAUSIBLE_HAND_SHIFT_S;
    let mut warnings = Vec::new();
    if !(lo..=hi).contains(&fit.shift_s) {
        warnings.push(format!(
            "s = {:+.2} s is outside {lo:+.1}..{hi:+.1} s: gaze.clock (offset_s = {}) is likely off by seconds",
            fit.shift_s, session.config.gaze.clock.offset_s
        ));
    }
    if fit.correlation - fit.runner_up < 0.1 {
        warnings.push(format!(
            "the peak stands out little from the rest (margin {:.2}): do not trust this shift",
            fit.correlation - fit.runner_up
        ));
    }
    Ok(HandCheck { fit, warnings })
}

impl fmt::Display for HandCheck {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let fit = &self.fit;
        let (lo, hi) = PLAUSIBLE_HAND_SHIFT_S;
        writeln!(
            f,
            "gaze(t + s) follows the hand's image point best at s = {:+.2} s (correlation {:.2}; the best at least 1 s away: {:.2}; {} instants)",
            fit.shift_s,
            fit.correlation,
            fit.runner_up,
            fit.pairs
        )?;
        writeln!(
            f,
            "with a right gaze clock s lies in {lo:+.1}..{hi:+.1} s (the eyes reach each target before the hand); sessions of one rig and operator have similar s (within about a second), so one whose s differs from the others' by several seconds, d, has gaze.clock off by about d (offset_s -= d)"
        )
    }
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
#[derive(Debug, Clone)]
pub struct BagRole {
    /// The `session.toml` table whose `clock` maps its stamps.
    pub table: &'static str,
    pub bag: PathBuf,
    pub topic: String,
    pub stamp: BagStamp,
    /// Its clock in `session.toml`.
    pub clock: ClockMap,
    /// Recorder time from the stream's stamps (identity for `log_time`).
    pub recorder_from_stamp: ClockMap,
    pub fit: Option<ReceiveFit>,
}

/// Every bag stream's sender clock, and the clocks found through the reference's.
#[derive(Debug, Clone)]
pub struct ReceiveClocks {
    /// The streams in `session.toml`'s order: robot, camera, gaze; the first is the reference,
    /// whose clock stays as it is.
    pub roles: Vec<BagRole>,
    /// (index into `roles`, its session clock through the reference's).
    pub found: Vec<(usize, ClockMap)>,
    pub toml: PathBuf,
    /// The tables written (`write`).
    pub written: Vec<&'static str>,
    /// Why a write that was asked for was refused.
    pub write_refused: Option<String>,
    pub warnings: Vec<String>,
}

/// `gazeline clocks --receive`: each bag stream's sender clock against the recorder's
/// `log_time`, and each stream's session clock through the first one's (the robot's, where
/// it comes from the bag); `write` puts them into `session.toml`.
pub fn receive_clocks(dir: &Path, write: bool) -> Result<ReceiveClocks> {
    let config = SessionConfig::load(dir)?;
    let toml = dir.join(SESSION_FILE);
    let streams = bag_streams(dir, &config);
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
            .context(|| format!("reading the receive times in {}", s.bag.display()))?;
        by_bag.insert(&s.bag, times);
    }
    let mut warnings = Vec::new();
    let mut roles: Vec<BagRole> = Vec::new();
    for s in &streams {
        let (table, topic, bag) = (s.table, s.topic, &s.bag);
        let ros2_bag::ReceiveTimes { pairs, report } = &by_bag[bag.as_path()][topic];
        if report.dropped_total() > 0 {
            warnings.push(format!(
                "{table} ({topic}): {} message(s) without a readable header; first: {}",
                report.dropped_total(),
                report.warnings.first().map_or("", |w| w.as_str())
            ));
        }
        let stamp = s.stamp.unwrap_or_default();
        let fit = fit_receive_times(pairs);
        let recorder_from_stamp = match (stamp, &fit) {
            (BagStamp::LogTime, _) => ClockMap::IDENTITY,
            (BagStamp::HeaderStamp, Some(f)) => f.recorder_from_sender,
            (BagStamp::HeaderStamp, None) => {
                return Err(Error::Usage(format!(
                    "{table} ({topic} in {}): {} message(s), too few to fit a clock (two send times at least)",
                    bag.display(),
                    pairs.len()
                )))
            }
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
        return Err(Error::invalid(
            &toml,
            "no stream of this session is read from a ROS 2 bag; --receive needs a recorder's receive times (log_time) beside the senders' header stamps",
        ));
    };
    for r in &roles {
        if let Some(f) = &r.fit {
            if f.messages < 100 || f.span_s < 10.0 {
                warnings.push(format!(
                    "{} ({}): {} messages over {:.1} s are few for a clock fit; the drift especially is uncertain",
                    r.table, r.topic, f.messages, f.span_s
                ));
            }
        }
    }
    let mut found: Vec<(usize, ClockMap)> = Vec::new();
    for (i, r) in roles.iter().enumerate().skip(1) {
        if r.bag != reference.bag {
            warnings.push(format!(
                "{} is read from {}, not {}: another recorder, so its clock is not found through {}'s",
                r.table,
                r.bag.display(),
                reference.bag.display(),
                reference.table
            ));
            continue;
        }
        let c = session_clock_via_recorder(
            &reference.clock,
            &reference.recorder_from_stamp,
            &r.recorder_from_stamp,
        );
        found.push((i, c));
    }
    let mut report = ReceiveClocks {
        roles,
        found,
        toml,
        written: Vec::new(),
        write_refused: None,
        warnings,
    };
    if write {
        if report.found.is_empty() {
            report.write_refused = Some(
                "nothing to write: no stream besides the reference is read from the same bag"
                    .into(),
            );
        } else {
            let clocks: Vec<(&str, ClockMap)> = report
                .found
                .iter()
                .map(|(i, c)| (report.roles[*i].table, *c))
                .collect();
            write_clocks(&report.toml, &clocks)?;
            report.written = report
                .found
                .iter()
                .map(|(i, _)| report.roles[*i].table)
                .collect();
        }
    }
    Ok(report)
}

/// The session's streams that `session.toml` reads from a ROS 2 bag: robot, camera, gaze.
fn bag_streams<'a>(dir: &Path, config: &'a SessionConfig) -> Vec<BagStream<'a>> {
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
        streams.push(BagStream {
            table: "robot",
            bag: dir.join(&robot.file),
            topic,
            key,
            stamp: robot.stamp,
            clock: robot.clock,
        });
    }
    let cam = &config.camera;
    if let (CameraFormat::Ros2Bag, Some(bag), Some(topic)) = (cam.format, &cam.bag, &cam.left_topic)
    {
        streams.push(BagStream {
            table: "camera",
            bag: dir.join(bag),
            topic,
            key: "camera.left_topic",
            stamp: cam.stamp,
            clock: cam.clock,
        });
    }
    let gaze = &config.gaze;
    if let (GazeFormat::Ros2Bag, Some(topic)) = (gaze.format, &gaze.topic) {
        streams.push(BagStream {
            table: "gaze",
            bag: dir.join(&gaze.file),
            topic,
            key: "gaze.topic",
            stamp: gaze.stamp,
            clock: gaze.clock,
        });
    }
    streams
}

impl fmt::Display for ReceiveClocks {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let Some(reference) = self.roles.first() else {
            return Ok(());
        };
        writeln!(
            f,
            "receive times in {} (recorder: log_time; senders: header.stamp)",
            reference.bag.display()
        )?;
        writeln!(f, "  stream  topic                           messages  span s   recorder - sender at start ms  drift ppm  latency ms (median / p99 / max)")?;
        for r in &self.roles {
            match &r.fit {
                Some(fit) => writeln!(
                    f,
                    "  {:<7} {:<31} {:>8}  {:>7.1}  {:>29.3}  {:>9.3}  {:.3} / {:.3} / {:.3}",
                    r.table,
                    r.topic,
                    fit.messages,
                    fit.span_s,
                    sender_lead_ms(fit),
                    fit.recorder_from_sender.drift_ppm,
                    fit.latency_median_s * 1e3,
                    fit.latency_p99_s * 1e3,
                    fit.latency_max_s * 1e3
                )?,
                None => writeln!(
                    f,
                    "  {:<7} {:<31} (too few messages to fit)",
                    r.table, r.topic
                )?,
            }
        }
        writeln!(
            f,
            "\nreference: {} (stamp = \"{}\"; its clock in session.toml stays: offset_s = {}, drift_ppm = {})",
            reference.table,
            match reference.stamp {
                BagStamp::LogTime => "log_time",
                BagStamp::HeaderStamp => "header_stamp",
            },
            reference.clock.offset_s,
            reference.clock.drift_ppm
        )?;
        for (i, c) in &self.found {
            let r = &self.roles[*i];
            let t = r.clock.device_from_session(0.0);
            let moved = (c.session_from_device(t) - r.clock.session_from_device(t)) * 1e3;
            writeln!(
                f,
                "\n[{}.clock]   # {moved:+.3} ms against session.toml at session time 0\noffset_s = {}\ndrift_ppm = {}",
                r.table, c.offset_s, c.drift_ppm
            )?;
        }
        if !self.written.is_empty() {
            writeln!(
                f,
                "wrote [{}] clock(s) to {}",
                self.written.join("], ["),
                self.toml.display()
            )?;
        }
        Ok(())
    }
}

/// How far (ms) the recorder's clock is ahead of the sender's at the sender's first message:
/// the receive time minus the send time, latency excluded.
fn sender_lead_ms(f: &ReceiveFit) -> f64 {
    let c = f.recorder_from_sender;
    // At sender time t, recorder - sender = offset + t * drift.
    let t = f.first_sent_s;
    (c.session_from_device(t) - t) * 1e3
}
