//! PNG figures for papers: the sequential attention map, the subtask-averaged attention with
//! its values, a strip of frames with the three gazes, and attended-scene pairs. Drawn here
//! pixel by pixel (no plotting stack): subtasks are shown by coloured bars along the axes in
//! the task's order, documented in `docs/analysis.md`.

use image::{Rgb, RgbImage};

/// The paper's colours: human gaze white, the model blue, baselines orange.
pub const HUMAN: [u8; 3] = [255, 255, 255];
pub const MODEL: [u8; 3] = [40, 110, 255];
pub const BASELINE: [u8; 3] = [255, 150, 20];

/// Subtask colours in task order (green pick/place light/dark green, red pick/place).
pub const SUBTASK_COLOURS: [[u8; 3]; 4] = [
    [120, 220, 120],
    [20, 130, 40],
    [250, 130, 130],
    [190, 20, 30],
];

fn subtask_colour(k: usize) -> [u8; 3] {
    SUBTASK_COLOURS.get(k).copied().unwrap_or([128, 128, 128])
}

/// Viridis, linear between nine samples of matplotlib's map.
pub fn viridis(v: f64) -> [u8; 3] {
    const C: [[f64; 3]; 9] = [
        [68.0, 1.0, 84.0],
        [71.0, 44.0, 122.0],
        [59.0, 81.0, 139.0],
        [44.0, 113.0, 142.0],
        [33.0, 144.0, 141.0],
        [39.0, 173.0, 129.0],
        [92.0, 200.0, 99.0],
        [170.0, 220.0, 50.0],
        [253.0, 231.0, 37.0],
    ];
    let x = if v.is_finite() {
        v.clamp(0.0, 1.0)
    } else {
        0.0
    } * 8.0;
    let i = (x.floor() as usize).min(7);
    let f = x - i as f64;
    let mut out = [0u8; 3];
    for c in 0..3 {
        out[c] = (C[i][c] + (C[i + 1][c] - C[i][c]) * f).round() as u8;
    }
    out
}

/// The 3x5 pixel font: digits, upper-case letters and `% . - = /` (the cells' values, the
/// simulator's figure labels).
fn glyph(c: char) -> Option<[u8; 5]> {
    Some(match c {
        '0' => [0b111, 0b101, 0b101, 0b101, 0b111],
        '1' => [0b010, 0b110, 0b010, 0b010, 0b111],
        '2' => [0b111, 0b001, 0b111, 0b100, 0b111],
        '3' => [0b111, 0b001, 0b111, 0b001, 0b111],
        '4' => [0b101, 0b101, 0b111, 0b001, 0b001],
        '5' => [0b111, 0b100, 0b111, 0b001, 0b111],
        '6' => [0b111, 0b100, 0b111, 0b101, 0b111],
        '7' => [0b111, 0b001, 0b010, 0b010, 0b010],
        '8' => [0b111, 0b101, 0b111, 0b101, 0b111],
        '9' => [0b111, 0b101, 0b111, 0b001, 0b111],
        'A' => [0b010, 0b101, 0b111, 0b101, 0b101],
        'B' => [0b110, 0b101, 0b110, 0b101, 0b110],
        'C' => [0b011, 0b100, 0b100, 0b100, 0b011],
        'D' => [0b110, 0b101, 0b101, 0b101, 0b110],
        'E' => [0b111, 0b100, 0b110, 0b100, 0b111],
        'F' => [0b111, 0b100, 0b110, 0b100, 0b100],
        'G' => [0b011, 0b100, 0b101, 0b101, 0b011],
        'H' => [0b101, 0b101, 0b111, 0b101, 0b101],
        'I' => [0b111, 0b010, 0b010, 0b010, 0b111],
        'J' => [0b001, 0b001, 0b001, 0b101, 0b010],
        'K' => [0b101, 0b110, 0b100, 0b110, 0b101],
        'L' => [0b100, 0b100, 0b100, 0b100, 0b111],
        'M' => [0b101, 0b111, 0b111, 0b101, 0b101],
        'N' => [0b110, 0b101, 0b101, 0b101, 0b101],
        'O' => [0b010, 0b101, 0b101, 0b101, 0b010],
        'P' => [0b110, 0b101, 0b110, 0b100, 0b100],
        'Q' => [0b010, 0b101, 0b101, 0b110, 0b011],
        'R' => [0b110, 0b101, 0b110, 0b101, 0b101],
        'S' => [0b011, 0b100, 0b010, 0b001, 0b110],
        'T' => [0b111, 0b010, 0b010, 0b010, 0b010],
        'U' => [0b101, 0b101, 0b101, 0b101, 0b111],
        'V' => [0b101, 0b101, 0b101, 0b101, 0b010],
        'W' => [0b101, 0b101, 0b111, 0b111, 0b101],
        'X' => [0b101, 0b101, 0b010, 0b101, 0b101],
        'Y' => [0b101, 0b101, 0b010, 0b010, 0b010],
        'Z' => [0b111, 0b001, 0b010, 0b100, 0b111],
        '%' => [0b101, 0b001, 0b010, 0b100, 0b101],
        '.' => [0b000, 0b000, 0b000, 0b000, 0b010],
        '-' => [0b000, 0b000, 0b111, 0b000, 0b000],
        '=' => [0b000, 0b111, 0b000, 0b111, 0b000],
        '/' => [0b001, 0b001, 0b010, 0b100, 0b100],
        _ => return None,
    })
}

