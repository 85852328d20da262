//! `gazeline demo`: the whole flow on the shipped `sample_logs/` with the shipped models, as a
//! new user would run it by hand: ingest, split, segment, export (shards and LeRobot v3),
//! analyze with the Transformer and the two baselines; a few closed-loop trials of the shipped
//! Transformer system in the simulator; then where each output is and how to open it.

use std::fmt::Write as _;
use std::path::Path;

use gazeline_base::error::{Error, Result};
use gazeline_export::{self as export, ExportFormat, ExportOptions};
use gazeline_learn::analysis::{self, AnalyzeOptions};
use gazeline_learn::eval::SplitFilter;
use gazeline_pipeline::ingest::{self, IngestOptions};

/// The shipped models, under `sample_logs/models/`.
pub const MODEL: &str = "gaze_transformer";
pub const BASELINES: [&str; 2] = ["gaze_lstm", "gaze_nonseq"];
/// The policy of the closed-loop trials (with [`MODEL`] as its gaze predictor).
pub const POLICY: &str = "policy_transformer";
/// Closed-loop trials the demo runs: a taste of `gazeline sim`, within the demo's minute (a
/// success rate needs `gazeline sim --trials 50`).
pub const SIM_TRIALS: usize = 3;

/// With three sample sessions the usual 10 % rounds to no validation episode; the demo holds
/// one of three out so the split shows. Ingest decides the split (sides never change once
/// given), and the `split` step after it confirms it.
pub const DEMO_VAL_FRACTION: f64 = 1.0 / 3.0;

pub fn run(sample_logs: &Path, out: &Path, progress: bool) -> Result<String> {
    let models = sample_logs.join("models");
    for m in [MODEL, POLICY].into_iter().chain(BASELINES) {
        if !models
            .join(m)
            .join(gazeline_nn::config::CONFIG_FILE)
            .is_file()
        {
            return Err(Error::invalid(
                models.join(m),
                "shipped model missing; run the demo from the repository root or pass --sample-logs",
            ));
        }
    }
    let mut s = String::new();
    let dataset = out.join("dataset");
    let ingest_opts = IngestOptions {
        progress,
        val_fraction: DEMO_VAL_FRACTION,
        ..IngestOptions::default()
    };
    let summary = ingest::run(&[sample_logs.to_path_buf()], &dataset, &ingest_opts)?;
    if !summary.failures.is_empty() {
        return Err(Error::invalid(
            sample_logs,
            format!("{} session(s) failed to ingest", summary.failures.len()),
        ));
    }
    s.push_str(&ingest::render_summary(&summary));
    let sides = gazeline_pipeline::split::run(
        &dataset,
        DEMO_VAL_FRACTION,
        0,
        Some(gazeline_pipeline::split::STRATUM_GREEN_PLATE),
    )?;
    let n_val = sides
        .values()
        .filter(|v| **v == gazeline_pipeline::split::Side::Val)
        .count();
    let _ = writeln!(
        s,
        "split    {} train, {n_val} val (1/3 for the demo; `gazeline split` keeps sides once given)",
        sides.len() - n_val
    );
    let seg = gazeline_pipeline::resegment::run_with_progress(&dataset, None, None, progress)?;
    s.push_str(&gazeline_pipeline::resegment::render_summary(&seg));

    let shards = out.join("shards");
    let lerobot = out.join("lerobot_v3");
    for (format, dir) in [
        (ExportFormat::Shards, &shards),
        (ExportFormat::LerobotV3, &lerobot),
    ] {
        let opts = ExportOptions {
            progress,
            ..ExportOptions::new(format)
        };
        let e = export::run(&dataset, dir, &opts)?;
        s.push_str(&export::render_summary(&e));
    }

    let rrd = out.join("analysis.rrd");
    let figures = out.join("figures");
    let report_path = out.join("report.json");
    let opts = AnalyzeOptions {
        baselines: BASELINES.iter().map(|b| models.join(b)).collect(),
        // The models were trained on other synthetic sessions: every sample episode is unseen.
        split: SplitFilter::All,
        rrd: Some(rrd.clone()),
        figures: Some(figures.clone()),
        report: Some(report_path.clone()),
        show_progress: progress,
        ..AnalyzeOptions::new(models.join(MODEL))
    };
    let report = analysis::run(&dataset, &opts)?;
    s.push('\n');
    s.push_str(&analysis::render_table(&report));

    let sim = out.join("sim");
    // The configuration `docs/sim.md` measures the shipped system in: Algorithm 1's exclusion
    // hurts these policies, and the gripper target is read as a close/open command.
    let config = crate::Config {
        exclusion: false,
        binary_gripper_at: Some(0.3),
        ..crate::Config::default()
    };
    let agent = crate::agent::ModelAgent::load(
        &models.join(MODEL),
        &models.join(POLICY),
        candle_core::Device::Cpu,
        config.exclusion,
        config.threshold,
    )
    .map_err(|e| sim_error(e, &models))?;
    let run = crate::system::SystemRun {
        name: "transformer-no-exclusion",
        gaze_model: models.join(MODEL).display().to_string(),
        policy_model: models.join(POLICY).display().to_string(),
        seed: 1,
        trials: SIM_TRIALS,
        config: &config,
        progress,
        keep_sessions: false,
    };
    let system = crate::system::run_system(&agent, &run, &sim.join(run.name))
        .map_err(|e| sim_error(e, &models))?;
    let sim_report = crate::report::SimReport::new(1, SIM_TRIALS, config, vec![system]);
    sim_report.write(&sim).map_err(|e| sim_error(e, &models))?;
    let _ = writeln!(
        s,
        "\nClosed loop: {SIM_TRIALS} simulated Replace trials of the shipped Transformer system, exclusion off (gazeline sim --no-exclusion --binary-gripper 0.3; 50+ trials for a rate):"
    );
    s.push_str(&sim_report.table());
    let outputs = [
        (
            format!("rerun {}", rrd.display()),
            "attention, gaze and subtasks per episode (Rerun 0.36 viewer)",
        ),
        (
            format!("{}/episodes/*.mcap", dataset.display()),
            "Foxglove: open the file; ROS 2: ros2 bag info",
        ),
        (
            format!("{}/episodes/*.parquet", dataset.display()),
            "pandas.read_parquet / duckdb",
        ),
        (
            shards.display().to_string(),
            "training shards (manifest.json, train/, val/)",
        ),
        (
            lerobot.display().to_string(),
            "LeRobotDataset(repo_id, root=...)",
        ),
        (format!("{}/", figures.display()), "figures, PNG and SVG"),
        (
            report_path.display().to_string(),
            "every number above as JSON",
        ),
        (
            format!("{}/", sim.display()),
            "closed-loop rollouts: report.json, success.png/.svg, transformer-no-exclusion/dataset",
        ),
    ];
    let width = outputs.iter().map(|(p, _)| p.len()).max().unwrap_or(0);
    s.push_str("\nOpen the outputs:\n");
    for (path, what) in &outputs {
        let _ = writeln!(s, "  {path:<width$}  # {what}");
    }
    Ok(s)
}

/// The simulator's error as the demo's: a network failure names the shipped models.
fn sim_error(e: crate::SimError, models: &Path) -> Error {
    match e {
        crate::SimError::Base(b) => b,
        other => Error::invalid(models, other.to_string()),
    }
}
