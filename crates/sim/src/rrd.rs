//! The Rerun recording of one trial (feature `rerun`): recording id = episode id, application
//! `gazeline_sim`, on a `step` and a `time` timeline, with a blueprint.
//!
//! Entities:
//! - `camera/left`, `camera/right`: the stored frames the networks saw (JPEG as stored);
//!   `camera/left/gaze/model`: the predicted gaze (blue; orange on a step Algorithm 1 excluded).
//! - `attention/map` (static Tensor M over the kept steps, `docs/model.md`), `attention/row`
//!   (bar chart of the gaze Transformer's current row).
//! - `algorithm1/excluded` (1 on an excluded step), `algorithm1/p`, `algorithm1/r`: the
//!   exclusion test r_t < C p_{t-1}, per step.
//! - `events` (the gripper events of the step), `outcome` (static: the trial's success).

use rerun::blueprint::{
    BarChartView, Blueprint, Horizontal, Spatial2DView, TensorView, TextDocumentView, TimePanel,
    TimeSeriesView, Vertical,
};
use rerun::{
    BarChart, Color, EncodedImage, Points2D, RecordingStream, RecordingStreamBuilder, Scalars,
    Tensor, TensorBuffer, TensorData, TextDocument,
};

use gazeline_base::error::Error;

use crate::rollout::TrialRun;
use crate::Result;

pub const APPLICATION_ID: &str = "gazeline_sim";
/// The recordings' folder under a system's folder.
pub const RRD_DIR: &str = "rrd";

fn blueprint() -> Blueprint {
    Blueprint::new(Horizontal::new([
        Vertical::new([
            Spatial2DView::new("left eye: model gaze (blue; orange = step excluded)")
                .with_origin("/camera/left")
                .into(),
            Spatial2DView::new("right eye")
                .with_origin("/camera/right")
                .into(),
        ])
        .into(),
        Vertical::new([
            TensorView::new("sequential attention M over kept steps (target x source)")
                .with_origin("/attention/map")
                .into(),
            BarChartView::new("current row of the gaze attention")
                .with_origin("/attention/row")
                .into(),
            TimeSeriesView::new("Algorithm 1: p, r, excluded")
                .with_origin("/algorithm1")
                .into(),
        ])
        .into(),
        Vertical::new([
            TextDocumentView::new("outcome")
                .with_origin("/outcome")
                .into(),
            TextDocumentView::new("events")
                .with_origin("/events")
                .into(),
        ])
        .into(),
    ]))
    .with_auto_views(false)
    .with_time_panel(TimePanel::new().with_timeline("step"))
}

fn rerr(what: &str) -> impl Fn(rerun::RecordingStreamError) -> crate::SimError + '_ {
    move |e| Error::Usage(format!("writing the Rerun recording ({what}): {e}")).into()
}

/// M from the gaze attention rows of the kept steps: row i over sources 0..=i, divided by its
/// maximum, zero above the diagonal.
fn sequential_map(rows: &[&Vec<f32>]) -> Vec<f32> {
    let l = rows.len();
    let mut m = vec![0f32; l * l];
    for (i, row) in rows.iter().enumerate() {
        let max = row.iter().copied().fold(0f32, f32::max);
        for (j, v) in row.iter().enumerate().take(l) {
            m[i * l + j] = if max > 0.0 { v / max } else { 0.0 };
        }
    }
    m
}

fn log_trial(rec: &RecordingStream, run: &TrialRun, episode: &str, fps: u32) -> Result<()> {
    rec.set_log_time_enabled(false);
    let o = run.outcome;
    rec.log_static(
        "outcome",
        &TextDocument::from_markdown(format!(
            "**{episode}** (green apple on {})\n\n| subtask | success |\n|---|---|\n| green_pick | {} |\n| green_place | {} |\n| red_pick | {} |\n| red_place | {} |\n\n{} steps, {} excluded by Algorithm 1",
            run.trial.green_plate_name(),
            o.green_pick,
            o.green_place,
            o.red_pick,
            o.red_place,
            run.steps.len(),
            run.steps.iter().filter(|s| s.excluded).count()
        )),
    )
    .map_err(rerr("outcome"))?;
    let kept: Vec<&Vec<f32>> = run
        .steps
        .iter()
        .filter(|s| !s.excluded)
        .filter_map(|s| s.attention.as_ref())
        .collect();
    if !kept.is_empty() {
        let l = kept.len() as u64;
        rec.log_static(
            "attention/map",
            &Tensor::new(TensorData::new(
                vec![l, l],
                TensorBuffer::F32(sequential_map(&kept).into()),
            ))
            .with_dim_names(["target", "source"])
            .with_value_range([0.0, 1.0]),
        )
        .map_err(rerr("attention/map"))?;
    }
    for s in &run.steps {
        rec.set_time_sequence("step", s.step as i64);
        rec.set_duration_secs("time", s.step as f64 / f64::from(fps));
        for (path, bytes) in [("camera/left", &s.jpeg[0]), ("camera/right", &s.jpeg[1])] {
            if !bytes.is_empty() {
                rec.log(path, &EncodedImage::from_file_contents(bytes.clone()))
                    .map_err(rerr(path))?;
            }
        }
        if let Some(g) = s.gaze_left_px {
            let c = if s.excluded {
                Color::from_rgb(255, 150, 20)
            } else {
                Color::from_rgb(40, 110, 255)
            };
            rec.log(
                "camera/left/gaze/model",
                &Points2D::new([g]).with_colors([c]).with_radii([6.0]),
            )
            .map_err(rerr("gaze"))?;
        }
        rec.log(
            "algorithm1/excluded",
            &Scalars::single(if s.excluded { 1.0 } else { 0.0 }),
        )
        .map_err(rerr("algorithm1/excluded"))?;
        if let Some(p) = s.p {
            rec.log("algorithm1/p", &Scalars::single(f64::from(p)))
                .map_err(rerr("algorithm1/p"))?;
        }
        if let Some(r) = s.r {
            rec.log("algorithm1/r", &Scalars::single(f64::from(r)))
                .map_err(rerr("algorithm1/r"))?;
        }
        if let Some(row) = &s.attention {
            rec.log(
                "attention/row",
                &BarChart::new(TensorData::new(
                    vec![row.len() as u64],
                    TensorBuffer::F32(row.clone().into()),
                )),
            )
            .map_err(rerr("attention/row"))?;
        }
        let events: Vec<String> = s.events.iter().map(|e| format!("{e:?}")).collect();
        rec.log(
            "events",
            &TextDocument::new(format!("step {}: {}", s.step, events.join(", "))),
        )
        .map_err(rerr("events"))?;
    }
    Ok(())
}

/// The recording of one trial as `.rrd` bytes.
pub fn trial_recording(run: &TrialRun, episode: &str, fps: u32) -> Result<Vec<u8>> {
    let (rec, storage) = RecordingStreamBuilder::new(APPLICATION_ID)
        .recording_id(episode.to_string())
        .recording_name(episode.to_string())
        .with_blueprint(blueprint())
        .memory()
        .map_err(rerr("open"))?;
    log_trial(&rec, run, episode, fps)?;
    rec.flush_blocking()
        .map_err(|e| Error::Usage(format!("writing the recording of {episode}: {e}")))?;
    let bytes = rerun::sink::MemorySinkStorage::concat_memory_sinks_as_bytes(&[&storage])
        .map_err(|e| Error::Usage(format!("encoding the recording of {episode}: {e}")))?;
    Ok(bytes)
}
