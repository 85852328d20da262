//! The results of a `gazeline sim` run: per system (a gaze + policy pair, exclusion on or
//! off), the per-subtask success rates with their 95 % Wilson intervals, printed as a table,
//! written as JSON and drawn as a bar chart like the paper's Fig. accuracy.

use std::path::Path;

use image::{Rgb, RgbImage};
use serde::Serialize;

use gazeline_base::error::Error;
use gazeline_base::fsutil::write_bytes_atomic;
use gazeline_learn::analysis::figures::{draw_text, fill_rect, png_bytes};

use crate::success::{rates, subtask_names, Outcome, Rate};
use crate::{Config, Result};

/// `report.json`'s format tag.
pub const REPORT_FORMAT: &str = "gazeline-sim-report/1";
pub const REPORT_FILE: &str = "report.json";
pub const FIGURE_FILE: &str = "success.png";

/// One trial of one system, as the report lists it.
#[derive(Debug, Clone, Serialize)]
pub struct TrialSummary {
    pub trial: usize,
    /// The episode id of the rollout in the system's dataset.
    pub episode: String,
    pub green_plate: String,
    pub outcome: Outcome,
    pub steps: usize,
    pub excluded_steps: usize,
}

/// One system's results.
#[derive(Debug, Clone, Serialize)]
pub struct SystemReport {
    /// A short name (`transformer`, `transformer-no-exclusion`, ...).
    pub name: String,
    pub gaze_model: String,
    pub policy_model: String,
    pub exclusion: bool,
    pub threshold: Option<f32>,
    /// In subtask order; `subtasks` names them.
    pub success: Vec<Rate>,
    pub trials: Vec<TrialSummary>,
}

