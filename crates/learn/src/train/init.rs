//! Seeded parameter creation: a `VarBuilder` backend that fills each new variable from
//! gazeline's own generator, seeded by (seed, tensor name). candle's CPU random numbers cannot
//! be seeded, and seeding by name makes the values independent of construction order.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use candle_core::{DType, Device, Result, Shape, Tensor, Var};
use candle_nn::init::NormalOrUniform;
use candle_nn::var_builder::SimpleBackend;
use candle_nn::{Init, VarBuilder};

use gazeline_base::rng::{mix64, Rng};

/// The trainable variables by name; shared with the backend that creates them.
#[derive(Clone, Default)]
pub struct Params {
    vars: Arc<Mutex<HashMap<String, Var>>>,
}

impl Params {
    /// Variables sorted by name (the order the optimizer and checkpoints use).
    pub fn sorted(&self) -> Vec<(String, Var)> {
        let vars = self.vars.lock().unwrap_or_else(|p| p.into_inner());
        let mut v: Vec<_> = vars.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
        v.sort_by(|a, b| a.0.cmp(&b.0));
        v
    }

    /// Overwrites variables from `tensors` (a checkpoint); every variable must be present.
    pub fn set_from(&self, tensors: &HashMap<String, Tensor>) -> Result<()> {
        for (name, var) in self.sorted() {
            let t = tensors
                .get(&name)
                .ok_or_else(|| candle_core::Error::msg(format!("checkpoint lacks {name}")))?;
            var.set(t)?;
        }
        Ok(())
    }
}

struct SeededBackend {
    params: Params,
    seed: u64,
}

fn name_seed(seed: u64, name: &str) -> u64 {
    // FNV-1a over the name, mixed with the seed.
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in name.bytes() {
        h = (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
    }
    mix64(seed ^ h)
}

fn sample(init: Init, shape: &Shape, rng: &mut Rng) -> Vec<f32> {
    let n = shape.elem_count();
    let mut uniform =
        |lo: f64, up: f64| -> Vec<f32> { (0..n).map(|_| rng.uniform(lo, up) as f32).collect() };
    match init {
        Init::Const(c) => vec![c as f32; n],
        Init::Uniform { lo, up } => uniform(lo, up),
        Init::Randn { mean, stdev } => (0..n)
            .map(|_| (mean + stdev * rng.normal()) as f32)
            .collect(),
        Init::Kaiming {
            dist,
            fan,
            non_linearity,
        } => {
            let std = non_linearity.gain() / (fan.for_shape(shape) as f64).sqrt();
            match dist {
                NormalOrUniform::Uniform => {
                    let bound = 3f64.sqrt() * std;
                    uniform(-bound, bound)
                }
                NormalOrUniform::Normal => (0..n).map(|_| (std * rng.normal()) as f32).collect(),
            }
        }
    }
}

impl SimpleBackend for SeededBackend {
    fn get(&self, s: Shape, name: &str, h: Init, dtype: DType, dev: &Device) -> Result<Tensor> {
        let mut vars = self.params.vars.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(v) = vars.get(name) {
            if v.shape() != &s {
                candle_core::bail!("{name}: shape {:?} requested, {:?} exists", s, v.shape());
            }
            return Ok(v.as_tensor().clone());
        }
        let mut rng = Rng::new(name_seed(self.seed, name));
        let values = sample(h, &s, &mut rng);
        let var = Var::from_tensor(&Tensor::from_vec(values, s, dev)?.to_dtype(dtype)?)?;
        let t = var.as_tensor().clone();
        vars.insert(name.to_string(), var);
        Ok(t)
    }

    fn get_unchecked(&self, name: &str, _dtype: DType, _dev: &Device) -> Result<Tensor> {
        let vars = self.params.vars.lock().unwrap_or_else(|p| p.into_inner());
        vars.get(name)
            .map(|v| v.as_tensor().clone())
            .ok_or_else(|| candle_core::Error::msg(format!("no variable {name}")))
    }

    fn contains_tensor(&self, name: &str) -> bool {
        self.params
            .vars
            .lock()
            .map(|v| v.contains_key(name))
            .unwrap_or(false)
    }
}

/// A `VarBuilder` that creates seeded variables into `params`.
pub fn seeded_var_builder(params: &Params, seed: u64, dev: &Device) -> VarBuilder<'static> {
    VarBuilder::from_backend(
        Box::new(SeededBackend {
            params: params.clone(),
            seed,
        }),
        DType::F32,
        dev.clone(),
    )
}

