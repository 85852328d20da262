//! `gazeline analyze`: runs a trained gaze model (and baselines) causally over recorded
//! episodes and shows what it remembers: the attention A of one encoder layer, the sequential
//! attention map M, the subtask-averaged attention S, the most-attended source step, and the
//! Table I gaze metrics; written as a Rerun recording, figures (PNG and SVG) and a JSON report.
//!
//! - `attention`: the appendix's formulas. `figures`: the figures (plotters, PNG and SVG).
//!   `rrd`: the Rerun recording.

pub mod attention;
pub mod figures;
#[cfg(feature = "rerun")]
pub mod rrd;

use std::path::{Path, PathBuf};

use candle_core::Device;
use serde::Serialize;

use crate::eval::{self, EpisodePrediction, GazeMetrics, SplitFilter, SuccessCheck};
use crate::train::data::{self, LoadOptions, TrainEpisode};
use attention::SubtaskAttention;
use gazeline_base::error::{Error, Result};
use gazeline_nn::io::{self, Model};
use gazeline_nn::{Arch, GazePredictor};

/// What to analyze and where the outputs go.
#[derive(Debug, Clone)]
pub struct AnalyzeOptions {
    pub model: PathBuf,
    pub baselines: Vec<PathBuf>,
    pub split: SplitFilter,
    /// Only these episodes (by id), when given.
    pub episodes: Option<Vec<String>>,
    pub rrd: Option<PathBuf>,
    /// Stream to a running viewer instead of (or besides) the file.
    pub connect: Option<String>,
    pub figures: Option<PathBuf>,
    pub report: Option<PathBuf>,
    /// The encoder layer whose attention is analyzed; `None` = the last.
    pub layer: Option<usize>,
    pub show_progress: bool,
    /// Where the models run (`--device`).
    pub device: gazeline_nn::DeviceSpec,
}

impl AnalyzeOptions {
    /// `model` on the val split, on the CPU, with no outputs: set the ones wanted.
    pub fn new(model: PathBuf) -> AnalyzeOptions {
        AnalyzeOptions {
            model,
            baselines: Vec::new(),
            split: SplitFilter::Val,
            episodes: None,
            rrd: None,
            connect: None,
            figures: None,
            report: None,
            layer: None,
            show_progress: false,
            device: gazeline_nn::DeviceSpec::Cpu,
        }
    }
}

/// A gaze model as the analysis names it.
pub struct NamedModel {
    pub name: String,
    pub path: PathBuf,
    pub model: GazePredictor,
}

/// One model's per-episode results.
#[derive(Debug, Clone, Serialize)]
pub struct ModelEpisode {
    pub model: String,
    pub distance_mean_px: f64,
    /// Table I's check at the paper's frame, the red apple's grasp (`eval::CheckFrame::Grasp`).
    pub success: Option<SuccessCheck>,
    /// The same check at the red_place frame where the human gaze is nearest the green plate
    /// (`eval::CheckFrame::Nearest`, gazeline's Table I frame until 2026-12).
    pub nearest: Option<SuccessCheck>,
    /// The same check at the human's first look at the green plate (`eval::CheckFrame`).
    pub first_look: Option<SuccessCheck>,
}

/// One episode's results (`report.json`).
#[derive(Debug, Clone, Serialize)]
pub struct EpisodeReport {
    pub id: String,
    pub frames: usize,
    /// First frame of each subtask, in the task's order; `None` when not all were found.
    pub subtask_starts: Option<Vec<usize>>,
    /// `S[target][source]` of the model's attention.
    pub subtask_attention: Option<Vec<Vec<Option<f64>>>>,
    /// For each target step, its most-attended source step.
    pub most_attended: Vec<usize>,
    pub models: Vec<ModelEpisode>,
}

#[derive(Debug, Clone, Serialize)]
pub struct ModelSummary {
    pub name: String,
    pub path: String,
    pub arch: String,
    pub metrics: GazeMetrics,
}

/// `report.json`.
#[derive(Debug, Clone, Serialize)]
pub struct AnalysisReport {
    pub format: String,
    pub dataset: String,
    pub split: String,
    pub attention_layer: Option<usize>,
    pub subtasks: Vec<String>,
    pub table_i: Vec<ModelSummary>,
    pub subtask_attention: Option<SubtaskAttention>,
    pub episodes: Vec<EpisodeReport>,
    /// Where the outputs went.
    pub outputs: Vec<String>,
}

