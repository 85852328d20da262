//! Figures for papers, drawn with `plotters` and written as PNG and SVG, each readable
//! without the docs:
//!
//! - [`attention_map`]: the sequential attention map M (x: the attended past frame, y: the
//!   query frame, both in frames with a second scale in seconds), the subtask bands named along
//!   both axes, a colour bar, a title naming the episode and the model;
//! - [`subtask_matrix`]: the subtask-averaged attention S, rows the query subtask, columns the
//!   attended one, every cell's value printed, a colour bar;
//! - [`gaze_strip`]: frames with the human (white), model (blue) and baseline (orange) gaze
//!   rings, each frame captioned, a legend naming the three;
//! - [`attended_pairs`]: each query frame beside the frame its attention weights most;
//! - [`rate_bars`]: grouped success-rate bars with 95 % intervals (`gazeline sim`'s figure).
//!
//! Text uses the DejaVu Sans font bundled in `assets/` (registered once, as `sans-serif`), so a
//! machine without fonts draws the same pixels. A figure is drawn twice, on plotters' bitmap
//! backend and on its SVG backend; pictures in it (camera frames, the heatmap of M) are blitted
//! into the bitmap and embedded in the SVG as `<image>` elements beneath everything else, since
//! plotters' own SVG bitmap embedding would need a second version of the `image` crate. Both
//! files come out byte-identical for the same data.

mod bars;
mod frames;
mod maps;

use std::path::{Path, PathBuf};

use image::RgbImage;
use plotters::backend::{BitMapBackend, DrawingBackend, SVGBackend};
use plotters::coord::ranged1d::{KeyPointHint, NoDefaultFormatting, Ranged, ValueFormatter};
use plotters::coord::Shift;
use plotters::prelude::{BitMapElement, DrawingArea, IntoDrawingArea, RGBColor, WHITE};

use gazeline_base::error::{Error, Result};
use gazeline_base::fsutil::write_bytes_atomic;

pub use bars::{rate_bars, RateBars, RateSeries};
pub use bars::{series_colour, SERIES_COLOURS};
pub use frames::{attended_pairs, gaze_strip, AttendedPair, AttendedPairs, GazeStrip, StripFrame};
pub use maps::{attention_map, subtask_matrix, AttentionMap, SubtaskMatrix};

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

/// The colour of subtask `k` (grey past the fourth).
pub fn subtask_colour(k: usize) -> [u8; 3] {
    SUBTASK_COLOURS.get(k).copied().unwrap_or([128, 128, 128])
}

/// A subtask name as a figure prints it: `green_pick` -> `green pick`.
pub fn display_name(name: &str) -> String {
    name.replace('_', " ")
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

/// Text on a light background: black on the bright end of viridis, white on the dark end.
pub fn ink_on(background: [u8; 3]) -> [u8; 3] {
    let luma = 0.299 * f64::from(background[0])
        + 0.587 * f64::from(background[1])
        + 0.114 * f64::from(background[2]);
    if luma > 140.0 {
        [0, 0, 0]
    } else {
        [255, 255, 255]
    }
}

/// A pixel rectangle of a figure: `x0..x1`, `y0..y1`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PxRect {
    pub x0: i32,
    pub y0: i32,
    pub x1: i32,
    pub y1: i32,
}

impl PxRect {
    pub fn width(&self) -> u32 {
        (self.x1 - self.x0).max(0) as u32
    }
    pub fn height(&self) -> u32 {
        (self.y1 - self.y0).max(0) as u32
    }
}

/// One figure, drawn: the pixels (PNG) and the SVG text, with where its parts landed.
#[derive(Debug, Clone)]
pub struct Figure {
    pub image: RgbImage,
    pub svg: String,
    /// Named pixel rectangles of the figure's parts (`data`: the heatmap, the cells or the bar
    /// plot; `colour_bar`; `legend`; `frame 3` ...), for callers that annotate or check it.
    pub regions: Vec<(String, PxRect)>,
}

impl Figure {
    /// The rectangle named `name`, if the figure has one.
    pub fn region(&self, name: &str) -> Option<PxRect> {
        self.regions
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, r)| *r)
    }

    /// PNG bytes (the `image` crate's encoder: deterministic for the same pixels).
    pub fn png_bytes(&self) -> std::result::Result<Vec<u8>, String> {
        png_bytes(&self.image)
    }

    /// Writes `dir/NAME.png` and `dir/NAME.svg`, each atomically; returns both paths.
    pub fn write(&self, dir: &Path, name: &str) -> Result<[PathBuf; 2]> {
        let png = dir.join(format!("{name}.png"));
        let svg = dir.join(format!("{name}.svg"));
        let bytes = self.png_bytes().map_err(|e| Error::invalid(&png, e))?;
        write_bytes_atomic(&png, &bytes)?;
        write_bytes_atomic(&svg, self.svg.as_bytes())?;
        Ok([png, svg])
    }
}

