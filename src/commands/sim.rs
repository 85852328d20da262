//! `gazeline sim`.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{bail, Context};

use gazeline_sim::report::{FIGURE_FILE, FIGURE_SVG_FILE, REPORT_FILE};
use gazeline_sim::study::{Exclusion, Study, StudyOptions, Systems};

/// Run gaze + policy models in the closed-loop Replace task: success per subtask over seeded
/// trials, each rollout an episode of a dataset.
#[derive(clap::Args)]
#[command(
    after_help = "Examples:\n  gazeline sim --model sample_logs/models/gaze_transformer --policy sample_logs/models/policy_transformer --trials 20 --seed 1 --out /tmp/sim\n  gazeline sim --models-dir sample_logs/models --archs transformer,lstm,nonseq --trials 50 --seed 1 --out /tmp/sim3\n  gazeline sim --model M --policy P --compare-exclusion --trials 50 --out /tmp/sim_ablation\n  gazeline analyze /tmp/sim/transformer/dataset --model sample_logs/models/gaze_transformer --figures /tmp/sim/figures\n\nWrites OUT/report.json, OUT/success.png and OUT/success.svg and, per system, OUT/<system>/dataset (MCAP + Parquet, as ingest writes), OUT/<system>/trials/<episode>.json and OUT/<system>/rrd/<episode>.rrd (Rerun, with the feature rerun). See docs/sim.md.\n\nDAgger round: gazeline sim --model M --policy P --no-exclusion --expert-labels --trials 100 --seed 3000 --out /tmp/dagger1\n  gazeline train DEMOS /tmp/dagger1/transformer-no-exclusion/dataset --net policy --init P --out P2"
)]
pub struct Args {
    /// Gaze model folder (with --policy: one system).
    #[arg(long, requires = "policy", conflicts_with_all = ["models_dir", "archs"])]
    model: Option<PathBuf>,
    /// Policy model folder.
    #[arg(long, requires = "model")]
    policy: Option<PathBuf>,
    /// Folder holding gaze_<arch> and policy_<arch> model folders (with --archs).
    #[arg(long)]
    models_dir: Option<PathBuf>,
    /// Comma-separated architectures to run side by side (gaze_<arch> with policy_<arch>).
    #[arg(long, value_delimiter = ',', default_value = "transformer,lstm,nonseq")]
    archs: Vec<String>,
    /// Switch Algorithm 1's exclusion of stationary steps off.
    #[arg(long)]
    no_exclusion: bool,
    /// Run every system twice, with and without the exclusion, on the same trials.
    #[arg(long, conflicts_with = "no_exclusion")]
    compare_exclusion: bool,
    /// The exclusion threshold C (default: the policy's, 0.9).
    #[arg(long)]
    threshold: Option<f32>,
    #[arg(long, default_value_t = 20)]
    trials: usize,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Seconds per trial before its remaining subtasks count as failed.
    #[arg(long, default_value_t = 30.0)]
    time_limit: f64,
    /// Keep the raw session folders of the rollouts (OUT/<system>/sessions).
    #[arg(long)]
    keep_sessions: bool,
    /// DAgger: label every step with the state-feedback expert's action; the rollout dataset
    /// then holds the expert's actions (not the policy's) and splits 90/10, ready to train on
    /// beside the demonstrations (`gazeline train DEMOS OUT/<system>/dataset`).
    #[arg(long)]
    expert_labels: bool,
    /// Take the policy's gripper target as a command: closures at or above this value close
    /// the gripper fully (the fingers stop on an apple), below it open it.
    #[arg(long)]
    binary_gripper: Option<f64>,
    #[arg(long)]
    out: PathBuf,
    /// cpu, or cuda / cuda:N in a build with `--features cuda`.
    #[arg(long, default_value = "cpu")]
    device: gazeline_nn::DeviceSpec,
}

pub fn run(args: Args, progress: bool) -> anyhow::Result<ExitCode> {
    let systems = match (args.model, args.policy, args.models_dir) {
        (Some(gaze), Some(policy), None) => Systems::Pair { gaze, policy },
        (None, None, Some(dir)) => Systems::ModelsDir {
            dir,
            archs: args.archs,
        },
        _ => bail!("give either --model GAZE --policy POLICY, or --models-dir DIR [--archs ...]"),
    };
    let exclusion = match (args.compare_exclusion, args.no_exclusion) {
        (true, _) => Exclusion::Compare,
        (false, true) => Exclusion::Off,
        (false, false) => Exclusion::On,
    };
    let study = Study::new(StudyOptions {
        systems,
        exclusion,
        threshold: args.threshold,
        trials: args.trials,
        seed: args.seed,
        time_limit_s: args.time_limit,
        keep_sessions: args.keep_sessions,
        expert_labels: args.expert_labels,
        binary_gripper_at: args.binary_gripper,
        device: args.device,
        progress,
    })?;
    let out = args.out;
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let _lock = super::lock(&out, "sim")?;
    let report = study.run(&out)?;
    out!("{}", report.table());
    outln!(
        "report: {}  figure: {} and {}",
        out.join(REPORT_FILE).display(),
        out.join(FIGURE_FILE).display(),
        out.join(FIGURE_SVG_FILE).display()
    );
    Ok(ExitCode::SUCCESS)
}
