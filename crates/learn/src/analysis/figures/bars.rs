//! Grouped bars of rates with their 95 % intervals: `gazeline sim`'s success per subtask.

use plotters::backend::DrawingBackend;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::{err, render, rgb, Axis, Canvas, Draw, DrawResult, Figure, PxRect, FAMILY};

/// One series of bars (a system): a rate and its interval per group, all in [0, 1].
pub struct RateSeries {
    pub name: String,
    /// Per group: (rate, interval low, interval high).
    pub rates: Vec<(f64, f64, f64)>,
}

/// Groups along x (subtasks), one bar per series in each.
pub struct RateBars<'a> {
    pub title: &'a str,
    pub x_desc: &'a str,
    pub y_desc: &'a str,
    pub groups: &'a [String],
    pub series: &'a [RateSeries],
}

/// Bar colours per series, in order (the paper's model blue first, then orange, grey, ...).
pub const SERIES_COLOURS: [[u8; 3]; 6] = [
    [40, 110, 255],
    [255, 150, 20],
    [120, 120, 120],
    [40, 170, 90],
    [170, 60, 200],
    [200, 60, 60],
];

pub fn series_colour(k: usize) -> [u8; 3] {
    SERIES_COLOURS[k % SERIES_COLOURS.len()]
}

/// Bars from 0 to 100 %, the interval as a whisker, the rate printed above each, a legend of
/// the series under the plot.
pub fn rate_bars(bars: &RateBars<'_>) -> Result<Figure, String> {
    render(bars)
}

const LEGEND_ROW: u32 = 26;

impl RateBars<'_> {
    fn legend_rows(&self) -> u32 {
        self.series.len().div_ceil(2) as u32
    }
}

impl Draw for RateBars<'_> {
    fn size(&self) -> (u32, u32) {
        let per_group = (self.series.len().max(1) as u32 * 34 + 40).max(150);
        let w = (130 + self.groups.len().max(1) as u32 * per_group).max(820);
        (w, 520 + self.legend_rows() * LEGEND_ROW)
    }

    fn draw<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, Shift>,
        canvas: &mut Canvas,
    ) -> DrawResult {
        let (w, h) = self.size();
        let legend_h = 20 + self.legend_rows() * LEGEND_ROW;
        let main = root.clone().shrink((0, 0), (w, h - legend_h));
        let groups = self.groups.len().max(1);
        let n = self.series.len().max(1) as f64;
        let mut chart = ChartBuilder::on(&main)
            .caption(self.title, (FAMILY, 20))
            .margin(16)
            .x_label_area_size(60)
            .y_label_area_size(80)
            .build_cartesian_2d(
                Axis::new(
                    0.0..groups as f64,
                    (0..groups).map(|g| g as f64 + 0.5).collect(),
                ),
                Axis::new(0.0..105.0, vec![0.0, 20.0, 40.0, 60.0, 80.0, 100.0]),
            )
            .map_err(err)?;
        let names = self.groups;
        let group_name = |v: &f64| {
            names
                .get(v.floor() as usize)
                .map(|s| s.replace('_', " "))
                .unwrap_or_default()
        };
        let (x0, y0) = chart.backend_coord(&(0.0, 105.0));
        let (x1, y1) = chart.backend_coord(&(groups as f64, 0.0));
        canvas.region("data", PxRect { x0, y0, x1, y1 });
        chart
            .configure_mesh()
            .disable_x_mesh()
            .light_line_style(WHITE)
            .bold_line_style(RGBColor(225, 225, 225))
            .x_label_formatter(&group_name)
            .y_label_formatter(&|v: &f64| format!("{v:.0} %"))
            .x_desc(self.x_desc)
            .y_desc(self.y_desc)
            .label_style((FAMILY, 15))
            .axis_desc_style((FAMILY, 16))
            .draw()
            .map_err(err)?;
        let slot = 0.8 / n;
        let value_style = TextStyle::from((FAMILY, 13).into_font())
            .color(&BLACK)
            .pos(Pos::new(HPos::Center, VPos::Bottom));
        for (k, s) in self.series.iter().enumerate() {
            let colour = rgb(series_colour(k));
            for (g, &(rate, lo, hi)) in s.rates.iter().enumerate().take(groups) {
                let left = g as f64 + 0.1 + k as f64 * slot;
                let (a, b) = (left + 0.1 * slot, left + 0.9 * slot);
                let c = left + 0.5 * slot;
                let pct = |v: f64| 100.0 * v.clamp(0.0, 1.0);
                chart
                    .draw_series([Rectangle::new([(a, 0.0), (b, pct(rate))], colour.filled())])
                    .map_err(err)?;
                let cap = 0.2 * slot;
                chart
                    .draw_series([
                        PathElement::new(vec![(c, pct(lo)), (c, pct(hi))], BLACK.stroke_width(1)),
                        PathElement::new(
                            vec![(c - cap, pct(lo)), (c + cap, pct(lo))],
                            BLACK.stroke_width(1),
                        ),
                        PathElement::new(
                            vec![(c - cap, pct(hi)), (c + cap, pct(hi))],
                            BLACK.stroke_width(1),
                        ),
                    ])
                    .map_err(err)?;
                let (bx0, by0) = chart.backend_coord(&(a, pct(rate)));
                let (bx1, by1) = chart.backend_coord(&(b, 0.0));
                canvas.region(
                    format!("bar {k} {g}"),
                    PxRect {
                        x0: bx0,
                        y0: by0,
                        x1: bx1,
                        y1: by1,
                    },
                );
                let (tx, ty) = chart.backend_coord(&(c, pct(hi)));
                root.draw(&Text::new(
                    format!("{:.0} %", 100.0 * rate),
                    (tx, ty - 3),
                    value_style.clone(),
                ))
                .map_err(err)?;
            }
        }
        // The legend: two columns of colour squares with the series' names.
        let style = TextStyle::from((FAMILY, 15).into_font())
            .color(&BLACK)
            .pos(Pos::new(HPos::Left, VPos::Center));
        let col_w = (w as i32 - 200) / 2;
        for (k, s) in self.series.iter().enumerate() {
            let x = 100 + (k % 2) as i32 * col_w;
            let y = (h - legend_h) as i32 + 14 + (k / 2) as i32 * LEGEND_ROW as i32;
            let sq = PxRect {
                x0: x,
                y0: y - 8,
                x1: x + 18,
                y1: y + 8,
            };
            root.draw(&Rectangle::new(
                [(sq.x0, sq.y0), (sq.x1, sq.y1)],
                rgb(series_colour(k)).filled(),
            ))
            .map_err(err)?;
            canvas.region(format!("legend {k}"), sq);
            root.draw(&Text::new(s.name.clone(), (x + 26, y), style.clone()))
                .map_err(err)?;
        }
        Ok(())
    }
}