/// How an LSTM's gate biases start a run, from scratch or over `--init`'s weights
/// (`train --lstm-init`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum LstmInit {
    /// PyTorch's: every weight and bias uniform in ±1/sqrt(hidden), so each forget gate starts
    /// near 0.5 and a cell keeps about half of its content per step.
    #[default]
    Pytorch,
    /// Chrono initialisation (Tallec and Ollivier, "Can recurrent neural networks warp
    /// time?", ICLR 2018): forget-gate bias log(U(1, T_max - 1)) and input-gate bias its
    /// negative, so the cells start with memory spans spread up to T_max steps. Why: with
    /// forget gates near 0.5 the gradient through 40 steps is about 0.5^40, and a gaze LSTM
    /// never learned to carry the plate from the green pick to the red grasp.
    Chrono,
}

impl LstmInit {
    pub const ALL: [LstmInit; 2] = [LstmInit::Pytorch, LstmInit::Chrono];

    pub fn as_str(self) -> &'static str {
        match self {
            LstmInit::Pytorch => "pytorch",
            LstmInit::Chrono => "chrono",
        }
    }
}

impl std::str::FromStr for LstmInit {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<LstmInit, String> {
        LstmInit::ALL
            .into_iter()
            .find(|i| i.as_str() == s)
            .ok_or_else(|| format!("unknown LSTM initialisation {s:?}: expected pytorch or chrono"))
    }
}

/// Rewrites the input- and forget-gate biases of every LSTM in `params` after the chrono
/// initialisation for dependencies up to `t_max` steps (gate order i, f, g, o, as PyTorch's).
/// The whole bias goes into `bias_ih_l0`; those two gates of `bias_hh_l0` become 0, since
/// the cell adds both. Seeded by (seed, tensor name), like every other initial value.
/// Returns how many LSTMs were rewritten.
pub fn chrono_lstm_gates(params: &Params, seed: u64, t_max: usize) -> Result<usize> {
    let vars = params.sorted();
    let mut rewritten = 0;
    for (name, bias_ih) in &vars {
        let Some(prefix) = name.strip_suffix("bias_ih_l0") else {
            continue;
        };
        let hh_name = format!("{prefix}bias_hh_l0");
        let Some((_, bias_hh)) = vars.iter().find(|(n, _)| *n == hh_name) else {
            candle_core::bail!("{name} has no {hh_name} beside it");
        };
        let n4 = bias_ih.elem_count();
        if n4 % 4 != 0 || bias_hh.elem_count() != n4 {
            candle_core::bail!("{name}: expected two biases of 4 x hidden values");
        }
        let h = n4 / 4;
        let mut ih: Vec<f32> = bias_ih.as_tensor().to_vec1()?;
        let mut hh: Vec<f32> = bias_hh.as_tensor().to_vec1()?;
        let mut rng = Rng::new(name_seed(seed, &format!("{name}#chrono")));
        let hi = (t_max.max(3) - 1) as f64;
        for k in 0..h {
            let f = rng.uniform(1.0, hi).ln() as f32;
            ih[h + k] = f;
            ih[k] = -f;
            hh[k] = 0.0;
            hh[h + k] = 0.0;
        }
        let dev = bias_ih.device();
        bias_ih.set(&Tensor::from_vec(ih, n4, dev)?)?;
        bias_hh.set(&Tensor::from_vec(hh, n4, dev)?)?;
        rewritten += 1;
    }
    Ok(rewritten)
}