/// Everything computed for one episode, kept for the writers.
pub struct EpisodeAnalysis<'a> {
    pub episode: &'a TrainEpisode,
    /// Index 0 is the model, then the baselines in order.
    pub predictions: Vec<EpisodePrediction>,
    pub map: Option<Vec<Vec<f32>>>,
    pub segments: Option<Vec<std::ops::Range<usize>>>,
    pub report: EpisodeReport,
}

fn load_gaze(path: &Path, dev: &Device) -> Result<NamedModel> {
    match io::load(path, dev)? {
        Model::Gaze(model) => Ok(NamedModel {
            name: model.config().arch.as_str().to_string(),
            path: path.to_path_buf(),
            model,
        }),
        Model::Policy(_) => Err(Error::invalid(
            path,
            "a policy model; analyze takes gaze models",
        )),
    }
}

/// Subtask segments when every subtask of the task is present, in order.
fn task_segments(ep: &TrainEpisode) -> Option<(Vec<usize>, Vec<std::ops::Range<usize>>)> {
    let starts: Option<Vec<usize>> = ep
        .subtask_names
        .iter()
        .map(|n| ep.segment(n).map(|r| r.start))
        .collect();
    let starts = starts?;
    if starts.windows(2).any(|w| w[0] >= w[1]) {
        return None;
    }
    let segs = attention::segments(&starts, ep.len());
    Some((starts, segs))
}

/// Runs the analysis; writes what `opts` asks for and returns the report.
pub fn run(dataset: &Path, opts: &AnalyzeOptions) -> Result<AnalysisReport> {
    // Refuse before the models run, not after.
    if cfg!(not(feature = "rerun")) && (opts.rrd.is_some() || opts.connect.is_some()) {
        return Err(Error::Usage(
            "--rrd/--connect need the `rerun` feature; this gazeline was built without it \
             (rebuild with default features)"
                .into(),
        ));
    }
    let dev = opts.device.open()?;
    let models = load_models(opts, &dev)?;
    let episodes = data::load_dataset(
        dataset,
        LoadOptions {
            fovea: false,
            encoded: true,
        },
        opts.episodes.as_deref(),
    )?;
    let selected = select_episodes(dataset, opts, &episodes)?;
    let layer = attention_layer(opts, &models[0].model)?;

    let pb = gazeline_base::progress::bar(selected.len() as u64, "analyze", opts.show_progress);
    let mut analyses = Vec::with_capacity(selected.len());
    for ep in &selected {
        analyses.push(analyze_episode(ep, &models, layer, &dev)?);
        pb.inc(1);
    }
    pb.finish_and_clear();

    let mut report = summarize(dataset, opts, layer, &models, &selected, &analyses);
    write_outputs(opts, &models, &analyses, &mut report)?;
    Ok(report)
}

/// The model, then the baselines; two of one arch are named by their folders to stay apart.
fn load_models(opts: &AnalyzeOptions, dev: &Device) -> Result<Vec<NamedModel>> {
    let mut models = vec![load_gaze(&opts.model, dev)?];
    for b in &opts.baselines {
        models.push(load_gaze(b, dev)?);
    }
    for i in 0..models.len() {
        if models.iter().filter(|m| m.name == models[i].name).count() > 1 {
            models[i].name = models[i]
                .path
                .file_name()
                .map_or(models[i].name.clone(), |f| f.to_string_lossy().into_owned());
        }
    }
    Ok(models)
}

/// The non-empty episodes of the split (or all those `--episodes` names); at least one.
fn select_episodes<'a>(
    dataset: &Path,
    opts: &AnalyzeOptions,
    episodes: &'a [TrainEpisode],
) -> Result<Vec<&'a TrainEpisode>> {
    let selected: Vec<&TrainEpisode> = episodes
        .iter()
        .filter(|e| opts.episodes.is_some() || opts.split.keeps(e.split))
        .filter(|e| !e.is_empty())
        .collect();
    if selected.is_empty() {
        return Err(Error::invalid(
            dataset,
            format!(
                "no episodes in split {:?}; pick another with --split or --episodes",
                opts.split
            ),
        ));
    }
    Ok(selected)
}

