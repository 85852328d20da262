//! The ROS 2 message types gazeline writes, field for field as in their `.msg` files (same
//! names, same order), each with its CDR encoding via [`RosMessage`].

use crate::cdr::{CdrError, CdrReader, CdrWriter};
use crate::ros2::RosMessage;

/// `builtin_interfaces/msg/Time`: seconds and nanoseconds (in `[0, 1e9)`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, PartialOrd, Ord)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    /// From nanoseconds since the time origin. Saturates at `i32::MAX` seconds (year 2038 as
    /// Unix time; gazeline's times start near 0).
    pub fn from_ns(ns: u64) -> Time {
        let sec = (ns / 1_000_000_000).min(i32::MAX as u64) as i32;
        Time {
            sec,
            nanosec: (ns % 1_000_000_000) as u32,
        }
    }

    /// Nanoseconds, or `None` for a time before the origin.
    pub fn to_ns(self) -> Option<u64> {
        u64::try_from(self.sec)
            .ok()
            .map(|s| s * 1_000_000_000 + self.nanosec as u64)
    }

    fn write(&self, w: &mut CdrWriter) {
        w.write_i32(self.sec);
        w.write_u32(self.nanosec);
    }

    fn read(r: &mut CdrReader<'_>) -> Result<Time, CdrError> {
        Ok(Time {
            sec: r.read_i32()?,
            nanosec: r.read_u32()?,
        })
    }
}

impl RosMessage for Time {
    const TYPE_NAME: &'static str = "builtin_interfaces/msg/Time";
    fn write_fields(&self, w: &mut CdrWriter) {
        self.write(w)
    }
    fn read_fields(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Time::read(r)
    }
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

impl Header {
    pub fn new(stamp: Time, frame_id: impl Into<String>) -> Header {
        Header {
            stamp,
            frame_id: frame_id.into(),
        }
    }
}

impl RosMessage for Header {
    const TYPE_NAME: &'static str = "std_msgs/msg/Header";
    fn write_fields(&self, w: &mut CdrWriter) {
        self.stamp.write(w);
        w.write_string(&self.frame_id);
    }
    fn read_fields(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Header {
            stamp: Time::read(r)?,
            frame_id: r.read_string()?,
        })
    }
}

/// `sensor_msgs/msg/CompressedImage`: `format` is `jpeg` or `png`, `data` the file's bytes.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CompressedImage {
    pub header: Header,
    pub format: String,
    pub data: Vec<u8>,
}

impl RosMessage for CompressedImage {
    const TYPE_NAME: &'static str = "sensor_msgs/msg/CompressedImage";
    fn write_fields(&self, w: &mut CdrWriter) {
        self.header.write_fields(w);
        w.write_string(&self.format);
        w.write_bytes(&self.data);
    }
    fn read_fields(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(CompressedImage {
            header: Header::read_fields(r)?,
            format: r.read_string()?,
            data: r.read_bytes()?.to_vec(),
        })
    }
    fn encode(&self) -> Vec<u8> {
        // Size the buffer once: images are the bulk of an episode's bytes.
        let mut w = CdrWriter::with_capacity(self.data.len() + self.header.frame_id.len() + 32);
        self.write_fields(&mut w);
        w.finish()
    }
}

/// `sensor_msgs/msg/JointState`; the arrays are parallel (or empty).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct JointState {
    pub header: Header,
    pub name: Vec<String>,
    pub position: Vec<f64>,
    pub velocity: Vec<f64>,
    pub effort: Vec<f64>,
}

impl RosMessage for JointState {
    const TYPE_NAME: &'static str = "sensor_msgs/msg/JointState";
    fn write_fields(&self, w: &mut CdrWriter) {
        self.header.write_fields(w);
        w.write_string_seq(&self.name);
        w.write_f64_seq(&self.position);
        w.write_f64_seq(&self.velocity);
        w.write_f64_seq(&self.effort);
    }
    fn read_fields(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(JointState {
            header: Header::read_fields(r)?,
            name: r.read_string_seq()?,
            position: r.read_f64_seq()?,
            velocity: r.read_f64_seq()?,
            effort: r.read_f64_seq()?,
        })
    }
}

