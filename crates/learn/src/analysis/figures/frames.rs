//! The figures made of camera frames: a strip of frames with the three gazes, and each query
//! frame beside the frame it attends to most.

use image::RgbImage;
use plotters::backend::DrawingBackend;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::{
    display_name, err, render, rgb, subtask_colour, Canvas, Draw, DrawResult, Figure, Picture,
    PxRect, BASELINE, FAMILY, HUMAN, MODEL,
};

/// One frame of a gaze strip, gazes in the frame's pixels.
pub struct StripFrame<'a> {
    pub image: &'a RgbImage,
    /// The frame's index in the episode and its time.
    pub frame: usize,
    pub time_s: f64,
    /// What the caption's second line says (`green pick`, `red place, t*: red apple grasped`).
    pub note: String,
    pub human: Option<[f32; 2]>,
    pub model: [f32; 2],
    pub baselines: Vec<[f32; 2]>,
}

/// Frames side by side with the human, model and baseline gaze.
pub struct GazeStrip<'a> {
    pub episode: &'a str,
    pub model: &'a str,
    pub baselines: &'a [String],
    pub frames: Vec<StripFrame<'a>>,
}

/// One query frame and its most-attended source frame.
pub struct AttendedPair<'a> {
    pub query: &'a RgbImage,
    pub query_frame: usize,
    /// The query frame's subtask (index, name), when known.
    pub query_subtask: Option<(usize, &'a str)>,
    pub source: &'a RgbImage,
    pub source_frame: usize,
    pub source_subtask: Option<(usize, &'a str)>,
}

/// Rows of (query frame | the frame it attends to most).
pub struct AttendedPairs<'a> {
    pub episode: &'a str,
    pub model: &'a str,
    pub fps: f64,
    pub pairs: Vec<AttendedPair<'a>>,
}

/// The strip: a title, a caption over each frame (frame, time, subtask), rings for the gazes,
/// a legend naming them.
pub fn gaze_strip(strip: &GazeStrip<'_>) -> Result<Figure, String> {
    render(strip)
}

/// Each query frame beside its most-attended source frame, captioned, a bar under each in its
/// subtask's colour.
pub fn attended_pairs(pairs: &AttendedPairs<'_>) -> Result<Figure, String> {
    render(pairs)
}

const MARGIN: u32 = 16;
const GAP: u32 = 8;
const TITLE_H: u32 = 44;
const CAPTION_H: u32 = 44;
const LEGEND_H: u32 = 44;
const DARK: [u8; 3] = [20, 20, 20];

fn text_style(size: u32, pos: Pos) -> TextStyle<'static> {
    TextStyle::from((FAMILY, size).into_font())
        .color(&BLACK)
        .pos(pos)
}

/// A gaze ring: `colour`, 2 px, on a dark 5 px ring so that white shows on a white background.
fn ring<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    (x, y): (i32, i32),
    r: u32,
    colour: [u8; 3],
) -> DrawResult {
    root.draw(&Circle::new((x, y), r, rgb(DARK).stroke_width(5)))
        .map_err(err)?;
    root.draw(&Circle::new((x, y), r, rgb(colour).stroke_width(2)))
        .map_err(err)
}

fn frame_size(img: Option<&RgbImage>) -> (u32, u32) {
    img.map_or((256, 256), |i| i.dimensions())
}

