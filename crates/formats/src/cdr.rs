//! OMG CDR (XCDR1), the wire format of ROS 2 messages: what gazeline writes into MCAP and what
//! it reads back from ROS 2 bags. One implementation for both directions.
//!
//! Layout (what `rmw_fastrtps`/Fast-CDR produce):
//! - a 4-byte encapsulation header: `00 01 00 00` little-endian (`00 00 00 00` big-endian);
//! - fields in declaration order; each primitive is aligned to its own size, counted from the
//!   first byte *after* the header (padding bytes are zero when written, ignored when read);
//! - `string` = `u32` length including the terminating NUL, the bytes, the NUL;
//! - a sequence `T[]` = `u32` element count, then the elements; a fixed array `T[N]` has no count.
//!
//! The writer always writes little-endian (what every ROS 2 middleware emits by default); the
//! reader accepts both byte orders. The reader never panics: short or malformed input is a
//! [`CdrError`] that says at which payload offset it went wrong.

/// Encapsulation header of little-endian plain CDR (`CDR_LE`).
pub const HEADER_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];
/// Encapsulation header of big-endian plain CDR (`CDR_BE`).
pub const HEADER_BE: [u8; 4] = [0x00, 0x00, 0x00, 0x00];

/// Why a CDR payload could not be decoded. Offsets count from the first byte after the header.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CdrError {
    #[error("CDR payload is {len} bytes, shorter than the 4-byte encapsulation header")]
    NoHeader { len: usize },
    #[error("unsupported CDR encapsulation {kind:#06x} (expected 0x0001 CDR_LE or 0x0000 CDR_BE)")]
    Encapsulation { kind: u16 },
    #[error(
        "CDR payload ends at offset {available}: {what} needs {needed} bytes at offset {offset}"
    )]
    Truncated {
        what: &'static str,
        offset: usize,
        needed: usize,
        available: usize,
    },
    #[error("CDR string at offset {offset}: {reason}")]
    BadString { offset: usize, reason: String },
    #[error("CDR bool at offset {offset} is {value}, expected 0 or 1")]
    BadBool { offset: usize, value: u8 },
    #[error("CDR field {field}: {reason}")]
    BadValue { field: &'static str, reason: String },
}

/// Byte order of a CDR payload, from its encapsulation header.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Endianness {
    Little,
    Big,
}

/// Builds one little-endian CDR payload, header included.
#[derive(Debug, Clone)]
pub struct CdrWriter {
    buf: Vec<u8>,
}

impl Default for CdrWriter {
    fn default() -> Self {
        Self::new()
    }
}

macro_rules! write_prim {
    ($name:ident, $t:ty) => {
        #[doc = concat!("Write one `", stringify!($t), "`, aligned to its size.")]
        pub fn $name(&mut self, v: $t) {
            self.align(std::mem::size_of::<$t>());
            self.buf.extend_from_slice(&v.to_le_bytes());
        }
    };
}

impl CdrWriter {
    pub fn new() -> Self {
        Self::with_capacity(64)
    }

    /// A writer whose buffer holds `payload_bytes` without reallocating (images).
    pub fn with_capacity(payload_bytes: usize) -> Self {
        let mut buf = Vec::with_capacity(payload_bytes + 4);
        buf.extend_from_slice(&HEADER_LE);
        CdrWriter { buf }
    }

    /// Bytes written after the header (the offset alignment is computed from).
    pub fn position(&self) -> usize {
        self.buf.len() - 4
    }

    /// Pad with zeros until the payload offset is a multiple of `n`.
    pub fn align(&mut self, n: usize) {
        if n > 1 {
            let rem = self.position() % n;
            if rem != 0 {
                self.buf.resize(self.buf.len() + (n - rem), 0);
            }
        }
    }

