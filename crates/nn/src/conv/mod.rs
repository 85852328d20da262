//! Fast CPU 2-D convolution for gazeline's encoders: kernel 3x3, padding 1, any stride,
//! f32, NCHW, with a forward and a backward (input, weight and bias gradients) that plug
//! into candle's autograd.
//!
//! candle 0.11's own CPU `conv2d` is slow, above all its backward (a gaze-encoder step at
//! batch 1120 took ~11x PyTorch's CPU time). This module replaces it for the one shape
//! family the encoders use:
//!
//! * forward: per image, `im2col` into a thread-local buffer, then one GEMM
//!   `out[c_out, P] = W[c_out, 9*c_in] x col[9*c_in, P]` (P = output pixels) written straight
//!   into the NCHW output, bias pre-filled, optional ReLU fused in the same pass;
//! * backward (one fused pass per image, the `im2col` recomputed rather than stored):
//!   `dW += g x col^T`, `db += sum_P g`, and, when the input needs a gradient,
//!   `dcol = W^T x g` scattered back by `col2im` into `dx`. With the fused ReLU, `g` is the
//!   incoming gradient masked by `out > 0` (the op's own output), so no separate
//!   elementwise ReLU backward runs.
//!
//! Images are spread over rayon's pool (one GEMM per image, single-threaded GEMM inside, so
//! there is no oversubscription); with fewer images than threads the GEMM itself runs on
//! rayon instead. The GEMM is the pure-Rust `gemm` crate that candle-core already uses.
//!
//! The ops are a [`CustomOp2`] (no bias) / [`CustomOp3`] (bias) with `bwd`, so the result
//! takes part in `Tensor::backward` like any candle op. The backward is computed directly on
//! the CPU storages and is not itself differentiable (no second derivatives). Tensors that
//! are not on the CPU, or not f32, fall back to candle's own `conv2d`.
//!
//! Public API: [`conv2d_k3`], [`conv2d_k3_relu`] and the [`Conv2dK3`] layer (PyTorch names
//! `weight` [c_out, c_in, 3, 3] and `bias` [c_out]).
//!
//! Here: the public API, the geometry and the GEMM wrapper both passes share. `forward`: the
//! im2col + GEMM pass; `backward`: the input, weight and bias gradients; `op`: the candle
//! custom op and the fallback to candle's `conv2d`; `tests`: checks against candle and finite
//! differences.
//!
//! [`CustomOp2`]: candle_core::CustomOp2
//! [`CustomOp3`]: candle_core::CustomOp3

use candle_core::{bail, Module, Result, Shape, Tensor};

/// Defines `fn $name(..)` that runs its body compiled for AVX2+FMA where the CPU has them
/// (runtime detection, cached by std), and for the baseline target otherwise. Used for the
/// memory-bound loops around the GEMMs (im2col, col2im, ReLU, masks, sums).
macro_rules! multiversion {
    ($(#[$m:meta])* $vis:vis fn $name:ident($($a:ident : $t:ty),* $(,)?) $body:block) => {
        $(#[$m])*
        $vis fn $name($($a: $t),*) {
            #[inline(always)]
            fn body($($a: $t),*) $body
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx2,fma")]
                unsafe fn avx2($($a: $t),*) {
                    body($($a),*)
                }
                if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
                    // SAFETY: the CPU supports the features `avx2` was compiled for.
                    return unsafe { avx2($($a),*) };
                }
            }
            body($($a),*)
        }
    };
}

// After the macro: `multiversion!` is in scope only below its definition, children included.
mod backward;
mod forward;
mod op;
#[cfg(test)]
mod tests;

/// Geometry of one 3x3 / padding-1 convolution.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Geom {
    n: usize,
    c_in: usize,
    h: usize,
    w: usize,
    c_out: usize,
    stride: usize,
    h_out: usize,
    w_out: usize,
}

impl Geom {
    fn new(x: &Shape, w: &Shape, stride: usize) -> Result<Self> {
        let (n, c_in, h, wd) = x.dims4()?;
        let (c_out, c_in_w, kh, kw) = w.dims4()?;
        if kh != 3 || kw != 3 {
            bail!("conv2d_k3: kernel must be 3x3, got {kh}x{kw}")
        }
        if c_in != c_in_w {
            bail!("conv2d_k3: input has {c_in} channels, weight expects {c_in_w}")
        }
        if stride == 0 {
            bail!("conv2d_k3: stride must be >= 1")
        }
        if h == 0 || wd == 0 || c_in == 0 || c_out == 0 {
            bail!("conv2d_k3: empty image or channels: input {x:?}, weight {w:?}")
        }
        // (h + 2*pad - 3) / stride + 1 with pad = 1.
        let h_out = (h - 1) / stride + 1;
        let w_out = (wd - 1) / stride + 1;
        Ok(Self {
            n,
            c_in,
            h,
            w: wd,
            c_out,
            stride,
            h_out,
            w_out,
        })
    }
    /// Rows of the im2col matrix (9 * c_in).
    fn k(&self) -> usize {
        self.c_in * 9
    }
    /// Output pixels per image.
    fn p(&self) -> usize {
        self.h_out * self.w_out
    }
    fn in_img(&self) -> usize {
        self.c_in * self.h * self.w
    }
    fn out_img(&self) -> usize {
        self.c_out * self.p()
    }
    fn out_shape(&self) -> Shape {
        Shape::from((self.n, self.c_out, self.h_out, self.w_out))
    }
}

