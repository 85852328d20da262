//! The two image encoders of the paper's networks, on gazeline's fast convolution.
//!
//! - [`GlobalEncoder`] (`encoder.convs.{0..4}`): five 3x3 convs, ReLU after the first four, then
//!   a spatial softmax per channel giving one expected (x, y) per keypoint in [-1, 1].
//! - [`FovealEncoder`] (`fovea.convs.{i}`): 3x3 convs with ReLU, then global average pooling.
//!
//! Left and right eyes share the weights: callers stack both eyes along the batch axis.

use candle_core::{DType, Device, Result, Tensor, D};
use candle_nn::VarBuilder;
use serde::{Deserialize, Serialize};

use super::conv::Conv2dK3;
use super::softmax::softmax_last_dim;

/// Channel counts and strides of a conv stack (the `config.json` keys `conv_channels`,
/// `conv_strides`); input images have 3 channels.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ConvStackConfig {
    pub conv_channels: Vec<usize>,
    pub conv_strides: Vec<usize>,
}

impl ConvStackConfig {
    /// The gaze predictor's global encoder of `docs/model.md` (16 keypoints).
    pub fn global_default() -> Self {
        ConvStackConfig {
            conv_channels: vec![16, 32, 32, 32, 16],
            conv_strides: vec![2, 1, 2, 1, 1],
        }
    }

    fn layers(&self, vb: &VarBuilder) -> Result<Vec<Conv2dK3>> {
        if self.conv_channels.len() != self.conv_strides.len() || self.conv_channels.is_empty() {
            candle_core::bail!(
                "conv_channels ({}) and conv_strides ({}) must have the same, non-zero length",
                self.conv_channels.len(),
                self.conv_strides.len()
            );
        }
        let convs = vb.pp("convs");
        let mut c_in = 3;
        let mut out = Vec::with_capacity(self.conv_channels.len());
        for (i, (&c_out, &stride)) in self
            .conv_channels
            .iter()
            .zip(&self.conv_strides)
            .enumerate()
        {
            out.push(Conv2dK3::new(c_in, c_out, stride, convs.pp(i))?);
            c_in = c_out;
        }
        Ok(out)
    }
}

/// Five convs and a spatial softmax: `[B, 3, H, W]` images in [0, 1] to `[B, 2K]` keypoints
/// ordered `[x_0, y_0, x_1, y_1, ...]`.
#[derive(Debug, Clone)]
pub struct GlobalEncoder {
    convs: Vec<Conv2dK3>,
}

impl GlobalEncoder {
    /// `vb` points at the encoder (`vb.pp("encoder")` in the gaze predictor).
    pub fn new(cfg: &ConvStackConfig, vb: VarBuilder) -> Result<Self> {
        Ok(GlobalEncoder {
            convs: cfg.layers(&vb)?,
        })
    }

    pub fn keypoints(&self) -> usize {
        self.convs
            .last()
            .map(|c| c.weight().dim(0).unwrap_or(0))
            .unwrap_or(0)
    }

    pub fn forward(&self, images: &Tensor) -> Result<Tensor> {
        let mut x = images.clone();
        let last = self.convs.len() - 1;
        for (i, conv) in self.convs.iter().enumerate() {
            x = if i < last {
                conv.forward_relu(&x)?
            } else {
                candle_core::Module::forward(conv, &x)?
            };
        }
        spatial_softmax(&x)
    }
}

/// Expected position of each channel's softmax over the H*W positions (temperature 1), with
/// `x = linspace(-1, 1, W)` and `y = linspace(-1, 1, H)`: `[B, C, H, W]` to `[B, 2C]`.
pub fn spatial_softmax(features: &Tensor) -> Result<Tensor> {
    let (b, c, h, w) = features.dims4()?;
    let p = softmax_last_dim(&features.reshape((b, c, h * w))?)?;
    let coords = position_grid(h, w, features.device())?; // [H*W, 2]
                                                          // [B, C, HW] x [HW, 2] -> [B, C, 2], then interleave as x_0, y_0, x_1, y_1, ...
    p.broadcast_matmul(&coords)?.reshape((b, 2 * c))
}

fn linspace(n: usize) -> Vec<f32> {
    if n == 1 {
        return vec![0.0];
    }
    (0..n)
        .map(|i| -1.0 + 2.0 * i as f32 / (n - 1) as f32)
        .collect()
}

fn position_grid(h: usize, w: usize, device: &Device) -> Result<Tensor> {
    let (xs, ys) = (linspace(w), linspace(h));
    let mut grid = Vec::with_capacity(h * w * 2);
    for y in &ys {
        for x in &xs {
            grid.push(*x);
            grid.push(*y);
        }
    }
    Tensor::from_vec(grid, (h * w, 2), device)?.to_dtype(DType::F32)
}

