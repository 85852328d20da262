//! `gazeline sim`.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{bail, Context};

use gazeline_sim::agent::ModelAgent;
use gazeline_sim::report::{SimReport, SystemReport};
use gazeline_sim::system::{run_system, SystemRun};
use gazeline_sim::Config;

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

/// One system to run: its name and model folders.
struct Plan {
    name: String,
    gaze: PathBuf,
    policy: PathBuf,
    exclusion: bool,
}

fn plans(args: &Args) -> anyhow::Result<Vec<Plan>> {
    let pairs: Vec<(String, PathBuf, PathBuf)> = match (&args.model, &args.policy, &args.models_dir)
    {
        (Some(g), Some(p), None) => {
            let arch = gazeline_nn::ModelConfig::load(&gazeline_nn::io::config_path(p))
                .with_context(|| format!("reading the policy {}", p.display()))?
                .arch;
            vec![(arch.as_str().to_string(), g.clone(), p.clone())]
        }
        (None, None, Some(dir)) => args
            .archs
            .iter()
            .map(|a| {
                let arch: gazeline_nn::Arch = a.parse().map_err(anyhow::Error::msg)?;
                let name = arch.as_str();
                Ok((
                    name.to_string(),
                    dir.join(format!("gaze_{name}")),
                    dir.join(format!("policy_{name}")),
                ))
            })
            .collect::<anyhow::Result<_>>()?,
        _ => bail!("give either --model GAZE --policy POLICY, or --models-dir DIR [--archs ...]"),
    };
    let mut out = Vec::new();
    for (name, gaze, policy) in pairs {
        for dir in [&gaze, &policy] {
            if !dir.is_dir() {
                bail!("{}: no such model folder", dir.display());
            }
        }
        if args.compare_exclusion {
            out.push(Plan {
                name: name.clone(),
                gaze: gaze.clone(),
                policy: policy.clone(),
                exclusion: true,
            });
            out.push(Plan {
                name: format!("{name}-no-exclusion"),
                gaze,
                policy,
                exclusion: false,
            });
        } else {
            let name = if args.no_exclusion {
                format!("{name}-no-exclusion")
            } else {
                name
            };
            out.push(Plan {
                name,
                gaze,
                policy,
                exclusion: !args.no_exclusion,
            });
        }
    }
    Ok(out)
}

pub fn run(args: Args, progress: bool) -> anyhow::Result<ExitCode> {
    if args.trials == 0 {
        bail!("--trials must be at least 1");
    }
    if !(args.time_limit > 0.0) {
        bail!("--time-limit must be positive");
    }
    if let Some(c) = args.binary_gripper {
        if !(c > 0.0 && c <= 1.0) {
            bail!("--binary-gripper must be a closure in (0, 1], got {c}");
        }
    }
    let plans = plans(&args)?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let _lock = super::lock(&args.out, "sim")?;
    let device = args.device.open().context("opening the device")?;
    let mut systems: Vec<SystemReport> = Vec::new();
    let mut config = Config::default();
    for plan in &plans {
        config = Config {
            time_limit_s: args.time_limit,
            exclusion: plan.exclusion,
            threshold: args.threshold,
            expert_labels: args.expert_labels,
            binary_gripper_at: args.binary_gripper,
            ..Config::default()
        };
        let agent = ModelAgent::load(
            &plan.gaze,
            &plan.policy,
            device.clone(),
            plan.exclusion,
            args.threshold,
        )
        .with_context(|| {
            format!(
                "loading {} and {}",
                plan.gaze.display(),
                plan.policy.display()
            )
        })?;
        let dir = args.out.join(&plan.name);
        let run = SystemRun {
            name: &plan.name,
            gaze_model: display(&plan.gaze),
            policy_model: display(&plan.policy),
            seed: args.seed,
            trials: args.trials,
            config: &config,
            progress,
            keep_sessions: args.keep_sessions,
        };
        tracing::info!("{}: {} trials (seed {})", plan.name, args.trials, args.seed);
        let report = run_system(&agent, &run, &dir)
            .with_context(|| format!("simulating {} into {}", plan.name, dir.display()))?;
        systems.push(report);
    }
    // The shared settings (everything but the exclusion switch, which each system records).
    config.exclusion = !args.no_exclusion;
    let report = SimReport::new(args.seed, args.trials, config, systems);
    report
        .write(&args.out)
        .with_context(|| format!("writing the report into {}", args.out.display()))?;
    out!("{}", report.table());
    outln!(
        "report: {}  figure: {} and {}",
        args.out.join(gazeline_sim::report::REPORT_FILE).display(),
        args.out.join(gazeline_sim::report::FIGURE_FILE).display(),
        args.out
            .join(gazeline_sim::report::FIGURE_SVG_FILE)
            .display()
    );
    Ok(ExitCode::SUCCESS)
}

fn display(p: &Path) -> String {
    p.display().to_string()
}
