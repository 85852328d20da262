//! The Rerun recording of an analysis: one recording per episode (recording id = episode id,
//! application `gazeline_analysis`) on a `frame` and a `time` timeline, with a blueprint that
//! lays out the views; all episodes go into one `.rrd` stream (the viewer lists each as a
//! recording). No `log_time` is written.
//!
//! Entities (paths are the contract the tests check):
//! - `camera/left`, `camera/right`: the stored frames (JPEG as logged, not re-encoded);
//!   `camera/left/gaze/{human,model,baseline/<name>,mixture}`: gaze points in left-image px.
//! - `attention/map` (Tensor M, static), `attention/row` (bar chart of the current row),
//!   `attention/source` (the most-attended source frame) + `attention/source_info`,
//!   `attention/subtask` (S of the episode, a colour-mapped 4x4 image with labels).
//! - `metrics/gaze_error/<name>`: pixel error per frame; `subtask`: the current subtask.
//! - `summary/subtask_attention` (S over all episodes), `summary/table_i` (Markdown).

use std::path::Path;

use rerun::blueprint::{
    BarChartView, Blueprint, Horizontal, Spatial2DView, TensorView, TextDocumentView, TimePanel,
    TimeSeriesView, Vertical,
};
use rerun::{
    BarChart, ChannelDatatype, Color, DepthImage, EncodedImage, Points2D, RecordingStream,
    RecordingStreamBuilder, Scalars, SeriesLines, Tensor, TensorBuffer, TensorData, TextDocument,
};

use super::figures::{BASELINE, HUMAN, MODEL};
use super::{AnalysisReport, EpisodeAnalysis};
use crate::train::data::TrainEpisode;
use gazeline_base::error::{Error, Result};
use gazeline_nn::mdn::norm_to_px;

pub const APPLICATION_ID: &str = "gazeline_analysis";

fn blueprint() -> Blueprint {
    Blueprint::new(Horizontal::new([
        Vertical::new([
            Spatial2DView::new("left eye: human (white), model (blue), baselines (orange)")
                .with_origin("/camera/left")
                .into(),
            Spatial2DView::new("right eye")
                .with_origin("/camera/right")
                .into(),
            Spatial2DView::new("most-attended source frame")
                .with_origin("/attention/source")
                .into(),
        ])
        .into(),
        Vertical::new([
            TensorView::new("sequential attention M (target x source)")
                .with_origin("/attention/map")
                .into(),
            BarChartView::new("current row of M")
                .with_origin("/attention/row")
                .into(),
            TimeSeriesView::new("gaze error (px)")
                .with_origin("/metrics")
                .into(),
        ])
        .into(),
        Vertical::new([
            Spatial2DView::new("subtask attention S (episode)")
                .with_origin("/attention/subtask")
                .into(),
            Spatial2DView::new("subtask attention S (all episodes)")
                .with_origin("/summary/subtask_attention")
                .into(),
            TextDocumentView::new("subtask")
                .with_origin("/subtask")
                .into(),
            TextDocumentView::new("Table I")
                .with_origin("/summary/table_i")
                .into(),
            TextDocumentView::new("most attended")
                .with_origin("/attention/source_info")
                .into(),
        ])
        .into(),
    ]))
    .with_auto_views(false)
    .with_time_panel(TimePanel::new().with_timeline("frame"))
}

fn rerr(what: &str) -> impl Fn(rerun::RecordingStreamError) -> Error + '_ {
    move |e| Error::Usage(format!("writing the Rerun recording ({what}): {e}"))
}

/// S as a colour-mapped 4x4 depth image with each value and the subtask names as labels.
fn log_subtask_matrix(
    rec: &RecordingStream,
    path: &str,
    s: &[Vec<Option<f64>>],
    names: &[String],
) -> Result<()> {
    let k = s.len();
    let values: Vec<f32> = s
        .iter()
        .flat_map(|r| r.iter().map(|v| v.unwrap_or(0.0) as f32))
        .collect();
    let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
    rec.log_static(
        path,
        &DepthImage::from_data_type_and_bytes(bytes, [k as u32, k as u32], ChannelDatatype::F32)
            .with_colormap(rerun::components::Colormap::Viridis)
            .with_depth_range([0.0, 1.0]),
    )
    .map_err(rerr(path))?;
    let mut pos = Vec::new();
    let mut labels = Vec::new();
    for (t, row) in s.iter().enumerate() {
        for (j, v) in row.iter().enumerate() {
            pos.push([j as f32 + 0.5, t as f32 + 0.5]);
            labels.push(v.map_or("-".to_string(), |v| format!("{v:.2}")));
        }
    }
    // Row names (targets) left of the image, column names (sources) above it.
    for (i, n) in names.iter().enumerate() {
        pos.push([-0.6, i as f32 + 0.5]);
        labels.push(format!("to {n}"));
        pos.push([i as f32 + 0.5, -0.3]);
        labels.push(format!("from {n}"));
    }
    rec.log_static(
        format!("{path}/labels"),
        &Points2D::new(pos)
            .with_labels(labels)
            .with_show_labels(true)
            .with_radii([0.02])
            .with_colors([Color::from_rgb(255, 255, 255)]),
    )
    .map_err(rerr(path))
}

