//! numpy's `.npy` files, as far as device recordings use them: one 1-D array of numbers
//! (Pupil Capture writes each video's frame times as `<video>_timestamps.npy`, float64).
//!
//! The format (numpy's `lib.format`): the magic `\x93NUMPY`, a major and a minor version
//! byte, the header's length (u16 little-endian in version 1, u32 in versions 2 and 3), the
//! header (a Python dict literal: `{'descr': '<f8', 'fortran_order': False, 'shape': (N,), }`,
//! space-padded, ending in `\n`), then the data, C order.

use std::path::Path;

use gazeline_base::error::{Error, IoContext, Result};

/// The first bytes of every `.npy` file.
pub const NPY_MAGIC: &[u8] = b"\x93NUMPY";

/// A 1-D array read as f64, and what the file lacked at its end.
#[derive(Debug, Clone)]
pub struct Vector {
    pub values: Vec<f64>,
    /// The length the header states.
    pub declared: u64,
    /// Bytes after the last whole value when the data ends early (a file cut off); the
    /// values it lacks are `declared - values.len()`.
    pub partial_bytes: usize,
}

/// Read a 1-D numeric array (`<f8`, `<f4`, `<i8`, `<i4` or their big-endian forms) as f64.
pub fn read_vector(path: &Path) -> Result<Vector> {
    let bytes = std::fs::read(path).at(path)?;
    parse_vector(path, &bytes)
}

/// [`read_vector`] from bytes already read.
pub fn parse_vector(path: &Path, bytes: &[u8]) -> Result<Vector> {
    let bad = |why: String| {
        Error::invalid(
            path,
            format!("expected a 1-D numpy .npy array of numbers: {why}"),
        )
    };
    if !bytes.starts_with(NPY_MAGIC) || bytes.len() < 10 {
        return Err(bad("no \\x93NUMPY magic bytes at the start".into()));
    }
    let major = bytes[6];
    let (len, start) = match major {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 if bytes.len() >= 12 => (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        ),
        _ => return Err(bad(format!("format version {major}, expected 1, 2 or 3"))),
    };
    let header = bytes
        .get(start..start + len)
        .ok_or_else(|| bad(format!("the header says {len} bytes, the file is shorter")))?;
    let header = std::str::from_utf8(header).map_err(|_| bad("the header is not text".into()))?;
    let descr =
        quoted_value(header, "descr").ok_or_else(|| bad(format!("no 'descr' in {header:?}")))?;
    let (big_endian, kind, size) = match descr.as_bytes() {
        [o @ (b'<' | b'>' | b'='), k @ (b'f' | b'i'), s] => (*o == b'>', *k, *s - b'0'),
        _ => (false, 0, 0),
    };
    if !matches!((kind, size), (b'f', 4 | 8) | (b'i', 4 | 8)) {
        return Err(bad(format!(
            "dtype {descr:?}, expected a float or integer of 4 or 8 bytes ('<f8')"
        )));
    }
    let shape =
        paren_value(header, "shape").ok_or_else(|| bad(format!("no 'shape' in {header:?}")))?;
    let dims: Vec<&str> = shape
        .split(',')
        .map(str::trim)
        .filter(|d| !d.is_empty())
        .collect();
    let declared: u64 = match dims.as_slice() {
        [n] => n
            .parse()
            .map_err(|_| bad(format!("shape ({shape}) is not a length")))?,
        _ => {
            return Err(bad(format!(
                "shape ({shape}), expected one dimension (one value per frame)"
            )))
        }
    };
    let data = &bytes[start + len..];
    let size = size as usize;
    let wanted = (declared as usize).saturating_mul(size);
    let have = data.len().min(wanted);
    let whole = have / size * size;
    let values = data[..whole]
        .chunks_exact(size)
        .map(|c| {
            let mut b = [0u8; 8];
            b[..size].copy_from_slice(c);
            if big_endian {
                b[..size].reverse();
            }
            match (kind, size) {
                (b'f', 8) => f64::from_le_bytes(b),
                (b'f', _) => f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
                (_, 8) => i64::from_le_bytes(b) as f64,
                _ => f64::from(i32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            }
        })
        .collect();
    Ok(Vector {
        values,
        declared,
        partial_bytes: have - whole,
    })
}

/// `'key': 'value'` in a header dict.
fn quoted_value<'h>(header: &'h str, key: &str) -> Option<&'h str> {
    let rest = after_key(header, key)?;
    let quote = rest.chars().next().filter(|c| *c == '\'' || *c == '"')?;
    let rest = &rest[1..];
    Some(&rest[..rest.find(quote)?])
}

/// `'key': (a, b)` in a header dict: what is inside the parentheses.
fn paren_value<'h>(header: &'h str, key: &str) -> Option<&'h str> {
    let rest = after_key(header, key)?.strip_prefix('(')?;
    Some(&rest[..rest.find(')')?])
}

fn after_key<'h>(header: &'h str, key: &str) -> Option<&'h str> {
    let at = header
        .find(&format!("'{key}'"))
        .or_else(|| header.find(&format!("\"{key}\"")))?;
    let rest = header[at + key.len() + 2..].trim_start();
    Some(rest.strip_prefix(':')?.trim_start())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// numpy 1.x/2.x's bytes for `np.save(f, np.array([1.5, -2.0]))`, header as it writes it.
    fn npy(descr: &str, shape: &str, data: &[u8]) -> Vec<u8> {
        let mut header =
            format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': ({shape}), }}");
        while (10 + header.len() + 1) % 64 != 0 {
            header.push(' ');
        }
        header.push('\n');
        let mut b = NPY_MAGIC.to_vec();
        b.extend([1, 0]);
        b.extend((header.len() as u16).to_le_bytes());
        b.extend(header.as_bytes());
        b.extend(data);
        b
    }

    #[test]
    fn reads_floats_and_ints_in_either_byte_order_and_counts_a_cut() {
        let p = Path::new("t.npy");
        let data: Vec<u8> = [1.5f64, -2.0]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let v = parse_vector(p, &npy("<f8", "2,", &data)).unwrap();
        assert_eq!(
            (v.values, v.declared, v.partial_bytes),
            (vec![1.5, -2.0], 2, 0)
        );
        let be: Vec<u8> = [7i32, -3].iter().flat_map(|v| v.to_be_bytes()).collect();
        assert_eq!(
            parse_vector(p, &npy(">i4", "2,", &be)).unwrap().values,
            [7.0, -3.0]
        );
        let cut = parse_vector(p, &npy("<f8", "3,", &data[..13])).unwrap();
        assert_eq!(
            (cut.values, cut.declared, cut.partial_bytes),
            (vec![1.5], 3, 5)
        );
    }

    #[test]
    fn refuses_what_is_not_one_numeric_dimension_saying_what_it_found() {
        let p = Path::new("t.npy");
        let e = parse_vector(p, &npy("<f8", "2, 3", &[]))
            .unwrap_err()
            .to_string();
        assert!(e.contains("shape (2, 3), expected one dimension"), "{e}");
        let e = parse_vector(p, &npy("|O", "2,", &[]))
            .unwrap_err()
            .to_string();
        assert!(e.contains("dtype \"|O\""), "{e}");
        let e = parse_vector(p, b"PK\x03\x04 not numpy")
            .unwrap_err()
            .to_string();
        assert!(e.contains("t.npy") && e.contains("magic"), "{e}");
    }
}
