//! The candle glue: the custom op that runs the forward and backward on CPU storages and
//! hands candle's autograd the gradients, and the dispatch that sends other devices and
//! dtypes to candle's own `conv2d`. Its own file because it is the only part that knows candle's
//! op traits; the kernels see plain slices.

use candle_core::{
    bail, CpuStorage, CustomOp2, CustomOp3, DType, Layout, Result, Shape, Storage, Tensor,
};

use super::backward::conv_backward;
use super::forward::conv_forward;
use super::Geom;

/// The contiguous f32 CPU data of a storage.
fn cpu_f32<'a>(s: &'a CpuStorage, l: &Layout, what: &str) -> Result<&'a [f32]> {
    let v = match s {
        CpuStorage::F32(v) => v.as_slice(),
        _ => bail!("conv2d_k3: {what} must be f32"),
    };
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&v[a..b]),
        None => bail!("conv2d_k3: {what} must be contiguous"),
    }
}

fn tensor_f32<'a>(s: &'a Storage, l: &Layout, what: &str) -> Result<&'a [f32]> {
    match s {
        Storage::Cpu(c) => cpu_f32(c, l, what),
        _ => bail!("conv2d_k3: {what} must be on the CPU"),
    }
}

/// The candle op. `CustomOp2` on (x, w) without bias, `CustomOp3` on (x, w, b) with bias.
#[derive(Clone, Copy, Debug)]
struct Conv2dK3Op {
    stride: usize,
    relu: bool,
}

impl Conv2dK3Op {
    fn fwd(
        &self,
        xs: &CpuStorage,
        xl: &Layout,
        ws: &CpuStorage,
        wl: &Layout,
        b: Option<(&CpuStorage, &Layout)>,
    ) -> Result<(CpuStorage, Shape)> {
        let g = Geom::new(xl.shape(), wl.shape(), self.stride)?;
        let x = cpu_f32(xs, xl, "input")?;
        let w = cpu_f32(ws, wl, "weight")?;
        let b = match b {
            Some((bs, bl)) => {
                if bl.shape().dims() != [g.c_out] {
                    bail!(
                        "conv2d_k3: bias shape {:?}, expected [{}]",
                        bl.shape(),
                        g.c_out
                    )
                }
                Some(cpu_f32(bs, bl, "bias")?)
            }
            None => None,
        };
        let out = conv_forward(&g, x, w, b, self.relu);
        Ok((CpuStorage::F32(out), g.out_shape()))
    }

    /// Gradients for (x, w, b) given the op's output `res` and its gradient `grad`.
    fn grads(
        &self,
        x: &Tensor,
        w: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Tensor, Tensor)> {
        let g = Geom::new(x.shape(), w.shape(), self.stride)?;
        let grad = grad.contiguous()?;
        let need_dx = x.track_op();
        let (dx, dw, db) = {
            let (xs, xl) = x.storage_and_layout();
            let (ws, wl) = w.storage_and_layout();
            let (rs, rl) = res.storage_and_layout();
            let (gs, gl) = grad.storage_and_layout();
            let xv = tensor_f32(&xs, xl, "input")?;
            let wv = tensor_f32(&ws, wl, "weight")?;
            let rv = tensor_f32(&rs, rl, "output")?;
            let gv = tensor_f32(&gs, gl, "output gradient")?;
            conv_backward(&g, xv, wv, rv, gv, self.relu, need_dx)
        };
        let dev = x.device();
        let dx = match dx {
            Some(dx) => Some(Tensor::from_vec(dx, x.shape(), dev)?),
            None => None,
        };
        let dw = Tensor::from_vec(dw, w.shape(), dev)?;
        let db = Tensor::from_vec(db, g.c_out, dev)?;
        Ok((dx, dw, db))
    }
}

impl CustomOp2 for Conv2dK3Op {
    fn name(&self) -> &'static str {
        if self.relu {
            "conv2d_k3_relu"
        } else {
            "conv2d_k3"
        }
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        self.fwd(s1, l1, s2, l2, None)
    }
    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let (dx, dw, _db) = self.grads(x, w, res, grad)?;
        Ok((dx, Some(dw)))
    }
}

impl CustomOp3 for Conv2dK3Op {
    fn name(&self) -> &'static str {
        if self.relu {
            "conv2d_k3_bias_relu"
        } else {
            "conv2d_k3_bias"
        }
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        self.fwd(s1, l1, s2, l2, Some((s3, l3)))
    }
    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _b: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (dx, dw, db) = self.grads(x, w, res, grad)?;
        Ok((dx, Some(dw), Some(db)))
    }
}

pub(super) fn conv_impl(
    x: &Tensor,
    w: &Tensor,
    b: Option<&Tensor>,
    stride: usize,
    relu: bool,
) -> Result<Tensor> {
    let fast = crate::device::cpu_kernels(x.device())
        && x.dtype() == DType::F32
        && w.dtype() == DType::F32
        && b.is_none_or(|b| b.dtype() == DType::F32);
    if !fast {
        // Other devices / dtypes: candle's own convolution.
        let mut y = x.conv2d(w, 1, stride, 1, 1)?;
        if let Some(b) = b {
            y = y.broadcast_add(&b.reshape((1, (), 1, 1))?)?;
        }
        return if relu { y.relu() } else { Ok(y) };
    }
    // Validate shapes early for a clear error.
    Geom::new(x.shape(), w.shape(), stride)?;
    let x = x.contiguous()?;
    let w = w.contiguous()?;
    let op = Conv2dK3Op { stride, relu };
    match b {
        Some(b) => x.apply_op3_arc(&w, &b.contiguous()?, std::sync::Arc::new(Box::new(op))),
        None => x.apply_op2_arc(&w, std::sync::Arc::new(Box::new(op))),
    }
}