/// `geometry_msgs/msg/Point`.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Point {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

impl RosMessage for Point {
    const TYPE_NAME: &'static str = "geometry_msgs/msg/Point";
    fn write_fields(&self, w: &mut CdrWriter) {
        w.write_f64_array(&[self.x, self.y, self.z]);
    }
    fn read_fields(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        let [x, y, z] = r.read_f64_array()?;
        Ok(Point { x, y, z })
    }
}

/// `geometry_msgs/msg/Quaternion` (`x, y, z, w`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

impl Default for Quaternion {
    /// The identity, as the `.msg` defaults say (`float64 w 1`).
    fn default() -> Self {
        Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }
    }
}

impl RosMessage for Quaternion {
    const TYPE_NAME: &'static str = "geometry_msgs/msg/Quaternion";
    fn write_fields(&self, w: &mut CdrWriter) {
        w.write_f64_array(&[self.x, self.y, self.z, self.w]);
    }
    fn read_fields(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        let [x, y, z, w] = r.read_f64_array()?;
        Ok(Quaternion { x, y, z, w })
    }
}

/// `geometry_msgs/msg/Pose`.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Pose {
    pub position: Point,
    pub orientation: Quaternion,
}

impl RosMessage for Pose {
    const TYPE_NAME: &'static str = "geometry_msgs/msg/Pose";
    fn write_fields(&self, w: &mut CdrWriter) {
        self.position.write_fields(w);
        self.orientation.write_fields(w);
    }
    fn read_fields(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Pose {
            position: Point::read_fields(r)?,
            orientation: Quaternion::read_fields(r)?,
        })
    }
}

/// `geometry_msgs/msg/PoseStamped`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PoseStamped {
    pub header: Header,
    pub pose: Pose,
}

impl RosMessage for PoseStamped {
    const TYPE_NAME: &'static str = "geometry_msgs/msg/PoseStamped";
    fn write_fields(&self, w: &mut CdrWriter) {
        self.header.write_fields(w);
        self.pose.write_fields(w);
    }
    fn read_fields(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(PoseStamped {
            header: Header::read_fields(r)?,
            pose: Pose::read_fields(r)?,
        })
    }
}

/// `geometry_msgs/msg/PointStamped`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PointStamped {
    pub header: Header,
    pub point: Point,
}

impl RosMessage for PointStamped {
    const TYPE_NAME: &'static str = "geometry_msgs/msg/PointStamped";
    fn write_fields(&self, w: &mut CdrWriter) {
        self.header.write_fields(w);
        self.point.write_fields(w);
    }
    fn read_fields(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(PointStamped {
            header: Header::read_fields(r)?,
            point: Point::read_fields(r)?,
        })
    }
}

/// `std_msgs/msg/MultiArrayDimension`.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct MultiArrayDimension {
    pub label: String,
    pub size: u32,
    pub stride: u32,
}

/// `std_msgs/msg/MultiArrayLayout`.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct MultiArrayLayout {
    pub dim: Vec<MultiArrayDimension>,
    pub data_offset: u32,
}

/// `std_msgs/msg/Float64MultiArray` (no header: its time is only the MCAP log time).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Float64MultiArray {
    pub layout: MultiArrayLayout,
    pub data: Vec<f64>,
}

impl Float64MultiArray {
    /// A 1-D array with one dimension named `label`.
    pub fn vector(label: impl Into<String>, data: Vec<f64>) -> Float64MultiArray {
        let n = data.len() as u32;
        Float64MultiArray {
            layout: MultiArrayLayout {
                dim: vec![MultiArrayDimension {
                    label: label.into(),
                    size: n,
                    stride: n,
                }],
                data_offset: 0,
            },
            data,
        }
    }
}

