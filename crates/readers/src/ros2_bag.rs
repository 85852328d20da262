//! ROS 2 bags with the MCAP storage (`rosbag2_storage_mcap`): one `.mcap` file, or a bag
//! folder whose `metadata.yaml` lists its (split) files. Messages are CDR; they are decoded by
//! schema *name* (`pkg/msg/Type` or the old `pkg/Type`), so schemas with empty data, several
//! schema records for one type and files without a summary section all read alike.
//!
//! A stream's record number (the "line" of its warnings) is the message's 1-based number on
//! its topic, over all files of the bag in order.
//!
//! Camera frames are written as image files into a scratch folder so that the rest of the
//! pipeline reads them like an image-folder session: `CompressedImage` bytes as they are,
//! `Image` (`rgb8`, `bgr8`, `mono8`, `rgba8`, `bgra8`) as PNG.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use mcap::records::Record;

use gazeline_base::clock::ClockMap;
use gazeline_base::error::{Error, IoContext, Result};
use gazeline_base::geometry::Quat;
use gazeline_base::kinematics::ur5_forward_kinematics;
use gazeline_formats::cdr::{CdrError, CdrReader};
use gazeline_formats::mcap::records::for_each_record;
use gazeline_formats::ros2::msgs::{CompressedImage, JointState, PointStamped, PoseStamped};
use gazeline_formats::ros2::RosMessage;
use gazeline_session::config::BagStamp;
use gazeline_session::{
    CameraFrame, CameraStream, DropReason, GazePoint, GazeSample, GazeStream, GripperSample,
    GripperStream, ImageEncoding, RobotSample, RobotStream, RobotTime, StreamReport, TcpFrom,
};

/// The UR ROS driver's joint names in kinematic order (it publishes them in another order).
pub use gazeline_formats::mcap::UR_JOINT_NAMES;
/// The default joint-state topic.
pub const DEFAULT_JOINT_TOPIC: &str = "/joint_states";

/// The `.mcap` files of a bag, in order: the file itself, or the `relative_file_paths` of a
/// bag folder's `metadata.yaml` (every `*.mcap` in name order when it has none).
pub fn bag_files(path: &Path) -> Result<Vec<PathBuf>> {
    if path.is_file() {
        return Ok(vec![path.to_path_buf()]);
    }
    if !path.is_dir() {
        return Err(Error::invalid(
            path,
            "missing file: expected a ROS 2 bag here (a .mcap file or a rosbag2 folder with metadata.yaml)",
        ));
    }
    let meta = path.join("metadata.yaml");
    let mut files = Vec::new();
    if meta.is_file() {
        let text = std::fs::read_to_string(&meta).at(&meta)?;
        files = relative_file_paths(&text)
            .into_iter()
            .map(|f| path.join(f))
            .collect();
    }
    if files.is_empty() {
        let mut found: Vec<PathBuf> = std::fs::read_dir(path)
            .at(path)?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
            .collect();
        found.sort();
        files = found;
    }
    if files.is_empty() {
        return Err(Error::invalid(
            path,
            "a bag folder without .mcap files: expected metadata.yaml and <bag>_0.mcap (rosbag2 with the MCAP storage)",
        ));
    }
    for f in &files {
        if !f.is_file() {
            return Err(Error::invalid(
                f,
                "missing file: metadata.yaml lists it in relative_file_paths",
            ));
        }
    }
    Ok(files)
}

