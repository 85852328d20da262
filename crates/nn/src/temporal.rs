//! The temporal block (`temporal.*`) shared by both networks: a causal Transformer encoder,
//! one LSTM layer, or a per-step Linear + ReLU, each with a full-sequence `forward` and an
//! incremental `step` that gives the same outputs one position at a time.
//!
//! The Transformer's `step` keeps each layer's keys and values (a KV cache), so the step at
//! position t attends over t+1 cached rows: O(t) work instead of re-running O(t^2).

use candle_core::{Module, Result, Tensor, D};
use candle_nn::{Init, VarBuilder};

use super::config::{Arch, ModelConfig};
use super::layers::{causal_mask, maybe_dropout, Dropout, LayerNorm, Linear};
use super::softmax::softmax_last_dim;

/// `nn.MultiheadAttention(d, heads, batch_first=True)` with PyTorch's packed projection names.
#[derive(Debug, Clone)]
struct SelfAttention {
    in_proj_weight: Tensor,
    in_proj_bias: Tensor,
    out_proj: Linear,
    n_heads: usize,
}

impl SelfAttention {
    fn new(d: usize, n_heads: usize, vb: VarBuilder) -> Result<SelfAttention> {
        // PyTorch: xavier_uniform on the packed [3d, d] weight, zero biases.
        let bound = (6.0 / (d + 3 * d) as f64).sqrt();
        let in_proj_weight = vb.get_with_hints(
            (3 * d, d),
            "in_proj_weight",
            Init::Uniform {
                lo: -bound,
                up: bound,
            },
        )?;
        let in_proj_bias = vb.get_with_hints(3 * d, "in_proj_bias", Init::Const(0.0))?;
        let out_proj = Linear::new(d, d, vb.pp("out_proj"))?;
        Ok(SelfAttention {
            in_proj_weight,
            in_proj_bias,
            out_proj,
            n_heads,
        })
    }

    /// `[B, L, d]` to `[B, H, L, dh]` for q, k and v (q already scaled by 1/sqrt(dh)).
    fn qkv(&self, x: &Tensor) -> Result<(Tensor, Tensor, Tensor)> {
        let (b, l, d) = x.dims3()?;
        let h = self.n_heads;
        let dh = d / h;
        let proj = x
            .reshape((b * l, d))?
            .matmul(&self.in_proj_weight.t()?)?
            .broadcast_add(&self.in_proj_bias)?
            .reshape((b, l, 3, h, dh))?;
        let part = |i: usize| -> Result<Tensor> {
            proj.narrow(2, i, 1)?
                .squeeze(2)?
                .transpose(1, 2)?
                .contiguous()
        };
        let q = (part(0)? * (1.0 / (dh as f64).sqrt()))?;
        Ok((q, part(1)?, part(2)?))
    }

    /// Attention of `q` [B, H, Lq, dh] over `k`, `v` [B, H, Lk, dh]; returns the output
    /// `[B, Lq, d]` and the weights averaged over heads `[B, Lq, Lk]`.
    fn attend(
        &self,
        q: &Tensor,
        k: &Tensor,
        v: &Tensor,
        mask: Option<&Tensor>,
        dropout: &mut Option<Dropout<'_>>,
    ) -> Result<(Tensor, Tensor)> {
        let (b, h, lq, dh) = q.dims4()?;
        let mut scores = q.matmul(&k.transpose(2, 3)?.contiguous()?)?;
        if let Some(m) = mask {
            scores = scores.broadcast_add(m)?;
        }
        let weights = softmax_last_dim(&scores)?;
        let mean_weights = weights.mean(1)?;
        let used = maybe_dropout(&weights, dropout)?;
        let out = used
            .matmul(v)?
            .transpose(1, 2)?
            .contiguous()?
            .reshape((b, lq, h * dh))?;
        Ok((self.out_proj.forward(&out)?, mean_weights))
    }
}

/// `nn.TransformerEncoderLayer(d, heads, ff, dropout, relu, batch_first=True, norm_first=False)`.
#[derive(Debug, Clone)]
struct EncoderLayer {
    self_attn: SelfAttention,
    linear1: Linear,
    linear2: Linear,
    norm1: LayerNorm,
    norm2: LayerNorm,
}

impl EncoderLayer {
    fn new(cfg: &ModelConfig, vb: VarBuilder) -> Result<EncoderLayer> {
        let d = cfg.d_model;
        Ok(EncoderLayer {
            self_attn: SelfAttention::new(d, cfg.n_heads, vb.pp("self_attn"))?,
            linear1: Linear::new(d, cfg.ff_dim, vb.pp("linear1"))?,
            linear2: Linear::new(cfg.ff_dim, d, vb.pp("linear2"))?,
            norm1: LayerNorm::new(d, vb.pp("norm1"))?,
            norm2: LayerNorm::new(d, vb.pp("norm2"))?,
        })
    }

