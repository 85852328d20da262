//! Running a gaze predictor over recorded episodes and the paper's Table I metrics
//! (`docs/model.md`, "Gaze metrics"): Euclidean distance to the human gaze in pixels of
//! the stored left frame, and the successful-gaze rate at the red apple's grasp (with the two
//! other check frames gazeline reported, [`CheckFrame`]).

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

/// Successful-gaze outcome of one episode at one check frame.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SuccessCheck {
    /// The judged frame ([`CheckFrame`]).
    pub frame: usize,
    pub green_plate: String,
    /// The source plate nearest the model's gaze at that frame.
    pub model_plate: String,
    /// The source plate nearest the human's gaze at that frame; `None` when the human gaze is
    /// invalid there (a blink, a lost sample), which only [`CheckFrame::Grasp`] can meet.
    pub human_plate: Option<String>,
}

impl SuccessCheck {
    /// The model looks at the green apple's plate.
    pub fn succeeded(&self) -> bool {
        self.model_plate == self.green_plate
    }
}

fn dist(a: [f32; 2], b: [f64; 2]) -> f64 {
    ((a[0] as f64 - b[0]).powi(2) + (a[1] as f64 - b[1]).powi(2)).sqrt()
}

/// Which frame the successful-gaze check judges.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CheckFrame {
    /// Table I's t*, as the paper defines it ("properly gazing at the previous green apple
    /// plate position when the robot grasped the red apple"): the frame where the gripper
    /// closes on the red apple, i.e. the first frame of red_place. The arm is still at the red
    /// apple there, so the current frame does not show where it will go: only memory does.
    Grasp,
    /// The red_place frame where the human gaze is nearest the green apple's plate (gazeline's
    /// t* until 2026-12). It can fall late in the carry, where the arm's heading shows the
    /// destination, so a model without memory can pass it.
    Nearest,
    /// The first red_place frame where the human gaze is nearer that plate than any other
    /// source plate: the human's first look there.
    FirstLook,
}

impl CheckFrame {
    pub const ALL: [CheckFrame; 3] = [
        CheckFrame::Grasp,
        CheckFrame::Nearest,
        CheckFrame::FirstLook,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            CheckFrame::Grasp => "grasp",
            CheckFrame::Nearest => "nearest",
            CheckFrame::FirstLook => "first_look",
        }
    }
}

/// The successful-gaze check of Table I for one episode, at the paper's frame
/// ([`CheckFrame::Grasp`]), when it has the scene annotation and a red_place segment.
pub fn success_check(ep: &TrainEpisode, model_gaze_px: &[[f32; 2]]) -> Option<SuccessCheck> {
    success_check_at(ep, model_gaze_px, CheckFrame::Grasp)
}

