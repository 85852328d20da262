//! Running a gaze predictor over recorded episodes and the paper's Table I metrics
//! (`docs/model.md`, "Gaze metrics"): Euclidean distance to the human gaze in pixels of
//! the stored left frame, and the successful-gaze rate in red_place.

use candle_core::{Device, Tensor};
use serde::Serialize;

use crate::train::batch::Batch;
use crate::train::data::TrainEpisode;
use gazeline_nn::mdn::{norm_to_px, Mixture};
use gazeline_nn::GazePredictor;

/// The segment where the memory is tested: the red apple goes where the green one was.
pub const RED_PLACE: &str = "red_place";

/// One model's outputs over one episode (one causal forward pass).
#[derive(Debug, Clone)]
pub struct EpisodePrediction {
    /// Raw MDN parameters per frame (6K numbers).
    pub mdn: Vec<Vec<f32>>,
    /// The read-out gaze per frame, pixels of the stored left frame.
    pub gaze_px: Vec<[f32; 2]>,
    /// Per Transformer layer, the head-averaged attention `A[i][j]` (empty for other archs).
    pub attention: Vec<Vec<Vec<f32>>>,
}

impl EpisodePrediction {
    pub fn mixture(&self, t: usize, k: usize) -> Mixture {
        Mixture::from_raw(&self.mdn[t], k)
    }
}

/// Full causal forward over `ep` (W = the config's inference base).
pub fn predict(
    model: &GazePredictor,
    ep: &TrainEpisode,
    dev: &Device,
) -> candle_core::Result<EpisodePrediction> {
    let cfg = model.config();
    let batch = Batch::new(&[ep], cfg, dev)?;
    let out = model.forward(&batch.images, cfg.pe_base, &mut None)?;
    let mdn: Vec<Vec<f32>> = out.mdn.squeeze(0)?.to_vec2()?;
    let [w, h] = cfg.frame_size;
    let gaze_px = mdn
        .iter()
        .map(|raw| {
            norm_to_px(
                Mixture::from_raw(raw, cfg.mdn_components).readout(cfg.gaze_readout),
                w,
                h,
            )
        })
        .collect();
    let attention = out
        .attention
        .iter()
        .map(|a: &Tensor| a.squeeze(0)?.to_vec2::<f32>())
        .collect::<candle_core::Result<_>>()?;
    Ok(EpisodePrediction {
        mdn,
        gaze_px,
        attention,
    })
}

/// Successful-gaze outcome of one episode.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SuccessCheck {
    /// The red_place frame where the human gaze is nearest the green apple's plate.
    pub frame: usize,
    pub green_plate: String,
    /// The source plate nearest the model's gaze at that frame, and the human's.
    pub model_plate: String,
    pub human_plate: String,
}

fn dist(a: [f32; 2], b: [f64; 2]) -> f64 {
    ((a[0] as f64 - b[0]).powi(2) + (a[1] as f64 - b[1]).powi(2)).sqrt()
}

/// Which red_place frame the successful-gaze check judges.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CheckFrame {
    /// t*: the frame where the human gaze is nearest the green apple's plate (`docs/model.md`).
    Nearest,
    /// The first frame where the human gaze is nearer that plate than any other source plate:
    /// the first look there, before the arm has carried the red apple far. A stricter test of
    /// memory where the carry itself shows the destination (`docs/model.md`).
    FirstLook,
}

/// The successful-gaze check for one episode, when it has the scene annotation and a
/// red_place segment with valid human gaze.
pub fn success_check(ep: &TrainEpisode, model_gaze_px: &[[f32; 2]]) -> Option<SuccessCheck> {
    success_check_at(ep, model_gaze_px, CheckFrame::Nearest)
}