fn table_markdown(report: &AnalysisReport) -> String {
    format!(
        "# Table I\n\n{} split of `{}`, {} episodes\n\n{}",
        report.split,
        report.dataset,
        report.episodes.len(),
        crate::eval::table_i_markdown(&super::table_rows(report))
    )
}

fn log_episode(
    rec: &RecordingStream,
    a: &EpisodeAnalysis<'_>,
    report: &AnalysisReport,
    names: &[String],
    k: usize,
) -> Result<()> {
    let ep = a.episode;
    rec.set_log_time_enabled(false);
    log_static(rec, a, report, names)?;
    // Pixel errors per model, computed once by the same code as Table I.
    let errors: Vec<Vec<Option<f64>>> = a
        .predictions
        .iter()
        .map(|p| crate::eval::distances(ep, &p.gaze_px))
        .collect();
    for t in 0..ep.len() {
        rec.set_time_sequence("frame", t as i64);
        rec.set_duration_secs("time", t as f64 / ep.fps as f64);
        log_cameras(rec, ep, t)?;
        log_gaze(rec, a, names, &errors, k, t)?;
        if let Some(m) = &a.map {
            log_attention_row(rec, a, m, t)?;
        }
        let current = ep.subtask_name(t).unwrap_or("(unsegmented)");
        rec.log(
            "subtask",
            &TextDocument::new(format!("{current}  (frame {t} of {})", ep.len())),
        )
        .map_err(rerr("subtask"))?;
    }
    Ok(())
}

/// Static: the episode's M and S, the dataset summary, series styles.
fn log_static(
    rec: &RecordingStream,
    a: &EpisodeAnalysis<'_>,
    report: &AnalysisReport,
    names: &[String],
) -> Result<()> {
    if let Some(m) = &a.map {
        let l = m.len() as u64;
        let flat: Vec<f32> = m.iter().flatten().copied().collect();
        rec.log_static(
            "attention/map",
            &Tensor::new(TensorData::new(vec![l, l], TensorBuffer::F32(flat.into())))
                .with_dim_names(["target", "source"])
                .with_value_range([0.0, 1.0]),
        )
        .map_err(rerr("attention/map"))?;
    }
    if let Some(s) = &a.report.subtask_attention {
        log_subtask_matrix(rec, "attention/subtask", s, &report.subtasks)?;
    }
    if let Some(s) = &report.subtask_attention {
        log_subtask_matrix(
            rec,
            "summary/subtask_attention",
            &s.values,
            &report.subtasks,
        )?;
    }
    rec.log_static(
        "summary/table_i",
        &TextDocument::from_markdown(table_markdown(report)),
    )
    .map_err(rerr("summary/table_i"))?;
    for (i, n) in names.iter().enumerate() {
        let c = if i == 0 { MODEL } else { BASELINE };
        rec.log_static(
            format!("metrics/gaze_error/{n}"),
            &SeriesLines::new()
                .with_colors([c])
                .with_names([format!("{n} (px)")])
                .with_widths([2.0]),
        )
        .map_err(rerr("metrics"))?;
    }
    Ok(())
}

/// Frame `t` of both eyes, the stored JPEG bytes as they are.
fn log_cameras(rec: &RecordingStream, ep: &TrainEpisode, t: usize) -> Result<()> {
    let enc = ep
        .encoded
        .get(t)
        .ok_or_else(|| Error::Usage(format!("episode {} frame {t}: no image", ep.id)))?;
    rec.log(
        "camera/left",
        &EncodedImage::from_file_contents(enc[0].clone()),
    )
    .map_err(rerr("camera/left"))?;
    rec.log(
        "camera/right",
        &EncodedImage::from_file_contents(enc[1].clone()),
    )
    .map_err(rerr("camera/right"))
}

