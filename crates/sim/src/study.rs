//! A study: the systems one `gazeline sim` run compares (a gaze + policy pair, or one pair per
//! architecture of a models folder; each with Algorithm 1's exclusion on, off, or both ways on
//! the same trials), run one after another into `OUT/<system>/` and summed up in one
//! [`SimReport`] (`OUT/report.json` and the figure).
//!
//! [`Study::new`] checks the settings and finds the model folders before anything is written;
//! [`Study::run`] opens the device, runs every system and writes the report.

use std::path::{Path, PathBuf};

use crate::agent::ModelAgent;
use crate::report::{SimReport, SystemReport};
use crate::system::{run_system, SystemRun};
use crate::{Config, Result, SimError};
use gazeline_base::error::{Error, ResultContext};
use gazeline_nn::{Arch, DeviceSpec, ModelConfig};

/// Which gaze and policy models to run.
#[derive(Debug, Clone)]
pub enum Systems {
    /// One system, named after the policy's architecture.
    Pair { gaze: PathBuf, policy: PathBuf },
    /// `gaze_<arch>` with `policy_<arch>` of `dir`, for each architecture named.
    ModelsDir { dir: PathBuf, archs: Vec<String> },
}

/// Algorithm 1's exclusion of stationary steps, per system.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Exclusion {
    /// On, as the paper runs it.
    #[default]
    On,
    /// Off: systems named `<arch>-no-exclusion`.
    Off,
    /// Each system twice on the same trials, with and without.
    Compare,
}

/// Everything a `gazeline sim` run is asked for.
#[derive(Debug, Clone)]
pub struct StudyOptions {
    pub systems: Systems,
    pub exclusion: Exclusion,
    /// The exclusion threshold C; `None`: the policy's.
    pub threshold: Option<f32>,
    pub trials: usize,
    pub seed: u64,
    pub time_limit_s: f64,
    /// Keep the raw session folders of the rollouts (`OUT/<system>/sessions`).
    pub keep_sessions: bool,
    /// DAgger: the rollouts labelled with the state-feedback expert's actions.
    pub expert_labels: bool,
    /// Read the gripper target as a close/open command at this closure.
    pub binary_gripper_at: Option<f64>,
    pub device: DeviceSpec,
    pub progress: bool,
}

/// One system to run: its name and model folders.
#[derive(Debug, Clone, PartialEq)]
pub struct SystemPlan {
    pub name: String,
    pub gaze: PathBuf,
    pub policy: PathBuf,
    pub exclusion: bool,
}

/// A checked study, ready to run.
#[derive(Debug, Clone)]
pub struct Study {
    pub options: StudyOptions,
    pub systems: Vec<SystemPlan>,
}

impl Study {
    /// Check the settings and find every system's model folders.
    pub fn new(options: StudyOptions) -> Result<Study> {
        if options.trials == 0 {
            return Err(usage("--trials must be at least 1"));
        }
        if !(options.time_limit_s > 0.0) {
            return Err(usage("--time-limit must be positive"));
        }
        if let Some(c) = options.binary_gripper_at {
            if !(c > 0.0 && c <= 1.0) {
                return Err(usage(format!(
                    "--binary-gripper must be a closure in (0, 1], got {c}"
                )));
            }
        }
        let systems = plan_systems(&options)?;
        Ok(Study { options, systems })
    }

    /// Run every system into `out/<system>/` and write the report into `out`.
    pub fn run(&self, out: &Path) -> Result<SimReport> {
        let o = &self.options;
        let device = o.device.open().context(|| "opening the device")?;
        let mut systems: Vec<SystemReport> = Vec::new();
        let mut config = Config::default();
        for plan in &self.systems {
            config = Config {
                time_limit_s: o.time_limit_s,
                exclusion: plan.exclusion,
                threshold: o.threshold,
                expert_labels: o.expert_labels,
                binary_gripper_at: o.binary_gripper_at,
                ..Config::default()
            };
            let agent = ModelAgent::load(
                &plan.gaze,
                &plan.policy,
                device.clone(),
                plan.exclusion,
                o.threshold,
            )
            .map_err(|e| {
                context(
                    format!(
                        "loading {} and {}",
                        plan.gaze.display(),
                        plan.policy.display()
                    ),
                    e,
                )
            })?;
            let dir = out.join(&plan.name);
            let run = SystemRun {
                name: &plan.name,
                gaze_model: plan.gaze.display().to_string(),
                policy_model: plan.policy.display().to_string(),
                seed: o.seed,
                trials: o.trials,
                config: &config,
                progress: o.progress,
                keep_sessions: o.keep_sessions,
            };
            tracing::info!("{}: {} trials (seed {})", plan.name, o.trials, o.seed);
            let report = run_system(&agent, &run, &dir).map_err(|e| {
                context(
                    format!("simulating {} into {}", plan.name, dir.display()),
                    e,
                )
            })?;
            systems.push(report);
        }
        // The shared settings (everything but the exclusion switch, which each system records).
        config.exclusion = o.exclusion != Exclusion::Off;
        let report = SimReport::new(o.seed, o.trials, config, systems);
        report
            .write(out)
            .map_err(|e| context(format!("writing the report into {}", out.display()), e))?;
        Ok(report)
    }
}

fn usage(message: impl Into<String>) -> SimError {
    SimError::Base(Error::Usage(message.into()))
}

fn context(what: String, e: SimError) -> SimError {
    SimError::Base(Error::context(what, e))
}

/// The systems in the order they run: per model pair, with the exclusion first where both.
fn plan_systems(o: &StudyOptions) -> Result<Vec<SystemPlan>> {
    let pairs: Vec<(String, PathBuf, PathBuf)> = match &o.systems {
        Systems::Pair { gaze, policy } => {
            let arch = ModelConfig::load(&gazeline_nn::io::config_path(policy))
                .context(|| format!("reading the policy {}", policy.display()))?
                .arch;
            vec![(arch.as_str().to_string(), gaze.clone(), policy.clone())]
        }
        Systems::ModelsDir { dir, archs } => archs
            .iter()
            .map(|a| {
                let arch: Arch = a.parse().map_err(usage)?;
                let name = arch.as_str();
                Ok((
                    name.to_string(),
                    dir.join(format!("gaze_{name}")),
                    dir.join(format!("policy_{name}")),
                ))
            })
            .collect::<Result<_>>()?,
    };
    let mut out = Vec::new();
    for (name, gaze, policy) in pairs {
        for dir in [&gaze, &policy] {
            if !dir.is_dir() {
                return Err(usage(format!("{}: no such model folder", dir.display())));
            }
        }
        let plan = |name: String, exclusion: bool| SystemPlan {
            name,
            gaze: gaze.clone(),
            policy: policy.clone(),
            exclusion,
        };
        match o.exclusion {
            Exclusion::Compare => {
                out.push(plan(name.clone(), true));
                out.push(plan(format!("{name}-no-exclusion"), false));
            }
            Exclusion::Off => out.push(plan(format!("{name}-no-exclusion"), false)),
            Exclusion::On => out.push(plan(name, true)),
        }
    }
    Ok(out)
}
