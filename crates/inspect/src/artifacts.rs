//! `inspect` on what training and analysis write: a model folder (config, parameter counts,
//! training provenance) and a Rerun `.rrd` (recordings, entities, rows, frames), read with
//! rerun's own decoder.

use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};

use serde::Serialize;

use gazeline_base::error::{Error, IoContext, Result};
use gazeline_nn::config::{ModelConfig, TrainingInfo, CONFIG_FILE, METRICS_FILE, WEIGHTS_FILE};

#[derive(Debug, Clone, Serialize)]
pub struct ModelInspect {
    pub dir: PathBuf,
    pub net: String,
    pub arch: String,
    pub parameters: usize,
    /// Tensors per top-level module (`encoder`, `temporal`, ...): count of scalars.
    pub parameters_by_module: BTreeMap<String, usize>,
    pub weights_bytes: u64,
    pub config: ModelConfig,
    pub training: Option<TrainingInfo>,
    /// Epochs in metrics.json, with the last validation loss.
    pub epochs_recorded: usize,
    pub last_val_loss: Option<f64>,
    /// A checkpoint folder that `--resume` would continue from.
    pub checkpoint: bool,
}

/// A folder with a gazeline `config.json` is a model folder.
pub fn is_model_dir(path: &Path) -> bool {
    let cfg = path.join(CONFIG_FILE);
    cfg.is_file()
        && std::fs::read_to_string(&cfg)
            .map(|t| t.contains(gazeline_nn::config::MODEL_FORMAT))
            .unwrap_or(false)
}

pub fn inspect_model(dir: &Path) -> Result<ModelInspect> {
    let cfg = ModelConfig::load(&dir.join(CONFIG_FILE))?;
    let weights = dir.join(WEIGHTS_FILE);
    // Loading checks every name and shape against the config.
    gazeline_nn::io::load_weights(&cfg, &weights, &candle_core::Device::Cpu)?;
    let shapes =
        gazeline_nn::io::parameter_shapes(&cfg).map_err(|e| Error::invalid(dir, e.to_string()))?;
    let mut by_module = BTreeMap::new();
    let mut total = 0;
    for (name, shape) in &shapes {
        let n: usize = shape.iter().product();
        total += n;
        *by_module
            .entry(name.split('.').next().unwrap_or("").to_string())
            .or_insert(0) += n;
    }
    let metrics_path = dir.join(METRICS_FILE);
    let (epochs_recorded, last_val_loss) = match std::fs::read_to_string(&metrics_path) {
        Ok(text) => {
            let m: gazeline_learn::train::TrainMetrics = serde_json::from_str(&text)
                .map_err(|e| Error::invalid(&metrics_path, e.to_string()))?;
            (m.epochs.len(), m.epochs.last().and_then(|e| e.val_loss))
        }
        Err(_) => (0, None),
    };
    Ok(ModelInspect {
        dir: dir.to_path_buf(),
        net: format!("{:?}", cfg.net).to_lowercase(),
        arch: cfg.arch.as_str().to_string(),
        parameters: total,
        parameters_by_module: by_module,
        weights_bytes: std::fs::metadata(&weights).at(&weights)?.len(),
        training: cfg.training.clone(),
        config: cfg,
        epochs_recorded,
        last_val_loss,
        checkpoint: dir.join("checkpoint").join("state.json").is_file(),
    })
}

impl fmt::Display for ModelInspect {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let c = &self.config;
        writeln!(f, "gazeline model: {}", self.dir.display())?;
        writeln!(
            f,
            "  net {}, arch {}, {} parameters ({} bytes of weights)",
            self.net, self.arch, self.parameters, self.weights_bytes
        )?;
        for (m, n) in &self.parameters_by_module {
            writeln!(f, "    {m:<12} {n:>9}")?;
        }
        writeln!(
            f,
            "  conv {:?} strides {:?}, d_model {}, heads {}, layers {}, ff {}, dropout {}, MDN K {}",
            c.conv_channels, c.conv_strides, c.d_model, c.n_heads, c.n_layers, c.ff_dim, c.dropout, c.mdn_components
        )?;
        writeln!(
            f,
            "  frames {}x{}, image {}x{}, PE base {} (train {:?})",
            c.frame_size[0],
            c.frame_size[1],
            c.image_size,
            c.image_size,
            c.pe_base,
            c.pe_base_train_range
        )?;
        match &self.training {
            Some(t) => {
                writeln!(
                    f,
                    "  trained on {} ({} train / {} val episodes, sha256 {}…)",
                    t.dataset,
                    t.train_episodes,
                    t.val_episodes,
                    t.dataset_sha256.get(..12).unwrap_or("")
                )?;
                writeln!(
                    f,
                    "    seed {}, {} epochs, {} steps, batch {}, {} lr {} wd {}",
                    t.seed,
                    t.epochs,
                    t.steps,
                    t.batch_size,
                    t.optimizer,
                    t.learning_rate,
                    t.weight_decay
                )?;
                writeln!(
                    f,
                    "    final train loss {}, val loss {}",
                    t.final_train_loss.map_or("-".into(), |v| format!("{v:.4}")),
                    t.final_val_loss.map_or("-".into(), |v| format!("{v:.4}"))
                )?;
                if let Some(g) = &t.policy_gaze {
                    writeln!(f, "    gaze input: predicted by {g}")?;
                }
                if !t.command.is_empty() {
                    writeln!(f, "    command: {}", t.command)?;
                }
            }
            None => writeln!(f, "  no training record (made outside `gazeline train`)")?,
        }
        if self.checkpoint {
            writeln!(f, "  checkpoint/ present (--resume continues from it)")?;
        }
        Ok(())
    }
}

