//! The HDF5 episode target. Raw bytes would mostly exercise the HDF5 C library's own parser,
//! which gazeline cannot fix; what gazeline owns is how it reads whatever layout a real file
//! has. So the bytes describe a file (which datasets exist, their type, shape and values), the
//! target writes it with the same library the reader uses, then runs every reader on it.
//!
//! Input layout, for each name of [`NAMES`] in order:
//! `tag` (0 = absent, else the type is `(tag - 1) % 5` of [`Dtype`]), `rank` (`% 5`), one
//! byte per dimension (an index into [`DIMS`]), then the values, element by element, in the
//! type's little-endian bytes (missing bytes read as 0). A file holds at most
//! [`MAX_ELEMENTS`] values; a dataset that would pass that is left out.

use std::path::Path;

use gazeline_base::clock::ClockMap;
use gazeline_base::error::{Error, IoContext, Result};
use gazeline_readers::hdf5_episode as h5;

/// The datasets of the group's layout, plus one it does not know.
pub const NAMES: [&str; 9] = [
    "desc",
    "gaze",
    "left_global_img",
    "right_global_img",
    "left_foveated_img",
    "right_foveated_img",
    "left_state",
    "right_state",
    "extra",
];
/// Dimension sizes a byte picks from: the layout's own (3, 4, 7), empty and small ones.
pub const DIMS: [usize; 8] = [0, 1, 2, 3, 4, 5, 7, 9];
pub const MAX_ELEMENTS: usize = 20_000;

/// The element types a dataset may have.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dtype {
    F32,
    F64,
    U8,
    I64,
    /// A 16-byte fixed ASCII string (as `desc` is in the real files, at another length).
    Ascii16,
}

impl Dtype {
    const ALL: [Dtype; 5] = [
        Dtype::F32,
        Dtype::F64,
        Dtype::U8,
        Dtype::I64,
        Dtype::Ascii16,
    ];
    fn width(self) -> usize {
        match self {
            Dtype::F32 => 4,
            Dtype::F64 | Dtype::I64 => 8,
            Dtype::U8 => 1,
            Dtype::Ascii16 => 16,
        }
    }
}

/// One dataset of a described file.
#[derive(Debug, Clone, PartialEq)]
pub struct DatasetSpec {
    pub name: &'static str,
    pub dtype: Dtype,
    /// Indexes into [`DIMS`].
    pub dims: Vec<u8>,
    /// The values' bytes (`width x elements`, or fewer: the rest are 0).
    pub values: Vec<u8>,
}

struct Bytes<'a>(&'a [u8]);

impl Bytes<'_> {
    fn byte(&mut self) -> u8 {
        let (b, rest) = self.0.split_first().map_or((0, &[][..]), |(b, r)| (*b, r));
        self.0 = rest;
        b
    }
    fn take(&mut self, n: usize) -> Vec<u8> {
        let n = n.min(self.0.len());
        let (a, b) = self.0.split_at(n);
        self.0 = b;
        let mut v = a.to_vec();
        v.resize(n, 0);
        v
    }
}

/// The file the bytes describe.
pub fn describe(bytes: &[u8]) -> Vec<DatasetSpec> {
    let mut src = Bytes(bytes);
    let mut total = 0usize;
    let mut out = Vec::new();
    for name in NAMES {
        let tag = src.byte();
        if tag == 0 {
            continue;
        }
        let dtype = Dtype::ALL[(tag as usize - 1) % Dtype::ALL.len()];
        let rank = src.byte() as usize % 5;
        let dims: Vec<u8> = (0..rank).map(|_| src.byte() % DIMS.len() as u8).collect();
        let n: usize = dims.iter().map(|d| DIMS[*d as usize]).product();
        if total + n > MAX_ELEMENTS {
            continue;
        }
        total += n;
        let values = src.take(n * dtype.width());
        out.push(DatasetSpec {
            name,
            dtype,
            dims,
            values,
        });
    }
    out
}

/// The bytes that describe `specs` (the inverse of [`describe`], for seeds).
pub fn encode(specs: &[DatasetSpec]) -> Vec<u8> {
    let mut out = Vec::new();
    for name in NAMES {
        let Some(s) = specs.iter().find(|s| s.name == name) else {
            out.push(0);
            continue;
        };
        let tag = Dtype::ALL.iter().position(|d| *d == s.dtype).unwrap_or(0) as u8 + 1;
        out.push(tag);
        out.push(s.dims.len() as u8);
        out.extend(&s.dims);
        let n: usize = s.dims.iter().map(|d| DIMS[*d as usize]).product();
        let mut v = s.values.clone();
        v.resize(n * s.dtype.width(), 0);
        out.extend(v);
    }
    out
}

/// Writes the HDF5 file `bytes` describe at `path` (seeds for the `hdf5_file` target).
pub fn write_described(path: &Path, bytes: &[u8]) -> Result<()> {
    write_file(path, &describe(bytes))
}

