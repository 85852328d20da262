//! ROS 2 messages as gazeline writes them into MCAP (and reads them from ROS 2 bags): typed
//! structs over the [`crate::cdr`] code, and their `ros2msg` schema texts.
//!
//! The `.msg` texts are the real files from `ros2/common_interfaces`, `ros2/rcl_interfaces`
//! and `foxglove/foxglove-sdk`, kept verbatim in `schemas/ros2/<pkg>/msg/<Type>.msg` (see the
//! README there). A schema record holds the root text followed by each dependency, as rosbag2's
//! MCAP storage plugin writes it: `\n` + 80 `=` + `\nMSG: pkg/Type\n` + its text, dependencies
//! sorted by name and visited depth first, each once.

pub mod msgs;

use std::collections::BTreeSet;

use crate::cdr::{CdrError, CdrReader, CdrWriter};

/// Schema encoding of `.msg`-text schemas in MCAP.
pub const SCHEMA_ENCODING: &str = "ros2msg";
/// Message encoding of ROS 2 CDR payloads in MCAP.
pub const MESSAGE_ENCODING: &str = "cdr";

/// A ROS 2 message type with its CDR encoding.
pub trait RosMessage: Sized {
    /// Full type name as MCAP schema name, e.g. `sensor_msgs/msg/JointState`.
    const TYPE_NAME: &'static str;

    /// Write the fields in declaration order (no encapsulation header).
    fn write_fields(&self, w: &mut CdrWriter);

    /// Read the fields in declaration order.
    fn read_fields(r: &mut CdrReader<'_>) -> Result<Self, CdrError>;

    /// The CDR payload with its header, as stored in an MCAP message.
    fn encode(&self) -> Vec<u8> {
        let mut w = CdrWriter::new();
        self.write_fields(&mut w);
        w.finish()
    }

    /// Decode a payload; trailing bytes (alignment padding some writers add) are ignored.
    fn decode(payload: &[u8]) -> Result<Self, CdrError> {
        let mut r = CdrReader::new(payload)?;
        Self::read_fields(&mut r)
    }

    /// The `ros2msg` schema data: root text plus dependencies.
    fn schema_text() -> String {
        // Every TYPE_NAME of this crate has a definition below; a test checks that.
        schema_text(Self::TYPE_NAME).unwrap_or_default()
    }
}

macro_rules! defs {
    ($($name:literal),* $(,)?) => {
        /// `pkg/Type` -> `.msg` text, for every type gazeline writes and their dependencies.
        const DEFINITIONS: &[(&str, &str)] = &[
            $((
                $name,
                include_str!(concat!("../../../../schemas/ros2/", $name, ".msg")),
            ),)*
        ];
    };
}

// Names are `pkg/msg/Type`; dependency lookups strip or add the `/msg/` as needed.
defs!(
    "builtin_interfaces/msg/Time",
    "std_msgs/msg/Header",
    "std_msgs/msg/String",
    "std_msgs/msg/Float64MultiArray",
    "std_msgs/msg/MultiArrayLayout",
    "std_msgs/msg/MultiArrayDimension",
    "sensor_msgs/msg/CompressedImage",
    "sensor_msgs/msg/JointState",
    "geometry_msgs/msg/Point",
    "geometry_msgs/msg/PointStamped",
    "geometry_msgs/msg/Pose",
    "geometry_msgs/msg/PoseStamped",
    "geometry_msgs/msg/Quaternion",
    "foxglove_msgs/msg/ImageAnnotations",
    "foxglove_msgs/msg/CircleAnnotation",
    "foxglove_msgs/msg/PointsAnnotation",
    "foxglove_msgs/msg/TextAnnotation",
    "foxglove_msgs/msg/Point2",
    "foxglove_msgs/msg/Color",
    "foxglove_msgs/msg/KeyValuePair",
);

const PRIMITIVES: &[&str] = &[
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
    "uint32", "int64", "uint64", "string", "wstring",
];

/// `pkg/Type` or `pkg/msg/Type` -> (`pkg`, `Type`).
fn split_type_name(name: &str) -> Option<(&str, &str)> {
    let mut parts = name.split('/');
    let pkg = parts.next()?;
    let ty = match (parts.next(), parts.next(), parts.next()) {
        (Some(ty), None, None) => ty,
        (Some("msg"), Some(ty), None) => ty,
        _ => return None,
    };
    Some((pkg, ty))
}

/// The verbatim `.msg` text of a type this crate knows (`pkg/Type` or `pkg/msg/Type`).
pub fn definition(name: &str) -> Option<&'static str> {
    let (pkg, ty) = split_type_name(name)?;
    DEFINITIONS
        .iter()
        .find(|(n, _)| split_type_name(n) == Some((pkg, ty)))
        .map(|(_, text)| *text)
}

