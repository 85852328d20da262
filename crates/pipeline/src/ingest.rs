//! `gazeline ingest`: session folders -> a dataset folder of MCAP + Parquet episodes.
//!
//! Per session (in parallel): read -> sync -> segment -> write Parquet, MCAP, the episode entry
//! and the accounting report. Then the split is assigned and `dataset.json` rebuilt from the
//! episode entries present, so folders from several `--shard K/N` runs merge by copying.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use rayon::prelude::*;

use crate::report::{EpisodeReport, StreamAccount};
use crate::segment::{self, Segmentation, TaskDef};
use crate::shard_record::{write_shard_record, ShardRun};
use crate::split::Side;
use crate::sync::{self, SyncOptions, SyncReport};
use gazeline_base::error::{Error, IoContext, Result};
use gazeline_base::shard::Shard;
use gazeline_formats::dataset::{self, EpisodeEntry, SourceFile};
use gazeline_formats::{frame_table, mcap};
use gazeline_session::{Session, StreamReport, SESSION_FILE};

/// Whether the session `id` belongs to `shard` (by hash, so adding sessions never moves
/// another session to a different shard).
pub fn session_in_shard(shard: Shard, id: &str) -> bool {
    crate::split::rank_key(0x0053_4841_5244, id) % shard.n as u64 == (shard.k - 1) as u64
}

#[derive(Debug, Clone)]
pub struct IngestOptions {
    pub sync: SyncOptions,
    pub jobs: Option<usize>,
    pub shard: Option<Shard>,
    pub val_fraction: f64,
    pub split_seed: u64,
    /// Show progress bars (off in tests).
    pub progress: bool,
    /// A gazeline executable to read HDF5 episodes in first, in a child process
    /// (`hdf5_episode::probe_in_child`); `None` reads them in this process only.
    pub hdf5_probe_exe: Option<PathBuf>,
    /// Actions from a labeller, by session id, one per episode frame, written in place of
    /// `state[t+1] - state[t]` (DAgger: an expert's answer at the states a policy reached).
    /// A labelled session must ingest as one episode of exactly that many frames.
    pub action_labels: BTreeMap<String, ActionLabels>,
}

/// One session's relabelled actions ([`IngestOptions::action_labels`]).
#[derive(Debug, Clone, PartialEq)]
pub struct ActionLabels {
    /// Who gave them, for the episode's report (e.g. `"gazeline sim expert"`).
    pub source: String,
    pub actions: Vec<[f32; 10]>,
}

impl Default for IngestOptions {
    fn default() -> Self {
        IngestOptions {
            sync: SyncOptions::default(),
            jobs: None,
            shard: None,
            val_fraction: 0.1,
            split_seed: 0,
            progress: false,
            hdf5_probe_exe: None,
            action_labels: BTreeMap::new(),
        }
    }
}

/// The result of one ingest run.
#[derive(Debug, Default)]
pub struct IngestSummary {
    pub dataset: PathBuf,
    pub episodes: Vec<EpisodeSummary>,
    pub failures: Vec<(PathBuf, Error)>,
    pub skipped_by_shard: usize,
    pub split_assigned: bool,
}

#[derive(Debug, Clone)]
pub struct EpisodeSummary {
    pub id: String,
    /// The session it came from (several episodes when it was split at a long stall).
    pub session_id: String,
    pub frames: u64,
    pub split: Option<Side>,
    pub raw_records: u64,
    pub raw_dropped: u64,
    pub ticks_dropped: u64,
    /// Frames flagged stale: camera, state (robot or gripper).
    pub frames_camera_stale: u64,
    pub frames_state_stale: u64,
    /// Stalls kept and flagged, and stalls the episode was split at.
    pub stalls_flagged: u64,
    pub stalls_split: u64,
    /// The synchronization's warnings (also in the episode's report).
    pub sync_warnings: Vec<String>,
    pub segmentation_warning: Option<String>,
}

/// Find session folders: each input is a session (has `session.toml`) or a parent of some.
pub fn discover_sessions(inputs: &[PathBuf]) -> Result<Vec<PathBuf>> {
    let mut found = Vec::new();
    for input in inputs {
        if input.join(SESSION_FILE).is_file() {
            found.push(input.clone());
            continue;
        }
        if !input.is_dir() {
            return Err(Error::invalid(
                input,
                "not a session folder (no session.toml) nor a folder of sessions",
            ));
        }
        let mut here: Vec<PathBuf> = std::fs::read_dir(input)
            .at(input)?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.join(SESSION_FILE).is_file())
            .collect();
        if here.is_empty() {
            return Err(Error::invalid(
                input,
                "no session folders (with a session.toml) inside",
            ));
        }
        here.sort();
        found.extend(here);
    }
    found.sort();
    found.dedup();
    Ok(found)
}