/// The items of `relative_file_paths:` in rosbag2's `metadata.yaml` (block list `- x_0.mcap`
/// or flow list `[x_0.mcap, x_1.mcap]`). A full YAML parser is not needed for this one key.
fn relative_file_paths(text: &str) -> Vec<String> {
    let clean = |s: &str| s.trim().trim_matches(['"', '\'']).to_string();
    let mut lines = text.lines();
    while let Some(line) = lines.next() {
        let Some(rest) = line.trim_start().strip_prefix("relative_file_paths:") else {
            continue;
        };
        let rest = rest.trim();
        if let Some(inner) = rest.strip_prefix('[') {
            let inner = inner.trim_end_matches(']');
            return inner
                .split(',')
                .map(clean)
                .filter(|s| !s.is_empty())
                .collect();
        }
        let mut out = Vec::new();
        for item in lines.by_ref() {
            match item.trim_start().strip_prefix("- ") {
                Some(v) => out.push(clean(v)),
                None if item.trim().is_empty() => continue,
                None => break,
            }
        }
        return out;
    }
    Vec::new()
}

/// One message of a wanted topic.
struct BagMessage<'a> {
    topic: &'a str,
    schema_name: &'a str,
    /// 1-based number of the message on its topic.
    number: u64,
    log_time_ns: u64,
    data: &'a [u8],
}

/// A bag's topics with their types and message counts (for errors and `inspect`).
pub fn bag_topics(files: &[PathBuf]) -> Result<BTreeMap<String, (String, u64)>> {
    let mut topics: BTreeMap<String, (String, u64)> = BTreeMap::new();
    for f in files {
        for c in gazeline_formats::mcap::records::summarize(f)?.channels {
            let e = topics.entry(c.topic).or_insert((c.schema_name, 0));
            e.1 += c.message_count;
        }
    }
    Ok(topics)
}

