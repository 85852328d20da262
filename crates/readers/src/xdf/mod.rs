//! Lab Streaming Layer recordings (XDF, as LabRecorder writes them): every stream of a
//! recording in one file, each with the clock-offset measurements that put it on the
//! recorder's clock.
//!
//! The file is `XDF:` then chunks: a length-prefixed tag and content. Tag 1 is the file
//! header (XML), 2 a stream header (stream id, XML `<info>`: name, type, channel count and
//! format, nominal rate, `desc` with the channel labels), 3 samples, 4 a clock offset
//! (collection time, offset value), 5 a boundary marker to resync after damage, 6 a stream
//! footer (XML: `sample_count`, ...). [`read`] parses all of it; [`XdfStream::synchronized`]
//! maps a stream's time stamps onto the recorder's clock as pyxdf's `load_xdf` does by default
//! (a robust Huber line through the offsets, per clock segment, clock resets detected), without
//! its dejittering: gazeline keeps each sample's own time.
//!
//! A session names an XDF file as the source of its gaze ([`read_gaze`]), robot
//! ([`read_robot`]) or camera frame times ([`read_camera_times`]), each by the stream's name or
//! type. After synchronization all streams of one file share the recorder's clock, so their
//! `clock` maps in `session.toml` are the same.

mod chunks;
mod clock_sync;
mod streams;

use std::path::{Path, PathBuf};

use gazeline_base::error::{IoContext, Result};

pub use chunks::parse;
pub use clock_sync::{ClockSegment, Synchronized};
pub use streams::{
    find_stream, read_camera_times, read_gaze, read_robot, required_selector, FrameTime,
};

/// The first four bytes of every XDF file.
pub const XDF_MAGIC: &[u8] = b"XDF:";
/// The 16 bytes of a boundary chunk (the XDF specification's UUID).
pub const BOUNDARY_UUID: [u8; 16] = [
    0x43, 0xA5, 0x46, 0xDC, 0xCB, 0xF5, 0x41, 0x0F, 0xB3, 0x0E, 0xD5, 0x46, 0x73, 0x83, 0xCB, 0xE4,
];

/// The value type of a stream's channels (`channel_format`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ChannelFormat {
    Int8,
    Int16,
    Int32,
    Int64,
    Float32,
    Double64,
    String,
}

impl ChannelFormat {
    fn parse(s: &str) -> Option<ChannelFormat> {
        Some(match s {
            "int8" => ChannelFormat::Int8,
            "int16" => ChannelFormat::Int16,
            "int32" => ChannelFormat::Int32,
            "int64" => ChannelFormat::Int64,
            "float32" => ChannelFormat::Float32,
            "double64" => ChannelFormat::Double64,
            "string" => ChannelFormat::String,
            _ => return None,
        })
    }

    /// The name XDF headers use.
    pub fn as_str(self) -> &'static str {
        match self {
            ChannelFormat::Int8 => "int8",
            ChannelFormat::Int16 => "int16",
            ChannelFormat::Int32 => "int32",
            ChannelFormat::Int64 => "int64",
            ChannelFormat::Float32 => "float32",
            ChannelFormat::Double64 => "double64",
            ChannelFormat::String => "string",
        }
    }

    /// Bytes of one value (0 for strings, which carry their own length).
    fn size(self) -> usize {
        match self {
            ChannelFormat::Int8 => 1,
            ChannelFormat::Int16 => 2,
            ChannelFormat::Int32 | ChannelFormat::Float32 => 4,
            ChannelFormat::Int64 | ChannelFormat::Double64 => 8,
            ChannelFormat::String => 0,
        }
    }
}

/// What a stream header says about its stream.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct StreamInfo {
    pub name: String,
    /// LSL's content type (`Gaze`, `EEG`, `Markers`, ...).
    #[serde(rename = "type")]
    pub kind: String,
    pub channel_count: usize,
    /// Samples per second; 0 for an irregular stream.
    pub nominal_srate: f64,
    pub channel_format: ChannelFormat,
    pub source_id: String,
    /// `desc/channels/channel/label`, one per channel when the header has them.
    pub labels: Vec<String>,
    /// `desc/channels/channel/unit`, beside `labels`.
    pub units: Vec<String>,
}

/// A stream's values, one row of `channel_count` per sample.
#[derive(Debug, Clone, PartialEq)]
pub enum Values {
    /// Row-major; integers are widened to f64 (exact up to 2^53).
    Numeric(Vec<f64>),
    Strings(Vec<Vec<String>>),
}

