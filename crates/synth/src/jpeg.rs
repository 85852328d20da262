//! A small baseline JPEG encoder (JFIF, YCbCr 4:2:0, the standard Annex K tables).
//!
//! Why not `image`'s encoder: it stores chroma at full resolution (4:4:4), which costs ~2.4 KB
//! per 256x256 frame even for a flat picture, and two eyes at 15 fps then blow the size budget of
//! a session. Cameras and their drivers write 4:2:0; this writes the same, in ~200 lines that are
//! fully deterministic (f64 DCT, `round()`), so the bytes never change with a crate upgrade.

/// Table K.1 (luminance quantization), natural order.
#[rustfmt::skip]
const STD_LUMA_Q: [u16; 64] = [
    16, 11, 10, 16,  24,  40,  51,  61,
    12, 12, 14, 19,  26,  58,  60,  55,
    14, 13, 16, 24,  40,  57,  69,  56,
    14, 17, 22, 29,  51,  87,  80,  62,
    18, 22, 37, 56,  68, 109, 103,  77,
    24, 35, 55, 64,  81, 104, 113,  92,
    49, 64, 78, 87, 103, 121, 120, 101,
    72, 92, 95, 98, 112, 100, 103,  99,
];

/// Table K.2 (chrominance quantization), natural order.
#[rustfmt::skip]
const STD_CHROMA_Q: [u16; 64] = [
    17, 18, 24, 47, 99, 99, 99, 99,
    18, 21, 26, 66, 99, 99, 99, 99,
    24, 26, 56, 99, 99, 99, 99, 99,
    47, 66, 99, 99, 99, 99, 99, 99,
    99, 99, 99, 99, 99, 99, 99, 99,
    99, 99, 99, 99, 99, 99, 99, 99,
    99, 99, 99, 99, 99, 99, 99, 99,
    99, 99, 99, 99, 99, 99, 99, 99,
];

/// Zigzag position k -> natural index.
#[rustfmt::skip]
const ZIGZAG: [usize; 64] = [
     0,  1,  8, 16,  9,  2,  3, 10,
    17, 24, 32, 25, 18, 11,  4,  5,
    12, 19, 26, 33, 40, 48, 41, 34,
    27, 20, 13,  6,  7, 14, 21, 28,
    35, 42, 49, 56, 57, 50, 43, 36,
    29, 22, 15, 23, 30, 37, 44, 51,
    58, 59, 52, 45, 38, 31, 39, 46,
    53, 60, 61, 54, 47, 55, 62, 63,
];

