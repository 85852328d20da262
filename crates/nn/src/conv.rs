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

use candle_core::{
    bail, CpuStorage, CustomOp2, CustomOp3, DType, Layout, Module, Result, Shape, Storage, Tensor,
};
use rayon::prelude::*;

/// The batch is cut into at most this many chunks for the weight-gradient sums.
const DW_CHUNKS: usize = 16;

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

/// Defines `fn $name(..)` that runs its body compiled for AVX2+FMA where the CPU has them
/// (runtime detection, cached by std), and for the baseline target otherwise. Used for the
/// memory-bound loops around the GEMMs (im2col, col2im, ReLU, masks, sums).
macro_rules! multiversion {
    ($(#[$m:meta])* fn $name:ident($($a:ident : $t:ty),* $(,)?) $body:block) => {
        $(#[$m])*
        fn $name($($a: $t),*) {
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

multiversion! {
    /// col[(ci*9 + ky*3 + kx) * P + oy*w_out + ox] = x[ci, oy*s + ky - 1, ox*s + kx - 1]
    /// (0 outside the image).
    fn im2col(g: &Geom, x: &[f32], col: &mut [f32]) {
        let (h, w, wo, s, p) = (g.h, g.w, g.w_out, g.stride, g.p());
        let cols: [(usize, usize); 3] = [valid_cols(g, 0), valid_cols(g, 1), valid_cols(g, 2)];
        for ci in 0..g.c_in {
            let xc = &x[ci * h * w..(ci + 1) * h * w];
            for ky in 0..3 {
                let base = (ci * 9 + ky * 3) * p;
                let (r0, rest) = col[base..base + 3 * p].split_at_mut(p);
                let (r1, r2) = rest.split_at_mut(p);
                for oy in 0..g.h_out {
                    let d0 = &mut r0[oy * wo..(oy + 1) * wo];
                    let d1 = &mut r1[oy * wo..(oy + 1) * wo];
                    let d2 = &mut r2[oy * wo..(oy + 1) * wo];
                    let iy = oy * s + ky;
                    if iy == 0 || iy > h {
                        d0.fill(0.0);
                        d1.fill(0.0);
                        d2.fill(0.0);
                        continue;
                    }
                    let src = &xc[(iy - 1) * w..iy * w];
                    match s {
                        1 => {
                            // ix = ox + kx - 1: three shifted copies of the row.
                            d0[0] = 0.0;
                            d0[1..].copy_from_slice(&src[..w - 1]);
                            d1.copy_from_slice(src);
                            d2[..w - 1].copy_from_slice(&src[1..]);
                            d2[w - 1] = 0.0;
                        }
                        2 => {
                            // kx = 1 reads the even columns, kx = 2 the odd ones, kx = 0 the
                            // odd ones shifted by one output column.
                            for (ox, pr) in src.chunks_exact(2).enumerate() {
                                d1[ox] = pr[0];
                                d2[ox] = pr[1];
                            }
                            if w % 2 == 1 {
                                d1[wo - 1] = src[w - 1];
                                d2[wo - 1] = 0.0;
                            }
                            d0[0] = 0.0;
                            d0[1..].copy_from_slice(&d2[..wo - 1]);
                        }
                        _ => {
                            for (kx, (d, &(lo, hi))) in
                                [d0, d1, d2].into_iter().zip(cols.iter()).enumerate()
                            {
                                d[..lo].fill(0.0);
                                d[hi..].fill(0.0);
                                for (ox, v) in d[lo..hi].iter_mut().enumerate() {
                                    *v = src[(ox + lo) * s + kx - 1];
                                }
                            }
                        }
                    }
                }
            }
        }
    }
}

multiversion! {
    /// The adjoint of [`im2col`]: dx[ci, iy, ix] += dcol[...] over every window position.
    /// `dx` must be zeroed by the caller.
    fn col2im(g: &Geom, dcol: &[f32], dx: &mut [f32]) {
        let (h, w, wo, s, p) = (g.h, g.w, g.w_out, g.stride, g.p());
        let cols: [(usize, usize); 3] = [valid_cols(g, 0), valid_cols(g, 1), valid_cols(g, 2)];
        for ci in 0..g.c_in {
            let xc = &mut dx[ci * h * w..(ci + 1) * h * w];
            for ky in 0..3 {
                let base = (ci * 9 + ky * 3) * p;
                let rows = &dcol[base..base + 3 * p];
                let (r0, r1, r2) = (&rows[..p], &rows[p..2 * p], &rows[2 * p..]);
                for oy in 0..g.h_out {
                    let iy = oy * s + ky;
                    if iy == 0 || iy > h {
                        continue;
                    }
                    let d0 = &r0[oy * wo..(oy + 1) * wo];
                    let d1 = &r1[oy * wo..(oy + 1) * wo];
                    let d2 = &r2[oy * wo..(oy + 1) * wo];
                    let dst = &mut xc[(iy - 1) * w..iy * w];
                    match s {
                        1 => {
                            for (o, v) in dst[..w - 1].iter_mut().zip(&d0[1..]) {
                                *o += *v;
                            }
                            for (o, v) in dst.iter_mut().zip(d1) {
                                *o += *v;
                            }
                            for (o, v) in dst[1..].iter_mut().zip(&d2[..w - 1]) {
                                *o += *v;
                            }
                        }
                        2 => {
                            for ((pr, a), b) in dst.chunks_exact_mut(2).zip(d1).zip(d2) {
                                pr[0] += *a;
                                pr[1] += *b;
                            }
                            if w % 2 == 1 {
                                dst[w - 1] += d1[wo - 1];
                            }
                            for (ox, v) in d0.iter().enumerate().skip(1) {
                                dst[2 * ox - 1] += *v;
                            }
                        }
                        _ => {
                            for (kx, (d, &(lo, hi))) in [d0, d1, d2].into_iter().zip(cols.iter()).enumerate() {
                                for (ox, v) in d[lo..hi].iter().enumerate() {
                                    dst[(ox + lo) * s + kx - 1] += *v;
                                }
                            }
                        }
                    }
                }
            }
        }
    }
}

multiversion! {
    /// v = max(v, 0), NaN kept.
    fn relu_inplace(v: &mut [f32]) {
        for x in v.iter_mut() {
            *x = if *x < 0.0 { 0.0 } else { *x };
        }
    }
}

multiversion! {
    /// m = g where the ReLU output r is positive, else 0.
    fn relu_mask(m: &mut [f32], g: &[f32], r: &[f32]) {
        for ((m, &g), &r) in m.iter_mut().zip(g).zip(r) {
            *m = if r > 0.0 { g } else { 0.0 };
        }
    }
}

multiversion! {
    /// acc[c] += sum of row c of `v` (rows of length `p`), with 16 partial sums a row.
    fn add_row_sums(acc: &mut [f32], v: &[f32], p: usize) {
        for (a, row) in acc.iter_mut().zip(v.chunks_exact(p)) {
            let mut part = [0f32; 16];
            let mut it = row.chunks_exact(16);
            for c in &mut it {
                for (s, x) in part.iter_mut().zip(c) {
                    *s += *x;
                }
            }
            let mut t: f32 = it.remainder().iter().sum();
            t += part.iter().sum::<f32>();
            *a += t;
        }
    }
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

/// One image forward: `out` ([c_out, P]) = W x im2col(x) + b, optionally ReLU'd.
#[allow(clippy::too_many_arguments)]
fn fwd_image(
    g: &Geom,
    x: &[f32],
    w: &[f32],
    b: Option<&[f32]>,
    relu: bool,
    col: &mut [f32],
    out: &mut [f32],
    par: gemm::Parallelism,
) {
    let (p, k) = (g.p(), g.k());
    im2col(g, x, col);
    if let Some(b) = b {
        for (o, &bv) in out.chunks_exact_mut(p).zip(b) {
            o.fill(bv);
        }
    }
    // out[co, q] (+)= sum_k w[co, k] * col[k, q]
    unsafe {
        sgemm(
            g.c_out,
            p,
            k,
            out.as_mut_ptr(),
            (p, 1),
            b.is_some(),
            w.as_ptr(),
            (k, 1),
            col.as_ptr(),
            (p, 1),
            par,
        )
    }
    if relu {
        relu_inplace(out);
    }
}

fn conv_forward(g: &Geom, x: &[f32], w: &[f32], b: Option<&[f32]>, relu: bool) -> Vec<f32> {
    let mut out = vec![0f32; g.n * g.out_img()];
    let par = gemm_par(g.n);
    let col_len = g.k() * g.p();
    out.par_chunks_mut(g.out_img())
        .zip(x.par_chunks(g.in_img()))
        .with_min_len(1)
        .for_each_init(
            || vec![0f32; col_len],
            |col, (o, xi)| fwd_image(g, xi, w, b, relu, col, o, par),
        );
    out
}

/// Per-worker scratch and partial sums for the backward pass.
struct BwdAcc {
    dw: Vec<f32>,
    db: Vec<f32>,
    col: Vec<f32>,
    dcol: Vec<f32>,
    gmask: Vec<f32>,
}

/// Backward of `out = act(conv(x, w) + b)`. `res` is the op's output (needed for the ReLU
/// mask). Returns (dx if `need_dx`, dw, db).
#[allow(clippy::too_many_arguments)]
fn conv_backward(
    g: &Geom,
    x: &[f32],
    w: &[f32],
    res: &[f32],
    grad: &[f32],
    relu: bool,
    need_dx: bool,
) -> (Option<Vec<f32>>, Vec<f32>, Vec<f32>) {
    let (p, k, c_out) = (g.p(), g.k(), g.c_out);
    let par = gemm_par(g.n);
    let mut dx = if need_dx {
        vec![0f32; g.n * g.in_img()]
    } else {
        Vec::new()
    };
    let new_acc = || BwdAcc {
        dw: vec![0f32; c_out * k],
        db: vec![0f32; c_out],
        col: vec![0f32; k * p],
        dcol: if need_dx {
            vec![0f32; k * p]
        } else {
            Vec::new()
        },
        gmask: if relu {
            vec![0f32; c_out * p]
        } else {
            Vec::new()
        },
    };
    let step = |mut acc: BwdAcc, i: usize, dxi: Option<&mut [f32]>| -> BwdAcc {
        let xi = &x[i * g.in_img()..(i + 1) * g.in_img()];
        let gi_raw = &grad[i * g.out_img()..(i + 1) * g.out_img()];
        let gi: &[f32] = if relu {
            let ri = &res[i * g.out_img()..(i + 1) * g.out_img()];
            relu_mask(&mut acc.gmask, gi_raw, ri);
            &acc.gmask
        } else {
            gi_raw
        };
        add_row_sums(&mut acc.db, gi, p);
        im2col(g, xi, &mut acc.col);
        unsafe {
            // dw[co, kk] += sum_q g[co, q] * col[kk, q]
            sgemm(
                c_out,
                k,
                p,
                acc.dw.as_mut_ptr(),
                (k, 1),
                true,
                gi.as_ptr(),
                (p, 1),
                acc.col.as_ptr(),
                (1, p),
                par,
            );
        }
        if let Some(dxi) = dxi {
            unsafe {
                // dcol[kk, q] = sum_co w[co, kk] * g[co, q]
                sgemm(
                    k,
                    p,
                    c_out,
                    acc.dcol.as_mut_ptr(),
                    (p, 1),
                    false,
                    w.as_ptr(),
                    (1, k),
                    gi.as_ptr(),
                    (p, 1),
                    par,
                );
            }
            // Write before any read: `dx` comes from a zeroed allocation whose pages are not
            // yet mapped; a read-modify-write first touch would fault twice (zero page, then
            // copy-on-write with a TLB shootdown).
            dxi.fill(0.0);
            col2im(g, &acc.dcol, dxi);
        }
        acc
    };
    let reduce = |mut a: BwdAcc, b: BwdAcc| {
        a.dw.iter_mut().zip(&b.dw).for_each(|(x, y)| *x += y);
        a.db.iter_mut().zip(&b.db).for_each(|(x, y)| *x += y);
        a
    };
    // Fixed chunks reduced in chunk order: the float sums of dW and db do not depend on how
    // rayon schedules the work, so training is bit-reproducible (a fold/reduce_with is not).
    let chunk = g.n.div_ceil(DW_CHUNKS).max(1);
    let accs: Vec<BwdAcc> = if need_dx {
        dx.par_chunks_mut(g.in_img() * chunk)
            .enumerate()
            .map(|(c, dxc)| {
                let mut acc = new_acc();
                for (j, dxi) in dxc.chunks_mut(g.in_img()).enumerate() {
                    acc = step(acc, c * chunk + j, Some(dxi));
                }
                acc
            })
            .collect()
    } else {
        (0..g.n.div_ceil(chunk))
            .into_par_iter()
            .map(|c| {
                let mut acc = new_acc();
                for i in c * chunk..((c + 1) * chunk).min(g.n) {
                    acc = step(acc, i, None);
                }
                acc
            })
            .collect()
    };
    let acc = accs.into_iter().reduce(reduce);
    let (dw, db) = match acc {
        Some(a) => (a.dw, a.db),
        None => (vec![0f32; c_out * k], vec![0f32; c_out]),
    };
    (need_dx.then_some(dx), dw, db)
}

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

fn conv_impl(
    x: &Tensor,
    w: &Tensor,
    b: Option<&Tensor>,
    stride: usize,
    relu: bool,
) -> Result<Tensor> {
    let fast = super::device::cpu_kernels(x.device())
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

/// 2-D convolution, kernel 3x3, padding 1, dilation 1, groups 1, the given stride.
/// `x`: [n, c_in, h, w]; `w`: [c_out, c_in, 3, 3]; `b`: [c_out]. Output
/// [n, c_out, (h-1)/stride+1, (w-1)/stride+1]. Differentiable in `x`, `w` and `b`.
pub fn conv2d_k3(x: &Tensor, w: &Tensor, b: Option<&Tensor>, stride: usize) -> Result<Tensor> {
    conv_impl(x, w, b, stride, false)
}

/// `relu(conv2d_k3(x, w, b, stride))` in one pass, forward and backward.
pub fn conv2d_k3_relu(x: &Tensor, w: &Tensor, b: Option<&Tensor>, stride: usize) -> Result<Tensor> {
    conv_impl(x, w, b, stride, true)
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

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;
    use candle_core::{Var, D};

    const TOL: f32 = 1e-4;

    /// Deterministic pseudo-random values in [-1, 1).
    fn rand_vec(len: usize, seed: u64) -> Vec<f32> {
        let mut s = seed.wrapping_mul(0x9E3779B97F4A7C15).wrapping_add(1);
        (0..len)
            .map(|_| {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                ((s >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
            })
            .collect()
    }

    fn rand_t(shape: &[usize], seed: u64) -> Tensor {
        let len = shape.iter().product();
        Tensor::from_vec(rand_vec(len, seed), shape, &Device::Cpu).unwrap()
    }

    fn max_rel_diff(a: &Tensor, b: &Tensor) -> f32 {
        assert_eq!(a.dims(), b.dims());
        let a = a.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let b = b.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        a.iter()
            .zip(&b)
            .map(|(x, y)| (x - y).abs() / y.abs().max(1.0))
            .fold(0.0, f32::max)
    }

    /// Reference: candle's own conv2d (+ bias, + relu).
    fn reference(x: &Tensor, w: &Tensor, b: Option<&Tensor>, stride: usize, relu: bool) -> Tensor {
        let mut y = x.conv2d(w, 1, stride, 1, 1).unwrap();
        if let Some(b) = b {
            y = y.broadcast_add(&b.reshape((1, (), 1, 1)).unwrap()).unwrap();
        }
        if relu {
            y.relu().unwrap()
        } else {
            y
        }
    }

    /// A second reference from differentiable candle primitives (pad, index_select, matmul):
    /// candle 0.11.1's conv2d backward fails on non-square inputs whose height and width
    /// need different output paddings at stride > 1 (it derives the padding of both axes
    /// from the height), so this one covers those cases too.
    fn reference_prims(
        x: &Tensor,
        w: &Tensor,
        b: Option<&Tensor>,
        stride: usize,
        relu: bool,
    ) -> Tensor {
        let (n, c_in, h, wd) = x.dims4().unwrap();
        let c_out = w.dim(0).unwrap();
        let (ho, wo) = ((h - 1) / stride + 1, (wd - 1) / stride + 1);
        let xp = x
            .pad_with_zeros(2, 1, 1)
            .unwrap()
            .pad_with_zeros(3, 1, 1)
            .unwrap();
        let idx = |k: usize, len: usize| {
            let v: Vec<u32> = (0..len).map(|o| (o * stride + k) as u32).collect();
            Tensor::new(v, &Device::Cpu).unwrap()
        };
        let mut patches = vec![];
        for ky in 0..3 {
            for kx in 0..3 {
                let p = xp
                    .index_select(&idx(ky, ho), 2)
                    .unwrap()
                    .index_select(&idx(kx, wo), 3)
                    .unwrap();
                patches.push(p);
            }
        }
        // [n, c_in, 9, ho, wo] -> [n, c_in*9, ho*wo]
        let col = Tensor::stack(&patches, 2)
            .unwrap()
            .reshape((n, c_in * 9, ho * wo))
            .unwrap();
        let wm = w.reshape((c_out, c_in * 9)).unwrap();
        let mut y = wm
            .broadcast_matmul(&col)
            .unwrap()
            .reshape((n, c_out, ho, wo))
            .unwrap();
        if let Some(b) = b {
            y = y.broadcast_add(&b.reshape((1, (), 1, 1)).unwrap()).unwrap();
        }
        if relu {
            y.relu().unwrap()
        } else {
            y
        }
    }

    /// candle's conv2d backward shape bug (see `reference_prims`).
    fn candle_bwd_breaks(h: usize, w: usize, stride: usize) -> bool {
        let pad = |d: usize| d - ((((d - 1) / stride + 1) - 1) * stride + 1);
        pad(h) != pad(w)
    }

    /// A scalar loss with a non-uniform gradient: sum(y * r) for a fixed random r.
    fn loss(y: &Tensor, r: &Tensor) -> Tensor {
        (y * r).unwrap().sum_all().unwrap()
    }

    #[allow(clippy::too_many_arguments)]
    fn check_case(
        n: usize,
        c_in: usize,
        c_out: usize,
        h: usize,
        w: usize,
        stride: usize,
        bias: bool,
        relu: bool,
    ) {
        let seed = (n * 1000 + c_in * 100 + c_out * 10 + h + w * 7 + stride) as u64;
        let x = Var::from_tensor(&rand_t(&[n, c_in, h, w], seed)).unwrap();
        let wt = Var::from_tensor(&rand_t(&[c_out, c_in, 3, 3], seed + 1)).unwrap();
        let b = Var::from_tensor(&rand_t(&[c_out], seed + 2)).unwrap();
        let bias_t = bias.then(|| b.as_tensor());
        let ours = if relu {
            conv2d_k3_relu(&x, &wt, bias_t, stride).unwrap()
        } else {
            conv2d_k3(&x, &wt, bias_t, stride).unwrap()
        };
        let ctx = format!(
            "n={n} c_in={c_in} c_out={c_out} {h}x{w} stride={stride} bias={bias} relu={relu}"
        );
        let r = rand_t(ours.dims(), seed + 3);
        let g_ours = loss(&ours, &r).backward().unwrap();
        let mut vars: Vec<(&str, &Var)> = vec![("input", &x), ("weight", &wt)];
        if bias {
            vars.push(("bias", &b));
        }
        for (which, theirs) in [
            ("candle conv2d", reference(&x, &wt, bias_t, stride, relu)),
            (
                "candle primitives",
                reference_prims(&x, &wt, bias_t, stride, relu),
            ),
        ] {
            assert_eq!(ours.dims(), theirs.dims(), "{ctx}");
            let d = max_rel_diff(&ours, &theirs);
            assert!(d <= TOL, "forward differs from {which} by {d} ({ctx})");
            let g_theirs = match loss(&theirs, &r).backward() {
                Ok(g) => g,
                Err(e) => {
                    assert!(
                        which == "candle conv2d" && candle_bwd_breaks(h, w, stride),
                        "{which} backward failed: {e} ({ctx})"
                    );
                    continue;
                }
            };
            for &(name, v) in &vars {
                let a = g_ours
                    .get(v)
                    .unwrap_or_else(|| panic!("no {name} grad ({ctx})"));
                let e = g_theirs.get(v).unwrap();
                let d = max_rel_diff(a, e);
                assert!(
                    d <= TOL,
                    "{name} gradient differs from {which} by {d} ({ctx})"
                );
            }
        }
    }

    #[test]
    fn matches_candle_conv2d_values_and_grads() {
        for &stride in &[1, 2, 3] {
            for &(c_in, c_out) in &[(1, 1), (3, 16), (16, 32), (32, 32), (32, 16), (3, 1)] {
                for &n in &[1, 3] {
                    for &(h, w) in &[(7, 9), (13, 13), (8, 8), (1, 5), (5, 1), (2, 3), (4, 6)] {
                        check_case(n, c_in, c_out, h, w, stride, true, false);
                    }
                }
            }
        }
    }

    #[test]
    fn matches_candle_with_relu_and_without_bias() {
        for &stride in &[1, 2] {
            for &(c_in, c_out) in &[(1, 3), (3, 16), (16, 32)] {
                for &n in &[1, 3] {
                    for &(h, w) in &[(7, 9), (13, 13), (16, 15)] {
                        check_case(n, c_in, c_out, h, w, stride, true, true);
                        check_case(n, c_in, c_out, h, w, stride, false, true);
                        check_case(n, c_in, c_out, h, w, stride, false, false);
                    }
                }
            }
        }
    }

    #[test]
    fn matches_candle_on_encoder_shapes() {
        // The gaze encoder's five layers at a small batch (input 64x64).
        let layers = [
            (3, 16, 2, 64),
            (16, 32, 1, 32),
            (32, 32, 2, 32),
            (32, 32, 1, 16),
            (32, 16, 1, 16),
        ];
        for (i, &(c_in, c_out, s, hw)) in layers.iter().enumerate() {
            check_case(2, c_in, c_out, hw, hw, s, true, i < 4);
        }
    }

    /// Finite differences in f64 on the loss sum(y * r), on tiny shapes.
    #[test]
    fn matches_finite_differences() {
        for &(n, c_in, c_out, h, w, stride, relu) in &[
            (1usize, 1usize, 1usize, 3usize, 4usize, 1usize, false),
            (2, 2, 3, 5, 4, 2, false),
            (1, 3, 2, 5, 5, 1, true),
            (2, 2, 2, 4, 5, 2, true),
        ] {
            let seed = (n + c_in * 3 + h * 5 + stride * 7) as u64;
            let xv = rand_vec(n * c_in * h * w, seed);
            let wv = rand_vec(c_out * c_in * 9, seed + 1);
            let bv = rand_vec(c_out, seed + 2);
            let x = Var::from_vec(xv.clone(), (n, c_in, h, w), &Device::Cpu).unwrap();
            let wt = Var::from_vec(wv.clone(), (c_out, c_in, 3, 3), &Device::Cpu).unwrap();
            let b = Var::from_vec(bv.clone(), c_out, &Device::Cpu).unwrap();
            let y = if relu {
                conv2d_k3_relu(&x, &wt, Some(&b), stride).unwrap()
            } else {
                conv2d_k3(&x, &wt, Some(&b), stride).unwrap()
            };
            let r = rand_t(y.dims(), seed + 3);
            let grads = loss(&y, &r).backward().unwrap();
            let rv = r.flatten_all().unwrap().to_vec1::<f32>().unwrap();

            // The loss in f64 from scratch (a direct convolution).
            let f = |xv: &[f32], wv: &[f32], bv: &[f32]| -> f64 {
                let (ho, wo) = ((h - 1) / stride + 1, (w - 1) / stride + 1);
                let mut l = 0f64;
                for ni in 0..n {
                    for co in 0..c_out {
                        for oy in 0..ho {
                            for ox in 0..wo {
                                let mut acc = bv[co] as f64;
                                for ci in 0..c_in {
                                    for ky in 0..3 {
                                        for kx in 0..3 {
                                            let iy = (oy * stride + ky) as isize - 1;
                                            let ix = (ox * stride + kx) as isize - 1;
                                            if iy < 0
                                                || ix < 0
                                                || iy >= h as isize
                                                || ix >= w as isize
                                            {
                                                continue;
                                            }
                                            let xi = ((ni * c_in + ci) * h + iy as usize) * w
                                                + ix as usize;
                                            let wi = ((co * c_in + ci) * 3 + ky) * 3 + kx;
                                            acc += xv[xi] as f64 * wv[wi] as f64;
                                        }
                                    }
                                }
                                if relu {
                                    acc = acc.max(0.0);
                                }
                                l += acc * rv[((ni * c_out + co) * ho + oy) * wo + ox] as f64;
                            }
                        }
                    }
                }
                l
            };
            // Exact for a piecewise-linear loss unless a ReLU kink lies within eps (the
            // seeds are fixed and no pre-activation is that close to 0).
            let eps = 1e-3f32;
            let check = |name: &str, base: &[f32], which: usize, analytic: &Tensor| {
                let a = analytic.flatten_all().unwrap().to_vec1::<f32>().unwrap();
                for i in 0..base.len() {
                    let (mut p, mut m) = (base.to_vec(), base.to_vec());
                    p[i] += eps;
                    m[i] -= eps;
                    let (lp, lm) = match which {
                        0 => (f(&p, &wv, &bv), f(&m, &wv, &bv)),
                        1 => (f(&xv, &p, &bv), f(&xv, &m, &bv)),
                        _ => (f(&xv, &wv, &p), f(&xv, &wv, &m)),
                    };
                    let num = ((lp - lm) / (p[i] as f64 - m[i] as f64)) as f32;
                    let d = (num - a[i]).abs() / a[i].abs().max(1.0);
                    assert!(
                        d <= TOL,
                        "{name}[{i}]: finite difference {num} vs analytic {} (case n={n} c_in={c_in} c_out={c_out} {h}x{w} s={stride} relu={relu})",
                        a[i]
                    );
                }
            };
            check("input", &xv, 0, grads.get(&x).unwrap());
            check("weight", &wv, 1, grads.get(&wt).unwrap());
            check("bias", &bv, 2, grads.get(&b).unwrap());
        }
    }

    #[test]
    fn non_contiguous_inputs_and_broadcast_grad() {
        // Input given as a transposed view; loss = plain sum (its gradient is a broadcast).
        let x0 = Var::from_tensor(&rand_t(&[2, 3, 9, 7], 11)).unwrap();
        let x = x0.transpose(2, 3).unwrap(); // [2, 3, 7, 9], not contiguous
        let wt = Var::from_tensor(&rand_t(&[4, 3, 3, 3], 12)).unwrap();
        let b = Var::from_tensor(&rand_t(&[4], 13)).unwrap();
        let ours = conv2d_k3(&x, &wt, Some(&b), 2).unwrap();
        let theirs = reference(&x, &wt, Some(&b), 2, false);
        assert!(max_rel_diff(&ours, &theirs) <= TOL);
        let go = ours.sum_all().unwrap().backward().unwrap();
        let gt = theirs.sum_all().unwrap().backward().unwrap();
        for v in [&x0, &wt, &b] {
            assert!(max_rel_diff(go.get(v).unwrap(), gt.get(v).unwrap()) <= TOL);
        }
    }

    #[test]
    fn batch_larger_than_threads_matches() {
        // Enough images that the batch is split across workers (and dW partial sums reduced).
        check_case(37, 4, 8, 10, 11, 1, true, true);
        check_case(37, 4, 8, 10, 11, 2, true, false);
    }

    /// The encoder (3→16→32→32→32→16, strides 2,1,2,1,1, ReLU after the first four) built
    /// from `Conv2dK3` layers: every parameter gets a finite, non-zero gradient, and the
    /// gradients equal those of the same network on candle's conv2d.
    #[test]
    fn encoder_every_parameter_gets_a_gradient() {
        let varmap = candle_nn::VarMap::new();
        let vb = candle_nn::VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
        let spec = [
            (3, 16, 2),
            (16, 32, 1),
            (32, 32, 2),
            (32, 32, 1),
            (32, 16, 1),
        ];
        let layers: Vec<Conv2dK3> = spec
            .iter()
            .enumerate()
            .map(|(i, &(ci, co, s))| Conv2dK3::new(ci, co, s, vb.pp(format!("conv{i}"))).unwrap())
            .collect();
        let x = rand_t(&[3, 3, 20, 18], 5);
        let run = |fast: bool| -> Tensor {
            let mut h = x.clone();
            for (i, l) in layers.iter().enumerate() {
                let relu = i + 1 < layers.len();
                h = if fast {
                    if relu {
                        l.forward_relu(&h).unwrap()
                    } else {
                        l.forward(&h).unwrap()
                    }
                } else {
                    // 20x18 input: candle's own conv2d backward breaks on the 10x9 layer.
                    reference_prims(&h, l.weight(), l.bias(), l.stride(), relu)
                };
            }
            h.mean(D::Minus1).unwrap().sqr().unwrap().sum_all().unwrap()
        };
        let lo = run(true);
        let lr = run(false);
        let (lo_v, lr_v) = (
            lo.to_scalar::<f32>().unwrap(),
            lr.to_scalar::<f32>().unwrap(),
        );
        assert!(
            (lo_v - lr_v).abs() <= TOL * lr_v.abs().max(1.0),
            "{lo_v} vs {lr_v}"
        );
        let go = lo.backward().unwrap();
        let gr = lr.backward().unwrap();
        let vars = varmap.all_vars();
        assert_eq!(vars.len(), 10);
        for v in &vars {
            let g = go.get(v).expect("parameter without gradient");
            let n = g
                .abs()
                .unwrap()
                .sum_all()
                .unwrap()
                .to_scalar::<f32>()
                .unwrap();
            assert!(
                n.is_finite() && n > 0.0,
                "zero/non-finite gradient for {:?}",
                v.shape()
            );
            assert!(max_rel_diff(g, gr.get(v).unwrap()) <= TOL);
        }
        // PyTorch names.
        let data = varmap.data().lock().unwrap();
        assert!(data.contains_key("conv0.weight") && data.contains_key("conv4.bias"));
        assert_eq!(data["conv1.weight"].dims(), &[32, 16, 3, 3]);
    }

    /// Documents the candle 0.11.1 conv2d backward bug this module does not have: a 2x3
    /// input at stride 2 trains here, and candle's own conv2d fails in `backward`.
    #[test]
    fn odd_non_square_stride2_where_candle_backward_fails() {
        let x = Var::from_tensor(&rand_t(&[1, 2, 2, 3], 21)).unwrap();
        let w = Var::from_tensor(&rand_t(&[3, 2, 3, 3], 22)).unwrap();
        assert!(conv2d_k3(&x, &w, None, 2)
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .is_ok());
        let candle = x
            .conv2d(&w, 1, 2, 1, 1)
            .unwrap()
            .sum_all()
            .unwrap()
            .backward();
        assert!(
            candle.is_err(),
            "candle's conv2d backward works here now: the workaround in the tests can go"
        );
    }

    #[test]
    fn rejects_bad_shapes() {
        let x = rand_t(&[1, 3, 8, 8], 1);
        let w5 = rand_t(&[4, 3, 5, 5], 2);
        assert!(conv2d_k3(&x, &w5, None, 1).is_err());
        let w = rand_t(&[4, 2, 3, 3], 3);
        assert!(conv2d_k3(&x, &w, None, 1).is_err());
        let w = rand_t(&[4, 3, 3, 3], 3);
        assert!(conv2d_k3(&x, &w, None, 0).is_err());
        let b = rand_t(&[5], 4);
        assert!(conv2d_k3(&x, &w, Some(&b), 1).is_err());
    }
}