/// Run ingest over `inputs` into `out`.
pub fn run(inputs: &[PathBuf], out: &Path, opts: &IngestOptions) -> Result<IngestSummary> {
    let sessions = discover_sessions(inputs)?;
    std::fs::create_dir_all(out.join(dataset::EPISODES_DIR)).at(out)?;
    std::fs::create_dir_all(out.join(dataset::REPORTS_DIR)).at(out)?;

    // Read configs first: ids for the shard and split, strata from the annotations.
    let mut selected = Vec::new();
    let mut summary = IngestSummary {
        dataset: out.to_path_buf(),
        ..Default::default()
    };
    for dir in sessions {
        match gazeline_session::SessionConfig::load(&dir) {
            Ok(cfg) => {
                if opts
                    .shard
                    .is_some_and(|s| !session_in_shard(s, &cfg.session_id))
                {
                    summary.skipped_by_shard += 1;
                } else {
                    selected.push((dir, cfg));
                }
            }
            Err(e) => summary.failures.push((dir, e)),
        }
    }
    // Folders that claim one session_id would write the same files: each of them fails, naming
    // the others; the other sessions go on.
    let mut dirs_by_id: BTreeMap<String, Vec<PathBuf>> = BTreeMap::new();
    for (dir, cfg) in &selected {
        dirs_by_id
            .entry(cfg.session_id.clone())
            .or_default()
            .push(dir.clone());
    }
    let (selected, clashing): (Vec<_>, Vec<_>) = selected
        .into_iter()
        .partition(|(_, cfg)| dirs_by_id[&cfg.session_id].len() == 1);
    for (dir, cfg) in clashing {
        let others: Vec<String> = dirs_by_id[&cfg.session_id]
            .iter()
            .filter(|d| **d != dir)
            .map(|d| d.display().to_string())
            .collect();
        let error = Error::invalid(
            dir.join(SESSION_FILE),
            format!(
                "session_id {:?} is also used by {}; session ids name the output files and must be unique: give each session its own session_id",
                cfg.session_id,
                others.join(", ")
            ),
        );
        summary.failures.push((dir, error));
    }

    // Sides are decided before anything is written, so each MCAP carries its final split. A
    // share of a sharded run leaves them to `gazeline split` over the merged folder.
    let sides = if opts.shard.is_none() {
        planned_sides(out, &selected, opts)
    } else {
        BTreeMap::new()
    };

    let bar = gazeline_base::progress::bar(selected.len() as u64, "ingest", opts.progress);
    let work = || {
        selected
            .par_iter()
            .map(|(dir, cfg)| {
                let side = sides.get(&cfg.session_id).copied();
                let r = ingest_session(dir, out, opts, side);
                bar.inc(1);
                (dir.clone(), r)
            })
            .collect::<Vec<_>>()
    };
    let results = match opts.jobs {
        Some(j) => rayon::ThreadPoolBuilder::new()
            .num_threads(j.max(1))
            .build()
            .map_err(|e| Error::Usage(format!("cannot start {j} worker threads: {e}")))?
            .install(work),
        None => work(),
    };
    bar.finish_and_clear();
    for (dir, r) in results {
        match r {
            Ok(parts) => summary.episodes.extend(parts),
            Err(e) => summary.failures.push((dir, e)),
        }
    }
    summary.episodes.sort_by(|a, b| a.id.cmp(&b.id));

    // A share of a sharded run leaves the split to `gazeline split` over the merged folder.
    // When no session converted and the folder had none, there is nothing to split: the
    // summary's failures are the answer, not "no episodes".
    let has_entries = dataset::load_episode_entries(out).is_ok_and(|e| !e.is_empty());
    if opts.shard.is_none() && has_entries {
        let assigned = crate::split::run(
            out,
            opts.val_fraction,
            opts.split_seed,
            Some(crate::split::STRATUM_GREEN_PLATE),
        )?;
        for ep in &mut summary.episodes {
            ep.split = assigned.get(&ep.id).copied();
        }
        summary.split_assigned = true;
    } else if has_entries {
        // The settings a single-process ingest would split with, applied by `gazeline merge`.
        let settings = dataset::load_manifest(out)
            .map(|m| m.split)
            .unwrap_or_else(|_| ingest_split_settings(opts));
        dataset::rebuild_manifest(out, &settings)?;
    }
    if let Some(shard) = opts.shard {
        let sessions = summary
            .episodes
            .iter()
            .map(|e| &e.session_id)
            .collect::<std::collections::BTreeSet<_>>()
            .len()
            + summary.failures.len();
        let run = ShardRun {
            shard,
            sync: &opts.sync,
            hdf5_probe: opts.hdf5_probe_exe.is_some(),
            split: ingest_split_settings(opts),
            sessions: sessions as u64,
            skipped_by_shard: summary.skipped_by_shard as u64,
            failures: &summary.failures,
        };
        write_shard_record(out, &run)?;
    }
    Ok(summary)
}