const DC_BITS: [[u8; 16]; 2] = [
    [0, 1, 5, 1, 1, 1, 1, 1, 1, 0, 0, 0, 0, 0, 0, 0],
    [0, 3, 1, 1, 1, 1, 1, 1, 1, 1, 1, 0, 0, 0, 0, 0],
];
const DC_VALS: [u8; 12] = [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11];
const AC_BITS: [[u8; 16]; 2] = [
    [0, 2, 1, 3, 3, 2, 4, 3, 5, 5, 4, 4, 0, 0, 1, 0x7D],
    [0, 2, 1, 2, 4, 4, 3, 4, 7, 5, 4, 4, 0, 1, 2, 0x77],
];
#[rustfmt::skip]
const AC_VALS: [[u8; 162]; 2] = [[
    0x01, 0x02, 0x03, 0x00, 0x04, 0x11, 0x05, 0x12, 0x21, 0x31, 0x41, 0x06, 0x13, 0x51, 0x61, 0x07,
    0x22, 0x71, 0x14, 0x32, 0x81, 0x91, 0xA1, 0x08, 0x23, 0x42, 0xB1, 0xC1, 0x15, 0x52, 0xD1, 0xF0,
    0x24, 0x33, 0x62, 0x72, 0x82, 0x09, 0x0A, 0x16, 0x17, 0x18, 0x19, 0x1A, 0x25, 0x26, 0x27, 0x28,
    0x29, 0x2A, 0x34, 0x35, 0x36, 0x37, 0x38, 0x39, 0x3A, 0x43, 0x44, 0x45, 0x46, 0x47, 0x48, 0x49,
    0x4A, 0x53, 0x54, 0x55, 0x56, 0x57, 0x58, 0x59, 0x5A, 0x63, 0x64, 0x65, 0x66, 0x67, 0x68, 0x69,
    0x6A, 0x73, 0x74, 0x75, 0x76, 0x77, 0x78, 0x79, 0x7A, 0x83, 0x84, 0x85, 0x86, 0x87, 0x88, 0x89,
    0x8A, 0x92, 0x93, 0x94, 0x95, 0x96, 0x97, 0x98, 0x99, 0x9A, 0xA2, 0xA3, 0xA4, 0xA5, 0xA6, 0xA7,
    0xA8, 0xA9, 0xAA, 0xB2, 0xB3, 0xB4, 0xB5, 0xB6, 0xB7, 0xB8, 0xB9, 0xBA, 0xC2, 0xC3, 0xC4, 0xC5,
    0xC6, 0xC7, 0xC8, 0xC9, 0xCA, 0xD2, 0xD3, 0xD4, 0xD5, 0xD6, 0xD7, 0xD8, 0xD9, 0xDA, 0xE1, 0xE2,
    0xE3, 0xE4, 0xE5, 0xE6, 0xE7, 0xE8, 0xE9, 0xEA, 0xF1, 0xF2, 0xF3, 0xF4, 0xF5, 0xF6, 0xF7, 0xF8,
    0xF9, 0xFA,
], [
    0x00, 0x01, 0x02, 0x03, 0x11, 0x04, 0x05, 0x21, 0x31, 0x06, 0x12, 0x41, 0x51, 0x07, 0x61, 0x71,
    0x13, 0x22, 0x32, 0x81, 0x08, 0x14, 0x42, 0x91, 0xA1, 0xB1, 0xC1, 0x09, 0x23, 0x33, 0x52, 0xF0,
    0x15, 0x62, 0x72, 0xD1, 0x0A, 0x16, 0x24, 0x34, 0xE1, 0x25, 0xF1, 0x17, 0x18, 0x19, 0x1A, 0x26,
    0x27, 0x28, 0x29, 0x2A, 0x35, 0x36, 0x37, 0x38, 0x39, 0x3A, 0x43, 0x44, 0x45, 0x46, 0x47, 0x48,
    0x49, 0x4A, 0x53, 0x54, 0x55, 0x56, 0x57, 0x58, 0x59, 0x5A, 0x63, 0x64, 0x65, 0x66, 0x67, 0x68,
    0x69, 0x6A, 0x73, 0x74, 0x75, 0x76, 0x77, 0x78, 0x79, 0x7A, 0x82, 0x83, 0x84, 0x85, 0x86, 0x87,
    0x88, 0x89, 0x8A, 0x92, 0x93, 0x94, 0x95, 0x96, 0x97, 0x98, 0x99, 0x9A, 0xA2, 0xA3, 0xA4, 0xA5,
    0xA6, 0xA7, 0xA8, 0xA9, 0xAA, 0xB2, 0xB3, 0xB4, 0xB5, 0xB6, 0xB7, 0xB8, 0xB9, 0xBA, 0xC2, 0xC3,
    0xC4, 0xC5, 0xC6, 0xC7, 0xC8, 0xC9, 0xCA, 0xD2, 0xD3, 0xD4, 0xD5, 0xD6, 0xD7, 0xD8, 0xD9, 0xDA,
    0xE2, 0xE3, 0xE4, 0xE5, 0xE6, 0xE7, 0xE8, 0xE9, 0xEA, 0xF2, 0xF3, 0xF4, 0xF5, 0xF6, 0xF7, 0xF8,
    0xF9, 0xFA,
]];

/// Huffman code (length, bits) per symbol, built from a (bits, vals) table (Annex C).
struct Huffman {
    codes: [(u8, u16); 256],
}

impl Huffman {
    fn new(bits: &[u8; 16], vals: &[u8]) -> Huffman {
        let mut codes = [(0u8, 0u16); 256];
        let mut code = 0u16;
        let mut k = 0;
        for (len_minus_1, &n) in bits.iter().enumerate() {
            for _ in 0..n {
                codes[vals[k] as usize] = (len_minus_1 as u8 + 1, code);
                code += 1;
                k += 1;
            }
            code <<= 1;
        }
        Huffman { codes }
    }
}

struct BitWriter {
    out: Vec<u8>,
    acc: u32,
    n: u32,
}

impl BitWriter {
    fn put(&mut self, len: u8, bits: u16) {
        for i in (0..len).rev() {
            self.acc = (self.acc << 1) | ((bits >> i) & 1) as u32;
            self.n += 1;
            if self.n == 8 {
                let byte = self.acc as u8;
                self.out.push(byte);
                if byte == 0xFF {
                    self.out.push(0x00); // byte stuffing
                }
                self.acc = 0;
                self.n = 0;
            }
        }
    }
    fn flush(&mut self) {
        while self.n != 0 {
            self.put(1, 1); // pad with ones
        }
    }
}

/// (size category, value bits) of a DC difference or AC coefficient.
fn category(v: i32) -> (u8, u16) {
    let size = 32 - v.unsigned_abs().leading_zeros();
    let bits = if v < 0 { v - 1 } else { v } as u32 & ((1u32 << size) - 1);
    (size as u8, bits as u16)
}