/// One recording (store) in an `.rrd`.
#[derive(Debug, Clone, Default, Serialize)]
pub struct RrdRecording {
    pub application_id: String,
    pub recording_id: String,
    pub blueprint: bool,
    /// Rows per entity path (summed over chunks).
    pub entities: BTreeMap<String, u64>,
    /// Distinct values on the `frame` timeline.
    pub frames: u64,
}

#[derive(Debug, Clone, Serialize)]
pub struct RrdInspect {
    pub file: PathBuf,
    pub bytes: u64,
    pub recordings: Vec<RrdRecording>,
    /// Blueprint stores (one per recording stream that sent a blueprint).
    pub blueprints: usize,
    /// Whether any chunk carries a `log_time` timeline (a non-deterministic wall clock).
    pub has_log_time: bool,
}

/// Without the `rerun` feature an `.rrd` cannot be decoded; say so instead of guessing.
#[cfg(not(feature = "rerun"))]
pub fn inspect_rrd(path: &Path) -> Result<RrdInspect> {
    Err(Error::invalid(
        path,
        "reading .rrd files needs the `rerun` feature; this gazeline was built without it \
         (rebuild with default features)",
    ))
}

/// Reads every message of an `.rrd` with rerun's decoder.
#[cfg(feature = "rerun")]
pub fn inspect_rrd(path: &Path) -> Result<RrdInspect> {
    use rerun::external::re_log_encoding::DecoderApp;
    use rerun::external::re_log_types::{LogMsg, StoreKind};
    let file = std::fs::File::open(path).at(path)?;
    let bytes = file.metadata().at(path)?.len();
    let mut recordings: BTreeMap<String, RrdRecording> = BTreeMap::new();
    let mut frames: BTreeMap<String, std::collections::BTreeSet<i64>> = BTreeMap::new();
    let mut blueprints = std::collections::BTreeSet::new();
    let mut has_log_time = false;
    for msg in DecoderApp::decode_lazy(std::io::BufReader::new(file)) {
        let msg =
            msg.map_err(|e| Error::invalid(path, format!("not a readable Rerun recording: {e}")))?;
        let store = msg.store_id().clone();
        let key = format!("{}/{}", store.application_id(), store.recording_id());
        if store.kind() == StoreKind::Blueprint {
            blueprints.insert(key.clone());
            continue;
        }
        let rec = recordings
            .entry(key.clone())
            .or_insert_with(|| RrdRecording {
                application_id: store.application_id().to_string(),
                recording_id: store.recording_id().to_string(),
                ..Default::default()
            });
        if let LogMsg::ArrowMsg(_, arrow) = &msg {
            let chunk = rerun::log::Chunk::from_arrow_msg(arrow)
                .map_err(|e| Error::invalid(path, format!("a chunk does not decode: {e}")))?;
            *rec.entities
                .entry(chunk.entity_path().to_string())
                .or_insert(0) += chunk.num_rows() as u64;
            for (name, col) in chunk.timelines() {
                if name.as_str() == "log_time" {
                    has_log_time = true;
                }
                if name.as_str() == "frame" {
                    frames
                        .entry(key.clone())
                        .or_default()
                        .extend(col.times_raw().iter().copied());
                }
            }
        }
    }
    for (key, rec) in recordings.iter_mut() {
        rec.frames = frames.get(key).map_or(0, |f| f.len() as u64);
        rec.blueprint = blueprints
            .iter()
            .any(|b| b.starts_with(&format!("{}/", rec.application_id)));
    }
    Ok(RrdInspect {
        file: path.to_path_buf(),
        bytes,
        recordings: recordings.into_values().collect(),
        blueprints: blueprints.len(),
        has_log_time,
    })
}

impl fmt::Display for RrdInspect {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "Rerun recording: {} ({} bytes)",
            self.file.display(),
            self.bytes
        )?;
        writeln!(
            f,
            "  {} recording(s), {} blueprint(s), log_time {}",
            self.recordings.len(),
            self.blueprints,
            if self.has_log_time {
                "present"
            } else {
                "absent"
            }
        )?;
        for r in &self.recordings {
            writeln!(
                f,
                "  {} / {}: {} frames, {} entities",
                r.application_id,
                r.recording_id,
                r.frames,
                r.entities.len()
            )?;
            for (e, n) in &r.entities {
                writeln!(f, "    {e:<40} {n:>6} rows")?;
            }
        }
        Ok(())
    }
}