/// Draws `text` with its top-left at (x, y), each font pixel `scale` pixels.
pub fn draw_text(img: &mut RgbImage, x: u32, y: u32, text: &str, scale: u32, colour: [u8; 3]) {
    for (k, c) in text.chars().enumerate() {
        let Some(g) = glyph(c) else { continue };
        let gx = x + k as u32 * 4 * scale;
        for (row, bits) in g.iter().enumerate() {
            for col in 0..3 {
                if bits & (0b100 >> col) != 0 {
                    fill_rect(
                        img,
                        gx + col * scale,
                        y + row as u32 * scale,
                        scale,
                        scale,
                        colour,
                    );
                }
            }
        }
    }
}

pub fn fill_rect(img: &mut RgbImage, x: u32, y: u32, w: u32, h: u32, colour: [u8; 3]) {
    for yy in y..(y + h).min(img.height()) {
        for xx in x..(x + w).min(img.width()) {
            img.put_pixel(xx, yy, Rgb(colour));
        }
    }
}

/// A ring of radius `r` (2 px thick, dark outline) centred on (cx, cy).
pub fn draw_marker(img: &mut RgbImage, cx: f32, cy: f32, r: f32, colour: [u8; 3]) {
    let (w, h) = img.dimensions();
    let reach = (r + 3.0).ceil() as i64;
    for dy in -reach..=reach {
        for dx in -reach..=reach {
            let (x, y) = (cx.round() as i64 + dx, cy.round() as i64 + dy);
            if x < 0 || y < 0 || x >= w as i64 || y >= h as i64 {
                continue;
            }
            let d = ((dx * dx + dy * dy) as f32).sqrt();
            if (d - r).abs() <= 1.0 {
                img.put_pixel(x as u32, y as u32, Rgb(colour));
            } else if (d - r).abs() <= 2.0 {
                img.put_pixel(x as u32, y as u32, Rgb([20, 20, 20]));
            }
        }
    }
}

/// Colour bars along the top and left edges marking which subtask each row/column is in.
fn axis_bars(
    img: &mut RgbImage,
    offset: u32,
    cell: u32,
    segs: &[std::ops::Range<usize>],
    bar: u32,
) {
    for (k, seg) in segs.iter().enumerate() {
        let c = subtask_colour(k);
        let (a, b) = (seg.start as u32 * cell, seg.end as u32 * cell);
        fill_rect(img, offset + a, 0, b - a, bar, c);
        fill_rect(img, 0, offset + a, bar, b - a, c);
    }
}

/// M as a heatmap, `cell` pixels per step, with white lines at subtask starts and subtask
/// colour bars along the axes (rows: target step, columns: source step).
pub fn attention_map(m: &[Vec<f32>], segs: &[std::ops::Range<usize>], cell: u32) -> RgbImage {
    let l = m.len() as u32;
    let bar = 8;
    let off = bar + 2;
    let mut img = RgbImage::from_pixel(off + l * cell, off + l * cell, Rgb([255, 255, 255]));
    for (i, row) in m.iter().enumerate() {
        for (j, v) in row.iter().enumerate() {
            fill_rect(
                &mut img,
                off + j as u32 * cell,
                off + i as u32 * cell,
                cell,
                cell,
                viridis(*v as f64),
            );
        }
    }
    for seg in segs.iter().skip(1) {
        let p = off + seg.start as u32 * cell;
        fill_rect(&mut img, p, off, 1, l * cell, [255, 255, 255]);
        fill_rect(&mut img, off, p, l * cell, 1, [255, 255, 255]);
    }
    axis_bars(&mut img, off, cell, segs, bar);
    img
}