impl Draw for GazeStrip<'_> {
    fn size(&self) -> (u32, u32) {
        let (fw, fh) = frame_size(self.frames.first().map(|f| f.image));
        let n = self.frames.len().max(1) as u32;
        let w = (2 * MARGIN + n * fw + (n - 1) * GAP).max(900);
        (w, TITLE_H + CAPTION_H + fh + LEGEND_H + MARGIN)
    }

    fn draw<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, Shift>,
        canvas: &mut Canvas,
    ) -> DrawResult {
        let (fw, fh) = frame_size(self.frames.first().map(|f| f.image));
        let n = self.frames.len() as u32;
        let (w, _) = self.size();
        let x_start = ((w - (n * fw + n.saturating_sub(1) * GAP)) / 2) as i32;
        let y_frame = (TITLE_H + CAPTION_H) as i32;
        let rects: Vec<PxRect> = (0..n as i32)
            .map(|k| {
                let x0 = x_start + k * (fw + GAP) as i32;
                PxRect {
                    x0,
                    y0: y_frame,
                    x1: x0 + fw as i32,
                    y1: y_frame + fh as i32,
                }
            })
            .collect();
        for (f, r) in self.frames.iter().zip(&rects) {
            canvas.picture(root, *r, f.image, Picture::Photo)?;
        }
        root.draw(&Text::new(
            format!(
                "Gaze on the left camera image: episode {}, model {}",
                self.episode, self.model
            ),
            ((w / 2) as i32, (TITLE_H / 2) as i32),
            text_style(20, Pos::new(HPos::Center, VPos::Center)),
        ))
        .map_err(err)?;
        for (k, (f, r)) in self.frames.iter().zip(&rects).enumerate() {
            canvas.region(format!("frame {k}"), *r);
            let cx = (r.x0 + r.x1) / 2;
            let top = text_style(15, Pos::new(HPos::Center, VPos::Center));
            root.draw(&Text::new(
                format!("frame {} ({:.2} s)", f.frame, f.time_s),
                (cx, TITLE_H as i32 + 10),
                top.clone(),
            ))
            .map_err(err)?;
            root.draw(&Text::new(
                f.note.clone(),
                (cx, TITLE_H as i32 + 30),
                top.clone(),
            ))
            .map_err(err)?;
            let at = |p: [f32; 2]| (r.x0 + p[0].round() as i32, r.y0 + p[1].round() as i32);
            for b in &f.baselines {
                ring(root, at(*b), 6, BASELINE)?;
            }
            ring(root, at(f.model), 6, MODEL)?;
            if let Some(hg) = f.human {
                ring(root, at(hg), 9, HUMAN)?;
            }
        }
        // The legend: one ring per kind of gaze, named.
        let y = (TITLE_H + CAPTION_H + fh + LEGEND_H / 2) as i32;
        let baselines = if self.baselines.is_empty() {
            "baselines (none)".to_string()
        } else {
            format!("baseline: {}", self.baselines.join(", "))
        };
        let items = [
            (9, HUMAN, "human gaze".to_string()),
            (6, MODEL, format!("model: {}", self.model)),
            (6, BASELINE, baselines),
        ];
        let style = text_style(16, Pos::new(HPos::Left, VPos::Center));
        let mut x = x_start + 12;
        let legend_x0 = x - 12;
        for (k, (r, colour, label)) in items.iter().enumerate() {
            ring(root, (x, y), *r, *colour)?;
            canvas.region(
                format!("legend {k}"),
                PxRect {
                    x0: x - *r as i32 - 3,
                    y0: y - *r as i32 - 3,
                    x1: x + *r as i32 + 3,
                    y1: y + *r as i32 + 3,
                },
            );
            let tx = x + *r as i32 + 10;
            root.draw(&Text::new(label.clone(), (tx, y), style.clone()))
                .map_err(err)?;
            let (tw, _) = root.estimate_text_size(label, &style).map_err(err)?;
            x = tx + tw as i32 + 40;
        }
        canvas.region(
            "legend",
            PxRect {
                x0: legend_x0,
                y0: y - 16,
                x1: x,
                y1: y + 16,
            },
        );
        Ok(())
    }
}

const BAR_H: u32 = 10;
/// The pairs' column width: room for a caption beside a small frame.
const PAIR_COLUMN: u32 = 320;
const PAIRS_TOP: u32 = 80;

