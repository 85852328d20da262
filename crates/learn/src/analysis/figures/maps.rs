//! The two attention figures: the sequential attention map M of one episode and the
//! subtask-averaged attention S, each with a colour bar.

use std::ops::Range;

use image::{Rgb, RgbImage};
use plotters::backend::DrawingBackend;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::{
    display_name, err, ink_on, render, rgb, subtask_colour, viridis, Axis, Canvas, Draw,
    DrawResult, Figure, Picture, PxRect, FAMILY,
};

/// The sequential attention map of one episode.
pub struct AttentionMap<'a> {
    /// `m[i][j]`: query frame i, attended frame j (zero above the diagonal).
    pub m: &'a [Vec<f32>],
    /// The subtask segments in frames, in task order; empty when the episode has none.
    pub segments: &'a [Range<usize>],
    /// The subtask names, in the segments' order.
    pub subtasks: &'a [String],
    /// Frames per second, for the axes in seconds.
    pub fps: f64,
    pub episode: &'a str,
    /// The model, as the title names it (`transformer, layer 2`).
    pub model: &'a str,
}

/// The subtask-averaged attention S.
pub struct SubtaskMatrix<'a> {
    /// `values[target][source]`; `None` where no episode had both segments.
    pub values: &'a [Vec<Option<f64>>],
    pub subtasks: &'a [String],
    /// What it averages over, as the title says it (`30 val episodes, transformer`).
    pub over: &'a str,
}

const TITLE: u32 = 20;
const DESC: u32 = 16;
const TICKS: u32 = 14;

/// The map of M: plotters' axes in frames (bottom, left) and seconds (top, right), the
/// subtask bands named along both axes, a colour bar, the legend of the bands.
pub fn attention_map(map: &AttentionMap<'_>) -> Result<Figure, String> {
    render(map)
}

/// S as a matrix of coloured cells with their values, subtask names on both axes.
pub fn subtask_matrix(s: &SubtaskMatrix<'_>) -> Result<Figure, String> {
    render(s)
}

/// Ticks at round numbers of `unit`s from 0 to `max`, about `n` of them.
fn ticks(max: f64, n: usize) -> Vec<f64> {
    if max <= 0.0 {
        return vec![0.0];
    }
    let raw = max / n.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 2.5, 5.0, 10.0]
        .iter()
        .map(|f| f * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    (0..)
        .map(|k| k as f64 * step)
        .take_while(|v| *v <= max + 1e-9)
        .collect()
}

/// M as pixels, one per entry.
fn m_pixels(m: &[Vec<f32>]) -> RgbImage {
    let l = m.len().max(1) as u32;
    let mut img = RgbImage::new(l, l);
    for (i, row) in m.iter().enumerate() {
        for (j, v) in row.iter().enumerate().take(l as usize) {
            img.put_pixel(j as u32, i as u32, Rgb(viridis(f64::from(*v))));
        }
    }
    img
}

/// A vertical colour bar from 0 (bottom) to 1 (top) on `rect`, ticks and `desc` to its right.
fn colour_bar<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    canvas: &mut Canvas,
    rect: PxRect,
    desc: &str,
) -> DrawResult {
    let label_w = 70;
    let area = root.clone().shrink(
        (rect.x0, rect.y0),
        (rect.width() + label_w, rect.height() + 1),
    );
    let mut chart = ChartBuilder::on(&area)
        .right_y_label_area_size(label_w)
        .build_cartesian_2d(
            Axis::new(0.0..1.0, vec![]),
            Axis::new(0.0..1.0, (0..=5).map(|k| f64::from(k) / 5.0).collect()),
        )
        .map_err(err)?;
    const STEPS: usize = 128;
    chart
        .draw_series((0..STEPS).map(|k| {
            let (a, b) = (k as f64 / STEPS as f64, (k + 1) as f64 / STEPS as f64);
            let c = viridis(k as f64 / (STEPS - 1) as f64);
            Rectangle::new([(0.0, a), (1.0, b)], rgb(c).filled())
        }))
        .map_err(err)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .disable_x_axis()
        .set_all_tick_mark_size(5)
        .y_label_formatter(&|v: &f64| format!("{v:.1}"))
        .y_desc(desc)
        .label_style((FAMILY, TICKS))
        .axis_desc_style((FAMILY, DESC))
        .draw()
        .map_err(err)?;
    canvas.region("colour_bar", rect);
    Ok(())
}