/// The split a single-process ingest assigns: `opts`' fraction and seed, stratified by the
/// green plate.
pub fn ingest_split_settings(opts: &IngestOptions) -> dataset::SplitSettings {
    dataset::SplitSettings {
        seed: opts.split_seed,
        val_fraction: opts.val_fraction,
        stratify: Some(crate::split::STRATUM_GREEN_PLATE.to_string()),
    }
}

/// The split sides of the dataset once these sessions are in: episodes already in `out` keep
/// theirs; new ones are assigned by [`crate::split::assign`], stratified by the green plate.
fn planned_sides(
    out: &Path,
    selected: &[(PathBuf, gazeline_session::SessionConfig)],
    opts: &IngestOptions,
) -> BTreeMap<String, Side> {
    let mut items: BTreeMap<String, crate::split::SplitItem> = dataset::load_episode_entries(out)
        .unwrap_or_default()
        .into_iter()
        .map(|e| {
            // By session, as `split::assign_sides` does: the parts of a session share a side.
            let item = crate::split::SplitItem {
                id: e.session_id.clone(),
                stratum: e.stratum,
                current: e.split,
            };
            (e.session_id, item)
        })
        .collect();
    for (dir, cfg) in selected {
        let file = dir.join(
            cfg.annotations
                .clone()
                .unwrap_or_else(|| PathBuf::from(gazeline_session::ANNOTATIONS_FILE)),
        );
        // An unreadable annotations file fails its session later, with its own error.
        let stratum = gazeline_session::Annotations::load(&file)
            .ok()
            .and_then(|a| a.scene)
            .map(|s| s.green_plate);
        let current = items.get(&cfg.session_id).and_then(|i| i.current);
        items.insert(
            cfg.session_id.clone(),
            crate::split::SplitItem {
                id: cfg.session_id.clone(),
                stratum,
                current,
            },
        );
    }
    let items: Vec<_> = items.into_values().collect();
    crate::split::assign(&items, opts.val_fraction, opts.split_seed)
}