/// The encoder layer whose attention is analyzed: `--layer` or the last; `None` for a model
/// without attention.
fn attention_layer(opts: &AnalyzeOptions, main: &GazePredictor) -> Result<Option<usize>> {
    let n_layers = if main.config().arch == Arch::Transformer {
        main.config().n_layers
    } else {
        0
    };
    match (opts.layer, n_layers) {
        (_, 0) => {
            tracing::warn!(
                "{}: a {} model has no attention; M and S are left out",
                opts.model.display(),
                main.config().arch.as_str()
            );
            Ok(None)
        }
        (Some(l), n) if l >= n => Err(Error::Usage(format!(
            "--layer {l}: the model has {n} layers (0..{})",
            n - 1
        ))),
        (Some(l), _) => Ok(Some(l)),
        (None, n) => Ok(Some(n - 1)),
    }
}

/// Every model over one episode: predictions, the main model's M and S, the per-model metrics.
fn analyze_episode<'a>(
    ep: &'a TrainEpisode,
    models: &[NamedModel],
    layer: Option<usize>,
    dev: &Device,
) -> Result<EpisodeAnalysis<'a>> {
    let mut predictions = Vec::with_capacity(models.len());
    for m in models {
        let p = eval::predict(&m.model, ep, dev)
            .map_err(|e| Error::invalid(&m.path, format!("running on episode {}: {e}", ep.id)))?;
        predictions.push(p);
    }
    let map = layer
        .and_then(|l| predictions[0].attention.get(l))
        .map(|a| attention::sequential_map(a));
    let segs = task_segments(ep);
    let subtask_attention = match (&map, &segs) {
        (Some(m), Some((_, s))) => Some(attention::subtask_average(m, s)),
        _ => None,
    };
    let report = EpisodeReport {
        id: ep.id.clone(),
        frames: ep.len(),
        subtask_starts: segs.as_ref().map(|(s, _)| s.clone()),
        subtask_attention,
        most_attended: map
            .as_ref()
            .map(|m| attention::most_attended(m))
            .unwrap_or_default(),
        models: models
            .iter()
            .zip(&predictions)
            .map(|(m, p)| model_episode(&m.name, ep, p))
            .collect(),
    };
    Ok(EpisodeAnalysis {
        episode: ep,
        predictions,
        map,
        segments: segs.map(|(_, s)| s),
        report,
    })
}

/// One model's gaze on one episode: mean pixel distance and the successful-gaze checks.
fn model_episode(name: &str, ep: &TrainEpisode, p: &EpisodePrediction) -> ModelEpisode {
    let d: Vec<f64> = eval::distances(ep, &p.gaze_px)
        .into_iter()
        .flatten()
        .collect();
    ModelEpisode {
        model: name.to_string(),
        distance_mean_px: d.iter().sum::<f64>() / d.len().max(1) as f64,
        success: eval::success_check(ep, &p.gaze_px),
        nearest: eval::success_check_at(ep, &p.gaze_px, eval::CheckFrame::Nearest),
        first_look: eval::success_check_at(ep, &p.gaze_px, eval::CheckFrame::FirstLook),
    }
}