/// PNG bytes of an RGB image.
pub fn png_bytes(img: &RgbImage) -> std::result::Result<Vec<u8>, String> {
    let mut out = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png)
        .map_err(|e| e.to_string())?;
    Ok(out)
}

/// The bundled font, registered with plotters once per process.
const FONT: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");
pub(crate) const FAMILY: &str = "sans-serif";

fn register_font() -> std::result::Result<(), String> {
    static REGISTERED: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| {
        plotters::style::register_font(FAMILY, plotters::style::FontStyle::Normal, FONT).is_ok()
    });
    if ok {
        Ok(())
    } else {
        Err("the bundled font DejaVuSans.ttf does not parse".to_string())
    }
}

pub(crate) fn rgb(c: [u8; 3]) -> RGBColor {
    RGBColor(c[0], c[1], c[2])
}

/// A linear axis whose ticks are given (plotters picks its own otherwise), labelled by the
/// mesh's formatter.
#[derive(Debug, Clone)]
pub(crate) struct Axis {
    pub lo: f64,
    pub hi: f64,
    pub ticks: Vec<f64>,
}

impl Axis {
    pub(crate) fn new(range: std::ops::Range<f64>, ticks: Vec<f64>) -> Axis {
        Axis {
            lo: range.start,
            hi: range.end,
            ticks,
        }
    }
}

impl Ranged for Axis {
    type FormatOption = NoDefaultFormatting;
    type ValueType = f64;

    fn map(&self, v: &f64, limit: (i32, i32)) -> i32 {
        if self.hi == self.lo {
            return (limit.0 + limit.1) / 2;
        }
        let logic = (v - self.lo) / (self.hi - self.lo);
        let actual = f64::from(limit.1 - limit.0);
        limit.0 + (actual * logic).round() as i32
    }

    fn key_points<Hint: KeyPointHint>(&self, _hint: Hint) -> Vec<f64> {
        self.ticks.clone()
    }

    fn range(&self) -> std::ops::Range<f64> {
        self.lo..self.hi
    }
}

impl ValueFormatter<f64> for Axis {
    fn format(v: &f64) -> String {
        format!("{v}")
    }
}

/// A plotters error as text.
pub(crate) fn err<E: std::fmt::Display>(e: E) -> String {
    e.to_string()
}

pub(crate) type DrawResult = std::result::Result<(), String>;

/// How a picture in a figure is stored in the SVG: lossless, or as a JPEG (camera frames).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Picture {
    Lossless,
    Photo,
}

/// What a drawing function draws on: pictures go into the bitmap directly, or are collected
/// for the SVG; regions are recorded for [`Figure::regions`].
pub(crate) struct Canvas {
    svg: bool,
    pictures: Vec<(PxRect, RgbImage, Picture)>,
    regions: Vec<(String, PxRect)>,
}

impl Canvas {
    /// Puts `img` scaled (nearest neighbour) onto `rect`. Call it before drawing anything that
    /// overlaps `rect`: in the SVG every picture lies beneath all other elements.
    pub(crate) fn picture<DB: DrawingBackend>(
        &mut self,
        root: &DrawingArea<DB, Shift>,
        rect: PxRect,
        img: &RgbImage,
        kind: Picture,
    ) -> DrawResult {
        let (w, h) = (rect.width(), rect.height());
        if w == 0 || h == 0 {
            return Ok(());
        }
        // Scaled here for the SVG too, so that every viewer shows M's cells as the PNG does
        // (not all of them honour `image-rendering: pixelated`).
        let scaled = if img.dimensions() == (w, h) {
            img.clone()
        } else {
            image::imageops::resize(img, w, h, image::imageops::FilterType::Nearest)
        };
        if self.svg {
            self.pictures.push((rect, scaled, kind));
            return Ok(());
        }
        let el = BitMapElement::with_owned_buffer((rect.x0, rect.y0), (w, h), scaled.into_raw())
            .ok_or("picture buffer of the wrong size")?;
        root.draw(&el).map_err(err)
    }

    pub(crate) fn region(&mut self, name: impl Into<String>, rect: PxRect) {
        self.regions.push((name.into(), rect));
    }
}

/// A figure: its size and how it is drawn on any plotters backend. The background is white
/// already; `draw` must not fill it.
pub(crate) trait Draw {
    fn size(&self) -> (u32, u32);
    fn draw<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, Shift>,
        canvas: &mut Canvas,
    ) -> DrawResult;
}

