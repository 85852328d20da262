//! Decoding stored frames for the statistics, and the 64x64 global images of the training
//! shards (made once at export, so training never resizes).

use image::imageops::FilterType;
use image::RgbImage;

use super::stats::PixelStats;

/// Side of the global image the gaze and policy models take: each eye's whole stored frame,
/// resized to 64x64 RGB.
pub const GLOBAL_SIDE_PX: u32 = 64;
/// Bytes of one global image: RGB8, rows top to bottom, interleaved channels (HWC).
pub const GLOBAL_BYTES: usize = (GLOBAL_SIDE_PX * GLOBAL_SIDE_PX * 3) as usize;

/// One eye's frame, decoded: its pixel statistics and, when asked, its global image.
pub struct FrameImage {
    pub stats: PixelStats,
    pub global: Option<Vec<u8>>,
    pub global_stats: PixelStats,
}

/// Decode JPEG/PNG bytes to RGB8, checking the size the dataset declares.
pub fn decode_rgb8(bytes: &[u8], width_px: u32, height_px: u32) -> Result<RgbImage, String> {
    let img = image::load_from_memory(bytes)
        .map_err(|e| format!("image does not decode: {e}"))?
        .to_rgb8();
    if img.width() != width_px || img.height() != height_px {
        return Err(format!(
            "image is {}x{}, expected {width_px}x{height_px} (the dataset's frame size)",
            img.width(),
            img.height()
        ));
    }
    Ok(img)
}

/// The 64x64 global image: the mean of each block when the size is a multiple of 64 (256x256
/// gives exact 4x4 box averages, what OpenCV's INTER_AREA and PIL's BOX give), else a
/// triangle (bilinear) filter.
pub fn global_image(img: &RgbImage) -> Vec<u8> {
    let side = GLOBAL_SIDE_PX;
    let (w, h) = img.dimensions();
    if w % side == 0 && h % side == 0 {
        let (fx, fy) = (w / side, h / side);
        let area = fx * fy;
        let mut out = Vec::with_capacity(GLOBAL_BYTES);
        for gy in 0..side {
            for gx in 0..side {
                let mut sum = [0u32; 3];
                for y in gy * fy..(gy + 1) * fy {
                    for x in gx * fx..(gx + 1) * fx {
                        let p = img.get_pixel(x, y).0;
                        for c in 0..3 {
                            sum[c] += u32::from(p[c]);
                        }
                    }
                }
                // Round half up.
                out.extend(sum.map(|s| ((s + area / 2) / area) as u8));
            }
        }
        out
    } else {
        image::imageops::resize(img, side, side, FilterType::Triangle).into_raw()
    }
}

/// Decode one stored frame, count its pixels, and make its global image if `with_global`.
pub fn analyze(
    bytes: &[u8],
    width_px: u32,
    height_px: u32,
    with_global: bool,
) -> Result<FrameImage, String> {
    let img = decode_rgb8(bytes, width_px, height_px)?;
    let mut stats = PixelStats::default();
    stats.push_rgb8(img.as_raw());
    let mut global_stats = PixelStats::default();
    let global = with_global.then(|| {
        let g = global_image(&img);
        global_stats.push_rgb8(&g);
        g
    });
    Ok(FrameImage {
        stats,
        global,
        global_stats,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_average_of_a_256_frame() {
        // Left half 0, right half 255 except one 4x4 block at the top-left of value 100..115.
        let mut img = RgbImage::new(256, 256);
        for (x, y, p) in img.enumerate_pixels_mut() {
            let v = if x < 4 && y < 4 {
                (100 + y * 4 + x) as u8
            } else if x >= 128 {
                255
            } else {
                0
            };
            *p = image::Rgb([v, v / 2, 7]);
        }
        let g = global_image(&img);
        assert_eq!(g.len(), GLOBAL_BYTES);
        // Block (0, 0): mean of 100..=115 = 107.5, rounded half up to 108; green 50..57 twice: 53.5 -> 54.
        assert_eq!(&g[0..3], &[108, 54, 7]);
        // Block (32, 0) is the first of the right half.
        assert_eq!(&g[32 * 3..32 * 3 + 3], &[255, 127, 7]);
        assert_eq!(&g[31 * 3..31 * 3 + 3], &[0, 0, 7]);
    }
}