/// One session: read, synchronize (one episode, or one per part between long stalls), segment
/// and write each episode's Parquet, MCAP, entry and report.
fn ingest_session(
    dir: &Path,
    out: &Path,
    opts: &IngestOptions,
    split: Option<Side>,
) -> Result<Vec<EpisodeSummary>> {
    if let Some(exe) = &opts.hdf5_probe_exe {
        for file in gazeline_session::SessionConfig::load(dir)?.hdf5_files(dir) {
            gazeline_readers::hdf5_episode::probe_in_child(exe, &file)?;
        }
    }
    let session = gazeline_readers::load_session(dir)?;
    let parts = sync::synchronize_parts(&session, &opts.sync)?;
    let task = session_task(dir, &session)?;
    let source_files = source_files(&session)?;
    let session_toml_path = dir.join(SESSION_FILE);
    let session_toml = std::fs::read_to_string(&session_toml_path).at(&session_toml_path)?;
    let annotations = annotations_text(&session)?;
    let reports = [
        &session.camera.report,
        &session.gaze.report,
        &session.robot.report,
    ];
    let labels = opts.action_labels.get(&session.config.session_id);
    if let Some(l) = labels {
        let frames: Vec<usize> = parts.iter().map(|(e, _)| e.frames.len()).collect();
        if frames != [l.actions.len()] {
            return Err(Error::invalid(
                dir,
                format!(
                    "{} relabelled actions given, but the session ingests as episode(s) of {frames:?} frames; labels need one episode with one action per frame",
                    l.actions.len()
                ),
            ));
        }
    }
    let mut summaries = Vec::with_capacity(parts.len());
    for (p, (mut episode, sync_report)) in parts.into_iter().enumerate() {
        if let Some(l) = labels {
            for (f, a) in episode.frames.iter_mut().zip(&l.actions) {
                f.action = *a;
                f.action_is_pad = false;
            }
        }
        let seg = segment_session(&session, &mut episode, &task);
        if let Some(w) = &seg.warning {
            tracing::warn!("{}: {w}", episode.id);
        }
        let id = episode.id.clone();
        let mut entry = EpisodeEntry::for_episode(&episode, source_files.clone());
        entry.split = split;
        entry.stratum = session
            .annotations
            .as_ref()
            .and_then(|a| a.scene.as_ref())
            .map(|s| s.green_plate.clone());

        frame_table::write_episode(&out.join(&entry.parquet), &episode)?;
        // Each part's MCAP carries the session's whole raw log, so it opens on its own.
        let meta = mcap::EpisodeMeta::new(split, source_files.clone(), session_toml.clone())
            .with_annotations(annotations.clone());
        let mcap_stats = mcap::write_episode(&out.join(&entry.mcap), &session, &episode, &meta)?;

        let report = EpisodeReport {
            episode: id.clone(),
            session_dir: dir.to_path_buf(),
            streams: stream_accounts(&session, &sync_report, &mcap_stats.messages_per_topic),
            sync: sync_report.clone(),
            segmentation: seg.clone(),
            mcap_messages: mcap_stats.messages_per_topic.clone(),
            action_labels: labels.map(|l| l.source.clone()),
        };
        report.write(&out.join(&entry.report))?;
        dataset::write_episode_entry(out, &entry)?;
        let stalls = |o: sync::StallOutcome| {
            sync_report.stalls.iter().filter(|s| s.outcome == o).count() as u64
        };
        summaries.push(EpisodeSummary {
            id,
            session_id: session.config.session_id.clone(),
            frames: episode.frames.len() as u64,
            split,
            // The session's raw records, counted once: on its first part.
            raw_records: if p == 0 {
                reports.iter().map(|r| r.records).sum()
            } else {
                0
            },
            raw_dropped: if p == 0 {
                reports.iter().map(|r| r.dropped_total()).sum()
            } else {
                0
            },
            sync_warnings: sync_report.warnings.clone(),
            ticks_dropped: sync_report.ticks_dropped.values().sum(),
            frames_camera_stale: sync_report.frames_camera_stale,
            frames_state_stale: sync_report.frames_state_stale,
            stalls_flagged: stalls(sync::StallOutcome::Flagged),
            stalls_split: stalls(sync::StallOutcome::Split),
            segmentation_warning: seg.warning,
        });
    }
    Ok(summaries)
}

/// The session's task: built in, or `<task>.task.toml` in the session folder.
fn session_task(dir: &Path, session: &Session) -> Result<TaskDef> {
    if let Some(t) = TaskDef::builtin(&session.config.task) {
        return Ok(t);
    }
    let path = dir.join(TaskDef::file_name(&session.config.task));
    if !path.is_file() {
        return Err(Error::invalid(
            dir.join(SESSION_FILE),
            format!(
                "task {:?} is not built in (built in: replace) and {} does not exist: add that task file or fix `task`",
                session.config.task,
                path.display()
            ),
        ));
    }
    TaskDef::load(&path)
}

/// Segment the episode by the session's gripper signal, or by the manual starts of its
/// annotations when it has some.
fn segment_session(
    session: &Session,
    episode: &mut gazeline_session::episode::Episode,
    task: &TaskDef,
) -> Segmentation {
    let manual = session.annotations.as_ref().and_then(|a| {
        (!a.subtask_start_s.is_empty()).then(|| segment::ManualStarts {
            start_s: a.subtask_start_s.clone(),
            start_frame: BTreeMap::new(),
        })
    });
    let closure: Vec<(f64, f64)> = session
        .gripper
        .samples
        .iter()
        .map(|s| (s.t_session_s, session.config.robot.gripper.closure(s.raw)))
        .collect();
    segment::segment_episode(episode, task, &closure, manual.as_ref())
}