/// IJG quality scaling of a standard table (1 = worst, 100 = best).
fn scaled_table(std: &[u16; 64], quality: u8) -> [u16; 64] {
    let q = quality.clamp(1, 100) as u32;
    let scale = if q < 50 { 5000 / q } else { 200 - 2 * q };
    std.map(|v| ((v as u32 * scale + 50) / 100).clamp(1, 255) as u16)
}

fn dct_basis() -> [[f64; 8]; 8] {
    let mut c = [[0.0; 8]; 8];
    for (u, row) in c.iter_mut().enumerate() {
        let cu = if u == 0 {
            std::f64::consts::FRAC_1_SQRT_2
        } else {
            1.0
        };
        for (x, v) in row.iter_mut().enumerate() {
            *v = 0.5 * cu * (((2 * x + 1) * u) as f64 * std::f64::consts::PI / 16.0).cos();
        }
    }
    c
}

/// Forward DCT of one level-shifted block (natural order), quantized.
fn fdct_quant(block: &[f64; 64], basis: &[[f64; 8]; 8], q: &[u16; 64]) -> [i32; 64] {
    let mut tmp = [0.0; 64];
    for y in 0..8 {
        for u in 0..8 {
            tmp[y * 8 + u] = (0..8).map(|x| basis[u][x] * block[y * 8 + x]).sum();
        }
    }
    let mut out = [0i32; 64];
    for v in 0..8 {
        for u in 0..8 {
            let f: f64 = (0..8).map(|y| basis[v][y] * tmp[y * 8 + u]).sum();
            out[v * 8 + u] = (f / q[v * 8 + u] as f64).round() as i32;
        }
    }
    out
}

fn encode_block(
    w: &mut BitWriter,
    coef: &[i32; 64],
    prev_dc: &mut i32,
    dc: &Huffman,
    ac: &Huffman,
) {
    let (size, bits) = category(coef[0] - *prev_dc);
    *prev_dc = coef[0];
    let (l, c) = dc.codes[size as usize];
    w.put(l, c);
    w.put(size, bits);
    let mut run = 0u8;
    for &k in &ZIGZAG[1..] {
        let v = coef[k];
        if v == 0 {
            run += 1;
            continue;
        }
        while run > 15 {
            let (l, c) = ac.codes[0xF0];
            w.put(l, c);
            run -= 16;
        }
        let (size, bits) = category(v);
        let (l, c) = ac.codes[((run << 4) | size) as usize];
        w.put(l, c);
        w.put(size, bits);
        run = 0;
    }
    if run > 0 {
        let (l, c) = ac.codes[0x00];
        w.put(l, c);
    }
}

fn segment(out: &mut Vec<u8>, marker: u8, body: &[u8]) {
    out.extend_from_slice(&[0xFF, marker]);
    out.extend_from_slice(&((body.len() + 2) as u16).to_be_bytes());
    out.extend_from_slice(body);
}