impl RosMessage for Float64MultiArray {
    const TYPE_NAME: &'static str = "std_msgs/msg/Float64MultiArray";
    fn write_fields(&self, w: &mut CdrWriter) {
        w.write_seq(&self.layout.dim, |w, d| {
            w.write_string(&d.label);
            w.write_u32(d.size);
            w.write_u32(d.stride);
        });
        w.write_u32(self.layout.data_offset);
        w.write_f64_seq(&self.data);
    }
    fn read_fields(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        let dim = r.read_seq(12, |r| {
            Ok(MultiArrayDimension {
                label: r.read_string()?,
                size: r.read_u32()?,
                stride: r.read_u32()?,
            })
        })?;
        Ok(Float64MultiArray {
            layout: MultiArrayLayout {
                dim,
                data_offset: r.read_u32()?,
            },
            data: r.read_f64_seq()?,
        })
    }
}

/// `std_msgs/msg/String`.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct StringMsg {
    pub data: String,
}

impl RosMessage for StringMsg {
    const TYPE_NAME: &'static str = "std_msgs/msg/String";
    fn write_fields(&self, w: &mut CdrWriter) {
        w.write_string(&self.data);
    }
    fn read_fields(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(StringMsg {
            data: r.read_string()?,
        })
    }
}

/// `foxglove_msgs/msg/Point2`: image pixels, origin at the top-left corner of the top-left pixel.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Point2 {
    pub x: f64,
    pub y: f64,
}

impl Point2 {
    fn write(&self, w: &mut CdrWriter) {
        w.write_f64_array(&[self.x, self.y]);
    }
    fn read(r: &mut CdrReader<'_>) -> Result<Point2, CdrError> {
        let [x, y] = r.read_f64_array()?;
        Ok(Point2 { x, y })
    }
}

/// `foxglove_msgs/msg/Color`: RGBA in `[0, 1]`.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Color {
    pub r: f64,
    pub g: f64,
    pub b: f64,
    pub a: f64,
}

impl Color {
    pub const TRANSPARENT: Color = Color {
        r: 0.0,
        g: 0.0,
        b: 0.0,
        a: 0.0,
    };

    fn write(&self, w: &mut CdrWriter) {
        w.write_f64_array(&[self.r, self.g, self.b, self.a]);
    }
    fn read(r: &mut CdrReader<'_>) -> Result<Color, CdrError> {
        let [red, g, b, a] = r.read_f64_array()?;
        Ok(Color { r: red, g, b, a })
    }
}

/// `foxglove_msgs/msg/KeyValuePair`.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct KeyValuePair {
    pub key: String,
    pub value: String,
}

fn write_kv_seq(w: &mut CdrWriter, v: &[KeyValuePair]) {
    w.write_seq(v, |w, kv| {
        w.write_string(&kv.key);
        w.write_string(&kv.value);
    });
}

fn read_kv_seq(r: &mut CdrReader<'_>) -> Result<Vec<KeyValuePair>, CdrError> {
    r.read_seq(8, |r| {
        Ok(KeyValuePair {
            key: r.read_string()?,
            value: r.read_string()?,
        })
    })
}

/// `foxglove_msgs/msg/CircleAnnotation`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CircleAnnotation {
    pub timestamp: Time,
    pub position: Point2,
    pub diameter: f64,
    pub thickness: f64,
    pub fill_color: Color,
    pub outline_color: Color,
    pub metadata: Vec<KeyValuePair>,
}

/// `foxglove_msgs/msg/PointsAnnotation`; `type_` is one of the `POINTS_*` constants.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PointsAnnotation {
    pub timestamp: Time,
    pub type_: u8,
    pub points: Vec<Point2>,
    pub outline_color: Color,
    pub outline_colors: Vec<Color>,
    pub fill_color: Color,
    pub thickness: f64,
    pub metadata: Vec<KeyValuePair>,
}

impl PointsAnnotation {
    pub const UNKNOWN: u8 = 0;
    pub const POINTS: u8 = 1;
    pub const LINE_LOOP: u8 = 2;
    pub const LINE_STRIP: u8 = 3;
    pub const LINE_LIST: u8 = 4;
}

/// `foxglove_msgs/msg/TextAnnotation`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TextAnnotation {
    pub timestamp: Time,
    pub position: Point2,
    pub text: String,
    pub font_size: f64,
    pub text_color: Color,
    pub background_color: Color,
    pub metadata: Vec<KeyValuePair>,
}