/// Stream the messages of `wanted` topics through `visit`, file after file. A wanted topic
/// that no file has is an error listing the topics the bag does have.
fn for_each_message(
    bag: &Path,
    files: &[PathBuf],
    wanted: &[(&str, &str)],
    mut visit: impl FnMut(&BagMessage<'_>),
) -> Result<()> {
    let topics = bag_topics(files)?;
    let missing: Vec<String> = wanted
        .iter()
        .filter(|(t, _)| !topics.contains_key(*t))
        .map(|(t, key)| format!("{t} ({key})"))
        .collect();
    if !missing.is_empty() {
        let have: Vec<String> = topics
            .iter()
            .map(|(t, (ty, n))| {
                let ty = if ty.is_empty() { "no schema" } else { ty };
                format!("{t} ({ty}, {n} messages)")
            })
            .collect();
        return Err(Error::invalid(
            bag,
            format!(
                "the bag has no topic {}; it has {}",
                missing.join(", "),
                if have.is_empty() {
                    "no topics".to_string()
                } else {
                    have.join(", ")
                }
            ),
        ));
    }
    let mut numbers: BTreeMap<String, u64> = BTreeMap::new();
    for file in files {
        // Ids are per file.
        let mut schemas: BTreeMap<u16, String> = BTreeMap::new();
        let mut channels: BTreeMap<u16, (String, u16)> = BTreeMap::new();
        for_each_record(file, |record| {
            match record {
                Record::Schema { header, .. } => {
                    schemas.insert(header.id, header.name);
                }
                Record::Channel(c) => {
                    channels.insert(c.id, (c.topic, c.schema_id));
                }
                Record::Message { header, data } => {
                    let Some((topic, schema_id)) = channels.get(&header.channel_id) else {
                        return Err(Error::invalid(
                            file,
                            format!(
                                "message {} refers to channel {}, which no channel record defines",
                                header.sequence, header.channel_id
                            ),
                        ));
                    };
                    if wanted.iter().any(|(t, _)| t == topic) {
                        let n = numbers.entry(topic.clone()).or_insert(0);
                        *n += 1;
                        visit(&BagMessage {
                            topic,
                            schema_name: schemas.get(schema_id).map_or("", |s| s.as_str()),
                            number: *n,
                            log_time_ns: header.log_time,
                            data: &data,
                        });
                    }
                }
                _ => {}
            }
            Ok(())
        })?;
    }
    Ok(())
}

/// `pkg/msg/Type` and `pkg/Type` are one type.
fn is_type(schema_name: &str, type_name: &str) -> bool {
    schema_name.replace("/msg/", "/") == type_name.replace("/msg/", "/")
}

fn decode<T: RosMessage>(m: &BagMessage<'_>) -> std::result::Result<T, String> {
    if !is_type(m.schema_name, T::TYPE_NAME) {
        return Err(format!(
            "message on {} is {:?}, expected {}",
            m.topic,
            m.schema_name,
            T::TYPE_NAME
        ));
    }
    T::decode(m.data).map_err(|e| format!("{} message does not decode: {e}", T::TYPE_NAME))
}

/// The device time of a message in seconds: `log_time`, or the header stamp.
fn stamp_s(
    m: &BagMessage<'_>,
    stamp: BagStamp,
    header: &gazeline_formats::ros2::msgs::Header,
) -> f64 {
    match stamp {
        BagStamp::LogTime => m.log_time_ns as f64 * 1e-9,
        BagStamp::HeaderStamp => header.stamp.sec as f64 + header.stamp.nanosec as f64 * 1e-9,
    }
}

/// Keep `t` only when it increases, with the shared rule and messages.
fn increasing(report: &mut StreamReport, number: u64, t: f64, prev: Option<(f64, u64)>) -> bool {
    !super::drop_unless_increasing(report, number, t, prev)
}

// ------------------------------------------------------------------------- camera

/// A decoded image message: its stamp and the bytes of an image file.
struct ImageFile {
    t: f64,
    number: u64,
    bytes: Vec<u8>,
    encoding: ImageEncoding,
}

/// `sensor_msgs/msg/Image` (header, height, width, encoding, is_bigendian, step, data) to PNG.
fn image_to_png(
    payload: &[u8],
) -> std::result::Result<(gazeline_formats::ros2::msgs::Header, Vec<u8>), String> {
    let bad = |e: CdrError| format!("Image message does not decode: {e}");
    let mut r = CdrReader::new(payload).map_err(bad)?;
    let header = gazeline_formats::ros2::msgs::Header::read_fields(&mut r).map_err(bad)?;
    let h = r.read_u32().map_err(bad)?;
    let w = r.read_u32().map_err(bad)?;
    let encoding = r.read_string().map_err(bad)?;
    let _big_endian = r.read_u8().map_err(bad)?;
    let step = r.read_u32().map_err(bad)?;
    let data = r.read_bytes().map_err(bad)?;
    let channels: usize = match encoding.as_str() {
        "mono8" => 1,
        "rgb8" | "bgr8" => 3,
        "rgba8" | "bgra8" => 4,
        other => {
            return Err(format!(
                "Image encoding {other:?} is not supported (rgb8, bgr8, rgba8, bgra8, mono8)"
            ))
        }
    };
    let (w, h, step) = (w as usize, h as usize, step as usize);
    if step < w * channels || data.len() < step * h {
        return Err(format!(
            "Image {w}x{h} {encoding}: {} data bytes for step {step}, expected {}",
            data.len(),
            step * h
        ));
    }
    // Rows may be padded to `step`; PNG wants them packed, and RGB order.
    let mut rgb = Vec::with_capacity(w * h * 3.min(channels));
    for row in data.chunks(step).take(h) {
        for px in row[..w * channels].chunks(channels) {
            match encoding.as_str() {
                "mono8" => rgb.push(px[0]),
                "rgb8" | "rgba8" => rgb.extend_from_slice(&px[..3]),
                _ => rgb.extend_from_slice(&[px[2], px[1], px[0]]),
            }
        }
    }
    let color = if channels == 1 {
        image::ExtendedColorType::L8
    } else {
        image::ExtendedColorType::Rgb8
    };
    let mut png = Vec::new();
    image::ImageEncoder::write_image(
        image::codecs::png::PngEncoder::new(&mut png),
        &rgb,
        w as u32,
        h as u32,
        color,
    )
    .map_err(|e| format!("PNG encoding failed: {e}"))?;
    Ok((header, png))
}

fn image_file(m: &BagMessage<'_>, stamp: BagStamp) -> std::result::Result<ImageFile, String> {
    if is_type(m.schema_name, CompressedImage::TYPE_NAME) {
        let msg: CompressedImage = decode(m)?;
        let encoding = ImageEncoding::sniff(&msg.data).ok_or_else(|| {
            format!(
                "CompressedImage format {:?}: the data is not JPEG or PNG",
                msg.format
            )
        })?;
        return Ok(ImageFile {
            t: stamp_s(m, stamp, &msg.header),
            number: m.number,
            bytes: msg.data,
            encoding,
        });
    }
    if is_type(m.schema_name, "sensor_msgs/msg/Image") {
        let (header, bytes) = image_to_png(m.data)?;
        return Ok(ImageFile {
            t: stamp_s(m, stamp, &header),
            number: m.number,
            bytes,
            encoding: ImageEncoding::Png,
        });
    }
    Err(format!(
        "message on {} is {:?}, expected sensor_msgs/msg/CompressedImage or Image",
        m.topic, m.schema_name
    ))
}

/// The camera stream of two image topics. Each left image is paired with the right image
/// nearest in time, within half the left topic's median interval; its frame index is the
/// left message's number - 1. Images go to `scratch/left|right/<index>.jpg|png`.
pub fn read_bag_camera(
    bag: &Path,
    topics: [&str; 2],
    stamp: BagStamp,
    clock: &ClockMap,
    scratch: &Path,
) -> Result<CameraStream> {
    let files = bag_files(bag)?;
    let mut report = StreamReport::new(bag);
    let mut sides: [Vec<ImageFile>; 2] = [Vec::new(), Vec::new()];
    let mut problems: Vec<(u64, DropReason, String)> = Vec::new();
    let wanted = [
        (topics[0], "camera.left_topic"),
        (topics[1], "camera.right_topic"),
    ];
    for_each_message(bag, &files, &wanted, |m| {
        let side = usize::from(m.topic != topics[0]);
        match image_file(m, stamp) {
            Ok(img) => sides[side].push(img),
            Err(e) => problems.push((
                m.number,
                DropReason::UndecodableImage,
                format!("{}: {e}", m.topic),
            )),
        }
    })?;
    // Records: every image message of both topics.
    report.records = (sides[0].len() + sides[1].len() + problems.len()) as u64;
    for (n, reason, msg) in problems {
        report.drop_record(reason, n, msg);
    }
    let [mut left, mut right] = sides;
    // In message order; a repeated or backwards stamp is dropped by the shared rule.
    for side in [&mut left, &mut right] {
        let mut kept: Vec<ImageFile> = Vec::with_capacity(side.len());
        for img in side.drain(..) {
            let prev = kept.last().map(|p| (p.t, p.number));
            if increasing(&mut report, img.number, img.t, prev) {
                kept.push(img);
            }
        }
        *side = kept;
    }
    let mut intervals: Vec<f64> = left.windows(2).map(|w| w[1].t - w[0].t).collect();
    intervals.sort_by(f64::total_cmp);
    let tolerance = intervals
        .get(intervals.len() / 2)
        .map_or(f64::INFINITY, |m| m * 0.5);

    for dir in ["left", "right"] {
        std::fs::create_dir_all(scratch.join(dir)).at(scratch)?;
    }
    let ext = |e: ImageEncoding| match e {
        ImageEncoding::Jpeg => "jpg",
        ImageEncoding::Png => "png",
    };
    let mut frames = Vec::new();
    let mut used_right = vec![false; right.len()];
    for l in &left {
        let i = right.partition_point(|r| r.t < l.t);
        let best = [i.checked_sub(1), (i < right.len()).then_some(i)]
            .into_iter()
            .flatten()
            .filter(|&j| !used_right[j])
            .min_by(|&a, &b| {
                (right[a].t - l.t)
                    .abs()
                    .total_cmp(&(right[b].t - l.t).abs())
            });
        let Some(j) = best.filter(|&j| (right[j].t - l.t).abs() <= tolerance) else {
            report.drop_record(
                DropReason::MissingImage,
                l.number,
                format!(
                    "{}: no image on {} within {:.1} ms of t = {:.6} s",
                    topics[0],
                    topics[1],
                    tolerance * 1e3,
                    l.t
                ),
            );
            continue;
        };
        used_right[j] = true;
        let r = &right[j];
        let index = l.number - 1;
        let left_path = scratch
            .join("left")
            .join(format!("{index}.{}", ext(l.encoding)));
        let right_path = scratch
            .join("right")
            .join(format!("{index}.{}", ext(r.encoding)));
        std::fs::write(&left_path, &l.bytes).at(&left_path)?;
        std::fs::write(&right_path, &r.bytes).at(&right_path)?;
        frames.push(CameraFrame {
            frame_index: index,
            line: l.number,
            t_left_device_s: l.t,
            t_right_device_s: r.t,
            t_session_s: clock.session_from_device(l.t),
            left_path,
            right_path,
        });
    }
    for (j, r) in right.iter().enumerate() {
        if !used_right[j] {
            report.drop_record(
                DropReason::MissingImage,
                r.number,
                format!(
                    "{}: no image on {} pairs with t = {:.6} s",
                    topics[1], topics[0], r.t
                ),
            );
        }
    }
    // A pair is one kept frame made of two records.
    report.kept = frames.len() as u64;
    report.records = report.records.saturating_sub(frames.len() as u64);
    Ok(CameraStream { frames, report })
}

// ------------------------------------------------------------------------- gaze

/// The gaze stream of a `geometry_msgs/msg/PointStamped` topic; x, y are multiplied by
/// `scale` to normalize them (1 / image size for pixels). A NaN coordinate is a lost sample.
pub fn read_bag_gaze(
    bag: &Path,
    topic: &str,
    stamp: BagStamp,
    clock: &ClockMap,
    scale: [f64; 2],
) -> Result<GazeStream> {
    let files = bag_files(bag)?;
    let mut report = StreamReport::new(bag);
    let mut samples: Vec<GazeSample> = Vec::new();
    for_each_message(bag, &files, &[(topic, "gaze.topic")], |m| {
        report.records += 1;
        let msg: PointStamped = match decode(m) {
            Ok(p) => p,
            Err(e) => return report.drop_record(DropReason::Malformed, m.number, e),
        };
        let t = stamp_s(m, stamp, &msg.header);
        let (x, y) = (msg.point.x, msg.point.y);
        let point = (x.is_finite() && y.is_finite()).then_some(GazePoint {
            in_norm: [x * scale[0], y * scale[1]],
            left_eye_seen: true,
            right_eye_seen: true,
        });
        crate::push_gaze_sample(&mut samples, &mut report, m.number, t, clock, point);
    })?;
    Ok(crate::gaze_stream(samples, report))
}

// ------------------------------------------------------------------------- robot

/// Where each wanted joint sits in a `JointState` (by name, never by index).
fn joint_index(names: &[String], wanted: &str) -> Option<usize> {
    names.iter().position(|n| n == wanted).or_else(|| {
        let mut it = names
            .iter()
            .enumerate()
            .filter(|(_, n)| n.ends_with(wanted))
            .map(|(i, _)| i);
        match (it.next(), it.next()) {
            (Some(i), None) => Some(i),
            _ => None,
        }
    })
}

/// The robot stream of a bag: from the `PoseStamped` TCP topic when given (no joints), else
/// from the `JointState` topic with the TCP by UR5 forward kinematics.
pub fn read_bag_robot(
    bag: &Path,
    joint_topic: &str,
    tcp_topic: Option<&str>,
    joint_names: &[String; 6],
    stamp: BagStamp,
    clock: &ClockMap,
) -> Result<RobotStream> {
    let files = bag_files(bag)?;
    let mut report = StreamReport::new(bag);
    let mut samples: Vec<RobotSample> = Vec::new();
    let (topic, key) = match tcp_topic {
        Some(t) => (t, "robot.tcp_topic"),
        None => (joint_topic, "robot.topic"),
    };
    for_each_message(bag, &files, &[(topic, key)], |m| {
        report.records += 1;
        let parsed = if tcp_topic.is_some() {
            decode::<PoseStamped>(m).map(|p| {
                let o = p.pose.orientation;
                let rot = Quat([o.x, o.y, o.z, o.w]);
                let pos = p.pose.position;
                (
                    stamp_s(m, stamp, &p.header),
                    [pos.x, pos.y, pos.z],
                    rot.to_rotvec(),
                    None,
                )
            })
        } else {
            decode::<JointState>(m).and_then(|js| {
                let mut q = [0.0; 6];
                for (v, name) in q.iter_mut().zip(joint_names) {
                    let i = joint_index(&js.name, name).ok_or_else(|| {
                        format!(
                            "JointState has no joint {name:?} (robot.joint_names); it has {:?}",
                            js.name
                        )
                    })?;
                    *v = js.position.get(i).copied().ok_or_else(|| {
                        format!(
                            "JointState has {} names but {} positions",
                            js.name.len(),
                            js.position.len()
                        )
                    })?;
                }
                if !q.iter().all(|v| v.is_finite()) {
                    return Err(format!("joint positions {q:?} are not all finite"));
                }
                let (p, rot) = ur5_forward_kinematics(q);
                Ok((stamp_s(m, stamp, &js.header), p, rot.to_rotvec(), Some(q)))
            })
        };
        let (t, p, r, joints) = match parsed {
            Ok(v) => v,
            Err(e) => return report.drop_record(DropReason::Malformed, m.number, e),
        };
        if !p.iter().chain(&r).all(|v| v.is_finite()) {
            return report.drop_record(DropReason::NonFinite, m.number, "TCP pose is not finite");
        }
        let prev = samples.last().map(|s| (s.t_device_s, s.line));
        if !increasing(&mut report, m.number, t, prev) {
            return;
        }
        samples.push(RobotSample {
            line: m.number,
            t_device_s: t,
            t_session_s: clock.session_from_device(t),
            tcp_in_base_m: p,
            tcp_rotvec_rad: r,
            joints_rad: joints,
            gripper_raw: None,
        });
    })?;
    report.kept = samples.len() as u64;
    Ok(RobotStream {
        samples,
        report,
        columns: Vec::new(),
        time: RobotTime::TimestampColumn,
        tcp: if tcp_topic.is_some() {
            TcpFrom::PoseColumns
        } else {
            TcpFrom::ForwardKinematics
        },
        fk_check: None,
    })
}

/// The gripper stream of a bag: the position of joint `joint` in the `JointState` topic.
pub fn read_bag_gripper(
    bag: &Path,
    joint_topic: &str,
    joint: &str,
    stamp: BagStamp,
    clock: &ClockMap,
) -> Result<GripperStream> {
    let files = bag_files(bag)?;
    let mut report = StreamReport::new(bag);
    let mut samples: Vec<GripperSample> = Vec::new();
    for_each_message(bag, &files, &[(joint_topic, "robot.topic")], |m| {
        report.records += 1;
        let parsed = decode::<JointState>(m).and_then(|js| {
            let raw = joint_index(&js.name, joint)
                .and_then(|i| js.position.get(i).copied())
                .ok_or_else(|| {
                    format!("JointState has no position for gripper joint {joint:?} (robot.gripper.column); it has {:?}", js.name)
                })?;
            Ok((stamp_s(m, stamp, &js.header), raw))
        });
        let (t, raw) = match parsed {
            Ok(v) => v,
            Err(e) => return report.drop_record(DropReason::Malformed, m.number, e),
        };
        if !raw.is_finite() {
            return report.drop_record(
                DropReason::NonFinite,
                m.number,
                format!("gripper joint {joint:?} is {raw}"),
            );
        }
        let prev = samples.last().map(|s| (s.t_device_s, s.line));
        if !increasing(&mut report, m.number, t, prev) {
            return;
        }
        samples.push(GripperSample {
            line: m.number,
            t_device_s: t,
            t_session_s: clock.session_from_device(t),
            raw,
        });
    })?;
    report.kept = samples.len() as u64;
    Ok(GripperStream { samples, report })
}

// ------------------------------------------------------------------------- receive times

/// One topic's messages as `(header.stamp, log_time)` in ns, and their accounting.
#[derive(Debug, Clone)]
pub struct ReceiveTimes {
    pub pairs: Vec<(u64, u64)>,
    pub report: StreamReport,
}

/// The two clocks of every message of each `wanted` topic, in one pass over the bag: the
/// sender's `header.stamp` and the recorder's `log_time` (ns), for `gazeline clocks
/// --receive`; by topic, with a report each (whose file is the bag). The messages must begin
/// with a `std_msgs/Header`, as every stamped type does; one that does not decode is counted
/// as malformed. Each topic comes with the setting it came from (`(topic, key)`), for the
/// error that lists the bag's topics when it has no such topic.
pub fn receive_times(
    bag: &Path,
    wanted: &[(&str, &str)],
) -> Result<BTreeMap<String, ReceiveTimes>> {
    let files = bag_files(bag)?;
    let mut out: BTreeMap<String, ReceiveTimes> = wanted
        .iter()
        .map(|(t, _)| {
            let times = ReceiveTimes {
                pairs: Vec::new(),
                report: StreamReport::new(bag),
            };
            (t.to_string(), times)
        })
        .collect();
    for_each_message(bag, &files, wanted, |m| {
        let Some(ReceiveTimes { pairs, report }) = out.get_mut(m.topic) else {
            return;
        };
        report.records += 1;
        match gazeline_formats::ros2::msgs::Header::decode(m.data).map(|h| h.stamp.to_ns()) {
            Ok(Some(sent)) => pairs.push((sent, m.log_time_ns)),
            Ok(None) => report.drop_record(
                DropReason::Malformed,
                m.number,
                "header.stamp before 1970: not a sender's clock time",
            ),
            Err(e) => report.drop_record(
                DropReason::Malformed,
                m.number,
                format!("no std_msgs/Header at the start of the message: {e}"),
            ),
        }
    })?;
    for t in out.values_mut() {
        t.report.kept = t.pairs.len() as u64;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn metadata_yaml_file_lists() {
        let block = "rosbag2_bagfile_information:\n  version: 9\n  relative_file_paths:\n    - run_0.mcap\n    - run_1.mcap\n  files:\n    - path: run_0.mcap\n";
        assert_eq!(relative_file_paths(block), ["run_0.mcap", "run_1.mcap"]);
        let flow = "  relative_file_paths: [\"a_0.mcap\", a_1.mcap]\n";
        assert_eq!(relative_file_paths(flow), ["a_0.mcap", "a_1.mcap"]);
        assert!(relative_file_paths("version: 5\n").is_empty());
    }

    #[test]
    fn joints_by_name_with_prefixes() {
        let names: Vec<String> = [
            "ur5_elbow_joint",
            "ur5_shoulder_lift_joint",
            "ur5_shoulder_pan_joint",
        ]
        .map(String::from)
        .to_vec();
        assert_eq!(joint_index(&names, "shoulder_pan_joint"), Some(2));
        assert_eq!(joint_index(&names, "elbow_joint"), Some(0));
        assert_eq!(joint_index(&names, "wrist_1_joint"), None);
        let two: Vec<String> = ["left_elbow_joint", "right_elbow_joint"]
            .map(String::from)
            .to_vec();
        assert_eq!(joint_index(&two, "elbow_joint"), None, "ambiguous");
        assert_eq!(joint_index(&two, "right_elbow_joint"), Some(1));
    }
}
