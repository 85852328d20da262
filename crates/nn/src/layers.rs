//! Small layers with PyTorch's tensor names, written from differentiable candle primitives.
//!
//! candle-nn's `LayerNorm` calls a fast kernel without a backward whenever its input is
//! contiguous (candle 0.11 applies it with `apply_op*_no_bwd`), and gradients then stop without
//! an error; the layer norm here is made of primitives so training reaches every parameter.

use candle_core::{DType, Device, Module, Result, Tensor, D};
use candle_nn::{Init, VarBuilder};

use gazeline_base::rng::Rng;

/// `nn.Linear`: `weight` [out, in], `bias` [out]; PyTorch's default initialisation
/// (uniform in ±1/sqrt(in) for both).
#[derive(Debug, Clone)]
pub struct Linear {
    weight: Tensor,
    bias: Tensor,
}

impl Linear {
    pub fn new(d_in: usize, d_out: usize, vb: VarBuilder) -> Result<Linear> {
        let bound = 1.0 / (d_in as f64).sqrt();
        let init = Init::Uniform {
            lo: -bound,
            up: bound,
        };
        Ok(Linear {
            weight: vb.get_with_hints((d_out, d_in), "weight", init)?,
            bias: vb.get_with_hints(d_out, "bias", init)?,
        })
    }
}

impl Module for Linear {
    /// `[..., in]` to `[..., out]`.
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let dims = x.dims().to_vec();
        let d_in = *dims.last().unwrap_or(&0);
        let rows = x.elem_count() / d_in.max(1);
        let y = x
            .reshape((rows, d_in))?
            .matmul(&self.weight.t()?)?
            .broadcast_add(&self.bias)?;
        let mut out = dims;
        if let Some(last) = out.last_mut() {
            *last = self.bias.dim(0)?;
        }
        y.reshape(out)
    }
}

/// `nn.LayerNorm(d)` over the last dimension (`weight`, `bias`; eps 1e-5).
#[derive(Debug, Clone)]
pub struct LayerNorm {
    weight: Tensor,
    bias: Tensor,
    eps: f64,
}

impl LayerNorm {
    pub fn new(d: usize, vb: VarBuilder) -> Result<LayerNorm> {
        Ok(LayerNorm {
            weight: vb.get_with_hints(d, "weight", Init::Const(1.0))?,
            bias: vb.get_with_hints(d, "bias", Init::Const(0.0))?,
            eps: 1e-5,
        })
    }
}

impl Module for LayerNorm {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mean = x.mean_keepdim(D::Minus1)?;
        let centred = x.broadcast_sub(&mean)?;
        let var = centred.sqr()?.mean_keepdim(D::Minus1)?;
        let normed = centred.broadcast_div(&(var + self.eps)?.sqrt()?)?;
        normed
            .broadcast_mul(&self.weight)?
            .broadcast_add(&self.bias)
    }
}

/// `nn.Sequential(Linear(d_in, h), ReLU, Linear(h, h), ReLU, Linear(h, d_out))`: names `0`,
/// `2`, `4`, as PyTorch numbers a Sequential's children.
#[derive(Debug, Clone)]
pub struct Mlp3 {
    l0: Linear,
    l2: Linear,
    l4: Linear,
}

impl Mlp3 {
    pub fn new(d_in: usize, hidden: usize, d_out: usize, vb: VarBuilder) -> Result<Mlp3> {
        Ok(Mlp3 {
            l0: Linear::new(d_in, hidden, vb.pp("0"))?,
            l2: Linear::new(hidden, hidden, vb.pp("2"))?,
            l4: Linear::new(hidden, d_out, vb.pp("4"))?,
        })
    }
}

impl Module for Mlp3 {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let h = self.l0.forward(x)?.relu()?;
        let h = self.l2.forward(&h)?.relu()?;
        self.l4.forward(&h)
    }
}

/// Sinusoidal positional encoding for the given positions: `[positions.len(), d]` with
/// `PE[t, 2i] = sin(t / W^(2i/d))`, `PE[t, 2i+1] = cos(t / W^(2i/d))`; computed in f64.
pub fn positional_encoding(
    positions: &[usize],
    d: usize,
    base: f64,
    dev: &Device,
) -> Result<Tensor> {
    let mut v = Vec::with_capacity(positions.len() * d);
    for &t in positions {
        for k in 0..d {
            let i2 = (k - k % 2) as f64;
            let angle = t as f64 / base.powf(i2 / d as f64);
            v.push(if k % 2 == 0 { angle.sin() } else { angle.cos() } as f32);
        }
    }
    Tensor::from_vec(v, (positions.len(), d), dev)
}

/// Inverted dropout with gazeline's own seeded generator, so training is reproducible
/// (candle's CPU random numbers cannot be seeded).
pub struct Dropout<'a> {
    pub p: f64,
    pub rng: &'a mut Rng,
}

impl Dropout<'_> {
    pub fn apply(&mut self, x: &Tensor) -> Result<Tensor> {
        if self.p <= 0.0 {
            return Ok(x.clone());
        }
        let keep = 1.0 - self.p;
        let scale = (1.0 / keep) as f32;
        let mask: Vec<f32> = (0..x.elem_count())
            .map(|_| if self.rng.unit() < keep { scale } else { 0.0 })
            .collect();
        let mask = Tensor::from_vec(mask, x.shape(), x.device())?.to_dtype(x.dtype())?;
        x.mul(&mask)
    }
}

/// Applies dropout when training (`Some`), nothing at inference.
pub fn maybe_dropout(x: &Tensor, dropout: &mut Option<Dropout<'_>>) -> Result<Tensor> {
    match dropout {
        Some(d) => d.apply(x),
        None => Ok(x.clone()),
    }
}

/// A `[L, L]` additive causal mask: 0 where j <= i, -inf above the diagonal.
pub fn causal_mask(l: usize, dev: &Device) -> Result<Tensor> {
    let v: Vec<f32> = (0..l * l)
        .map(|k| {
            if k % l > k / l {
                f32::NEG_INFINITY
            } else {
                0.0
            }
        })
        .collect();
    Tensor::from_vec(v, (l, l), dev)?.to_dtype(DType::F32)
}
