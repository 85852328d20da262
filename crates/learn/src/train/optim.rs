//! AdamW (decoupled weight decay, as `torch.optim.AdamW`) with its moments kept by parameter
//! name, so a checkpoint holds them and `--resume` continues the same trajectory. candle-nn's
//! AdamW keeps its moments private. Gradients are clipped by their global norm first.

use std::collections::BTreeMap;

use candle_core::backprop::GradStore;
use candle_core::{Result, Tensor, Var};

pub struct AdamW {
    lr: f64,
    weight_decay: f64,
    beta1: f64,
    beta2: f64,
    eps: f64,
    t: usize,
    m: BTreeMap<String, Tensor>,
    v: BTreeMap<String, Tensor>,
}

impl AdamW {
    pub fn new(vars: &[(String, Var)], lr: f64, weight_decay: f64) -> Result<AdamW> {
        let mut m = BTreeMap::new();
        let mut v = BTreeMap::new();
        for (name, var) in vars {
            m.insert(name.clone(), var.as_tensor().zeros_like()?);
            v.insert(name.clone(), var.as_tensor().zeros_like()?);
        }
        Ok(AdamW {
            lr,
            weight_decay,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            t: 0,
            m,
            v,
        })
    }

    /// Steps taken.
    pub fn t(&self) -> usize {
        self.t
    }

    /// One update; `clip` > 0 scales all gradients so their global L2 norm is at most `clip`.
    pub fn step(&mut self, vars: &[(String, Var)], grads: &GradStore, clip: f64) -> Result<()> {
        self.t += 1;
        let mut sq = 0f64;
        for (_, var) in vars {
            if let Some(g) = grads.get(var.as_tensor()) {
                sq += g.sqr()?.sum_all()?.to_scalar::<f32>()? as f64;
            }
        }
        let norm = sq.sqrt();
        let scale = if clip > 0.0 && norm > clip {
            clip / norm
        } else {
            1.0
        };
        let bc1 = 1.0 - self.beta1.powi(self.t as i32);
        let bc2 = 1.0 - self.beta2.powi(self.t as i32);
        for (name, var) in vars {
            let Some(g) = grads.get(var.as_tensor()) else {
                continue;
            };
            let g = (g * scale)?;
            let (Some(m), Some(v)) = (self.m.get(name), self.v.get(name)) else {
                candle_core::bail!("optimizer has no state for {name}");
            };
            let m2 = ((m * self.beta1)? + (&g * (1.0 - self.beta1))?)?;
            let v2 = ((v * self.beta2)? + (g.sqr()? * (1.0 - self.beta2))?)?;
            let theta = (var.as_tensor() * (1.0 - self.lr * self.weight_decay))?;
            let update = ((&m2 / bc1)? / ((&v2 / bc2)?.sqrt()? + self.eps)?)?;
            var.set(&(theta - (update * self.lr)?)?)?;
            self.m.insert(name.clone(), m2);
            self.v.insert(name.clone(), v2);
        }
        Ok(())
    }

    /// Moments as `m.<name>` and `v.<name>`.
    pub fn state(&self) -> BTreeMap<String, Tensor> {
        let mut out = BTreeMap::new();
        for (k, t) in &self.m {
            out.insert(format!("m.{k}"), t.clone());
        }
        for (k, t) in &self.v {
            out.insert(format!("v.{k}"), t.clone());
        }
        out
    }

    pub fn load_state(
        &mut self,
        tensors: &std::collections::HashMap<String, Tensor>,
        t: usize,
    ) -> Result<()> {
        for (prefix, map) in [("m", &mut self.m), ("v", &mut self.v)] {
            for (k, slot) in map.iter_mut() {
                let key = format!("{prefix}.{k}");
                *slot = tensors
                    .get(&key)
                    .ok_or_else(|| candle_core::Error::msg(format!("optimizer state lacks {key}")))?
                    .clone();
            }
        }
        self.t = t;
        Ok(())
    }
}