/// One clock-offset measurement: at `time_s` (stream clock), recorder clock = stream clock +
/// `value_s`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct ClockOffset {
    pub time_s: f64,
    pub value_s: f64,
}

/// One stream of the file as recorded (time stamps on the stream's own clock).
#[derive(Debug, Clone, PartialEq)]
pub struct XdfStream {
    pub id: u32,
    pub info: StreamInfo,
    /// Per sample, on the sending machine's LSL clock (deduced stamps filled in).
    pub time_s: Vec<f64>,
    pub values: Values,
    pub clock_offsets: Vec<ClockOffset>,
    /// `sample_count` of the stream footer, when there is one.
    pub footer_sample_count: Option<u64>,
    /// Samples in chunks that could not be read (their count is known from the chunk), with a
    /// message for the first few.
    pub unreadable_samples: u64,
    pub problems: Vec<String>,
}

/// A whole XDF file.
#[derive(Debug, Clone, PartialEq)]
pub struct XdfFile {
    pub path: PathBuf,
    /// The file header's XML.
    pub header: Option<String>,
    /// In the order of their stream headers.
    pub streams: Vec<XdfStream>,
    /// Damage found outside any one stream (bytes skipped to a boundary, unknown chunks).
    pub problems: Vec<String>,
}

/// Read and parse an XDF file.
pub fn read(path: &Path) -> Result<XdfFile> {
    let bytes = std::fs::read(path).at(path)?;
    parse(&bytes, path)
}

impl XdfStream {
    /// Number of samples read.
    pub fn len(&self) -> usize {
        self.time_s.len()
    }

    pub fn is_empty(&self) -> bool {
        self.time_s.is_empty()
    }

    /// Sample `k`'s numeric values (empty for a string stream).
    pub fn row(&self, k: usize) -> &[f64] {
        match &self.values {
            Values::Numeric(v) => {
                let n = self.info.channel_count;
                &v[k * n..(k + 1) * n]
            }
            Values::Strings(_) => &[],
        }
    }

    /// The time stamps on the recorder's clock, as pyxdf's `load_xdf` gives them by default
    /// (clock offsets fitted per clock segment, resets detected; no dejittering).
    pub fn synchronized(&self) -> Synchronized {
        clock_sync::synchronize(self)
    }
}

/// A summary of each stream for `inspect`: what it is, how many samples, its clock.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct StreamSummary {
    pub id: u32,
    #[serde(flatten)]
    pub info: StreamInfo,
    pub samples: usize,
    pub unreadable_samples: u64,
    pub footer_sample_count: Option<u64>,
    pub clock_offsets: usize,
    /// First and last time stamp on the recorder's clock.
    pub first_time_s: Option<f64>,
    pub last_time_s: Option<f64>,
    /// Samples per second over the synchronized stamps (regular streams with 2+ samples).
    pub effective_srate: Option<f64>,
    pub clock_segments: Vec<SegmentSummary>,
    pub dropped_extra: usize,
}

/// One clock segment of a stream: its mapping and its first and last time on the recorder's
/// clock.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct SegmentSummary {
    #[serde(flatten)]
    pub segment: ClockSegment,
    pub first_time_s: f64,
    pub last_time_s: f64,
}

impl XdfFile {
    pub fn summaries(&self) -> Vec<StreamSummary> {
        self.streams
            .iter()
            .map(|s| {
                let sync = s.synchronized();
                let t = &sync.time_s;
                let segments: Vec<SegmentSummary> = sync
                    .segments
                    .iter()
                    .map(|&segment| SegmentSummary {
                        segment,
                        first_time_s: t[segment.samples.0],
                        last_time_s: t[segment.samples.1],
                    })
                    .collect();
                // Over each clock segment, as pyxdf counts it: a reset's gap is not a pause.
                let (gaps, span) = segments.iter().fold((0usize, 0.0), |(n, d), g| {
                    (
                        n + g.segment.samples.1 - g.segment.samples.0,
                        d + g.last_time_s - g.first_time_s,
                    )
                });
                let effective_srate =
                    (s.info.nominal_srate > 0.0 && span > 0.0).then(|| gaps as f64 / span);
                StreamSummary {
                    id: s.id,
                    info: s.info.clone(),
                    samples: t.len(),
                    unreadable_samples: s.unreadable_samples,
                    footer_sample_count: s.footer_sample_count,
                    clock_offsets: s.clock_offsets.len(),
                    first_time_s: t.first().copied(),
                    last_time_s: t.last().copied(),
                    effective_srate,
                    clock_segments: segments,
                    dropped_extra: sync.dropped_extra,
                }
            })
            .collect()
    }
}