fn write_file(path: &Path, specs: &[DatasetSpec]) -> Result<()> {
    use hdf5::types::FixedAscii;
    let bad = |e: hdf5::Error| Error::invalid(path, format!("writing the described file: {e}"));
    let file = hdf5::File::create(path).map_err(bad)?;
    for s in specs {
        let dims: Vec<usize> = s.dims.iter().map(|d| DIMS[*d as usize]).collect();
        let shape: hdf5::Extents = if dims.is_empty() {
            ().into()
        } else {
            dims.into()
        };
        let w = s.dtype.width();
        let mut v = s.values.clone();
        let n = shape.size();
        v.resize(n * w, 0);
        let cells = v.chunks_exact(w);
        macro_rules! put {
            ($t:ty, $conv:expr) => {{
                let data: Vec<$t> = cells.map($conv).collect();
                file.new_dataset::<$t>()
                    .shape(shape)
                    .create(s.name)
                    .and_then(|d| d.write_raw(&data))
                    .map_err(bad)?;
            }};
        }
        match s.dtype {
            Dtype::F32 => put!(f32, |c: &[u8]| f32::from_le_bytes(c.try_into().unwrap())),
            Dtype::F64 => put!(f64, |c: &[u8]| f64::from_le_bytes(c.try_into().unwrap())),
            Dtype::U8 => put!(u8, |c: &[u8]| c[0]),
            Dtype::I64 => put!(i64, |c: &[u8]| i64::from_le_bytes(c.try_into().unwrap())),
            Dtype::Ascii16 => put!(FixedAscii<16>, |c: &[u8]| {
                let ascii: Vec<u8> = c.iter().map(|b| b & 0x7f).collect();
                FixedAscii::<16>::from_ascii(&ascii).unwrap_or_default()
            }),
        }
    }
    Ok(())
}

/// Write the file `bytes` describe and run every HDF5 reader on it. `Ok` or a typed error.
pub fn run(bytes: &[u8]) -> Result<()> {
    let specs = describe(bytes);
    let dir = tempfile::tempdir().at(std::env::temp_dir())?;
    let path = dir.path().join("episode.h5");
    write_file(&path, &specs)?;
    read_all(&path)
}

/// The bytes as the file itself: HDF5's own parser on damaged files (`hdf5_file` target).
pub fn run_file(bytes: &[u8]) -> Result<()> {
    let dir = tempfile::tempdir().at(std::env::temp_dir())?;
    let path = dir.path().join("episode.h5");
    std::fs::write(&path, bytes).at(&path)?;
    read_all(&path)
}

fn read_all(path: &Path) -> Result<()> {
    let clock = ClockMap {
        offset_s: -1.0,
        drift_ppm: 3.0,
    };
    // Both run: an error of the first must not hide a panic in the second.
    let read = h5::probe(path, &clock);
    let detected = gazeline_readers::detect(path).map(drop);
    read.and(detected)
}

/// Seeds: the group's layout at small sizes (3 rows of 4x5 images), with f32 values that
/// include NaN and infinity, and the same file with `gaze` as f64 and the states as u8.
pub fn seeds() -> Vec<(String, Vec<u8>)> {
    let dim = |n: usize| DIMS.iter().position(|d| *d == n).unwrap() as u8;
    let f32s = |vals: &[f32]| {
        vals.iter()
            .flat_map(|v| v.to_le_bytes())
            .collect::<Vec<u8>>()
    };
    let gaze: Vec<f32> = (0..12)
        .map(|k| if k == 5 { f32::NAN } else { 600.0 + k as f32 })
        .collect();
    let state: Vec<f32> = (0..21)
        .map(|k| {
            if k == 9 {
                f32::INFINITY
            } else {
                0.1 * k as f32
            }
        })
        .collect();
    let image = |side: u8| {
        (0..3 * 4 * 5 * 3)
            .map(|k| (k as u8).wrapping_add(side))
            .collect()
    };
    let mut desc = b"pick the coin".to_vec();
    desc.resize(16, 0);
    let spec = |name, dtype, dims: &[usize], values| DatasetSpec {
        name,
        dtype,
        dims: dims.iter().map(|d| dim(*d)).collect(),
        values,
    };
    let mut good = vec![
        spec("desc", Dtype::Ascii16, &[1], desc),
        spec("gaze", Dtype::F32, &[3, 4], f32s(&gaze)),
        spec("left_state", Dtype::F32, &[3, 7], f32s(&state)),
        spec("right_state", Dtype::F32, &[3, 7], f32s(&state)),
    ];
    for (i, name) in NAMES[2..6].iter().enumerate() {
        good.push(spec(name, Dtype::U8, &[3, 4, 5, 3], image(i as u8)));
    }
    let mut other_types = good.clone();
    for s in &mut other_types {
        match s.name {
            "gaze" => {
                s.dtype = Dtype::F64;
                s.values = gaze
                    .iter()
                    .flat_map(|v| (*v as f64).to_le_bytes())
                    .collect();
            }
            "left_state" | "right_state" => {
                s.dtype = Dtype::U8;
                s.values = (0..21).collect();
            }
            _ => {}
        }
    }
    vec![
        ("layout.bin".into(), encode(&good)),
        ("other_types.bin".into(), encode(&other_types)),
    ]
}
