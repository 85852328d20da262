//! The rig recorded through Lab Streaming Layer (`synth --lsl`): the gaze, the robot's RTDE
//! fields and the camera's frame times as three LSL streams in one XDF file, as LabRecorder
//! writes it on the camera PC.
//!
//! Each stream is stamped on its sender's clock: the camera PC's LSL clock (seconds since
//! boot) for the frames, the glasses' recording clock for the gaze, the UR controller's
//! uptime for the robot. LabRecorder runs on the camera PC and measures every stream's clock
//! offset (recorder clock - stream clock) every 5 s with some tens of microseconds of jitter;
//! a reader fits those to put all streams on the recorder's clock. Session time is the
//! recorder's clock plus one offset, written into `session.toml` for all three streams.
//!
//! The writer ([`XdfWriter`]) is general: chunks as the XDF specification lays them out
//! (file header, stream headers, samples interleaved in recording order, clock offsets,
//! boundary chunks every 10 s, stream footers), time stamps left out where a sample falls
//! exactly one nominal period after the previous one (as liblsl does).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use gazeline_base::clock::ClockMap;
use gazeline_base::error::Result;
use gazeline_base::fsutil::write_bytes_atomic;
use gazeline_base::rng::Rng;
use gazeline_session::config::{CameraFormat, GazeConfig, GazeFormat, RobotFormat, SessionConfig};

use crate::formats::{rtde_header, RtdeRow};
use crate::plan::SessionPlan;

/// Where the recording goes in the session folder.
pub const XDF_FILE: &str = "lsl/recording.xdf";
/// The stream names a session's `session.toml` selects.
pub const GAZE_STREAM: &str = "tobii_g3_gaze";
pub const ROBOT_STREAM: &str = "ur5_rtde";
pub const CAMERA_STREAM: &str = "camera_frames";

/// XDF's boundary chunk UUID.
const BOUNDARY: [u8; 16] = [
    0x43, 0xA5, 0x46, 0xDC, 0xCB, 0xF5, 0x41, 0x0F, 0xB3, 0x0E, 0xD5, 0x46, 0x73, 0x83, 0xCB, 0xE4,
];
/// LabRecorder's clock-offset interval and its boundary-chunk interval (s).
const OFFSET_PERIOD_S: f64 = 5.0;
const BOUNDARY_PERIOD_S: f64 = 10.0;
/// Samples are written in chunks of this much recording time.
const CHUNK_S: f64 = 0.5;
/// SD of a clock-offset measurement (s): a LAN round trip.
const OFFSET_JITTER_S: f64 = 20e-6;

/// One numeric (double64) stream to write.
#[derive(Debug, Clone, PartialEq)]
pub struct LslStream {
    pub name: String,
    pub kind: String,
    /// 0 = irregular.
    pub nominal_srate: f64,
    pub source_id: String,
    pub hostname: String,
    /// Label and unit of each channel.
    pub channels: Vec<(String, String)>,
    /// Per sample: the stamp on the stream's clock, the stamp on the recorder's clock (for
    /// ordering the chunks), the values.
    pub samples: Vec<(f64, f64, Vec<f64>)>,
    /// (collection time on the stream clock, recorder - stream) measurements.
    pub clock_offsets: Vec<(f64, f64)>,
    /// The footer's `sample_count`; `None`: the number of samples (another value makes the
    /// file of liblsl's extra-sample bug, for testing readers).
    pub footer_sample_count: Option<u64>,
}

/// Build XDF bytes from whole streams.
#[derive(Debug, Default)]
pub struct XdfWriter {
    out: Vec<u8>,
}

fn push_chunk(out: &mut Vec<u8>, tag: u16, content: &[u8]) {
    // The chunk length is a varlen number like the sample counts.
    varlen(out, content.len() as u64 + 2);
    out.extend_from_slice(&tag.to_le_bytes());
    out.extend_from_slice(content);
}

fn varlen(out: &mut Vec<u8>, n: u64) {
    if n <= u8::MAX as u64 {
        out.push(1);
        out.push(n as u8);
    } else if n <= u32::MAX as u64 {
        out.push(4);
        out.extend_from_slice(&(n as u32).to_le_bytes());
    } else {
        out.push(8);
        out.extend_from_slice(&n.to_le_bytes());
    }
}

fn xml_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

