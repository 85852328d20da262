//! The gaze predictor (`net: "gaze"`): both eyes' 64x64 global images → conv encoder with
//! spatial-softmax keypoints → `embed` → positional encoding → `temporal` → `mdn` (a mixture of
//! bivariate Gaussians over the gaze). Names and layout are `docs/model.md`'s (PyTorch's).

use candle_core::{Module, Result, Tensor};
use candle_nn::VarBuilder;

use super::config::{ModelConfig, Net};
use super::encoder::GlobalEncoder;
use super::layers::{maybe_dropout, positional_encoding, Dropout, Linear, Mlp3};
use super::mdn;
use super::temporal::{Temporal, TemporalState};

#[derive(Debug, Clone)]
pub struct GazePredictor {
    cfg: ModelConfig,
    encoder: GlobalEncoder,
    embed: Linear,
    temporal: Temporal,
    mdn: Mlp3,
}

/// A full-sequence forward's outputs.
pub struct GazeOutput {
    /// Raw MDN parameters `[B, L, 6K]` (see [`mdn`] for the layout).
    pub mdn: Tensor,
    /// Per Transformer layer, head-averaged attention `[B, L, L]`.
    pub attention: Vec<Tensor>,
}

/// Incremental inference over one sequence batch: feed one step at a time. Cloning is cheap
/// (tensors are shared), which is how a closed loop undoes a step Algorithm 1 excludes.
#[derive(Debug, Clone)]
pub struct GazeStream {
    state: TemporalState,
    position: usize,
}

impl GazeStream {
    pub fn position(&self) -> usize {
        self.position
    }
}

impl GazePredictor {
    pub fn new(cfg: &ModelConfig, vb: VarBuilder) -> Result<GazePredictor> {
        if cfg.net != Net::Gaze {
            candle_core::bail!("config is for net {:?}, not gaze", cfg.net);
        }
        cfg.validate().map_err(candle_core::Error::msg)?;
        let encoder = GlobalEncoder::new(&cfg.conv_stack(), vb.pp("encoder"))?;
        let embed = Linear::new(4 * cfg.keypoints, cfg.d_model, vb.pp("embed"))?;
        let temporal = Temporal::new(cfg, vb.pp("temporal"))?;
        let mdn = Mlp3::new(
            cfg.d_model,
            cfg.mdn_hidden,
            6 * cfg.mdn_components,
            vb.pp("mdn"),
        )?;
        Ok(GazePredictor {
            cfg: cfg.clone(),
            encoder,
            embed,
            temporal,
            mdn,
        })
    }

    pub fn config(&self) -> &ModelConfig {
        &self.cfg
    }

    /// Keypoints of both eyes: `[B, L, 2, 3, S, S]` to `[B, L, 4K]` (left, then right).
    fn features(&self, images: &Tensor) -> Result<Tensor> {
        let dims = images.dims();
        let (b, l) = (dims[0], dims[1]);
        let s = self.cfg.image_size;
        let kp = self
            .encoder
            .forward(&images.reshape((b * l * 2, 3, s, s))?)?;
        kp.reshape((b, l, 4 * self.cfg.keypoints))
    }

    /// Causal forward over whole sequences. `images`: `[B, L, 2, 3, S, S]` in [0, 1];
    /// `pe_base`: W of the positional encoding; `dropout`: `Some` only in training.
    pub fn forward(
        &self,
        images: &Tensor,
        pe_base: f64,
        dropout: &mut Option<Dropout<'_>>,
    ) -> Result<GazeOutput> {
        let feats = self.features(images)?;
        let (_, l, _) = feats.dims3()?;
        let mut x = self.embed.forward(&feats)?;
        if self.temporal.is_sequential() {
            let positions: Vec<usize> = (0..l).collect();
            let pe = positional_encoding(&positions, self.cfg.d_model, pe_base, x.device())?;
            x = x.broadcast_add(&pe)?;
        }
        let x = maybe_dropout(&x, dropout)?;
        let out = self.temporal.forward(&x, dropout)?;
        Ok(GazeOutput {
            mdn: self.mdn.forward(&out.hidden)?,
            attention: out.attention,
        })
    }

    /// Mixture NLL of `target` [B, L, 2] (normalized) over steps where `mask` [B, L] is 1.
    pub fn loss(&self, out: &GazeOutput, target: &Tensor, mask: &Tensor) -> Result<Tensor> {
        mdn::nll_loss(&out.mdn, target, mask, self.cfg.mdn_components)
    }

    pub fn start(&self, batch: usize, like: &Tensor) -> Result<GazeStream> {
        Ok(GazeStream {
            state: self.temporal.start(batch, like)?,
            position: 0,
        })
    }

    /// One step of incremental inference: `images_t` [B, 2, 3, S, S] to the raw MDN
    /// parameters `[B, 6K]` and each layer's attention row over the steps so far.
    pub fn step(
        &self,
        images_t: &Tensor,
        stream: &mut GazeStream,
    ) -> Result<(Tensor, Vec<Tensor>)> {
        let s = self.cfg.image_size;
        let b = images_t.dim(0)?;
        let feats = self
            .encoder
            .forward(&images_t.reshape((b * 2, 3, s, s))?)?
            .reshape((b, 4 * self.cfg.keypoints))?;
        let mut x = self.embed.forward(&feats)?;
        if self.temporal.is_sequential() {
            let pe = positional_encoding(
                &[stream.position],
                self.cfg.d_model,
                self.cfg.pe_base,
                x.device(),
            )?;
            x = x.broadcast_add(&pe)?;
        }
        let (h, rows) = self.temporal.step(&x, &mut stream.state)?;
        stream.position += 1;
        Ok((self.mdn.forward(&h)?, rows))
    }
}