/// Convs with ReLU and global average pooling: `[B, 3, 64, 64]` foveated crops to `[B, C]`.
#[derive(Debug, Clone)]
pub struct FovealEncoder {
    convs: Vec<Conv2dK3>,
}

impl FovealEncoder {
    /// `vb` points at the encoder (`vb.pp("fovea")` in the policy predictor).
    pub fn new(cfg: &ConvStackConfig, vb: VarBuilder) -> Result<Self> {
        Ok(FovealEncoder {
            convs: cfg.layers(&vb)?,
        })
    }

    pub fn forward(&self, crops: &Tensor) -> Result<Tensor> {
        let mut x = crops.clone();
        for conv in &self.convs {
            x = conv.forward_relu(&x)?;
        }
        x.mean(D::Minus1)?.mean(D::Minus1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_nn::{VarBuilder, VarMap};

    fn reference_global(enc: &GlobalEncoder, x: &Tensor) -> Result<Tensor> {
        // candle's own conv2d and softmax: an independent path to the same numbers.
        let mut x = x.clone();
        let last = enc.convs.len() - 1;
        for (i, c) in enc.convs.iter().enumerate() {
            x = x.conv2d(c.weight(), 1, c.stride(), 1, 1)?;
            if let Some(b) = c.bias() {
                x = x.broadcast_add(&b.reshape((1, b.dim(0)?, 1, 1))?)?;
            }
            if i < last {
                x = x.relu()?;
            }
        }
        let (b, ch, h, w) = x.dims4()?;
        let p = candle_nn::ops::softmax(&x.reshape((b, ch, h * w))?, D::Minus1)?;
        let xs = Tensor::new(linspace(w).as_slice(), x.device())?;
        let ys = Tensor::new(linspace(h).as_slice(), x.device())?;
        let p4 = p.reshape((b, ch, h, w))?;
        let ex = p4.sum(2)?.broadcast_mul(&xs)?.sum(D::Minus1)?; // [B, C]
        let ey = p4.sum(3)?.broadcast_mul(&ys)?.sum(D::Minus1)?;
        Tensor::stack(&[ex, ey], 2)?.reshape((b, 2 * ch))
    }

    #[test]
    fn global_encoder_matches_candle_reference_and_trains_every_parameter() -> Result<()> {
        let dev = Device::Cpu;
        let map = VarMap::new();
        let vb = VarBuilder::from_varmap(&map, DType::F32, &dev);
        let enc = GlobalEncoder::new(&ConvStackConfig::global_default(), vb.pp("encoder"))?;
        assert_eq!(enc.keypoints(), 16);
        let x = Tensor::rand(0f32, 1f32, (3, 3, 64, 64), &dev)?;
        let got = enc.forward(&x)?;
        assert_eq!(got.dims(), &[3, 32]);
        let want = reference_global(&enc, &x)?;
        let diff = (got.clone() - want)?.abs()?.max_all()?.to_scalar::<f32>()?;
        assert!(diff < 1e-4, "max diff {diff}");
        // Keypoints are expected positions: inside [-1, 1].
        let m = got.abs()?.max_all()?.to_scalar::<f32>()?;
        assert!(m <= 1.0 + 1e-6);
        // Names are PyTorch's and every parameter gets a non-zero gradient.
        let grads = (got.sqr()?.sum_all()?).backward()?;
        let vars = map.data().lock().unwrap();
        let mut names: Vec<&String> = vars.keys().collect();
        names.sort();
        assert_eq!(names.len(), 10);
        assert_eq!(names[0], "encoder.convs.0.bias");
        for (name, var) in vars.iter() {
            let g = grads.get(var.as_tensor()).expect("gradient present");
            let n = g.abs()?.sum_all()?.to_scalar::<f32>()?;
            assert!(n > 0.0 && n.is_finite(), "{name}: gradient {n}");
        }
        Ok(())
    }

    #[test]
    fn foveal_encoder_pools_to_one_value_per_channel() -> Result<()> {
        let dev = Device::Cpu;
        let map = VarMap::new();
        let vb = VarBuilder::from_varmap(&map, DType::F32, &dev);
        let cfg = ConvStackConfig {
            conv_channels: vec![16, 32, 32],
            conv_strides: vec![2, 2, 1],
        };
        let enc = FovealEncoder::new(&cfg, vb.pp("fovea"))?;
        let x = Tensor::rand(0f32, 1f32, (2, 3, 64, 64), &dev)?;
        let y = enc.forward(&x)?;
        assert_eq!(y.dims(), &[2, 32]);
        // ReLU then averaging: non-negative.
        assert!(y.min_all()?.to_scalar::<f32>()? >= 0.0);
        assert!(map
            .data()
            .lock()
            .unwrap()
            .contains_key("fovea.convs.2.weight"));
        Ok(())
    }
}