/// S (targets as rows, sources as columns), `cell` pixels per entry, the value printed in each.
pub fn subtask_matrix(s: &[Vec<Option<f64>>], cell: u32) -> RgbImage {
    let k = s.len() as u32;
    let bar = 12;
    let off = bar + 2;
    let mut img = RgbImage::from_pixel(off + k * cell, off + k * cell, Rgb([255, 255, 255]));
    let segs: Vec<_> = (0..k as usize).map(|i| i..i + 1).collect();
    for (t, row) in s.iter().enumerate() {
        for (j, v) in row.iter().enumerate() {
            let (x, y) = (off + j as u32 * cell, off + t as u32 * cell);
            match v {
                Some(v) => {
                    fill_rect(&mut img, x, y, cell, cell, viridis(*v));
                    let text = format!("{v:.2}");
                    let scale = (cell / 24).max(1);
                    let tw = text.len() as u32 * 4 * scale;
                    let ink = if *v > 0.6 { [0, 0, 0] } else { [255, 255, 255] };
                    draw_text(
                        &mut img,
                        x + cell.saturating_sub(tw) / 2,
                        y + cell / 2 - 2 * scale,
                        &text,
                        scale,
                        ink,
                    );
                }
                None => fill_rect(&mut img, x, y, cell, cell, [200, 200, 200]),
            }
        }
    }
    axis_bars(&mut img, off, cell, &segs, bar);
    img
}

/// Frames side by side with markers: human (white), model (blue), baselines (orange).
pub struct StripFrame<'a> {
    pub image: &'a RgbImage,
    pub human: Option<[f32; 2]>,
    pub model: [f32; 2],
    pub baselines: Vec<[f32; 2]>,
}

pub fn gaze_strip(frames: &[StripFrame<'_>]) -> RgbImage {
    let (w, h) = frames.first().map_or((1, 1), |f| f.image.dimensions());
    let gap = 4;
    let n = frames.len() as u32;
    let mut img =
        RgbImage::from_pixel(n * w + (n.saturating_sub(1)) * gap, h, Rgb([255, 255, 255]));
    for (k, f) in frames.iter().enumerate() {
        let x0 = k as u32 * (w + gap);
        image::imageops::replace(&mut img, f.image, x0 as i64, 0);
        for b in &f.baselines {
            draw_marker(&mut img, x0 as f32 + b[0], b[1], 6.0, BASELINE);
        }
        draw_marker(&mut img, x0 as f32 + f.model[0], f.model[1], 6.0, MODEL);
        if let Some(hg) = f.human {
            draw_marker(&mut img, x0 as f32 + hg[0], hg[1], 9.0, HUMAN);
        }
    }
    img
}

/// Rows of (target frame | its most-attended source frame), a bar under each in its subtask's
/// colour.
pub fn attended_pairs(pairs: &[(&RgbImage, usize, &RgbImage, usize)]) -> RgbImage {
    let (w, h) = pairs.first().map_or((1, 1), |p| p.0.dimensions());
    let gap = 6;
    let bar = 8;
    let rows = pairs.len() as u32;
    let mut img = RgbImage::from_pixel(2 * w + gap, rows * (h + bar + gap), Rgb([255, 255, 255]));
    for (r, (target, ts, source, ss)) in pairs.iter().enumerate() {
        let y = r as u32 * (h + bar + gap);
        image::imageops::replace(&mut img, *target, 0, y as i64);
        image::imageops::replace(&mut img, *source, (w + gap) as i64, y as i64);
        fill_rect(&mut img, 0, y + h, w, bar, subtask_colour(*ts));
        fill_rect(&mut img, w + gap, y + h, w, bar, subtask_colour(*ss));
    }
    img
}

/// PNG bytes (the `image` crate's encoder: deterministic for the same pixels).
pub fn png_bytes(img: &RgbImage) -> Result<Vec<u8>, String> {
    let mut out = Vec::new();
    image::DynamicImage::ImageRgb8(img.clone())
        .write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png)
        .map_err(|e| e.to_string())?;
    Ok(out)
}