impl XdfWriter {
    /// The whole file: `datetime` goes into the file header.
    pub fn write(streams: &[LslStream], datetime: &str) -> Vec<u8> {
        let mut w = XdfWriter::default();
        w.out.extend_from_slice(b"XDF:");
        let header = format!(
            "<?xml version=\"1.0\"?><info><version>1.0</version><datetime>{}</datetime></info>",
            xml_escape(datetime)
        );
        push_chunk(&mut w.out, 1, header.as_bytes());
        for (id, s) in streams.iter().enumerate() {
            w.stream_header(id as u32 + 1, s);
        }
        w.body(streams);
        for (id, s) in streams.iter().enumerate() {
            w.stream_footer(id as u32 + 1, s);
        }
        w.out
    }

    fn stream_header(&mut self, id: u32, s: &LslStream) {
        let mut xml = String::from("<?xml version=\"1.0\"?><info>");
        let _ = write!(
            xml,
            "<name>{}</name><type>{}</type><channel_count>{}</channel_count><nominal_srate>{}</nominal_srate><channel_format>double64</channel_format><source_id>{}</source_id><version>1.1</version><created_at>{}</created_at><uid>gazeline-synth-{id}</uid><session_id>default</session_id><hostname>{}</hostname><desc><channels>",
            xml_escape(&s.name),
            xml_escape(&s.kind),
            s.channels.len(),
            s.nominal_srate,
            xml_escape(&s.source_id),
            s.samples.first().map_or(0.0, |x| x.0),
            xml_escape(&s.hostname),
        );
        for (label, unit) in &s.channels {
            let _ = write!(
                xml,
                "<channel><label>{}</label><unit>{}</unit></channel>",
                xml_escape(label),
                xml_escape(unit)
            );
        }
        xml.push_str("</channels></desc></info>");
        let mut c = id.to_le_bytes().to_vec();
        c.extend_from_slice(xml.as_bytes());
        push_chunk(&mut self.out, 2, &c);
    }

    /// Samples and clock offsets in recording order, in chunks of [`CHUNK_S`], with a
    /// boundary chunk every [`BOUNDARY_PERIOD_S`].
    fn body(&mut self, streams: &[LslStream]) {
        let t_of = |s: &LslStream| s.samples.first().map(|x| x.1);
        let Some(t0) = streams.iter().filter_map(t_of).reduce(f64::min) else {
            return;
        };
        let end = streams
            .iter()
            .filter_map(|s| s.samples.last().map(|x| x.1))
            .fold(t0, f64::max);
        let mut next_sample = vec![0usize; streams.len()];
        let mut next_offset = vec![0usize; streams.len()];
        let mut last_stamp = vec![f64::NAN; streams.len()];
        let mut next_boundary = t0 + BOUNDARY_PERIOD_S;
        let mut bucket_end = t0 + CHUNK_S;
        loop {
            for (k, s) in streams.iter().enumerate() {
                let from = next_sample[k];
                let mut to = from;
                while to < s.samples.len() && s.samples[to].1 < bucket_end {
                    to += 1;
                }
                if to > from {
                    self.samples(k as u32 + 1, s, &s.samples[from..to], &mut last_stamp[k]);
                    next_sample[k] = to;
                }
                // An offset is measured on the stream clock; it is due once the stream's
                // samples have reached its collection time.
                let reached = s.samples[..next_sample[k]].last().map(|x| x.0);
                while next_offset[k] < s.clock_offsets.len()
                    && reached.is_some_and(|r| s.clock_offsets[next_offset[k]].0 <= r)
                {
                    self.clock_offset(k as u32 + 1, s.clock_offsets[next_offset[k]]);
                    next_offset[k] += 1;
                }
            }
            if bucket_end >= next_boundary {
                push_chunk(&mut self.out, 5, &BOUNDARY);
                next_boundary += BOUNDARY_PERIOD_S;
            }
            if bucket_end > end {
                break;
            }
            bucket_end += CHUNK_S;
        }
        // Offsets measured after the last sample.
        for (k, s) in streams.iter().enumerate() {
            for &offset in &s.clock_offsets[next_offset[k]..] {
                self.clock_offset(k as u32 + 1, offset);
            }
        }
    }

    /// One ClockOffset chunk: stream id, collection time, offset value.
    fn clock_offset(&mut self, id: u32, (time, value): (f64, f64)) {
        let mut c = id.to_le_bytes().to_vec();
        c.extend_from_slice(&time.to_le_bytes());
        c.extend_from_slice(&value.to_le_bytes());
        push_chunk(&mut self.out, 4, &c);
    }

