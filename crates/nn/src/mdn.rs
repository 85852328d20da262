//! The gaze predictor's mixture density head: a bivariate Gaussian mixture over the gaze in
//! normalized image coordinates ([-1, 1], x right, y down).
//!
//! Raw layout per step (6K numbers, `docs/model.md`): `[0, K)` mixture logits, `[K, 3K)`
//! means as (x_0, y_0, x_1, y_1, ...), `[3K, 5K)` log standard deviations in the same order,
//! `[5K, 6K)` raw correlations (rho = tanh(raw)).

use candle_core::{Result, Tensor, D};

use super::config::GazeReadout;

/// 1 - rho^2 is kept above this so a saturated tanh does not give an infinite loss.
pub const MIN_ONE_MINUS_RHO2: f64 = 1e-6;

/// `log(sum(exp(x)))` over the last dimension, stable (the max is subtracted).
fn logsumexp_last(x: &Tensor) -> Result<Tensor> {
    let m = x.max_keepdim(D::Minus1)?.detach();
    let s = x.broadcast_sub(&m)?.exp()?.sum_keepdim(D::Minus1)?.log()?;
    (s + m)?.squeeze(D::Minus1)
}

/// Per-step log-likelihood of `target` [B, L, 2] under the mixture `raw` [B, L, 6K]: `[B, L]`.
pub fn log_likelihood(raw: &Tensor, target: &Tensor, k: usize) -> Result<Tensor> {
    let (b, l, _) = raw.dims3()?;
    let logits = raw.narrow(D::Minus1, 0, k)?;
    let mu = raw.narrow(D::Minus1, k, 2 * k)?.reshape((b, l, k, 2))?;
    let log_sigma = raw.narrow(D::Minus1, 3 * k, 2 * k)?.reshape((b, l, k, 2))?;
    let rho = raw.narrow(D::Minus1, 5 * k, k)?.tanh()?;

    let log_pi = logits.broadcast_sub(&logsumexp_last(&logits)?.unsqueeze(D::Minus1)?)?;
    // Standardized offsets per axis: [B, L, K, 2].
    let z = target
        .unsqueeze(2)?
        .broadcast_sub(&mu)?
        .div(&log_sigma.exp()?)?;
    let zx = z.narrow(D::Minus1, 0, 1)?.squeeze(D::Minus1)?;
    let zy = z.narrow(D::Minus1, 1, 1)?.squeeze(D::Minus1)?;
    let one_minus = (1.0 - rho.sqr()?)?.clamp(MIN_ONE_MINUS_RHO2, 1.0)?;
    let quad = ((zx.sqr()? + zy.sqr()?)? - ((zx * zy)? * rho)?.affine(2.0, 0.0)?)?;
    let log_norm = ((log_sigma.sum(D::Minus1)?.neg()? - (one_minus.log()? * 0.5)?)?
        - (2.0 * std::f64::consts::PI).ln())?;
    let log_n = (log_norm - quad.div(&one_minus.affine(2.0, 0.0)?)?)?;
    logsumexp_last(&(log_pi + log_n)?)
}

/// Mean negative log-likelihood over the steps where `mask` [B, L] is 1.
pub fn nll_loss(raw: &Tensor, target: &Tensor, mask: &Tensor, k: usize) -> Result<Tensor> {
    let ll = log_likelihood(raw, target, k)?;
    let n = mask.sum_all()?.to_scalar::<f32>()?.max(1.0) as f64;
    (ll * mask)?.sum_all()?.neg()? / n
}

/// One step's mixture, read out of 6K raw numbers.
#[derive(Debug, Clone, PartialEq)]
pub struct Mixture {
    /// Softmax of the logits.
    pub weights: Vec<f32>,
    /// `[x, y]` in normalized coordinates.
    pub means: Vec<[f32; 2]>,
    pub sigmas: Vec<[f32; 2]>,
    pub rho: Vec<f32>,
}

impl Mixture {
    pub fn from_raw(raw: &[f32], k: usize) -> Mixture {
        let logit = |i: usize| raw.get(i).copied().unwrap_or(0.0);
        let max = (0..k).map(logit).fold(f32::NEG_INFINITY, f32::max);
        let exps: Vec<f32> = (0..k).map(|i| (logit(i) - max).exp()).collect();
        let sum: f32 = exps.iter().sum();
        let at = |i: usize| raw.get(i).copied().unwrap_or(0.0);
        Mixture {
            weights: exps.iter().map(|e| e / sum).collect(),
            means: (0..k).map(|i| [at(k + 2 * i), at(k + 2 * i + 1)]).collect(),
            sigmas: (0..k)
                .map(|i| [at(3 * k + 2 * i).exp(), at(3 * k + 2 * i + 1).exp()])
                .collect(),
            rho: (0..k).map(|i| at(5 * k + i).tanh()).collect(),
        }
    }

    /// Mixture density at `p` (normalized coordinates).
    pub fn density(&self, p: [f32; 2]) -> f64 {
        let mut total = 0.0;
        for i in 0..self.weights.len() {
            let [sx, sy] = self.sigmas[i].map(|s| s as f64);
            let r = self.rho[i] as f64;
            let om = (1.0 - r * r).max(MIN_ONE_MINUS_RHO2);
            let zx = (p[0] - self.means[i][0]) as f64 / sx;
            let zy = (p[1] - self.means[i][1]) as f64 / sy;
            let q = zx * zx + zy * zy - 2.0 * r * zx * zy;
            let n = (-q / (2.0 * om)).exp() / (2.0 * std::f64::consts::PI * sx * sy * om.sqrt());
            total += self.weights[i] as f64 * n;
        }
        total
    }

    /// The predicted gaze point in normalized coordinates.
    pub fn readout(&self, how: GazeReadout) -> [f32; 2] {
        let best = match how {
            GazeReadout::MaxWeight => argmax(self.weights.iter().map(|&w| w as f64)),
            GazeReadout::Mode => argmax(self.means.iter().map(|&m| self.density(m))),
        };
        self.means.get(best).copied().unwrap_or([0.0, 0.0])
    }
}

/// First index of the largest value (ties go to the lower index, as `torch.argmax`).
pub fn argmax(values: impl Iterator<Item = f64>) -> usize {
    let mut best = (0, f64::NEG_INFINITY);
    for (i, v) in values.enumerate() {
        if v > best.1 {
            best = (i, v);
        }
    }
    best.0
}

/// Normalized model coordinates to pixels of a `width` x `height` frame.
pub fn norm_to_px(p: [f32; 2], width: u32, height: u32) -> [f32; 2] {
    [
        (p[0] + 1.0) * 0.5 * width as f32,
        (p[1] + 1.0) * 0.5 * height as f32,
    ]
}

/// Pixels to normalized model coordinates: u = 2 px / width - 1.
pub fn px_to_norm(p: [f32; 2], width: u32, height: u32) -> [f32; 2] {
    [
        2.0 * p[0] / width as f32 - 1.0,
        2.0 * p[1] / height as f32 - 1.0,
    ]
}