/// Frame `t`'s gaze points (human, each model, the model's mixture) and pixel errors.
fn log_gaze(
    rec: &RecordingStream,
    a: &EpisodeAnalysis<'_>,
    names: &[String],
    errors: &[Vec<Option<f64>>],
    k: usize,
    t: usize,
) -> Result<()> {
    let ep = a.episode;
    let [w, h] = ep.frame_size;
    let human: Vec<[f32; 2]> = ep.gaze_px[t].into_iter().collect();
    rec.log(
        "camera/left/gaze/human",
        &Points2D::new(human)
            .with_colors([Color::from_rgb(HUMAN[0], HUMAN[1], HUMAN[2])])
            .with_radii([6.0]),
    )
    .map_err(rerr("gaze"))?;
    for (i, (n, p)) in names.iter().zip(&a.predictions).enumerate() {
        let (path, c) = if i == 0 {
            ("camera/left/gaze/model".to_string(), MODEL)
        } else {
            (format!("camera/left/gaze/baseline/{n}"), BASELINE)
        };
        rec.log(
            path.as_str(),
            &Points2D::new([p.gaze_px[t]])
                .with_colors([Color::from_rgb(c[0], c[1], c[2])])
                .with_radii([4.0])
                .with_labels([n.clone()]),
        )
        .map_err(rerr("gaze"))?;
        if let Some(e) = errors[i][t] {
            rec.log(format!("metrics/gaze_error/{n}"), &Scalars::single(e))
                .map_err(rerr("metrics"))?;
        }
    }
    // The model's mixture: component means, radius by weight.
    let mix = a.predictions[0].mixture(t, k);
    let means: Vec<[f32; 2]> = mix.means.iter().map(|m| norm_to_px(*m, w, h)).collect();
    let radii: Vec<f32> = mix.weights.iter().map(|wt| 1.0 + 12.0 * wt).collect();
    rec.log(
        "camera/left/gaze/mixture",
        &Points2D::new(means)
            .with_radii(radii)
            .with_colors([Color::from_unmultiplied_rgba(
                MODEL[0], MODEL[1], MODEL[2], 110,
            )]),
    )
    .map_err(rerr("mixture"))
}

/// Row `t` of M, its most-attended source frame and what both frames belong to.
fn log_attention_row(
    rec: &RecordingStream,
    a: &EpisodeAnalysis<'_>,
    m: &[Vec<f32>],
    t: usize,
) -> Result<()> {
    let ep = a.episode;
    let row = m[t].clone();
    rec.log(
        "attention/row",
        &BarChart::new(TensorData::new(
            vec![row.len() as u64],
            TensorBuffer::F32(row.into()),
        )),
    )
    .map_err(rerr("attention/row"))?;
    let s = a.report.most_attended[t];
    rec.log(
        "attention/source",
        &EncodedImage::from_file_contents(ep.encoded[s][0].clone()),
    )
    .map_err(rerr("attention/source"))?;
    rec.log(
        "attention/source_info",
        &TextDocument::from_markdown(format!(
            "frame **{t}** ({}) attends most to frame **{s}** ({})",
            ep.subtask_name(t).unwrap_or("-"),
            ep.subtask_name(s).unwrap_or("-")
        )),
    )
    .map_err(rerr("attention/source_info"))
}

/// Writes the recording to `path` (one recording per episode, one stream) or streams it to
/// the viewer at `connect`.
pub fn write(
    path: Option<&Path>,
    connect: Option<&str>,
    analyses: &[EpisodeAnalysis<'_>],
    report: &AnalysisReport,
    names: &[String],
    mdn_components: usize,
) -> Result<()> {
    if let Some(url) = connect {
        for a in analyses {
            let rec = RecordingStreamBuilder::new(APPLICATION_ID)
                .recording_id(a.episode.id.clone())
                .recording_name(a.episode.id.clone())
                .with_blueprint(blueprint())
                .connect_grpc_opts(url.to_string())
                .map_err(rerr("connect"))?;
            log_episode(&rec, a, report, names, mdn_components)?;
            rec.flush_blocking()
                .map_err(|e| Error::Usage(format!("streaming to {url}: {e}")))?;
        }
        return Ok(());
    }
    let Some(path) = path else { return Ok(()) };
    // Each episode records into memory; the encoder then writes all recordings as one stream
    // with one footer (plain concatenation of finished files is not read by rerun-sdk's reader).
    let mut sinks = Vec::with_capacity(analyses.len());
    for a in analyses {
        let (rec, storage) = RecordingStreamBuilder::new(APPLICATION_ID)
            .recording_id(a.episode.id.clone())
            .recording_name(a.episode.id.clone())
            .with_blueprint(blueprint())
            .memory()
            .map_err(rerr("open"))?;
        log_episode(&rec, a, report, names, mdn_components)?;
        rec.flush_blocking()
            .map_err(|e| Error::Usage(format!("writing {}: {e}", path.display())))?;
        sinks.push(storage);
    }
    let refs: Vec<&rerun::sink::MemorySinkStorage> = sinks.iter().collect();
    let bytes = rerun::sink::MemorySinkStorage::concat_memory_sinks_as_bytes(&refs)
        .map_err(|e| Error::invalid(path, format!("encoding the recording: {e}")))?;
    gazeline_base::fsutil::write_bytes_atomic(path, &bytes)
}