impl SystemReport {
    pub fn new(
        name: String,
        gaze_model: String,
        policy_model: String,
        exclusion: bool,
        threshold: Option<f32>,
        trials: Vec<TrialSummary>,
    ) -> SystemReport {
        let outcomes: Vec<Outcome> = trials.iter().map(|t| t.outcome).collect();
        SystemReport {
            name,
            gaze_model,
            policy_model,
            exclusion,
            threshold,
            success: rates(&outcomes).to_vec(),
            trials,
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct SimReport {
    pub format: String,
    pub gazeline_version: String,
    pub seed: u64,
    pub trials: usize,
    pub subtasks: Vec<String>,
    pub config: Config,
    pub systems: Vec<SystemReport>,
}

impl SimReport {
    pub fn new(seed: u64, trials: usize, config: Config, systems: Vec<SystemReport>) -> SimReport {
        SimReport {
            format: REPORT_FORMAT.to_string(),
            gazeline_version: env!("CARGO_PKG_VERSION").to_string(),
            seed,
            trials,
            subtasks: subtask_names().iter().map(|s| s.to_string()).collect(),
            config,
            systems,
        }
    }

    /// The one-screen table: one row per system, rate and interval per subtask.
    pub fn table(&self) -> String {
        let mut s = format!(
            "{:<28} {:>6}  {}\n",
            "system",
            "trials",
            self.subtasks
                .iter()
                .map(|n| format!("{n:<22}"))
                .collect::<String>()
        );
        for sys in &self.systems {
            s.push_str(&format!("{:<28} {:>6}  ", sys.name, self.trials));
            for r in &sys.success {
                let cell = format!(
                    "{:5.1}% [{:4.1}, {:5.1}]",
                    100.0 * r.rate,
                    100.0 * r.ci95_low,
                    100.0 * r.ci95_high
                );
                s.push_str(&format!("{cell:<22}"));
            }
            s.push('\n');
        }
        s
    }

    /// Write `report.json` and `success.png` into `dir`.
    pub fn write(&self, dir: &Path) -> Result<()> {
        let json = serde_json::to_string_pretty(self).expect("the report serializes");
        write_bytes_atomic(&dir.join(REPORT_FILE), format!("{json}\n").as_bytes())?;
        let png = figure_png(self).map_err(|e| Error::invalid(dir.join(FIGURE_FILE), e))?;
        write_bytes_atomic(&dir.join(FIGURE_FILE), &png)?;
        Ok(())
    }
}

/// Bar colours per system, in order (the paper's model blue first, then orange, grey, ...).
const SYSTEM_COLOURS: [[u8; 3]; 6] = [
    [40, 110, 255],
    [255, 150, 20],
    [120, 120, 120],
    [40, 170, 90],
    [170, 60, 200],
    [200, 60, 60],
];

/// The figure: subtasks along x, one bar per system in each group, the Wilson interval as a
/// whisker, the rate printed above each bar, a legend of system names.
pub fn figure(report: &SimReport) -> RgbImage {
    let n_sys = report.systems.len().max(1) as u32;
    let bar_w = 26u32;
    let group_gap = 30u32;
    // Wide enough for the two-line subtask label ("GREEN" / "PLACE", 5 glyphs at scale 2).
    let group_w = (n_sys * bar_w + group_gap).max(70);
    let (left, top, plot_h) = (60u32, 30u32, 300u32);
    let legend_h = 16 * n_sys + 10;
    let width = left + 4 * group_w + 20;
    let height = top + plot_h + 50 + legend_h;
    let mut img = RgbImage::from_pixel(width, height, Rgb([255, 255, 255]));
    let y_of = |v: f64| top + plot_h - (v.clamp(0.0, 1.0) * f64::from(plot_h)).round() as u32;
    // Grid every 20 %, labelled.
    for k in 0..=5u32 {
        let v = f64::from(k) * 0.2;
        let y = y_of(v);
        fill_rect(&mut img, left, y, 4 * group_w, 1, [225, 225, 225]);
        draw_text(
            &mut img,
            8,
            y.saturating_sub(5),
            &format!("{}%", k * 20),
            2,
            [60, 60, 60],
        );
    }
    fill_rect(&mut img, left, top, 1, plot_h + 1, [0, 0, 0]);
    fill_rect(&mut img, left, top + plot_h, 4 * group_w, 1, [0, 0, 0]);
    for (g, name) in report.subtasks.iter().enumerate() {
        let gx = left + (group_w - n_sys * bar_w) / 2 + g as u32 * group_w;
        for (k, sys) in report.systems.iter().enumerate() {
            let Some(r) = sys.success.get(g) else {
                continue;
            };
            let x = gx + k as u32 * bar_w;
            let colour = SYSTEM_COLOURS[k % SYSTEM_COLOURS.len()];
            let y = y_of(r.rate);
            fill_rect(&mut img, x + 2, y, bar_w - 4, top + plot_h - y, colour);
            // Whisker: the 95 % interval.
            let (ylo, yhi) = (y_of(r.ci95_low), y_of(r.ci95_high));
            let cx = x + bar_w / 2;
            fill_rect(&mut img, cx, yhi, 1, ylo - yhi + 1, [0, 0, 0]);
            fill_rect(&mut img, cx - 4, yhi, 9, 1, [0, 0, 0]);
            fill_rect(&mut img, cx - 4, ylo, 9, 1, [0, 0, 0]);
            let label = format!("{:.0}", 100.0 * r.rate);
            let lx = cx.saturating_sub(4 * label.len() as u32);
            draw_text(
                &mut img,
                lx,
                yhi.saturating_sub(14).max(2),
                &label,
                2,
                [0, 0, 0],
            );
        }
        // Two lines: "GREEN" / "PICK", centred under the group.
        let centre = left + g as u32 * group_w + group_w / 2;
        for (line, word) in name.to_uppercase().split('_').enumerate() {
            let lx = centre.saturating_sub(4 * word.len() as u32);
            draw_text(
                &mut img,
                lx,
                top + plot_h + 8 + 14 * line as u32,
                word,
                2,
                [0, 0, 0],
            );
        }
    }
    for (k, sys) in report.systems.iter().enumerate() {
        let y = top + plot_h + 44 + 16 * k as u32;
        fill_rect(
            &mut img,
            left,
            y,
            12,
            10,
            SYSTEM_COLOURS[k % SYSTEM_COLOURS.len()],
        );
        let label = format!("{} N={}", sys.name.to_uppercase(), report.trials);
        draw_text(&mut img, left + 18, y, &label, 2, [0, 0, 0]);
    }
    img
}

pub fn figure_png(report: &SimReport) -> Result<Vec<u8>, String> {
    png_bytes(&figure(report)).map_err(|e| format!("encoding the figure: {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::success::Outcome;

    fn system(name: &str, outcomes: &[[bool; 4]]) -> SystemReport {
        let trials = outcomes
            .iter()
            .enumerate()
            .map(|(i, o)| TrialSummary {
                trial: i,
                episode: format!("e{i}"),
                green_plate: "plate_left".into(),
                outcome: Outcome {
                    green_pick: o[0],
                    green_place: o[1],
                    red_pick: o[2],
                    red_place: o[3],
                    ..Outcome::default()
                },
                steps: 10,
                excluded_steps: 0,
            })
            .collect();
        SystemReport::new(name.into(), "g".into(), "p".into(), true, None, trials)
    }

    #[test]
    fn table_and_bars() {
        let a = system(
            "transformer",
            &[[true, true, true, true], [true, true, false, false]],
        );
        let b = system(
            "nonseq",
            &[[true, false, false, false], [false, false, false, false]],
        );
        assert_eq!(a.success[3].successes, 1);
        assert_eq!(b.success[0].rate, 0.5);
        let report = SimReport::new(1, 2, Config::default(), vec![a, b]);
        let table = report.table();
        assert!(table.contains("transformer"), "{table}");
        assert!(table.contains("100.0%"), "{table}");
        let img = figure(&report);
        // The first system's green_pick bar (100 %) is blue half-way up the plot; the second
        // system's red_place bar (0 %) has no height there.
        let (left, top, plot_h, bar_w) = (60u32, 30u32, 300u32, 26u32);
        let group_w = (2 * bar_w + 30).max(70);
        let x0 = left + (group_w - 2 * bar_w) / 2 + 6;
        assert_eq!(img.get_pixel(x0, top + plot_h / 2).0, SYSTEM_COLOURS[0]);
        let x_last = left + (group_w - 2 * bar_w) / 2 + 3 * group_w + bar_w + 6;
        assert_eq!(img.get_pixel(x_last, top + plot_h / 2).0, [255, 255, 255]);
    }
}