/// `foxglove_msgs/msg/ImageAnnotations` (foxglove_msgs 3.x as in foxglove-sdk `schemas/ros2`,
/// with the top-level `timestamp` and the `metadata` lists). Foxglove draws it over the image
/// whose `header.stamp` equals `timestamp`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ImageAnnotations {
    pub timestamp: Time,
    pub circles: Vec<CircleAnnotation>,
    pub points: Vec<PointsAnnotation>,
    pub texts: Vec<TextAnnotation>,
    pub metadata: Vec<KeyValuePair>,
}

impl RosMessage for ImageAnnotations {
    const TYPE_NAME: &'static str = "foxglove_msgs/msg/ImageAnnotations";
    fn write_fields(&self, w: &mut CdrWriter) {
        self.timestamp.write(w);
        w.write_seq(&self.circles, |w, c| {
            c.timestamp.write(w);
            c.position.write(w);
            w.write_f64(c.diameter);
            w.write_f64(c.thickness);
            c.fill_color.write(w);
            c.outline_color.write(w);
            write_kv_seq(w, &c.metadata);
        });
        w.write_seq(&self.points, |w, p| {
            p.timestamp.write(w);
            w.write_u8(p.type_);
            w.write_seq(&p.points, |w, q| q.write(w));
            p.outline_color.write(w);
            w.write_seq(&p.outline_colors, |w, c| c.write(w));
            p.fill_color.write(w);
            w.write_f64(p.thickness);
            write_kv_seq(w, &p.metadata);
        });
        w.write_seq(&self.texts, |w, t| {
            t.timestamp.write(w);
            t.position.write(w);
            w.write_string(&t.text);
            w.write_f64(t.font_size);
            t.text_color.write(w);
            t.background_color.write(w);
            write_kv_seq(w, &t.metadata);
        });
        write_kv_seq(w, &self.metadata);
    }

