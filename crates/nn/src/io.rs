//! Model folders: `config.json` + `model.safetensors` (+ `metrics.json`), loaded strictly:
//! every tensor the config implies must be in the file with its shape, and nothing else.

use std::collections::{BTreeSet, HashMap};
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};

use super::config::{ModelConfig, Net, CONFIG_FILE, WEIGHTS_FILE};
use super::gaze::GazePredictor;
use super::policy::PolicyPredictor;
use gazeline_base::error::{Error, Result};

/// A loaded network of either kind.
#[derive(Debug, Clone)]
pub enum Model {
    Gaze(GazePredictor),
    Policy(PolicyPredictor),
}

impl Model {
    pub fn config(&self) -> &ModelConfig {
        match self {
            Model::Gaze(m) => m.config(),
            Model::Policy(m) => m.config(),
        }
    }
}

/// Builds the network for `cfg` on `vb`.
pub fn build(cfg: &ModelConfig, vb: VarBuilder) -> candle_core::Result<Model> {
    Ok(match cfg.net {
        Net::Gaze => Model::Gaze(GazePredictor::new(cfg, vb)?),
        Net::Policy => Model::Policy(PolicyPredictor::new(cfg, vb)?),
    })
}

/// Names and shapes of the parameters `cfg` implies, sorted by name.
pub fn parameter_shapes(cfg: &ModelConfig) -> candle_core::Result<Vec<(String, Vec<usize>)>> {
    let map = VarMap::new();
    build(cfg, VarBuilder::from_varmap(&map, DType::F32, &Device::Cpu))?;
    let data = map
        .data()
        .lock()
        .map_err(|_| candle_core::Error::msg("var map poisoned"))?;
    let mut out: Vec<_> = data
        .iter()
        .map(|(k, v)| (k.clone(), v.as_tensor().dims().to_vec()))
        .collect();
    out.sort();
    Ok(out)
}

/// Number of scalar parameters.
pub fn parameter_count(cfg: &ModelConfig) -> candle_core::Result<usize> {
    Ok(parameter_shapes(cfg)?
        .iter()
        .map(|(_, s)| s.iter().product::<usize>())
        .sum())
}

/// Loads `file` (safetensors) into a network for `cfg`, checking names and shapes.
pub fn load_weights(cfg: &ModelConfig, file: &Path, dev: &Device) -> Result<Model> {
    let tensors: HashMap<String, Tensor> = candle_core::safetensors::load(file, dev)
        .map_err(|e| Error::invalid(file, format!("not a readable safetensors file: {e}")))?;
    let expected = parameter_shapes(cfg).map_err(|e| Error::invalid(file, e.to_string()))?;
    let have: BTreeSet<&str> = tensors.keys().map(String::as_str).collect();
    let want: BTreeSet<&str> = expected.iter().map(|(k, _)| k.as_str()).collect();
    let missing: Vec<_> = want.difference(&have).collect();
    let extra: Vec<_> = have.difference(&want).collect();
    if !missing.is_empty() || !extra.is_empty() {
        return Err(Error::invalid(
            file,
            format!(
                "tensors do not match config (net {:?}, arch {}): missing {missing:?}, unexpected {extra:?}",
                cfg.net,
                cfg.arch.as_str()
            ),
        ));
    }
    for (name, shape) in &expected {
        let t = &tensors[name];
        if t.dims() != shape.as_slice() || t.dtype() != DType::F32 {
            return Err(Error::invalid(
                file,
                format!(
                    "tensor {name}: {:?} {:?}, expected F32 {shape:?}; the weights must be float32 in the shapes config.json implies (from PyTorch: save `model.float().state_dict()` with the same config)",
                    t.dtype(),
                    t.dims()
                ),
            ));
        }
    }
    build(cfg, VarBuilder::from_tensors(tensors, DType::F32, dev))
        .map_err(|e| Error::invalid(file, e.to_string()))
}

/// Loads a model folder.
pub fn load(dir: &Path, dev: &Device) -> Result<Model> {
    let cfg = ModelConfig::load(&dir.join(CONFIG_FILE))?;
    load_weights(&cfg, &dir.join(WEIGHTS_FILE), dev)
}

pub fn config_path(dir: &Path) -> PathBuf {
    dir.join(CONFIG_FILE)
}