/// The report's `streams`: each stream's reader report with what reached the MCAP and the
/// frames.
fn stream_accounts(
    session: &Session,
    sync_report: &SyncReport,
    mcap_messages: &BTreeMap<String, u64>,
) -> BTreeMap<String, StreamAccount> {
    let account = |r: &StreamReport, topic: &str, used: u64| StreamAccount {
        reader: r.clone(),
        written_to_mcap: mcap_messages.get(topic).copied().unwrap_or(0),
        used_by_frames: used,
    };
    BTreeMap::from([
        (
            "camera".to_string(),
            account(
                &session.camera.report,
                mcap::TOPIC_IMAGE_LEFT,
                sync_report.camera_frames_used,
            ),
        ),
        (
            "gaze".to_string(),
            account(
                &session.gaze.report,
                mcap::TOPIC_GAZE_RAW,
                sync_report.gaze_samples_used,
            ),
        ),
        (
            "robot".to_string(),
            account(
                &session.robot.report,
                mcap::TOPIC_JOINT_STATES,
                sync_report.robot_samples_used,
            ),
        ),
    ])
}

/// The verbatim text of the session's annotations file, if it has one (the MCAP attaches it).
fn annotations_text(session: &Session) -> Result<Option<String>> {
    let path = match &session.config.annotations {
        Some(rel) => session.dir.join(rel),
        None => session.dir.join(gazeline_session::ANNOTATIONS_FILE),
    };
    if session.annotations.is_none() || !path.is_file() {
        return Ok(None);
    }
    std::fs::read_to_string(&path).at(&path).map(Some)
}

/// The session's files with their hashes (relative paths, sorted), for provenance.
fn source_files(session: &Session) -> Result<Vec<SourceFile>> {
    let cfg = &session.config;
    let mut files = vec![
        PathBuf::from(SESSION_FILE),
        cfg.gaze.file.clone(),
        cfg.robot.file.clone(),
    ];
    files.extend(cfg.camera.timestamps.clone());
    files.extend(cfg.camera.bag.clone());
    files.extend(cfg.camera.file.clone());
    if let Some(g) = &cfg.robot.gripper.file {
        files.push(g.clone());
    }
    // A rosbag2 folder: its metadata.yaml and .mcap files.
    let files: Vec<PathBuf> = files
        .into_iter()
        .flat_map(|rel| {
            let abs = session.dir.join(&rel);
            if abs.is_dir() {
                let mut inside: Vec<PathBuf> = std::fs::read_dir(&abs)
                    .into_iter()
                    .flatten()
                    .filter_map(|e| e.ok())
                    .filter(|e| e.path().is_file())
                    .map(|e| rel.join(e.file_name()))
                    .collect();
                inside.sort();
                inside
            } else {
                vec![rel]
            }
        })
        .collect();
    let mut files = files;
    files.sort();
    files.dedup();
    files
        .into_iter()
        .map(|rel| SourceFile::hash(&session.dir, &rel))
        .collect()
}