/// The report over all episodes: Table I per model and the dataset-level S; no outputs yet.
fn summarize(
    dataset: &Path,
    opts: &AnalyzeOptions,
    layer: Option<usize>,
    models: &[NamedModel],
    selected: &[&TrainEpisode],
    analyses: &[EpisodeAnalysis<'_>],
) -> AnalysisReport {
    let table_i: Vec<ModelSummary> = models
        .iter()
        .enumerate()
        .map(|(k, m)| {
            let preds: Vec<Vec<[f32; 2]>> = analyses
                .iter()
                .map(|a| a.predictions[k].gaze_px.clone())
                .collect();
            ModelSummary {
                name: m.name.clone(),
                path: m.path.display().to_string(),
                arch: m.model.config().arch.as_str().to_string(),
                metrics: eval::gaze_metrics(selected, &preds),
            }
        })
        .collect();
    let subtasks = selected[0].subtask_names.clone();
    let per_episode: Vec<_> = analyses
        .iter()
        .filter_map(|a| a.report.subtask_attention.clone())
        .collect();
    let subtask_attention = (!per_episode.is_empty())
        .then(|| attention::mean_subtask_attention(&subtasks, &per_episode));
    AnalysisReport {
        format: "gazeline-analysis/1".into(),
        dataset: dataset.display().to_string(),
        split: if opts.episodes.is_some() {
            "episodes".into()
        } else {
            format!("{:?}", opts.split).to_lowercase()
        },
        attention_layer: layer,
        subtasks,
        table_i,
        subtask_attention,
        episodes: analyses.iter().map(|a| a.report.clone()).collect(),
        outputs: Vec::new(),
    }
}

/// Figures, the Rerun recording and `report.json`, as `opts` asks; each listed in `outputs`
/// (the JSON report lists those before it).
fn write_outputs(
    opts: &AnalyzeOptions,
    models: &[NamedModel],
    analyses: &[EpisodeAnalysis<'_>],
    report: &mut AnalysisReport,
) -> Result<()> {
    if let Some(dir) = &opts.figures {
        let n = write_figures(dir, analyses, report)?;
        report
            .outputs
            .push(format!("{} ({n} figures, PNG and SVG)", dir.display()));
    }
    #[cfg(feature = "rerun")]
    if opts.rrd.is_some() || opts.connect.is_some() {
        let names: Vec<String> = models.iter().map(|m| m.name.clone()).collect();
        rrd::write(
            opts.rrd.as_deref(),
            opts.connect.as_deref(),
            analyses,
            report,
            &names,
            models[0].model.config().mdn_components,
        )?;
        if let Some(p) = &opts.rrd {
            report.outputs.push(p.display().to_string());
        }
    }
    #[cfg(not(feature = "rerun"))]
    let _ = models;
    if let Some(path) = &opts.report {
        let mut text = serde_json::to_string_pretty(&*report)
            .map_err(|e| Error::invalid(path, e.to_string()))?;
        text.push('\n');
        gazeline_base::fsutil::write_bytes_atomic(path, text.as_bytes())?;
        report.outputs.push(path.display().to_string());
    }
    Ok(())
}

fn decode(ep: &TrainEpisode, t: usize) -> Result<image::RgbImage> {
    let [w, h] = ep.frame_size;
    let bytes = ep.encoded.get(t).map(|e| &e[0][..]).unwrap_or(&[]);
    gazeline_export::images::decode_rgb8(bytes, w, h)
        .map_err(|e| Error::Usage(format!("episode {} frame {t}: {e}", ep.id)))
}

/// The frames a strip shows: the middle of each subtask and the success-check frame.
fn strip_frames(a: &EpisodeAnalysis<'_>) -> Vec<usize> {
    let mut frames: Vec<usize> = match &a.segments {
        Some(segs) => segs
            .iter()
            .filter(|s| !s.is_empty())
            .map(|s| (s.start + s.end) / 2)
            .collect(),
        None => (1..=4).map(|k| k * a.episode.len() / 5).collect(),
    };
    if let Some(c) = a.report.models.first().and_then(|m| m.success.as_ref()) {
        frames.push(c.frame);
    }
    frames.sort_unstable();
    frames.dedup();
    frames
}

/// `figure` written as `dir/NAME.png` and `dir/NAME.svg`.
fn write_figure(
    dir: &Path,
    name: &str,
    figure: std::result::Result<figures::Figure, String>,
) -> Result<()> {
    let figure = figure.map_err(|e| Error::invalid(dir.join(format!("{name}.png")), e))?;
    figure.write(dir, name)?;
    Ok(())
}

/// The subtask of frame `t` as a figure names it: (index, name).
fn subtask_of<'a>(a: &'a EpisodeAnalysis<'_>, t: usize) -> Option<(usize, &'a str)> {
    let k = a.segments.as_ref()?.iter().position(|r| r.contains(&t))?;
    Some((k, a.episode.subtask_names.get(k)?.as_str()))
}

/// Writes every figure (PNG and SVG); returns how many figures.
fn write_figures(
    dir: &Path,
    analyses: &[EpisodeAnalysis<'_>],
    report: &AnalysisReport,
) -> Result<usize> {
    let model = report.table_i.first().map_or("?", |m| m.name.as_str());
    let model_layer = match report.attention_layer {
        Some(l) => format!("{model}, encoder layer {l}"),
        None => model.to_string(),
    };
    let baselines: Vec<String> = report
        .table_i
        .iter()
        .skip(1)
        .map(|m| m.name.clone())
        .collect();
    let mut n = 0;
    if let Some(s) = &report.subtask_attention {
        let n_eps = report.episodes.len();
        let over = format!(
            "{n_eps} episode{} (split: {}), {model_layer}",
            if n_eps == 1 { "" } else { "s" },
            report.split,
        );
        let fig = figures::subtask_matrix(&figures::SubtaskMatrix {
            values: &s.values,
            subtasks: &s.subtasks,
            over: &over,
        });
        write_figure(dir, "subtask_attention", fig)?;
        n += 1;
    }
    for a in analyses {
        let id = &a.episode.id;
        let fps = f64::from(a.episode.fps);
        if let Some(m) = &a.map {
            let fig = figures::attention_map(&figures::AttentionMap {
                m,
                segments: a.segments.as_deref().unwrap_or(&[]),
                subtasks: &a.episode.subtask_names,
                fps,
                episode: id,
                model: &model_layer,
            });
            write_figure(dir, &format!("{id}_attention_map"), fig)?;
            n += 1;
        }
        let ts = strip_frames(a);
        let check = a
            .report
            .models
            .first()
            .and_then(|m| m.success.as_ref())
            .map(|c| c.frame);
        let imgs: Vec<image::RgbImage> = ts
            .iter()
            .map(|&t| decode(a.episode, t))
            .collect::<Result<_>>()?;
        let frames: Vec<figures::StripFrame<'_>> = ts
            .iter()
            .zip(&imgs)
            .map(|(&t, img)| {
                let mut note = subtask_of(a, t)
                    .map_or("no subtask".to_string(), |(_, s)| figures::display_name(s));
                if Some(t) == check {
                    note.push_str(", t*: red apple grasped");
                }
                if a.episode.gaze_px[t].is_none() {
                    note.push_str(" (human gaze invalid)");
                }
                figures::StripFrame {
                    image: img,
                    frame: t,
                    time_s: t as f64 / fps.max(1.0),
                    note,
                    human: a.episode.gaze_px[t],
                    model: a.predictions[0].gaze_px[t],
                    baselines: a.predictions[1..].iter().map(|p| p.gaze_px[t]).collect(),
                }
            })
            .collect();
        let fig = figures::gaze_strip(&figures::GazeStrip {
            episode: id,
            model,
            baselines: &baselines,
            frames,
        });
        write_figure(dir, &format!("{id}_gaze_strip"), fig)?;
        n += 1;
        if !a.report.most_attended.is_empty() {
            // The queries are the strip's frames, already decoded; only the sources are new.
            let sources: Vec<(usize, image::RgbImage)> = ts
                .iter()
                .map(|&t| {
                    let s = a.report.most_attended[t];
                    decode(a.episode, s).map(|img| (s, img))
                })
                .collect::<Result<_>>()?;
            let pairs: Vec<figures::AttendedPair<'_>> = ts
                .iter()
                .zip(&imgs)
                .zip(&sources)
                .map(|((&t, ti), (s, si))| figures::AttendedPair {
                    query: ti,
                    query_frame: t,
                    query_subtask: subtask_of(a, t),
                    source: si,
                    source_frame: *s,
                    source_subtask: subtask_of(a, *s),
                })
                .collect();
            let fig = figures::attended_pairs(&figures::AttendedPairs {
                episode: id,
                model: &model_layer,
                fps,
                pairs,
            });
            write_figure(dir, &format!("{id}_attended_pairs"), fig)?;
            n += 1;
        }
    }
    Ok(n)
}

/// (model name, metrics) per row of Table I.
pub fn table_rows(report: &AnalysisReport) -> Vec<(String, &GazeMetrics)> {
    report
        .table_i
        .iter()
        .map(|r| (r.name.clone(), &r.metrics))
        .collect()
}

/// Table I as text, the end of `analyze`.
pub fn render_table(report: &AnalysisReport) -> String {
    let mut s = format!(
        "Table I ({} split, {} episodes)\n\n{}",
        report.split,
        report.episodes.len(),
        crate::eval::table_i_markdown(&table_rows(report))
    );
    if let Some(sa) = &report.subtask_attention {
        s.push_str("\nsubtask-averaged attention S (rows: target, columns: source)\n");
        s.push_str(&format!("{:>12}", ""));
        for n in &sa.subtasks {
            s.push_str(&format!("{n:>12}"));
        }
        s.push('\n');
        for (t, row) in sa.values.iter().enumerate() {
            s.push_str(&format!("{:>12}", sa.subtasks[t]));
            for v in row {
                s.push_str(&v.map_or(format!("{:>12}", "-"), |v| format!("{v:>12.3}")));
            }
            s.push('\n');
        }
    }
    for o in &report.outputs {
        s.push_str(&format!("wrote {o}\n"));
    }
    s
}