    fn samples(
        &mut self,
        id: u32,
        s: &LslStream,
        samples: &[(f64, f64, Vec<f64>)],
        last: &mut f64,
    ) {
        let tdiff = if s.nominal_srate > 0.0 {
            1.0 / s.nominal_srate
        } else {
            0.0
        };
        let mut c = id.to_le_bytes().to_vec();
        varlen(&mut c, samples.len() as u64);
        for (stamp, _, values) in samples {
            // liblsl leaves out a stamp that a reader deduces exactly.
            if s.nominal_srate > 0.0 && *last + tdiff == *stamp {
                c.push(0);
            } else {
                c.push(8);
                c.extend_from_slice(&stamp.to_le_bytes());
            }
            *last = *stamp;
            for v in values {
                c.extend_from_slice(&v.to_le_bytes());
            }
        }
        push_chunk(&mut self.out, 3, &c);
    }

    fn stream_footer(&mut self, id: u32, s: &LslStream) {
        let mut xml = String::from("<?xml version=\"1.0\"?><info>");
        let (first, last) = (
            s.samples.first().map_or(0.0, |x| x.0),
            s.samples.last().map_or(0.0, |x| x.0),
        );
        let _ = write!(
            xml,
            "<first_timestamp>{first}</first_timestamp><last_timestamp>{last}</last_timestamp><sample_count>{}</sample_count><clock_offsets>",
            s.footer_sample_count.unwrap_or(s.samples.len() as u64)
        );
        for (time, value) in &s.clock_offsets {
            let _ = write!(
                xml,
                "<offset><time>{time}</time><value>{value}</value></offset>"
            );
        }
        xml.push_str("</clock_offsets></info>");
        let mut c = id.to_le_bytes().to_vec();
        c.extend_from_slice(xml.as_bytes());
        push_chunk(&mut self.out, 6, &c);
    }
}

/// The recorder's clock: the camera PC's LSL clock, seconds since it booted.
struct Recorder {
    /// Unix time of the camera PC's boot (s).
    boot_unix_s: f64,
    /// session = recorder + this.
    offset_s: f64,
}

impl Recorder {
    fn of(plan: &SessionPlan, rng: &mut Rng) -> Recorder {
        let first_unix = -plan.camera_clock().offset_s;
        // Booted hours before the session, on a whole second.
        let boot_unix_s = (first_unix - rng.uniform(3_600.0, 200_000.0)).floor();
        Recorder {
            boot_unix_s,
            offset_s: plan.camera_clock().offset_s + boot_unix_s,
        }
    }
    fn of_session(&self, t_session_s: f64) -> f64 {
        t_session_s - self.offset_s
    }
}

/// Offsets every [`OFFSET_PERIOD_S`] over a stream's span (stream clock `t0..t1`), recorder -
/// stream at each, with jitter.
fn offsets(t0: f64, t1: f64, recorder_of: impl Fn(f64) -> f64, rng: &mut Rng) -> Vec<(f64, f64)> {
    let mut out = Vec::new();
    let mut t = t0 - rng.uniform(0.0, OFFSET_PERIOD_S);
    while t <= t1 + OFFSET_PERIOD_S {
        out.push((t, recorder_of(t) - t + rng.normal() * OFFSET_JITTER_S));
        t += OFFSET_PERIOD_S;
    }
    out
}