/// The successful-gaze check at `at`. `None` when the episode has no scene annotation, no
/// red_place segment, or (for the two checks placed by the human gaze) no frame that qualifies.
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
    let red_place = ep.segment(RED_PLACE)?;
    let mut human = red_place
        .clone()
        .filter_map(|t| ep.gaze_px.get(t).copied().flatten().map(|g| (t, g)));
    let frame = match at {
        CheckFrame::Grasp => red_place.start,
        CheckFrame::Nearest => {
            human
                .min_by(|a, b| dist(a.1, green).total_cmp(&dist(b.1, green)))?
                .0
        }
        CheckFrame::FirstLook => {
            human
                .find(|(_, g)| nearest(*g).as_deref() == Some(scene.green_plate.as_str()))?
                .0
        }
    };
    Some(SuccessCheck {
        frame,
        green_plate: scene.green_plate.clone(),
        model_plate: nearest(*model_gaze_px.get(frame)?)?,
        human_plate: ep.gaze_px.get(frame).copied().flatten().and_then(nearest),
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
    /// Table I's successful gaze, at the paper's frame ([`CheckFrame::Grasp`]): episodes with
    /// the annotation and a red_place segment, those where the model looks at the green
    /// apple's plate, and the rate.
    pub success_episodes: usize,
    pub success_count: usize,
    pub success_rate: Option<f64>,
    /// The same check with the human gaze, over the episodes whose human gaze is valid at that
    /// frame: it says whether the operator looked at the plate by the grasp.
    pub human_success_episodes: usize,
    pub human_success_count: usize,
    pub human_success_rate: Option<f64>,
    /// The check at the red_place frame where the human gaze is nearest the green apple's
    /// plate ([`CheckFrame::Nearest`], gazeline's Table I frame until 2026-12).
    pub nearest_episodes: usize,
    pub nearest_count: usize,
    pub nearest_rate: Option<f64>,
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

fn rate(count: usize, of: usize) -> Option<f64> {
    (of > 0).then(|| count as f64 / of as f64)
}

pub fn gaze_metrics(eps: &[&TrainEpisode], preds: &[Vec<[f32; 2]>]) -> GazeMetrics {
    let mut all = Vec::new();
    // Per check frame (in `CheckFrame::ALL` order): episodes checked, model successes.
    let mut checked = [0usize; 3];
    let mut passed = [0usize; 3];
    let (mut human_eps, mut human_ok) = (0, 0);
    for (ep, pred) in eps.iter().zip(preds) {
        all.extend(distances(ep, pred).into_iter().flatten());
        for (k, at) in CheckFrame::ALL.into_iter().enumerate() {
            let Some(c) = success_check_at(ep, pred, at) else {
                continue;
            };
            checked[k] += 1;
            passed[k] += usize::from(c.succeeded());
            if at == CheckFrame::Grasp {
                if let Some(h) = &c.human_plate {
                    human_eps += 1;
                    human_ok += usize::from(*h == c.green_plate);
                }
            }
        }
    }
    let n = all.len().max(1) as f64;
    let mean = all.iter().sum::<f64>() / n;
    let sd = (all.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / n).sqrt();
    GazeMetrics {
        episodes: eps.len(),
        frames: all.len(),
        distance_mean_px: mean,
        distance_sd_px: sd,
        success_episodes: checked[0],
        success_count: passed[0],
        success_rate: rate(passed[0], checked[0]),
        human_success_episodes: human_eps,
        human_success_count: human_ok,
        human_success_rate: rate(human_ok, human_eps),
        nearest_episodes: checked[1],
        nearest_count: passed[1],
        nearest_rate: rate(passed[1], checked[1]),
        first_look_episodes: checked[2],
        first_look_count: passed[2],
        first_look_rate: rate(passed[2], checked[2]),
    }
}

/// Table I's rows as a Markdown table (model, successful gaze at the paper's frame, distance,
/// then the two other check frames, named), then the human-gaze check; shared by `evaluate`,
/// `analyze` and the Rerun summary.
pub fn table_i_markdown(rows: &[(String, &GazeMetrics)]) -> String {
    let mut s = String::from(
        "| model | successful gaze (t* = red grasp) | distance px, mean (SD) | \
         successful gaze at nearest frame | successful gaze at first look |\n\
         |---|---|---|---|---|\n",
    );
    let pct = |rate: Option<f64>, k: usize, n: usize| {
        rate.map_or("-".into(), |v| format!("{:.1} % ({k}/{n})", 100.0 * v))
    };
    for (name, m) in rows {
        s.push_str(&format!(
            "| {name} | {} | {:.2} ({:.2}) | {} | {} |\n",
            pct(m.success_rate, m.success_count, m.success_episodes),
            m.distance_mean_px,
            m.distance_sd_px,
            pct(m.nearest_rate, m.nearest_count, m.nearest_episodes),
            pct(m.first_look_rate, m.first_look_count, m.first_look_episodes),
        ));
    }
    if let Some((_, m)) = rows.first() {
        s.push_str(&format!(
            "\nHuman gaze at t*: {} (is the operator on the plate at the grasp?).\n\
             t* (Table I, as the paper defines it): the frame where the gripper closes on the red \
             apple, the first of red_place. Nearest frame: the red_place frame where the human gaze \
             is nearest the green apple's plate (gazeline's t* until 2026-12). First look: the \
             first red_place frame where the human looks at that plate.\n",
            pct(m.human_success_rate, m.human_success_count, m.human_success_episodes),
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