/// The one-screen summary printed at the end of `gazeline ingest`.
pub fn render_summary(s: &IngestSummary) -> String {
    use std::fmt::Write;
    let mut o = String::new();
    let frames: u64 = s.episodes.iter().map(|e| e.frames).sum();
    let records: u64 = s.episodes.iter().map(|e| e.raw_records).sum();
    let dropped: u64 = s.episodes.iter().map(|e| e.raw_dropped).sum();
    let ticks: u64 = s.episodes.iter().map(|e| e.ticks_dropped).sum();
    let _ = writeln!(o, "dataset  {}", s.dataset.display());
    let _ = writeln!(
        o,
        "episodes {} written, {} failed{}",
        s.episodes.len(),
        s.failures.len(),
        if s.skipped_by_shard > 0 {
            format!(", {} left to other shards", s.skipped_by_shard)
        } else {
            String::new()
        }
    );
    let n_val = s
        .episodes
        .iter()
        .filter(|e| e.split == Some(Side::Val))
        .count();
    if s.episodes.is_empty() {
        // Nothing converted: no split to speak of; the failures below say why.
    } else if s.split_assigned {
        let _ = writeln!(
            o,
            "split    {} train, {} val",
            s.episodes.len() - n_val,
            n_val
        );
    } else {
        let _ = writeln!(
            o,
            "split    not assigned (sharded run): merge the shard folders, then `gazeline split {}`",
            s.dataset.display()
        );
    }
    let _ = writeln!(
        o,
        "frames   {frames}; raw records {records}, {dropped} dropped by readers (see reports/)"
    );
    let cam: u64 = s.episodes.iter().map(|e| e.frames_camera_stale).sum();
    let state: u64 = s.episodes.iter().map(|e| e.frames_state_stale).sum();
    let split: u64 = s.episodes.iter().map(|e| e.stalls_split).sum();
    if cam + state + ticks > 0 {
        let _ = writeln!(
            o,
            "stale    {cam} frames with a stale camera image, {state} with a stale robot/gripper state (flagged camera_stale, state_stale); {ticks} ticks dropped at {split} stalls longer than the --max-stall limit, the episodes split there"
        );
    }
    /// Per episode, at most this many sync warnings in the summary (all are in the report).
    const SHOWN: usize = 3;
    for e in &s.episodes {
        for w in e.sync_warnings.iter().take(SHOWN) {
            let _ = writeln!(o, "warning  {}: {w}", e.id);
        }
        if e.sync_warnings.len() > SHOWN {
            let _ = writeln!(
                o,
                "warning  {}: {} more sync warnings in reports/{}.json",
                e.id,
                e.sync_warnings.len() - SHOWN,
                e.id
            );
        }
        if let Some(w) = &e.segmentation_warning {
            let _ = writeln!(o, "warning  {}: {w}", e.id);
        }
    }
    for (dir, err) in &s.failures {
        let _ = writeln!(o, "FAILED   {}: {err}", dir.display());
    }
    o
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::segment::{Event, EventKind};
    use crate::sync::TickDrop;
    use gazeline_session::episode::{BoundarySource, SubtaskBoundary};
    use gazeline_session::DropReason;

    fn sample_report() -> EpisodeReport {
        let mut camera = StreamReport::new("camera/timestamps.csv");
        camera.records = 12;
        camera.kept = 11;
        camera.drop_record(
            DropReason::UndecodableImage,
            7,
            "image does not decode: \"é\"\t",
        );
        let account = |reader: StreamReport| StreamAccount {
            reader,
            written_to_mcap: 11,
            used_by_frames: 9,
        };
        let mut sync = SyncReport {
            ticks: 10,
            frames: 9,
            t_start_session_s: 0.1 + 0.2,
            t_end_session_s: 1.0 / 3.0,
            warnings: vec!["robot log ends early".into()],
            ..Default::default()
        };
        sync.ticks_dropped.insert(TickDrop::LongStall, 1);
        EpisodeReport {
            episode: "ep_1".into(),
            session_dir: PathBuf::from("/data/sessions/ep_1"),
            streams: BTreeMap::from([
                ("camera".to_string(), account(camera)),
                ("gaze".to_string(), account(StreamReport::new("gaze.csv"))),
            ]),
            sync,
            segmentation: Segmentation {
                boundaries: vec![SubtaskBoundary {
                    subtask: "pick".into(),
                    start_frame: 0,
                    source: BoundarySource::Events,
                }],
                events: vec![Event {
                    kind: EventKind::Grasp,
                    t_session_s: 2.0 / 7.0,
                }],
                warning: None,
            },
            mcap_messages: BTreeMap::from([("/gaze/raw".to_string(), 40)]),
            action_labels: Some("gazeline sim expert".into()),
        }
    }

    #[test]
    fn a_report_reads_back_and_rewrites_to_the_same_bytes() {
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("ep_1.json");
        let report = sample_report();
        report.write(&path).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let back = EpisodeReport::read(&path).unwrap();
        assert_eq!(back, report);
        back.write(&path).unwrap();
        assert!(std::fs::read(&path).unwrap() == bytes);
    }

    #[test]
    fn a_malformed_report_names_the_file() {
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("ep_1.json");
        std::fs::write(&path, "{\n  \"episode\": \"ep_1\"\n}\n").unwrap();
        let err = EpisodeReport::read(&path).unwrap_err().to_string();
        assert!(err.starts_with(&format!("{}:", path.display())), "{err}");
        assert!(err.contains("missing field `session_dir`"), "{err}");
        std::fs::write(&path, "{\"episode\": ").unwrap();
        let err = EpisodeReport::read(&path).unwrap_err().to_string();
        assert!(err.contains("not a JSON report"), "{err}");
        // A key this gazeline does not write is refused, not dropped by a rewrite.
        let mut text = serde_json::to_string_pretty(&sample_report()).unwrap();
        text.insert_str(1, "\n  \"note\": \"by hand\",");
        std::fs::write(&path, text).unwrap();
        let err = EpisodeReport::read(&path).unwrap_err().to_string();
        assert!(err.contains("unknown field `note`"), "{err}");
    }
}