    write_prim!(write_u8, u8);
    write_prim!(write_i8, i8);
    write_prim!(write_u16, u16);
    write_prim!(write_i16, i16);
    write_prim!(write_u32, u32);
    write_prim!(write_i32, i32);
    write_prim!(write_u64, u64);
    write_prim!(write_i64, i64);
    write_prim!(write_f32, f32);
    write_prim!(write_f64, f64);

    pub fn write_bool(&mut self, v: bool) {
        self.write_u8(v as u8);
    }

    /// A `string`: length with the NUL, bytes, NUL.
    ///
    /// # Panics
    /// If the string is 4 GiB or longer (a bug: gazeline never builds such strings).
    pub fn write_string(&mut self, s: &str) {
        self.write_seq_len(s.len() + 1);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
    }

    /// The element count that starts every sequence.
    ///
    /// # Panics
    /// If `n` does not fit a `u32` (a bug: no ROS 2 sequence can hold that many elements).
    pub fn write_seq_len(&mut self, n: usize) {
        let n = u32::try_from(n).expect("CDR sequence longer than u32::MAX");
        self.write_u32(n);
    }

    /// `uint8[]` (or `byte[]`): count, then the bytes as they are.
    pub fn write_bytes(&mut self, bytes: &[u8]) {
        self.write_seq_len(bytes.len());
        self.buf.extend_from_slice(bytes);
    }

    /// `float64[]`: count, then 8-aligned values.
    pub fn write_f64_seq(&mut self, v: &[f64]) {
        self.write_seq_len(v.len());
        self.write_f64_array(v);
    }

    /// `float64[N]`: the values without a count.
    pub fn write_f64_array(&mut self, v: &[f64]) {
        for x in v {
            self.write_f64(*x);
        }
    }

    /// `string[]`.
    pub fn write_string_seq<S: AsRef<str>>(&mut self, v: &[S]) {
        self.write_seq_len(v.len());
        for s in v {
            self.write_string(s.as_ref());
        }
    }

    /// `T[]` of nested messages: count, then `write_one` for each element.
    pub fn write_seq<T>(&mut self, v: &[T], mut write_one: impl FnMut(&mut Self, &T)) {
        self.write_seq_len(v.len());
        for x in v {
            write_one(self, x);
        }
    }

    /// The finished payload, header included.
    pub fn finish(self) -> Vec<u8> {
        self.buf
    }
}

/// Reads one CDR payload (either byte order) field by field.
#[derive(Debug, Clone)]
pub struct CdrReader<'a> {
    /// The payload after the header.
    data: &'a [u8],
    pos: usize,
    endian: Endianness,
}

macro_rules! read_prim {
    ($name:ident, $t:ty) => {
        #[doc = concat!("Read one `", stringify!($t), "`, aligned to its size.")]
        pub fn $name(&mut self) -> Result<$t, CdrError> {
            const N: usize = std::mem::size_of::<$t>();
            let b: [u8; N] = self.take_aligned(N, stringify!($t))?;
            Ok(match self.endian {
                Endianness::Little => <$t>::from_le_bytes(b),
                Endianness::Big => <$t>::from_be_bytes(b),
            })
        }
    };
}

impl<'a> CdrReader<'a> {
    /// Check the encapsulation header and start at the first field.
    pub fn new(payload: &'a [u8]) -> Result<Self, CdrError> {
        let (header, data) = match payload.split_first_chunk::<4>() {
            Some(x) => x,
            None => return Err(CdrError::NoHeader { len: payload.len() }),
        };
        let kind = u16::from_be_bytes([header[0], header[1]]);
        let endian = match kind {
            0x0001 => Endianness::Little,
            0x0000 => Endianness::Big,
            _ => return Err(CdrError::Encapsulation { kind }),
        };
        Ok(CdrReader {
            data,
            pos: 0,
            endian,
        })
    }

    pub fn endianness(&self) -> Endianness {
        self.endian
    }

    /// Offset of the next byte, counted after the header.
    pub fn position(&self) -> usize {
        self.pos
    }