/// The complex field types a `.msg` text refers to, as `pkg/Type` (a bare `Type` is in
/// `package`), sorted: the dependency names rosbag2 writes after `MSG: `. Constants and
/// comments are skipped.
pub fn msg_dependencies(text: &str, package: &str) -> BTreeSet<String> {
    let mut deps = BTreeSet::new();
    for line in text.lines() {
        let line = line.split('#').next().unwrap_or("").trim();
        let Some(ty) = line.split_whitespace().next() else {
            continue;
        };
        // `float64[] x`, `uint8[4] y`, `string<=10 z`: the base type precedes `[` and `<`.
        let base = ty.split(['[', '<']).next().unwrap_or(ty);
        if base.is_empty() || PRIMITIVES.contains(&base) {
            continue;
        }
        if base.contains('/') {
            deps.insert(base.to_string());
        } else {
            deps.insert(format!("{package}/{base}"));
        }
    }
    deps
}

/// The full `ros2msg` schema data of a known type, or `None` if a definition is missing.
pub fn schema_text(type_name: &str) -> Option<String> {
    fn append(name: &str, seen: &mut BTreeSet<String>, out: &mut String) -> Option<()> {
        let text = definition(name)?;
        let (pkg, _) = split_type_name(name)?;
        out.push_str(text);
        for dep in msg_dependencies(text, pkg) {
            if seen.insert(dep.clone()) {
                out.push('\n');
                out.push_str(&"=".repeat(80));
                out.push_str("\nMSG: ");
                out.push_str(&dep);
                out.push('\n');
                append(&dep, seen, out)?;
            }
        }
        Some(())
    }
    let mut out = String::new();
    let mut seen = BTreeSet::new();
    append(type_name, &mut seen, &mut out)?;
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dependencies_are_parsed_like_rosbag2() {
        let deps = msg_dependencies(
            definition("geometry_msgs/msg/PoseStamped").unwrap(),
            "geometry_msgs",
        );
        assert_eq!(
            deps.into_iter().collect::<Vec<_>>(),
            vec!["geometry_msgs/Pose", "std_msgs/Header"]
        );
        // constants (`uint8 POINTS=1`) and arrays of messages
        let deps = msg_dependencies(
            definition("foxglove_msgs/PointsAnnotation").unwrap(),
            "foxglove_msgs",
        );
        assert_eq!(
            deps.into_iter().collect::<Vec<_>>(),
            vec![
                "builtin_interfaces/Time",
                "foxglove_msgs/Color",
                "foxglove_msgs/KeyValuePair",
                "foxglove_msgs/Point2"
            ]
        );
    }

    #[test]
    fn pose_stamped_schema_has_every_dependency_once_in_rosbag2_order() {
        let text = schema_text("geometry_msgs/msg/PoseStamped").unwrap();
        let sep = format!("\n{}\n", "=".repeat(80));
        let blocks: Vec<&str> = text.split(sep.as_str()).collect();
        let heads: Vec<&str> = blocks[1..]
            .iter()
            .map(|b| b.lines().next().unwrap())
            .collect();
        assert_eq!(
            heads,
            vec![
                "MSG: geometry_msgs/Pose",
                "MSG: geometry_msgs/Point",
                "MSG: geometry_msgs/Quaternion",
                "MSG: std_msgs/Header",
                "MSG: builtin_interfaces/Time",
            ]
        );
        assert!(blocks[0].starts_with("# A Pose with reference coordinate frame and timestamp\n"));
        assert!(text.contains("float64 w 1\n"));
    }

    #[test]
    fn image_annotations_schema_lists_each_nested_type_once() {
        let text = schema_text("foxglove_msgs/msg/ImageAnnotations").unwrap();
        for dep in [
            "builtin_interfaces/Time",
            "foxglove_msgs/CircleAnnotation",
            "foxglove_msgs/Color",
            "foxglove_msgs/KeyValuePair",
            "foxglove_msgs/Point2",
            "foxglove_msgs/PointsAnnotation",
            "foxglove_msgs/TextAnnotation",
        ] {
            assert_eq!(text.matches(&format!("\nMSG: {dep}\n")).count(), 1, "{dep}");
        }
    }
}