pub fn success_check_at(
    ep: &TrainEpisode,
    model_gaze_px: &[[f32; 2]],
    at: CheckFrame,
) -> Option<SuccessCheck> {
    let scene = ep.scene.as_ref()?;
    let green = *scene.plate_centers_left_px.get(&scene.green_plate)?;
    let nearest = |p: [f32; 2]| -> Option<String> {
        scene
            .source_plates
            .iter()
            .filter_map(|name| Some((name, dist(p, *scene.plate_centers_left_px.get(name)?))))
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(n, _)| n.clone())
    };
    let mut human = ep
        .segment(RED_PLACE)?
        .filter_map(|t| ep.gaze_px.get(t).copied().flatten().map(|g| (t, g)));
    let frame = match at {
        CheckFrame::Nearest => {
            human.min_by(|a, b| dist(a.1, green).total_cmp(&dist(b.1, green)))?
        }
        CheckFrame::FirstLook => {
            human.find(|(_, g)| nearest(*g).as_deref() == Some(scene.green_plate.as_str()))?
        }
    }
    .0;
    Some(SuccessCheck {
        frame,
        green_plate: scene.green_plate.clone(),
        model_plate: nearest(*model_gaze_px.get(frame)?)?,
        human_plate: nearest(ep.gaze_px[frame]?)?,
    })
}

/// Table I figures for one model over a set of episodes.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GazeMetrics {
    pub episodes: usize,
    /// Frames with valid human gaze (the distance's population).
    pub frames: usize,
    pub distance_mean_px: f64,
    /// Population standard deviation over those frames.
    pub distance_sd_px: f64,
    /// Episodes with the annotation and a red_place segment.
    pub success_episodes: usize,
    pub success_count: usize,
    pub success_rate: Option<f64>,
    /// The same check made with the human gaze (a sanity check: should be 1).
    pub human_success_rate: Option<f64>,
    /// The check at the human's first look at the green plate ([`CheckFrame::FirstLook`]).
    pub first_look_episodes: usize,
    pub first_look_count: usize,
    pub first_look_rate: Option<f64>,
}

/// Per-frame pixel errors over valid human gaze.
pub fn distances(ep: &TrainEpisode, pred: &[[f32; 2]]) -> Vec<Option<f64>> {
    ep.gaze_px
        .iter()
        .zip(pred)
        .map(|(h, p)| h.map(|h| dist(*p, [h[0] as f64, h[1] as f64])))
        .collect()
}

pub fn gaze_metrics(eps: &[&TrainEpisode], preds: &[Vec<[f32; 2]>]) -> GazeMetrics {
    let mut all = Vec::new();
    let (mut n_succ_eps, mut n_succ, mut n_human) = (0, 0, 0);
    let (mut n_first_eps, mut n_first) = (0, 0);
    for (ep, pred) in eps.iter().zip(preds) {
        all.extend(distances(ep, pred).into_iter().flatten());
        if let Some(c) = success_check(ep, pred) {
            n_succ_eps += 1;
            n_succ += usize::from(c.model_plate == c.green_plate);
            n_human += usize::from(c.human_plate == c.green_plate);
        }
        if let Some(c) = success_check_at(ep, pred, CheckFrame::FirstLook) {
            n_first_eps += 1;
            n_first += usize::from(c.model_plate == c.green_plate);
        }
    }
    let n = all.len().max(1) as f64;
    let mean = all.iter().sum::<f64>() / n;
    let sd = (all.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / n).sqrt();
    let rate = |k: usize| (n_succ_eps > 0).then(|| k as f64 / n_succ_eps as f64);
    GazeMetrics {
        episodes: eps.len(),
        frames: all.len(),
        distance_mean_px: mean,
        distance_sd_px: sd,
        success_episodes: n_succ_eps,
        success_count: n_succ,
        success_rate: rate(n_succ),
        human_success_rate: rate(n_human),
        first_look_episodes: n_first_eps,
        first_look_count: n_first,
        first_look_rate: (n_first_eps > 0).then(|| n_first as f64 / n_first_eps as f64),
    }
}

/// Table I's rows as a Markdown table (model, successful gaze, distance, and the check at the
/// human's first look), then the human-gaze sanity check; shared by `evaluate`, `analyze` and
/// the Rerun summary.
pub fn table_i_markdown(rows: &[(String, &GazeMetrics)]) -> String {
    let mut s = String::from(
        "| model | successful gaze | distance px, mean (SD) | successful gaze at first look |\n\
         |---|---|---|---|\n",
    );
    let pct = |rate: Option<f64>, k: usize, n: usize| {
        rate.map_or("-".into(), |v| format!("{:.1} % ({k}/{n})", 100.0 * v))
    };
    for (name, m) in rows {
        s.push_str(&format!(
            "| {name} | {} | {:.2} ({:.2}) | {} |\n",
            pct(m.success_rate, m.success_count, m.success_episodes),
            m.distance_mean_px,
            m.distance_sd_px,
            pct(m.first_look_rate, m.first_look_count, m.first_look_episodes),
        ));
    }
    if let Some(h) = rows.first().and_then(|(_, m)| m.human_success_rate) {
        s.push_str(&format!(
            "\nHuman gaze, same check: {:.1} % (sanity check). First look: the same check at the \
             first red_place frame where the human looks at the green apple's plate.\n",
            100.0 * h
        ));
    }
    s
}