    /// Post-norm: the attention output is added and normalised, then the feed-forward.
    fn finish(
        &self,
        x: &Tensor,
        attn_out: &Tensor,
        dropout: &mut Option<Dropout<'_>>,
    ) -> Result<Tensor> {
        let x = self
            .norm1
            .forward(&(x + maybe_dropout(attn_out, dropout)?)?)?;
        let ff = self.linear1.forward(&x)?.relu()?;
        let ff = self.linear2.forward(&maybe_dropout(&ff, dropout)?)?;
        self.norm2.forward(&(x + maybe_dropout(&ff, dropout)?)?)
    }
}

#[derive(Debug, Clone)]
struct Lstm {
    weight_ih: Tensor,
    weight_hh: Tensor,
    bias_ih: Tensor,
    bias_hh: Tensor,
    hidden: usize,
}

impl Lstm {
    fn new(d: usize, vb: VarBuilder) -> Result<Lstm> {
        let bound = 1.0 / (d as f64).sqrt();
        let init = Init::Uniform {
            lo: -bound,
            up: bound,
        };
        let weight_ih = vb.get_with_hints((4 * d, d), "weight_ih_l0", init)?;
        let weight_hh = vb.get_with_hints((4 * d, d), "weight_hh_l0", init)?;
        let bias_ih = vb.get_with_hints(4 * d, "bias_ih_l0", init)?;
        let bias_hh = vb.get_with_hints(4 * d, "bias_hh_l0", init)?;
        Ok(Lstm {
            weight_ih,
            weight_hh,
            bias_ih,
            bias_hh,
            hidden: d,
        })
    }

    /// One cell update from the input projection `xw` [B, 4h]; gate order i, f, g, o.
    fn cell(&self, xw: &Tensor, h: &Tensor, c: &Tensor) -> Result<(Tensor, Tensor)> {
        let n = self.hidden;
        let gates = (xw + h.matmul(&self.weight_hh.t()?)?)?;
        let sig = |i: usize| candle_nn::ops::sigmoid(&gates.narrow(1, i * n, n)?);
        let (i, f, o) = (sig(0)?, sig(1)?, sig(3)?);
        let g = gates.narrow(1, 2 * n, n)?.tanh()?;
        let c = ((f * c)? + (i * g)?)?;
        let h = (o * c.tanh()?)?;
        Ok((h, c))
    }

    /// The input projection of `[N, d]` rows (both biases added; summed here, not once at
    /// load, so an optimizer step that updates them is seen).
    fn project_rows(&self, x: &Tensor) -> Result<Tensor> {
        x.matmul(&self.weight_ih.t()?)?
            .broadcast_add(&(&self.bias_ih + &self.bias_hh)?)
    }

    fn project(&self, x: &Tensor) -> Result<Tensor> {
        let (b, l, d) = x.dims3()?;
        self.project_rows(&x.reshape((b * l, d))?)?
            .reshape((b, l, 4 * self.hidden))
    }
}

#[derive(Debug, Clone)]
enum Block {
    Transformer(Vec<EncoderLayer>),
    Lstm(Lstm),
    Nonseq(Linear),
}

/// The temporal block, by `arch`.
#[derive(Debug, Clone)]
pub struct Temporal {
    block: Block,
}

/// What the full forward returns besides the outputs.
pub struct TemporalOutput {
    /// `[B, L, d]`.
    pub hidden: Tensor,
    /// Per Transformer layer, the head-averaged attention `[B, L, L]` (empty for other archs).
    pub attention: Vec<Tensor>,
}

/// Incremental state: KV cache, LSTM (h, c), or nothing. Cloning is cheap (tensors are shared),
/// which is how Algorithm 1 undoes an excluded step.
#[derive(Debug, Clone)]
pub enum TemporalState {
    Transformer {
        keys: Vec<Tensor>,
        values: Vec<Tensor>,
        len: usize,
    },
    Lstm {
        h: Tensor,
        c: Tensor,
    },
    Nonseq,
}

impl TemporalState {
    /// Positions already consumed (the position the next step takes).
    pub fn position(&self) -> Option<usize> {
        match self {
            TemporalState::Transformer { len, .. } => Some(*len),
            _ => None,
        }
    }
}

impl Temporal {
    pub fn new(cfg: &ModelConfig, vb: VarBuilder) -> Result<Temporal> {
        let block = match cfg.arch {
            Arch::Transformer => Block::Transformer(
                (0..cfg.n_layers)
                    .map(|l| EncoderLayer::new(cfg, vb.pp("layers").pp(l)))
                    .collect::<Result<_>>()?,
            ),
            Arch::Lstm => Block::Lstm(Lstm::new(cfg.d_model, vb.pp("lstm"))?),
            Arch::Nonseq => Block::Nonseq(Linear::new(cfg.d_model, cfg.d_model, vb.pp("fc"))?),
        };
        Ok(Temporal { block })
    }