/// Draws `fig` on the bitmap backend and on the SVG backend.
pub(crate) fn render<D: Draw>(fig: &D) -> std::result::Result<Figure, String> {
    register_font()?;
    let (w, h) = fig.size();
    let mut buf = vec![255u8; w as usize * h as usize * 3];
    let regions;
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let mut canvas = Canvas {
            svg: false,
            pictures: Vec::new(),
            regions: Vec::new(),
        };
        fig.draw(&root, &mut canvas)?;
        root.present().map_err(err)?;
        regions = canvas.regions;
    }
    let mut svg = String::new();
    let pictures;
    {
        let root = SVGBackend::with_string(&mut svg, (w, h)).into_drawing_area();
        let mut canvas = Canvas {
            svg: true,
            pictures: Vec::new(),
            regions: Vec::new(),
        };
        fig.draw(&root, &mut canvas)?;
        root.present().map_err(err)?;
        pictures = canvas.pictures;
    }
    let svg = with_background_and_pictures(svg, (w, h), &pictures)?;
    let image = RgbImage::from_raw(w, h, buf).ok_or("figure buffer of the wrong size")?;
    Ok(Figure {
        image,
        svg,
        regions,
    })
}

/// Inserts, right after the opening `<svg>` tag, the white background and the pictures as
/// `<image>` elements with base64 data, so everything plotters drew lies on top of them.
fn with_background_and_pictures(
    svg: String,
    (w, h): (u32, u32),
    pictures: &[(PxRect, RgbImage, Picture)],
) -> std::result::Result<String, String> {
    let open = svg
        .find("<svg")
        .and_then(|start| svg[start..].find('>').map(|end| start + end + 1))
        .ok_or("plotters wrote no <svg> element")?;
    let mut layer = format!(
        "\n<rect x=\"0\" y=\"0\" width=\"{w}\" height=\"{h}\" fill=\"#FFFFFF\" stroke=\"none\"/>"
    );
    if !pictures.is_empty() {
        layer.push_str("\n<g xmlns:xlink=\"http://www.w3.org/1999/xlink\">");
        for (rect, img, kind) in pictures {
            let (mime, bytes) = match kind {
                Picture::Lossless => ("image/png", png_bytes(img)?),
                Picture::Photo => ("image/jpeg", jpeg_bytes(img)?),
            };
            layer.push_str(&format!(
                "\n<image x=\"{}\" y=\"{}\" width=\"{}\" height=\"{}\" preserveAspectRatio=\"none\" xlink:href=\"data:{mime};base64,{}\"/>",
                rect.x0,
                rect.y0,
                rect.width(),
                rect.height(),
                base64(&bytes)
            ));
        }
        layer.push_str("\n</g>");
    }
    let mut out = String::with_capacity(svg.len() + layer.len());
    out.push_str(&svg[..open]);
    out.push_str(&layer);
    out.push_str(&svg[open..]);
    Ok(out)
}

fn jpeg_bytes(img: &RgbImage) -> std::result::Result<Vec<u8>, String> {
    let mut out = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 90)
        .encode_image(img)
        .map_err(|e| e.to_string())?;
    Ok(out)
}

/// Standard base64 with padding (RFC 4648), for the SVG's data URLs.
fn base64(bytes: &[u8]) -> String {
    const A: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for chunk in bytes.chunks(3) {
        let b = [
            chunk[0],
            chunk.get(1).copied().unwrap_or(0),
            chunk.get(2).copied().unwrap_or(0),
        ];
        let n = (u32::from(b[0]) << 16) | (u32::from(b[1]) << 8) | u32::from(b[2]);
        for k in 0..4 {
            if k <= chunk.len() {
                out.push(A[(n >> (18 - 6 * k) & 63) as usize] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn base64_matches_rfc_4648() {
        assert_eq!(base64(b""), "");
        assert_eq!(base64(b"f"), "Zg==");
        assert_eq!(base64(b"fo"), "Zm8=");
        assert_eq!(base64(b"foo"), "Zm9v");
        assert_eq!(base64(b"foobar"), "Zm9vYmFy");
    }

    #[test]
    fn viridis_ends_and_ink() {
        assert_eq!(viridis(0.0), [68, 1, 84]);
        assert_eq!(viridis(1.0), [253, 231, 37]);
        assert_eq!(viridis(f64::NAN), [68, 1, 84]);
        assert_eq!(ink_on(viridis(0.0)), [255, 255, 255]);
        assert_eq!(ink_on(viridis(1.0)), [0, 0, 0]);
    }
}