/// Which episodes of a dataset to evaluate.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SplitFilter {
    Train,
    Val,
    All,
}

impl SplitFilter {
    pub fn parse(s: &str) -> Result<SplitFilter, gazeline_base::Error> {
        match s {
            "train" => Ok(SplitFilter::Train),
            "val" => Ok(SplitFilter::Val),
            "all" => Ok(SplitFilter::All),
            other => Err(gazeline_base::Error::Usage(format!(
                "--split {other:?}: expected train, val or all"
            ))),
        }
    }

    pub fn keeps(self, split: Option<gazeline_formats::dataset::Split>) -> bool {
        use gazeline_formats::dataset::Split;
        match self {
            SplitFilter::All => true,
            SplitFilter::Val => split == Some(Split::Val),
            SplitFilter::Train => split != Some(Split::Val),
        }
    }
}

/// One row of Table I.
#[derive(Debug, Clone, Serialize)]
pub struct ModelRow {
    pub model: String,
    pub arch: String,
    pub metrics: GazeMetrics,
}

#[derive(Debug, Clone, Serialize)]
pub struct Table {
    pub dataset: String,
    pub split: String,
    pub rows: Vec<ModelRow>,
}

/// Loads the selected episodes once and evaluates every gaze model on them.
pub fn evaluate_models(
    dataset: &std::path::Path,
    models: &[std::path::PathBuf],
    split: SplitFilter,
    device: gazeline_nn::DeviceSpec,
) -> gazeline_base::Result<Table> {
    use gazeline_base::error::Error;
    let dev = device.open()?;
    let all = crate::train::data::load_dataset(
        dataset,
        crate::train::data::LoadOptions {
            fovea: false,
            ..Default::default()
        },
        None,
    )?;
    let eps: Vec<&TrainEpisode> = all.iter().filter(|e| split.keeps(e.split)).collect();
    if eps.is_empty() {
        return Err(Error::invalid(
            dataset,
            format!("no episodes in split {split:?}"),
        ));
    }
    let mut rows = Vec::new();
    for dir in models {
        let model = match gazeline_nn::io::load(dir, &dev)? {
            gazeline_nn::io::Model::Gaze(m) => m,
            gazeline_nn::io::Model::Policy(_) => {
                return Err(Error::invalid(
                    dir,
                    "a policy model; Table I needs gaze models",
                ))
            }
        };
        let preds = eps
            .iter()
            .map(|ep| predict(&model, ep, &dev).map(|p| p.gaze_px))
            .collect::<candle_core::Result<Vec<_>>>()
            .map_err(|e| Error::invalid(dir, format!("running the model: {e}")))?;
        rows.push(ModelRow {
            model: dir.display().to_string(),
            arch: model.config().arch.as_str().to_string(),
            metrics: gaze_metrics(&eps, &preds),
        });
    }
    Ok(Table {
        dataset: dataset.display().to_string(),
        split: format!("{split:?}").to_lowercase(),
        rows,
    })
}

/// Table I as text (Markdown table).
pub fn render_table(t: &Table) -> String {
    let rows: Vec<(String, &GazeMetrics)> = t
        .rows
        .iter()
        .map(|r| (format!("{} ({})", r.model, r.arch), &r.metrics))
        .collect();
    let (episodes, frames) = t
        .rows
        .first()
        .map_or((0, 0), |r| (r.metrics.episodes, r.metrics.frames));
    format!(
        "Table I on {} ({} split, {episodes} episodes, {frames} frames with valid human gaze)\n\n{}",
        t.dataset,
        t.split,
        table_i_markdown(&rows)
    )
}
