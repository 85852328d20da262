//! Byte-exact writers of the device formats a real rig produces (`docs/formats.md`):
//! the RTDE `record.py` CSV, Tobii Pro Glasses 3 gaze JSON lines, and the camera timestamp CSV.
//! Number formatting follows the producing software (Python `repr`, C `%.17g`), because readers
//! must cope with exactly those strings.

use std::fmt::Write as _;

use super::gaze::{EyeSample, GazeRecord};

/// A float as Python's `repr` prints it: the shortest digits that round-trip, in fixed notation
/// when the decimal exponent is in [-4, 16), else `1e-05` / `1.5e+16` style; integral values
/// keep a `.0`. (Rust's `{}` never switches to exponent form, and `{:e}` writes `1e-5`.)
pub fn py_repr(x: f64) -> String {
    if x.is_nan() {
        return "nan".to_string();
    }
    if x.is_infinite() {
        return if x > 0.0 { "inf" } else { "-inf" }.to_string();
    }
    if x == 0.0 {
        return if x.is_sign_negative() { "-0.0" } else { "0.0" }.to_string();
    }
    let sci = format!("{x:e}"); // shortest round-trip digits, e.g. "1.5e16", "-3.2e-5"
    let (mantissa, exp) = sci.split_once('e').unwrap_or((sci.as_str(), "0"));
    let exp: i32 = exp.parse().unwrap_or(0);
    if (-4..16).contains(&exp) {
        let s = format!("{x}");
        if s.contains('.') {
            s
        } else {
            s + ".0"
        }
    } else {
        let sign = if exp < 0 { '-' } else { '+' };
        format!("{mantissa}e{sign}{:02}", exp.abs())
    }
}

/// A float as C's `printf("%.17g")` prints it (Tobii G3 writes `gaze2d` this way):
/// 17 significant digits, trailing zeros removed, exponent form below 1e-4 or from 1e17.
pub fn c_g17(x: f64) -> String {
    if !x.is_finite() {
        return py_repr(x);
    }
    if x == 0.0 {
        return if x.is_sign_negative() { "-0" } else { "0" }.to_string();
    }
    let sci = format!("{x:.16e}"); // exactly 17 significant digits, correctly rounded
    let (mantissa, exp) = sci.split_once('e').unwrap_or((sci.as_str(), "0"));
    let exp: i32 = exp.parse().unwrap_or(0);
    let (neg, mantissa) = match mantissa.strip_prefix('-') {
        Some(m) => (true, m),
        None => (false, mantissa),
    };
    let digits: String = mantissa.chars().filter(|c| c.is_ascii_digit()).collect();
    let mut out = String::new();
    if neg {
        out.push('-');
    }
    if (-4..17).contains(&exp) {
        if exp < 0 {
            out.push_str("0.");
            out.extend(std::iter::repeat_n('0', (-exp - 1) as usize));
            out.push_str(&digits);
        } else {
            let point = exp as usize + 1;
            out.push_str(&digits[..point]);
            out.push('.');
            out.push_str(&digits[point..]);
        }
        if out.contains('.') {
            while out.ends_with('0') {
                out.pop();
            }
            if out.ends_with('.') {
                out.pop();
            }
        }
        out
    } else {
        let mut m = format!("{}.{}", &digits[..1], &digits[1..]);
        while m.ends_with('0') {
            m.pop();
        }
        if m.ends_with('.') {
            m.pop();
        }
        let sign = if exp < 0 { '-' } else { '+' };
        out.push_str(&m);
        let _ = write!(out, "e{sign}{:02}", exp.abs());
        out
    }
}

/// Seconds with 6 decimals from whole microseconds (exact: no float rounding involved).
pub fn micros_6dp(us: u64) -> String {
    format!("{}.{:06}", us / 1_000_000, us % 1_000_000)
}

/// The RTDE recipe written by the generator, in `record.py` order: (name, number of values).
pub const RTDE_RECIPE: [(&str, usize); 6] = [
    ("timestamp", 1),
    ("actual_TCP_pose", 6),
    ("actual_TCP_speed", 6),
    ("output_int_register_24", 1),
    ("speed_scaling", 1),
    ("runtime_state", 1),
];

/// The header `record.py` writes for [`RTDE_RECIPE`]: vectors get `_0.._5` suffixes.
pub fn rtde_header() -> Vec<String> {
    RTDE_RECIPE
        .iter()
        .flat_map(|&(name, n)| {
            if n > 1 {
                (0..n).map(|j| format!("{name}_{j}")).collect::<Vec<_>>()
            } else {
                vec![name.to_string()]
            }
        })
        .collect()
}

/// One RTDE row, as the controller reported it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RtdeRow {
    /// Controller uptime (s).
    pub timestamp: f64,
    /// `[x, y, z, rx, ry, rz]`: m and rotation vector (rad), base frame.
    pub tcp_pose: [f64; 6],
    pub tcp_speed: [f64; 6],
    /// Robotiq position 0 (open) .. 255 (closed).
    pub gripper_raw: i32,
    pub speed_scaling: f64,
    pub runtime_state: u32,
}

/// `record.py` line terminator: `csv.writer` writes `\r\n`; on Windows the text-mode file turns
/// its `\n` into `\r\n` again, giving `\r\r\n`.
pub fn rtde_line_ending(windows_quirk: bool) -> &'static str {
    if windows_quirk {
        "\r\r\n"
    } else {
        "\r\n"
    }
}

/// Append one data row: space separated, floats as Python `repr`, integers plain.
pub fn push_rtde_row(out: &mut String, row: &RtdeRow, eol: &str) {
    out.push_str(&py_repr(row.timestamp));
    for v in row.tcp_pose.iter().chain(&row.tcp_speed) {
        out.push(' ');
        out.push_str(&py_repr(*v));
    }
    let _ = write!(
        out,
        " {} {} {}{eol}",
        row.gripper_raw,
        py_repr(row.speed_scaling),
        row.runtime_state
    );
}