    /// Whether the block sees other positions (and so takes a positional encoding).
    pub fn is_sequential(&self) -> bool {
        !matches!(self.block, Block::Nonseq(_))
    }

    /// Causal forward over `[B, L, d]`.
    pub fn forward(&self, x: &Tensor, dropout: &mut Option<Dropout<'_>>) -> Result<TemporalOutput> {
        let (b, l, d) = x.dims3()?;
        match &self.block {
            Block::Transformer(layers) => {
                let mask = causal_mask(l, x.device())?;
                let mut h = x.clone();
                let mut attention = Vec::with_capacity(layers.len());
                for layer in layers {
                    let (q, k, v) = layer.self_attn.qkv(&h)?;
                    let (a, w) = layer.self_attn.attend(&q, &k, &v, Some(&mask), dropout)?;
                    h = layer.finish(&h, &a, dropout)?;
                    attention.push(w);
                }
                Ok(TemporalOutput {
                    hidden: h,
                    attention,
                })
            }
            Block::Lstm(lstm) => {
                let xw = lstm.project(x)?;
                let mut h = Tensor::zeros((b, d), x.dtype(), x.device())?;
                let mut c = h.clone();
                let mut outs = Vec::with_capacity(l);
                for t in 0..l {
                    (h, c) = lstm.cell(&xw.narrow(1, t, 1)?.squeeze(1)?, &h, &c)?;
                    outs.push(h.clone());
                }
                Ok(TemporalOutput {
                    hidden: Tensor::stack(&outs, 1)?,
                    attention: Vec::new(),
                })
            }
            Block::Nonseq(fc) => Ok(TemporalOutput {
                hidden: fc.forward(x)?.relu()?,
                attention: Vec::new(),
            }),
        }
    }

    /// A fresh incremental state for a batch of `b`.
    pub fn start(&self, b: usize, x_like: &Tensor) -> Result<TemporalState> {
        Ok(match &self.block {
            Block::Transformer(layers) => TemporalState::Transformer {
                keys: Vec::with_capacity(layers.len()),
                values: Vec::with_capacity(layers.len()),
                len: 0,
            },
            Block::Lstm(lstm) => {
                let h = Tensor::zeros((b, lstm.hidden), x_like.dtype(), x_like.device())?;
                TemporalState::Lstm { c: h.clone(), h }
            }
            Block::Nonseq(_) => TemporalState::Nonseq,
        })
    }

    /// One position: `x_t` [B, d] to the output `[B, d]` and, for the Transformer, each layer's
    /// head-averaged attention row over the positions so far `[B, t+1]`.
    pub fn step(&self, x_t: &Tensor, state: &mut TemporalState) -> Result<(Tensor, Vec<Tensor>)> {
        match (&self.block, state) {
            (Block::Transformer(layers), TemporalState::Transformer { keys, values, len }) => {
                let mut h = x_t.unsqueeze(1)?;
                let mut rows = Vec::with_capacity(layers.len());
                for (i, layer) in layers.iter().enumerate() {
                    let (q, k, v) = layer.self_attn.qkv(&h)?;
                    let (k_all, v_all) = match (keys.get(i), values.get(i)) {
                        (Some(k0), Some(v0)) => {
                            (Tensor::cat(&[k0, &k], 2)?, Tensor::cat(&[v0, &v], 2)?)
                        }
                        _ => (k, v),
                    };
                    let (a, w) = layer
                        .self_attn
                        .attend(&q, &k_all, &v_all, None, &mut None)?;
                    h = layer.finish(&h, &a, &mut None)?;
                    rows.push(w.squeeze(1)?);
                    if i < keys.len() {
                        keys[i] = k_all;
                        values[i] = v_all;
                    } else {
                        keys.push(k_all);
                        values.push(v_all);
                    }
                }
                *len += 1;
                Ok((h.squeeze(1)?, rows))
            }
            (Block::Lstm(lstm), TemporalState::Lstm { h, c }) => {
                let xw = lstm.project_rows(x_t)?;
                let (h2, c2) = lstm.cell(&xw, h, c)?;
                *h = h2.clone();
                *c = c2;
                Ok((h2, Vec::new()))
            }
            (Block::Nonseq(fc), TemporalState::Nonseq) => {
                Ok((fc.forward(x_t)?.relu()?, Vec::new()))
            }
            _ => candle_core::bail!("temporal state does not belong to this block"),
        }
    }
}

/// Mean over the last dimension of |a - b|: the representation transition r of the policy.
pub fn mean_abs_diff(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    (a - b)?.abs()?.mean(D::Minus1)
}