/// A row of coloured squares with names, from `x` at `y` (its vertical centre).
pub(crate) fn swatch_legend<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    canvas: &mut Canvas,
    (x, y): (i32, i32),
    heading: &str,
    items: &[(String, [u8; 3])],
) -> DrawResult {
    let style = TextStyle::from((FAMILY, DESC).into_font())
        .color(&BLACK)
        .pos(Pos::new(HPos::Left, VPos::Center));
    root.draw(&Text::new(heading.to_string(), (x, y), style.clone()))
        .map_err(err)?;
    let (hw, _) = root.estimate_text_size(heading, &style).map_err(err)?;
    let mut cx = x + hw as i32 + 14;
    for (k, (name, colour)) in items.iter().enumerate() {
        let sq = PxRect {
            x0: cx,
            y0: y - 8,
            x1: cx + 16,
            y1: y + 8,
        };
        root.draw(&Rectangle::new(
            [(sq.x0, sq.y0), (sq.x1, sq.y1)],
            rgb(*colour).filled(),
        ))
        .map_err(err)?;
        canvas.region(format!("legend {k}"), sq);
        root.draw(&Text::new(name.clone(), (cx + 22, y), style.clone()))
            .map_err(err)?;
        let (w, _) = root.estimate_text_size(name, &style).map_err(err)?;
        cx += 22 + w as i32 + 22;
    }
    Ok(())
}

impl Draw for AttentionMap<'_> {
    fn size(&self) -> (u32, u32) {
        (1000, 900)
    }

    fn draw<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, Shift>,
        canvas: &mut Canvas,
    ) -> DrawResult {
        let l = self.m.len().max(1) as f64;
        let fps = if self.fps > 0.0 { self.fps } else { 1.0 };
        // The subtask bands sit in the plot's own coordinates, left of frame 0 and above it.
        let band = if self.segments.is_empty() {
            0.0
        } else {
            l * 0.045
        };
        let gap = band * 0.15;
        let (w, h) = self.size();
        let main = root.clone().shrink((0, 0), (w - 130, h - 56));
        let title = format!(
            "Sequential attention map M: episode {}, model {}",
            self.episode, self.model
        );
        let fx = ticks(l - 1.0, 8);
        let sx = ticks((l - 1.0) / fps, 8);
        let mut chart = ChartBuilder::on(&main)
            .caption(title, (FAMILY, TITLE))
            .margin(14)
            .x_label_area_size(56)
            .y_label_area_size(76)
            .top_x_label_area_size(56)
            .right_y_label_area_size(66)
            .build_cartesian_2d(
                Axis::new(-band..l, fx.clone()),
                Axis::new(-l..band, fx.iter().map(|v| -v).collect()),
            )
            .map_err(err)?
            .set_secondary_coord(
                Axis::new(-band / fps..l / fps, sx.clone()),
                Axis::new(-l / fps..band / fps, sx.iter().map(|v| -v).collect()),
            );
        let (x0, y0) = chart.backend_coord(&(0.0, 0.0));
        let (x1, y1) = chart.backend_coord(&(l, -l));
        let data = PxRect { x0, y0, x1, y1 };
        canvas.picture(root, data, &m_pixels(self.m), Picture::Lossless)?;
        canvas.region("data", data);

        let frames = |v: &f64| format!("{:.0}", v.abs());
        let seconds = |v: &f64| format!("{:.1}", v.abs());
        chart
            .configure_mesh()
            .disable_mesh()
            .x_desc("attended (past) frame j")
            .y_desc("query frame i")
            .x_label_formatter(&frames)
            .y_label_formatter(&frames)
            .label_style((FAMILY, TICKS))
            .axis_desc_style((FAMILY, DESC))
            .draw()
            .map_err(err)?;
        chart
            .configure_secondary_axes()
            .x_desc("attended time (s)")
            .y_desc("query time (s)")
            .x_label_formatter(&seconds)
            .y_label_formatter(&seconds)
            .label_style((FAMILY, TICKS))
            .axis_desc_style((FAMILY, DESC))
            .draw()
            .map_err(err)?;

        // Subtask boundaries across the map, the bands along both axes with their names.
        for seg in self.segments.iter().skip(1) {
            let s = seg.start as f64;
            chart
                .draw_series([
                    PathElement::new(vec![(s, 0.0), (s, -l)], WHITE.stroke_width(1)),
                    PathElement::new(vec![(0.0, -s), (l, -s)], WHITE.stroke_width(1)),
                ])
                .map_err(err)?;
        }
        let px_per_frame = f64::from(data.width()) / l;
        let band_font = (FAMILY, 13).into_font();
        for (k, seg) in self.segments.iter().enumerate() {
            let colour = subtask_colour(k);
            let (s, e) = (seg.start as f64, seg.end as f64);
            chart
                .draw_series([
                    Rectangle::new([(s, gap), (e, band)], rgb(colour).filled()),
                    Rectangle::new([(-band, -s), (-gap, -e)], rgb(colour).filled()),
                ])
                .map_err(err)?;
            for (side, a, b) in [
                ("top", (s, band), (e, gap)),
                ("left", (-band, -s), (-gap, -e)),
            ] {
                let (x0, y0) = chart.backend_coord(&a);
                let (x1, y1) = chart.backend_coord(&b);
                canvas.region(format!("band {side} {k}"), PxRect { x0, y0, x1, y1 });
            }
            let name = display_name(self.subtasks.get(k).map_or("?", |n| n.as_str()));
            let ink = rgb(ink_on(colour));
            let style = TextStyle::from(band_font.clone())
                .color(&ink)
                .pos(Pos::new(HPos::Center, VPos::Center));
            let (tw, _) = root.estimate_text_size(&name, &style).map_err(err)?;
            if f64::from(tw) + 6.0 < (e - s) * px_per_frame {
                let mid = (s + e) / 2.0;
                chart
                    .draw_series([
                        Text::new(name.clone(), (mid, (gap + band) / 2.0), style.clone()),
                        Text::new(
                            name.clone(),
                            (-(gap + band) / 2.0, -mid),
                            style.transform(FontTransform::Rotate270),
                        ),
                    ])
                    .map_err(err)?;
            }
        }

        colour_bar(
            root,
            canvas,
            PxRect {
                x0: w as i32 - 118,
                y0,
                x1: w as i32 - 94,
                y1,
            },
            "M = A / row max (attention)",
        )?;
        let items: Vec<(String, [u8; 3])> = self
            .subtasks
            .iter()
            .enumerate()
            .take(self.segments.len())
            .map(|(k, n)| (display_name(n), subtask_colour(k)))
            .collect();
        if !items.is_empty() {
            swatch_legend(root, canvas, (90, h as i32 - 30), "subtask bands:", &items)?;
        }
        Ok(())
    }
}

