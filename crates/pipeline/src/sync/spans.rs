//! The streams' coverage of the episode: the span where camera, robot and gripper overlap (the
//! grid's start and end), each stream's first and last sample, and the warnings about streams
//! that start late, end early or fall silent inside the episode.

use gazeline_base::error::{Error, Result};
use gazeline_session::Session;

/// A gap longer than this in a stream, inside the episode, is reported (a clock jump, a pause).
pub const MAX_QUIET_GAP_S: f64 = 1.0;
/// A robot, gripper or gaze stream that starts this much later, or ends this much earlier, than
/// the camera is warned about: the episode (or its valid gaze) is cut there.
pub const EDGE_MISMATCH_S: f64 = 0.3;

/// (name, report, (session time, line) of each kept sample) of one stream.
type StreamTimes<'a> = (&'a str, &'a gazeline_session::StreamReport, Vec<(f64, u64)>);

pub(super) fn stream_times(session: &Session) -> [StreamTimes<'_>; 4] {
    [
        (
            "camera",
            &session.camera.report,
            session
                .camera
                .frames
                .iter()
                .map(|f| (f.t_session_s, f.line))
                .collect(),
        ),
        (
            "gaze",
            &session.gaze.report,
            session
                .gaze
                .samples
                .iter()
                .map(|s| (s.t_session_s, s.line))
                .collect(),
        ),
        (
            "robot",
            &session.robot.report,
            session
                .robot
                .samples
                .iter()
                .map(|s| (s.t_session_s, s.line))
                .collect(),
        ),
        (
            "gripper",
            &session.gripper.report,
            session
                .gripper
                .samples
                .iter()
                .map(|s| (s.t_session_s, s.line))
                .collect(),
        ),
    ]
}

/// Warnings about the streams' coverage of the episode: a stream that starts late or ends
/// early against the camera (so the episode, or its valid gaze, is cut short), a gaze stream
/// outside the episode altogether (a clock mapping), and long gaps in the gaze.
pub(super) fn stream_warnings(session: &Session, episode_span: (f64, f64), out: &mut Vec<String>) {
    let (t0, t1) = episode_span;
    let streams = stream_times(session);
    let spans: Vec<Option<(f64, f64)>> = streams
        .iter()
        .map(|(_, _, t)| Some((t.first()?.0, t.last()?.0)))
        .collect();
    for (i, (name, report, times)) in streams.iter().enumerate() {
        // A gripper column of the robot file says the same as the robot stream.
        if *name == "gripper" && report.file == session.robot.report.file {
            continue;
        }
        let file = report.file.display();
        let (Some(first), Some(last), Some((s0, s1))) = (times.first(), times.last(), spans[i])
        else {
            continue;
        };
        // Measured against the camera's span: the frames are what the operator saw, and the
        // other streams are expected to cover them.
        let Some((o0, o1)) = spans[0] else {
            continue;
        };
        let edges = *name != "camera";
        if edges && *name == "gaze" && (s1 < t0 || s0 > t1) {
            out.push(format!(
                "{file}: the gaze stream spans session time {s0:.3} s to {s1:.3} s, entirely outside the episode's {t0:.3} s to {t1:.3} s: every frame's gaze is invalid; check gaze.clock in session.toml"
            ));
            continue;
        }
        if edges && s1 < o1 - EDGE_MISMATCH_S {
            out.push(format!(
                "{file}:{}: the {name} stream ends at session time {:.3} s, {:.3} s before the camera's last frame{}",
                last.1,
                s1,
                o1 - s1,
                if *name == "gaze" { ": the frames after it have no gaze" } else { ": the episode stops there" }
            ));
        }
        if edges && s0 > o0 + EDGE_MISMATCH_S {
            out.push(format!(
                "{file}:{}: the {name} stream starts at session time {:.3} s, {:.3} s after the camera's first frame{}",
                first.1,
                s0,
                s0 - o0,
                if *name == "gaze" { ": the frames before it have no gaze" } else { ": the episode starts there" }
            ));
        }
        // The camera's, robot's and gripper's gaps are stalls, reported as such.
        if *name != "gaze" {
            continue;
        }
        let gap = times
            .windows(2)
            .filter(|w| w[1].0 > t0 && w[0].0 < t1)
            .map(|w| (w[1].0 - w[0].0, w[0], w[1]))
            .filter(|(d, _, _)| *d > MAX_QUIET_GAP_S)
            .max_by(|a, b| a.0.total_cmp(&b.0));
        if let Some((d, a, b)) = gap {
            out.push(format!(
                "{file}:{}: the {name} stream has no sample for {d:.3} s (session time {:.3} s to {:.3} s, lines {} to {}): a clock jump or a recording pause inside the episode",
                b.1, a.0, b.0, a.1, b.1
            ));
        }
    }
}