    /// Bytes left after the current position.
    pub fn remaining(&self) -> usize {
        self.data.len().saturating_sub(self.pos)
    }

    /// Skip padding until the offset is a multiple of `n`. Padding past the end is an error
    /// only when something is read after it.
    pub fn align(&mut self, n: usize) {
        if n > 1 {
            let rem = self.pos % n;
            if rem != 0 {
                self.pos += n - rem;
            }
        }
    }

    fn take(&mut self, n: usize, what: &'static str) -> Result<&'a [u8], CdrError> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.data.len());
        match end {
            Some(end) => {
                let s = &self.data[self.pos..end];
                self.pos = end;
                Ok(s)
            }
            None => Err(CdrError::Truncated {
                what,
                offset: self.pos,
                needed: n,
                available: self.data.len(),
            }),
        }
    }

    fn take_aligned<const N: usize>(
        &mut self,
        align: usize,
        what: &'static str,
    ) -> Result<[u8; N], CdrError> {
        self.align(align);
        let s = self.take(N, what)?;
        let mut b = [0u8; N];
        b.copy_from_slice(s);
        Ok(b)
    }

    read_prim!(read_u8, u8);
    read_prim!(read_i8, i8);
    read_prim!(read_u16, u16);
    read_prim!(read_i16, i16);
    read_prim!(read_u32, u32);
    read_prim!(read_i32, i32);
    read_prim!(read_u64, u64);
    read_prim!(read_i64, i64);
    read_prim!(read_f32, f32);
    read_prim!(read_f64, f64);

    pub fn read_bool(&mut self) -> Result<bool, CdrError> {
        let offset = self.pos;
        match self.read_u8()? {
            0 => Ok(false),
            1 => Ok(true),
            value => Err(CdrError::BadBool { offset, value }),
        }
    }

    /// A sequence's element count, checked against the bytes left (`min_elem_bytes` per
    /// element), so a corrupt count cannot make a caller allocate gigabytes.
    pub fn read_seq_len(&mut self, min_elem_bytes: usize) -> Result<usize, CdrError> {
        let n = self.read_u32()? as usize;
        let needed = n.saturating_mul(min_elem_bytes.max(1));
        if min_elem_bytes > 0 && needed > self.remaining() {
            return Err(CdrError::Truncated {
                what: "sequence",
                offset: self.pos,
                needed,
                available: self.data.len(),
            });
        }
        Ok(n)
    }

    /// A `string`. A length of 0 (no NUL, written by some non-ROS encoders) reads as "".
    pub fn read_string(&mut self) -> Result<String, CdrError> {
        self.align(4);
        let offset = self.pos;
        let len = self.read_u32()? as usize;
        if len == 0 {
            return Ok(String::new());
        }
        let bytes = self.take(len, "string")?;
        let (last, text) = bytes.split_last().unwrap_or((&0, &[]));
        if *last != 0 {
            return Err(CdrError::BadString {
                offset,
                reason: format!("length {len} does not end in a NUL byte"),
            });
        }
        String::from_utf8(text.to_vec()).map_err(|e| CdrError::BadString {
            offset,
            reason: format!("not UTF-8: {e}"),
        })
    }

    /// `uint8[]` as a borrowed slice (no copy of image data).
    pub fn read_bytes(&mut self) -> Result<&'a [u8], CdrError> {
        let n = self.read_seq_len(1)?;
        self.take(n, "uint8[]")
    }

    /// `float64[]`.
    pub fn read_f64_seq(&mut self) -> Result<Vec<f64>, CdrError> {
        let n = self.read_seq_len(8)?;
        (0..n).map(|_| self.read_f64()).collect()
    }

    /// `float64[N]`.
    pub fn read_f64_array<const N: usize>(&mut self) -> Result<[f64; N], CdrError> {
        let mut out = [0.0; N];
        for x in out.iter_mut() {
            *x = self.read_f64()?;
        }
        Ok(out)
    }

    /// `string[]`.
    pub fn read_string_seq(&mut self) -> Result<Vec<String>, CdrError> {
        let n = self.read_seq_len(4)?;
        (0..n).map(|_| self.read_string()).collect()
    }

    /// `T[]` of nested messages; `min_elem_bytes` bounds the count (see [`Self::read_seq_len`]).
    pub fn read_seq<T>(
        &mut self,
        min_elem_bytes: usize,
        mut read_one: impl FnMut(&mut Self) -> Result<T, CdrError>,
    ) -> Result<Vec<T>, CdrError> {
        let n = self.read_seq_len(min_elem_bytes)?;
        (0..n).map(|_| read_one(self)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn string_is_length_with_nul_then_bytes_then_nul() {
        let mut w = CdrWriter::new();
        w.write_string("Hello, world! 0");
        let bytes = w.finish();
        let mut expected = vec![0x00, 0x01, 0x00, 0x00, 0x10, 0x00, 0x00, 0x00];
        expected.extend_from_slice(b"Hello, world! 0\0");
        assert_eq!(bytes, expected);
        let mut r = CdrReader::new(&bytes).unwrap();
        assert_eq!(r.read_string().unwrap(), "Hello, world! 0");
        assert_eq!(r.remaining(), 0);
    }

    /// sensor_msgs/JointState {stamp 1.5 s, frame_id "", name ["wrist"], position [2.0], [], []}:
    /// after the name the offset is 30; the count pads to 32, and the f64 after it pads to 40.
    #[test]
    fn joint_state_layout_pads_float64_to_8_after_strings() {
        let mut w = CdrWriter::new();
        w.write_i32(1); // stamp.sec
        w.write_u32(500_000_000); // stamp.nanosec
        w.write_string(""); // frame_id
        w.write_string_seq(&["wrist"]);
        w.write_f64_seq(&[2.0]);
        w.write_f64_seq(&[]);
        w.write_f64_seq(&[]);
        let bytes = w.finish();
        #[rustfmt::skip]
        let expected: Vec<u8> = vec![
            0x00, 0x01, 0x00, 0x00,             // header
            0x01, 0x00, 0x00, 0x00,             // 0: sec = 1
            0x00, 0x65, 0xcd, 0x1d,             // 4: nanosec = 500_000_000
            0x01, 0x00, 0x00, 0x00, 0x00,       // 8: frame_id "" = len 1 + NUL
            0x00, 0x00, 0x00,                   // 13: pad to 16
            0x01, 0x00, 0x00, 0x00,             // 16: name count 1
            0x06, 0x00, 0x00, 0x00,             // 20: len 6
            b'w', b'r', b'i', b's', b't', 0x00, // 24: "wrist" + NUL
            0x00, 0x00,                         // 30: pad to 32
            0x01, 0x00, 0x00, 0x00,             // 32: position count 1
            0x00, 0x00, 0x00, 0x00,             // 36: pad to 40
            0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x40, // 40: 2.0
            0x00, 0x00, 0x00, 0x00,             // 48: velocity count 0
            0x00, 0x00, 0x00, 0x00,             // 52: effort count 0
        ];
        assert_eq!(bytes, expected);
    }

    #[test]
    fn round_trip_all_primitives() {
        let mut w = CdrWriter::new();
        w.write_u8(7);
        w.write_u16(0xBEEF);
        w.write_bool(true);
        w.write_u64(u64::MAX - 3);
        w.write_i8(-5);
        w.write_i16(-300);
        w.write_i32(-70_000);
        w.write_i64(-1 << 40);
        w.write_f32(1.25);
        w.write_f64(f64::NAN);
        w.write_bytes(&[1, 2, 3]);
        w.write_string_seq(&["x", "", "yz"]);
        w.write_f64_array(&[0.5, -0.5]);
        w.write_seq(&[3u32, 4], |w, v| w.write_u32(*v));
        let b = w.finish();
        let mut r = CdrReader::new(&b).unwrap();
        assert_eq!(r.endianness(), Endianness::Little);
        assert_eq!(r.read_u8().unwrap(), 7);
        assert_eq!(r.read_u16().unwrap(), 0xBEEF);
        assert!(r.read_bool().unwrap());
        assert_eq!(r.read_u64().unwrap(), u64::MAX - 3);
        assert_eq!(r.read_i8().unwrap(), -5);
        assert_eq!(r.read_i16().unwrap(), -300);
        assert_eq!(r.read_i32().unwrap(), -70_000);
        assert_eq!(r.read_i64().unwrap(), -1 << 40);
        assert_eq!(r.read_f32().unwrap(), 1.25);
        assert!(r.read_f64().unwrap().is_nan());
        assert_eq!(r.read_bytes().unwrap(), &[1, 2, 3]);
        assert_eq!(r.read_string_seq().unwrap(), vec!["x", "", "yz"]);
        assert_eq!(r.read_f64_array::<2>().unwrap(), [0.5, -0.5]);
        assert_eq!(r.read_seq(4, |r| r.read_u32()).unwrap(), vec![3, 4]);
        assert_eq!(r.remaining(), 0);
    }

    #[test]
    fn big_endian_header_is_read() {
        let b = [0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x02, 0x12, 0x34];
        let mut r = CdrReader::new(&b).unwrap();
        assert_eq!(r.endianness(), Endianness::Big);
        assert_eq!(r.read_u32().unwrap(), 2);
        assert_eq!(r.read_u16().unwrap(), 0x1234);
    }

    #[test]
    fn every_truncation_is_an_error_not_a_panic() {
        let mut w = CdrWriter::new();
        w.write_i32(1);
        w.write_string("frame");
        w.write_string_seq(&["a", "b"]);
        w.write_f64_seq(&[1.0, 2.0]);
        w.write_bytes(&[9; 5]);
        let full = w.finish();
        let decode = |b: &[u8]| -> Result<(), CdrError> {
            let mut r = CdrReader::new(b)?;
            r.read_i32()?;
            r.read_string()?;
            r.read_string_seq()?;
            r.read_f64_seq()?;
            r.read_bytes()?;
            Ok(())
        };
        decode(&full).unwrap();
        for cut in 0..full.len() {
            let err = decode(&full[..cut]).unwrap_err();
            if cut < 4 {
                assert_eq!(err, CdrError::NoHeader { len: cut });
            } else {
                assert!(matches!(err, CdrError::Truncated { .. }), "{cut}: {err}");
            }
        }
    }

    #[test]
    fn bad_input_errors() {
        assert_eq!(
            CdrReader::new(&[0, 7, 0, 0]).unwrap_err(),
            CdrError::Encapsulation { kind: 7 }
        );
        // string without its NUL
        let b = [0, 1, 0, 0, 2, 0, 0, 0, b'a', b'b'];
        assert!(matches!(
            CdrReader::new(&b).unwrap().read_string(),
            Err(CdrError::BadString { offset: 0, .. })
        ));
        // invalid UTF-8
        let b = [0, 1, 0, 0, 2, 0, 0, 0, 0xff, 0];
        assert!(matches!(
            CdrReader::new(&b).unwrap().read_string(),
            Err(CdrError::BadString { .. })
        ));
        // a count of 4 billion f64s in a 12-byte payload is refused before allocating
        let b = [0, 1, 0, 0, 0xff, 0xff, 0xff, 0xff, 0, 0, 0, 0];
        assert!(matches!(
            CdrReader::new(&b).unwrap().read_f64_seq(),
            Err(CdrError::Truncated {
                what: "sequence",
                ..
            })
        ));
        let b = [0, 1, 0, 0, 2];
        assert_eq!(
            CdrReader::new(&b).unwrap().read_bool(),
            Err(CdrError::BadBool {
                offset: 0,
                value: 2
            })
        );
    }
}
