//! A softmax over the last dimension that is both fast and differentiable.
//!
//! `candle_nn::ops::softmax_last_dim` is fast but has no backward (gradients stop there
//! silently); `candle_nn::ops::softmax` is differentiable but built from single-pass
//! primitives (max, sub, exp, sum, div and their backward ops), which made the spatial softmax
//! on the encoder's 1120 x 16 x 256 output ~20% of a training step. This one is a
//! [`CustomOp1`] with `bwd`: forward one pass per row over rayon's pool, backward
//! `dx = y * (g - sum(g * y))` per row, also parallel. f32, CPU; anything else falls back to
//! `candle_nn::ops::softmax`.

use candle_core::{bail, CpuStorage, CustomOp1, DType, Layout, Result, Shape, Storage, Tensor, D};
use rayon::prelude::*;

struct SoftmaxLastDim;

fn rows_of(l: &Layout) -> Result<usize> {
    let d = *l.dims().last().unwrap_or(&1);
    if d == 0 {
        bail!("softmax_last_dim: empty last dimension")
    }
    Ok(d)
}

fn f32_slice<'a>(s: &'a CpuStorage, l: &Layout) -> Result<&'a [f32]> {
    match (s, l.contiguous_offsets()) {
        (CpuStorage::F32(v), Some((a, b))) => Ok(&v[a..b]),
        _ => bail!("softmax_last_dim: expected a contiguous f32 tensor"),
    }
}

impl CustomOp1 for SoftmaxLastDim {
    fn name(&self) -> &'static str {
        "softmax_last_dim_bwd"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let d = rows_of(l)?;
        let x = f32_slice(s, l)?;
        let mut y = vec![0f32; x.len()];
        y.par_chunks_mut(d)
            .zip(x.par_chunks(d))
            .with_min_len(64)
            .for_each(|(y, x)| {
                let m = x.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                let mut sum = 0f32;
                for (y, &x) in y.iter_mut().zip(x) {
                    *y = (x - m).exp();
                    sum += *y;
                }
                let inv = 1.0 / sum;
                for y in y.iter_mut() {
                    *y *= inv;
                }
            });
        Ok((CpuStorage::F32(y), l.shape().clone()))
    }

    fn bwd(&self, _arg: &Tensor, res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        let grad = grad.contiguous()?;
        let dx = {
            let (rs, rl) = res.storage_and_layout();
            let (gs, gl) = grad.storage_and_layout();
            let (y, g) = match (&*rs, &*gs) {
                (Storage::Cpu(r), Storage::Cpu(g)) => (f32_slice(r, rl)?, f32_slice(g, gl)?),
                _ => bail!("softmax_last_dim: expected CPU tensors"),
            };
            let d = rows_of(rl)?;
            let mut dx = vec![0f32; y.len()];
            dx.par_chunks_mut(d)
                .zip(y.par_chunks(d).zip(g.par_chunks(d)))
                .with_min_len(64)
                .for_each(|(dx, (y, g))| {
                    let dot: f32 = y.iter().zip(g).map(|(a, b)| a * b).sum();
                    for ((dx, &y), &g) in dx.iter_mut().zip(y).zip(g) {
                        *dx = y * (g - dot);
                    }
                });
            dx
        };
        Ok(Some(Tensor::from_vec(dx, res.shape(), res.device())?))
    }
}

/// Softmax over the last dimension, differentiable (unlike `candle_nn::ops::softmax_last_dim`)
/// and parallel on the CPU.
pub fn softmax_last_dim(x: &Tensor) -> Result<Tensor> {
    if !super::device::cpu_kernels(x.device()) || x.dtype() != DType::F32 {
        return candle_nn::ops::softmax(x, D::Minus1);
    }
    x.contiguous()?
        .apply_op1_arc(std::sync::Arc::new(Box::new(SoftmaxLastDim)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;
    use candle_core::Var;

    #[test]
    fn matches_candle_softmax_values_and_gradient() {
        for &(rows, d) in &[(1usize, 1usize), (3, 7), (70, 256), (5, 1000)] {
            let x = Var::rand(-4f32, 4f32, (rows, d), &Device::Cpu).unwrap();
            let r = Tensor::rand(-1f32, 1f32, (rows, d), &Device::Cpu).unwrap();
            let ours = softmax_last_dim(&x).unwrap();
            let theirs = candle_nn::ops::softmax(&x, D::Minus1).unwrap();
            let diff = |a: &Tensor, b: &Tensor| {
                (a - b)
                    .unwrap()
                    .abs()
                    .unwrap()
                    .max_all()
                    .unwrap()
                    .to_scalar::<f32>()
                    .unwrap()
            };
            assert!(diff(&ours, &theirs) < 1e-6);
            let go = (&ours * &r).unwrap().sum_all().unwrap().backward().unwrap();
            let gt = (&theirs * &r)
                .unwrap()
                .sum_all()
                .unwrap()
                .backward()
                .unwrap();
            let (a, b) = (go.get(&x).unwrap(), gt.get(&x).unwrap());
            assert!(diff(a, b) < 1e-5, "rows={rows} d={d}");
            assert!(
                a.abs()
                    .unwrap()
                    .sum_all()
                    .unwrap()
                    .to_scalar::<f32>()
                    .unwrap()
                    > 0.0
                    || d == 1
            );
        }
    }

    #[test]
    fn non_contiguous_input_and_4d() {
        let x = Var::rand(-2f32, 2f32, (2, 3, 5, 4), &Device::Cpu).unwrap();
        let xt = x.transpose(2, 3).unwrap();
        let ours = softmax_last_dim(&xt).unwrap();
        let theirs = candle_nn::ops::softmax(&xt, D::Minus1).unwrap();
        let go = ours.sqr().unwrap().sum_all().unwrap().backward().unwrap();
        let gt = theirs.sqr().unwrap().sum_all().unwrap().backward().unwrap();
        let d = (go.get(&x).unwrap() - gt.get(&x).unwrap())
            .unwrap()
            .abs()
            .unwrap();
        assert!(d.max_all().unwrap().to_scalar::<f32>().unwrap() < 1e-5);
    }
}