/// The episode's span: where camera, robot and gripper overlap.
pub(super) struct Spans {
    pub(super) start: f64,
    pub(super) end: f64,
}

/// The first and last session time of a stream; a stream without samples is an error that
/// names its file, how many records it had and why they went.
pub(super) fn stream_span(
    name: &str,
    r: &gazeline_session::StreamReport,
    first: Option<f64>,
    last: Option<f64>,
) -> Result<(f64, f64)> {
    match (first, last) {
        (Some(a), Some(b)) => Ok((a, b)),
        _ => Err(Error::invalid(
            &r.file,
            format!(
                "no usable {name} samples ({} records, all dropped{}); nothing to synchronize: fix or replace this file",
                r.records,
                r.warnings
                    .first()
                    .map(|w| format!(", first: {w}"))
                    .unwrap_or_default()
            ),
        )),
    }
}

/// The time range that camera, robot and gripper all cover: the episode's. An empty or
/// implausibly long overlap is a clock problem, reported with every stream's span.
pub(super) fn overlap(session: &Session) -> Result<Spans> {
    let cam = &session.camera.frames;
    let robot = &session.robot.samples;
    let gripper = &session.gripper.samples;
    let dir = &session.dir;
    let (c0, c1) = stream_span(
        "camera",
        &session.camera.report,
        cam.first().map(|f| f.t_session_s),
        cam.last().map(|f| f.t_session_s),
    )?;
    let (r0, r1) = stream_span(
        "robot",
        &session.robot.report,
        robot.first().map(|s| s.t_session_s),
        robot.last().map(|s| s.t_session_s),
    )?;
    let (g0, g1) = stream_span(
        "gripper",
        &session.gripper.report,
        gripper.first().map(|s| s.t_session_s),
        gripper.last().map(|s| s.t_session_s),
    )?;
    let t_start = c0.max(r0).max(g0);
    let t_end = c1.min(r1).min(g1);
    if t_end <= t_start {
        return Err(Error::invalid(
            dir,
            format!(
                "the streams do not overlap in session time (camera {c0:.3}..{c1:.3} s, robot \
                 {r0:.3}..{r1:.3} s, gripper {g0:.3}..{g1:.3} s); check the clock offsets in session.toml"
            ),
        ));
    }

    // A grid over days of "overlap" is a wrong clock or timestamp, not a recording; without
    // this bound a bad timestamp would make a loop of billions of ticks.
    const MAX_EPISODE_S: f64 = 24.0 * 3600.0;
    if t_end - t_start > MAX_EPISODE_S {
        return Err(Error::invalid(
            dir,
            format!(
                "the streams overlap for {:.0} s (camera {c0:.3}..{c1:.3} s, robot {r0:.3}..{r1:.3} s, gripper {g0:.3}..{g1:.3} s), more than 24 h: a timestamp or a clock offset in session.toml is wrong",
                t_end - t_start
            ),
        ));
    }
    Ok(Spans {
        start: t_start,
        end: t_end,
    })
}