/// The three streams of a session and the session time of the recorder's clock.
pub fn streams(plan: &SessionPlan, rows: &[RtdeRow]) -> (Vec<LslStream>, ClockMap) {
    let mut rng = Rng::stream(plan.session_seed(), "lsl_clocks");
    let rec = Recorder::of(plan, &mut rng);
    let gaze_clock = plan.gaze_clock();
    let robot_clock = plan.robot_clock();

    // Frames: stamped on the recorder's own clock when the left image arrived.
    let frames: Vec<(f64, f64, Vec<f64>)> = plan
        .frames()
        .iter()
        .map(|f| {
            let r = f.t_left_host_us as f64 / 1e6 - rec.boot_unix_s;
            (r, r, vec![f.frame_index as f64])
        })
        .collect();
    let span = |s: &[(f64, f64, Vec<f64>)]| {
        (
            s.first().map_or(0.0, |x| x.0),
            s.last().map_or(0.0, |x| x.0),
        )
    };
    let (a, b) = span(&frames);
    let camera_offsets = offsets(a, b, |t| t, &mut rng);

    let gaze: Vec<(f64, f64, Vec<f64>)> = plan
        .gaze_records()
        .iter()
        .map(|g| {
            let t = g.t_device_us as f64 / 1e6;
            let xy = g.data.map_or([f64::NAN; 2], |d| d.gaze2d);
            (
                t,
                rec.of_session(gaze_clock.session_from_device(t)),
                xy.to_vec(),
            )
        })
        .collect();
    let (a, b) = span(&gaze);
    let gaze_offsets = offsets(
        a,
        b,
        |t| rec.of_session(gaze_clock.session_from_device(t)),
        &mut rng,
    );

    let labels = rtde_header();
    let robot: Vec<(f64, f64, Vec<f64>)> = rows
        .iter()
        .map(|r| {
            let mut v = Vec::with_capacity(labels.len() - 1);
            v.extend_from_slice(&r.tcp_pose);
            v.extend_from_slice(&r.tcp_speed);
            v.push(r.gripper_raw as f64);
            v.push(r.speed_scaling);
            v.push(r.runtime_state as f64);
            (
                r.timestamp,
                rec.of_session(robot_clock.session_from_device(r.timestamp)),
                v,
            )
        })
        .collect();
    let (a, b) = span(&robot);
    let robot_offsets = offsets(
        a,
        b,
        |t| rec.of_session(robot_clock.session_from_device(t)),
        &mut rng,
    );
    let unit = |l: &str| {
        if l.starts_with("actual_TCP_pose_") {
            if l.ends_with(['0', '1', '2']) {
                "m"
            } else {
                "rad"
            }
        } else {
            ""
        }
    };
    let streams = vec![
        LslStream {
            name: CAMERA_STREAM.into(),
            kind: "VideoFrames".into(),
            nominal_srate: 0.0,
            source_id: "camera-pc_frames".into(),
            hostname: "camera-pc".into(),
            channels: vec![("frame_index".into(), "".into())],
            samples: frames,
            clock_offsets: camera_offsets,
            footer_sample_count: None,
        },
        LslStream {
            name: GAZE_STREAM.into(),
            kind: "Gaze".into(),
            nominal_srate: crate::plan::GAZE_HZ,
            source_id: "g3_gaze".into(),
            hostname: "glasses-relay".into(),
            channels: vec![
                ("x".into(), "normalized".into()),
                ("y".into(), "normalized".into()),
            ],
            samples: gaze,
            clock_offsets: gaze_offsets,
            footer_sample_count: None,
        },
        LslStream {
            name: ROBOT_STREAM.into(),
            kind: "Robot".into(),
            nominal_srate: crate::plan::ROBOT_HZ,
            source_id: "ur5_rtde".into(),
            hostname: "robot-pc".into(),
            channels: labels[1..]
                .iter()
                .map(|l| (l.clone(), unit(l).to_string()))
                .collect(),
            samples: robot,
            clock_offsets: robot_offsets,
            footer_sample_count: None,
        },
    ];
    (
        streams,
        ClockMap {
            offset_s: rec.offset_s,
            drift_ppm: 0.0,
        },
    )
}

/// Write the recording into the session folder and point `config` at it.
pub fn write(
    plan: &SessionPlan,
    rows: &[RtdeRow],
    dir: &Path,
    config: &mut SessionConfig,
) -> Result<()> {
    let (streams, clock) = streams(plan, rows);
    let datetime = format!("unix {}", (-plan.camera_clock().offset_s).floor() as i64);
    let bytes = XdfWriter::write(&streams, &datetime);
    let path = dir.join(XDF_FILE);
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).map_err(|e| gazeline_base::error::Error::io(parent, e))?;
    }
    write_bytes_atomic(&path, &bytes)?;
    let file = PathBuf::from(XDF_FILE);
    let cam = &mut config.camera;
    cam.format = CameraFormat::ImageFolder;
    cam.timestamps = Some(file.clone());
    cam.timestamps_stream = Some(CAMERA_STREAM.into());
    cam.clock = clock;
    config.gaze = GazeConfig {
        format: GazeFormat::Xdf,
        file: file.clone(),
        clock,
        stream: Some(GAZE_STREAM.into()),
        ..config.gaze.clone()
    };
    let robot = &mut config.robot;
    robot.format = RobotFormat::Xdf;
    robot.file = file;
    robot.stream = Some(ROBOT_STREAM.into());
    robot.clock = clock;
    Ok(())
}