impl Draw for SubtaskMatrix<'_> {
    fn size(&self) -> (u32, u32) {
        (900, 720)
    }

    fn draw<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, Shift>,
        canvas: &mut Canvas,
    ) -> DrawResult {
        let k = self.values.len().max(1);
        let (w, h) = self.size();
        let main = root.clone().shrink((0, 0), (w - 140, h));
        let names: Vec<String> = (0..k)
            .map(|i| display_name(self.subtasks.get(i).map_or("?", |n| n.as_str())))
            .collect();
        let centres: Vec<f64> = (0..k).map(|i| i as f64 + 0.5).collect();
        let mut chart = ChartBuilder::on(&main)
            .caption(
                format!("Subtask-averaged attention S ({})", self.over),
                (FAMILY, TITLE),
            )
            .margin(14)
            .x_label_area_size(64)
            .y_label_area_size(130)
            .build_cartesian_2d(
                Axis::new(0.0..k as f64, centres.clone()),
                Axis::new(0.0..k as f64, centres),
            )
            .map_err(err)?;
        // Row t (query subtask t) is drawn at y = k - 1 - t, so the task reads top to bottom.
        let x_name = |v: &f64| names.get(v.floor() as usize).cloned().unwrap_or_default();
        let y_name = |v: &f64| {
            let i = v.floor() as usize;
            if i < k {
                names[k - 1 - i].clone()
            } else {
                String::new()
            }
        };
        let (x0, y0) = chart.backend_coord(&(0.0, k as f64));
        let (x1, y1) = chart.backend_coord(&(k as f64, 0.0));
        let data = PxRect { x0, y0, x1, y1 };
        canvas.region("data", data);
        let value_font = (FAMILY, 20).into_font();
        for (t, row) in self.values.iter().enumerate() {
            let y = (k - 1 - t) as f64;
            for (j, v) in row.iter().enumerate().take(k) {
                let (fill, text) = match v {
                    Some(v) => (viridis(*v), format!("{v:.3}")),
                    None => ([200, 200, 200], "no data".to_string()),
                };
                let x = j as f64;
                chart
                    .draw_series([Rectangle::new(
                        [(x, y), (x + 1.0, y + 1.0)],
                        rgb(fill).filled(),
                    )])
                    .map_err(err)?;
                let ink = rgb(ink_on(fill));
                let style = TextStyle::from(value_font.clone())
                    .color(&ink)
                    .pos(Pos::new(HPos::Center, VPos::Center));
                chart
                    .draw_series([Text::new(text, (x + 0.5, y + 0.5), style)])
                    .map_err(err)?;
            }
        }
        chart
            .configure_mesh()
            .disable_mesh()
            .x_labels(k)
            .y_labels(k)
            .x_label_formatter(&x_name)
            .y_label_formatter(&y_name)
            .x_desc("attended subtask (source frames j)")
            .y_desc("query subtask (target frames i)")
            .label_style((FAMILY, 15))
            .axis_desc_style((FAMILY, DESC))
            .draw()
            .map_err(err)?;
        colour_bar(
            root,
            canvas,
            PxRect {
                x0: w as i32 - 124,
                y0,
                x1: w as i32 - 100,
                y1,
            },
            "mean of M over the cell",
        )?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::ticks;

    #[test]
    fn ticks_are_round() {
        assert_eq!(ticks(299.0, 8), vec![0., 50., 100., 150., 200., 250.]);
        assert_eq!(ticks(9.9, 8), vec![0., 2., 4., 6., 8.]);
        assert_eq!(ticks(0.0, 8), vec![0.0]);
    }
}