/// For kernel column `kx`, the output columns `[lo, hi)` whose input column
/// `ox * stride + kx - 1` lies inside the image; the others read the zero padding.
#[inline]
fn valid_cols(g: &Geom, kx: usize) -> (usize, usize) {
    let s = g.stride;
    let lo = if kx == 0 { 1usize.div_ceil(s) } else { 0 };
    // ox * s + kx - 1 <= w - 1  <=>  ox <= (w - kx) / s
    let hi = if g.w + 1 > kx {
        ((g.w - kx) / s + 1).min(g.w_out)
    } else {
        0
    };
    (lo.min(hi), hi)
}

/// Row-major / column-major strided f32 GEMM: dst = (read_dst ? dst : 0) + lhs x rhs.
/// Strides are in elements, `(row stride, column stride)` for each matrix.
#[allow(clippy::too_many_arguments)]
#[inline]
unsafe fn sgemm(
    m: usize,
    n: usize,
    k: usize,
    dst: *mut f32,
    (dst_rs, dst_cs): (usize, usize),
    read_dst: bool,
    lhs: *const f32,
    (lhs_rs, lhs_cs): (usize, usize),
    rhs: *const f32,
    (rhs_rs, rhs_cs): (usize, usize),
    par: gemm::Parallelism,
) {
    gemm::gemm(
        m,
        n,
        k,
        dst,
        dst_cs as isize,
        dst_rs as isize,
        read_dst,
        lhs,
        lhs_cs as isize,
        lhs_rs as isize,
        rhs,
        rhs_cs as isize,
        rhs_rs as isize,
        1.0f32,
        1.0f32,
        false,
        false,
        false,
        par,
    )
}

/// GEMM parallelism: images already run in parallel on rayon's pool; only when there are
/// fewer images than threads does the GEMM itself use the pool.
fn gemm_par(n_images: usize) -> gemm::Parallelism {
    let t = rayon::current_num_threads();
    if n_images < t && t > 1 {
        gemm::Parallelism::Rayon(t)
    } else {
        gemm::Parallelism::None
    }
}

/// 2-D convolution, kernel 3x3, padding 1, dilation 1, groups 1, the given stride.
/// `x`: [n, c_in, h, w]; `w`: [c_out, c_in, 3, 3]; `b`: [c_out]. Output
/// [n, c_out, (h-1)/stride+1, (w-1)/stride+1]. Differentiable in `x`, `w` and `b`.
pub fn conv2d_k3(x: &Tensor, w: &Tensor, b: Option<&Tensor>, stride: usize) -> Result<Tensor> {
    op::conv_impl(x, w, b, stride, false)
}

/// `relu(conv2d_k3(x, w, b, stride))` in one pass, forward and backward.
pub fn conv2d_k3_relu(x: &Tensor, w: &Tensor, b: Option<&Tensor>, stride: usize) -> Result<Tensor> {
    op::conv_impl(x, w, b, stride, true)
}

/// A 3x3 / padding-1 convolution layer with PyTorch's parameter names (`weight`
/// [c_out, c_in, 3, 3], `bias` [c_out]) and candle-nn's `conv2d` initialisation.
#[derive(Clone, Debug)]
pub struct Conv2dK3 {
    weight: Tensor,
    bias: Option<Tensor>,
    stride: usize,
}

impl Conv2dK3 {
    /// A layer with bias, its parameters taken from (or created in) `vb`.
    pub fn new(
        c_in: usize,
        c_out: usize,
        stride: usize,
        vb: candle_nn::VarBuilder,
    ) -> Result<Self> {
        let weight = vb.get_with_hints(
            (c_out, c_in, 3, 3),
            "weight",
            candle_nn::init::DEFAULT_KAIMING_NORMAL,
        )?;
        let bound = 1. / ((c_in * 9) as f64).sqrt();
        let bias = vb.get_with_hints(
            c_out,
            "bias",
            candle_nn::Init::Uniform {
                lo: -bound,
                up: bound,
            },
        )?;
        Ok(Self {
            weight,
            bias: Some(bias),
            stride,
        })
    }

    /// A layer without bias.
    pub fn new_no_bias(
        c_in: usize,
        c_out: usize,
        stride: usize,
        vb: candle_nn::VarBuilder,
    ) -> Result<Self> {
        let weight = vb.get_with_hints(
            (c_out, c_in, 3, 3),
            "weight",
            candle_nn::init::DEFAULT_KAIMING_NORMAL,
        )?;
        Ok(Self {
            weight,
            bias: None,
            stride,
        })
    }

    /// A layer from existing tensors.
    pub fn from_tensors(weight: Tensor, bias: Option<Tensor>, stride: usize) -> Result<Self> {
        let (_, _, kh, kw) = weight.dims4()?;
        if kh != 3 || kw != 3 {
            bail!(
                "Conv2dK3: weight must be [c_out, c_in, 3, 3], got {:?}",
                weight.shape()
            )
        }
        Ok(Self {
            weight,
            bias,
            stride,
        })
    }

    pub fn weight(&self) -> &Tensor {
        &self.weight
    }
    pub fn bias(&self) -> Option<&Tensor> {
        self.bias.as_ref()
    }
    pub fn stride(&self) -> usize {
        self.stride
    }

    /// `relu(self.forward(x))`, fused.
    pub fn forward_relu(&self, x: &Tensor) -> Result<Tensor> {
        conv2d_k3_relu(x, &self.weight, self.bias.as_ref(), self.stride)
    }
}

impl Module for Conv2dK3 {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        conv2d_k3(x, &self.weight, self.bias.as_ref(), self.stride)
    }
}