/// Encode packed RGB8 (`width * height * 3` bytes) as a baseline 4:2:0 JFIF JPEG.
pub fn encode_rgb420(rgb: &[u8], width: usize, height: usize, quality: u8) -> Vec<u8> {
    assert_eq!(rgb.len(), width * height * 3, "RGB buffer size");
    let (wq, hq) = (u16::try_from(width), u16::try_from(height));
    let (Ok(w16), Ok(h16)) = (wq, hq) else {
        panic!("JPEG frames are at most 65535 px on a side");
    };
    let tables = [
        scaled_table(&STD_LUMA_Q, quality),
        scaled_table(&STD_CHROMA_Q, quality),
    ];
    let mut out = Vec::with_capacity(8192);
    out.extend_from_slice(&[0xFF, 0xD8]);
    segment(
        &mut out,
        0xE0,
        b"JFIF\0\x01\x01\x00\x00\x01\x00\x01\x00\x00",
    );
    let mut dqt = Vec::with_capacity(130);
    for (id, t) in tables.iter().enumerate() {
        dqt.push(id as u8);
        dqt.extend(ZIGZAG.iter().map(|&k| t[k] as u8));
    }
    segment(&mut out, 0xDB, &dqt);
    let mut sof = vec![8];
    sof.extend_from_slice(&h16.to_be_bytes());
    sof.extend_from_slice(&w16.to_be_bytes());
    sof.extend_from_slice(&[3, 1, 0x22, 0, 2, 0x11, 1, 3, 0x11, 1]);
    segment(&mut out, 0xC0, &sof);
    let mut dht = Vec::new();
    for id in 0..2 {
        dht.push(id as u8);
        dht.extend_from_slice(&DC_BITS[id]);
        dht.extend_from_slice(&DC_VALS);
        dht.push(0x10 | id as u8);
        dht.extend_from_slice(&AC_BITS[id]);
        dht.extend_from_slice(&AC_VALS[id]);
    }
    segment(&mut out, 0xC4, &dht);
    segment(&mut out, 0xDA, &[3, 1, 0x00, 2, 0x11, 3, 0x11, 0, 63, 0]);

    let dc = [
        Huffman::new(&DC_BITS[0], &DC_VALS),
        Huffman::new(&DC_BITS[1], &DC_VALS),
    ];
    let ac = [
        Huffman::new(&AC_BITS[0], &AC_VALS[0]),
        Huffman::new(&AC_BITS[1], &AC_VALS[1]),
    ];
    let basis = dct_basis();
    // JFIF colour conversion; edges replicate so any size works.
    let px = |x: usize, y: usize| {
        let i = (y.min(height - 1) * width + x.min(width - 1)) * 3;
        let (r, g, b) = (rgb[i] as f64, rgb[i + 1] as f64, rgb[i + 2] as f64);
        [
            0.299 * r + 0.587 * g + 0.114 * b,
            -0.168_736 * r - 0.331_264 * g + 0.5 * b + 128.0,
            0.5 * r - 0.418_688 * g - 0.081_312 * b + 128.0,
        ]
    };
    let mut w = BitWriter { out, acc: 0, n: 0 };
    let mut prev = [0i32; 3];
    for my in (0..height).step_by(16) {
        for mx in (0..width).step_by(16) {
            let mut cb = [0.0; 64];
            let mut cr = [0.0; 64];
            for by in 0..2 {
                for bx in 0..2 {
                    let mut yb = [0.0; 64];
                    for j in 0..8 {
                        for i in 0..8 {
                            let (x, y) = (mx + bx * 8 + i, my + by * 8 + j);
                            let c = px(x, y);
                            yb[j * 8 + i] = c[0] - 128.0;
                            // Chroma: the mean of each 2x2 pixel group.
                            let k = (by * 4 + j / 2) * 8 + bx * 4 + i / 2;
                            cb[k] += 0.25 * c[1];
                            cr[k] += 0.25 * c[2];
                        }
                    }
                    let coef = fdct_quant(&yb, &basis, &tables[0]);
                    encode_block(&mut w, &coef, &mut prev[0], &dc[0], &ac[0]);
                }
            }
            for (ci, block) in [(1, cb), (2, cr)] {
                let shifted = block.map(|v| v - 128.0);
                let coef = fdct_quant(&shifted, &basis, &tables[1]);
                encode_block(&mut w, &coef, &mut prev[ci], &dc[1], &ac[1]);
            }
        }
    }
    w.flush();
    let mut out = w.out;
    out.extend_from_slice(&[0xFF, 0xD9]);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decodes_back_close_to_the_input() {
        // A gradient with a hard-edged red disc: colour, edges and smooth parts.
        let (w, h) = (48, 32);
        let mut rgb = Vec::new();
        for y in 0..h {
            for x in 0..w {
                let inside = (x as i32 - 20).pow(2) + (y as i32 - 16).pow(2) < 100;
                let c = if inside {
                    [200, 30, 20]
                } else {
                    [(x * 5) as u8, (y * 7) as u8, 120]
                };
                rgb.extend_from_slice(&c);
            }
        }
        let jpeg = encode_rgb420(&rgb, w, h, 90);
        assert_eq!(&jpeg[..4], &[0xFF, 0xD8, 0xFF, 0xE0]);
        let back = image::load_from_memory(&jpeg).unwrap().to_rgb8();
        assert_eq!((back.width(), back.height()), (w as u32, h as u32));
        let mse: f64 = back
            .as_raw()
            .iter()
            .zip(&rgb)
            .map(|(&a, &b)| (a as f64 - b as f64).powi(2))
            .sum::<f64>()
            / rgb.len() as f64;
        let psnr = 10.0 * (255.0f64 * 255.0 / mse).log10();
        // 4:2:0 halves chroma resolution, so the saturated disc edge costs some PSNR.
        assert!(psnr > 26.0, "PSNR {psnr:.1} dB");
        // The centre of the disc is still red.
        let p = back.get_pixel(20, 16);
        assert!(p[0] > 170 && p[1] < 70 && p[2] < 70, "{p:?}");
        // A smooth grey gradient comes back almost exactly.
        let grey: Vec<u8> = (0..w * h).flat_map(|i| [(i % w * 4) as u8; 3]).collect();
        let back = image::load_from_memory(&encode_rgb420(&grey, w, h, 90))
            .unwrap()
            .to_rgb8();
        let max_err = back
            .as_raw()
            .iter()
            .zip(&grey)
            .map(|(&a, &b)| (a as i32 - b as i32).abs())
            .max();
        assert!(max_err.unwrap() <= 4, "{max_err:?}");
    }

    #[test]
    fn categories() {
        assert_eq!(category(0), (0, 0));
        assert_eq!(category(1), (1, 1));
        assert_eq!(category(-1), (1, 0));
        assert_eq!(category(5), (3, 5));
        assert_eq!(category(-5), (3, 2));
    }
}