    fn read_fields(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        let timestamp = Time::read(r)?;
        // Minimum element sizes bound the counts: a circle is 8 + 16 + 16 + 64 + 4 bytes.
        let circles = r.read_seq(108, |r| {
            Ok(CircleAnnotation {
                timestamp: Time::read(r)?,
                position: Point2::read(r)?,
                diameter: r.read_f64()?,
                thickness: r.read_f64()?,
                fill_color: Color::read(r)?,
                outline_color: Color::read(r)?,
                metadata: read_kv_seq(r)?,
            })
        })?;
        let points = r.read_seq(20, |r| {
            Ok(PointsAnnotation {
                timestamp: Time::read(r)?,
                type_: r.read_u8()?,
                points: r.read_seq(16, Point2::read)?,
                outline_color: Color::read(r)?,
                outline_colors: r.read_seq(32, Color::read)?,
                fill_color: Color::read(r)?,
                thickness: r.read_f64()?,
                metadata: read_kv_seq(r)?,
            })
        })?;
        let texts = r.read_seq(20, |r| {
            Ok(TextAnnotation {
                timestamp: Time::read(r)?,
                position: Point2::read(r)?,
                text: r.read_string()?,
                font_size: r.read_f64()?,
                text_color: Color::read(r)?,
                background_color: Color::read(r)?,
                metadata: read_kv_seq(r)?,
            })
        })?;
        Ok(ImageAnnotations {
            timestamp,
            circles,
            points,
            texts,
            metadata: read_kv_seq(r)?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ros2::schema_text;

    fn round_trip<T: RosMessage + PartialEq + std::fmt::Debug>(m: &T) {
        let bytes = m.encode();
        assert_eq!(&bytes[..4], &[0, 1, 0, 0]);
        assert_eq!(&T::decode(&bytes).unwrap(), m);
        for cut in 4..bytes.len() {
            assert!(
                T::decode(&bytes[..cut]).is_err(),
                "{} cut at {cut}",
                T::TYPE_NAME
            );
        }
    }

    fn header() -> Header {
        Header::new(
            Time {
                sec: 12,
                nanosec: 345,
            },
            "camera_left",
        )
    }

    #[test]
    fn every_type_round_trips_and_refuses_truncation() {
        round_trip(&CompressedImage {
            header: header(),
            format: "jpeg".into(),
            data: vec![0xFF, 0xD8, 0xFF, 1, 2],
        });
        round_trip(&JointState {
            header: header(),
            name: vec!["shoulder_pan_joint".into(), "gripper".into()],
            position: vec![0.5, 1.0],
            velocity: vec![],
            effort: vec![],
        });
        round_trip(&PoseStamped {
            header: header(),
            pose: Pose {
                position: Point {
                    x: 0.1,
                    y: 0.2,
                    z: 0.3,
                },
                orientation: Quaternion {
                    x: 0.0,
                    y: 0.0,
                    z: 0.6,
                    w: 0.8,
                },
            },
        });
        round_trip(&PointStamped {
            header: header(),
            point: Point {
                x: 1.0,
                y: 2.0,
                z: 0.0,
            },
        });
        round_trip(&Float64MultiArray::vector("a,b", vec![1.0, -2.0]));
        round_trip(&StringMsg {
            data: "green_pick".into(),
        });
        let t = Time { sec: 1, nanosec: 2 };
        let red = Color {
            r: 1.0,
            g: 0.0,
            b: 0.0,
            a: 1.0,
        };
        let meta = vec![KeyValuePair {
            key: "k".into(),
            value: "v".into(),
        }];
        round_trip(&ImageAnnotations {
            timestamp: t,
            circles: vec![CircleAnnotation {
                timestamp: t,
                position: Point2 { x: 3.0, y: 4.0 },
                diameter: 10.0,
                thickness: 2.0,
                fill_color: Color::TRANSPARENT,
                outline_color: red,
                metadata: meta.clone(),
            }],
            points: vec![PointsAnnotation {
                timestamp: t,
                type_: PointsAnnotation::LINE_STRIP,
                points: vec![Point2 { x: 1.0, y: 1.0 }, Point2 { x: 2.0, y: 2.0 }],
                outline_color: red,
                outline_colors: vec![red],
                fill_color: Color::TRANSPARENT,
                thickness: 1.0,
                metadata: vec![],
            }],
            texts: vec![TextAnnotation {
                timestamp: t,
                position: Point2 { x: 5.0, y: 6.0 },
                text: "gaze".into(),
                font_size: 12.0,
                text_color: red,
                background_color: Color::TRANSPARENT,
                metadata: vec![],
            }],
            metadata: meta,
        });
    }

    #[test]
    fn header_bytes_by_hand() {
        let b = Header::new(Time { sec: 2, nanosec: 1 }, "base").encode();
        let expected = [
            0, 1, 0, 0, 2, 0, 0, 0, 1, 0, 0, 0, 5, 0, 0, 0, b'b', b'a', b's', b'e', 0,
        ];
        assert_eq!(b, expected);
    }

    #[test]
    fn time_from_ns() {
        assert_eq!(
            Time::from_ns(1_500_000_001),
            Time {
                sec: 1,
                nanosec: 500_000_001
            }
        );
        assert_eq!(Time::from_ns(1_500_000_001).to_ns(), Some(1_500_000_001));
    }

    #[test]
    fn every_type_has_a_schema() {
        for name in [
            CompressedImage::TYPE_NAME,
            JointState::TYPE_NAME,
            PoseStamped::TYPE_NAME,
            PointStamped::TYPE_NAME,
            Float64MultiArray::TYPE_NAME,
            StringMsg::TYPE_NAME,
            ImageAnnotations::TYPE_NAME,
            Time::TYPE_NAME,
            Header::TYPE_NAME,
            Point::TYPE_NAME,
            Pose::TYPE_NAME,
            Quaternion::TYPE_NAME,
        ] {
            let text = schema_text(name).unwrap_or_else(|| panic!("no schema for {name}"));
            assert!(!text.is_empty());
        }
        assert!(JointState::schema_text().contains("\nMSG: std_msgs/Header\n"));
    }
}