fn push_vec(out: &mut String, v: &[f64]) {
    out.push('[');
    for (i, x) in v.iter().enumerate() {
        if i > 0 {
            out.push(',');
        }
        // The tracker writes these rounded numbers in shortest form (`-8005.28`, `3.654`).
        out.push_str(&json_short(*x));
    }
    out.push(']');
}

/// Shortest round-trip form that is valid JSON (Rust's `{}` never writes an exponent).
fn json_short(x: f64) -> String {
    if x.is_finite() {
        format!("{x}")
    } else {
        "null".to_string()
    }
}

fn push_eye(out: &mut String, eye: &Option<EyeSample>) {
    match eye {
        None => out.push_str("{}"),
        Some(e) => {
            out.push_str("{\"gazeorigin\":");
            push_vec(out, &e.gaze_origin_mm);
            out.push_str(",\"gazedirection\":");
            push_vec(out, &e.gaze_direction);
            let _ = write!(
                out,
                ",\"pupildiameter\":{}}}",
                json_short(e.pupil_diameter_mm)
            );
        }
    }
}

/// One `gazedata` line (with its `\n`), key order as the Glasses 3 write it.
pub fn push_g3_line(out: &mut String, rec: &GazeRecord) {
    out.push_str("{\"type\":\"gaze\",\"timestamp\":");
    out.push_str(&micros_6dp(rec.t_device_us));
    out.push_str(",\"data\":");
    match &rec.data {
        None => out.push_str("{}"),
        Some(d) => {
            let _ = write!(
                out,
                "{{\"gaze2d\":[{},{}],\"gaze3d\":",
                c_g17(d.gaze2d[0]),
                c_g17(d.gaze2d[1])
            );
            push_vec(out, &d.gaze3d_mm);
            out.push_str(",\"eyeleft\":");
            push_eye(out, &d.eyes[0]);
            out.push_str(",\"eyeright\":");
            push_eye(out, &d.eyes[1]);
            out.push('}');
        }
    }
    out.push_str("}\n");
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn python_repr_of_floats() {
        assert_eq!(py_repr(1e-05), "1e-05");
        assert_eq!(py_repr(0.1), "0.1");
        assert_eq!(py_repr(0.0001), "0.0001");
        assert_eq!(py_repr(-3.2e-5), "-3.2e-05");
        assert_eq!(py_repr(3.567566321163677e-17), "3.567566321163677e-17");
        assert_eq!(py_repr(15327.448 + 1.0 * 0.008), "15327.456");
        assert_eq!(py_repr(15327.448 + 5.0 * 0.008), "15327.488000000001");
        // 15327.456000000001 is the same double as 15327.456, so Python prints the short form.
        assert_eq!(py_repr("15327.456000000001".parse().unwrap()), "15327.456");
        assert_eq!(py_repr(71.86399999999999), "71.86399999999999");
        assert_eq!(py_repr(1.0), "1.0");
        assert_eq!(py_repr(-0.0), "-0.0");
        assert_eq!(py_repr(1e16), "1e+16");
        assert_eq!(py_repr(123456789012345.0), "123456789012345.0");
        assert_eq!(py_repr(2.5e-7), "2.5e-07");
    }

    #[test]
    fn c_percent_17g() {
        // Values checked with C printf("%.17g").
        assert_eq!(c_g17(0.5), "0.5");
        assert_eq!(c_g17(0.1), "0.10000000000000001");
        assert_eq!(
            c_g17("0.57220000000000015".parse().unwrap()),
            "0.57220000000000015"
        );
        assert_eq!(c_g17(0.5722), "0.57220000000000004");
        assert_eq!(c_g17(1.0), "1");
        assert_eq!(c_g17(0.00001), "1.0000000000000001e-05");
        assert_eq!(c_g17(123.25), "123.25");
        assert_eq!(c_g17(-0.25), "-0.25");
    }

    #[test]
    fn rtde_header_and_row() {
        let h = rtde_header();
        assert_eq!(h.len(), 16);
        assert_eq!(h[0], "timestamp");
        assert_eq!(h[1], "actual_TCP_pose_0");
        assert_eq!(h[12], "actual_TCP_speed_5");
        assert_eq!(
            h[13..],
            ["output_int_register_24", "speed_scaling", "runtime_state"]
        );
        let mut s = String::new();
        let row = RtdeRow {
            timestamp: 15327.448,
            tcp_pose: [0.5, -0.1, 0.2, 3.1, 0.0, 1e-05],
            tcp_speed: [0.0; 6],
            gripper_raw: 153,
            speed_scaling: 1.0,
            runtime_state: 2,
        };
        push_rtde_row(&mut s, &row, rtde_line_ending(true));
        assert_eq!(
            s,
            "15327.448 0.5 -0.1 0.2 3.1 0.0 1e-05 0.0 0.0 0.0 0.0 0.0 0.0 153 1.0 2\r\r\n"
        );
    }

    #[test]
    fn g3_lines() {
        let mut s = String::new();
        push_g3_line(
            &mut s,
            &GazeRecord {
                t_device_us: 447_481,
                t_session_s: 0.0,
                data: None,
            },
        );
        assert_eq!(
            s,
            "{\"type\":\"gaze\",\"timestamp\":0.447481,\"data\":{}}\n"
        );
        assert_eq!(micros_6dp(6_684), "0.006684");
        assert_eq!(micros_6dp(1_718_003_652_318_407), "1718003652.318407");
    }
}
