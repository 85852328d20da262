//! One system (an agent under one configuration) over N seeded trials: run them, write each
//! rollout (session folder, sidecar), ingest the rollouts into a dataset, and summarize.
//!
//! Layout under the system's folder:
//!
//! ```text
//! <system>/dataset/           the rollouts as an ingested dataset (episodes/*.mcap, *.parquet, dataset.json)
//! <system>/trials/<id>.json   per trial: outcome, steps, excluded steps, p/r, gaze attention rows
//! <system>/rrd/<id>.rrd       per trial, feature `rerun`: frames, predicted gaze, attention, exclusions
//! <system>/sessions/<id>/     the raw session folders ingest read (removed unless kept)
//! ```

use std::path::Path;

use gazeline_base::error::{Error, IoContext};

use crate::agent::Agent;
use crate::record::{
    episode_id, expert_actions, ingest_sessions, write_session, ExpertLabels, TrialSidecar,
};
use crate::report::{SystemReport, TrialSummary};
use crate::rollout::run_trials;
use crate::{Config, Result};

pub const DATASET_DIR: &str = "dataset";
pub const SESSIONS_DIR: &str = "sessions";

/// What to run and where to put it.
pub struct SystemRun<'a> {
    /// Names the folder and the episodes (`[a-z0-9_-]`).
    pub name: &'a str,
    pub gaze_model: String,
    pub policy_model: String,
    pub seed: u64,
    pub trials: usize,
    pub config: &'a Config,
    pub progress: bool,
    /// Keep the raw session folders after ingest.
    pub keep_sessions: bool,
}

/// Run a system's trials into `dir` (see the module doc) and return its report.
pub fn run_system<A>(agent: &A, run: &SystemRun<'_>, dir: &Path) -> Result<SystemReport>
where
    A: Agent + Clone + Send + Sync,
{
    if run.name.is_empty()
        || !run
            .name
            .chars()
            .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_' || c == '-')
    {
        return Err(Error::Usage(format!(
            "system name {:?}: use lower-case letters, digits, '_' and '-'",
            run.name
        ))
        .into());
    }
    let sessions = dir.join(SESSIONS_DIR);
    std::fs::create_dir_all(&sessions).at(&sessions)?;
    let bar = gazeline_base::progress::bar(run.trials as u64, run.name, run.progress);
    let cfg = run.config;
    let summaries = run_trials(agent, run.seed, run.trials, cfg, |trial_run| {
        let id = episode_id(run.name, run.seed, trial_run.trial.index);
        write_session(&trial_run, &id, cfg.fps, &sessions.join(&id))?;
        let sidecar = TrialSidecar::of(&trial_run, &id, run.seed);
        sidecar.write(dir)?;
        #[cfg(feature = "rerun")]
        {
            let rrd_dir = dir.join(crate::rrd::RRD_DIR);
            std::fs::create_dir_all(&rrd_dir).at(&rrd_dir)?;
            let bytes = crate::rrd::trial_recording(&trial_run, &id, cfg.fps)?;
            gazeline_base::fsutil::write_bytes_atomic(&rrd_dir.join(format!("{id}.rrd")), &bytes)?;
        }
        bar.inc(1);
        tracing::debug!(episode = %id, outcome = ?trial_run.outcome, "trial done");
        let labels = expert_actions(&trial_run).map(|a| (id.clone(), a));
        let summary = TrialSummary {
            trial: trial_run.trial.index,
            episode: id,
            green_plate: sidecar.green_plate.clone(),
            outcome: trial_run.outcome,
            steps: trial_run.steps.len(),
            excluded_steps: sidecar.excluded_steps.len(),
        };
        Ok((summary, labels))
    })?;
    bar.finish_and_clear();
    let (summaries, labels): (Vec<TrialSummary>, Vec<_>) = summaries.into_iter().unzip();
    let labels: ExpertLabels = labels.into_iter().flatten().collect();
    let dataset = dir.join(DATASET_DIR);
    let summary = ingest_sessions(&sessions, &dataset, cfg.fps, run.progress, &labels)?;
    if let Some((path, e)) = summary.failures.first() {
        return Err(Error::invalid(
            path,
            format!("a rollout did not ingest (a simulator bug): {e}"),
        )
        .into());
    }
    if !run.keep_sessions {
        std::fs::remove_dir_all(&sessions).at(&sessions)?;
    }
    Ok(SystemReport::new(
        run.name.to_string(),
        run.gaze_model.clone(),
        run.policy_model.clone(),
        cfg.exclusion,
        cfg.exclusion.then_some(cfg.threshold).flatten(),
        summaries,
    ))
}
