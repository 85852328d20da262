//! The results of a `gazeline sim` run: per system (a gaze + policy pair, exclusion on or
//! off), the per-subtask success rates with their 95 % Wilson intervals, printed as a table,
//! written as JSON and drawn as a bar chart like the paper's Fig. accuracy (PNG and SVG).

use std::path::Path;

use serde::Serialize;

use gazeline_base::error::Error;
use gazeline_base::fsutil::write_bytes_atomic;
use gazeline_learn::analysis::figures::{self, Figure, RateBars, RateSeries};

use crate::success::{rates, subtask_names, Outcome, Rate};
use crate::{Config, Result};

/// `report.json`'s format tag.
pub const REPORT_FORMAT: &str = "gazeline-sim-report/1";
pub const REPORT_FILE: &str = "report.json";
/// The figure's name: `success.png` and `success.svg`.
pub const FIGURE_NAME: &str = "success";
pub const FIGURE_FILE: &str = "success.png";
pub const FIGURE_SVG_FILE: &str = "success.svg";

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
        if let Some(c) = self.config.binary_gripper_at {
            s.push_str(&format!(
                "gripper target read as a command: closed at {c} or more, open below\n"
            ));
        }
        s
    }

    /// The figure title's note on how the gripper target was read (nothing for the default).
    fn gripper_note(&self) -> String {
        self.config.binary_gripper_at.map_or(String::new(), |c| {
            format!(", gripper as a command (C = {c})")
        })
    }

    /// Write `report.json`, `success.png` and `success.svg` into `dir`.
    pub fn write(&self, dir: &Path) -> Result<()> {
        let json = serde_json::to_string_pretty(self).expect("the report serializes");
        write_bytes_atomic(&dir.join(REPORT_FILE), format!("{json}\n").as_bytes())?;
        let fig = figure(self).map_err(|e| Error::invalid(dir.join(FIGURE_FILE), e))?;
        fig.write(dir, FIGURE_NAME)?;
        Ok(())
    }
}

/// The figure: subtasks along x, one bar per system in each group, the Wilson interval as a
/// whisker, the rate printed above each bar, a legend of system names; the title gives the
/// number of trials and the seed.
pub fn figure(report: &SimReport) -> Result<Figure, String> {
    let series: Vec<RateSeries> = report
        .systems
        .iter()
        .map(|sys| RateSeries {
            name: system_label(sys),
            rates: sys
                .success
                .iter()
                .map(|r| (r.rate, r.ci95_low, r.ci95_high))
                .collect(),
        })
        .collect();
    let title = format!(
        "Closed-loop success per subtask: {} trials per system, seed {}{}",
        report.trials,
        report.seed,
        report.gripper_note()
    );
    figures::rate_bars(&RateBars {
        title: &title,
        x_desc: "subtask (counted only when every one before it succeeded)",
        y_desc: "success rate (bar), 95 % Wilson interval (whisker)",
        groups: &report.subtasks,
        series: &series,
    })
}

/// A system as the legend names it: `transformer (exclusion on, C = 0.9)`.
fn system_label(sys: &SystemReport) -> String {
    let exclusion = match (sys.exclusion, sys.threshold) {
        (true, Some(c)) => format!("exclusion on, C = {c}"),
        (true, None) => "exclusion on".to_string(),
        (false, _) => "exclusion off".to_string(),
    };
    let base = sys.name.strip_suffix("-no-exclusion").unwrap_or(&sys.name);
    format!("{base} ({exclusion})")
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
        let binary = Config {
            binary_gripper_at: Some(0.3),
            ..Config::default()
        };
        let noted = SimReport::new(1, 2, binary, vec![a.clone(), b.clone()]);
        assert!(noted.table().contains("command: closed at 0.3"));
        assert_eq!(noted.gripper_note(), ", gripper as a command (C = 0.3)");
        let report = SimReport::new(1, 2, Config::default(), vec![a, b]);
        let table = report.table();
        assert!(table.contains("transformer"), "{table}");
        assert!(table.contains("100.0%"), "{table}");
        assert!(!table.contains("command") && report.gripper_note().is_empty());
        let fig = figure(&report).unwrap();
        // To look at it: GAZELINE_FIGURES_OUT=/tmp/figs cargo test -p gazeline-sim --lib report
        if let Some(out) = std::env::var_os("GAZELINE_FIGURES_OUT") {
            fig.write(Path::new(&out), FIGURE_NAME).unwrap();
        }
        // The first system's green_pick bar (100 %) is blue all the way up; the second
        // system's red_place bar (0 %) has no height.
        let bar = fig.region("bar 0 0").unwrap();
        let img = &fig.image;
        let mid =
            |r: figures::PxRect, y: i32| img.get_pixel(((r.x0 + r.x1) / 2 + 2) as u32, y as u32).0;
        assert_eq!(mid(bar, (bar.y0 + bar.y1) / 2), figures::series_colour(0));
        assert_eq!(mid(bar, bar.y0 + 3), figures::series_colour(0));
        let data = fig.regions.iter().find(|(n, _)| n == "data").unwrap().1;
        // 100 % of a 0-105 % axis: the bar's top lies 5/105 of the plot below its top.
        let want = data.y0 + (f64::from(data.height()) * 5.0 / 105.0).round() as i32;
        assert!((bar.y0 - want).abs() <= 1, "bar top {} want {want}", bar.y0);
        let empty = fig.region("bar 1 3").unwrap();
        assert!(empty.height() <= 1, "{empty:?}");
        // Half of the second system picks the green apple: half the height of the first bar.
        let half = fig.region("bar 1 0").unwrap();
        assert!((2 * half.height() as i32 - bar.height() as i32).abs() <= 2);
        assert_eq!(mid(half, half.y1 - 3), figures::series_colour(1));
        // The legend's squares carry the systems' colours.
        for k in 0..2 {
            let sq = fig.region(&format!("legend {k}")).unwrap();
            assert_eq!(mid(sq, (sq.y0 + sq.y1) / 2), figures::series_colour(k));
        }
        // The PNG decodes to the same pixels; the SVG names axes, subtasks, systems.
        let png = image::load_from_memory(&figures::png_bytes(img).unwrap())
            .unwrap()
            .to_rgb8();
        assert_eq!(&png, img);
        let doc = roxmltree::Document::parse(&fig.svg).unwrap();
        let texts: Vec<String> = doc
            .descendants()
            .filter(|n| n.has_tag_name("text"))
            .map(|n| n.text().unwrap_or("").trim().to_string())
            .collect();
        for want in [
            "Closed-loop success per subtask: 2 trials per system, seed 1",
            "green pick",
            "red place",
            "transformer (exclusion on)",
            "nonseq (exclusion on)",
            "100 %",
            "50 %",
            "0 %",
            "success rate (bar), 95 % Wilson interval (whisker)",
        ] {
            assert!(
                texts.iter().any(|t| t == want),
                "no <text> {want:?} in {texts:?}"
            );
        }
    }
}