impl AttendedPairs<'_> {
    fn column_width(&self) -> u32 {
        frame_size(self.pairs.first().map(|p| p.query))
            .0
            .max(PAIR_COLUMN)
    }
}

impl Draw for AttendedPairs<'_> {
    fn size(&self) -> (u32, u32) {
        let (_, fh) = frame_size(self.pairs.first().map(|p| p.query));
        let rows = self.pairs.len().max(1) as u32;
        let w = 2 * MARGIN + 2 * self.column_width() + 3 * GAP;
        let row_h = CAPTION_H / 2 + fh + BAR_H + GAP;
        (w.max(720), PAIRS_TOP + rows * row_h + MARGIN)
    }

    fn draw<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, Shift>,
        canvas: &mut Canvas,
    ) -> DrawResult {
        let (fw, fh) = frame_size(self.pairs.first().map(|p| p.query));
        let (w, _) = self.size();
        let cw = self.column_width();
        let fps = if self.fps > 0.0 { self.fps } else { 1.0 };
        let col0 = ((w - (2 * cw + 3 * GAP)) / 2) as i32;
        let centres = [
            col0 + (cw / 2) as i32,
            col0 + (cw + 3 * GAP + cw / 2) as i32,
        ];
        let row_h = (CAPTION_H / 2 + fh + BAR_H + GAP) as i32;
        let frame_rect = |col: usize, r: usize| {
            let x0 = centres[col] - (fw / 2) as i32;
            let y0 = PAIRS_TOP as i32 + r as i32 * row_h + (CAPTION_H / 2) as i32;
            PxRect {
                x0,
                y0,
                x1: x0 + fw as i32,
                y1: y0 + fh as i32,
            }
        };
        for (r, p) in self.pairs.iter().enumerate() {
            canvas.picture(root, frame_rect(0, r), p.query, Picture::Photo)?;
            canvas.picture(root, frame_rect(1, r), p.source, Picture::Photo)?;
        }
        let title = text_style(18, Pos::new(HPos::Center, VPos::Center));
        for (y, line) in [
            (16, "What each query frame attends to most".to_string()),
            (
                38,
                format!("episode {}, model {}", self.episode, self.model),
            ),
        ] {
            root.draw(&Text::new(line, ((w / 2) as i32, y), title.clone()))
                .map_err(err)?;
        }
        let head = text_style(16, Pos::new(HPos::Center, VPos::Center));
        for (cx, label) in centres
            .iter()
            .zip(["query frame i", "attended frame j = argmax M[i, j]"])
        {
            root.draw(&Text::new(label.to_string(), (*cx, 64), head.clone()))
                .map_err(err)?;
        }
        let caption = text_style(14, Pos::new(HPos::Center, VPos::Center));
        for (r, p) in self.pairs.iter().enumerate() {
            for (col, frame, subtask, side) in [
                (0, p.query_frame, p.query_subtask, "query"),
                (1, p.source_frame, p.source_subtask, "source"),
            ] {
                let rect = frame_rect(col, r);
                canvas.region(format!("{side} {r}"), rect);
                let name = subtask.map_or("no subtask".to_string(), |(_, n)| display_name(n));
                root.draw(&Text::new(
                    format!("frame {frame} ({:.2} s), {name}", frame as f64 / fps),
                    (centres[col], rect.y0 - (CAPTION_H / 4) as i32),
                    caption.clone(),
                ))
                .map_err(err)?;
                let colour = subtask.map_or([128, 128, 128], |(k, _)| subtask_colour(k));
                let bar = PxRect {
                    x0: rect.x0,
                    y0: rect.y1,
                    x1: rect.x1,
                    y1: rect.y1 + BAR_H as i32,
                };
                root.draw(&Rectangle::new(
                    [(bar.x0, bar.y0), (bar.x1, bar.y1)],
                    rgb(colour).filled(),
                ))
                .map_err(err)?;
                canvas.region(format!("{side} bar {r}"), bar);
            }
        }
        Ok(())
    }
}
